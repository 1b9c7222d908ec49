"""The synchronization reference: the leader's tool state composed with the cell offset.

DESIGN.md section 1: the follower's desired tool pose is the leader tool pose composed with
the synchronization offset of config/cell.yaml; its twist and acceleration follow by
rigid-body kinematics (the w x r and w x (w x r) terms included). This is the one shared
function that does it, so any leader (simulated, live or a bag) drives any follower.

The composition runs in one compiled kernel (numba) on a packed (8, 3) row block: row 0
position, rows 1-3 rotation, rows 4-7 linear/angular velocity and linear/angular
acceleration (the `ToolState` field order); `tool_state_from_rows` views it as a ToolState.
"""

from __future__ import annotations

from typing import NamedTuple

from cell.core import numba_cache  # noqa: F401 (first: drops stale kernel caches)
import numba
from numba import float64
import numpy as np

_V = float64[:]
_M = float64[:, :]
_F64 = np.dtype(np.float64)


class ToolState(NamedTuple):
    """Pose, twist and acceleration of a tool frame in the world frame.

    position [m], rotation (3x3), linear_velocity [m/s], angular_velocity [rad/s],
    linear_acceleration [m/s^2] (classical: d/dt of the linear velocity),
    angular_acceleration [rad/s^2].
    """

    position: np.ndarray
    rotation: np.ndarray
    linear_velocity: np.ndarray
    angular_velocity: np.ndarray
    linear_acceleration: np.ndarray
    angular_acceleration: np.ndarray


def tool_state_from_rows(rows: np.ndarray) -> ToolState:
    """The ToolState whose fields are views of a packed (8, 3) row block (module docstring).

    Built by tuple.__new__: the NamedTuple's own __new__ is Python code (per-tick callers).
    """
    return tuple.__new__(ToolState, (rows[0], rows[1:4], rows[4], rows[5], rows[6], rows[7]))


def tool_state_rows(ts: ToolState) -> np.ndarray:
    """Pack a ToolState into a fresh (8, 3) row block (the inverse of the above)."""
    out = np.empty((8, 3))
    out[0] = ts.position
    out[1:4] = ts.rotation
    out[4] = ts.linear_velocity
    out[5] = ts.angular_velocity
    out[6] = ts.linear_acceleration
    out[7] = ts.angular_acceleration
    return out


_BAD_SHAPE = -1.0  # `_compose_kernel`'s error for inputs of the wrong shape


@numba.njit(float64(_V, _M, _V, _V, _V, _V, _M, _M), cache=True, error_model='numpy')
def _compose_kernel(p, R, v, w, a, al, offset, out):  # pragma: no cover (compiled)
    """`compose_offset` into `out` (8, 3); returns the orthonormality error of R.

    The error is Σ_{i ≤ j} |(RᵀR - I)_ij|, or inf when any input entry is not finite;
    _BAD_SHAPE when a vector is not (3,), R not (3, 3) or the offset not (4, 4) (checked
    here: the same checks in Python cost more than the whole kernel).
    """
    if (p.shape[0] != 3 or v.shape[0] != 3 or w.shape[0] != 3 or a.shape[0] != 3
            or al.shape[0] != 3 or R.shape[0] != 3 or R.shape[1] != 3 or out.shape[0] != 8
            or out.shape[1] != 3 or offset.shape[0] != 4 or offset.shape[1] != 4):
        return _BAD_SHAPE
    o0, o1, o2 = offset[0, 3], offset[1, 3], offset[2, 3]
    r0 = R[0, 0] * o0 + R[0, 1] * o1 + R[0, 2] * o2
    r1 = R[1, 0] * o0 + R[1, 1] * o1 + R[1, 2] * o2
    r2 = R[2, 0] * o0 + R[2, 1] * o1 + R[2, 2] * o2
    for i in range(3):
        for j in range(3):
            out[1 + i, j] = (R[i, 0] * offset[0, j] + R[i, 1] * offset[1, j]
                             + R[i, 2] * offset[2, j])
    w0, w1, w2 = w[0], w[1], w[2]
    x0 = w1 * r2 - w2 * r1           # w x r_w
    x1 = w2 * r0 - w0 * r2
    x2 = w0 * r1 - w1 * r0
    out[0, 0], out[0, 1], out[0, 2] = p[0] + r0, p[1] + r1, p[2] + r2
    out[4, 0], out[4, 1], out[4, 2] = v[0] + x0, v[1] + x1, v[2] + x2
    out[5, 0], out[5, 1], out[5, 2] = w0, w1, w2
    out[6, 0] = a[0] + (al[1] * r2 - al[2] * r1) + (w1 * x2 - w2 * x1)
    out[6, 1] = a[1] + (al[2] * r0 - al[0] * r2) + (w2 * x0 - w0 * x2)
    out[6, 2] = a[2] + (al[0] * r1 - al[1] * r0) + (w0 * x1 - w1 * x0)
    out[7, 0], out[7, 1], out[7, 2] = al[0], al[1], al[2]
    total = 0.0
    for i in range(3):
        s = 0.0
        for j in range(3):
            s += R[i, j]
        total += s
    for x in (p, v, w, a, al):
        total += (x[0] + x[1]) + x[2]
    if not np.isfinite(total):
        return np.inf
    err = 0.0
    for i in range(3):
        for j in range(i, 3):
            c = R[0, i] * R[0, j] + R[1, i] * R[1, j] + R[2, i] * R[2, j]
            err += abs(c - 1.0) if i == j else abs(c)
    return err


def _f64(x: np.ndarray) -> np.ndarray:
    return x if type(x) is np.ndarray and x.dtype == _F64 else np.asarray(x, dtype=float)


def compose_offset_rows(leader: ToolState, offset: np.ndarray) -> tuple[np.ndarray, float]:
    """`compose_offset` as a fresh packed (8, 3) row block, and the error of the rotation.

    Returns:
        (rows, err): err = Σ_{i ≤ j} |(RᵀR - I)_ij| of the leader rotation R, inf when any
        leader entry is not finite (the caller decides what is a usable reference).

    Raises:
        ValueError: a vector is not (3,), the rotation not (3, 3) or the offset not (4, 4).
    """
    p, R, v, w, a, al = leader
    out = np.empty((8, 3))
    try:
        err = _compose_kernel(p, R, v, w, a, al, offset, out)
    except TypeError:  # not float64 arrays of the right dimensions: convert once
        p, R, v, w, a, al, off = (_f64(x) for x in (p, R, v, w, a, al, offset))
        if (p.ndim != 1 or v.ndim != 1 or w.ndim != 1 or a.ndim != 1 or al.ndim != 1
                or R.ndim != 2 or off.ndim != 2):
            err = _BAD_SHAPE
        else:
            err = _compose_kernel(p, R, v, w, a, al, off, out)
    if err == _BAD_SHAPE:
        raise ValueError('a tool state needs (3,) vectors and a (3, 3) rotation, the offset '
                         'a (4, 4) transform')
    return out, err


def compose_offset(leader: ToolState, offset: np.ndarray) -> ToolState:
    """Desired follower tool state = leader tool state composed with a fixed offset.

    Args:
        leader: leader tool state in the world frame.
        offset: 4x4 transform of the desired follower tool in the leader tool frame.

    Returns:
        The desired follower tool state: p_d = p + R r, R_d = R R_o, v_d = v + w x r_w,
        w_d = w, a_d = a + alpha x r_w + w x (w x r_w), alpha_d = alpha, r_w = R r
        (fresh arrays, views of one packed row block).
    """
    return tool_state_from_rows(compose_offset_rows(leader, offset)[0])
