"""Field layouts of the cell's record topics (named values, docs/records.md).

`follower/controller/state` and `plant/clearance` are sensor_msgs/JointState messages used
as named values: `name` lists the fields below, `position` holds their values (velocity and
effort empty), `header.stamp` is the follower state's stamp. PlotJuggler lists a JointState's
values by name (`/plant/clearance/min_clearance_m/position`); Foxglove shows the names beside
the values and plots `position[i]`, i fixed by these tuples (the table in docs/records.md).
So a bag is self-describing and plottable without this file. These tuples are the one
definition of those layouts. Bags written before held std_msgs/Float64MultiArray with the names
'|'-joined in `layout.dim[0].label` (`layout_label`, `parse_label`: for reading them).
"""

from __future__ import annotations

from typing import Any, Sequence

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
    # the robot's limits on q̈ (follower_controller/core/joint_limits.py):
    'avoid_scale',          # scale of the avoidance part (< 1: sync dropped, braking) [-]
    'sync_scale',           # scale of the synchronization part (< 1: slowed) [-]
    'limit_code',           # binding limit: kind * 8 + joint (describe_limit), -1 none
)


def controller_state_values(t_s: float, st: Any) -> np.ndarray:
    """One controller status as follower/controller/state values (CONTROLLER_STATE_FIELDS order).

    Args:
        t_s: the stamp of the follower state the step answered [s].
        st: the controller's status (``follower_controller.core.controller.ControllerStatus``,
            read by attribute: the layout's one definition is here, beside the field names).
    """
    e = st.position_error
    d = st.desired_position
    return np.array([t_s, st.position_error_norm_m, e[0], e[1], e[2], st.orientation_error_rad,
                     st.projected_error_norm_m, st.min_clearance_m, float(st.active_contacts),
                     st.solve_time_s, st.det_j, float(st.saturated), float(st.holding),
                     0.0 if st.ramping else 1.0, d[0], d[1], d[2], st.avoid_scale,
                     st.sync_scale, float(st.limit_code)])


# plant/clearance: prefix fields, then one distance per monitored pair (names in the label).
# The ground truth is of the robot's real shape (plant_sim/core/monitor.py: the URDF's
# collision meshes): min_clearance_m, collision and the pairs; capsule_min_clearance_m is
# the controller's own view (its capsules against the same obstacles, the leader's capsules
# and the capsule self pairs), for comparison.
CLEARANCE_PREFIX: tuple[str, ...] = (
    'stamp_s',                  # stamp of the follower state checked [s]
    'min_clearance_m',          # smallest signed distance of the real shapes [m]
    'collision',                # 1 if a real-shape pair is below zero (penetration)
    'capsule_min_clearance_m',  # smallest signed distance of the controller's capsules [m]
)


def clearance_pair_fields(fields: Sequence[str]) -> tuple[int, list[str]]:
    """(index of the first pair, pair names) of a plant/clearance layout.

    The prefix is the leading fields that are CLEARANCE_PREFIX names, so a bag written
    before capsule_min_clearance_m joined the prefix reads too.
    """
    n = 0
    known = set(CLEARANCE_PREFIX)
    while n < len(fields) and fields[n] in known:
        n += 1
    return n, list(fields[n:])


def layout_label(fields: Sequence[str]) -> str:
    """The dimension label that names the fields of an array message."""
    return '|'.join(fields)


def parse_label(label: str) -> list[str]:
    """Inverse of layout_label."""
    return label.split('|') if label else []


def pack(fields: Sequence[str], values: dict[str, float]) -> np.ndarray:
    """Values in field order (missing fields are NaN)."""
    return np.array([float(values.get(f, np.nan)) for f in fields])
