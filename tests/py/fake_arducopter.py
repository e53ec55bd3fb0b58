"""A minimal fake ArduCopter with pymavlink, patterned on fake_vehicle.py: heartbeat with autopilot
MAV_AUTOPILOT_ARDUPILOTMEGA and Copter mode numbers in custom_mode, DO_SET_MODE / SET_MODE with
the mode number, arming, the parameter protocol for GUID_OPTIONS, and a fixed, known state (on
the ground, level). It records every command, parameter write and SET_ATTITUDE_TARGET, so a test
can check what swarmctl sends an ArduPilot vehicle independently of swarm-sitl's face.
"""
import os
import threading
import time

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402

MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_ARDUPILOTMEGA = 2, 3
CUSTOM_MODE_ENABLED, SAFETY_ARMED = 1, 128
CMD_ARM, CMD_SET_MODE, CMD_LAND = 400, 176, 21
STABILIZE, GUIDED, LAND = 0, 4, 9
PARAM_TYPE_INT32 = 6


class FakeArduCopter:
    def __init__(self, sysid, position_ned, guid_options=0, keep_guid_options=False):
        self.sysid = sysid
        self.m = mavutil.mavlink_connection(
            "udpin:127.0.0.1:0", source_system=sysid, source_component=1, dialect="common"
        )
        self.port = self.m.port.getsockname()[1]
        self.position_ned = position_ned
        self.armed = False
        self.mode = STABILIZE
        self.guid_options = guid_options
        # An autopilot that does not take the new value (a locked parameter, another firmware).
        self.keep_guid_options = keep_guid_options
        self.setpoints = []  # (t, msg dict, armed, mode, guid_options)
        self.commands = []  # (command, params)
        self.param_sets = []  # (name, value)
        self.events = []  # ("param", name, value) | ("mode", n) | ("arm", on), in order
        self.stop = threading.Event()
        self.t0 = time.time()
        self.thread = threading.Thread(target=self._loop, daemon=True)

    def start(self):
        self.thread.start()
        return self

    def close(self):
        self.stop.set()
        self.thread.join(timeout=2)
        self.m.close()

    def _send_state(self, now):
        ms = int((now - self.t0) * 1000) & 0xFFFFFFFF
        x, y, z = self.position_ned
        self.m.mav.local_position_ned_send(ms, x, y, z, 0.0, 0.0, 0.0)
        self.m.mav.attitude_quaternion_send(ms, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)

    def _heartbeat(self):
        base = CUSTOM_MODE_ENABLED | (SAFETY_ARMED if self.armed else 0)
        self.m.mav.heartbeat_send(MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_ARDUPILOTMEGA, base, self.mode, 3)
        self.m.mav.extended_sys_state_send(0, 1)  # on the ground

    def _param_value(self):
        self.m.mav.param_value_send(b"GUID_OPTIONS", float(self.guid_options), PARAM_TYPE_INT32, 1, 0)

    def _set_mode(self, n):
        self.mode = n
        self.events.append(("mode", n))
        if n == LAND:
            self.armed = False  # "lands" at once: it is on the ground, and LAND disarms

    def _command(self, msg):
        self.commands.append((msg.command, [msg.param1, msg.param2, msg.param3]))
        if msg.command == CMD_ARM:
            self.armed = msg.param1 == 1.0
            self.events.append(("arm", self.armed))
        elif msg.command == CMD_SET_MODE:
            self._set_mode(int(msg.param2))
        self.m.mav.command_ack_send(msg.command, 0)
        self._heartbeat()

    def _handle(self, msg, now):
        t = msg.get_type()
        if t == "SET_ATTITUDE_TARGET":
            d = msg.to_dict()
            d["_src"] = (msg.get_srcSystem(), msg.get_srcComponent())
            self.setpoints.append((now - self.t0, d, self.armed, self.mode, self.guid_options))
        elif t == "COMMAND_LONG" and msg.target_system == self.sysid:
            self._command(msg)
        elif t == "SET_MODE" and msg.target_system == self.sysid:
            self._set_mode(msg.custom_mode)
            self.m.mav.command_ack_send(CMD_SET_MODE, 0)
            self._heartbeat()
        elif t == "PARAM_REQUEST_READ" and msg.target_system == self.sysid:
            if msg.param_id == "GUID_OPTIONS":
                self._param_value()
        elif t == "PARAM_SET" and msg.target_system == self.sysid:
            self.param_sets.append((msg.param_id, msg.param_value))
            if msg.param_id == "GUID_OPTIONS":
                if not self.keep_guid_options:
                    self.guid_options = int(round(msg.param_value))
                self.events.append(("param", msg.param_id, self.guid_options))
                self._param_value()

    def _loop(self):
        last_state, last_hb = 0.0, 0.0
        while not self.stop.is_set():
            now = time.time()
            peer = getattr(self.m, "clients", None) or getattr(self.m, "last_address", None)
            if peer:
                if now - last_hb > 0.5:
                    last_hb = now
                    self._heartbeat()
                if now - last_state > 0.02:
                    last_state = now
                    self._send_state(now)
            msg = self.m.recv_match(blocking=True, timeout=0.01)
            if msg is None or msg.get_type() == "BAD_DATA":
                continue
            self._handle(msg, now)
