"""A tour of the shapes API: design a shape, pose it, place a fleet, save the mission.

Run from the repository root:  python examples/shapes/api_tour.py [OUT.toml]
"""

from __future__ import annotations

import math
import sys

import numpy as np

from encircle.geo import Reference, ned_to_geodetic
from encircle.mission import Mission, load_mission, save_mission
from encircle.shapes import Pose, design_shape, from_builtin, slot_bearings

# 1. the paper's pear, 1000 samples, harmonics below 1e-3 dropped (Table 1): 2 remain
design = design_shape(from_builtin("pear"), threshold=1e-3, pose=Pose(scale=20.0))
shape = design.shape
print(
    f"kept harmonics n = {shape.harmonics.index.tolist()}, "
    f"mean relative error {design.error.percent:.2e} %"
)

# 2. pose it: 50 m, rotated 30 deg, tilted 10 deg about the east axis -- no new DFT
shape = shape.with_pose(
    Pose(
        scale=50.0,
        rotation_rad=math.radians(30),
        tilt_axis=(0.0, 1.0, 0.0),
        tilt_angle_rad=math.radians(10),
    )
)

# 3. where 8 drones go, relative to the reference point C and in WGS84
reference = Reference(49.4575, 1.0685, 80.0)
beta = slot_bearings(8)
m_ned = shape.points_ned(beta)  # (8, 3) m, NED
lat, lon, alt = ned_to_geodetic(m_ned, reference)
gamma = np.degrees(shape.gamma(beta))
for k in range(8):
    print(
        f"slot {k}: beta {math.degrees(beta[k]):6.1f} deg  NED {np.round(m_ned[k], 2)}  "
        f"gamma {gamma[k]:6.2f} deg  ({lat[k]:.6f}, {lon[k]:.6f}, {alt[k]:.1f} m)"
    )

# 4. the mission file every drone receives
out = sys.argv[1] if len(sys.argv) > 1 else "example_mission.toml"
mission = Mission(reference, shape, {"kind": "builtin", "name": "pear"})
save_mission(mission, out)
assert load_mission(out) == mission
print(f"mission written to {out}")
