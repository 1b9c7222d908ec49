"""Distance estimator (thesis 4.15, 4.32) against coal, tracking, degenerate cases."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cell.core.obstacles import (
    Box, Composite, Cylinder, Ellipsoid, HalfSpace, Sphere, Superellipsoid, pose_matrix)
from cell.core.transforms import rpy_to_matrix
from follower_controller.core.distance import (
    CoalDistance, DistanceConfig, DistanceConfigError, DistanceInputError,
    PosedObstacle, SteepestDescentDistance, make_distance_backend)
from sd_reference import NumpySteepestDescent
from sweep import sweeping_arm

R = np.array([0.05])
SHAPES = {
    'sphere': Sphere(0.25),
    'box': Box((0.3, 0.5, 0.4)),
    'ellipsoid': Ellipsoid((0.15, 0.3, 0.45)),
    'cylinder': Cylinder(0.2, 0.6),
    'superellipsoid_boxy': Superellipsoid((0.2, 0.3, 0.25), 0.4, 0.6),
    'superellipsoid_round': Superellipsoid((0.25, 0.2, 0.3), 1.4, 1.1),
}


def _random_case(rng):
    pose = pose_matrix(rng.normal(size=3) * 0.2, rpy_to_matrix(rng.uniform(-np.pi, np.pi, 3)))
    c = rng.normal(size=3)
    c = pose[:3, 3] + c / np.linalg.norm(c) * rng.uniform(0.5, 1.2)
    u = rng.normal(size=3)
    u /= np.linalg.norm(u)
    length = rng.uniform(0.0, 0.8) if rng.uniform() > 0.1 else 0.0
    return pose, (c - 0.5 * length * u)[None], (c + 0.5 * length * u)[None]


@pytest.mark.parametrize('name', sorted(SHAPES))
def test_cold_start_converges_to_coal(name):
    """From a cold start the estimate reaches coal's distance within 1 mm (50 cases).

    Superellipsoids are compared with coal's inscribed convex mesh of them, whose support
    gap is < 0.5 mm (test_obstacles).
    """
    shape = SHAPES[name]
    rng = np.random.default_rng(sorted(SHAPES).index(name))
    errors, ticks = [], []
    while len(errors) < 50:
        pose, a, b = _random_case(rng)
        obs = [PosedObstacle(3, shape, pose)]
        ref = CoalDistance().update(a, b, R, obs)
        if ref.distance[0] + R[0] < 0.01:
            continue  # the segment axis touches the obstacle: penetration is tested below
        est = SteepestDescentDistance()
        for tick in range(300):
            out = est.update(a, b, R, obs)
            if out.converged[0]:
                break
        errors.append(out.distance[0] - ref.distance[0])
        ticks.append(tick + 1)
        assert np.isfinite(out.distance).all() and np.isfinite(out.normal).all()
        # witness points and normal are consistent with the distance
        gap = out.point_robot[0] - out.point_obstacle[0]
        assert np.linalg.norm(gap) - R[0] == pytest.approx(out.distance[0], abs=1e-6)
        assert np.linalg.norm(out.normal[0]) == pytest.approx(1.0)
        np.testing.assert_allclose(out.point_obstacle[0], ref.point_obstacle[0], atol=0.03)
    errors = np.abs(errors)
    print(f'\n{name}: max |sd - coal| = {errors.max() * 1e3:.3f} mm, '
          f'ticks to converge median {np.median(ticks):.0f} max {max(ticks)}')
    assert errors.max() < 1e-3


@pytest.mark.parametrize('name, rotate', [('box', True), ('sphere', False),
                                          ('cylinder', True), ('superellipsoid_boxy', True)])
def test_tracking_an_obstacle_moving_at_1_mps(name, rotate):
    """1 kHz ticks, obstacle at 1 m/s (and turning at 1 rad/s): the tracking error is bounded.

    The obstacle passes a fixed segment at 0.05-0.25 m clearance; the error against coal is
    recorded every tick after the first. The bound is the one sd_distance's docstring states,
    0.1 mm (1 iteration of 10 mm steps a tick against 1 mm of relative motion), plus for the
    superellipsoid the support gap of coal's inscribed mesh of it (< 0.5 mm, test_obstacles).
    """
    shape = SHAPES[name]
    cfg = DistanceConfig()
    est = SteepestDescentDistance(cfg)
    ref = CoalDistance()
    a = np.array([[0.0, -0.4, 0.0]])
    b = np.array([[0.0, 0.4, 0.3]])
    errs = []
    for k in range(600):
        t = k * cfg.dt_s
        x = -0.3 + 1.0 * t  # 1 m/s along x
        rot = rpy_to_matrix([0.3, 0.2, 1.0 * t]) if rotate else np.eye(3)
        pose = pose_matrix([x, 0.0, -0.6 - 0.1 * math.sin(5 * t)], rot)
        obs = [PosedObstacle(1, shape, pose)]
        out = est.update(a, b, R, obs)
        if k >= 1:
            errs.append(abs(out.distance[0] - ref.update(a, b, R, obs).distance[0]))
    bound = max(errs)
    print(f'\ntracking {name} (1 m/s{", 1 rad/s" if rotate else ""}, 1 kHz, '
          f'{cfg.iterations_per_tick} it/tick): max error {bound * 1e3:.3f} mm, '
          f'mean {np.mean(errs) * 1e3:.4f} mm')
    assert bound < 1e-4 + (5e-4 if isinstance(shape, Superellipsoid) else 0.0)


def _both(a, b, r, obs):
    return (SteepestDescentDistance().update(a, b, r, obs), CoalDistance().update(a, b, r, obs))


def _run(est, a, b, r, obs, ticks=200):
    for _ in range(ticks):
        out = est.update(a, b, r, obs)
    return out


@pytest.mark.parametrize('name', ['sphere', 'box', 'cylinder', 'ellipsoid',
                                  'superellipsoid_boxy'])
def test_degenerate_segments_never_nan(name):
    """Parallel to a face, touching, inside (through the centre), zero length: finite."""
    shape = SHAPES[name]
    pose = pose_matrix([0.1, 0.2, 0.3], rpy_to_matrix([0.2, -0.1, 0.4]))
    rot, p = pose[:3, :3], pose[:3, 3]

    def world(*pts):
        return np.array([rot @ np.array(q, dtype=float) + p for q in pts])

    top = {'sphere': 0.25, 'box': 0.2, 'cylinder': 0.3, 'ellipsoid': 0.45,
           'superellipsoid_boxy': 0.25}[name]
    cases = {
        'parallel_above_face': world([-0.1, 0.0, top + 0.1], [0.1, 0.0, top + 0.1]),
        'touching': world([-0.1, 0.0, top + 0.05], [0.1, 0.0, top + 0.05]),
        'through_centre': world([0.0, 0.0, -0.05], [0.0, 0.0, 0.05]),
        'zero_length_inside': world([0.0, 0.0, 0.0], [0.0, 0.0, 0.0]),
        'zero_length_outside': world([0.0, 0.0, top + 0.3], [0.0, 0.0, top + 0.3]),
        'long_through': world([-1.0, 0.0, 0.02], [1.0, 0.0, 0.02]),
    }
    obs = [PosedObstacle(2, shape, pose)]
    for case, seg in cases.items():
        a, b = seg[0:1], seg[1:2]
        sd = _run(SteepestDescentDistance(), a, b, R, obs)
        cd = CoalDistance().update(a, b, R, obs)
        for out in (sd, cd):
            for arr in out[:4]:
                assert np.isfinite(arr).all(), (case, arr)
        if case in ('parallel_above_face', 'zero_length_outside'):
            assert sd.distance[0] == pytest.approx(cd.distance[0], abs=1e-3), case
        if case == 'touching':
            assert abs(sd.distance[0]) < 1e-3 and abs(cd.distance[0]) < 1e-3, case
        if case in ('through_centre', 'zero_length_inside', 'long_through'):
            assert sd.distance[0] < -R[0] and cd.distance[0] < -R[0], case
            assert sd.penetrating[0] and cd.penetrating[0], case
            # the estimator's depth is that of the deepest segment point: a lower bound of
            # coal's translational depth (equal for spheres and end points)
            assert sd.distance[0] >= cd.distance[0] - 2e-3, case


def test_penetration_depth_of_a_sphere_is_exact():
    """A segment inside a sphere: depth = r - distance of the segment to the centre."""
    pose = pose_matrix([0.3, 0.0, 0.0])
    a, b = np.array([[0.2, -0.5, 0.1]]), np.array([[0.2, 0.5, 0.1]])
    obs = [PosedObstacle(0, Sphere(0.25), pose)]
    sd = _run(SteepestDescentDistance(), a, b, R, obs)
    expect = math.hypot(0.1, 0.1) - 0.25 - R[0]
    assert sd.distance[0] == pytest.approx(expect, abs=1e-4)
    assert CoalDistance().update(a, b, R, obs).distance[0] == pytest.approx(expect, abs=1e-4)
    # the normal points from the obstacle to the robot: out of the sphere through the axis
    np.testing.assert_allclose(sd.normal[0], [-1 / math.sqrt(2), 0, 1 / math.sqrt(2)],
                               atol=1e-3)


def _deepest_depth(box_half: np.ndarray | None, cyl: tuple[float, float] | None,
                   a: np.ndarray, b: np.ndarray) -> float:
    """Largest Euclidean depth of a segment's points in a box or cylinder at the origin
    (dense sampling + local refinement; the second method of the test below)."""
    def depth(t: np.ndarray) -> np.ndarray:
        p = a[None, :] + t[:, None] * (b - a)[None, :]
        if box_half is not None:
            return (box_half[None, :] - np.abs(p)).min(axis=1)
        r, h = cyl
        return np.minimum(r - np.hypot(p[:, 0], p[:, 1]), h - np.abs(p[:, 2]))

    t = np.linspace(0.0, 1.0, 20001)
    j = int(depth(t).argmax())
    fine = np.linspace(t[max(j - 1, 0)], t[min(j + 1, t.size - 1)], 20001)
    return float(depth(fine).max())


@pytest.mark.parametrize('shape', ['box', 'cylinder'])
def test_penetration_depth_of_boxes_and_cylinders_is_euclidean(shape):
    """A segment through a box or a cylinder: the reported depth is the largest Euclidean
    depth of its points, max_t min_i(h_i - |p_i(t)|), not the minimiser of the unequally
    scaled Z (a flat box read -26.6 mm where the truth was -42.5 mm), on both the C++
    estimator and the numpy reference."""
    rng = np.random.default_rng(41)
    if shape == 'box':
        half = np.array([0.3, 0.05, 0.2])
        body, cyl = Box(tuple(2 * half)), None
    else:
        half, cyl = None, (0.2, 0.06)
        body = Cylinder(0.2, 0.12)
    r = np.array([0.02])
    checked = 0
    for case in range(80):
        centre = rng.uniform(-0.45, 0.45, 3) * (half if half is not None else [0.2, 0.2, 0.06])
        u = rng.normal(size=3)
        u /= np.linalg.norm(u)
        a, b = centre - 0.5 * u, centre + 0.5 * u
        true = _deepest_depth(half, cyl, a, b)
        if true < 0.005:   # only segments well inside somewhere
            continue
        obs = [PosedObstacle(0, body, np.eye(4))]
        for est in (SteepestDescentDistance(), NumpySteepestDescent()):
            d = _run(est, a[None, :], b[None, :], r, obs)
            assert d.penetrating[0], case
            # the deepest point is found to the golden section's resolution (0.618^12 of
            # an eighth of the segment: 0.4 mm of a 1 m segment)
            assert d.distance[0] == pytest.approx(-true - r[0], abs=5e-4), case
        checked += 1
    assert checked >= 20


def test_half_space_is_exact_and_signed():
    """Half-spaces use the closed form: min height of the end points minus the radius."""
    plane = pose_matrix([0, 0, 0.1], rpy_to_matrix([0.1, 0.0, 0.0]))
    n = plane[:3, 2]
    a = np.array([[0.0, 0.0, 0.5], [0.0, 0.0, 0.05], [1.0, 0.0, 0.4]])
    b = np.array([[0.3, 0.2, 0.9], [0.0, 0.3, -0.2], [1.0, 0.0, 0.4]])
    r = np.array([0.05, 0.05, 0.1])
    obs = [PosedObstacle(0, HalfSpace(), plane)]
    sd, cd = _both(a, b, r, obs)
    expect = [min((a[i] - plane[:3, 3]) @ n, (b[i] - plane[:3, 3]) @ n) - r[i] for i in range(3)]
    np.testing.assert_allclose(sd.distance, expect, atol=1e-12)
    np.testing.assert_allclose(cd.distance, expect, atol=1e-6)
    np.testing.assert_allclose(sd.normal, np.tile(n, (3, 1)), atol=1e-12)
    assert sd.penetrating.tolist() == [False, True, False]


def test_coal_result_is_not_stale_after_a_penetration():
    """Regression: coal 3.0.3 keeps a negative min_distance in a reused DistanceResult."""
    est = CoalDistance()
    obs = [PosedObstacle(0, Box((0.3, 0.3, 0.3)), np.eye(4))]
    inside = est.update(np.zeros((1, 3)), np.array([[0.0, 0.0, 0.1]]), R, obs).distance[0]
    outside = est.update(np.array([[1.0, 0, 0]]), np.array([[1.0, 0, 0.1]]), R, obs).distance[0]
    assert inside < 0.0
    assert outside == pytest.approx(1.0 - 0.15 - R[0], abs=1e-6)


def _scene(rng, n_obs=10):
    shapes = [HalfSpace(), Sphere(0.15), Box((0.3, 0.4, 0.5)), Ellipsoid((0.1, 0.2, 0.3)),
              Cylinder(0.1, 0.6), Superellipsoid((0.2, 0.2, 0.3), 0.5, 0.8), Sphere(0.1),
              Box((0.2, 0.2, 0.2)), Cylinder(0.15, 0.3), Ellipsoid((0.2, 0.1, 0.15))][:n_obs]
    obs = []
    for i, s in enumerate(shapes):
        if isinstance(s, HalfSpace):
            obs.append(PosedObstacle(i, s, pose_matrix([0, 0, -0.3])))
        else:
            obs.append(PosedObstacle(i, s, pose_matrix(
                [rng.uniform(0.3, 1.8), rng.uniform(-0.8, 0.8), rng.uniform(0.2, 1.4)],
                rpy_to_matrix(rng.uniform(-3, 3, 3)))))
    pts = np.array([[0, 0, 0], [0, 0, 0.675], [0.26, 0, 0.675], [0.94, 0, 0.675],
                    [1.61, 0, 0.71], [1.77, 0, 0.71], [1.92, 0, 0.71]])
    return pts[:-1], pts[1:], np.array([0.2, 0.12, 0.12, 0.09, 0.07, 0.06]), obs


def test_broad_phase_bounds_and_agreement():
    """Skipped pairs report a lower bound > rho_max; evaluated pairs equal the full result."""
    a, b, r, obs = _scene(np.random.default_rng(5))
    for backend in ('steepest_descent', 'coal'):
        full = _run(make_distance_backend(DistanceConfig(distance_backend=backend)), a, b, r,
                    obs, 30)
        est = make_distance_backend(DistanceConfig(distance_backend=backend, rho_max_m=0.3))
        bp = _run(est, a, b, r, obs, 30)
        assert 0 < bp.evaluated.sum() < len(bp.evaluated)
        skipped = ~bp.evaluated
        assert np.all(bp.distance[skipped] > 0.3)
        assert np.all(bp.distance[skipped] <= full.distance[skipped] + 1e-9)
        np.testing.assert_allclose(bp.distance[bp.evaluated], full.distance[bp.evaluated],
                                   atol=1e-6)
        assert np.isfinite(bp.point_obstacle).all() and np.isfinite(bp.normal).all()
        assert bp.seg_index.tolist() == np.repeat(np.arange(6), 10).tolist()


def test_all_pairs_agree_with_coal_on_a_scene():
    """6 segments x 10 mixed obstacles: every pair within 1 mm of coal after warm-up."""
    a, b, r, obs = _scene(np.random.default_rng(6))
    sd = _run(SteepestDescentDistance(), a, b, r, obs, 60)
    cd = CoalDistance().update(a, b, r, obs)
    err = np.abs(sd.distance - cd.distance)
    print(f'\nscene 6 x 10: max |sd - coal| {err.max() * 1e3:.3f} mm over {len(err)} pairs')
    assert err.max() < 1e-3


def test_composites_are_the_min_over_convex_parts():
    """Union -> min over parts; an intersection part is estimated on the composed Z."""
    lens = Composite('intersection', ((Sphere(0.3), pose_matrix([0.15, 0, 0])),
                                      (Sphere(0.3), pose_matrix([-0.15, 0, 0]))))
    shape = Composite('union', ((Box((0.2, 0.2, 0.8)), np.eye(4)),
                                (lens, pose_matrix([0.5, 0, 0]))))
    pose = pose_matrix([0.2, 0.1, 0.0], rpy_to_matrix([0.0, 0.0, 0.3]))
    obs = [PosedObstacle(4, shape, pose)]
    a = np.array([[1.2, -0.5, 0.2], [-0.6, 0.0, -0.5]])
    b = np.array([[1.2, 0.5, 0.2], [-0.6, 0.0, 0.5]])
    r = np.array([0.05, 0.05])
    sd = _run(SteepestDescentDistance(), a, b, r, obs, 200)
    cd = CoalDistance().update(a, b, r, obs)
    # coal's lens is an inscribed mesh (edges cut by up to ~2 mm)
    np.testing.assert_allclose(sd.distance, cd.distance, atol=2.5e-3)
    assert sd.distance.shape == (2,)


def test_warm_start_is_keyed_by_obstacle_id():
    """Reordering the obstacle list keeps every warm start; a new id starts cold."""
    a, b, r, obs = _scene(np.random.default_rng(7), 6)
    est = SteepestDescentDistance()
    first = _run(est, a, b, r, obs, 40)
    perm = [3, 0, 5, 1, 4, 2]
    assert est.last_cold_starts == 0
    out = est.update(a, b, r, [obs[i] for i in perm])
    assert est.last_cold_starts == 0  # every (segment, id) pair kept its warm start
    for j, i in enumerate(perm):
        np.testing.assert_allclose(out.distance[j::6], first.distance[i::6], atol=1e-4)
    new = PosedObstacle(99, Sphere(0.1), pose_matrix([1.0, 0.5, 0.8]))
    out = est.update(a, b, r, obs + [new])
    assert est.last_cold_starts == 6  # the new id, one pair per segment
    ref = CoalDistance().update(a, b, r, obs + [new])
    np.testing.assert_allclose(out.distance[6::7], ref.distance[6::7], atol=1e-3)


def test_obstacle_point_velocity():
    """v + w x (p - o) at the obstacle witness point."""
    pose = pose_matrix([0.0, 0.0, 0.0])
    obs = [PosedObstacle(0, Sphere(0.2), pose, np.array([0.1, 0, 0]), np.array([0, 0, 2.0]))]
    out = CoalDistance().update(np.array([[0.5, -0.1, 0.0]]), np.array([[0.5, 0.1, 0.0]]), R,
                                obs)
    np.testing.assert_allclose(out.point_obstacle[0], [0.2, 0, 0], atol=1e-9)
    np.testing.assert_allclose(out.point_obstacle_velocity[0], [0.1, 0.4, 0.0], atol=1e-9)


def test_config_validation_names_the_field():
    """Bad config values raise DistanceConfigError naming the field; bad input is rejected."""
    with pytest.raises(DistanceConfigError, match='distance_backend'):
        DistanceConfig(distance_backend='gjk')
    with pytest.raises(DistanceConfigError, match='k1_mps must be a number > 0'):
        DistanceConfig(k1_mps=-1.0)
    with pytest.raises(DistanceConfigError, match='iterations_per_tick'):
        DistanceConfig(iterations_per_tick=0)
    with pytest.raises(DistanceConfigError, match='dt_s must be finite'):
        DistanceConfig(dt_s=math.inf)
    est = SteepestDescentDistance()
    obs = [PosedObstacle(0, Sphere(0.1), np.eye(4))]
    with pytest.raises(DistanceInputError, match='finite'):
        est.update(np.array([[np.nan, 0, 0]]), np.zeros((1, 3)), R, obs)
    with pytest.raises(DistanceInputError, match='must be'):
        est.update(np.zeros((2, 3)), np.zeros((1, 3)), R, obs)
    out = est.update(np.zeros((1, 3)), np.ones((1, 3)), R, [])
    assert out.distance.shape == (0,)


def test_link_through_a_box_and_out_again():
    """A link passes through a box: penetration flagged, depth a lower bound, recovery exact.

    Regression for two failure modes seen in bench/plot_distance.py: psi stuck on a far
    face's local minimum while inside, and the far-side equilibrium after the exit.
    """
    box = Box((0.32, 0.5, 0.26))
    pose = pose_matrix([0.78, 0.0, 0.32], rpy_to_matrix([0.0, 0.45, 0.0]))
    obs = [PosedObstacle(1, box, pose)]
    sd, ref = SteepestDescentDistance(), CoalDistance()
    r = np.array([0.04])
    outside_err, inside_gap, flagged = [], [], []
    for k in range(1300, 2500, 2):  # 1.3 s .. 2.5 s of the plot's arm, link 3
        t = k * 1e-3
        pts = sweeping_arm(t)
        a, b = pts[2:3], pts[3:4]
        est = sd.update(a, b, r, obs)
        exact = ref.update(a, b, r, obs)
        assert np.isfinite(est.distance).all()
        axis = exact.distance[0] + r[0]
        if axis > 0.01:
            outside_err.append(abs(est.distance[0] - exact.distance[0]))
        elif axis < -0.01:
            flagged.append(bool(est.penetrating[0]))
            inside_gap.append(est.distance[0] - exact.distance[0])
    assert len(inside_gap) > 50 and len(outside_err) > 50
    assert all(flagged)
    assert min(inside_gap) > -1e-3  # never deeper than coal's translational depth
    assert max(outside_err) < 1e-3
