"""Compiled kernels (numba) of the controller's per-tick arithmetic.

Each kernel fuses what used to be a dozen numpy calls or a few hundred Python float
operations (a numpy call costs 1-5 µs here, a kernel call ~1 µs). They compute exactly the
formulas of the thesis once (docs/equations.md maps each equation here); the numpy
transcriptions the tests compare them with, to round-off on random inputs, are test-only
(`test/sync_law_reference.py`, `test/repulsion_reference.py`,
`test/projection_reference.py`). They write into
caller-owned buffers.

Every kernel has an explicit signature ('A' layout arrays: any strides), so it is compiled
once, on import or from numba's on-disk cache, never in the control loop.

Packed layouts:

- tool rows (8, 3): `cell.core.sync_reference` (position, rotation rows, v, ω, a, α);
- task state `s` (TASK_SIZE,): see the TS_* offsets;
- law parameters `prm` (PRM_SIZE,): `law_parameters`.
"""

from __future__ import annotations

import math

from cell.core import numba_cache  # noqa: F401 (first: drops stale kernel caches)
import numba
from numba import boolean, float64, int64, void
from numba.types import UniTuple
import numpy as np

from follower_controller.core.joint_limits import guard_bound, shape_acceleration, SP_GUARD_ON
from follower_controller.core.repulsion import distance_field_scalar, ttc_field_scalar
from follower_controller.core.sd_layout import OUT_D, OUT_NORMAL, OUT_P_ROBOT, OUT_VELOCITY

_V = float64[:]
_M = float64[:, :]
_I = int64[:]
_JIT = dict(cache=True, error_model='numpy', nogil=True)

# task state s: twist J q̇, J̇ q̇, e, ė, Φ_e, Φ̇_e, det J
TS_TWIST, TS_DJDQ, TS_E, TS_DE, TS_PHI, TS_DPHI, TS_DET = 0, 6, 12, 15, 18, 21, 24
TASK_SIZE = 25
# torque kernel output: τ (6), e_sync (3), |e_sync|, |P e_sync|, angle, saturated, fallback,
# the joint-limit scales s_avoid, s_sync and the binding limit's code (`joint_limits`)
OUT_TAU, OUT_ESYNC, OUT_FLAGS = 0, 6, 9
OUT_SIZE = 17
PRM_SIZE = 15


def law_parameters(cfg) -> np.ndarray:
    """The ControllerConfig numbers the torque kernel needs, packed (order fixed here)."""
    return np.array([cfg.kp_per_s2, cfg.kd_per_s, cfg.kpo_per_s2, cfg.kdo_per_s,
                     cfg.position_error_max_m, cfg.velocity_error_max_mps,
                     cfg.orientation_error_max_rad, cfg.angular_velocity_error_max_radps,
                     cfg.linear_accel_max_mps2, cfg.angular_accel_max_radps2,
                     1.0 if cfg.joint_limit_avoidance else 0.0, cfg.joint_limit_rho0_rad,
                     cfg.joint_limit_eta_rad3ps2, cfg.joint_limit_accel_max_radps2,
                     cfg.rpy_singularity_damping], dtype=float)


# -- small helpers (inlined into the kernels) ------------------------------------------------


@numba.njit(**_JIT)
def exp3(v0: float, v1: float, v2: float) -> np.ndarray:  # pragma: no cover (compiled)
    """Rotation Exp(v) (3, 3), Pinocchio's `exp3` formula (Taylor branch near 0 included)."""
    eps = 2.220446049250313e-16
    t2 = v0 * v0 + v1 * v1 + v2 * v2 + eps * eps
    t = math.sqrt(t2)
    st, ct = math.sin(t), math.cos(t)
    prec = 1.2207031250000000e-04  # ε^(1/4), TaylorSeriesExpansion::precision<3>()
    if t > prec:
        a_vxvx = (1.0 - ct) / t2
        a_vx = st / t
    else:
        a_vxvx = 0.5 - t2 / 24.0
        a_vx = 1.0 - t2 / 6.0
        ct = 1.0 - t2 / 2.0
    v = (v0, v1, v2)
    res = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            res[i, j] = a_vxvx * v[i] * v[j]
    res[0, 1] -= a_vx * v2
    res[1, 0] += a_vx * v2
    res[0, 2] += a_vx * v1
    res[2, 0] -= a_vx * v1
    res[1, 2] -= a_vx * v0
    res[2, 1] += a_vx * v0
    for i in range(3):
        res[i, i] += ct
    return res


@numba.njit(**_JIT)
def _sat3(x0: float, x1: float, x2: float, limit: float):  # pragma: no cover (compiled)
    """The 3-vector saturated to the norm limit, as floats: (x0, x1, x2, saturated)."""
    n2 = x0 * x0 + x1 * x1 + x2 * x2
    if n2 > limit * limit:
        s = limit / math.sqrt(n2)
        return x0 * s, x1 * s, x2 * s, True
    return x0, x1, x2, False


# `repulsion.distance_field_scalar` (5.1) and `repulsion.ttc_field_scalar` (5.3-5.4, with the
# distance guard), compiled from the Python functions themselves
_field = numba.njit(**_JIT)(distance_field_scalar)
_ttc_field = numba.njit(**_JIT)(ttc_field_scalar)


@numba.njit(**_JIT)
def _point_velocity(w, p):  # pragma: no cover (compiled)
    """Velocity v_O + ω × p of the point p of a body with spatial twist w = [v_O; ω]."""
    return (w[0] + w[4] * p[2] - w[5] * p[1], w[1] + w[5] * p[0] - w[3] * p[2],
            w[2] + w[3] * p[1] - w[4] * p[0])


# -- reference ------------------------------------------------------------------------------


@numba.njit(void(_M, _V, _V, _V, float64, float64, _M), **_JIT)
def ramp_rows(ref, dp0, dv0, xi0, T, u, out):  # pragma: no cover (compiled)
    """`ramp_in.apply_ramp` at u in [0, 1) on tool rows: ref (8, 3) -> out (8, 3)."""
    u2 = u * u
    u3 = u2 * u
    h0 = 1.0 - u3 * (10.0 - 15.0 * u + 6.0 * u2)
    h0d = -u2 * (30.0 - 60.0 * u + 30.0 * u2)
    h0dd = -u * (60.0 - 180.0 * u + 120.0 * u2)
    h1 = u - u3 * (6.0 - 8.0 * u + 3.0 * u2)
    h1d = 1.0 - u2 * (18.0 - 32.0 * u + 15.0 * u2)
    h1dd = -u * (36.0 - 96.0 * u + 60.0 * u2)
    kp1, kv0, kv1 = T * h1, h0d / T, h1d
    ka0, ka1 = h0dd / (T * T), h1dd / T
    E = exp3(h0 * xi0[0], h0 * xi0[1], h0 * xi0[2])
    aw = np.empty(3)
    for i in range(3):
        aw[i] = ref[1 + i, 0] * xi0[0] + ref[1 + i, 1] * xi0[1] + ref[1 + i, 2] * xi0[2]
    w = ref[5]
    cx = (w[1] * aw[2] - w[2] * aw[1], w[2] * aw[0] - w[0] * aw[2],
          w[0] * aw[1] - w[1] * aw[0])
    for i in range(3):
        out[0, i] = ref[0, i] + h0 * dp0[i] + kp1 * dv0[i]
        for j in range(3):
            out[1 + i, j] = (ref[1 + i, 0] * E[0, j] + ref[1 + i, 1] * E[1, j]
                             + ref[1 + i, 2] * E[2, j])
        out[4, i] = ref[4, i] + kv0 * dp0[i] + kv1 * dv0[i]
        out[5, i] = ref[5, i] + kv0 * aw[i]
        out[6, i] = ref[6, i] + ka0 * dp0[i] + ka1 * dv0[i]
        out[7, i] = ref[7, i] + ka0 * aw[i] + kv0 * cx[i]


# -- task-space state -----------------------------------------------------------------------


@numba.njit(**_JIT)
def _spd_inverse(A: np.ndarray) -> np.ndarray:  # pragma: no cover (compiled)
    """Inverse of a symmetric positive definite matrix (Cholesky)."""
    n = A.shape[0]
    L = np.zeros((n, n))
    for j in range(n):
        s = A[j, j]
        for k in range(j):
            s -= L[j, k] * L[j, k]
        L[j, j] = math.sqrt(s)
        for i in range(j + 1, n):
            s = A[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            L[i, j] = s / L[j, j]
    Li = np.zeros((n, n))  # L⁻¹ (lower triangular)
    for j in range(n):
        Li[j, j] = 1.0 / L[j, j]
        for i in range(j + 1, n):
            s = 0.0
            for k in range(j, i):
                s -= L[i, k] * Li[k, j]
            Li[i, j] = s / L[i, i]
    out = np.empty((n, n))  # A⁻¹ = L⁻ᵀ L⁻¹
    for i in range(n):
        for j in range(i, n):
            s = 0.0
            for k in range(j, n):
                s += Li[k, i] * Li[k, j]
            out[i, j] = s
            out[j, i] = s
    return out


@numba.njit(**_JIT)
def _det(J: np.ndarray) -> float:  # pragma: no cover (compiled)
    """The determinant of J, by LU with partial pivoting."""
    n = J.shape[0]
    a = J.copy()
    det = 1.0
    for c in range(n):
        p = c
        for r in range(c + 1, n):
            if abs(a[r, c]) > abs(a[p, c]):
                p = r
        if a[p, c] == 0.0:
            return 0.0
        if p != c:
            for k in range(n):
                a[c, k], a[p, k] = a[p, k], a[c, k]
            det = -det
        det *= a[c, c]
        for r in range(c + 1, n):
            f = a[r, c] / a[c, c]
            for k in range(c + 1, n):
                a[r, k] -= f * a[c, k]
    return det


@numba.njit(void(_M, _M, _V, _M, _M, float64, float64, _M, _V), **_JIT)
def task_terms(J, Jdot, v, T, des, lam2, damping, A_inv, s):  # pragma: no cover (compiled)
    """Model terms and errors of one tick (6.80, 5.11, 5.13-5.14, 6.28).

    Writes A_inv = (J Jᵀ + λ² I)⁻¹ and, into s (TS_* offsets): J q̇, J̇ q̇, e = x - x_d,
    ė, Φ_e = f(Rᵀ R_d) (5.13, 6.22-6.24), Φ̇_e = B⁻¹ Rᵀ (ω_d - ω), det J.
    T is the tool pose (4, 4), des the desired tool rows (8, 3), damping λ_B of B⁻¹.
    """
    n = J.shape[1]
    for i in range(6):
        a = 0.0
        b = 0.0
        for k in range(n):
            a += J[i, k] * v[k]
            b += Jdot[i, k] * v[k]
        s[TS_TWIST + i] = a
        s[TS_DJDQ + i] = b
    A = np.empty((6, 6))
    for i in range(6):
        for j in range(i, 6):
            a = 0.0
            for k in range(n):
                a += J[i, k] * J[j, k]
            A[i, j] = a
            A[j, i] = a
        A[i, i] += lam2
    A_inv[:, :] = _spd_inverse(A)
    for i in range(3):
        s[TS_E + i] = T[i, 3] - des[0, i]
        s[TS_DE + i] = s[TS_TWIST + i] - des[4, i]
    m = np.empty((3, 3))  # Rᵀ R_d
    for i in range(3):
        for j in range(3):
            m[i, j] = T[0, i] * des[1, j] + T[1, i] * des[2, j] + T[2, i] * des[3, j]
    psi = math.atan2(m[2, 1], m[2, 2])
    phi = math.atan2(m[1, 0], m[0, 0])
    theta = math.atan2(-m[2, 0], math.cos(phi) * m[0, 0] + math.sin(phi) * m[1, 0])
    w0 = des[5, 0] - s[TS_TWIST + 3]
    w1 = des[5, 1] - s[TS_TWIST + 4]
    w2 = des[5, 2] - s[TS_TWIST + 5]
    x0 = T[0, 0] * w0 + T[1, 0] * w1 + T[2, 0] * w2  # Rᵀ ω_e
    x1 = T[0, 1] * w0 + T[1, 1] * w1 + T[2, 1] * w2
    x2 = T[0, 2] * w0 + T[1, 2] * w1 + T[2, 2] * w2
    sf, cf = math.sin(phi), math.cos(phi)
    st, ct = math.sin(theta), math.cos(theta)
    ict = ct / max(ct * ct, damping * damping) if damping > 0.0 else 1.0 / ct
    s[TS_PHI], s[TS_PHI + 1], s[TS_PHI + 2] = phi, theta, psi
    s[TS_DPHI] = st * ict * cf * x0 + st * ict * sf * x1 + 1.0 * x2
    s[TS_DPHI + 1] = -sf * x0 + cf * x1 + 0.0 * x2
    s[TS_DPHI + 2] = cf * ict * x0 + sf * ict * x1 + 0.0 * x2
    s[TS_DET] = _det(J)


# -- torque ---------------------------------------------------------------------------------


@numba.njit(**_JIT)
def _orientation_command(R, omega, alpha_d, phi, dphi, pd):  # pragma: no cover (compiled)
    """The orientation command: ω̇_d - ([ω]x R B + R Ḃ) Φ̇_e + R B pd (6.26, 6.91)."""
    sf, cf = math.sin(phi[0]), math.cos(phi[0])
    st, ct = math.sin(phi[1]), math.cos(phi[1])
    df, dt = dphi[0], dphi[1]
    B = ((0.0, -sf, cf * ct), (0.0, cf, sf * ct), (1.0, 0.0, -st))
    Bd = ((0.0, -df * cf, -df * ct * sf - dt * cf * st),
          (0.0, -df * sf, df * cf * ct - dt * sf * st),
          (0.0, 0.0, -dt * ct))
    b1 = np.empty(3)
    r = np.empty(3)
    for i in range(3):
        b1[i] = B[i][0] * dphi[0] + B[i][1] * dphi[1] + B[i][2] * dphi[2]
        b2 = Bd[i][0] * dphi[0] + Bd[i][1] * dphi[1] + Bd[i][2] * dphi[2]
        b3 = B[i][0] * pd[0] + B[i][1] * pd[1] + B[i][2] * pd[2]
        r[i] = b3 - b2
    c = np.empty(3)
    rr = np.empty(3)
    for i in range(3):
        c[i] = R[i, 0] * b1[0] + R[i, 1] * b1[1] + R[i, 2] * b1[2]
        rr[i] = R[i, 0] * r[0] + R[i, 1] * r[1] + R[i, 2] * r[2]
    w, a = omega, alpha_d
    return (a[0] - (w[1] * c[2] - w[2] * c[1]) + rr[0],
            a[1] - (w[2] * c[0] - w[0] * c[2]) + rr[1],
            a[2] - (w[0] * c[1] - w[1] * c[0]) + rr[2])


@numba.njit(void(_M, _M, _V, _M, _M, _M, _M, _V, _V, _V, _V, _M, _M, _V, boolean, _V, _M,
                 _V), **_JIT)
def torque(J, A_inv, s, des, sync, T, M, nle, q, v, extra, P, lim, prm, has_p, sp, rows,
           out):  # pragma: no cover (compiled)
    """U (6.91) with saturated feedback, τ = M q̈ + h (6.80, 6.97) within limits, status.

    q̈ is the thesis's J⁺ (U - J̇q̇) + u_c moved into the robot's limits by
    `joint_limits.shape_acceleration` (its avoidance part J⁺ (W - J̇q̇) + u_c first, then
    the sync part J⁺ U_sync; unchanged while both fit). extra (12,): W (5.33, saturated),
    γ, β (zeros when absent); P: the free projector (6.10) when has_p; lim (LIM_ROWS, nv):
    q_min, q_max, viscous friction, effort limit, acceleration limit, speed bound
    (`joint_limits.LIM_*`); prm: `law_parameters`; sp: `joint_limits.safety_parameters`;
    rows: the clearance guard's rows (`guard_rows`; (0, nv + 1) for none).
    out (OUT_SIZE,): τ (clipped), e_sync = x - x_sync, |e_sync|, |P e_sync|, angle of
    R_syncᵀ R, saturated (0/1), fallback (0/1), s_avoid, s_sync, limit code.
    """
    kp, kd, kpo, kdo = prm[0], prm[1], prm[2], prm[3]
    sat = False
    e0, e1, e2, s1 = _sat3(s[TS_E], s[TS_E + 1], s[TS_E + 2], prm[4])
    d0, d1, d2, s2 = _sat3(s[TS_DE], s[TS_DE + 1], s[TS_DE + 2], prm[5])
    f0, f1, f2, s3 = _sat3(s[TS_PHI], s[TS_PHI + 1], s[TS_PHI + 2], prm[6])
    g0, g1, g2, s4 = _sat3(s[TS_DPHI], s[TS_DPHI + 1], s[TS_DPHI + 2], prm[7])
    u0 = des[6, 0] - kp * e0 - kd * d0 + extra[6]
    u1 = des[6, 1] - kp * e1 - kd * d1 + extra[7]
    u2 = des[6, 2] - kp * e2 - kd * d2 + extra[8]
    pd = np.empty(3)
    pd[0] = kpo * f0 + kdo * g0 + extra[9]
    pd[1] = kpo * f1 + kdo * g1 + extra[10]
    pd[2] = kpo * f2 + kdo * g2 + extra[11]
    u0, u1, u2, s5 = _sat3(u0, u1, u2, prm[8])
    o = _orientation_command(T, s[TS_TWIST + 3:TS_TWIST + 6], des[7], s[TS_PHI:TS_PHI + 3],
                             s[TS_DPHI:TS_DPHI + 3], pd)
    o0, o1, o2, s6 = _sat3(o[0], o[1], o[2], prm[9])
    sat = s1 or s2 or s3 or s4 or s5 or s6
    U_sync = (u0, u1, u2, o0, o1, o2)
    ya = np.empty(6)  # A⁻¹ (W - J̇q̇): avoidance, and zero task acceleration
    ys = np.empty(6)  # A⁻¹ U_sync
    for i in range(6):
        a = 0.0
        b = 0.0
        for k in range(6):
            a += A_inv[i, k] * (extra[k] - s[TS_DJDQ + k])
            b += A_inv[i, k] * U_sync[k]
        ya[i] = a
        ys[i] = b
    n = J.shape[1]
    qdd_a = np.empty(n)
    qdd_s = np.empty(n)
    rho, eta, jmax = prm[11], prm[12], prm[13]
    for j in range(n):
        a = 0.0
        b = 0.0
        for k in range(6):
            a += J[k, j] * ya[k]
            b += J[k, j] * ys[k]
        if prm[10] != 0.0:  # joint limits (6.98), only inside the band (else exactly 0)
            lo, hi, qj = lim[0, j], lim[1, j], q[j]
            if qj - lo < rho or hi - qj < rho:
                f_lo = 0.0 if qj >= lo + rho else _field(qj - lo, rho, eta, jmax)
                f_hi = 0.0 if qj <= hi - rho else _field(hi - qj, rho, eta, jmax)
                a = a + (f_lo - f_hi)
        qdd_a[j] = a
        qdd_s[j] = b
    c = np.empty(n)  # the torque at q̈ = 0
    for i in range(n):
        c[i] = nle[i] + lim[2, i] * v[i]
    qdd = np.empty(n)
    s_a, s_s, code = shape_acceleration(qdd_a, qdd_s, q, v, M, c, lim, sp, rows, qdd)
    ss = 0.0
    for i in range(n):
        a = 0.0
        for k in range(n):
            a += M[i, k] * qdd[k]
        t = a + c[i]
        out[OUT_TAU + i] = t
        ss += t * t
    fallback = not np.isfinite(ss)
    for i in range(n):
        t = out[OUT_TAU + i]
        if fallback:
            t = nle[i] if np.isfinite(nle[i]) else 0.0
        m = lim[3, i]
        if abs(t) > m:
            sat = True
            t = min(max(t, -m), m)
        out[OUT_TAU + i] = t
    x0, x1, x2 = T[0, 3] - sync[0, 0], T[1, 3] - sync[0, 1], T[2, 3] - sync[0, 2]
    out[OUT_ESYNC], out[OUT_ESYNC + 1], out[OUT_ESYNC + 2] = x0, x1, x2
    e_norm = math.sqrt(x0 * x0 + x1 * x1 + x2 * x2)
    if has_p:
        p0 = P[0, 0] * x0 + P[0, 1] * x1 + P[0, 2] * x2
        p1 = P[1, 0] * x0 + P[1, 1] * x1 + P[1, 2] * x2
        p2 = P[2, 0] * x0 + P[2, 1] * x1 + P[2, 2] * x2
        ep_norm = math.sqrt(p0 * p0 + p1 * p1 + p2 * p2)
    else:
        ep_norm = e_norm
    m = np.empty((3, 3))  # R_syncᵀ R (its angle: `cell.core.transforms.rotation_angle`)
    for i in range(3):
        for j in range(3):
            m[i, j] = sync[1, i] * T[0, j] + sync[2, i] * T[1, j] + sync[3, i] * T[2, j]
    ax, ay, az = m[2, 1] - m[1, 2], m[0, 2] - m[2, 0], m[1, 0] - m[0, 1]
    c = 0.5 * (m[0, 0] + m[1, 1] + m[2, 2] - 1.0)
    out[OUT_FLAGS] = e_norm
    out[OUT_FLAGS + 1] = ep_norm
    out[OUT_FLAGS + 2] = math.atan2(0.5 * math.sqrt(ax * ax + ay * ay + az * az),
                                    min(1.0, max(-1.0, c)))
    out[OUT_FLAGS + 3] = 1.0 if sat else 0.0
    out[OUT_FLAGS + 4] = 1.0 if fallback else 0.0
    out[OUT_FLAGS + 5] = s_a
    out[OUT_FLAGS + 6] = s_s
    out[OUT_FLAGS + 7] = code


# -- contacts -------------------------------------------------------------------------------


@numba.njit(void(_I, _M, _M, _I, _M, _M, _M, _M, boolean, _M), **_JIT)
def group_wrenches(body, points, forces, gidx, Jw, support, A_inv, J, full,
                   Wg):  # pragma: no cover (compiled)
    """W_g = J⁺ᵀ Σ_{k in g} J_pkᵀ F_k per contact group (5.29, 5.33) into Wg (groups, 6).

    J_pᵀ F = (J_worldᵀ [F; p × F]) restricted to the joints that support the body; gidx
    maps each pair to its group row. End-effector mode (not full) keeps W_p only (6.2).
    """
    nv = Jw.shape[1]
    ng = Wg.shape[0]
    G = np.zeros((ng, nv))
    for k in range(body.shape[0]):
        p, f = points[k], forces[k]
        wr = (f[0], f[1], f[2], p[1] * f[2] - p[2] * f[1], p[2] * f[0] - p[0] * f[2],
              p[0] * f[1] - p[1] * f[0])
        g = gidx[k]
        b = body[k]
        for j in range(nv):
            a = 0.0
            for i in range(6):
                a += wr[i] * Jw[i, j]
            G[g, j] += a * support[b, j]
    H = np.empty((6, nv))  # A⁻¹ J
    for i in range(6):
        for j in range(nv):
            a = 0.0
            for k in range(6):
                a += A_inv[i, k] * J[k, j]
            H[i, j] = a
    for g in range(ng):
        for i in range(6):
            a = 0.0
            if full or i < 3:
                for j in range(nv):
                    a += G[g, j] * H[i, j]
            Wg[g, i] = a


# contact parameters cp: see `contact_parameters`; contact output: extra (12) = W (6), γ, β;
# then saturated, number of normals, P (9, row-major)
CO_SAT, CO_NB, CO_P = 12, 13, 14
CONTACT_OUT_SIZE = 23
FILTER_SIZE = 28       # t, P, Ṗ, P̈ (row-major) of the projector filter (`_filter`)
_GAMMA_MODE = {'off': 0, 'velocity': 1, 'full': 2}


def contact_parameters(cfg) -> np.ndarray:
    """The ControllerConfig numbers the contact kernel needs, packed (order fixed here)."""
    return np.array([1.0 if cfg.avoidance == 'full_body' else 0.0, _GAMMA_MODE[cfg.gamma_mode],
                     cfg.repulsion_max_mps2, cfg.repulsion_angular_max_radps2,
                     cfg.contact_force_min_mps2 ** 2, math.sin(cfg.contact_merge_angle_rad) ** 2,
                     cfg.kd_per_s, cfg.kdo_per_s, cfg.gamma_max_mps2,
                     cfg.rpy_singularity_damping, cfg.normal_filter_tau_s,
                     cfg.position_error_max_m, cfg.velocity_error_max_mps,
                     cfg.orientation_error_max_rad, cfg.angular_velocity_error_max_radps],
                    dtype=float)


@numba.njit(**_JIT)
def _active(strength, fmin2):  # pragma: no cover (compiled)
    """Indices with strength > fmin2, strongest first (stable, like `sorted(key=-s)`)."""
    idx = np.empty(strength.shape[0], dtype=np.int64)
    n = 0
    for k in range(strength.shape[0]):
        if strength[k] > fmin2:
            m = n
            while m > 0 and strength[idx[m - 1]] < strength[k]:
                idx[m] = idx[m - 1]
                m -= 1
            idx[m] = k
            n += 1
    return idx[:n]


@numba.njit(**_JIT)
def _basis(F, act, tol2, basis):  # pragma: no cover (compiled)
    """The constrained directions (6.10) of rows F[act], merged, into basis (3, 3); its size."""
    nb = 0
    for k in act:
        n0, n1, n2 = F[k, 0], F[k, 1], F[k, 2]
        nn = n0 * n0 + n1 * n1 + n2 * n2
        if nn < 1e-24:
            continue
        c = 1.0 / math.sqrt(nn)
        r0, r1, r2 = n0 * c, n1 * c, n2 * c
        for b in range(nb):
            c = basis[b, 0] * r0 + basis[b, 1] * r1 + basis[b, 2] * r2
            r0, r1, r2 = r0 - c * basis[b, 0], r1 - c * basis[b, 1], r2 - c * basis[b, 2]
        rn2 = r0 * r0 + r1 * r1 + r2 * r2
        if rn2 > tol2:
            c = 1.0 / math.sqrt(rn2)
            basis[nb, 0], basis[nb, 1], basis[nb, 2] = r0 * c, r1 * c, r2 * c
            nb += 1
        if nb == 3:
            break
    return nb


@numba.njit(**_JIT)
def _projector(basis, nb):  # pragma: no cover (compiled)
    """The free projector (6.11, 6.94): P = I - Σ n nᵀ."""
    P = np.eye(3)
    for b in range(nb):
        for i in range(3):
            for j in range(3):
                P[i, j] -= basis[b, i] * basis[b, j]
    return P


@numba.njit(**_JIT)
def _filter(fs, fkey, t, P, act, gkeys, nb, tau):  # pragma: no cover (compiled)
    """The projector filter on array state: (Ṗ, P̈) views of fs.

    fs: t, P, Ṗ, P̈; fkey: valid, nb, n, the n group keys of the last key (act order).
    """
    n = act.shape[0]
    same = fkey[0] == 1 and fkey[1] == nb and fkey[2] == n
    if same:
        for m in range(n):
            if fkey[3 + m] != gkeys[act[m]]:
                same = False
                break
    if not same:
        fkey[0], fkey[1], fkey[2] = 1, nb, n
        for m in range(n):
            fkey[3 + m] = gkeys[act[m]]
        fs[0] = t
        fs[1:10] = P.ravel()
        fs[10:28] = 0.0
        return fs[10:19], fs[19:28]
    dt = t - fs[0]
    if dt <= 0.0:
        return fs[10:19], fs[19:28]
    a = dt / (tau + dt)
    inv = 1.0 / dt
    for i in range(9):
        odp = fs[10 + i]
        dp = odp + a * ((P.ravel()[i] - fs[1 + i]) * inv - odp)
        fs[19 + i] = fs[19 + i] + a * ((dp - odp) * inv - fs[19 + i])
        fs[10 + i] = dp
    fs[1:10] = P.ravel()
    fs[0] = t
    return fs[10:19], fs[19:28]


@numba.njit(**_JIT)
def _mv9(M, x0, x1, x2):  # pragma: no cover (compiled)
    """M x for a row-major 3x3 M given flat (9,)."""
    return (M[0] * x0 + M[1] * x1 + M[2] * x2, M[3] * x0 + M[4] * x1 + M[5] * x2,
            M[6] * x0 + M[7] * x1 + M[8] * x2)


@numba.njit(**_JIT)
def _gamma(P, dP, ddP, e, de, kd, mode):  # pragma: no cover (compiled)
    """γ (6.47, 6.54) = -P (P̈ e + Ṗ Ṗ P e + 2 Ṗ ė + k_d Ṗ e); 'velocity': no P̈."""
    Pf = P.ravel()
    w = _mv9(dP, 2.0 * de[0] + kd * e[0], 2.0 * de[1] + kd * e[1], 2.0 * de[2] + kd * e[2])
    if mode == 2:
        a = _mv9(ddP, e[0], e[1], e[2])
        pe = _mv9(Pf, e[0], e[1], e[2])
        q = _mv9(dP, pe[0], pe[1], pe[2])
        b = _mv9(dP, q[0], q[1], q[2])
        w = (w[0] + a[0] + b[0], w[1] + a[1] + b[1], w[2] + a[2] + b[2])
    g = _mv9(Pf, w[0], w[1], w[2])
    return -g[0], -g[1], -g[2]


@numba.njit(float64(_I, _M, _M, _I, _M, _M, _M, _M, _M, _V, _V, _V, _I, _V, _I, float64,
                    _V, _M), **_JIT)
def contacts(body, points, forces, group, Jw, support, A_inv, J, T, s, cp, fpos, kpos,
             fori, kori, t, out, normals):  # pragma: no cover (compiled)
    """Mapped force W, contact normals, projector P, γ and β of one tick (5.33, 6.10, 6.93).

    Per contact group g (the pairs' group keys, sorted): W_g (`group_wrenches`); W =
    Σ W_g saturated; position normals: the constrained basis of the W_g,p stronger than
    the force floor, strongest first; P = I - N Nᵀ; Ṗ, P̈ filtered (fpos/kpos: the
    `ProjectorFilter` state); γ (6.47/6.54). Full body with γ on: the same on the
    orientation, n_o = B⁻¹ Rᵀ W_g,o, giving β = -γ(Φ_e, Φ̇_e) (6.93). Writes out (CO_*)
    and the normals (rows); returns 1.0 when a position contact is active, else 0.0
    (then the caller resets the position filter).
    """
    full = cp[0] != 0.0
    mode = int(cp[1])
    gkeys = np.unique(group)
    gidx = np.searchsorted(gkeys, group)
    ng = gkeys.shape[0]
    Wg = np.empty((ng, 6))
    group_wrenches(body, points, forces, gidx, Jw, support, A_inv, J, full, Wg)
    W = np.zeros(6)
    for g in range(ng):
        for i in range(6):
            W[i] += Wg[g, i]
    w0, w1, w2, s1 = _sat3(W[0], W[1], W[2], cp[2])
    w3, w4, w5, s2 = _sat3(W[3], W[4], W[5], cp[3])
    sat = s1 or s2
    out[0], out[1], out[2], out[3], out[4], out[5] = w0, w1, w2, w3, w4, w5
    out[6:12] = 0.0
    strength = np.empty(ng)
    for g in range(ng):
        strength[g] = Wg[g, 0] * Wg[g, 0] + Wg[g, 1] * Wg[g, 1] + Wg[g, 2] * Wg[g, 2]
    act = _active(strength, cp[4])
    # γ and β see the errors the PD sees (saturated as in `torque`), so that the projected
    # error dynamics (6.19, 6.49) are those of the saturated PD: exact while |e| <= e_max,
    # |ė| <= ė_max (and |Φ_e|, |Φ̇_e| likewise), a saturated PD (still convergent) beyond
    e = np.empty(3)
    de = np.empty(3)
    e[0], e[1], e[2], _ = _sat3(s[TS_E], s[TS_E + 1], s[TS_E + 2], cp[11])
    de[0], de[1], de[2], _ = _sat3(s[TS_DE], s[TS_DE + 1], s[TS_DE + 2], cp[12])
    nb = 0
    if act.shape[0]:
        nb = _basis(Wg, act, cp[5], normals)
        P = _projector(normals, nb)
        out[CO_P:CO_P + 9] = P.ravel()
        dP, ddP = _filter(fpos, kpos, t, P, act, gkeys, nb, cp[10])
        if mode != 0:
            g0, g1, g2 = _gamma(P, dP, ddP, e, de, cp[6], mode)
            out[6], out[7], out[8], s3 = _sat3(g0, g1, g2, cp[8])
            sat = sat or s3
    if full and mode != 0:
        phi, dphi = s[TS_PHI:TS_PHI + 3], s[TS_DPHI:TS_DPHI + 3]
        phi_fb = np.empty(3)
        dphi_fb = np.empty(3)
        phi_fb[0], phi_fb[1], phi_fb[2], _ = _sat3(phi[0], phi[1], phi[2], cp[13])
        dphi_fb[0], dphi_fb[1], dphi_fb[2], _ = _sat3(dphi[0], dphi[1], dphi[2], cp[14])
        sf, cf = math.sin(phi[0]), math.cos(phi[0])
        st, ct = math.sin(phi[1]), math.cos(phi[1])
        dmp = cp[9]
        ict = ct / max(ct * ct, dmp * dmp) if dmp > 0.0 else 1.0 / ct
        Bi = (st * ict * cf, st * ict * sf, 1.0, -sf, cf, 0.0, cf * ict, sf * ict, 0.0)
        Fo = np.empty((ng, 3))
        for g in range(ng):
            x0 = T[0, 0] * Wg[g, 3] + T[1, 0] * Wg[g, 4] + T[2, 0] * Wg[g, 5]  # Rᵀ W_o
            x1 = T[0, 1] * Wg[g, 3] + T[1, 1] * Wg[g, 4] + T[2, 1] * Wg[g, 5]
            x2 = T[0, 2] * Wg[g, 3] + T[1, 2] * Wg[g, 4] + T[2, 2] * Wg[g, 5]
            Fo[g, 0] = Bi[0] * x0 + Bi[1] * x1 + Bi[2] * x2
            Fo[g, 1] = Bi[3] * x0 + Bi[4] * x1 + Bi[5] * x2
            Fo[g, 2] = Bi[6] * x0 + Bi[7] * x1 + Bi[8] * x2
            strength[g] = Fo[g, 0] * Fo[g, 0] + Fo[g, 1] * Fo[g, 1] + Fo[g, 2] * Fo[g, 2]
        o_act = _active(strength, cp[4])
        if o_act.shape[0]:
            o_basis = np.empty((3, 3))
            o_nb = _basis(Fo, o_act, cp[5], o_basis)
            Po = _projector(o_basis, o_nb)
            dPo, ddPo = _filter(fori, kori, t, Po, o_act, gkeys, o_nb, cp[10])
            b0, b1, b2 = _gamma(Po, dPo, ddPo, phi_fb, dphi_fb, cp[7], mode)
            out[9], out[10], out[11], s4 = _sat3(-b0, -b1, -b2, cp[8])
            sat = sat or s4
        else:
            kori[0] = 0
    out[CO_SAT] = 1.0 if sat else 0.0
    out[CO_NB] = nb
    return 1.0 if act.shape[0] else 0.0


# -- robot point velocities -----------------------------------------------------------------


@numba.njit(void(_M, _V, _M, _M), **_JIT)
def body_twists(support, v, Jw, out):  # pragma: no cover (compiled)
    """Spatial twists [v_O; ω] (B, 6) of the bodies from q̇ (`repulsion.body_twists`)."""
    for b in range(support.shape[0]):
        for i in range(6):
            a = 0.0
            for j in range(v.shape[0]):
                a += support[b, j] * v[j] * Jw[i, j]
            out[b, i] = a


@numba.njit(float64(_M, _M, _M), **_JIT)
def max_point_speed(tw, a, b):  # pragma: no cover (compiled)
    """Largest speed |v_O + ω × p| of the segment end points a, b of each body [m/s]."""
    v2 = 0.0
    for s in range(min(tw.shape[0], a.shape[0])):
        w = tw[s]
        for p in (a[s], b[s]):
            vx = w[0] + w[4] * p[2] - w[5] * p[1]
            vy = w[1] + w[5] * p[0] - w[3] * p[2]
            vz = w[2] + w[3] * p[1] - w[4] * p[0]
            v2 = max(v2, vx * vx + vy * vy + vz * vz)
    return math.sqrt(v2)


# -- obstacle tracks ------------------------------------------------------------------------


@numba.njit(void(float64[:, :, :], _M, _M, _V, _I, float64, float64, float64[:, :, :], _V),
            **_JIT)
def extrapolate(T, v, w, stamp, motion, now, h_max, out, age):  # pragma: no cover
    """Poses extrapolated from their stamps to now (`tracker.ObstacleTracker.predict`).

    motion: 0 at rest, 1 moving (T + h v in the translation), 2 turning (also
    R ← Exp(h ω) R); h = clip(now - stamp, 0, h_max). Writes out (N, 4, 4) and age (N,).
    """
    for i in range(T.shape[0]):
        a = now - stamp[i]
        age[i] = a
        h = min(max(a, 0.0), h_max)
        out[i] = T[i]
        if h > 0.0 and motion[i] > 0:
            for r in range(3):
                out[i, r, 3] = T[i, r, 3] + h * v[i, r]
            if motion[i] == 2:
                E = exp3(h * w[i, 0], h * w[i, 1], h * w[i, 2])
                for r in range(3):
                    for c in range(3):
                        out[i, r, c] = (E[r, 0] * T[i, 0, c] + E[r, 1] * T[i, 1, c]
                                        + E[r, 2] * T[i, 2, c])


# -- capsule axes and capsule-capsule pairs -------------------------------------------------

# chain rows (one per joint 1..nj-1, `chain_rows`): parent, type, axis (3), idx_q, R (9,
# row-major), p (3) of the joint placement in the parent joint's frame
CH_PARENT, CH_TYPE, CH_AXIS, CH_IDX_Q, CH_R, CH_P = 0, 1, 2, 5, 6, 15
CHAIN_SIZE = 18
_REVOLUTE = {'JointModelRX': 0, 'JointModelRY': 1, 'JointModelRZ': 2,
             'JointModelRevoluteUnaligned': 3}
# capsule-capsule pair kinds of `capsule_pairs` (the second capsule is the leader's or the
# follower's own)
PAIR_SELF, PAIR_LEADER = 0, 1
PAIR_OUT_SIZE = 11     # hit row: active pair index, d, c_i (3), c_j (3), n (3)


def chain_rows(model) -> np.ndarray | None:
    """The kinematic chain of a Pinocchio model for `capsule_axes`, or None if unsupported.

    Supported: every joint revolute (RX, RY, RZ or unaligned) with one configuration
    variable; any tree (parents precede children, as in Pinocchio).
    """
    rows = np.zeros((model.njoints - 1, CHAIN_SIZE))
    for i in range(1, model.njoints):
        jm = model.joints[i]
        typ = _REVOLUTE.get(jm.shortname())
        if typ is None or jm.nq != 1:
            return None
        row = rows[i - 1]
        row[CH_PARENT], row[CH_TYPE], row[CH_IDX_Q] = model.parents[i], typ, jm.idx_q
        if typ == 3:
            row[CH_AXIS:CH_AXIS + 3] = jm.extract().axis
        else:
            row[CH_AXIS + typ] = 1.0
        pl = model.jointPlacements[i]
        row[CH_R:CH_R + 9] = np.asarray(pl.rotation).ravel()
        row[CH_P:CH_P + 3] = pl.translation
    return rows


@numba.njit(void(_V, _M, _M, _M, _M), **_JIT)
def capsule_axes(q, chain, caps, a, b):  # pragma: no cover (compiled)
    """Capsule axis end points a, b (S, 3) in the world from q (forward kinematics).

    chain: `chain_rows`; caps (S, 7): parent joint, end a (3), end b (3) in that joint's
    frame. Pinocchio's formulas (liMi = jointPlacement * M_joint(q), oMi = oMi[parent] liMi,
    the unaligned joint's rotation by Rodrigues' formula), so the placements agree with
    `pin.forwardKinematics` to round-off.
    """
    nj = chain.shape[0] + 1
    R = np.empty((nj, 3, 3))
    p = np.empty((nj, 3))
    R[0] = 0.0
    for i in range(3):
        R[0, i, i] = 1.0
        p[0, i] = 0.0
    J = np.empty((3, 3))
    L = np.empty((3, 3))
    for i in range(1, nj):
        row = chain[i - 1]
        par = int(row[CH_PARENT])
        typ = int(row[CH_TYPE])
        x = q[int(row[CH_IDX_Q])]
        sa, ca = math.sin(x), math.cos(x)
        if typ == 3:
            ux, uy, uz = row[CH_AXIS], row[CH_AXIS + 1], row[CH_AXIS + 2]
            c1 = 1.0 - ca
            J[0, 0] = c1 * ux * ux + ca
            J[1, 1] = c1 * uy * uy + ca
            J[2, 2] = c1 * uz * uz + ca
            J[0, 1] = c1 * ux * uy - uz * sa
            J[1, 0] = c1 * ux * uy + uz * sa
            J[0, 2] = c1 * ux * uz + uy * sa
            J[2, 0] = c1 * ux * uz - uy * sa
            J[1, 2] = c1 * uy * uz - ux * sa
            J[2, 1] = c1 * uy * uz + ux * sa
        else:
            J[:, :] = 0.0
            u, v, w = (typ + 1) % 3, (typ + 2) % 3, typ
            J[w, w] = 1.0
            J[u, u] = ca
            J[v, v] = ca
            J[u, v] = -sa
            J[v, u] = sa
        for r in range(3):  # liMi rotation = R_placement J
            for c in range(3):
                L[r, c] = (row[CH_R + 3 * r] * J[0, c] + row[CH_R + 3 * r + 1] * J[1, c]
                           + row[CH_R + 3 * r + 2] * J[2, c])
        Rp = R[par]
        for r in range(3):
            for c in range(3):
                R[i, r, c] = Rp[r, 0] * L[0, c] + Rp[r, 1] * L[1, c] + Rp[r, 2] * L[2, c]
            p[i, r] = p[par, r] + (Rp[r, 0] * row[CH_P] + Rp[r, 1] * row[CH_P + 1]
                                   + Rp[r, 2] * row[CH_P + 2])
    for s in range(caps.shape[0]):
        j = int(caps[s, 0])
        Rj, c = R[j], caps[s]
        for r in range(3):
            a[s, r] = Rj[r, 0] * c[1] + Rj[r, 1] * c[2] + Rj[r, 2] * c[3] + p[j, r]
            b[s, r] = Rj[r, 0] * c[4] + Rj[r, 1] * c[5] + Rj[r, 2] * c[6] + p[j, r]


@numba.njit(**_JIT)
def _clamp01(x: float) -> float:  # pragma: no cover (compiled)
    return 0.0 if x < 0.0 else (1.0 if x > 1.0 else x)


@numba.njit(**_JIT)
def segment_closest(p1, q1, p2, q2):  # pragma: no cover (compiled)
    """Parameters (s, t) of the closest points p1 + s (q1 - p1), p2 + t (q2 - p2).

    The closed form of two segments (Ericson, Real-Time Collision Detection 5.1.9):
    unique unless the segments are parallel (then one pair of the closest set).
    """
    eps = 1e-24
    d1x, d1y, d1z = q1[0] - p1[0], q1[1] - p1[1], q1[2] - p1[2]
    d2x, d2y, d2z = q2[0] - p2[0], q2[1] - p2[1], q2[2] - p2[2]
    rx, ry, rz = p1[0] - p2[0], p1[1] - p2[1], p1[2] - p2[2]
    a = d1x * d1x + d1y * d1y + d1z * d1z
    e = d2x * d2x + d2y * d2y + d2z * d2z
    f = d2x * rx + d2y * ry + d2z * rz
    if a <= eps and e <= eps:
        return 0.0, 0.0
    if a <= eps:
        return 0.0, _clamp01(f / e)
    c = d1x * rx + d1y * ry + d1z * rz
    if e <= eps:
        return _clamp01(-c / a), 0.0
    bb = d1x * d2x + d1y * d2y + d1z * d2z
    den = a * e - bb * bb
    s = _clamp01((bb * f - c * e) / den) if den > 1e-15 * a * e else 0.0
    t = (bb * s + f) / e
    if t < 0.0:
        return _clamp01(-c / a), 0.0
    if t > 1.0:
        return _clamp01((bb - c) / a), 1.0
    return s, t


@numba.njit(UniTuple(float64, 2)(_M, _M, _M, _M, _V, _V, int64[:, :], _V, _M), **_JIT)
def capsule_pairs(fa, fb, la, lb, fr, lr, pairs, rho, out):  # pragma: no cover (compiled)
    """Follower capsule i against leader (or follower) capsule j, closed form, per pair.

    pairs (P, 3): kind (PAIR_SELF / PAIR_LEADER), i, j; rho (P,): range. Clearance
    d = |c_i - c_j| - r_i - r_j with c_i, c_j the closest points of the two axes
    (`segment_closest`), normal n = (c_i - c_j) / |c_i - c_j| (from j to i; axes that
    cross: the unit common perpendicular of the axes, else any unit vector). Writes the
    pairs with d <= rho into out rows (PAIR_OUT_SIZE: pair index, d, c_i, c_j, n); returns
    (number of such rows, smallest d over all pairs).
    """
    min_d = math.inf
    nh = 0
    for k in range(pairs.shape[0]):
        i, j = pairs[k, 1], pairs[k, 2]
        if pairs[k, 0] == PAIR_LEADER:
            p2, q2, rj = la[j], lb[j], lr[j]
        else:
            p2, q2, rj = fa[j], fb[j], fr[j]
        p1, q1 = fa[i], fb[i]
        s, t = segment_closest(p1, q1, p2, q2)
        c1x = p1[0] + s * (q1[0] - p1[0])
        c1y = p1[1] + s * (q1[1] - p1[1])
        c1z = p1[2] + s * (q1[2] - p1[2])
        c2x = p2[0] + t * (q2[0] - p2[0])
        c2y = p2[1] + t * (q2[1] - p2[1])
        c2z = p2[2] + t * (q2[2] - p2[2])
        wx, wy, wz = c1x - c2x, c1y - c2y, c1z - c2z
        wn = math.sqrt(wx * wx + wy * wy + wz * wz)
        d = wn - fr[i] - rj
        if d < min_d:
            min_d = d
        if d > rho[k]:
            continue
        if wn > 1e-12:
            nx, ny, nz = wx / wn, wy / wn, wz / wn
        else:
            ux, uy, uz = q1[0] - p1[0], q1[1] - p1[1], q1[2] - p1[2]
            vx, vy, vz = q2[0] - p2[0], q2[1] - p2[1], q2[2] - p2[2]
            nx, ny, nz = uy * vz - uz * vy, uz * vx - ux * vz, ux * vy - uy * vx
            m = math.sqrt(nx * nx + ny * ny + nz * nz)
            if m > 1e-12:
                nx, ny, nz = nx / m, ny / m, nz / m
            else:
                nx, ny, nz = 0.0, 0.0, 1.0
        o = out[nh]
        o[0], o[1] = k, d
        o[2], o[3], o[4] = c1x, c1y, c1z
        o[5], o[6], o[7] = c2x, c2y, c2z
        o[8], o[9], o[10] = nx, ny, nz
        nh += 1
    return float(nh), min_d


_LEADER_PAIRS_SIG = UniTuple(float64, 2)(_V, _M, _M, _M, _M, _M, _M, _V, _V, int64[:, :], _V,
                                         _M)


@numba.njit(_LEADER_PAIRS_SIG, **_JIT)
def leader_capsule_pairs(lq, chain, local, la, lb, fa, fb, fr, lr, pairs, rho,
                         out):  # pragma: no cover (compiled)
    """`capsule_axes` of the leader at lq into la, lb, then `capsule_pairs`: one call."""
    capsule_axes(lq, chain, local, la, lb)
    return capsule_pairs(fa, fb, la, lb, fr, lr, pairs, rho, out)


@numba.njit(void(_M, _M, _M, _V, float64, float64, float64, float64, _V), **_JIT)
def ttc_ranges(tw, a, b, v_obs, rho0, reach_max, guard, ttc0, out):  # pragma: no cover
    """Influence distance per obstacle (`controller.FollowerController._ranges`).

    v_obs (N,): the bound on an obstacle's surface point speed, negative for a distance-
    field obstacle (range rho0); a TTC obstacle's range is min(reach_max, max(guard,
    ttc0 (v_robot + v_obs))) with v_robot = `max_point_speed` (tw, a, b).
    """
    v_rob = max_point_speed(tw, a, b)
    for i in range(v_obs.shape[0]):
        if v_obs[i] < 0.0:
            out[i] = rho0
        else:
            out[i] = min(reach_max, max(guard, ttc0 * (v_rob + v_obs[i])))


def range_parameters(cfg) -> np.ndarray:
    """The `ttc_ranges` constants of a ControllerConfig for `twists_ttc_ranges`."""
    return np.array([cfg.rho0_m, cfg.ttc_influence_m, cfg.ttc_guard_rho0_m, cfg.ttc0_s],
                    dtype=float)


@numba.njit(void(_M, _V, _M, _M, _M, _V, _V, _M, _V), **_JIT)
def twists_ttc_ranges(support, v, Jw, a, b, v_obs, rp, tw, out):  # pragma: no cover
    """`body_twists` into tw (B, 6), then `ttc_ranges` from them into out: one call.

    rp: `range_parameters`.
    """
    body_twists(support, v, Jw, tw)
    ttc_ranges(tw, a, b, v_obs, rp[0], rp[1], rp[2], rp[3], out)


# -- repulsion pairs -------------------------------------------------------------------------

# contact group keys besides obstacle ids (ids are >= 0)
GROUP_LEADER, GROUP_SELF = -1, -2
# field parameters fp: see `field_parameters`
FP_RHO0, FP_ETA, FP_FMAX, FP_TTC0, FP_ETA_TTC, FP_GUARD, FP_SELF_RHO0, FP_SELF_ETA, \
    FP_LEADER_TTC = range(9)


def field_parameters(cfg) -> np.ndarray:
    """The ControllerConfig numbers of the repulsion fields, packed (FP_* offsets)."""
    return np.array([cfg.rho0_m, cfg.eta_distance_m4ps2, cfg.repulsion_max_mps2, cfg.ttc0_s,
                     cfg.eta_ttc_m_s, cfg.ttc_guard_rho0_m, cfg.self_rho0_m,
                     cfg.self_eta_m4ps2, 1.0 if cfg.leader_field == 'ttc' else 0.0],
                    dtype=float)


@numba.njit(**_JIT)
def _pair_force(mag, n, k, b, p, body, pts, frc, grp, g, sign):  # pragma: no cover
    """Row k of the pair arrays: body b, point p, force sign * mag * n, group g."""
    body[k] = b
    grp[k] = g
    for i in range(3):
        pts[k, i] = p[i]
        frc[k, i] = mag * n[i] if sign > 0.0 else -(mag * n[i])


# near rows (the distance backends' `tick_packed`): distance, point on the axis (3),
# point on the obstacle (3), normal (3), velocity of the obstacle's point (3)
NEAR_D, NEAR_P, NEAR_N, NEAR_V = OUT_D, OUT_P_ROBOT, OUT_NORMAL, OUT_VELOCITY


@numba.njit(int64(_M, int64[:, :], _I, _I, _M, _V, _I, _I, _M, _M, _I), **_JIT)
def obstacle_forces(near, index, ttc, gid, tw, fp, seen, body, pts, frc,
                    grp):  # pragma: no cover
    """Repulsions of the obstacle pairs within range (the distance backend's near rows).

    Pair k: near[k] (NEAR_* columns: clearance, point on the axis, unit normal from the
    obstacle, velocity of the obstacle's surface point), index[k] (segment, obstacle);
    pairs of a segment s with seen[s] == 0 are skipped (the 'end_effector' mode: only the
    tool body's capsules see the obstacles).
    F = f n with f the distance field (5.1) or, for an obstacle with ttc[obs] set, the TTC
    field (5.3-5.4, with the distance guard) of ḋ = n·(v_robot - v_obstacle), v_robot from
    the body twists tw (B, 6) (`body_twists`; read only for TTC pairs). Writes the pairs
    with f > 0, in order, into body, pts, frc, grp (group = gid[obs]); returns their number.
    """
    n = 0
    for k in range(near.shape[0]):
        row = near[k]
        s, j = index[k, 0], index[k, 1]
        if seen[s] == 0:
            continue
        nk = row[NEAR_N:NEAR_N + 3]
        p = row[NEAR_P:NEAR_P + 3]
        if ttc[j]:
            vr = _point_velocity(tw[s], p)
            vo = row[NEAR_V:NEAR_V + 3]
            d_dot = (nk[0] * (vr[0] - vo[0]) + nk[1] * (vr[1] - vo[1])
                     + nk[2] * (vr[2] - vo[2]))
            mag = _ttc_field(row[NEAR_D], d_dot, fp[FP_TTC0], fp[FP_ETA_TTC], fp[FP_FMAX],
                             fp[FP_GUARD], fp[FP_ETA])
        else:
            mag = _field(row[NEAR_D], fp[FP_RHO0], fp[FP_ETA], fp[FP_FMAX])
        if mag > 0.0:
            _pair_force(mag, nk, n, s, p, body, pts, frc, grp, gid[j], 1.0)
            n += 1
    return n


@numba.njit(int64(_M, int64[:, :], _M, _M, _V, int64, _I, _M, _M, _I), **_JIT)
def arm_forces(hits, pairs, tw, ltw, fp, start, body, pts, frc, grp):  # pragma: no cover
    """Repulsions of the leader and self pairs within range (`capsule_pairs` hit rows).

    A self pair (i, j): the self distance field (5.1) on both capsules, +F at c_i, -F at
    c_j (group GROUP_SELF); a leader pair: F at c_i (group GROUP_LEADER), the distance
    field or (fp[FP_LEADER_TTC]) the TTC field of ḋ = n·(v_i - v_j), v_i from the body
    twists tw, v_j from the leader's body twists ltw (L, 6) (zero when ltw is empty).
    Writes from row start on, in hit order; returns the row after the last one written.
    """
    n = start
    leader_ttc = fp[FP_LEADER_TTC] != 0.0
    for h in range(hits.shape[0]):
        row = hits[h]
        k = int(row[0])
        i, j = pairs[k, 1], pairs[k, 2]
        d = row[1]
        nrm = row[8:11]
        if pairs[k, 0] == PAIR_SELF:
            mag = _field(d, fp[FP_SELF_RHO0], fp[FP_SELF_ETA], fp[FP_FMAX])
            if mag > 0.0:
                _pair_force(mag, nrm, n, i, row[2:5], body, pts, frc, grp, GROUP_SELF, 1.0)
                _pair_force(mag, nrm, n + 1, j, row[5:8], body, pts, frc, grp, GROUP_SELF,
                            -1.0)
                n += 2
            continue
        if leader_ttc:
            vr = _point_velocity(tw[i], row[2:5])
            if ltw.shape[0]:
                vo = _point_velocity(ltw[j], row[5:8])
            else:
                vo = (0.0, 0.0, 0.0)
            d_dot = (nrm[0] * (vr[0] - vo[0]) + nrm[1] * (vr[1] - vo[1])
                     + nrm[2] * (vr[2] - vo[2]))
            mag = _ttc_field(d, d_dot, fp[FP_TTC0], fp[FP_ETA_TTC], fp[FP_FMAX],
                             fp[FP_GUARD], fp[FP_ETA])
        else:
            mag = _field(d, fp[FP_RHO0], fp[FP_ETA], fp[FP_FMAX])
        if mag > 0.0:
            _pair_force(mag, nrm, n, i, row[2:5], body, pts, frc, grp, GROUP_LEADER, 1.0)
            n += 1
    return n


@numba.njit(**_JIT)
def _add_point_row(row, Jw, support, b, p, nrm, sign):  # pragma: no cover (compiled)
    """row[:nv] += sign J_pᵀ n for the point p of capsule body b (J_pᵀ n = J_worldᵀ [n; p × n])."""
    wr = (nrm[0], nrm[1], nrm[2], p[1] * nrm[2] - p[2] * nrm[1],
          p[2] * nrm[0] - p[0] * nrm[2], p[0] * nrm[1] - p[1] * nrm[0])
    for j in range(Jw.shape[1]):
        if support[b, j] != 0.0:
            a = 0.0
            for i in range(6):
                a += wr[i] * Jw[i, j]
            row[j] += sign * a * support[b, j]


@numba.njit(boolean(_M, int64[:, :], int64), **_JIT)
def any_leader_hit(hits, pairs, n):  # pragma: no cover (compiled)
    """Whether one of the first n hit rows is a leader pair (its twists are then needed)."""
    for h in range(n):
        if pairs[int(hits[h, 0]), 0] == PAIR_LEADER:
            return True
    return False


# a joint that moves a pair's point along its normal by less than this per radian is no way
# out of it: asked to help an unsatisfiable row a little, the wrist (whose lever on a forearm
# point is a few cm) went to its acceleration limits and the tool flipped
GUARD_MIN_LEVER_M = 0.05


@numba.njit(**_JIT)
def _drop_short_levers(row, nv):  # pragma: no cover (compiled)
    """Zero the row's coefficients |a_j| < GUARD_MIN_LEVER_M (after ḋ was taken from all)."""
    for j in range(nv):
        if abs(row[j]) < GUARD_MIN_LEVER_M:
            row[j] = 0.0


@numba.njit(int64(_M, int64[:, :], _I, _M, int64[:, :], _M, _M, _M, _V, _V, _M), **_JIT)
def guard_rows(near, index, seen, hits, pairs, ltw, Jw, support, v, sp,
               rows):  # pragma: no cover (compiled)
    """The rows a·q̈ >= b of the clearance guard (`joint_limits.clearance_guard`).

    One per pair within range: the obstacle pairs of the near rows (of the capsules that see
    obstacles, as `obstacle_forces`), then the leader and self hit rows (as `arm_forces`).
    a = J_pᵀ n (a self pair: J_piᵀ n - J_pjᵀ n), so ḋ = a·q̇ - n·v_other (the obstacle's
    surface point, the leader's capsule point from ltw, zero when ltw is empty) and
    b = `joint_limits.guard_bound`(d, ḋ). Writes rows[:m] (m, nv + 1); returns m (0 with the
    guard off).
    """
    if sp[SP_GUARD_ON] == 0.0:
        return 0
    nv = Jw.shape[1]
    m = 0
    for k in range(near.shape[0]):
        row = near[k]
        s = index[k, 0]
        if seen[s] == 0:
            continue
        out = rows[m]
        out[:] = 0.0
        nk = row[NEAR_N:NEAR_N + 3]
        _add_point_row(out, Jw, support, s, row[NEAR_P:NEAR_P + 3], nk, 1.0)
        d_dot = -(nk[0] * row[NEAR_V] + nk[1] * row[NEAR_V + 1] + nk[2] * row[NEAR_V + 2])
        for j in range(nv):
            d_dot += out[j] * v[j]
        out[nv] = guard_bound(row[NEAR_D], d_dot, sp)
        _drop_short_levers(out, nv)
        m += 1
    for h in range(hits.shape[0]):
        row = hits[h]
        k = int(row[0])
        i, j = pairs[k, 1], pairs[k, 2]
        nrm = row[8:11]
        out = rows[m]
        out[:] = 0.0
        _add_point_row(out, Jw, support, i, row[2:5], nrm, 1.0)
        d_dot = 0.0
        if pairs[k, 0] == PAIR_SELF:
            _add_point_row(out, Jw, support, j, row[5:8], nrm, -1.0)
        elif ltw.shape[0]:
            vo = _point_velocity(ltw[j], row[5:8])
            d_dot = -(nrm[0] * vo[0] + nrm[1] * vo[1] + nrm[2] * vo[2])
        for c in range(nv):
            d_dot += out[c] * v[c]
        out[nv] = guard_bound(row[1], d_dot, sp)
        _drop_short_levers(out, nv)
        m += 1
    return m


# -- one control tick in two kernels ------------------------------------------------------

_T3 = float64[:, :, :]
_GEOMETRY_SIG = UniTuple(float64, 2)(
    _M, _M, _V, _M, _M, float64, float64, _M, _V,        # task_terms
    _V, _M, _M, boolean, _M, _M,                         # capsule_axes
    _T3, _M, _M, _V, _I, float64, float64, _T3, _V,      # extrapolate
    _M, _M, _V, _V, _M, _V,                              # twists_ttc_ranges
    _V, boolean, _M, _M, _M, _M, _V, _V, int64[:, :], _V, _M)   # (leader_)capsule_pairs


@numba.njit(_GEOMETRY_SIG, **_JIT)
def step_geometry(J, Jdot, v, T, des, lam2, damping, A_inv, s,
                  q, chain, local, fk, a, b,
                  obs_T, obs_v, obs_w, stamp, motion, now, h_max, poses, age,
                  support, Jw, v_obs, rp, tw, rng,
                  lq, leader_fk, lchain, llocal, la, lb, fr, lr, pairs, rho,
                  hits):  # pragma: no cover (compiled)
    """The avoidance tick up to the obstacle distances, in one call.

    `task_terms`; the capsule axes a, b (`capsule_axes` at q if fk, else given); the track
    poses at now (`extrapolate`); the body twists tw and the obstacle ranges rng
    (`twists_ttc_ranges`, v_obs < 0 for a distance-field obstacle: range rp[0]); the
    leader and self pairs (`leader_capsule_pairs` if leader_fk, else `capsule_pairs` on
    the given leader axes la, lb). Returns what the pairs kernel returns.
    """
    task_terms(J, Jdot, v, T, des, lam2, damping, A_inv, s)
    if fk:
        capsule_axes(q, chain, local, a, b)
    extrapolate(obs_T, obs_v, obs_w, stamp, motion, now, h_max, poses, age)
    twists_ttc_ranges(support, v, Jw, a, b, v_obs, rp, tw, rng)
    if leader_fk:
        return leader_capsule_pairs(lq, lchain, llocal, la, lb, a, b, fr, lr, pairs, rho, hits)
    return capsule_pairs(a, b, la, lb, fr, lr, pairs, rho, hits)


_FORCES_SIG = float64(
    _M, int64[:, :], _I, _I, _M, _I, _M, int64[:, :], _M, _V, _I, _M, _M, _I,   # forces
    _M, _M, _M, _M, _M, _V, _V, _V, _I, _V, _I, float64, _V, _M,         # contacts
    _M, _M, _M, _V, _V, _V, _M, _V, _V, _M, _V)                            # torque


@numba.njit(_FORCES_SIG, **_JIT)
def step_forces(near, index, ttc, gid, tw, seen, hits, pairs, ltw, fp, body, pts, frc, grp,
                Jw, support, A_inv, J, T, s, cp, fpos, kpos, fori, kori, t, cout, normals,
                des, sync, M, nle, q, v, lim, prm, sp, grows, out):  # pragma: no cover
    """The avoidance tick from the pairs within range to the torques, in one call.

    `obstacle_forces` of the near rows, then `arm_forces` of the hit rows (into body,
    pts, frc, grp); with any pair, `contacts` (cout, normals; a position filter without
    an active contact is reset), without, both filters are reset, cout gets W = γ = β = 0,
    no saturation and no normal; the clearance guard's rows of the pairs (`guard_rows`, into
    grows); then `torque` (the free projector of cout when a position contact is active).
    Returns 1.0 with an active position contact, else 0.0.
    """
    n = obstacle_forces(near, index, ttc, gid, tw, fp, seen, body, pts, frc, grp)
    n = arm_forces(hits, pairs, tw, ltw, fp, n, body, pts, frc, grp)
    active = 0.0
    if n:
        active = contacts(body[:n], pts[:n], frc[:n], grp[:n], Jw, support, A_inv, J, T, s,
                          cp, fpos, kpos, fori, kori, t, cout, normals)
        if active == 0.0:
            kpos[0] = 0
    else:
        kpos[0] = 0
        kori[0] = 0
        cout[:CO_P] = 0.0
    P = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            P[i, j] = cout[CO_P + 3 * i + j]
    ng = guard_rows(near, index, seen, hits, pairs, ltw, Jw, support, v, sp, grows)
    torque(J, A_inv, s, des, sync, T, M, nle, q, v, cout[:CO_SAT], P, lim, prm, active != 0.0,
           sp, grows[:ng], out)
    return active
