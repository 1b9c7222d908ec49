"""The C++ steepest-descent estimator (``_sd_estimator``) against independent oracles.

Three kinds of oracle, each with a tolerance from the estimator's own bounds:

* closed forms: a segment outside a sphere (its distance to the centre minus the radii) and
  a point outside a box (the norm of the excess over the half sizes), at convergence, to the
  stopping tolerance ``tolerance_m`` (twice it for the witness points);
* determinism: the same inputs give the same bits (two estimators on one moving scene, and
  an estimator replayed after ``reset``); the controller's packed entry point and ``near``
  give what ``update`` gives;
* a numpy transcription of the same equations (``test/sd_reference.py``,
  ``NumpySteepestDescent``; thesis 4.12-4.17 over the rows of each shape family). Neither
  reproduces the other's floating-point evaluation order (the C++ may fuse multiply-adds),
  so they agree to round-off on one evaluation, and the question is what the warm-started
  descent makes of a difference of an ulp:

  - at convergence (frozen scenes, every pair converged in both): the fixed point is the
    distance of a convex problem, which both reach to within their stopping tolerance, so
    they agree to ``2 tolerance_m`` (primitives and composites alike);
  - tick by tick on moving scenes (cold and warm starts, the broad phase, penetrations,
    zero-length segments, far-side restarts, relayouts): a rounding difference now and then
    flips a branch of the descent (a trust halving, an over-relaxation, a kink test), after
    which the two estimates differ by up to the steps of a tick, ``h1 + h2``, until both
    have re-converged. So every tick agrees to ``h1 + h2`` (20 mm at the defaults) and the
    median tick to ``10 tolerance_m`` (0.1 mm) on primitives. On intersection composites a
    pair that takes the other branch at a kink can lag the other implementation by a few
    ticks of steps before both re-converge, so every tick agrees to ``4 (h1 + h2)`` and the
    median tick to ``h2 / 4``. The structure (pair indices, the broad phase's evaluated
    pairs, cold starts) is equal.

Coal's distances (converged, tracking, penetration depths) are the oracle of
``test_distance.py``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from cell.core.obstacles import Box, Cylinder, Ellipsoid, Sphere, Superellipsoid, pose_matrix
from cell.core.transforms import rpy_to_matrix
from follower_controller.core import distance_types, sd_layout
from follower_controller.core.distance import (
    DistanceConfig, DistanceInputError, PosedObstacle, SteepestDescentDistance)
from scenes import (
    COMPOSITES, PRIMITIVES, make_scene, obstacles_at, segments, segments_at, tick_packed)
from sd_reference import NumpySteepestDescent
from sweep import sweeping_arm

CFG = DistanceConfig()
TICK_BOUND_M = CFG.step_normal_m + CFG.step_tangent_m   # the steps of one tick
TICK_BOUND_COMPOSITES_M = 4.0 * TICK_BOUND_M
MEDIAN_PRIMITIVES_M = 10.0 * CFG.tolerance_m
MEDIAN_COMPOSITES_M = 0.25 * CFG.step_tangent_m
CONVERGED_M = 2.0 * CFG.tolerance_m
FIELDS = ('distance', 'point_robot', 'point_obstacle', 'normal', 'point_obstacle_velocity')
FLAGS = ('seg_index', 'obs_index', 'evaluated')


def _compare(k, ref, where, tol=TICK_BOUND_M):
    """Same structure, finite, distances within tol; returns the largest distance gap."""
    assert type(k) is type(ref)
    for f in FIELDS:
        x, y = np.asarray(getattr(k, f)), np.asarray(getattr(ref, f))
        assert x.shape == y.shape, (where, f)
        assert np.isfinite(x).all(), (where, f)
    for f in FLAGS:
        if hasattr(ref, f):
            np.testing.assert_array_equal(getattr(k, f), getattr(ref, f), err_msg=str((where, f)))
    err = float(np.max(np.abs(k.distance - ref.distance), initial=0.0))
    assert err <= tol, (where, err)
    if hasattr(ref, 'min_distance_m'):
        assert abs(k.min_distance_m - ref.min_distance_m) <= tol, where
    return err


def _exact(k, ref, where):
    """Two results of the same implementation: equal bit for bit."""
    for f in FIELDS + FLAGS:
        if hasattr(ref, f):
            np.testing.assert_array_equal(getattr(k, f), getattr(ref, f), err_msg=str((where, f)))
    if hasattr(ref, 'min_distance_m'):
        assert k.min_distance_m == ref.min_distance_m, where


def _median_ok(errs, bound):
    med = float(np.median(errs))
    print(f'\nmax |C++ - numpy| {max(errs):.2e} m, median tick {med:.2e} m')
    assert med <= bound, med


def _pair(config=None):
    cfg = config or DistanceConfig()
    return SteepestDescentDistance(cfg), NumpySteepestDescent(cfg)


def _cold(est):
    return est.last_cold_starts


def _near_of_update(res, rng_m, velocities):
    """`near` as `update` filtered to the pairs within their obstacle's range."""
    rng = np.broadcast_to(np.asarray(rng_m, dtype=float), (int(res.obs_index.max()) + 1,))
    keep = np.flatnonzero(res.distance <= rng[res.obs_index])
    vel = res.point_obstacle_velocity[keep] if velocities else np.zeros((keep.size, 3))
    return distance_types.NearPairs(
        res.distance[keep], res.point_robot[keep], res.point_obstacle[keep], res.normal[keep],
        res.seg_index[keep], res.obs_index[keep], vel, float(res.distance.min()))


@pytest.mark.parametrize('shapes', ['primitives', 'composites'])
@pytest.mark.parametrize('seed', [0, 1, 2])
def test_converged_distances_equal_the_oracle(seed, shapes):
    """Frozen scenes, 200 ticks: where both converged they agree to 2 tolerance_m."""
    rng = np.random.default_rng(seed)
    seg = segments(rng, 8, 0.0)
    scene = make_scene(rng, PRIMITIVES if shapes == 'primitives' else COMPOSITES)
    n_conv = 0
    for t in (0.0, 0.4):
        a, b, r = segments_at(seg, t)
        obs = obstacles_at(scene, t)
        ker, ref = _pair()
        for _ in range(200):
            rk, rr = ker.update(a, b, r, obs), ref.update(a, b, r, obs)
        both = rk.converged & rr.converged
        np.testing.assert_array_equal(rk.penetrating, rr.penetrating)
        np.testing.assert_allclose(rk.distance[both], rr.distance[both], rtol=0,
                                   atol=CONVERGED_M)
        n_conv += int(both.sum())
        assert both.sum() >= 0.5 * both.size, (t, int(both.sum()))
    assert n_conv > 0


@pytest.mark.parametrize('seed', [0, 1, 2])
def test_update_matches_reference_on_moving_primitives(seed):
    """All pairs, 8 segments x 10 obstacles, 400 ticks (see the module docstring)."""
    rng = np.random.default_rng(seed)
    seg = segments(rng, 8, 0.0)
    scene = make_scene(rng, PRIMITIVES)
    ker, ref = _pair()
    pen, errs = 0, []
    for tick in range(400):
        t = tick * 0.002
        a, b, r = segments_at(seg, t)
        obs = obstacles_at(scene, t)
        rk, rr = ker.update(a, b, r, obs), ref.update(a, b, r, obs)
        errs.append(_compare(rk, rr, ('tick', tick)))
        assert _cold(ker) == _cold(ref), tick
        pen += int(rr.penetrating.sum())
    assert pen > 0  # the scene exercises the penetration path
    _median_ok(errs, MEDIAN_PRIMITIVES_M)


@pytest.mark.parametrize('rho', [0.15, 'per_obstacle'])
def test_broad_phase_and_near_match_reference(rho):
    """Broad phase (one range, or one per obstacle with inf entries) and the sparse near().

    The estimator's update against the oracle's; its near() against its own update
    filtered to the pairs within range (the same computation: bit for bit).
    """
    rng = np.random.default_rng(5)
    seg = segments(rng, 6, 0.0)
    scene = make_scene(rng, PRIMITIVES[:7])
    n_obs = len(scene)
    rng_m = (0.15 if rho == 0.15 else
             np.where(np.arange(n_obs) % 3 == 0, np.inf, rng.uniform(0.05, 0.3, n_obs)))
    ker_u, ref_u = _pair()
    ker_n = SteepestDescentDistance()
    errs = []
    for tick in range(300):
        t = tick * 0.003
        a, b, r = segments_at(seg, t)
        obs = obstacles_at(scene, t)
        full = ker_u.update(a, b, r, obs, rho_max_m=rng_m)
        errs.append(_compare(full, ref_u.update(a, b, r, obs, rho_max_m=rng_m),
                             ('update', tick)))
        assert _cold(ker_u) == _cold(ref_u), tick
        vel = tick % 2 == 0
        _exact(ker_n.near(a, b, r, obs, rng_m, velocities=vel),
               _near_of_update(full, rng_m, vel), ('near', tick))
    _median_ok(errs, MEDIAN_PRIMITIVES_M)


def test_relayout_keeps_warm_starts_like_the_reference():
    """Reordering, adding and removing obstacles, changing the segment count."""
    rng = np.random.default_rng(11)
    seg = segments(rng, 5, 0.0)
    scene = make_scene(rng, PRIMITIVES[:6])
    ids = [7, 3, 9, 1, 4, 8, 2]
    ker, ref = _pair()
    errs = []
    orders = [list(range(7)), [3, 0, 5, 1, 4, 2, 6], [0, 1, 2], list(range(7)), [6, 5, 4]]
    tick = 0
    for order in orders:
        for _ in range(40):
            t = tick * 0.002
            a, b, r = segments_at(seg, t)
            if tick % 80 >= 60:  # fewer segments for a while
                a, b, r = a[:3], b[:3], r[:3]
            full = obstacles_at(scene, t, ids)
            obs = [full[i] for i in order]
            errs.append(_compare(ker.update(a, b, r, obs), ref.update(a, b, r, obs), tick))
            assert _cold(ker) == _cold(ref), tick   # the warm starts kept are the same
            tick += 1
    _median_ok(errs, MEDIAN_PRIMITIVES_M)


def test_degenerate_inputs_match_reference():
    """Zero-length segments, segments through centres, touching, identical end points."""
    shapes = [Sphere(0.2), Box((0.3, 0.3, 0.3)), Cylinder(0.15, 0.4), Ellipsoid((0.1, 0.2, 0.3)),
              Superellipsoid((0.2, 0.2, 0.2), 0.5, 0.5)]
    obs = [PosedObstacle(i, s, pose_matrix([0, 0, 0], rpy_to_matrix([0.2 * i, 0.1, 0])))
           for i, s in enumerate(shapes)]
    a = np.array([[0, 0, 0], [0, 0, -0.1], [0.2, 0, 0], [0.5, 0.5, 0.5], [-1, 0, 0.01],
                  [0, 0, 0.25]], dtype=float)
    b = np.array([[0, 0, 0], [0, 0, 0.1], [0.2, 0, 0], [0.5, 0.5, 0.5], [1, 0, 0.01],
                  [0.1, 0, 0.25]], dtype=float)
    r = np.array([0.05, 0.0, 0.02, 0.1, 0.03, 0.05])
    ker, ref = _pair()
    errs = [_compare(ker.update(a, b, r, obs), ref.update(a, b, r, obs), tick)
            for tick in range(60)]
    _median_ok(errs, MEDIAN_PRIMITIVES_M)


def test_composites_match_reference():
    """Unions (composed part poses) and intersection composites over many ticks."""
    rng = np.random.default_rng(21)
    seg = segments(rng, 6, 0.0)
    scene = make_scene(rng, COMPOSITES + PRIMITIVES[:3])
    ker, ref = _pair()
    errs = []
    for tick in range(300):
        t = tick * 0.002
        a, b, r = segments_at(seg, t)
        obs = obstacles_at(scene, t)
        errs.append(_compare(ker.update(a, b, r, obs), ref.update(a, b, r, obs), tick,
                             TICK_BOUND_COMPOSITES_M))
        assert _cold(ker) == _cold(ref), tick
    _median_ok(errs, MEDIAN_COMPOSITES_M)


def test_input_errors_match_reference():
    """The same DistanceInputError messages; a failed call changes nothing."""
    obs = [PosedObstacle(0, Sphere(0.1), pose_matrix([1, 0, 0]))]
    a, b, r = np.zeros((2, 3)), np.ones((2, 3)), np.array([0.1, 0.1])
    ker, ref = _pair()
    before = ker.update(a, b, r, obs)
    ref.update(a, b, r, obs)
    bad_pose = [obs[0]._replace(pose=np.full((4, 4), np.nan))]
    cases = [((a * np.nan, b, r, obs), {}), ((a, b, -r, obs), {}), ((a, b, r, bad_pose), {}),
             ((a, b, r, obs), {'rho_max_m': np.array([np.nan])}),
             ((a, b, r, obs), {'rho_max_m': np.array([0.1, 0.2])}),
             ((a[:1], b, r, obs), {})]
    for args, kw in cases:
        with pytest.raises(DistanceInputError) as e_k:
            ker.update(*args, **kw)
        with pytest.raises(DistanceInputError) as e_r:
            ref.update(*args, **kw)
        assert str(e_k.value) == str(e_r.value)
    _compare(ker.update(a, b, r, obs), ref.update(a, b, r, obs), 'after errors',
             CONVERGED_M)
    assert before.distance.shape == (2,)
    empty = ker.near(a, b, r, [], 0.3)
    assert empty.min_distance_m == math.inf and empty.distance.size == 0
    assert ker.update(a, b, r, []).distance.shape == (0,)


def test_link_through_obstacles_and_out_again_matches_reference():
    """Links sweeping through a box, a cylinder and a superellipsoid: penetration, far-side
    restarts and recovery (the arm of test_distance.test_link_through_a_box_and_out_again)."""
    shapes = [Box((0.32, 0.5, 0.26)), Cylinder(0.15, 0.3),
              Superellipsoid((0.15, 0.25, 0.13), 0.5, 0.8)]
    obs = [PosedObstacle(i, s, pose_matrix([0.78, 0.05 * i, 0.32],
                                           rpy_to_matrix([0.0, 0.45, 0.2 * i])))
           for i, s in enumerate(shapes)]
    ker, ref = _pair()
    r = np.array([0.05, 0.04, 0.03])
    pen, errs = 0, []
    for k in range(1300, 2500, 2):
        t = k * 1e-3
        pts = sweeping_arm(t)
        a, b = pts[:3], pts[1:]
        rk, rr = ker.update(a, b, r, obs), ref.update(a, b, r, obs)
        errs.append(_compare(rk, rr, k))
        assert _cold(ker) == _cold(ref), k
        pen += int(rr.penetrating.sum())
    assert pen > 0
    _median_ok(errs, MEDIAN_PRIMITIVES_M)


def test_far_side_restarts_match_reference():
    """Segments jumping to the far side of the obstacles (the far-side equilibrium, 4.15)."""
    shapes = [Box((0.3, 0.4, 0.2)), Cylinder(0.15, 0.3), Sphere(0.2),
              Ellipsoid((0.3, 0.2, 0.1)), Superellipsoid((0.2, 0.25, 0.15), 0.5, 0.8)]
    obs = [PosedObstacle(i, s, pose_matrix([2.0 * i, 0.0, 0.0], rpy_to_matrix([0.1, 0.2, 0])))
           for i, s in enumerate(shapes)]
    ker, ref = _pair()
    r = np.array([0.03, 0.05])
    restarts, errs = {'C++': 0, 'numpy': 0}, []
    for tick in range(200):
        side = 1.0 if (tick // 25) % 2 == 0 else -1.0
        x = 0.05 * math.sin(0.1 * tick)
        a0 = np.array([[x - 0.2, 0.05, 0.45 * side], [x, 0.4 * side, -0.1]])
        b0 = np.array([[x + 0.25, -0.05, 0.42 * side], [x + 0.1, 0.45 * side, 0.1]])
        shift = np.repeat(2.0 * np.arange(len(shapes)), 2)[:, None] * [1.0, 0.0, 0.0]
        a, b = np.tile(a0, (len(shapes), 1)) + shift, np.tile(b0, (len(shapes), 1)) + shift
        rr_ = np.tile(r, len(shapes))
        rk, rr = ker.update(a, b, rr_, obs), ref.update(a, b, rr_, obs)
        errs.append(_compare(rk, rr, tick))
        assert _cold(ker) == _cold(ref), tick
        restarts['C++'] += ker.last_restarts
        restarts['numpy'] += ref.last_restarts
    assert restarts['C++'] > 0 and restarts['numpy'] > 0, restarts
    _median_ok(errs, MEDIAN_PRIMITIVES_M)


def test_packed_tick_matches_near():
    """The controller's entry point (`packed` + `tick_packed`) gives what `near` gives on
    `PosedObstacle` lists, bit for bit (one estimator behind both)."""
    rng = np.random.default_rng(11)
    seg = segments(rng, 6, 0.0)
    scene = make_scene(rng, PRIMITIVES[:7])
    n_obs = len(scene)
    rng_m = rng.uniform(0.05, 0.3, n_obs)
    by_objects, by_packed = SteepestDescentDistance(), SteepestDescentDistance()
    key = None
    for tick in range(200):
        t = tick * 0.003
        a, b, r = segments_at(seg, t)
        obs = obstacles_at(scene, t)
        if key is None:
            key = [(o.id, o.shape) for o in obs]
        poses = np.array([o.pose for o in obs])
        twist = np.array([np.zeros(3) if o.linear_velocity is None else o.linear_velocity
                          for o in obs] + [np.zeros(3) if o.angular_velocity is None
                                           else o.angular_velocity for o in obs])
        vel = tick % 3 != 0
        want = by_objects.near(a, b, r, obs, rng_m, velocities=vel)
        rows, index, min_d = tick_packed(by_packed, a, b, r, key, poses,
                                         twist if vel else None, rng_m)
        _exact(distance_types._near_pairs(rows, index, min_d), want, ('packed', tick))
        assert distance_types._near_packed(want)[0].tolist() == rows.tolist()


def _segment_point_distance(a, b, p):
    """Distance of point p to the segment a-b (closed form)."""
    d = b - a
    t = 0.0 if d @ d == 0.0 else min(max((p - a) @ d / (d @ d), 0.0), 1.0)
    return float(np.linalg.norm(a + t * d - p))


def _converged(est, a, b, r, obs, ticks=300):
    for _ in range(ticks):
        out = est.update(a, b, r, obs)
        if out.converged.all():
            return out
    raise AssertionError(f'not converged in {ticks} ticks: {out.distance}')


def test_segments_outside_spheres_equal_the_closed_form():
    """d = |closest segment point - centre| - R - r, the witnesses on both surfaces, the
    normal along the gap; 40 random segments (some of zero length) around rotated spheres."""
    rng = np.random.default_rng(3)
    tol = CFG.tolerance_m
    for case in range(40):
        radius = rng.uniform(0.05, 0.4)
        centre = rng.uniform(-1.0, 1.0, 3)
        pose = pose_matrix(centre, rpy_to_matrix(rng.uniform(-3, 3, 3)))
        u = rng.normal(size=3)
        mid = centre + u / np.linalg.norm(u) * (radius + rng.uniform(0.05, 0.6))
        v = rng.normal(size=3)
        half = 0.0 if case % 5 == 0 else rng.uniform(0.0, 0.4)
        a, b = mid - half * v / np.linalg.norm(v), mid + half * v / np.linalg.norm(v)
        r = np.array([rng.uniform(0.0, 0.04)])
        axis = _segment_point_distance(a, b, centre)
        if axis < radius + 0.01:
            continue
        out = _converged(SteepestDescentDistance(), a[None], b[None], r,
                         [PosedObstacle(0, Sphere(radius), pose)])
        assert out.distance[0] == pytest.approx(axis - radius - r[0], abs=tol), case
        on_sphere = np.linalg.norm(out.point_obstacle[0] - centre)
        assert on_sphere == pytest.approx(radius, abs=2 * tol), case
        assert _segment_point_distance(a, b, out.point_robot[0]) < 1e-12, case
        gap = out.point_robot[0] - out.point_obstacle[0]
        np.testing.assert_allclose(out.normal[0], gap / np.linalg.norm(gap), atol=1e-6)
        assert not out.penetrating[0]


def test_points_outside_boxes_equal_the_closed_form():
    """A point (zero-length segment) outside a rotated box: d = |max(|x| - h, 0)| - r in the
    box frame, at a face, an edge or a corner (the exact edge and corner treatment)."""
    rng = np.random.default_rng(4)
    tol = CFG.tolerance_m
    regions = set()
    for case in range(60):
        half = rng.uniform(0.05, 0.3, 3)
        rot = rpy_to_matrix(rng.uniform(-3, 3, 3))
        pose = pose_matrix(rng.uniform(-1.0, 1.0, 3), rot)
        local = rng.uniform(-1.0, 1.0, 3) * (half + 0.3)
        excess = np.maximum(np.abs(local) - half, 0.0)
        if np.linalg.norm(excess) < 0.01:
            continue
        regions.add(int(np.count_nonzero(excess)))  # 1: face, 2: edge, 3: corner
        p = pose[:3, :3] @ local + pose[:3, 3]
        r = np.array([0.02])
        out = _converged(SteepestDescentDistance(), p[None], p[None], r,
                         [PosedObstacle(0, Box(tuple(2 * half)), pose)])
        assert out.distance[0] == pytest.approx(np.linalg.norm(excess) - r[0], abs=tol), case
        witness = rot.T @ (out.point_obstacle[0] - pose[:3, 3])
        np.testing.assert_allclose(witness, np.clip(local, -half, half), atol=2 * tol)
    assert regions == {1, 2, 3}


def test_same_inputs_give_the_same_bits():
    """Two estimators stepped on one moving scene (cold starts, penetrations, the broad
    phase) agree bit for bit every tick, and so does one replayed after reset()."""
    rng = np.random.default_rng(8)
    seg = segments(rng, 6, 0.0)
    scene = make_scene(rng, PRIMITIVES + COMPOSITES)
    first, second = SteepestDescentDistance(), SteepestDescentDistance()
    ticks = []
    for tick in range(150):
        a, b, r = segments_at(seg, tick * 0.002)
        obs = obstacles_at(scene, tick * 0.002)
        rho = 0.2 if tick % 2 else np.inf
        got = first.update(a, b, r, obs, rho_max_m=rho)
        _exact(got, second.update(a, b, r, obs, rho_max_m=rho), tick)
        ticks.append((a, b, r, obs, rho, got))
    assert sum(int(t[5].penetrating.sum()) for t in ticks) > 0
    first.reset()
    for tick, (a, b, r, obs, rho, want) in enumerate(ticks):
        _exact(first.update(a, b, r, obs, rho_max_m=rho), want, ('replay', tick))


def test_bad_calls_of_the_extension_name_the_argument():
    """The extension's own checks: settings by field, buffers by argument, set-up order."""
    ext = sd_layout._sd_estimator
    good = {'h1': 0.01, 'h2': 0.01, 'cold_step': 0.05, 'cold_iterations': 40,
            'iterations': 1, 'tolerance': 1e-5, 'contact': 0.005}
    for field, bad in (('h1', 0.0), ('h2', math.nan), ('cold_step', -1.0)):
        with pytest.raises(ValueError, match=f'Settings.{field} '):
            ext.Settings(**{**good, field: bad})
    with pytest.raises(ValueError, match='iterations'):
        ext.Settings(**{**good, 'iterations': 0})
    est = ext.Estimator(ext.Settings(**good), 1, 1)
    with pytest.raises(ValueError, match='obstacle index'):
        est.add_halfspace(1, None)
    est.add_halfspace(0, None)
    est.seal()
    with pytest.raises(RuntimeError, match='after seal'):
        est.add_halfspace(0, None)
    a, r, obuf = np.zeros((1, 3)), np.zeros(1), np.zeros((6, 4))
    obuf[:4] = np.eye(4)
    out, flags = np.empty((1, 13)), np.empty((1, 3), dtype=bool)
    assert est.update(a, a, r, obuf, np.zeros(1), 0, False, out, flags) == 0
    assert out[0, 0] == 0.0 and flags[0].tolist() == [True, True, False]
    with pytest.raises(ValueError, match='out must be'):
        est.update(a, a, r, obuf, np.zeros(1), 0, False, np.empty((1, 12)), flags)
    with pytest.raises(ValueError, match='obuf must be'):
        est.update(a, a, r, obuf[:2], np.zeros(1), 0, False, out, flags)
    with pytest.raises(ValueError, match='adopt'):
        est.adopt(est, [0, 0])
