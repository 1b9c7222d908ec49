"""The thesis distance estimator: steepest descent on the obstacle surface (ch. 4.2-4.4).

The discretised steepest descent (4.15)
---------------------------------------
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
velocities) is one call of the C++ estimator (``_sd_estimator.cpp``, the shapes in
``sd_shapes.hpp``; named structs per part and pair, the thesis equations cited where they
are computed); its parts are
described once per obstacle set (:mod:`.sd_layout`, from the layout of
:mod:`.distance_packing`); per tick Python only packs the poses and velocities and wraps
the output. The tests check it against coal, closed forms and a numpy transcription of the
same equations (``test/sd_reference.py``, which only the tests run).
"""

from __future__ import annotations

import numpy as np

from cell.core.obstacles import HalfSpace
from follower_controller.core import sd_layout as _sdl
from follower_controller.core.distance_packing import (
    Layout, pair_distances, PackedBackend, PackedInputs)
from follower_controller.core.distance_types import DistanceConfig, PairDistances


class _EstimatorLayout(PackedInputs):
    """A layout with its compiled estimator (which holds the warm-start state of every row)."""

    def __init__(self, layout: Layout, cfg: DistanceConfig) -> None:
        super().__init__(layout)
        self.est = _sdl.build_estimator(
            layout.parts, layout.n_seg, layout.n_obs,
            {'h1': cfg.step_normal_m, 'h2': cfg.step_tangent_m,
             'cold_step': cfg.cold_start_step_m, 'cold_iterations': cfg.cold_start_iterations,
             'iterations': cfg.iterations_per_tick, 'tolerance': cfg.tolerance_m,
             'contact': cfg.contact_m})

    def adopt(self, old: _EstimatorLayout) -> None:
        """Keep the warm starts of the rows whose (segment, obstacle id, part) and shape stay."""
        old_layout, layout = old.layout, self.layout
        n_old = old_layout.n_seg * old_layout.n_parts
        old_index = {old_layout.row_key(row): row for row in range(n_old)}
        rows = np.full(layout.n_seg * layout.n_parts, -1, dtype=np.int64)
        for row in range(rows.size):
            hit = old_index.get(layout.row_key(row))
            if hit is None:
                continue
            part = layout.parts[int(layout.row_part[row])]
            if isinstance(part.shape, HalfSpace) or (
                    old_layout.parts[int(old_layout.row_part[hit])].shape != part.shape):
                continue
            rows[row] = hit
        self.est.adopt(old.est, rows.tolist())


class SteepestDescentDistance(PackedBackend):
    """The thesis estimator (4.15), warm-started per (segment, obstacle id, part).

    Each tick is one call of the C++ estimator (``_sd_estimator``).
    """

    def __init__(self, config: DistanceConfig | None = None) -> None:
        """Create an estimator with no pairs yet."""
        super().__init__(config or DistanceConfig())

    @property
    def last_penetration_checks(self) -> int:
        """Pairs checked for penetration in the last update."""
        return 0 if self._kl is None else self._kl.est.last_penetration_checks  # type: ignore

    @property
    def last_cold_starts(self) -> int:
        """Pairs cold-started in the last update."""
        return 0 if self._kl is None else self._kl.est.last_cold_starts  # type: ignore

    @property
    def last_restarts(self) -> int:
        """Far-side pairs restarted in the last update."""
        return 0 if self._kl is None else self._kl.est.last_restarts  # type: ignore

    def _pack(self, layout: Layout, old: PackedInputs | None) -> _EstimatorLayout:
        new = _EstimatorLayout(layout, self.config)
        if isinstance(old, _EstimatorLayout):
            new.adopt(old)
        return new

    def _tick_all(self, kl: _EstimatorLayout, a: np.ndarray, b: np.ndarray, r: np.ndarray,
                  rho_arr: np.ndarray, rho: object) -> PairDistances:
        """One `Estimator.update` over every pair."""
        out = np.empty((kl.n_pairs, _sdl.OUT_COLS))
        flags = np.empty((kl.n_pairs, 3), dtype=bool)
        err = kl.est.update(a, b, r, kl.obuf, rho_arr, kl.rho_mode, kl.use_twist, out, flags)
        if err:
            self._raise(err, rho)
        return pair_distances(kl, out, flags)

    def _tick_near(self, kl: _EstimatorLayout, a: np.ndarray, b: np.ndarray, r: np.ndarray,
                   rho_arr: np.ndarray, range_m: object,
                   buffers: tuple[np.ndarray, np.ndarray] | None = None
                   ) -> tuple[np.ndarray, np.ndarray, float]:
        """One `Estimator.near` on packed inputs: the (rows, index, min distance).

        As `tick_packed` returns them, in ``buffers``, else in new arrays.
        """
        n = kl.n_pairs
        if buffers is None:
            out, iout = np.empty((n, _sdl.OUT_COLS)), np.empty((n, 2), dtype=np.int64)
        else:
            out, iout = buffers
        est = kl.est
        min_d = est.near(a, b, r, kl.obuf, rho_arr, kl.rho_mode, kl.use_twist, out, iout)
        if min_d != min_d:
            self._raise(est.last_error, range_m)
        k = est.last_count
        return out[:k], iout[:k], min_d
