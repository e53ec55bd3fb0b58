"""Start-up over a lossy radio: ten `swarmctl demo` starts with `[sitl] loss_rate = 0.2` (a
fifth of the packets dropped in each direction) all take off, reach their goals and land.

A short flight (four vehicles 10 m apart, each 3 m to its goal, 10 s of mission) with the
swap8-sitl model, gains and settings, three starts at a time. Before the start-up waited for
vehicles that miss a window while still sending (`[link] startup_timeout_s`), starts of this
set failed at bring-up: an arm ACK lost six times running, OFFBOARD temporarily rejected.
"""
import json
import os
import subprocess
import time

from conftest import BIN as SITL_BIN, ROOT

SWARMCTL = os.environ.get("SWARMCTL_BIN", str(ROOT / "target" / "release" / "swarmctl"))
STARTS = 10
# Three at a time: more starve a shared 2-core host (ticks missed, goals missed), which is not
# what this test is about.
PARALLEL = 3
SPOTS = [(0.0, 0.0), (10.0, 0.0), (0.0, 10.0), (10.0, 10.0)]
ALTITUDE = 3.0
STEP = 3.0


def lossy_config(path):
    base = (ROOT / "configs" / "swap8-sitl.toml").read_text()
    head = base[: base.index("[[leader]]")]
    head = head.replace('name = "swap8-sitl"', 'name = "lossy-start"')
    head = head.replace("t_end = 20.0", "t_end = 10.0")
    assert "loss_rate" not in head
    head = head.replace("[sitl]\n", "[sitl]\nloss_rate = 0.2\n")
    parts = [head]
    for k, (x, y) in enumerate(SPOTS, 1):
        parts.append(
            f'[[leader]]\nname = "goal{k}"\n'
            f'trajectory = {{ kind = "stationary", position = [{x + STEP}, {y}, {ALTITUDE}] }}\n\n'
        )
    for k, (x, y) in enumerate(SPOTS, 1):
        parts.append(
            f'[[vehicle]]\nname = "drone{k}"\nsysid = {k}\nposition = [{x}, {y}, {ALTITUDE}]\n'
            f'leader = "goal{k}"\nendpoint = "udpout:127.0.0.1:{14600 + k}"\n\n'
        )
    path.write_text("".join(parts))


def test_ten_starts_at_20_percent_loss_all_fly(tmp_path):
    cfg = tmp_path / "lossy.toml"
    lossy_config(cfg)
    env = dict(os.environ, NO_COLOR="1", SWARM_SITL_BIN=SITL_BIN)
    runs, running = [], []
    deadline = time.time() + 170
    try:
        for k in range(STARTS):
            while len(running) >= PARALLEL:
                assert time.time() < deadline, "the starts took too long"
                running = [p for p in running if p.poll() is None]
                time.sleep(0.2)
            out = tmp_path / f"run{k}"
            with open(tmp_path / f"run{k}.log", "w") as log:
                p = subprocess.Popen(
                    [SWARMCTL, "demo", "--config", str(cfg), "--out", str(out)],
                    stdout=log, stderr=subprocess.STDOUT, env=env, cwd=ROOT,
                )
            runs.append((p, out))
            running.append(p)
        for p, _ in runs:
            p.wait(timeout=max(1.0, deadline - time.time()))
    finally:
        for p, _ in runs:
            if p.poll() is None:
                p.kill()
                p.wait()
    extended = 0
    for k, (p, out) in enumerate(runs):
        text = (tmp_path / f"run{k}.log").read_text()
        extended += text.count("waiting longer") + text.count("sending again")
        assert p.returncode == 0, f"start {k}: rc {p.returncode}\n{text[-4000:]}"
        s = json.loads((out / "truth_summary.json").read_text())
        assert s["success"], (k, s["outcomes"])
        assert len(s["outcomes"]) == len(SPOTS)
        for o in s["outcomes"]:
            assert o["landed"] and o["disarmed"] and not o["was_lost"], (k, o)
        for sysid, h in s["truth"]["max_height_m"].items():
            assert h > ALTITUDE - 0.5, (k, sysid, h)
        for sysid, e in s["truth_goal_error_m"].items():
            assert e < 0.10, f"start {k}: vehicle {sysid} came within {e:.3} m of its goal only"
        for sysid, pos in s["truth"]["final_position"].items():
            assert abs(pos[2]) < 0.05, (k, sysid, pos)  # on the ground (ENU z = 0)
    print(f"{STARTS} starts, {extended} patient waits or resends logged")
