"""Obstacle specification shared by camera, controller and plant (DESIGN.md sections 1 and 3).

Pure module (numpy and yaml-like dicts only). It defines

* the shapes of thesis ch. 4.1 as frozen dataclasses, each in its own local frame:
  :class:`HalfSpace`, :class:`Sphere`, :class:`Ellipsoid`, :class:`Superellipsoid`,
  :class:`Box`, :class:`Cylinder` and the R-function tree :class:`Composite`;
* scenario motions giving pose, twist and acceleration at time t (analytic derivatives):
  :class:`Static`, :class:`Linear`, :class:`Circular`, :class:`CableSwing`, :class:`Falling`;
* :class:`Obstacle` (stable id, name, shape, motion, repulsive field) and
  :func:`obstacles_from_config` for the scenario YAML;
* the marker encoding of DESIGN.md section 1 as plain dicts (:func:`encode_marker_fields`,
  :func:`decode_marker_fields`); ``cell.conversions`` turns these into ROS messages.
  The encoding is specified in ``docs/obstacle_encoding.md``.

Poses are 4x4 homogeneous matrices (world <- local). Every error is an
:class:`ObstacleSpecError` whose message names the offending field.
"""

from __future__ import annotations

from dataclasses import dataclass, field as dc_field
import json
import math
from typing import Any, Mapping, NamedTuple, Sequence, Union

import numpy as np

from cell.core.transforms import matrix_to_quat, quat_to_matrix, rpy_to_matrix

# Default magnitude of gravity for :class:`Falling` and :class:`CableSwing` [m/s^2].
GRAVITY_MPS2 = 9.81

# A marker quaternion whose norm differs from 1 by more than this is rejected [-].
QUATERNION_NORM_TOL = 1e-3

# ``visualization_msgs/Marker.CUBE``.
MARKER_CUBE = 1
# ``visualization_msgs/Marker.SPHERE``.
MARKER_SPHERE = 2
# ``visualization_msgs/Marker.CYLINDER``.
MARKER_CYLINDER = 3

# Side length of the thin CUBE that displays a half-space marker [m] (not decoded).
PLANE_DISPLAY_SIZE_M = 4.0
# Thickness of the thin CUBE that displays a half-space marker [m] (not decoded).
PLANE_DISPLAY_THICKNESS_M = 0.002
# Display box side used for an unbounded composite marker [m] (not decoded).
UNBOUNDED_DISPLAY_SIZE_M = 4.0

# Allowed range of the superellipsoid exponents e1, e2 [-]. Convexity (which the estimator of
# thesis 4.3 and the convex approximation in coal need) holds up to e = 2, but between 1.5 and 2
# the edges sharpen into the kinks of the octahedron (e = 2) and the steepest-descent estimator
# chatters there (measured: errors > 1 mm at e = 1.6), so the range stops at 1.5; e >= 0.1 keeps
# the powers 2/e <= 20 well inside float64 (use a :class:`Box` for sharper shapes).
SUPERELLIPSOID_EXPONENT_RANGE = (0.1, 1.5)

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


def _float(value: object, field: str, *, positive: bool = False,
           nonnegative: bool = False) -> float:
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


def _vec(value: object, field: str, n: int = 3, *, positive: bool = False) -> tuple[float, ...]:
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


def _unit(value: object, field: str) -> tuple[float, float, float]:
    v = np.array(_vec(value, field))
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


def _pose_tuple(pose: object, field: str) -> PoseTuple:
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
# shapes (local frame; thesis 4.1)


@dataclass(frozen=True)
class HalfSpace:
    """Half-space {z <= 0} of its local frame: the outward normal is the local +z axis."""


@dataclass(frozen=True)
class Sphere:
    """Sphere of radius ``radius_m`` [m] centred at the local origin."""

    radius_m: float

    def __post_init__(self) -> None:
        """Validate: radius finite and > 0."""
        object.__setattr__(self, 'radius_m', _float(self.radius_m, 'radius_m', positive=True))


@dataclass(frozen=True)
class Ellipsoid:
    """Ellipsoid with semi-axes ``semi_axes_m`` [m] along the local x, y, z axes."""

    semi_axes_m: tuple[float, float, float]

    def __post_init__(self) -> None:
        """Validate: three finite semi-axes > 0."""
        object.__setattr__(self, 'semi_axes_m',
                           _vec(self.semi_axes_m, 'semi_axes_m', positive=True))


@dataclass(frozen=True)
class Superellipsoid:
    """Barr superellipsoid ``((|x|/a)^(2/e2) + (|y|/b)^(2/e2))^(e2/e1) + (|z|/c)^(2/e1) <= 1``.

    ``semi_axes_m`` = (a, b, c) [m]; ``e1`` shapes the z (north-south) profile, ``e2`` the xy
    (east-west) profile; e = 1 gives the ellipsoid, e -> 0 a box, e = 2 an octahedron. Only
    e1, e2 in :data:`SUPERELLIPSOID_EXPONENT_RANGE` (convex, smooth enough) are accepted.
    """

    semi_axes_m: tuple[float, float, float]
    e1: float
    e2: float

    def __post_init__(self) -> None:
        """Validate: positive semi-axes, exponents in the convex range."""
        object.__setattr__(self, 'semi_axes_m',
                           _vec(self.semi_axes_m, 'semi_axes_m', positive=True))
        lo, hi = SUPERELLIPSOID_EXPONENT_RANGE
        for name in ('e1', 'e2'):
            v = _float(getattr(self, name), name)
            if not lo <= v <= hi:
                raise ObstacleSpecError(name, f'must be in [{lo}, {hi}]', v)
            object.__setattr__(self, name, v)


@dataclass(frozen=True)
class Box:
    """Box with side lengths ``size_m`` [m] along the local x, y, z axes, centred."""

    size_m: tuple[float, float, float]

    def __post_init__(self) -> None:
        """Validate: three finite side lengths > 0."""
        object.__setattr__(self, 'size_m', _vec(self.size_m, 'size_m', positive=True))


@dataclass(frozen=True)
class Cylinder:
    """Solid cylinder, axis = local z, radius ``radius_m`` and height ``height_m`` [m], centred."""

    radius_m: float
    height_m: float

    def __post_init__(self) -> None:
        """Validate: radius and height finite and > 0."""
        object.__setattr__(self, 'radius_m', _float(self.radius_m, 'radius_m', positive=True))
        object.__setattr__(self, 'height_m', _float(self.height_m, 'height_m', positive=True))


COMPOSITE_OPS = ('intersection', 'union')


@dataclass(frozen=True)
class Composite:
    """R-function composition of child shapes (thesis 4.2-4.6).

    ``op`` is ``'intersection'`` (Z1, 4.5) or ``'union'`` (Z2, 4.6), folded right to left as
    in (4.4). ``children`` is a tuple of (shape, pose) with the pose of the child in the
    composite's frame (4x4; stored as a tuple of row tuples so the dataclass stays hashable;
    :meth:`child_pose` returns it as an array).
    """

    op: str
    children: tuple[tuple[Shape, PoseTuple], ...]

    def __post_init__(self) -> None:
        """Validate the op, at least two children, shapes and rigid child poses."""
        if self.op not in COMPOSITE_OPS:
            raise ObstacleSpecError('op', f'must be one of {COMPOSITE_OPS}', self.op)
        try:
            items = list(self.children)
        except TypeError:
            raise ObstacleSpecError('children', 'must be a list of (shape, pose)',
                                    self.children) from None
        if len(items) < 2:
            raise ObstacleSpecError('children', 'must have at least 2 entries', len(items))
        frozen = []
        for i, item in enumerate(items):
            try:
                shape, pose = item
            except (TypeError, ValueError):
                raise ObstacleSpecError(f'children[{i}]', 'must be a (shape, pose) pair',
                                        item) from None
            if not isinstance(shape, SHAPE_TYPES):
                raise ObstacleSpecError(f'children[{i}].shape', 'must be a shape', shape)
            frozen.append((shape, _pose_tuple(pose, f'children[{i}].pose')))
        object.__setattr__(self, 'children', tuple(frozen))

    def child_pose(self, index: int) -> np.ndarray:
        """Pose (4x4) of child ``index`` in the composite frame."""
        return np.array(self.children[index][1])


Shape = Union[HalfSpace, Sphere, Ellipsoid, Superellipsoid, Box, Cylinder, Composite]
SHAPE_TYPES = (HalfSpace, Sphere, Ellipsoid, Superellipsoid, Box, Cylinder, Composite)
PRIMITIVE_TYPES = (HalfSpace, Sphere, Ellipsoid, Superellipsoid, Box, Cylinder)

_SHAPE_NAMES: dict[type, str] = {
    HalfSpace: 'half_space', Sphere: 'sphere', Ellipsoid: 'ellipsoid',
    Superellipsoid: 'superellipsoid', Box: 'box', Cylinder: 'cylinder', Composite: 'composite',
}


def shape_kind(shape: Shape) -> str:
    """Config name of a shape type: 'half_space', 'sphere', ..., 'composite'."""
    return _SHAPE_NAMES[type(shape)]


def superellipsoid_gauge(shape: Superellipsoid, points: np.ndarray) -> np.ndarray:
    """Gauge (Minkowski functional) g(x) of a superellipsoid, homogeneous of degree 1.

    ``g = || ( ||(u1, u2)||_p2 , u3 ) ||_p1`` with ``u = |x|/a``, p1 = 2/e1, p2 = 2/e2;
    g <= 1 inside, g = 1 on the surface; g^(2/e1) is Barr's inside-outside function. Computed
    with max-normalised powers so that no power overflows.

    Args:
        shape: the superellipsoid.
        points: (N, 3) points in the shape frame [m].

    Returns:
        (N,) gauge values [-].
    """
    u = np.abs(np.asarray(points, dtype=float)) / np.asarray(shape.semi_axes_m)
    r = _pnorm2(u[:, 0], u[:, 1], 2.0 / shape.e2)
    return _pnorm2(r, u[:, 2], 2.0 / shape.e1)


def _pnorm2(a: np.ndarray, b: np.ndarray, p: float) -> np.ndarray:
    m = np.maximum(a, b)
    safe = np.where(m > 0.0, m, 1.0)
    return m * ((a / safe) ** p + (b / safe) ** p) ** (1.0 / p)


def contains(shape: Shape, points: np.ndarray, tol_m: float = 0.0) -> np.ndarray:
    """Exact membership test of points (shape frame) in a shape, grown by ``tol_m``.

    Used to sample composite boundaries (``cell.core.coal_geometry``) and by tests; the
    differentiable implicit functions of thesis 4.1 live in
    ``follower_controller.core.shapes``. For the quadric shapes the tolerance is applied to
    the gauge (exact for the sphere, conservative elsewhere).

    Args:
        shape: any shape.
        points: (N, 3) points in the shape frame [m].
        tol_m: outward tolerance [m].

    Returns:
        (N,) bool, True for points inside or on the boundary.
    """
    x = np.asarray(points, dtype=float).reshape(-1, 3)
    if isinstance(shape, HalfSpace):
        return x[:, 2] <= tol_m
    if isinstance(shape, Sphere):
        return np.einsum('ij,ij->i', x, x) <= (shape.radius_m + tol_m) ** 2
    if isinstance(shape, Ellipsoid):
        a = np.asarray(shape.semi_axes_m)
        g = np.sqrt(np.einsum('ij,ij->i', x / a, x / a))
        return g <= 1.0 + tol_m / float(a.max())
    if isinstance(shape, Superellipsoid):
        return superellipsoid_gauge(shape, x) <= 1.0 + tol_m / max(shape.semi_axes_m)
    if isinstance(shape, Box):
        return np.all(np.abs(x) <= 0.5 * np.asarray(shape.size_m) + tol_m, axis=1)
    if isinstance(shape, Cylinder):
        rho2 = x[:, 0] ** 2 + x[:, 1] ** 2
        return (rho2 <= (shape.radius_m + tol_m) ** 2) & (
            np.abs(x[:, 2]) <= 0.5 * shape.height_m + tol_m)
    if isinstance(shape, Composite):
        inside = [contains(child, transform_points(np.linalg.inv(np.array(pose)), x), tol_m)
                  for child, pose in shape.children]
        stack = np.vstack(inside)
        return np.all(stack, axis=0) if shape.op == 'intersection' else np.any(stack, axis=0)
    raise ObstacleSpecError('shape', 'is not a known shape', shape)


def transform_points(pose: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a 4x4 pose to (N, 3) points."""
    p = np.asarray(pose, dtype=float)
    return np.asarray(points, dtype=float) @ p[:3, :3].T + p[:3, 3]


def bounding_sphere(shape: Shape) -> tuple[np.ndarray, float]:
    """A sphere (centre in the shape frame [m], radius [m]) containing the shape.

    Infinite radius for unbounded shapes (a half-space, a union containing one). Used by the
    broad phase of the distance estimator.
    """
    if isinstance(shape, HalfSpace):
        return np.zeros(3), math.inf
    if isinstance(shape, Sphere):
        return np.zeros(3), shape.radius_m
    if isinstance(shape, Ellipsoid):
        return np.zeros(3), max(shape.semi_axes_m)
    if isinstance(shape, Superellipsoid):
        return np.zeros(3), float(np.linalg.norm(shape.semi_axes_m))
    if isinstance(shape, Box):
        return np.zeros(3), 0.5 * float(np.linalg.norm(shape.size_m))
    if isinstance(shape, Cylinder):
        return np.zeros(3), math.hypot(shape.radius_m, 0.5 * shape.height_m)
    if isinstance(shape, Composite):
        spheres = []
        for child, pose in shape.children:
            c, r = bounding_sphere(child)
            spheres.append((transform_points(np.array(pose), c[None])[0], r))
        if shape.op == 'intersection':
            c, r = min(spheres, key=lambda cr: cr[1])
            return c, r
        if any(math.isinf(r) for _, r in spheres):
            return np.zeros(3), math.inf
        radius = max(float(np.linalg.norm(c)) + r for c, r in spheres)
        return np.zeros(3), radius
    raise ObstacleSpecError('shape', 'is not a known shape', shape)


def bounding_box(shape: Shape) -> tuple[np.ndarray, np.ndarray]:
    """Axis-aligned box (lo, hi) [m] in the shape frame containing the shape (inf if unbounded)."""
    if isinstance(shape, HalfSpace):
        return np.array([-np.inf, -np.inf, -np.inf]), np.array([np.inf, np.inf, 0.0])
    if isinstance(shape, (Ellipsoid, Superellipsoid)):
        a = np.asarray(shape.semi_axes_m)
        return -a, a
    if isinstance(shape, Sphere):
        a = np.full(3, shape.radius_m)
        return -a, a
    if isinstance(shape, Box):
        a = 0.5 * np.asarray(shape.size_m)
        return -a, a
    if isinstance(shape, Cylinder):
        a = np.array([shape.radius_m, shape.radius_m, 0.5 * shape.height_m])
        return -a, a
    if isinstance(shape, Composite):
        los, his = [], []
        for child, pose in shape.children:
            lo, hi = bounding_box(child)
            p = np.array(pose)
            if np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)):
                corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])
                                    for z in (lo[2], hi[2])])
                w = transform_points(p, corners)
                los.append(w.min(axis=0))
                his.append(w.max(axis=0))
            else:
                los.append(np.full(3, -np.inf))
                his.append(np.full(3, np.inf))
        if shape.op == 'intersection':
            return np.max(los, axis=0), np.min(his, axis=0)
        return np.min(los, axis=0), np.max(his, axis=0)
    raise ObstacleSpecError('shape', 'is not a known shape', shape)


def convex_parts(shape: Shape, pose: np.ndarray | None = None) -> list[tuple[Shape, np.ndarray]]:
    """Split a shape into convex parts whose union is the shape (disjunctive normal form).

    Thesis 4.2 assumes obstacles "are convex, or are representable as a set of possibly
    overlapping convex figures". Unions are flattened and intersections are distributed over
    unions, ``A n (B u C) = (A n B) u (A n C)``, so every part is a primitive or an
    ``'intersection'`` :class:`Composite` of primitives (convex, since all primitives are).
    The distance to the shape is the minimum over its parts.

    Args:
        shape: any shape.
        pose: pose of the shape (4x4, default identity).

    Returns:
        list of (part shape, part pose 4x4) with the part pose composed with ``pose``.
    """
    base = np.eye(4) if pose is None else np.asarray(pose, dtype=float)
    terms = _dnf(shape, np.eye(4))
    parts: list[tuple[Shape, np.ndarray]] = []
    for term in terms:
        if len(term) == 1:
            prim, p = term[0]
            parts.append((prim, base @ p))
        else:
            parts.append((Composite('intersection', tuple((s, p) for s, p in term)), base))
    return parts


def _dnf(shape: Shape, pose: np.ndarray) -> list[list[tuple[Shape, np.ndarray]]]:
    if not isinstance(shape, Composite):
        return [[(shape, pose)]]
    child_terms = [_dnf(child, pose @ np.array(p)) for child, p in shape.children]
    if shape.op == 'union':
        return [term for terms in child_terms for term in terms]
    out: list[list[tuple[Shape, np.ndarray]]] = [[]]
    for terms in child_terms:
        out = [acc + term for acc in out for term in terms]
    return out


# --------------------------------------------------------------------------------------------
# motions


class ObstacleState(NamedTuple):
    """Pose, twist and acceleration of an obstacle frame in the world at one time.

    Attributes:
        position: (3,) origin of the obstacle frame [m].
        rotation: (3, 3) world <- obstacle rotation.
        linear_velocity: (3,) velocity of the origin [m/s].
        angular_velocity: (3,) angular velocity, world frame [rad/s].
        linear_acceleration: (3,) acceleration of the origin [m/s^2].
        angular_acceleration: (3,) angular acceleration, world frame [rad/s^2].
    """

    position: np.ndarray
    rotation: np.ndarray
    linear_velocity: np.ndarray
    angular_velocity: np.ndarray
    linear_acceleration: np.ndarray
    angular_acceleration: np.ndarray

    def pose(self) -> np.ndarray:
        """Pose of the obstacle frame as a 4x4 matrix."""
        return pose_matrix(self.position, self.rotation)


_Z3 = (0.0, 0.0, 0.0)


def _state(p: np.ndarray, r: np.ndarray, v: Sequence[float] = _Z3, w: Sequence[float] = _Z3,
           a: Sequence[float] = _Z3, al: Sequence[float] = _Z3) -> ObstacleState:
    return ObstacleState(np.asarray(p, dtype=float), np.asarray(r, dtype=float),
                         np.asarray(v, dtype=float), np.asarray(w, dtype=float),
                         np.asarray(a, dtype=float), np.asarray(al, dtype=float))


def _check_time(t_s: float) -> float:
    t = float(t_s)
    if not math.isfinite(t):
        raise ObstacleSpecError('t_s', 'must be finite', t_s)
    return t


@dataclass(frozen=True)
class Static:
    """An obstacle at rest at ``position_m`` [m] with orientation ``rpy_rad`` [rad]."""

    position_m: tuple[float, float, float]
    rpy_rad: tuple[float, float, float] = _Z3

    def __post_init__(self) -> None:
        """Validate finite 3-vectors."""
        object.__setattr__(self, 'position_m', _vec(self.position_m, 'position_m'))
        object.__setattr__(self, 'rpy_rad', _vec(self.rpy_rad, 'rpy_rad'))

    def state(self, t_s: float) -> ObstacleState:
        """State at time ``t_s`` [s] (constant)."""
        _check_time(t_s)
        return _state(self.position_m, rpy_to_matrix(self.rpy_rad))


@dataclass(frozen=True)
class Linear:
    """Constant velocity ``velocity_mps`` [m/s] from ``start_m`` [m], fixed orientation.

    With ``period_s`` set the obstacle goes back and forth: out along the velocity for half a
    period, back for the other half (a triangle wave; the acceleration is zero except for the
    velocity reversal at the turning instants, which it does not report).
    """

    start_m: tuple[float, float, float]
    velocity_mps: tuple[float, float, float]
    rpy_rad: tuple[float, float, float] = _Z3
    period_s: float | None = None

    def __post_init__(self) -> None:
        """Validate finite vectors and a positive period."""
        object.__setattr__(self, 'start_m', _vec(self.start_m, 'start_m'))
        object.__setattr__(self, 'velocity_mps', _vec(self.velocity_mps, 'velocity_mps'))
        object.__setattr__(self, 'rpy_rad', _vec(self.rpy_rad, 'rpy_rad'))
        if self.period_s is not None:
            object.__setattr__(self, 'period_s',
                               _float(self.period_s, 'period_s', positive=True))

    def state(self, t_s: float) -> ObstacleState:
        """State at time ``t_s`` [s]."""
        t = _check_time(t_s)
        v = self.velocity_mps
        if self.period_s is None:
            tau, sign = t, 1.0
        else:
            tau = t % self.period_s
            half = 0.5 * self.period_s
            if tau < half:
                sign = 1.0
            else:
                tau, sign = self.period_s - tau, -1.0
        p0 = self.start_m
        return _state([p0[i] + v[i] * tau for i in range(3)], rpy_to_matrix(self.rpy_rad),
                      [sign * v[i] for i in range(3)])


def _cross_f(a: Sequence[float], b: Sequence[float]) -> tuple[float, float, float]:
    """Cross product a x b on Python floats (np.cross: ~50 us per call on 3-vectors here)."""
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _plane_basis_f(normal: Sequence[float]) -> tuple[tuple[float, float, float],
                                                     tuple[float, float, float]]:
    """In-plane axes (e1, e2 = n x e1) of the plane with unit ``normal``, as float tuples."""
    n0, n1, n2 = (float(v) for v in normal)
    ref = (1.0, 0.0, 0.0) if abs(n0) < 0.9 else (0.0, 1.0, 0.0)
    c = ref[0] * n0 + ref[1] * n1 + ref[2] * n2
    e = (ref[0] - c * n0, ref[1] - c * n1, ref[2] - c * n2)
    k = 1.0 / math.sqrt(e[0] * e[0] + e[1] * e[1] + e[2] * e[2])
    e1 = (e[0] * k, e[1] * k, e[2] * k)
    return e1, _cross_f((n0, n1, n2), e1)


def _axis_angle_f(k: Sequence[float], angle_rad: float) -> list[list[float]]:
    """Rodrigues rotation about a unit axis on floats (rows); `transforms.axis_angle` on arrays."""
    x, y, z = k
    s, c = math.sin(angle_rad), math.cos(angle_rad)
    t = 1.0 - c
    return [[c + t * x * x, t * x * y - s * z, t * x * z + s * y],
            [t * x * y + s * z, c + t * y * y, t * y * z - s * x],
            [t * x * z - s * y, t * y * z + s * x, c + t * z * z]]


def _matmul_f(a: Sequence[Sequence[float]], b: Sequence[Sequence[float]]) -> list[list[float]]:
    """3x3 product of row lists."""
    return [[a[i][0] * b[0][j] + a[i][1] * b[1][j] + a[i][2] * b[2][j] for j in range(3)]
            for i in range(3)]


@dataclass(frozen=True)
class Circular:
    """Circle of ``radius_m`` [m] about ``centre_m`` [m] in the plane with unit ``normal``.

    Angle ``theta(t) = phase_rad + rate_radps * t``, counter-clockwise about ``normal``,
    measured from the in-plane axis e1 (the world x axis projected on the plane, or y if the
    normal is close to x). With ``co_rotate`` the obstacle also turns about ``normal`` at the
    same rate (so it keeps facing the centre); otherwise its orientation stays ``rpy_rad``.
    """

    centre_m: tuple[float, float, float]
    radius_m: float
    rate_radps: float
    normal: tuple[float, float, float] = (0.0, 0.0, 1.0)
    phase_rad: float = 0.0
    rpy_rad: tuple[float, float, float] = _Z3
    co_rotate: bool = False

    def __post_init__(self) -> None:
        """Validate: positive radius, finite rate and phase, nonzero normal."""
        object.__setattr__(self, 'centre_m', _vec(self.centre_m, 'centre_m'))
        object.__setattr__(self, 'radius_m', _float(self.radius_m, 'radius_m', positive=True))
        object.__setattr__(self, 'rate_radps', _float(self.rate_radps, 'rate_radps'))
        object.__setattr__(self, 'normal', _unit(self.normal, 'normal'))
        object.__setattr__(self, 'phase_rad', _float(self.phase_rad, 'phase_rad'))
        object.__setattr__(self, 'rpy_rad', _vec(self.rpy_rad, 'rpy_rad'))
        if not isinstance(self.co_rotate, bool):
            raise ObstacleSpecError('co_rotate', 'must be a bool', self.co_rotate)

    def state(self, t_s: float) -> ObstacleState:
        """State at time ``t_s`` [s]."""
        t = _check_time(t_s)
        e1, e2 = _plane_basis_f(self.normal)
        w = self.rate_radps
        th = self.phase_rad + w * t
        c, s = math.cos(th), math.sin(th)
        rho = self.radius_m
        u = [c * e1[i] + s * e2[i] for i in range(3)]  # unit radial direction
        cm = self.centre_m
        p = [cm[i] + rho * u[i] for i in range(3)]
        v = [rho * w * (c * e2[i] - s * e1[i]) for i in range(3)]
        a = [-rho * w * w * u[i] for i in range(3)]
        r0 = rpy_to_matrix(self.rpy_rad)
        if not self.co_rotate:
            return _state(p, r0, v, _Z3, a)
        n = self.normal
        rot = _matmul_f(_axis_angle_f(n, w * t), r0.tolist())
        return _state(p, rot, v, (w * n[0], w * n[1], w * n[2]), a)


@dataclass(frozen=True)
class CableSwing:
    """A body hanging on a cable from ``pivot_m`` [m]: pendulum swing plus spin about the cable.

    Swing angle ``theta(t) = amplitude_rad * sin(omega_radps * t + phase_rad)`` about the
    horizontal axis ``h = d x z`` (``d`` = unit horizontal ``swing_direction``, so positive
    theta displaces the body along ``d``); ``omega_radps`` defaults to the small-angle pendulum
    rate sqrt(g / cable_length_m). The body frame is at cable_length_m [m] below the pivot
    along the cable and also spins about the cable axis at ``spin_rate_radps`` [rad/s]:

    ``R(t) = Rot(h, theta) Rot(z, spin_rate_radps * t) R(rpy_rad)``,
    ``p(t) = pivot + cable_length_m * Rot(h, theta) (0, 0, -1)``.
    """

    pivot_m: tuple[float, float, float]
    cable_length_m: float
    amplitude_rad: float
    omega_radps: float | None = None
    swing_direction: tuple[float, float, float] = (1.0, 0.0, 0.0)
    spin_rate_radps: float = 0.0
    phase_rad: float = 0.0
    rpy_rad: tuple[float, float, float] = _Z3

    def __post_init__(self) -> None:
        """Validate: positive cable length, |amplitude| < pi/2, horizontal swing direction."""
        object.__setattr__(self, 'pivot_m', _vec(self.pivot_m, 'pivot_m'))
        object.__setattr__(self, 'cable_length_m',
                           _float(self.cable_length_m, 'cable_length_m', positive=True))
        amp = _float(self.amplitude_rad, 'amplitude_rad')
        if abs(amp) >= 0.5 * math.pi:
            raise ObstacleSpecError('amplitude_rad', 'must be in (-pi/2, pi/2)', amp)
        object.__setattr__(self, 'amplitude_rad', amp)
        if self.omega_radps is None:
            object.__setattr__(self, 'omega_radps',
                               math.sqrt(GRAVITY_MPS2 / self.cable_length_m))
        else:
            object.__setattr__(self, 'omega_radps',
                               _float(self.omega_radps, 'omega_radps', positive=True))
        d = np.array(_vec(self.swing_direction, 'swing_direction'))
        d[2] = 0.0
        if np.linalg.norm(d) < 1e-9:
            raise ObstacleSpecError('swing_direction', 'must have a horizontal component',
                                    self.swing_direction)
        d /= np.linalg.norm(d)
        object.__setattr__(self, 'swing_direction', (float(d[0]), float(d[1]), 0.0))
        object.__setattr__(self, 'spin_rate_radps',
                           _float(self.spin_rate_radps, 'spin_rate_radps'))
        object.__setattr__(self, 'phase_rad', _float(self.phase_rad, 'phase_rad'))
        object.__setattr__(self, 'rpy_rad', _vec(self.rpy_rad, 'rpy_rad'))

    def state(self, t_s: float) -> ObstacleState:
        """State at time ``t_s`` [s]."""
        t = _check_time(t_s)
        w = float(self.omega_radps)  # type: ignore[arg-type]
        arg = w * t + self.phase_rad
        th = self.amplitude_rad * math.sin(arg)
        thd = self.amplitude_rad * w * math.cos(arg)
        thdd = -w * w * th
        d = self.swing_direction
        h = (d[1], -d[0], 0.0)  # d x e_z (unit: d is a horizontal unit vector)
        r_swing = _axis_angle_f(h, th)
        spin = self.spin_rate_radps
        phi = spin * t
        cz, sz = math.cos(phi), math.sin(phi)
        rot = _matmul_f(_matmul_f(r_swing, [[cz, -sz, 0.0], [sz, cz, 0.0], [0.0, 0.0, 1.0]]),
                        rpy_to_matrix(self.rpy_rad).tolist())
        axis = (r_swing[0][2], r_swing[1][2], r_swing[2][2])  # R_swing e_z
        L = self.cable_length_m
        r_vec = (-L * axis[0], -L * axis[1], -L * axis[2])
        pv = self.pivot_m
        p = (pv[0] + r_vec[0], pv[1] + r_vec[1], pv[2] + r_vec[2])
        hr = _cross_f(h, r_vec)
        hhr = _cross_f(h, hr)
        v = [thd * x for x in hr]
        a = [thdd * hr[i] + thd * thd * hhr[i] for i in range(3)]
        omega = [thd * h[i] + spin * axis[i] for i in range(3)]
        ha = _cross_f(h, axis)
        alpha = [thdd * h[i] + spin * thd * ha[i] for i in range(3)]
        return _state(p, rot, v, omega, a, alpha)


@dataclass(frozen=True)
class Falling:
    """A body falling under gravity from ``start_m`` [m] with ``velocity_mps`` [m/s] at t = 0.

    ``p(t) = start + v0 tau + g tau^2 / 2`` with g = (0, 0, -gravity_mps2) and tau = t, or
    tau = t mod ``period_s`` when set (the ball restarts from the top every period). Fixed
    orientation ``rpy_rad``.
    """

    start_m: tuple[float, float, float]
    velocity_mps: tuple[float, float, float] = _Z3
    gravity_mps2: float = GRAVITY_MPS2
    period_s: float | None = None
    rpy_rad: tuple[float, float, float] = _Z3

    def __post_init__(self) -> None:
        """Validate finite vectors, nonnegative gravity, positive period."""
        object.__setattr__(self, 'start_m', _vec(self.start_m, 'start_m'))
        object.__setattr__(self, 'velocity_mps', _vec(self.velocity_mps, 'velocity_mps'))
        object.__setattr__(self, 'gravity_mps2',
                           _float(self.gravity_mps2, 'gravity_mps2', nonnegative=True))
        if self.period_s is not None:
            object.__setattr__(self, 'period_s',
                               _float(self.period_s, 'period_s', positive=True))
        object.__setattr__(self, 'rpy_rad', _vec(self.rpy_rad, 'rpy_rad'))

    def state(self, t_s: float) -> ObstacleState:
        """State at time ``t_s`` [s]."""
        t = _check_time(t_s)
        tau = t if self.period_s is None else t % self.period_s
        g = (0.0, 0.0, -self.gravity_mps2)
        v0, p0 = self.velocity_mps, self.start_m
        p = [p0[i] + v0[i] * tau + 0.5 * g[i] * tau * tau for i in range(3)]
        return _state(p, rpy_to_matrix(self.rpy_rad), [v0[i] + g[i] * tau for i in range(3)],
                      _Z3, g)


Motion = Union[Static, Linear, Circular, CableSwing, Falling]
MOTION_TYPES = (Static, Linear, Circular, CableSwing, Falling)
# The motion table of the C++ motions (cell/core/_motions.cpp, `motion_states`): the kinds
# of column 0 and the length of a `motion_row` (the extension's LINEAR ... MOTION_COLS).
MOTION_LINEAR, MOTION_CIRCULAR, MOTION_CABLE_SWING, MOTION_FALLING = 1.0, 2.0, 3.0, 4.0
MOTION_COLS = 28


def motion_row(motion: Motion) -> list[float] | None:
    """The motion's parameters as one row of the C++ motion table, None for Static.

    Layout (cell.core._motions.motion_states): [kind, R0 (9, row major), params...],
    kind 1 Linear (start, velocity, period or 0), 2 Circular (centre, e1, e2, normal,
    radius, rate, phase, co_rotate), 3 CableSwing (pivot, length, amplitude, omega,
    direction x y, spin rate, phase), 4 Falling (start, velocity, gravity, period or 0).
    The C++ repeats each motion's `state` arithmetic (test/test_world.py compares them).
    """
    if isinstance(motion, Static):
        return None
    row = [0.0] + rpy_to_matrix(motion.rpy_rad).ravel().tolist()
    if isinstance(motion, Linear):
        row += [1.0 * x for x in motion.start_m + motion.velocity_mps]
        row += [motion.period_s or 0.0]
        row[0] = MOTION_LINEAR
    elif isinstance(motion, Circular):
        e1, e2 = _plane_basis_f(motion.normal)
        row += [*motion.centre_m, *e1, *e2, *motion.normal, motion.radius_m,
                motion.rate_radps, motion.phase_rad, float(motion.co_rotate)]
        row[0] = MOTION_CIRCULAR
    elif isinstance(motion, CableSwing):
        d = motion.swing_direction
        row += [*motion.pivot_m, motion.cable_length_m, motion.amplitude_rad,
                float(motion.omega_radps), d[0], d[1],  # type: ignore[arg-type]
                motion.spin_rate_radps, motion.phase_rad]
        row[0] = MOTION_CABLE_SWING
    elif isinstance(motion, Falling):
        row += [*motion.start_m, *motion.velocity_mps, motion.gravity_mps2,
                motion.period_s or 0.0]
        row[0] = MOTION_FALLING
    else:
        raise ObstacleSpecError('motion', 'must be a motion', motion)
    return [float(x) for x in row] + [0.0] * (MOTION_COLS - len(row))


FIELDS = ('distance', 'ttc')


@dataclass(frozen=True)
class Obstacle:
    """An obstacle of a scenario.

    Attributes:
        id: stable integer id (the marker id; >= 0).
        name: human-readable name (travels in the marker ``ns``; no '/').
        shape: the shape in the obstacle frame.
        motion: the motion of the obstacle frame.
        field: repulsive field of the controller for this obstacle: ``'distance'`` (5.1) or
            ``'ttc'`` time to collision (5.3-5.4).
    """

    id: int
    name: str
    shape: Shape
    motion: Motion = dc_field(default_factory=lambda: Static((0.0, 0.0, 0.0)))
    field: str = 'distance'

    def __post_init__(self) -> None:
        """Validate id, name, shape, motion and field."""
        if isinstance(self.id, bool) or not isinstance(self.id, (int, np.integer)):
            raise ObstacleSpecError('id', 'must be an integer', self.id)
        if not 0 <= int(self.id) <= 2 ** 31 - 1:
            raise ObstacleSpecError('id', 'must be in [0, 2^31 - 1]', self.id)
        object.__setattr__(self, 'id', int(self.id))
        if not isinstance(self.name, str) or '/' in self.name:
            raise ObstacleSpecError('name', "must be a string without '/'", self.name)
        if not isinstance(self.shape, SHAPE_TYPES):
            raise ObstacleSpecError('shape', 'must be a shape', self.shape)
        if not isinstance(self.motion, MOTION_TYPES):
            raise ObstacleSpecError('motion', 'must be a motion', self.motion)
        if self.field not in FIELDS:
            raise ObstacleSpecError('field', f'must be one of {FIELDS}', self.field)

    def state(self, t_s: float) -> ObstacleState:
        """State of the obstacle frame at time ``t_s`` [s]."""
        return self.motion.state(t_s)


# --------------------------------------------------------------------------------------------
# config parsing


def _require_mapping(d: object, path: str) -> Mapping[str, Any]:
    if not isinstance(d, Mapping):
        raise ObstacleSpecError(path, 'must be a mapping', d)
    return d


def _check_keys(d: Mapping[str, Any], path: str, allowed: Sequence[str],
                required: Sequence[str] = ()) -> None:
    for key in d:
        if key not in allowed:
            raise ObstacleSpecError(f'{path}.{key}', f'is not a known key (allowed: '
                                    f'{", ".join(allowed)})')
    for key in required:
        if key not in d:
            raise ObstacleSpecError(f'{path}.{key}', 'is required')


_SHAPE_KEYS: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    'half_space': ((), ()),
    'sphere': (('radius_m',), ('radius_m',)),
    'ellipsoid': (('semi_axes_m',), ('semi_axes_m',)),
    'superellipsoid': (('semi_axes_m', 'e1', 'e2'), ('semi_axes_m', 'e1', 'e2')),
    'box': (('size_m',), ('size_m',)),
    'cylinder': (('radius_m', 'height_m'), ('radius_m', 'height_m')),
    'composite': (('op', 'children'), ('op', 'children')),
}
_SHAPE_CLASSES: dict[str, type] = {
    'half_space': HalfSpace, 'sphere': Sphere, 'ellipsoid': Ellipsoid,
    'superellipsoid': Superellipsoid, 'box': Box, 'cylinder': Cylinder,
}


def shape_from_config(d: object, path: str = 'shape') -> Shape:
    """Parse a shape dict ``{type: sphere, radius_m: 0.1}`` (see docs/obstacle_encoding.md).

    Composite: ``{type: composite, op: union|intersection, children: [{shape: {...},
    xyz_m: [..], rpy_rad: [..] | quat_xyzw: [..]}, ...]}``.

    Raises:
        ObstacleSpecError: naming the offending field under ``path``.
    """
    d = _require_mapping(d, path)
    kind = d.get('type')
    if kind == 'halfspace' or kind == 'plane':
        kind = 'half_space'
    if kind not in _SHAPE_KEYS:
        raise ObstacleSpecError(f'{path}.type', f'must be one of {tuple(_SHAPE_KEYS)}',
                                kind)
    allowed, required = _SHAPE_KEYS[kind]
    _check_keys(d, path, ('type',) + allowed, required)
    if kind == 'composite':
        children_cfg = d['children']
        if not isinstance(children_cfg, Sequence) or isinstance(children_cfg, str):
            raise ObstacleSpecError(f'{path}.children', 'must be a list', children_cfg)
        children = []
        for i, child in enumerate(children_cfg):
            cpath = f'{path}.children[{i}]'
            child = _require_mapping(child, cpath)
            _check_keys(child, cpath, ('shape', 'xyz_m', 'rpy_rad', 'quat_xyzw'), ('shape',))
            shape = shape_from_config(child['shape'], f'{cpath}.shape')
            xyz = _vec(child.get('xyz_m', _Z3), f'{cpath}.xyz_m')
            if 'rpy_rad' in child and 'quat_xyzw' in child:
                raise ObstacleSpecError(f'{cpath}', 'must give rpy_rad or quat_xyzw, not both')
            if 'quat_xyzw' in child:
                q = _vec(child['quat_xyzw'], f'{cpath}.quat_xyzw', 4)
                rot = quat_to_matrix(_normalised_quaternion(q, f'{cpath}.quat_xyzw'))
            else:
                rot = rpy_to_matrix(_vec(child.get('rpy_rad', _Z3), f'{cpath}.rpy_rad'))
            children.append((shape, pose_matrix(xyz, rot)))
        try:
            return Composite(d['op'], tuple(children))
        except ObstacleSpecError as err:
            raise err.with_prefix(path) from None
    kwargs = {k: d[k] for k in allowed}
    try:
        return _SHAPE_CLASSES[kind](**kwargs)
    except ObstacleSpecError as err:
        raise err.with_prefix(path) from None


def shape_to_config(shape: Shape) -> dict[str, Any]:
    """Inverse of :func:`shape_from_config` (child poses as xyz_m + quat_xyzw); JSON-able."""
    kind = shape_kind(shape)
    if isinstance(shape, HalfSpace):
        return {'type': kind}
    if isinstance(shape, Sphere):
        return {'type': kind, 'radius_m': shape.radius_m}
    if isinstance(shape, Ellipsoid):
        return {'type': kind, 'semi_axes_m': list(shape.semi_axes_m)}
    if isinstance(shape, Superellipsoid):
        return {'type': kind, 'semi_axes_m': list(shape.semi_axes_m), 'e1': shape.e1,
                'e2': shape.e2}
    if isinstance(shape, Box):
        return {'type': kind, 'size_m': list(shape.size_m)}
    if isinstance(shape, Cylinder):
        return {'type': kind, 'radius_m': shape.radius_m, 'height_m': shape.height_m}
    children = []
    for child, pose in shape.children:
        p = np.array(pose)
        children.append({'shape': shape_to_config(child), 'xyz_m': [float(v) for v in p[:3, 3]],
                         'quat_xyzw': list(_quat_tuple(p[:3, :3]))})
    return {'type': kind, 'op': shape.op, 'children': children}


_MOTION_KEYS: dict[str, tuple[type, tuple[str, ...], tuple[str, ...]]] = {
    'static': (Static, ('position_m', 'rpy_rad'), ('position_m',)),
    'linear': (Linear, ('start_m', 'velocity_mps', 'rpy_rad', 'period_s'),
               ('start_m', 'velocity_mps')),
    'circular': (Circular, ('centre_m', 'radius_m', 'rate_radps', 'normal', 'phase_rad',
                            'rpy_rad', 'co_rotate'), ('centre_m', 'radius_m', 'rate_radps')),
    'cable_swing': (CableSwing, ('pivot_m', 'cable_length_m', 'amplitude_rad', 'omega_radps',
                                 'swing_direction', 'spin_rate_radps', 'phase_rad',
                                 'rpy_rad'), ('pivot_m', 'cable_length_m', 'amplitude_rad')),
    'falling': (Falling, ('start_m', 'velocity_mps', 'gravity_mps2', 'period_s', 'rpy_rad'),
                ('start_m',)),
}


def motion_from_config(d: object, path: str = 'motion') -> Motion:
    """Parse a motion dict ``{type: static|linear|circular|cable_swing|falling, ...}``.

    Raises:
        ObstacleSpecError: naming the offending field under ``path``.
    """
    d = _require_mapping(d, path)
    kind = d.get('type')
    if kind not in _MOTION_KEYS:
        raise ObstacleSpecError(f'{path}.type', f'must be one of {tuple(_MOTION_KEYS)}', kind)
    cls, allowed, required = _MOTION_KEYS[kind]
    _check_keys(d, path, ('type',) + allowed, required)
    kwargs = {k: d[k] for k in allowed if k in d}
    try:
        return cls(**kwargs)
    except ObstacleSpecError as err:
        raise err.with_prefix(path) from None


def obstacles_from_config(items: object, path: str = 'obstacles') -> list[Obstacle]:
    """Parse the ``obstacles:`` list of a scenario.

    Each entry: ``{id: int, name: str, shape: {...}, motion: {...} (default static at the
    origin), field: distance|ttc (default distance)}``. Ids must be unique.

    Args:
        items: list of dicts (as loaded from YAML).
        path: name of the list in error messages.

    Returns:
        the obstacles, in order.

    Raises:
        ObstacleSpecError: e.g. ``obstacles[2].shape.radius_m must be > 0, got -0.1``.
    """
    if items is None:
        return []
    if not isinstance(items, Sequence) or isinstance(items, (str, bytes)):
        raise ObstacleSpecError(path, 'must be a list', items)
    out: list[Obstacle] = []
    seen: dict[int, int] = {}
    for i, item in enumerate(items):
        ipath = f'{path}[{i}]'
        d = _require_mapping(item, ipath)
        _check_keys(d, ipath, ('id', 'name', 'shape', 'motion', 'field'), ('id', 'shape'))
        shape = shape_from_config(d['shape'], f'{ipath}.shape')
        motion = motion_from_config(d.get('motion', {'type': 'static', 'position_m': _Z3}),
                                    f'{ipath}.motion')
        try:
            obs = Obstacle(d['id'], d.get('name', f'obstacle_{d["id"]}'), shape, motion,
                           d.get('field', 'distance'))
        except ObstacleSpecError as err:
            raise err.with_prefix(ipath) from None
        if obs.id in seen:
            raise ObstacleSpecError(f'{ipath}.id', f'duplicates obstacles[{seen[obs.id]}].id',
                                    obs.id)
        seen[obs.id] = i
        out.append(obs)
    return out


# --------------------------------------------------------------------------------------------
# marker encoding (DESIGN.md section 1; docs/obstacle_encoding.md)

NS_PREFIX: dict[type, str] = {
    HalfSpace: 'plane', Sphere: 'sphere', Ellipsoid: 'ellipsoid',
    Superellipsoid: 'superellipsoid', Box: 'box', Cylinder: 'cylinder',
    Composite: 'composite',
}


def _marker_ns(shape: Shape, name: str) -> str:
    prefix = NS_PREFIX[type(shape)]
    return f'{prefix}/{name}' if name else prefix


def marker_name(ns: str) -> str:
    """Obstacle name carried by a marker ``ns`` ('<kind>/<name>'); '' if there is none."""
    return ns.split('/', 1)[1] if '/' in ns else ''


def encode_marker_fields(obstacle: Obstacle, state: ObstacleState) -> dict[str, Any]:
    """Encode an obstacle at a state as plain marker fields (docs/obstacle_encoding.md).

    Returns:
        dict with ``type`` (int, visualization_msgs Marker type), ``ns`` ('<kind>/<name>'),
        ``id``, ``position`` (x, y, z) [m], ``orientation`` (x, y, z, w), ``scale`` (x, y, z)
        [m] and ``text`` ('' or JSON parameters).
    """
    shape = obstacle.shape
    q = _quat_tuple(state.rotation)
    text = ''
    if isinstance(shape, HalfSpace):
        mtype = MARKER_CUBE
        scale = (PLANE_DISPLAY_SIZE_M, PLANE_DISPLAY_SIZE_M, PLANE_DISPLAY_THICKNESS_M)
    elif isinstance(shape, Sphere):
        mtype, scale = MARKER_SPHERE, (2.0 * shape.radius_m,) * 3
    elif isinstance(shape, Ellipsoid):
        mtype, scale = MARKER_SPHERE, tuple(2.0 * a for a in shape.semi_axes_m)
    elif isinstance(shape, Box):
        mtype, scale = MARKER_CUBE, tuple(shape.size_m)
    elif isinstance(shape, Cylinder):
        mtype = MARKER_CYLINDER
        scale = (2.0 * shape.radius_m, 2.0 * shape.radius_m, shape.height_m)
    elif isinstance(shape, Superellipsoid):
        mtype, scale = MARKER_CUBE, tuple(2.0 * a for a in shape.semi_axes_m)
        text = json.dumps({'e1': shape.e1, 'e2': shape.e2}, sort_keys=True)
    else:
        lo, hi = bounding_box(shape)
        half = np.maximum(np.abs(lo), np.abs(hi))
        half = np.where(np.isfinite(half), half, 0.5 * UNBOUNDED_DISPLAY_SIZE_M)
        mtype, scale = MARKER_CUBE, tuple(float(2.0 * h) for h in half)
        cfg = shape_to_config(shape)
        text = json.dumps({'op': cfg['op'], 'children': cfg['children']}, sort_keys=True)
    return {
        'type': mtype,
        'ns': _marker_ns(shape, obstacle.name),
        'id': obstacle.id,
        'position': tuple(float(v) for v in state.position),
        'orientation': q,
        'scale': tuple(float(v) for v in scale),
        'text': text,
    }


def _normalised_quaternion(q: Sequence[float], field: str) -> tuple[float, ...]:
    norm = math.sqrt(sum(v * v for v in q))
    if abs(norm - 1.0) > QUATERNION_NORM_TOL:
        raise ObstacleSpecError(field, f'must be a unit quaternion (|q| = {norm:.6g}, '
                                f'tolerance {QUATERNION_NORM_TOL})', tuple(q))
    return tuple(v / norm for v in q)


def _json_text(text: object, field: str) -> dict[str, Any]:
    if not isinstance(text, str) or not text:
        raise ObstacleSpecError(field, 'must carry the JSON shape parameters', text)
    try:
        data = json.loads(text)
    except json.JSONDecodeError as err:
        raise ObstacleSpecError(field, f'is not valid JSON ({err.msg})', text) from None
    if not isinstance(data, dict):
        raise ObstacleSpecError(field, 'must be a JSON object', text)
    return data


def decode_marker_fields(fields: Mapping[str, Any],
                         path: str = 'marker') -> tuple[Shape, np.ndarray]:
    """Decode plain marker fields (as produced by :func:`encode_marker_fields`).

    Args:
        fields: dict with ``type``, ``ns``, ``position``, ``orientation``, ``scale``, ``text``
            (``id`` is not needed here).
        path: name of the marker in error messages, e.g. ``markers[3]``.

    Returns:
        (shape, pose 4x4 world <- obstacle).

    Raises:
        ObstacleSpecError: unknown type, NaN/inf, scale <= 0, unnormalised quaternion, bad
            JSON parameters, a cylinder with scale.x != scale.y.
    """
    ns = fields.get('ns', '')
    if not isinstance(ns, str):
        raise ObstacleSpecError(f'{path}.ns', 'must be a string', ns)
    mtype = fields.get('type')
    position = _vec(fields.get('position'), f'{path}.pose.position')
    quat = _normalised_quaternion(_vec(fields.get('orientation'), f'{path}.pose.orientation',
                                       4), f'{path}.pose.orientation')
    scale = _vec(fields.get('scale'), f'{path}.scale', positive=True)
    pose = pose_matrix(position, quat_to_matrix(quat))
    text = fields.get('text', '')
    try:
        shape = _decode_shape(ns, mtype, scale, text, path)
    except ObstacleSpecError:
        raise
    except (TypeError, ValueError, KeyError) as err:  # pragma: no cover - defensive
        raise ObstacleSpecError(f'{path}.text', f'cannot be decoded ({err})', text) from None
    return shape, pose


def _decode_shape(ns: str, mtype: object, scale: tuple[float, ...], text: object,
                  path: str) -> Shape:
    known_types = (MARKER_CUBE, MARKER_SPHERE, MARKER_CYLINDER)
    if ns.startswith('plane'):
        if mtype not in known_types:
            raise ObstacleSpecError(f'{path}.type', 'must be CUBE, SPHERE or CYLINDER',
                                    mtype)
        return HalfSpace()
    if ns.startswith('superellipsoid'):
        data = _json_text(text, f'{path}.text')
        _check_keys(data, f'{path}.text', ('e1', 'e2'), ('e1', 'e2'))
        try:
            return Superellipsoid(tuple(0.5 * s for s in scale), data['e1'], data['e2'])
        except ObstacleSpecError as err:
            raise err.with_prefix(f'{path}.text') from None
    if ns.startswith('composite'):
        data = _json_text(text, f'{path}.text')
        data = dict(data)
        data['type'] = 'composite'
        return shape_from_config(data, f'{path}.text')
    if mtype == MARKER_SPHERE:
        sx, sy, sz = scale
        equal = max(sx, sy, sz) - min(sx, sy, sz) <= 1e-12 * max(sx, sy, sz)
        if equal and not ns.startswith('ellipsoid'):
            return Sphere(0.5 * sx)
        return Ellipsoid((0.5 * sx, 0.5 * sy, 0.5 * sz))
    if mtype == MARKER_CUBE:
        return Box(scale)
    if mtype == MARKER_CYLINDER:
        sx, sy, sz = scale
        if abs(sx - sy) > 1e-9 * max(sx, sy):
            raise ObstacleSpecError(f'{path}.scale', 'of a CYLINDER must have x == y '
                                    '(diameter)', scale)
        return Cylinder(0.5 * sx, sz)
    raise ObstacleSpecError(f'{path}.type', 'must be SPHERE (2), CUBE (1) or CYLINDER (3) '
                            "unless ns starts with 'plane', 'superellipsoid' or 'composite'",
                            mtype)


def _quat_tuple(rotation: np.ndarray) -> tuple[float, float, float, float]:
    """`cell.core.transforms.matrix_to_quat` as a tuple of floats (x, y, z, w), w >= 0."""
    return tuple(float(v) for v in matrix_to_quat(rotation))
