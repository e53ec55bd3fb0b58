"""Measure what the view delivers: connect to `ws://ADDR/ws` like the page, receive for a
while, and print frames per second, bytes per frame and table messages (docs/view.md).

    python examples/view/measure.py 127.0.0.1:8080 --seconds 10 [--speed 0.5]

Needs the `websockets` package (tests/py/requirements.txt). A replay is slowed by --speed so
that it does not reach its end while measured.
"""
import argparse
import asyncio
import json
import struct
import time

import websockets


async def measure(addr, seconds, speed):
    t_connect = time.monotonic()
    async with websockets.connect(f"ws://{addr}/ws", max_size=None) as ws:
        meta = json.loads(await ws.recv())
        await ws.send(json.dumps({"cmd": "speed", "x": speed}))
        frames, frame_bytes, tables, table_bytes, first = 0, 0, 0, 0, None
        times = []
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            try:
                msg = await asyncio.wait_for(ws.recv(), max(end - time.monotonic(), 0.01))
            except asyncio.TimeoutError:
                break
            if isinstance(msg, bytes):
                if first is None:
                    first = time.monotonic() - t_connect
                frames += 1
                frame_bytes += len(msg)
                n, t = struct.unpack_from("<Id", msg, 4)
                times.append(t)
            else:
                tables += 1
                table_bytes += len(msg)
    return {
        "vehicles": len(meta["names"]),
        "meta_bytes": len(json.dumps(meta)),
        "seconds": seconds,
        "first_frame_s": round(first, 3) if first is not None else None,
        "frames": frames,
        "frames_per_s": round(frames / seconds, 2),
        "bytes_per_frame": frame_bytes // max(frames, 1),
        "tables": tables,
        "bytes_per_table": table_bytes // max(tables, 1),
        "frame_t": [round(times[0], 3), round(times[-1], 3)] if times else None,
    }


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("addr")
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--speed", type=float, default=1.0)
    a = ap.parse_args()
    print(json.dumps(asyncio.run(measure(a.addr, a.seconds, a.speed))))


if __name__ == "__main__":
    main()
