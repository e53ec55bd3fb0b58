#!/usr/bin/env python3
"""Take off, then swap the leaders end for end (leader k goes to where leader n-1-k was) with
SET_POSITION_TARGET_LOCAL_NED set-points; swarmctl plans each transition (C⁴, speed and
acceleration limits from `[gcs]`) and the law keeps the vehicles apart. Then land.

    swarmctl run configs/missions-sitl.toml &
    python3 examples/missions/swap.py --height 3
"""
import argparse

import _swarm

ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
ap.add_argument("--connect", default="udpin:0.0.0.0:14550")
ap.add_argument("--height", type=float, default=3.0)
ap.add_argument("--settle", type=float, default=4.0, help="hover at the goals before landing (s)")
a = ap.parse_args()

m = _swarm.connect(a.connect)
_swarm.takeoff(m, a.height)
start = _swarm.leader_positions(m)
ks = sorted(start)
goals = {k: start[ks[len(ks) - 1 - i]] for i, k in enumerate(ks)}
for k, g in goals.items():
    print(f"leader {k}: {start[k]} -> {g}", flush=True)
    _swarm.goto(m, k, g)
_swarm.wait_leaders_at(m, goals)
_swarm.wait(m, a.settle)
_swarm.land(m)
