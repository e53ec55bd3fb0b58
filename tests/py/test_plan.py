"""A QGroundControl `.plan` (tests/fixtures/square.plan, hand-written from QGC's JSON schema:
a take-off, DO_CHANGE_SPEED, three global-frame waypoints relative to home, a landing) flown in
the SITL with `swarmctl run tests/fixtures/plan-sitl.toml --plan lead1=square.plan`: drone1
follows lead1 through the plan's points, converted to the local frame through the config's
[origin] (the projection re-implemented here from PX4's map_projection, independently of the
Rust one), and lands; drone2 holds. A broken plan stops `swarmctl run` before anything
connects, with an error naming the file and the item.

Binaries: $SWARMCTL_BIN (default target/release/swarmctl), $SWARM_SITL_BIN.
"""
import csv
import json
import math
import os
import re
import subprocess

os.environ["MAVLINK20"] = "1"

from conftest import ROOT, Sitl  # noqa: E402
from test_missions import SWARMCTL, free_port  # noqa: E402

FIXTURES = ROOT / "tests" / "fixtures"
CONFIG = FIXTURES / "plan-sitl.toml"
PLAN = FIXTURES / "square.plan"
LAT0, LON0, ALT0 = 47.397742, 8.545594, 488.0
R = 6371000.0


def project(lat, lon):
    """Degrees to local north, east metres (azimuthal equidistant, as PX4's map_projection)."""
    lat0, lon0 = math.radians(LAT0), math.radians(LON0)
    la, lo = math.radians(lat), math.radians(lon)
    arg = math.sin(lat0) * math.sin(la) + math.cos(lat0) * math.cos(la) * math.cos(lo - lon0)
    c = math.acos(max(-1.0, min(1.0, arg)))
    k = c / math.sin(c) if c != 0 else 1.0
    north = k * (math.cos(lat0) * math.sin(la) - math.sin(lat0) * math.cos(la) * math.cos(lo - lon0)) * R
    east = k * math.cos(la) * math.sin(lo - lon0) * R
    return north, east


def plan_points():
    """The plan's take-off and waypoints, ENU (east, north, up; relative altitudes)."""
    items = json.loads(PLAN.read_text())["mission"]["items"]
    out = []
    for it in items:
        if it["command"] in (16, 22):
            assert it["frame"] == 3, "the fixture's points are GLOBAL_RELATIVE_ALT"
            n, e = project(it["params"][4], it["params"][5])
            out.append((e, n, it["params"][6]))
    return out


def configs(tmp, sitl_addrs, gcs_port):
    text = CONFIG.read_text()
    for sysid, addr in sitl_addrs.items():
        text = re.sub(rf'(sysid = {sysid}\n(?:.*\n)*?endpoint = )"udpout:[^"]*"',
                      rf'\1"udpout:{addr}"', text, count=1)
    text = text.replace('endpoint = "udpout:127.0.0.1:14550"',
                        f'endpoint = "udpout:127.0.0.1:{gcs_port}"')
    cfg = tmp / "plan.toml"
    cfg.write_text(text)
    return cfg


def truth_rows(path):
    """{sysid: [(t, east, north, up)]} from the SITL's NED ground truth."""
    out = {}
    with open(path) as f:
        for row in csv.DictReader(f):
            x, y, z = float(row["x"]), float(row["y"]), float(row["z"])
            out.setdefault(int(row["sysid"]), []).append((float(row["t"]), y, x, -z))
    return out


def test_a_qgc_plan_flies_in_the_sitl(tmp_path):
    truth = tmp_path / "truth.csv"
    sitl = Sitl(["--config", str(CONFIG), "--truth", str(truth)])
    ctl = None
    try:
        cfg = configs(tmp_path, sitl.addrs, free_port())
        log = open(tmp_path / "swarmctl.log", "w")
        ctl = subprocess.Popen([SWARMCTL, "run", str(cfg), "--plan", f"lead1={PLAN}",
                                "--out", str(tmp_path / "out")],
                               stdout=log, stderr=subprocess.STDOUT)
        rc = ctl.wait(timeout=180)
        log.close()
        out = (tmp_path / "swarmctl.log").read_text()
        assert rc == 0, out
        assert "plan loaded" in out, out
    finally:
        if ctl is not None and ctl.poll() is None:
            ctl.kill()
            ctl.wait()
        sitl.stop()
    tr = truth_rows(truth)
    # drone1 passes through every point of the plan, in order, within 15 cm.
    t_prev = -1.0
    for k, p in enumerate(plan_points()):
        hits = [r[0] for r in tr[1] if r[0] > t_prev and math.dist(r[1:], p) < 0.15]
        assert hits, f"plan point {k} {p} not reached (after t = {t_prev:.1f} s)"
        t_prev = hits[0]
    # ... and lands; drone2 held its place beside the square and landed too.
    assert tr[1][-1][3] < 0.1, tr[1][-1]
    held = [r for r in tr[2] if r[3] > 4.5]
    assert held and all(math.dist(r[1:3], (-8.0, 0.0)) < 0.3 for r in held)
    assert tr[2][-1][3] < 0.1, tr[2][-1]


def test_a_broken_plan_names_the_file_and_the_item(tmp_path):
    plan = json.loads(PLAN.read_text())
    plan["mission"]["items"][3]["command"] = 201  # DO_SET_ROI
    bad = tmp_path / "bad.plan"
    bad.write_text(json.dumps(plan))
    r = subprocess.run([SWARMCTL, "run", str(CONFIG), "--plan", f"lead1={bad}",
                        "--out", str(tmp_path / "out")], capture_output=True, text=True, timeout=30)
    assert r.returncode == 2, r.stdout + r.stderr
    assert (f"plan {bad}: mission.items[3] (doJumpId 4): command 201 (DO_SET_ROI) is not supported"
            in r.stderr), r.stderr
