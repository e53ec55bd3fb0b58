#!/usr/bin/env python3
"""`swarmctl sweep` on a Ray cluster: one Ray task per shard, merged by `swarmctl sweep-merge`.

Each task runs `swarmctl sweep CONFIG --seeds N --offset M --shard K/S` on a worker and hands
the shard's outputs (sweep.json and the two histograms) back through Ray's object store; the
driver writes them under OUT/shards/ and merges them into OUT/sweep.json, which is the file the
same sweep flown in one piece writes (docs/cluster.md). A task whose worker dies (killed, out of
memory, node lost) is retried by Ray (`--max-retries`); so is one whose swarmctl exits on an
error (exit 2 or a signal), while exit 1 (a run failed its verdict) is a result, not a failure.

The config's bytes are shipped to the workers; so is the binary with `--binary PATH`, otherwise
the workers run the `swarmctl` on their PATH. OUT/cluster.json records, per shard, the attempt
that delivered it, the node and the time it took.

    one machine:   python examples/cluster/ray_sweep.py configs/swap8-safe.toml --seeds 40 \\
                       --shards 4 --binary target/release/swarmctl --out runs/cluster
    a cluster:     ... --address auto   (on a node of a cluster started with `ray start`)
"""
import argparse
import ctypes
import hashlib
import json
import os
import pathlib
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time

import ray

OUTPUTS = ("sweep.json", "closest_hist.png", "tilt_hist.png")


def parse_args(argv):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("config", help="scenario file (configs/*.toml)")
    p.add_argument("--seeds", type=int, default=20, help="runs of the whole sweep (seeds 0..N-1)")
    p.add_argument("--offset", type=float, default=0.3, help="start offset per axis (m)")
    p.add_argument("--shards", type=int, default=4, help="number of shards (Ray tasks)")
    p.add_argument("--out", default="runs/cluster", help="output folder")
    p.add_argument(
        "--binary",
        help="swarmctl to ship to the workers and merge with (default: swarmctl on PATH)",
    )
    p.add_argument(
        "--address",
        help="Ray cluster to join (`auto`, or HEAD:6379); default: start a local one",
    )
    p.add_argument("--num-cpus", type=int, help="CPUs of the local cluster (without --address)")
    p.add_argument("--cpus-per-shard", type=int, default=1, help="CPUs each shard task takes")
    p.add_argument("--max-retries", type=int, default=3, help="retries of a failed shard")
    a = p.parse_args(argv)
    if a.seeds < 1 or a.shards < 1 or a.shards > a.seeds:
        p.error(f"need 1 <= --shards <= --seeds, got {a.shards} shards of {a.seeds} seeds")
    if a.cpus_per_shard < 1 or a.max_retries < 0:
        p.error("--cpus-per-shard must be >= 1 and --max-retries >= 0")
    return a


@ray.remote
class Attempts:
    """Counts the attempts of each shard (an actor outlives the workers that die)."""

    def __init__(self):
        self.n = {}

    def start(self, shard):
        self.n[shard] = self.n.get(shard, 0) + 1
        return self.n[shard]


def _die_with_parent():
    """Linux: the swarmctl child is killed when its Ray worker dies, so no orphan keeps running."""
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except OSError:
        pass


def _binary(blob):
    """The swarmctl to run: `blob` written once per node (named by its hash), else PATH's."""
    if blob is None:
        found = shutil.which("swarmctl")
        if not found:
            raise RuntimeError(f"{socket.gethostname()}: no swarmctl on PATH (use --binary)")
        return found
    digest = hashlib.sha256(blob).hexdigest()[:16]
    path = pathlib.Path(tempfile.gettempdir()) / f"swarmctl-{digest}"
    if not path.exists():
        tmp = path.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_bytes(blob)
        tmp.chmod(0o755)
        os.replace(tmp, path)
    return str(path)


def run_shard(shard, shards, config, config_bytes, blob, seeds, offset, threads, attempts):
    """One shard on a worker: its outputs as bytes, the attempt number, the node, the time."""
    attempt = ray.get(attempts.start.remote(shard))
    t0 = time.monotonic()
    scratch = pathlib.Path(tempfile.mkdtemp(prefix=f"swarm-sweep-{shard}of{shards}-"))
    try:
        cfg = scratch / config
        cfg.parent.mkdir(parents=True, exist_ok=True)
        cfg.write_bytes(config_bytes)
        cmd = [_binary(blob), "sweep", config, "--seeds", str(seeds), "--offset", repr(offset),
               "--shard", f"{shard}/{shards}", "--out", "out"]
        env = dict(os.environ, RAYON_NUM_THREADS=str(threads))
        p = subprocess.run(cmd, cwd=scratch, env=env, capture_output=True, text=True,
                           preexec_fn=_die_with_parent if sys.platform == "linux" else None)
        # 0: every run passed, 1: some run failed its verdict (a result); else an error.
        if p.returncode not in (0, 1):
            raise RuntimeError(f"{socket.gethostname()}: shard {shard}/{shards}: swarmctl exited "
                               f"{p.returncode}: {p.stderr.strip()[-2000:]}")
        files = {n: (scratch / "out" / n).read_bytes() for n in OUTPUTS}
        return {"shard": shard, "attempt": attempt, "node": socket.gethostname(),
                "seconds": round(time.monotonic() - t0, 3), "files": files}
    finally:
        shutil.rmtree(scratch, ignore_errors=True)


def relative_config(config):
    """The config path the workers use: as given when relative (so `summary.config` reads the
    same as a local run's), else its file name."""
    p = pathlib.PurePath(config)
    return str(p) if not p.is_absolute() and ".." not in p.parts else p.name


class Progress:
    """tqdm's bar when tqdm is installed, else a line per finished shard."""

    def __init__(self, total):
        self.total, self.done, self.bar = total, 0, None
        try:
            from tqdm import tqdm
            self.bar = tqdm(total=total, unit="shard", desc="sweep")
        except ImportError:
            pass

    def finished(self, r):
        self.done += 1
        line = (f"shard {r['shard']}/{self.total} done on {r['node']} in {r['seconds']:.1f} s"
                f" (attempt {r['attempt']}) [{self.done}/{self.total}]")
        if self.bar is not None:
            self.bar.update(1)
            self.bar.write(line)
        else:
            print(line, flush=True)

    def close(self):
        if self.bar is not None:
            self.bar.close()


def main(argv=None):
    a = parse_args(argv)
    merge_bin = a.binary or shutil.which("swarmctl")
    if not merge_bin:
        sys.exit("ray_sweep: no swarmctl on PATH for the merge: pass --binary")
    config = relative_config(a.config)
    config_bytes = pathlib.Path(a.config).read_bytes()
    if a.address:
        ray.init(address=a.address)
    else:
        ray.init(num_cpus=a.num_cpus, include_dashboard=False)
    blob = ray.put(pathlib.Path(a.binary).read_bytes()) if a.binary else None
    attempts = Attempts.remote()
    task = ray.remote(num_cpus=a.cpus_per_shard, max_retries=a.max_retries,
                      retry_exceptions=True)(run_shard)
    shard_of = {task.remote(k, a.shards, config, config_bytes, blob, a.seeds, a.offset,
                            a.cpus_per_shard, attempts): k for k in range(1, a.shards + 1)}
    pending = list(shard_of)
    print(f"ray_sweep: {a.seeds} seeds of {a.config} in {a.shards} shards on "
          f"{int(ray.cluster_resources().get('CPU', 0))} CPUs", flush=True)
    out = pathlib.Path(a.out)
    shard_dirs, record, progress = [], [], Progress(a.shards)
    while pending:
        ready, pending = ray.wait(pending, num_returns=1)
        try:
            r = ray.get(ready[0])
        except ray.exceptions.RayError as e:
            # Retries exhausted: no merge of an incomplete sweep.
            print(f"ray_sweep: shard {shard_of[ready[0]]}/{a.shards} failed after "
                  f"{a.max_retries} retries: {e}", file=sys.stderr, flush=True)
            return 2
        d = out / "shards" / f"{r['shard']}of{a.shards}"
        d.mkdir(parents=True, exist_ok=True)
        for name, data in r.pop("files").items():
            (d / name).write_bytes(data)
        shard_dirs.append(str(d))
        record.append(r)
        progress.finished(r)
    progress.close()
    record.sort(key=lambda r: r["shard"])
    retried = [r for r in record if r["attempt"] > 1]
    (out / "cluster.json").write_text(json.dumps(
        {"shards": record, "retried": len(retried)}, indent=2) + "\n")
    if retried:
        print("ray_sweep: retried " + ", ".join(
            f"shard {r['shard']} ({r['attempt']} attempts)" for r in retried), flush=True)
    merged = subprocess.run([merge_bin, "sweep-merge", *sorted(shard_dirs), "--out", str(out)])
    return merged.returncode


if __name__ == "__main__":
    sys.exit(main())
