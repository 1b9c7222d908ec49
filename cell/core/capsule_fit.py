"""Capsule covers of the robot's shape, and its self-collision pairs from sampling.

The controller sees the robot as capsules (segment + radius, thesis 4.2); the ground truth is
the convex collision meshes of the URDF (`cell.core.robot_shape`). This module fits capsules
that *cover* those shapes with a stated margin, and derives the self-collision pairs the way
MoveIt's setup assistant derives its collision matrix: by sampling the joint space.

Cover. A capsule of radius R on the segment [a, b] contains the point p at depth
R - dist(p, [a, b]). Every point of a shape lies at least `margin_m` inside the union of its
link's capsules if every shape vertex lies within R - margin of the segment of one capsule
whose piece contains it: the "core" capsule of radius R - margin is convex, so it contains
the convex hull of the vertices it covers. With one capsule per convex shape that is the
whole solid. With several, the shape is cut by planes into convex pieces (a piece's vertices
are the shape's vertices on its side of the plane and the plane's intersections with the
shape's edges, `cut_convex`), and each piece gets the capsule that covers its vertices.

Fit of one capsule (`fit_capsule`), minimising its volume pi R^2 L + 4/3 pi R^3 (objective
'volume') or its gap from the shape (objective 'gap', below): for an axis
line (point o, unit direction u) and a core radius rho at least the largest distance rho_p of
a point from the line, the shortest segment on that line follows in closed form: with t_p the
points' coordinates along u and s_p = sqrt(rho^2 - rho_p^2), b = max(t_p - s_p) and
a = min(t_p + s_p) (a sphere where a > b). The axis direction is searched on a grid of
directions, each with the line through the centre of the minimum enclosing circle of the
points projected on the plane normal to it (Welzl) and the best rho on a grid; the best few
are refined by Nelder-Mead over (direction, line position, rho). The result is rounded to
0.1 mm with the radius rounded up so that the cover holds for the rounded numbers.

Least volume is not least bulge: a capsule round a boxy shape reaches far beyond its faces
(about (sqrt 2 - 1) h beside a square section of half side h, more past its ends), and that
gap is what makes the controller see contacts the meshes do not have. The objective 'gap'
(`FitConfig.objective`) minimises instead the largest distance of a capsule point from the
piece it covers: for convex K inside a capsule C that is their Hausdorff distance,
sup over unit n of h_C(n) - h_K(n) with the support functions h_K(n) = max_p n.p and
h_C(n) = max(n.a, n.b) + R (`HullGap`: dense sphere directions plus the hull's face
normals; h_K once per piece, so an evaluation is two small products). The same search
(lines from the least-volume fit and the principal / frame axes, Nelder-Mead over
direction, line position and rho) minimises it, the volume breaking ties.

Several capsules per link (`fit_covers`): greedy splitting. Every piece keeps its best cut
(plane normals: the link axes, the piece's principal axes and its capsule's axis, offsets on
a grid of the points' projections); the split that saves the most volume over all links is
made next, until the number of capsules asked for is reached. Objective 'gap': a piece's
candidates are its best plane cut and its best cross (`best_cross`: two near-orthogonal
planes through its middle, 4 pieces, the 2 x 2 tiling of a boxy section that one cut alone
cannot reach: two slabs of a square bulge nearly as much as the square); the step made is
the one that lowers its body's largest piece gap the most per capsule added (its body's
gap being the largest of its pieces': an upper bound of the sampled gap of the union).

Self pairs (`study_self_pairs`): the minimum signed mesh distance of every pair of shapes on
non-adjacent bodies (`robot_shape.non_adjacent_pairs`) over uniform samples of the joint
space within the limits, the corners of the wrist joints' limits, and a local refinement
(Nelder-Mead in the joint space) from the closest samples; coal `Convex` distances placed by
Pinocchio (`pin.computeDistances` on a `pin.GeometryModel`). Classified as MoveIt does:
'never' (minimum distance above `never_m`: not checked), 'always' (in collision at every
sample: not checked, reported), else 'checked' (the ground-truth monitor's
`shape_self_pairs`).

The controller's capsule pairs follow the real geometry as MoveIt's setup assistant does
(`study_capsule_pairs`): a capsule pair on the non-adjacent bodies (A, B) is a controller
self pair iff some mesh pair of A and B comes within `touch_m` (10 mm) somewhere in the
sampling. The capsules cover the meshes with a margin, so they overlap where the meshes do
not touch; an overlap of capsules whose meshes never come that close is a false contact and
is not checked (the monitor still measures every non-adjacent mesh pair, so a wrong
sample-based claim is seen there). The capsule distances are sampled too, for the record.

Pure module: numpy, pinocchio, coal.
"""

from __future__ import annotations

from dataclasses import dataclass
import math
from typing import NamedTuple, Sequence

import coal
import numpy as np
import pinocchio as pin

from cell.core.robot_shape import adjacent_joints, BodyShape, body_joints, non_adjacent_pairs

ROUND_M = 1e-4  # the YAML's resolution of capsule ends and radii [m]
OBJECTIVES = ('volume', 'gap')  # what `fit_capsule` minimises (`FitConfig.objective`)


class CapsuleFitError(ValueError):
    """A fitting input is invalid (the message names it and its value)."""


@dataclass(frozen=True)
class FitConfig:
    """Settings of the capsule fit.

    Attributes:
        margin_m: every point of a shape lies at least this deep inside its cover [m].
        directions: axis directions of the search grid (a half sphere, Fibonacci points).
        rho_steps: core radii tried per grid direction.
        refine: best grid directions refined by Nelder-Mead.
        nm_iterations: Nelder-Mead iterations per refinement.
        cut_offsets: plane offsets tried per cut normal (a grid over the points' extent).
        cut_refine: best cuts (by a quick fit) fitted in full before one is chosen.
        seed: seed of the random point order of the minimum enclosing circle (Welzl).
        objective: 'volume' (least capsule volume) or 'gap' (least Hausdorff distance of
            the capsule from its piece's convex hull, `HullGap`: how far the capsule bulges
            beyond the shape at worst; the volume breaks ties).
        gap_directions: unit directions on which the gap's support functions are compared
            (Fibonacci sphere; the piece's face normals are added).
        gap_starts: volume-fit starts (and principal / link axes) refined for the gap.
    """

    margin_m: float = 0.01
    directions: int = 240
    rho_steps: int = 40
    refine: int = 4
    nm_iterations: int = 400
    cut_offsets: int = 13
    cut_refine: int = 4
    seed: int = 0
    objective: str = 'volume'
    gap_directions: int = 2000
    gap_starts: int = 4

    def __post_init__(self) -> None:
        if not (math.isfinite(self.margin_m) and self.margin_m >= 0.0):
            raise CapsuleFitError(f'margin_m must be >= 0, got {self.margin_m}')
        if self.objective not in OBJECTIVES:
            raise CapsuleFitError(f'objective must be one of {OBJECTIVES}, got '
                                  f'{self.objective!r}')
        for name in ('directions', 'rho_steps', 'refine', 'nm_iterations', 'cut_offsets',
                     'cut_refine', 'gap_directions', 'gap_starts'):
            v = getattr(self, name)
            if not (isinstance(v, int) and v >= 1):
                raise CapsuleFitError(f'{name} must be an integer >= 1, got {v!r}')

    def quick(self) -> FitConfig:
        """A coarser search for ranking cut candidates."""
        return FitConfig(margin_m=self.margin_m, directions=60, rho_steps=16, refine=1,
                         nm_iterations=120, cut_offsets=self.cut_offsets,
                         cut_refine=self.cut_refine, seed=self.seed, objective=self.objective,
                         gap_directions=min(self.gap_directions, 600), gap_starts=1)


class Capsule(NamedTuple):
    """A capsule in a link frame: segment a-b [m], radius [m] (margin included)."""

    a: np.ndarray
    b: np.ndarray
    radius_m: float

    @property
    def length_m(self) -> float:
        """Length of the segment [m]."""
        return float(np.linalg.norm(self.b - self.a))

    @property
    def volume_m3(self) -> float:
        """Volume pi R^2 L + 4/3 pi R^3 [m^3]."""
        return capsule_volume(self.radius_m, self.length_m)


def capsule_volume(radius_m: float, length_m: float) -> float:
    """Volume of a capsule [m^3]."""
    return math.pi * radius_m ** 2 * length_m + 4.0 / 3.0 * math.pi * radius_m ** 3


def segment_distance(P: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distances (n,) of points P (n, 3) to the segment a-b [m]."""
    P = np.asarray(P, dtype=float)
    d = np.asarray(b, float) - np.asarray(a, float)
    dd = float(d @ d)
    if dd <= 0.0:
        return np.linalg.norm(P - a, axis=1)
    t = np.clip((P - a) @ d / dd, 0.0, 1.0)
    return np.linalg.norm(P - (a + t[:, None] * d), axis=1)


def union_depth(P: np.ndarray, capsules: Sequence[Capsule]) -> np.ndarray:
    """Depth (n,) of points inside the union of capsules (negative: outside) [m]."""
    P = np.asarray(P, dtype=float)
    out = np.full(len(P), -np.inf)
    for c in capsules:
        np.maximum(out, c.radius_m - segment_distance(P, c.a, c.b), out=out)
    return out


# -- minimum enclosing circle (Welzl) ---------------------------------------------------------


def _circle2(p: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, float]:
    c = 0.5 * (p + q)
    return c, float(np.linalg.norm(p - c))


def _circle3(p: np.ndarray, q: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, float]:
    """Circle through three points (the widest pair's circle if they are collinear)."""
    b, c = q - p, s - p
    d = 2.0 * (b[0] * c[1] - b[1] * c[0])
    scale = max(float(b @ b), float(c @ c), 1e-300)
    if abs(d) < 1e-12 * scale:
        best = max((_circle2(p, q), _circle2(p, s), _circle2(q, s)), key=lambda x: x[1])
        return best
    bb, cc = float(b @ b), float(c @ c)
    ux = (c[1] * bb - b[1] * cc) / d
    uy = (b[0] * cc - c[0] * bb) / d
    centre = p + np.array([ux, uy])
    return centre, math.hypot(ux, uy)


def _first_outside(P: np.ndarray, start: int, stop: int, c: np.ndarray, r: float) -> int:
    """Index of the first of P[start:stop] outside the circle (c, r), or -1."""
    if start >= stop:
        return -1
    d = P[start:stop] - c
    out = np.flatnonzero(np.einsum('ij,ij->i', d, d) > (r * (1.0 + 1e-12) + 1e-15) ** 2)
    return start + int(out[0]) if out.size else -1


def min_enclosing_circle(points: np.ndarray, rng: np.random.Generator | None = None
                         ) -> tuple[np.ndarray, float]:
    """Smallest circle (centre (2,), radius) holding 2-D points (n, 2) (Welzl, iterative).

    The incremental form of Welzl's algorithm (expected linear time in a random order):
    each point outside the current circle lies on the boundary of the circle of the points
    so far. rng: the random order (default: seed 0, deterministic).
    """
    P = np.asarray(points, dtype=float)
    if P.ndim != 2 or P.shape[1] != 2 or len(P) == 0:
        raise CapsuleFitError(f'min_enclosing_circle needs (n, 2) points, got {P.shape}')
    rng = np.random.default_rng(0) if rng is None else rng
    P = P[rng.permutation(len(P))]
    n = len(P)
    c, r = P[0].copy(), 0.0
    i = _first_outside(P, 1, n, c, r)
    while i >= 0:
        c, r = P[i].copy(), 0.0
        j = _first_outside(P, 0, i, c, r)
        while j >= 0:
            c, r = _circle2(P[i], P[j])
            k = _first_outside(P, 0, j, c, r)
            while k >= 0:
                c, r = _circle3(P[i], P[j], P[k])
                k = _first_outside(P, k + 1, j, c, r)
            j = _first_outside(P, j + 1, i, c, r)
        i = _first_outside(P, i + 1, n, c, r)
    return c, r


# -- one capsule --------------------------------------------------------------------------------


def _basis(u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors completing u to a right-handed orthonormal basis."""
    h = np.array([1.0, 0.0, 0.0]) if abs(u[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(u, h)
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(u, e1)


def axis_capsule(P: np.ndarray, origin: np.ndarray, u: np.ndarray, rho: float
                 ) -> tuple[np.ndarray, np.ndarray, float]:
    """Shortest segment on a line whose capsule of core radius rho holds the points.

    Returns (a, b, rho_used): rho_used = max(rho, the largest distance of a point from the
    line). b = max(t_p - s_p), a = min(t_p + s_p), s_p = sqrt(rho^2 - rho_p^2); a sphere at
    their middle when a > b.
    """
    D = P - origin
    t = D @ u
    rho2 = np.maximum(np.einsum('ij,ij->i', D, D) - t * t, 0.0)
    rho = max(float(rho), math.sqrt(float(rho2.max())))
    s = np.sqrt(np.maximum(rho * rho - rho2, 0.0))
    tb, ta = float((t - s).max()), float((t + s).min())
    if ta > tb:
        ta = tb = 0.5 * (ta + tb)
    return origin + ta * u, origin + tb * u, rho


def _fibonacci_half_sphere(n: int) -> np.ndarray:
    """Unit vectors (n) spread over the half sphere z >= 0 (golden-angle spiral)."""
    k = np.arange(n) + 0.5
    z = 1.0 - k / n
    phi = k * math.pi * (3.0 - math.sqrt(5.0))
    r = np.sqrt(np.maximum(1.0 - z * z, 0.0))
    return np.column_stack((r * np.cos(phi), r * np.sin(phi), z))


def _nelder_mead(f, x0: np.ndarray, steps: np.ndarray, iterations: int,
                 tol: float = 1e-12) -> tuple[np.ndarray, float]:
    """Minimise f from x0 (standard Nelder-Mead: reflect 1, expand 2, contract 1/2)."""
    n = len(x0)
    X = np.vstack([x0] + [x0 + steps[i] * np.eye(n)[i] for i in range(n)])
    F = np.array([f(x) for x in X])
    for _ in range(iterations):
        order = np.argsort(F, kind='stable')
        X, F = X[order], F[order]
        if F[-1] - F[0] <= tol * max(1.0, abs(F[0])):
            break
        centroid = X[:-1].mean(axis=0)
        xr = centroid + (centroid - X[-1])
        fr = f(xr)
        if fr < F[0]:
            xe = centroid + 2.0 * (centroid - X[-1])
            fe = f(xe)
            X[-1], F[-1] = (xe, fe) if fe < fr else (xr, fr)
        elif fr < F[-2]:
            X[-1], F[-1] = xr, fr
        else:
            xc = centroid + 0.5 * ((xr if fr < F[-1] else X[-1]) - centroid)
            fc = f(xc)
            if fc < min(fr, F[-1]):
                X[-1], F[-1] = xc, fc
            else:
                X[1:] = X[0] + 0.5 * (X[1:] - X[0])
                F[1:] = [f(x) for x in X[1:]]
    i = int(np.argmin(F))
    return X[i], float(F[i])


class _LineFit(NamedTuple):
    volume: float
    origin: np.ndarray
    u: np.ndarray
    rho: float


def _grid(P: np.ndarray, U: np.ndarray, margin: float, rho_steps: int,
          extent: float) -> list[_LineFit]:
    """The best capsule along each direction of U (D, 3), all directions at once.

    The axis passes through an approximate centre of the points' projection on the plane
    normal to u (Badoiu-Clarkson iterations, within about 1 % of the enclosing circle's
    radius: a start for the refinement, which places the line exactly); the core radius is
    the best of rho_steps values from the largest distance of a point from the axis.
    """
    E1 = np.empty_like(U)
    E2 = np.empty_like(U)
    for k, u in enumerate(U):
        E1[k], E2[k] = _basis(u)
    X, Y = P @ E1.T, P @ E2.T  # (n, D)
    cx, cy = X.mean(axis=0), Y.mean(axis=0)
    cols = np.arange(len(U))
    for it in range(1, 200):
        far = np.argmax((X - cx) ** 2 + (Y - cy) ** 2, axis=0)
        cx = cx + (X[far, cols] - cx) / (it + 1)
        cy = cy + (Y[far, cols] - cy) / (it + 1)
    origin = cx[:, None] * E1 + cy[:, None] * E2  # (D, 3)
    T = P @ U.T - np.einsum('dk,dk->d', origin, U)[None, :]  # (n, D)
    rho2 = (X - cx) ** 2 + (Y - cy) ** 2
    r0 = np.sqrt(rho2.max(axis=0))
    rhos = r0[None, :] + (np.linspace(0.0, 1.0, rho_steps) ** 2 * extent)[:, None]
    s = np.sqrt(np.maximum(rhos[:, None, :] ** 2 - rho2[None, :, :], 0.0))  # (K, n, D)
    length = np.maximum((T[None] - s).max(axis=1) - (T[None] + s).min(axis=1), 0.0)
    R = rhos + margin
    vol = math.pi * R ** 2 * length + 4.0 / 3.0 * math.pi * R ** 3  # (K, D)
    k = np.argmin(vol, axis=0)
    return [_LineFit(float(vol[k[d], d]), origin[d], U[d], float(rhos[k[d], d]))
            for d in range(len(U))]


def _welzl_line(P: np.ndarray, u: np.ndarray, margin: float, rho_steps: int, extent: float,
                rng: np.random.Generator) -> _LineFit:
    """The best capsule along u through the exact enclosing circle's centre (Welzl)."""
    e1, e2 = _basis(u)
    c2, _ = min_enclosing_circle(np.column_stack((P @ e1, P @ e2)), rng)
    origin = c2[0] * e1 + c2[1] * e2
    r0 = axis_capsule(P, origin, u, 0.0)[2]
    best = None
    for extra in np.linspace(0.0, 1.0, rho_steps) ** 2 * extent:
        a, b, r = axis_capsule(P, origin, u, r0 + extra)
        v = capsule_volume(r + margin, float(np.linalg.norm(b - a)))
        if best is None or v < best.volume:
            best = _LineFit(v, origin, u, r)
    assert best is not None
    return best


def _refine(P: np.ndarray, start: _LineFit, margin: float, iterations: int) -> _LineFit:
    """Nelder-Mead over (direction, line position, rho) from a grid direction's capsule."""
    u0, o0 = start.u, start.origin
    e1, e2 = _basis(u0)

    def unpack(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
        u = u0 + x[0] * e1 + x[1] * e2
        return o0 + x[2] * e1 + x[3] * e2, u / np.linalg.norm(u), float(x[4])

    def volume(x: np.ndarray) -> float:
        o, u, rho = unpack(x)
        a, b, rho = axis_capsule(P, o, u, rho)
        return capsule_volume(rho + margin, float(np.linalg.norm(b - a)))

    x0 = np.array([0.0, 0.0, 0.0, 0.0, start.rho])
    steps = np.array([0.05, 0.05, 0.01, 0.01, 0.01])
    x, v = _nelder_mead(volume, x0, steps, iterations)
    x, v = _nelder_mead(volume, x, 0.3 * steps, iterations)  # a restart past a collapse
    o, u, rho = unpack(x)
    return _LineFit(v, o, u, rho) if v < start.volume else start


def sphere_directions(n: int) -> np.ndarray:
    """Unit vectors (n, 3) spread over the whole sphere (golden-angle spiral)."""
    k = np.arange(n) + 0.5
    z = 1.0 - 2.0 * k / n
    phi = k * math.pi * (3.0 - math.sqrt(5.0))
    r = np.sqrt(np.maximum(1.0 - z * z, 0.0))
    return np.column_stack((r * np.cos(phi), r * np.sin(phi), z))


def hull_face_normals(points: np.ndarray) -> np.ndarray:
    """Outward unit normals (F, 3) of the faces of hull(points) (qhull via coal).

    Empty (0, 3) if the points span no solid (a plane, a line, a point).
    """
    P = np.asarray(points, dtype=float)
    if len(P) < 4 or np.linalg.matrix_rank(P - P.mean(axis=0), tol=1e-9) < 3:
        return np.zeros((0, 3))
    pts = coal.StdVec_Vec3s()
    pts.extend([np.ascontiguousarray(p, dtype=float) for p in P])
    try:
        hull = coal.Convex.convexHull(pts, True, None)
    except Exception:  # qhull refuses a degenerate input: no face normals  # noqa: BLE001
        return np.zeros((0, 3))
    n = int(hull.num_normals_and_offsets)
    return np.array([hull.normal(i) for i in range(n)], dtype=float).reshape(-1, 3)


class HullGap:
    """How far a capsule bulges beyond a convex piece: their Hausdorff distance.

    For convex sets K inside C the largest distance of a point of C from K is the
    Hausdorff distance, sup over unit n of h_C(n) - h_K(n), with the support functions
    h_K(n) = max_p n.p (the piece's points p) and, for the capsule (a, b, R),
    h_C(n) = max(n.a, n.b) + R. The sup is taken over `directions` sphere directions and
    the hull's face normals (where h_K has its kinks): a lower bound of the exact value
    that converges as the directions get denser (an angular spacing delta misses at most
    about diam(C) delta^2 / 2 where the difference is smooth). h_K is computed once per
    piece, so one evaluation costs two (D, 3) products.
    """

    def __init__(self, points: np.ndarray, directions: int = 2000) -> None:
        P = np.asarray(points, dtype=float)
        if P.ndim != 2 or P.shape[1] != 3 or len(P) < 1:
            raise CapsuleFitError(f'HullGap needs (n, 3) points, got shape {P.shape}')
        if not (isinstance(directions, int) and directions >= 1):
            raise CapsuleFitError(f'directions must be an integer >= 1, got {directions!r}')
        self.N = np.vstack((sphere_directions(directions), hull_face_normals(P)))
        self.h = (P @ self.N.T).max(axis=0)  # support function of the piece (D,)

    def __call__(self, a: np.ndarray, b: np.ndarray, radius_m: float) -> float:
        """The gap [m] of the capsule (a, b, radius_m) that holds the piece."""
        return float((np.maximum(self.N @ a, self.N @ b) + radius_m - self.h).max())

    def of(self, c: Capsule) -> float:
        """The gap [m] of a capsule that holds the piece."""
        return self(c.a, c.b, c.radius_m)


def _gap_refine(P: np.ndarray, gap: HullGap, start: _LineFit, margin: float,
                iterations: int) -> tuple[float, _LineFit]:
    """Nelder-Mead over (direction, line position, rho) minimising the gap (+ volume tie)."""
    u0, o0 = start.u, start.origin
    e1, e2 = _basis(u0)

    def unpack(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
        u = u0 + x[0] * e1 + x[1] * e2
        return o0 + x[2] * e1 + x[3] * e2, u / np.linalg.norm(u), float(x[4])

    def score(x: np.ndarray) -> float:
        o, u, rho = unpack(x)
        a, b, rho = axis_capsule(P, o, u, rho)
        R = rho + margin
        return gap(a, b, R) + GAP_VOLUME_TIE * capsule_volume(R, float(np.linalg.norm(b - a)))

    x0 = np.array([0.0, 0.0, 0.0, 0.0, start.rho])
    steps = np.array([0.05, 0.05, 0.01, 0.01, 0.01])
    x, v = _nelder_mead(score, x0, steps, iterations)
    x, v = _nelder_mead(score, x, 0.3 * steps, iterations)
    o, u, rho = unpack(x)
    return v, _LineFit(v, o, u, rho)


# the volume's weight in the gap objective [m / m^3]: 1 l counts as 0.1 mm (a tie-break)
GAP_VOLUME_TIE = 0.1


def capsule_gap(points: np.ndarray, c: Capsule, directions: int = 2000) -> float:
    """Hausdorff gap [m] of a capsule from the hull of the points it holds (`HullGap`)."""
    return HullGap(points, directions).of(c)


def round_capsule(P: np.ndarray, a: np.ndarray, b: np.ndarray, margin_m: float,
                  step_m: float = ROUND_M) -> Capsule:
    """The capsule with ends rounded to step_m and the radius rounded up to keep the cover."""
    a = np.round(np.asarray(a, float) / step_m) * step_m
    b = np.round(np.asarray(b, float) / step_m) * step_m
    need = float(segment_distance(P, a, b).max()) + margin_m
    r = math.ceil(need / step_m - 1e-9) * step_m
    if r < need:  # floating point of the product
        r += step_m
    return Capsule(a, b, float(round(r, 10)))


def fit_capsule(points: np.ndarray, config: FitConfig = FitConfig()) -> Capsule:
    """The capsule of least volume (or least gap) holding every point >= margin_m inside.

    config.objective 'volume': least volume; 'gap': least `HullGap` (the capsule's largest
    distance from the points' hull), searched by Nelder-Mead from the least-volume lines
    and the principal / frame axes; ends rounded, radius rounded up (`round_capsule`).

    points (n, 3) [m]: their convex hull is what the capsule covers. Deterministic for a
    config (its seed orders the enclosing-circle algorithm).
    """
    P = np.asarray(points, dtype=float)
    if P.ndim != 2 or P.shape[1] != 3 or len(P) < 1 or not np.isfinite(P).all():
        raise CapsuleFitError(f'fit_capsule needs finite (n, 3) points, got shape {P.shape}')
    rng = np.random.default_rng(config.seed)
    m = config.margin_m
    extent = 0.5 * float(np.linalg.norm(P.max(axis=0) - P.min(axis=0))) + 1e-6
    _, _, Vt = np.linalg.svd(P - P.mean(axis=0), full_matrices=False)
    U = np.vstack((_fibonacci_half_sphere(config.directions), Vt, np.eye(3)))
    grid = sorted(_grid(P, U, m, config.rho_steps, extent), key=lambda g: g.volume)
    starts: list[_LineFit] = []
    for g in grid:  # the best few, at least 10 degrees apart
        if all(abs(float(g.u @ s.u)) < math.cos(math.radians(10.0)) for s in starts):
            starts.append(g)
        if len(starts) == config.refine:
            break
    # each start also from the exact enclosing circle's centre along its direction
    starts += [_welzl_line(P, s.u, m, config.rho_steps, extent, rng) for s in starts]
    refined = sorted((_refine(P, s, m, config.nm_iterations) for s in starts),
                     key=lambda g: g.volume)
    best = refined[0]
    if config.objective == 'gap':
        gap = HullGap(P, config.gap_directions)
        # the least-volume lines, and the principal and frame axes through the enclosing
        # circle's centre (a boxy piece's least gap is often along an edge direction)
        axes = (list(Vt) + list(np.eye(3))) if config.gap_starts > 1 else []
        seeds = refined[:config.gap_starts] + [
            _welzl_line(P, u, m, config.rho_steps, extent, rng) for u in axes]
        best = min((_gap_refine(P, gap, s, m, config.nm_iterations) for s in seeds),
                   key=lambda r: r[0])[1]
    a, b, _ = axis_capsule(P, best.origin, best.u, best.rho)
    return round_capsule(P, a, b, m)


# -- convex pieces --------------------------------------------------------------------------


def _hull_2d(Q: np.ndarray) -> np.ndarray:
    """Indices of the convex hull vertices of 2-D points (Andrew's monotone chain)."""
    order = np.lexsort((Q[:, 1], Q[:, 0]))
    pts = Q[order].tolist()
    idx = order.tolist()

    def chain(seq: list[int]) -> list[int]:
        h: list[int] = []
        for k in seq:
            x, y = pts[k]
            while len(h) >= 2:
                x1, y1 = pts[h[-2]]
                x2, y2 = pts[h[-1]]
                if (x2 - x1) * (y - y1) - (y2 - y1) * (x - x1) > 1e-15:
                    break
                h.pop()
            h.append(k)
        return h

    if len(pts) < 3:
        return np.asarray(idx, dtype=int)
    lower = chain(list(range(len(pts))))
    upper = chain(list(range(len(pts) - 1, -1, -1)))
    return np.asarray([idx[k] for k in lower[:-1] + upper[:-1]], dtype=int)


def cut_convex(points: np.ndarray, normal: np.ndarray, offset: float,
               tol: float = 1e-9) -> tuple[np.ndarray, np.ndarray] | None:
    """The two convex pieces of hull(points) cut by the plane n.x = offset (their points).

    A piece's points: the points on its side (those on the plane go to both) and the
    vertices of the section, found among the plane's intersections with every segment
    between a point below and one above (a superset of the hull's edges, all inside the
    hull) as their planar convex hull. Returns (below, above), or None if the plane does
    not cut the hull.
    """
    P = np.asarray(points, dtype=float)
    n = np.asarray(normal, dtype=float)
    n = n / np.linalg.norm(n)
    s = P @ n - offset
    below, above = s < -tol, s > tol
    on = ~below & ~above
    if not below.any() or not above.any():
        return None
    Pa, Pb = P[above], P[below]
    sa, sb = s[above], s[below]
    w = sa[:, None] / (sa[:, None] - sb[None, :])
    X = (Pa[:, None, :] + w[..., None] * (Pb[None, :, :] - Pa[:, None, :])).reshape(-1, 3)
    X = np.vstack((X, P[on]))
    e1, e2 = _basis(n)
    X = X[_hull_2d(np.column_stack((X @ e1, X @ e2)))]
    X = X - np.outer(X @ n - offset, n)  # exactly on the plane (round-off)
    return np.vstack((P[below | on], X)), np.vstack((P[above | on], X))


class Cut(NamedTuple):
    """A plane n.x = offset splitting a piece, and the capsules of its two sides.

    Or a cross (`second` = (normal, offset) of a second plane cutting both sides): 4 pieces.
    """

    normal: np.ndarray
    offset: float
    pieces: tuple[np.ndarray, ...]
    capsules: tuple[Capsule, ...]
    second: tuple[np.ndarray, float] | None = None

    @property
    def added(self) -> int:
        """Capsules the cut adds to the cover (1 for a plane, 3 for a cross)."""
        return len(self.capsules) - 1

    @property
    def volume_m3(self) -> float:
        """Sum of the capsules' volumes [m^3]."""
        return sum(c.volume_m3 for c in self.capsules)

    def gap_m(self, directions: int = 2000) -> float:
        """The largest of the capsules' gaps from their pieces (`HullGap`) [m]."""
        return max(capsule_gap(p, c, directions) for p, c in zip(self.pieces, self.capsules))

    def score(self, config: FitConfig) -> float:
        """What the cut search minimises: the volume [m^3] or the gap [m] (+ volume tie)."""
        if config.objective == 'gap':
            return self.gap_m(config.gap_directions) + GAP_VOLUME_TIE * self.volume_m3
        return self.volume_m3


def best_cut(points: np.ndarray, capsule: Capsule, config: FitConfig = FitConfig()
             ) -> Cut | None:
    """The plane cut of a piece whose two capsules score best (`Cut.score`).

    Objective 'volume': the least total volume; 'gap': the least larger gap of the two.

    Normals: the link frame's axes, the piece's principal axes and its capsule's axis;
    offsets on a grid over the points' projections (5 % to 95 %). Ranked by a quick fit
    (`FitConfig.quick`), the best `cut_refine` fitted in full.
    """
    P = np.asarray(points, dtype=float)
    uniq = _cut_normals(P, capsule)
    quick = config.quick()
    ranked = []
    for n in uniq:
        proj = P @ n
        lo, hi = float(proj.min()), float(proj.max())
        for f in np.linspace(0.05, 0.95, config.cut_offsets):
            d = lo + f * (hi - lo)
            pieces = cut_convex(P, n, d)
            if pieces is None:
                continue
            caps = (fit_capsule(pieces[0], quick), fit_capsule(pieces[1], quick))
            ranked.append((Cut(n, float(d), pieces, caps).score(quick), n, d, pieces))
    if not ranked:
        return None
    ranked.sort(key=lambda r: r[0])
    best: Cut | None = None
    for _, n, d, pieces in ranked[:config.cut_refine]:
        caps = (fit_capsule(pieces[0], config), fit_capsule(pieces[1], config))
        cut = Cut(n, float(d), pieces, caps)
        if best is None or cut.score(config) < best.score(config):
            best = cut
    return best


def _cut_normals(P: np.ndarray, capsule: Capsule) -> list[np.ndarray]:
    """Distinct cut normals: the frame axes, the principal axes, the capsule's axis."""
    _, _, Vt = np.linalg.svd(P - P.mean(axis=0), full_matrices=False)
    normals = list(np.eye(3)) + list(Vt)
    if capsule.length_m > 1e-6:
        normals.append((capsule.b - capsule.a) / capsule.length_m)
    uniq: list[np.ndarray] = []
    for n in normals:
        n = n / np.linalg.norm(n)
        if all(abs(float(n @ m)) < 0.999 for m in uniq):
            uniq.append(n)
    return uniq


def best_cross(points: np.ndarray, capsule: Capsule, config: FitConfig = FitConfig()
               ) -> Cut | None:
    """The cross of two planes whose 4 capsules have the least score (`Cut.score`).

    The planes are near-orthogonal (|n1.n2| < 0.3), through the middle of the piece's extent
    along each.

    What a greedy single cut cannot see: a box of square section bulges from one capsule by
    about (sqrt 2 - 1) h; halving one side leaves two slabs that bulge nearly as much, a
    2 x 2 tiling of the section halves the bulge. Ranked by a quick fit, the best
    `cut_refine` fitted in full. None if no pair of normals cuts the piece in 4.
    """
    P = np.asarray(points, dtype=float)
    uniq = _cut_normals(P, capsule)
    quick = config.quick()
    ranked = []
    for i, n1 in enumerate(uniq):
        for n2 in uniq[i + 1:]:
            if abs(float(n1 @ n2)) >= 0.3:
                continue
            p1 = P @ n1
            d1 = 0.5 * float(p1.min() + p1.max())
            halves = cut_convex(P, n1, d1)
            if halves is None:
                continue
            p2 = P @ n2
            d2 = 0.5 * float(p2.min() + p2.max())
            quarters = [cut_convex(h, n2, d2) for h in halves]
            if any(q is None for q in quarters):
                continue
            pieces = tuple(q for pair in quarters for q in pair)
            caps = tuple(fit_capsule(q, quick) for q in pieces)
            cut = Cut(n1, d1, pieces, caps, (n2, d2))
            ranked.append((cut.score(quick), cut))
    if not ranked:
        return None
    ranked.sort(key=lambda r: r[0])
    best: Cut | None = None
    for _, c in ranked[:config.cut_refine]:
        cut = c._replace(capsules=tuple(fit_capsule(q, config) for q in c.pieces))
        if best is None or cut.score(config) < best.score(config):
            best = cut
    return best


# -- covers of a robot ------------------------------------------------------------------------


class ShapeGroup(NamedTuple):
    """Shapes on one rigid body, covered together, points in the frame of `link`."""

    name: str
    link: str
    shapes: tuple[str, ...]
    points: np.ndarray
    volume_m3: float


class LinkCover(NamedTuple):
    """A group's cover: its pieces (points) and their capsules, in the frame of `link`."""

    group: ShapeGroup
    pieces: tuple[np.ndarray, ...]
    capsules: tuple[Capsule, ...]


def shape_volume(shape: BodyShape) -> float:
    """Volume of a shape's solid [m^3] (coal's own computation)."""
    return float(shape.geometry.computeVolume())


def link_to_link(model: pin.Model, src: str, dst: str) -> np.ndarray:
    """4x4 pose of frame src in frame dst; both must be fixed on one joint."""
    fs = model.frames[model.getFrameId(src)]
    fd = model.frames[model.getFrameId(dst)]
    if fs.parentJoint != fd.parentJoint:
        raise CapsuleFitError(f'frames {src} and {dst} are not on one body')
    return (fd.placement.inverse() * fs.placement).homogeneous


def shape_groups(model: pin.Model, shapes: Sequence[BodyShape],
                 names: dict[str, str] | None = None) -> list[ShapeGroup]:
    """The shapes grouped by rigid body (the first shape's link names the frame).

    names: a group name per frame link (default: the link name).
    """
    joints = body_joints(model, shapes)
    order: list[int] = []
    members: dict[int, list[BodyShape]] = {}
    for s, j in zip(shapes, joints):
        if j not in members:
            order.append(j)
            members[j] = []
        members[j].append(s)
    out = []
    for j in order:
        group = members[j]
        link = group[0].link
        pts = []
        for s in group:
            T = link_to_link(model, s.link, link)
            pts.append(s.points @ T[:3, :3].T + T[:3, 3])
        name = (names or {}).get(link, link)
        out.append(ShapeGroup(name, link, tuple(s.name for s in group), np.vstack(pts),
                              sum(shape_volume(s) for s in group)))
    return out


class _Piece:
    """A piece of a group under the greedy splitting, with its best cut (lazily)."""

    def __init__(self, g: int, points: np.ndarray, capsule: Capsule, order: float) -> None:
        self.g, self.points, self.capsule, self.order = g, points, capsule, order
        self.cut: Cut | None = None
        self.cross: Cut | None = None
        self.searched = False

    def search(self, config: FitConfig) -> Cut | None:
        if not self.searched:
            self.cut = best_cut(self.points, self.capsule, config)
            self.cross = (best_cross(self.points, self.capsule, config)
                          if config.objective == 'gap' else None)
            self.searched = True
        return self.cut

    def cuts(self, config: FitConfig, room: int) -> list[Cut]:
        """The best plane cut and (objective gap) the best cross, that add <= room."""
        self.search(config)
        return [c for c in (self.cut, self.cross) if c is not None and c.added <= room]

    def gain(self, config: FitConfig) -> float:
        """Volume saved by the best cut [m^3] (-inf: no cut)."""
        cut = self.search(config)
        if cut is None:
            return -math.inf
        return self.capsule.volume_m3 - cut.volume_m3

    def gap(self, config: FitConfig) -> float:
        """The capsule's gap from the piece's hull [m] (`HullGap`)."""
        if not hasattr(self, '_gap'):
            self._gap = capsule_gap(self.points, self.capsule, config.gap_directions)
        return self._gap


# the piece's own gap reduction's weight in the gap gain (a tie-break where two pieces
# share a body's largest gap, so that cutting either alone leaves the body's gap as it is)
PIECE_GAIN_WEIGHT = 0.25


def _gap_gains(pieces: list[_Piece], config: FitConfig, room: int
               ) -> list[tuple[float, Cut | None]]:
    """Per piece: (gain, cut) of its best cut or cross adding <= room capsules.

    The gain: its body's gap reduction + PIECE_GAIN_WEIGHT x its own [m], per capsule added.

    The cut searches are lazy: a piece whose gain cannot exceed the best found so far (its
    bound: body gap - the other pieces' largest + PIECE_GAIN_WEIGHT x its own gap) is not
    searched and gets -inf.
    """
    body: dict[int, list[float]] = {}
    for p in pieces:
        body.setdefault(p.g, []).append(p.gap(config))

    def others(p: _Piece) -> list[float]:
        rest = list(body[p.g])
        rest.remove(p.gap(config))
        return rest

    def bound(p: _Piece) -> float:
        return (max(body[p.g]) - max(others(p) + [0.0])
                + PIECE_GAIN_WEIGHT * p.gap(config))

    out: list[tuple[float, Cut | None]] = [(-math.inf, None)] * len(pieces)
    best = -math.inf
    for k in sorted(range(len(pieces)), key=lambda k: -bound(pieces[k])):
        p = pieces[k]
        if bound(p) <= best and not p.searched:
            continue
        for cut in p.cuts(config, room):
            new = cut.gap_m(config.gap_directions)
            after = max(others(p) + [new])
            gain = (max(body[p.g]) - after
                    + PIECE_GAIN_WEIGHT * (p.gap(config) - new)) / cut.added
            if gain > out[k][0]:
                out[k] = (gain, cut)
        best = max(best, out[k][0])
    return out


def fit_covers(groups: Sequence[ShapeGroup], counts: Sequence[int],
               config: FitConfig = FitConfig(), *, min_gain_m3: float = 0.0,
               min_gap_gain_m: float = 0.0, log=None) -> dict[int, list[LinkCover]]:
    """Covers of the groups with a total of each count of capsules (greedy splitting).

    One capsule per group to start; then, until the count is reached, the best cut among
    all pieces of all groups. Objective 'volume': the cut that saves the most volume, as
    long as it saves at least min_gain_m3 [m^3]. Objective 'gap': the cut that lowers its
    body's largest piece gap (`HullGap`, an upper bound of the body's gap: every point of
    a piece's capsule lies that close to the piece, which is part of the body) the most
    (plus `PIECE_GAIN_WEIGHT` times the piece's own reduction), as long as that gain is at
    least min_gap_gain_m [m]. A capsule costs the controller time: a cut gaining less is
    not worth it; the covers of the larger counts are then those of the last cut made.
    Returns {count: covers in group order}. Pieces within a group are ordered along their
    first capsule's axis (a stable order).
    """
    if not groups:
        raise CapsuleFitError('no shape groups to cover')
    counts = sorted(set(int(c) for c in counts))
    if counts[0] < len(groups):
        raise CapsuleFitError(f'counts {counts}: at least one capsule per group '
                              f'({len(groups)}) is needed')
    pieces = []
    for g, grp in enumerate(groups):
        cap = fit_capsule(grp.points, config)
        pieces.append(_Piece(g, grp.points, cap, 0.0))
        if log:
            log(f'{grp.name}: one capsule r={cap.radius_m:.4f} L={cap.length_m:.4f} '
                f'V={cap.volume_m3 * 1e3:.2f} l (shape {grp.volume_m3 * 1e3:.2f} l), gap '
                f'{pieces[-1].gap(config) * 1e3:.1f} mm')
    axes = {}
    for p in pieces:
        c = p.capsule
        axes[p.g] = ((c.b - c.a) / c.length_m if c.length_m > 1e-9 else np.eye(3)[0], c.a)
    out: dict[int, list[LinkCover]] = {}
    n = len(pieces)
    for target in counts:
        while n < target:
            by_gap = config.objective == 'gap'
            if by_gap:
                gc = _gap_gains(pieces, config, target - n)
                gains = [g for g, _ in gc]
            else:
                gains = [p.gain(config) for p in pieces]
            k = int(np.argmax(gains))
            if not math.isfinite(gains[k]):
                raise CapsuleFitError(f'no piece can be cut further at {n} capsules')
            if by_gap and gains[k] < min_gap_gain_m:
                if log:
                    log(f'{n} capsules: the best cut ({groups[pieces[k].g].name}) gains '
                        f'{gains[k] * 1e3:.1f} mm of gap < {min_gap_gain_m * 1e3:.1f} mm: '
                        'no more cuts')
                break
            if not by_gap and gains[k] < min_gain_m3:
                if log:
                    log(f'{n} capsules: the best cut ({groups[pieces[k].g].name}) saves '
                        f'{gains[k] * 1e3:.2f} l < {min_gain_m3 * 1e3:.2f} l: no more cuts')
                break
            p = pieces.pop(k)
            cut = gc[k][1] if by_gap else p.cut
            assert cut is not None
            u, a0 = axes[p.g]
            new = [_Piece(p.g, q, c, float((q.mean(axis=0) - a0) @ u))
                   for q, c in zip(cut.pieces, cut.capsules)]
            pieces[k:k] = new
            n += cut.added
            if log:
                what = (f'gap of the pieces {p.gap(config) * 1e3:.1f} -> '
                        f'{cut.gap_m(config.gap_directions) * 1e3:.1f} mm' if by_gap
                        else f'saves {gains[k] * 1e3:.2f} l')
                cross = ('' if cut.second is None else
                         f' x (n={np.round(cut.second[0], 3)}, d={cut.second[1]:.4f})')
                log(f'{n} capsules: cut {groups[p.g].name} (n={np.round(cut.normal, 3)}, '
                    f'd={cut.offset:.4f}){cross} {what}')
        covers = []
        for g, grp in enumerate(groups):
            mine = sorted((p for p in pieces if p.g == g), key=lambda p: p.order)
            covers.append(LinkCover(grp, tuple(p.points for p in mine),
                                    tuple(p.capsule for p in mine)))
        out[target] = covers
    return out


# -- what a cover achieves ---------------------------------------------------------------------


class CoverStats(NamedTuple):
    """Numbers of a group's cover.

    min_depth_m: the smallest depth of a shape point inside the union (>= the margin).
    max_vertex_depth_m: the largest depth of a shape vertex (how loose the fit is there).
    max_gap_m: the largest distance from a point of the union's boundary to the shape
        (sampled: how far the cover overstates the body at worst).
    capsule_volume_m3: sum of the capsules' volumes; union_volume_m3: their union's
        (quasi-Monte Carlo, about 0.3 % of the union); excess over the shape's volume.
    """

    min_depth_m: float
    max_vertex_depth_m: float
    max_gap_m: float
    capsule_volume_m3: float
    union_volume_m3: float
    excess_volume_m3: float


def capsule_surface_points(c: Capsule, spacing_m: float = 0.01) -> np.ndarray:
    """Points on a capsule's surface about spacing_m apart [m]."""
    L = c.length_m
    u = (c.b - c.a) / L if L > 1e-12 else np.array([1.0, 0.0, 0.0])
    e1, e2 = _basis(u)
    R = c.radius_m
    n_az = max(12, int(math.ceil(2 * math.pi * R / spacing_m)))
    az = 2 * math.pi * np.arange(n_az) / n_az
    ring = np.cos(az)[:, None] * e1 + np.sin(az)[:, None] * e2
    pts = []
    n_len = max(2, int(math.ceil(L / spacing_m)) + 1)
    for t in np.linspace(0.0, L, n_len):
        pts.append(c.a + t * u + R * ring)
    n_el = max(3, int(math.ceil(0.5 * math.pi * R / spacing_m)))
    for el in np.linspace(0.0, 0.5 * math.pi, n_el)[1:]:
        r, h = R * math.cos(el), R * math.sin(el)
        pts.append(c.b + h * u + r * ring)
        pts.append(c.a - h * u + r * ring)
    return np.vstack(pts)


def _halton(n: int, dim: int) -> np.ndarray:
    primes = (2, 3, 5, 7, 11)[:dim]
    out = np.empty((n, dim))
    for d, p in enumerate(primes):
        i = np.arange(1, n + 1)
        f, x = np.ones(n), np.zeros(n)
        while (i > 0).any():
            f = f / p
            x = x + f * (i % p)
            i = i // p
        out[:, d] = x
    return out


def cover_stats(cover: LinkCover, shapes: Sequence[BodyShape], model: pin.Model,
                *, samples: int = 200_000) -> CoverStats:
    """What a group's cover achieves (`CoverStats`), against its shapes' exact geometry."""
    caps = cover.capsules
    depth = union_depth(cover.group.points, caps)
    lo = np.min([c.a for c in caps] + [c.b for c in caps], axis=0) - max(
        c.radius_m for c in caps)
    hi = np.max([c.a for c in caps] + [c.b for c in caps], axis=0) + max(
        c.radius_m for c in caps)
    X = lo + _halton(samples, 3) * (hi - lo)
    union = float((union_depth(X, caps) >= 0.0).mean() * np.prod(hi - lo))
    # boundary points of the union: on a capsule's surface and inside no other capsule
    B = np.vstack([capsule_surface_points(c) for c in caps])
    B = B[union_depth(B, caps) <= 1e-9]
    mine = [s for s in shapes if s.name in cover.group.shapes]
    gap = np.full(len(B), np.inf)
    sphere = coal.Sphere(1e-9)
    req, res = coal.DistanceRequest(), coal.DistanceResult()
    for s in mine:
        T = link_to_link(model, s.link, cover.group.link) @ s.placement  # geometry in group
        Ti = np.linalg.inv(T)
        local = B @ Ti[:3, :3].T + Ti[:3, 3]
        I3 = coal.Transform3s.Identity()
        for i, p in enumerate(local):
            res.clear()
            d = coal.distance(s.geometry, I3, sphere, coal.Transform3s(np.eye(3), p), req,
                              res)
            gap[i] = min(gap[i], d)
    vol = sum(c.volume_m3 for c in caps)
    return CoverStats(float(depth.min()), float(depth.max()), float(gap.max()), vol, union,
                      union - cover.group.volume_m3)


# -- self pairs from sampling -------------------------------------------------------------------


@dataclass(frozen=True)
class SelfPairConfig:
    """Settings of the self-pair study.

    Attributes:
        samples: uniform samples of the joint space within the limits.
        corner_joints: joints (0-based indices) whose limit corners are sampled: every
            combination of those joints at their lower or upper limit, the other joints
            uniform (default A2..A6: the arm folded to its limits and the wrist's).
        corner_samples: samples per corner.
        refine_starts: closest samples per pair refined by Nelder-Mead in the joint space.
        refine_iterations: Nelder-Mead iterations per start.
        never_m: a mesh pair whose minimum distance exceeds this is 'never' checked by the
            ground-truth monitor [m] (at least the controller's self-field range
            `self_rho0_m`, 0.08 m).
        touch_m: a capsule pair is a controller self pair iff a mesh pair of its two
            bodies comes within this distance [m] (0 < touch_m <= never_m: the
            refinement reaches every pair within 2 never_m).
        seed: seed of the samples.
    """

    samples: int = 20_000
    corner_joints: tuple[int, ...] = (1, 2, 3, 4, 5)
    corner_samples: int = 150
    refine_starts: int = 6
    refine_iterations: int = 150
    never_m: float = 0.1
    touch_m: float = 0.01
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ('samples', 'corner_samples', 'refine_starts', 'refine_iterations'):
            v = getattr(self, name)
            if not (isinstance(v, int) and v >= 0):
                raise CapsuleFitError(f'{name} must be an integer >= 0, got {v!r}')
        if not self.samples >= 1:
            raise CapsuleFitError(f'samples must be >= 1, got {self.samples}')
        if not (math.isfinite(self.never_m) and self.never_m > 0.0):
            raise CapsuleFitError(f'never_m must be > 0, got {self.never_m}')
        if not (math.isfinite(self.touch_m) and 0.0 < self.touch_m <= self.never_m):
            raise CapsuleFitError(f'touch_m must be in (0, never_m = {self.never_m}], got '
                                  f'{self.touch_m}')
        if len(set(self.corner_joints)) != len(self.corner_joints) or any(
                not (isinstance(j, int) and j >= 0) for j in self.corner_joints):
            raise CapsuleFitError(
                f'corner_joints must be distinct joint indices >= 0, got {self.corner_joints}')

    @property
    def corner_count(self) -> int:
        """Number of corner samples (2^len(corner_joints) corners)."""
        return self.corner_samples * (2 ** len(self.corner_joints)) if self.corner_samples \
            else 0


def joint_samples(model: pin.Model, config: SelfPairConfig) -> np.ndarray:
    """The study's configurations (S, nq) [rad]: uniform, then the limit corners (seeded)."""
    rng = np.random.default_rng(config.seed)
    lo, hi = model.lowerPositionLimit, model.upperPositionLimit
    if any(j >= model.nq for j in config.corner_joints):
        raise CapsuleFitError(f'corner_joints {config.corner_joints}: the model has '
                              f'{model.nq} joints')
    Q = [rng.uniform(lo, hi, size=(config.samples, model.nq))]
    if config.corner_samples:
        for corner in range(2 ** len(config.corner_joints)):
            q = rng.uniform(lo, hi, size=(config.corner_samples, model.nq))
            for bit, j in enumerate(config.corner_joints):
                q[:, j] = hi[j] if (corner >> bit) & 1 else lo[j]
            Q.append(q)
    return np.vstack(Q)


def shape_geometry_objects(model: pin.Model, shapes: Sequence[BodyShape]
                           ) -> list[pin.GeometryObject]:
    """A `pin.GeometryObject` per shape, fixed on its link's joint."""
    out = []
    for s, j in zip(shapes, body_joints(model, shapes)):
        f = model.frames[model.getFrameId(s.link)]
        pl = f.placement * pin.SE3(s.placement[:3, :3].copy(), s.placement[:3, 3].copy())
        out.append(pin.GeometryObject(s.name, j, pl, s.geometry))
    return out


def capsule_geometry_object(model: pin.Model, name: str, link: str, c: Capsule
                            ) -> pin.GeometryObject:
    """A `coal.Capsule` on a link's joint (its z axis along a-b, centred)."""
    f = model.frames[model.getFrameId(link)]
    L = c.length_m
    u = (c.b - c.a) / L if L > 1e-12 else np.array([0.0, 0.0, 1.0])
    e1, e2 = _basis(u)
    R = np.column_stack((e1, e2, u))
    pl = f.placement * pin.SE3(R, 0.5 * (c.a + c.b))
    return pin.GeometryObject(name, int(f.parentJoint), pl, coal.Capsule(c.radius_m, L))


class _Distances:
    """Signed distances of geometry pairs at configurations (`pin.computeDistances`)."""

    def __init__(self, model: pin.Model, objects: Sequence[pin.GeometryObject],
                 pairs: Sequence[tuple[int, int]]) -> None:
        gm = pin.GeometryModel()
        for o in objects:
            gm.addGeometryObject(o)
        for i, j in pairs:
            gm.addCollisionPair(pin.CollisionPair(int(i), int(j)))
        self.model, self.data = model, model.createData()
        self.gm, self.gd = gm, pin.GeometryData(gm)
        for req in self.gd.distanceRequests:
            req.enable_signed_distance = True
        self.results = list(self.gd.distanceResults)
        self.n = len(pairs)

    def at(self, Q: np.ndarray) -> np.ndarray:
        out = np.empty((len(Q), self.n))
        for k, q in enumerate(Q):
            pin.computeDistances(self.model, self.data, self.gm, self.gd, q)
            out[k] = [r.min_distance for r in self.results]
        return out

    def one(self, q: np.ndarray, pair: int) -> float:
        pin.updateGeometryPlacements(self.model, self.data, self.gm, self.gd, q)
        return float(pin.computeDistance(self.gm, self.gd, pair).min_distance)


class PairStudy(NamedTuple):
    """Sampled minimum distances of geometry pairs, classified as MoveIt does.

    pairs: names; min_distance_m (P,) [m] over samples and refinement; min_sample_m (P,)
    over the samples only; collision_fraction (P,) of samples in collision (distance <= 0);
    q_min (P, nq) [rad] where the minimum was found; kind: 'never' (min distance above
    `SelfPairConfig.never_m`), 'always' (in collision at every sample) or 'checked';
    distances (S, P) [m] at the samples.
    """

    pairs: list[tuple[str, str]]
    min_distance_m: np.ndarray
    min_sample_m: np.ndarray
    collision_fraction: np.ndarray
    q_min: np.ndarray
    kind: list[str]
    distances: np.ndarray

    def checked(self) -> list[tuple[str, str]]:
        """The pairs to check, in study order."""
        return [p for p, k in zip(self.pairs, self.kind) if k == 'checked']

    def counts(self) -> dict[str, int]:
        """Number of pairs of each kind."""
        return {k: self.kind.count(k) for k in ('never', 'always', 'checked')}


# the name the module had for it before capsule pairs were studied the same way
ShapePairStudy = PairStudy


def _study(model: pin.Model, names: list[tuple[str, str]], dist: _Distances, Q: np.ndarray,
           config: SelfPairConfig) -> PairStudy:
    """Distances at the samples, refined near the thresholds, and the classification."""
    D = dist.at(Q) if names else np.zeros((len(Q), 0))
    lo, hi = model.lowerPositionLimit, model.upperPositionLimit
    span = hi - lo
    best_d = D.min(axis=0).copy() if names else np.zeros(0)
    best_q = Q[D.argmin(axis=0)].copy() if names else np.zeros((0, model.nq))
    for p in range(len(names)):
        if config.refine_starts == 0 or config.refine_iterations == 0:
            break
        if best_d[p] > 2.0 * config.never_m:
            continue  # far from either threshold: refining changes nothing

        def f(x: np.ndarray, p: int = p) -> float:
            return dist.one(np.clip(x, lo, hi), p)

        for k in np.argsort(D[:, p], kind='stable')[:config.refine_starts]:
            x, v = _nelder_mead(f, Q[k].copy(), 0.05 * span.clip(max=1.0),
                                config.refine_iterations)
            if v < best_d[p]:
                best_d[p], best_q[p] = v, np.clip(x, lo, hi)
    coll = (D <= 0.0).mean(axis=0) if names else np.zeros(0)
    kind = ['always' if c >= 1.0 else 'never' if d > config.never_m else 'checked'
            for c, d in zip(coll, best_d)]
    return PairStudy(list(names), best_d, D.min(axis=0) if names else np.zeros(0), coll,
                     best_q, kind, D)


def study_self_pairs(model: pin.Model, shapes: Sequence[BodyShape], Q: np.ndarray,
                     config: SelfPairConfig = SelfPairConfig()) -> PairStudy:
    """Minimum mesh distances and the MoveIt-like classification of non-adjacent shapes.

    Signed distances of the coal geometries (exact on the convex meshes), placed by
    Pinocchio at every row of Q [rad], then refined by Nelder-Mead from the closest samples
    of every pair within 2 `never_m`.
    """
    names = non_adjacent_pairs(model, shapes)
    index = {s.name: i for i, s in enumerate(shapes)}
    pairs = [(index[a], index[b]) for a, b in names]
    dist = _Distances(model, shape_geometry_objects(model, shapes), pairs)
    return _study(model, names, dist, Q, config)


class NamedCapsule(NamedTuple):
    """A controller capsule, named, on one link.

    The link its ends are fixed on, the capsule in that link's frame [m], the names of the
    shapes of its body, and whether it is only for self pairs (`self_only`: the fixed
    base's, never against obstacles or the leader).
    """

    name: str
    link: str
    capsule: Capsule
    shapes: tuple[str, ...]
    self_only: bool = False


def capsule_pairs(model: pin.Model, capsules: Sequence[NamedCapsule]
                  ) -> list[tuple[int, int]]:
    """Index pairs of capsules on bodies that are neither the same nor adjacent."""
    joints = [int(model.frames[model.getFrameId(c.link)].parentJoint) for c in capsules]
    n = len(capsules)
    return [(i, j) for i in range(n) for j in range(i + 1, n)
            if not adjacent_joints(model, joints[i], joints[j])]


class PairRule(NamedTuple):
    """A capsule pair judged by its bodies' meshes (`capsule_pair_rule`).

    kind: 'checked' (a mesh pair of the two bodies comes within touch_m: a controller self
    pair), 'apart' (no mesh pair does: the capsules' overlaps are false contacts) or
    'always' (every mesh pair of the bodies is in collision at every sample, MoveIt's
    "always": not checked). mesh_min_m [m]: the smallest distance of those mesh pairs
    (nan if the bodies hold no mesh pair); governing: the mesh pair that has it (or None).
    """

    kind: str
    mesh_min_m: float
    governing: tuple[str, str] | None


def capsule_pair_rule(shape_pairs: Sequence[tuple[str, str]], shape_study: PairStudy,
                      touch_m: float) -> PairRule:
    """The self-pair rule for the capsules of two bodies whose mesh pairs are shape_pairs.

    shape_pairs: the non-adjacent mesh pairs of the two bodies (names of `shape_study`);
    touch_m [m] as `SelfPairConfig.touch_m`.
    """
    if not (math.isfinite(touch_m) and touch_m > 0.0):
        raise CapsuleFitError(f'touch_m must be > 0, got {touch_m}')
    col = {p: k for k, p in enumerate(shape_study.pairs)}
    ks = []
    for p in shape_pairs:
        if p not in col and (p[1], p[0]) not in col:
            raise CapsuleFitError(f'mesh pair {p} is not in the shape study')
        ks.append(col[p] if p in col else col[(p[1], p[0])])
    if not ks:
        return PairRule('apart', math.nan, None)
    live = [j for j in ks if shape_study.kind[j] != 'always']
    k = min(live or ks, key=lambda j: shape_study.min_distance_m[j])
    d = float(shape_study.min_distance_m[k])
    kind = 'always' if not live else 'checked' if d < touch_m else 'apart'
    return PairRule(kind, d, shape_study.pairs[k])


class CapsulePairStudy(NamedTuple):
    """The controller's capsule self pairs judged on the meshes, and their own distances.

    study: the capsule pairs (all on non-adjacent bodies) and their sampled (refined)
    distances; its `kind` is the capsule distances' own classification by never_m, for the
    record only. rule (P,): `PairRule` per capsule pair, whose 'checked' ones are the
    controller's `self_pairs` (`checked()`). shape_pairs: per capsule pair, the non-adjacent
    mesh pairs of its two bodies. false_overlap_fraction (P,): samples where the capsules
    overlap while those meshes are apart. uncovered: mesh pairs within touch_m with no
    checked capsule pair on their bodies (a body without capsules).
    """

    study: PairStudy
    rule: list[PairRule]
    shape_pairs: list[list[tuple[str, str]]]
    false_overlap_fraction: np.ndarray
    uncovered: list[tuple[str, str]]

    @property
    def kind(self) -> list[str]:
        """The rule's kind per capsule pair ('checked', 'apart', 'always')."""
        return [r.kind for r in self.rule]

    @property
    def mesh_min_m(self) -> np.ndarray:
        """The governing mesh minimum distance per capsule pair [m]."""
        return np.array([r.mesh_min_m for r in self.rule])

    def checked(self) -> list[tuple[str, str]]:
        """The controller's self pairs, in study order."""
        return [p for p, r in zip(self.study.pairs, self.rule) if r.kind == 'checked']

    def counts(self) -> dict[str, int]:
        """Number of capsule pairs of each kind of the rule."""
        kinds = self.kind
        return {k: kinds.count(k) for k in ('apart', 'always', 'checked')}


def study_capsule_pairs(model: pin.Model, shapes: Sequence[BodyShape],
                        capsules: Sequence[NamedCapsule], shape_study: PairStudy,
                        Q: np.ndarray, config: SelfPairConfig = SelfPairConfig()
                        ) -> CapsulePairStudy:
    """Every capsule pair on non-adjacent bodies: the mesh rule, and sampled at Q.

    A pair is 'checked' (a controller self pair) iff a mesh pair of its two bodies comes
    within `config.touch_m` in `shape_study` (`capsule_pair_rule`); the capsule distances
    are sampled at Q (and refined) as the meshes were, for the record.
    """
    idx = capsule_pairs(model, capsules)
    names = [(capsules[i].name, capsules[j].name) for i, j in idx]
    objs = [capsule_geometry_object(model, c.name, c.link, c.capsule) for c in capsules]
    study = _study(model, names, _Distances(model, objs, idx), Q, config)
    col = {p: k for k, p in enumerate(shape_study.pairs)}
    sp, fo, rules = [], [], []
    for k, (i, j) in enumerate(idx):
        si, sj = capsules[i].shapes, capsules[j].shapes
        mine = [p for p in shape_study.pairs if (p[0] in si and p[1] in sj)
                or (p[0] in sj and p[1] in si)]
        sp.append(mine)
        rules.append(capsule_pair_rule(mine, shape_study, config.touch_m))
        if mine:
            mesh = np.min(shape_study.distances[:, [col[p] for p in mine]], axis=1)
            fo.append(float(((study.distances[:, k] < 0.0) & (mesh > 0.0)).mean()))
        else:
            fo.append(float('nan'))
    covered = set()
    for k in range(len(names)):
        if rules[k].kind == 'checked':
            covered.update(sp[k])
    touching = [p for k, p in enumerate(shape_study.pairs)
                if shape_study.kind[k] != 'always'
                and shape_study.min_distance_m[k] < config.touch_m]
    uncovered = [p for p in touching if p not in covered]
    return CapsulePairStudy(study, rules, sp, np.array(fo), uncovered)
