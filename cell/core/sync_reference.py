"""The synchronization reference: the leader's tool state composed with the cell offset.

DESIGN.md section 1: the follower's desired tool pose is the leader tool pose composed with
the synchronization offset of config/cell.yaml; its twist and acceleration follow by
rigid-body kinematics (the w x r and w x (w x r) terms included). This is the one shared
function that does it, so any leader (simulated, live or a bag) drives any follower.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from cell.core.transforms import cross3


class ToolState(NamedTuple):
    """Pose, twist and acceleration of a tool frame in the world frame.

    position [m], rotation (3x3), linear_velocity [m/s], angular_velocity [rad/s],
    linear_acceleration [m/s^2] (classical: d/dt of the linear velocity),
    angular_acceleration [rad/s^2].
    """

    position: np.ndarray
    rotation: np.ndarray
    linear_velocity: np.ndarray
    angular_velocity: np.ndarray
    linear_acceleration: np.ndarray
    angular_acceleration: np.ndarray


def compose_offset(leader: ToolState, offset: np.ndarray) -> ToolState:
    """Desired follower tool state = leader tool state composed with a fixed offset.

    Args:
        leader: leader tool state in the world frame.
        offset: 4x4 transform of the desired follower tool in the leader tool frame.

    Returns:
        The desired follower tool state: p_d = p + R r, R_d = R R_o, v_d = v + w x r_w,
        w_d = w, a_d = a + alpha x r_w + w x (w x r_w), alpha_d = alpha, r_w = R r.
    """
    r_w = leader.rotation @ offset[:3, 3]
    w = leader.angular_velocity
    alpha = leader.angular_acceleration
    w_x_r = cross3(w, r_w)
    return ToolState(
        position=leader.position + r_w,
        rotation=leader.rotation @ offset[:3, :3],
        linear_velocity=leader.linear_velocity + w_x_r,
        angular_velocity=w.copy(),
        linear_acceleration=leader.linear_acceleration + cross3(alpha, r_w)
        + cross3(w, w_x_r),
        angular_acceleration=alpha.copy(),
    )
