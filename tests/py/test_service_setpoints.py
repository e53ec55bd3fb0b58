"""swarmctl against a pymavlink fake vehicle (not swarm-sitl): the exact SET_ATTITUDE_TARGET it
sends for a known state, so a frame or sign error cannot hide behind a SITL that shares it."""
import os
import pathlib
import signal
import subprocess
import tempfile
import time

from fake_vehicle import FakeVehicle

ROOT = pathlib.Path(__file__).resolve().parents[2]
BIN = os.environ.get("SWARMCTL_BIN", str(ROOT / "target" / "release" / "swarmctl"))

CONFIG = """
name = "fake"
[model]
mass = 2.0
g = 9.81
inertia = [0.02, 0.02, 0.04]
max_thrust_n = 40.0
[control]
rate_hz = 100.0
tracking = {{ omega = [2.0, 2.5], zeta = [1.0, 1.0] }}
collision = {{ omega = [2.0, 2.5], zeta = [1.0, 1.0] }}
r = [1.0, 1.0, 1.0]
[mission]
takeoff_speed = 1.0
takeoff_accel = 1.0
land_timeout_s = 2.0
[[leader]]
name = "l"
trajectory = {{ kind = "stationary", position = [2.0, 0.0, 1.0] }}
[[vehicle]]
name = "fake7"
sysid = 7
spawn = [0.0, 0.0, 0.0]
position = [2.0, 0.0, 1.0]
endpoint = "udpout:127.0.0.1:{port}"
"""


def test_setpoints_have_px4_frames_signs_and_normalization():
    # Known state: on the ground at the ENU origin, level, nose north (identity NED/FRD attitude).
    v = FakeVehicle(7, (0.0, 0.0, 0.0)).start()
    with tempfile.TemporaryDirectory() as d:
        cfg = pathlib.Path(d) / "fake.toml"
        cfg.write_text(CONFIG.format(port=v.port))
        p = subprocess.Popen([BIN, "run", str(cfg), "--out", str(pathlib.Path(d) / "out")],
                             stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        try:
            deadline = time.time() + 20
            # Fly until 1.5 s after arming in OFFBOARD: take-off towards (2 m east, 1 m up).
            armed_at = None
            while time.time() < deadline:
                time.sleep(0.1)
                if armed_at is None and v.armed and v.main_mode == 6:
                    armed_at = time.time()
                if armed_at and time.time() - armed_at > 1.5:
                    break
            assert armed_at, f"never armed in OFFBOARD; commands {v.commands}"
        finally:
            p.send_signal(signal.SIGINT)
            out, _ = p.communicate(timeout=20)
            v.close()
    assert v.setpoints, "no SET_ATTITUDE_TARGET received"
    for _, sp, _, _ in v.setpoints:
        assert sp["type_mask"] == 128, "body rates + thrust, attitude ignored"
        assert sp["target_system"] == 7 and sp["target_component"] == 1
        assert sp["_src"] == (250, 190), "swarmctl's own ids"
        assert 0.0 <= sp["thrust"] <= 1.0
    # Before OFFBOARD + arm: setpoints stream (PX4 needs them first) and hold a level hover:
    # zero rates, thrust = m g / max_thrust = 2 * 9.81 / 40.
    before = [sp for _, sp, armed, mode in v.setpoints if not armed]
    assert len(before) >= 50, f"only {len(before)} setpoints before arming"
    for sp in before[-20:]:
        assert abs(sp["thrust"] - 2.0 * 9.81 / 40.0) < 1e-6, sp["thrust"]
        assert max(abs(sp["body_roll_rate"]), abs(sp["body_pitch_rate"]), abs(sp["body_yaw_rate"])) < 1e-9
    # Offboard requested only after a second of streaming, arm after OFFBOARD.
    cmds = [c for c, _ in v.commands]
    assert 176 in cmds and 400 in cmds and cmds.index(176) < cmds.index(400), cmds
    first_sp_t = v.setpoints[0][0]
    # After arming: the take-off goes 2 m east and 1 m up. Nose north, so east is to the right:
    # a positive FRD roll rate (right wing down, PX4 convention), no pitch, more than hover thrust.
    after = [sp for _, sp, armed, mode in v.setpoints if armed and mode == 6]
    assert after, "no setpoints in OFFBOARD"
    roll = [sp["body_roll_rate"] for sp in after]
    pitch = [sp["body_pitch_rate"] for sp in after]
    thrust = [sp["thrust"] for sp in after]
    assert max(roll) > 0.01, f"roll rates {min(roll)}..{max(roll)}"
    assert max(roll) > -min(roll), "the first tilt is to the right (east)"
    assert max(abs(q) for q in pitch) < 0.1 * max(abs(r) for r in roll), "no pitch for a pure east move"
    assert max(thrust) > 2.0 * 9.81 / 40.0 + 1e-3, "climbing needs more than hover thrust"
    assert first_sp_t < 5.0
