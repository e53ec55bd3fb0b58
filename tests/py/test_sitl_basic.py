"""Heartbeats, command acks, offboard entry rules."""
import time

from conftest import (ACCEPTED, DENIED, MAIN_AUTO, MAIN_OFFBOARD, SUB_LOITER, TEMP_REJECTED,
                      UNSUPPORTED, main_mode, sub_mode)
from pymavlink import mavutil


def test_every_vehicle_heartbeats_within_2s(sitl):
    s = sitl("--count", "3", "--sysid-start", "5", "--spawn", "circle:4")
    assert sorted(s.addrs) == [5, 6, 7]
    for sysid in s.addrs:
        link = s.link(sysid)
        t0 = time.time()
        hb = link.heartbeat(timeout=2.0)
        assert hb is not None and time.time() - t0 <= 2.0
        assert hb.get_srcSystem() == sysid
        assert hb.type == mavutil.mavlink.MAV_TYPE_QUADROTOR
        assert hb.autopilot == mavutil.mavlink.MAV_AUTOPILOT_PX4
        assert (main_mode(hb.custom_mode), sub_mode(hb.custom_mode)) == (MAIN_AUTO, SUB_LOITER)
        assert not hb.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED


def test_commands_are_acked_like_px4(sitl):
    s = sitl("--count", "1")
    link = s.link()
    assert link.heartbeat() is not None
    assert link.arm(True) == ACCEPTED
    hb = link.heartbeat()
    assert hb.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    assert link.command(512, 148) == ACCEPTED
    av = link.recv("AUTOPILOT_VERSION", 3.0)
    assert av is not None and av.capabilities & mavutil.mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert link.command(512, 242) == ACCEPTED
    assert link.recv("HOME_POSITION", 3.0) is not None
    assert link.command(183, 1, 1500) == UNSUPPORTED  # DO_SET_SERVO
    assert link.set_mode(1) == UNSUPPORTED  # MANUAL: not emulated
    assert link.command(400, 3) == DENIED  # bad arm param
    # ATTITUDE at 10 Hz.
    assert link.command(511, 30, 100000) == ACCEPTED
    link.drain()
    t0 = time.time()
    n = 0
    while time.time() - t0 < 2.0:
        if link.recv("ATTITUDE", 0.5) is not None:
            n += 1
    assert 15 <= n <= 25, n
    assert link.arm(False) == ACCEPTED  # on the ground
    # COMMAND_INT for NAV_TAKEOFF while disarmed: temporarily rejected.
    link.m.mav.command_int_send(link.sysid, 1, 0, 22, 0, 0, 0, 0, 0, 0, 0, 0, 2.0)
    ack = link.recv("COMMAND_ACK", 3.0)
    assert ack is not None and ack.command == 22 and ack.result == TEMP_REJECTED


def test_offboard_refused_without_stream_accepted_with_one(sitl):
    s = sitl("--count", "1", "--airborne")
    link = s.link()
    assert link.heartbeat() is not None
    assert link.set_mode(MAIN_OFFBOARD) == TEMP_REJECTED
    assert link.enter_offboard() == ACCEPTED
    msgs = link.stream(1.2)
    hbs = [m for m in msgs if m.get_type() == "HEARTBEAT"]
    assert hbs and all(main_mode(h.custom_mode) == MAIN_OFFBOARD for h in hbs)


def test_arming_refused_while_offboard_signal_lost(sitl):
    s = sitl("--count", "1")
    link = s.link()
    assert link.heartbeat() is not None
    assert link.enter_offboard(thrust=0.0) == ACCEPTED
    time.sleep(1.3)
    assert link.arm(True) == TEMP_REJECTED
    link.stream(1.2, thrust=0.0)
    assert link.arm(True) == ACCEPTED
