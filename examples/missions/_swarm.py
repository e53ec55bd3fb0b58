"""Small pymavlink helpers shared by the example missions (copy this file along with them).

swarmctl is MAVLink system 250 (its `[link] own_sysid`): component 191 takes swarm commands,
leader k (config order) is the k-th of MAVLink's private component ids 25..99 with 68 (the
telemetry radio's) skipped: 25 + k up to leader 42, 26 + k from leader 43 on (`[gcs]
leader_compid_base` moves the start). Every vehicle is visible with its own sysid.
"""
import os
import time

os.environ.setdefault("MAVLINK20", "1")  # MAVLink 2, before pymavlink is imported

from pymavlink import mavutil  # noqa: E402

SWARM_SYSID, SWARM_COMPID, LEADER_COMPID_BASE = 250, 191, 25
TELEMETRY_RADIO = 68  # MAV_COMP_ID_TELEMETRY_RADIO, inside the private range: never a leader


def leader_compid(k, base=LEADER_COMPID_BASE):
    """Component id of leader k (swarmctl's own scheme, src/service/gcs/ids.rs)."""
    c = base + k
    return c + 1 if base < TELEMETRY_RADIO <= c else c


def leader_index(compid, base=LEADER_COMPID_BASE):
    """Leader index of a component id, or None when it is no leader's."""
    if not (base <= compid <= 99) or compid == TELEMETRY_RADIO:
        return None
    return compid - base - (1 if base < TELEMETRY_RADIO < compid else 0)
IN_PROGRESS = mavutil.mavlink.MAV_RESULT_IN_PROGRESS


def connect(url, timeout=30.0):
    """Open `url` (e.g. udpin:0.0.0.0:14550) and wait for swarmctl's heartbeat."""
    m = mavutil.mavlink_connection(url, source_system=255, source_component=190, dialect="common")
    t0 = time.time()
    while time.time() - t0 < timeout:
        hb = m.recv_match(type="HEARTBEAT", blocking=True, timeout=1.0)
        if hb and hb.get_srcSystem() == SWARM_SYSID and hb.get_srcComponent() == SWARM_COMPID:
            print(f"swarmctl is up (sysid {SWARM_SYSID})", flush=True)
            return m
    raise SystemExit(f"no swarmctl heartbeat on {url} within {timeout} s")


def show(msg):
    if msg.get_type() == "STATUSTEXT" and msg.get_srcSystem() == SWARM_SYSID:
        print(f"  swarmctl[{msg.get_srcComponent()}]: {msg.text}", flush=True)


def command(m, cmd, *params, compid=SWARM_COMPID, timeout=90.0):
    """COMMAND_LONG to swarmctl; returns the final COMMAND_ACK result (after IN_PROGRESS)."""
    p = list(params) + [0.0] * (7 - len(params))
    m.mav.command_long_send(SWARM_SYSID, compid, cmd, 0, *p)
    t0 = time.time()
    while time.time() - t0 < timeout:
        msg = m.recv_match(type=["COMMAND_ACK", "STATUSTEXT"], blocking=True, timeout=1.0)
        if msg is None:
            continue
        show(msg)
        if msg.get_type() == "COMMAND_ACK" and msg.command == cmd and msg.get_srcSystem() == SWARM_SYSID:
            if msg.result != IN_PROGRESS:
                return msg.result
    raise SystemExit(f"command {cmd}: no final COMMAND_ACK within {timeout} s")


def takeoff(m, height):
    r = command(m, mavutil.mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, height)
    if r != mavutil.mavlink.MAV_RESULT_ACCEPTED:
        raise SystemExit(f"take-off refused: result {r}")
    print(f"airborne at {height} m", flush=True)


def land(m):
    r = command(m, mavutil.mavlink.MAV_CMD_NAV_LAND, timeout=120.0)
    if r != mavutil.mavlink.MAV_RESULT_ACCEPTED:
        raise SystemExit(f"landing failed: result {r}")
    print("landed and disarmed", flush=True)


def wait(m, seconds):
    """Keep reading (and printing status texts) for `seconds`."""
    t0 = time.time()
    while time.time() - t0 < seconds:
        msg = m.recv_match(type="STATUSTEXT", blocking=True, timeout=0.2)
        if msg:
            show(msg)


def leader_positions(m, timeout=5.0):
    """{leader index: (x, y, z) NED} from the leaders' LOCAL_POSITION_NED."""
    out = {}
    t0 = time.time()
    while time.time() - t0 < timeout:
        msg = m.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=0.5)
        if msg and msg.get_srcSystem() == SWARM_SYSID:
            k = leader_index(msg.get_srcComponent())
            if k is not None:
                out[k] = (msg.x, msg.y, msg.z)
        if out and time.time() - t0 > 1.5:
            break
    return out


def goto(m, leader, ned):
    """SET_POSITION_TARGET_LOCAL_NED (position only) to leader `leader`."""
    ignore_all_but_pos = 0b0000_1101_1111_1000  # vel, acc, yaw, yaw rate ignored
    m.mav.set_position_target_local_ned_send(
        0, SWARM_SYSID, leader_compid(leader), mavutil.mavlink.MAV_FRAME_LOCAL_NED,
        ignore_all_but_pos, ned[0], ned[1], ned[2], 0, 0, 0, 0, 0, 0, 0, 0,
    )


def wait_leaders_at(m, goals, tol=0.05, timeout=60.0):
    """Wait until every leader in `goals` ({k: ned}) rests at its goal (its reference)."""
    t0 = time.time()
    at = set()
    while time.time() - t0 < timeout:
        msg = m.recv_match(type=["LOCAL_POSITION_NED", "STATUSTEXT"], blocking=True, timeout=0.5)
        if msg is None:
            continue
        show(msg)
        if msg.get_type() != "LOCAL_POSITION_NED" or msg.get_srcSystem() != SWARM_SYSID:
            continue
        k = leader_index(msg.get_srcComponent())
        if k in goals:
            g = goals[k]
            d = ((msg.x - g[0]) ** 2 + (msg.y - g[1]) ** 2 + (msg.z - g[2]) ** 2) ** 0.5
            v = (msg.vx ** 2 + msg.vy ** 2 + msg.vz ** 2) ** 0.5
            if d < tol and v < 0.01:
                at.add(k)
            else:
                at.discard(k)
        if at == set(goals):
            return
    raise SystemExit(f"leaders {sorted(set(goals) - at)} did not reach their goals")


def vehicle_positions(m, timeout=3.0):
    """{sysid: (x, y, z) NED} from the vehicles' forwarded LOCAL_POSITION_NED."""
    out = {}
    t0 = time.time()
    while time.time() - t0 < timeout:
        msg = m.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=0.5)
        if msg and msg.get_srcSystem() != SWARM_SYSID:
            out[msg.get_srcSystem()] = (msg.x, msg.y, msg.z)
    return out


def dist(a, b):
    return sum((x - y) ** 2 for x, y in zip(a, b)) ** 0.5


def wait_vehicles_at(m, goals, tol=0.05, timeout=120.0):
    """Wait until every vehicle in `goals` ({sysid: ned}) is within `tol` of its goal."""
    t0 = time.time()
    at = set()
    while time.time() - t0 < timeout:
        msg = m.recv_match(type=["LOCAL_POSITION_NED", "STATUSTEXT"], blocking=True, timeout=0.5)
        if msg is None:
            continue
        show(msg)
        s = msg.get_srcSystem()
        if msg.get_type() == "LOCAL_POSITION_NED" and s in goals:
            (at.add if dist((msg.x, msg.y, msg.z), goals[s]) < tol else at.discard)(s)
        if at == set(goals):
            return
    raise SystemExit(f"vehicles {sorted(set(goals) - at)} did not reach their goals")
