"""The robot's own limits on the commanded joint acceleration: degrade, never diverge.

The thesis law (6.80) asks for q̈* = J⁺(U - J̇q̇) + u_c whatever the arm can do. Near a
joint limit, a wrist singularity (J⁺ large), the torque limits, or with an obstacle
inside or against the arm (a repulsion at its clip), q̈* can exceed what a KR16 does, and
a computed-torque loop whose torques saturate loses its model: that is how the
follower diverged (A5 into its limit, torques saturated, A4 turning 2.5 rad in 0.25 s).

Here every tick the controller bounds q̈ by a convex set that the robot can always stay
in, and moves q̈* into it by *scaling* rather than clipping, so the direction of the
motion is kept and the follower slows down along its path instead of swerving:

1. per joint j, bounds lo_j <= q̈_j <= hi_j from (`joint_bounds`)
   - the acceleration limit |q̈_j| <= a_j;
   - the speed limit: q̇_j + h_v q̈_j within ±f v_j (f = joint_speed_fraction of the URDF
     limit v_j; the plant stops the robot above v_j, as a KRC stops on overspeed);
   - the position limit as a viability (braking) bound: after the step the joint can still
     stop before its limit (minus a margin) at the deceleration b a_j:
     q̇_j' <= sqrt(2 b a_j (q_max - m - q_j - h q̇_j)), and the same toward q_min; this is
     the discrete-time form of the bounds of Del Prete (2018), "Joint position and velocity
     bounds in discrete-time acceleration/torque control of robot manipulators";
   plus, on all joints at once, the torque limits |M q̈ + h + b_f q̇| <= τ_max;
2. a brake point q̈_b = clip(-q̇ / T_b) inside the bounds (it only lowers speeds, so it is
   viable whenever the state is);
3. two scalings, avoidance first (`scale_into`): with q̈_a = J⁺(W - J̇q̇) + u_c (the
   repulsions W of 5.33, the joint-limit repulsion u_c of 6.98, and what keeps the task
   acceleration at zero) and q̈_s = J⁺ U_sync (the synchronization PD, feed-forward, γ, β):
   if q̈_a is in the set, s_s = the largest s in [0, 1] with q̈_a + s q̈_s in the set and
   q̈ = q̈_a + s_s q̈_s (the avoidance as asked, the synchronization slowed); else the whole
   law toward the brake point: s = the largest s in [0, 1] with q̈_b + s (q̈* - q̈_b) in
   the set, q̈ = q̈_b + s (q̈* - q̈_b), reported as s_a = s_s = s (the two parts often
   cancel in part, a repulsion against the PD pulling toward a reference behind the
   obstacle, so q̈* may fit where q̈_a alone does not);
4. the clearance guard (`clearance_guard`, section below): every pair within range closes
   no faster than it can still stop before a margin; where the shaped q̈ would, it moves
   by the least change that keeps those rows, within the bounds of 1.

An earlier version handed a joint's share of the task, once its bounds cut it, to the
other joints (saturation in the null space, Flacco et al. 2015). With A1 and A2 pinned at
their position bounds (an elbow-down arm under a reference it could not follow) that gave
the translation to the wrist, whose short lever turned the tool by more than 0.5 rad in
0.1 s and flew the camera into a box (stress seeds 22, 33, 44); the follower now slows
along its path there, and the guard, not the task, moves the arm out of the way.

Within the set nothing changes (s_s = 1: q̈ = q̈*, the thesis law exactly), so the
thesis's proofs hold wherever the robot can follow them; when the set binds the task
acceleration is scaled, J q̈ + J̇q̇ = s U in the sync-only case — the follower slides along
its path more slowly, and says so (the status's scales and the binding limit). The
thesis has the joint-limit repulsion (6.98), which this keeps as a soft band; it has no
hard bound, no speed limit and no torque limit.

A constraint that the base point already violates (a state outside the set after a
disturbance: say a speed above the bound) is left out of that scaling: the bounds are
re-entered by the brake and the velocity bound, never made worse. Kernels compiled with
numba, called from `fast_kernels.torque`.
"""

from __future__ import annotations

import math

from cell.core import numba_cache  # noqa: F401 (first: drops stale kernel caches)
import numba
import numpy as np

_JIT = dict(cache=True, error_model='numpy', nogil=True)

# rows of the limits array `lim` (fast_kernels.torque): q_min, q_max, viscous friction,
# effort limit, then the rows read here
LIM_QMIN, LIM_QMAX, LIM_FRICTION, LIM_EFFORT, LIM_ACCEL, LIM_SPEED = 0, 1, 2, 3, 4, 5
LIM_ROWS = 6
# what bounds a joint (the binding constraint's kind): codes kind * 8 + joint
KIND_NONE, KIND_ACCEL, KIND_SPEED, KIND_POSITION, KIND_TORQUE, KIND_CLEARANCE = range(6)
KIND_NAMES = ('none', 'acceleration', 'speed', 'position', 'torque', 'clearance')
# the code of the clearance guard (`clearance_guard`): it binds the whole arm, no one joint
CLEARANCE_CODE = KIND_CLEARANCE * 8
# safety parameters (SP_* offsets of `safety_parameters`)
SP_ON, SP_MARGIN, SP_HORIZON, SP_BRAKE_FRACTION, SP_BRAKE_TIME, SP_PERIOD = range(6)
SP_GUARD_ON, SP_GUARD_MARGIN, SP_GUARD_DECEL, SP_GUARD_HORIZON = range(6, 10)
SP_SIZE = 10


def safety_parameters(cfg, period_s: float = 1e-3) -> np.ndarray:
    """The ControllerConfig numbers of the joint-limit layer (SP_* offsets).

    The period (the time a command is held, [s]) is written per tick by the controller.
    """
    return np.array([1.0 if cfg.joint_safety else 0.0, cfg.joint_limit_margin_rad,
                     cfg.joint_velocity_horizon_s, cfg.joint_brake_fraction,
                     cfg.joint_brake_time_s, period_s,
                     1.0 if cfg.clearance_guard else 0.0, cfg.clearance_guard_margin_m,
                     cfg.clearance_guard_decel_mps2, cfg.clearance_guard_horizon_s],
                    dtype=float)


def limit_code(kind: int, joint: int) -> int:
    """The code of a binding constraint: kind * 8 + joint (-1: none)."""
    return -1 if kind == KIND_NONE else kind * 8 + joint


def describe_limit(code: float) -> str:
    """'A5 position' for a limit code, '' for none (-1)."""
    c = int(code)
    if c < 0:
        return ''
    if c // 8 == KIND_CLEARANCE:
        return 'clearance guard'
    return f'A{c % 8 + 1} {KIND_NAMES[c // 8]}'


@numba.njit(**_JIT)
def joint_bounds(q, v, lim, sp, lo, hi, klo, khi):  # pragma: no cover (compiled)
    """Per-joint bounds on q̈ (module docstring, 1.) into lo, hi; their kinds into klo, khi."""
    h = sp[SP_PERIOD]
    hv = max(sp[SP_HORIZON], h)
    b = sp[SP_BRAKE_FRACTION]
    m = sp[SP_MARGIN]
    for j in range(q.shape[0]):
        a = lim[LIM_ACCEL, j]
        vc = lim[LIM_SPEED, j]
        u, lw = a, -a
        ku, kl = KIND_ACCEL, KIND_ACCEL
        x = (vc - v[j]) / hv
        if x < u:
            u, ku = x, KIND_SPEED
        x = (-vc - v[j]) / hv
        if x > lw:
            lw, kl = x, KIND_SPEED
        q_next = q[j] + h * v[j]
        room = lim[LIM_QMAX, j] - m - q_next
        x = (math.sqrt(2.0 * b * a * room) if room > 0.0 else 0.0)
        x = (x - v[j]) / h
        if x < u:
            u, ku = x, KIND_POSITION
        room = q_next - (lim[LIM_QMIN, j] + m)
        x = -(math.sqrt(2.0 * b * a * room) if room > 0.0 else 0.0)
        x = (x - v[j]) / h
        if x > lw:
            lw, kl = x, KIND_POSITION
        # never ask for more than the acceleration limit, even to brake
        u = max(u, -a)
        lw = min(lw, a)
        if lw > u:  # contradicting bounds (a state far outside): meet halfway
            u = lw = 0.5 * (lw + u)
        lo[j], hi[j] = lw, u
        klo[j], khi[j] = kl, ku


@numba.njit(**_JIT)
def scale_into(p, d, lo, hi, klo, khi, M, c, tmax):  # pragma: no cover (compiled)
    """Largest s in [0, 1] with p + s d within the bounds and the torque limits.

    Bounds: lo <= p + s d <= hi per joint; torques -tmax <= M (p + s d) + c <= tmax. A
    constraint p already violates is left out. Returns (s, kind, joint) of the binding
    constraint (KIND_NONE, -1 when s = 1).
    """
    n = p.shape[0]
    s = 1.0
    kind, joint = KIND_NONE, -1
    for j in range(n):
        dj = d[j]
        if dj > 0.0 and p[j] <= hi[j]:
            x = (hi[j] - p[j]) / dj
            if x < s:
                s, kind, joint = x, khi[j], j
        elif dj < 0.0 and p[j] >= lo[j]:
            x = (lo[j] - p[j]) / dj
            if x < s:
                s, kind, joint = x, klo[j], j
    for i in range(n):
        al = c[i]
        be = 0.0
        for k in range(n):
            al += M[i, k] * p[k]
            be += M[i, k] * d[k]
        t = tmax[i]
        if be > 0.0 and al <= t:
            x = (t - al) / be
            if x < s:
                s, kind, joint = x, KIND_TORQUE, i
        elif be < 0.0 and al >= -t:
            x = (-t - al) / be
            if x < s:
                s, kind, joint = x, KIND_TORQUE, i
    return max(s, 0.0), kind, joint


@numba.njit(**_JIT)
def _solve_spd(A, r, y):  # pragma: no cover (compiled)
    """Solve A y = r for a symmetric positive definite A (Cholesky) into y."""
    m = A.shape[0]
    L = np.zeros((m, m))
    for i in range(m):
        for j in range(i + 1):
            acc = A[i, j]
            for k in range(j):
                acc -= L[i, k] * L[j, k]
            if i == j:
                L[i, i] = math.sqrt(max(acc, 1e-300))
            else:
                L[i, j] = acc / L[j, j]
    for i in range(m):   # L z = r
        acc = r[i]
        for k in range(i):
            acc -= L[i, k] * y[k]
        y[i] = acc / L[i, i]
    for i in range(m - 1, -1, -1):   # Lᵀ y = z
        acc = y[i]
        for k in range(i + 1, m):
            acc -= L[k, i] * y[k]
        y[i] = acc / L[i, i]


# -- the clearance guard ----------------------------------------------------------------------
# The repulsions (5.1, 5.33) are forces that the synchronization PD and the joint bounds can
# outweigh: an arm pinned at A1/A2 by its position bounds was hit by an obstacle it did not
# move away from, and a wrist whipping toward its reference flew into a box at 1.4 m/s. The
# guard is a hard(er) rule beside them, the velocity damper of Faverjon and Tournassoud
# (1987) at the acceleration level, as QP controllers (TSID, mink's collision limit) state
# it: every pair within range may close only as fast as it can still stop before the margin,
#     ḋ + h_c d̈ >= -sqrt(2 a_c (d + h ḋ - d_s))   (0 once inside the margin d_s),
# with d̈ = a·q̈ (a = J_pᵀ n of the pair, the drift J̇_p q̇ and the normal's turn left out).
# When the shaped q̈ keeps every such row, nothing changes (the thesis law as it was);
# else q̈ moves by the least change, in units of the joints' acceleration limits, that keeps
# the rows, within the joint bounds, with the rows as penalties (GUARD_WEIGHT) so that an
# unsatisfiable row (an obstacle faster than the arm, or one coming from where the joint
# bounds hold the arm) still gets the best the arm can do. The torque limits are not rows
# of it: a guarded q̈ that needs more torque is clipped at the output (reported saturated).
# A joint whose lever on the pair's point is short is left out of the row
# (`fast_kernels.GUARD_MIN_LEVER_M`).

GUARD_WEIGHT = 1.0e4   # per (m/s^2)^2 of a row's shortfall (1 per a_max^2 of a joint's change)
GUARD_ITERATIONS = 25


@numba.njit(**_JIT)
def guard_bound(d, d_dot, sp):  # pragma: no cover (compiled)
    """The least d̈ a pair at clearance d closing at ḋ may have (the velocity damper)."""
    d_next = d + sp[SP_PERIOD] * d_dot
    room = d_next - sp[SP_GUARD_MARGIN]
    v_min = -math.sqrt(2.0 * sp[SP_GUARD_DECEL] * room) if room > 0.0 else 0.0
    return (v_min - d_dot) / max(sp[SP_GUARD_HORIZON], sp[SP_PERIOD])


@numba.njit(**_JIT)
def _guard_cost(x, x0, w, rows):  # pragma: no cover (compiled)
    """The guard's objective at x (module section above)."""
    n = x.shape[0]
    f = 0.0
    for j in range(n):
        f += 0.5 * w[j] * (x[j] - x0[j]) ** 2
    for k in range(rows.shape[0]):
        r = rows[k, n]
        for j in range(n):
            r -= rows[k, j] * x[j]
        if r > 0.0:
            f += 0.5 * GUARD_WEIGHT * r * r
    return f


@numba.njit(**_JIT)
def guard_shortfall(x, rows):  # pragma: no cover (compiled)
    """The largest shortfall max_k (b_k - a_k·x) of the rows at x (<= 0: all kept)."""
    n = x.shape[0]
    worst = -math.inf
    for k in range(rows.shape[0]):
        r = rows[k, n]
        for j in range(n):
            r -= rows[k, j] * x[j]
        worst = max(worst, r)
    return worst


@numba.njit(**_JIT)
def clearance_guard(x, rows, lo, hi, lim):  # pragma: no cover (compiled)
    """Move q̈ (x, in place) to keep the guard rows (a·q̈ >= b), if it does not already.

    rows (K, n + 1): a, b per pair. Minimises ½ Σ (Δq̈_j / a_j)² + ½ w Σ max(0, b - a·q̈)²
    over lo <= q̈ <= hi (a_j the acceleration limits, w = GUARD_WEIGHT) by projected Newton
    steps (Bertsekas 1982) with an Armijo line search: a convex, piecewise quadratic
    function on a box. Returns True when x changed.
    """
    n = x.shape[0]
    if rows.shape[0] == 0 or guard_shortfall(x, rows) <= 0.0:
        return False
    x0 = x.copy()
    w = np.empty(n)
    for j in range(n):
        w[j] = 1.0 / (lim[LIM_ACCEL, j] * lim[LIM_ACCEL, j])
    g = np.empty(n)
    H = np.empty((n, n))
    free = np.empty(n, dtype=np.int64)
    step = np.empty(n)
    trial = np.empty(n)
    f = _guard_cost(x, x0, w, rows)
    for _ in range(GUARD_ITERATIONS):
        # gradient and (generalised) Hessian of the pieces active at x
        for j in range(n):
            g[j] = w[j] * (x[j] - x0[j])
            for k in range(n):
                H[j, k] = w[j] if j == k else 0.0
        for k in range(rows.shape[0]):
            r = rows[k, n]
            for j in range(n):
                r -= rows[k, j] * x[j]
            if r > 0.0:
                for j in range(n):
                    g[j] -= GUARD_WEIGHT * r * rows[k, j]
                    for i in range(n):
                        H[j, i] += GUARD_WEIGHT * rows[k, j] * rows[k, i]
        # the bounds held: at (within eps of) a bound with the descent pointing out of the
        # box, eps = min(eps0, |x - clip(x - D g)|) with D = diag(H)⁻¹ (Bertsekas's ε-active
        # set: a joint a hair inside its bound would otherwise stall the step)
        eps = 0.0
        for j in range(n):
            eps = max(eps, abs(x[j] - min(max(x[j] - g[j] / H[j, j], lo[j]), hi[j])))
        m = 0
        for j in range(n):
            e = min(eps, 1e-3 * lim[LIM_ACCEL, j])
            held = (x[j] <= lo[j] + e and g[j] > 0.0) or (x[j] >= hi[j] - e and g[j] < 0.0)
            if not held:
                free[m] = j
                m += 1
        A = np.empty((m, m))
        r = np.empty(m)
        y = np.empty(m)
        for a in range(m):
            r[a] = -g[free[a]]
            for b in range(m):
                A[a, b] = H[free[a], free[b]]
        _solve_spd(A, r, y)
        for j in range(n):   # the held ones: a diagonally scaled gradient step (to the bound)
            step[j] = -g[j] / H[j, j]
        for a in range(m):
            step[free[a]] = y[a]
        alpha = 1.0
        moved = False
        for _ls in range(30):
            slope = 0.0
            for j in range(n):
                trial[j] = min(max(x[j] + alpha * step[j], lo[j]), hi[j])
                slope += g[j] * (trial[j] - x[j])
            ft = _guard_cost(trial, x0, w, rows)
            if ft <= f + 1e-4 * slope:
                moved = True
                break
            alpha *= 0.5
        if not moved:
            break
        change = 0.0
        for j in range(n):
            change = max(change, abs(trial[j] - x[j]) / lim[LIM_ACCEL, j])
            x[j] = trial[j]
        f = ft
        if change < 1e-9:
            break
    return True


@numba.njit(**_JIT)
def shape_acceleration(qdd_a, qdd_s, q, v, M, c, lim, sp, rows, out):  # pragma: no cover
    """q̈ within the robot's limits from its avoidance and sync parts (module docstring).

    qdd_a: J⁺(W - J̇q̇) + u_c; qdd_s: J⁺ U_sync; c = h + b_f q̇ (the torque at q̈ = 0);
    rows: the clearance guard's rows (K, n + 1), kept last (`clearance_guard`, with
    sp[SP_GUARD_ON]).
    Writes q̈ into out; returns (s_avoid, s_sync, limit code: CLEARANCE_CODE when the guard
    moved q̈). With the layer off (sp[SP_ON] == 0): q̈ = qdd_a + qdd_s, (1, 1, -1).
    """
    n = q.shape[0]
    if sp[SP_ON] == 0.0:
        for j in range(n):
            out[j] = qdd_a[j] + qdd_s[j]
        return 1.0, 1.0, -1.0
    lo, hi = np.empty(n), np.empty(n)
    klo, khi = np.empty(n, dtype=np.int64), np.empty(n, dtype=np.int64)
    joint_bounds(q, v, lim, sp, lo, hi, klo, khi)
    s_a, s_s, code = _scale(qdd_a, qdd_s, v, M, c, lim, sp, lo, hi, klo, khi, out)
    if sp[SP_GUARD_ON] != 0.0 and rows.shape[0] and clearance_guard(out, rows, lo, hi, lim):
        code = float(CLEARANCE_CODE)
    return s_a, s_s, code


@numba.njit(**_JIT)
def _scale(qdd_a, qdd_s, v, M, c, lim, sp, lo, hi, klo, khi, out):  # pragma: no cover
    """The scalings of the module docstring (3.) within the bounds lo, hi (kinds klo, khi)."""
    n = v.shape[0]
    tmax = lim[LIM_EFFORT]
    brake = np.empty(n)
    tb = sp[SP_BRAKE_TIME]
    for j in range(n):
        brake[j] = min(max(-v[j] / tb, lo[j]), hi[j])
    d = np.empty(n)
    for j in range(n):
        d[j] = qdd_a[j] - brake[j]
    s_a, kind, joint = scale_into(brake, d, lo, hi, klo, khi, M, c, tmax)
    if s_a < 1.0:
        # avoidance alone does not fit: the whole law toward the brake point (its parts may
        # cancel, then it fits as is; dropping the sync part here switched the motion on
        # and off every few ticks)
        for j in range(n):
            d[j] = qdd_a[j] + qdd_s[j] - brake[j]
        s_t, kind, joint = scale_into(brake, d, lo, hi, klo, khi, M, c, tmax)
        for j in range(n):
            out[j] = brake[j] + s_t * d[j]
        return s_t, s_t, float(kind * 8 + joint) if kind != KIND_NONE else -1.0
    s_s, kind, joint = scale_into(qdd_a, qdd_s, lo, hi, klo, khi, M, c, tmax)
    for j in range(n):
        out[j] = qdd_a[j] + s_s * qdd_s[j]
    return 1.0, s_s, float(kind * 8 + joint) if kind != KIND_NONE else -1.0
