"""Field layouts of the cell's array-valued topics (std_msgs/Float64MultiArray).

`follower/controller/state` and `plant/clearance` are Float64MultiArray messages with one
dimension whose `label` lists the field names joined by '|' (size = number of fields),
so a bag is self-describing. These tuples are the one definition of those layouts.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

# follower/controller/state: one per controller step.
CONTROLLER_STATE_FIELDS: tuple[str, ...] = (
    'stamp_s',              # stamp of the follower state this step answered [s]
    'sync_error_m',         # |x - x_d| [m]
    'sync_error_x_m', 'sync_error_y_m', 'sync_error_z_m',
    'orientation_error_rad',
    'projected_error_m',    # error in the free directions (6.10 projection) [m]
    'min_clearance_m',      # smallest clearance the controller sees [m]
    'active_contacts',      # number of active repulsive pairs
    'solve_time_s',         # wall time of the controller step [s]
    'det_j',                # det of the 6x6 Jacobian
    'saturated',            # 1 if any torque hit its limit
    'holding',              # 1 if the leader reference is stale (holding last safe pose)
    'ramp',                 # ramp-in factor 0..1
    'desired_x_m', 'desired_y_m', 'desired_z_m',
)

# plant/clearance: prefix fields, then one distance per monitored pair (names in the label).
CLEARANCE_PREFIX: tuple[str, ...] = ('stamp_s', 'min_clearance_m', 'collision')


def layout_label(fields: Sequence[str]) -> str:
    """The dimension label that names the fields of an array message."""
    return '|'.join(fields)


def parse_label(label: str) -> list[str]:
    """Inverse of layout_label."""
    return label.split('|') if label else []


def pack(fields: Sequence[str], values: dict[str, float]) -> np.ndarray:
    """Values in field order (missing fields are NaN)."""
    return np.array([float(values.get(f, np.nan)) for f in fields])
