"""Synchronization law (thesis 5.7-5.9, 6.22-6.28, 6.80), each against a second method."""

from __future__ import annotations

import math

from hypothesis import given, settings, strategies as st
import numpy as np
import pinocchio as pin
import pytest

from cell.core.sync_reference import ToolState
from follower_controller.core import ramp_in
import sync_law_reference as sl

angles = st.floats(-math.pi + 1e-3, math.pi - 1e-3)
pitches = st.floats(-math.pi / 2 + 1e-2, math.pi / 2 - 1e-2)


def rpy_matrix(phi, theta, psi):
    """R_z(φ) R_y(θ) R_x(ψ) via Pinocchio (its rpyToMatrix(roll, pitch, yaw))."""
    return pin.rpy.rpyToMatrix(psi, theta, phi)


def linear_ode(kp, kd, x0, v0, t):
    """Closed-form solution of ẍ = -kp x - kd ẋ (under-, critically or over-damped)."""
    x0, v0 = np.asarray(x0, float), np.asarray(v0, float)
    disc = kd * kd - 4.0 * kp
    if abs(disc) < 1e-12:
        w = kd / 2.0
        return (x0 + (v0 + w * x0) * t) * math.exp(-w * t)
    if disc < 0.0:
        a, wd = kd / 2.0, math.sqrt(-disc) / 2.0
        return math.exp(-a * t) * (x0 * math.cos(wd * t) + (v0 + a * x0) / wd * math.sin(wd * t))
    r1, r2 = (-kd + math.sqrt(disc)) / 2.0, (-kd - math.sqrt(disc)) / 2.0
    c1 = (v0 - r2 * x0) / (r1 - r2)
    c2 = x0 - c1
    return c1 * math.exp(r1 * t) + c2 * math.exp(r2 * t)


# -- roll-pitch-yaw error ---------------------------------------------------------------------


@settings(max_examples=200, deadline=None)
@given(angles, pitches, angles, st.integers(0, 2 ** 31 - 1))
def test_rpy_error_against_pinocchio(phi, theta, psi, seed):
    """Φ_e of Rᵀ R_d (5.13, 6.22-6.24) recovers the angles and agrees with pin's matrixToRpy."""
    R = pin.exp3(np.random.default_rng(seed).normal(size=3))
    Re = rpy_matrix(phi, theta, psi)
    got = sl.rpy_error(R, R @ Re)
    np.testing.assert_allclose(got, [phi, theta, psi], atol=1e-9)
    roll, pitch, yaw = pin.rpy.matrixToRpy(Re)
    np.testing.assert_allclose(got, [yaw, pitch, roll], atol=1e-9)


def test_rate_matrix_against_finite_differences():
    """ω = B(Φ) Φ̇ (3.46/6.25) and Ḃ (6.27) vs central differences along Φ(t)."""
    rng = np.random.default_rng(3)
    for _ in range(50):
        phi0 = rng.uniform([-3, -1.4, -3], [3, 1.4, 3])
        dphi = rng.normal(size=3)
        h = 1e-6
        Rp, Rm = rpy_matrix(*(phi0 + h * dphi)), rpy_matrix(*(phi0 - h * dphi))
        W = (Rp - Rm) / (2 * h) @ rpy_matrix(*phi0).T   # [ω]x in the base frame
        omega = np.array([W[2, 1], W[0, 2], W[1, 0]])
        np.testing.assert_allclose(sl.rate_matrix(phi0) @ dphi, omega, atol=1e-7)
        Bdot_fd = (sl.rate_matrix(phi0 + h * dphi) - sl.rate_matrix(phi0 - h * dphi)) / (2 * h)
        np.testing.assert_allclose(sl.rate_matrix_dot(phi0, dphi), Bdot_fd, atol=1e-7)
        np.testing.assert_allclose(sl.rate_matrix_inverse(phi0) @ sl.rate_matrix(phi0),
                                   np.eye(3), atol=1e-9)


def test_error_rate_against_finite_differences():
    """Φ̇_e = B⁻¹ Rᵀ ω_e (6.28) equals d/dt Φ_e(Rᵀ(t) R_d(t)) numerically."""
    rng = np.random.default_rng(4)
    for _ in range(30):
        w, wd = rng.normal(size=3), rng.normal(size=3)
        R0 = pin.exp3(rng.normal(size=3))
        Rd0 = R0 @ rpy_matrix(*rng.uniform([-1, -1, -1], [1, 1, 1]))

        def pair(t, R0=R0, Rd0=Rd0, w=w, wd=wd):
            return pin.exp3(w * t) @ R0, pin.exp3(wd * t) @ Rd0

        h = 1e-6
        fd = (sl.rpy_error(*pair(h)) - sl.rpy_error(*pair(-h))) / (2 * h)
        R, Rd = pair(0.0)
        err = sl.orientation_error(R, Rd, w, wd, damping=0.0)
        np.testing.assert_allclose(err.dphi, fd, atol=1e-6)
        # (5.14): ω_e = R B Φ̇_e
        np.testing.assert_allclose(R @ err.B @ err.dphi, wd - w, atol=1e-9)


def test_rotational_closed_loop_follows_linear_ode():
    """ω̇ = U_o (6.91, W_o = 0) gives Φ̈_e = -k_do Φ̇_e - k_po Φ_e (5.18), not the swapped 5.17.

    Rigid rotation only, RK4 on (R, ω) at 0.5 ms, desired R_d(t) = Exp(w1 t) R0 Exp(w2 t)
    with analytic ω_d, ω̇_d; compared with the closed-form solution (underdamped gains so
    the swapped law would differ).
    """
    kpo, kdo = 400.0, 28.0
    w1, w2 = np.array([0.3, -0.2, 0.5]), np.array([-0.4, 0.1, 0.2])
    Rd_base = pin.exp3(np.array([0.2, 0.5, -0.1]))

    def desired(t):
        A = pin.exp3(w1 * t) @ Rd_base
        Rd = A @ pin.exp3(w2 * t)
        wd = w1 + A @ w2
        return Rd, wd, np.cross(w1, A @ w2)

    def rhs(R, w, t):
        Rd, wd, ad = desired(t)
        err = sl.orientation_error(R, Rd, w, wd, damping=0.0)
        return sl.orientation_acceleration(R, w, ad, err, kpo, kdo)

    R = desired(0.0)[0] @ rpy_matrix(0.3, -0.25, 0.2).T
    w = np.array([0.5, -0.3, 0.2])
    Rd, wd, _ = desired(0.0)
    err0 = sl.orientation_error(R, Rd, w, wd, damping=0.0)
    dt, n = 5e-4, 1200
    worst = 0.0
    for k in range(n):
        t = k * dt

        def f(Rx, wx, tx):
            return pin.skew(wx) @ Rx, rhs(Rx, wx, tx)
        k1 = f(R, w, t)
        k2 = f(R + dt / 2 * k1[0], w + dt / 2 * k1[1], t + dt / 2)
        k3 = f(R + dt / 2 * k2[0], w + dt / 2 * k2[1], t + dt / 2)
        k4 = f(R + dt * k3[0], w + dt * k3[1], t + dt)
        R = R + dt / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
        w = w + dt / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
        U, _, Vt = np.linalg.svd(R)
        R = U @ Vt
        Rd, wd, _ = desired(t + dt)
        phi = sl.rpy_error(R, Rd)
        ref = linear_ode(kpo, kdo, err0.phi, err0.dphi, t + dt)
        worst = max(worst, float(np.abs(phi - ref).max()))
    assert worst < 1e-6
    swapped = linear_ode(kdo, kpo, err0.phi, err0.dphi, 0.1)
    assert np.abs(swapped - linear_ode(kpo, kdo, err0.phi, err0.dphi, 0.1)).max() > 1e-2


@pytest.mark.parametrize('theta', [math.pi / 2, -math.pi / 2, math.pi / 2 - 1e-9])
def test_orientation_singularity_is_finite(theta):
    """θ_e = ±π/2 (B singular): damped B⁻¹ keeps Φ̇_e and U_o finite."""
    R = pin.exp3(np.array([0.1, 0.2, 0.3]))
    Rd = R @ rpy_matrix(0.4, theta, -0.2)
    err = sl.orientation_error(R, Rd, np.array([1.0, -2.0, 0.5]), np.zeros(3), damping=0.03)
    u = sl.orientation_acceleration(R, np.array([1.0, -2.0, 0.5]), np.zeros(3), err, 400, 40)
    assert np.all(np.isfinite(err.dphi)) and np.all(np.isfinite(u))
    assert abs(err.cos_theta) < 1e-6
    assert np.abs(err.dphi).max() < 1.0 / 0.03 * 3 + 1


def test_damped_rate_inverse_is_exact_away_from_the_singularity():
    phi = np.array([0.3, 0.5, -0.2])
    np.testing.assert_allclose(sl.rate_matrix_inverse(phi, 0.03) @ sl.rate_matrix(phi),
                               np.eye(3), atol=2e-3)


# -- computed torque ---------------------------------------------------------------------------


def test_computed_torque_against_numpy():
    """τ = M J⁺(U - J̇q̇) + h with J⁺ = Jᵀ(JJᵀ + λ²I)⁻¹, vs lstsq-free numpy algebra."""
    rng = np.random.default_rng(5)
    for _ in range(20):
        A = rng.normal(size=(6, 6))
        M = A @ A.T + 6 * np.eye(6)
        J = rng.normal(size=(6, 6))
        h, dJdq, U = rng.normal(size=6), rng.normal(size=6), rng.normal(size=6)
        lam = 1e-3
        Jp = J.T @ np.linalg.solve(J @ J.T + lam ** 2 * np.eye(6), np.eye(6))
        ref = M @ (Jp @ (U - dJdq)) + h
        np.testing.assert_allclose(sl.computed_torque(M, h, J, dJdq, U, lam), ref, rtol=1e-9,
                                   atol=1e-9)
        # J⁺ - J⁻¹ = -λ² J⁻¹ (JJᵀ + λ²I)⁻¹: at most λ²/σ_min³ (a small perturbation).
        smin = np.linalg.svd(J, compute_uv=False).min()
        diff = np.abs(sl.damped_pinv(J, lam) - np.linalg.inv(J)).max()
        assert diff <= lam ** 2 / smin ** 3 * 1.01


def test_damped_pinv_at_a_singular_jacobian_is_finite_and_bounded():
    J = np.diag([1.0, 1.0, 1.0, 1.0, 1.0, 0.0])
    Jp = sl.damped_pinv(J, 1e-3)
    assert np.all(np.isfinite(Jp))
    assert np.abs(Jp).max() <= 1.0 + 1e-9
    J[5, 5] = 1e-3
    assert sl.damped_pinv(J, 1e-3)[5, 5] == pytest.approx(1e-3 / (1e-6 + 1e-6))


def test_saturation():
    x, s = sl.saturate_norm(np.array([3.0, 4.0, 0.0]), 1.0)
    np.testing.assert_allclose(x, [0.6, 0.8, 0.0])
    assert s
    x, s = sl.saturate_norm(np.zeros(3), 1.0)
    assert not s and np.all(x == 0)
    tau, s = sl.saturate_torque(np.array([5.0, -5.0, 1.0]), np.array([2.0, 2.0, 2.0]))
    np.testing.assert_allclose(tau, [2.0, -2.0, 1.0])
    assert s


# -- ramp-in -------------------------------------------------------------------------------------


def _ref_at(t):
    w = np.array([0.2, -0.1, 0.3])
    R0 = pin.exp3(np.array([0.1, 0.4, -0.3]))
    p = np.array([1.0 + 0.1 * t, 0.2 * math.sin(t), 1.0])
    v = np.array([0.1, 0.2 * math.cos(t), 0.0])
    a = np.array([0.0, -0.2 * math.sin(t), 0.0])
    return ToolState(p, pin.exp3(w * t) @ R0, v, w, a, np.zeros(3))


def test_ramp_starts_at_the_start_pose_ends_at_the_reference_and_is_consistent():
    """The ramped pose: p, v, a and R, ω, α agree with finite differences; bounded a."""
    t0 = 0.3
    start_p = np.array([1.5, -0.4, 1.3])
    start_v = np.array([0.2, 0.0, -0.1])
    start_R = pin.exp3(np.array([1.0, -0.5, 0.2]))
    ramp = ramp_in.make_ramp(t0, start_p, start_v, start_R, _ref_at(t0), min_duration_s=0.5,
                             accel_max_mps2=2.0, angular_accel_max_radps2=4.0)
    s0, active = ramp_in.apply_ramp(_ref_at(t0), ramp, t0)
    assert active
    np.testing.assert_allclose(s0.position, start_p, atol=1e-12)
    np.testing.assert_allclose(s0.linear_velocity, start_v, atol=1e-12)
    np.testing.assert_allclose(s0.rotation, start_R, atol=1e-12)
    end, active = ramp_in.apply_ramp(_ref_at(t0 + ramp.duration_s), ramp, t0 + ramp.duration_s)
    assert not active
    np.testing.assert_allclose(end.position, _ref_at(t0 + ramp.duration_s).position)
    h = 1e-5
    peak = 0.0
    for t in np.linspace(t0 + 0.01, t0 + ramp.duration_s - 0.01, 25):
        sp, sm, s = (ramp_in.apply_ramp(_ref_at(tt), ramp, tt)[0] for tt in (t + h, t - h, t))
        np.testing.assert_allclose((sp.position - sm.position) / (2 * h), s.linear_velocity,
                                   atol=1e-6)
        np.testing.assert_allclose((sp.linear_velocity - sm.linear_velocity) / (2 * h),
                                   s.linear_acceleration, atol=1e-5)
        W = (sp.rotation - sm.rotation) / (2 * h) @ s.rotation.T
        np.testing.assert_allclose([W[2, 1], W[0, 2], W[1, 0]], s.angular_velocity, atol=1e-6)
        np.testing.assert_allclose((sp.angular_velocity - sm.angular_velocity) / (2 * h),
                                   s.angular_acceleration, atol=1e-5)
        peak = max(peak, float(np.linalg.norm(s.linear_acceleration
                                              - _ref_at(t).linear_acceleration)))
    assert peak <= 2.0 * 1.05


def test_ramp_disabled():
    assert ramp_in.make_ramp(0.0, np.zeros(3), np.zeros(3), np.eye(3), _ref_at(0.0),
                             min_duration_s=0.0, accel_max_mps2=1.0,
                             angular_accel_max_radps2=1.0) is None
