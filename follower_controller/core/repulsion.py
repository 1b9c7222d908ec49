"""The repulsion fields of one pair (thesis 5.1, 5.3-5.4), as the controller's kernels use them.

Magnitudes are accelerations [m/s^2] of the robot point a pair acts on (the closed loop is a
unit mass after feedback linearization, 5.30-5.33); `fast_kernels` compiles these two
functions with numba and applies F = |F| n at the pair's point (`obstacle_forces`,
`arm_forces`) and maps it to the joints (5.29, 5.33: `group_wrenches`).

- distance field (5.1): |F| = η (1/d - 1/ρ₀) / d² for d <= ρ₀, else 0;
- time to collision (5.3-5.4): T_c = -d / ḋ, |F| = η (1/T_c - 1/T₀) / T_c² for
  0 < T_c <= T₀, else 0 (zero for a receding obstacle), plus an optional distance guard.

Every magnitude is saturated (max_mps2); d <= 0 (touching or inside) gives the saturated
value, so nothing is ever inf or NaN. The laws as printed (unbounded as d -> 0) are these
for max_mps2 = inf. The vectorized numpy transcription the tests compare with is
test/repulsion_reference.py.
"""

from __future__ import annotations


def distance_field_scalar(d: float, rho0_m: float, eta: float, max_mps2: float) -> float:
    """`distance_field` (5.1) for one float."""
    if d > rho0_m:
        return 0.0
    if d <= 1e-100:   # touching/inside, or so close that 1/d³ overflows
        return max_mps2
    return min(max_mps2, eta * (1.0 / d - 1.0 / rho0_m) / (d * d))


def ttc_field_scalar(d: float, d_dot: float, ttc0_s: float, eta: float, max_mps2: float,
                     guard_rho0_m: float = 0.0, guard_eta: float = 0.0) -> float:
    """`ttc_field` (5.3-5.4, with the optional distance guard) for one pair of floats."""
    if d <= 0.0:
        return max_mps2
    f = 0.0
    if d_dot < 0.0:
        tc = d / -d_dot
        if tc <= ttc0_s:
            f = max_mps2 if tc <= 1e-100 else eta * (1.0 / tc - 1.0 / ttc0_s) / (tc * tc)
    if guard_rho0_m > 0.0 and d <= guard_rho0_m:
        f += max_mps2 if d <= 1e-100 else guard_eta * (1.0 / d - 1.0 / guard_rho0_m) / (d * d)
    return min(f, max_mps2)
