"""An arm's tool state from its joint state and q̈: the one implementation (`ToolKinematics`).

``ToolKinematics(robot).tool(q, v, qdd)`` is the tool part of the leader's step
(`cell.core._pin_dynamics.Arm.tool_state`, the code `leader_sim.core.leader.LeaderArm.step`
runs in the same call as its law and integrator): pose, J q̇ and J q̈ + J̇q̇ of the
end-effector frame in the world frame, bitwise ``LeaderStep.tool`` for the step's (q, v, qdd).
The controller derives the leader's tool state from the leader's one message per tick
(``leader/state``: q, q̇, q̈) with it, and ``cell simulate`` does the same, so both see the
leader's own bits. Here in ``cell`` because the leader and the controller are two node
packages that may not import each other (test_layers.py).
"""

from __future__ import annotations

import numpy as np

from cell.core.robot import NativeTwin, RobotModel
from cell.core.sync_reference import ToolState

_new = tuple.__new__  # NamedTuples without their Python __new__


class ToolKinematics:
    """The tool state of an arm at (q, q̇, q̈) (module docstring).

    Its own Pinocchio Data (a `NativeTwin` of the robot): it never disturbs another user's.

    Args:
        robot: the arm's RobotModel (a payload changes no kinematics).
    """

    def __init__(self, robot: RobotModel) -> None:
        self._twin = NativeTwin(robot)

    def tool(self, q: np.ndarray, v: np.ndarray, qdd: np.ndarray) -> ToolState:
        """Tool state at (q, q̇, q̈) [rad, rad/s, rad/s²]: pose, J q̇, J q̈ + J̇q̇ (world).

        Raises:
            ValueError: q, v or qdd is not 6 numbers.
        """
        return _new(ToolState, self._twin.arm().tool_state(q, v, qdd))
