"""Initial joint configuration of a KR16 from a desired world tool pose (thesis IK, 3.2).

The follower (and the simulated leader) start at rest at the joint configuration that puts
their end-effector frame at a desired world pose: the thesis IK (`RobotModel.
inverse_kinematics`, up to 8 solutions for the flange/tool0 pose in the base frame) plus the
2π-equivalents of each joint that stay inside the limits (A4 and A6 turn ±350°, A1 ±185°),
filtered by the joint position limits and an elbow choice (`RobotModel.elbow_up`), nearest
to a preferred configuration. Thesis 7.5 runs the same scenario from the elbow-up and the
elbow-down solution.

When the end-effector frame is not tool0 (the follower's camera), the fixed tool0 -> ee
transform on link_6 is removed first, so the pose asked for is the ee frame's.
"""

from __future__ import annotations

import itertools
import math
from typing import Any, NamedTuple, Sequence

import numpy as np

from cell.core.robot import RobotModel
from cell.core.transforms import invert, matrix_to_rpy_thesis

ELBOWS = ('up', 'down', 'any')
# KUKA HOME (0, -90°, 90°, 0, 0, 0): the default preferred configuration [rad].
HOME_Q_RAD = np.array([0.0, -math.pi / 2, math.pi / 2, 0.0, 0.0, 0.0])
_FK_TOL_M = 1e-6


class InitialPoseError(ValueError):
    """No admissible joint configuration reaches the pose (the message names the pose).

    Attributes:
        name: what the pose is (e.g. 'follower initial pose').
        pose: the 4x4 world pose asked for.
        reason: why it failed.
    """

    def __init__(self, name: str, pose: np.ndarray, reason: str) -> None:
        """Build the message 'name at xyz [m], rpy [rad] is unreachable: reason'."""
        self.name = name
        self.pose = np.asarray(pose, dtype=float)
        self.reason = reason
        super().__init__(f'{name} {describe_pose(self.pose)} is unreachable: {reason}')


class InitialPose(NamedTuple):
    """The chosen configuration and what it was chosen from.

    Attributes:
        q: joint positions [rad].
        elbow_up: whether q is an elbow-up configuration.
        candidates: number of admissible configurations (limits and elbow) found.
        distance_rad: Euclidean distance of q to the preferred configuration [rad].
    """

    q: np.ndarray
    elbow_up: bool
    candidates: int
    distance_rad: float


def describe_pose(T: np.ndarray) -> str:
    """'at xyz [x, y, z] m, rpy(thesis) [phi, theta, psi] rad' for error messages."""
    T = np.asarray(T, dtype=float)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        return f'{T!r}'
    xyz = ', '.join(f'{v:.4f}' for v in T[:3, 3])
    rpy = ', '.join(f'{v:.4f}' for v in matrix_to_rpy_thesis(T[:3, :3]))
    return f'at xyz [{xyz}] m, rpy(thesis zyx) [{rpy}] rad'


def tool0_in_base(robot: RobotModel, T_ee_world: np.ndarray) -> np.ndarray:
    """The tool0 pose in base_link coordinates that puts the ee frame at T_ee_world."""
    q0 = np.zeros(robot.nq)
    T_t0 = robot.frame_pose(q0, 'tool0')
    T_ee = robot.frame_pose(q0)
    T_t0_ee = invert(T_t0) @ T_ee  # fixed on link_6
    return invert(robot.base_pose) @ np.asarray(T_ee_world, dtype=float) @ invert(T_t0_ee)


def _variants(q: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> list[np.ndarray]:
    """All 2π-shifts of each joint of q that stay within [lower, upper]."""
    per_joint = []
    for x, lo, hi in zip(q, lower, upper):
        vals = [x + k * 2.0 * math.pi for k in (-1, 0, 1)]
        per_joint.append([v for v in vals if lo - 1e-12 <= v <= hi + 1e-12])
    return [np.array(c) for c in itertools.product(*per_joint)]


def initial_configuration(robot: RobotModel, T_ee_world: np.ndarray, *, elbow: str = 'up',
                          preferred_q: Sequence[float] | None = None,
                          name: str = 'initial pose') -> InitialPose:
    """Joint configuration whose ee frame is at T_ee_world, by the thesis IK (3.2).

    Args:
        robot: the robot (its base pose and ee frame are used).
        T_ee_world: desired 4x4 world pose of the robot's end-effector frame.
        elbow: 'up', 'down' or 'any' (RobotModel.elbow_up).
        preferred_q: configuration to be nearest to [rad] (default KUKA HOME).
        name: what the pose is, for the error message.

    Returns:
        The admissible configuration nearest to preferred_q (Euclidean in joint space).

    Raises:
        InitialPoseError: the pose is out of reach, no solution is within the joint limits,
            or none has the requested elbow; the message names the pose and the reason.
    """
    if elbow not in ELBOWS:
        raise ValueError(f'elbow must be one of {ELBOWS}, got {elbow!r}')
    T = np.asarray(T_ee_world, dtype=float)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise InitialPoseError(name, T, 'the pose is not a finite 4x4 matrix')
    pref = HOME_Q_RAD if preferred_q is None else np.asarray(preferred_q, dtype=float)
    T_base = tool0_in_base(robot, T)
    ik = robot.inverse_kinematics(T_base, q1_last=float(pref[0]), q4_last=float(pref[3]))
    if len(ik.solutions) == 0:
        raise InitialPoseError(name, T, ik.reason)
    lo, hi = robot.limits.lower, robot.limits.upper
    admissible, other_elbow = [], 0
    for sol in ik.solutions:
        for q in _variants(sol, lo, hi):
            T_fk = robot.frame_pose(q)
            if (np.abs(T_fk[:3, 3] - T[:3, 3]).max() > _FK_TOL_M
                    or np.abs(T_fk[:3, :3] - T[:3, :3]).max() > 1e-6):
                continue  # a degenerate branch of the analytic IK: not this pose
            up = robot.elbow_up(q)
            if elbow == 'any' or up == (elbow == 'up'):
                admissible.append((float(np.linalg.norm(q - pref)), q, up))
            else:
                other_elbow += 1
    if not admissible:
        if other_elbow:
            other = 'down' if elbow == 'up' else 'up'
            reason = (f'no elbow-{elbow} solution within the joint limits '
                      f'({other_elbow} elbow-{other} ones exist)')
        else:
            reason = (f'none of the {len(ik.solutions)} IK solutions is within the joint '
                      f'limits')
        raise InitialPoseError(name, T, reason)
    admissible.sort(key=lambda x: x[0])
    d, q, up = admissible[0]
    return InitialPose(q.copy(), bool(up), len(admissible), d)


def configuration_from_spec(robot: RobotModel, spec: Any, T_ee_world: np.ndarray, *,
                            preferred_q: Sequence[float] | None = None,
                            name: str = 'initial pose') -> InitialPose:
    """Resolve a scenario's `initial:` entry: 'elbow_up' | 'elbow_down' | {q_deg | q_rad}.

    An explicit configuration is checked against the joint limits (not against the pose:
    a scenario may start the robot away from the reference on purpose, DESIGN.md 2.1).

    Raises:
        InitialPoseError: unreachable pose, or an explicit q outside the limits.
        ValueError: a malformed spec (the message names it).
    """
    if spec is None:
        spec = 'elbow_up'
    if isinstance(spec, str):
        elbows = {'elbow_up': 'up', 'elbow_down': 'down', 'any': 'any', 'up': 'up',
                  'down': 'down'}
        if spec not in elbows:
            raise ValueError(f'{name}: initial must be elbow_up | elbow_down | any | '
                             f'{{q_deg: [6]}} | {{q_rad: [6]}}, got {spec!r}')
        return initial_configuration(robot, T_ee_world, elbow=elbows[spec],
                                     preferred_q=preferred_q, name=name)
    if isinstance(spec, dict) and len(spec) == 1 and ('q_deg' in spec or 'q_rad' in spec):
        key = next(iter(spec))
        try:
            q = np.asarray(spec[key], dtype=float).reshape(-1)
        except (TypeError, ValueError) as exc:
            raise ValueError(f'{name}: initial.{key} must be 6 numbers') from exc
        if q.shape != (robot.nq,) or not np.all(np.isfinite(q)):
            raise ValueError(f'{name}: initial.{key} must be 6 finite numbers, got '
                             f'{spec[key]!r}')
        if key == 'q_deg':
            q = np.radians(q)
        lo, hi = robot.limits.lower, robot.limits.upper
        bad = np.flatnonzero((q < lo - 1e-12) | (q > hi + 1e-12))
        if bad.size:
            j = int(bad[0])
            raise InitialPoseError(name, robot.frame_pose(q),
                                   f'initial.{key}[{j}] = {q[j]:.4f} rad is outside '
                                   f'[{lo[j]:.4f}, {hi[j]:.4f}]')
        pref = HOME_Q_RAD if preferred_q is None else np.asarray(preferred_q, dtype=float)
        return InitialPose(q, bool(robot.elbow_up(q)), 1, float(np.linalg.norm(q - pref)))
    raise ValueError(f'{name}: initial must be elbow_up | elbow_down | any | {{q_deg: [6]}} | '
                     f'{{q_rad: [6]}}, got {spec!r}')


def follower_start(follower: RobotModel, leader_tool_pose: np.ndarray, sync_offset: np.ndarray,
                   spec: Any = 'elbow_up', *,
                   preferred_q: Sequence[float] | None = None) -> InitialPose:
    """The follower's initial configuration for a leader starting at `leader_tool_pose`.

    The desired follower ee pose is the leader tool pose composed with the cell's
    synchronization offset (config/cell.yaml), resolved with `configuration_from_spec`
    (the scenario's `follower.initial`).
    """
    T = np.asarray(leader_tool_pose, dtype=float) @ np.asarray(sync_offset, dtype=float)
    return configuration_from_spec(follower, spec, T, preferred_q=preferred_q,
                                   name='follower initial pose')
