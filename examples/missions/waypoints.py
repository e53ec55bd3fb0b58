#!/usr/bin/env python3
"""Take off, upload a waypoint list to one leader with the MAVLink mission protocol, start it with
MAV_CMD_MISSION_START, wait for the last MISSION_ITEM_REACHED, land. The list is a QGC WPL 110
file of MAV_CMD_NAV_WAYPOINT = 16 items (param1 = hold time, param2 = acceptance radius) in
MAV_FRAME_LOCAL_NED = 1 or, with [origin] in swarmctl's config, in a global frame (GLOBAL = 0,
GLOBAL_RELATIVE_ALT = 3: altitude above the origin); swarmctl refuses global items without an
origin and terrain frames, and this script exits with the MISSION_ACK's error.

    swarmctl run configs/missions-sitl.toml &
    python3 examples/missions/waypoints.py examples/missions/square.waypoints --leader 0
"""
import argparse
import time

import _swarm
from pymavlink import mavutil

ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
ap.add_argument("file", help="QGC WPL 110 waypoint file (local NED or global frame)")
ap.add_argument("--connect", default="udpin:0.0.0.0:14550")
ap.add_argument("--leader", type=int, default=0, help="leader index (component 25 + index up to 42)")
ap.add_argument("--height", type=float, default=3.0)
a = ap.parse_args()


# MAV_FRAME_GLOBAL, GLOBAL_RELATIVE_ALT, GLOBAL_INT, GLOBAL_RELATIVE_ALT_INT, and the terrain
# frames (which swarmctl refuses, saying so): x, y are latitude and longitude.
GLOBAL_FRAMES = {0, 3, 5, 6, 10, 11}


def read_wpl(path):
    lines = [ln.strip() for ln in open(path) if ln.strip()]
    if not lines[0].startswith("QGC WPL 110"):
        raise SystemExit(f"{path}: not a QGC WPL 110 file")
    items = []
    for ln in lines[1:]:
        f = ln.split()
        seq, cur, frame, cmd = (int(x) for x in f[:4])
        p1, p2, p3, p4, x, y, z = (float(v) for v in f[4:11])
        items.append(dict(frame=frame, cmd=cmd, p=(p1, p2, p3, p4), x=x, y=y, z=z,
                          auto=int(f[11]) if len(f) > 11 else 1))
    return items


items = read_wpl(a.file)
m = _swarm.connect(a.connect)
comp = _swarm.leader_compid(a.leader)
_swarm.takeoff(m, a.height)

# Upload: MISSION_COUNT, answer each MISSION_REQUEST_INT with MISSION_ITEM_INT, until MISSION_ACK.
m.mav.mission_count_send(_swarm.SWARM_SYSID, comp, len(items))
t0 = time.time()
while True:
    if time.time() - t0 > 20:
        raise SystemExit("mission upload timed out")
    msg = m.recv_match(type=["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK", "STATUSTEXT"],
                       blocking=True, timeout=1.0)
    if msg is None or msg.get_srcSystem() != _swarm.SWARM_SYSID:
        continue
    _swarm.show(msg)
    if msg.get_srcComponent() != comp:
        continue
    if msg.get_type() == "MISSION_ACK":
        if msg.type != mavutil.mavlink.MAV_MISSION_ACCEPTED:
            raise SystemExit(f"mission refused: MAV_MISSION_RESULT {msg.type}")
        break
    if msg.get_type() == "STATUSTEXT":
        continue
    it = items[msg.seq]
    # MISSION_ITEM_INT: local x, y are metres * 1e4, global latitude and longitude degrees * 1e7.
    scale = 1e7 if it["frame"] in GLOBAL_FRAMES else 1e4
    m.mav.mission_item_int_send(
        _swarm.SWARM_SYSID, comp, msg.seq, it["frame"], it["cmd"], int(msg.seq == 0), it["auto"],
        *it["p"], int(round(it["x"] * scale)), int(round(it["y"] * scale)), it["z"],
    )
print(f"uploaded {len(items)} waypoints to leader {a.leader}", flush=True)

r = _swarm.command(m, mavutil.mavlink.MAV_CMD_MISSION_START, 0, 0, compid=comp)
if r != mavutil.mavlink.MAV_RESULT_ACCEPTED:
    raise SystemExit(f"MISSION_START refused: result {r}")
last = len(items) - 1
t0 = time.time()
while True:
    if time.time() - t0 > 180:
        raise SystemExit("mission did not complete")
    msg = m.recv_match(type=["MISSION_ITEM_REACHED", "STATUSTEXT"], blocking=True, timeout=1.0)
    if msg is None:
        continue
    _swarm.show(msg)
    if msg.get_type() == "MISSION_ITEM_REACHED" and msg.get_srcComponent() == comp:
        print(f"reached waypoint {msg.seq}", flush=True)
        if msg.seq == last:
            break
_swarm.wait(m, 1.0)
_swarm.land(m)
