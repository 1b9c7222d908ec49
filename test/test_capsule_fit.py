"""Capsule covers of the robot's shape (cell.core.capsule_fit, scripts/fit_capsules.py).

Each piece against an independent method: the enclosing circle against brute force over
all pair/triple circles, the convex cut against qhull volumes (coal.Convex.convexHull),
segment distances against dense sampling. The committed capsule file is checked the way the
controller uses it: capsules placed by `RobotModel.segments` at seeded configurations hold
every mesh vertex (placed by Pinocchio's frame kinematics) by the stated margin (the fixed
base's self_only capsules too), and its self pairs follow the mesh rule: every capsule pair
whose bodies' meshes come within touch_m at sampled configurations (coal called directly on
meshes placed by `RobotModel.frame_pose`, not the study's `pin.GeometryModel`) is listed,
and a pair whose meshes never come that close is not, though its capsules overlap
(closed-form segment distances). The gap objective (`HullGap`, support functions) against
closed-form box distances and coal distances of dense capsule surface points; the
committed cover against one least-volume capsule per body, on coal's distances.
"""

from __future__ import annotations

import importlib.util
import itertools
import math
from pathlib import Path

import coal
import numpy as np
import pinocchio as pin
import pytest
import yaml

from cell.core import capsule_fit as cf
from cell.core.cell_config import config_dir, load_cell_config
from cell.core.robot import load_robot
from cell.core.robot_shape import (adjacent_joints, body_joints, load_robot_shape,
                                   load_shape_self_pairs, non_adjacent_pairs, read_stl)

ROBOTS = config_dir() / 'robots'
URDF = ROBOTS / 'kr16.urdf'
CAPSULES = ROBOTS / 'kr16_capsules.yaml'
SCRIPT = Path(__file__).resolve().parents[1] / 'scripts' / 'fit_capsules.py'


def _hull_volume(P: np.ndarray) -> float:
    pts = coal.StdVec_Vec3s()
    pts.extend([np.ascontiguousarray(p, dtype=float) for p in P])
    return float(coal.Convex.convexHull(pts, True, None).computeVolume())


def _brute_circle(P: np.ndarray) -> float:
    """Smallest radius of the circles on 2 or 3 of the points that hold them all."""
    best = math.inf
    for i, j in itertools.combinations(range(len(P)), 2):
        c, r = 0.5 * (P[i] + P[j]), 0.5 * np.linalg.norm(P[i] - P[j])
        if np.all(np.linalg.norm(P - c, axis=1) <= r + 1e-9):
            best = min(best, r)
    for i, j, k in itertools.combinations(range(len(P)), 3):
        A = 2 * np.array([P[j] - P[i], P[k] - P[i]])
        if abs(np.linalg.det(A)) < 1e-12:
            continue
        c = np.linalg.solve(A, [P[j] @ P[j] - P[i] @ P[i], P[k] @ P[k] - P[i] @ P[i]])
        r = np.linalg.norm(P[i] - c)
        if np.all(np.linalg.norm(P - c, axis=1) <= r + 1e-9):
            best = min(best, r)
    return best


def _segment_min_distance(a, b, c, d, n=200):
    """Distance of two segments by dense sampling (>= the true one, by < L / (2 n))."""
    t = np.linspace(0.0, 1.0, n)[:, None]
    P, R = a + t * (b - a), c + t * (d - c)
    return float(np.min(np.linalg.norm(P[:, None, :] - R[None, :, :], axis=2)))


@pytest.fixture(scope='module')
def shapes():
    return load_robot_shape(URDF)


@pytest.fixture(scope='module')
def follower():
    return load_robot(load_cell_config().follower)


# -- the pieces ----------------------------------------------------------------------------


def test_min_enclosing_circle_matches_brute_force():
    rng = np.random.default_rng(1)
    for n in (1, 2, 3, 7, 15, 25):
        for _ in range(5):
            P = rng.normal(size=(n, 2)) * rng.uniform(0.1, 2.0, 2)
            c, r = cf.min_enclosing_circle(P, np.random.default_rng(n))
            assert np.all(np.linalg.norm(P - c, axis=1) <= r * (1 + 1e-9) + 1e-12)
            if n >= 2:
                assert r == pytest.approx(_brute_circle(P), rel=1e-9, abs=1e-12)
    with pytest.raises(cf.CapsuleFitError):
        cf.min_enclosing_circle(np.zeros((0, 2)))


def test_segment_distance_matches_sampling():
    rng = np.random.default_rng(2)
    a, b = rng.normal(size=3), rng.normal(size=3)
    P = rng.normal(size=(50, 3))
    t = np.linspace(0.0, 1.0, 20001)[:, None]
    S = a + t * (b - a)
    brute = np.min(np.linalg.norm(P[:, None, :] - S[None], axis=2), axis=1)
    d = cf.segment_distance(P, a, b)
    assert np.all(d <= brute + 1e-12) and np.all(brute - d < np.linalg.norm(b - a) / 20000)


def test_cut_convex_pieces_make_up_the_hull(shapes):
    """Volumes of the pieces' hulls (qhull) add up to the mesh's; the pieces keep sides."""
    rng = np.random.default_rng(3)
    for s in shapes:
        if not s.source.endswith('.stl'):
            continue
        P = s.points
        whole = _hull_volume(P)
        for _ in range(3):
            n = rng.normal(size=3)
            n /= np.linalg.norm(n)
            proj = P @ n
            d = float(np.quantile(proj, rng.uniform(0.2, 0.8)))
            below, above = cf.cut_convex(P, n, d)
            assert np.all(below @ n <= d + 1e-9) and np.all(above @ n >= d - 1e-9)
            vb, va = _hull_volume(below), _hull_volume(above)
            assert vb + va == pytest.approx(whole, rel=1e-6)
        assert cf.cut_convex(P, np.array([0.0, 0.0, 1.0]), P[:, 2].max() + 0.1) is None


def test_hull_volume_of_a_mesh_is_its_enclosed_volume():
    """The qhull oracle itself, against the divergence theorem on the STL's triangles."""
    from cell.core.robot_shape import mesh_volume
    V, T = read_stl(ROBOTS / 'kr16_2' / 'collision' / 'link_4.stl')
    assert _hull_volume(V) == pytest.approx(mesh_volume(V, T), rel=1e-6)


def test_axis_capsule_is_the_shortest_on_its_line():
    rng = np.random.default_rng(4)
    P = rng.normal(size=(200, 3)) * [0.3, 0.1, 0.05]
    o, u = np.zeros(3), np.array([1.0, 0.0, 0.0])
    for rho in (0.0, 0.3, 0.5):
        a, b, r = cf.axis_capsule(P, o, u, rho)
        assert np.all(cf.segment_distance(P, a, b) <= r + 1e-12)
        # any shorter segment on the line (either end moved in by 1 mm) misses a point
        L = np.linalg.norm(b - a)
        if L > 2e-3:
            step = 1e-3 * (b - a) / L
            assert cf.segment_distance(P, a + step, b).max() > r
            assert cf.segment_distance(P, a, b - step).max() > r


def test_fit_capsule_of_a_segment_is_the_segment():
    """Points on a segment: the best capsule is that segment with radius = the margin."""
    P = np.column_stack((np.linspace(0.1, 0.9, 30), np.full(30, 0.2), np.full(30, -0.3)))
    c = cf.fit_capsule(P, cf.FitConfig(margin_m=0.01))
    assert c.radius_m == pytest.approx(0.01, abs=2e-4)
    ends = sorted([c.a[0], c.b[0]])
    assert ends == pytest.approx([0.1, 0.9], abs=1e-3)


def test_fit_capsule_covers_and_beats_the_principal_axis_capsule(shapes):
    from plant_sim.core.monitor import bounding_capsule  # an independent, simpler fit
    for s in shapes:
        if s.link not in ('link_4', 'link_5', 'camera_tool'):
            continue
        c = cf.fit_capsule(s.points, cf.FitConfig(margin_m=0.01))
        assert cf.union_depth(s.points, [c]).min() >= 0.01 - 1e-12
        a, b, r = bounding_capsule(s.points)
        ref = cf.capsule_volume(r + 0.01, float(np.linalg.norm(b - a)))
        assert c.volume_m3 <= ref * (1 + 1e-9)


def test_fit_covers_split_a_plate_and_still_cover():
    # a plate: one capsule needs about half its width as radius, strips need much less
    g = np.array(list(itertools.product((0.0, 1.0), (0.0, 0.4), (0.0, 0.05))))
    group = cf.ShapeGroup('box', 'link_1', ('box',), g, 0.02)
    quick = cf.FitConfig(margin_m=0.005, directions=40, rho_steps=10, refine=1,
                         nm_iterations=80, cut_offsets=5, cut_refine=1)
    out = cf.fit_covers([group], [1, 3], quick)
    one, three = out[1][0], out[3][0]
    assert len(one.capsules) == 1 and len(three.capsules) == 3
    assert sum(c.volume_m3 for c in three.capsules) < one.capsules[0].volume_m3
    for cover in (one, three):
        assert cf.union_depth(g, cover.capsules).min() >= 0.005 - 1e-12
        # the pieces are convex pieces of the box: their hull volumes add up to its volume
        assert sum(_hull_volume(p) for p in cover.pieces) == pytest.approx(0.02, rel=1e-6)
    with pytest.raises(cf.CapsuleFitError):
        cf.fit_covers([group], [0])


# -- the gap objective ---------------------------------------------------------------------


def _box_distance(X: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Exact distances of points to an axis-aligned box (closed form) [m]."""
    return np.linalg.norm(np.maximum(np.maximum(lo - X, X - hi), 0.0), axis=1)


def _sampled_gap(c: cf.Capsule, dist) -> float:
    """Largest distance of dense capsule surface points (2 mm) from a shape, by dist(X)."""
    return float(dist(cf.capsule_surface_points(c, 0.002)).max())


def test_hull_gap_is_the_largest_distance_of_the_capsule_from_a_box():
    """HullGap (support functions) against the closed-form box distance of dense surface
    points, for capsules along, across and oblique to a box (the gap is then on a face,
    an edge or a corner region)."""
    lo, hi = np.array([-0.3, -0.2, -0.1]), np.array([0.3, 0.2, 0.1])
    V = np.array(list(itertools.product(*zip(lo, hi))))
    rng = np.random.default_rng(11)
    gap = cf.HullGap(V, 4000)
    for u in (np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0]),
              rng.normal(size=3), rng.normal(size=3)):
        u = u / np.linalg.norm(u)
        a, b, rho = cf.axis_capsule(V, rng.normal(size=3) * 0.02, u, 0.0)
        for extra in (0.0, 0.05):
            c = cf.Capsule(a, b, rho + extra)
            ref = _sampled_gap(c, lambda X: _box_distance(X, lo, hi))
            # the sampled value is below the true sup by at most the sampling's reach
            assert gap.of(c) == pytest.approx(ref, abs=2e-3)
    with pytest.raises(cf.CapsuleFitError):
        cf.HullGap(np.zeros((0, 3)))


def test_hull_gap_of_a_mesh_matches_coal_distances(shapes):
    """On a real convex mesh (link_1), against coal's distances of surface points."""
    s = next(s for s in shapes if s.link == 'link_1')
    c = cf.fit_capsule(s.points, cf.FitConfig(directions=60, rho_steps=10, refine=1,
                                              nm_iterations=80))
    sphere = coal.Sphere(1e-9)
    req, res = coal.DistanceRequest(), coal.DistanceResult()
    I3 = coal.Transform3s.Identity()
    T = s.placement  # shape points are in the link frame; its geometry in its own
    Ti = np.linalg.inv(T)

    def dist(X):
        out = np.empty(len(X))
        for i, p in enumerate(X @ Ti[:3, :3].T + Ti[:3, 3]):
            res.clear()
            out[i] = coal.distance(s.geometry, I3, sphere, coal.Transform3s(np.eye(3), p),
                                   req, res)
        return out

    B = cf.capsule_surface_points(c, 0.006)
    ref = float(dist(B).max())
    assert cf.capsule_gap(s.points, c) == pytest.approx(ref, abs=3e-3)


def test_gap_objective_bulges_less_than_least_volume_and_keeps_the_cover(shapes):
    """One capsule on the boxy column (link_1): the gap fit's largest distance from the
    mesh (coal, cover_stats) is well below the least-volume capsule's, and every vertex
    stays the margin inside."""
    model = pin.buildModelFromUrdf(str(URDF))
    g = next(g for g in cf.shape_groups(model, shapes) if g.link == 'link_1')
    quick = dict(directions=60, rho_steps=12, refine=2, nm_iterations=150)
    vol = cf.fit_capsule(g.points, cf.FitConfig(**quick))
    gap = cf.fit_capsule(g.points, cf.FitConfig(objective='gap', gap_directions=1000,
                                                gap_starts=2, **quick))
    gv = cf.cover_stats(cf.LinkCover(g, (g.points,), (vol,)), shapes, model, samples=2000)
    gg = cf.cover_stats(cf.LinkCover(g, (g.points,), (gap,)), shapes, model, samples=2000)
    assert gg.min_depth_m >= 0.01 - 1e-12 and gv.min_depth_m >= 0.01 - 1e-12
    assert gg.max_gap_m < gv.max_gap_m - 0.03
    assert gap.volume_m3 >= vol.volume_m3 * (1 - 1e-6)  # volume was not what it minimised
    with pytest.raises(cf.CapsuleFitError):
        cf.FitConfig(objective='area')


def test_gap_splitting_of_a_box_tiles_its_cross_section():
    """A square bar: one capsule bulges by about (sqrt 2 - 1) h beyond the faces and more at
    its ends; cutting by the gap (slabs, then a 2 x 2 tiling) lowers the largest gap
    (closed-form box distance of dense surface points) and the cover holds."""
    lo, hi = np.array([0.0, 0.0, 0.0]), np.array([1.0, 0.4, 0.4])
    V = np.array(list(itertools.product(*zip(lo, hi))))
    group = cf.ShapeGroup('bar', 'link_1', ('bar',), V, 0.16)
    quick = cf.FitConfig(margin_m=0.005, directions=40, rho_steps=10, refine=1,
                         nm_iterations=60, cut_offsets=3, cut_refine=1, objective='gap',
                         gap_directions=300, gap_starts=2)
    out = cf.fit_covers([group], [1, 4], quick)

    def gap(cover):
        return max(_sampled_gap(c, lambda X: _box_distance(X, lo, hi))
                   for c in cover.capsules)

    one, four = out[1][0], out[4][0]
    assert len(four.capsules) == 4
    assert gap(one) > 0.2 * (math.sqrt(2) - 1)  # a capsule round a square bulges
    assert gap(four) < gap(one) - 0.03
    # the 2 x 2 tiling: every piece spans the bar's length, a quarter of its section
    for q in four.pieces:
        ext = q.max(axis=0) - q.min(axis=0)
        assert ext == pytest.approx([1.0, 0.2, 0.2], abs=1e-9)
    for cover in (one, four):
        assert cf.union_depth(V, cover.capsules).min() >= 0.005 - 1e-12
        assert sum(_hull_volume(p) for p in cover.pieces) == pytest.approx(0.16, rel=1e-6)


def test_self_pair_study_finds_a_pair_that_can_touch(shapes):
    """link_4~link_6 meshes come within about 16 mm at |A5| = 130 deg (refined minimum
    below the sampled one, both well inside never_m), far link pairs are 'never'."""
    model = pin.buildModelFromUrdf(str(URDF))
    cfg = cf.SelfPairConfig(samples=300, corner_samples=4, refine_starts=1,
                            refine_iterations=40, seed=5)
    Q = cf.joint_samples(model, cfg)
    assert len(Q) == 300 + 4 * 32
    lo, hi = model.lowerPositionLimit, model.upperPositionLimit
    assert np.all(Q >= lo) and np.all(Q <= hi)
    st = cf.study_self_pairs(model, shapes, Q, cfg)
    assert set(st.pairs) == set(non_adjacent_pairs(model, shapes))
    k = st.pairs.index(('link_4', 'link_6'))
    assert st.kind[k] == 'checked' and 0.0 < st.min_distance_m[k] <= st.min_sample_m[k]
    # the study's distances against coal called directly at the minimum found
    s4, s6 = (next(s for s in shapes if s.name == n) for n in ('link_4', 'link_6'))
    data = model.createData()
    pin.framesForwardKinematics(model, data, st.q_min[k])

    def tf(s):
        T = data.oMf[model.getFrameId(s.link)].homogeneous @ s.placement
        return coal.Transform3s(T[:3, :3], T[:3, 3])

    res = coal.DistanceResult()
    d = coal.distance(s4.geometry, tf(s4), s6.geometry, tf(s6), coal.DistanceRequest(), res)
    assert d == pytest.approx(st.min_distance_m[k], abs=1e-6)


# -- the committed capsule file -------------------------------------------------------------


def _body_of(model, link):
    return int(model.frames[model.getFrameId(link)].parentJoint)


def test_committed_capsules_cover_the_meshes_as_the_controller_places_them(
        shapes, follower):
    meta = yaml.safe_load(CAPSULES.read_text())['fit']
    margin = float(meta['margin_m'])
    assert margin >= 0.01 - 1e-12
    model = follower.model
    data = model.createData()
    cap_body = np.array([_body_of(model, c.link_a) for c in follower.capsules])
    for c in follower.capsules:  # both ends on one link (the controller's requirement)
        assert c.link_a == c.link_b
    # the fixed base's capsules (and only they) are self_only, and they come last
    flags = [c.self_only for c in follower.capsules]
    assert flags == [bool(b == 0) for b in cap_body]
    assert any(flags) and flags == sorted(flags)
    moving = list(shapes)  # every body, the fixed base included
    assert {_body_of(model, s.link) for s in moving} <= set(cap_body.tolist())
    rng = np.random.default_rng(11)
    lo, hi = follower.limits.lower, follower.limits.upper
    worst = math.inf
    for q in rng.uniform(lo, hi, size=(200, 6)):
        seg = follower.segments(q)
        pin.framesForwardKinematics(model, data, q)
        for s in moving:
            T = data.oMf[model.getFrameId(s.link)].homogeneous
            P = s.points @ T[:3, :3].T + T[:3, 3]
            mine = np.flatnonzero(cap_body == _body_of(model, s.link))
            caps = [cf.Capsule(seg.a[i], seg.b[i], float(seg.radius[i])) for i in mine]
            worst = min(worst, float(cf.union_depth(P, caps).min()))
    assert worst >= margin - 1e-6, f'a mesh vertex is only {worst * 1e3:.4f} mm inside'


def test_committed_capsules_bulge_less_than_least_volume_ones(shapes):
    """The committed cover's largest gap from the meshes (coal distances of its union's
    boundary points, `cover_stats`) is no worse than one least-volume capsule's on any
    body, and clearly better on the boxy base and column (the false contacts of the
    volume fit came from there)."""
    model = pin.buildModelFromUrdf(str(URDF))
    spec = yaml.safe_load(CAPSULES.read_text())['capsules']
    quick = cf.FitConfig(directions=60, rho_steps=12, refine=2, nm_iterations=150)
    for g in cf.shape_groups(model, shapes):
        mine = tuple(cf.Capsule(np.array(c['point_a'], float), np.array(c['point_b'], float),
                                float(c['radius_m'])) for c in spec if c['link_a'] == g.link)
        assert mine, g.link
        ours = cf.cover_stats(cf.LinkCover(g, (g.points,), mine), shapes, model, samples=1000)
        one = cf.fit_capsule(g.points, quick)
        ref = cf.cover_stats(cf.LinkCover(g, (g.points,), (one,)), shapes, model,
                             samples=1000)
        assert ours.min_depth_m >= 0.01 - 1e-9
        assert ours.max_gap_m <= ref.max_gap_m + 1e-3, g.link
        if g.link in ('base_link', 'link_1'):
            assert ours.max_gap_m < ref.max_gap_m - 0.04, g.link


def _mesh_pair_minima(follower, shapes, Q):
    """Smallest mesh distance per pair of bodies (joint ids) over Q [m]: coal called
    directly on each non-adjacent shape pair, placed by `RobotModel.frame_pose`."""
    model = follower.model
    body = {s.name: _body_of(model, s.link) for s in shapes}
    by_name = {s.name: s for s in shapes}
    pairs = non_adjacent_pairs(model, shapes)
    req, res = coal.DistanceRequest(), coal.DistanceResult()
    req.enable_signed_distance = True
    best = {}
    for q in Q:
        tf = {}
        for s in shapes:
            T = follower.frame_pose(q, s.link) @ s.placement
            tf[s.name] = coal.Transform3s(T[:3, :3], T[:3, 3])
        for a, b in pairs:
            res.clear()
            d = coal.distance(by_name[a].geometry, tf[a], by_name[b].geometry, tf[b], req, res)
            key = frozenset((body[a], body[b]))
            best[key] = min(best.get(key, math.inf), d)
    return best


def _seeded_q(follower, rng, n):
    """n configurations within the limits: a third with A5 at a limit (the wrist folded onto
    the arm), a third with A2 and A3 at limits (the arm folded back over its base)."""
    lo, hi = follower.limits.lower, follower.limits.upper
    Q = rng.uniform(lo, hi, size=(n, 6))
    k = n // 3
    Q[:k, 4] = rng.choice([lo[4], hi[4]], size=k)
    Q[k:2 * k, 1] = rng.choice([lo[1], hi[1]], size=k)
    Q[k:2 * k, 2] = rng.choice([lo[2], hi[2]], size=k)
    return Q


def test_committed_self_pairs_hold_every_pair_whose_meshes_come_within_touch_m(
        shapes, follower):
    """Coal on the meshes at 600 seeded configurations: every capsule pair on bodies whose
    meshes come within touch_m somewhere is a self pair (the arm against its base among
    them), and no self pair is on adjacent bodies."""
    touch_m = float(yaml.safe_load(CAPSULES.read_text())['fit']['touch_m'])
    assert touch_m == pytest.approx(0.01)
    model = follower.model
    names = [c.name for c in follower.capsules]
    body = [_body_of(model, c.link_a) for c in follower.capsules]
    listed = {frozenset((names[i], names[j])) for i, j in follower.self_pairs}
    best = _mesh_pair_minima(follower, shapes, _seeded_q(follower, np.random.default_rng(12),
                                                         600))
    must = {frozenset((names[i], names[j])) for i in range(len(names))
            for j in range(i + 1, len(names))
            if best.get(frozenset((body[i], body[j])), math.inf) < touch_m}
    assert must, 'no mesh pair came within touch_m: the sampling misses the folds'
    assert any(0 in (body[names.index(n)] for n in p) for p in must), 'no base pair found'
    assert must <= listed, f'meshes within touch_m, not self pairs: ' \
        f'{sorted(map(sorted, must - listed))}'
    for i, j in follower.self_pairs:
        assert not adjacent_joints(model, body[i], body[j])


def test_capsule_pair_rule_follows_the_meshes_not_the_capsules():
    """A pair whose meshes stay 15 mm apart is not checked even if its capsules overlap;
    5 mm is; meshes in contact at every sample are 'always' (MoveIt)."""
    pairs = [('m1', 'm2'), ('m1', 'm3'), ('m2', 'm3')]
    study = cf.PairStudy(pairs, np.array([0.015, 0.005, -0.02]), np.array([0.02, 0.01, -0.02]),
                         np.array([0.0, 0.0, 1.0]), np.zeros((3, 6)),
                         ['checked', 'checked', 'always'], np.zeros((1, 3)))
    far = cf.capsule_pair_rule([('m1', 'm2')], study, 0.01)
    assert far.kind == 'apart' and far.mesh_min_m == pytest.approx(0.015)
    near = cf.capsule_pair_rule([('m2', 'm1'), ('m1', 'm3')], study, 0.01)
    assert near.kind == 'checked' and near.governing == ('m1', 'm3')
    assert cf.capsule_pair_rule([('m2', 'm3')], study, 0.01).kind == 'always'
    # an 'always' mesh pair does not govern while another of the bodies is live
    assert cf.capsule_pair_rule([('m1', 'm2'), ('m2', 'm3')], study, 0.01).kind == 'apart'
    assert cf.capsule_pair_rule([('m1', 'm2')], study, 0.02).kind == 'checked'
    with pytest.raises(cf.CapsuleFitError):
        cf.capsule_pair_rule([('m1', 'x')], study, 0.01)
    with pytest.raises(cf.CapsuleFitError):
        cf.SelfPairConfig(never_m=0.05, touch_m=0.06)


def test_pair_whose_meshes_never_come_within_touch_m_is_not_listed_though_capsules_overlap(
        shapes, follower):
    """forearm_a4~tool: at |A5| = 130 deg the capsules overlap (closed-form segment
    distance < 0), while the link_4 mesh stays > touch_m from link_6 and the camera tool
    there (coal directly) and in the file's own study; the pair is not a self pair."""
    d = yaml.safe_load(CAPSULES.read_text())
    touch_m = float(d['fit']['touch_m'])
    listed = {frozenset(p) for p in d['self_pairs']}
    assert frozenset(('forearm_a4', 'tool')) not in listed
    names = [c.name for c in follower.capsules]
    i, j = names.index('forearm_a4'), names.index('tool')
    model = follower.model
    rng = np.random.default_rng(13)
    lo, hi = follower.limits.lower, follower.limits.upper
    Q = rng.uniform(lo, hi, size=(300, 6))
    Q[:, 4] = rng.choice([lo[4], hi[4]], size=300)
    worst_cap = math.inf
    for q in Q:
        seg = follower.segments(q)
        worst_cap = min(worst_cap, _segment_min_distance(seg.a[i], seg.b[i], seg.a[j],
                                                         seg.b[j], 200)
                        - seg.radius[i] - seg.radius[j])
    assert worst_cap < 0.0, 'the capsules never overlap: the test shows nothing'
    best = _mesh_pair_minima(follower, shapes, Q)
    mesh = best[frozenset((_body_of(model, 'link_4'), _body_of(model, 'link_6')))]
    assert touch_m <= mesh < 0.05
    # the study's rule on the same bodies says 'apart' (small sampling, refined)
    cfg = cf.SelfPairConfig(samples=200, corner_samples=2, refine_starts=2,
                            refine_iterations=60, seed=3)
    Qs = cf.joint_samples(model, cfg)
    ss = cf.study_self_pairs(model, shapes, Qs, cfg)
    rule = cf.capsule_pair_rule(
        [p for p in ss.pairs if p[0] == 'link_4' and p[1] in ('link_6', 'camera_tool')], ss,
        touch_m)
    assert rule.kind == 'apart' and rule.mesh_min_m >= touch_m


def test_committed_shape_self_pairs_name_non_adjacent_meshes(shapes):
    model = pin.buildModelFromUrdf(str(URDF))
    pairs = load_shape_self_pairs(CAPSULES)
    assert pairs, 'the capsule file has no shape_self_pairs'
    allowed = {frozenset(p) for p in non_adjacent_pairs(model, shapes)}
    assert {frozenset(p) for p in pairs} <= allowed
    # the link_4~tool-body mesh pairs that come within 17 mm are listed
    assert {frozenset(('link_4', 'link_6')), frozenset(('link_4', 'camera_tool'))} <= {
        frozenset(p) for p in pairs}
    assert len(body_joints(model, shapes)) == len(shapes)


def _script():
    spec = importlib.util.spec_from_file_location('fit_capsules', SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_check_mode_passes_the_committed_file_and_fails_a_thinner_one(tmp_path, capsys):
    mod = _script()
    assert mod.main(['--check', '--check-samples', '600']) == 0
    d = yaml.safe_load(CAPSULES.read_text())
    d['capsules'][0]['radius_m'] = float(d['capsules'][0]['radius_m']) - 0.002
    thin = tmp_path / 'thin.yaml'
    thin.write_text(yaml.safe_dump(d))
    assert mod.main(['--check', '--check-samples', '600', '--out', str(thin)]) == 1
    assert 'inside its capsules' in capsys.readouterr().out
    d = yaml.safe_load(CAPSULES.read_text())
    assert ['column', 'tool'] in d['self_pairs']
    d['self_pairs'] = [p for p in d['self_pairs'] if set(p) != {'column', 'tool'}]
    less = tmp_path / 'less.yaml'
    less.write_text(yaml.safe_dump(d))
    assert mod.main(['--check', '--check-samples', '600', '--out', str(less)]) == 1
    assert 'column~tool' in capsys.readouterr().out
    d = yaml.safe_load(CAPSULES.read_text())
    d['self_pairs'].append(['forearm_2', 'wrist'])  # meshes link_3~link_5 > 100 mm apart
    more = tmp_path / 'more.yaml'
    more.write_text(yaml.safe_dump(d))
    assert mod.main(['--check', '--check-samples', '600', '--out', str(more)]) == 1
    assert 'forearm_2~wrist is a self pair' in capsys.readouterr().out
    d = yaml.safe_load(CAPSULES.read_text())
    for c in d['capsules']:
        c.pop('self_only', None)
    moved = tmp_path / 'moved.yaml'
    moved.write_text(yaml.safe_dump(d))
    assert mod.main(['--check', '--check-samples', '600', '--out', str(moved)]) == 1
    assert 'self_only is False' in capsys.readouterr().out
