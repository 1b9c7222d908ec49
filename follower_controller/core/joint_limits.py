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
   law, with the joints its bounds cut fixed at them and the others taking over their
   share of the task acceleration J q̈* (`redistribute`: saturation in the null space,
   Flacco et al. 2015), toward the brake point: s = the largest s in [0, 1] with
   q̈_b + s (q̈_r - q̈_b) in the set, q̈ = q̈_b + s (q̈_r - q̈_b), reported as
   s_a = s_s = s (the two parts often cancel in part, a repulsion against the PD pulling
   toward a reference behind the obstacle, so q̈* may fit where q̈_a alone does not; and
   an arm with A1 at its limit still moves its tool away with A2-A6).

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
KIND_NONE, KIND_ACCEL, KIND_SPEED, KIND_POSITION, KIND_TORQUE = 0, 1, 2, 3, 4
KIND_NAMES = ('none', 'acceleration', 'speed', 'position', 'torque')
# safety parameters (SP_* offsets of `safety_parameters`)
SP_ON, SP_MARGIN, SP_HORIZON, SP_BRAKE_FRACTION, SP_BRAKE_TIME, SP_PERIOD = range(6)
SP_SIZE = 6


def safety_parameters(cfg, period_s: float = 1e-3) -> np.ndarray:
    """The ControllerConfig numbers of the joint-limit layer (SP_* offsets).

    The period (the time a command is held, [s]) is written per tick by the controller.
    """
    return np.array([1.0 if cfg.joint_safety else 0.0, cfg.joint_limit_margin_rad,
                     cfg.joint_velocity_horizon_s, cfg.joint_brake_fraction,
                     cfg.joint_brake_time_s, period_s], dtype=float)


def limit_code(kind: int, joint: int) -> int:
    """The code of a binding constraint: kind * 8 + joint (-1: none)."""
    return -1 if kind == KIND_NONE else kind * 8 + joint


def describe_limit(code: float) -> str:
    """'A5 position' for a limit code, '' for none (-1)."""
    c = int(code)
    if c < 0:
        return ''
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


# damping of the redistribution's least squares (k of J_F J_Fᵀ + k I, as dls_damping)
REDISTRIBUTE_DAMPING = 1e-3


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


@numba.njit(**_JIT)
def redistribute(target, J, lo, hi, fixed):  # pragma: no cover (compiled)
    """Joints cut by their bounds are fixed there; the others take over their share of the task.

    Saturation in the null space at the acceleration level (Flacco, De Luca and Khatib,
    "Control of redundant robots under hard joint constraints", 2015), for one task: the
    task acceleration asked, a = J q̈*, is kept as far as the free joints can give it. The
    most violated joint is fixed at its bound, the free joints restart from q̈* and move by
    the damped least squares of the task residual, Δ = J_Fᵀ (J_F J_Fᵀ + k I)⁻¹ (a - J q̈),
    until no free joint is outside its bounds (at most n rounds). Returns the new q̈;
    fixed (n,) marks the fixed joints (1.0).
    """
    n = target.shape[0]
    m = J.shape[0]
    x = target.copy()
    a = np.zeros(m)
    for i in range(m):
        for j in range(n):
            a[i] += J[i, j] * target[j]
    for j in range(n):
        fixed[j] = 0.0
    A = np.empty((m, m))
    r = np.empty(m)
    y = np.empty(m)
    for _ in range(n):
        jw, worst = -1, 0.0
        for j in range(n):
            if fixed[j] == 0.0:
                viol = max(x[j] - hi[j], lo[j] - x[j])
                if viol > worst:
                    jw, worst = j, viol
        if jw < 0:
            break
        fixed[jw] = 1.0
        for j in range(n):
            x[j] = min(max(x[j], lo[j]), hi[j]) if fixed[j] != 0.0 else target[j]
        for i in range(m):
            acc = a[i]
            for j in range(n):
                acc -= J[i, j] * x[j]
            r[i] = acc
            for k in range(m):
                acc = 0.0
                for j in range(n):
                    if fixed[j] == 0.0:
                        acc += J[i, j] * J[k, j]
                A[i, k] = acc + (REDISTRIBUTE_DAMPING if i == k else 0.0)
        _solve_spd(A, r, y)
        for j in range(n):
            if fixed[j] == 0.0:
                acc = 0.0
                for i in range(m):
                    acc += J[i, j] * y[i]
                x[j] += acc
    return x


@numba.njit(**_JIT)
def shape_acceleration(qdd_a, qdd_s, q, v, M, c, lim, sp, J, out):  # pragma: no cover
    """q̈ within the robot's limits from its avoidance and sync parts (module docstring).

    qdd_a: J⁺(W - J̇q̇) + u_c; qdd_s: J⁺ U_sync; c = h + b_f q̇ (the torque at q̈ = 0);
    J: the task Jacobian (for `redistribute`).
    Writes q̈ into out; returns (s_avoid, s_sync, limit code). With the layer off
    (sp[SP_ON] == 0): q̈ = qdd_a + qdd_s, (1, 1, -1).
    """
    n = q.shape[0]
    if sp[SP_ON] == 0.0:
        for j in range(n):
            out[j] = qdd_a[j] + qdd_s[j]
        return 1.0, 1.0, -1.0
    lo, hi = np.empty(n), np.empty(n)
    klo, khi = np.empty(n, dtype=np.int64), np.empty(n, dtype=np.int64)
    joint_bounds(q, v, lim, sp, lo, hi, klo, khi)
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
        # (the joints its bounds cut are fixed there, the others keep the task: redistribute)
        for j in range(n):
            d[j] = qdd_a[j] + qdd_s[j]
        fixed = np.empty(n)
        x = redistribute(d, J, lo, hi, fixed)
        for j in range(n):
            d[j] = x[j] - brake[j]
        s_t, kind, joint = scale_into(brake, d, lo, hi, klo, khi, M, c, tmax)
        for j in range(n):
            out[j] = brake[j] + s_t * d[j]
        if kind == KIND_NONE:   # it fits once redistributed: name the first joint fixed
            for j in range(n):
                if fixed[j] != 0.0:
                    kind = klo[j] if x[j] <= lo[j] else khi[j]
                    joint = j
                    break
        return s_t, s_t, float(kind * 8 + joint) if kind != KIND_NONE else -1.0
    s_s, kind, joint = scale_into(qdd_a, qdd_s, lo, hi, klo, khi, M, c, tmax)
    for j in range(n):
        out[j] = qdd_a[j] + s_s * qdd_s[j]
    return 1.0, s_s, float(kind * 8 + joint) if kind != KIND_NONE else -1.0
