"""Repulsive fields (5.1, 5.3-5.4, 6.98) as laws, and the force mapping (5.29, 5.33)."""

from __future__ import annotations

import math

import coal
from hypothesis import assume, given, settings, strategies as st
import numpy as np
import pinocchio as pin
import pytest

from cell.core.cell_config import load_cell_config
from cell.core.robot import load_robot
import repulsion_reference as rp

pos = st.floats(1e-4, 2.0)
rho = st.floats(0.01, 1.0)
eta = st.floats(1e-3, 10.0)


# -- distance field (5.1) -------------------------------------------------------------------


@given(pos, rho, eta)
def test_distance_field_zero_beyond_rho0(d, rho0, k):
    assume(d > rho0)
    assert rp.distance_field(np.array([d]), rho0_m=rho0, eta=k)[0] == 0.0


@given(pos, pos, rho, eta)
def test_distance_field_monotone(d1, d2, rho0, k):
    lo, hi = sorted((d1, d2))
    f = rp.distance_field(np.array([lo, hi]), rho0_m=rho0, eta=k)
    assert f[0] >= f[1] >= 0.0


@given(rho, eta, st.floats(1.0, 1e9))
def test_distance_field_unbounded_as_d_goes_to_zero(rho0, k, big):
    """For every bound there is a d > 0 with F > bound: F ≥ η/(2 d³) for d ≤ ρ₀/2."""
    d = min(rho0 / 2.0, (k / (2.0 * big)) ** (1.0 / 3.0) * 0.99)
    f = rp.distance_field(np.array([d]), rho0_m=rho0, eta=k)[0]
    assert f > big
    assert f >= k / (2.0 * d ** 3) * (1 - 1e-12)


@given(st.floats(-1.0, 0.5), rho, eta, st.floats(1.0, 1e4))
def test_distance_field_saturated_and_finite(d, rho0, k, fmax):
    f = rp.distance_field(np.array([d]), rho0_m=rho0, eta=k, max_mps2=fmax)[0]
    assert math.isfinite(f) and 0.0 <= f <= fmax
    if d <= 0.0:
        assert f == fmax


def test_distance_field_closed_form():
    d = np.array([0.05, 0.1, 0.2])
    ref = 0.2 * (1 / d - 1 / 0.15) / d ** 2
    ref[d > 0.15] = 0.0
    np.testing.assert_allclose(rp.distance_field(d, rho0_m=0.15, eta=0.2), ref)


# -- time-to-collision field (5.3-5.4) ------------------------------------------------------


@given(pos, st.floats(0.0, 10.0), st.floats(0.05, 2.0), eta)
def test_ttc_zero_for_receding_or_parallel(d, d_dot, t0, k):
    assert rp.ttc_field(np.array([d]), np.array([d_dot]), ttc0_s=t0, eta=k)[0] == 0.0


@given(pos, st.floats(1e-3, 10.0), st.floats(0.05, 2.0), eta)
def test_ttc_zero_beyond_t0_and_positive_within(d, closing, t0, k):
    f = rp.ttc_field(np.array([d]), np.array([-closing]), ttc0_s=t0, eta=k)[0]
    tc = d / closing
    if tc > t0:
        assert f == 0.0
    else:
        assert f == pytest.approx(k * (1 / tc - 1 / t0) / tc ** 2, rel=1e-9)


@given(pos, st.floats(1e-3, 5.0), st.floats(1e-3, 5.0), st.floats(0.05, 2.0), eta)
def test_ttc_grows_with_the_closing_speed(d, c1, c2, t0, k):
    lo, hi = sorted((c1, c2))
    f = rp.ttc_field(np.array([d, d]), -np.array([lo, hi]), ttc0_s=t0, eta=k)
    assert f[1] >= f[0] >= 0.0


@given(st.floats(0.05, 2.0), eta, st.floats(1.0, 1e9))
def test_ttc_unbounded_as_tc_goes_to_zero(t0, k, big):
    tc = min(t0 / 2.0, (k / (2.0 * big)) ** 0.5 * 0.99)
    f = rp.ttc_field(np.array([tc]), np.array([-1.0]), ttc0_s=t0, eta=k)[0]
    assert f > big


def test_ttc_guard_and_contact():
    f = rp.ttc_field(np.array([0.01, 0.0, -0.1]), np.array([0.0, 1.0, 1.0]), ttc0_s=0.5,
                     eta=1.0, max_mps2=100.0, guard_rho0_m=0.04, guard_eta=0.2)
    assert f[0] > 0.0          # slow approach close to the surface: the guard pushes
    assert f[1] == f[2] == 100.0


# -- joint limits (6.98) ----------------------------------------------------------------------


@given(st.floats(-3.0, 3.0))
def test_joint_limit_repulsion_pushes_away(q):
    lo, hi = np.array([-2.0]), np.array([2.0])
    u = rp.joint_limit_repulsion(np.array([q]), lo, hi, rho0_rad=0.2, eta=0.01,
                                 max_radps2=50.0)[0]
    assert math.isfinite(u) and abs(u) <= 50.0
    if -1.8 <= q <= 1.8:
        assert u == 0.0
    elif q < -1.8:
        assert u > 0.0
    elif q > 1.8:
        assert u < 0.0


# -- capsule pairs ----------------------------------------------------------------------------

vec = st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3).map(np.array)


def _coal_capsule(a, b, r):
    d = b - a
    L = float(np.linalg.norm(d))
    z = d / L
    x = np.cross(z, [1.0, 0.0, 0.0])
    if np.linalg.norm(x) < 1e-6:
        x = np.cross(z, [0.0, 1.0, 0.0])
    x /= np.linalg.norm(x)
    Rm = np.column_stack((x, np.cross(z, x), z))
    return coal.Capsule(r, L), coal.Transform3s(Rm, (a + b) / 2)


@settings(max_examples=150, deadline=None)
@given(vec, vec, vec, vec, st.floats(0.01, 0.2), st.floats(0.01, 0.2))
def test_segment_pairs_against_coal(a0, a1, b0, b1, ra, rb):
    assume(np.linalg.norm(a1 - a0) > 1e-3 and np.linalg.norm(b1 - b0) > 1e-3)
    res = rp.segment_pairs(a0[None], a1[None], np.array([ra]), b0[None], b1[None],
                           np.array([rb]))
    ga, ta = _coal_capsule(a0, a1, ra)
    gb, tb = _coal_capsule(b0, b1, rb)
    cres = coal.DistanceResult()
    d = coal.distance(ga, ta, gb, tb, coal.DistanceRequest(), cres)
    if d > 1e-6:
        assert res.distance[0] == pytest.approx(d, abs=1e-6)
    else:   # coal reports penetration depth differently; the axis distance is exact
        axis = res.distance[0] + ra + rb
        assert axis <= ra + rb + 1e-6
    assert np.linalg.norm(res.normal[0]) == pytest.approx(1.0)


def test_segment_pairs_parallel_degenerate_and_intersecting():
    a0 = np.array([[0.0, 0, 0], [0, 0, 0], [0, 0, 0], [0, 0, 0]])
    a1 = np.array([[1.0, 0, 0], [1, 0, 0], [0, 0, 0], [1, 0, 0]])
    b0 = np.array([[0.5, 1, 0], [0.5, 0, -1], [0, 1, 0], [0.5, 0.0, 0.0]])
    b1 = np.array([[1.5, 1, 0], [0.5, 0, 1], [0, 2, 0], [0.5, 0.0, 0.0]])
    r = np.zeros(4)
    res = rp.segment_pairs(a0, a1, r, b0, b1, r)
    np.testing.assert_allclose(res.distance, [1.0, 0.0, 1.0, 0.0], atol=1e-12)
    assert np.all(np.isfinite(res.normal))
    np.testing.assert_allclose(np.linalg.norm(res.normal, axis=1), 1.0)


# -- mapping to the joints and the end effector (5.29, 5.33) ---------------------------------


@pytest.fixture(scope='module')
def robot():
    return load_robot(load_cell_config().follower)


def _support(robot):
    m = robot.model
    S = np.zeros((len(robot.capsules), 6))
    for i, c in enumerate(robot.capsules):
        jid = m.frames[m.getFrameId(c.link_a)].parentJoint
        for j in m.supports[jid]:
            if j > 0:
                S[i, m.joints[j].idx_v] = 1.0
    return S


def test_generalized_force_equals_point_jacobian_transpose(robot):
    """Σ J_pᵀ F via world wrenches == Σ point_jacobian(c, p)ᵀ F of the RobotModel."""
    rng = np.random.default_rng(7)
    S = _support(robot)
    for _ in range(10):
        q = rng.uniform(robot.limits.lower, robot.limits.upper)
        v = rng.normal(size=6)
        robot.kinematics(q, v)
        seg = robot.segments()
        body = rng.integers(0, len(robot.capsules), size=4)
        s = rng.uniform(size=4)[:, None]
        pts = seg.a[body] + s * (seg.b[body] - seg.a[body])
        F = rng.normal(size=(4, 3))
        got = rp.generalized_force(robot.data.J, S, body, pts, F)
        ref = sum(robot.point_jacobian(int(b), p).T @ f for b, p, f in zip(body, pts, F))
        np.testing.assert_allclose(got, ref, atol=1e-10)
        # Point velocities vs J_p q̇.
        tw = rp.body_twists(robot.data.J, S, v)
        vel = rp.point_velocities(tw, body, pts)
        ref_v = np.array([robot.point_jacobian(int(b), p) @ v for b, p in zip(body, pts)])
        np.testing.assert_allclose(vel, ref_v, atol=1e-10)


def test_thesis_planar_example_5_35_5_36():
    """Elbow robot, unit links, q = (π/4, -π/2), F1 = (0, -1) at o1, F2 = (0, 1) at o2.

    Independent check by moments: the end-effector force W must produce the joint torques
    of F1, τ = J_o1ᵀ F1, i.e. (o2 × W)_z = (o1 × F1)_z and ((o2 - o1) × W)_z = 0. That gives
    W1 = (1/2, -1/2), and the sum W = (1/2, 1/2) ≠ 0 although F1 + F2 = 0 (figure 5.3/5.4).
    The thesis prints the mapping as (1/2)[[1, 1], [1, 1]] and W1 = (-1/2, -1/2), W =
    (-1/2, 1/2): same magnitudes and the same conclusion, signs that do not follow from its
    own Jacobians (the matrix J_o2⁻ᵀ J_o1ᵀ is (1/2)[[1, -1], [-1, 1]]).
    """
    q1, q2 = math.pi / 4, -math.pi / 2
    J1 = np.array([[-math.sin(q1), 0.0], [math.cos(q1), 0.0]])
    J2 = np.array([[-math.sin(q1 + q2) - math.sin(q1), -math.sin(q1 + q2)],
                   [math.cos(q1 + q2) + math.cos(q1), math.cos(q1 + q2)]])
    F1, F2 = np.array([0.0, -1.0]), np.array([0.0, 1.0])
    o1 = np.array([math.cos(q1), math.sin(q1)])
    o2 = o1 + np.array([math.cos(q1 + q2), math.sin(q1 + q2)])

    def cross2(a, b):
        return a[0] * b[1] - a[1] * b[0]
    W1 = rp.map_to_end_effector(J2, J1, F1)
    assert cross2(o2, W1) == pytest.approx(cross2(o1, F1))
    assert cross2(o2 - o1, W1) == pytest.approx(0.0, abs=1e-12)
    np.testing.assert_allclose(W1, [0.5, -0.5], atol=1e-12)
    mapping = np.column_stack([rp.map_to_end_effector(J2, J1, e) for e in np.eye(2)])
    np.testing.assert_allclose(np.abs(mapping), 0.5, atol=1e-12)
    W = W1 + rp.map_to_end_effector(J2, J2, F2)
    np.testing.assert_allclose(W, [0.5, 0.5], atol=1e-12)
    np.testing.assert_allclose(F1 + F2, 0.0)   # the naive sum cancels (figure 5.3)


def test_mapping_on_the_kr16_end_effector_point(robot):
    """On the KR16, p = end-effector origin: W = J⁻ᵀ J_pᵀ F = [F; 0]; offset p: [F; r x F]."""
    rng = np.random.default_rng(8)
    tool = [c.name for c in robot.capsules].index('tool')
    for _ in range(10):
        q = rng.uniform(robot.limits.lower * 0.8, robot.limits.upper * 0.8)
        q[4] = rng.choice([-1, 1]) * rng.uniform(0.3, 1.5)    # away from q5 = 0
        ks = robot.kinematics(q, np.zeros(6))
        J = ks.J
        assume_ok = np.linalg.svd(J, compute_uv=False).min() > 0.05
        if not assume_ok:
            continue
        F = rng.normal(size=3)
        p = ks.position
        p2 = p + ks.rotation @ np.array([0.0, 0.05, 0.1])
        for point, ref in ((p, np.concatenate((F, np.zeros(3)))),
                           (p2, np.concatenate((F, np.cross(p2 - p, F))))):
            Jp = robot.point_jacobian(tool, point)
            np.testing.assert_allclose(rp.map_to_end_effector(J, Jp, F), ref, atol=1e-9)
            # The damped inverse (λ = 1e-3) perturbs it by O(λ²/σ_min²) only.
            smin = np.linalg.svd(J, compute_uv=False).min()
            W = rp.map_to_end_effector(J, Jp, F, damping=1e-3)
            assert np.abs(W - ref).max() <= 2e-6 / smin ** 2 * np.abs(ref).max()


def test_point_jacobian_velocity_by_finite_differences(robot):
    """The world-wrench mapping's velocity dual: v_p by finite differences of FK."""
    rng = np.random.default_rng(9)
    S = _support(robot)
    q = rng.uniform(robot.limits.lower, robot.limits.upper)
    v = rng.normal(size=6)
    h = 1e-6
    local = np.array([0.1, 0.02, -0.03])

    def point(qq, c=2):
        jid = robot.model.frames[robot.model.getFrameId(robot.capsules[c].link_a)].parentJoint
        pin.forwardKinematics(robot.model, robot.data, qq)
        return robot.data.oMi[jid].act(local)
    fd = (point(q + h * v) - point(q - h * v)) / (2 * h)
    p = point(q)
    pin.computeJointJacobians(robot.model, robot.data, q)
    vel = rp.point_velocities(rp.body_twists(robot.data.J, S, v), np.array([2]), p[None])[0]
    np.testing.assert_allclose(vel, fd, atol=1e-7)


@settings(max_examples=200, deadline=None)
@given(vec, vec, vec, vec, st.sampled_from(['free', 'point_a', 'point_b', 'parallel']))
def test_scalar_segment_pair_equals_the_vectorized_one(a0, a1, b0, b1, case):
    if case == 'point_a':
        a1 = a0.copy()
    elif case == 'point_b':
        b1 = b0.copy()
    elif case == 'parallel':
        b1 = b0 + 0.7 * (a1 - a0)
    dist, pa, pb, n = rp.segment_pair(a0.tolist(), a1.tolist(), b0.tolist(), b1.tolist())
    ref = rp.segment_pairs(a0[None], a1[None], np.zeros(1), b0[None], b1[None], np.zeros(1))
    assert dist == pytest.approx(ref.distance[0], abs=1e-9)
    assert np.linalg.norm(n) == pytest.approx(1.0)
    if dist > 1e-6:
        np.testing.assert_allclose(n, ref.normal[0], atol=1e-6)
        np.testing.assert_allclose(np.subtract(pa, pb), dist * np.asarray(n), atol=1e-9)


@given(st.floats(-1.0, 1.0), rho, eta)
def test_scalar_distance_field_equals_the_vectorized_one(d, rho0, k):
    ref = rp.distance_field(np.array([d]), rho0_m=rho0, eta=k, max_mps2=500.0)[0]
    assert rp.distance_field_scalar(d, rho0, k, 500.0) == pytest.approx(ref, rel=1e-12)


@given(st.floats(-0.5, 1.0), st.floats(-5.0, 5.0), st.floats(0.05, 2.0), eta,
       st.sampled_from([0.0, 0.04]))
def test_scalar_ttc_field_equals_the_vectorized_one(d, d_dot, t0, k, guard):
    ref = rp.ttc_field(np.array([d]), np.array([d_dot]), ttc0_s=t0, eta=k, max_mps2=300.0,
                       guard_rho0_m=guard, guard_eta=0.2)[0]
    got = rp.ttc_field_scalar(d, d_dot, t0, k, 300.0, guard, 0.2)
    assert got == pytest.approx(ref, rel=1e-12, abs=1e-12)
