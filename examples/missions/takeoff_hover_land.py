#!/usr/bin/env python3
"""Take the whole swarm off to a height, hover, land.

    swarmctl run configs/missions-sitl.toml &      # waits on the ground for a GCS
    python3 examples/missions/takeoff_hover_land.py --height 3 --hover 5
"""
import argparse

import _swarm

ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
ap.add_argument("--connect", default="udpin:0.0.0.0:14550", help="where swarmctl's [gcs] sends")
ap.add_argument("--height", type=float, default=3.0, help="take-off height above the ground (m)")
ap.add_argument("--hover", type=float, default=5.0, help="hover time (s)")
a = ap.parse_args()

m = _swarm.connect(a.connect)
_swarm.takeoff(m, a.height)
_swarm.wait(m, a.hover)
_swarm.land(m)
