"""Physics seen through MAVLink: hover, vertical acceleration, roll sign; failsafe sequence."""
import math
import time

from conftest import (ACCEPTED, MAIN_AUTO, MAIN_OFFBOARD, MAIN_POSCTL, SUB_LAND, main_mode,
                      sub_mode)
from pymavlink import mavutil


def slope(ts, ys):
    n = len(ts)
    mt, my = sum(ts) / n, sum(ys) / n
    return sum((t - mt) * (y - my) for t, y in zip(ts, ys)) / sum((t - mt) ** 2 for t in ts)


def test_hover_holds_altitude_5cm_10s(sitl):
    s = sitl("--count", "1", "--airborne", "--altitude", "4")
    link = s.link()
    assert link.enter_offboard(0.5) == ACCEPTED
    msgs = link.stream(10.0, thrust=0.5)
    zs = [m.z for m in msgs if m.get_type() == "LOCAL_POSITION_NED"]
    assert len(zs) > 400
    assert max(abs(z + 4.0) for z in zs) < 0.05


def test_thrust_above_hover_accelerates_as_t_max_over_m_minus_g(sitl):
    s = sitl("--count", "1", "--airborne", "--altitude", "5")
    link = s.link()
    assert link.enter_offboard(0.5) == ACCEPTED
    link.stream(0.3)
    msgs = link.stream(1.0, thrust=0.6)
    pts = [(m.time_boot_ms * 1e-3, m.vz) for m in msgs if m.get_type() == "LOCAL_POSITION_NED"]
    t_start = next(t for t, vz in pts if vz < -0.01)
    win = [(t, vz) for t, vz in pts if t_start + 0.15 <= t <= t_start + 0.8]
    assert len(win) > 20
    a_up = -slope([p[0] for p in win], [p[1] for p in win])
    expected = 0.6 * 98.0 / 5.0 - 9.8
    assert abs(a_up - expected) < 0.02 * expected, (a_up, expected)


def test_roll_rate_step_gives_quarter_radian_px4_sign(sitl):
    s = sitl("--count", "1", "--airborne", "--altitude", "20")
    link = s.link()
    assert link.enter_offboard(0.5) == ACCEPTED
    link.stream(0.3)
    link.stream(0.5, rates=(0.5, 0.0, 0.0), hz=100)
    msgs = link.stream(0.3, hz=100)
    rolls = [m.roll for m in msgs if m.get_type() == "ATTITUDE"]
    roll = sum(rolls[-5:]) / 5
    assert abs(roll - 0.25) < 0.15 * 0.25, roll  # positive = right wing down


def test_offboard_loss_failsafe_hold_land_disarm(sitl, tmp_path):
    cfg = tmp_path / "fs.toml"
    cfg.write_text(
        '[[leader]]\nname = "l"\ntrajectory = { kind = "stationary", position = [0, 0, 2] }\n'
        "[[vehicle]]\nsysid = 3\nposition = [1, 2, 2]\n"
        '[sitl]\nspawn = "airborne"\nfailsafe_hold_s = 2.0\nland_speed_mps = 1.5\n'
        "auto_disarm_s = 0.5\n"
    )
    s = sitl("--config", str(cfg))
    link = s.link(3)
    assert link.enter_offboard(0.5) == ACCEPTED
    link.stream(0.5)
    t_last = time.time()
    p_stop = None
    t_left = None
    modes = []
    landed = set()
    hold_err = 0.0
    disarmed_at = None
    while time.time() - t_last < 12:
        m = link.recv(["HEARTBEAT", "LOCAL_POSITION_NED", "EXTENDED_SYS_STATE"], 0.5)
        if m is None:
            continue
        if m.get_type() == "LOCAL_POSITION_NED":
            if p_stop is None:
                p_stop = (m.x, m.y, m.z)
            elif modes and modes[-1] == (MAIN_POSCTL, 0):
                hold_err = max(hold_err, math.dist(p_stop, (m.x, m.y, m.z)))
        elif m.get_type() == "EXTENDED_SYS_STATE":
            landed.add(m.landed_state)
        else:
            mode = (main_mode(m.custom_mode), sub_mode(m.custom_mode))
            if not modes or modes[-1] != mode:
                modes.append(mode)
            if mode[0] != MAIN_OFFBOARD and t_left is None:
                t_left = time.time() - t_last
            if not m.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED:
                disarmed_at = time.time() - t_last
                break
    assert t_left is not None and t_left <= 1.0 + 0.1, t_left
    assert modes[:3] == [(MAIN_OFFBOARD, 0), (MAIN_POSCTL, 0), (MAIN_AUTO, SUB_LAND)], modes
    assert hold_err < 0.5, hold_err
    assert disarmed_at is not None
    assert mavutil.mavlink.MAV_LANDED_STATE_LANDING in landed
    ess = link.recv("EXTENDED_SYS_STATE", 1.0)
    assert ess.landed_state == mavutil.mavlink.MAV_LANDED_STATE_ON_GROUND
