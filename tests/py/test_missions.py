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
D_SAFE = 2.0  # [collision] d_safe and [safety] safety_distance_m of configs/missions-sitl.toml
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
    def __init__(self, tmp):
        self.tmp = tmp
        self.truth = tmp / "truth.csv"
        self.sitl = Sitl(["--config", str(CONFIG), "--truth", str(self.truth)])
        self.gcs_port = free_port()
        self.cfg = config_for(self.sitl.addrs, self.gcs_port, tmp)
        self.log = open(tmp / "swarmctl.log", "w")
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
