"""The compiled coal pair batch (``_coal_pairs``) against the Python coal backend.

``PinCoalDistance`` (``coal_reference.py``) evaluates the same pairs through a
``pin.GeometryModel`` and reads coal's results through its Python bindings, with the broad
phase, the axis witness points, the min over parts and the point velocities in numpy: the
oracle here. Both run side by side on random moving scenes (primitives, superellipsoid and
intersection meshes, unions, half-spaces; capsules that swing through them, some of zero
length) with every kind of range.

GJK stops within its relative tolerance (1e-6) at iterates that depend on its warm start
and on the frame the capsule is expressed in, so distances agree to 1e-5 m. Witness
points are unique only on strictly convex surfaces; where they are not (a segment parallel
to a face), both are valid. So for every pair the witnesses must be *consistent* (on the
segment, at the reported distance, along the normal), and where the shape makes them unique
(spheres, half-spaces) equal to the oracle's.
"""

from __future__ import annotations

import numpy as np
import pytest

from cell.core import coal_geometry
from cell.core.obstacles import Box, HalfSpace, Sphere, pose_matrix
from cell.core.transforms import rpy_to_matrix
from follower_controller.core import _coal_pairs
from follower_controller.core.distance import (
    CoalDistance, DistanceConfig, DistanceInputError, PosedObstacle)
from coal_reference import PinCoalDistance
from scenes import (
    COMPOSITES, PRIMITIVES, make_scene, obstacles_at, segments, segments_at, tick_packed)

D_TOL = 1e-5


def _pair():
    cfg = DistanceConfig(distance_backend='coal')
    return CoalDistance(cfg), PinCoalDistance(cfg)


def _check_consistent(res, a, b, r, obstacles, where):
    """Witnesses on the segment, at the reported distance, along the normal; velocities."""
    for f in ('distance', 'point_robot', 'point_obstacle', 'normal',
              'point_obstacle_velocity'):
        assert np.isfinite(getattr(res, f)).all(), (where, f)
    s = res.seg_index
    d = b[s] - a[s]
    l2 = np.einsum('ij,ij->i', d, d)
    u = np.where(l2 > 1e-18, np.einsum('ij,ij->i', res.point_robot - a[s], d)
                 / np.where(l2 > 1e-18, l2, 1.0), 0.0)
    assert np.all((u > -1e-9) & (u < 1 + 1e-9)), where
    np.testing.assert_allclose(a[s] + np.clip(u, 0, 1)[:, None] * d, res.point_robot,
                               atol=1e-9, err_msg=where)
    np.testing.assert_allclose(np.linalg.norm(res.normal, axis=1), 1.0, atol=1e-9)
    ok = res.evaluated & (res.distance > 1e-3)   # separated (EPA witnesses are others)
    gap = res.point_robot[ok] - res.point_obstacle[ok]
    np.testing.assert_allclose(np.linalg.norm(gap, axis=1), res.distance[ok] + r[s][ok],
                               atol=1e-9, err_msg=where)
    np.testing.assert_allclose(gap / np.linalg.norm(gap, axis=1)[:, None], res.normal[ok],
                               atol=1e-6, err_msg=where)
    for k, o in enumerate(res.obs_index):   # v + w x (p - origin), from the obstacle's twist
        ob = obstacles[o]
        v = np.zeros(3) if ob.linear_velocity is None else ob.linear_velocity
        w = np.zeros(3) if ob.angular_velocity is None else ob.angular_velocity
        expect = v + np.cross(w, res.point_obstacle[k] - ob.pose[:3, 3])
        np.testing.assert_allclose(res.point_obstacle_velocity[k], expect, atol=1e-12)


def _unique_witness(obstacles, obs_index):
    return np.array([isinstance(obstacles[o].shape, (Sphere, HalfSpace)) for o in obs_index])


@pytest.mark.parametrize('seed', [0, 1])
@pytest.mark.parametrize('rho', [np.inf, 0.25, 'per_obstacle'])
def test_update_matches_reference(seed, rho):
    """Every pair of `update`: distances, flags, witnesses as the reference's."""
    rng = np.random.default_rng(seed)
    scene = make_scene(rng, PRIMITIVES + COMPOSITES)
    seg = segments(rng, 6, 0.0)
    fast, ref = _pair()
    n_pen = n_skipped = 0
    for k in range(60):
        t = 0.02 * k
        a, b, r = segments_at(seg, t)
        obs = obstacles_at(scene, t)
        rng_m = (np.where(np.arange(len(obs)) % 2 == 0, 0.4, 0.1) if rho == 'per_obstacle'
                 else rho)
        x = fast.update(a, b, r, obs, rho_max_m=rng_m)
        y = ref.update(a, b, r, obs, rho_max_m=rng_m)
        where = f'tick {k}'
        np.testing.assert_array_equal(x.seg_index, y.seg_index)
        np.testing.assert_array_equal(x.obs_index, y.obs_index)
        np.testing.assert_allclose(x.distance, y.distance, atol=D_TOL, err_msg=where)
        # flags may differ only where the distance sits at a threshold, within tolerance
        for f in ('evaluated', 'penetrating', 'converged'):
            diff = getattr(x, f) != getattr(y, f)
            assert not diff.any() or np.all(np.abs(x.distance[diff]) < 1.0), (where, f)
            assert diff.sum() <= 1, (where, f)
        _check_consistent(x, a, b, r, obs, where)
        uniq = _unique_witness(obs, x.obs_index) & x.evaluated & (x.distance + r[
            x.seg_index] > 1e-3)
        np.testing.assert_allclose(x.point_obstacle[uniq], y.point_obstacle[uniq], atol=1e-6)
        np.testing.assert_allclose(x.normal[uniq], y.normal[uniq], atol=1e-6)
        n_pen += int(x.penetrating.sum())
        n_skipped += int((~x.evaluated).sum())
    assert n_pen > 0   # the scene exercises penetrations (EPA)
    if rho != np.inf:
        assert n_skipped > 0   # and the broad phase


@pytest.mark.parametrize('velocities', [True, False])
def test_near_matches_update(velocities):
    """`near` is `update` restricted to the pairs within range, with the same rows."""
    rng = np.random.default_rng(3)
    scene = make_scene(rng, PRIMITIVES + COMPOSITES)
    seg = segments(rng, 6, 0.0)
    near_est, full_est = _pair()[0], CoalDistance()
    ranges = np.where(np.arange(len(scene)) % 3 == 0, 0.5, 0.2)
    n_rows = 0
    for k in range(40):
        t = 0.03 * k
        a, b, r = segments_at(seg, t)
        obs = obstacles_at(scene, t)
        near = near_est.near(a, b, r, obs, ranges, velocities=velocities)
        full = full_est.update(a, b, r, obs, rho_max_m=ranges)
        keep = np.flatnonzero(full.distance <= ranges[full.obs_index])
        np.testing.assert_array_equal(near.seg_index, full.seg_index[keep])
        np.testing.assert_array_equal(near.obs_index, full.obs_index[keep])
        np.testing.assert_allclose(near.distance, full.distance[keep], atol=1e-9)
        np.testing.assert_allclose(near.point_obstacle, full.point_obstacle[keep], atol=1e-9)
        vel = full.point_obstacle_velocity[keep] if velocities else 0.0
        np.testing.assert_allclose(near.point_obstacle_velocity, vel + np.zeros_like(
            near.point_obstacle), atol=1e-12)
        assert near.min_distance_m == pytest.approx(full.distance.min(), abs=1e-12)
        n_rows += len(keep)
    assert n_rows > 50


def test_packed_tick_matches_near():
    """The controller's entry point (`packed` + `tick_packed`) gives the rows of `near` on the
    same obstacles."""
    rng = np.random.default_rng(4)
    scene = make_scene(rng, PRIMITIVES[:6])
    seg = segments(rng, 5, 0.0)
    by_rows, by_objects = CoalDistance(), CoalDistance()
    key = None
    for k in range(20):
        t = 0.05 * k
        a, b, r = segments_at(seg, t)
        obs = obstacles_at(scene, t)
        key = key or [(o.id, o.shape) for o in obs]
        poses = np.array([o.pose for o in obs])
        twist = np.array([np.zeros(3) if o.linear_velocity is None else o.linear_velocity
                          for o in obs] + [np.zeros(3) if o.angular_velocity is None
                                           else o.angular_velocity for o in obs])
        rows, index, min_d = tick_packed(by_rows, a, b, r, key, poses, twist, 0.3)
        ref = by_objects.near(a, b, r, obs, 0.3)
        np.testing.assert_array_equal(index[:, 0], ref.seg_index)
        np.testing.assert_array_equal(index[:, 1], ref.obs_index)
        np.testing.assert_allclose(rows[:, 0], ref.distance, atol=1e-9)
        np.testing.assert_allclose(rows[:, 10:13], ref.point_obstacle_velocity, atol=1e-12)
        assert min_d == pytest.approx(ref.min_distance_m, abs=1e-12)


def test_inputs_of_any_array_form_give_the_same_result():
    """Poses and velocities as lists, Fortran-order or strided arrays are packed with numpy."""
    rng = np.random.default_rng(5)
    scene = make_scene(rng, PRIMITIVES[:4])
    a, b, r = segments_at(segments(rng, 4, 0.0), 0.1)
    obs = obstacles_at(scene, 0.1)
    exact = CoalDistance().update(a, b, r, obs)
    wide = np.zeros((4, 8))
    variants = [
        [o._replace(pose=o.pose.tolist()) for o in obs],
        [o._replace(pose=np.asfortranarray(o.pose)) for o in obs],
        [o._replace(linear_velocity=None if o.linear_velocity is None
                    else list(o.linear_velocity)) for o in obs],
    ]
    wide[:, ::2] = obs[1].pose
    variants.append([o._replace(pose=wide[:, ::2]) if i == 1 else o
                     for i, o in enumerate(obs)])
    for v in variants:
        res = CoalDistance().update(a, b, r, v)
        np.testing.assert_allclose(res.distance, exact.distance, atol=1e-12)
        np.testing.assert_allclose(res.point_obstacle_velocity, exact.point_obstacle_velocity,
                                   atol=1e-12)
    assert _coal_pairs.pack_obstacles(variants[0], np.zeros((40, 4))) == -1


def test_bad_inputs_raise_and_leave_the_state_alone():
    """Non-finite or negative inputs raise DistanceInputError; the next tick is unaffected."""
    obs = [PosedObstacle(0, Box((0.3, 0.3, 0.3)), pose_matrix([1.0, 0, 0])),
           PosedObstacle(1, HalfSpace(), pose_matrix([0, 0, -1.0]))]
    a, b, r = np.zeros((2, 3)), np.array([[0, 0, 0.5], [0, 0.5, 0]]), np.array([0.05, 0.1])
    est = CoalDistance()
    good = est.update(a, b, r, obs)
    nan_a = a.copy()
    nan_a[1, 2] = np.nan
    bad_pose = [obs[0]._replace(pose=np.full((4, 4), np.inf)), obs[1]]
    for args, match in [((nan_a, b, r, obs), 'finite'), ((a, b, -r, obs), '>= 0'),
                        ((a, b, r, bad_pose), 'poses')]:
        with pytest.raises(DistanceInputError, match=match):
            est.update(*args)
        with pytest.raises(DistanceInputError, match=match):
            est.near(*args, 0.5)
    with pytest.raises(DistanceInputError, match='one per obstacle'):
        est.update(a, b, r, obs, rho_max_m=np.ones(3))
    with pytest.raises(DistanceInputError, match='one per obstacle'):
        est.near(a, b, r, obs, np.array([0.1, np.nan]))
    again = est.update(a, b, r, obs)
    np.testing.assert_array_equal(again.distance, good.distance)


def test_penetration_is_reported_and_not_stale():
    """A capsule through a box: negative distance; moved out, the exact positive one."""
    obs = [PosedObstacle(0, Box((0.3, 0.3, 0.3)), np.eye(4))]
    est = CoalDistance()
    r = np.array([0.05])
    inside = est.update(np.zeros((1, 3)), np.array([[0.0, 0.0, 0.1]]), r, obs)
    assert inside.penetrating[0]
    assert inside.distance[0] == pytest.approx(-0.15 - 0.05, abs=1e-6)
    out = est.update(np.array([[1.0, 0, 0]]), np.array([[1.0, 0, 0.1]]), r, obs)
    assert not out.penetrating[0]
    assert out.distance[0] == pytest.approx(1.0 - 0.15 - 0.05, abs=1e-6)


def test_part_kinds_are_numbered_alike():
    """coal_geometry's part kinds are the numbering the C++ batch reads."""
    for name in ('HALF', 'SPHERE', 'BOX', 'ELLIPSOID', 'CYLINDER', 'CONVEX'):
        assert getattr(coal_geometry, 'KIND_' + name) == getattr(_coal_pairs, 'KIND_' + name)


@pytest.mark.parametrize('shape', [Box((0.3, 0.4, 0.5)), Sphere(0.2)])
def test_closed_forms_match_coal(shape):
    """Capsule-box (axis outside) and capsule-sphere in closed form: coal's GJK/EPA values.

    Segments at random poses around the shape, some parallel to a face or an edge, some
    through it (the box then goes to GJK/EPA), some of zero length.
    """
    rng = np.random.default_rng(9)
    fast, ref = _pair()
    pose = pose_matrix([0.1, -0.2, 0.3], rpy_to_matrix([0.4, -0.3, 1.1]))
    n = 0
    for k in range(300):
        c = rng.uniform(-0.6, 0.6, 3)
        u = rng.normal(size=3)
        if k % 5 == 0:   # parallel to a face / an edge of the shape frame
            u = pose[:3, :3] @ np.eye(3)[k % 3]
        u /= np.linalg.norm(u)
        length = 0.0 if k % 17 == 0 else rng.uniform(0.05, 0.8)
        a = (pose[:3, :3] @ c + pose[:3, 3] - 0.5 * length * u)[None]
        b = a + length * u
        r = np.array([rng.uniform(0.0, 0.1)])
        obs = [PosedObstacle(0, shape, pose)]
        x, y = fast.update(a, b, r, obs), ref.update(a, b, r, obs)
        assert x.distance[0] == pytest.approx(y.distance[0], abs=1e-6), k
        assert x.penetrating[0] == y.penetrating[0] or abs(x.distance[0] + r[0]) < 1e-6
        _check_consistent(x, a, b, r, obs, f'case {k}')
        n += int(x.distance[0] > 0)
    assert 50 < n < 300   # both separated and overlapping cases


def test_pack_checks_the_obstacle_set():
    """pack_obstacles refuses a list that is not the packed layout's (ids, shapes)."""
    obs = [PosedObstacle(0, Sphere(0.1), np.eye(4)), PosedObstacle(1, HalfSpace(), np.eye(4))]
    buf = np.zeros((8 + 3, 4))
    key = [(0, Sphere(0.1)), (1, HalfSpace())]
    assert _coal_pairs.pack_obstacles(obs, buf, key) == 0
    np.testing.assert_array_equal(buf[:8], np.vstack([np.eye(4), np.eye(4)]))
    assert _coal_pairs.pack_obstacles(obs, buf, key[:1]) == -2
    assert _coal_pairs.pack_obstacles(obs, buf, [(0, Sphere(0.2)), key[1]]) == -2
    assert _coal_pairs.pack_obstacles(obs, buf, [(2, Sphere(0.1)), key[1]]) == -2
    assert _coal_pairs.pack_obstacles([obs[0]._replace(linear_velocity=np.ones(3)), obs[1]],
                                      buf, key) == 1
