"""Test oracle: the synchronization law in numpy (thesis 5.7-5.9, 6.3, 6.9), not shipped.

The controller runs these equations once, in `follower_controller.core.fast_kernels`
(docs/equations.md); this transcription, written independently of the kernels, is what
test_fast_kernels.py and test_sync_law.py compare them with (to round-off, not bitwise).


Position: U_p = ẍ_d - k_p e - k_d ė (+ W_p + γ), e = x - x_d (5.11, 6.91).
Orientation: roll-pitch-yaw error Φ_e = f(Rᵀ R_d) (5.13, 6.22-6.24), ω_e = ω_d - ω =
R B(Φ_e) Φ̇_e (5.14), and

    U_o = ω̇_d - (d/dt (R B)) Φ̇_e + R B (k_po Φ_e + k_do Φ̇_e + β) + W_o        (6.91)

which gives Φ̈_e = -k_do Φ̇_e - k_po Φ_e - B⁻¹ Rᵀ W_o - β (5.18; 5.17/6.21 print the two
gains swapped; R B B⁻¹ Rᵀ W_o = W_o is added directly so no B⁻¹ is needed there).

Torque: τ = M J⁺ (U - J̇ q̇) + h (6.80; 6.20/6.52/6.90 print M⁻¹ by mistake) with the damped
least-squares inverse J⁺ = Jᵀ (J Jᵀ + λ² I)⁻¹ (thesis ch. 7, λ = 1e-3), then clipped at the
effort limits.

Everything here is a pure function of arrays; the 3-vector algebra runs on Python floats
(a numpy call on a 3-vector costs ~0.5 µs, a float operation ~30 ns).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np


_EYE6 = np.eye(6)


class OrientationError(NamedTuple):
    """Roll-pitch-yaw error state (5.13-5.14, 6.25-6.28).

    Attributes:
        phi: Φ_e = (φ_e, θ_e, ψ_e) of Rᵀ R_d [rad].
        dphi: Φ̇_e = B⁻¹ Rᵀ ω_e (6.28), damped near θ_e = ±π/2 [rad/s].
        B: B(Φ_e) (6.25).
        Bdot: Ḃ(Φ_e, Φ̇_e) (6.27).
        cos_theta: cos θ_e (B is singular at 0).
    """

    phi: np.ndarray
    dphi: np.ndarray
    B: np.ndarray
    Bdot: np.ndarray
    cos_theta: float


# -- roll-pitch-yaw error (5.13, 6.22-6.28) ------------------------------------------------


def _rpy(r: list) -> tuple[float, float, float]:
    psi = math.atan2(r[2][1], r[2][2])
    phi = math.atan2(r[1][0], r[0][0])
    theta = math.atan2(-r[2][0], math.cos(phi) * r[0][0] + math.sin(phi) * r[1][0])
    return phi, theta, psi


def rpy_of_matrix(Re: np.ndarray) -> np.ndarray:
    """Φ = (φ, θ, ψ) with Re = R_z(φ) R_y(θ) R_x(ψ) (3.45, 6.22-6.24) [rad]."""
    return np.array(_rpy(Re.tolist()))


def rpy_error(R: np.ndarray, R_d: np.ndarray) -> np.ndarray:
    """Orientation error Φ_e = f(R(q)ᵀ R_d) (5.13) [rad]."""
    return rpy_of_matrix(R.T @ R_d)


def _b(phi: float, theta: float) -> tuple:
    sf, cf = math.sin(phi), math.cos(phi)
    st, ct = math.sin(theta), math.cos(theta)
    return ((0.0, -sf, cf * ct), (0.0, cf, sf * ct), (1.0, 0.0, -st))


def _bdot(phi: float, theta: float, df: float, dt: float) -> tuple:
    sf, cf = math.sin(phi), math.cos(phi)
    st, ct = math.sin(theta), math.cos(theta)
    return ((0.0, -df * cf, -df * ct * sf - dt * cf * st),
            (0.0, -df * sf, df * cf * ct - dt * sf * st),
            (0.0, 0.0, -dt * ct))


def rate_inverse_rows(phi: float, theta: float, damping: float) -> tuple:
    """Rows of the damped B⁻¹(φ, θ) as float tuples (see `rate_matrix_inverse`)."""
    sf, cf = math.sin(phi), math.cos(phi)
    st, ct = math.sin(theta), math.cos(theta)
    # Exact 1/cos θ for |cos θ| ≥ λ, then the line cos θ / λ² through 0 (continuous, ≤ 1/λ).
    ict = ct / max(ct * ct, damping * damping) if damping > 0.0 else 1.0 / ct
    # ψ̇ = (cφ w1 + sφ w2)/cθ, θ̇ = -sφ w1 + cφ w2, φ̇ = w3 + sθ ψ̇.
    return ((st * ict * cf, st * ict * sf, 1.0), (-sf, cf, 0.0), (cf * ict, sf * ict, 0.0))


def matvec3(m: tuple | list, x: tuple | list) -> tuple[float, float, float]:
    """Product M x for a 3x3 M given as rows (floats)."""
    return (m[0][0] * x[0] + m[0][1] * x[1] + m[0][2] * x[2],
            m[1][0] * x[0] + m[1][1] * x[1] + m[1][2] * x[2],
            m[2][0] * x[0] + m[2][1] * x[1] + m[2][2] * x[2])


def matvec3_t(m: tuple | list, x: tuple | list) -> tuple[float, float, float]:
    """Product Mᵀ x for a 3x3 M given as rows (floats)."""
    return (m[0][0] * x[0] + m[1][0] * x[1] + m[2][0] * x[2],
            m[0][1] * x[0] + m[1][1] * x[1] + m[2][1] * x[2],
            m[0][2] * x[0] + m[1][2] * x[1] + m[2][2] * x[2])


def rate_matrix(phi: np.ndarray) -> np.ndarray:
    """B(Φ) of ω = B Φ̇ for R = R_z(φ) R_y(θ) R_x(ψ) (3.46, 6.25)."""
    return np.array(_b(float(phi[0]), float(phi[1])))


def rate_matrix_dot(phi: np.ndarray, dphi: np.ndarray) -> np.ndarray:
    """Ḃ(Φ, Φ̇) (6.27)."""
    return np.array(_bdot(float(phi[0]), float(phi[1]), float(dphi[0]), float(dphi[1])))


def rate_matrix_inverse(phi: np.ndarray, damping: float = 0.0) -> np.ndarray:
    """B⁻¹(Φ) (6.28), damped near θ = ±π/2.

    1/cos θ is replaced by cos θ / max(cos² θ, λ²): exact for |cos θ| ≥ λ, bounded by 1/λ
    near θ = ±π/2 (never inf); λ = 0 gives the exact inverse.
    """
    return np.array(rate_inverse_rows(float(phi[0]), float(phi[1]), damping))


def orientation_terms(R: np.ndarray, R_d: np.ndarray, omega: list[float],
                      omega_d: list[float], damping: float
                      ) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """Φ_e (5.13) and Φ̇_e = B⁻¹ Rᵀ (ω_d - ω) (6.28) as float tuples (the fast path)."""
    f, t, p = _rpy((R.T @ R_d).tolist())
    w = (omega_d[0] - omega[0], omega_d[1] - omega[1], omega_d[2] - omega[2])
    return (f, t, p), matvec3(rate_inverse_rows(f, t, damping), matvec3_t(R.tolist(), w))


def orientation_error(R: np.ndarray, R_d: np.ndarray, omega: np.ndarray,
                      omega_d: np.ndarray, *, damping: float) -> OrientationError:
    """Φ_e, Φ̇_e = B⁻¹ Rᵀ (ω_d - ω) (5.13, 5.14, 6.28), B and Ḃ.

    Args:
        R: end-effector rotation (world).
        R_d: desired rotation (world).
        omega: end-effector angular velocity, world frame [rad/s].
        omega_d: desired angular velocity, world frame [rad/s].
        damping: λ_B of `rate_matrix_inverse` (singularity at θ_e = ±π/2).
    """
    (f, t, p), dphi = orientation_terms(R, R_d, omega.tolist(), omega_d.tolist(), damping)
    return OrientationError(np.array((f, t, p)), np.array(dphi), np.array(_b(f, t)),
                            np.array(_bdot(f, t, dphi[0], dphi[1])), math.cos(t))


def orientation_command(R: list, omega: list[float], omega_dot_d: list[float],
                        phi: tuple, dphi: tuple, pd: list[float]) -> list[float]:
    """ω̇_d - ([ω]x R B + R Ḃ) Φ̇_e + R B pd on floats (6.26, 6.91), R as nested lists."""
    f, t = phi[0], phi[1]
    B = _b(f, t)
    b1 = matvec3(B, dphi)
    b2 = matvec3(_bdot(f, t, dphi[0], dphi[1]), dphi)
    b3 = matvec3(B, pd)
    c = matvec3(R, b1)
    r = matvec3(R, (b3[0] - b2[0], b3[1] - b2[1], b3[2] - b2[2]))
    w, a = omega, omega_dot_d
    return [a[0] - (w[1] * c[2] - w[2] * c[1]) + r[0],
            a[1] - (w[2] * c[0] - w[0] * c[2]) + r[1],
            a[2] - (w[0] * c[1] - w[1] * c[0]) + r[2]]


def orientation_acceleration(R: np.ndarray, omega: np.ndarray, omega_dot_d: np.ndarray,
                             err: OrientationError, kpo: float, kdo: float, *,
                             phi_fb: np.ndarray | None = None,
                             dphi_fb: np.ndarray | None = None,
                             beta: np.ndarray | None = None) -> np.ndarray:
    """U_o without W_o (6.91): ω̇_d - (d/dt (R B)) Φ̇_e + R B (k_po Φ_e + k_do Φ̇_e + β).

    d/dt (R B) = [ω]x R B + R Ḃ (6.26). `phi_fb`/`dphi_fb` replace Φ_e/Φ̇_e in the PD
    term only (saturated feedback); the compensation term uses the true Φ̇_e.
    """
    pf = (err.phi if phi_fb is None else phi_fb).tolist()
    pdf = (err.dphi if dphi_fb is None else dphi_fb).tolist()
    pd = [kpo * pf[i] + kdo * pdf[i] for i in range(3)]
    if beta is not None:
        bl = beta.tolist()
        pd = [pd[i] + bl[i] for i in range(3)]
    return np.array(orientation_command(R.tolist(), omega.tolist(), omega_dot_d.tolist(),
                                        tuple(err.phi.tolist()), tuple(err.dphi.tolist()),
                                        pd))


def rotation_angle(Ra: np.ndarray, Rb: np.ndarray) -> float:
    """Angle of Raᵀ Rb [rad] (atan2 form, accurate near 0 and π)."""
    m = (Ra.T @ Rb).tolist()
    x, y, z = m[2][1] - m[1][2], m[0][2] - m[2][0], m[1][0] - m[0][1]
    c = 0.5 * (m[0][0] + m[1][1] + m[2][2] - 1.0)
    return math.atan2(0.5 * math.sqrt(x * x + y * y + z * z), min(1.0, max(-1.0, c)))


def sat3(x: list[float], limit: float) -> tuple[list[float], bool]:
    """Scale a float 3-vector down to norm `limit` if longer (direction kept)."""
    n2 = x[0] * x[0] + x[1] * x[1] + x[2] * x[2]
    if n2 > limit * limit:
        s = limit / math.sqrt(n2)
        return [x[0] * s, x[1] * s, x[2] * s], True
    return x, False


def position_acceleration(xdd_d: np.ndarray, e: np.ndarray, de: np.ndarray, kp: float,
                          kd: float) -> np.ndarray:
    """U_p without W_p and γ: ẍ_d - k_p e - k_d ė (5.11, scalar gains 6.17)."""
    return xdd_d - kp * e - kd * de


# -- computed torque (6.80) ------------------------------------------------------------------


def damped_inverse_normal(J: np.ndarray, damping: float) -> np.ndarray:
    """(J Jᵀ + λ² I)⁻¹, so that J⁺ = Jᵀ (J Jᵀ + λ² I)⁻¹ and J⁺ᵀ = (J Jᵀ + λ² I)⁻¹ J."""
    return np.linalg.inv(J @ J.T + (damping * damping) * _EYE6)


def damped_pinv(J: np.ndarray, damping: float) -> np.ndarray:
    """Damped least-squares inverse J⁺ = Jᵀ (J Jᵀ + λ² I)⁻¹ (thesis ch. 7)."""
    return J.T @ damped_inverse_normal(J, damping)


def computed_torque(M: np.ndarray, h: np.ndarray, J: np.ndarray, dJdq: np.ndarray,
                    U: np.ndarray, damping: float, *,
                    qdd_extra: np.ndarray | None = None,
                    A_inv: np.ndarray | None = None) -> np.ndarray:
    """τ = M (J⁺ (U - J̇ q̇) + q̈_extra) + h (6.80, joint-space terms such as 6.97 added).

    Args:
        M: joint-space inertia (6x6).
        h: C q̇ + g [N m].
        J: end-effector Jacobian, LOCAL_WORLD_ALIGNED [v; ω] (6x6).
        dJdq: classical J̇ q̇ (6,).
        U: task-space acceleration command [ẍ; ω̇] (6,).
        damping: λ of J⁺.
        qdd_extra: joint accelerations added after the mapping [rad/s^2].
        A_inv: (J Jᵀ + λ² I)⁻¹ if already computed.
    """
    if A_inv is None:
        A_inv = damped_inverse_normal(J, damping)
    qdd = J.T @ (A_inv @ (U - dJdq))
    if qdd_extra is not None:
        qdd = qdd + qdd_extra
    return M @ qdd + h


def saturate_norm(x: np.ndarray, limit: float) -> tuple[np.ndarray, bool]:
    """Scale x down to norm `limit` if longer (direction kept; NaN-free for x = 0)."""
    n = math.sqrt(float(x @ x))
    if n > limit:
        return x * (limit / n), True
    return x, False


def saturate_torque(tau: np.ndarray, limit: np.ndarray) -> tuple[np.ndarray, bool]:
    """Clip each joint torque to ±limit [N m]; report whether any joint was clipped."""
    out = np.minimum(np.maximum(tau, -limit), limit)
    return out, bool(np.any(out != tau))
