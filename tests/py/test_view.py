"""The operator view: `swarmctl view DIR` replays a finished sim (its frames carry every
vehicle's position as `timeseries.csv` holds it at that time; the page, in headless Chromium,
draws the swarm), and `swarmctl demo --view 127.0.0.1:0` serves the live flight.

Frame layout: src/view/snapshot.rs (`encode_frame`).
"""
import asyncio
import json
import os
import pathlib
import re
import shutil
import signal
import struct
import subprocess
import tempfile
import threading
import time
import zlib

import pytest
import websockets

from conftest import BIN as SITL_BIN, ROOT

SWARMCTL = os.environ.get("SWARMCTL_BIN", str(ROOT / "target" / "release" / "swarmctl"))
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
BACKGROUND = (0x10, 0x14, 0x1A)
PANEL_WIDTH = 420  # the page's side panel (src/view/assets/index.html)


class Served:
    """A swarmctl child serving the view; its address is read from its log."""

    def __init__(self, args, log):
        self.log_path = log
        self.lines = []
        env = dict(os.environ, NO_COLOR="1", RUST_LOG="info", SWARM_SITL_BIN=SITL_BIN)
        self.p = subprocess.Popen(
            [SWARMCTL, *args], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
            text=True, env=env, cwd=ROOT,
        )
        self.found = threading.Event()
        self.addr = None
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self):
        for line in self.p.stderr:
            self.lines.append(line)
            m = re.search(r"view: serving http://(127\.0\.0\.1:\d+)/", line)
            if m and self.addr is None:
                self.addr = m.group(1)
                self.found.set()

    def wait_addr(self, timeout):
        assert self.found.wait(timeout), "no `view: serving` line:\n" + "".join(self.lines[-40:])
        return self.addr

    def log(self):
        return "".join(self.lines[-60:])

    def stop(self):
        if self.p.poll() is None:
            self.p.send_signal(signal.SIGINT)
            try:
                self.p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                self.p.kill()
                self.p.wait()
        pathlib.Path(self.log_path).write_text("".join(self.lines))


def decode(buf):
    """One binary frame: t, positions [(x, y, z)], state bytes, pairs, closest."""
    assert buf[:4] == b"SWV1"
    n, t, cd, ci, cj, loop_us, flags, m = struct.unpack_from("<IdfiifII", buf, 4)
    off = 40
    pos = [struct.unpack_from("<3f", buf, off + 12 * i) for i in range(n)]
    off += 12 * n
    targets = None
    if flags & 1:
        targets = [struct.unpack_from("<3f", buf, off + 12 * i) for i in range(n)]
        off += 12 * n
    states = list(buf[off:off + n])
    off += (n + 3) // 4 * 4
    pairs = [struct.unpack_from("<2I", buf, off + 8 * k) for k in range(m)]
    assert len(buf) == off + 8 * m, "frame length"
    return {"n": n, "t": t, "pos": pos, "targets": targets, "states": states,
            "pairs": pairs, "closest": (cd, ci, cj)}


def read_wide(path):
    """timeseries.csv as {t text: [(x, y, z) per drone]}, in order."""
    lines = path.read_text().splitlines()
    header = lines[0].split(",")
    vehicles = [c[2:] for c in header if c.startswith("x_")]
    n = len(vehicles)
    cols = [[header.index(f"{a}_{v}") for a in "xyz"] for v in vehicles]
    rows = {}
    for line in lines[1:]:
        f = line.split(",")
        rows[f[0]] = [tuple(float(f[k]) for k in c) for c in cols]
    return n, rows


def check_positions(frame, rows):
    key = f"{frame['t']:.4f}"
    assert key in rows, f"frame t = {frame['t']} is no recorded tick"
    want = rows[key]
    assert frame["n"] == len(want)
    for i, (got, exp) in enumerate(zip(frame["pos"], want)):
        for a in range(3):
            assert abs(got[a] - exp[a]) <= 1e-4 + 1e-6 * abs(exp[a]), (key, i, got, exp)


@pytest.fixture(scope="module")
def sim_out(tmp_path_factory):
    out = tmp_path_factory.mktemp("view") / "swap8"
    r = subprocess.run(
        [SWARMCTL, "sim", "configs/swap8-safe.toml", "--no-plots", "--out", str(out),
         "--t-end", "8"],
        cwd=ROOT, capture_output=True, text=True, timeout=300,
    )
    assert r.returncode == 0, r.stdout + r.stderr
    return out


@pytest.fixture
def replay(sim_out, tmp_path):
    s = Served(["view", str(sim_out), "--addr", "127.0.0.1:0"], tmp_path / "view.log")
    try:
        s.wait_addr(60)
        yield s
    finally:
        s.stop()


async def frames_and_tables(ws, frames, tables, until):
    """Receive until `until(frames, tables)` holds (10 s at most)."""
    deadline = time.monotonic() + 10
    while not until(frames, tables):
        left = deadline - time.monotonic()
        assert left > 0, f"timed out: {len(frames)} frames, {len(tables)} tables"
        msg = await asyncio.wait_for(ws.recv(), left)
        if isinstance(msg, bytes):
            frames.append(decode(msg))
        else:
            tables.append(json.loads(msg))


def test_replay_frames_carry_every_vehicle_as_the_csv_holds_it(sim_out, replay):
    n, rows = read_wide(sim_out / "timeseries.csv")
    times = list(rows)

    async def go():
        async with websockets.connect(f"ws://{replay.addr}/ws", max_size=None) as ws:
            meta = json.loads(await ws.recv())
            assert meta["kind"] == "meta"
            assert len(meta["names"]) == n == 8
            assert meta["replay"]["frames"] == len(rows)
            assert abs(meta["replay"]["t1"] - float(times[-1])) < 1e-9
            frames, tables = [], []
            await frames_and_tables(ws, frames, tables, lambda f, t: len(f) >= 12 and t)
            for f in frames:
                check_positions(f, rows)
            ts = [f["t"] for f in frames]
            assert ts == sorted(ts) and ts[-1] > ts[0], f"the replay plays: {ts}"
            assert all(st == 5 for f in frames for st in f["states"]), "mode `recorded`"
            table = tables[0]
            assert [r["name"] for r in table["rows"]] == meta["names"]
            assert table["play"]["playing"] is True
            # Seek to a recorded tick in the middle and pause there.
            target = times[len(times) // 2]
            await ws.send(json.dumps({"cmd": "pause"}))
            await ws.send(json.dumps({"cmd": "seek", "t": float(target)}))
            frames.clear()
            tables.clear()
            await frames_and_tables(
                ws, frames, tables,
                lambda f, t: len(f) >= 3 and f"{f[-1]['t']:.4f}" == target
                and f"{f[-2]['t']:.4f}" == target,
            )
            check_positions(frames[-1], rows)
            assert any(t["play"]["playing"] is False for t in tables)
            # The closest pair the frame names is the closest pair of the CSV's positions.
            cd, ci, cj = frames[-1]["closest"]
            p = rows[target]
            d = lambda a, b: sum((p[a][k] - p[b][k]) ** 2 for k in range(3)) ** 0.5
            best = min((d(a, b), a, b) for a in range(n) for b in range(a + 1, n))
            assert (ci, cj) == best[1:], (ci, cj, best)
            assert abs(cd - best[0]) < 1e-3

    asyncio.run(go())


def read_png(path):
    """Width, height and RGB rows of an 8-bit RGB or RGBA PNG (no interlace)."""
    data = pathlib.Path(path).read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    pos, idat, w = 8, b"", None
    while pos < len(data):
        length, kind = struct.unpack_from(">I4s", data, pos)
        body = data[pos + 8:pos + 8 + length]
        if kind == b"IHDR":
            w, h, depth, colour, _, _, interlace = struct.unpack(">IIBBBBB", body)
            assert depth == 8 and colour in (2, 6) and interlace == 0, (depth, colour)
            bpp = 3 if colour == 2 else 4
        elif kind == b"IDAT":
            idat += body
        pos += 12 + length
    raw = zlib.decompress(idat)
    stride = w * bpp
    rows, prev = [], bytearray(stride)
    for y in range(h):
        f, line = raw[y * (stride + 1)], bytearray(raw[y * (stride + 1) + 1:(y + 1) * (stride + 1)])
        for x in range(stride):
            a = line[x - bpp] if x >= bpp else 0
            b = prev[x]
            c = prev[x - bpp] if x >= bpp else 0
            if f == 1:
                line[x] = (line[x] + a) & 255
            elif f == 2:
                line[x] = (line[x] + b) & 255
            elif f == 3:
                line[x] = (line[x] + (a + b) // 2) & 255
            elif f == 4:
                pa, pb, pc = abs(b - c), abs(a - c), abs(a + b - 2 * c)
                pr = a if pa <= pb and pa <= pc else (b if pb <= pc else c)
                line[x] = (line[x] + pr) & 255
        rows.append([tuple(line[x * bpp:x * bpp + 3]) for x in range(w)])
        prev = line
    return w, h, rows


def chromium(url, tmp_path, *extra):
    if CHROMIUM is None:
        pytest.skip("chromium is not installed (tests/run_all.sh installs it with apt-get "
                    "where it runs as root)")
    profile = tempfile.mkdtemp(dir=tmp_path)
    args = [
        CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
        "--no-first-run", "--disable-background-networking", "--disable-component-update",
        "--disable-sync", f"--user-data-dir={profile}", "--enable-unsafe-swiftshader",
        "--use-angle=swiftshader", "--window-size=1280,800", "--virtual-time-budget=3000",
        *extra, url,
    ]
    # Minutes on a loaded 2-core machine with software WebGL; seconds otherwise.
    return subprocess.run(args, capture_output=True, text=True, timeout=300)


def test_the_page_draws_the_replayed_swarm(replay, tmp_path):
    url = f"http://{replay.addr}/?probe"
    dom = chromium(url, tmp_path, "--dump-dom")
    m = re.search(r'id="stats" data-frames="(\d+)" data-drawn="(\d+)" data-vehicles="(\d+)"',
                  dom.stdout)
    assert m, f"no stats in the DOM:\n{dom.stdout[-3000:]}\n{dom.stderr[-3000:]}"
    frames, drawn, vehicles = map(int, m.groups())
    assert vehicles == 8
    assert frames >= 1, "the page received and drew no frame"
    assert drawn > 20, f"only {drawn} sampled pixels differ from the background"
    assert re.search(r"<title>swarm view: 8 vehicles, \d+ frames</title>", dom.stdout)

    shot = tmp_path / "view.png"
    r = chromium(url, tmp_path, f"--screenshot={shot}")
    assert shot.exists(), r.stderr[-3000:]
    w, h, rows = read_png(shot)
    canvas_w = w - PANEL_WIDTH
    lit = sum(
        1 for y in range(0, h, 2) for x in range(0, canvas_w, 2)
        if sum(abs(rows[y][x][k] - BACKGROUND[k]) for k in range(3)) > 40
    )
    assert lit > 50, f"the scene drew {lit} sampled pixels besides the background"


def short_demo_config(path):
    """Four vehicles 10 m apart, each 3 m to its goal, 5 s of mission (swap8-sitl's model)."""
    base = (ROOT / "configs" / "swap8-sitl.toml").read_text()
    head = base[: base.index("[[leader]]")]
    head = head.replace('name = "swap8-sitl"', 'name = "view-demo"')
    head = head.replace("t_end = 20.0", "t_end = 5.0")
    parts = [head]
    spots = [(0.0, 0.0), (10.0, 0.0), (0.0, 10.0), (10.0, 10.0)]
    for k, (x, y) in enumerate(spots, 1):
        parts.append(f'[[leader]]\nname = "goal{k}"\ntrajectory = {{ kind = "stationary", '
                     f'position = [{x + 3.0}, {y}, 3.0] }}\n\n')
    for k, (x, y) in enumerate(spots, 1):
        parts.append(f'[[vehicle]]\nname = "drone{k}"\nsysid = {k}\nposition = [{x}, {y}, 3.0]\n'
                     f'leader = "goal{k}"\nendpoint = "udpout:127.0.0.1:{14600 + k}"\n\n')
    path.write_text("".join(parts))


def test_demo_serves_the_live_flight(tmp_path):
    cfg = tmp_path / "view-demo.toml"
    short_demo_config(cfg)
    s = Served(["demo", "--config", str(cfg), "--out", str(tmp_path / "out"),
                "--view", "127.0.0.1:0"], tmp_path / "demo.log")
    try:
        addr = s.wait_addr(60)

        async def go():
            async with websockets.connect(f"ws://{addr}/ws", max_size=None) as ws:
                meta = json.loads(await ws.recv())
                assert meta["names"] == ["drone1", "drone2", "drone3", "drone4"]
                assert meta["replay"] is None
                frames, phases, armed_controlled = [], set(), False
                goal = {0: (3.0, 0.0), 1: (13.0, 0.0), 2: (3.0, 10.0), 3: (13.0, 10.0)}
                try:
                    async for msg in ws:  # until the run ends and the server closes
                        if isinstance(msg, bytes):
                            f = decode(msg)
                            assert f["n"] == 4
                            frames.append(f)
                            armed_controlled |= all(st == (2 | 0x80) for st in f["states"])
                        else:
                            t = json.loads(msg)
                            phases.add(t["phase"])
                            assert [r["sysid"] for r in t["rows"]] == [1, 2, 3, 4]
                except websockets.ConnectionClosed:
                    pass
                assert "mission" in phases, phases
                assert armed_controlled, "every vehicle armed and flown by the law at once"
                # In the mission the leaders sit at the goals and the vehicles near them.
                mission = [f for f in frames if f["targets"] and all(
                    abs(f["targets"][i][0] - goal[i][0]) < 1e-3 for i in range(4))]
                assert mission, "frames with the leaders at their goals"
                last = mission[-1]
                for i in range(4):
                    dx = last["pos"][i][0] - goal[i][0]
                    dy = last["pos"][i][1] - goal[i][1]
                    assert (dx * dx + dy * dy) ** 0.5 < 1.5, (i, last["pos"][i])
                return len(frames)

        count = asyncio.run(asyncio.wait_for(go(), 150))
        assert count >= 20, count
        s.p.wait(timeout=60)
        assert s.p.returncode == 0, s.log()
    finally:
        s.stop()
