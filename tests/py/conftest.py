"""pytest fixtures for swarm-sitl: start the built binary with --any-port, read its READY lines,
and talk to each vehicle with pymavlink (MAVLink 2).

Binary: $SWARM_SITL_BIN, default target/release/swarm-sitl (relative to the repository root).
"""
import os
import pathlib
import queue
import signal
import subprocess
import threading
import time

os.environ["MAVLINK20"] = "1"  # before pymavlink is imported: MAVLink 2 framing

import pytest  # noqa: E402
from pymavlink import mavutil  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parents[2]
BIN = os.environ.get("SWARM_SITL_BIN", str(ROOT / "target" / "release" / "swarm-sitl"))

MAIN_POSCTL, MAIN_AUTO, MAIN_OFFBOARD = 3, 4, 6
SUB_TAKEOFF, SUB_LOITER, SUB_LAND = 2, 3, 6
ATTITUDE_IGNORE = 128
ACCEPTED, TEMP_REJECTED, DENIED, UNSUPPORTED = 0, 1, 2, 3


def main_mode(custom_mode):
    return (custom_mode >> 16) & 0xFF


def sub_mode(custom_mode):
    return (custom_mode >> 24) & 0xFF


class Link:
    """One pymavlink connection to one vehicle."""

    def __init__(self, sysid, addr):
        self.sysid = sysid
        self.m = mavutil.mavlink_connection(
            f"udpout:{addr}", source_system=255, source_component=190, dialect="common"
        )
        self.hello()

    def hello(self):
        # Any valid frame makes the vehicle send to us (it answers its last peer).
        self.m.mav.heartbeat_send(6, 8, 0, 0, 0)

    def recv(self, types, timeout=2.0):
        return self.m.recv_match(type=types, blocking=True, timeout=timeout)

    def drain(self):
        out = []
        while True:
            msg = self.m.recv_match(blocking=False)
            if msg is None:
                return out
            out.append(msg)

    def heartbeat(self, timeout=2.0):
        return self.recv("HEARTBEAT", timeout)

    def command(self, cmd, *params, timeout=3.0, retry_s=1.0):
        """Send COMMAND_LONG and return its COMMAND_ACK result (None if none came in `timeout`).

        Like a ground station (MAVSDK, QGC), the command is sent again, with `confirmation`
        counting up, while no ACK has come for `retry_s`: on a loaded machine the answer can
        wait behind a backlog of telemetry, and a test must not fail on that.
        """
        p = list(params) + [0.0] * (7 - len(params))
        t0 = time.time()
        confirmation = 0
        sent_at = None
        while time.time() - t0 < timeout:
            if sent_at is None or time.time() - sent_at >= retry_s:
                self.m.mav.command_long_send(self.sysid, 1, cmd, confirmation, *p)
                confirmation = min(confirmation + 1, 255)
                sent_at = time.time()
            ack = self.recv("COMMAND_ACK", timeout=0.1)
            if ack is not None and ack.command == cmd:
                return ack.result
        return None

    def set_mode(self, main, sub=0):
        return self.command(176, 1, main, sub)

    def arm(self, on=True, force=False):
        return self.command(400, 1 if on else 0, 21196 if force else 0)

    def setpoint(self, rates=(0.0, 0.0, 0.0), thrust=0.5, target=None):
        self.m.mav.set_attitude_target_send(
            0, self.sysid if target is None else target, 1, ATTITUDE_IGNORE,
            [1.0, 0.0, 0.0, 0.0], rates[0], rates[1], rates[2], thrust,
        )

    def stream(self, seconds, rates=(0.0, 0.0, 0.0), thrust=0.5, hz=50.0):
        """Stream setpoints for `seconds`, returning every message received meanwhile."""
        out = []
        t0 = time.time()
        k = 0
        while True:
            now = time.time()
            if now - t0 >= seconds:
                break
            self.setpoint(rates, thrust)
            k += 1
            out.extend(self.drain())
            nxt = t0 + k / hz
            time.sleep(max(0.0, nxt - time.time()))
        out.extend(self.drain())
        return out

    def enter_offboard(self, thrust=0.5):
        self.stream(1.2, thrust=thrust)
        r = self.set_mode(MAIN_OFFBOARD)
        self.setpoint(thrust=thrust)
        return r


class Sitl:
    def __init__(self, args):
        cmd = [BIN, "--any-port"] + list(args)
        self.proc = subprocess.Popen(
            cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, bufsize=1
        )
        self.addrs = {}
        lines = queue.Queue()
        threading.Thread(target=lambda: [lines.put(x) for x in self.proc.stdout], daemon=True).start()
        deadline = time.time() + 10
        while True:
            try:
                line = lines.get(timeout=max(0.01, deadline - time.time())).strip()
            except queue.Empty:
                self.stop()
                raise RuntimeError("swarm-sitl did not print READY all")
            if line == "READY all":
                break
            if line.startswith("READY sysid="):
                parts = dict(kv.split("=", 1) for kv in line.split()[1:])
                self.addrs[int(parts["sysid"])] = parts["addr"]

    def link(self, sysid=None):
        if sysid is None:
            sysid = min(self.addrs)
        return Link(sysid, self.addrs[sysid])

    def alive(self):
        return self.proc.poll() is None

    def stop(self):
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        err = self.proc.stderr.read() if self.proc.stderr else ""
        return self.proc.returncode, err


@pytest.fixture
def sitl():
    started = []

    def start(*args):
        s = Sitl(args)
        started.append(s)
        return s

    yield start
    for s in started:
        s.stop()
