"""Pinocchio-based coal paths: `near` vs `update`, bound capsules, the controller's arm pairs.

The coal backend evaluates its pairs with one ``pin.computeDistances`` call; the controller's
per-tick entry point is the sparse `near` (only pairs within each obstacle's range). Checked
against the full `update` of both backends, against unbound (world-segment) placement, and
the leader/self capsule pairs of the controller against the closed-form segment distances
of `repulsion.segment_pairs`.
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest

from cell.core.cell_config import load_cell_config
from cell.core.obstacles import (
    Box, Composite, Cylinder, Ellipsoid, HalfSpace, Sphere, Superellipsoid, pose_matrix)
from cell.core.transforms import rpy_to_matrix
from cell.core.robot import load_robot
from follower_controller.core import controller as ctl
from follower_controller.core.config import ControllerConfig
from follower_controller.core.distance import (
    CoalDistance, DistanceConfig, DistanceInputError, PosedObstacle, SteepestDescentDistance,
    capsule_placement)
from repulsion_reference import segment_pairs, ttc_field_scalar


def _obstacles(rng, n_extra_meshes=0):
    union = Composite('union', ((Box((0.2, 0.2, 0.2)), pose_matrix([0.15, 0, 0])),
                                (Sphere(0.12), pose_matrix([-0.15, 0, 0]))))
    shapes = [HalfSpace(), HalfSpace(), Sphere(0.15), Box((0.3, 0.4, 0.5)),
              Ellipsoid((0.1, 0.2, 0.3)), Cylinder(0.1, 0.6),
              Superellipsoid((0.2, 0.2, 0.3), 0.5, 0.8), union]
    shapes += [Superellipsoid((0.15, 0.2, 0.25), 0.6, 0.7)] * n_extra_meshes
    obs = [PosedObstacle(0, shapes[0], pose_matrix([0, 0, -0.05])),
           PosedObstacle(1, shapes[1], pose_matrix([1.9, 0, 0], rpy_to_matrix([0, -1.5, 0])),
                         np.array([0.1, 0.0, 0.0]))]
    for i, s in enumerate(shapes[2:], start=2):
        obs.append(PosedObstacle(10 + i, s, pose_matrix(
            [rng.uniform(0.4, 1.6), rng.uniform(-0.6, 0.6), rng.uniform(0.3, 1.2)],
            rpy_to_matrix(rng.uniform(-3, 3, 3))), rng.normal(size=3) * 0.2,
            rng.normal(size=3) * 0.5))
    return obs


def _arm(t):
    pts = np.array([[0, 0, 0], [0, 0, 0.675], [0.26, 0, 0.675], [0.94, 0, 0.675],
                    [1.61, 0, 0.71], [1.77, 0, 0.71], [1.92, 0, 0.71]], dtype=float)
    pts[2:, 2] += 0.2 * math.sin(t) * np.arange(5) / 4
    return pts[:-1], pts[1:], np.array([0.2, 0.12, 0.12, 0.09, 0.07, 0.06])


def _moved(obs, t):
    out = []
    for o in obs:
        p = o.pose.copy()
        if o.id >= 10:
            p[:3, 3] += 0.1 * math.sin(3 * t + o.id)
        out.append(o._replace(pose=p))
    return out


def _pairs(res, rng):
    keep = res.distance <= rng[res.obs_index]
    return {(int(s), int(o)): k for k, (s, o) in
            enumerate(zip(res.seg_index[keep], res.obs_index[keep]))}, keep


@pytest.mark.parametrize('backend', ['coal', 'steepest_descent'])
@pytest.mark.parametrize('extra_meshes', [0, 12])
def test_near_equals_update_with_per_obstacle_ranges(backend, extra_meshes):
    """near() returns exactly update()'s pairs within range, with the same distances."""
    rng_np = np.random.default_rng(3)
    obs0 = _obstacles(rng_np, extra_meshes)
    ranges = np.where(np.arange(len(obs0)) % 3 == 0, 0.6, 0.25)
    cls = CoalDistance if backend == 'coal' else SteepestDescentDistance
    est_near, est_full = cls(DistanceConfig(distance_backend=backend)), cls(
        DistanceConfig(distance_backend=backend))
    n_checked = 0
    for k in range(40):
        t = 0.01 * k
        a, b, r = _arm(t)
        obs = _moved(obs0, t)
        near = est_near.near(a, b, r, obs, ranges)
        full = est_full.update(a, b, r, obs, rho_max_m=ranges)
        if backend == 'coal':
            exact = full.distance[full.evaluated]
            assert near.min_distance_m == pytest.approx(
                min(exact.min(), full.distance.min()), abs=1e-9)
        idx, keep = _pairs(full, ranges)
        got = {(int(s), int(o)): k for k, (s, o) in
               enumerate(zip(near.seg_index, near.obs_index))}
        assert set(got) == set(idx)
        for key, i in got.items():
            j = np.flatnonzero(keep)[idx[key]]
            tol = 1e-9 if backend == 'coal' else 1e-12
            assert near.distance[i] == pytest.approx(full.distance[j], abs=tol)
            np.testing.assert_allclose(near.point_obstacle[i], full.point_obstacle[j],
                                       atol=1e-6 if backend == 'coal' else 1e-12)
            np.testing.assert_allclose(near.point_obstacle_velocity[i],
                                       full.point_obstacle_velocity[j], atol=1e-6)
            if near.distance[i] > 1e-3:  # the witness on the axis is unique off contact
                np.testing.assert_allclose(near.normal[i], full.normal[j], atol=1e-5)
            n_checked += 1
    assert n_checked > 100


def test_near_broad_phase_reports_a_lower_bound():
    """With many mesh pairs the broad phase runs; min_distance_m never exceeds the exact min."""
    rng_np = np.random.default_rng(4)
    obs = _obstacles(rng_np, 12)
    est = CoalDistance()
    a, b, r = _arm(0.3)
    near = est.near(a, b, r, obs, 0.2)
    assert not est.update(a, b, r, obs, rho_max_m=0.2).evaluated.all()  # pairs were skipped
    exact = CoalDistance().update(a, b, r, obs)
    assert near.min_distance_m <= exact.distance.min() + 1e-9
    assert np.all(near.distance <= 0.2)
    assert len(near.distance) == int((exact.distance <= 0.2).sum())
    with pytest.raises(DistanceInputError, match='range_m'):
        est.near(a, b, r, obs, np.ones(3))


def test_bound_capsules_match_world_placement():
    """Capsules fixed on the follower's joints give the distances of world-placed ones."""
    robot = load_robot(load_cell_config().follower)
    ctrl = ctl.FollowerController(ControllerConfig(distance_backend='coal'), robot, None,
                                  np.eye(4))
    caps = ctrl._caps
    placed = [capsule_placement(caps.pab[k, :3, 0], caps.pab[k, :3, 1])
              for k in range(caps.count)]
    bound = CoalDistance()
    bound.bind_robot(robot.model, robot.data, caps.joint, [p for p, _ in placed], caps.radius,
                     np.array([length for _, length in placed]))
    free = CoalDistance()
    obs0 = _obstacles(np.random.default_rng(5))
    rng = np.random.default_rng(6)
    for k in range(8):
        q = rng.uniform(robot.limits.lower * 0.6, robot.limits.upper * 0.6)
        pin.forwardKinematics(robot.model, robot.data, q)
        a, b = caps.axes(robot.data)
        obs = _moved(obs0, 0.1 * k)
        fb, ff = bound.update(a, b, caps.radius, obs), free.update(a, b, caps.radius, obs)
        # the capsule frames differ (joint vs world), so GJK/EPA stop at different iterates
        # within their 1e-6 tolerance
        np.testing.assert_allclose(fb.distance, ff.distance, atol=1e-5)
        nb = bound.near(a, b, caps.radius, obs, 0.4)
        nf = free.near(a, b, caps.radius, obs, 0.4)
        assert sorted(zip(nb.seg_index.tolist(), nb.obs_index.tolist())) == sorted(
            zip(nf.seg_index.tolist(), nf.obs_index.tolist()))
        np.testing.assert_allclose(np.sort(nb.distance), np.sort(nf.distance), atol=1e-5)


def test_near_is_not_stale_after_a_penetration():
    """pin.computeDistances clears each result: no negative distance left from a penetration."""
    est = CoalDistance()
    obs = [PosedObstacle(0, Box((0.3, 0.3, 0.3)), np.eye(4)),
           PosedObstacle(1, HalfSpace(), pose_matrix([0, 0, -1.0]))]
    r = np.array([0.05])
    inside = est.near(np.zeros((1, 3)), np.array([[0.0, 0.0, 0.1]]), r, obs, 10.0)
    assert inside.min_distance_m < 0.0
    out = est.near(np.array([[1.0, 0, 0]]), np.array([[1.0, 0, 0.1]]), r, obs, 10.0)
    assert out.min_distance_m == pytest.approx(1.0 - 0.15 - r[0], abs=1e-6)
    full = est.update(np.array([[1.0, 0, 0]]), np.array([[1.0, 0, 0.1]]), r, obs)
    assert full.distance[0] == pytest.approx(1.0 - 0.15 - r[0], abs=1e-6)
    assert full.distance[1] == pytest.approx(1.0 - r[0], abs=1e-12)


def test_arm_scene_matches_closed_form_segment_pairs():
    """Leader and self pairs from pin.computeDistances equal the closed-form distances."""
    cell = load_cell_config()
    fol, lea = load_robot(cell.follower), load_robot(cell.leader)
    caps, lcaps = ctl._Capsules(fol), ctl._Capsules(lea)
    scene = ctl._ArmScene(fol, caps, lea, lcaps, fol.self_pairs, math.inf, math.inf)
    rng = np.random.default_rng(7)
    for _ in range(10):
        q = rng.uniform(fol.limits.lower * 0.8, fol.limits.upper * 0.8)
        ql = rng.uniform(lea.limits.lower * 0.8, lea.limits.upper * 0.8)
        hits, clear = scene.update(q, ql, True)
        sf, sl = fol.segments(q), lea.segments(ql)
        expect = {}
        env_f = [i for i, c in enumerate(fol.capsules) if not c.self_only]
        env_l = [j for j, c in enumerate(lea.capsules) if not c.self_only]
        for (i, j), kind in [((i, j), ctl._LEADER) for i in env_f for j in env_l] + [
                ((int(i), int(j)), ctl._SELF) for i, j in fol.self_pairs]:
            o = sl if kind == ctl._LEADER else sf
            sp = segment_pairs(sf.a[i:i + 1], sf.b[i:i + 1], sf.radius[i:i + 1],
                               o.a[j:j + 1], o.b[j:j + 1], o.radius[j:j + 1])
            expect[(kind, i, j)] = sp
        assert len(hits) == len(expect)
        assert clear == pytest.approx(min(float(e.distance[0]) for e in expect.values()),
                                      abs=1e-7)
        for h in hits:
            e = expect[(h.kind, h.i, h.j)]
            assert h.distance == pytest.approx(float(e.distance[0]), abs=1e-7)
            if h.distance > 1e-3:
                np.testing.assert_allclose(h.normal, e.normal[0], atol=1e-5)
                gap = np.asarray(h.point_i) - np.asarray(h.point_j)
                np.testing.assert_allclose(gap, e.point_a[0] - e.point_b[0], atol=1e-5)


def test_ttc_reach_bounds_the_closing_speed():
    """Beyond the range `_ranges` gives a TTC obstacle, no robot/obstacle motion gives a force."""
    cell = load_cell_config()
    fol = load_robot(cell.follower)
    cfg = ControllerConfig(ttc_influence_m=5.0)
    ctrl = ctl.FollowerController(cfg, fol, None, np.eye(4))
    rng = np.random.default_rng(8)
    for _ in range(20):
        q = rng.uniform(fol.limits.lower * 0.7, fol.limits.upper * 0.7)
        v = rng.normal(size=6)
        pin.computeAllTerms(fol.model, fol.data, q, v)
        a, b = ctrl._caps.axes(fol.data)
        tw = ((ctrl._caps.support * v) @ fol.data.J.T).tolist()
        ob = PosedObstacle(3, Box((0.2, 0.3, 0.4)), pose_matrix(rng.normal(size=3)),
                           rng.normal(size=3), rng.normal(size=3))
        rng_m = ctrl._ranges([True], [ob], a, b, lambda: tw)[0]
        reach = 0.5 * math.sqrt(0.2 ** 2 + 0.3 ** 2 + 0.4 ** 2)
        for _ in range(50):  # random points on the axes and the obstacle's bounding sphere
            s = int(rng.integers(len(a)))
            p = a[s] + rng.uniform() * (b[s] - a[s])
            w = np.asarray(tw[s])
            vr = w[:3] + np.cross(w[3:], p)
            u = rng.normal(size=3)
            po = ob.pose[:3, 3] + reach * rng.uniform() * u / np.linalg.norm(u)
            vo = ob.linear_velocity + np.cross(ob.angular_velocity, po - ob.pose[:3, 3])
            n = rng.normal(size=3)
            n /= np.linalg.norm(n)
            d_dot = float(n @ (vr - vo))
            d = rng_m * (1.0 + 1e-9) + rng.uniform(0.0, 1.0)
            assert ttc_field_scalar(d, d_dot, cfg.ttc0_s, cfg.eta_ttc_m_s, math.inf,
                                    cfg.ttc_guard_rho0_m, cfg.eta_distance_m4ps2) == 0.0
