"""Test oracle: repulsive fields and their mapping to the joints in numpy, not shipped.

Thesis 5.1, 5.3-5.4, 5.33, 6.98.

The controller runs these once, in `follower_controller.core.repulsion` (the scalar fields)
and `follower_controller.core.fast_kernels` (the mapping, the joint-limit band); see
docs/equations.md.


Forces here are accelerations [m/s^2] of the point they act on (the closed loop is a unit
mass after feedback linearization, 5.30-5.33). A pair force acts at the robot's closest
point p along the unit normal n (from the obstacle to the robot), F = |F|(d, ḋ) n.

Fields (vectorized over pairs):

- distance (5.1): |F| = η (1/d - 1/ρ₀) / d² for d ≤ ρ₀, else 0;
- time to collision (5.3-5.4): T_c = -d / ḋ, |F| = η (1/T_c - 1/T₀) / T_c² for
  0 < T_c ≤ T₀, else 0 (zero for a receding obstacle, ḋ ≥ 0);
- joint limits (6.98), joint space: u_i = η (1/Δ - 1/ρ₀)/Δ² away from a limit Δ < ρ₀ away.
  (6.98 prints the first term with a minus sign, which would pull q toward q_min; the
  push-away sign is used.)

Every magnitude is saturated (`max_mps2`); d ≤ 0 (touching or inside) gives the saturated
value, so nothing is ever inf or NaN. The mathematical laws (unbounded as d → 0) hold for
`max_mps2 = inf`.

Mapping (5.29, 5.33): a force F at a point p of a body adds J_pᵀ F to the generalized
force; J_pᵀ F = J_worldᵀ [F; p × F] restricted to the joints that support the body, with
J_world the spatial (world-origin) joint Jacobian columns Pinocchio keeps in `data.J`.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

# the scalar fields, as shipped (the vectorized ones here are checked against them)
from follower_controller.core.repulsion import (  # noqa: F401
    distance_field_scalar, ttc_field_scalar)

_EPS = 1e-12
# Levi-Civita symbol: (a x b)_i = eps_ijk a_j b_k (np.cross costs ~10-40 µs per call here).
_LEVI_CIVITA = np.zeros((3, 3, 3))
_LEVI_CIVITA[0, 1, 2] = _LEVI_CIVITA[1, 2, 0] = _LEVI_CIVITA[2, 0, 1] = 1.0
_LEVI_CIVITA[0, 2, 1] = _LEVI_CIVITA[2, 1, 0] = _LEVI_CIVITA[1, 0, 2] = -1.0


class SegmentPairs(NamedTuple):
    """Closest points of segment pairs (capsule axes) and the signed surface clearance.

    Attributes:
        distance: |p_a - p_b| - r_a - r_b [m] (negative: the capsules overlap).
        point_a: closest point on segment a (K, 3) [m].
        point_b: closest point on segment b (K, 3) [m].
        normal: unit vector from b to a (K, 3) (a fixed perpendicular when the axes meet).
    """

    distance: np.ndarray
    point_a: np.ndarray
    point_b: np.ndarray
    normal: np.ndarray


def cross_rows(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross products of (K, 3) arrays (or one (3,) against (K, 3))."""
    return np.einsum('ijk,...j,...k->...i', _LEVI_CIVITA, a, b)


# -- fields -----------------------------------------------------------------------------------


def distance_field(d: np.ndarray, *, rho0_m: float, eta: float,
                   max_mps2: float = np.inf) -> np.ndarray:
    """Magnitude of the distance field (5.1) [m/s^2], zero beyond ρ₀, saturated at max."""
    d = np.asarray(d, dtype=float)
    inside = d <= 0.0
    ds = np.where(inside, 1.0, d)
    with np.errstate(over='ignore', divide='ignore', invalid='ignore'):
        f = eta * (1.0 / ds - 1.0 / rho0_m) / (ds * ds)
    f = np.where(d > rho0_m, 0.0, np.minimum(f, max_mps2))
    return np.where(inside, max_mps2 if np.isfinite(max_mps2) else np.inf, f)


def time_to_collision(d: np.ndarray, d_dot: np.ndarray) -> np.ndarray:
    """T_c = -d / ḋ (5.3) [s]; +inf when ḋ ≥ 0 (parallel or receding)."""
    d = np.asarray(d, dtype=float)
    dd = np.asarray(d_dot, dtype=float)
    closing = dd < 0.0
    return np.where(closing, d / np.where(closing, -dd, 1.0), np.inf)


def ttc_field(d: np.ndarray, d_dot: np.ndarray, *, ttc0_s: float, eta: float,
              max_mps2: float = np.inf, guard_rho0_m: float = 0.0,
              guard_eta: float = 0.0) -> np.ndarray:
    """Magnitude of the time-to-collision field (5.4) [m/s^2].

    Zero for T_c > T₀ and for receding or parallel motion (ḋ ≥ 0). With `guard_rho0_m` >
    0, a distance field (5.1) with that ρ₀ and `guard_eta` is added close to the surface,
    so a slow approach with a noisy ḋ still meets a barrier. d ≤ 0 gives the maximum.
    """
    d = np.asarray(d, dtype=float)
    tc = time_to_collision(d, d_dot)
    active = (tc > 0.0) & (tc <= ttc0_s)
    tcs = np.where(active, tc, 1.0)
    with np.errstate(over='ignore', divide='ignore', invalid='ignore'):
        f = np.where(active, eta * (1.0 / tcs - 1.0 / ttc0_s) / (tcs * tcs), 0.0)
    if guard_rho0_m > 0.0:
        f = f + distance_field(d, rho0_m=guard_rho0_m, eta=guard_eta)
    f = np.minimum(f, max_mps2)
    return np.where(d <= 0.0, max_mps2 if np.isfinite(max_mps2) else np.inf, f)


def joint_limit_repulsion(q: np.ndarray, lower: np.ndarray, upper: np.ndarray, *,
                          rho0_rad: float, eta: float,
                          max_radps2: float = np.inf) -> np.ndarray:
    """Joint-space repulsion from the position limits (6.98) [rad/s^2], added to q̈.

    Positive (away) near the lower limit, negative near the upper one; at or beyond a limit
    the saturated value pushes back.
    """
    q = np.asarray(q, dtype=float)
    lo = distance_field(q - lower, rho0_m=rho0_rad, eta=eta, max_mps2=max_radps2)
    hi = distance_field(upper - q, rho0_m=rho0_rad, eta=eta, max_mps2=max_radps2)
    # the band edges are q = lower + ρ₀ and upper - ρ₀ exactly: upper - q can round below ρ₀
    # there (2.0 - 1.8 < 0.2 in floats) and leave a residue of ~1e-16
    lo = np.where(q >= lower + rho0_rad, 0.0, lo)
    hi = np.where(q <= upper - rho0_rad, 0.0, hi)
    return lo - hi


# -- geometry of capsule pairs ----------------------------------------------------------------


def segment_pairs(a0: np.ndarray, a1: np.ndarray, ra: np.ndarray, b0: np.ndarray,
                  b1: np.ndarray, rb: np.ndarray) -> SegmentPairs:
    """Closest points between segments [a0, a1] and [b0, b1] (K pairs), closed form.

    Ericson, Real-Time Collision Detection 5.1.9, vectorized; degenerate (point) segments
    and parallel segments are handled, the normal falls back to a perpendicular of both
    axes (or +z) when the axes intersect.
    """
    d1 = a1 - a0
    d2 = b1 - b0
    r = a0 - b0
    a = np.einsum('ij,ij->i', d1, d1)
    e = np.einsum('ij,ij->i', d2, d2)
    f = np.einsum('ij,ij->i', d2, r)
    c = np.einsum('ij,ij->i', d1, r)
    b = np.einsum('ij,ij->i', d1, d2)
    a_s = np.maximum(a, _EPS)
    e_s = np.maximum(e, _EPS)
    denom = a * e - b * b
    par = denom <= 1e-12 * a_s * e_s
    s = np.where(par, 0.0, np.clip((b * f - c * e) / np.where(par, 1.0, denom), 0.0, 1.0))
    t = (b * s + f) / e_s
    s = np.where(t < 0.0, np.clip(-c / a_s, 0.0, 1.0),
                 np.where(t > 1.0, np.clip((b - c) / a_s, 0.0, 1.0), s))
    t = np.clip(t, 0.0, 1.0)
    # Degenerate segments: a point on a, or on b.
    s = np.where(a <= _EPS, 0.0, s)
    t = np.where(a <= _EPS, np.clip(f / e_s, 0.0, 1.0), t)
    t = np.where(e <= _EPS, 0.0, t)
    s = np.where((e <= _EPS) & (a > _EPS), np.clip(-c / a_s, 0.0, 1.0), s)
    pa = a0 + s[:, None] * d1
    pb = b0 + t[:, None] * d2
    diff = pa - pb
    dist = np.sqrt(np.einsum('ij,ij->i', diff, diff))
    normal = safe_normalize(diff, fallback=cross_rows(d1, d2))
    return SegmentPairs(dist - ra - rb, pa, pb, normal)


def segment_pair(a0: list[float], a1: list[float], b0: list[float], b1: list[float]
                 ) -> tuple[float, list[float], list[float], list[float]]:
    """Closest points of one segment pair, on Python floats.

    Same algorithm as `segment_pairs`, ~15x cheaper than the numpy version for a handful
    of pairs.

    Returns:
        (axis distance |p_a - p_b| [m], p_a, p_b, unit normal from b to a).
    """
    d1 = [a1[0] - a0[0], a1[1] - a0[1], a1[2] - a0[2]]
    d2 = [b1[0] - b0[0], b1[1] - b0[1], b1[2] - b0[2]]
    r = [a0[0] - b0[0], a0[1] - b0[1], a0[2] - b0[2]]
    a = d1[0] * d1[0] + d1[1] * d1[1] + d1[2] * d1[2]
    e = d2[0] * d2[0] + d2[1] * d2[1] + d2[2] * d2[2]
    f = d2[0] * r[0] + d2[1] * r[1] + d2[2] * r[2]
    if a <= _EPS and e <= _EPS:
        s = t = 0.0
    elif a <= _EPS:
        s, t = 0.0, min(1.0, max(0.0, f / e))
    else:
        c = d1[0] * r[0] + d1[1] * r[1] + d1[2] * r[2]
        if e <= _EPS:
            s, t = min(1.0, max(0.0, -c / a)), 0.0
        else:
            b = d1[0] * d2[0] + d1[1] * d2[1] + d1[2] * d2[2]
            denom = a * e - b * b
            s = 0.0 if denom <= 1e-12 * a * e else min(1.0, max(0.0, (b * f - c * e) / denom))
            t = (b * s + f) / e
            if t < 0.0:
                s, t = min(1.0, max(0.0, -c / a)), 0.0
            elif t > 1.0:
                s, t = min(1.0, max(0.0, (b - c) / a)), 1.0
    pa = [a0[0] + s * d1[0], a0[1] + s * d1[1], a0[2] + s * d1[2]]
    pb = [b0[0] + t * d2[0], b0[1] + t * d2[1], b0[2] + t * d2[2]]
    w = [pa[0] - pb[0], pa[1] - pb[1], pa[2] - pb[2]]
    dist = math.sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2])
    if dist <= 1e-9:
        w = [d1[1] * d2[2] - d1[2] * d2[1], d1[2] * d2[0] - d1[0] * d2[2],
             d1[0] * d2[1] - d1[1] * d2[0]]
        n = math.sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2])
        if n <= 1e-9:
            return dist, pa, pb, [0.0, 0.0, 1.0]
        return dist, pa, pb, [w[0] / n, w[1] / n, w[2] / n]
    return dist, pa, pb, [w[0] / dist, w[1] / dist, w[2] / dist]


def safe_normalize(v: np.ndarray, *, fallback: np.ndarray | None = None,
                   tol: float = 1e-9) -> np.ndarray:
    """Row-normalize v (K, 3); rows shorter than tol take the normalized fallback or +z."""
    n = np.sqrt(np.einsum('ij,ij->i', v, v))
    ok = n > tol
    out = v / np.where(ok, n, 1.0)[:, None]
    if np.all(ok):
        return out
    if fallback is not None:
        fb = safe_normalize(np.asarray(fallback, float))
    else:
        fb = np.zeros_like(v)
        fb[:, 2] = 1.0
    return np.where(ok[:, None], out, fb)


# -- mapping to joints (5.29, 5.33) ------------------------------------------------------------


def point_wrenches(points: np.ndarray, forces: np.ndarray) -> np.ndarray:
    """World-origin wrenches [F; p × F] (K, 6) of point forces."""
    return np.concatenate((forces, cross_rows(points, forces)), axis=1)


def generalized_force(J_world: np.ndarray, support: np.ndarray, body: np.ndarray,
                      points: np.ndarray, forces: np.ndarray) -> np.ndarray:
    """Σ_k J_{p_k}ᵀ F_k (5.29): joint-space image of point forces on the robot's bodies.

    Args:
        J_world: spatial joint-Jacobian columns at the world origin (6, nv) (`data.J`).
        support: (B, nv) 0/1 mask: the joints that move body b.
        body: (K,) body index of each force.
        points: (K, 3) application points, world [m].
        forces: (K, 3) forces, world [m/s^2].
    """
    wr = point_wrenches(points, forces)
    return ((wr @ J_world) * support[body]).sum(axis=0)


def body_twists(J_world: np.ndarray, support: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Spatial twists (B, 6) [v_O; ω] at the world origin of the bodies, from q̇.

    The velocity of a point p of body b is v_O + ω × p.
    """
    return (support * v) @ J_world.T


def point_velocities(twists: np.ndarray, body: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Velocities (K, 3) of points fixed on bodies, from `body_twists`."""
    tw = twists[body]
    return tw[:, :3] + cross_rows(tw[:, 3:], points)


def map_to_end_effector(J: np.ndarray, J_p: np.ndarray, F: np.ndarray, *,
                        damping: float = 0.0) -> np.ndarray:
    """W = J⁻ᵀ J_pᵀ F (5.33): a force F at point p as felt by the end effector.

    Dimension-agnostic (the thesis' planar example 5.35-5.36 uses 2x2 Jacobians). With
    `damping` > 0 the damped inverse is used: J⁺ᵀ = (J Jᵀ + λ² I)⁻¹ J.
    """
    n = J.shape[0]
    A = J @ J.T + (damping * damping) * np.eye(n)
    return np.linalg.solve(A, J @ (J_p.T @ F))
