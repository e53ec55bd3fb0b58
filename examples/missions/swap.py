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
ap.add_argument("--settle", type=float, default=2.0, help="hover at the goals before landing (s)")
ap.add_argument("--tol", type=float, default=0.05, help="vehicles this close to their goals (m)")
a = ap.parse_args()

m = _swarm.connect(a.connect)
_swarm.takeoff(m, a.height)
start = _swarm.leader_positions(m)
# Each leader's vehicle is the one nearest to it after take-off.
veh = _swarm.vehicle_positions(m)
ks = sorted(start)
goals = {k: start[ks[len(ks) - 1 - i]] for i, k in enumerate(ks)}
for k, g in goals.items():
    print(f"leader {k}: {start[k]} -> {g}", flush=True)
    _swarm.goto(m, k, g)
_swarm.wait_leaders_at(m, goals)
mine = {min(veh, key=lambda s: _swarm.dist(veh[s], start[k])): goals[k] for k in ks}
_swarm.wait_vehicles_at(m, mine, tol=a.tol)
print("every vehicle at its goal", flush=True)
_swarm.wait(m, a.settle)
_swarm.land(m)
