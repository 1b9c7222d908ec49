"""A plain numpy transcription of the steepest-descent distance estimator (thesis 4.12-4.17).

A test oracle of the C++ estimator (``follower_controller/core/_sd_estimator.cpp``, compared
with tolerances in ``test_sd_kernel.py``): the same equations, written with numpy arrays
over the pair rows of each shape family, with the same warm-start state, cold starts,
penetration checks, far-side restarts and broad phase (the estimator's description is the
docstring of ``follower_controller.core.sd_distance``). Only the tests run it. Also the
shared numpy pieces of ``coal_reference.py`` (the part placements, the closed-form half-
spaces, the bounding-sphere broad phase, the min over parts).
"""

from __future__ import annotations

import math
from typing import NamedTuple, Sequence

import numpy as np

from cell.core.obstacles import HalfSpace, Shape, Superellipsoid
from follower_controller.core.distance import (
    _near_empty, DistanceConfig, DistanceInputError, NearPairs, PairDistances,
    PosedObstacle)
from follower_controller.core.distance_packing import check_segments, empty_pairs, Layout
from follower_controller.core.distance_types import _range_message
from follower_controller.core.sd_layout import (
    ACCEL_COS, ACCEL_MAX, ACCEL_MIN_M, KAPPA_MAX_PER_M, KINK_COS, TRUST_MIN_RATIO,
    WRONG_SIDE_M)
from follower_controller.core.shapes import (
    GenericBatch, ImplicitValue, QuadricBatch, SuperellipsoidBatch, is_quadric)

try:  # the C einsum without the Python dispatcher
    from numpy._core._multiarray_umath import c_einsum as _einsum
except ImportError:  # pragma: no cover - other numpy versions
    _einsum = np.einsum
_clip = np.clip
_EZ = np.array([0.0, 0.0, 1.0])
_LEVI_CIVITA = np.zeros((3, 3, 3))  # (a x b)_i = eps_ijk a_j b_k
_LEVI_CIVITA[0, 1, 2] = _LEVI_CIVITA[1, 2, 0] = _LEVI_CIVITA[2, 0, 1] = 1.0
_LEVI_CIVITA[0, 2, 1] = _LEVI_CIVITA[2, 1, 0] = _LEVI_CIVITA[1, 0, 2] = -1.0


def _kind(shape: Shape) -> str:
    if isinstance(shape, HalfSpace):
        return 'half'
    if is_quadric(shape):
        return 'quad'
    if isinstance(shape, Superellipsoid):
        return 'super'
    return 'generic'


class RefLayout(Layout):
    """A `Layout` with the rows grouped by shape family and the batches of :mod:`shapes`."""

    def __init__(self, n_seg: int, obstacles: Sequence[PosedObstacle]) -> None:
        super().__init__(n_seg, obstacles)
        parts, k = self.parts, self.n_parts
        self.simple = self.n_parts == self.n_obs  # one part per obstacle, same order
        self.composed = [i for i, p in enumerate(parts) if p.local_pose is not None]
        self.composed_pose = (np.stack([parts[i].local_pose for i in self.composed])
                              if self.composed else np.zeros((0, 4, 4)))
        self.has_centre_offset = bool(np.any(self.centre_local != 0.0))
        self.groups: dict[str, np.ndarray] = {}
        kinds = np.array([_kind(p.shape) for p in parts])
        for name in ('half', 'quad', 'super', 'generic'):
            sel = np.flatnonzero(kinds[self.row_part] == name) if k else np.zeros(0, int)
            if sel.size:
                self.groups[name] = sel
        self.group_index = {name: np.arange(len(rows)) for name, rows in self.groups.items()}
        self.batches: dict[str, object] = {}
        for name, rows in self.groups.items():
            shapes = [parts[int(self.row_part[r])].shape for r in rows]
            if name == 'quad':
                self.batches[name] = QuadricBatch(shapes)
            elif name == 'super':
                self.batches[name] = SuperellipsoidBatch(shapes)  # type: ignore[arg-type]
            elif name == 'generic':
                self.batches[name] = GenericBatch(shapes)
        self.row_out = self.row_seg * self.n_obs + self.part_obs[self.row_part]


class _Geometry(NamedTuple):
    rot: np.ndarray  # (K, 3, 3) world <- part
    pos: np.ndarray  # (K, 3)
    centre: np.ndarray  # (K, 3) world bounding-sphere centres


def _part_geometry(layout: RefLayout, obstacles: Sequence[PosedObstacle],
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


def _broad_phase(layout: RefLayout, geo: _Geometry, a: np.ndarray, b: np.ndarray,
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


def _halfspace_rows(rows: np.ndarray, layout: RefLayout, geo: _Geometry, a: np.ndarray,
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


def _reduce(layout: RefLayout, dist: np.ndarray, arrays: Sequence[np.ndarray]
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


def _inv_l2(length: np.ndarray) -> np.ndarray:
    l2 = length * length
    ok = l2 > 1e-18
    return np.where(ok, 1.0 / np.where(ok, l2, 1.0), 0.0)


def _row_range(layout: RefLayout, rho_max_m: float | np.ndarray) -> float | np.ndarray | None:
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


def _defaults(layout: RefLayout, geo: _Geometry, a: np.ndarray, b: np.ndarray, r: np.ndarray,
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


class NumpySteepestDescent:
    """The estimator of ``SteepestDescentDistance`` in numpy.

    update, near, reset and the counters, with the same errors.
    """

    def __init__(self, config: DistanceConfig | None = None) -> None:
        self.config = config or DistanceConfig()
        self._layout: RefLayout | None = None
        self._state: dict[str, _DescentState] = {}
        self.last_penetration_checks = 0
        self.last_cold_starts = 0
        self.last_restarts = 0
        self._take_cache: dict[str, tuple[bytes, object]] = {}

    def reset(self) -> None:
        """Forget all warm starts."""
        self._layout = None
        self._state = {}

    def update(self, seg_a, seg_b, radius, obstacles, *, rho_max_m=None) -> PairDistances:
        rho = self.config.rho_max_m if rho_max_m is None else rho_max_m
        return self._update(seg_a, seg_b, radius, obstacles, rho, velocities=True)

    def near(self, seg_a, seg_b, radius, obstacles, range_m, *, velocities=True) -> NearPairs:
        return self._ref_near(seg_a, seg_b, radius, obstacles, range_m, velocities=velocities)

    def _relayout(self, n_seg: int, obstacles: Sequence[PosedObstacle]) -> RefLayout:
        old_layout, old_state = self._layout, self._state
        layout = RefLayout(n_seg, obstacles)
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
        a, b, r = check_segments(seg_a, seg_b, radius)
        if not obstacles:
            return empty_pairs(a.shape[0], 0)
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

    def _update_group(self, name: str, sel: np.ndarray, rows: np.ndarray, layout: RefLayout,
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
