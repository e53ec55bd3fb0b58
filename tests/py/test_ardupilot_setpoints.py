"""swarmctl against a pymavlink fake ArduCopter (not swarm-sitl's face): it sets GUID_OPTIONS bit 3
before anything else, takes control with GUIDED (mode 4), and sends SET_ATTITUDE_TARGET with body
rates (attitude ignored) and thrust as normalised thrust; it lands with the LAND mode; a vehicle
that will not take the bit is refused before it is armed."""
import os
import pathlib
import signal
import subprocess
import tempfile
import time

from fake_arducopter import CMD_LAND, GUIDED, LAND, FakeArduCopter

ROOT = pathlib.Path(__file__).resolve().parents[2]
BIN = os.environ.get("SWARMCTL_BIN", str(ROOT / "target" / "release" / "swarmctl"))

# Hover thrust m g / max_thrust = 2 * 9.81 / 60 = 0.327: far from the 0.5 that would mean "hold
# altitude" were the field a climb rate.
HOVER = 2.0 * 9.81 / 60.0

CONFIG = """
name = "fake-arducopter"
[model]
mass = 2.0
g = 9.81
inertia = [0.02, 0.02, 0.04]
max_thrust_n = 60.0
[control]
rate_hz = 100.0
tracking = {{ omega = [2.0, 2.5], zeta = [1.0, 1.0] }}
collision = {{ omega = [2.0, 2.5], zeta = [1.0, 1.0] }}
r = [1.0, 1.0, 1.0]
[mission]
takeoff_speed = 1.0
takeoff_accel = 1.0
land_timeout_s = 2.0
[link]
heartbeat_timeout_s = 2.0
[[leader]]
name = "l"
trajectory = {{ kind = "stationary", position = [2.0, 0.0, 1.0] }}
[[vehicle]]
name = "copter5"
sysid = 5
spawn = [0.0, 0.0, 0.0]
position = [2.0, 0.0, 1.0]
endpoint = "udpout:127.0.0.1:{port}"
autopilot = "{autopilot}"
"""


def run_swarmctl(v, autopilot, until, timeout=20.0):
    """`swarmctl run` against `v` until `until()` holds (or it exits); then SIGINT. Returns
    (exit code, output)."""
    with tempfile.TemporaryDirectory() as d:
        cfg = pathlib.Path(d) / "fake.toml"
        cfg.write_text(CONFIG.format(port=v.port, autopilot=autopilot))
        p = subprocess.Popen([BIN, "run", str(cfg), "--out", str(pathlib.Path(d) / "out")],
                             stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        try:
            deadline = time.time() + timeout
            while time.time() < deadline and p.poll() is None and not until():
                time.sleep(0.1)
        finally:
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
            out, _ = p.communicate(timeout=20)
    return p.returncode, out


def test_guided_guid_options_and_thrust_setpoints():
    v = FakeArduCopter(5, (0.0, 0.0, 0.0)).start()
    armed_at = []

    def flown_a_while():
        if not armed_at and v.armed and v.mode == GUIDED:
            armed_at.append(time.time())
        return armed_at and time.time() - armed_at[0] > 1.5

    try:
        code, out = run_swarmctl(v, "ardupilot", flown_a_while)
    finally:
        v.close()
    assert armed_at, f"never armed in GUIDED; events {v.events}\n{out}"
    # GUID_OPTIONS bit 3 first, then GUIDED, then arming; SIGINT lands it with LAND.
    assert v.param_sets == [("GUID_OPTIONS", 8.0)], v.param_sets
    kinds = [e[0] for e in v.events]
    assert v.events[0] == ("param", "GUID_OPTIONS", 8), v.events
    assert ("mode", GUIDED) in v.events and ("arm", True) in v.events, v.events
    assert v.events.index(("mode", GUIDED)) < v.events.index(("arm", True)), v.events
    assert ("mode", LAND) in v.events, f"landed with the LAND mode: {v.events}\n{out}"
    assert kinds.index("param") < kinds.index("mode")
    mode_cmds = [p for c, p in v.commands if c == 176]
    assert [1.0, 4.0] == mode_cmds[0][:2], "DO_SET_MODE: custom-mode flag, GUIDED = 4"
    assert all(c != CMD_LAND for c, _ in v.commands), "no NAV_LAND for an ArduCopter"
    # The setpoints: body rates + thrust (attitude ignored, type_mask bit 7 only), our ids.
    assert v.setpoints, "no SET_ATTITUDE_TARGET received"
    for _, sp, _, _, _ in v.setpoints:
        assert sp["type_mask"] == 128, sp["type_mask"]
        assert sp["target_system"] == 5 and sp["target_component"] == 1
        assert sp["_src"] == (250, 190)
        assert 0.0 <= sp["thrust"] <= 1.0
    # Every setpoint flown in GUIDED was sent after GUID_OPTIONS had bit 3.
    flown = [(sp, opts) for _, sp, armed, mode, opts in v.setpoints if armed and mode == GUIDED]
    assert flown, "no setpoints while armed in GUIDED"
    assert all(opts & 8 for _, opts in flown)
    # Thrust is thrust: the level hover before arming is exactly m g / max thrust (not 0.5), and
    # the climb asks a little more, within a plausible range of it.
    before = [sp["thrust"] for _, sp, armed, _, _ in v.setpoints if not armed]
    assert len(before) >= 20, len(before)
    for th in before[-10:]:
        assert abs(th - HOVER) < 1e-6, th
    thrust = [sp["thrust"] for sp, _ in flown]
    assert max(thrust) > HOVER + 1e-3, "climbing needs more than hover thrust"
    assert 0.5 * HOVER < min(thrust) and max(thrust) < 2.0 * HOVER, (min(thrust), max(thrust))


def test_a_vehicle_that_keeps_guid_options_clear_is_refused_before_arming():
    v = FakeArduCopter(5, (0.0, 0.0, 0.0), guid_options=1, keep_guid_options=True).start()
    try:
        code, out = run_swarmctl(v, "auto", lambda: False)
    finally:
        v.close()
    assert code == 2, f"exit {code}\n{out}"
    assert "GUID_OPTIONS" in out and "copter5" in out, out
    # Bit 3 added to what was there (1 | 8), never armed, no mode changed.
    assert v.param_sets == [("GUID_OPTIONS", 9.0)], v.param_sets
    assert not any(e[0] in ("arm", "mode") for e in v.events), v.events


def test_guid_options_with_bit_3_already_set_is_only_read():
    v = FakeArduCopter(5, (0.0, 0.0, 0.0), guid_options=8 | 1).start()
    try:
        code, out = run_swarmctl(v, "auto", lambda: v.armed and v.mode == GUIDED)
    finally:
        v.close()
    assert v.param_sets == [], f"nothing to write: {v.param_sets}"
    assert v.guid_options == 9
    assert ("mode", GUIDED) in v.events and ("arm", True) in v.events, f"{v.events}\n{out}"
