"""coal collision geometry for the obstacle shapes of :mod:`cell.core.obstacles`.

Used by the controller's exact distance backend and by the plant's ground-truth monitor.
Pure module (numpy + coal; no ROS).

Mapping (all geometry is built in the shape frame; place it with :func:`to_transform`):

==================  =========================================================================
HalfSpace           ``coal.Halfspace(n = +z, d = 0)`` (exact)
Sphere              ``coal.Sphere(r)`` (exact)
Ellipsoid           ``coal.Ellipsoid(a, b, c)`` (exact)
Box                 ``coal.Box(sx, sy, sz)`` (exact)
Cylinder            ``coal.Cylinder(r, h)`` (exact; coal's cylinder axis is z, like ours)
Superellipsoid      ``coal.Convex``: hull of points sampled on the surface with Barr's
                    parametrisation (:func:`superellipsoid_mesh`, a lat-long grid in
                    (eta, omega), which clusters samples at the edges of boxy shapes). Every
                    vertex lies on the surface, so the hull is *inscribed*: hull distances are
                    >= the true distance, by at most the support gap (:func:`support_gap`,
                    measured in the tests: < 0.5 mm for semi-axes <= 0.4 m).
Composite union     not one geometry: :func:`to_coal_parts` splits it into convex parts
                    (:func:`cell.core.obstacles.convex_parts`); distance = min over parts.
Composite           ``coal.Convex``: hull of boundary points of the intersection found by
intersection        bisection along 10242 icosphere rays from an interior point
                    (:func:`intersection_mesh`). Inscribed as well; sharp edges and corners
                    (where child surfaces meet) are cut by up to about the ray spacing
                    times the edge angle (a few mm for 0.5 m shapes, measured in the tests).
                    Refused (:class:`UnsupportedShapeError`) if a child is not convex, or if
                    the intersection is unbounded or empty.
==================  =========================================================================

coal has no qhull in this build (``coal.WITH_QHULL`` is False), so the convex approximations are
built as closed meshes whose vertices all lie on the (convex) boundary: they are in convex
position, the mesh is star-shaped, and coal's support mapping over these vertices is that of
their convex hull. Geometry of composites and superellipsoids is cached per shape (shapes are
frozen, hashable dataclasses).
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import coal
import numpy as np

from cell.core.obstacles import (
    Box, Composite, Cylinder, Ellipsoid, HalfSpace, ObstacleSpecError, PRIMITIVE_TYPES, Shape,
    Sphere, Superellipsoid, bounding_sphere, contains, convex_parts, transform_points)

# Latitude samples of a superellipsoid (longitude gets twice as many) [-].
DEFAULT_SAMPLES_LAT = 40


class UnsupportedShapeError(ObstacleSpecError):
    """A shape has no coal geometry (non-convex intersection, unbounded, empty)."""


class CoalPart(NamedTuple):
    """One convex part of a shape, ready for coal.

    Attributes:
        geometry: the coal geometry (shape frame of the part).
        pose: (4, 4) pose of the part in the frame the parts were requested in.
        shape: the convex part (a primitive or an intersection composite).
    """

    geometry: coal.CollisionGeometry
    pose: np.ndarray
    shape: Shape


def to_transform(pose: np.ndarray) -> coal.Transform3s:
    """Convert a 4x4 pose (world <- local) to a coal transform."""
    m = np.asarray(pose, dtype=float)
    return coal.Transform3s(np.ascontiguousarray(m[:3, :3]), np.ascontiguousarray(m[:3, 3]))


def set_transform(transform: coal.Transform3s, pose: np.ndarray) -> None:
    """Write a 4x4 pose into an existing coal transform (no allocation of a new object)."""
    m = np.asarray(pose, dtype=float)
    transform.setRotation(np.ascontiguousarray(m[:3, :3]))
    transform.setTranslation(np.ascontiguousarray(m[:3, 3]))


# part kinds of `part_spec` (the numbering of follower_controller/core/_coal_pairs.cpp)
KIND_HALF, KIND_SPHERE, KIND_BOX, KIND_ELLIPSOID, KIND_CYLINDER, KIND_CONVEX = range(6)


class PartSpec(NamedTuple):
    """The coal geometry of a convex shape as plain data (see the module table).

    Attributes:
        kind: one of the KIND_* constants.
        params: (4,) sphere (r), box (sx, sy, sz), ellipsoid (a, b, c), cylinder (r, h);
            zeros for the half-space (n = +z, d = 0) and for meshes.
        mesh: (vertices (V, 3), triangles (T, 3)) of a KIND_CONVEX part, else None.
    """

    kind: int
    params: tuple[float, float, float, float]
    mesh: tuple[np.ndarray, np.ndarray] | None


def part_spec(shape: Shape) -> PartSpec:
    """The coal geometry of a convex shape, as data (:func:`to_coal` builds it).

    Raises:
        UnsupportedShapeError: for a union (use :func:`to_coal_parts`), an unbounded or empty
            intersection, or an intersection with a non-convex child.
    """
    if isinstance(shape, HalfSpace):
        return PartSpec(KIND_HALF, (0.0, 0.0, 0.0, 0.0), None)
    if isinstance(shape, Sphere):
        return PartSpec(KIND_SPHERE, (shape.radius_m, 0.0, 0.0, 0.0), None)
    if isinstance(shape, Ellipsoid):
        return PartSpec(KIND_ELLIPSOID, (*shape.semi_axes_m, 0.0), None)
    if isinstance(shape, Box):
        return PartSpec(KIND_BOX, (*shape.size_m, 0.0), None)
    if isinstance(shape, Cylinder):
        return PartSpec(KIND_CYLINDER, (shape.radius_m, shape.height_m, 0.0, 0.0), None)
    if isinstance(shape, Superellipsoid):
        return PartSpec(KIND_CONVEX, (0.0, 0.0, 0.0, 0.0), _mesh_cached(shape))
    if isinstance(shape, Composite):
        if shape.op == 'union':
            raise UnsupportedShapeError('shape', 'is a union: use to_coal_parts (distance = '
                                        'min over the convex parts)', shape.op)
        for i, (child, _) in enumerate(shape.children):
            if not isinstance(child, PRIMITIVE_TYPES):
                flat = convex_parts(child)
                if len(flat) != 1:
                    raise UnsupportedShapeError(f'children[{i}]', 'is not convex (an '
                                                'intersection needs convex children; use '
                                                'to_coal_parts)')
        return PartSpec(KIND_CONVEX, (0.0, 0.0, 0.0, 0.0), _mesh_cached(shape))
    raise UnsupportedShapeError('shape', 'is not a known shape', shape)


def to_coal(shape: Shape) -> coal.CollisionGeometry:
    """Build the coal geometry of a convex shape (see the module table and `part_spec`).

    Raises:
        UnsupportedShapeError: as :func:`part_spec`.
    """
    spec = part_spec(shape)
    p = spec.params
    if spec.kind == KIND_HALF:
        return coal.Halfspace(np.array([0.0, 0.0, 1.0]), 0.0)
    if spec.kind == KIND_SPHERE:
        return coal.Sphere(p[0])
    if spec.kind == KIND_ELLIPSOID:
        return coal.Ellipsoid(p[0], p[1], p[2])
    if spec.kind == KIND_BOX:
        return coal.Box(p[0], p[1], p[2])
    if spec.kind == KIND_CYLINDER:
        return coal.Cylinder(p[0], p[1])
    return _convex_cached(shape)


def to_coal_parts(shape: Shape, pose: np.ndarray | None = None) -> list[CoalPart]:
    """Convex parts of any shape as coal geometry; the distance to the shape is their min.

    Args:
        shape: any shape.
        pose: (4, 4) pose of the shape (identity if None); part poses are composed with it.
    """
    return [CoalPart(to_coal(part), part_pose, part)
            for part, part_pose in convex_parts(shape, pose)]


def capsule(seg_a: np.ndarray, seg_b: np.ndarray,
            radius_m: float) -> tuple[coal.CollisionGeometry, coal.Transform3s]:
    """Build the coal capsule swept by a sphere of ``radius_m`` [m] along a-b [m].

    coal's capsule axis is its local z, centred. A zero-length segment gives a sphere.
    """
    a = np.asarray(seg_a, dtype=float)
    b = np.asarray(seg_b, dtype=float)
    length = float(np.linalg.norm(b - a))
    if length < 1e-12:
        return coal.Sphere(float(radius_m)), to_transform(_pose_from_axis(a, np.zeros(3)))
    geom = coal.Capsule(float(radius_m), length)
    return geom, to_transform(_pose_from_axis(0.5 * (a + b), (b - a) / length))


def _pose_from_axis(centre: np.ndarray, axis: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3, 3] = centre
    out[:3, :3] = rotation_z_to(axis)
    return out


def rotation_z_to(axis: np.ndarray) -> np.ndarray:
    """A rotation whose third column is the unit vector ``axis`` (identity for a zero vector)."""
    n = float(np.linalg.norm(axis))
    if n < 1e-12:
        return np.eye(3)
    z0, z1, z2 = (float(v) / n for v in axis)
    # x = ref x z with ref = e_x (or e_y when z is close to e_x), normalised; y = z x x
    if abs(z0) < 0.9:
        x = (0.0, -z2, z1)
    else:
        x = (z2, 0.0, -z0)
    k = 1.0 / math.sqrt(x[0] * x[0] + x[1] * x[1] + x[2] * x[2])
    x0, x1, x2 = x[0] * k, x[1] * k, x[2] * k
    y0, y1, y2 = z1 * x2 - z2 * x1, z2 * x0 - z0 * x2, z0 * x1 - z1 * x0
    return np.array([[x0, y0, z0], [x1, y1, z1], [x2, y2, z2]])


# --------------------------------------------------------------------------------------------
# convex approximations


@functools.lru_cache(maxsize=256)
def _mesh_cached(shape: Shape) -> tuple[np.ndarray, np.ndarray]:
    vertices, triangles = convex_mesh(shape)
    vertices.setflags(write=False)
    triangles.setflags(write=False)
    return vertices, triangles


@functools.lru_cache(maxsize=256)
def _convex_cached(shape: Shape) -> coal.CollisionGeometry:
    return make_convex(*_mesh_cached(shape))


def make_convex(vertices: np.ndarray, triangles: np.ndarray) -> coal.Convex:
    """coal.Convex of a closed triangle mesh (counter-clockwise seen from outside)."""
    pts = coal.StdVec_Vec3s()
    pts.extend([np.ascontiguousarray(v, dtype=float) for v in vertices])
    tris = coal.StdVec_Triangle()
    for t in triangles:
        tris.append(coal.Triangle(int(t[0]), int(t[1]), int(t[2])))
    return coal.Convex(pts, tris)


def convex_mesh(shape: Shape) -> tuple[np.ndarray, np.ndarray]:
    """Closed mesh (vertices on the boundary, triangles) of a bounded convex shape.

    Superellipsoids use :func:`superellipsoid_mesh`; intersections :func:`intersection_mesh`.

    Raises:
        UnsupportedShapeError: unbounded, empty or non-convex shapes.
    """
    if isinstance(shape, Superellipsoid):
        return superellipsoid_mesh(shape)
    if isinstance(shape, Composite) and shape.op == 'intersection':
        return intersection_mesh(shape)
    if isinstance(shape, Sphere):
        return superellipsoid_mesh(Superellipsoid((shape.radius_m,) * 3, 1.0, 1.0))
    if isinstance(shape, Ellipsoid):
        return superellipsoid_mesh(Superellipsoid(shape.semi_axes_m, 1.0, 1.0))
    if isinstance(shape, (Box, Cylinder)):
        return intersection_mesh(Composite('intersection', ((shape, np.eye(4)),
                                                            (shape, np.eye(4)))))
    raise UnsupportedShapeError('shape', 'has no bounded convex mesh', shape)


def superellipsoid_mesh(shape: Superellipsoid,
                        n_lat: int = DEFAULT_SAMPLES_LAT) -> tuple[np.ndarray, np.ndarray]:
    """Surface mesh from Barr's parametrisation on a lat-long grid (thesis 4.1 superellipsoid).

    ``x = a c(eta)^e1 c(w)^e2, y = b c(eta)^e1 s(w)^e2, z = c s(eta)^e1`` (signed powers),
    ``n_lat - 1`` latitude rings of ``2 n_lat`` points plus the two poles. Uniform steps in
    (eta, w) cluster the samples at the edges of boxy shapes (e < 1), where the curvature is.

    Returns:
        (vertices (K, 3) [m], triangles (T, 3)).
    """
    a, b, c = shape.semi_axes_m
    n_ring = 2 * n_lat
    eta = np.linspace(-0.5 * math.pi, 0.5 * math.pi, n_lat + 1)[1:-1]
    omega = np.linspace(-math.pi, math.pi, n_ring, endpoint=False)
    ee, ww = np.meshgrid(eta, omega, indexing='ij')
    ce = _spow(np.cos(ee), shape.e1)
    ring_pts = np.stack([a * ce * _spow(np.cos(ww), shape.e2),
                         b * ce * _spow(np.sin(ww), shape.e2),
                         c * _spow(np.sin(ee), shape.e1)], axis=-1).reshape(-1, 3)
    n_rings = len(eta)
    south, north = n_rings * n_ring, n_rings * n_ring + 1
    verts = np.vstack([ring_pts, [[0.0, 0.0, -c], [0.0, 0.0, c]]])
    tris = []
    for i in range(n_rings - 1):
        for j in range(n_ring):
            j2 = (j + 1) % n_ring
            v00, v01 = i * n_ring + j, i * n_ring + j2
            v10, v11 = (i + 1) * n_ring + j, (i + 1) * n_ring + j2
            tris.append((v00, v01, v11))
            tris.append((v00, v11, v10))
    top = (n_rings - 1) * n_ring
    for j in range(n_ring):
        j2 = (j + 1) % n_ring
        tris.append((south, j2, j))
        tris.append((north, top + j, top + j2))
    return verts, _orient_outward(verts, np.array(tris, dtype=int), np.zeros(3))


def _spow(v: np.ndarray, e: float) -> np.ndarray:
    return np.sign(v) * np.abs(v) ** e


def _orient_outward(verts: np.ndarray, tris: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """Flip triangles of a star-shaped mesh so that they are counter-clockwise from outside."""
    p0, p1, p2 = verts[tris[:, 0]], verts[tris[:, 1]], verts[tris[:, 2]]
    u, w = p1 - p0, p2 - p0
    nrm = np.empty_like(u)  # row-wise u x w (np.cross has a large per-call overhead)
    nrm[:, 0] = u[:, 1] * w[:, 2] - u[:, 2] * w[:, 1]
    nrm[:, 1] = u[:, 2] * w[:, 0] - u[:, 0] * w[:, 2]
    nrm[:, 2] = u[:, 0] * w[:, 1] - u[:, 1] * w[:, 0]
    flip = np.einsum('ij,ij->i', nrm, (p0 + p1 + p2) / 3.0 - centre) < 0.0
    out = tris.copy()
    out[flip, 1], out[flip, 2] = tris[flip, 2], tris[flip, 1]
    return out


def icosphere(level: int) -> tuple[np.ndarray, np.ndarray]:
    """Unit icosphere: an icosahedron subdivided ``level`` times -> (dirs (K, 3), tris (T, 3)).

    K = 10 * 4^level + 2 (level 4: 2562, level 5: 10242).
    """
    t = (1.0 + math.sqrt(5.0)) / 2.0
    verts = [(-1, t, 0), (1, t, 0), (-1, -t, 0), (1, -t, 0), (0, -1, t), (0, 1, t),
             (0, -1, -t), (0, 1, -t), (t, 0, -1), (t, 0, 1), (-t, 0, -1), (-t, 0, 1)]
    v = [np.array(p, dtype=float) / np.linalg.norm(p) for p in verts]
    tris = [(0, 11, 5), (0, 5, 1), (0, 1, 7), (0, 7, 10), (0, 10, 11), (1, 5, 9), (5, 11, 4),
            (11, 10, 2), (10, 7, 6), (7, 1, 8), (3, 9, 4), (3, 4, 2), (3, 2, 6), (3, 6, 8),
            (3, 8, 9), (4, 9, 5), (2, 4, 11), (6, 2, 10), (8, 6, 7), (9, 8, 1)]
    for _ in range(level):
        cache: dict[tuple[int, int], int] = {}

        def mid(i: int, j: int) -> int:
            key = (min(i, j), max(i, j))
            if key not in cache:
                m = v[i] + v[j]
                v.append(m / np.linalg.norm(m))
                cache[key] = len(v) - 1
            return cache[key]

        new = []
        for a, b, c in tris:
            ab, bc, ca = mid(a, b), mid(b, c), mid(c, a)
            new += [(a, ab, ca), (b, bc, ab), (c, ca, bc), (ab, bc, ca)]
        tris = new
    dirs = np.array(v)
    return dirs, _orient_outward(dirs, np.array(tris, dtype=int), np.zeros(3))


def intersection_mesh(shape: Composite, level: int = 5) -> tuple[np.ndarray, np.ndarray]:
    """Boundary mesh of a bounded convex intersection by bisection along icosphere rays.

    An interior point o is the mean of the children's surface samples that lie inside all
    other children (inside, by convexity); along each icosphere direction u the boundary
    point o + t u is found by 48 bisection steps on the exact membership test
    :func:`cell.core.obstacles.contains` (a convex set is star-shaped about o). The mesh is
    the icosphere's triangulation carried over radially.

    Raises:
        UnsupportedShapeError: non-convex children, unbounded or empty intersection.
    """
    children = []
    for child, pose in shape.children:
        parts = convex_parts(child, np.array(pose))
        if len(parts) != 1:
            raise UnsupportedShapeError('children', 'of an intersection must be convex')
        children.append(parts[0])
    centre, radius = bounding_sphere(shape)
    if not math.isfinite(radius):
        raise UnsupportedShapeError('shape', 'is an unbounded intersection (no finite '
                                    'convex approximation)')
    tol = 1e-9 * max(radius, 1e-3)
    origin = _interior_point(children, tol)
    dirs, tris = icosphere(level)
    lo = np.zeros(len(dirs))
    hi = np.full(len(dirs), 2.0 * radius + float(np.linalg.norm(origin - centre)))
    for _ in range(48):
        t = 0.5 * (lo + hi)
        inside = contains(shape, origin + dirs * t[:, None], tol)
        lo = np.where(inside, t, lo)
        hi = np.where(inside, hi, t)
    return origin + dirs * lo[:, None], tris


def _interior_point(children: list[tuple[Shape, np.ndarray]], tol: float) -> np.ndarray:
    samples = []
    for i, (child, pose) in enumerate(children):
        if isinstance(child, HalfSpace):
            continue
        if isinstance(child, Composite):
            local = intersection_mesh(child, 3)[0]
        else:
            local = convex_mesh(child)[0] if isinstance(child, Superellipsoid) else \
                _surface_samples(child)
        pts = transform_points(pose, local)
        keep = np.ones(len(pts), dtype=bool)
        for j, (other, opose) in enumerate(children):
            if j != i:
                keep &= contains(other, transform_points(np.linalg.inv(opose), pts), tol)
        samples.append(pts[keep])
    inside = np.vstack(samples) if samples else np.zeros((0, 3))
    if len(inside) < 4:
        raise UnsupportedShapeError('shape', 'is an empty or degenerate intersection')
    return inside.mean(axis=0)


def _surface_samples(shape: Shape, n: int = 24) -> np.ndarray:
    """Coarse surface samples of a sphere, ellipsoid, box or cylinder (shape frame) [m]."""
    if isinstance(shape, Sphere):
        return shape.radius_m * fibonacci_directions(n * n)
    if isinstance(shape, Ellipsoid):
        return np.asarray(shape.semi_axes_m) * fibonacci_directions(n * n)
    if isinstance(shape, Box):
        h = 0.5 * np.asarray(shape.size_m)
        g = np.linspace(-1.0, 1.0, n)
        uu, vv = (m.ravel() for m in np.meshgrid(g, g, indexing='ij'))
        out = []
        for axis in range(3):
            i, j = [k for k in range(3) if k != axis]
            for sgn in (-1.0, 1.0):
                f = np.empty((uu.size, 3))
                f[:, axis], f[:, i], f[:, j] = sgn * h[axis], uu * h[i], vv * h[j]
                out.append(f)
        return np.vstack(out)
    if isinstance(shape, Cylinder):
        w = np.linspace(-math.pi, math.pi, 2 * n, endpoint=False)
        z = np.linspace(-0.5 * shape.height_m, 0.5 * shape.height_m, n)
        ww, zz = np.meshgrid(w, z, indexing='ij')
        side = np.stack([shape.radius_m * np.cos(ww), shape.radius_m * np.sin(ww), zz],
                        axis=-1).reshape(-1, 3)
        rr = np.linspace(0.0, shape.radius_m, n)
        ww2, rr2 = np.meshgrid(w, rr, indexing='ij')
        disc = np.stack([rr2 * np.cos(ww2), rr2 * np.sin(ww2)], axis=-1).reshape(-1, 2)
        caps = [np.column_stack([disc, np.full(len(disc), s * 0.5 * shape.height_m)])
                for s in (-1.0, 1.0)]
        return np.vstack([side] + caps)
    raise UnsupportedShapeError('shape', 'has no surface samples', shape)


def fibonacci_directions(n: int) -> np.ndarray:
    """Return n nearly uniform unit vectors (Fibonacci sphere) -> (n, 3)."""
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    rho = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    phi = i * math.pi * (3.0 - math.sqrt(5.0))
    return np.column_stack([rho * np.cos(phi), rho * np.sin(phi), z])


def support_gap(shape: Shape, vertices: np.ndarray, directions: np.ndarray) -> float:
    """Max gap ``h_shape(u) - h_vertices(u)`` of support functions over unit directions [m].

    The shape's support is taken from a 4x denser mesh; an inscribed approximation gives
    a gap >= 0 whose maximum is the worst-case distance error of the approximation.
    """
    if isinstance(shape, Superellipsoid):
        dense = superellipsoid_mesh(shape, 3 * DEFAULT_SAMPLES_LAT)[0]
    elif isinstance(shape, Composite):
        # dense samples of each child's surface that lie inside all other children (they are
        # on the boundary of the intersection, edges included up to their spacing)
        chunks = [vertices]
        for i, (child, pose) in enumerate(shape.children):
            if isinstance(child, (Sphere, Ellipsoid, Box, Cylinder)):
                pts = transform_points(np.array(pose), _surface_samples(child, 120))
                keep = np.ones(len(pts), dtype=bool)
                for j, (other, opose) in enumerate(shape.children):
                    if j != i:
                        keep &= contains(other, transform_points(np.linalg.inv(np.array(
                            opose)), pts), 1e-12)
                chunks.append(pts[keep])
        dense = np.vstack(chunks)
    else:
        dense = convex_mesh(shape)[0]
    u = np.asarray(directions, dtype=float)
    return float(np.max((dense @ u.T).max(axis=0) - (vertices @ u.T).max(axis=0)))
