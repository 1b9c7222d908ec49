"""The types of the distance interface: settings, posed obstacles, results, errors.

Both backends (:mod:`.sd_distance`, :mod:`.coal_distance`) take the robot capsules as
segments ``seg_a``, ``seg_b`` (S, 3) with radii ``radius`` (S,) in the world frame, and a list
of :class:`PosedObstacle`; ``update`` returns :class:`PairDistances` over every
(segment, obstacle) pair, ``near`` only the pairs within range (:class:`NearPairs`), and
``tick_packed`` the same rows packed in one array (the ``NEAR_*`` columns).
"""

from __future__ import annotations

from dataclasses import dataclass
import math
from typing import NamedTuple

import numpy as np

from cell.core.obstacles import Shape
from follower_controller.core import sd_layout as _sdl

BACKENDS = ('steepest_descent', 'coal')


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


class NearPairs(NamedTuple):
    """The pairs within their obstacle's influence distance (``near`` of either backend).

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


# `tick_packed` columns (the kernels' output rows): distance, point_robot, point_obstacle,
# normal, point_obstacle_velocity
NEAR_D, NEAR_P_ROBOT, NEAR_P_OBSTACLE, NEAR_NORMAL, NEAR_VELOCITY = (
    _sdl.OUT_D, _sdl.OUT_P_ROBOT, _sdl.OUT_P_OBSTACLE, _sdl.OUT_NORMAL, _sdl.OUT_VELOCITY)
NEAR_COLS = _sdl.OUT_COLS


def _near_pairs(rows: np.ndarray, index: np.ndarray, min_d: float) -> NearPairs:
    """`NearPairs` (views) of `tick_packed` arrays."""
    return NearPairs(rows[:, NEAR_D], rows[:, NEAR_P_ROBOT:NEAR_P_ROBOT + 3],
                     rows[:, NEAR_P_OBSTACLE:NEAR_P_OBSTACLE + 3],
                     rows[:, NEAR_NORMAL:NEAR_NORMAL + 3], index[:, 0], index[:, 1],
                     rows[:, NEAR_VELOCITY:NEAR_VELOCITY + 3], min_d)


def _near_packed(res: NearPairs) -> tuple[np.ndarray, np.ndarray, float]:
    """`tick_packed` arrays of `NearPairs` (of any backend)."""
    rows = np.empty((len(res.distance), NEAR_COLS))
    rows[:, NEAR_D] = res.distance
    rows[:, NEAR_P_ROBOT:NEAR_P_ROBOT + 3] = res.point_robot
    rows[:, NEAR_P_OBSTACLE:NEAR_P_OBSTACLE + 3] = res.point_obstacle
    rows[:, NEAR_NORMAL:NEAR_NORMAL + 3] = res.normal
    rows[:, NEAR_VELOCITY:NEAR_VELOCITY + 3] = res.point_obstacle_velocity
    index = np.empty((rows.shape[0], 2), dtype=np.int64)
    index[:, 0], index[:, 1] = res.seg_index, res.obs_index
    return rows, index, float(res.min_distance_m)


def _range_message(n_obs: int, rho: object) -> str:
    return (f'the range (rho_max_m of update, range_m of near) must be one number or one per '
            f'obstacle ({n_obs}), got {rho!r}')
