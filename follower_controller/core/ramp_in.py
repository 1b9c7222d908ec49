"""Ramp-in of the desired pose after dyssynchrony (DESIGN.md 2.1, section 3).

At start and when a stale leader reference resumes, the desired pose is the reference plus an
offset from where the follower is that decays to zero over T with bounded acceleration
(`make_ramp`); `fast_kernels.ramp_rows` evaluates it every tick. The thesis has no ramp: it
starts synchronized.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import pinocchio as pin

from cell.core.sync_reference import tool_state_from_rows, tool_state_rows, ToolState
from follower_controller.core.fast_kernels import ramp_rows

# Extrema of the quintic blend on [0, 1]: max |H0''| = 10/sqrt(3), max |H1''|.
_H0DD_MAX = 10.0 / math.sqrt(3.0)
_H1DD_MAX = 3.95


class RampOffset(NamedTuple):
    """Ramp-in from a start pose to the reference (dyssynchrony, DESIGN 2.1 / section 3).

    The desired pose is the reference plus an offset that decays smoothly to zero:
    p = p_ref + δ0 H0(u) + T δ̇0 H1(u) and R = R_ref Exp(H0(u) ξ0), u = (t - t0)/T, with the
    quintic Hermite bases H0 (1 -> 0) and H1 (slope 1 -> 0), zero acceleration at both ends.

    Attributes:
        t0_s: start time [s].
        duration_s: T [s].
        dp0: δ0 = p_start - p_ref(t0) [m].
        dv0: δ̇0 = v_start - v_ref(t0) [m/s].
        xi0: ξ0 = Log(R_ref(t0)ᵀ R_start), in the reference frame [rad].
    """

    t0_s: float
    duration_s: float
    dp0: np.ndarray
    dv0: np.ndarray
    xi0: np.ndarray


# -- ramp-in (dyssynchrony) -------------------------------------------------------------------


def make_ramp(t0_s: float, position: np.ndarray, velocity: np.ndarray, rotation: np.ndarray,
              ref: ToolState, *, min_duration_s: float, accel_max_mps2: float,
              angular_accel_max_radps2: float) -> RampOffset | None:
    """Ramp from a start pose/velocity to the reference; None if disabled (duration 0).

    The duration is the longest of `min_duration_s` and the times that keep the offset's
    acceleration below the limits: 5.77 |δ0| / T² + 3.95 |δ̇0| / T ≤ a_max and
    5.77 |ξ0| / T² ≤ α_max (5.77 = max |H0''|, 3.95 = max |H1''| on [0, 1]).
    """
    if min_duration_s <= 0.0:
        return None
    dp0 = np.asarray(position, float) - ref.position
    dv0 = np.asarray(velocity, float) - ref.linear_velocity
    xi0 = pin.log3(ref.rotation.T @ rotation)
    a_p = float(np.linalg.norm(dp0))
    b_v = _H1DD_MAX * float(np.linalg.norm(dv0))
    # |δ0| H0''max / T² + |δ̇0| H1''max / T ≤ a_max, solved for T.
    T_lin = (b_v + math.sqrt(b_v * b_v + 4.0 * accel_max_mps2 * _H0DD_MAX * a_p)) / (
        2.0 * accel_max_mps2)
    T = max(min_duration_s, T_lin,
            math.sqrt(_H0DD_MAX * float(np.linalg.norm(xi0)) / angular_accel_max_radps2))
    return RampOffset(float(t0_s), T, dp0, dv0, np.asarray(xi0, float))


def apply_ramp_rows(ref: np.ndarray, ramp: RampOffset, t_s: float
                    ) -> tuple[np.ndarray, bool]:
    """`apply_ramp` on packed tool rows (`cell.core.sync_reference`): (rows, running).

    The ramped rows are fresh; past the ramp the reference rows themselves come back.
    """
    T = ramp.duration_s
    u = (t_s - ramp.t0_s) / T
    if u >= 1.0:
        return ref, False
    out = np.empty((8, 3))
    ramp_rows(ref, ramp.dp0, ramp.dv0, ramp.xi0, T, max(u, 0.0), out)
    return out, True


def apply_ramp(ref: ToolState, ramp: RampOffset, t_s: float) -> tuple[ToolState, bool]:
    """The ramped desired tool state at t_s and whether the ramp is still running.

    u = (t - t0)/T clipped at 0; p = p_ref + δ0 H0 + T δ̇0 H1, v = v_ref + δ0 H0'/T + δ̇0 H1',
    a = a_ref + δ0 H0''/T² + δ̇0 H1''/T, R = R_ref Exp(H0 ξ0), ω = ω_ref + (H0'/T) R_ref ξ0,
    α = α_ref + (H0''/T²) R_ref ξ0 + (H0'/T) ω_ref × R_ref ξ0 (`fast_kernels.ramp_rows`).
    """
    rows, running = apply_ramp_rows(tool_state_rows(ref), ramp, t_s)
    return (tool_state_from_rows(rows) if running else ref), running
