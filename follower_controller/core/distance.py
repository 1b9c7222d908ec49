"""Robot-obstacle distances: the thesis estimator (ch. 4.2-4.4) and an exact coal backend.

One interface, two backends (``distance_backend: steepest_descent | coal``). Per control
tick the caller passes the robot capsules (segments ``seg_a``, ``seg_b`` (S, 3) and radii
``radius`` (S,), world frame) and the posed obstacles; the result :class:`PairDistances`
covers every (segment, obstacle) pair, segment-major (pair ``s * O + o``):
signed clearance between the capsule surface and the obstacle [m] (negative = penetration),
witness points (on the segment axis, on the obstacle), the unit normal from obstacle to
robot, and flags.

Broad phase (both backends): with ``rho_max_m`` finite, a pair is evaluated only if its cheap
lower bound -- the distance from the segment to the obstacle part's bounding sphere, minus
the capsule radius -- is within ``rho_max_m``; other pairs report that bound (a valid lower
bound of the clearance, > rho_max_m), witness points on the bounding sphere, and
``evaluated = False``. Half-spaces are always evaluated exactly (closed form).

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

Convex-convex (4.32-4.35): :class:`ConvexPairEstimator` runs the same discretisation on two
implicit shapes (e.g. an ellipsoid covering a link, 4.36-4.41, against an obstacle).

coal
----
Exact signed distance with ``coal.ComputeDistance`` (GJK, EPA for penetration) between a
``coal.Capsule`` (a ``coal.Sphere`` for a zero-length segment) and each convex part
(:mod:`cell.core.coal_geometry`: primitives exact, superellipsoids and intersections as
inscribed convex meshes).
"""

from __future__ import annotations

from dataclasses import dataclass
import math
from typing import NamedTuple, Sequence

import coal
import numpy as np
from numpy._core.umath import clip as _clip

try:  # the C einsum without the Python dispatcher (several us per call saved)
    from numpy._core._multiarray_umath import c_einsum as _einsum
except ImportError:  # pragma: no cover - other numpy versions
    _einsum = np.einsum

from cell.core import coal_geometry
from cell.core.obstacles import HalfSpace, Shape, Superellipsoid, bounding_sphere, convex_parts
from follower_controller.core.shapes import (
    GenericBatch, ImplicitValue, QuadricBatch, SuperellipsoidBatch, evaluate_local, is_quadric)

BACKENDS = ('steepest_descent', 'coal')
KAPPA_MAX_PER_M = 1e4
KINK_COS = 0.9
WRONG_SIDE_M = 1e-4
ACCEL_COS = 0.95
ACCEL_MAX = 64.0
ACCEL_MIN_M = 1e-4
TRUST_MIN_RATIO = 1e-3
_EZ = np.array([0.0, 0.0, 1.0])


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


def _part_geometry(layout: _Layout, obstacles: Sequence[PosedObstacle]) -> _Geometry:
    poses = np.array([o.pose for o in obstacles], dtype=float).reshape(-1, 4, 4)
    if not np.all(np.isfinite(poses)):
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
    if not math.isfinite(float(a.sum()) + float(b.sum()) + float(r.sum())):
        raise DistanceInputError('segments and radii must be finite')
    if float(r.min(initial=0.0)) < 0.0:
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


def _deepest_points(evaluate_rep, a: np.ndarray, d: np.ndarray, n_samples: int = 9,
                    n_golden: int = 12) -> tuple[np.ndarray, np.ndarray]:
    """Deepest point of each segment: (c (M, 3), Z(c) (M,)).

    Z is convex along the segment (every convex part's Z is a max of convex terms), so the
    minimum of ``n_samples`` samples brackets the minimiser between its two neighbours; a
    golden-section search in that bracket then narrows it to 0.618^n_golden of the bracket
    (a kink of a box edge poking a few mm into a long link is not missed).
    """
    m = a.shape[0]
    grid = np.linspace(0.0, 1.0, n_samples)
    pts = a[:, None, :] + grid[None, :, None] * d[:, None, :]
    z = evaluate_rep(pts.reshape(-1, 3), n_samples).value.reshape(m, n_samples)
    j = z.argmin(axis=1)
    lo = grid[np.maximum(j - 1, 0)]
    hi = grid[np.minimum(j + 1, n_samples - 1)]
    best_p = grid[j]
    best_z = z[np.arange(m), j]
    g = (math.sqrt(5.0) - 1.0) / 2.0
    x1 = hi - g * (hi - lo)
    x2 = lo + g * (hi - lo)
    pair = evaluate_rep(np.stack([a + x1[:, None] * d, a + x2[:, None] * d], axis=1)
                        .reshape(-1, 3), 2).value.reshape(m, 2)
    f1, f2 = pair[:, 0], pair[:, 1]
    for _ in range(n_golden):
        left = f1 < f2  # minimiser in [lo, x2]
        hi = np.where(left, x2, hi)
        lo = np.where(left, lo, x1)
        new_x = np.where(left, hi - g * (hi - lo), lo + g * (hi - lo))
        fn = evaluate_rep(a + new_x[:, None] * d, 1).value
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


class SteepestDescentDistance:
    """The thesis estimator (4.15), warm-started per (segment, obstacle id, part)."""

    def __init__(self, config: DistanceConfig | None = None) -> None:
        """Create an estimator with no pairs yet."""
        self.config = config or DistanceConfig()
        self._layout: _Layout | None = None
        self._state: dict[str, _DescentState] = {}
        self.last_penetration_checks = 0  # pairs checked for penetration in the last update
        self.last_cold_starts = 0  # pairs cold-started in the last update
        self.last_restarts = 0  # far-side pairs restarted in the last update

    def reset(self) -> None:
        """Forget all warm starts."""
        self._layout = None
        self._state = {}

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
        return layout

    def update(self, seg_a: np.ndarray, seg_b: np.ndarray, radius: np.ndarray,
               obstacles: Sequence[PosedObstacle]) -> PairDistances:
        """Advance the estimator one control tick and report all pair distances.

        Args:
            seg_a: (S, 3) segment start points, world [m].
            seg_b: (S, 3) segment end points, world [m].
            radius: (S,) capsule radii [m].
            obstacles: posed obstacles (ids stable over time).

        Returns:
            :class:`PairDistances` over S x len(obstacles) pairs.
        """
        a, b, r = _check_segments(seg_a, seg_b, radius)
        if not obstacles:
            return _empty(a.shape[0], 0)
        layout = self._layout
        key = (a.shape[0], tuple((o.id, o.shape) for o in obstacles))
        if layout is None or layout.key != key:
            layout = self._relayout(a.shape[0], obstacles)
        cfg = self.config
        geo = _part_geometry(layout, obstacles)
        n_rows = layout.n_seg * layout.n_parts
        d_axis, p_rob, p_obs, normal, evaluated = _defaults(layout, geo, a, b, r,
                                                            cfg.rho_max_m)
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
        vel = _point_velocity(obstacles, layout.out_obs, p_obs)
        return PairDistances(dist, p_rob, p_obs, normal, layout.out_seg, layout.out_obs,
                             converged, evaluated, pen, vel)

    def _update_group(self, name: str, sel: np.ndarray, rows: np.ndarray, layout: _Layout,
                      geo: _Geometry, a_w: np.ndarray, b_w: np.ndarray
                      ) -> tuple[np.ndarray, ...]:
        cfg = self.config
        st = self._state[name]
        full = sel.size == st.psi.shape[0]  # every row of the group (no broad-phase cut)
        batch = layout.batches[name]
        if not full:
            batch = batch.take(sel)  # type: ignore[attr-defined]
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

            def evaluate_rep(points: np.ndarray, reps: int) -> ImplicitValue:
                if reps == 1:
                    return sub.evaluate(points)
                return sub.take(np.repeat(np.arange(check.size), reps)).evaluate(points)

            c_deep, z_deep = _deepest_points(evaluate_rep, a[check], d[check])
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


class CoalDistance:
    """Exact signed distances with coal (GJK/EPA) between capsules and convex parts."""

    def __init__(self, config: DistanceConfig | None = None) -> None:
        """Create the backend (geometry is built on the first update)."""
        self.config = config or DistanceConfig(distance_backend='coal')
        self._layout: _Layout | None = None
        self._req = coal.DistanceRequest()
        self._req.enable_signed_distance = True
        self._res = coal.DistanceResult()
        self._caps: list[coal.Capsule] = []
        self._spheres: list[coal.Sphere] = []
        self._cap_tf: list[coal.Transform3s] = []
        self._part_geom: list[coal.CollisionGeometry] = []
        self._part_tf: list[coal.Transform3s] = []
        self._seg_of_row: list[int] = []
        self._part_of_row: list[int] = []
        self._fn_cap: list[coal.ComputeDistance] = []
        self._fn_sph: list[coal.ComputeDistance] = []

    def reset(self) -> None:
        """Drop cached geometry."""
        self._layout = None

    def _relayout(self, n_seg: int, obstacles: Sequence[PosedObstacle]) -> _Layout:
        layout = _Layout(n_seg, obstacles)
        self._layout = layout
        self._caps = [coal.Capsule(0.1, 1.0) for _ in range(n_seg)]
        self._spheres = [coal.Sphere(0.1) for _ in range(n_seg)]
        self._cap_tf = [coal.Transform3s() for _ in range(n_seg)]
        self._part_geom = [coal_geometry.to_coal(p.shape) for p in layout.parts]
        self._part_tf = [coal.Transform3s() for _ in layout.parts]
        self._seg_of_row = layout.row_seg.tolist()
        self._part_of_row = layout.row_part.tolist()
        self._fn_cap = [coal.ComputeDistance(self._caps[s], self._part_geom[k])
                        for s, k in zip(self._seg_of_row, self._part_of_row)]
        self._fn_sph = [coal.ComputeDistance(self._spheres[s], self._part_geom[k])
                        for s, k in zip(self._seg_of_row, self._part_of_row)]
        return layout

    def update(self, seg_a: np.ndarray, seg_b: np.ndarray, radius: np.ndarray,
               obstacles: Sequence[PosedObstacle]) -> PairDistances:
        """Exact distances for this tick (same interface as SteepestDescentDistance)."""
        a, b, r = _check_segments(seg_a, seg_b, radius)
        if not obstacles:
            return _empty(a.shape[0], 0)
        layout = self._layout
        key = (a.shape[0], tuple((o.id, o.shape) for o in obstacles))
        if layout is None or layout.key != key:
            layout = self._relayout(a.shape[0], obstacles)
        cfg = self.config
        geo = _part_geometry(layout, obstacles)
        d_axis, p_rob, p_obs, normal, evaluated = _defaults(layout, geo, a, b, r,
                                                            cfg.rho_max_m)
        if evaluated is None:
            rows = layout.all_rows
            evaluated = np.ones(len(d_axis), dtype=bool)
        else:
            evaluated |= ~layout.bounded[layout.row_part]
            rows = np.flatnonzero(evaluated)
        # capsule transforms
        dvec = b - a
        length = np.sqrt(_einsum('ij,ij->i', dvec, dvec))
        zero_list = (length < 1e-12).tolist()
        rots = _rotations_z_to(dvec, length)
        centres = 0.5 * (a + b)
        r_list = r.tolist()
        len_list = length.tolist()
        for s in range(layout.n_seg):
            tf = self._cap_tf[s]
            tf.setRotation(rots[s])
            tf.setTranslation(centres[s])
            if zero_list[s]:
                self._spheres[s].radius = r_list[s]
            else:
                cap = self._caps[s]
                cap.radius = r_list[s]
                cap.halfLength = 0.5 * len_list[s]
        rot, pos = geo.rot, geo.pos
        for k, tf in enumerate(self._part_tf):
            tf.setRotation(rot[k])
            tf.setTranslation(pos[k])
        res, req = self._res, self._req
        seg_of_row, part_of_row = self._seg_of_row, self._part_of_row
        cap_tf, part_tf = self._cap_tf, self._part_tf
        fn_cap, fn_sph = self._fn_cap, self._fn_sph
        # the axis point and the normal follow from the obstacle witness p2 (the capsule's
        # nearest point to p2 lies on the line from its axis point to p2); coal's normal and
        # p1 are read only where the axis itself is (nearly) in contact
        contact = [1e-6 - v for v in r_list]
        d_list, p2_list, close = [], [], []
        for row in rows.tolist():
            s = seg_of_row[row]
            fn = fn_sph[row] if zero_list[s] else fn_cap[row]
            # a reused DistanceResult keeps a negative min_distance from an earlier
            # penetrating query (coal 3.0.3): clear it every time
            res.clear()
            d = fn(cap_tf[s], part_tf[part_of_row[row]], req, res)
            d_list.append(d)
            p2_list.append(res.getNearestPoint2())
            if d < contact[s]:
                close.append((len(d_list) - 1, res.getNearestPoint1(), res.normal))
        dist_rows = np.array(d_list)
        p2 = np.array(p2_list).reshape(-1, 3)
        seg = layout.row_seg[rows]
        rr = r[seg]
        ax_pt = _closest_on_segment(p2, a[seg], dvec[seg], _inv_l2(length[seg]))
        v = ax_pt - p2
        vn = np.sqrt(_einsum('ij,ij->i', v, v))
        n_ours = v / np.maximum(vn, 1e-300)[:, None]
        if close:
            idx = np.array([c[0] for c in close])
            # coal: p2 - p1 = d n, n from capsule (o1) to obstacle (o2); ours points to the
            # robot, and the axis point is p1 + r n_ours
            n_c = -np.array([c[2] for c in close]).reshape(-1, 3)
            n_ours[idx] = n_c
            ax_pt[idx] = np.array([c[1] for c in close]).reshape(-1, 3) + rr[idx, None] * n_c
        d_axis[rows] = dist_rows + rr
        p_rob[rows] = ax_pt
        p_obs[rows] = p2
        normal[rows] = n_ours
        dist = d_axis - r[layout.row_seg]
        conv = evaluated.copy()
        pen = np.zeros(len(dist), dtype=bool)
        pen[rows] = dist_rows + rr < 0.0
        dist, (p_rob, p_obs, normal, conv, evaluated, pen) = _reduce(
            layout, dist, (p_rob, p_obs, normal, conv, evaluated, pen))
        vel = _point_velocity(obstacles, layout.out_obs, p_obs)
        return PairDistances(dist, p_rob, p_obs, normal, layout.out_seg, layout.out_obs,
                             conv, evaluated, pen, vel)


def _inv_l2(length: np.ndarray) -> np.ndarray:
    l2 = length * length
    ok = l2 > 1e-18
    return np.where(ok, 1.0 / np.where(ok, l2, 1.0), 0.0)


def _defaults(layout: _Layout, geo: _Geometry, a: np.ndarray, b: np.ndarray, r: np.ndarray,
              rho_max_m: float) -> tuple[np.ndarray, ...]:
    """Initial per-row outputs: broad-phase bounds (or, without broad phase, placeholders).

    Returns:
        (d_axis, p_rob, p_obs, normal, evaluated mask or None when every row is evaluated).
    """
    n_rows = layout.n_seg * layout.n_parts
    if math.isinf(rho_max_m):
        return (np.zeros(n_rows), np.zeros((n_rows, 3)), np.zeros((n_rows, 3)),
                np.tile(_EZ, (n_rows, 1)), None)
    bound, near, bdir = _broad_phase(layout, geo, a, b, r)
    d_axis = bound + r[layout.row_seg]
    return d_axis, near, near - bdir * d_axis[:, None], bdir, bound <= rho_max_m


def _rotations_z_to(d: np.ndarray, length: np.ndarray) -> np.ndarray:
    """(S, 3, 3) C-contiguous rotations taking +z to d / |d| (identity for zero length).

    The shortest arc, ``R = I + [v]x + [v]x^2 / (1 + c)`` with ``v = z x u``, ``c = u_z``
    (u = d / |d|); ``diag(1, -1, -1)`` when u is close to -z.
    """
    zero = length <= 1e-12
    u = d / np.where(zero, 1.0, length)[:, None]
    u[zero] = _EZ
    flip = u[:, 2] < -1.0 + 1e-9
    u[flip] = _EZ
    ux, uy, uz = u.T
    k = 1.0 / (1.0 + uz)
    kx = ux * k
    rot = np.empty((d.shape[0], 9))
    rot[:, 0] = 1.0 - ux * kx
    rot[:, 1] = -uy * kx
    rot[:, 2] = ux
    rot[:, 3] = rot[:, 1]
    rot[:, 4] = 1.0 - uy * uy * k
    rot[:, 5] = uy
    rot[:, 6] = -ux
    rot[:, 7] = -uy
    rot[:, 8] = uz
    rot = rot.reshape(-1, 3, 3)
    if flip.any():
        rot[flip] = np.diag([1.0, -1.0, -1.0])
    return rot


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross product of (N, 3) arrays (np.cross has a large per-call overhead)."""
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[:, 0] = a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1]
    out[:, 1] = a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2]
    out[:, 2] = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    return out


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
