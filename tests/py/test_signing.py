"""MAVLink 2 signing and command authorization on swarmctl's GCS face, with pymavlink as the GCS:
swarm-sitl + `swarmctl run configs/missions-sitl.toml` (waits on the ground for the GCS) with
`[gcs] signing_key_file` or `[gcs] allowed_sysids` set.

Unsigned, wrongly signed and replayed NAV_TAKEOFFs must be ignored (no COMMAND_ACK, nothing
flies) and counted (swarmctl's NAMED_VALUE_FLOAT `unsigned`, `bad_sig`, `replayed`); a correctly
signed one is accepted and the swarm takes off.

Binaries: $SWARMCTL_BIN (default target/release/swarmctl), $SWARM_SITL_BIN.
"""
import os
import random
import re
import time

os.environ["MAVLINK20"] = "1"

from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402

from test_missions import Flight  # noqa: E402

SWARM, COMPID = 250, 191
TAKEOFF, LAND = 22, 21
ACCEPTED, IN_PROGRESS = 0, 5
EPOCH_2015 = 1420070400


def signing_timestamp():
    """Now, in the 10 µs units since 2015-01-01 that MAVLink signing uses."""
    return int((time.time() - EPOCH_2015) * 100_000)


def packer(key=None, sysid=255):
    """A pymavlink encoder of our own, unsigned or signed with `key` (link id 0)."""
    mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=190)
    if key is not None:
        mav.signing.secret_key = key
        mav.signing.sign_outgoing = True
        mav.signing.link_id = 0
        mav.signing.timestamp = signing_timestamp()
    return mav


def takeoff_frame(mav, height=3.0):
    return bytes(mav.command_long_encode(SWARM, COMPID, TAKEOFF, 0, 0, 0, 0, 0, 0, 0, height).pack(mav))


class Gcs(Flight):
    """swarm-sitl, `swarmctl run` on an edited missions config, and a pymavlink GCS."""

    def __init__(self, tmp, gcs_lines, key=None):
        super().__init__(tmp, gcs_lines)
        self.m = mavutil.mavlink_connection(f"udpin:127.0.0.1:{self.gcs_port}", source_system=255,
                                            source_component=190, dialect="common")
        if key is not None:
            # Sign what we send; accept only correctly signed frames (no unsigned callback).
            self.m.setup_signing(key, sign_outgoing=True, link_id=0)
        self.values = {}
        self.acks = []

    def pump(self, seconds):
        """Read for `seconds`: keep the newest NAMED_VALUE_FLOAT of swarmctl and every ack."""
        t_end = time.time() + seconds
        while time.time() < t_end:
            msg = self.m.recv_match(blocking=True, timeout=0.1)
            if msg is None or msg.get_srcSystem() != SWARM:
                continue
            if msg.get_type() == "NAMED_VALUE_FLOAT":
                self.values[msg.name] = msg.value
            elif msg.get_type() == "COMMAND_ACK":
                self.acks.append((msg.command, msg.result))

    def wait_value(self, name, at_least, timeout=10.0):
        t_end = time.time() + timeout
        while time.time() < t_end:
            if self.values.get(name, -1) >= at_least:
                return self.values[name]
            self.pump(0.2)
        raise AssertionError(f"{name} never reached {at_least}: {self.values} ({self.tail()})")

    def wait_ready(self, timeout=30.0):
        """swarmctl is up and its control loop runs (it publishes a loop time)."""
        self.wait_value("loop_ms", 1e-6, timeout)

    def final_ack(self, cmd, timeout):
        t_end = time.time() + timeout
        while time.time() < t_end:
            for c, r in self.acks:
                if c == cmd and r != IN_PROGRESS:
                    return r
            self.pump(0.2)
        raise AssertionError(f"no final COMMAND_ACK for {cmd}: {self.acks} ({self.tail()})")

    def tail(self):
        self.log.flush()
        return self.log_path.read_text()[-3000:]

    def heights(self):
        """{sysid: highest up (m) above its first sample} from the SITL's NED truth."""
        first, top = {}, {}
        for ln in self.truth.read_text().splitlines()[1:]:
            f = ln.split(",")
            i, up = int(f[1]), -float(f[4])
            first.setdefault(i, up)
            top[i] = max(top.get(i, up), up)
        return {i: top[i] - first[i] for i in top}


def write_key(tmp, key):
    p = tmp / "gcs.key"
    p.write_text(key.hex() + "\n")
    p.chmod(0o600)
    return p


def test_only_correctly_signed_fresh_commands_are_obeyed(tmp_path):
    rng = random.Random(7)
    key = bytes(rng.randrange(256) for _ in range(32))
    wrong = bytes(rng.randrange(256) for _ in range(32))
    g = Gcs(tmp_path, f'signing_key_file = "{write_key(tmp_path, key)}"\n', key)
    try:
        g.wait_ready()
        # Every frame of swarmctl that reached us passed pymavlink's signature check.
        hb = g.m.recv_match(type="HEARTBEAT", blocking=True, timeout=3)
        assert hb is not None and hb._signed, "swarmctl's heartbeat is not signed"
        g.wait_value("unsigned", 0)
        assert (g.values["unsigned"], g.values["bad_sig"], g.values["replayed"]) == (0, 0, 0)

        g.m.write(takeoff_frame(packer()))
        assert g.wait_value("unsigned", 1) == 1
        g.m.write(takeoff_frame(packer(wrong)))
        assert g.wait_value("bad_sig", 1) == 1
        g.pump(1.5)
        assert not [a for a in g.acks if a[0] == TAKEOFF], f"unsigned or forged take-off acked: {g.acks}"
        assert max(g.heights().values(), default=0.0) < 0.05, "something flew unsigned"

        msg = g.m.mav.command_long_encode(SWARM, COMPID, TAKEOFF, 0, 0, 0, 0, 0, 0, 0, 3.0)
        g.m.mav.send(msg)
        signed = bytes(msg.get_msgbuf())
        assert signed[2] & 0x01, "pymavlink did not sign"
        assert g.final_ack(TAKEOFF, 60) == ACCEPTED

        # The exact same bytes again: a replay.
        n_acks = len(g.acks)
        g.m.write(signed)
        assert g.wait_value("replayed", 1) == 1
        g.pump(1.5)
        assert len(g.acks) == n_acks, f"a replayed frame was answered: {g.acks[n_acks:]}"
        assert (g.values["unsigned"], g.values["bad_sig"]) == (1, 1)

        g.m.mav.command_long_send(SWARM, COMPID, LAND, 0, 0, 0, 0, 0, 0, 0, 0)
        assert g.final_ack(LAND, 120) == ACCEPTED
        assert g.finish() == 0
        heights = g.heights()
        assert sorted(heights) == [1, 2, 3] and min(heights.values()) > 2.5, heights
        log = re.sub(r"\x1b\[[0-9;]*m", "", g.log_path.read_text())  # tracing's colours
        assert "unsigned=1" in log and "bad_signature=1" in log and "replayed=1" in log, log[-3000:]
        assert key.hex() not in log, "the key was logged"
    finally:
        g.close()


def test_allowed_sysids_restrict_commands_but_not_reads(tmp_path):
    g = Gcs(tmp_path, "allowed_sysids = [255]\n")
    try:
        g.wait_ready()
        assert g.wait_value("sysid_deny", 0) == 0
        stranger = packer(sysid=200)
        g.m.write(takeoff_frame(stranger))
        assert g.wait_value("sysid_deny", 1) == 1
        # Reads stay open: a mission download from the stranger is answered (MISSION_COUNT).
        g.m.write(bytes(stranger.mission_request_list_encode(SWARM, 25, 0).pack(stranger)))
        count = g.m.recv_match(type="MISSION_COUNT", blocking=True, timeout=3)
        assert count is not None and count.get_srcSystem() == SWARM
        g.pump(1.5)
        assert not [a for a in g.acks if a[0] == TAKEOFF], f"a stranger's take-off was acked: {g.acks}"
        assert max(g.heights().values(), default=0.0) < 0.05
        assert g.values["sysid_deny"] == 1

        # sysid 255 may command.
        g.m.mav.command_long_send(SWARM, COMPID, TAKEOFF, 0, 0, 0, 0, 0, 0, 0, 2.0)
        assert g.final_ack(TAKEOFF, 60) == ACCEPTED
        g.m.mav.command_long_send(SWARM, COMPID, LAND, 0, 0, 0, 0, 0, 0, 0, 0)
        assert g.final_ack(LAND, 120) == ACCEPTED
        assert g.finish() == 0
    finally:
        g.close()
