"""What every obstacle field goes through: :class:`ObstacleSpecError`, validated conversions.

Numbers, vectors, unit vectors, rigid poses, config mappings and their keys, unit quaternions:
each check raises an :class:`ObstacleSpecError` naming the field.
"""

from __future__ import annotations

import math
from typing import Any, Mapping, Sequence

import numpy as np

from cell.core.transforms import matrix_to_quat

# A marker quaternion whose norm differs from 1 by more than this is rejected [-].
QUATERNION_NORM_TOL = 1e-3

ZERO3 = (0.0, 0.0, 0.0)

_MISSING = object()


class ObstacleSpecError(ValueError):
    """An obstacle, shape, motion or marker is invalid; the message names the field.

    Attributes:
        field: dotted path of the offending field, e.g. ``obstacles[2].shape.radius_m``.
        problem: what is wrong, e.g. ``must be > 0``.
        value: the offending value (``None`` if not applicable).
    """

    def __init__(self, field: str, problem: str, value: object = _MISSING) -> None:
        """Build the error; the message is ``'<field> <problem>, got <value>'``."""
        self.field = field
        self.problem = problem
        self.value = None if value is _MISSING else value
        self._has_value = value is not _MISSING
        text = f'{field} {problem}'
        if self._has_value:
            text += f', got {value!r}'
        super().__init__(text)

    def with_prefix(self, prefix: str) -> ObstacleSpecError:
        """Return the same error with ``prefix`` prepended to the field path."""
        joined = f'{prefix}.{self.field}' if self.field else prefix
        if self.field.startswith('['):
            joined = f'{prefix}{self.field}'
        err = ObstacleSpecError(joined, self.problem,
                                self.value if self._has_value else _MISSING)
        return err


# --------------------------------------------------------------------------------------------
# small validated conversions


def as_float(value: object, field: str, *, positive: bool = False,
             nonnegative: bool = False) -> float:
    """``value`` as a finite float (> 0 with ``positive``, >= 0 with ``nonnegative``)."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise ObstacleSpecError(field, 'must be a number', value)
    out = float(value)
    if not math.isfinite(out):
        raise ObstacleSpecError(field, 'must be finite', value)
    if positive and not out > 0.0:
        raise ObstacleSpecError(field, 'must be > 0', value)
    if nonnegative and not out >= 0.0:
        raise ObstacleSpecError(field, 'must be >= 0', value)
    return out


def as_vec(value: object, field: str, n: int = 3, *, positive: bool = False) -> tuple[float, ...]:
    """``value`` as ``n`` finite floats (each > 0 with ``positive``)."""
    try:
        items = list(value)  # type: ignore[call-overload]
    except TypeError:
        raise ObstacleSpecError(field, f'must be a list of {n} numbers', value) from None
    if len(items) != n:
        raise ObstacleSpecError(field, f'must have {n} elements', value)
    out = []
    for i, item in enumerate(items):
        if isinstance(item, bool) or not isinstance(
                item, (int, float, np.floating, np.integer)):
            raise ObstacleSpecError(f'{field}[{i}]', 'must be a number', item)
        f = float(item)
        if not math.isfinite(f):
            raise ObstacleSpecError(f'{field}[{i}]', 'must be finite', item)
        if positive and not f > 0.0:
            raise ObstacleSpecError(f'{field}[{i}]', 'must be > 0', item)
        out.append(f)
    return tuple(out)


def as_unit(value: object, field: str) -> tuple[float, float, float]:
    """``value``, a nonzero 3-vector, scaled to unit length."""
    v = np.array(as_vec(value, field))
    norm = float(np.linalg.norm(v))
    if norm < 1e-9:
        raise ObstacleSpecError(field, 'must be a nonzero vector', value)
    u = v / norm
    return (float(u[0]), float(u[1]), float(u[2]))


# --------------------------------------------------------------------------------------------
# rotations and poses


def pose_matrix(position: Sequence[float], rotation: np.ndarray | None = None) -> np.ndarray:
    """Homogeneous 4x4 pose from a position [m] and a rotation matrix (identity if None)."""
    out = np.eye(4)
    if rotation is not None:
        out[:3, :3] = rotation
    out[:3, 3] = np.asarray(position, dtype=float)
    return out


PoseTuple = tuple[tuple[float, float, float, float], ...]


def pose_tuple(pose: object, field: str) -> PoseTuple:
    """Validate a rigid 4x4 transform and freeze it as a tuple of 4 row tuples."""
    try:
        m = np.array(pose, dtype=float)
    except (TypeError, ValueError):
        raise ObstacleSpecError(field, 'must be a 4x4 matrix', pose) from None
    if m.shape != (4, 4):
        raise ObstacleSpecError(field, 'must be a 4x4 matrix', pose)
    if not np.all(np.isfinite(m)):
        raise ObstacleSpecError(field, 'must be finite', pose)
    r = m[:3, :3]
    if (not np.allclose(r.T @ r, np.eye(3), atol=1e-6) or np.linalg.det(r) < 0.0
            or not np.allclose(m[3], [0.0, 0.0, 0.0, 1.0])):
        raise ObstacleSpecError(field, 'must be a rigid transform (orthonormal, det +1)', pose)
    return tuple(tuple(float(v) for v in row) for row in m)  # type: ignore[return-value]


# --------------------------------------------------------------------------------------------
# config mappings and marker quaternions


def require_mapping(d: object, path: str) -> Mapping[str, Any]:
    """``d`` itself if it is a mapping (a YAML dict)."""
    if not isinstance(d, Mapping):
        raise ObstacleSpecError(path, 'must be a mapping', d)
    return d


def check_keys(d: Mapping[str, Any], path: str, allowed: Sequence[str],
               required: Sequence[str] = ()) -> None:
    """Reject a key of ``d`` not in ``allowed`` and a missing one of ``required``."""
    for key in d:
        if key not in allowed:
            raise ObstacleSpecError(f'{path}.{key}', f'is not a known key (allowed: '
                                    f'{", ".join(allowed)})')
    for key in required:
        if key not in d:
            raise ObstacleSpecError(f'{path}.{key}', 'is required')


def unit_quaternion(q: Sequence[float], field: str) -> tuple[float, ...]:
    """``q`` normalised, if its norm is within :data:`QUATERNION_NORM_TOL` of 1."""
    norm = math.sqrt(sum(v * v for v in q))
    if abs(norm - 1.0) > QUATERNION_NORM_TOL:
        raise ObstacleSpecError(field, f'must be a unit quaternion (|q| = {norm:.6g}, '
                                f'tolerance {QUATERNION_NORM_TOL})', tuple(q))
    return tuple(v / norm for v in q)


def quat_tuple(rotation: np.ndarray) -> tuple[float, float, float, float]:
    """`cell.core.transforms.matrix_to_quat` as a tuple of floats (x, y, z, w), w >= 0."""
    return tuple(float(v) for v in matrix_to_quat(rotation))
