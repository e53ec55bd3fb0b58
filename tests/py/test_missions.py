"""End-to-end scripted missions: swarm-sitl + `swarmctl run` + the pymavlink examples in
examples/missions/, judged from the SITL's ground truth (NED CSV: t,sysid,x,y,z,...).

Binaries: $SWARMCTL_BIN (default target/release/swarmctl), $SWARM_SITL_BIN.
"""
import csv
import math
import os
import pathlib
import re
import socket
import subprocess
import sys
import time

os.environ["MAVLINK20"] = "1"

import pytest  # noqa: E402
from pymavlink import mavutil  # noqa: E402

from conftest import ROOT, Sitl  # noqa: E402

SWARMCTL = os.environ.get("SWARMCTL_BIN", str(ROOT / "target" / "release" / "swarmctl"))
CONFIG = ROOT / "configs" / "missions-sitl.toml"
EXAMPLES = ROOT / "examples" / "missions"
# The separation the flight's config states ([safety] safety_distance_m; the law's
# [collision] d_safe is set above it).
D_SAFE = float(re.search(r"^safety_distance_m = ([0-9.]+)", CONFIG.read_text(), re.M).group(1))
PY = sys.executable


def free_port():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def config_for(addrs, gcs_port, tmp):
    """The mission config with the SITL's ports and a test-allocated GCS port."""
    text = CONFIG.read_text()
    for sysid, addr in addrs.items():
        text = re.sub(
            rf'(sysid = {sysid}\n(?:.*\n)*?endpoint = )"udpout:[^"]*"',
            rf'\1"udpout:{addr}"', text, count=1)
    text = text.replace('endpoint = "udpout:127.0.0.1:14550"', f'endpoint = "udpout:127.0.0.1:{gcs_port}"')
    p = tmp / "missions.toml"
    p.write_text(text)
    return p


class Flight:
    """swarm-sitl and `swarmctl run` on the missions config (`gcs_lines` added to its [gcs])."""

    def __init__(self, tmp, gcs_lines=""):
        self.tmp = tmp
        self.truth = tmp / "truth.csv"
        self.sitl = Sitl(["--config", str(CONFIG), "--truth", str(self.truth)])
        self.gcs_port = free_port()
        self.cfg = config_for(self.sitl.addrs, self.gcs_port, tmp)
        if gcs_lines:
            self.cfg.write_text(self.cfg.read_text().replace("[gcs]\n", "[gcs]\n" + gcs_lines, 1))
        self.log_path = tmp / "swarmctl.log"
        self.log = open(self.log_path, "w")
        self.ctl = subprocess.Popen(
            [SWARMCTL, "run", str(self.cfg), "--out", str(tmp / "out")],
            stdout=self.log, stderr=subprocess.STDOUT)

    @property
    def connect(self):
        return f"udpin:127.0.0.1:{self.gcs_port}"

    def script(self, name, *args, timeout=240):
        r = subprocess.run([PY, str(EXAMPLES / name), "--connect", self.connect, *args],
                           capture_output=True, text=True, timeout=timeout)
        print(r.stdout, r.stderr)
        return r

    def finish(self, timeout=60):
        try:
            rc = self.ctl.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.ctl.send_signal(2)
            rc = self.ctl.wait(timeout=30)
        self.sitl.stop()
        self.log.close()
        return rc

    def close(self):
        if self.ctl.poll() is None:
            self.ctl.kill()
            self.ctl.wait()
        self.sitl.stop()

    def truth_rows(self):
        """{sysid: [(t, east, north, up)]} in ENU."""
        out = {}
        with open(self.truth) as f:
            for row in csv.DictReader(f):
                x, y, z = float(row["x"]), float(row["y"]), float(row["z"])
                out.setdefault(int(row["sysid"]), []).append((float(row["t"]), y, x, -z))
        return out


@pytest.fixture
def flight(tmp_path):
    made = []

    def make():
        f = Flight(tmp_path)
        made.append(f)
        return f

    yield make
    for f in made:
        f.close()


def closest_pair(tr):
    """Smallest distance between any two vehicles at equal sample times."""
    ids = sorted(tr)
    by_t = [{round(r[0], 3): r[1:] for r in tr[i]} for i in ids]
    best = math.inf
    for a in range(len(ids)):
        for b in range(a + 1, len(ids)):
            for t, p in by_t[a].items():
                q = by_t[b].get(t)
                if q is not None:
                    best = min(best, math.dist(p, q))
    return best


def spawn_of(tr):
    return {i: rows[0][1:] for i, rows in tr.items()}


def test_takeoff_hover_land(flight):
    f = flight()
    r = f.script("takeoff_hover_land.py", "--height", "3", "--hover", "4")
    assert r.returncode == 0, r.stdout + r.stderr
    assert f.finish() == 0
    tr = f.truth_rows()
    assert sorted(tr) == [1, 2, 3]
    sp = spawn_of(tr)
    for i, rows in tr.items():
        top = max(r[3] for r in rows)
        # Hovered at 3 m above the spawn point (within 10 cm) for a while.
        at_height = [r for r in rows if abs(r[3] - sp[i][2] - 3.0) < 0.1
                     and math.dist(r[1:3], sp[i][:2]) < 0.1]
        assert at_height, f"vehicle {i} never hovered at 3 m (top {top:.2f})"
        assert at_height[-1][0] - at_height[0][0] > 3.0
        assert top < sp[i][2] + 3.3, f"vehicle {i} overshot to {top:.2f}"
        assert rows[-1][3] - sp[i][2] < 0.1, f"vehicle {i} did not land"
    assert closest_pair(tr) >= D_SAFE


def test_swap(flight):
    f = flight()
    r = f.script("swap.py", "--height", "3", "--settle", "3")
    assert r.returncode == 0, r.stdout + r.stderr
    assert f.finish() == 0
    tr = f.truth_rows()
    sp = spawn_of(tr)
    # Vehicles 1 and 3 swap (end for end), 2 stays: goals 3 m above the other's spawn point.
    goal = {1: sp[3], 2: sp[2], 3: sp[1]}
    for i, rows in tr.items():
        g = (goal[i][0], goal[i][1], goal[i][2] + 3.0)
        near = [r for r in rows if math.dist(r[1:], g) < 0.1]
        assert near, f"vehicle {i} never within 10 cm of its goal {g}"
        assert near[-1][0] - near[0][0] > 2.0, f"vehicle {i} did not stay at its goal"
        assert math.dist(rows[-1][1:3], goal[i][:2]) < 0.5, f"vehicle {i} landed away from its goal"
    assert closest_pair(tr) >= D_SAFE


def read_wpl(path):
    pts = []
    for ln in open(path).read().split("\n")[1:]:
        if ln.strip():
            f = ln.split()
            x, y, z = float(f[8]), float(f[9]), float(f[10])
            pts.append((y, x, -z))  # NED -> ENU
    return pts


def test_waypoints(flight):
    f = flight()
    wpl = EXAMPLES / "square.waypoints"
    r = f.script("waypoints.py", str(wpl), "--leader", "0", "--height", "3")
    assert r.returncode == 0, r.stdout + r.stderr
    assert f.finish() == 0
    tr = f.truth_rows()
    rows = tr[1]  # leader 0 is drone1's
    pts = read_wpl(wpl)
    # Every waypoint visited within 10 cm, in order.
    t_prev = -1.0
    for k, p in enumerate(pts):
        hits = [r[0] for r in rows if r[0] > t_prev and math.dist(r[1:], p) < 0.1]
        assert hits, f"waypoint {k} {p} not visited (after t = {t_prev:.1f})"
        t_prev = hits[0]
    assert closest_pair(tr) >= D_SAFE


def test_listening_gcs_sees_everything(flight):
    f = flight()
    m = mavutil.mavlink_connection(f.connect, source_system=255, source_component=190, dialect="common")
    seen_hb, seen_pos, seen_att, leader_pos = set(), set(), set(), set()
    seen_sys_status = set()  # only a byte-for-byte relay forwards it (no re-encoding of it exists)
    swarm_hb = None
    t0 = time.time()
    while time.time() - t0 < 15:
        msg = m.recv_match(blocking=True, timeout=0.5)
        if msg is None:
            continue
        s, c, ty = msg.get_srcSystem(), msg.get_srcComponent(), msg.get_type()
        if ty == "HEARTBEAT" and s == 250 and c == 191:
            swarm_hb = msg
        elif ty == "HEARTBEAT" and s in (1, 2, 3):
            seen_hb.add(s)
        elif ty == "LOCAL_POSITION_NED" and s in (1, 2, 3):
            seen_pos.add(s)
        elif ty == "ATTITUDE_QUATERNION" and s in (1, 2, 3):
            seen_att.add(s)
        elif ty == "LOCAL_POSITION_NED" and s == 250:
            leader_pos.add(c)
        elif ty == "SYS_STATUS" and s in (1, 2, 3):
            seen_sys_status.add(s)
        if (swarm_hb and len(seen_hb) == len(seen_pos) == len(seen_att) == 3 and len(leader_pos) == 3
                and len(seen_sys_status) == 3):
            break
    assert swarm_hb is not None
    assert swarm_hb.type == mavutil.mavlink.MAV_TYPE_ONBOARD_CONTROLLER
    assert seen_hb == seen_pos == seen_att == {1, 2, 3}
    assert leader_pos == {25, 26, 27}  # MAV_COMP_ID_USER1..3
    assert seen_sys_status == {1, 2, 3}, "every vehicle frame is relayed unchanged, SYS_STATUS too"
    # Forwarded positions are the vehicles' own (on the ground, NED z ~ 0, matching the SITL).
    p = m.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=2,
                     condition="LOCAL_POSITION_NED.z > -0.2")
    assert p is not None


def collect(m, seconds, types):
    out = []
    t0 = time.time()
    while time.time() - t0 < seconds:
        msg = m.recv_match(type=types, blocking=True, timeout=0.2)
        if msg is not None and msg.get_srcSystem() == 250:
            out.append(msg)
    return out


def test_wrong_target_and_bad_setpoints(flight):
    f = flight()
    sys.path.insert(0, str(EXAMPLES))
    import _swarm  # noqa: E402

    m = _swarm.connect(f.connect)
    # A take-off to another system is ignored: no ACK, the swarm stays on the ground.
    m.mav.command_long_send(42, 191, mavutil.mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 0, 3)
    m.mav.command_long_send(250, 77, mavutil.mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 0, 3)
    acks = collect(m, 2.0, ["COMMAND_ACK"])
    assert acks == []
    # Out-of-range take-off: DENIED.
    r = _swarm.command(m, mavutil.mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 500.0, timeout=5)
    assert r == mavutil.mavlink.MAV_RESULT_DENIED
    _swarm.takeoff(m, 3.0)
    start = _swarm.leader_positions(m)
    bad = [
        (0, (float("nan"), 0.0, -3.0)),   # non-finite
        (0, (0.0, 0.0, 1e9)),            # absurd
        (1, (0.0, 4.0, 5.0)),            # below the ground (NED z > 0)
        (2, (100.0, 0.0, -3.0)),         # outside the geofence
    ]
    for k, ned in bad:
        _swarm.goto(m, k, ned)
    # Velocity-only set-point (position ignored) and a wrong-frame set-point.
    m.mav.set_position_target_local_ned_send(0, 250, 25, mavutil.mavlink.MAV_FRAME_LOCAL_NED,
                                             0b111, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0)
    m.mav.set_position_target_local_ned_send(0, 250, 25, mavutil.mavlink.MAV_FRAME_BODY_FRD,
                                             0b110111111000, 1, 0, -3, 0, 0, 0, 0, 0, 0, 0, 0)
    # A good set-point to a wrong system: ignored.
    m.mav.set_position_target_local_ned_send(0, 42, 25, mavutil.mavlink.MAV_FRAME_LOCAL_NED,
                                             0b110111111000, 2, 2, -3, 0, 0, 0, 0, 0, 0, 0, 0)
    msgs = collect(m, 3.0, ["STATUSTEXT", "POSITION_TARGET_LOCAL_NED", "LOCAL_POSITION_NED"])
    texts = [x.text for x in msgs if x.get_type() == "STATUSTEXT" and "rejected" in x.text]
    assert len(texts) == 6, texts
    assert not [x for x in msgs if x.get_type() == "POSITION_TARGET_LOCAL_NED"]
    # Leaders did not move.
    now = {x.get_srcComponent() - 25: (x.x, x.y, x.z) for x in msgs if x.get_type() == "LOCAL_POSITION_NED"}
    for k, p in start.items():
        assert math.dist(now[k], p) < 0.01, f"leader {k} moved after rejected set-points"
    # Disarm in flight without force: DENIED.
    r = _swarm.command(m, mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, timeout=5)
    assert r == mavutil.mavlink.MAV_RESULT_DENIED
    _swarm.land(m)
    assert f.finish() == 0
    tr = f.truth_rows()
    for i, rows in tr.items():
        top = max(r[3] for r in rows)
        assert top < rows[0][3] + 3.3
