"""The soak harness (examples/soak/soak.py) at a small scale: 8 vehicles over a lossy, late
radio, one vehicle's SITL killed and restarted mid-flight, the GCS port flooded. The swarm flies
on, the restarted vehicle is released and never armed again, memory stays flat."""
import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def test_a_short_soak_passes(tmp_path):
    out = tmp_path / "soak"
    cmd = [
        sys.executable, str(ROOT / "examples/soak/soak.py"),
        "--n", "8", "--minutes", "0.6", "--restart-at", "25", "--restart-down", "8",
        "--flood-hz", "3000", "--rss-growth", "0.25", "--out", str(out),
    ]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=400, env=os.environ)
    assert (out / "soak.json").exists(), p.stdout + p.stderr
    r = json.loads((out / "soak.json").read_text())
    assert r["failures"] == [], r
    assert p.returncode == 0, p.stdout + p.stderr
    # The flood arrived and was refused, not acted on.
    assert r["flood_sent"] > 100_000
    assert "sysid_not_allowed" in (out / "swarmctl.log").read_text()
    # The restarted vehicle was seen to go and was released; the others flew on.
    o = r["restarted_outcome"]
    assert o["rebooted"] or o["was_lost"], o
    assert o["landed"] and o["disarmed"], o
    assert r["missed_fraction"] < 0.01
