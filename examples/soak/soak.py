#!/usr/bin/env python3
"""Soak benchmark: a long flight of a large swarm over a bad radio, with a vehicle restarted and
a ground station flooding the GCS port.

It builds its configs from a show config (default `configs/show100-sitl.toml`): the same vehicles,
each led along one rigid loop of the formation (so the flight itself is routine and the stress is
the link), `[sitl] loss_rate` and `latency_s` set, and the GCS face listening on a loopback port
with `allowed_sysids = [255]`. Then it

1. starts two `swarm-sitl` processes: one for every vehicle but the last, one for the last;
2. starts `swarmctl run` on the whole swarm;
3. floods the GCS port with `--flood-hz` frames/s: commands that would land or disarm the swarm
   sent from a system id that is not allowed, harmless requests from an allowed one (mission
   downloads, unknown commands, heartbeats), frames with a broken CRC and random bytes;
4. kills the last vehicle's SITL `--restart-at` s into the mission and starts it again
   `--restart-down` s later (it comes back on the ground, disarmed: swarmctl must release it and
   never command it again);
5. samples swarmctl's RSS every few seconds and reads its `summary.json` at the end.

It prints one JSON report and exits 1 when a criterion fails: control-loop deadlines missed >= 1 %,
RSS in flight (from `--rss-from` s, default 60: the first minute, to the control loop's end; the
outputs written after it are reported apart) growing by more than `--rss-growth` (fraction), a vehicle
other than the restarted one lost or released, the restarted vehicle armed after its restart, or a
vehicle that did not land and disarm.

    target/venv/bin/python examples/soak/soak.py --minutes 10 --out runs/soak

See docs/performance.md ("Soak") for the measured figures.
"""
import argparse
import json
import os
import random
import signal
import socket
import subprocess
import sys
import threading
import time
import tomllib
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mav2  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
# What swarmctl logs when its control loop has ended and it writes the outputs (summary, plots):
# memory after it is not the flight's (src/service/run/mod.rs, FLIGHT_OVER).
FLIGHT_OVER = "control loop ended, writing the outputs"


def free_udp_port():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


# ---------------------------------------------------------------- configs


def loop_points(start, minutes, side, climb):
    """The rigid loop of one leader: start, +x, +x+y (and up), +y, back; enough loops to fill the
    mission (each leg is about 8 s at 3 m/s with a 1 s hold)."""
    x, y, z = start
    corners = [(side, 0, 0), (side, side, climb), (0, side, 0), (0, 0, 0)]
    loops = max(1, int(minutes * 60 / 33) + 1)
    pts = [list(start)]
    for _ in range(loops):
        pts += [[x + dx, y + dy, z + dz] for dx, dy, dz in corners]
    return pts


def header_text(show_text):
    """The show config up to its first [[leader]]: model, control, collision, link, sitl."""
    return show_text.split("[[leader]]", 1)[0]


def write_configs(args, out):
    show_path = Path(args.show)
    text = show_path.read_text()
    show = tomllib.loads(text)
    vehicles = show["vehicle"][: args.n] if args.n else show["vehicle"]
    mission_s = args.minutes * 60.0
    head = header_text(text)
    head = "\n".join(line for line in head.splitlines() if not line.startswith("#"))
    head = head.replace(f'name = "{show["name"]}"', 'name = "soak"', 1)
    head = head.replace(f't_end = {show["sim"]["t_end"]}', f"t_end = {mission_s}", 1)
    sitl = (
        f"[sitl]\nloss_rate = {args.loss}\nlatency_s = {args.latency}\nseed = {args.seed}\n"
    )
    if "[sitl]" in head:
        head = head.replace("[sitl]\n", sitl, 1)
    else:
        head += "\n" + sitl
    gcs_port = free_udp_port()
    gcs = f'\n[gcs]\nendpoint = "udpin:127.0.0.1:{gcs_port}"\nallowed_sysids = [255]\n'

    def leaders(vs):
        s = ""
        for v in vs:
            pts = loop_points(v["position"], args.minutes, args.side, args.climb)
            pts_s = ", ".join(f"[{p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f}]" for p in pts)
            s += (
                f'\n[[leader]]\nname = "loop_{v["name"]}"\n'
                f'trajectory = {{ kind = "waypoints", points = [{pts_s}], speed = 3.0, '
                f"accel = 1.5, hold = 1.0 }}\n"
            )
        return s

    def vehicle_blocks(vs):
        s = ""
        for v in vs:
            pos = ", ".join(str(c) for c in v["position"])
            s += (
                f'\n[[vehicle]]\nname = "{v["name"]}"\nsysid = {v["sysid"]}\n'
                f'position = [{pos}]\nleader = "loop_{v["name"]}"\nendpoint = "{v["endpoint"]}"\n'
            )
        return s

    full = head + gcs + leaders(vehicles) + vehicle_blocks(vehicles)
    rest = head + leaders(vehicles[:-1]) + vehicle_blocks(vehicles[:-1])
    last = head + leaders(vehicles[-1:]) + vehicle_blocks(vehicles[-1:])
    paths = {}
    for name, body in (("soak", full), ("sitl_rest", rest), ("sitl_last", last)):
        p = out / f"{name}.toml"
        p.write_text(body)
        paths[name] = p
    return paths, vehicles, gcs_port


# ---------------------------------------------------------------- processes


def start_sitl(binary, config, truth, log):
    p = subprocess.Popen(
        [binary, "--config", str(config), "--truth", str(truth)],
        stdout=subprocess.PIPE,
        stderr=log,
        text=True,
        start_new_session=True,
    )
    for line in p.stdout:
        if line.strip() == "READY all":
            break
    else:
        raise RuntimeError(f"{config}: swarm-sitl ended before READY")
    threading.Thread(target=lambda: [None for _ in p.stdout], daemon=True).start()
    return p


def rss_kib(pid):
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except FileNotFoundError:
        return None
    return None


# ---------------------------------------------------------------- the flood


def leader_compid(k):
    """Leader k's component id: MAVLink's private ids from 25, 68 (the telemetry radio) skipped."""
    return 25 + k + (1 if 25 + k >= 68 else 0)


def flood_pool(n_leaders, seed):
    """Pre-encoded frames: 40 % commands from a sysid that may not command (66), 30 % harmless
    requests from the allowed GCS (255), 15 % broken CRCs, 15 % random bytes."""
    rng = random.Random(seed)
    bad = mav2.MAVLink(None, srcSystem=66, srcComponent=190)
    ok = mav2.MAVLink(None, srcSystem=255, srcComponent=190)
    pool = []
    for k in range(2000):
        r = k % 20
        if r < 8:
            m = rng.choice(
                [
                    bad.command_long_encode(0, 0, 21, 0, 0, 0, 0, 0, 0, 0, 0),  # NAV_LAND
                    bad.command_long_encode(0, 0, 400, 0, 0, 21196, 0, 0, 0, 0, 0),  # disarm
                    bad.set_position_target_local_ned_encode(
                        0, 1, 191, 1, 0b110111111000, 0, 0, -1, 0, 0, 0, 0, 0, 0, 0, 0
                    ),
                    bad.mission_count_encode(1, 25, 3, 0),
                ]
            )
            pool.append(m.pack(bad))
        elif r < 14:
            m = rng.choice(
                [
                    ok.heartbeat_encode(6, 8, 0, 0, 4),
                    ok.mission_request_list_encode(1, leader_compid(rng.randrange(max(1, min(74, n_leaders)))), 0),
                    ok.command_long_encode(0, 0, 31999, 0, 0, 0, 0, 0, 0, 0, 0),
                    ok.param_request_list_encode(0, 0),
                ]
            )
            pool.append(m.pack(ok))
        elif r < 17:
            b = bytearray(ok.heartbeat_encode(6, 8, 0, 0, 4).pack(ok))
            b[-1] ^= 0x5A
            pool.append(bytes(b))
        else:
            pool.append(bytes(rng.randrange(256) for _ in range(rng.randrange(1, 280))))
    return pool


def flood(port, rate_hz, stop, stats, seed, n_leaders):
    pool = flood_pool(n_leaders, seed)
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setblocking(False)
    dst = ("127.0.0.1", port)
    batch = max(1, int(rate_hz / 100))
    t0 = time.monotonic()
    sent = recv = 0
    k = 0
    while not stop.is_set():
        for _ in range(batch):
            s.sendto(pool[k % len(pool)], dst)
            k += 1
        sent += batch
        while True:
            try:
                s.recv(65536)
                recv += 1
            except BlockingIOError:
                break
        ahead = t0 + sent / rate_hz - time.monotonic()
        if ahead > 0:
            time.sleep(ahead)
    stats["flood_sent"] = sent
    stats["flood_received"] = recv
    stats["flood_rate_hz"] = sent / max(1e-9, time.monotonic() - t0)


# ---------------------------------------------------------------- the soak


def armed_after(truth_path, sysid):
    """Whether the vehicle `sysid` was ever armed in the truth file (the restarted instance)."""
    text = Path(truth_path).read_text().splitlines()
    cols = text[0].split(",")
    ci, ca = cols.index("sysid"), cols.index("armed")
    return any(
        int(float(f[ci])) == sysid and f[ca].strip() not in ("0", "false")
        for f in (line.split(",") for line in text[1:])
    )


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--show", default=str(ROOT / "configs/show100-sitl.toml"))
    ap.add_argument("--n", type=int, default=0, help="first N vehicles only (0 = all)")
    ap.add_argument("--minutes", type=float, default=10.0, help="mission length")
    ap.add_argument("--loss", type=float, default=0.1)
    ap.add_argument("--latency", type=float, default=0.03)
    ap.add_argument("--flood-hz", type=float, default=10000.0)
    ap.add_argument("--restart-at", type=float, default=120.0, help="s into the run")
    ap.add_argument("--restart-down", type=float, default=15.0)
    ap.add_argument("--side", type=float, default=12.0)
    ap.add_argument("--climb", type=float, default=4.0)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--rss-growth", type=float, default=0.10)
    ap.add_argument("--rss-from", type=float, default=60.0,
                    help="s after swarmctl's start from which RSS must not grow (default 60)")
    ap.add_argument("--out", default=str(ROOT / "runs/soak"))
    ap.add_argument("--swarmctl", default=os.environ.get("SWARMCTL_BIN", str(ROOT / "target/release/swarmctl")))
    ap.add_argument("--sitl", default=os.environ.get("SWARM_SITL_BIN", str(ROOT / "target/release/swarm-sitl")))
    args = ap.parse_args()

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    paths, vehicles, gcs_port = write_configs(args, out)
    last_sysid = vehicles[-1]["sysid"]
    logs = {k: open(out / f"{k}.log", "w") for k in ("sitl_rest", "sitl_last", "sitl_last2", "swarmctl")}
    procs = []
    report = {"vehicles": len(vehicles), "minutes": args.minutes, "loss_rate": args.loss,
              "latency_s": args.latency, "restarted_sysid": last_sysid}
    try:
        rest = start_sitl(args.sitl, paths["sitl_rest"], out / "truth_rest.csv", logs["sitl_rest"])
        last = start_sitl(args.sitl, paths["sitl_last"], out / "truth_last.csv", logs["sitl_last"])
        procs += [rest, last]
        run_dir = out / "run"
        ctl = subprocess.Popen(
            [args.swarmctl, "run", str(paths["soak"]), "--out", str(run_dir)],
            stdout=logs["swarmctl"], stderr=subprocess.STDOUT, start_new_session=True,
        )
        procs.append(ctl)
        t0 = time.monotonic()
        stop = threading.Event()
        stats = {}
        fl = threading.Thread(target=flood, args=(gcs_port, args.flood_hz, stop, stats, args.seed, len(vehicles)))
        fl.start()
        rss = []
        restarted = False
        flight_over_at = None
        while ctl.poll() is None:
            t = time.monotonic() - t0
            r = rss_kib(ctl.pid)
            if flight_over_at is None and FLIGHT_OVER in Path(logs["swarmctl"].name).read_text(errors="replace"):
                flight_over_at = round(t, 1)
            if r is not None:
                rss.append((round(t, 1), r))
            if not restarted and t >= args.restart_at:
                os.killpg(last.pid, signal.SIGKILL)
                last.wait()
                time.sleep(args.restart_down)
                last = start_sitl(args.sitl, paths["sitl_last"], out / "truth_last2.csv", logs["sitl_last2"])
                procs.append(last)
                restarted = True
                report["restart_t_s"] = round(t, 1)
            time.sleep(5.0)
        stop.set()
        fl.join()
        report.update(stats)
        report["swarmctl_rc"] = ctl.returncode
        report["wall_s"] = round(time.monotonic() - t0, 1)
        report["flight_over_s"] = flight_over_at
    finally:
        for p in procs:
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGTERM)
                p.wait(timeout=20)
    summary = json.loads((run_dir / "run_summary.json").read_text())
    judge(report, summary, rss, last_sysid, out, args)
    (out / "soak.json").write_text(json.dumps(report, indent=2))
    print(json.dumps(report, indent=2))
    return 0 if not report["failures"] else 1


def judge(report, summary, rss, last_sysid, out, args):
    fails = []
    ticks, missed = summary.get("ticks"), summary.get("missed_ticks")
    report["loop_us_p50"], report["loop_us_p99"] = summary.get("loop_us_p50"), summary.get("loop_us_p99")
    report["ticks"], report["missed_ticks"] = ticks, missed
    if ticks and missed is not None:
        report["missed_fraction"] = missed / ticks
        if missed / ticks >= 0.01:
            fails.append(f"missed {missed} of {ticks} deadlines")
    t_first = rss[0][0] if rss else 0.0
    # The flight's memory: from --rss-from s after the start to the control loop's end (the
    # outputs and plots written after it are a one-off cost, reported apart).
    t_over = report.get("flight_over_s")
    in_flight = [(t, r) for t, r in rss if t_over is None or t < t_over]
    after = [r for t, r in in_flight if t >= t_first + args.rss_from]
    report["rss_from_s"] = args.rss_from
    report["rss_kib_at_rss_from"] = after[0] if after else None
    report["rss_kib_max"] = max((r for _, r in in_flight), default=None)
    report["rss_kib_max_writing_outputs"] = max((r for t, r in rss if t_over is not None and t >= t_over), default=None)
    report["rss_samples"] = len(rss)
    report["rss_kib_every_30s"] = [r for k, (_, r) in enumerate(rss) if k % 6 == 0]
    # The whole series, to see where memory grows (sampled every 5 s from swarmctl's start).
    with open(out / "rss.csv", "w") as f:
        f.write("t_s,rss_kib\n")
        f.writelines(f"{t},{r}\n" for t, r in rss)
    if after and max(after) > after[0] * (1 + args.rss_growth):
        fails.append(f"RSS grew from {after[0]} KiB to {max(after)} KiB after {args.rss_from:g} s")
    outcomes = summary.get("outcomes", [])
    for o in outcomes:
        sysid = o.get("sysid")
        bad_link = o.get("was_lost") or o.get("left_offboard") or o.get("rebooted")
        if sysid != last_sysid and bad_link:
            fails.append(f"sysid {sysid} lost or released without being cut")
        if sysid != last_sysid and not (o.get("landed") and o.get("disarmed")):
            fails.append(f"sysid {sysid} did not land and disarm")
    restarted = [o for o in outcomes if o.get("sysid") == last_sysid]
    report["restarted_outcome"] = restarted[0] if restarted else None
    if (out / "truth_last2.csv").exists() and armed_after(out / "truth_last2.csv", last_sysid):
        fails.append(f"sysid {last_sysid} was armed again after its SITL restarted")
    report["failures"] = fails


if __name__ == "__main__":
    sys.exit(main())
