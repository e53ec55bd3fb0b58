"""The cluster sweep (examples/cluster/ray_sweep.py) on a local Ray cluster of 2 CPUs: a 40-seed
sweep of configs/swap8-safe.toml in 4 shards gives, seed by seed, the sweep.json and histograms
of `swarmctl sweep ... --seeds 40` run locally, even when the Ray worker running one shard is
killed mid-run (Ray retries that shard).

Binary: $SWARMCTL_BIN, default target/release/swarmctl.
"""
import json
import os
import pathlib
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parents[2]
SWARMCTL = os.environ.get("SWARMCTL_BIN", str(ROOT / "target" / "release" / "swarmctl"))
DRIVER = ROOT / "examples" / "cluster" / "ray_sweep.py"
CONFIG = "configs/swap8-safe.toml"
SEEDS, SHARDS, KILLED = 40, 4, 2

# Shipped to the workers as their swarmctl: runs the real one, except on the first attempt of
# shard KILLED, where it starts the real one, waits until its sweep has begun (its "sweep: N
# runs" line), notes whether the shard's sweep.json is already written, and SIGKILLs the Ray
# worker that runs the task (its parent) while swarmctl is flying.
KILLER = """#!/bin/sh
real={real}
marker={marker}
case " $* " in
*" --shard {killed}/{shards} "*)
    if mkdir "$marker" 2>/dev/null; then
        "$real" "$@" >/dev/null 2>"$marker/stderr" &
        i=0
        until grep -q '^sweep: ' "$marker/stderr" || [ "$i" -ge 3000 ]; do
            sleep 0.01; i=$((i + 1))
        done
        if [ -e out/sweep.json ]; then echo yes; else echo no; fi >"$marker/written_before_kill"
        echo "$PPID" >"$marker/worker_pid"
        kill -9 "$PPID"
        wait
        exit 2
    fi
    ;;
esac
exec "$real" "$@"
"""


def sweep_json(d):
    return json.loads((d / "sweep.json").read_text())


def test_ray_sweep_in_4_shards_with_a_killed_worker_equals_the_local_sweep(tmp_path):
    local = tmp_path / "local"
    rc_local = subprocess.run(
        [SWARMCTL, "sweep", CONFIG, "--seeds", str(SEEDS), "--out", str(local)],
        cwd=ROOT, capture_output=True, text=True,
    ).returncode
    assert rc_local == 0, "swap8-safe's sweep passes"

    marker = tmp_path / "killed"
    killer = tmp_path / "swarmctl-killer"
    killer.write_text(KILLER.format(real=SWARMCTL, marker=marker, killed=KILLED, shards=SHARDS))
    killer.chmod(0o755)
    out = tmp_path / "cluster"
    # The killer script execs the real binary, whose SHA-256 the shards record.
    p = subprocess.run(
        [sys.executable, str(DRIVER), CONFIG, "--seeds", str(SEEDS), "--shards", str(SHARDS),
         "--binary", str(killer), "--num-cpus", "2",
         "--max-retries", "2", "--out", str(out)],
        cwd=ROOT, capture_output=True, text=True, timeout=600,
    )
    print(p.stdout, p.stderr[-3000:])
    assert p.returncode == 0, p.stderr[-3000:]

    # The worker was killed while swarmctl flew, and Ray ran the shard again.
    assert (marker / "worker_pid").exists(), "the first attempt of the shard was not killed"
    print("shard sweep.json written before the kill:",
          (marker / "written_before_kill").read_text().strip())
    record = json.loads((out / "cluster.json").read_text())
    attempts = {r["shard"]: r["attempt"] for r in record["shards"]}
    assert sorted(attempts) == list(range(1, SHARDS + 1))
    assert attempts[KILLED] == 2, attempts
    assert record["retried"] == 1, record
    assert f"shard {KILLED}/{SHARDS} done" in p.stdout and "(attempt 2)" in p.stdout

    # Seed by seed, the local sweep's outputs.
    a, b = sweep_json(local), sweep_json(out)
    assert [r["seed"] for r in b["runs"]] == list(range(SEEDS))
    for ra, rb in zip(a["runs"], b["runs"]):
        assert ra == rb, f"seed {ra['seed']}"
    assert a["summary"] == b["summary"]
    pa, pb = a.pop("provenance"), b.pop("provenance")
    assert (pa["merged_shards"], pb["merged_shards"]) == (0, SHARDS)
    assert {k for k in pa if pa[k] != pb[k]} == {"merged_shards"}
    assert a == b
    for png in ("closest_hist.png", "tilt_hist.png"):
        assert (local / png).read_bytes() == (out / png).read_bytes(), png
