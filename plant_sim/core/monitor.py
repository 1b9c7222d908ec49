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
cost one readout. Signed distance (`enable_signed_distance`): negative = penetration depth.

The Python around that call, per check (NOTES.md: pulling 60 distances through the bindings
costs 40-55 µs): only the moving obstacles get a new placement, written by one compiled
call (`fast_world.write_placements`) from the World's motion rows into a numpy view of the
geometry objects' placements; every pair's distance is read by one copy of a strided view
of the DistanceResults' `min_distance`. Both views look at the memory of the models' C++
vectors, so the geometry model must not change after construction. They are built from the
addresses the bindings hand out (a placement's rotation and translation, a result's
`normal`) and checked against the bindings' values (the placements at construction, the
distances in the first checks); where a check fails (another Pinocchio or coal layout) the
monitor uses the bindings instead (`pin.SE3` per moving geometry, a cached DistanceResult
proxy per pair: the same numbers, slower).
"""

from __future__ import annotations

import ctypes
import operator
from typing import NamedTuple

import coal
import numpy as np
import pinocchio as pin

from cell.core.coal_geometry import to_coal_parts
from cell.core.obstacles import ObstacleSpecError
from cell.core.robot import RobotModel
from plant_sim.core.errors import WorldError
from plant_sim.core.fast_world import write_placements
from plant_sim.core.world import World

KIND_OBSTACLE = 0
KIND_LEADER = 1
KIND_SELF = 2
_GET_D = operator.attrgetter('min_distance')
# coal 3's DistanceResult: min_distance is the double just before `normal` (a field the
# bindings hand out as a view of the result's memory) [bytes]; checked in the first checks
_MIN_DISTANCE_BEFORE_NORMAL = 8
_VERIFY_CHECKS = 3  # first checks that compare the distance view with the proxies
_new = tuple.__new__  # NamedTuples without their Python __new__
_NO_Q = np.zeros(0)
_NO_ROWS = np.zeros((0, 40))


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


def _strided_view(addresses: list[int], width: int) -> np.ndarray | None:
    """(n, width) float64 view of `width` doubles at each address, if equally spaced.

    The addresses are one field of the consecutive elements of a C++ std::vector (their
    spacing the element size); None if they are not.
    """
    n = len(addresses)
    if n == 0:
        return None
    stride = addresses[1] - addresses[0] if n > 1 else 8 * width
    if stride < 8 * width or any(a != addresses[0] + i * stride
                                 for i, a in enumerate(addresses)):
        return None
    buf = (ctypes.c_char * ((n - 1) * stride + 8 * width)).from_address(addresses[0])
    return np.ndarray((n, width), np.float64, buf, 0, (stride, 8))


def _placement_view(gm: pin.GeometryModel) -> np.ndarray | None:
    """(ngeoms, 12) view of the geometry objects' placements: R column major (0-8), t.

    None unless each placement is an SE3's memory as Eigen lays it out (a column-major
    rotation, then the translation) and the view reads back every placement.
    """
    objs = gm.geometryObjects
    pls = [objs[g].placement for g in range(gm.ngeoms)]
    rot = [pl.rotation for pl in pls]
    if any(r.strides != (8, 24) or pl.translation.ctypes.data != r.ctypes.data + 72
           for r, pl in zip(rot, pls)):
        return None
    P = _strided_view([r.ctypes.data for r in rot], 12)
    if P is None or not all(
            np.array_equal(P[g, :9], pl.rotation.reshape(-1, order='F'))
            and np.array_equal(P[g, 9:], pl.translation) for g, pl in enumerate(pls)):
        return None
    return P


def _distance_view(results: list) -> np.ndarray | None:
    """(n_pairs,) view of the DistanceResults' min_distance (checked by the caller)."""
    view = _strided_view([r.normal.ctypes.data - _MIN_DISTANCE_BEFORE_NORMAL for r in results],
                         1)
    return None if view is None else view[:, 0]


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
        self._q = np.zeros(self.model.nq)
        self.checks = 0
        # moving parts: (motion row, geometry id) placed by write_placements; parts with a
        # pose in their obstacle (composites) placed through the bindings
        row_of = {k: j for j, k in enumerate(world.moving_indices)}
        plain = [(row_of[k], gid) for k, gid, pp in moving_parts if pp is None]
        objs = gm.geometryObjects  # (cached proxies)
        self._composite_parts = [(row_of[k], objs[gid], pp) for k, gid, pp in moving_parts
                                 if pp is not None]
        self._moving = bool(moving_parts)
        P = _placement_view(gm) if plain else None
        self._plain_parts: list[tuple[int, pin.GeometryObject]] = []
        if P is None:  # no view: a pin.SE3 per moving geometry (write_placements sets q only)
            self._plain_parts = [(j, objs[gid]) for j, gid in plain]
            plain, P = [], np.zeros((0, 12))
        self._placements = P
        self._place_src = np.array([j for j, _ in plain], dtype=np.int64)
        self._place_dst = np.array([g for _, g in plain], dtype=np.int64)
        self._distances = _distance_view(self._results) if self._results else None
        # checks left in which the view is compared with the proxies (in `check`: a
        # computeDistances here would change the GJK warm starts of the first checks)
        self._unverified = _VERIFY_CHECKS if self._distances is not None else 0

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
        if self.nq_leader:
            if q_leader is None:
                raise WorldError('the monitor checks the leader: q_leader is required')
        else:
            q_leader = _NO_Q
        rows = self.world.motion_rows(t_s) if self._moving else _NO_ROWS
        if len(q_follower) != self.nq_follower or len(q_leader) != self.nq_leader:
            raise WorldError(f'the monitor needs {self.nq_follower} follower and '
                             f'{self.nq_leader} leader joint positions, got '
                             f'{len(q_follower)} and {len(q_leader)}')
        try:
            write_placements(q_follower, q_leader, self._q, rows, self._place_src,
                             self._place_dst, self._placements)
        except TypeError:  # not float arrays (lists, integers): their values as floats
            write_placements(np.asarray(q_follower, dtype=float).reshape(-1),
                             np.asarray(q_leader, dtype=float).reshape(-1), self._q, rows,
                             self._place_src, self._place_dst, self._placements)
        for j, obj in self._plain_parts:
            obj.placement = pin.SE3(rows[j, 3:12].reshape(3, 3), rows[j, 0:3])
        for j, obj, part_pose in self._composite_parts:
            T = rows[j, 24:40].reshape(4, 4) @ part_pose
            obj.placement = pin.SE3(T[:3, :3].copy(), T[:3, 3].copy())
        self.checks += 1
        if not self._results:
            return ClearanceReport(float('inf'), '', False,
                                   np.zeros(0) if per_pair else None)
        i = pin.computeDistances(self.model, self.data, self.geom_model, self.geom_data,
                                 self._q)
        if self._unverified:
            self._verify_distances()
        if self._distances is not None:
            dist = self._distances.copy() if per_pair else None
            d_min = float(self._distances[i])
        else:
            dist = (np.fromiter(map(_GET_D, self._results), float, len(self._results))
                    if per_pair else None)
            d_min = self._results[i].min_distance
        return _new(ClearanceReport, (d_min, self.pair_names[i], d_min < 0.0, dist))

    def _verify_distances(self) -> None:
        """Compare the distance view with the proxies; on a mismatch use the proxies."""
        self._unverified -= 1
        d = np.fromiter(map(_GET_D, self._results), float, len(self._results))
        if self._distances is not None and d.tobytes() != self._distances.tobytes():
            self._distances = None
            self._unverified = 0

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
