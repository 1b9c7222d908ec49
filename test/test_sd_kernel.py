"""The compiled steepest-descent kernel (sd_kernel) against the numpy reference of distance.

The numpy implementation of :class:`SteepestDescentDistance` (thesis 4.12-4.17, kept as
``SteepestDescentDistance(config, _reference=True)``) is the independent oracle: both run
side by side on random moving scenes over many ticks (cold starts, warm starts, the broad
phase, penetrations, zero-length segments, far-side restarts, relayouts) and must agree to
1e-9. The kernel reproduces numpy's floating-point evaluation order, so for the primitives
they agree bit for bit. Composite parts evaluate child transforms with BLAS in the reference,
whose rounding depends on the CPU kernel and the batch size; they are compared to 1e-6.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from cell.core.obstacles import (
    Box, Cylinder, Ellipsoid, Sphere, Superellipsoid, pose_matrix, rpy_to_rotation)
from follower_controller.core import distance_types
from follower_controller.core.distance import (
    DistanceConfig, DistanceInputError, PosedObstacle, SteepestDescentDistance)
from scenes import (
    COMPOSITES, PRIMITIVES, make_scene, obstacles_at, segments, segments_at)
from sd_reference import NumpySteepestDescent
from sweep import sweeping_arm

FIELDS = ('distance', 'point_robot', 'point_obstacle', 'normal', 'point_obstacle_velocity')
FLAGS = ('seg_index', 'obs_index', 'converged', 'evaluated', 'penetrating')


def _compare(k, ref, tol, where):
    assert type(k) is type(ref)
    for f in FIELDS:
        x, y = np.asarray(getattr(k, f)), np.asarray(getattr(ref, f))
        assert x.shape == y.shape, (where, f)
        assert np.isfinite(x).all(), (where, f)
        if x.size:
            err = float(np.max(np.abs(x - y)))
            assert err <= tol, (where, f, err)
    for f in FLAGS:
        if hasattr(ref, f):
            np.testing.assert_array_equal(getattr(k, f), getattr(ref, f), err_msg=str((where, f)))
    if hasattr(ref, 'min_distance_m'):
        assert abs(k.min_distance_m - ref.min_distance_m) <= tol, where


def _pow_is_bitwise() -> bool:
    """numba's pow (the platform libm) and numpy's (its own SIMD loops) agree bit for bit?

    On CPUs where numpy dispatches pow to AVX-512 loops they differ by one ulp on ~5 % of
    arguments; the superellipsoid's p-norms then differ by an ulp, and the warm-started
    descent (one iteration per tick) amplifies that into transient differences of mm.
    """
    import numba

    @numba.njit(cache=False)
    def _pow(a, p):
        out = np.empty_like(a)
        for i in range(a.size):
            out[i] = a[i] ** p[i]
        return out

    rng = np.random.default_rng(0)
    a, p = rng.uniform(0.0, 1.0, 20000), rng.uniform(0.5, 3.0, 20000)
    return bool((_pow(a, p) == a ** p).all())


POW_BITWISE = _pow_is_bitwise()


def _has_superellipsoid(shape) -> bool:
    children = getattr(shape, 'children', None) or getattr(shape, 'parts', None) or ()
    return isinstance(shape, Superellipsoid) or any(
        _has_superellipsoid(c[0] if isinstance(c, tuple) else c) for c in children)


def bitwise(shapes):
    """The shapes compared bit for bit here: all where pow agrees, else no superellipsoids
    (those are compared at convergence, test_superellipsoid_converges_to_the_reference)."""
    return list(shapes) if POW_BITWISE else [s for s in shapes if not _has_superellipsoid(s)]


BITWISE_PRIMITIVES = bitwise(PRIMITIVES)


def _pair(config=None):
    cfg = config or DistanceConfig()
    return SteepestDescentDistance(cfg), NumpySteepestDescent(cfg)


def _counters(est):
    return est.last_cold_starts, est.last_penetration_checks, est.last_restarts


@pytest.mark.parametrize('seed', [0, 1, 2])
def test_update_matches_reference_on_moving_primitives(seed):
    """All pairs, 8 segments x 11 obstacles, 400 ticks: bit-for-bit agreement (<= 1e-9)."""
    rng = np.random.default_rng(seed)
    seg = segments(rng, 8, 0.0)
    scene = make_scene(rng, BITWISE_PRIMITIVES)
    ker, ref = _pair()
    pen = 0
    for tick in range(400):
        t = tick * 0.002
        a, b, r = segments_at(seg, t)
        obs = obstacles_at(scene, t)
        rk, rr = ker.update(a, b, r, obs), ref.update(a, b, r, obs)
        _compare(rk, rr, 1e-9, ('tick', tick))
        assert _counters(ker) == _counters(ref), tick
        pen += int(rr.penetrating.sum())
    assert pen > 0  # the scene exercises the penetration path


def test_superellipsoid_converges_to_the_reference():
    """Static superellipsoids: after enough ticks kernel and reference reach the same
    distance within the estimator's tolerance (whatever pow's last ulp)."""
    rng = np.random.default_rng(3)
    seg = segments(rng, 8, 0.0)
    scene = make_scene(rng, [s for s in PRIMITIVES if isinstance(s, Superellipsoid)])
    cfg = DistanceConfig()
    ker, ref = _pair(cfg)
    a, b, r = segments_at(seg, 0.0)
    obs = obstacles_at(scene, 0.0)
    for _ in range(400):
        rk, rr = ker.update(a, b, r, obs), ref.update(a, b, r, obs)
    assert rr.converged.all() and rk.converged.all()
    np.testing.assert_allclose(rk.distance, rr.distance, rtol=0, atol=2 * cfg.tolerance_m)


@pytest.mark.parametrize('rho', [0.15, 'per_obstacle'])
def test_broad_phase_and_near_match_reference(rho):
    """Broad phase (one range, or one per obstacle with inf entries) and the sparse near()."""
    rng = np.random.default_rng(5)
    seg = segments(rng, 6, 0.0)
    scene = make_scene(rng, BITWISE_PRIMITIVES[:7])
    n_obs = len(scene)
    rng_m = (0.15 if rho == 0.15 else
             np.where(np.arange(n_obs) % 3 == 0, np.inf, rng.uniform(0.05, 0.3, n_obs)))
    ker_u, ref_u = _pair()
    ker_n, ref_n = _pair()
    for tick in range(300):
        t = tick * 0.003
        a, b, r = segments_at(seg, t)
        obs = obstacles_at(scene, t)
        _compare(ker_u.update(a, b, r, obs, rho_max_m=rng_m),
                 ref_u.update(a, b, r, obs, rho_max_m=rng_m), 1e-9, ('update', tick))
        vel = tick % 2 == 0
        _compare(ker_n.near(a, b, r, obs, rng_m, velocities=vel),
                 ref_n.near(a, b, r, obs, rng_m, velocities=vel), 1e-9, ('near', tick))
        assert _counters(ker_n) == _counters(ref_n), tick


def test_relayout_keeps_warm_starts_like_the_reference():
    """Reordering, adding and removing obstacles, changing the segment count."""
    rng = np.random.default_rng(11)
    seg = segments(rng, 5, 0.0)
    scene = make_scene(rng, BITWISE_PRIMITIVES[:6])
    ids = [7, 3, 9, 1, 4, 8, 2]
    ker, ref = _pair()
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
            _compare(ker.update(a, b, r, obs), ref.update(a, b, r, obs), 1e-9, tick)
            assert _counters(ker) == _counters(ref), tick
            tick += 1


def test_degenerate_inputs_match_reference():
    """Zero-length segments, segments through centres, touching, identical end points."""
    shapes = [Sphere(0.2), Box((0.3, 0.3, 0.3)), Cylinder(0.15, 0.4), Ellipsoid((0.1, 0.2, 0.3)),
              Superellipsoid((0.2, 0.2, 0.2), 0.5, 0.5)]
    obs = [PosedObstacle(i, s, pose_matrix([0, 0, 0], rpy_to_rotation([0.2 * i, 0.1, 0])))
           for i, s in enumerate(shapes)]
    a = np.array([[0, 0, 0], [0, 0, -0.1], [0.2, 0, 0], [0.5, 0.5, 0.5], [-1, 0, 0.01],
                  [0, 0, 0.25]], dtype=float)
    b = np.array([[0, 0, 0], [0, 0, 0.1], [0.2, 0, 0], [0.5, 0.5, 0.5], [1, 0, 0.01],
                  [0.1, 0, 0.25]], dtype=float)
    r = np.array([0.05, 0.0, 0.02, 0.1, 0.03, 0.05])
    ker, ref = _pair()
    for tick in range(60):
        _compare(ker.update(a, b, r, obs), ref.update(a, b, r, obs), 1e-9, tick)


def test_composites_match_reference():
    """Unions (composed part poses) and intersection composites over many ticks.

    The reference evaluates composite children with BLAS matrix products, whose rounding
    differs between CPU kernels and batch sizes; agreement to 1e-6.
    """
    rng = np.random.default_rng(21)
    seg = segments(rng, 6, 0.0)
    scene = make_scene(rng, bitwise(COMPOSITES + PRIMITIVES[:3]))
    ker, ref = _pair()
    errs = []
    for tick in range(300):
        t = tick * 0.002
        a, b, r = segments_at(seg, t)
        obs = obstacles_at(scene, t)
        rk, rr = ker.update(a, b, r, obs), ref.update(a, b, r, obs)
        _compare(rk, rr, 1e-6, tick)
        errs.append(float(np.max(np.abs(rk.distance - rr.distance))))
    print(f'\ncomposites: max |kernel - numpy| {max(errs):.2e} m')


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
    _compare(ker.update(a, b, r, obs), ref.update(a, b, r, obs), 1e-9, 'after errors')
    assert before.distance.shape == (2,)
    empty = ker.near(a, b, r, [], 0.3)
    assert empty.min_distance_m == math.inf and empty.distance.size == 0
    assert ker.update(a, b, r, []).distance.shape == (0,)


def test_link_through_obstacles_and_out_again_matches_reference():
    """Links sweeping through a box, a cylinder and a superellipsoid: penetration, far-side
    restarts and recovery (the arm of test_distance.test_link_through_a_box_and_out_again)."""
    shapes = bitwise([Box((0.32, 0.5, 0.26)), Cylinder(0.15, 0.3),
                      Superellipsoid((0.15, 0.25, 0.13), 0.5, 0.8)])
    obs = [PosedObstacle(i, s, pose_matrix([0.78, 0.05 * i, 0.32],
                                           rpy_to_rotation([0.0, 0.45, 0.2 * i])))
           for i, s in enumerate(shapes)]
    ker, ref = _pair()
    r = np.array([0.05, 0.04, 0.03])
    pen = 0
    for k in range(1300, 2500, 2):
        t = k * 1e-3
        pts = sweeping_arm(t)
        a, b = pts[:3], pts[1:]
        rk, rr = ker.update(a, b, r, obs), ref.update(a, b, r, obs)
        _compare(rk, rr, 1e-9, k)
        assert _counters(ker) == _counters(ref), k
        pen += int(rr.penetrating.sum())
    assert pen > 0


def test_far_side_restarts_match_reference():
    """Segments jumping to the far side of the obstacles (the far-side equilibrium, 4.15)."""
    shapes = bitwise([Box((0.3, 0.4, 0.2)), Cylinder(0.15, 0.3), Sphere(0.2),
                      Ellipsoid((0.3, 0.2, 0.1)), Superellipsoid((0.2, 0.25, 0.15), 0.5, 0.8)])
    obs = [PosedObstacle(i, s, pose_matrix([2.0 * i, 0.0, 0.0], rpy_to_rotation([0.1, 0.2, 0])))
           for i, s in enumerate(shapes)]
    ker, ref = _pair()
    r = np.array([0.03, 0.05])
    restarts = 0
    for tick in range(200):
        side = 1.0 if (tick // 25) % 2 == 0 else -1.0
        x = 0.05 * math.sin(0.1 * tick)
        a0 = np.array([[x - 0.2, 0.05, 0.45 * side], [x, 0.4 * side, -0.1]])
        b0 = np.array([[x + 0.25, -0.05, 0.42 * side], [x + 0.1, 0.45 * side, 0.1]])
        shift = np.repeat(2.0 * np.arange(len(shapes)), 2)[:, None] * [1.0, 0.0, 0.0]
        a, b = np.tile(a0, (len(shapes), 1)) + shift, np.tile(b0, (len(shapes), 1)) + shift
        rr_ = np.tile(r, len(shapes))
        rk, rr = ker.update(a, b, rr_, obs), ref.update(a, b, rr_, obs)
        _compare(rk, rr, 1e-9, tick)
        assert _counters(ker) == _counters(ref), tick
        restarts += ref.last_restarts
    assert restarts > 0


def test_near_arrays_and_rows_match_near():
    """The array entry points (`near_arrays`, `near_rows`) give what `near` gives on objects,
    kernel and reference path alike."""
    rng = np.random.default_rng(11)
    seg = segments(rng, 6, 0.0)
    scene = make_scene(rng, BITWISE_PRIMITIVES[:7])
    n_obs = len(scene)
    rng_m = rng.uniform(0.05, 0.3, n_obs)
    est = {name: SteepestDescentDistance() for name in ('objects', 'arrays', 'rows')}
    est['reference'] = NumpySteepestDescent()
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
        tw = twist if vel else None
        want = est['objects'].near(a, b, r, obs, rng_m, velocities=vel)
        _compare(est['arrays'].near_arrays(a, b, r, key, poses, tw, rng_m), want, 0.0,
                 ('arrays', tick))
        _compare(est['reference'].near_arrays(a, b, r, key, poses, tw, rng_m), want, 1e-9,
                 ('reference', tick))
        rows, index, min_d = est['rows'].near_rows(a, b, r, key, poses, tw, rng_m)
        _compare(distance_types._near_pairs(rows, index, min_d), want, 0.0, ('rows', tick))
        assert distance_types._near_packed(want)[0].tolist() == rows.tolist()
    with pytest.raises(DistanceInputError):
        est['rows'].near_rows(a, b, r, key, poses[:-1], None, rng_m)
