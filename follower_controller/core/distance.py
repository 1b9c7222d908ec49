"""Robot-obstacle distances: the thesis estimator (ch. 4.2-4.4) and an exact coal backend.

One interface, two backends (``distance_backend: steepest_descent | coal``). Per control
tick the caller passes the robot capsules (segments ``seg_a``, ``seg_b`` (S, 3) and radii
``radius`` (S,), world frame) and the posed obstacles; the result :class:`PairDistances`
covers every (segment, obstacle) pair, segment-major (pair ``s * O + o``):
signed clearance between the capsule surface and the obstacle [m] (negative = penetration),
witness points (on the segment axis, on the obstacle), the unit normal from obstacle to
robot, and flags.

Broad phase (both backends): with ``rho_max_m`` finite (one value, or one per obstacle), a
pair is evaluated only if its cheap lower bound -- the distance from the segment to the
obstacle part's bounding sphere, minus the capsule radius -- is within ``rho_max_m``; other
pairs report that bound (a valid lower bound of the clearance, > rho_max_m), witness points
on the bounding sphere, and ``evaluated = False``. Half-spaces are always evaluated exactly
(closed form).

Per control tick the controller calls ``near(seg_a, seg_b, radius, obstacles, range_m)``
instead (:class:`NearPairs`): only the pairs within their obstacle's range, plus the
smallest clearance seen, so nothing is built for the far pairs.

Composites are split into convex parts (:func:`cell.core.obstacles.convex_parts`); the
distance to an obstacle is the minimum over its parts.

Steepest descent (thesis 4.15), discretised
-------------------------------------------
For each (segment, convex part) pair the estimator keeps a point psi in the *part's own
frame* (so it rides along when the obstacle moves or turns; thesis 4.5 suggests moving psi
with the geometry). Each iteration, with Z, grad Z at psi (:mod:`.shapes`), n = grad Z /
|grad Z|, c = the closest point of the segment to psi (4.12), F = c - psi (4.13) and its
tangential part F_t = S(n) F (4.14), ``S(n) = I - n n^T`` (1.4):

``psi <- psi + min(lambda, h2 / |F_t|) F_t - sat_h1(Z / |grad Z|) n``,

the explicit Euler step of (4.15) over a pseudo-time step ``delta = dt_s /
iterations_per_tick`` with step lengths ``h1 = k1_mps * delta``, ``h2 = k2_mps * delta``:

* normal term: K1 (grad Z^2)^T / |grad Z^2| = K1 sign(Z) n (4.10-4.11) replaced by a boundary
  layer one step wide: the step is the Newton step Z / |grad Z| onto the surface, clipped to
  h1. Outside the layer it is exactly K1 delta sign(Z) n; inside, it does not chatter, and it
  is zero at Z = 0 (4.17). The thesis prints (4.15) with ``+ K1``; descent needs the minus
  sign of (4.10).
* tangential term: K2 F_t / |F_t| (4.15) with the same boundary-layer treatment, the step is
  ``min(h2_trust, lambda |F_t|)`` and zero for F_t = 0 (4.16). ``lambda = 1 / max(1 + (F.n)
  kappa, 1/2)`` corrects for the surface curvature kappa along the step: a tangent-plane step
  of |F_t| overshoots by the factor (F.n) kappa on a sphere (with this lambda the step is
  exact for a sphere and for flat faces). ``h2_trust`` <= h2 is a per-pair trust length,
  halved when the tangential step reverses and doubled otherwise (it damps any residual
  oscillation, e.g. at a high-curvature rim). While successive tangential steps keep their
  direction (the slow, linear convergence of alternating projections, e.g. a link nearly
  parallel to a face) and longer than 0.1 mm, the step is over-relaxed by a factor doubling
  up to 64 (reset on any turn), still bounded by ``h2_trust``.
* curvature and kinks, by shape family:

  - spheres, ellipsoids, boxes, cylinders (:class:`~.shapes.QuadricBatch`): Z is the max of
    quadric terms with constant Hessians, so kappa is analytic; the terms of a box or a
    cylinder depend on disjoint coordinates, which lets edges and corners (where grad Z
    jumps) be treated exactly: the normal step is the Newton step of every violated term
    (together: the projection onto the box), (4.14) uses the tangent plane of the
    near-active term along which F points most outward, and the tangential step is clipped
    so that it does not cross any other term's boundary (a projection onto the tangent
    cone). psi then slides along an edge instead of zig-zagging across it.
  - superellipsoids and intersection composites: kappa is a secant estimate from the
    previous iterate, ``(n - n_prev) . dpsi_t / |dpsi_t|^2``, clipped to [0, 1e4 1/m]; a
    normal that turned by more than ~25 deg (a kink of a composite) also projects F_t off the
    previous normal (slide along the edge).
* a zero gradient (psi at a centre) uses the direction from the part centre, else the
  shape's shortest axis; a zero-length segment has c = its point (4.12 with p = 0).
* a segment that penetrates: pairs within ``contact_m`` of contact are checked each tick for
  the deepest segment point (Z is convex along the segment: 9 samples bracket the minimum,
  12 golden-section steps refine it); if it is inside, that point replaces c, psi converges
  to the surface point nearest to it (for boxes, cylinders and spheres psi is restarted at
  the nearest face, known in closed form, since the descent from another face would stay in
  that face's local minimum), and the reported distance is minus that depth minus the
  radius. This is the depth of the deepest axis point, a lower bound of the magnitude of
  coal's translational (EPA) depth, equal to it for spheres and whenever the deepest point
  is an end point; never NaN.
* the far-side equilibrium: for an outside segment, psi on the far side of the obstacle
  (F.n < 0) is the thesis' second equilibrium ("the point farthest away"), unstable on
  curved surfaces but neutral on flat faces (it happens after a link passed through a box);
  such pairs are restarted from the segment side in the same tick.

Each tick does ``iterations_per_tick`` iterations (new pairs first get
``cold_start_iterations`` with step ``cold_start_step_m``, starting from the point of the
part's bounding sphere nearest to the segment's closest point to the part centre); the
reported estimate is the one at the last evaluated psi (the last step is kept as the warm
start of the next tick), with the first-order surface correction (psi minus the Newton
step). ``converged`` is set when both steps of the last iteration were below
``tolerance_m``. Half-spaces use the exact closed form (min of the end points' heights).

Defaults: 1 kHz, 1 iteration per tick, K1 = K2 = 10 m/s, i.e. steps of up to 10 mm per
tick: ten times the relative motion of a 1 m/s obstacle, small against the obstacles.
Measured (test_distance.py): cold start to within 1 mm of coal in 1-3 ticks for nearly every
case (40 at most); tracking a box moving at 1 m/s and turning at 1 rad/s stays within 0.1 mm.
A warm-started local estimator lags where the optimum *jumps* (a link nearly parallel to a
face whose nearest corner switches to the opposite one, 0.2 m away): the bench shows ~1 mm
for about 20 ticks in that case, bounded by the step length and the face's tilt.

Implementation: every tick of :class:`SteepestDescentDistance` (broad phase, half-spaces,
cold starts, penetration checks, the iterations, readout, min over parts, point
velocities) is one call of a compiled numba kernel (:mod:`.sd_kernel`) on arrays packed once
per obstacle set; per tick Python only packs the poses and velocities and wraps the output.
The kernel reproduces the numpy implementation below expression by expression (bit for bit
for the primitives, test_sd_kernel.py), which stays callable as the reference
(``SteepestDescentDistance(config, _reference=True)``).

Convex-convex (4.32-4.35): :class:`ConvexPairEstimator` runs the same discretisation on two
implicit shapes (e.g. an ellipsoid covering a link, 4.36-4.41, against an obstacle).

coal
----
Exact signed distance (GJK, EPA for penetration) between a capsule (length 0 for a
zero-length segment) and each convex part (:mod:`cell.core.coal_geometry`: primitives
exact, superellipsoids and intersections as inscribed convex meshes), with the closed form
for half-spaces. Each tick is one call into the C++ extension ``_coal_pairs``
(``_coal_pairs.cpp``, built by ``pip install -e .``): the broad phase, coal's distance for
every pair within range (GJK warm-started per pair from its last result), the axis witness
points, the min over parts and the point velocities, written into numpy buffers, so no
coal result crosses into Python one attribute at a time. The poses and velocities of
`PosedObstacle` lists are packed for both backends by ``_coal_pairs.pack_obstacles`` (numpy
when an item is not a float64 array). The earlier Python implementation on one
``pin.GeometryModel`` (one ``pin.computeDistances`` call, results read through coal's
bindings) stays as the reference: ``CoalDistance(config, _reference=True)``
(``test_coal_pairs.py``).
"""

from __future__ import annotations

from dataclasses import dataclass
import math
import operator
from typing import NamedTuple, Sequence

import coal
import numpy as np
import pinocchio as pin
from numpy._core.umath import clip as _clip

try:  # the C einsum without the Python dispatcher (several us per call saved)
    from numpy._core._multiarray_umath import c_einsum as _einsum
except ImportError:  # pragma: no cover - other numpy versions
    _einsum = np.einsum

from cell.core import coal_geometry
from cell.core.obstacles import (
    Composite, HalfSpace, Shape, Superellipsoid, bounding_sphere, convex_parts)
from follower_controller.core import sd_kernel as _sdk
try:  # built by `pip install -e .` (setup.py); CoalDistance says so when it is missing
    from follower_controller.core import _coal_pairs
    _COAL_PAIRS_IMPORT_ERROR = ''
    _pack_obstacles = _coal_pairs.pack_obstacles
except ImportError as exc:  # pragma: no cover - depends on the build
    _coal_pairs = _pack_obstacles = None
    _COAL_PAIRS_IMPORT_ERROR = str(exc)
from follower_controller.core.sd_kernel import (  # the estimator's constants
    ACCEL_COS, ACCEL_MAX, ACCEL_MIN_M, KAPPA_MAX_PER_M, KINK_COS, TRUST_MIN_RATIO,
    WRONG_SIDE_M)
from follower_controller.core.shapes import (
    GenericBatch, ImplicitValue, QuadricBatch, SuperellipsoidBatch, evaluate_local, is_quadric)

BACKENDS = ('steepest_descent', 'coal')
_EZ = np.array([0.0, 0.0, 1.0])
_GET_D = operator.attrgetter('min_distance')
_GET_ID_SHAPE = operator.attrgetter('id', 'shape')
_GET_POSE = operator.attrgetter('pose')
_GET_LIN = operator.attrgetter('linear_velocity')
_GET_ANG = operator.attrgetter('angular_velocity')
# rough per-tick costs (this machine) deciding whether the coal backend's near() runs the
# numpy broad phase or evaluates every pair in C++ [us]
_BROAD_PHASE_US = 20.0
_PAIR_PRIMITIVE_US = 0.4
_PAIR_MESH_US = 1.5
_LEVI_CIVITA = np.zeros((3, 3, 3))  # (a x b)_i = eps_ijk a_j b_k
_LEVI_CIVITA[0, 1, 2] = _LEVI_CIVITA[1, 2, 0] = _LEVI_CIVITA[2, 0, 1] = 1.0
_LEVI_CIVITA[0, 2, 1] = _LEVI_CIVITA[2, 1, 0] = _LEVI_CIVITA[1, 0, 2] = -1.0


class DistanceError(ValueError):
    """Base error of the distance module."""


class DistanceConfigError(DistanceError):
    """A :class:`DistanceConfig` field is invalid.

    Attributes:
        field: the offending field name.
        value: its value.
    """

    def __init__(self, field: str, problem: str, value: object) -> None:
        """Build the error: ``'<field> <problem>, got <value>'``."""
        self.field = field
        self.value = value
        super().__init__(f'{field} {problem}, got {value!r}')


class DistanceInputError(DistanceError):
    """Bad per-tick input (wrong shapes, NaN/inf)."""


@dataclass(frozen=True)
class DistanceConfig:
    """Settings of the distance computation (YAML keys = field names).

    Attributes:
        distance_backend: 'steepest_descent' (thesis estimator) or 'coal' (exact).
        rho_max_m: influence distance of the broad phase [m]; pairs whose bound exceeds it
            are not evaluated. ``inf`` evaluates all pairs.
        dt_s: control period [s] (pseudo-time per tick of the estimator).
        iterations_per_tick: estimator iterations per tick [-].
        k1_mps: gain K1 of the normal (surface-seeking) term of (4.15) [m/s].
        k2_mps: gain K2 of the tangential term of (4.15) [m/s].
        cold_start_iterations: extra iterations for a pair seen for the first time [-].
        cold_start_step_m: step bound of those iterations [m].
        tolerance_m: both steps below this -> ``converged`` [m].
        contact_m: pairs closer than this are checked for penetration each tick [m].
    """

    distance_backend: str = 'steepest_descent'
    rho_max_m: float = math.inf
    dt_s: float = 0.001
    iterations_per_tick: int = 1
    k1_mps: float = 10.0
    k2_mps: float = 10.0
    cold_start_iterations: int = 40
    cold_start_step_m: float = 0.05
    tolerance_m: float = 1e-5
    contact_m: float = 0.005

    def __post_init__(self) -> None:
        """Validate every field; the error names it."""
        if self.distance_backend not in BACKENDS:
            raise DistanceConfigError('distance_backend', f'must be one of {BACKENDS}',
                                      self.distance_backend)
        for name in ('rho_max_m', 'dt_s', 'k1_mps', 'k2_mps', 'cold_start_step_m',
                     'tolerance_m', 'contact_m'):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or math.isnan(v) \
                    or not v > 0.0:
                raise DistanceConfigError(name, 'must be a number > 0', v)
            if name != 'rho_max_m' and math.isinf(v):
                raise DistanceConfigError(name, 'must be finite', v)
        for name in ('iterations_per_tick', 'cold_start_iterations'):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise DistanceConfigError(name, 'must be an integer >= 1', v)

    @property
    def step_normal_m(self) -> float:
        """h1 = K1 dt / iterations: bound of the normal step per iteration [m]."""
        return self.k1_mps * self.dt_s / self.iterations_per_tick

    @property
    def step_tangent_m(self) -> float:
        """h2 = K2 dt / iterations: bound of the tangential step per iteration [m]."""
        return self.k2_mps * self.dt_s / self.iterations_per_tick


class PosedObstacle(NamedTuple):
    """An obstacle at one instant, as the distance module sees it.

    Attributes:
        id: stable obstacle id (keys the estimator's warm start).
        shape: the shape (obstacle frame).
        pose: (4, 4) world <- obstacle.
        linear_velocity: (3,) velocity of the obstacle origin [m/s], or None (zero).
        angular_velocity: (3,) world angular velocity [rad/s], or None (zero).
    """

    id: int
    shape: Shape
    pose: np.ndarray
    linear_velocity: np.ndarray | None = None
    angular_velocity: np.ndarray | None = None


class PairDistances(NamedTuple):
    """Distances of all (segment, obstacle) pairs, pair p = seg_index[p] * O + obs_index[p].

    Attributes:
        distance: (P,) signed clearance capsule surface <-> obstacle [m], < 0 = penetration;
            for pairs not evaluated, the broad-phase lower bound.
        point_robot: (P, 3) witness point on the segment axis [m].
        point_obstacle: (P, 3) witness point on the obstacle surface [m].
        normal: (P, 3) unit normal pointing from the obstacle to the robot.
        seg_index: (P,) segment index.
        obs_index: (P,) obstacle index (position in the obstacle list).
        converged: (P,) estimator converged (always True for exact results).
        evaluated: (P,) False when the broad phase skipped the pair.
        penetrating: (P,) the segment axis is inside the obstacle.
        point_obstacle_velocity: (P, 3) velocity of the obstacle material point at
            point_obstacle [m/s] (from the obstacles' twists; zero if not given).
    """

    distance: np.ndarray
    point_robot: np.ndarray
    point_obstacle: np.ndarray
    normal: np.ndarray
    seg_index: np.ndarray
    obs_index: np.ndarray
    converged: np.ndarray
    evaluated: np.ndarray
    penetrating: np.ndarray
    point_obstacle_velocity: np.ndarray


# --------------------------------------------------------------------------------------------
# layout: obstacles -> convex parts -> pair rows


class _Part(NamedTuple):
    obs_index: int
    obs_id: int
    sub_index: int
    shape: Shape
    local_pose: np.ndarray | None  # None = identity (part frame = obstacle frame)
    centre: np.ndarray  # bounding-sphere centre in the part frame
    radius: float  # bounding-sphere radius [m]


def _kind(shape: Shape) -> str:
    if isinstance(shape, HalfSpace):
        return 'half'
    if is_quadric(shape):
        return 'quad'
    if isinstance(shape, Superellipsoid):
        return 'super'
    return 'generic'


class _Layout:
    """Convex parts of the obstacle list and the (segment, part) pair rows."""

    def __init__(self, n_seg: int, obstacles: Sequence[PosedObstacle]) -> None:
        self.key = (n_seg, tuple((o.id, o.shape) for o in obstacles))
        parts: list[_Part] = []
        for oi, obs in enumerate(obstacles):
            for sub, (shape, pose) in enumerate(convex_parts(obs.shape)):
                centre, radius = bounding_sphere(shape)
                ident = bool(np.allclose(pose, np.eye(4), atol=0.0))
                parts.append(_Part(oi, int(obs.id), sub, shape, None if ident else pose,
                                   centre, radius))
        self.parts = parts
        self.n_seg = n_seg
        self.n_obs = len(obstacles)
        self.n_parts = len(parts)
        self.part_obs = np.array([p.obs_index for p in parts], dtype=int)
        self.simple = self.n_parts == self.n_obs  # one part per obstacle, same order
        self.composed = [i for i, p in enumerate(parts) if p.local_pose is not None]
        self.composed_pose = (np.stack([parts[i].local_pose for i in self.composed])
                              if self.composed else np.zeros((0, 4, 4)))
        self.centre_local = np.array([p.centre for p in parts]).reshape(-1, 3)
        radius = np.array([p.radius for p in parts])
        self.bounded = np.isfinite(radius)
        # unbounded parts (half-spaces) are always evaluated exactly; radius 0 keeps the
        # broad-phase arithmetic finite for them
        self.radius = np.where(self.bounded, radius, 0.0)
        self.has_centre_offset = bool(np.any(self.centre_local != 0.0))
        # pair rows (segment-major over parts): row = s * K + k
        k = self.n_parts
        self.row_seg = np.repeat(np.arange(n_seg), k)
        self.row_part = np.tile(np.arange(k), n_seg)
        self.groups: dict[str, np.ndarray] = {}
        kinds = np.array([_kind(p.shape) for p in parts])
        for name in ('half', 'quad', 'super', 'generic'):
            sel = np.flatnonzero(kinds[self.row_part] == name) if k else np.zeros(0, int)
            if sel.size:
                self.groups[name] = sel
        self.group_index = {name: np.arange(len(rows)) for name, rows in self.groups.items()}
        self.all_rows = np.arange(n_seg * k)
        self.batches: dict[str, object] = {}
        for name, rows in self.groups.items():
            shapes = [parts[int(self.row_part[r])].shape for r in rows]
            if name == 'quad':
                self.batches[name] = QuadricBatch(shapes)
            elif name == 'super':
                self.batches[name] = SuperellipsoidBatch(shapes)  # type: ignore[arg-type]
            elif name == 'generic':
                self.batches[name] = GenericBatch(shapes)
        # pair -> obstacle reduction
        self.out_seg = np.repeat(np.arange(n_seg), self.n_obs)
        self.out_obs = np.tile(np.arange(self.n_obs), n_seg)
        self.row_out = self.row_seg * self.n_obs + self.part_obs[self.row_part]

    def row_key(self, row: int) -> tuple[int, int, int]:
        part = self.parts[int(self.row_part[row])]
        return int(self.row_seg[row]), part.obs_id, part.sub_index


class _Geometry(NamedTuple):
    rot: np.ndarray  # (K, 3, 3) world <- part
    pos: np.ndarray  # (K, 3)
    centre: np.ndarray  # (K, 3) world bounding-sphere centres


def _part_geometry(layout: _Layout, obstacles: Sequence[PosedObstacle],
                   poses: np.ndarray | None = None) -> _Geometry:
    if poses is None:
        poses = np.array([o.pose for o in obstacles], dtype=float).reshape(-1, 4, 4)
        if not math.isfinite(float(poses.sum())):
            raise DistanceInputError('obstacle poses must be finite')
    if not layout.simple:
        poses = poses[layout.part_obs]
    if layout.composed:
        poses = poses.copy()
        idx = np.array(layout.composed)
        poses[idx] = poses[idx] @ layout.composed_pose
    rot = poses[:, :3, :3]
    pos = poses[:, :3, 3]
    if layout.has_centre_offset:
        centre = pos + _einsum('kij,kj->ki', rot, layout.centre_local)
    else:
        centre = pos
    return _Geometry(rot, pos, centre)


def _check_segments(seg_a: np.ndarray, seg_b: np.ndarray,
                    radius: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    a = np.asarray(seg_a, dtype=float)
    b = np.asarray(seg_b, dtype=float)
    r = np.asarray(radius, dtype=float).reshape(-1)
    if a.ndim != 2 or a.shape[1] != 3 or b.shape != a.shape or r.shape[0] != a.shape[0]:
        raise DistanceInputError(f'seg_a, seg_b must be (S, 3) and radius (S,), got '
                                 f'{a.shape}, {b.shape}, {r.shape}')
    if not math.isfinite(float(a.sum() + b.sum())):
        raise DistanceInputError('segments and radii must be finite')
    if r.size:
        r_min, r_sum = float(r.min()), float(r.sum())
        if not math.isfinite(r_sum):
            raise DistanceInputError('segments and radii must be finite')
        if r_min < 0.0:
            raise DistanceInputError('radius must be >= 0')
    return a, b, r


def _broad_phase(layout: _Layout, geo: _Geometry, a: np.ndarray, b: np.ndarray,
                 r: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Bounding-sphere lower bounds for all rows: (bound (R,), seg point (R,3), dir (R,3))."""
    d = b - a
    l2 = _einsum('ij,ij->i', d, d)
    inv = np.where(l2 > 1e-18, 1.0 / np.where(l2 > 1e-18, l2, 1.0), 0.0)
    w = geo.centre[None, :, :] - a[:, None, :]  # (S, K, 3)
    t = _clip(_einsum('skj,sj->sk', w, d) * inv[:, None], 0.0, 1.0)
    near = a[:, None, :] + t[..., None] * d[:, None, :]
    diff = near - geo.centre[None, :, :]
    dist = np.sqrt(_einsum('skj,skj->sk', diff, diff))
    bound = dist - layout.radius[None, :] - r[:, None]
    safe = np.where(dist > 1e-12, dist, 1.0)
    direction = np.where((dist > 1e-12)[..., None], diff / safe[..., None], _EZ)
    return bound.reshape(-1), near.reshape(-1, 3), direction.reshape(-1, 3)


def _halfspace_rows(rows: np.ndarray, layout: _Layout, geo: _Geometry, a: np.ndarray,
                    b: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Exact segment <-> half-space: (d_axis, point_robot, point_obstacle, normal)."""
    s = layout.row_seg[rows]
    k = layout.row_part[rows]
    nrm = geo.rot[k, :, 2]
    o = geo.pos[k]
    za = _einsum('ij,ij->i', a[s] - o, nrm)
    zb = _einsum('ij,ij->i', b[s] - o, nrm)
    wa = np.where(za < zb - 1e-12, 1.0, np.where(zb < za - 1e-12, 0.0, 0.5))
    pr = wa[:, None] * a[s] + (1.0 - wa)[:, None] * b[s]
    d = np.minimum(za, zb)
    return d, pr, pr - d[:, None] * nrm, nrm


def _reduce(layout: _Layout, dist: np.ndarray, arrays: Sequence[np.ndarray]
            ) -> tuple[np.ndarray, list[np.ndarray]]:
    """Min over parts of each obstacle: pick, per output pair, the row of minimum distance."""
    if layout.simple:
        return dist, list(arrays)
    n_out = layout.n_seg * layout.n_obs
    order = np.lexsort((dist, layout.row_out))
    out_sorted = layout.row_out[order]
    first = np.ones(len(order), dtype=bool)
    first[1:] = out_sorted[1:] != out_sorted[:-1]
    pick = np.empty(n_out, dtype=int)
    pick[out_sorted[first]] = order[first]
    return dist[pick], [arr[pick] for arr in arrays]


def _point_velocity(obstacles: Sequence[PosedObstacle], obs_index: np.ndarray,
                    points: np.ndarray) -> np.ndarray:
    lin = [o.linear_velocity for o in obstacles]
    ang = [o.angular_velocity for o in obstacles]
    if all(v is None for v in lin) and all(w is None for w in ang):
        return np.zeros_like(points)
    z3 = (0.0, 0.0, 0.0)
    v = np.array([z3 if x is None else x for x in lin], dtype=float)
    out = v[obs_index]
    if any(w is not None for w in ang):
        w = np.array([z3 if x is None else x for x in ang], dtype=float)[obs_index]
        p = np.array([o.pose[:3, 3] for o in obstacles])[obs_index]
        out = out + _cross(w, points - p)
    return out


def _empty(n_seg: int, n_obs: int) -> PairDistances:
    n = n_seg * n_obs
    z3 = np.zeros((n, 3))
    return PairDistances(np.full(n, np.inf), z3, z3.copy(), z3.copy(),
                         np.repeat(np.arange(n_seg), n_obs), np.tile(np.arange(n_obs), n_seg),
                         np.zeros(n, bool), np.zeros(n, bool), np.zeros(n, bool), z3.copy())


# --------------------------------------------------------------------------------------------
# the discretised steepest-descent system (4.10-4.17)


class _DescentState:
    """Per-row state of the estimator (part frame)."""

    def __init__(self, n: int) -> None:
        self.psi = np.zeros((n, 3))
        self.psi_prev = np.zeros((n, 3))
        self.n_prev = np.zeros((n, 3))
        self.kappa = np.zeros(n)
        self.trust = np.zeros(n)
        self.step_prev = np.zeros((n, 3))
        self.accel = np.ones(n)
        self.d_prev = np.full(n, np.inf)
        self.penetrating = np.zeros(n, dtype=bool)
        self.initialised = np.zeros(n, dtype=bool)

    FIELDS = ('psi', 'psi_prev', 'n_prev', 'kappa', 'trust', 'step_prev', 'accel', 'd_prev',
              'penetrating', 'initialised')


class _Eval(NamedTuple):
    z: np.ndarray  # Z at psi
    n: np.ndarray  # unit normal used at psi
    psi: np.ndarray  # the evaluated psi
    surf: np.ndarray  # psi projected onto the surface (first order)
    c: np.ndarray  # target point (segment point)
    step_t: np.ndarray  # length of the tangential step taken
    step_n: np.ndarray  # length of the normal step taken


class _Forces(NamedTuple):
    z: np.ndarray
    n: np.ndarray
    ft: np.ndarray  # tangential force after the edge/corner treatment
    kappa: np.ndarray | None  # analytic curvature along ft (None: use the secant)
    kink: np.ndarray | None
    normal_step: np.ndarray  # (M, 3) normal step vector (to subtract), clipped to h1
    correction: np.ndarray  # (M, 3) first-order projection vector, psi - it = surface


def _normal(v: ImplicitValue, psi: np.ndarray,
            axis: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    g = v.gradient
    gn = np.sqrt(_einsum('ij,ij->i', g, g))
    small = gn < 1e-12
    if small.any():
        # zero gradient (e.g. the centre): direction from the part centre, else the shape's
        # shortest axis (or +z)
        pn = np.sqrt(_einsum('ij,ij->i', psi, psi))
        last = _EZ if axis is None else axis
        fallback = np.where((pn > 1e-12)[:, None], psi / np.where(pn > 1e-12, pn, 1.0)[:, None],
                            last)
        g = np.where(small[:, None], fallback, g)
        gn = np.where(small, 1e-12, gn)
        return g / np.where(small, 1.0, gn)[:, None], gn
    return g / gn[:, None], gn


def _closest_on_segment(psi: np.ndarray, a: np.ndarray, d: np.ndarray,
                        inv_l2: np.ndarray) -> np.ndarray:
    """(4.12): p = Sat((psi - a) . d / l^2), c = a + p d (p = 0 for a zero-length segment)."""
    p = _einsum('ij,ij->i', psi - a, d) * inv_l2
    _clip(p, 0.0, 1.0, out=p)
    return a + p[:, None] * d


def _forces_smooth(batch, psi: np.ndarray, c: np.ndarray, n_prev: np.ndarray,
                   h1: float) -> _Forces:
    """(4.10), (4.13)-(4.14) for a single implicit function (secant curvature, kinks)."""
    v = batch.evaluate(psi)
    n, gn = _normal(v, psi, getattr(batch, 'axis', None))
    f = c - psi  # (4.13)
    ft = f - _einsum('ij,ij->i', f, n)[:, None] * n  # (4.14)
    # a kink (grad Z jumped: an edge of a composite) -> also project off the previous
    # normal, so that psi slides along the edge instead of zig-zagging across it
    cos_nn = _einsum('ij,ij->i', n, n_prev)
    kink = cos_nn < KINK_COS
    if kink.any():
        m = n_prev - cos_nn[:, None] * n
        mm = _einsum('ij,ij->i', m, m)
        use = kink & (mm > 1e-12)
        coef = np.where(use, _einsum('ij,ij->i', ft, m) / np.where(use, mm, 1.0), 0.0)
        ft = ft - coef[:, None] * m
    zeta = v.value / gn
    corr = zeta[:, None] * n
    return _Forces(v.value, n, ft, None, kink, _clip(zeta, -h1, h1)[:, None] * n, corr)


def _forces_quadric(batch: QuadricBatch, hess: np.ndarray, psi: np.ndarray, c: np.ndarray,
                    h1: float, eps: float) -> _Forces:
    """(4.10), (4.13)-(4.14) for folded quadric terms (box, cylinder: orthogonal terms).

    The composed Z of a box or cylinder is the max of terms that depend on disjoint
    coordinates, so the estimator can treat edges and corners exactly: the normal step is
    the Newton step of every violated term (their sum is the projection onto the box), the
    tangent plane of (4.14) is that of the near-active term along which F points most
    outward, and the tangential step is clipped so that it does not cross the boundary of
    any other term (projection onto the tangent cone). The curvature along the step is
    analytic (constant Hessians).
    """
    qt = batch.evaluate_terms(psi)
    f = c - psi
    tg = qt.term_gradient
    tgn = np.sqrt(_einsum('mkj,mkj->mk', tg, tg))
    valid = tgn > 1e-12
    safe = np.where(valid, tgn, 1.0)
    nk = tg / safe[:, :, None]
    zk = np.where(valid, qt.term_value / safe, -np.inf)
    proj = _einsum('mkj,mj->mk', nk, f)
    near = zk >= -eps
    m = f.shape[0]
    rows = np.arange(m)
    inside = ~near.any(axis=1)
    score = np.where(near, proj, -np.inf)
    sel = score.argmax(axis=1)
    depth = None
    if inside.any():
        # inside every term: the term with the nearest boundary (depth size_k (1 - sqrt q_k),
        # exact for slabs, spheres and the cylinder's radial term)
        depth_k = np.where(valid | (batch.coef > 0.0),
                           batch.size * (1.0 - np.sqrt(np.minimum(qt.term_q, 1.0))), np.inf)
        sel = np.where(inside, depth_k.argmin(axis=1), sel)
        depth = depth_k[rows, sel]
    n = nk[rows, sel]
    gsel = tgn[rows, sel]
    zero = gsel <= 1e-12
    if zero.any():  # psi at the centre of the selected term: its shortest axis
        fb = batch.axis[rows, sel]
        sgn = np.where(_einsum('ij,ij->i', fb, f) > 0.0, -1.0, 1.0)  # away from c
        n = np.where(zero[:, None], sgn[:, None] * fb, n)
        gsel = np.where(zero, 1e-12, gsel)
    ft = f - _einsum('ij,ij->i', f, n)[:, None] * n
    proj_t = _einsum('mkj,mj->mk', nk, ft)
    allowed = np.maximum(-zk, 0.0)
    excess = np.maximum(proj_t - allowed, 0.0)
    excess[rows, sel] = 0.0
    ft = ft - _einsum('mk,mkj->mj', excess, nk)
    ftn = np.sqrt(_einsum('ij,ij->i', ft, ft))
    tdir = ft / np.maximum(ftn, 1e-300)[:, None]
    kappa = _einsum('mj,mj->m', hess[rows, sel], tdir * tdir) / gsel
    # normal step: Newton on each violated term; inside: on the active term only
    zeta_pos = np.where(valid, np.maximum(zk, 0.0), 0.0)
    corr = _einsum('mk,mkj->mj', zeta_pos, nk)
    if depth is not None:
        # inside every term: step out along n by the depth of the nearest term boundary
        corr = np.where(inside[:, None], -depth[:, None] * n, corr)
    cn = np.sqrt(_einsum('ij,ij->i', corr, corr))
    step = corr * (np.minimum(1.0, h1 / np.maximum(cn, 1e-300)))[:, None]
    return _Forces(qt.value, n, ft, kappa, None, step, corr)


class _FnBatch:
    """Adapter: a plain evaluate function as a batch."""

    def __init__(self, fn) -> None:
        self.evaluate = fn


def _descend(batch, st: _DescentState, rows: np.ndarray | None, a: np.ndarray, d: np.ndarray,
             inv_l2: np.ndarray, c_fixed: np.ndarray | None, fixed_mask: np.ndarray | None,
             h1: float, h2: float, n_iter: int) -> _Eval:
    """Run n_iter iterations of the discretised (4.15) on the given rows of the state."""
    full = rows is None
    if full:  # every row of the state: no gather / scatter
        psi, psi_prev, n_prev = st.psi, st.psi_prev, st.n_prev
        kappa, trust, step_prev, accel = st.kappa, st.trust, st.step_prev, st.accel
    else:
        psi = st.psi[rows]
        psi_prev = st.psi_prev[rows]
        n_prev = st.n_prev[rows]
        kappa = st.kappa[rows]
        trust = st.trust[rows]
        step_prev = st.step_prev[rows]
        accel = st.accel[rows]
    quad = isinstance(batch, QuadricBatch)
    hess = batch.hessian_diag if quad else None
    eps = TRUST_MIN_RATIO * h2
    ev = None
    for _ in range(n_iter):
        c = _closest_on_segment(psi, a, d, inv_l2)
        if c_fixed is not None:
            c = np.where(fixed_mask[:, None], c_fixed, c)
        if quad:
            fo = _forces_quadric(batch, hess, psi, c, h1, eps)
            kappa = fo.kappa
        else:
            fo = _forces_smooth(batch, psi, c, n_prev, h1)
            # secant curvature along the tangential displacement (smooth iterates only)
            dpsi = psi - psi_prev
            dpsi -= _einsum('ij,ij->i', dpsi, fo.n)[:, None] * fo.n
            l2 = _einsum('ij,ij->i', dpsi, dpsi)
            ok = (l2 > 1e-18) & ~fo.kink
            k_new = _einsum('ij,ij->i', fo.n - n_prev, dpsi) / np.where(ok, l2, 1.0)
            kappa = np.where(ok, _clip(k_new, 0.0, KAPPA_MAX_PER_M), kappa)
        ft = fo.ft
        ftn = np.sqrt(_einsum('ij,ij->i', ft, ft))
        fn = _einsum('ij,ij->i', c - psi, fo.n)
        lam = 1.0 / np.maximum(1.0 + fn * np.minimum(kappa, KAPPA_MAX_PER_M), 0.5)
        # over-relaxation: while successive tangential steps keep their direction (slow,
        # linear convergence, e.g. a link nearly parallel to a face), lengthen them
        sp = _einsum('ij,ij->i', ft, step_prev)
        spn = np.sqrt(_einsum('ij,ij->i', step_prev, step_prev))
        steady = (sp > ACCEL_COS * ftn * spn) & (ftn > ACCEL_MIN_M)
        accel = np.where(steady, np.minimum(2.0 * accel, ACCEL_MAX), 1.0)
        scale = np.minimum(lam * accel, trust / np.maximum(ftn, 1e-300))
        step = scale[:, None] * ft
        # trust length: halve when the tangential step reverses, regrow otherwise
        rev = sp < 0.0
        trust = _clip(np.where(rev, 0.5 * trust, 2.0 * trust), TRUST_MIN_RATIO * h2, h2)
        step_n = fo.normal_step
        ev = _Eval(fo.z, fo.n, psi, psi - fo.correction, c, scale * ftn,
                   np.sqrt(_einsum('ij,ij->i', step_n, step_n)))
        psi_prev = psi
        n_prev = fo.n
        step_prev = step
        psi = psi + step - step_n
    if full:
        st.psi, st.psi_prev, st.n_prev = psi, psi_prev, n_prev
        st.kappa, st.trust, st.step_prev, st.accel = kappa, trust, step_prev, accel
    else:
        st.psi[rows] = psi
        st.psi_prev[rows] = psi_prev
        st.n_prev[rows] = n_prev
        st.kappa[rows] = kappa
        st.trust[rows] = trust
        st.step_prev[rows] = step_prev
        st.accel[rows] = accel
    return ev  # type: ignore[return-value]


def _quadric_depth_value(batch: QuadricBatch, x: np.ndarray) -> np.ndarray:
    """Minus the Euclidean depth of points in quadric shapes: (M,), negative exactly inside.

    max over the used terms of ``size_k (sqrt q_k - 1)``: for boxes max_i(|x_i| - h_i), for
    cylinders max(rho - r, |z| - h), for spheres |x| - r, i.e. minus the distance to the
    nearest face of an interior point (exact; a lower bound of the distance outside). Z
    itself scales the terms unequally (a box's (x_i / h_i)^2 - 1), so its minimiser along a
    segment is not the deepest point (thesis 4.2's penetration depth is Euclidean). Convex
    along a segment (a max of norms minus constants).
    """
    qt = batch.evaluate_terms(x)
    used = batch.coef > 0.0
    return np.where(used, batch.size * (np.sqrt(qt.term_q) - 1.0), -np.inf).max(axis=1)


def _deepest_points(value_rep, a: np.ndarray, d: np.ndarray, n_samples: int = 9,
                    n_golden: int = 12) -> tuple[np.ndarray, np.ndarray]:
    """Deepest point of each segment: (c (M, 3), f(c) (M,)).

    ``value_rep(points, reps)`` is a function convex along the segment and negative exactly
    inside (Z, or minus the Euclidean depth for quadrics), so the minimum of ``n_samples``
    samples brackets the minimiser between its two neighbours; a golden-section search in
    that bracket then narrows it to 0.618^n_golden of the bracket (a kink of a box edge
    poking a few mm into a long link is not missed).
    """
    m = a.shape[0]
    grid = np.linspace(0.0, 1.0, n_samples)
    pts = a[:, None, :] + grid[None, :, None] * d[:, None, :]
    z = value_rep(pts.reshape(-1, 3), n_samples).reshape(m, n_samples)
    j = z.argmin(axis=1)
    lo = grid[np.maximum(j - 1, 0)]
    hi = grid[np.minimum(j + 1, n_samples - 1)]
    best_p = grid[j]
    best_z = z[np.arange(m), j]
    g = (math.sqrt(5.0) - 1.0) / 2.0
    x1 = hi - g * (hi - lo)
    x2 = lo + g * (hi - lo)
    pair = value_rep(np.stack([a + x1[:, None] * d, a + x2[:, None] * d], axis=1)
                     .reshape(-1, 3), 2).reshape(m, 2)
    f1, f2 = pair[:, 0], pair[:, 1]
    for _ in range(n_golden):
        left = f1 < f2  # minimiser in [lo, x2]
        hi = np.where(left, x2, hi)
        lo = np.where(left, lo, x1)
        new_x = np.where(left, hi - g * (hi - lo), lo + g * (hi - lo))
        fn = value_rep(a + new_x[:, None] * d, 1)
        x2_new = np.where(left, x1, new_x)
        f2_new = np.where(left, f1, fn)
        x1 = np.where(left, new_x, x2)
        f1 = np.where(left, fn, f2)
        x2, f2 = x2_new, f2_new
        for x, f in ((x1, f1), (x2, f2)):
            better = f < best_z
            best_z = np.where(better, f, best_z)
            best_p = np.where(better, x, best_p)
    return a + best_p[:, None] * d, best_z


def _reset(st: _DescentState, rows: np.ndarray, psi: np.ndarray, normal: np.ndarray,
           trust: float) -> None:
    """Restart the descent state of some rows at psi (no history)."""
    st.psi[rows] = psi
    st.psi_prev[rows] = psi
    st.n_prev[rows] = normal
    st.kappa[rows] = 0.0
    st.step_prev[rows] = 0.0
    st.accel[rows] = 1.0
    st.trust[rows] = trust


def _nearest_boundary_quadric(batch: QuadricBatch,
                              x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Nearest boundary point (and outward normal) of interior points of quadric shapes.

    The term with the smallest depth ``size_k (1 - sqrt q_k)`` is left along its gradient
    direction (its shortest axis at the centre): exact for boxes, cylinders and spheres, a
    first guess for ellipsoids (refined by the descent).
    """
    qt = batch.evaluate_terms(x)
    rows = np.arange(x.shape[0])
    used = batch.coef > 0.0
    depth_k = np.where(used, batch.size * (1.0 - np.sqrt(np.minimum(qt.term_q, 1.0))), np.inf)
    sel = depth_k.argmin(axis=1)
    g = qt.term_gradient[rows, sel]
    gn = np.sqrt(_einsum('ij,ij->i', g, g))
    n = np.where((gn > 1e-12)[:, None], g / np.where(gn > 1e-12, gn, 1.0)[:, None],
                 batch.axis[rows, sel])
    return x + depth_k[rows, sel][:, None] * n, n


def _range_message(n_obs: int, rho: object) -> str:
    return (f'the range (rho_max_m of update, range_m of near) must be one number or one per '
            f'obstacle ({n_obs}), got {rho!r}')


class _Packed:
    """A layout's obstacle inputs packed for a compiled backend, and its output buffers.

    ``obuf`` holds the obstacle poses (4 rows each), then the linear and the angular
    velocities (flat, ``twist``): the layout :mod:`.sd_kernel` and ``_coal_pairs`` read.
    """

    def __init__(self, layout: _Layout) -> None:
        self.layout = layout
        self.key = list(layout.key[1])
        self.n_seg, self.n_obs = layout.n_seg, layout.n_obs
        n = self.n_obs
        # the poses, then the linear and the angular velocities (views of one buffer)
        self.obuf = np.zeros((4 * n + (6 * n + 3) // 4, 4))
        self.poses = self.obuf[:4 * n]
        self.twist = self.obuf[4 * n:].reshape(-1)[:6 * n]
        self.poses4 = self.poses.reshape(n, 4, 4)  # views for `tick_packed` callers
        self.twist2 = self.twist.reshape(2 * n, 3)
        self.use_twist = False
        self.rho = np.zeros(self.n_obs)
        self.rho_value: float | None = None  # the scalar range in self.rho
        self.rho_mode = _sdk.RHO_NONE
        self.n_pairs = self.n_seg * self.n_obs
        self.out = (np.empty((self.n_pairs, _sdk.OUT_COLS)),   # `near_rows` buffers
                    np.empty((self.n_pairs, 2), dtype=np.int64))

    def same_key(self, key: list[tuple[int, Shape]]) -> bool:
        """Whether ``key`` is this layout's obstacle set.

        An equal list is adopted, so that the next call with it is an identity check.
        """
        if key is self.key:
            return True
        if key != self.key:
            return False
        self.key = key
        return True

    def ranges(self, rho: float | np.ndarray) -> np.ndarray:
        """Range per obstacle (and the broad-phase mode in ``rho_mode``)."""
        if (type(rho) is np.ndarray and rho.shape == (self.n_obs,) and rho.dtype == np.float64
                and rho.flags.c_contiguous):   # the controller's per-obstacle ranges
            self.rho_value = None
            self.rho_mode = _sdk.RHO_ARRAY
            return rho
        if type(rho) is float or np.ndim(rho) == 0:
            v = float(rho)  # type: ignore[arg-type]
            if v != self.rho_value:
                self.rho.fill(v)
                self.rho_value = v if v == v else None
                self.rho_mode = _sdk.RHO_NONE if math.isinf(v) else _sdk.RHO_SCALAR
            return self.rho
        arr = np.ascontiguousarray(rho, dtype=float).reshape(-1)
        if arr.shape != (self.n_obs,):
            raise DistanceInputError(_range_message(self.n_obs, rho))
        self.rho_value = None
        self.rho_mode = _sdk.RHO_ARRAY
        return arr


class _KernelLayout(_Packed):
    """A layout packed for :mod:`.sd_kernel`, with the warm-start state of every row."""

    def __init__(self, layout: _Layout, cfg: DistanceConfig) -> None:
        super().__init__(layout)
        self.lf, self.li, self.cfg = _sdk.pack_layout(
            layout.parts, layout.n_seg, layout.n_obs,
            {'h1': cfg.step_normal_m, 'h2': cfg.step_tangent_m,
             'cold_step': cfg.cold_start_step_m, 'cold_iter': cfg.cold_start_iterations,
             'iter': cfg.iterations_per_tick, 'tol': cfg.tolerance_m,
             'contact': cfg.contact_m})
        n_rows = layout.n_seg * layout.n_parts
        self.state = np.zeros((n_rows, _sdk.STATE_COLS))
        self.state[:, _sdk._S_ACCEL] = 1.0
        self.state[:, _sdk._S_D_PREV] = math.inf
        self.work = np.zeros((layout.n_parts + 1 + int(self.cfg[_sdk.CFG_MAX_CHILD])
                              + self.n_pairs, _sdk.WORK_COLS))

    def adopt(self, old: _KernelLayout) -> None:
        """Keep the warm starts of the rows whose (segment, obstacle id, part) and shape stay."""
        old_layout, layout = old.layout, self.layout
        old_index = {old_layout.row_key(row): row for row in range(old.state.shape[0])}
        n_keep = _sdk._S_INIT + 1
        for row in range(self.state.shape[0]):
            hit = old_index.get(layout.row_key(row))
            if hit is None:
                continue
            part = layout.parts[int(layout.row_part[row])]
            if isinstance(part.shape, HalfSpace) or (
                    old_layout.parts[int(old_layout.row_part[hit])].shape != part.shape):
                continue
            self.state[row, :n_keep] = old.state[hit, :n_keep]

    def sync_modes(self) -> None:
        """Copy the range mode and the twist flag into the kernel's cfg."""
        cfg = self.cfg
        cfg[_sdk.CFG_RHO_MODE] = self.rho_mode
        cfg[_sdk.CFG_TWIST] = 1.0 if self.use_twist else 0.0


_KERNEL_ERRORS = {_sdk.ERR_SEGMENTS: 'segments and radii must be finite',
                  _sdk.ERR_RADIUS: 'radius must be >= 0',
                  _sdk.ERR_POSES: 'obstacle poses must be finite'}
_Z3 = (0.0, 0.0, 0.0)
_EYE4 = np.eye(4)  # the pose of a layout's stand-in obstacle (the layout reads no pose)


def _counter(index: int, doc: str) -> property:
    """A per-update counter of SteepestDescentDistance: the kernel's, or the reference's."""
    def get(self: 'SteepestDescentDistance') -> int:
        return self._count(index)

    def put(self: 'SteepestDescentDistance', value: int) -> None:
        self._counts[index] = value

    return property(get, put, doc=doc)


class _PackedBackend:
    """The per-tick interface shared by both backends, on packed inputs (:class:`_Packed`).

    A subclass provides the packed layout of an obstacle set (``_pack``), one tick over every
    pair (``_tick_all``), one over the pairs within range (``_tick_near``), and the
    reference implementations that ``_reference=True`` selects (``_ref_update``,
    ``_ref_near``: the numpy/Python code the compiled paths reproduce, kept as test oracles).
    """

    def __init__(self, config: DistanceConfig, reference: bool) -> None:
        self.config = config
        self._reference = reference
        self._kl: _Packed | None = None

    def reset(self) -> None:
        """Forget the packed layout (and any warm starts)."""
        self._kl = None

    def update(self, seg_a: np.ndarray, seg_b: np.ndarray, radius: np.ndarray,
               obstacles: Sequence[PosedObstacle], *,
               rho_max_m: float | np.ndarray | None = None) -> PairDistances:
        """Advance one control tick and report all pair distances.

        Args:
            seg_a: (S, 3) segment start points, world [m].
            seg_b: (S, 3) segment end points, world [m].
            radius: (S,) capsule radii [m].
            obstacles: posed obstacles (ids stable over time).
            rho_max_m: broad-phase range, one value or one per obstacle [m]; None: the
                config's ``rho_max_m``. Pairs beyond it report the bounding-sphere lower
                bound and ``evaluated = False`` (the estimator keeps their warm start).

        Returns:
            :class:`PairDistances` over S x len(obstacles) pairs.
        """
        rho = self.config.rho_max_m if rho_max_m is None else rho_max_m
        if self._reference:
            return self._ref_update(seg_a, seg_b, radius, obstacles, rho)
        kl, a, b, r, rho_arr = self._kernel_inputs(seg_a, seg_b, radius, obstacles, rho, True)
        if kl is None:
            return _empty(a.shape[0], 0)
        return self._tick_all(kl, a, b, r, rho_arr, rho)

    def near(self, seg_a: np.ndarray, seg_b: np.ndarray, radius: np.ndarray,
             obstacles: Sequence[PosedObstacle], range_m: float | np.ndarray, *,
             velocities: bool = True) -> NearPairs:
        """Only the pairs within their obstacle's range (the controller's per-tick call).

        Same distances as :meth:`update` with ``rho_max_m = range_m``, but only the pairs
        within range are returned; the others enter ``min_distance_m`` (with their
        broad-phase lower bound where they were not evaluated).

        Args:
            seg_a: (S, 3) segment start points, world [m].
            seg_b: (S, 3) segment end points, world [m].
            radius: (S,) capsule radii [m].
            obstacles: posed obstacles.
            range_m: influence distance, one value or one per obstacle [m].
            velocities: fill ``point_obstacle_velocity`` (else zeros).
        """
        if self._reference:
            return self._ref_near(seg_a, seg_b, radius, obstacles, range_m,
                                  velocities=velocities)
        kl, a, b, r, rho_arr = self._kernel_inputs(seg_a, seg_b, radius, obstacles, range_m,
                                                   velocities)
        if kl is None:
            return _near_empty(math.inf)
        return _near_pairs(*self._tick_near(kl, a, b, r, rho_arr, range_m))

    def near_arrays(self, seg_a: np.ndarray, seg_b: np.ndarray, radius: np.ndarray,
                    key: list[tuple[int, Shape]], poses: np.ndarray, twist: np.ndarray | None,
                    range_m: float | np.ndarray) -> NearPairs:
        """`near` on obstacles given as arrays (`tracker.TrackedArrays`), without objects.

        Args:
            seg_a: (S, 3) segment start points, world [m].
            seg_b: (S, 3) segment end points, world [m].
            radius: (S,) capsule radii [m].
            key: (id, shape) per obstacle (passing the same list object again skips the
                comparison with the last obstacle set).
            poses: (N, 4, 4) world poses.
            twist: (2N, 3) the linear velocities (rows 0..N-1), then the angular velocities
                of the obstacles; None: no point velocities (zero).
            range_m: influence distance, one value or one per obstacle [m].
        """
        if self._reference:
            n = len(key)
            obstacles = [PosedObstacle(i, shape, poses[k],
                                       None if twist is None else twist[k],
                                       None if twist is None else twist[n + k])
                         for k, (i, shape) in enumerate(key)]
            return self._ref_near(seg_a, seg_b, radius, obstacles, range_m,
                                  velocities=twist is not None)
        return _near_pairs(*self.near_rows(seg_a, seg_b, radius, key, poses, twist, range_m,
                                           _buffers=False))

    def near_rows(self, seg_a: np.ndarray, seg_b: np.ndarray, radius: np.ndarray,
                  key: list[tuple[int, Shape]], poses: np.ndarray, twist: np.ndarray | None,
                  range_m: float | np.ndarray, *, _buffers: bool = True
                  ) -> tuple[np.ndarray, np.ndarray, float]:
        """`near_arrays` packed in two arrays (no `NearPairs` views to build).

        Returns:
            (rows (K, NEAR_COLS): distance, point_robot (3), point_obstacle (3), normal (3),
            point_obstacle_velocity (3) (the NEAR_* columns); index (K, 2): segment,
            obstacle; min_distance_m). The arrays are views of buffers that the next call
            overwrites.
        """
        if self._reference:
            res = self.near_arrays(seg_a, seg_b, radius, key, poses, twist, range_m)
            return _near_packed(res)
        kl, a, b, r = self._kernel_layout(seg_a, seg_b, radius, key)
        if kl is None:
            return _NO_ROWS[0], _NO_ROWS[1], math.inf
        poses = np.asarray(poses, dtype=float)
        if poses.shape != (kl.n_obs, 4, 4):
            raise DistanceInputError(f'poses must be ({kl.n_obs}, 4, 4), got {poses.shape}')
        kl.poses.reshape(poses.shape)[...] = poses
        kl.use_twist = twist is not None
        if twist is not None:
            kl.twist[...] = np.asarray(twist, dtype=float).reshape(-1)
        return self._tick_near(kl, a, b, r, kl.ranges(range_m), range_m,
                               kl.out if _buffers else None)

    def _kernel_layout(self, seg_a: np.ndarray, seg_b: np.ndarray, radius: np.ndarray,
                       key: list[tuple[int, Shape]],
                       obstacles: Sequence[PosedObstacle] | None = None) -> tuple:
        """Checked segments and the packed layout of the obstacle set ``key``.

        A new layout if the set changed (``obstacles``: the objects of key, else stand-ins
        are made from key).

        Returns:
            (packed layout or None without obstacles, a, b, r).
        """
        a = np.ascontiguousarray(seg_a, dtype=float)
        b = np.ascontiguousarray(seg_b, dtype=float)
        r = np.ascontiguousarray(radius, dtype=float).reshape(-1)
        shape = a.shape
        if shape != b.shape or shape != (r.shape[0], 3):
            raise DistanceInputError(f'seg_a, seg_b must be (S, 3) and radius (S,), got '
                                     f'{a.shape}, {b.shape}, {r.shape}')
        if not key:
            _check_segments(a, b, r)
            return None, a, b, r
        kl = self._kl
        if kl is None or kl.n_seg != a.shape[0] or not kl.same_key(key):
            _check_segments(a, b, r)  # before the relayout, as the reference
            kl = self._relayout_packed(a.shape[0], key, obstacles)
        return kl, a, b, r

    def _relayout_packed(self, n_seg: int, key: list[tuple[int, Shape]],
                         obstacles: Sequence[PosedObstacle] | None) -> _Packed:
        if obstacles is None:
            obstacles = [PosedObstacle(i, shape, _EYE4) for i, shape in key]
        new = self._pack(_Layout(n_seg, obstacles), self._kl)
        new.key = key
        self._kl = new
        return new

    def packed(self, n_seg: int, key: list[tuple[int, Shape]]) -> _Packed:
        """The packed inputs of obstacle set ``key`` for a caller that fills them itself.

        Write the tick's obstacle poses into ``poses4`` (N, 4, 4), the ranges into ``rho``
        (N,) and, if any, the linear then angular velocities into ``twist2`` (2N, 3), then
        call :meth:`tick_packed`: no copies and no per-tick checks beyond the kernel's
        (finite inputs). The object stays valid while ``key`` (same list, or equal) and
        ``n_seg`` stay; a new one is made (warm starts carried over) when they change.
        """
        if self._reference:
            raise DistanceError('packed inputs are for the compiled paths (not _reference)')
        kl = self._kl
        if kl is None or kl.n_seg != n_seg or not kl.same_key(key):
            kl = self._relayout_packed(n_seg, key, None)
        return kl

    def tick_packed(self, kl: _Packed, seg_a: np.ndarray, seg_b: np.ndarray,
                    radius: np.ndarray, use_twist: bool) -> tuple[np.ndarray, np.ndarray, float]:
        """`near_rows` on the inputs written into :meth:`packed`'s buffers.

        Args:
            kl: the object :meth:`packed` returned for this tick.
            seg_a: (S, 3) C-contiguous float64 segment start points, world [m].
            seg_b: (S, 3) C-contiguous float64 segment end points, world [m].
            radius: (S,) C-contiguous float64 capsule radii [m].
            use_twist: ``twist2`` holds the obstacle velocities (else zero velocities).
        """
        kl.use_twist = use_twist
        kl.rho_mode = _sdk.RHO_ARRAY
        kl.rho_value = None
        return self._tick_near(kl, seg_a, seg_b, radius, kl.rho, kl.rho, kl.out)

    def _kernel_inputs(self, seg_a: np.ndarray, seg_b: np.ndarray, radius: np.ndarray,
                       obstacles: Sequence[PosedObstacle], rho: float | np.ndarray,
                       velocities: bool) -> tuple:
        """Checked segments, the packed layout (relayout if needed), poses, twists, ranges.

        Returns:
            (packed layout or None without obstacles, a, b, r, range per obstacle).
        """
        kl = self._kl
        in_cxx = _pack_obstacles is not None and type(obstacles) is list
        packed = -1
        if kl is not None and in_cxx:
            # the obstacle set of the last tick: pack (C++ checks the ids and shapes)
            packed = _pack_obstacles(obstacles, kl.obuf, kl.key)
            if packed >= 0:
                same, a, b, r = self._kernel_layout(seg_a, seg_b, radius, kl.key)
                if same is not kl:  # another segment count: packed into the old layout
                    packed = -1
        if packed < 0:
            kl, a, b, r = self._kernel_layout(seg_a, seg_b, radius,
                                              list(map(_GET_ID_SHAPE, obstacles)), obstacles)
            if kl is None:
                return None, a, b, r, None
            if in_cxx:
                packed = _pack_obstacles(obstacles, kl.obuf)
        if packed >= 0:  # every pose and velocity was a float64 array: packed in C++
            kl.use_twist = velocities and packed == 1
            return kl, a, b, r, kl.ranges(rho)
        np.concatenate(list(map(_GET_POSE, obstacles)), out=kl.poses)
        kl.use_twist = False
        if velocities:
            # linear velocities of all obstacles, then their angular velocities
            tw = list(map(_GET_LIN, obstacles)) + list(map(_GET_ANG, obstacles))
            try:
                np.concatenate(tw, out=kl.twist)
                kl.use_twist = True
            except ValueError:  # some not given (None)
                given = [x is not None for x in tw]
                if any(given):
                    np.concatenate([x if g else _Z3 for x, g in zip(tw, given)], out=kl.twist)
                    kl.use_twist = True
        return kl, a, b, r, kl.ranges(rho)

    def _raise(self, err: int, rho: object) -> None:
        if err == _sdk.ERR_RHO:
            raise DistanceInputError(_range_message(self._kl.n_obs, rho))  # type: ignore
        raise DistanceInputError(_KERNEL_ERRORS[err])

    def _pack(self, layout: _Layout, old: _Packed | None) -> _Packed:
        raise NotImplementedError

    def _tick_all(self, kl, a: np.ndarray, b: np.ndarray, r: np.ndarray,
                  rho_arr: np.ndarray, rho: object) -> PairDistances:
        raise NotImplementedError

    def _tick_near(self, kl, a: np.ndarray, b: np.ndarray, r: np.ndarray,
                   rho_arr: np.ndarray, range_m: object,
                   buffers: tuple[np.ndarray, np.ndarray] | None = None
                   ) -> tuple[np.ndarray, np.ndarray, float]:
        raise NotImplementedError

    def _ref_update(self, seg_a: np.ndarray, seg_b: np.ndarray, radius: np.ndarray,
                    obstacles: Sequence[PosedObstacle], rho: float | np.ndarray
                    ) -> PairDistances:
        raise NotImplementedError

    def _ref_near(self, seg_a: np.ndarray, seg_b: np.ndarray, radius: np.ndarray,
                  obstacles: Sequence[PosedObstacle], range_m: float | np.ndarray, *,
                  velocities: bool = True) -> NearPairs:
        raise NotImplementedError


class SteepestDescentDistance(_PackedBackend):
    """The thesis estimator (4.15), warm-started per (segment, obstacle id, part).

    Each tick runs in one compiled kernel (:mod:`.sd_kernel`); the numpy implementation of
    this module, which the kernel reproduces, stays available as the reference
    (``SteepestDescentDistance(config, _reference=True)``, see ``test_sd_kernel.py``).
    """

    def __init__(self, config: DistanceConfig | None = None, *,
                 _reference: bool = False) -> None:
        """Create an estimator with no pairs yet (``_reference``: the numpy path)."""
        super().__init__(config or DistanceConfig(), _reference)
        self._layout: _Layout | None = None
        self._state: dict[str, _DescentState] = {}
        # the reference path's counters (the kernel keeps them in its cfg array)
        self._counts = {_sdk.CFG_PEN_CHECKS: 0, _sdk.CFG_COLD: 0, _sdk.CFG_RESTARTS: 0}
        self._take_cache: dict[str, tuple[bytes, object]] = {}

    def _count(self, i: int) -> int:
        if self._reference:
            return self._counts[i]
        return 0 if self._kl is None else int(self._kl.cfg[i])  # type: ignore[attr-defined]

    last_penetration_checks = _counter(_sdk.CFG_PEN_CHECKS,
                                       'Pairs checked for penetration in the last update.')
    last_cold_starts = _counter(_sdk.CFG_COLD, 'Pairs cold-started in the last update.')
    last_restarts = _counter(_sdk.CFG_RESTARTS, 'Far-side pairs restarted in the last update.')

    def reset(self) -> None:
        """Forget all warm starts."""
        super().reset()
        self._layout = None
        self._state = {}

    def _pack(self, layout: _Layout, old: _Packed | None) -> _KernelLayout:
        new = _KernelLayout(layout, self.config)
        if isinstance(old, _KernelLayout):
            new.adopt(old)
        return new

    def _tick_all(self, kl: _KernelLayout, a: np.ndarray, b: np.ndarray, r: np.ndarray,
                  rho_arr: np.ndarray, rho: object) -> PairDistances:
        """One `sd_kernel.update_tick` over every pair."""
        kl.sync_modes()
        n = kl.n_pairs
        out = np.empty((n, _sdk.OUT_COLS))
        bout = np.empty((n, 3), dtype=bool)
        err = _sdk.update_tick(a, b, r, kl.obuf, rho_arr, kl.lf, kl.li, kl.state, kl.cfg,
                               kl.work, out, bout)
        if err:
            self._raise(err, rho)
        return _pair_distances(kl, out, bout)

    def _tick_near(self, kl: _KernelLayout, a: np.ndarray, b: np.ndarray, r: np.ndarray,
                   rho_arr: np.ndarray, range_m: object,
                   buffers: tuple[np.ndarray, np.ndarray] | None = None
                   ) -> tuple[np.ndarray, np.ndarray, float]:
        """One `sd_kernel.near_tick` on packed inputs: the (rows, index, min distance).

        As `near_rows` returns them, in ``buffers``, else in new arrays.
        """
        kl.sync_modes()
        n = kl.n_pairs
        if buffers is None:
            out, iout = np.empty((n, _sdk.OUT_COLS)), np.empty((n, 2), dtype=np.int64)
        else:
            out, iout = buffers
        min_d = _sdk.near_tick(a, b, r, kl.obuf, rho_arr, kl.lf, kl.li, kl.state, kl.cfg,
                               kl.work, out, iout)
        if min_d != min_d:
            self._raise(int(kl.cfg[_sdk.CFG_ERROR]), range_m)
        k = int(kl.cfg[_sdk.CFG_COUNT])
        return out[:k], iout[:k], min_d

    def _ref_update(self, seg_a: np.ndarray, seg_b: np.ndarray, radius: np.ndarray,
                    obstacles: Sequence[PosedObstacle], rho: float | np.ndarray
                    ) -> PairDistances:
        return self._update(seg_a, seg_b, radius, obstacles, rho, velocities=True)

    def _relayout(self, n_seg: int, obstacles: Sequence[PosedObstacle]) -> _Layout:
        old_layout, old_state = self._layout, self._state
        layout = _Layout(n_seg, obstacles)
        state = {name: _DescentState(len(rows)) for name, rows in layout.groups.items()}
        if old_layout is not None:
            old_index: dict[tuple[int, int, int], tuple[str, int]] = {}
            for name, rows in old_layout.groups.items():
                for i, row in enumerate(rows):
                    old_index[old_layout.row_key(int(row))] = (name, i)
            for name, rows in layout.groups.items():
                for i, row in enumerate(rows):
                    hit = old_index.get(layout.row_key(int(row)))
                    if hit is None or hit[0] != name:
                        continue
                    same_shape = (old_layout.parts[int(old_layout.row_part[
                        old_layout.groups[hit[0]][hit[1]]])].shape
                        == layout.parts[int(layout.row_part[row])].shape)
                    if not same_shape:
                        continue
                    src = old_state[hit[0]]
                    for f in _DescentState.FIELDS:
                        getattr(state[name], f)[i] = getattr(src, f)[hit[1]]
        self._layout, self._state = layout, state
        self._take_cache = {}
        return layout

    def _update(self, seg_a: np.ndarray, seg_b: np.ndarray, radius: np.ndarray,
                obstacles: Sequence[PosedObstacle], rho: float | np.ndarray, *,
                velocities: bool) -> PairDistances:
        """The numpy reference of `update` (without ``velocities``: zero point velocities)."""
        a, b, r = _check_segments(seg_a, seg_b, radius)
        if not obstacles:
            return _empty(a.shape[0], 0)
        layout = self._layout
        key = (a.shape[0], tuple((o.id, o.shape) for o in obstacles))
        if layout is None or layout.key != key:
            layout = self._relayout(a.shape[0], obstacles)
        geo = _part_geometry(layout, obstacles)
        n_rows = layout.n_seg * layout.n_parts
        d_axis, p_rob, p_obs, normal, evaluated = _defaults(layout, geo, a, b, r, rho)
        all_rows = evaluated is None
        if all_rows:
            evaluated = np.ones(n_rows, dtype=bool)
        converged = np.zeros(n_rows, dtype=bool)
        pen = np.zeros(n_rows, dtype=bool)
        self.last_penetration_checks = 0
        self.last_cold_starts = 0
        self.last_restarts = 0
        for name, grows in layout.groups.items():
            if name == 'half':
                rows = grows
                dh, pr, po, nh = _halfspace_rows(rows, layout, geo, a, b)
                d_axis[rows], p_rob[rows], p_obs[rows], normal[rows] = dh, pr, po, nh
                evaluated[rows] = True
                converged[rows] = True
                pen[rows] = dh < 0.0
                continue
            if all_rows:
                sel = layout.group_index[name]
                rows = grows
            else:
                sel = np.flatnonzero(evaluated[grows])
                if sel.size == 0:
                    continue
                rows = grows[sel]
            out = self._update_group(name, sel, rows, layout, geo, a, b)
            d_axis[rows], p_rob[rows], p_obs[rows], normal[rows], converged[rows], \
                pen[rows] = out
        dist = d_axis - r[layout.row_seg]
        dist, (p_rob, p_obs, normal, converged, evaluated, pen) = _reduce(
            layout, dist, (p_rob, p_obs, normal, converged, evaluated, pen))
        vel = (_point_velocity(obstacles, layout.out_obs, p_obs) if velocities
               else np.zeros_like(p_obs))
        return PairDistances(dist, p_rob, p_obs, normal, layout.out_seg, layout.out_obs,
                             converged, evaluated, pen, vel)

    def _ref_near(self, seg_a: np.ndarray, seg_b: np.ndarray, radius: np.ndarray,
                  obstacles: Sequence[PosedObstacle], range_m: float | np.ndarray, *,
                  velocities: bool = True) -> NearPairs:
        """The numpy reference of `near`."""
        res = self._update(seg_a, seg_b, radius, obstacles, range_m, velocities=False)
        if res.distance.size == 0:
            return _near_empty(math.inf)
        rng = np.broadcast_to(np.asarray(range_m, dtype=float), (len(obstacles),))
        idx = np.flatnonzero(res.distance <= rng[res.obs_index])
        obs, p_obs = res.obs_index[idx], res.point_obstacle[idx]
        vel = _point_velocity(obstacles, obs, p_obs) if velocities else np.zeros_like(p_obs)
        return NearPairs(res.distance[idx], res.point_robot[idx], p_obs, res.normal[idx],
                         res.seg_index[idx], obs, vel, float(res.distance.min()))

    def _update_group(self, name: str, sel: np.ndarray, rows: np.ndarray, layout: _Layout,
                      geo: _Geometry, a_w: np.ndarray, b_w: np.ndarray
                      ) -> tuple[np.ndarray, ...]:
        cfg = self.config
        st = self._state[name]
        full = sel.size == st.psi.shape[0]  # every row of the group (no broad-phase cut)
        batch = layout.batches[name]
        if not full:
            # the broad phase admits the same rows tick after tick: reuse the sub-batch
            key = sel.tobytes()
            hit = self._take_cache.get(name)
            if hit is not None and hit[0] == key:
                batch = hit[1]
            else:
                batch = batch.take(sel)  # type: ignore[attr-defined]
                self._take_cache[name] = (key, batch)
        s = layout.row_seg[rows]
        k = layout.row_part[rows]
        rot = geo.rot[k]
        pos = geo.pos[k]
        a = _einsum('mij,mi->mj', rot, a_w[s] - pos)  # R^T (a - p)
        b = _einsum('mij,mi->mj', rot, b_w[s] - pos)
        d = b - a
        l2 = _einsum('ij,ij->i', d, d)
        inv_l2 = np.where(l2 > 1e-18, 1.0 / np.where(l2 > 1e-18, l2, 1.0), 0.0)
        h1, h2 = cfg.step_normal_m, cfg.step_tangent_m

        def cold_start(ci: np.ndarray) -> None:
            centre = layout.centre_local[k[ci]]
            c0 = _closest_on_segment(centre, a[ci], d[ci], inv_l2[ci])
            rad = layout.radius[k[ci]]
            off = c0 - centre
            dist0 = np.sqrt(_einsum('ij,ij->i', off, off))
            far = dist0 > rad
            start = np.where(far[:, None], centre + off * (rad / np.where(far, dist0, 1.0))
                             [:, None], c0)
            rows_c = sel[ci]
            # approximate normal at the start point (from the centre), so that the first
            # iterate is not taken for a kink
            rel = start - centre
            rn = np.sqrt(_einsum('ij,ij->i', rel, rel))
            _reset(st, rows_c, start, np.where((rn > 1e-12)[:, None],
                                               rel / np.where(rn > 1e-12, rn, 1.0)[:, None],
                                               _EZ), cfg.cold_start_step_m)
            st.initialised[rows_c] = True
            st.penetrating[rows_c] = False
            _descend(batch.take(ci), st, rows_c, a[ci], d[ci], inv_l2[ci], None, None,
                     cfg.cold_start_step_m, cfg.cold_start_step_m, cfg.cold_start_iterations)
            # the cold pairs' distance is unknown: force the penetration check
            st.d_prev[rows_c] = -np.inf

        cold = ~st.initialised[sel]
        if cold.any():
            self.last_cold_starts += int(cold.sum())
            cold_start(np.flatnonzero(cold))
        # penetration check for pairs near contact
        check = np.flatnonzero((st.d_prev[sel] <= cfg.contact_m) | st.penetrating[sel])
        c_fixed = None
        fixed = None
        if check.size:
            self.last_penetration_checks += int(check.size)
            sub = batch.take(check)

            quadric = isinstance(sub, QuadricBatch)

            def value_rep(points: np.ndarray, reps: int) -> np.ndarray:
                rep = sub if reps == 1 else sub.take(np.repeat(np.arange(check.size), reps))
                return _quadric_depth_value(rep, points) if quadric else rep.evaluate(points).value

            c_deep, z_deep = _deepest_points(value_rep, a[check], d[check])
            inside = z_deep < 0.0
            st.penetrating[sel[check]] = inside
            if inside.any():
                fixed = np.zeros(sel.size, dtype=bool)
                fixed[check] = inside
                c_fixed = np.zeros((sel.size, 3))
                c_fixed[check] = c_deep
                if isinstance(sub, QuadricBatch):
                    # boxes, cylinders, spheres: the nearest face of an interior point is
                    # known in closed form; start psi there (the descent from another face
                    # would stay in that face's local minimum)
                    ii = np.flatnonzero(inside)
                    surf0, n0 = _nearest_boundary_quadric(sub.take(ii), c_deep[ii])
                    _reset(st, sel[check[ii]], surf0, n0, h2)
        else:
            st.penetrating[sel] = False
        ev = _descend(batch, st, None if full else sel, a, d, inv_l2, c_fixed, fixed, h1, h2,
                      cfg.iterations_per_tick)
        vn, nrm, surf, c, conv, pen = self._readout(ev, st, sel)
        # the far-side equilibrium: psi on the side of the obstacle away from an outside
        # segment (F.n < 0; the thesis' second, unstable equilibrium, which flat faces make
        # neutral) -> restart those pairs from the segment side now
        wrong = ~pen & (_einsum('ij,ij->i', ev.c - ev.surf, ev.n) < -WRONG_SIDE_M)
        if wrong.any():
            wi = np.flatnonzero(wrong)
            self.last_restarts += int(wi.size)
            cold_start(wi)
            st.penetrating[sel[wi]] = False
            ev2 = _descend(batch.take(wi), st, sel[wi], a[wi], d[wi], inv_l2[wi], None, None,
                           h1, h2, cfg.iterations_per_tick)
            out2 = self._readout(ev2, st, sel[wi])
            for arr, val in zip((vn, nrm, surf, c, conv, pen), out2):
                arr[wi] = val
        p_rob = _einsum('mij,mj->mi', rot, c) + pos
        p_obs = _einsum('mij,mj->mi', rot, surf) + pos
        n_w = _einsum('mij,mj->mi', rot, nrm)
        return vn, p_rob, p_obs, n_w, conv, pen

    def _readout(self, ev: _Eval, st: _DescentState, sel: np.ndarray
                 ) -> tuple[np.ndarray, ...]:
        """Distance, normal, witnesses (part frame) at the last evaluated psi."""
        surf = ev.surf  # psi projected onto the surface to first order
        v = ev.c - surf
        vn = np.sqrt(_einsum('ij,ij->i', v, v))
        nrm = np.where((vn > 1e-9)[:, None], v / np.where(vn > 1e-9, vn, 1.0)[:, None], ev.n)
        pen = st.penetrating[sel]
        if pen.any():
            nrm = np.where(pen[:, None], ev.n, nrm)
            vn = np.where(pen, -vn, vn)
        st.d_prev[sel] = vn
        conv = (ev.step_n < self.config.tolerance_m) & (ev.step_t < self.config.tolerance_m)
        return vn, nrm, surf.copy(), ev.c.copy(), conv, pen.copy()


# --------------------------------------------------------------------------------------------
# coal backend


class _Binding(NamedTuple):
    """Capsules fixed on the joints of a Pinocchio model (see CoalDistance.bind_robot)."""

    model: pin.Model
    data: pin.Data
    joints: tuple[int, ...]
    placements: tuple[pin.SE3, ...]
    radius: np.ndarray
    length: np.ndarray


def capsule_placement(a_local: np.ndarray, b_local: np.ndarray) -> tuple[pin.SE3, float]:
    """Placement (coal capsule: axis = local z, centred) of the segment a -> b, and its length.

    Args:
        a_local: (3,) start point in the frame the placement is expressed in [m].
        b_local: (3,) end point [m].
    """
    a = np.asarray(a_local, dtype=float)
    b = np.asarray(b_local, dtype=float)
    d0, d1, d2 = (b - a).tolist()
    length = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
    return pin.SE3(np.array(_rotation_z_to_rows(d0, d1, d2, length)), 0.5 * (a + b)), length


def _rotation_z_to_rows(d0: float, d1: float, d2: float, length: float) -> list[list[float]]:
    """Rows of the rotation taking +z to d / |d| (identity for zero length).

    The shortest arc, ``R = I + [v]x + [v]x^2 / (1 + c)`` with ``v = z x u``, ``c = u_z``
    (u = d / |d|); ``diag(1, -1, -1)`` when u is close to -z.
    """
    if length <= 1e-12:
        return [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
    ux, uy, uz = d0 / length, d1 / length, d2 / length
    if uz < -1.0 + 1e-9:
        return [[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]]
    k = 1.0 / (1.0 + uz)
    kx = ux * k
    return [[1.0 - ux * kx, -uy * kx, ux], [-uy * kx, 1.0 - uy * uy * k, uy], [-ux, -uy, uz]]


class _CoalScene:
    """One ``pin.GeometryModel`` of a layout: the capsules and the bounded convex parts.

    Capsule s is geometry s (on its joint when bound, else on the universe with a placement
    written per tick); bounded part j (layout part ``bnd[j]``) is geometry S + j and
    half-space part h (``half[h]``) geometry S + B + h, on the universe joint, placed only
    when their obstacle's pose changed; collision pair p = s * B + j for the bounded parts,
    S * B + s * H + h for the half-spaces (used by ``near``; ``update`` keeps the numpy
    closed form). One ``pin.computeDistances`` call runs GJK/EPA over the active pairs in C++
    and clears each result (no stale negative distance); the results are read through
    cached proxies.
    """

    def __init__(self, layout: _Layout, binding: _Binding | None) -> None:
        n_seg = layout.n_seg
        self.bnd = np.flatnonzero(layout.bounded)
        self.half = np.flatnonzero(~layout.bounded)
        n_b = len(self.bnd)
        gm = pin.GeometryModel()
        self.capsules: list[coal.Capsule] = []
        for s in range(n_seg):
            if binding is None:
                geom = coal.Capsule(0.1, 1.0)
                jid, pl = 0, pin.SE3.Identity()
            else:
                geom = coal.Capsule(float(binding.radius[s]), float(binding.length[s]))
                jid, pl = binding.joints[s], binding.placements[s]
            self.capsules.append(geom)
            gm.addGeometryObject(pin.GeometryObject(f'capsule_{s}', jid, pl, geom))
        n_h = len(self.half)
        for k in self.bnd.tolist() + self.half.tolist():
            gm.addGeometryObject(pin.GeometryObject(
                f'part_{k}', 0, pin.SE3.Identity(), coal_geometry.to_coal(layout.parts[k].shape)))
        for s in range(n_seg):
            for j in range(n_b):
                gm.addCollisionPair(pin.CollisionPair(s, n_seg + j))
        for s in range(n_seg):
            for h in range(n_h):
                gm.addCollisionPair(pin.CollisionPair(s, n_seg + n_b + h))
        gd = pin.GeometryData(gm)
        for req in gd.distanceRequests:
            req.enable_signed_distance = True
        self.gm, self.gd = gm, gd
        self.results = list(gd.distanceResults)  # proxies, updated in place
        self.objects = list(gm.geometryObjects)
        if binding is None:
            self.model = pin.Model()
            self.data = self.model.createData()
        else:
            self.model, self.data = binding.model, binding.data
        self.bound = binding is not None
        # 1 / |b - a|^2 of the capsule axes: constant for bound capsules
        self.inv_l2 = None if binding is None else _inv_l2(binding.length)
        n_g = n_seg + n_b + n_h
        self.first = np.repeat(np.arange(n_seg), n_b).reshape(n_seg, n_b)
        self.second = n_seg + np.tile(np.arange(n_b), n_seg).reshape(n_seg, n_b)
        self.first_h = np.repeat(np.arange(n_seg), n_h)
        self.second_h = n_seg + n_b + np.tile(np.arange(n_h), n_seg)
        self.map = np.zeros((n_g, n_g), dtype=bool)
        self.map_all = self.map.copy()
        self.map_all[self.first, self.second] = True
        self.map_all[self.first_h, self.second_h] = True
        self.map_bounded = self.map_all.copy()
        self.map_bounded[self.first_h, self.second_h] = False
        self.active: object = 'all'
        self.n_seg, self.n_bnd, self.n_half = n_seg, n_b, n_h
        self.results_half = self.results[n_seg * n_b:]
        self.b_obs = layout.part_obs[self.bnd]
        self.b_radius = layout.radius[self.bnd]
        self.h_obs = layout.part_obs[self.half]
        self.b_obs_l = self.b_obs.tolist()
        self.h_obs_l = self.h_obs.tolist()
        parts = layout.parts
        # per obstacle: (bounded index j or half index h, local pose or None, centre offset)
        self.obs_b: list[list[tuple[int, np.ndarray | None, np.ndarray | None]]] = [
            [] for _ in range(layout.n_obs)]
        for j, k in enumerate(self.bnd.tolist()):
            c = layout.centre_local[k]
            self.obs_b[parts[k].obs_index].append(
                (j, parts[k].local_pose, c if np.any(c != 0.0) else None))
        self.obs_h: list[list[tuple[int, np.ndarray | None]]] = [[] for _ in range(layout.n_obs)]
        for h, k in enumerate(self.half.tolist()):
            self.obs_h[parts[k].obs_index].append((h, parts[k].local_pose))
        self.centre = np.zeros((n_b, 3))
        self.poses: np.ndarray | None = None
        self.last_segments: list | None = None  # (a, b, r) per capsule at the last placement
        self.se3 = pin.SE3.Identity()
        # layout row (s * K + part) of each coal pair
        self.row_of_pair = (self.first * layout.n_parts + self.bnd[None, :]).reshape(-1)
        self.simple = layout.simple
        self.n_obs = layout.n_obs
        # evaluating every pair in C++ (and reading it) vs the numpy broad phase
        cost = sum(_PAIR_MESH_US if isinstance(parts[k].shape, (Superellipsoid, Composite))
                   else _PAIR_PRIMITIVE_US for k in self.bnd.tolist())
        self.broad_phase = n_seg * cost > _BROAD_PHASE_US
        # obstacle of every pair (bounded pairs, then half-space pairs)
        self.n_bp = n_seg * n_b
        self.obs_of_pair = np.concatenate((np.tile(self.b_obs, n_seg),
                                           np.tile(self.h_obs, n_seg))).astype(int)
        self.rho_all = np.zeros(0)  # range of every pair [m] (set by ranges)

    def ranges(self, range_m: float | np.ndarray) -> tuple[np.ndarray, np.ndarray, bool]:
        """(range per bounded pair (S*B,), per half-space pair (S*H,), any finite) [m]."""
        rng = np.asarray(range_m, dtype=float)
        if rng.ndim == 0:
            rng = np.full(self.n_obs, float(rng))
        if rng.shape != (self.n_obs,) or math.isnan(float(rng.sum())):
            raise DistanceInputError(_range_message(self.n_obs, range_m))
        rho_all = rng[self.obs_of_pair]
        self.rho_all = rho_all
        return rho_all[:self.n_bp], rho_all[self.n_bp:], bool(float(rng.min()) < math.inf)

    def place_obstacles(self, poses: np.ndarray) -> None:
        """Write the placements of the parts whose obstacle moved since the last call."""
        if self.poses is None:
            changed: Sequence[int] = range(len(poses))
        else:
            ch = (poses != self.poses).reshape(len(poses), 16).any(axis=1)
            if not ch.any():
                return
            changed = np.flatnonzero(ch).tolist()
        self.poses = poses
        se3, objs, n_seg = self.se3, self.objects, self.n_seg
        for oi in changed:
            P = poses[oi]
            for j, local, c in self.obs_b[oi]:
                T = P if local is None else P @ local
                se3.rotation = T[:3, :3]
                se3.translation = T[:3, 3]
                objs[n_seg + j].placement = se3
                if self.broad_phase:
                    self.centre[j] = T[:3, 3] if c is None else T[:3, :3] @ c + T[:3, 3]
            for h, local in self.obs_h[oi]:
                T = P if local is None else P @ local
                se3.rotation = T[:3, :3]
                se3.translation = T[:3, 3]
                objs[n_seg + self.n_bnd + h].placement = se3

    def place_capsules(self, a: np.ndarray, b: np.ndarray, r: np.ndarray) -> None:
        """Placements (and radius, length) of unbound capsules from the world segments."""
        al, bl, rl = a.tolist(), b.tolist(), r.tolist()
        se3, objs, caps = self.se3, self.objects, self.capsules
        last = self.last_segments
        for s in range(self.n_seg):
            a_s, b_s, r_s = al[s], bl[s], rl[s]
            if last is not None and last[s] == (a_s, b_s, r_s):
                continue
            d0, d1, d2 = b_s[0] - a_s[0], b_s[1] - a_s[1], b_s[2] - a_s[2]
            length = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
            cap = caps[s]
            cap.radius = r_s
            cap.halfLength = 0.5 * length
            se3.rotation = np.array(_rotation_z_to_rows(d0, d1, d2, length))
            se3.translation = np.array([0.5 * (a_s[0] + b_s[0]), 0.5 * (a_s[1] + b_s[1]),
                                        0.5 * (a_s[2] + b_s[2])])
            objs[s].placement = se3
        self.last_segments = list(zip(al, bl, rl))

    def compute(self, active: np.ndarray | None, half: bool) -> None:
        """Run GJK/EPA over the active pairs in one C++ call.

        Args:
            active: (S, B) mask of the bounded-part pairs; None: all of them.
            half: also the half-space pairs.
        """
        if active is None:
            key: object = 'all' if half else 'bounded'
            if key != self.active:
                self.gd.setActiveCollisionPairs(
                    self.gm, self.map_all if half else self.map_bounded, True)
                self.active = key
        else:
            self.map[self.first, self.second] = active
            self.map[self.first_h, self.second_h] = half
            self.gd.setActiveCollisionPairs(self.gm, self.map, True)
            self.active = None
        pin.computeDistances(self.gm, self.gd)


class NearPairs(NamedTuple):
    """The pairs within their obstacle's influence distance (`CoalDistance.near`).

    One row per (segment, obstacle) pair whose clearance is within that obstacle's range
    (composites: the nearest part), in no particular order.

    Attributes:
        distance: (K,) signed clearance capsule surface <-> obstacle [m].
        point_robot: (K, 3) witness point on the segment axis [m].
        point_obstacle: (K, 3) witness point on the obstacle surface [m].
        normal: (K, 3) unit normal from the obstacle to the robot.
        seg_index: (K,) segment index.
        obs_index: (K,) obstacle index (position in the obstacle list).
        point_obstacle_velocity: (K, 3) velocity of the obstacle material point at
            point_obstacle [m/s].
        min_distance_m: smallest clearance over all pairs: exact for the evaluated pairs,
            the broad-phase lower bound for the others; inf without obstacles [m].
    """

    distance: np.ndarray
    point_robot: np.ndarray
    point_obstacle: np.ndarray
    normal: np.ndarray
    seg_index: np.ndarray
    obs_index: np.ndarray
    point_obstacle_velocity: np.ndarray
    min_distance_m: float


def _near_empty(min_d: float) -> NearPairs:
    z3 = np.zeros((0, 3))
    return NearPairs(np.zeros(0), z3, z3, z3, np.zeros(0, int), np.zeros(0, int), z3, min_d)


# `near_rows` columns (the kernel's output rows): distance, point_robot, point_obstacle,
# normal, point_obstacle_velocity
NEAR_D, NEAR_P_ROBOT, NEAR_P_OBSTACLE, NEAR_NORMAL, NEAR_VELOCITY = (
    _sdk.OUT_D, _sdk.OUT_P_ROBOT, _sdk.OUT_P_OBSTACLE, _sdk.OUT_NORMAL, _sdk.OUT_VELOCITY)
NEAR_COLS = _sdk.OUT_COLS
_NO_ROWS = (np.zeros((0, NEAR_COLS)), np.zeros((0, 2), dtype=np.int64))


def _near_pairs(rows: np.ndarray, index: np.ndarray, min_d: float) -> NearPairs:
    """`NearPairs` (views) of `near_rows` arrays."""
    return NearPairs(rows[:, NEAR_D], rows[:, NEAR_P_ROBOT:NEAR_P_ROBOT + 3],
                     rows[:, NEAR_P_OBSTACLE:NEAR_P_OBSTACLE + 3],
                     rows[:, NEAR_NORMAL:NEAR_NORMAL + 3], index[:, 0], index[:, 1],
                     rows[:, NEAR_VELOCITY:NEAR_VELOCITY + 3], min_d)


def _near_packed(res: NearPairs) -> tuple[np.ndarray, np.ndarray, float]:
    """`near_rows` arrays of `NearPairs` (of any backend)."""
    rows = np.empty((len(res.distance), NEAR_COLS))
    rows[:, NEAR_D] = res.distance
    rows[:, NEAR_P_ROBOT:NEAR_P_ROBOT + 3] = res.point_robot
    rows[:, NEAR_P_OBSTACLE:NEAR_P_OBSTACLE + 3] = res.point_obstacle
    rows[:, NEAR_NORMAL:NEAR_NORMAL + 3] = res.normal
    rows[:, NEAR_VELOCITY:NEAR_VELOCITY + 3] = res.point_obstacle_velocity
    index = np.empty((rows.shape[0], 2), dtype=np.int64)
    index[:, 0], index[:, 1] = res.seg_index, res.obs_index
    return rows, index, float(res.min_distance_m)


class _CoalLayout(_Packed):
    """A layout packed for ``_coal_pairs.PairSet``: the convex parts as coal geometry."""

    def __init__(self, layout: _Layout) -> None:
        super().__init__(layout)
        if _coal_pairs is None:
            raise DistanceError(
                'the compiled coal pair batch (follower_controller/core/_coal_pairs.cpp) is '
                f'not built ({_COAL_PAIRS_IMPORT_ERROR}); scripts/bootstrap.sh builds it '
                '(pip install -e .)')
        specs = [coal_geometry.part_spec(p.shape) for p in layout.parts]
        eye = np.eye(4)
        self.pairs = _coal_pairs.PairSet(
            np.array([sp.kind for sp in specs], dtype=np.int64).reshape(-1),
            np.array([sp.params for sp in specs], dtype=float).reshape(-1, 4),
            np.array([eye if p.local_pose is None else p.local_pose
                      for p in layout.parts], dtype=float).reshape(-1, 4, 4),
            layout.part_obs.astype(np.int64), np.ascontiguousarray(layout.centre_local),
            np.ascontiguousarray(layout.radius, dtype=float), [sp.mesh for sp in specs],
            layout.n_obs)


def _pair_distances(kl: _Packed, out: np.ndarray, flags: np.ndarray) -> PairDistances:
    """`PairDistances` (views) of a compiled tick's output rows and flags."""
    return PairDistances(out[:, 0], out[:, 1:4], out[:, 4:7], out[:, 7:10],
                         kl.layout.out_seg, kl.layout.out_obs, flags[:, 0], flags[:, 1],
                         flags[:, 2], out[:, 10:13])


class CoalDistance(_PackedBackend):
    """Exact signed distances with coal (GJK/EPA) between capsules and convex parts.

    Each tick is one call into ``_coal_pairs`` (C++): bounding-sphere broad phase, coal's
    distance for every pair within range, the axis witness points, min over parts, point
    velocities, written into numpy buffers. The Python implementation on a
    ``pin.GeometryModel`` (one ``pin.computeDistances`` call, results read through coal's
    bindings) stays as the reference: ``CoalDistance(config, _reference=True)``.
    """

    def __init__(self, config: DistanceConfig | None = None, *,
                 _reference: bool = False) -> None:
        """Create the backend (geometry is built on the first update)."""
        super().__init__(config or DistanceConfig(distance_backend='coal'), _reference)
        self._layout: _Layout | None = None
        self._scene: _CoalScene | None = None
        self._binding: _Binding | None = None
        self._ids: list[int] = []
        self._shapes: list[Shape] = []

    def reset(self) -> None:
        """Drop cached geometry."""
        super().reset()
        self._layout = None
        self._scene = None

    def bind_robot(self, model: pin.Model, data: pin.Data, joints: Sequence[int],
                   placements: Sequence[pin.SE3], radius: np.ndarray,
                   length: np.ndarray) -> None:
        """Fix capsule s on joint ``joints[s]`` at ``placements[s]`` (axis = local z, centred).

        From then on the radii are the bound ones, and the capsule axes passed as ``seg_a``,
        ``seg_b`` must be those of the configuration in ``data`` (the reference path lets
        Pinocchio place the capsules from ``data.oMi``; the compiled path places them from
        the axes).

        Args:
            model: the robot's Pinocchio model.
            data: its data (kept current by the caller).
            joints: (S,) parent joint of each capsule.
            placements: (S,) capsule placement in its joint frame.
            radius: (S,) capsule radii [m].
            length: (S,) capsule axis lengths [m].
        """
        self._binding = _Binding(model, data, tuple(int(j) for j in joints), tuple(placements),
                                 np.asarray(radius, dtype=float).copy(),
                                 np.asarray(length, dtype=float).copy())
        self.reset()

    def _kernel_layout(self, seg_a: np.ndarray, seg_b: np.ndarray, radius: np.ndarray,
                       key: list[tuple[int, Shape]],
                       obstacles: Sequence[PosedObstacle] | None = None) -> tuple:
        binding = self._binding
        if binding is not None and np.shape(seg_a) == (len(binding.joints), 3):
            radius = binding.radius
        return super()._kernel_layout(seg_a, seg_b, radius, key, obstacles)

    def _pack(self, layout: _Layout, old: _Packed | None) -> _CoalLayout:
        return _CoalLayout(layout)

    def _tick_all(self, kl: _CoalLayout, a: np.ndarray, b: np.ndarray, r: np.ndarray,
                  rho_arr: np.ndarray, rho: object) -> PairDistances:
        """One `PairSet.update` over every pair."""
        res = kl.pairs.update_result(a, b, r, kl.obuf, kl.use_twist, rho_arr,
                                     kl.rho_mode != _sdk.RHO_NONE, PairDistances,
                                     kl.layout.out_seg, kl.layout.out_obs)
        if type(res) is int:
            self._raise(res, rho)
        return res

    def _tick_near(self, kl: _CoalLayout, a: np.ndarray, b: np.ndarray, r: np.ndarray,
                   rho_arr: np.ndarray, range_m: object,
                   buffers: tuple[np.ndarray, np.ndarray] | None = None
                   ) -> tuple[np.ndarray, np.ndarray, float]:
        """One `PairSet.near`: the (rows, index, min distance) of the pairs within range."""
        if buffers is None:
            n = kl.n_pairs
            out, iout = np.empty((n, _sdk.OUT_COLS)), np.empty((n, 2), dtype=np.int64)
        else:
            out, iout = buffers
        err, k, min_d = kl.pairs.near(a, b, r, kl.obuf, kl.use_twist, rho_arr,
                                      kl.rho_mode != _sdk.RHO_NONE, out, iout)
        if err:
            self._raise(err, range_m)
        return out[:k], iout[:k], min_d

    def _prepare(self, a: np.ndarray, b: np.ndarray, r: np.ndarray,
                 obstacles: Sequence[PosedObstacle]) -> tuple[_Layout, _CoalScene, np.ndarray]:
        """Layout and scene for these obstacles, with every placement current."""
        n_seg = a.shape[0]
        layout, scene = self._layout, self._scene
        ids = [o.id for o in obstacles]
        shapes = [o.shape for o in obstacles]
        if (layout is None or scene is None or layout.n_seg != n_seg or ids != self._ids
                or any(x is not y and x != y for x, y in zip(shapes, self._shapes))):
            binding = self._binding
            if binding is not None and len(binding.joints) != n_seg:
                raise DistanceInputError(f'{n_seg} segments, but {len(binding.joints)} '
                                         'capsules are bound')
            layout = _Layout(n_seg, obstacles)
            scene = _CoalScene(layout, binding)
            self._layout, self._scene = layout, scene
            self._ids = ids
        self._shapes = shapes  # equal shapes: keep the new objects (identity next time)
        poses = np.array([o.pose for o in obstacles], dtype=float)
        if poses.shape != (len(obstacles), 4, 4) or not math.isfinite(float(poses.sum())):
            raise DistanceInputError('obstacle poses must be finite 4x4 matrices')
        scene.place_obstacles(poses)
        if not scene.bound:
            scene.place_capsules(a, b, r)
        pin.updateGeometryPlacements(scene.model, scene.data, scene.gm, scene.gd)
        return layout, scene, poses

    def _ref_update(self, seg_a: np.ndarray, seg_b: np.ndarray, radius: np.ndarray,
                    obstacles: Sequence[PosedObstacle], rho: float | np.ndarray
                    ) -> PairDistances:
        """The reference of `update`: pin.computeDistances, results read through coal."""
        a, b, r = _check_segments(seg_a, seg_b, radius)
        if not obstacles:
            return _empty(a.shape[0], 0)
        layout, scene, poses = self._prepare(a, b, r, obstacles)
        geo = _part_geometry(layout, obstacles, poses)
        d_axis, p_rob, p_obs, normal, evaluated = _defaults(layout, geo, a, b, r, rho)
        n_rows = len(d_axis)
        all_rows = evaluated is None
        if all_rows:
            evaluated = np.ones(n_rows, dtype=bool)
        pen = np.zeros(n_rows, dtype=bool)
        hrows = layout.groups.get('half')
        if hrows is not None:
            dh, pr, po, nh = _halfspace_rows(hrows, layout, geo, a, b)
            d_axis[hrows], p_rob[hrows], p_obs[hrows], normal[hrows] = dh, pr, po, nh
            evaluated[hrows] = True
            pen[hrows] = dh < 0.0
        if scene.n_bnd:
            act = None if all_rows else evaluated[scene.row_of_pair]
            pairs = (range(len(scene.row_of_pair)) if act is None
                     else np.flatnonzero(act).tolist())
            if len(pairs):
                scene.compute(None if act is None else act.reshape(scene.n_seg, scene.n_bnd),
                              False)
                self._exact_rows(scene, pairs, a, b, r, d_axis, p_rob, p_obs, normal, pen)
        dist = d_axis - r[layout.row_seg]
        conv = evaluated.copy()
        dist, (p_rob, p_obs, normal, conv, evaluated, pen) = _reduce(
            layout, dist, (p_rob, p_obs, normal, conv, evaluated, pen))
        vel = _point_velocity(obstacles, layout.out_obs, p_obs)
        return PairDistances(dist, p_rob, p_obs, normal, layout.out_seg, layout.out_obs,
                             conv, evaluated, pen, vel)

    @staticmethod
    def _exact_rows(scene: _CoalScene, pairs: Sequence[int], a: np.ndarray, b: np.ndarray,
                    r: np.ndarray, d_axis: np.ndarray, p_rob: np.ndarray, p_obs: np.ndarray,
                    normal: np.ndarray, pen: np.ndarray) -> None:
        """Fill the layout rows of evaluated coal pairs (vectorized over the pairs)."""
        res = scene.results
        sel = [res[p] for p in pairs]
        d_rows = np.fromiter(map(_GET_D, sel), float, len(sel))
        p2 = np.array([x.getNearestPoint2() for x in sel]).reshape(-1, 3)
        idx = np.asarray(pairs, dtype=int)
        rows = scene.row_of_pair[idx]
        seg = idx // max(scene.n_bnd, 1)
        rr = r[seg]
        dvec = b - a
        inv_l2 = _inv_l2(np.sqrt(_einsum('ij,ij->i', dvec, dvec)))
        ax_pt, n_ours, d_rows = _axis_witness(sel, list(range(len(sel))), d_rows, p2, a[seg],
                                              dvec[seg], inv_l2[seg], rr)
        d_axis[rows] = d_rows + rr
        p_rob[rows] = ax_pt
        p_obs[rows] = p2
        normal[rows] = n_ours
        pen[rows] = d_rows + rr < 0.0

    def _ref_near(self, seg_a: np.ndarray, seg_b: np.ndarray, radius: np.ndarray,
                  obstacles: Sequence[PosedObstacle], range_m: float | np.ndarray, *,
                  velocities: bool = True) -> NearPairs:
        """The reference of `near`.

        It evaluates every pair where that is cheaper than the numpy broad phase (few pairs of
        primitives), and the half-spaces in coal too.
        """
        binding = self._binding
        if (binding is not None and type(seg_a) is np.ndarray and type(seg_b) is np.ndarray
                and seg_a.shape == seg_b.shape == (len(binding.joints), 3)
                and seg_a.dtype == seg_b.dtype == np.float64):
            # bound capsules: radii and lengths are the bound ones; only the axes are checked
            a, b, r = seg_a, seg_b, binding.radius
            if not math.isfinite(float(a.sum() + b.sum())):
                raise DistanceInputError('segments and radii must be finite')
        else:
            a, b, r = _check_segments(seg_a, seg_b, radius)
        if not obstacles:
            return _near_empty(math.inf)
        layout, scene, _ = self._prepare(a, b, r, obstacles)
        rho_pair, rho_half, finite = scene.ranges(range_m)
        min_d = math.inf
        n_b, n_h, n_seg = scene.n_bnd, scene.n_half, scene.n_seg
        n_bp = n_seg * n_b  # bounded pairs come first, then the half-space pairs
        dvec = inv_l2 = None
        pairs = None
        if n_b and scene.broad_phase and finite:
            dvec = b - a
            inv_l2 = scene.inv_l2
            if inv_l2 is None:
                inv_l2 = _inv_l2(np.sqrt(_einsum('ij,ij->i', dvec, dvec)))
            w = scene.centre[None, :, :] - a[:, None, :]  # (S, B, 3)
            t = _clip(_einsum('sbj,sj->sb', w, dvec) * inv_l2[:, None], 0.0, 1.0)
            diff = w - t[..., None] * dvec[:, None, :]
            bound = (np.sqrt(_einsum('sbj,sbj->sb', diff, diff)) - scene.b_radius[None, :]
                     - r[:, None])
            act = bound <= rho_pair.reshape(bound.shape)
            pairs = np.flatnonzero(act)
            if pairs.size < act.size:
                min_d = float(bound[~act].min())
            scene.compute(act, True)
            res = scene.results
            sel: Sequence = [res[p] for p in pairs.tolist()] + scene.results_half
            rho_sel = np.concatenate((rho_pair[pairs], rho_half))
            pairs = np.concatenate((pairs, np.arange(n_bp, n_bp + n_seg * n_h)))
        else:
            scene.compute(None, True)
            sel = scene.results
            rho_sel = scene.rho_all
        coal_hits: list[tuple[int, float, int]] = []  # (pair, d, index into sel)
        if sel:
            d = np.fromiter(map(_GET_D, sel), float, len(sel))
            min_d = min(min_d, float(d.min()))
            hit = np.flatnonzero(d <= rho_sel)
            if hit.size:
                hl = hit.tolist()
                pl = hl if pairs is None else pairs[hit].tolist()
                coal_hits = list(zip(pl, d[hit].tolist(), hl))
        if not coal_hits:
            return _near_empty(min_d)
        # few pairs: witness points on Python floats
        al, rl = a.tolist(), r.tolist()
        rows: list[tuple] = []  # (d, seg, obs, p_rob, p_obs, normal)
        if dvec is None:
            dvec = b - a
            inv_l2 = scene.inv_l2
            if inv_l2 is None:
                inv_l2 = _inv_l2(np.sqrt(_einsum('ij,ij->i', dvec, dvec)))
        dl, il = dvec.tolist(), inv_l2.tolist()  # type: ignore[union-attr]
        b_obs, h_obs = scene.b_obs_l, scene.h_obs_l
        for p, d, i in coal_hits:
            if p < n_bp:
                s, j = divmod(p, n_b)
                o = b_obs[j]
            else:
                s, h = divmod(p - n_bp, n_h)
                o = h_obs[h]
            x = sel[i]
            q2 = x.getNearestPoint2().tolist()
            rs = rl[s]
            if d < 1e-6 - rs:
                # the axis is (nearly) in contact: coal's p1 and normal; p2 - p1 = d n_c,
                # n_c from the capsule to the obstacle, axis point = p1 - r n_c
                nc = x.normal.tolist()
                q1 = x.getNearestPoint1().tolist()
                n = [-nc[0], -nc[1], -nc[2]]
                pr = [q1[0] + rs * n[0], q1[1] + rs * n[1], q1[2] + rs * n[2]]
            else:
                # the capsule's nearest point to p2 lies on the line from its axis point (the
                # segment point closest to p2) to p2
                a_s, d_s = al[s], dl[s]
                u = ((q2[0] - a_s[0]) * d_s[0] + (q2[1] - a_s[1]) * d_s[1]
                     + (q2[2] - a_s[2]) * d_s[2]) * il[s]
                u = 0.0 if u < 0.0 else (1.0 if u > 1.0 else u)
                pr = [a_s[0] + u * d_s[0], a_s[1] + u * d_s[1], a_s[2] + u * d_s[2]]
                v0, v1, v2 = pr[0] - q2[0], pr[1] - q2[1], pr[2] - q2[2]
                vn = math.sqrt(v0 * v0 + v1 * v1 + v2 * v2)
                k = 1.0 / max(vn, 1e-300)
                n = [v0 * k, v1 * k, v2 * k]
                if 0.0 < vn - rs < d:  # as _axis_witness
                    d = vn - rs
                    min_d = min(min_d, d)
            rows.append((d, s, o, pr, q2, n))
        if not scene.simple and len(rows) > 1:  # composites: the nearest part of each pair
            best: dict[tuple[int, int], tuple] = {}
            for row in rows:
                key = (row[1], row[2])
                if key not in best or row[0] < best[key][0]:
                    best[key] = row
            rows = list(best.values())
        if velocities:
            cache: dict[int, tuple] = {}
            flat = [(d, s, o, *pr, *po, *n, *_point_velocity_f(obstacles, o, po, cache))
                    for d, s, o, pr, po, n in rows]
        else:
            flat = [(d, s, o, *pr, *po, *n, 0.0, 0.0, 0.0) for d, s, o, pr, po, n in rows]
        m = np.array(flat)  # one array, column views: (K, 15)
        return NearPairs(m[:, 0], m[:, 3:6], m[:, 6:9], m[:, 9:12], m[:, 1].astype(int),
                         m[:, 2].astype(int), m[:, 12:15], min_d)


def _point_velocity_f(obstacles: Sequence[PosedObstacle], o: int, p: Sequence[float],
                      cache: dict[int, tuple]) -> tuple[float, float, float]:
    """Velocity v + w x (p - origin) of obstacle o's material point at p, floats [m/s]."""
    c = cache.get(o)
    if c is None:
        ob = obstacles[o]
        v, w = ob.linear_velocity, ob.angular_velocity
        c = (None if v is None else np.asarray(v, dtype=float).tolist(),
             None if w is None else np.asarray(w, dtype=float).tolist(),
             None if w is None else ob.pose[:3, 3].tolist())
        cache[o] = c
    v, w, org = c
    vx, vy, vz = (0.0, 0.0, 0.0) if v is None else v
    if w is not None:
        r0, r1, r2 = p[0] - org[0], p[1] - org[1], p[2] - org[2]
        vx += w[1] * r2 - w[2] * r1
        vy += w[2] * r0 - w[0] * r2
        vz += w[0] * r1 - w[1] * r0
    return vx, vy, vz


def _axis_witness(sel: Sequence, hits: list[int], d: np.ndarray, p2: np.ndarray, a: np.ndarray,
                  dvec: np.ndarray, inv_l2: np.ndarray, r: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Axis witness point, normal (to the robot) and distance of coal pairs.

    The capsule's nearest point to p2 lies on the line from its axis point to p2, so the
    axis point is the segment point closest to p2; where the axis itself is (nearly) in
    contact coal's p1 and normal are used: p2 - p1 = d n_coal (n_coal from the capsule to
    the obstacle), axis point = p1 + r n_ours with n_ours = -n_coal. For separated pairs the
    distance is ``min(d, |axis point - p2| - r)``: p2 is a point of the obstacle, so that is
    an upper bound of the true distance too, and tighter where GJK stopped early (on the
    10^4-vertex intersection meshes by up to 0.7 mm, measured in test_coal_pairs.py).
    """
    ax = _closest_on_segment(p2, a, dvec, inv_l2)
    v = ax - p2
    vn = np.sqrt(_einsum('ij,ij->i', v, v))
    nrm = v / np.maximum(vn, 1e-300)[:, None]
    tight = vn - r
    d = np.where((d > 0.0) & (tight > 0.0) & (tight < d), tight, d)
    close = np.flatnonzero(d < 1e-6 - r)
    if close.size:
        cl = close.tolist()
        n_c = -np.array([sel[hits[i]].normal for i in cl]).reshape(-1, 3)
        nrm[close] = n_c
        ax[close] = (np.array([sel[hits[i]].getNearestPoint1() for i in cl]).reshape(-1, 3)
                     + r[close, None] * n_c)
    return ax, nrm, d


def _inv_l2(length: np.ndarray) -> np.ndarray:
    l2 = length * length
    ok = l2 > 1e-18
    return np.where(ok, 1.0 / np.where(ok, l2, 1.0), 0.0)


def _row_range(layout: _Layout, rho_max_m: float | np.ndarray) -> float | np.ndarray | None:
    """Broad-phase range per layout row (one value, or one per obstacle); None: no limit."""
    if np.ndim(rho_max_m) == 0:
        rho = float(rho_max_m)  # type: ignore[arg-type]
        return None if math.isinf(rho) else rho
    arr = np.asarray(rho_max_m, dtype=float).reshape(-1)
    if arr.shape != (layout.n_obs,) or np.isnan(arr).any():
        raise DistanceInputError(_range_message(layout.n_obs, rho_max_m))
    if np.isinf(arr).all():
        return None
    return arr[layout.part_obs][layout.row_part]


def _defaults(layout: _Layout, geo: _Geometry, a: np.ndarray, b: np.ndarray, r: np.ndarray,
              rho_max_m: float | np.ndarray) -> tuple[np.ndarray, ...]:
    """Initial per-row outputs: broad-phase bounds (or, without broad phase, placeholders).

    Returns:
        (d_axis, p_rob, p_obs, normal, evaluated mask or None when every row is evaluated).
    """
    n_rows = layout.n_seg * layout.n_parts
    rho = _row_range(layout, rho_max_m)
    if rho is None:
        return (np.zeros(n_rows), np.zeros((n_rows, 3)), np.zeros((n_rows, 3)),
                np.tile(_EZ, (n_rows, 1)), None)
    bound, near, bdir = _broad_phase(layout, geo, a, b, r)
    d_axis = bound + r[layout.row_seg]
    return d_axis, near, near - bdir * d_axis[:, None], bdir, bound <= rho


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross product of (N, 3) arrays (np.cross has a large per-call overhead)."""
    return _einsum('ijk,nj,nk->ni', _LEVI_CIVITA, a, b)


DistanceBackend = SteepestDescentDistance | CoalDistance


def make_distance_backend(config: DistanceConfig | None = None) -> DistanceBackend:
    """The backend named by ``config.distance_backend``."""
    cfg = config or DistanceConfig()
    if cfg.distance_backend == 'coal':
        return CoalDistance(cfg)
    return SteepestDescentDistance(cfg)


# --------------------------------------------------------------------------------------------
# convex <-> convex (4.32-4.35)


class ConvexPairResult(NamedTuple):
    """Result of :class:`ConvexPairEstimator`.

    Attributes:
        distance: |psi_2 - psi_1| between the surface points [m]; <= 0 when the shapes
            overlap (then it is minus the gap of the estimate, not a penetration depth).
        point_1: (3,) point on shape 1, world [m].
        point_2: (3,) point on shape 2, world [m].
        normal: (3,) unit normal from shape 2 to shape 1.
        converged: both points' steps below the tolerance.
        overlapping: psi_1 is inside shape 2 or psi_2 inside shape 1.
    """

    distance: float
    point_1: np.ndarray
    point_2: np.ndarray
    normal: np.ndarray
    converged: bool
    overlapping: bool


def _single_batch(shape: Shape):
    if is_quadric(shape):
        return QuadricBatch([shape])
    if isinstance(shape, Superellipsoid):
        return SuperellipsoidBatch([shape])
    return _FnBatch(lambda x, s=shape: evaluate_local(s, x))


class ConvexPairEstimator:
    """Shortest distance between two convex implicit shapes (4.32-4.35), warm-started.

    psi_1 descends on beta_1 and slides along shape 1 towards psi_2,
    ``psi_1' = S(n_1)(psi_2 - psi_1)/|.| - K sign(beta_1) n_1`` (4.32, 4.34), and psi_2
    symmetrically (4.33, 4.35), with the discretisation of :class:`SteepestDescentDistance`
    (boundary layers, curvature-corrected tangential steps). The points are kept in their
    shapes' frames.
    """

    def __init__(self, shape_1: Shape, shape_2: Shape,
                 config: DistanceConfig | None = None) -> None:
        """Create the estimator for two convex shapes."""
        self.shapes = (shape_1, shape_2)
        self.config = config or DistanceConfig()
        self._state = [_DescentState(1), _DescentState(1)]
        self._batches = [_single_batch(s) for s in self.shapes]
        self._init = False

    def update(self, pose_1: np.ndarray, pose_2: np.ndarray,
               iterations: int | None = None) -> ConvexPairResult:
        """Run ``iterations`` (default iterations_per_tick) iterations at the given poses."""
        cfg = self.config
        poses = [np.asarray(pose_1, dtype=float), np.asarray(pose_2, dtype=float)]
        n_iter = cfg.iterations_per_tick if iterations is None else int(iterations)
        rows = np.array([0])
        h1, h2 = cfg.step_normal_m, cfg.step_tangent_m
        if not self._init:
            c = [bounding_sphere(s) for s in self.shapes]
            cw = [p[:3, :3] @ cc[0] + p[:3, 3] for p, cc in zip(poses, c)]
            u = cw[1] - cw[0]
            un = float(np.linalg.norm(u))
            u = u / un if un > 1e-12 else _EZ
            starts = [cw[0] + min(c[0][1], 0.5 * un) * u, cw[1] - min(c[1][1], 0.5 * un) * u]
            for i in range(2):
                loc = poses[i][:3, :3].T @ (starts[i] - poses[i][:3, 3])
                self._state[i].psi[0] = loc
                self._state[i].psi_prev[0] = loc
                self._state[i].trust[0] = cfg.cold_start_step_m
            self._init = True
            n_iter = max(n_iter, cfg.cold_start_iterations)
            h1 = h2 = cfg.cold_start_step_m
        evs: list[_Eval] = []
        for _ in range(n_iter):
            world = [poses[i][:3, :3] @ self._state[i].psi[0] + poses[i][:3, 3]
                     for i in range(2)]
            evs = []
            for i in range(2):
                other = world[1 - i]
                rot, pos = poses[i][:3, :3], poses[i][:3, 3]
                target = (rot.T @ (other - pos))[None]
                evs.append(_descend(self._batches[i], self._state[i], rows, target,
                                    np.zeros((1, 3)), np.zeros(1), None, None, h1, h2, 1))
        pts = []
        for i in range(2):
            pts.append(poses[i][:3, :3] @ evs[i].surf[0] + poses[i][:3, 3])
        gap = pts[0] - pts[1]
        dist = float(np.linalg.norm(gap))
        inside_1 = evaluate_local(self.shapes[1], (poses[1][:3, :3].T @ (
            pts[0] - poses[1][:3, 3]))[None]).value[0] < 0.0
        inside_2 = evaluate_local(self.shapes[0], (poses[0][:3, :3].T @ (
            pts[1] - poses[0][:3, 3]))[None]).value[0] < 0.0
        overlap = bool(inside_1 or inside_2)
        if dist > 1e-12:
            nrm = gap / dist
        else:
            nrm = -(poses[1][:3, :3] @ evs[1].n[0])
        conv = all(abs(float(e.step_n[0])) < cfg.tolerance_m and float(e.step_t[0]) <
                   cfg.tolerance_m for e in evs)
        return ConvexPairResult(-dist if overlap else dist, pts[0], pts[1], nrm, conv, overlap)
