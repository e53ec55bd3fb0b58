"""The README example, run as written (port substituted), then checked."""
import time

from conftest import MAIN_OFFBOARD, main_mode
from pymavlink import mavutil

EXAMPLE = '''
import os, time; os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil
m = mavutil.mavlink_connection("udpout:127.0.0.1:14581", source_system=255)
m.mav.heartbeat_send(6, 8, 0, 0, 0)             # any frame: the vehicle now sends to us
m.wait_heartbeat(timeout=5)
def sp(thrust):                                  # body rates 0 (FRD), thrust in [0, 1]
    m.mav.set_attitude_target_send(0, m.target_system, 1, 128, [1, 0, 0, 0], 0, 0, 0, thrust)
for _ in range(60):                              # stream > 2 Hz for > 1 s before OFFBOARD
    sp(0.5); time.sleep(0.02)
m.mav.command_long_send(m.target_system, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)   # arm
m.mav.command_long_send(m.target_system, 1, 176, 0, 1, 6, 0, 0, 0, 0, 0)   # OFFBOARD
t0 = time.time()
while time.time() - t0 < 5:                      # hover: T = m g / max_thrust_n = 0.5
    sp(0.5); time.sleep(0.02)
'''


def test_readme_example_hovers(sitl):
    s = sitl("--count", "1", "--airborne")
    port = s.addrs[1].rsplit(":", 1)[1]
    ns = {}
    exec(EXAMPLE.replace("14581", port), ns)
    m = ns["m"]
    while m.recv_match(blocking=False) is not None:  # the example never read its inbox
        pass
    hb = pos = None
    t0 = time.time()
    while (hb is None or pos is None) and time.time() - t0 < 2.0:
        ns["sp"](0.5)  # keep the stream alive while we look
        msg = m.recv_match(type=["HEARTBEAT", "LOCAL_POSITION_NED"], blocking=True, timeout=0.02)
        if msg is not None and msg.get_type() == "HEARTBEAT":
            hb = msg
        elif msg is not None:
            pos = msg
    assert main_mode(hb.custom_mode) == MAIN_OFFBOARD
    assert hb.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    assert abs(pos.z + 3.0) < 0.05, pos.z
