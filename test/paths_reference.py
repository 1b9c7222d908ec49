"""The leader paths' profiles and rotation chain in numpy: oracles of leader_sim/core/_paths.cpp.

The paths evaluate in C++ (`_paths.profile`, `_paths.chain`, `_paths.Path`); this module
writes their equations (leader_sim/core/paths.py module docstring) down again on numpy
arrays and Python floats, in the order in which the C++ sums them, so that test_paths'
comparisons are bitwise where numpy's 3x3 products round as the C++ emulates them, and
within rounding elsewhere (`test_paths._same`):

    p(τ) = c + Σ_j A_j sin(ω_j τ + φ_j),  p' = Σ_j ω_j cos(.) A_j,  p'' = −Σ_j ω_j² sin(.) A_j
    θ(τ) = θ_0 + Σ_j a_j sin(ω_j τ + φ_j) and its τ-derivatives θ', θ''
    R = C_0 Exp(a_1 θ_1) C_1 Exp(a_2 θ_2) ...  (Exp: Rodrigues),  u_k = F_{k−1} a_k,
        ω' ← ω' + (ω × u_k) θ_k' + u_k θ_k'',  ω ← ω + u_k θ_k'
    warped time τ(t): v = p' τ', ω = w τ', a = p'' τ'² + p' τ'', α = w' τ'² + w τ''
"""

from __future__ import annotations

import math

import numpy as np


def sinusoids(centre: np.ndarray, A: np.ndarray, omegas: np.ndarray, phases: np.ndarray,
              tau: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(p, p', p'') of p(τ) = centre + Σ_j A_j sin(ω_j τ + φ_j), A (k, 3)."""
    p, dp, ddp = np.zeros(3), np.zeros(3), np.zeros(3)
    for a, w, ph in zip(np.asarray(A, dtype=float).reshape(-1, 3), omegas.tolist(),
                        phases.tolist()):
        x = w * tau + ph
        s, c = math.sin(x), math.cos(x)
        p = p + s * a
        dp = dp + (c * w) * a
        ddp = ddp + (s * w * w) * a
    return centre + p, dp, -ddp


def sines(amplitudes: np.ndarray, omegas: np.ndarray, phases: np.ndarray, offset: float,
          tau: float) -> tuple[float, float, float]:
    """(θ, θ', θ'') of θ(τ) = offset + Σ_j a_j sin(ω_j τ + φ_j)."""
    th, dth, ddth = float(offset), 0.0, 0.0
    for a, w, ph in zip(amplitudes.tolist(), omegas.tolist(), phases.tolist()):
        x = w * tau + ph
        s, c = math.sin(x), math.cos(x)
        th += a * s
        dth += a * w * c
        ddth -= a * w * w * s
    return th, dth, ddth


def exp_so3(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues: the rotation by `angle` [rad] about the unit `axis`."""
    x, y, z = (float(a) for a in axis)
    s, c = math.sin(angle), math.cos(angle)
    t = 1.0 - c
    return np.array([[c + t * x * x, t * x * y - s * z, t * x * z + s * y],
                     [t * x * y + s * z, c + t * y * y, t * y * z - s * x],
                     [t * x * z - s * y, t * y * z + s * x, c + t * z * z]])


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The cross product a × b of 3-vectors."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2],
                     a[0] * b[1] - a[1] * b[0]])


def chain(factors: tuple, tau: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(R, ω, ω') of a rotation chain at τ.

    The factors are constant 3x3 arrays or (axis, θ) pairs, θ with the fields of
    paths.ScalarSines (amplitudes, omegas, phases, offset).
    """
    F, w, dw = None, np.zeros(3), np.zeros(3)
    for f in factors:
        if isinstance(f, np.ndarray):
            F = f.copy() if F is None else F.dot(f)
            continue
        axis, theta = f
        th, dth, ddth = sines(theta.amplitudes, theta.omegas, theta.phases, theta.offset, tau)
        G = np.eye(3) if F is None else F
        u = G.dot(axis)
        dw = dw + cross(w, u) * dth + u * ddth
        w = w + u * dth
        F = G.dot(exp_so3(axis, th))
    return (np.eye(3) if F is None else F), w, dw


def warp_derivatives(dp: np.ndarray, ddp: np.ndarray, w: np.ndarray, dw: np.ndarray,
                     d1: float, d2: float) -> tuple[np.ndarray, ...]:
    """(v, ω, a, α) of a path in warped time τ(t), τ' = d1, τ'' = d2."""
    d11 = d1 * d1
    return dp * d1, w * d1, ddp * d11 + dp * d2, dw * d11 + w * d2
