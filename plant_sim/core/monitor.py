"""Independent ground-truth clearance monitor on the robot's real shape (coal, signed).

What the plant knows and the controller does not: the exact follower configuration, the
exact leader configuration, the scenario's true obstacle poses, and the robot's real shape
(the KR 16-2's convex collision meshes and the camera tool's cylinder,
`cell.core.robot_shape.load_robot_shape`), not the controller's capsules. Mesh pairs (the
ground truth: `ClearanceReport.min_distance_m`, `collision`, `distances_m`):

- every follower shape vs every obstacle (each convex part of it: a composite union splits
  into parts, `cell.core.obstacles.convex_parts`),
- every follower shape vs every leader shape (monitor_leader),
- the follower's self pairs (monitor_self): every pair of shapes on bodies that are neither
  the same nor joined by one joint (`robot_shape.non_adjacent_pairs`), together with the
  pairs of the capsule file's ``shape_self_pairs`` (`robot_shape.load_shape_self_pairs`;
  adjacent pairs listed there are added, none of the others is ever dropped).

The controller's own view is kept beside it (`ClearanceReport.capsule_min_distance_m`):
the smallest signed distance over the controller's capsules against the same obstacles,
the leader's capsules and the capsule self pairs (`RobotModel.self_pairs`).

One call per check into C++ (`plant_sim/core/_mesh_clearance.cpp`): both arms' forward
kinematics (Pinocchio, on twins of the RobotModels' models), every body's placement (the
moving obstacles' from the World's motion rows) and the pairs' signed distances (coal GJK,
EPA for overlapping shapes: negative = penetration depth). A conservative broad phase: each
body is contained in a bounding capsule (`bounding_capsule`; a half-space is its plane), and
two bounds' distance never exceeds the bodies' signed distance (containment: a penetration
of the contents is no deeper than that of their containers, and capsule-capsule and
capsule-plane signed distances are exact in closed form). A mesh pair whose bound exceeds
`exact_below_m` reports that bound, every other pair its exact distance, and the smallest
value is always made exact: the minimum, its pair and the collision flag are those of the
exact computation on every pair (test_mesh_monitor.py compares them with coal.distance on
every pair); per-pair values above exact_below_m are lower bounds. Without per-pair readout
(`check(per_pair=False)`) only the minimum is computed: the pairs in the order of their
bounds, until the next bound is not below the smallest distance found.

Obstacle meshes that are not convex (coal_geometry's intersection meshes can be off by
centimetres) are replaced by the convex hull of their vertices (`convex_mesh`): coal's GJK
on a non-convex "Convex" reports distances that are too large.

Cost (bench/bench_plant.py): 30-50 us a check on the recorded states of the sphere
scenarios (the committed capsule monitor: ~20 us), 130-170 us for the bench's arms thrust
into each other (mesh-mesh EPA); `plant_sim` checks every tick, per-pair values every
`clearance_decimation` ticks.
"""

from __future__ import annotations

import math
from typing import NamedTuple, Sequence

import coal
import numpy as np

from cell.core.cell_config import CellConfig
from cell.core.coal_geometry import KIND_CONVEX, KIND_CYLINDER, KIND_HALF, part_spec
from cell.core.obstacles import convex_parts, ObstacleSpecError
from cell.core.robot import load_robot, RobotModel
from cell.core.robot_shape import (body_joints, BodyShape, CONVEXITY_TOLERANCE_M,
                                   convexity_violation, load_robot_shape,
                                   load_shape_self_pairs, non_adjacent_pairs)
from plant_sim.core import _mesh_clearance as _mc
from plant_sim.core.errors import WorldError
from plant_sim.core.world import World

KIND_OBSTACLE = 0
KIND_LEADER = 1
KIND_SELF = 2
# Mesh pairs whose broad-phase bound is above this get the bound, not an exact distance [m]
# (the minimum is exact regardless). An exact mesh pair costs 2-40 us (mesh-mesh pairs with
# the leader and self pairs the most): at 0.5 m about 65 of the 164 pairs of
# bench/bench_plant.py were exact, 250-400 us a check; at 0.1 m the plot of `cell report`
# shows the pairs' bounds above 0.1 m (conservative) and their exact values below.
EXACT_BELOW_M = 0.1
_KIND_SPHERE, _KIND_BOX, _KIND_CAPSULE = _mc.KIND_SPHERE, _mc.KIND_BOX, _mc.KIND_CAPSULE
_NO_ROWS = np.zeros((0, 40))
_ZERO4 = np.zeros(4)
_new = tuple.__new__  # NamedTuples without their Python __new__


class ClearanceReport(NamedTuple):
    """Ground-truth clearance at one instant.

    Attributes:
        min_distance_m: smallest signed distance over the mesh pairs [m] (inf if none).
        min_pair: name of that pair (e.g. 'follower/link_2~sphere_b').
        collision: a mesh pair below zero (penetration of the real shapes).
        distances_m: (n_pairs,) signed distance of every mesh pair in `pair_names` order,
            exact below the monitor's exact_below_m, a lower bound above it [m] (None when
            per-pair distances were not requested).
        capsule_min_distance_m: smallest signed distance over the controller's capsule
            pairs [m] (its view of the world; inf if none).
        capsule_min_pair: name of that pair (e.g. 'follower/forearm~sphere_b').
    """

    min_distance_m: float
    min_pair: str
    collision: bool
    distances_m: np.ndarray | None
    capsule_min_distance_m: float
    capsule_min_pair: str


class MonitorShapes(NamedTuple):
    """The real shape of an arm for the monitor: its bodies and the self pairs to check.

    Attributes:
        shapes: the URDF's collision elements (`robot_shape.load_robot_shape`).
        self_pairs: pairs of `BodyShape.name`s checked for self collision.
    """

    shapes: tuple[BodyShape, ...]
    self_pairs: tuple[tuple[str, str], ...]


def monitor_shapes(robot: RobotModel, urdf: str, capsule_file: str | None = None
                   ) -> MonitorShapes:
    """The real shape of an arm and its self pairs (module docstring).

    Args:
        robot: the arm's RobotModel (its joint tree decides which bodies are adjacent).
        urdf: the arm's URDF (its `<collision>` elements).
        capsule_file: the capsule YAML whose ``shape_self_pairs`` are added to the
            non-adjacent pairs (None, or a file without the key: only those).

    Raises:
        WorldError: a listed self pair names a shape the URDF does not have.
    """
    shapes = load_robot_shape(urdf)
    pairs = non_adjacent_pairs(robot.model, shapes)
    listed = load_shape_self_pairs(capsule_file) if capsule_file is not None else None
    names = {s.name for s in shapes}
    have = {frozenset(p) for p in pairs}
    for i, (a, b) in enumerate(listed or ()):
        if a not in names or b not in names or a == b:
            raise WorldError(f'{capsule_file}: shape_self_pairs[{i}] = [{a}, {b}] does not '
                             f'name two shapes of {urdf} (shapes: {sorted(names)})')
        if frozenset((a, b)) not in have:
            have.add(frozenset((a, b)))
            pairs.append((a, b))
    return MonitorShapes(tuple(shapes), tuple(pairs))


def bounding_capsule(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """A capsule (segment a-b, radius) that contains every point (hence their hull) [m].

    Along the points' principal axis: for a radius r at least the largest distance of a
    point from the axis line, the shortest segment on the line within r of every point runs
    from max(t_i - s_i) to min(t_i + s_i) reversed, s_i = sqrt(r² - ρ_i²) (t_i the points'
    coordinates along the axis, ρ_i their distances from it); of a few radii, the capsule
    of least volume. Grown by 1e-9 m against rounding.
    """
    P = np.asarray(points, dtype=float).reshape(-1, 3)
    c = P.mean(axis=0)
    X = P - c
    _, _, vt = np.linalg.svd(X, full_matrices=False)
    u = vt[0]
    t = X @ u
    rho = np.linalg.norm(X - np.outer(t, u), axis=1)
    r0 = float(rho.max())
    best = None
    for k in np.linspace(1.0, 3.0, 41):
        r = max(r0 * k, 1e-12)
        s = np.sqrt(np.maximum(r * r - rho * rho, 0.0))
        lo, hi = float(np.max(t - s)), float(np.min(t + s))
        if lo > hi:  # (a point: every point within r of the segment's one point)
            lo = hi = 0.5 * (lo + hi)
        length = hi - lo
        vol = math.pi * r * r * length + 4.0 / 3.0 * math.pi * r ** 3
        if best is None or vol < best[0]:
            best = (vol, lo, hi, r)
    _, lo, hi, r = best
    a, b = c + lo * u, c + hi * u
    # the radius that really contains them (the segment ends were chosen for r)
    r = float(max(_point_segment_distance(P, a, b).max(), 0.0)) + 1e-9
    return a, b, r


def _point_segment_distance(P: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    d = b - a
    dd = float(d @ d)
    t = np.clip(((P - a) @ d) / dd, 0.0, 1.0) if dd > 0.0 else np.zeros(len(P))
    return np.linalg.norm(P - (a + t[:, None] * d), axis=1)


def _primitive_bound(kind: int, params: Sequence[float]) -> tuple[np.ndarray, np.ndarray,
                                                                  float]:
    """Bounding capsule of a primitive in its own frame.

    Exact for spheres, capsules and cylinders; for a box and an ellipsoid: the longest axis,
    the other two's extent.
    """
    p = [float(x) for x in params]
    z = np.zeros(3)
    if kind == _KIND_SPHERE:
        return z, z.copy(), p[0]
    if kind in (KIND_CYLINDER, _KIND_CAPSULE):  # (radius, length; axis z, centred)
        h = 0.5 * p[1]
        if kind == KIND_CYLINDER:  # the rim: radius r at height h; a capsule of r around
            return np.array([0.0, 0.0, -h]), np.array([0.0, 0.0, h]), p[0] + 1e-9
        return np.array([0.0, 0.0, -h]), np.array([0.0, 0.0, h]), p[0]
    if kind == _KIND_BOX:  # (full sides)
        half = 0.5 * np.array(p[:3])
    else:  # ellipsoid (semi-axes)
        half = np.array(p[:3])
    i = int(np.argmax(half))
    others = [half[j] for j in range(3) if j != i]
    a, b = np.zeros(3), np.zeros(3)
    a[i], b[i] = -half[i], half[i]
    r = (math.hypot(*others) if kind == _KIND_BOX else max(others)) + 1e-9
    return a, b, r


def _geometry_spec(g: coal.CollisionGeometry
                   ) -> tuple[int, np.ndarray, tuple[np.ndarray, np.ndarray] | None]:
    """(kind, params (4,), mesh) of a shape's coal geometry, for the C++ bodies."""
    if isinstance(g, coal.Convex):
        V = np.array(g.points(), dtype=float).reshape(-1, 3)
        T = np.array([[g.polygons(i)[j] for j in range(3)] for i in range(g.num_polygons)],
                     dtype=np.int64)
        return KIND_CONVEX, _ZERO4, (V, T)
    if isinstance(g, coal.Cylinder):
        return KIND_CYLINDER, np.array([g.radius, 2.0 * g.halfLength, 0.0, 0.0]), None
    if isinstance(g, coal.Box):
        return _KIND_BOX, np.array([*(2.0 * np.asarray(g.halfSide)), 0.0]), None
    if isinstance(g, coal.Sphere):
        return _KIND_SPHERE, np.array([g.radius, 0.0, 0.0, 0.0]), None
    raise WorldError(f'the monitor has no geometry kind for {type(g).__name__}')


def convex_mesh(vertices: np.ndarray, triangles: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray]:
    """The mesh itself if it is convex, else the convex hull of its vertices (qhull).

    coal's support function climbs a convex mesh's vertex graph: on a mesh that is not
    convex it can stop at a vertex that is not the farthest one, and GJK then reports too
    large a distance (measured: 1.4 mm too far at 1.1 m for the sphere ∩ box mesh of
    `coal_geometry.part_spec`, whose vertices lie up to 32 mm outside its face planes). The
    hull of the vertices is convex, so the distances to it are exact.
    """
    V = np.asarray(vertices, dtype=float)
    T = np.asarray(triangles, dtype=np.int64)
    if convexity_violation(V, T) <= CONVEXITY_TOLERANCE_M:
        return V, T
    pts = coal.StdVec_Vec3s()
    pts.extend([np.ascontiguousarray(v) for v in V])
    hull = coal.ConvexBase.convexHull(pts, True, 'Qt')  # (triangulated facets)
    HV = np.array(hull.points(), dtype=float).reshape(-1, 3)
    HT = np.array([[hull.polygons(i)[j] for j in range(3)] for i in range(hull.num_polygons)],
                  dtype=np.int64)
    return HV, HT


def _body(kind: int, params: np.ndarray, mesh: tuple[np.ndarray, np.ndarray] | None,
          arm: int, joint: int, local: np.ndarray) -> tuple:
    """The C++ body tuple, with its bounding capsule."""
    if kind == KIND_HALF:
        a, b, r = np.zeros(3), np.zeros(3), 0.0
    elif kind == KIND_CONVEX:
        a, b, r = bounding_capsule(mesh[0])
    else:
        a, b, r = _primitive_bound(kind, params)
    return (int(kind), np.asarray(params, dtype=float), mesh, int(arm), int(joint),
            np.ascontiguousarray(local, dtype=float), a, b, float(r))


def _capsule_local(robot: RobotModel) -> list[tuple[str, int, np.ndarray, float, float]]:
    """(name, joint id, 4x4 pose of a coal capsule in the joint frame, radius, length)."""
    from cell.core.coal_geometry import rotation_z_to
    q0 = np.zeros(robot.nq)
    seg = robot.segments(q0)  # runs the forward kinematics on robot.data
    out = []
    for i, c in enumerate(robot.capsules):
        jid = int(robot.model.frames[robot.model.getFrameId(c.link_a)].parentJoint)
        oMi = robot.data.oMi[jid]
        a, b = oMi.actInv(seg.a[i]), oMi.actInv(seg.b[i])
        T = np.eye(4)
        T[:3, :3] = rotation_z_to(b - a)
        T[:3, 3] = 0.5 * (a + b)
        out.append((c.name, jid, T, float(c.radius_m), float(np.linalg.norm(b - a))))
    return out


def _shape_local(robot: RobotModel,
                 shapes: Sequence[BodyShape]) -> list[tuple[int, np.ndarray]]:
    """(joint id, 4x4 pose of the shape's geometry in that joint's frame) of each shape."""
    out = []
    for s, jid in zip(shapes, body_joints(robot.model, shapes)):
        f = robot.model.frames[robot.model.getFrameId(s.link)]
        out.append((jid, f.placement.homogeneous @ s.placement))
    return out


class ClearanceMonitor:
    """Signed distances of the follower's real shape to obstacles, leader and itself.

    Args:
        follower: the follower's RobotModel (kinematics, capsules, capsule self pairs).
        world: the scenario's ground truth.
        leader: the leader's RobotModel (None: the leader is not checked).
        shapes: the follower's real shape and self pairs (`monitor_shapes`; default: those
            of the follower of config/cell.yaml, its URDF and capsule file).
        leader_shapes: the leader's (default: `shapes`, the same URDF).
        self_pairs: check the follower's self pairs (shapes and capsules).
        exact_below_m: mesh pairs whose broad-phase bound is above this report the bound
            (module docstring) [m].
    """

    def __init__(self, follower: RobotModel, world: World, leader: RobotModel | None = None,
                 *, shapes: MonitorShapes | None = None,
                 leader_shapes: MonitorShapes | None = None, self_pairs: bool = True,
                 exact_below_m: float = EXACT_BELOW_M) -> None:
        if isinstance(exact_below_m, bool) or not (isinstance(exact_below_m, (int, float))
                                                   and exact_below_m >= 0.0):
            raise WorldError(f'exact_below_m must be a number >= 0, got {exact_below_m!r}')
        if shapes is None:
            from cell.core.cell_config import load_cell_config
            placement = load_cell_config().follower
            shapes = monitor_shapes(follower, str(placement.urdf), str(placement.capsules))
        self.world = world
        self.exact_below_m = float(exact_below_m)
        self.nq_follower = follower.nq
        self.nq_leader = leader.nq if leader is not None else 0
        lshapes = leader_shapes if leader_shapes is not None else shapes
        bodies: list[tuple] = []
        # the real shapes: follower (arm 0), leader (arm 1)
        f_shape = []  # (name, body)
        for s, (jid, local) in zip(shapes.shapes, _shape_local(follower, shapes.shapes)):
            kind, params, mesh = _geometry_spec(s.geometry)
            f_shape.append((s.name, len(bodies)))
            bodies.append(_body(kind, params, mesh, 0, jid, local))
        l_shape = []
        if leader is not None:
            for s, (jid, local) in zip(lshapes.shapes, _shape_local(leader, lshapes.shapes)):
                kind, params, mesh = _geometry_spec(s.geometry)
                l_shape.append((s.name, len(bodies)))
                bodies.append(_body(kind, params, mesh, 1, jid, local))
        # the controller's capsules
        f_caps = []
        for name, jid, T, r, length in _capsule_local(follower):
            f_caps.append((name, len(bodies)))
            bodies.append(_body(_KIND_CAPSULE, np.array([r, length, 0.0, 0.0]), None, 0, jid,
                                T))
        l_caps = []
        if leader is not None:
            for name, jid, T, r, length in _capsule_local(leader):
                l_caps.append((name, len(bodies)))
                bodies.append(_body(_KIND_CAPSULE, np.array([r, length, 0.0, 0.0]), None, 1,
                                    jid, T))
        # obstacles: one body per convex part; a moving one on its motion row
        row_of = {k: j for j, k in enumerate(world.moving_indices)}
        obstacle_bodies: list[tuple[str, int, int]] = []  # (label, obstacle id, body)
        for k, w in enumerate(world.states(0.0)):
            o = w.obstacle
            try:
                parts = [(part, pose, part_spec(part)) for part, pose in convex_parts(o.shape)]
            except ObstacleSpecError as exc:
                raise WorldError(f'obstacle {o.id} ({o.name}) has no coal geometry for the '
                                 f'monitor: {exc}') from exc
            for j, (_part, pose, spec) in enumerate(parts):
                label = o.name if len(parts) == 1 else f'{o.name}#{j}'
                moving = world.moving[k]
                local = np.asarray(pose, dtype=float) if moving else w.pose @ pose
                mesh = convex_mesh(*spec.mesh) if spec.mesh is not None else None
                obstacle_bodies.append((label, o.id, len(bodies)))
                bodies.append(_body(spec.kind, np.array(spec.params, dtype=float), mesh, -1,
                                    row_of[k] if moving else -1, local))
        # mesh pairs
        names, kinds, obst_ids, pairs = [], [], [], []

        def add(a: int, b: int, name: str, kind: int, oid: int) -> None:
            pairs.append((a, b))
            names.append(name)
            kinds.append(kind)
            obst_ids.append(oid)

        for fname, fb in f_shape:
            for label, oid, ob in obstacle_bodies:
                add(fb, ob, f'follower/{fname}~{label}', KIND_OBSTACLE, oid)
            for lname, lb in l_shape:
                add(fb, lb, f'follower/{fname}~leader/{lname}', KIND_LEADER, -1)
        if self_pairs:
            index = dict(f_shape)
            for a, b in shapes.self_pairs:
                if a not in index or b not in index:
                    raise WorldError(f'self pair ({a}, {b}) names a shape the follower does '
                                     f'not have (shapes: {sorted(index)})')
                add(index[a], index[b], f'follower/{a}~follower/{b}', KIND_SELF, -1)
        # capsule pairs (the controller's view)
        # (self_only capsules, a fixed base's, meet only the arm's own: as in the controller)
        cap_names, cap_pairs = [], []
        f_env = [c for c, spec in zip(f_caps, follower.capsules) if not spec.self_only]
        l_env = ([] if leader is None else
                 [c for c, spec in zip(l_caps, leader.capsules) if not spec.self_only])
        for cname, cb in f_env:
            for label, _oid, ob in obstacle_bodies:
                cap_pairs.append((cb, ob))
                cap_names.append(f'follower/{cname}~{label}')
            for lname, lb in l_env:
                cap_pairs.append((cb, lb))
                cap_names.append(f'follower/{cname}~leader/{lname}')
        if self_pairs:
            for i, j in follower.self_pairs:
                cap_pairs.append((f_caps[int(i)][1], f_caps[int(j)][1]))
                cap_names.append(f'follower/{f_caps[int(i)][0]}~follower/{f_caps[int(j)][0]}')
        models = [follower.model.saveToString()]
        if leader is not None:
            models.append(leader.model.saveToString())
        self._native = _mc.MeshClearance(
            models, bodies, np.array(pairs, dtype=np.int64).reshape(-1, 2),
            np.array(cap_pairs, dtype=np.int64).reshape(-1, 2), self.exact_below_m)
        self.pair_names: tuple[str, ...] = tuple(names)
        self.pair_kinds = np.array(kinds, dtype=int)
        self.pair_obstacle_ids = np.array(obst_ids, dtype=int)
        self.capsule_pair_names: tuple[str, ...] = tuple(cap_names)
        self.body_names: tuple[str, ...] = tuple(
            [f'follower/{n}' for n, _ in f_shape] + [f'leader/{n}' for n, _ in l_shape]
            + [f'follower/capsule/{n}' for n, _ in f_caps]
            + [f'leader/capsule/{n}' for n, _ in l_caps]
            + [f'obstacle/{label}' for label, _, _ in obstacle_bodies])
        self._moving = bool(world.moving_indices)
        self._names = self.pair_names + ('',)  # (index -1: no pairs)
        self._cap_names = self.capsule_pair_names + ('',)
        self.checks = 0

    @classmethod
    def for_cell(cls, cell: CellConfig, world: World, *, leader: bool = True,
                 self_pairs: bool = True, exact_below_m: float = EXACT_BELOW_M
                 ) -> ClearanceMonitor:
        """The monitor of a cell (config/cell.yaml): its arms' models, shapes and pairs."""
        follower = load_robot(cell.follower)
        shapes = monitor_shapes(follower, str(cell.follower.urdf), str(cell.follower.capsules))
        lead = load_robot(cell.leader) if leader else None
        lshapes = None
        if lead is not None and cell.leader.urdf != cell.follower.urdf:
            lshapes = monitor_shapes(lead, str(cell.leader.urdf))
        return cls(follower, world, lead, shapes=shapes, leader_shapes=lshapes,
                   self_pairs=self_pairs, exact_below_m=exact_below_m)

    @property
    def n_pairs(self) -> int:
        """Number of checked mesh pairs."""
        return len(self.pair_names)

    def check(self, t_s: float, q_follower: np.ndarray, q_leader: np.ndarray | None = None,
              *, per_pair: bool = True) -> ClearanceReport:
        """Signed clearance at t_s [s] for the given follower (and leader) joint positions.

        Args:
            t_s: time of the obstacle poses [s].
            q_follower: follower joint positions [rad].
            q_leader: leader joint positions [rad] (required when a leader is monitored).
            per_pair: also return every mesh pair's distance (else distances_m is None).
        """
        if self.nq_leader and q_leader is None:
            raise WorldError('the monitor checks the leader: q_leader is required')
        rows = self.world.motion_rows(t_s) if self._moving else _NO_ROWS
        try:
            d, i, cd, ci, dist = self._native.check(q_follower, q_leader, rows, per_pair)
        except ValueError as exc:
            raise WorldError(f'the monitor needs {self.nq_follower} follower and '
                             f'{self.nq_leader} leader joint positions: {exc}') from exc
        self.checks += 1
        return _new(ClearanceReport, (d, self._names[i], d < 0.0, dist, cd, self._cap_names[ci]))

    def nearest_points(self, pair: int) -> tuple[np.ndarray, np.ndarray]:
        """World nearest points (on the follower side, on the other side) of a mesh pair [m].

        At the configuration of the last `check` (e.g. for the closest-pair marker line).
        """
        return self._native.nearest_points(int(pair))

    def body_poses(self) -> np.ndarray:
        """(n_bodies, 4, 4) world poses of the bodies at the last check (`body_names`)."""
        return self._native.poses()

    def lower_bounds(self) -> np.ndarray:
        """The broad phase's lower bound of every mesh pair at the last check [m]."""
        return self._native.lower_bounds()

    def min_per_obstacle(self, distances_m: np.ndarray) -> dict[int, float]:
        """Smallest follower distance to each obstacle id [m] from a per-pair vector."""
        out: dict[int, float] = {}
        for oid in self.world.ids:
            m = self.pair_obstacle_ids == oid
            out[oid] = float(distances_m[m].min()) if m.any() else float('inf')
        return out
