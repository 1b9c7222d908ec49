"""The cell's real geometry for `cell stress`: both arms' collision meshes as coal bodies.

The follower's fixed column, and the coal distances of obstacles to them (cached per process).
"""

from __future__ import annotations

import functools
import math
from typing import Any, NamedTuple, Sequence

import numpy as np

from leader_follower_cell.stress.rules import StressError


class _Body(NamedTuple):
    frame_id: int
    placement: np.ndarray  # 4x4 pose of the geometry in the link frame
    geometry: Any  # coal geometry
    centre_local: np.ndarray  # (3,) mean of the shape's points in the link frame


class Arm:
    """A robot with its real shape (the URDF's collision meshes) as coal bodies."""

    def __init__(self, placement: Any) -> None:
        import pinocchio as pin

        from cell.core.robot import load_robot
        from cell.core.robot_shape import load_robot_shape

        self.robot = load_robot(placement)
        self.shapes = load_robot_shape(placement.urdf)
        model = self.robot.model
        self._data = model.createData()
        self._pin = pin
        self.bodies = [_Body(model.getFrameId(s.link), np.asarray(s.placement, float),
                             s.geometry, np.asarray(s.points, float).mean(axis=0))
                       for s in self.shapes]

    def body_poses(self, q: np.ndarray) -> list[np.ndarray]:
        """World poses (4x4) of the bodies' geometries at q."""
        model, data = self.robot.model, self._data
        self._pin.framesForwardKinematics(model, data, np.asarray(q, float))
        return [data.oMf[b.frame_id].homogeneous @ b.placement for b in self.bodies]

    def body_centres(self, q: np.ndarray) -> list[np.ndarray]:
        """World positions of the bodies' point centroids at q [m]."""
        model, data = self.robot.model, self._data
        self._pin.framesForwardKinematics(model, data, np.asarray(q, float))
        return [data.oMf[b.frame_id].homogeneous[:3, :3] @ b.centre_local
                + data.oMf[b.frame_id].translation for b in self.bodies]

    def tool_speed_mps(self, q: np.ndarray) -> float:
        """Tool (ee frame) speed reachable within the joint speed limits at q [m/s].

        The smallest over the world axes of the box-limited minimum-norm joint speed:
        u -> 1 / max_i |(J_v^+ u)_i| / qdot_max_i.
        """
        J = self.robot.frame_jacobian(np.asarray(q, float))[:3]
        vmax = self.robot.limits.velocity
        Jp = np.linalg.pinv(J)
        return float(min(1.0 / np.max(np.abs(Jp @ u) / vmax) for u in np.eye(3)))


class CellGeometry:
    """The cell: both arms, the sync offset, the follower's fixed column."""

    def __init__(self) -> None:
        import coal

        from cell.core.cell_config import load_cell_config

        self.cell = load_cell_config()
        self.follower = Arm(self.cell.follower)
        self.leader = Arm(self.cell.leader)
        # the fixed column: base_link and link_1 (which only turns about A1, the base z axis)
        robot = self.follower.robot
        base_inv = np.linalg.inv(robot.base_pose)
        q0 = np.zeros(robot.nq)
        pts = []
        for s in self.follower.shapes:
            if s.link in ('base_link', 'link_1'):
                T = base_inv @ robot.frame_pose(q0, s.link)
                p = np.asarray(s.points, float)
                pts.append(p @ T[:3, :3].T + T[:3, 3])
        if not pts:
            raise StressError('the follower URDF has no collision shape on base_link/link_1')
        P = np.vstack(pts)
        self.column_radius_m = float(np.max(np.hypot(P[:, 0], P[:, 1])))
        z0, z1 = float(P[:, 2].min()), float(P[:, 2].max())
        self.column = coal.Cylinder(self.column_radius_m, z1 - z0)
        T = robot.base_pose.copy()
        T[:3, 3] = robot.base_pose[:3, 3] + robot.base_pose[:3, 2] * 0.5 * (z0 + z1)
        self.column_pose = T


@functools.lru_cache(maxsize=1)
def cell_geometry() -> CellGeometry:
    """The cell's geometry, built once per process (loading the meshes takes a while)."""
    return CellGeometry()


def coal_distance(g1: Any, T1: np.ndarray, g2: Any, T2: np.ndarray) -> float:
    """Signed distance of two coal geometries at world poses T1, T2 [m] (< 0: overlap)."""
    import coal

    from cell.core.coal_geometry import to_transform

    res = coal.DistanceResult()
    return float(coal.distance(g1, to_transform(T1), g2, to_transform(T2),
                               coal.DistanceRequest(), res))


def obstacle_distance(parts: Sequence[Any], pose: np.ndarray, geometry: Any,
                      T: np.ndarray) -> float:
    """Distance of an obstacle (its convex coal parts at `pose`) to one geometry [m]."""
    return min(coal_distance(p.geometry, pose @ p.pose, geometry, T) for p in parts)


def arm_distance(parts: Sequence[Any], pose: np.ndarray, arm: Arm,
                 body_poses: Sequence[np.ndarray]) -> float:
    """Distance of an obstacle (coal parts at `pose`) to an arm's bodies at `body_poses` [m]."""
    return min(obstacle_distance(parts, pose, b.geometry, T)
               for b, T in zip(arm.bodies, body_poses))


def clearances(geo: CellGeometry, obstacle: Any, follower0: Sequence[np.ndarray],
               times: np.ndarray, leader_poses: Sequence[Sequence[np.ndarray]]
               ) -> tuple[float, float, float]:
    """An obstacle's distances to the robots [m]: (start, column, leader).

    start: at t = 0 to the follower's meshes (at poses follower0); column and leader: the
    least over `times` to the fixed column and to the leader's meshes (inf for a half-space).
    """
    from cell.core.coal_geometry import to_coal_parts
    from cell.core.obstacles import HalfSpace

    parts = to_coal_parts(obstacle.shape)
    half = isinstance(obstacle.shape, HalfSpace)
    start = arm_distance(parts, obstacle.state(0.0).pose(), geo.follower, follower0)
    column = leader = math.inf
    for t, lp in zip(times, leader_poses):
        P = obstacle.state(float(t)).pose()
        column = min(column, obstacle_distance(parts, P, geo.column, geo.column_pose))
        if not half:
            leader = min(leader, arm_distance(parts, P, geo.leader, lp))
    return start, column, leader


class CoalPart(NamedTuple):
    """A coal geometry at a pose (4x4) in its obstacle's frame, as `to_coal_parts` gives."""

    geometry: Any
    pose: np.ndarray = np.eye(4)
