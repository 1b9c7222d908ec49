"""Independent ground-truth clearance monitor (coal, signed distances).

What the plant knows and the controller does not: the exact follower configuration, the
exact leader configuration and the scenario's true obstacle poses. Pairs checked:

- every follower capsule vs every obstacle (each convex part of it: a composite union
  splits into parts, `cell.core.coal_geometry.to_coal_parts`),
- every follower capsule vs every leader capsule (monitor_leader),
- the follower's non-adjacent self pairs (`RobotModel.self_pairs`, monitor_self).

Implementation, for the Python cost (NOTES.md): one Pinocchio model of both arms (the
follower with the leader appended, leader joints and frames renamed `leader/...`) and one
`pin.GeometryModel` holding the capsules (`coal.Capsule`, fixed on their link's joint) and
the obstacles (on the universe joint). One `pin.computeDistances(model, data, geom_model,
geom_data, q)` call does the forward kinematics, the placements and all GJK/EPA distances
in C++ and returns the index of the closest pair, so the minimum and the collision flag
cost one readout. Per-pair distances are read from *cached* DistanceResult proxies (≈ 0.2
µs per pair instead of ≈ 1 µs for a fresh proxy); only moving obstacles get a new placement
per check. Signed distance (`enable_signed_distance`): negative = penetration depth.
"""

from __future__ import annotations

import operator
from typing import NamedTuple

import coal
import numpy as np
import pinocchio as pin

from cell.core.coal_geometry import to_coal_parts
from cell.core.obstacles import ObstacleSpecError
from cell.core.robot import RobotModel
from plant_sim.core.errors import WorldError
from plant_sim.core.world import World

KIND_OBSTACLE = 0
KIND_LEADER = 1
KIND_SELF = 2
_GET_D = operator.attrgetter('min_distance')


class ClearanceReport(NamedTuple):
    """Ground-truth clearance at one instant.

    Attributes:
        min_distance_m: smallest signed distance over all pairs [m] (inf if no pairs).
        min_pair: name of that pair (e.g. 'follower/tool~floor').
        collision: any pair below zero (penetration).
        distances_m: (n_pairs,) signed distance of every pair, in `pair_names` order [m]
            (None when per-pair distances were not requested).
    """

    min_distance_m: float
    min_pair: str
    collision: bool
    distances_m: np.ndarray | None


def _capsule_placement(a: np.ndarray, b: np.ndarray) -> tuple[pin.SE3, float]:
    """SE3 of a coal capsule (axis = local z, centred) spanning a -> b, and its length."""
    d = b - a
    length = float(np.linalg.norm(d))
    z = d / length if length > 1e-12 else np.array([0.0, 0.0, 1.0])
    ref = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = ref - z * float(ref @ z)
    x /= np.linalg.norm(x)
    y = np.array([z[1] * x[2] - z[2] * x[1], z[2] * x[0] - z[0] * x[2],
                  z[0] * x[1] - z[1] * x[0]])
    return pin.SE3(np.column_stack([x, y, z]), 0.5 * (a + b)), length


def _capsules_in_joint_frames(
        robot: RobotModel) -> list[tuple[str, int, pin.SE3, float, float]]:
    """(name, joint id, placement in the joint frame, radius, length) of each capsule."""
    q0 = np.zeros(robot.nq)
    seg = robot.segments(q0)  # runs the forward kinematics on robot.data
    out = []
    for i, c in enumerate(robot.capsules):
        jid = robot.model.frames[robot.model.getFrameId(c.link_a)].parentJoint
        oMi = robot.data.oMi[jid]
        pl, length = _capsule_placement(oMi.actInv(seg.a[i]), oMi.actInv(seg.b[i]))
        out.append((c.name, int(jid), pl, float(c.radius_m), length))
    return out


def _renamed(model: pin.Model, prefix: str) -> pin.Model:
    m = pin.Model(model)
    for i in range(1, m.njoints):
        m.names[i] = prefix + m.names[i]
    for f in m.frames:
        f.name = prefix + f.name
    return m


class ClearanceMonitor:
    """Signed distances follower vs obstacles, leader and itself (module docstring).

    Args:
        follower: the follower's RobotModel (capsules, self pairs, base pose).
        world: the scenario's ground truth.
        leader: the leader's RobotModel (None: the leader is not checked).
        self_pairs: check the follower's non-adjacent self pairs.
    """

    def __init__(self, follower: RobotModel, world: World, leader: RobotModel | None = None,
                 *, self_pairs: bool = True) -> None:
        self.world = world
        self.nq_follower = follower.nq
        self.nq_leader = leader.nq if leader is not None else 0
        if leader is not None:
            model = pin.appendModel(follower.model, _renamed(leader.model, 'leader/'), 0,
                                    pin.SE3.Identity())
        else:
            model = pin.Model(follower.model)
        self.model = model
        self.data = model.createData()
        gm = pin.GeometryModel()
        f_ids = []
        for name, jid, pl, r, length in _capsules_in_joint_frames(follower):
            f_ids.append((name, gm.addGeometryObject(
                pin.GeometryObject(f'follower/{name}', jid, pl, coal.Capsule(r, length)))))
        l_ids = []
        if leader is not None:
            off = follower.model.njoints - 1
            for name, jid, pl, r, length in _capsules_in_joint_frames(leader):
                l_ids.append((name, gm.addGeometryObject(pin.GeometryObject(
                    f'leader/{name}', jid + off, pl, coal.Capsule(r, length)))))
        # Obstacles: one geometry object per convex part, on the universe joint.
        # moving parts: (obstacle index, geometry id, part pose in the obstacle or None = I)
        moving_parts: list[tuple[int, int, np.ndarray | None]] = []
        obstacle_geoms: list[tuple[str, int, int]] = []  # (pair label, obstacle id, gid)
        states = world.states(0.0)
        for k, w in enumerate(states):
            o = w.obstacle
            try:
                parts = to_coal_parts(o.shape)
            except ObstacleSpecError as exc:
                raise WorldError(f'obstacle {o.id} ({o.name}) has no coal geometry for the '
                                 f'monitor: {exc}') from exc
            for j, part in enumerate(parts):
                label = o.name if len(parts) == 1 else f'{o.name}#{j}'
                T = w.pose @ part.pose
                gid = gm.addGeometryObject(pin.GeometryObject(
                    f'obstacle/{label}', 0, pin.SE3(T[:3, :3].copy(), T[:3, 3].copy()),
                    part.geometry))
                obstacle_geoms.append((label, o.id, gid))
                if world.moving[k]:
                    pp = np.asarray(part.pose, dtype=float)
                    moving_parts.append(
                        (k, gid, None if np.array_equal(pp, np.eye(4)) else pp))
        names, kinds, obst_ids = [], [], []
        for fname, fg in f_ids:
            for label, oid, gid in obstacle_geoms:
                gm.addCollisionPair(pin.CollisionPair(fg, gid))
                names.append(f'follower/{fname}~{label}')
                kinds.append(KIND_OBSTACLE)
                obst_ids.append(oid)
            for lname, lg in l_ids:
                gm.addCollisionPair(pin.CollisionPair(fg, lg))
                names.append(f'follower/{fname}~leader/{lname}')
                kinds.append(KIND_LEADER)
                obst_ids.append(-1)
        if self_pairs:
            for a, b in follower.self_pairs:
                gm.addCollisionPair(pin.CollisionPair(f_ids[int(a)][1], f_ids[int(b)][1]))
                names.append(f'follower/{f_ids[int(a)][0]}~follower/{f_ids[int(b)][0]}')
                kinds.append(KIND_SELF)
                obst_ids.append(-1)
        self.geom_model = gm
        self.geom_data = pin.GeometryData(gm)
        for req in self.geom_data.distanceRequests:
            req.enable_signed_distance = True  # (coal 3 always computes nearest points)
        self.pair_names: tuple[str, ...] = tuple(names)
        self.pair_kinds = np.array(kinds, dtype=int)
        self.pair_obstacle_ids = np.array(obst_ids, dtype=int)
        self._results = list(self.geom_data.distanceResults)  # cached proxies
        objs = gm.geometryObjects  # cached proxies of the moving obstacles' geometry objects
        self._moving_objs = [(k, objs[gid], pp) for k, gid, pp in moving_parts]
        self._q = np.zeros(self.model.nq)
        self.checks = 0

    @property
    def n_pairs(self) -> int:
        """Number of checked pairs."""
        return len(self.pair_names)

    def check(self, t_s: float, q_follower: np.ndarray, q_leader: np.ndarray | None = None,
              *, per_pair: bool = True) -> ClearanceReport:
        """Signed clearance at t_s [s] for the given follower (and leader) joint positions.

        Args:
            t_s: time of the obstacle poses [s].
            q_follower: follower joint positions [rad].
            q_leader: leader joint positions [rad] (required when a leader is monitored).
            per_pair: also read every pair's distance (else distances_m is None).
        """
        nf = self.nq_follower
        self._q[:nf] = q_follower
        if self.nq_leader:
            if q_leader is None:
                raise WorldError('the monitor checks the leader: q_leader is required')
            self._q[nf:] = q_leader
        if self._moving_objs:
            states = self.world.states(t_s)
            SE3 = pin.SE3
            for k, obj, part_pose in self._moving_objs:
                s = states[k].state
                if part_pose is None:
                    obj.placement = SE3(s.rotation, s.position)
                else:
                    T = states[k].pose @ part_pose
                    obj.placement = SE3(T[:3, :3].copy(), T[:3, 3].copy())
        self.checks += 1
        if not self._results:
            return ClearanceReport(float('inf'), '', False,
                                   np.zeros(0) if per_pair else None)
        i = pin.computeDistances(self.model, self.data, self.geom_model, self.geom_data,
                                 self._q)
        d_min = self._results[i].min_distance
        dist = (np.fromiter(map(_GET_D, self._results), float, len(self._results))
                if per_pair else None)
        return ClearanceReport(float(d_min), self.pair_names[i], bool(d_min < 0.0), dist)

    def nearest_points(self, pair: int) -> tuple[np.ndarray, np.ndarray]:
        """World nearest points (on the follower side, on the other side) of a pair [m].

        Valid for the last `check` (e.g. for the closest-pair marker line).
        """
        r = self._results[pair]
        return np.array(r.getNearestPoint1()), np.array(r.getNearestPoint2())

    def min_per_obstacle(self, distances_m: np.ndarray) -> dict[int, float]:
        """Smallest follower distance to each obstacle id [m] from a per-pair vector."""
        out: dict[int, float] = {}
        for oid in self.world.ids:
            m = self.pair_obstacle_ids == oid
            out[oid] = float(distances_m[m].min()) if m.any() else float('inf')
        return out
