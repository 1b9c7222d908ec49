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
Where each part lives:

* :mod:`.distance_types`: :class:`DistanceConfig`, :class:`PosedObstacle`, the results
  (:class:`PairDistances`, :class:`NearPairs`, the ``NEAR_*`` columns) and the errors;
* :mod:`.distance_packing`: the convex parts and pair rows of an obstacle list, the packed
  per-tick inputs, and the interface both backends share;
* :mod:`.sd_distance`: :class:`SteepestDescentDistance`, the thesis estimator (4.15), one
  C++ call per tick (``_sd_estimator``);
* :mod:`.coal_distance`: :class:`CoalDistance`, exact (coal's GJK/EPA), one C++ call per
  tick (``_coal_pairs``).
"""

from __future__ import annotations

from follower_controller.core.coal_distance import capsule_placement, CoalDistance
from follower_controller.core.distance_types import (  # noqa: F401 (the module's interface)
    _near_empty, _near_packed, BACKENDS, DistanceConfig, DistanceConfigError, DistanceError,
    DistanceInputError, NEAR_COLS, NEAR_D, NEAR_NORMAL, NEAR_P_OBSTACLE, NEAR_P_ROBOT,
    NEAR_VELOCITY, NearPairs, PairDistances, PosedObstacle)
from follower_controller.core.sd_distance import SteepestDescentDistance

__all__ = [
    'BACKENDS', 'capsule_placement', 'CoalDistance', 'DistanceBackend', 'DistanceConfig',
    'DistanceConfigError', 'DistanceError', 'DistanceInputError', 'make_distance_backend',
    'NEAR_COLS', 'NEAR_D', 'NEAR_NORMAL', 'NEAR_P_OBSTACLE', 'NEAR_P_ROBOT', 'NEAR_VELOCITY',
    'NearPairs', 'PairDistances', 'PosedObstacle', 'SteepestDescentDistance']

DistanceBackend = SteepestDescentDistance | CoalDistance


def make_distance_backend(config: DistanceConfig | None = None) -> DistanceBackend:
    """The backend named by ``config.distance_backend``."""
    cfg = config or DistanceConfig()
    if cfg.distance_backend == 'coal':
        return CoalDistance(cfg)
    return SteepestDescentDistance(cfg)
