"""A few thousand bad packets at a flying vehicle: ignored, counted, no crash, keeps flying."""
import random
import struct
import time

from conftest import ACCEPTED, MAIN_OFFBOARD, main_mode
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mav2


def bad_packets(n, sysid, seed=1234):
    rng = random.Random(seed)
    packer = mav2.MAVLink(None, srcSystem=255, srcComponent=190)
    good = packer.set_attitude_target_encode(0, sysid, 1, 128, [1, 0, 0, 0], 0, 0, 0, 0.5).pack(packer)
    kinds = []
    for k in range(n):
        kind = k % 8
        if kind == 0:  # random bytes
            b = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 300)))
        elif kind == 1:  # truncated frame
            b = good[: rng.randrange(1, len(good) - 1)]
        elif kind == 2:  # bad CRC
            b = bytearray(good)
            b[-1] ^= 0x5A
            b = bytes(b)
        elif kind == 3:  # oversized: a long run of STX and junk
            b = bytes([0xFD]) * 1500 + bytes(rng.randrange(256) for _ in range(500))
        elif kind == 4:  # wrong target: would flip or disarm the vehicle if obeyed
            if rng.random() < 0.5:
                m = packer.set_attitude_target_encode(0, sysid + 1, 1, 128, [1, 0, 0, 0], 9, 9, 9, 1.0)
            else:
                m = packer.command_long_encode(sysid + 1, 1, 400, 0, 0, 21196, 0, 0, 0, 0, 0)
            b = m.pack(packer)
        elif kind == 5:  # NaN / inf values
            vals = [0.0, 0.0, 0.0, 0.5]
            vals[rng.randrange(4)] = rng.choice([float("nan"), float("inf"), -float("inf")])
            b = packer.set_attitude_target_encode(0, sysid, 1, 128, [1, 0, 0, 0], *vals).pack(packer)
        elif kind == 6:  # out-of-range thrust
            th = rng.choice([-1.0, 1.5, 7.0, 1e9, -1e9])
            b = packer.set_attitude_target_encode(0, sysid, 1, 128, [1, 0, 0, 0], 0, 0, 0, th).pack(packer)
        else:  # random payload under a plausible v2 header
            payload = bytes(rng.randrange(256) for _ in range(rng.randrange(0, 255)))
            b = struct.pack("<BBBBBBB", 0xFD, len(payload), 0, 0, 0, 255, 190) + \
                struct.pack("<I", rng.randrange(1 << 24))[:3] + payload + b"\x00\x00"
        kinds.append(b)
    return kinds


def test_fuzz_a_flying_vehicle(sitl):
    s = sitl("--count", "1", "--airborne", "--altitude", "5")
    link = s.link()
    assert link.enter_offboard(0.5) == ACCEPTED
    link.stream(0.5)
    start = link.recv("LOCAL_POSITION_NED", 1.0)
    packets = bad_packets(3000, link.sysid)
    t0 = time.time()
    k = 0
    for i, b in enumerate(packets):
        link.m.write(b)
        if i % 20 == 0:  # keep streaming good hover setpoints at ~50 Hz
            link.setpoint(thrust=0.5)
            k += 1
            link.drain()
            time.sleep(max(0.0, t0 + k * 0.02 - time.time()))
    msgs = link.stream(1.0)
    assert s.alive()
    hb = [m for m in msgs if m.get_type() == "HEARTBEAT"][-1]
    assert main_mode(hb.custom_mode) == MAIN_OFFBOARD
    assert hb.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    pos = [m for m in msgs if m.get_type() == "LOCAL_POSITION_NED"][-1]
    assert abs(pos.z - start.z) < 0.2, (pos.z, start.z)
    st = [m for m in msgs if m.get_type() == "SYS_STATUS"][-1]
    # Kinds 0-4 and 7 are rejected as bad frames or wrong targets, 5-6 as bad values.
    assert st.errors_comm >= 0.95 * len(packets), st.errors_comm
    assert st.errors_count2 >= 0.95 * len(packets) * 2 / 8, st.errors_count2
    code, err = s.stop()
    assert code == 0, err
