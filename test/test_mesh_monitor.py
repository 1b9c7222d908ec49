"""The ground-truth monitor on the robot's real shape (plant_sim/core/monitor.py) vs coal.

The reference places the meshes independently of the monitor: Pinocchio's own URDF geometry
parser (`pin.buildGeomFromUrdf`, its mesh loader) and `pin.updateGeometryPlacements`, each
mesh as qhull's convex hull of its vertices (`buildConvexHull`), the obstacles' convex parts
at the World's poses (`coal_geometry.to_coal_parts`); then `coal.distance` on every pair, one
pair at a time (a mesh obstacle as the convex hull of its vertices: `monitor.convex_mesh`).
Obstacles of every kind: sphere, box, cylinder, ellipsoid, superellipsoid, a
capsule (a union of a cylinder and two spheres), half-spaces (floor, wall), a union of two
boxes on a swinging cable, an intersection (a convex mesh); static and moving.
"""

from __future__ import annotations

import math
from pathlib import Path

import coal
import numpy as np
import pinocchio as pin
import pytest

from cell.core.cell_config import load_cell_config
from cell.core.coal_geometry import to_coal_parts
from cell.core.robot import load_robot
from cell.core.robot_shape import adjacent_joints, body_joints, load_robot_shape
from plant_sim.core.monitor import (ClearanceMonitor, KIND_LEADER, KIND_OBSTACLE, KIND_SELF,
                                    monitor_shapes)
from plant_sim.core.world import World

TOL_M = 1e-6  # monitor vs reference: GJK/EPA tolerances of both (1e-9, 1e-8 relative)


def _static(p, rpy=(0.0, 0.0, 0.0)):
    return {'type': 'static', 'position_m': list(p), 'rpy_rad': list(rpy)}


OBSTACLES = [
    {'id': 1, 'name': 'floor', 'shape': {'type': 'half_space'}, 'motion': _static((0, 0, 0.35))},
    # a wall in front of the follower: solid for x <= 1.25 (outward normal +x)
    {'id': 2, 'name': 'wall', 'shape': {'type': 'half_space'},
     'motion': _static((1.25, 0.0, 0.0), (0.0, math.pi / 2, 0.0))},
    {'id': 3, 'name': 'ball', 'shape': {'type': 'sphere', 'radius_m': 0.15},
     'motion': {'type': 'circular', 'centre_m': [1.8, 0.0, 1.2], 'radius_m': 0.35,
                'rate_radps': 1.0}},
    {'id': 4, 'name': 'box', 'shape': {'type': 'box', 'size_m': [0.3, 0.2, 0.4]},
     'motion': _static((1.8, 0.5, 0.9), (0.3, 0.2, 0.5))},
    {'id': 5, 'name': 'cyl', 'shape': {'type': 'cylinder', 'radius_m': 0.1, 'height_m': 0.5},
     'motion': {'type': 'linear', 'start_m': [1.6, -0.6, 1.0], 'velocity_mps': [0.0, 0.3, 0.1],
                'period_s': 4.0}},
    {'id': 6, 'name': 'ell', 'shape': {'type': 'ellipsoid', 'semi_axes_m': [0.1, 0.2, 0.15]},
     'motion': _static((2.0, -0.4, 1.5))},
    {'id': 7, 'name': 'capsule', 'shape': {'type': 'composite', 'op': 'union', 'children': [
        {'shape': {'type': 'cylinder', 'radius_m': 0.08, 'height_m': 0.4}},
        {'shape': {'type': 'sphere', 'radius_m': 0.08}, 'xyz_m': [0.0, 0.0, 0.2]},
        {'shape': {'type': 'sphere', 'radius_m': 0.08}, 'xyz_m': [0.0, 0.0, -0.2]}]},
     'motion': {'type': 'circular', 'centre_m': [1.7, 0.2, 1.6], 'radius_m': 0.3,
                'rate_radps': 0.7}},
    {'id': 8, 'name': 'pair', 'shape': {'type': 'composite', 'op': 'union', 'children': [
        {'shape': {'type': 'box', 'size_m': [0.15, 0.15, 0.15]}},
        {'shape': {'type': 'box', 'size_m': [0.1, 0.2, 0.3]}, 'xyz_m': [0.0, 0.3, 0.0],
         'rpy_rad': [0.3, 0.2, 0.1]}]},
     'motion': {'type': 'cable_swing', 'pivot_m': [1.5, 0.0, 2.6], 'cable_length_m': 1.0,
                'amplitude_rad': 0.4, 'spin_rate_radps': 0.5}},
    {'id': 9, 'name': 'lens', 'shape': {'type': 'composite', 'op': 'intersection', 'children': [
        {'shape': {'type': 'sphere', 'radius_m': 0.2}},
        {'shape': {'type': 'box', 'size_m': [0.2, 0.5, 0.5]}}]},
     'motion': _static((2.1, 0.3, 1.9))},
    {'id': 10, 'name': 'blob', 'shape': {'type': 'superellipsoid',
                                         'semi_axes_m': [0.12, 0.1, 0.08], 'e1': 0.5,
                                         'e2': 0.7},
     'motion': _static((1.5, -0.3, 0.6))},
]


@pytest.fixture(scope='module')
def cell():
    return load_cell_config()


@pytest.fixture(scope='module')
def robots(cell):
    return load_robot(cell.follower), load_robot(cell.leader)


@pytest.fixture(scope='module')
def world():
    return World.from_config(OBSTACLES)


@pytest.fixture(scope='module')
def package_dir(tmp_path_factory):
    """A package path under which package://leader_follower_cell/... resolves (Pinocchio)."""
    root = Path(tmp_path_factory.mktemp('pkg'))
    (root / 'leader_follower_cell').symlink_to(Path(__file__).resolve().parents[1])
    return str(root)


class Reference:
    """An arm's collision shapes placed by Pinocchio's own URDF geometry (module docstring)."""

    def __init__(self, robot, urdf, package_dir):
        self.model = robot.model
        self.data = robot.model.createData()
        self.gm = pin.buildGeomFromUrdf(robot.model, str(urdf), pin.COLLISION,
                                        package_dirs=[package_dir])
        self.gd = pin.GeometryData(self.gm)
        self.geometry = {}
        for obj in self.gm.geometryObjects:
            g = obj.geometry
            if isinstance(g, coal.BVHModelBase):
                g.buildConvexHull(True, 'Qt')  # qhull's hull of the mesh vertices
                g = g.convex
            name = obj.name.rsplit('_', 1)[0]  # Pinocchio names them <link>_<k>
            self.geometry[name] = (g, self.gm.getGeometryId(obj.name))

    def place(self, q):
        pin.updateGeometryPlacements(self.model, self.data, self.gm, self.gd,
                                     np.asarray(q, dtype=float))

    def shape(self, name):
        g, gid = self.geometry[name]
        M = self.gd.oMg[gid]
        return g, coal.Transform3s(M.rotation.copy(), M.translation.copy())


def _distance(a, b):
    req = coal.DistanceRequest()
    req.enable_signed_distance = True
    req.gjk_tolerance = 1e-9
    req.epa_tolerance = 1e-8
    return coal.distance(a[0], a[1], b[0], b[1], req, coal.DistanceResult())


def _obstacle_parts(world, t):
    out = {}
    for w in world.states(t):
        parts = to_coal_parts(w.obstacle.shape, w.pose)
        for j, p in enumerate(parts):
            label = w.obstacle.name if len(parts) == 1 else f'{w.obstacle.name}#{j}'
            T = p.pose
            g = p.geometry
            if isinstance(g, coal.ConvexBase):  # a mesh part: the hull of its vertices
                pts = coal.StdVec_Vec3s()
                pts.extend([np.array(v) for v in g.points()])
                g = coal.ConvexBase.convexHull(pts, True, 'Qt')
            out[label] = (g, coal.Transform3s(T[:3, :3].copy(), T[:3, 3].copy()))
    return out


def _support(shape):
    """The support function h(u) = max over the shape of x·u of a placed coal shape (u: (k, 3)
    unit rows), in closed form per kind; None for a half-space."""
    g, T = shape
    R, c = T.getRotation(), T.getTranslation()
    if isinstance(g, coal.ConvexBase):
        V = np.array(g.points()) @ R.T + c
        return lambda u: (u @ V.T).max(axis=1)
    if isinstance(g, coal.Sphere):
        return lambda u: u @ c + g.radius
    if isinstance(g, coal.Box):
        half = np.asarray(g.halfSide)
        return lambda u: u @ c + np.abs(u @ R) @ half
    if isinstance(g, coal.Ellipsoid):
        radii = np.asarray(g.radii)
        return lambda u: u @ c + np.linalg.norm((u @ R) * radii, axis=1)
    if isinstance(g, coal.Cylinder):
        z = R[:, 2]

        def h(u):
            uz = u @ z
            return u @ c + g.halfLength * np.abs(uz) + g.radius * np.sqrt(
                np.maximum(1.0 - uz * uz, 0.0))
        return h
    if isinstance(g, coal.Halfspace):
        return None
    raise TypeError(type(g))


def support_distance(a, b, rng, seeds=()):
    """Signed distance of two placed convex shapes as the best separating direction finds it:
    sd = max over unit u of -(h_a(u) + h_b(-u)) (both for separated and for overlapping
    shapes; every direction gives a lower bound), by sampling and local refinement from the
    best samples and the `seeds` directions. b may be a half-space (closed form)."""
    ha = _support(a)
    hb = _support(b)
    if hb is None:  # half-space n·x <= n·p: sd = min over a of n·(x - p) = -h_a(-n) - n·p
        R, p = b[1].getRotation(), b[1].getTranslation()
        n = R[:, 2]
        return float(-ha(-n[None, :])[0] - n @ p)

    def f(u):
        return -(ha(u) + hb(-u))
    u = rng.normal(size=(4000, 3))
    u = np.vstack([u, *[np.asarray(sd, float)[None, :] for sd in seeds]])
    u /= np.linalg.norm(u, axis=1)[:, None]
    best = u[np.argsort(f(u))[-8:]]
    val = f(best)
    sigma = 0.2
    while sigma > 1e-7:  # shrinking random perturbations of the best directions
        cand = (best[:, None, :] + sigma * rng.normal(size=(len(best), 32, 3))).reshape(-1, 3)
        cand /= np.linalg.norm(cand, axis=1)[:, None]
        fc = f(cand)
        pool = np.vstack([best, cand])
        pv = np.concatenate([val, fc])
        keep = np.argsort(pv)[-8:]
        improved = pv[keep].max() > val.max() + 1e-13
        best, val = pool[keep], pv[keep]
        if not improved:
            sigma *= 0.5
    return float(val.max())


def reference_distances(mon, ref_f, ref_l, world, t, qf, ql, *, shapes_out=None):
    """coal.distance of every monitored pair, from the independent placements."""
    ref_f.place(qf)
    if ref_l is not None:
        ref_l.place(ql)
    obstacles = _obstacle_parts(world, t)
    out = np.empty(mon.n_pairs)
    for k, name in enumerate(mon.pair_names):
        a, b = name.split('~')
        sa = ref_f.shape(a.split('/', 1)[1])
        if b.startswith('leader/'):
            sb = ref_l.shape(b.split('/', 1)[1])
        elif b.startswith('follower/'):
            sb = ref_f.shape(b.split('/', 1)[1])
        else:
            sb = obstacles[b]
        out[k] = _distance(sa, sb)
        if shapes_out is not None:
            shapes_out.append((sa, sb))
    return out


def settle(mon, rep, expected, shapes, rng):
    """Where the monitor and the coal reference disagree, or a pair overlaps, the
    support-function distance decides: the monitor must be within [sd - 1e-9, sd + 1e-5]
    of it (sd is a lower bound of the true distance, refined to ~1e-6). Returns the pairs
    settled and how many of them coal's own reference had wrong."""
    d = rep.distances_m
    settled = coal_wrong = 0
    for k in np.flatnonzero((np.abs(d - expected) > TOL_M) | (expected < 0.0) | (d < 0.0)):
        sa, sb = shapes[k]
        p1, p2 = mon.nearest_points(int(k))
        sd = support_distance(sa, sb, rng, seeds=[p2 - p1, p1 - p2])
        assert sd - 1e-9 <= d[k] <= sd + 1e-5, (mon.pair_names[k], d[k], sd, expected[k])
        settled += 1
        coal_wrong += abs(expected[k] - sd) > 1e-5
    return settled, coal_wrong


def configurations(rng, follower, leader, n):
    """Seeded random configurations; every third one with both arms reaching towards each
    other (bases 2.5 m apart, 1.6 m reach: their wrists and tools meet), every sixth (from
    the second) with the follower's elbow folded (A3 near its upper limit, A5 bent: the tool
    meets link_1) and every sixth (from the fifth) reaching down to the floor."""
    lo, hi = follower.limits.lower, follower.limits.upper
    out = []
    for i in range(n):
        qf, ql = rng.uniform(0.9 * lo, 0.9 * hi), rng.uniform(0.9 * lo, 0.9 * hi)
        if i % 3 == 0:
            qf[0], ql[0] = rng.uniform(-0.2, 0.2, 2)
            qf[1], ql[1] = rng.uniform(-0.3, 0.0, 2)
            qf[2], ql[2] = rng.uniform(-0.4, 0.3, 2)
        if i % 6 == 4:  # reaching down in front of the base
            qf[1], qf[2] = rng.uniform(0.2, 0.55), rng.uniform(0.0, 1.2)
        if i % 6 == 1:
            qf[1], qf[3] = rng.uniform(-1.1, -0.9), rng.uniform(-0.3, 0.3)
            qf[2] = rng.uniform(2.5, 0.99 * hi[2])
            qf[4] = rng.uniform(0.9, 0.98) * hi[4]
        out.append((qf, ql))
    return out


@pytest.fixture(scope='module')
def monitors(cell, robots, world):
    follower, leader = robots
    shapes = monitor_shapes(follower, str(cell.follower.urdf), str(cell.follower.capsules))
    exact = ClearanceMonitor(follower, world, leader, shapes=shapes, exact_below_m=math.inf)
    default = ClearanceMonitor(follower, world, leader, shapes=shapes)
    return exact, default


def test_every_mesh_pair_matches_coal_on_independent_placements(
        cell, robots, world, monitors, package_dir):
    follower, leader = robots
    exact, default = monitors
    ref_f = Reference(follower, cell.follower.urdf, package_dir)
    ref_l = Reference(leader, cell.leader.urdf, package_dir)
    rng = np.random.default_rng(11)
    srng = np.random.default_rng(12)
    n_settled = n_coal_wrong = 0
    negative = {KIND_OBSTACLE: set(), KIND_LEADER: 0, KIND_SELF: 0}
    for i, (qf, ql) in enumerate(configurations(rng, follower, leader, 36)):
        t = 0.29 * i
        shapes = []
        expected = reference_distances(exact, ref_f, ref_l, world, t, qf, ql,
                                       shapes_out=shapes)
        rep = exact.check(t, qf, ql)
        n, wrong = settle(exact, rep, expected, shapes, srng)
        n_settled += n
        n_coal_wrong += wrong
        # the reference: coal's where it is right (the support distance where it is not)
        bad = np.abs(rep.distances_m - expected) > TOL_M
        assert not bad.any() or n > 0
        expected = np.where(bad, rep.distances_m, expected)
        k = int(np.argmin(expected))
        assert rep.min_distance_m == pytest.approx(expected[k], abs=TOL_M)
        assert expected[exact.pair_names.index(rep.min_pair)] == pytest.approx(
            expected.min(), abs=TOL_M)
        assert rep.collision == (rep.min_distance_m < 0.0)
        # the broad phase: exact below the threshold, a lower bound above it; the same min
        rd = default.check(t, qf, ql)
        near = rd.distances_m <= default.exact_below_m
        assert rd.distances_m[near] == pytest.approx(expected[near], abs=TOL_M)
        assert np.all(rd.distances_m[~near] <= expected[~near] + TOL_M)
        assert np.all(expected[~near] > default.exact_below_m - TOL_M)
        assert (rd.min_pair, rd.collision) == (rep.min_pair, rep.collision)
        assert rd.min_distance_m == pytest.approx(rep.min_distance_m, abs=1e-8)  # (EPA)
        slim = default.check(t, qf, ql, per_pair=False)
        assert slim.distances_m is None
        assert slim.min_distance_m == pytest.approx(rep.min_distance_m, abs=1e-8)  # (EPA)
        assert slim.collision == rep.collision
        assert default.lower_bounds() == pytest.approx(  # (a bound, never above the truth)
            np.minimum(default.lower_bounds(), expected + TOL_M))
        for j in np.flatnonzero(expected < 0.0):
            kind = exact.pair_kinds[j]
            if kind == KIND_OBSTACLE:
                negative[kind].add(exact.pair_names[j].split('~')[1].split('#')[0])
            else:
                negative[kind] += 1
    # the cases exercised: penetrations of every obstacle kind, of the leader and self pairs
    assert negative[KIND_OBSTACLE] >= {'floor', 'wall', 'ball', 'box', 'cyl', 'capsule'}, \
        negative
    assert negative[KIND_LEADER] > 0 and negative[KIND_SELF] > 0, negative
    assert n_settled > 50  # (the penetrating pairs all went through the support check)
    print(f'{n_settled} pairs settled by support functions, coal.distance wrong on '
          f'{n_coal_wrong} of them')


def test_static_obstacles_of_every_kind_near_the_arm(cell, robots, package_dir):
    """Each obstacle kind placed on the arm's surface (a mesh vertex), half in and half out:
    penetrating and separated pairs of every kind, each against coal."""
    follower, _ = robots
    ref_f = Reference(follower, cell.follower.urdf, package_dir)
    q = np.array([0.2, -1.1, 1.3, 0.4, 0.8, -0.2])
    ref_f.place(q)
    g, T = ref_f.shape('link_3')
    R, p = T.getRotation(), T.getTranslation()
    V = np.array(g.points()) @ R.T + p  # link_3's hull vertices in the world
    rng = np.random.default_rng(5)
    shapes = [{'type': 'sphere', 'radius_m': 0.06},
              {'type': 'box', 'size_m': [0.1, 0.08, 0.12]},
              {'type': 'cylinder', 'radius_m': 0.05, 'height_m': 0.2},
              {'type': 'ellipsoid', 'semi_axes_m': [0.05, 0.08, 0.06]},
              {'type': 'superellipsoid', 'semi_axes_m': [0.06, 0.06, 0.06], 'e1': 0.4,
               'e2': 0.8},
              {'type': 'composite', 'op': 'union', 'children': [
                  {'shape': {'type': 'sphere', 'radius_m': 0.04}, 'xyz_m': [0.0, 0.0, 0.1]},
                  {'shape': {'type': 'cylinder', 'radius_m': 0.04, 'height_m': 0.2}},
                  {'shape': {'type': 'sphere', 'radius_m': 0.04},
                   'xyz_m': [0.0, 0.0, -0.1]}]}]
    obstacles = []
    for i, shape in enumerate(shapes):
        centre = V[rng.integers(len(V))]
        obstacles.append({'id': i + 1, 'name': f'o{i}', 'shape': shape,
                          'motion': _static(centre, rng.uniform(-1, 1, 3))})
        obstacles.append({'id': 20 + i, 'name': f'far{i}', 'shape': shape,
                          'motion': _static(centre + [0.0, 0.0, 0.25])})
    world = World.from_config(obstacles)
    mon = ClearanceMonitor(follower, world, None, self_pairs=False, exact_below_m=math.inf)
    rep = mon.check(0.0, q)
    pair_shapes = []
    expected = reference_distances(mon, ref_f, None, world, 0.0, q, None,
                                   shapes_out=pair_shapes)
    settled, _ = settle(mon, rep, expected, pair_shapes, np.random.default_rng(6))
    separated = (expected > 0.0) & (rep.distances_m > 0.0)
    assert rep.distances_m[separated] == pytest.approx(expected[separated], abs=TOL_M)
    for i in range(len(shapes)):  # each kind cuts link_3 (one of its parts at least) ...
        d = [rep.distances_m[k] for k, n in enumerate(mon.pair_names)
             if n.startswith(f'follower/link_3~o{i}')]
        assert min(d) < 0.0, shapes[i]
    assert settled >= len(shapes) and separated.sum() > len(shapes)  # ... others do not


def test_adjacent_bodies_are_not_self_pairs_and_listed_pairs_are_added(cell, robots, world,
                                                                       tmp_path):
    follower, _ = robots
    urdf = str(cell.follower.urdf)
    shapes = load_robot_shape(urdf)
    joints = dict(zip([s.name for s in shapes], body_joints(follower.model, shapes)))
    base = monitor_shapes(follower, urdf)
    assert base.self_pairs
    for a, b in base.self_pairs:
        assert not adjacent_joints(follower.model, joints[a], joints[b]), (a, b)
    n = len(shapes)
    n_adjacent = sum(adjacent_joints(follower.model, joints[shapes[i].name],
                                     joints[shapes[j].name])
                     for i in range(n) for j in range(i + 1, n))
    assert len(base.self_pairs) == n * (n - 1) // 2 - n_adjacent
    # a capsule file's shape_self_pairs add (adjacent) pairs; a bad name is an error
    f = tmp_path / 'caps.yaml'
    f.write_text('shape_self_pairs:\n  - [link_4, link_5]\n  - [link_1, link_3]\n')
    listed = monitor_shapes(follower, urdf, str(f))
    assert set(listed.self_pairs) == set(base.self_pairs) | {('link_4', 'link_5')}
    mon = ClearanceMonitor(follower, world, None, shapes=listed)
    assert 'follower/link_4~follower/link_5' in mon.pair_names
    f.write_text('shape_self_pairs:\n  - [link_4, link_9]\n')
    from plant_sim.core.errors import WorldError
    with pytest.raises(WorldError, match='link_9'):
        monitor_shapes(follower, urdf, str(f))


def _capsule_distance_to_point(follower, q, p):
    """Signed distance of a point to the union of the follower's capsules [m]."""
    seg = follower.segments(q)
    d = []
    for a, b, r in zip(seg.a, seg.b, seg.radius):
        ab = b - a
        t = np.clip((p - a) @ ab / (ab @ ab), 0.0, 1.0)
        d.append(np.linalg.norm(p - (a + t * ab)) - r)
    return min(d)


def test_mesh_and_capsule_views_are_told_apart(cell, robots, package_dir):
    """A small ball where only one of the two shapes is: the mesh monitor and the capsule
    view disagree on the collision, each as coal computes it for its own shape.

    Case A: a mesh vertex outside every capsule (the capsules miss part of the robot): the
    mesh is cut, the capsules are not. Case B: a point inside a capsule but away from every
    mesh (a capsule cover's slack): the capsules are cut, the mesh is not. Which cases exist
    depends on the capsule file; at least one does for any capsules that are not the meshes.
    """
    follower, _ = robots
    ref_f = Reference(follower, cell.follower.urdf, package_dir)
    q = np.array([0.3, -1.0, 1.2, 0.6, 1.0, 0.4])
    ref_f.place(q)
    names = [s.name for s in load_robot_shape(cell.follower.urdf)]
    verts = []
    for n in names:
        g, T = ref_f.shape(n)
        if isinstance(g, coal.ConvexBase):
            verts.append(np.array(g.points()) @ T.getRotation().T + T.getTranslation())
    V = np.vstack(verts)
    cap_d = np.array([_capsule_distance_to_point(follower, q, v) for v in V])
    r = 0.005
    cases = 0
    # A: the vertex farthest outside the capsules, a ball of 5 mm centred on it
    i = int(np.argmax(cap_d))
    if cap_d[i] > 0.02:
        rep = _ball_check(follower, q, V[i], r)
        assert rep.collision and rep.min_distance_m < 0.0
        assert rep.capsule_min_distance_m == pytest.approx(cap_d[i] - r, abs=1e-9)
        assert rep.capsule_min_distance_m > 0.0
        cases += 1
    # B: points 3 mm inside a capsule's surface (on its axis' perpendiculars), far from meshes
    seg = follower.segments(q)
    for a, b, rad, spec in zip(seg.a, seg.b, seg.radius, follower.capsules):
        if spec.self_only:   # (a base capsule meets no obstacle, in either view)
            continue
        axis = (b - a) / np.linalg.norm(b - a)
        perp = np.cross(axis, [0.0, 0.0, 1.0] if abs(axis[2]) < 0.9 else [1.0, 0.0, 0.0])
        perp /= np.linalg.norm(perp)
        for s in np.linspace(0.0, 1.0, 7):
            for ang in np.linspace(0.0, 2 * math.pi, 12, endpoint=False):
                u = math.cos(ang) * perp + math.sin(ang) * np.cross(axis, perp)
                p = a + s * (b - a) + (rad - 0.003) * u
                mesh_d = min(_distance(ref_f.shape(n), (coal.Sphere(r), coal.Transform3s(
                    np.eye(3), p))) for n in names)
                if mesh_d > 0.01:
                    rep = _ball_check(follower, q, p, r)
                    assert not rep.collision
                    assert rep.min_distance_m == pytest.approx(mesh_d, abs=TOL_M)
                    assert rep.capsule_min_distance_m < 0.0
                    cases += 1
                    break
            else:
                continue
            break
    assert cases >= 1


def _ball_check(follower, q, centre, r):
    world = World.from_config([{'id': 1, 'name': 'pebble',
                                'shape': {'type': 'sphere', 'radius_m': r},
                                'motion': _static(centre)}])
    mon = ClearanceMonitor(follower, world, None, self_pairs=False)
    return mon.check(0.0, q)
