"""A minimal fake PX4 vehicle with pymavlink: answers heartbeat, arming and mode commands, reports a
fixed, known state (position, level attitude, on the ground) and records every SET_ATTITUDE_TARGET
it receives. It does not fly: it exists to check, independently of swarm-sitl, what exactly
swarmctl sends for a known state (frames, signs, thrust normalization, target ids).
"""
import os
import threading
import time

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402

MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_PX4 = 2, 12
CUSTOM_MODE_ENABLED, SAFETY_ARMED = 1, 128
CMD_ARM, CMD_SET_MODE, CMD_LAND, CMD_SET_INTERVAL, CMD_REQUEST_MESSAGE = 400, 176, 21, 511, 512


class FakeVehicle:
    def __init__(self, sysid, position_ned, q_wxyz=(1.0, 0.0, 0.0, 0.0)):
        self.sysid = sysid
        self.m = mavutil.mavlink_connection(
            "udpin:127.0.0.1:0", source_system=sysid, source_component=1, dialect="common"
        )
        self.port = self.m.port.getsockname()[1]
        self.position_ned = position_ned
        self.q = list(q_wxyz)
        self.armed = False
        self.main_mode = 4  # AUTO
        self.sub_mode = 3  # LOITER
        self.setpoints = []  # (t, msg dict)
        self.commands = []  # (command, params)
        self.received = []  # message type names, in order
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
        self.m.mav.attitude_quaternion_send(ms, *self.q, 0.0, 0.0, 0.0)

    def _heartbeat(self):
        base = CUSTOM_MODE_ENABLED | (SAFETY_ARMED if self.armed else 0)
        custom = (self.main_mode << 16) | (self.sub_mode << 24)
        self.m.mav.heartbeat_send(MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_PX4, base, custom, 4)
        self.m.mav.extended_sys_state_send(0, 1)  # on the ground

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
            self.received.append(msg.get_type())
            t = msg.get_type()
            if t == "SET_ATTITUDE_TARGET":
                d = msg.to_dict()
                d["_src"] = (msg.get_srcSystem(), msg.get_srcComponent())
                self.setpoints.append((now - self.t0, d, self.armed, self.main_mode))
            elif t == "COMMAND_LONG" and msg.target_system == self.sysid:
                self.commands.append((msg.command, [msg.param1, msg.param2, msg.param3]))
                if msg.command == CMD_ARM:
                    self.armed = msg.param1 == 1.0
                elif msg.command == CMD_SET_MODE:
                    self.main_mode, self.sub_mode = int(msg.param2), int(msg.param3)
                elif msg.command == CMD_LAND:
                    self.main_mode, self.sub_mode = 4, 6
                    self.armed = False  # "lands" at once: it is on the ground
                self.m.mav.command_ack_send(msg.command, 0)
                self._heartbeat()
