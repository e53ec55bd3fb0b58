"""Operator signals against `swarmctl demo`: SIGTERM mid-swap lands the swarm (rc 1, outputs
written, the SITL's ground truth shows every vehicle down and disarmed), a second signal exits at
once, and the swarm-sitl child never outlives swarmctl.

Binaries: $SWARMCTL_BIN (default target/release/swarmctl) and $SWARM_SITL_BIN (conftest.py).
"""
import csv
import json
import os
import pathlib
import queue
import signal
import subprocess
import sys
import threading
import time

import pytest
from conftest import BIN as SITL_BIN, ROOT

# The checks read /proc, and the SIGKILL case relies on PR_SET_PDEATHSIG.
pytestmark = pytest.mark.skipif(sys.platform != "linux", reason="Linux only (/proc)")

SWARMCTL = os.environ.get("SWARMCTL_BIN", str(ROOT / "target" / "release" / "swarmctl"))
CONFIG = ROOT / "configs" / "swap8-sitl.toml"


class Demo:
    """`swarmctl demo` as a child, its stderr log read line by line on a thread."""

    def __init__(self, out):
        self.out = pathlib.Path(out)
        env = dict(os.environ, NO_COLOR="1", RUST_LOG="info", SWARM_SITL_BIN=SITL_BIN)
        self.proc = subprocess.Popen(
            [SWARMCTL, "demo", "--config", str(CONFIG), "--out", str(self.out)],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, cwd=ROOT,
        )
        self.log = []
        self.lines = queue.Queue()
        threading.Thread(target=self._read, daemon=True).start()
        self.stdout = ""
        threading.Thread(target=self._read_stdout, daemon=True).start()

    def _read(self):
        for line in self.proc.stderr:
            self.log.append(line)
            self.lines.put(line)

    def _read_stdout(self):
        self.stdout = self.proc.stdout.read()

    def wait_log(self, text, timeout):
        deadline = time.time() + timeout
        while time.time() < deadline:
            try:
                line = self.lines.get(timeout=0.2)
            except queue.Empty:
                assert self.proc.poll() is None, f"swarmctl exited early:\n{''.join(self.log)}"
                continue
            if text in line:
                return line
        raise AssertionError(f"no `{text}` within {timeout} s:\n{''.join(self.log)}")

    def sitl_pids(self):
        """swarm-sitl processes writing this demo's truth file (running or zombie)."""
        mark = str(self.out / "truth.csv")
        pids = []
        for d in pathlib.Path("/proc").iterdir():
            if not d.name.isdigit():
                continue
            try:
                cmd = (d / "cmdline").read_bytes().split(b"\0")
            except OSError:
                continue
            args = [c.decode(errors="replace") for c in cmd]
            if args and args[0].endswith("swarm-sitl") and mark in args:
                pids.append(int(d.name))
        return pids

    def kill(self):
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()


def alive(pid):
    """Running (not gone, not a zombie waiting for a reaper)."""
    try:
        stat = pathlib.Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


def assert_no_sitl_left(demo, pids, within=5.0):
    deadline = time.time() + within
    while time.time() < deadline and any(alive(p) for p in pids + demo.sitl_pids()):
        time.sleep(0.1)
    left = [p for p in pids + demo.sitl_pids() if alive(p)]
    assert not left, f"swarm-sitl still running: {left}"


def final_truth(path):
    """Each sysid's last ground-truth row."""
    last = {}
    with open(path) as f:
        for row in csv.DictReader(f):
            last[int(row["sysid"])] = row
    return last


def test_sigterm_mid_swap_lands_every_vehicle_and_exits_1(tmp_path):
    demo = Demo(tmp_path / "demo")
    try:
        demo.wait_log("leaders start", 40)
        pids = demo.sitl_pids()
        assert len(pids) == 1, pids
        time.sleep(2.0)  # the vehicles are crossing
        demo.proc.send_signal(signal.SIGTERM)
        rc = demo.proc.wait(timeout=60)
    finally:
        demo.kill()
    log = "".join(demo.log)
    assert rc == 1, log
    assert "SIGTERM" in log, log
    assert "interrupted: landing every flying vehicle" in log, log
    assert_no_sitl_left(demo, pids)

    out = demo.out
    for name in ("summary.json", "truth_summary.json", "truth.csv", "timeseries.csv",
                 "flight.tlog"):
        assert (out / name).is_file(), name
    summary = json.loads((out / "truth_summary.json").read_text())
    assert summary["interrupted"] is True
    assert summary["success"] is False
    assert len(summary["outcomes"]) == 8
    for o in summary["outcomes"]:
        assert o["landed"] and o["disarmed"] and not o["was_lost"], o

    # The SITL's own record: every vehicle ended on the ground (NED z = 0), disarmed, after
    # having flown (the signal came mid-swap, well above the ground).
    last = final_truth(out / "truth.csv")
    assert sorted(last) == list(range(1, 9))
    for sysid, row in last.items():
        assert row["armed"] == "0", row
        assert abs(float(row["z"])) < 0.05, row
        assert summary["truth"]["max_height_m"][f"drone{sysid}"] > 4.0


def test_a_second_sigterm_while_landing_exits_at_once_and_kills_the_sitl(tmp_path):
    demo = Demo(tmp_path / "demo")
    try:
        demo.wait_log("take-off", 40)
        pids = demo.sitl_pids()
        assert len(pids) == 1, pids
        time.sleep(1.0)  # climbing
        demo.proc.send_signal(signal.SIGTERM)
        demo.wait_log("interrupted: landing every flying vehicle", 10)
        demo.proc.send_signal(signal.SIGTERM)
        rc = demo.proc.wait(timeout=10)
    finally:
        demo.kill()
    log = "".join(demo.log)
    assert rc == 143, log  # a completed landing would exit 1
    assert "second signal" in log, log
    assert_no_sitl_left(demo, pids)
    assert not (demo.out / "summary.json").exists()


def test_sighup_during_start_up_ends_it_with_rc_1_and_stops_the_sitl(tmp_path):
    demo = Demo(tmp_path / "demo")
    try:
        demo.wait_log("first autopilot heartbeat", 20)
        pids = demo.sitl_pids()
        assert len(pids) == 1, pids
        demo.proc.send_signal(signal.SIGHUP)
        rc = demo.proc.wait(timeout=30)
    finally:
        demo.kill()
    log = "".join(demo.log)
    assert rc == 1, log
    assert "SIGHUP" in log, log
    # Either the start-up was cut short, or (had the links come up first) the loop aborted the
    # bring-up; both are "interrupted", neither is a flight.
    assert "interrupted" in log, log
    assert_no_sitl_left(demo, pids)


def test_sigkill_of_swarmctl_takes_the_sitl_with_it(tmp_path):
    """Linux only: PR_SET_PDEATHSIG; elsewhere a SIGKILLed swarmctl leaves its child running."""
    demo = Demo(tmp_path / "demo")
    try:
        demo.wait_log("take-off", 40)
        pids = demo.sitl_pids()
        assert len(pids) == 1, pids
        demo.proc.kill()
        assert demo.proc.wait(timeout=10) == -signal.SIGKILL
    finally:
        demo.kill()
    assert_no_sitl_left(demo, pids)
