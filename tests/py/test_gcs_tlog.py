"""The GCS link's traffic in `gcs.tlog`, both directions: a scripted flight (swarm-sitl +
`swarmctl run` + examples/missions/takeoff_hover_land.py as the ground station), then the tlog read
back with pymavlink's mavutil, as MAVProxy or MAVExplorer would replay it.
"""
import os
from collections import Counter

os.environ["MAVLINK20"] = "1"

from pymavlink import mavutil  # noqa: E402

from test_missions import flight  # noqa: E402,F401  (the fixture)

OWN_SYSID = 250  # [link] own_sysid default
SWARM_COMPID = 191  # [gcs] compid default
LEADER_COMPID = 25  # [gcs] leader_compid_base default: leader 0 (MAV_COMP_ID_USER1)
GCS_SYSID = 255  # the example scripts' source_system


def read_tlog(path, ordered=True):
    log = mavutil.mavlink_connection(str(path), dialect="common")
    seen = Counter()
    texts = []
    t_prev = 0.0
    while True:
        m = log.recv_match()
        if m is None:
            break
        if m.get_type() == "BAD_DATA":
            raise AssertionError(f"{path}: bad data in the tlog: {m}")
        # Timestamps are the tlog's own (µs since the epoch), in order: the GCS link is one task
        # (the vehicles' tlog is written by one task per link, whose stamps may interleave).
        if ordered:
            assert m._timestamp >= t_prev - 1e-6, f"{path}: tlog timestamps go back"
        t_prev = m._timestamp
        seen[(m.get_srcSystem(), m.get_srcComponent(), m.get_type())] += 1
        if m.get_type() == "STATUSTEXT":
            texts.append(m.text)
    return seen, texts


def test_the_gcs_link_is_in_its_own_tlog_both_directions(flight):  # noqa: F811
    f = flight()
    r = f.script("takeoff_hover_land.py", "--height", "3", "--hover", "2")
    assert r.returncode == 0, r.stdout + r.stderr
    assert f.finish() == 0
    out = f.tmp / "out"
    seen, texts = read_tlog(out / "gcs.tlog")
    own = {(t) for (s, c, t) in seen if s == OWN_SYSID and c == SWARM_COMPID}
    # swarmctl → GCS: its heartbeat, status values, texts and the acks of the commands.
    assert {"HEARTBEAT", "NAMED_VALUE_FLOAT", "STATUSTEXT", "COMMAND_ACK"} <= own, own
    assert any(t.startswith("swarm: ") for t in texts), texts
    # The leaders' components: heartbeat and reference position.
    lead = {t for (s, c, t) in seen if s == OWN_SYSID and c == LEADER_COMPID}
    assert {"HEARTBEAT", "LOCAL_POSITION_NED"} <= lead, lead
    # GCS → swarmctl: the script's commands (take-off, land), as many as swarmctl acked.
    assert seen[(GCS_SYSID, 190, "COMMAND_LONG")] >= 2, seen
    # The vehicles relayed to the GCS, with their own sysids.
    for sysid in (1, 2, 3):
        assert seen[(sysid, 1, "HEARTBEAT")] > 0, f"no relayed heartbeat of vehicle {sysid}"
        assert seen[(sysid, 1, "LOCAL_POSITION_NED")] > 0, sysid
    # The vehicles' own tlog does not carry the GCS link's traffic.
    vseen, _ = read_tlog(out / "flight.tlog", ordered=False)
    assert not any(s == GCS_SYSID for (s, _, _) in vseen)
    assert not any(c == LEADER_COMPID for (s, c, _) in vseen if s == OWN_SYSID)
