"""`[origin]`: with it, swarm-sitl sends GLOBAL_POSITION_INT, GPS_RAW_INT and HOME_POSITION with
latitude/longitude, `swarmctl run` relays them on its GCS port, and every leader's component
sends GLOBAL_POSITION_INT and HOME_POSITION too. A pymavlink listener there must see
GLOBAL_POSITION_INT of every vehicle and every leader, with a latitude/longitude that matches its
LOCAL_POSITION_NED through the projection (re-implemented here from PX4's
map_projection formulas, independently of the Rust one). A WPL 110 list in the global frame,
uploaded by examples/missions/waypoints.py, flies through the converted points.

Binaries: $SWARMCTL_BIN (default target/release/swarmctl), $SWARM_SITL_BIN.
"""
import csv
import math
import os
import re
import subprocess
import sys
import time

os.environ["MAVLINK20"] = "1"

from pymavlink import mavutil  # noqa: E402

from conftest import ROOT, Sitl  # noqa: E402
from test_missions import EXAMPLES, SWARMCTL, free_port, read_wpl  # noqa: E402

CONFIG = ROOT / "configs" / "missions-sitl.toml"
LAT0, LON0, ALT0 = 47.397742, 8.545594, 488.0
R = 6371000.0


def reproject(north, east):
    """Local NED metres to degrees (azimuthal equidistant, as PX4's map_projection)."""
    lat0, lon0 = math.radians(LAT0), math.radians(LON0)
    x, y = north / R, east / R
    c = math.hypot(x, y)
    if c == 0:
        return LAT0, LON0
    lat = math.asin(math.cos(c) * math.sin(lat0) + x * math.sin(c) * math.cos(lat0) / c)
    lon = lon0 + math.atan2(y * math.sin(c),
                            c * math.cos(lat0) * math.cos(c) - x * math.sin(lat0) * math.sin(c))
    return math.degrees(lat), math.degrees(lon)


def metres_between(lat_a, lon_a, lat_b, lon_b):
    dn = math.radians(lat_a - lat_b) * R
    de = math.radians(lon_a - lon_b) * R * math.cos(math.radians(LAT0))
    return math.hypot(dn, de)


def configs(tmp):
    """The missions config with an [origin] (for the SITL), and the same with the SITL's ports
    and a free GCS port (for swarmctl)."""
    text = CONFIG.read_text() + f"\n[origin]\nlat = {LAT0}\nlon = {LON0}\nalt = {ALT0}\n"
    sitl_cfg = tmp / "origin-sitl.toml"
    sitl_cfg.write_text(text)
    return sitl_cfg, text


def test_gcs_sees_global_position_of_every_vehicle_and_leader(tmp_path):
    sitl_cfg, text = configs(tmp_path)
    sitl = Sitl(["--config", str(sitl_cfg)])
    ctl = None
    try:
        for sysid, addr in sitl.addrs.items():
            text = re.sub(rf'(sysid = {sysid}\n(?:.*\n)*?endpoint = )"udpout:[^"]*"',
                          rf'\1"udpout:{addr}"', text, count=1)
        gcs_port = free_port()
        text = text.replace('endpoint = "udpout:127.0.0.1:14550"',
                            f'endpoint = "udpout:127.0.0.1:{gcs_port}"')
        cfg = tmp_path / "origin.toml"
        cfg.write_text(text)
        gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{gcs_port}", source_system=255,
                                         dialect="common")
        log = open(tmp_path / "swarmctl.log", "w")
        ctl = subprocess.Popen([SWARMCTL, "run", str(cfg), "--out", str(tmp_path / "out")],
                               stdout=log, stderr=subprocess.STDOUT)
        vehicles = {(sysid, 1) for sysid in sitl.addrs}
        # The three leaders of missions-sitl.toml: MAV_COMP_ID_USER1..3 of swarmctl's sysid 250.
        leaders = {(250, c) for c in (25, 26, 27)}
        everyone = vehicles | leaders
        local, checked, gps, home = {}, {}, set(), {}
        deadline = time.time() + 40
        while time.time() < deadline and not (
                set(checked) == everyone and gps == set(sitl.addrs) and set(home) == everyone):
            m = gcs.recv_match(type=["LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "GPS_RAW_INT",
                                     "HOME_POSITION"], blocking=True, timeout=1.0)
            if m is None:
                continue
            who = (m.get_srcSystem(), m.get_srcComponent())
            kind = m.get_type()
            if kind == "LOCAL_POSITION_NED":
                local[who] = (m.x, m.y, m.z)
            elif kind == "GLOBAL_POSITION_INT" and who in local:
                n, e, d = local[who]
                lat, lon = reproject(n, e)
                err = metres_between(m.lat * 1e-7, m.lon * 1e-7, lat, lon)
                # Vehicles wait on the ground for the GCS and the leaders hold at their take-off
                # points: samples a frame apart agree to cm.
                assert err < 0.05, (who, err, (n, e), (m.lat, m.lon))
                assert abs(m.alt * 1e-3 - (ALT0 - d)) < 0.05, (who, m.alt, d)
                checked[who] = err
            elif kind == "GPS_RAW_INT":
                assert m.fix_type == 3
                gps.add(who[0])
            elif kind == "HOME_POSITION":
                lat, lon = reproject(m.x, m.y)
                assert metres_between(m.latitude * 1e-7, m.longitude * 1e-7, lat, lon) < 0.02
                home[who] = (m.latitude, m.longitude)
        assert set(checked) == everyone, (checked, everyone)
        assert gps == set(sitl.addrs)
        assert set(home) == everyone, (home, everyone)
        # Distinct spawn points are distinct places on the map.
        assert len({home[v] for v in vehicles}) == len(vehicles)
        # A leader's home is the origin.
        for who in leaders:
            assert home[who] == (round(LAT0 * 1e7), round(LON0 * 1e7)), (who, home[who])
        # Every leader is drawn where its vehicle stands (it holds at the take-off point).
        for k, who in enumerate(sorted(leaders)):
            n, e, _ = local[who]
            vn, ve, _ = local[(k + 1, 1)]
            assert math.hypot(n - vn, e - ve) < 0.5, (who, (n, e), (vn, ve))
    finally:
        if ctl is not None and ctl.poll() is None:
            ctl.send_signal(2)
            try:
                ctl.wait(timeout=30)
            except subprocess.TimeoutExpired:
                ctl.kill()
                ctl.wait()
        sitl.stop()


def test_global_frame_waypoints_fly_through_the_origin(tmp_path):
    """examples/missions/square.waypoints rewritten in MAV_FRAME_GLOBAL_RELATIVE_ALT (latitude,
    longitude, height above the origin) and uploaded by examples/missions/waypoints.py: leader
    0's vehicle visits the converted points, as it does the local ones in test_missions.py."""
    sitl_cfg, text = configs(tmp_path)
    truth = tmp_path / "truth.csv"
    sitl = Sitl(["--config", str(sitl_cfg), "--truth", str(truth)])
    ctl = None
    try:
        for sysid, addr in sitl.addrs.items():
            text = re.sub(rf'(sysid = {sysid}\n(?:.*\n)*?endpoint = )"udpout:[^"]*"',
                          rf'\1"udpout:{addr}"', text, count=1)
        gcs_port = free_port()
        text = text.replace('endpoint = "udpout:127.0.0.1:14550"',
                            f'endpoint = "udpout:127.0.0.1:{gcs_port}"')
        cfg = tmp_path / "origin.toml"
        cfg.write_text(text)
        local = read_wpl(EXAMPLES / "square.waypoints")  # ENU (east, north, up)
        lines = ["QGC WPL 110"]
        for k, (e, n, u) in enumerate(local):
            lat, lon = reproject(n, e)
            lines.append(f"{k}\t{int(k == 0)}\t3\t16\t1.0\t0.1\t0\t0\t{lat:.9f}\t{lon:.9f}\t{u}\t1")
        wpl = tmp_path / "square-global.waypoints"
        wpl.write_text("\n".join(lines) + "\n")
        log = open(tmp_path / "swarmctl.log", "w")
        ctl = subprocess.Popen([SWARMCTL, "run", str(cfg), "--out", str(tmp_path / "out")],
                               stdout=log, stderr=subprocess.STDOUT)
        r = subprocess.run([sys.executable, str(EXAMPLES / "waypoints.py"), str(wpl), "--leader",
                            "0", "--height", "3", "--connect", f"udpin:127.0.0.1:{gcs_port}"],
                           capture_output=True, text=True, timeout=240)
        assert r.returncode == 0, r.stdout + r.stderr
        assert ctl.wait(timeout=60) == 0
    finally:
        if ctl is not None and ctl.poll() is None:
            ctl.send_signal(2)
            try:
                ctl.wait(timeout=30)
            except subprocess.TimeoutExpired:
                ctl.kill()
                ctl.wait()
        sitl.stop()
    rows = []
    with open(truth) as f:
        for row in csv.DictReader(f):
            if int(row["sysid"]) == 1:  # leader 0's vehicle
                rows.append((float(row["t"]), float(row["y"]), float(row["x"]), -float(row["z"])))
    t_prev = -1.0
    for k, p in enumerate(local):
        # The 1e-9 degree of the file and degE7 on the wire: about a centimetre.
        hits = [r[0] for r in rows if r[0] > t_prev and math.dist(r[1:], p) < 0.1]
        assert hits, f"waypoint {k} {p} not visited (after t = {t_prev:.1f} s)"
        t_prev = hits[0]
