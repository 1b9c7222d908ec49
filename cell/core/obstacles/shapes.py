"""The obstacle shapes of thesis ch. 4.1, each in its own local frame, and their geometry.

:class:`HalfSpace`, :class:`Sphere`, :class:`Ellipsoid`, :class:`Superellipsoid`, :class:`Box`,
:class:`Cylinder` and the R-function tree :class:`Composite`; exact membership
(:func:`contains`), bounding sphere and box, and the split into convex parts.
"""

from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Union

import numpy as np

from cell.core.obstacles.fields import as_float, as_vec, ObstacleSpecError, pose_tuple, PoseTuple

# Allowed range of the superellipsoid exponents e1, e2 [-]. Convexity (which the estimator of
# thesis 4.3 and the convex approximation in coal need) holds up to e = 2, but between 1.5 and 2
# the edges sharpen into the kinks of the octahedron (e = 2) and the steepest-descent estimator
# chatters there (measured: errors > 1 mm at e = 1.6), so the range stops at 1.5; e >= 0.1 keeps
# the powers 2/e <= 20 well inside float64 (use a :class:`Box` for sharper shapes).
SUPERELLIPSOID_EXPONENT_RANGE = (0.1, 1.5)


@dataclass(frozen=True)
class HalfSpace:
    """Half-space {z <= 0} of its local frame: the outward normal is the local +z axis."""


@dataclass(frozen=True)
class Sphere:
    """Sphere of radius ``radius_m`` [m] centred at the local origin."""

    radius_m: float

    def __post_init__(self) -> None:
        """Validate: radius finite and > 0."""
        object.__setattr__(self, 'radius_m', as_float(self.radius_m, 'radius_m', positive=True))


@dataclass(frozen=True)
class Ellipsoid:
    """Ellipsoid with semi-axes ``semi_axes_m`` [m] along the local x, y, z axes."""

    semi_axes_m: tuple[float, float, float]

    def __post_init__(self) -> None:
        """Validate: three finite semi-axes > 0."""
        object.__setattr__(self, 'semi_axes_m',
                           as_vec(self.semi_axes_m, 'semi_axes_m', positive=True))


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
                           as_vec(self.semi_axes_m, 'semi_axes_m', positive=True))
        lo, hi = SUPERELLIPSOID_EXPONENT_RANGE
        for name in ('e1', 'e2'):
            v = as_float(getattr(self, name), name)
            if not lo <= v <= hi:
                raise ObstacleSpecError(name, f'must be in [{lo}, {hi}]', v)
            object.__setattr__(self, name, v)


@dataclass(frozen=True)
class Box:
    """Box with side lengths ``size_m`` [m] along the local x, y, z axes, centred."""

    size_m: tuple[float, float, float]

    def __post_init__(self) -> None:
        """Validate: three finite side lengths > 0."""
        object.__setattr__(self, 'size_m', as_vec(self.size_m, 'size_m', positive=True))


@dataclass(frozen=True)
class Cylinder:
    """Solid cylinder, axis = local z, radius ``radius_m`` and height ``height_m`` [m], centred."""

    radius_m: float
    height_m: float

    def __post_init__(self) -> None:
        """Validate: radius and height finite and > 0."""
        object.__setattr__(self, 'radius_m', as_float(self.radius_m, 'radius_m', positive=True))
        object.__setattr__(self, 'height_m', as_float(self.height_m, 'height_m', positive=True))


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
            frozen.append((shape, pose_tuple(pose, f'children[{i}].pose')))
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
