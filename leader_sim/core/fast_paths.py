"""Compiled (numba) kernels of leader_sim: the paths (one call per state) and the arm's glue.

`path_state` evaluates a whole `paths.ToolPath` at t — the start ramp τ(t), the position
profile, the rotation chain and the warped-time derivatives — into a ToolState row block
(8, 3) (`cell.core.sync_reference`: position, rotation rows, v, ω, a, α); `profile` and
`chain` evaluate one part alone (the profiles' and RotationChain's `__call__`);
`teleop_advance` integrates `paths.TwistTeleop` up to t; `tool_rows` packs the leader arm's
actual tool state and `pose_error` its position and rotation errors (leader_sim.core.leader).

The kernels repeat the Python and numpy arithmetic they replaced operation for operation,
so they give the same bits:

* Python float operations and math.sin, cos, sqrt, pow are the same IEEE operations and
  libm calls in a kernel. Python's `y ** 2` is libm pow(y, 2.0), which differs from y y in
  about 1 case in 1000; LLVM folds pow with a constant 2.0 into y y, so the exponent is read
  from the packed profile at run time (`SEG_TWO`).
* numpy's 3x3 products are OpenBLAS calls. With its Haswell kernels (also those of Zen)
  they are fused multiply-adds, summed from +0: gemm (A.dot(B), A @ B)
  C_ij = 0 + fma(a_i2, b_2j, fma(a_i1, b_1j, a_i0 b_0j)); gemv (A.dot(x), A @ x, the m = 3
  tail of dgemv_t) y_i = 0 + fma(a_i2, x_2, fma(a_i0, x_0, a_i1 x_1)); ddot (x @ y)
  ((0 + x_0 y_0) + x_1 y_1) + x_2 y_2. `_gemm3`, `_gemv3` and `_dot3` compute exactly these
  (test_paths.py checks them against numpy); a BLAS with other kernels would round
  some products differently in the last bit, as numpy itself would there.

Packed layouts (float64, 1-D; built by paths.py):

* profile: [kind, ...]. PROFILE_SINES (paths.Sinusoids): [kind, sinusoids block], the block
  [centre (3), k, k x (A (3), ω, φ)]. PROFILE_ONCE / PROFILE_BACK_AND_FORTH (paths.Segment):
  [kind, start (3), end (3), travel_s, 2.0, has extra (0/1), the extra's sinusoids block].
  PROFILE_ARC (paths.Arc): [kind, pivot (3), r0 (3), u0 (3), axis (3), angle, radial], the
  last two as sines blocks [offset, m, m x (A, ω, φ)] (paths.ScalarSines).
* chain (paths.RotationChain): [F_0 (9, row major), n, n factors]: F_0 is the product of
  the leading constant factors (the identity if none); each further factor is
  [CHAIN_TURN, axis (3), sines block] or [CHAIN_CONSTANT, C (9, row major)].
* teleop: the state is a ToolState row block (8, 3); the command [in force (0/1), stamp_s,
  tool frame (0/1), linear (3), angular (3)] (CMD_*); the limits [timeout_s, max linear,
  max angular, max linear accel, max angular accel, substep_s, workspace min (3), workspace
  max (3)] (LIM_*); the clock [t_s, timed out (0/1), timeouts] (CLOCK_*).
"""

from __future__ import annotations

import math

from cell.core import numba_cache  # noqa: F401 (first: drops stale kernel caches)
import numba
from numba import float64, types, void
import numpy as np

from cell.core.fast_blas import fma as _fma, gemm3 as _gemm3, rodrigues

PROFILE_SINES, PROFILE_ONCE, PROFILE_BACK_AND_FORTH, PROFILE_ARC = 0.0, 1.0, 2.0, 3.0
CHAIN_CONSTANT, CHAIN_TURN = 0.0, 1.0
CHAIN_OPS = 10  # first factor of a packed chain (after F_0 and n)
# offsets in a segment profile, in an arc profile
SEG_START, SEG_END, SEG_T, SEG_TWO, SEG_HAS_EXTRA, SEG_EXTRA = 1, 4, 7, 8, 9, 10
ARC_PIVOT, ARC_R0, ARC_U0, ARC_AXIS, ARC_ANGLE = 1, 4, 7, 10, 13
# teleop command, limits and clock columns
CMD_ON, CMD_STAMP, CMD_TOOL, CMD_LINEAR, CMD_ANGULAR, CMD_SIZE = 0, 1, 2, 3, 6, 9
(LIM_TIMEOUT, LIM_LIN, LIM_ANG, LIM_LIN_ACC, LIM_ANG_ACC, LIM_SUBSTEP, LIM_LO, LIM_HI,
 LIM_SIZE) = 0, 1, 2, 3, 4, 5, 6, 9, 12
CLOCK_T, CLOCK_TIMED_OUT, CLOCK_TIMEOUTS = 0, 1, 2

_V = float64[::1]
_M = float64[:, ::1]
# inputs from other modules: any strides, read-only or not
_RV = types.Array(float64, 1, 'A', readonly=True)
_RM = types.Array(float64, 2, 'A', readonly=True)
_JIT = dict(cache=True, error_model='numpy', nogil=True)
_INLINE = dict(_JIT, inline='always')


# -- numpy's 3x3 products (module docstring) -------------------------------------------------


@numba.njit(**_INLINE)
def _gemv3(A, x0, x1, x2, out):  # pragma: no cover (compiled)
    """A.dot(x) of a 3x3 A and x = (x0, x1, x2) into the 3-vector out."""
    for i in range(3):
        out[i] = 0.0 + _fma(A[i, 2], x2, _fma(A[i, 0], x0, A[i, 1] * x1))


@numba.njit(**_INLINE)
def _dot3(x0, x1, x2, y0, y1, y2):  # pragma: no cover (compiled)
    """The dot product x @ y of two 3-vectors."""
    return ((0.0 + x0 * y0) + x1 * y1) + x2 * y2


@numba.njit(**_INLINE)
def _axis_angle(x, y, z, angle, out):  # pragma: no cover (compiled)
    """Rodrigues: out = rotation by `angle` about the unit axis (x, y, z) (paths._exp_so3)."""
    r = rodrigues(x, y, z, angle)
    for k in range(9):
        out[k // 3, k % 3] = r[k]


@numba.njit(**_INLINE)
def _cross(a, b, out):  # pragma: no cover (compiled)
    """The cross product a x b into out (cell.core.transforms.cross3)."""
    out[0] = a[1] * b[2] - a[2] * b[1]
    out[1] = a[2] * b[0] - a[0] * b[2]
    out[2] = a[0] * b[1] - a[1] * b[0]


# -- profiles --------------------------------------------------------------------------------


@numba.njit(**_INLINE)
def _sines(P, o, tau):  # pragma: no cover (compiled)
    """(θ, θ', θ'', end offset) of the sines block at P[o] (paths.ScalarSines)."""
    th = P[o]
    dth = 0.0
    ddth = 0.0
    m = int(P[o + 1])
    for i in range(m):
        b = o + 2 + 3 * i
        A = P[b]
        w = P[b + 1]
        x = w * tau + P[b + 2]
        s = math.sin(x)
        c = math.cos(x)
        th += A * s
        dth += A * w * c
        ddth -= A * w * w * s
    return th, dth, ddth, o + 2 + 3 * m


@numba.njit(**_INLINE)
def _sinusoids(P, o, tau, p, dp, ddp):  # pragma: no cover (compiled)
    """p, p', p'' of the sinusoids block at P[o] (paths.Sinusoids), into three 3-vectors.

    p = centre + Σ_j A_j sin(ω_j τ + φ_j), summed over j in order (as its numpy oracle
    test/paths_reference.sinusoids sums it); no terms: the centre, at rest.
    """
    k = int(P[o + 3])
    for i in range(3):
        p[i] = 0.0
        dp[i] = 0.0
        ddp[i] = 0.0
    if k == 0:
        for i in range(3):
            p[i] = P[o + i]
        return
    for j in range(k):
        b = o + 4 + 5 * j
        w = P[b + 3]
        x = w * tau + P[b + 4]
        s = math.sin(x)
        c = math.cos(x)
        cw = c * w
        sww = s * w * w
        for i in range(3):
            a = P[b + i]
            p[i] += s * a
            dp[i] += cw * a
            ddp[i] += sww * a
    for i in range(3):
        p[i] = P[o + i] + p[i]
        ddp[i] = -ddp[i]


@numba.njit(**_INLINE)
def _segment(P, tau, p, dp, ddp):  # pragma: no cover (compiled)
    """p, p', p'' of a segment profile (paths.Segment)."""
    T = P[SEG_T]
    if P[0] == PROFILE_ONCE:  # minimum jerk s(x) = 10x³ - 15x⁴ + 6x⁵, held outside [0, 1]
        x = tau / T
        if x <= 0.0:
            s, ds, dds = 0.0, 0.0, 0.0
        elif x >= 1.0:
            s, ds, dds = 1.0, 0.0, 0.0
        else:
            x2 = x * x
            s = x2 * x * (10.0 - 15.0 * x + 6.0 * x2)
            ds = 30.0 * x2 * math.pow(1.0 - x, P[SEG_TWO])
            dds = 60.0 * x * (1.0 - x) * (1.0 - 2.0 * x)
        ds = ds / T
        dds = dds / (T * T)
    else:
        w = math.pi / T
        s = 0.5 * (1.0 - math.cos(w * tau))
        ds = 0.5 * w * math.sin(w * tau)
        dds = 0.5 * w * w * math.cos(w * tau)
    for i in range(3):
        d = P[SEG_END + i] - P[SEG_START + i]
        p[i] = P[SEG_START + i] + s * d
        dp[i] = ds * d
        ddp[i] = dds * d
    if P[SEG_HAS_EXTRA] > 0.0:
        e = np.empty((3, 3))
        _sinusoids(P, SEG_EXTRA, tau, e[0], e[1], e[2])
        for i in range(3):
            p[i] = p[i] + e[0, i]
            dp[i] = dp[i] + e[1, i]
            ddp[i] = ddp[i] + e[2, i]


@numba.njit(**_INLINE)
def _arc(P, tau, p, dp, ddp):  # pragma: no cover (compiled)
    """p, p', p'' of an arc profile (paths.Arc)."""
    phi, dphi, ddphi, o = _sines(P, ARC_ANGLE, tau)
    rho, drho, ddrho, _ = _sines(P, o, tau)
    R = np.empty((3, 3))
    _axis_angle(P[ARC_AXIS], P[ARC_AXIS + 1], P[ARC_AXIS + 2], phi, R)
    w = np.empty((6, 3))  # r, R ρ' u0, R ρ'' u0, a x r, a x (a x r), a x R ρ' u0
    u = P[ARC_U0:ARC_U0 + 3]
    a = P[ARC_AXIS:ARC_AXIS + 3]
    _gemv3(R, P[ARC_R0] + rho * u[0], P[ARC_R0 + 1] + rho * u[1], P[ARC_R0 + 2] + rho * u[2],
           w[0])
    _gemv3(R, drho * u[0], drho * u[1], drho * u[2], w[1])
    _gemv3(R, ddrho * u[0], ddrho * u[1], ddrho * u[2], w[2])
    _cross(a, w[0], w[3])
    _cross(a, w[3], w[4])
    _cross(a, w[1], w[5])
    dd = dphi * dphi
    td = 2.0 * dphi
    for i in range(3):
        p[i] = P[ARC_PIVOT + i] + w[0, i]
        dp[i] = dphi * w[3, i] + w[1, i]
        ddp[i] = ddphi * w[3, i] + dd * w[4, i] + td * w[5, i] + w[2, i]


@numba.njit(**_INLINE)
def _profile(P, tau, p, dp, ddp):  # pragma: no cover (compiled)
    """p, p', p'' of a packed profile of any kind."""
    kind = P[0]
    if kind == PROFILE_SINES:
        _sinusoids(P, 1, tau, p, dp, ddp)
    elif kind == PROFILE_ARC:
        _arc(P, tau, p, dp, ddp)
    else:
        _segment(P, tau, p, dp, ddp)


# -- rotation chain --------------------------------------------------------------------------


@numba.njit(**_INLINE)
def _chain(C, tau, R, w, dw):  # pragma: no cover (compiled)
    """R(τ), w(τ), w'(τ) of a packed chain (paths.RotationChain, module docstring there).

    Per turn k: u_k = F_{k-1} a_k, w' ← w' + (w × u_k) θ_k' + u_k θ_k'', w ← w + u_k θ_k',
    F_k = F_{k-1} Exp(a_k θ_k) (the operation order of test/paths_reference.chain).
    """
    F = np.empty((3, 3))
    G = np.empty((3, 3))
    E = np.empty((3, 3))
    u = np.empty(3)
    for i in range(3):
        for j in range(3):
            F[i, j] = C[3 * i + j]
        w[i] = 0.0
        dw[i] = 0.0
    o = CHAIN_OPS
    for _ in range(int(C[9])):
        if C[o] == CHAIN_TURN:
            x, y, z = C[o + 1], C[o + 2], C[o + 3]
            th, dth, ddth, o = _sines(C, o + 4, tau)
            _gemv3(F, x, y, z, u)
            c0 = w[1] * u[2] - w[2] * u[1]
            c1 = w[2] * u[0] - w[0] * u[2]
            c2 = w[0] * u[1] - w[1] * u[0]
            dw[0] = dw[0] + c0 * dth + u[0] * ddth
            dw[1] = dw[1] + c1 * dth + u[1] * ddth
            dw[2] = dw[2] + c2 * dth + u[2] * ddth
            for i in range(3):
                w[i] = w[i] + u[i] * dth
            _axis_angle(x, y, z, th, E)
        else:
            for i in range(3):
                for j in range(3):
                    E[i, j] = C[o + 1 + 3 * i + j]
            o += 10
        _gemm3(F, E, G)
        F[:, :] = G
    R[:, :] = F


# -- entry points ----------------------------------------------------------------------------


@numba.njit(void(_V, float64, _M), **_JIT)
def profile(P, tau, out):  # pragma: no cover (compiled)
    """Rows p, p', p'' (out (3, 3)) of a packed profile at τ."""
    _profile(P, tau, out[0], out[1], out[2])


@numba.njit(void(_V, float64, _M), **_JIT)
def chain(C, tau, out):  # pragma: no cover (compiled)
    """Rows R (0-2), w, w' (out (5, 3)) of a packed rotation chain at τ."""
    _chain(C, tau, out[0:3], out[3], out[4])


@numba.njit(void(_V, _V, float64, float64, _M), **_JIT)
def path_state(P, C, ramp_s, t, out):  # pragma: no cover (compiled)
    """The ToolState rows (out (8, 3)) of a path at t [s] (paths module docstring).

    τ(t) = t/2 - T_r/(2π) sin(π t/T_r) for t < T_r (τ = t - T_r/2 after, 0 before 0);
    v = p' τ', ω = w τ', a = p'' τ'² + p' τ'', α = w' τ'² + w τ''.
    """
    T = ramp_s
    if t <= 0.0:
        tau, d1, d2 = 0.0, 0.0, 0.0
    elif T <= 0.0:
        tau, d1, d2 = t, 1.0, 0.0
    elif t >= T:
        tau, d1, d2 = t - 0.5 * T, 1.0, 0.0
    else:
        x = math.pi * t / T
        tau = 0.5 * t - T / (2.0 * math.pi) * math.sin(x)
        d1 = 0.5 * (1.0 - math.cos(x))
        d2 = 0.5 * math.pi / T * math.sin(x)
    # p, p', p'' into rows 0, 4, 6 and R, w, w' into rows 1-3, 5, 7, then the time warp
    _profile(P, tau, out[0], out[4], out[6])
    _chain(C, tau, out[1:4], out[5], out[7])
    d11 = d1 * d1
    for r in (4, 5):
        for i in range(3):
            f = out[r, i]
            out[r + 2, i] = out[r + 2, i] * d11 + f * d2
            out[r, i] = f * d1


# -- teleop ----------------------------------------------------------------------------------


@numba.njit(**_INLINE)
def _clip_norm(x, limit):  # pragma: no cover (compiled)
    """Scale the 3-vector x (in place) down to norm `limit` if it is longer (paths)."""
    n = math.sqrt(_dot3(x[0], x[1], x[2], x[0], x[1], x[2]))
    if n > limit:
        k = limit / n
        for i in range(3):
            x[i] = x[i] * k


@numba.njit(**_INLINE)
def _teleop_step(S, cmd, lim, clock, t, dt):  # pragma: no cover (compiled)
    """One sub-step of TwistTeleop over [t, t + dt] (its docstring), S updated in place."""
    target = np.zeros((4, 3))  # v_t, w_t, dv, dw
    if cmd[CMD_ON] == 0.0 or t - cmd[CMD_STAMP] > lim[LIM_TIMEOUT]:
        if clock[CLOCK_TIMED_OUT] == 0.0 and cmd[CMD_ON] != 0.0:
            clock[CLOCK_TIMEOUTS] += 1.0
        clock[CLOCK_TIMED_OUT] = 1.0
    else:
        clock[CLOCK_TIMED_OUT] = 0.0
        if cmd[CMD_TOOL] != 0.0:
            R = S[1:4]
            _gemv3(R, cmd[CMD_LINEAR], cmd[CMD_LINEAR + 1], cmd[CMD_LINEAR + 2], target[0])
            _gemv3(R, cmd[CMD_ANGULAR], cmd[CMD_ANGULAR + 1], cmd[CMD_ANGULAR + 2], target[1])
        else:
            for i in range(3):
                target[0, i] = cmd[CMD_LINEAR + i]
                target[1, i] = cmd[CMD_ANGULAR + i]
        _clip_norm(target[0], lim[LIM_LIN])
        _clip_norm(target[1], lim[LIM_ANG])
    for i in range(3):
        target[2, i] = target[0, i] - S[4, i]
        target[3, i] = target[1, i] - S[5, i]
    _clip_norm(target[2], lim[LIM_LIN_ACC] * dt)
    _clip_norm(target[3], lim[LIM_ANG_ACC] * dt)
    v_new = np.empty(3)
    w_new = np.empty(3)
    p_new = np.empty(3)
    w_mid = np.empty(3)
    for i in range(3):
        v_new[i] = S[4, i] + target[2, i]
        w_new[i] = S[5, i] + target[3, i]
        p_new[i] = S[0, i] + 0.5 * (S[4, i] + v_new[i]) * dt
        lo = lim[LIM_LO + i]
        hi = lim[LIM_HI + i]
        c = p_new[i]
        if c < lo:  # np.clip
            c = lo
        if c > hi:
            c = hi
        if c != p_new[i]:  # clamped: the outward velocity zeroed
            v_new[i] = 0.0
            p_new[i] = c
        w_mid[i] = 0.5 * (S[5, i] + w_new[i])
    n = math.sqrt(_dot3(w_mid[0], w_mid[1], w_mid[2], w_mid[0], w_mid[1], w_mid[2]))
    if n > 0.0:
        E = np.empty((3, 3))
        _axis_angle(w_mid[0] / n, w_mid[1] / n, w_mid[2] / n, n * dt, E)
        R = S[1:4].copy()
        _gemm3(E, R, S[1:4])
    for i in range(3):
        S[6, i] = (v_new[i] - S[4, i]) / dt
        S[7, i] = (w_new[i] - S[5, i]) / dt
        S[0, i] = p_new[i]
        S[4, i] = v_new[i]
        S[5, i] = w_new[i]


@numba.njit(void(_M, _V, _V, _V, float64), **_JIT)
def teleop_advance(S, cmd, lim, clock, t_s):  # pragma: no cover (compiled)
    """Integrate the teleop state S from clock[CLOCK_T] up to t_s [s] in sub-steps.

    Sub-steps of at most lim[LIM_SUBSTEP] (the last one shorter), each `_teleop_step`;
    the clock (time, timed-out flag, timeout count) advances with them.
    """
    h = lim[LIM_SUBSTEP]
    while t_s - clock[CLOCK_T] > 1e-12:
        dt = min(h, t_s - clock[CLOCK_T])
        _teleop_step(S, cmd, lim, clock, clock[CLOCK_T], dt)
        clock[CLOCK_T] += dt


# -- the arm's glue (leader_sim.core.leader) -------------------------------------------------


@numba.njit(void(_RV, _RM, _RV, _RV, _RV, _M), **_JIT)
def tool_rows(p, R, twist, Jqdd, dJdq, out):  # pragma: no cover (compiled)
    """The arm's ToolState rows (out (8, 3)): p, R, J q̇ (v; ω), J q̈ + J̇q̇ (a; α)."""
    for i in range(3):
        out[0, i] = p[i]
        for j in range(3):
            out[1 + i, j] = R[i, j]
        out[4, i] = twist[i]
        out[5, i] = twist[3 + i]
        out[6, i] = Jqdd[i] + dJdq[i]
        out[7, i] = Jqdd[3 + i] + dJdq[3 + i]


@numba.njit(void(_RV, _RM, _RV, _RM, _M), **_JIT)
def pose_error(p_d, R_d, p, R, out):  # pragma: no cover (compiled)
    """The leader's errors (out (4, 3)): p_d − p, then R_d Rᵀ (numpy's R_d @ R.T), rows 1-3."""
    for i in range(3):
        out[0, i] = p_d[i] - p[i]
    _gemm3(R_d, R.T, out[1:4])
