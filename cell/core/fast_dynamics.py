"""Compiled (numba) kernels for the per-tick arithmetic of the simulation.

On the 2 shared cores every numpy call on a 6-vector costs about 1-5 µs, so the glue
around the C++ calls of Pinocchio dominated the simulated tick. These kernels fuse that
glue into one call each; the physics stays in the callers' modules and is unchanged:

* RK4 of `cell.core.dynamics` (its module docstring): the joint torque of one stage,
  τ = τ_m + τ_f(q̇) + τ_s(q, q̇), with the stage state x + h k, and the RK4 combination
  x + dt/6 (k1 + k4 + 2 (k2 + k3)), with `pin.aba` called between the kernels. Same
  operations in the same order as the numpy version, so the results are bitwise equal
  (test_fast_dynamics.py). Since the step runs in C++ (`cell/core/_pin_dynamics.cpp`,
  which repeats this arithmetic), these kernels are the reference path
  (`RigidBodyDynamics(..., _reference=True)`) the C++ step is tested against.
* The analytic obstacle motions of `cell.core.obstacles` (Linear, Circular, CableSwing,
  Falling; Static is constant and cached by the caller): pose, twist and acceleration of
  every moving obstacle of a World at t in one call (`motion_states`).
* The leader's task-space control law (leader_sim/core/leader.py module docstring): the
  DLS solve y = (J Jᵀ + λ I)⁻¹ (U − J̇q̇) by a Cholesky factorisation and τ = M q̈ + h.
* The leader paths' former profile kernels: sums of sinusoids, the warped-time
  derivatives, and the scalar parts of the orientation chain R = C_0 Exp(a_1 θ_1) C_1 ...
  (`chain_angles`, `chain_rates`). The paths now evaluate in one call of
  `leader_sim.core.fast_paths`; these stay as the reference its tests compare with
  (test_paths.py, test_fast_dynamics.py).

Parameter layout of the dynamics kernels, one (8, n) float array P:
rows 0 −b, 1 τ_c, 2 q_min, 3 q_max, 4 k_stop, 5 c_stop, 6 effort limit,
7 [1/v_s, coulomb on, saturate on, 0 ...]. One step writes its results into a fresh (7, n)
array (rows τ_m, τ_f, τ_s, q, q̇, q, q̇): cheaper than returning arrays from a kernel.

Chain table of `chain_angles`, one row per axis-angle factor: column 0 the angle offset, 1
the number m of sine terms, 2-4 the unit axis, then m triples (amplitude, ω, phase) from
column CHAIN_TERMS (θ = offset + Σ A sin(ω τ + φ), paths.ScalarSines).

Motion table of `motion_states`, one row of `obstacles.MOTION_COLS` floats per moving
obstacle: column 0
the kind (MOTION_LINEAR ...), columns 1-9 the constant rotation R0 (row major), then the
kind's parameters (see `motion_row` in cell.core.obstacles).
"""

from __future__ import annotations

import math

from cell.core import numba_cache  # noqa: F401 (first: drops stale kernel caches)
import numba
import numpy as np

from cell.core.fast_blas import rodrigues
# the motion table's kinds (column 0), as `motion_row` writes them
from cell.core.obstacles import MOTION_CABLE_SWING, MOTION_CIRCULAR, MOTION_LINEAR

# First sine-term column of the rotation-chain table.
CHAIN_TERMS = 5
# Columns of one state row of `motion_states`: p (3), R (9, row major), v, ω, a, α (3 each),
# then the 4x4 pose (16, row major).
STATE_COLS = 40


# -- rigid-body dynamics (cell.core.dynamics) ------------------------------------------------


@numba.njit(cache=True, inline='always')
def _friction_i(P, i, vi, coulomb, inv_vs):  # pragma: no cover (compiled)
    """τ_f of joint i: viscous, minus the tanh-smoothed Coulomb term when enabled."""
    tf = P[0, i] * vi
    if coulomb:
        tf -= P[1, i] * math.tanh(vi * inv_vs)
    return tf


@numba.njit(cache=True, inline='always')
def _stop_i(P, i, x, vi):  # pragma: no cover (compiled)
    """τ_s of joint i: the spring-damper of a joint-limit stop (pushing only), else 0."""
    if x > P[3, i]:
        f = P[4, i] * (x - P[3, i]) + P[5, i] * vi
        if f > 0.0:
            return -f
    elif x < P[2, i]:
        f = P[4, i] * (P[2, i] - x) - P[5, i] * vi
        if f > 0.0:
            return f
    return 0.0


@numba.njit(cache=True)
def _torque(q, v, tau_m, P, out):  # pragma: no cover (compiled)
    """Write τ_m + τ_f(v) + τ_s(q, v) into out.

    The operation order of ``tau_m + RigidBodyDynamics.friction_torque(v)``, then its
    ``_add_stop``.
    """
    coulomb = P[7, 1] > 0.0
    inv_vs = P[7, 0]
    for i in range(q.shape[0]):
        out[i] = (tau_m[i] + _friction_i(P, i, v[i], coulomb, inv_vs)) + _stop_i(P, i, q[i], v[i])


@numba.njit(cache=True)
def begin_step(tau_cmd, q, v, P, buf, sat, total):  # pragma: no cover (compiled)
    """Saturate the command and evaluate the torques at the start of a step.

    Writes buf[0] = τ_m (clipped at ±P[6] when P[7, 2] > 0, else τ_cmd), sat = clipped
    mask, buf[1] = τ_f(v), buf[2] = τ_s(q, v), total = τ_m + τ_f + τ_s.

    Returns:
        False if τ_cmd is not finite (then nothing else is meaningful).
    """
    n = q.shape[0]
    s = 0.0
    for i in range(n):
        s += tau_cmd[i] * tau_cmd[i]
    if not math.isfinite(s):
        return False
    clip = P[7, 2] > 0.0
    coulomb = P[7, 1] > 0.0
    inv_vs = P[7, 0]
    for i in range(n):
        x = tau_cmd[i]
        y = min(max(x, -P[6, i]), P[6, i]) if clip else x
        buf[0, i] = y
        sat[i] = y != x
        tf = _friction_i(P, i, v[i], coulomb, inv_vs)
        buf[1, i] = tf
        ts = _stop_i(P, i, q[i], v[i])
        buf[2, i] = ts
        total[i] = (y + tf) + ts
    return True


@numba.njit(cache=True)
def rk4_stage(q, v, kq, kv, h, tau_m, P, out):  # pragma: no cover (compiled)
    """Stage state and torque: out[0] = q + h kq, out[1] = v + h kv, out[2] = τ there.

    Args:
        q: joint positions at the start of the step [rad].
        v: joint velocities at the start of the step [rad/s].
        kq: the previous stage's q̇ [rad/s].
        kv: the previous stage's q̈ [rad/s^2].
        h: stage step [s] (dt / 2 or dt).
        tau_m: motor torque held over the step [N m].
        P: (8, n) parameters (module docstring).
        out: (3, n) work array, overwritten.
    """
    n = q.shape[0]
    for i in range(n):
        out[0, i] = q[i] + h * kq[i]
        out[1, i] = v[i] + h * kv[i]
    _torque(out[0], out[1], tau_m, P, out[2])


@numba.njit(cache=True)
def rk4_combine(q, v, dt, a1, v2, a2, v3, a3, v4, a4, buf):  # pragma: no cover (compiled)
    """Write the RK4 combination x + dt/6 (k1 + k4 + 2 (k2 + k3)), k_i = (v_i, a_i), to buf.

    buf[3], buf[5] = q_new (twice: state and a copy to hand out), buf[4], buf[6] = v_new.

    Returns:
        True if q_new and v_new are finite.
    """
    n = q.shape[0]
    c = dt / 6.0
    sq = 0.0
    sv = 0.0
    for i in range(n):
        x = q[i] + c * ((v[i] + v4[i]) + 2.0 * (v2[i] + v3[i]))
        y = v[i] + c * ((a1[i] + a4[i]) + 2.0 * (a2[i] + a3[i]))
        buf[3, i] = x
        buf[5, i] = x
        buf[4, i] = y
        buf[6, i] = y
        sq += x * x
        sv += y * y
    return math.isfinite(sq) and math.isfinite(sv)


@numba.njit(cache=True)
def saturate(tau, effort):  # pragma: no cover (compiled)
    """(clip(τ, −e, e), clipped mask, τ finite) of a torque command."""
    n = tau.shape[0]
    out = np.empty(n)
    sat = np.zeros(n, dtype=np.bool_)
    s = 0.0
    for i in range(n):
        x = tau[i]
        s += x * x
        y = min(max(x, -effort[i]), effort[i])
        out[i] = y
        sat[i] = y != x
    return out, sat, math.isfinite(s)


# -- obstacle motions (cell.core.obstacles) --------------------------------------------------


@numba.njit(cache=True)
def _rot_mul(r, b, out, o):  # pragma: no cover (compiled)
    """out[o:o+9] = r (3x3 row-major tuple-like array) @ b (3x3 array, row major, flat)."""
    for i in range(3):
        for j in range(3):
            out[o + 3 * i + j] = (r[3 * i] * b[j] + r[3 * i + 1] * b[3 + j]
                                  + r[3 * i + 2] * b[6 + j])


@numba.njit(cache=True)
def _axis_angle(x, y, z, ang, out):  # pragma: no cover (compiled)
    """Rodrigues rotation about the unit axis (x, y, z), row major into out[0:9]."""
    r = rodrigues(x, y, z, ang)
    for k in range(9):
        out[k] = r[k]


@numba.njit(cache=True)
def motion_states(table, t):  # pragma: no cover (compiled)
    """States of the motions of `table` at t [s]: (m, STATE_COLS) rows p, R, v, ω, a, α, T.

    Each row repeats the arithmetic of the motion's Python `state` (cell.core.obstacles)
    in the same order, so both give the same numbers.
    """
    m = table.shape[0]
    out = np.zeros((m, STATE_COLS))
    tmp = np.empty(9)
    tmp2 = np.empty(9)
    for j in range(m):
        row = table[j]
        o = out[j]
        kind = row[0]
        r0 = row[1:10]
        if kind == MOTION_LINEAR:
            # start 10-12, velocity 13-15, period 16 (<= 0: none)
            period = row[16]
            if period <= 0.0:
                tau = t
                sign = 1.0
            else:
                tau = t % period
                half = 0.5 * period
                if tau < half:
                    sign = 1.0
                else:
                    tau = period - tau
                    sign = -1.0
            for i in range(3):
                o[i] = row[10 + i] + row[13 + i] * tau
                o[12 + i] = sign * row[13 + i]
            for i in range(9):
                o[3 + i] = r0[i]
        elif kind == MOTION_CIRCULAR:
            # centre 10-12, e1 13-15, e2 16-18, normal 19-21, radius 22, rate 23,
            # phase 24, co_rotate 25
            w = row[23]
            th = row[24] + w * t
            c = math.cos(th)
            s = math.sin(th)
            rho = row[22]
            for i in range(3):
                e1 = row[13 + i]
                e2 = row[16 + i]
                u = c * e1 + s * e2
                o[i] = row[10 + i] + rho * u
                o[12 + i] = rho * w * (c * e2 - s * e1)
                o[18 + i] = -rho * w * w * u
            if row[25] > 0.0:
                _axis_angle(row[19], row[20], row[21], w * t, tmp)
                _rot_mul(tmp, r0, o, 3)
                for i in range(3):
                    o[15 + i] = w * row[19 + i]
            else:
                for i in range(9):
                    o[3 + i] = r0[i]
        elif kind == MOTION_CABLE_SWING:
            # pivot 10-12, length 13, amplitude 14, omega 15, direction 16-17, spin 18,
            # phase 19
            w = row[15]
            arg = w * t + row[19]
            amp = row[14]
            th = amp * math.sin(arg)
            thd = amp * w * math.cos(arg)
            thdd = -w * w * th
            h0 = row[17]
            h1 = -row[16]
            h2 = 0.0
            _axis_angle(h0, h1, h2, th, tmp)
            spin = row[18]
            phi = spin * t
            cz = math.cos(phi)
            sz = math.sin(phi)
            # R_swing @ Rot(z, phi), then @ R0
            for i in range(3):
                a0 = tmp[3 * i]
                a1 = tmp[3 * i + 1]
                a2 = tmp[3 * i + 2]
                tmp2[3 * i] = a0 * cz + a1 * sz + a2 * 0.0
                tmp2[3 * i + 1] = a0 * -sz + a1 * cz + a2 * 0.0
                tmp2[3 * i + 2] = a0 * 0.0 + a1 * 0.0 + a2 * 1.0
            _rot_mul(tmp2, r0, o, 3)
            ax0 = tmp[2]
            ax1 = tmp[5]
            ax2 = tmp[8]
            L = row[13]
            r_0 = -L * ax0
            r_1 = -L * ax1
            r_2 = -L * ax2
            o[0] = row[10] + r_0
            o[1] = row[11] + r_1
            o[2] = row[12] + r_2
            hr0 = h1 * r_2 - h2 * r_1
            hr1 = h2 * r_0 - h0 * r_2
            hr2 = h0 * r_1 - h1 * r_0
            hhr0 = h1 * hr2 - h2 * hr1
            hhr1 = h2 * hr0 - h0 * hr2
            hhr2 = h0 * hr1 - h1 * hr0
            ha0 = h1 * ax2 - h2 * ax1
            ha1 = h2 * ax0 - h0 * ax2
            ha2 = h0 * ax1 - h1 * ax0
            o[12] = thd * hr0
            o[13] = thd * hr1
            o[14] = thd * hr2
            o[15] = thd * h0 + spin * ax0
            o[16] = thd * h1 + spin * ax1
            o[17] = thd * h2 + spin * ax2
            o[18] = thdd * hr0 + thd * thd * hhr0
            o[19] = thdd * hr1 + thd * thd * hhr1
            o[20] = thdd * hr2 + thd * thd * hhr2
            o[21] = thdd * h0 + spin * thd * ha0
            o[22] = thdd * h1 + spin * thd * ha1
            o[23] = thdd * h2 + spin * thd * ha2
        else:  # MOTION_FALLING
            # start 10-12, velocity 13-15, gravity 16, period 17 (<= 0: none)
            period = row[17]
            tau = t if period <= 0.0 else t % period
            g2 = -row[16]
            for i in range(3):
                g = g2 if i == 2 else 0.0
                o[i] = row[10 + i] + row[13 + i] * tau + 0.5 * g * tau * tau
                o[12 + i] = row[13 + i] + g * tau
                o[18 + i] = g
            for i in range(9):
                o[3 + i] = r0[i]
        for i in range(3):
            for k in range(3):
                o[24 + 4 * i + k] = o[3 + 3 * i + k]
            o[27 + 4 * i] = o[i]
        o[39] = 1.0
    return out


# -- leader control law (leader_sim.core.leader) ---------------------------------------------


@numba.njit(cache=True)
def _clip_norm3(U, o, limit):  # pragma: no cover (compiled)
    """Scale U[o:o+3] down to norm `limit` if it is longer."""
    n = math.sqrt(U[o] * U[o] + U[o + 1] * U[o + 1] + U[o + 2] * U[o + 2])
    if n > limit:
        k = limit / n
        for i in range(3):
            U[o + i] = U[o + i] * k


@numba.njit(cache=True)
def leader_control(G, e_p, e_o, ref_v, ref_w, ref_a, ref_al, twist, J, dJdq, M, h, v,
                   tau_f):  # pragma: no cover (compiled)
    """Torque of the leader's soft task-space PD (leader_sim.core.leader module docstring).

    U = k_p e + k_d (ẋ_d − ẋ) (+ f ẍ_d), each half clipped to its norm limit, then
    τ = M (Jᵀ (J Jᵀ + λ I)⁻¹ (U − J̇q̇) − k_j q̇) + h − τ_f; J Jᵀ + λ I is symmetric
    positive definite (λ > 0) and solved by Cholesky.

    Args:
        G: (19,) gains: k_p (6), k_d (6), f, max linear accel, max angular accel, λ, k_j,
            friction compensation on (> 0), 0.
        e_p, e_o: position and rotation errors (world).
        ref_v, ref_w, ref_a, ref_al: reference twist and acceleration.
        twist, J, dJdq, M, h: the arm's kinematics at (q, q̇): J q̇, J, J̇q̇, M, h.
        v: joint velocities q̇.
        tau_f: the arm's friction torque τ_f(q̇) (compensated when G[17] > 0).

    Returns:
        (τ, |e_p|, |e_o|).
    """
    U = np.empty(6)
    for i in range(3):
        U[i] = G[i] * e_p[i] + G[6 + i] * (ref_v[i] - twist[i])
        U[3 + i] = G[3 + i] * e_o[i] + G[9 + i] * (ref_w[i] - twist[3 + i])
    f = G[12]
    if f > 0.0:
        for i in range(3):
            U[i] += f * ref_a[i]
            U[3 + i] += f * ref_al[i]
    _clip_norm3(U, 0, G[13])
    _clip_norm3(U, 3, G[14])
    for i in range(6):
        U[i] -= dJdq[i]
    tau = dls_torque(J, G[15], U, v, G[16], M, h)
    if G[17] > 0.0:
        for i in range(tau.shape[0]):
            tau[i] -= tau_f[i]
    ep = math.sqrt(e_p[0] * e_p[0] + e_p[1] * e_p[1] + e_p[2] * e_p[2])
    eo = math.sqrt(e_o[0] * e_o[0] + e_o[1] * e_o[1] + e_o[2] * e_o[2])
    return tau, ep, eo


@numba.njit(cache=True)
def dls_torque(J, lam, r, v, joint_damping, M, h):  # pragma: no cover (compiled)
    """τ = M (Jᵀ (J Jᵀ + λ I)⁻¹ r − k_j q̇) + h, r = U − J̇q̇ (leader module docstring)."""
    m = J.shape[0]
    n = J.shape[1]
    A = np.empty((m, m))
    for i in range(m):
        for j in range(i + 1):
            s = 0.0
            for k in range(n):
                s += J[i, k] * J[j, k]
            if i == j:
                s += lam
            A[i, j] = s
    # Cholesky A = L Lᵀ (lower triangle of A overwritten by L)
    for j in range(m):
        s = A[j, j]
        for k in range(j):
            s -= A[j, k] * A[j, k]
        d = math.sqrt(s)
        A[j, j] = d
        for i in range(j + 1, m):
            s = A[i, j]
            for k in range(j):
                s -= A[i, k] * A[j, k]
            A[i, j] = s / d
    y = np.empty(m)
    for i in range(m):
        s = r[i]
        for k in range(i):
            s -= A[i, k] * y[k]
        y[i] = s / A[i, i]
    for i in range(m - 1, -1, -1):
        s = y[i]
        for k in range(i + 1, m):
            s -= A[k, i] * y[k]
        y[i] = s / A[i, i]
    qdd = np.empty(n)
    for k in range(n):
        s = 0.0
        for i in range(m):
            s += J[i, k] * y[i]
        qdd[k] = s - joint_damping * v[k]
    tau = np.empty(n)
    for i in range(n):
        s = 0.0
        for k in range(n):
            s += M[i, k] * qdd[k]
        tau[i] = s + h[i]
    return tau


# -- leader paths (leader_sim.core.paths) ----------------------------------------------------


@numba.njit(cache=True)
def sinusoids(centre, A, omegas, phases, tau):  # pragma: no cover (compiled)
    """Rows p, p', p'' of p(τ) = centre + Σ_j A_j sin(ω_j τ + φ_j) (paths.Sinusoids)."""
    out = np.zeros((3, 3))
    for j in range(omegas.shape[0]):
        w = omegas[j]
        x = w * tau + phases[j]
        s = math.sin(x)
        c = math.cos(x)
        cw = c * w
        sww = s * w * w
        for i in range(3):
            a = A[j, i]
            out[0, i] += s * a
            out[1, i] += cw * a
            out[2, i] += sww * a
    for i in range(3):
        out[0, i] = centre[i] + out[0, i]
        out[2, i] = -out[2, i]
    return out


@numba.njit(cache=True)
def warp_derivatives(dp, ddp, w, dw, d1, d2):  # pragma: no cover (compiled)
    """Rows v, ω, a, α of a path in warped time τ(t) (paths module docstring).

    v = p' τ',  ω = w τ',  a = p'' τ'² + p' τ'',  α = w' τ'² + w τ''.
    """
    out = np.empty((4, 3))
    d11 = d1 * d1
    for i in range(3):
        out[0, i] = dp[i] * d1
        out[1, i] = w[i] * d1
        out[2, i] = ddp[i] * d11 + dp[i] * d2
        out[3, i] = dw[i] * d11 + w[i] * d2
    return out


@numba.njit(cache=True)
def chain_angles(table, tau):  # pragma: no cover (compiled)
    """Rows (θ, θ', θ'', Exp(a θ) row major) of the axis-angle factors of a rotation chain.

    θ = offset + Σ A sin(ω τ + φ) and its derivatives in τ as paths.ScalarSines, Exp as
    paths._exp_so3 (the same scalar arithmetic).
    """
    out = np.empty((table.shape[0], 12))
    for j in range(table.shape[0]):
        row = table[j]
        th = row[0]
        dth = 0.0
        ddth = 0.0
        for i in range(int(row[1])):
            A = row[CHAIN_TERMS + 3 * i]
            w = row[CHAIN_TERMS + 3 * i + 1]
            x = w * tau + row[CHAIN_TERMS + 3 * i + 2]
            s = math.sin(x)
            c = math.cos(x)
            th += A * s
            dth += A * w * c
            ddth -= A * w * w * s
        o = out[j]
        o[0] = th
        o[1] = dth
        o[2] = ddth
        _axis_angle(row[2], row[3], row[4], th, o[3:])
    return out


@numba.njit(cache=True)
def chain_rates(U, angles):  # pragma: no cover (compiled)
    """Rows ω, ω' of a rotation chain from its world axes U (m, 3) and `chain_angles`.

    ω' ← ω' + (ω × u_k) θ_k' + u_k θ_k'', then ω ← ω + u_k θ_k' (paths module docstring), in
    the operation order of the numpy chain.
    """
    out = np.zeros((2, 3))
    w = out[0]
    dw = out[1]
    c = np.empty(3)
    for k in range(U.shape[0]):
        u = U[k]
        dth = angles[k, 1]
        ddth = angles[k, 2]
        c[0] = w[1] * u[2] - w[2] * u[1]
        c[1] = w[2] * u[0] - w[0] * u[2]
        c[2] = w[0] * u[1] - w[1] * u[0]
        for i in range(3):
            dw[i] = dw[i] + c[i] * dth + u[i] * ddth
            w[i] = w[i] + u[i] * dth
    return out
