"""The rows the simulator's two stages exchange: float64 offsets, and the leader block.

The world side hands the loop a block of leader rows (`LeaderRow`) with the camera's
observations (`LeaderBlock`); the loop hands back the block's follower rows (`FollowerRow`).
Rows of float64 carry every value exactly (module docstring of
:mod:`leader_follower_cell.simulate`).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from cell.core.records import CONTROLLER_STATE_FIELDS

JOINTS = ('joint_a1', 'joint_a2', 'joint_a3', 'joint_a4', 'joint_a5', 'joint_a6')
BLOCK_TICKS = 50  # ticks per block exchanged by the two stages
LOOKAHEAD_BLOCKS = 2  # blocks the world side runs ahead of the loop
N_STATE = len(CONTROLLER_STATE_FIELDS)  # values of a controller state record


class LeaderRow:
    """Offsets of a tick's leader row (float64), from the world side to the loop."""

    Q, V, EFFORT = 0, 6, 12  # joint state at t_k
    QDD = 18  # q̈ of the step (6): with q, q̇ what leader/state carries
    POSE = 24  # tool position, quaternion (x, y, z, w) (7), as sent on leader/ee_pose
    TWIST = 31  # J q̇: linear, angular (6)
    ACCEL = 37  # J q̈ + J̇q̇: linear, angular (6)
    REFERENCE = 43  # the path's reference position (3) and rotation (9, row major)
    SIZE = 55


class FollowerRow:
    """Offsets of a tick's follower row (float64), from the loop to the world side."""

    Q, V, EFFORT = 0, 6, 12  # follower state k
    TAU = 18  # the command (6): the law's torque
    SETPOINT = 24  # position output: q_r, q̇_r after the tick (12), 1.0 if a cycle's setpoint
    DUE = 36
    STATE = 37  # follower/controller/state values (controller_state_values)
    SIZE = STATE + N_STATE


class LeaderBlock(NamedTuple):
    """What the world side hands the loop for ticks k0, k0 + 1, ...

    rows: (n, LeaderRow.SIZE); fewer than asked for if a core failed at tick k0 + n.
    observations: the camera's observations released at a tick, by row index.
    error: the failure that ended the block early, else None.
    """

    k0: int
    rows: np.ndarray
    observations: dict[int, list]
    error: BaseException | None
