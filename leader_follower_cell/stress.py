"""`cell stress`: a seeded stress suite of generated scenarios nobody tuned for.

Each seed is one scenario drawn by `generate_scenario(seed)` from a numpy Generator seeded
with the seed: a leader path over the shared workspace (every path type of
`leader_sim.core.paths` but teleop), the follower on either elbow branch, the leader on
either of its own, one to four obstacles (sphere, box, cylinder, capsule = a union of a
cylinder and two spheres, composite = a box-sphere union or a sphere-box intersection),
static or moving (linear back and forth, circular, cable swing; not `falling`, which
passes 0.6 m/s after 61 ms) at surface speeds up to MAX_OBSTACLE_SPEED_MPS, aimed at where
the follower's arm will be along the path, a subset of the room's walls, a camera with
latency up to MAX_LATENCY_S, dropouts up to MAX_DROPOUT and position noise up to
MAX_NOISE_M, full-body avoidance of obstacles, of the leader arm and of itself.
Each seed runs the offline closed loop (`leader_follower_cell.simulate.simulate`, the machinery of
`cell simulate`, on the scenario's YAML) and is judged from its metrics. The seeds run through a
standard `concurrent.futures.Executor`: a `ProcessPoolExecutor` here (`--jobs`), or, for a
sweep that outgrows one machine, the executor of a Dask cluster
(`distributed.Client(address).get_executor()`, `--dask ADDRESS`): no scheduler of ours.

Avoidability (decided before the run, from the scenario and the robots' real shapes, the
KR 16-2 collision meshes, by `classify`; the rule is printed with every sweep). A seed is
avoidable when each of its obstacles and the leader arm is:

- slow enough: its largest surface speed over the run (|v| + |w| r, r the distance from
  its frame origin to the far side of its bounding sphere, sampled every
  `AvoidabilityRules.sample_dt_s`) is at most `speed_fraction` (0.5) of the speed the
  follower's tool can reach from its joint speed limits at its initial configuration (the
  smallest over the three axes of the box-limited minimum-norm joint speed: 1.2-2 m/s for
  the KR16 at the cell's poses, so the bound is 0.6-1 m/s; the fraction leaves room for the
  accelerations, torques and braking distance that the joint speed limits ignore); for the
  leader arm the speed is its path's tool speed;
- not started against the robot: at t = 0 it is at least `start_margin_m` (100 mm) from
  the follower's meshes at the initial configuration;
- never on the part of the robot that cannot move away: it stays at least
  `column_margin_m` (50 mm) from the follower's fixed column (base_link and link_1 swept
  about A1: a vertical cylinder around A1);
- not reached into by the leader: the leader's meshes, at the inverse kinematics of its
  path (the leader tracks its path to millimetres), stay at least `leader_margin_m` (50 mm)
  from it (the room's half-spaces are exempt: the leader may reach across the follower's
  front limit by design);

and the follower's reference (the leader's path with the cell's offset) is within its reach
(`_reference_check`): its IK on the follower's elbow branch is a continuous joint path at up
to `reference_speed_fraction` (0.9) of the joint speed limits, `reference_limit_margin_rad`
(0.05 rad) inside the joint limits. A follower whose reference leaves its reach is held at
its joint limits, where it has lost the joints an escape needs (stress seeds 33 and 44: the
elbow-down IK of the path jumps A1 by ~3 rad within a sample).

Unavoidable seeds still run and are reported: for them the goal is no divergence. The rule
looks at each obstacle alone: an arm squeezed between an obstacle and a wall, or an obstacle
the camera keeps losing, still counts as avoidable (the sweep is there to find such cases).

Judgement (`judge`): an avoidable seed fails on any mesh collision (collision episodes >
0); every seed, avoidable or not, fails on divergence: peak joint speed ratio (joint speed /
limit) above `DivergenceRules.max_speed_ratio` (1.2), a jump of the orientation error above
`max_orientation_jump_rad` (0.5 rad) within 0.1 s (the controller's own angular velocity
error saturates at 4 rad/s, so a larger jump is a flip, not tracking), or a NaN; a seed whose
run raises fails too. The exit code is 1 when any seed fails. Each failing seed is printed
with the one command that reruns it (`cell stress --seed K --duration D`; add
`--write-scenario FILE` to get the scenario for `cell simulate --scenario FILE`).

Metrics are read by name with getattr (`CONSUMED`): a name the Metrics of this checkout do
not have prints as n/a and is not judged (the NaN check uses the ones present).
"""

from __future__ import annotations

from concurrent.futures import as_completed, Executor
import contextlib
import csv
from dataclasses import asdict, dataclass
import functools
import io
import json
import math
import os
from pathlib import Path
import sys
import tempfile
import time
import traceback
from typing import Any, Callable, Iterator, Mapping, NamedTuple, Sequence

import numpy as np
import yaml

# -- the generator's ranges -----------------------------------------------------------------------

MAX_OBSTACLE_SPEED_MPS = 0.6  # surface speed of a moving obstacle [m/s]
MAX_LATENCY_S = 0.06  # camera latency, jitter included [s]
MAX_DROPOUT = 0.15  # probability that an obstacle is missing from a frame [-]
MAX_NOISE_M = 0.002  # camera position noise (standard deviation per axis) [m]
MAX_LEADER_SPEED_MPS = 0.6  # the leader path's tool speed [m/s]
# The shared workspace the leader's tool moves in (world, [m]): from its own side to the
# follower's front limit and beyond (x), across (y), from low to above the shoulders (z).
LEADER_BOX_M = ((0.6, 1.25), (-0.5, 0.5), (0.6, 1.6))
# Where the obstacles' anchors may lie (world, [m]): the follower's side of the cell.
OBSTACLE_BOX_M = ((1.1, 3.3), (-0.8, 0.8), (0.05, 2.3))
PATH_KINDS = ('figure_eight', 'line', 'corner', 'smooth_random', 'sweep', 'hold')
PATH_WEIGHTS = (0.22, 0.16, 0.12, 0.22, 0.22, 0.06)
SHAPE_KINDS = ('sphere', 'box', 'cylinder', 'capsule', 'composite')
MOTION_KINDS = ('static', 'linear', 'circular', 'cable_swing')
MOTION_WEIGHTS = (0.2, 0.35, 0.3, 0.15)
# The room's half-spaces (ids 1-5, as the repo's scenarios): name -> (position, rpy).
_HALF_PI = math.pi / 2
ROOM = {
    'floor': (1, (1.6, 0.0, 0.0), (0.0, 0.0, 0.0)),
    'front_limit': (2, (1.2, 0.0, 0.8), (0.0, _HALF_PI, 0.0)),
    'back_wall': (3, (3.4, 0.0, 0.8), (0.0, -_HALF_PI, 0.0)),
    'left_wall': (4, (1.6, -0.85, 0.8), (-_HALF_PI, 0.0, 0.0)),
    'right_wall': (5, (1.6, 0.85, 0.8), (_HALF_PI, 0.0, 0.0)),
}
_FEASIBILITY_DT_S = 0.2  # the generator's reach checks along the path [s]
_MAX_ATTEMPTS = 60

# -- what is read from the metrics (getattr, by name) ---------------------------------------------

CONSUMED = ('min_clearance_m', 'min_capsule_clearance_m', 'collisions', 'collision_episodes',
            'saturated_fraction', 'min_joint_limit_margin_rad', 'peak_joint_speed_ratio',
            'max_orientation_jump_rad', 'peak_joint_accel_radps2', 'overspeed_steps',
            'nan_count')
# The distribution printed over the seeds: (label, metric, scale, unit).
DISTRIBUTION = (
    ('min mesh clearance', 'min_clearance_m', 1e3, 'mm'),
    ('collision episodes', 'collision_episodes', 1.0, ''),
    ('time saturated', 'saturated_fraction', 100.0, '%'),
    ('joint-limit margin', 'min_joint_limit_margin_rad', 180.0 / math.pi, 'deg'),
    ('peak joint speed ratio', 'peak_joint_speed_ratio', 1.0, ''),
    ('orientation jump in 0.1 s', 'max_orientation_jump_rad', 1.0, 'rad'),
)
# The metrics a NaN in which is a divergence (the others may be NaN by definition, e.g. the
# projected error in contact of a run without contact).
NAN_CHECKED = CONSUMED + ('rms_position_error_m', 'max_position_error_m',
                          'rms_orientation_error_rad', 'max_orientation_error_rad')
# Metrics that are wall-clock measurements (differ between two runs of one seed).
TIMING_METRICS = ('solve_time_p50_s', 'solve_time_p99_s', 'latency_p50_s', 'latency_p99_s',
                  'latency_max_s', 'missed_cycles')


class StressError(ValueError):
    """A stress setting is malformed (the message names it)."""


@dataclass(frozen=True)
class AvoidabilityRules:
    """When a generated obstacle counts as avoidable (module docstring).

    Attributes:
        speed_fraction: the largest obstacle speed, as a fraction of the follower tool's
            speed from its joint speed limits [-].
        start_margin_m: least distance at t = 0 from the follower's meshes [m].
        column_margin_m: least distance ever from the follower's fixed column [m].
        leader_margin_m: least distance ever from the leader's meshes [m].
        sample_dt_s: time step of the checks over the run [s].
        reference_speed_fraction: the follower's reference must be followable in joint
            space at this fraction of its joint speed limits (between samples) [-].
        reference_limit_margin_rad: ... and stay this far inside its joint limits [rad].
    """

    speed_fraction: float = 0.5
    start_margin_m: float = 0.10
    column_margin_m: float = 0.05
    leader_margin_m: float = 0.05
    sample_dt_s: float = 0.05
    reference_speed_fraction: float = 0.9
    reference_limit_margin_rad: float = 0.05

    def __post_init__(self) -> None:
        """Validate: finite numbers, a positive fraction and time step."""
        for name in ('speed_fraction', 'start_margin_m', 'column_margin_m', 'leader_margin_m',
                     'sample_dt_s', 'reference_speed_fraction', 'reference_limit_margin_rad'):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or not math.isfinite(v):
                raise StressError(f'AvoidabilityRules.{name} must be a finite number, got {v!r}')
        if self.speed_fraction <= 0.0:
            raise StressError(f'AvoidabilityRules.speed_fraction must be > 0, got '
                              f'{self.speed_fraction}')
        if self.sample_dt_s <= 0.0:
            raise StressError(f'AvoidabilityRules.sample_dt_s must be > 0, got '
                              f'{self.sample_dt_s}')

    def describe(self) -> str:
        """The rule in one paragraph, with its numbers."""
        return (f'avoidable = every obstacle and the leader arm: surface speed <= '
                f'{self.speed_fraction:g} x the follower tool speed from its joint speed '
                f'limits at q0; at t = 0 >= {1e3 * self.start_margin_m:.0f} mm from the '
                f"follower's meshes; always >= {1e3 * self.column_margin_m:.0f} mm from its "
                f'fixed column (base_link + link_1 about A1); always >= '
                f"{1e3 * self.leader_margin_m:.0f} mm from the leader's meshes (walls exempt); "
                f"and the follower's reference is within its reach: a continuous joint path "
                f'on its elbow branch at <= {self.reference_speed_fraction:g} x its joint '
                f'speed limits, >= {self.reference_limit_margin_rad:g} rad inside its joint '
                f'limits. Avoidable seeds must have 0 mesh collision episodes.')


@dataclass(frozen=True)
class DivergenceRules:
    """When a run counts as diverged, avoidable or not (module docstring).

    Attributes:
        max_speed_ratio: largest allowed peak joint speed / joint speed limit [-].
        max_orientation_jump_rad: largest allowed orientation-error change within 0.1 s [rad].
    """

    max_speed_ratio: float = 1.2
    max_orientation_jump_rad: float = 0.5

    def __post_init__(self) -> None:
        """Validate: positive finite numbers."""
        for name in ('max_speed_ratio', 'max_orientation_jump_rad'):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or not (math.isfinite(v) and v > 0.0):
                raise StressError(f'DivergenceRules.{name} must be a number > 0, got {v!r}')

    def describe(self) -> str:
        """The criteria in one line, with their numbers."""
        return (f'diverged = peak joint speed ratio > {self.max_speed_ratio:g}, or an '
                f'orientation-error jump > {self.max_orientation_jump_rad:g} rad within 0.1 s, '
                f'or a NaN, or the run raised')


class ObstacleCheck(NamedTuple):
    """One obstacle's (or the leader arm's) avoidability.

    Attributes:
        id: obstacle id (-1: the leader arm).
        name: obstacle name.
        max_speed_mps: largest surface speed over the run [m/s].
        start_clearance_m: distance at t = 0 from the follower's meshes [m].
        column_clearance_m: least distance from the follower's fixed column [m].
        leader_clearance_m: least distance from the leader's meshes [m] (inf: not checked).
        reasons: why it is unavoidable (empty: avoidable).
    """

    id: int
    name: str
    max_speed_mps: float
    start_clearance_m: float
    column_clearance_m: float
    leader_clearance_m: float
    reasons: tuple[str, ...]


class Avoidability(NamedTuple):
    """A scenario's classification (`classify`).

    Attributes:
        avoidable: every check passed.
        follower_speed_mps: the follower tool's speed from its joint speed limits at q0 [m/s].
        speed_limit_mps: the avoidable speed bound (speed_fraction x that) [m/s].
        checks: per obstacle, then the leader arm.
    """

    avoidable: bool
    follower_speed_mps: float
    speed_limit_mps: float
    checks: tuple[ObstacleCheck, ...]

    @property
    def reasons(self) -> tuple[str, ...]:
        """Every reason of every unavoidable item, prefixed with its name."""
        return tuple(f'{c.name}: {r}' for c in self.checks for r in c.reasons)


class Verdict(NamedTuple):
    """The judgement of one seed (`judge`): failed = collided on an avoidable seed or diverged."""

    failed: bool
    collided: bool
    diverged: bool
    reasons: tuple[str, ...]


class SeedTask(NamedTuple):
    """What one worker runs.

    Attributes:
        seed: the generator's seed.
        duration_s: simulated time [s].
        avoidability: the rules of `classify`.
        divergence: the rules of `judge`.
        spec: a scenario dict to run instead of the generated one (None: generate).
        output: what drives the follower, 'effort' or 'position' (`simulate`'s output).
    """

    seed: int
    duration_s: float
    avoidability: AvoidabilityRules = AvoidabilityRules()
    divergence: DivergenceRules = DivergenceRules()
    spec: dict[str, Any] | None = None
    output: str = 'effort'


class SeedResult(NamedTuple):
    """One seed's outcome (plain data: it crosses process and machine boundaries).

    Attributes:
        seed: the seed.
        duration_s: simulated time [s].
        summary: what was generated (`scenario_summary`).
        avoidable: the classification (None if the scenario could not be classified).
        avoidability: its reasons (`Avoidability.reasons`).
        metrics: every metric of the run by name (CONSUMED ones None when absent).
        verdict: the judgement.
        error: the run's exception (its last traceback line), or ''.
        wall_s: wall time of the seed, generation to metrics [s].
        spec: the scenario dict that ran.
        output: what drove the follower ('effort' or 'position').
    """

    seed: int
    duration_s: float
    summary: dict[str, Any]
    avoidable: bool | None
    avoidability: tuple[str, ...]
    metrics: dict[str, Any]
    verdict: Verdict
    error: str
    wall_s: float
    spec: dict[str, Any]
    output: str = 'effort'


# -- the cell's geometry (cached per process) -----------------------------------------------------

class _Body(NamedTuple):
    frame_id: int
    placement: np.ndarray  # 4x4 pose of the geometry in the link frame
    geometry: Any  # coal geometry
    centre_local: np.ndarray  # (3,) mean of the shape's points in the link frame


class _Arm:
    """A robot with its real shape (the URDF's collision meshes) as coal bodies."""

    def __init__(self, placement: Any) -> None:
        import pinocchio as pin

        from cell.core.robot import load_robot
        from cell.core.robot_shape import load_robot_shape

        self.robot = load_robot(placement)
        self.shapes = load_robot_shape(placement.urdf)
        model = self.robot.model
        self._data = model.createData()
        self._pin = pin
        self.bodies = [_Body(model.getFrameId(s.link), np.asarray(s.placement, float),
                             s.geometry, np.asarray(s.points, float).mean(axis=0))
                       for s in self.shapes]

    def body_poses(self, q: np.ndarray) -> list[np.ndarray]:
        """World poses (4x4) of the bodies' geometries at q."""
        model, data = self.robot.model, self._data
        self._pin.framesForwardKinematics(model, data, np.asarray(q, float))
        return [data.oMf[b.frame_id].homogeneous @ b.placement for b in self.bodies]

    def body_centres(self, q: np.ndarray) -> list[np.ndarray]:
        """World positions of the bodies' point centroids at q [m]."""
        model, data = self.robot.model, self._data
        self._pin.framesForwardKinematics(model, data, np.asarray(q, float))
        return [data.oMf[b.frame_id].homogeneous[:3, :3] @ b.centre_local
                + data.oMf[b.frame_id].translation for b in self.bodies]

    def tool_speed_mps(self, q: np.ndarray) -> float:
        """Tool (ee frame) speed reachable within the joint speed limits at q [m/s].

        The smallest over the world axes of the box-limited minimum-norm joint speed:
        u -> 1 / max_i |(J_v^+ u)_i| / qdot_max_i.
        """
        J = self.robot.frame_jacobian(np.asarray(q, float))[:3]
        vmax = self.robot.limits.velocity
        Jp = np.linalg.pinv(J)
        return float(min(1.0 / np.max(np.abs(Jp @ u) / vmax) for u in np.eye(3)))


class _Geometry:
    """The cell: both arms, the sync offset, the follower's fixed column."""

    def __init__(self) -> None:
        import coal

        from cell.core.cell_config import load_cell_config

        self.cell = load_cell_config()
        self.follower = _Arm(self.cell.follower)
        self.leader = _Arm(self.cell.leader)
        # the fixed column: base_link and link_1 (which only turns about A1, the base z axis)
        robot = self.follower.robot
        base_inv = np.linalg.inv(robot.base_pose)
        q0 = np.zeros(robot.nq)
        pts = []
        for s in self.follower.shapes:
            if s.link in ('base_link', 'link_1'):
                T = base_inv @ robot.frame_pose(q0, s.link)
                p = np.asarray(s.points, float)
                pts.append(p @ T[:3, :3].T + T[:3, 3])
        if not pts:
            raise StressError('the follower URDF has no collision shape on base_link/link_1')
        P = np.vstack(pts)
        self.column_radius_m = float(np.max(np.hypot(P[:, 0], P[:, 1])))
        z0, z1 = float(P[:, 2].min()), float(P[:, 2].max())
        self.column = coal.Cylinder(self.column_radius_m, z1 - z0)
        T = robot.base_pose.copy()
        T[:3, 3] = robot.base_pose[:3, 3] + robot.base_pose[:3, 2] * 0.5 * (z0 + z1)
        self.column_pose = T


@functools.lru_cache(maxsize=1)
def _geometry() -> _Geometry:
    return _Geometry()


def _distance(g1: Any, T1: np.ndarray, g2: Any, T2: np.ndarray) -> float:
    """Signed distance of two coal geometries at world poses T1, T2 [m] (< 0: overlap)."""
    import coal

    from cell.core.coal_geometry import to_transform

    res = coal.DistanceResult()
    return float(coal.distance(g1, to_transform(T1), g2, to_transform(T2),
                               coal.DistanceRequest(), res))


def _obstacle_distance(parts: Sequence[Any], pose: np.ndarray, geometry: Any,
                       T: np.ndarray) -> float:
    """Distance of an obstacle (its convex coal parts at `pose`) to one geometry [m]."""
    return min(_distance(p.geometry, pose @ p.pose, geometry, T) for p in parts)


def _arm_distance(parts: Sequence[Any], pose: np.ndarray, arm: _Arm,
                  body_poses: Sequence[np.ndarray]) -> float:
    return min(_obstacle_distance(parts, pose, b.geometry, T)
               for b, T in zip(arm.bodies, body_poses))


def _clearances(geo: _Geometry, obstacle: Any, follower0: Sequence[np.ndarray],
                times: np.ndarray, leader_poses: Sequence[Sequence[np.ndarray]]
                ) -> tuple[float, float, float]:
    """An obstacle's distances to the robots [m]: (start, column, leader).

    start: at t = 0 to the follower's meshes (at poses follower0); column and leader: the
    least over `times` to the fixed column and to the leader's meshes (inf for a half-space).
    """
    from cell.core.coal_geometry import to_coal_parts
    from cell.core.obstacles import HalfSpace

    parts = to_coal_parts(obstacle.shape)
    half = isinstance(obstacle.shape, HalfSpace)
    start = _arm_distance(parts, obstacle.state(0.0).pose(), geo.follower, follower0)
    column = leader = math.inf
    for t, lp in zip(times, leader_poses):
        P = obstacle.state(float(t)).pose()
        column = min(column, _obstacle_distance(parts, P, geo.column, geo.column_pose))
        if not half:
            leader = min(leader, _arm_distance(parts, P, geo.leader, lp))
    return start, column, leader


# -- the generator --------------------------------------------------------------------------------

def _r(x: float, nd: int = 4) -> float:
    return round(float(x), nd)


def _rv(v: Sequence[float], nd: int = 4) -> list[float]:
    return [_r(x, nd) for x in v]


def _uniform_box(rng: np.random.Generator, box: Sequence[tuple[float, float]],
                 shrink: Sequence[float] = (0.0, 0.0, 0.0)) -> np.ndarray:
    return np.array([rng.uniform(lo + s, hi - s) for (lo, hi), s in zip(box, shrink)])


def _unit(rng: np.random.Generator) -> np.ndarray:
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


def _leader_path(rng: np.random.Generator, kind: str, duration_s: float) -> dict[str, Any]:
    """A leader path dict of the given type inside LEADER_BOX_M (speeds checked later)."""
    tilt = rng.uniform(-0.25, 0.25, size=3)
    rpy = _rv((tilt[0], _HALF_PI + tilt[1], tilt[2]), 6)
    d: dict[str, Any] = {'type': kind}
    if kind == 'hold':
        d['xyz_m'] = _rv(_uniform_box(rng, LEADER_BOX_M))
    elif kind == 'figure_eight':
        amp = np.array([rng.uniform(0.05, 0.35), rng.uniform(0.05, 0.3)])
        e1 = _unit(rng)
        e2 = np.cross(e1, _unit(rng))
        e2 /= np.linalg.norm(e2)
        ext = np.abs(np.outer(amp, [1.0, 1.0, 1.0]) * np.array([e1, e2])).sum(axis=0)
        half = np.array([(hi - lo) / 2 for lo, hi in LEADER_BOX_M])
        d.update(centre_xyz_m=_rv(_uniform_box(rng, LEADER_BOX_M, np.minimum(ext, half - 0.01))),
                 amplitude_m=_rv(amp), period_s=_r(rng.uniform(5.0, 14.0)),
                 axes=[_rv(e1, 6), _rv(e2, 6)])
    elif kind == 'line':
        d.update(start_xyz_m=_rv(_uniform_box(rng, LEADER_BOX_M)),
                 end_xyz_m=_rv(_uniform_box(rng, LEADER_BOX_M)),
                 travel_s=_r(rng.uniform(2.0, 6.0)),
                 mode=str(rng.choice(['once', 'back_and_forth'])))
    elif kind == 'corner':
        start = _uniform_box(rng, LEADER_BOX_M, (0.1, 0.2, 0.2))
        corner = _uniform_box(rng, LEADER_BOX_M)
        d.update(start_xyz_m=_rv(start), corner_xyz_m=_rv(corner),
                 approach_s=_r(rng.uniform(2.0, 5.0)), overshoot_m=_r(rng.uniform(0.0, 0.15)),
                 free_axis=_rv(_unit(rng), 6), free_amplitude_m=_r(rng.uniform(0.0, 0.2)),
                 free_period_s=_r(rng.uniform(3.0, 8.0)))
    elif kind == 'smooth_random':
        half = np.array([rng.uniform(0.05, 0.3) for _ in range(3)])
        d.update(centre_xyz_m=_rv(_uniform_box(rng, LEADER_BOX_M, half)),
                 half_extent_m=_rv(half), components=int(rng.integers(2, 5)),
                 max_frequency_hz=_r(rng.uniform(0.1, 0.3)),
                 rotation_amplitude_rad=_r(rng.uniform(0.0, 0.3)),
                 seed=int(rng.integers(0, 2 ** 31 - 1)))
    else:  # sweep: the leader arm swings about its A1 axis and reaches in and out
        d.update(pivot_xyz_m=[0.0, 0.0, 1.075],
                 start_xyz_m=_rv(_uniform_box(rng, LEADER_BOX_M, (0.1, 0.25, 0.15))),
                 axis=[0.0, 0.0, 1.0], amplitude_rad=_r(rng.uniform(0.15, 0.6)),
                 period_s=_r(rng.uniform(6.0, 14.0)),
                 radial_amplitude_m=_r(rng.uniform(0.0, 0.25)),
                 radial_period_s=_r(rng.uniform(2.5, 7.0)))
    d['rpy_rad'] = rpy
    if kind in ('figure_eight', 'line', 'sweep', 'hold') and rng.random() < 0.5:
        d['wobble'] = [{'axis': _rv(_unit(rng), 6), 'amplitude_rad': _r(rng.uniform(0.05, 0.3)),
                        'period_s': _r(rng.uniform(3.0, 10.0)),
                        'phase_rad': _r(rng.uniform(0.0, 2 * math.pi))}]
    return d


def _follow_path(geo: _Geometry, path_cfg: dict[str, Any], duration_s: float, dt_s: float,
                 leader_elbow: str, follower_elbow: str
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, float] | None:
    """Leader and follower configurations along a path, or None where one is out of reach.

    Returns (times, leader q (n, 6), follower desired q (n, 6), largest tool speed [m/s]).
    """
    from cell.core.initial_pose import initial_configuration, InitialPoseError
    from cell.core.sync_reference import compose_offset
    from cell.core.transforms import pose
    from leader_sim.core.paths import paths_from_config

    path = paths_from_config(path_cfg)
    times = np.arange(0.0, duration_s + 1e-9, dt_s)
    ql, qf = [], []
    prev_l = prev_f = None
    speed = 0.0
    try:
        for t in times:
            st = path.state(float(t))
            speed = max(speed, float(np.linalg.norm(st.linear_velocity)))
            T_l = pose(st.position, st.rotation)
            lq = initial_configuration(geo.leader.robot, T_l, elbow=leader_elbow,
                                       preferred_q=prev_l).q
            des = compose_offset(st, geo.cell.sync_offset)
            fq = initial_configuration(geo.follower.robot, pose(des.position, des.rotation),
                                       elbow=follower_elbow, preferred_q=prev_f).q
            ql.append(lq)
            qf.append(fq)
            prev_l, prev_f = lq, fq
    except InitialPoseError:
        return None
    return times, np.array(ql), np.array(qf), speed


def _shape(rng: np.random.Generator, kind: str) -> dict[str, Any]:
    """An obstacle shape dict of the given kind (capsule: a composite union)."""
    if kind == 'sphere':
        return {'type': 'sphere', 'radius_m': _r(rng.uniform(0.04, 0.15))}
    if kind == 'box':
        return {'type': 'box', 'size_m': _rv(rng.uniform(0.05, 0.35, size=3))}
    if kind == 'cylinder':
        return {'type': 'cylinder', 'radius_m': _r(rng.uniform(0.03, 0.12)),
                'height_m': _r(rng.uniform(0.1, 0.5))}
    if kind == 'capsule':
        r, h = _r(rng.uniform(0.03, 0.1)), _r(rng.uniform(0.1, 0.45))
        return {'type': 'composite', 'op': 'union', 'children': [
            {'shape': {'type': 'cylinder', 'radius_m': r, 'height_m': h}},
            {'shape': {'type': 'sphere', 'radius_m': r}, 'xyz_m': [0.0, 0.0, _r(h / 2)]},
            {'shape': {'type': 'sphere', 'radius_m': r}, 'xyz_m': [0.0, 0.0, _r(-h / 2)]}]}
    # composite: a box with a ball on it, or a rounded box (sphere-box intersection)
    s = rng.uniform(0.08, 0.3, size=3)
    if rng.random() < 0.5:
        r = _r(rng.uniform(0.04, 0.12))
        return {'type': 'composite', 'op': 'union', 'children': [
            {'shape': {'type': 'box', 'size_m': _rv(s)}},
            {'shape': {'type': 'sphere', 'radius_m': r},
             'xyz_m': [0.0, 0.0, _r(s[2] / 2 + 0.5 * r)]}]}
    return {'type': 'composite', 'op': 'intersection', 'children': [
        {'shape': {'type': 'box', 'size_m': _rv(s)}},
        {'shape': {'type': 'sphere', 'radius_m': _r(0.45 * float(np.linalg.norm(s)))}}]}


def _rotation_radius(shape_cfg: dict[str, Any]) -> float:
    """Distance from the shape's frame origin to the far side of its bounding sphere [m]."""
    from cell.core.obstacles import bounding_sphere, shape_from_config

    c, r = bounding_sphere(shape_from_config(shape_cfg))
    return float(np.linalg.norm(c)) + float(r)


def _motion(rng: np.random.Generator, kind: str, anchor: np.ndarray, t_a: float,
            duration_s: float, r_rot: float) -> dict[str, Any]:
    """A motion dict that puts the obstacle frame at `anchor` at time `t_a` [s].

    Surface speeds stay below MAX_OBSTACLE_SPEED_MPS (translation plus rotation x r_rot).
    """
    from cell.core.obstacles import motion_from_config

    rpy = _rv(rng.uniform(-math.pi, math.pi, size=3), 6)
    vmax = MAX_OBSTACLE_SPEED_MPS * 0.999
    if kind == 'static':
        return {'type': 'static', 'position_m': _rv(anchor), 'rpy_rad': rpy}
    speed = rng.uniform(0.05, vmax)
    if kind == 'linear':
        direction = _unit(rng)
        v = speed * direction
        low = max(2.0, 2.0 * t_a + 0.5)  # (out past the anchor before it turns)
        period = rng.uniform(low, max(low + 1.0, 2.0 * duration_s))
        return {'type': 'linear', 'start_m': _rv(anchor - v * t_a), 'velocity_mps': _rv(v),
                'period_s': _r(period), 'rpy_rad': rpy}
    if kind == 'circular':
        radius = rng.uniform(0.1, 0.5)
        rate = speed / radius * (1.0 if rng.random() < 0.5 else -1.0)
        d = {'type': 'circular', 'centre_m': [0.0, 0.0, 0.0], 'radius_m': _r(radius),
             'rate_radps': _r(rate), 'normal': _rv(_unit(rng), 6),
             'phase_rad': _r(rng.uniform(0.0, 2 * math.pi)), 'rpy_rad': rpy}
    else:  # cable_swing: a pendulum whose peak speed is amplitude sqrt(g L), plus spin
        # surface speed <= A w (L + r) + |spin| r, w = sqrt(g / L) (the body turns with the
        # cable at A w and spins about it)
        length = rng.uniform(0.4, 1.2)
        spin = rng.uniform(-1.0, 1.0) * min(0.5, 0.5 * vmax / max(r_rot, 1e-3))
        swing = min(speed, vmax - abs(spin) * r_rot)
        amplitude = min(0.6, swing / (math.sqrt(9.81 / length) * (length + r_rot)))
        h = rng.uniform(0.0, 2 * math.pi)
        d = {'type': 'cable_swing', 'pivot_m': [0.0, 0.0, 0.0], 'cable_length_m': _r(length),
             'amplitude_rad': _r(amplitude), 'swing_direction': _rv((math.cos(h), math.sin(h),
                                                                     0.0), 6),
             'spin_rate_radps': _r(spin), 'phase_rad': _r(rng.uniform(0.0, 2 * math.pi)),
             'rpy_rad': rpy}
    # shift the centre (pivot) so that the frame is at the anchor at t_a
    key = 'centre_m' if kind == 'circular' else 'pivot_m'
    p = motion_from_config(d).state(t_a).position
    d[key] = _rv(anchor - p)
    return d


def generate_scenario(seed: int, *, duration_s: float = 10.0) -> dict[str, Any]:
    """The scenario dict of one seed (module docstring); deterministic in (seed, duration_s).

    Draws until the path is within reach of both arms (thesis IK, on the drawn elbow
    branches) at every `_FEASIBILITY_DT_S` and the leader's tool speed is at most
    MAX_LEADER_SPEED_MPS; the obstacles are then aimed at where the follower's meshes will be
    (about 85 % placed clear of the robots by the avoidability margins, the others
    anywhere).

    Raises:
        StressError: a bad seed or duration, or no feasible path in _MAX_ATTEMPTS draws.
    """
    from cell.core.obstacles import obstacles_from_config

    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise StressError(f'seed must be an integer >= 0, got {seed!r}')
    if not (isinstance(duration_s, (int, float)) and math.isfinite(duration_s)
            and duration_s > 0.0):
        raise StressError(f'duration_s must be a number > 0, got {duration_s!r}')
    seed = int(seed)
    geo = _geometry()
    # the path type is drawn once (so PATH_WEIGHTS hold), its parameters until within reach
    kind = str(np.random.default_rng([seed]).choice(PATH_KINDS, p=PATH_WEIGHTS))
    for attempt in range(_MAX_ATTEMPTS):
        rng = np.random.default_rng([seed, attempt])
        if attempt >= _MAX_ATTEMPTS // 2:  # (this type will not do: any type)
            kind = str(rng.choice(PATH_KINDS, p=PATH_WEIGHTS))
        path = _leader_path(rng, kind, duration_s)
        leader_elbow = 'up' if rng.random() < 0.75 else 'down'
        follower_elbow = 'up' if rng.random() < 0.5 else 'down'
        walk = _follow_path(geo, path, duration_s, _FEASIBILITY_DT_S, leader_elbow,
                            follower_elbow)
        if walk is not None and walk[3] <= MAX_LEADER_SPEED_MPS:
            break
    else:
        raise StressError(f'seed {seed}: no leader path within reach in {_MAX_ATTEMPTS} draws')
    times, ql, qf, _ = walk
    start_bodies = geo.follower.body_poses(qf[0])
    leader_poses = [geo.leader.body_poses(q) for q in ql]
    rules = AvoidabilityRules()

    def clear_of_robots(entry: dict[str, Any]) -> bool:
        ob = obstacles_from_config([entry])[0]
        start, column, leader = _clearances(geo, ob, start_bodies, times, leader_poses)
        return (start >= rules.start_margin_m + 0.05 and column >= rules.column_margin_m
                + 0.03 and leader >= rules.leader_margin_m + 0.03)

    obstacles: list[dict[str, Any]] = []
    for name, (oid, xyz, rpy) in ROOM.items():
        wall = {'id': oid, 'name': name, 'shape': {'type': 'halfspace'},
                'motion': {'type': 'static', 'position_m': list(xyz), 'rpy_rad': _rv(rpy, 16)}}
        # the floor always; each wall half the time, where the follower does not start at it
        if name == 'floor' or (rng.random() < 0.5 and clear_of_robots(wall)):
            obstacles.append(wall)
    for i in range(int(rng.integers(1, 5))):
        shape_kind = str(rng.choice(SHAPE_KINDS))
        shape = _shape(rng, shape_kind)
        r_rot = _rotation_radius(shape)
        motion_kind = str(rng.choice(MOTION_KINDS, p=MOTION_WEIGHTS))
        clear = rng.random() < 0.85
        for _try in range(12):
            k = int(rng.integers(0, len(times)))
            t_a = float(times[k])
            centres = geo.follower.body_centres(qf[k])
            body = int(rng.integers(3, len(centres)))  # link_3 .. the camera tool
            offset = _unit(rng) * rng.uniform(0.05, 0.45)
            anchor = np.clip(centres[body] + offset, [lo for lo, _ in OBSTACLE_BOX_M],
                             [hi for _, hi in OBSTACLE_BOX_M])
            motion = _motion(rng, motion_kind, anchor, t_a, duration_s, r_rot)
            entry = {'id': 10 + i, 'name': f'{shape_kind}_{i}', 'shape': shape,
                     'motion': motion}
            if not clear or clear_of_robots(entry):
                break
        obstacles.append(entry)
    latency = rng.uniform(0.0, MAX_LATENCY_S)
    jitter = rng.uniform(0.0, MAX_LATENCY_S - latency) if rng.random() < 0.5 else 0.0
    missing = rng.uniform(0.0, MAX_DROPOUT)  # P(an obstacle is missing from a frame)
    frame_share = rng.uniform(0.0, 0.5)
    frame_drop = missing * frame_share
    obstacle_drop = 1.0 - (1.0 - missing) / (1.0 - frame_drop)
    camera = {'rate_hz': float(rng.choice([15.0, 30.0, 60.0])), 'latency_s': _r(latency, 5),
              'latency_jitter_s': _r(jitter, 5), 'position_noise_m': _r(
                  rng.uniform(0.0, MAX_NOISE_M), 6),
              'rotation_noise_rad': _r(rng.uniform(0.0, 0.01), 5),
              'dropout_prob': _r(max(0.0, obstacle_drop), 5),
              'frame_dropout_prob': _r(frame_drop, 5), 'seed': seed}
    controller = {'avoidance': 'full_body', 'leader_avoidance': True,
                  'gamma_mode': str(rng.choice(['off', 'velocity']))}
    return {
        'name': f'stress_seed_{seed}',
        'description': (f'cell stress seed {seed} (generated, leader_follower_cell/stress.py): '
                        f'{kind} leader '
                        f'path, follower elbow-{follower_elbow}, leader elbow-{leader_elbow}, '
                        f'{sum(1 for o in obstacles if o["id"] >= 10)} obstacles.'),
        'duration_s': float(duration_s),
        'leader': {'path': path, 'config': {'elbow': leader_elbow}},
        'follower': {'initial': f'elbow_{follower_elbow}'},
        'controller': controller,
        'camera': camera,
        'obstacles': obstacles,
    }


def scenario_yaml(spec: Mapping[str, Any]) -> str:
    """The scenario dict as the YAML `cell simulate --scenario FILE` reads."""
    head = (f'# {spec.get("name", "stress")}: generated by `cell stress` '
            f'(leader_follower_cell/stress.py); '
            f'rerun with cell simulate --scenario <this file>\n')
    return head + yaml.safe_dump(dict(spec), sort_keys=False, default_flow_style=None,
                                 width=99)


def write_scenario(spec: Mapping[str, Any], path: str | Path) -> Path:
    """Write the scenario YAML to `path` (parents created) and return the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(scenario_yaml(spec), encoding='utf-8')
    return path


def load_spec(spec: Mapping[str, Any]) -> Any:
    """Validate a scenario dict with the package's own loader (through a temporary YAML).

    Returns the `cell.core.scenario.Scenario`.
    """
    from cell.core.scenario import load_scenario

    with tempfile.TemporaryDirectory(prefix='cell-stress-') as tmp:
        return load_scenario(write_scenario(spec, Path(tmp) / f'{spec["name"]}.yaml'))


def scenario_summary(spec: Mapping[str, Any]) -> dict[str, Any]:
    """What a table row shows of a generated scenario (path type, elbows, obstacles, camera)."""
    from cell.core.obstacles import motion_from_config

    path = spec['leader']['path']
    own = [o for o in spec['obstacles'] if o['id'] >= 10]
    duration = float(spec['duration_s'])
    speeds = [obstacle_speed_mps(motion_from_config(o['motion']), _rotation_radius(o['shape']),
                                 duration) for o in own]
    cam = spec.get('camera', {})
    fr, ob = cam.get('frame_dropout_prob', 0.0), cam.get('dropout_prob', 0.0)
    return {
        'path': path['type'],
        'follower_elbow': str(spec['follower']['initial']).replace('elbow_', ''),
        'leader_elbow': spec['leader'].get('config', {}).get('elbow', 'up'),
        'obstacles': ' '.join(f'{o["name"][:3]}/{o["motion"]["type"][:3]}' for o in own),
        'walls': sum(1 for o in spec['obstacles'] if o['id'] < 10),
        'max_speed_mps': max(speeds) if speeds else 0.0,
        'latency_s': cam.get('latency_s', 0.0) + cam.get('latency_jitter_s', 0.0),
        'dropout': 1.0 - (1.0 - fr) * (1.0 - ob),
        'noise_m': cam.get('position_noise_m', 0.0),
        'gamma_mode': spec.get('controller', {}).get('gamma_mode', ''),
    }


# -- avoidability ---------------------------------------------------------------------------------

def obstacle_speed_mps(motion: Any, r_rot_m: float, duration_s: float,
                       dt_s: float = 0.01) -> float:
    """Largest surface speed of a moving frame over [0, duration_s]: max |v| + |w| r [m/s]."""
    best = 0.0
    for t in np.arange(0.0, duration_s + 1e-9, dt_s):
        st = motion.state(float(t))
        best = max(best, float(np.linalg.norm(st.linear_velocity))
                   + float(np.linalg.norm(st.angular_velocity)) * r_rot_m)
    return best


def classify(scenario: Any, rules: AvoidabilityRules = AvoidabilityRules()) -> Avoidability:
    """Decide whether a scenario's obstacles are avoidable (module docstring).

    Args:
        scenario: a `cell.core.scenario.Scenario` (e.g. `load_spec(generate_scenario(k))`).
        rules: the thresholds.

    The initial configurations are the run's own
    (`leader_follower_cell.assembly.initial_configurations`); the leader's later ones the thesis IK
    of its path, each nearest the one before.
    """
    from cell.core.initial_pose import initial_configuration, InitialPoseError
    from cell.core.obstacles import bounding_sphere, HalfSpace
    from cell.core.transforms import pose
    from leader_follower_cell.assembly import initial_configurations, leader_config_for
    from leader_sim.core.paths import paths_from_config

    geo = _geometry()
    lcfg = leader_config_for(scenario)
    q_l0, q_f0 = initial_configurations(scenario, geo.cell, lcfg)
    path = paths_from_config(scenario.leader['path'])
    times = np.arange(0.0, scenario.duration_s + 1e-9, rules.sample_dt_s)
    leader_poses, leader_speed = [], 0.0
    q = q_l0
    for t in times:
        st = path.state(float(t))
        leader_speed = max(leader_speed, float(np.linalg.norm(st.linear_velocity)))
        try:
            q = initial_configuration(geo.leader.robot, pose(st.position, st.rotation),
                                      elbow='any', preferred_q=q).q
        except InitialPoseError:
            pass  # out of reach: the leader stays where it was
        leader_poses.append(geo.leader.body_poses(q))
    follower0 = geo.follower.body_poses(q_f0)
    v_f = geo.follower.tool_speed_mps(q_f0)
    limit = rules.speed_fraction * v_f
    checks = []
    for ob in scenario.obstacles:
        c, r = bounding_sphere(ob.shape)
        r_rot = 0.0 if isinstance(ob.shape, HalfSpace) else float(np.linalg.norm(c)) + float(r)
        speed = obstacle_speed_mps(ob.motion, r_rot, scenario.duration_s, rules.sample_dt_s)
        start, column, leader = _clearances(geo, ob, follower0, times, leader_poses)
        checks.append(_check(ob.id, ob.name, speed, start, column, leader, limit, rules))
    # the leader arm as the follower's obstacle
    start = min(_arm_distance([_Part(b.geometry)], T, geo.follower, follower0)
                for b, T in zip(geo.leader.bodies, leader_poses[0]))
    column = min(_distance(b.geometry, T, geo.column, geo.column_pose)
                 for lp in leader_poses for b, T in zip(geo.leader.bodies, lp))
    checks.append(_check(-1, 'leader_arm', leader_speed, start, column, math.inf, limit, rules))
    checks.append(_reference_check(geo, path, times, q_f0, rules))
    return Avoidability(all(not c.reasons for c in checks), v_f, limit, tuple(checks))


def _reference_check(geo: _Geometry, path: Any, times: np.ndarray, q_f0: np.ndarray,
                     rules: AvoidabilityRules) -> ObstacleCheck:
    """Whether the follower can follow its reference at all (the 'reference' check, id -2).

    The reference is the leader's path composed with the cell's offset; its thesis IK on
    the follower's initial elbow branch, each sample nearest the one before, must exist at
    every sample, move no joint faster than `reference_speed_fraction` of its speed limit
    between samples (a path that leaves the branch's reach shows as a jump of a joint by
    ~π: the arm has to cross its limits) and stay `reference_limit_margin_rad` inside the
    joint limits. A follower whose reference leaves its reach is held at its limits, where
    it has lost the joints an escape from an obstacle needs: such a seed is judged on
    divergence only.
    """
    from cell.core.initial_pose import initial_configuration, InitialPoseError
    from cell.core.sync_reference import compose_offset
    from cell.core.transforms import pose

    robot = geo.follower.robot
    elbow = 'up' if robot.elbow_up(q_f0) else 'down'
    lo, hi = robot.limits.lower, robot.limits.upper
    vmax = np.asarray(robot.limits.velocity, dtype=float) * rules.reference_speed_fraction
    reasons: list[str] = []
    q_prev, t_prev = np.asarray(q_f0, dtype=float), 0.0
    for t in times:
        des = compose_offset(path.state(float(t)), geo.cell.sync_offset)
        try:
            q = initial_configuration(robot, pose(des.position, des.rotation), elbow=elbow,
                                      preferred_q=q_prev).q
        except InitialPoseError:
            reasons.append(f"the follower's reference leaves its reach at t = {t:.2f} s")
            break
        dt = float(t) - t_prev
        if dt > 0.0:
            rate = np.abs(q - q_prev) / dt
            j = int(np.argmax(rate / vmax))
            if rate[j] > vmax[j]:
                reasons.append(f"the follower's reference needs A{j + 1} at {rate[j]:.1f} "
                               f'rad/s at t = {t:.2f} s (> {vmax[j]:.1f}: off its elbow-'
                               f'{elbow} branch)')
                break
        room = np.minimum(q - lo, hi - q)
        j = int(np.argmin(room))
        if room[j] < rules.reference_limit_margin_rad:
            reasons.append(f"the follower's reference takes A{j + 1} to "
                           f'{math.degrees(room[j]):.1f} deg from its limit at t = {t:.2f} s')
            break
        q_prev, t_prev = q, float(t)
    return ObstacleCheck(-2, 'reference', 0.0, math.inf, math.inf, math.inf, tuple(reasons))


class _Part(NamedTuple):
    geometry: Any
    pose: np.ndarray = np.eye(4)


def _check(oid: int, name: str, speed: float, start: float, column: float, leader: float,
           limit: float, rules: AvoidabilityRules) -> ObstacleCheck:
    reasons = []
    if speed > limit:
        reasons.append(f'speed {speed:.2f} m/s > {limit:.2f} m/s')
    if start < rules.start_margin_m:
        reasons.append(f"starts {1e3 * start:.0f} mm from the follower's meshes "
                       f'(< {1e3 * rules.start_margin_m:.0f} mm)')
    if column < rules.column_margin_m:
        reasons.append(f'comes {1e3 * column:.0f} mm from the fixed column '
                       f'(< {1e3 * rules.column_margin_m:.0f} mm)')
    if leader < rules.leader_margin_m:
        reasons.append(f'the leader reaches {1e3 * leader:.0f} mm to it '
                       f'(< {1e3 * rules.leader_margin_m:.0f} mm)')
    return ObstacleCheck(oid, name, speed, start, column, leader, tuple(reasons))


# -- judgement ------------------------------------------------------------------------------------

def consumed_metrics(metrics: Any) -> dict[str, Any]:
    """The CONSUMED metrics by name (getattr; None where this checkout's Metrics lacks one).

    `saturated_fraction` falls back to the older name `torque_saturation_fraction` (the same
    quantity: the fraction of ticks with a joint at its torque limit).
    """
    if isinstance(metrics, Mapping):
        get = metrics.get
    else:
        def get(name: str, default: Any = None) -> Any:
            return getattr(metrics, name, default)
    out = {name: get(name, None) for name in CONSUMED}
    if out['saturated_fraction'] is None:
        out['saturated_fraction'] = get('torque_saturation_fraction', None)
    return out


def _collisions(m: Mapping[str, Any]) -> Any:
    """Mesh collision episodes (collision_episodes, else collisions), None if neither."""
    v = m.get('collision_episodes')
    return m.get('collisions') if v is None else v


def _is_nan(v: Any) -> bool:
    return isinstance(v, float) and math.isnan(v)


def judge(metrics: Any, *, avoidable: bool | None,
          rules: DivergenceRules = DivergenceRules(), error: str = '') -> Verdict:
    """Judge one seed's metrics (module docstring): collided (avoidable only), diverged.

    Args:
        metrics: a Metrics value or a mapping of metric name -> value.
        avoidable: the seed's classification (None: unknown, judged as avoidable).
        rules: the divergence criteria.
        error: the run's exception text ('' if it ran): a failure by itself.
    """
    reasons: list[str] = []
    if error:
        return Verdict(True, False, True, (f'the run raised: {error}',))
    m = consumed_metrics(metrics)
    full = dict(metrics) if isinstance(metrics, Mapping) else (
        metrics._asdict() if hasattr(metrics, '_asdict') else {})
    collided = False
    episodes = _collisions(m)
    if avoidable is not False and episodes is not None and episodes > 0:
        collided = True
        reasons.append(f'{episodes} mesh collision episode(s) on an avoidable seed')
    diverged = False
    ratio = m['peak_joint_speed_ratio']
    if ratio is not None and ratio > rules.max_speed_ratio:
        diverged = True
        reasons.append(f'peak joint speed ratio {ratio:.2f} > {rules.max_speed_ratio:g}')
    jump = m['max_orientation_jump_rad']
    if jump is not None and jump > rules.max_orientation_jump_rad:
        diverged = True
        reasons.append(f'orientation-error jump {jump:.2f} rad in 0.1 s > '
                       f'{rules.max_orientation_jump_rad:g} rad')
    nans = sorted(k for k, v in {**full, **m}.items() if _is_nan(v) and k in NAN_CHECKED)
    if (m.get('nan_count') or 0) > 0:
        nans.append(f'nan_count = {m["nan_count"]}')
    if nans:
        diverged = True
        reasons.append(f'NaN in {", ".join(nans)}')
    return Verdict(collided or diverged, collided, diverged, tuple(reasons))


# -- one seed -------------------------------------------------------------------------------------

def _plain(v: Any) -> Any:
    """Metric values as plain Python numbers (numpy scalars do not survive JSON)."""
    if isinstance(v, (np.integer,)):
        return int(v)
    if isinstance(v, (np.floating,)):
        return float(v)
    return v


def run_seed(task: SeedTask) -> SeedResult:
    """Generate, classify, simulate and judge one seed; never raises for a failing run.

    The run is `leader_follower_cell.simulate.simulate` on the scenario's YAML (one process, no
    plots), its bag in a temporary directory removed afterwards.
    """
    t0 = time.monotonic()
    spec: dict[str, Any] = dict(task.spec) if task.spec is not None else {}
    summary: dict[str, Any] = {}
    avoidable: bool | None = None
    reasons: tuple[str, ...] = ()
    metrics: dict[str, Any] = {}
    error = ''
    try:
        if task.spec is None:
            spec = generate_scenario(task.seed, duration_s=task.duration_s)
        summary = scenario_summary(spec)
        with tempfile.TemporaryDirectory(prefix=f'cell-stress-{task.seed}-') as tmp:
            from cell.core.scenario import load_scenario
            from leader_follower_cell.simulate import simulate

            path = write_scenario(spec, Path(tmp) / f'{spec["name"]}.yaml')
            verdict = classify(load_scenario(path), task.avoidability)
            avoidable, reasons = verdict.avoidable, verdict.reasons
            summary['follower_speed_mps'] = verdict.follower_speed_mps
            res = simulate(path, out=Path(tmp) / 'bag', duration_s=task.duration_s,
                           progress=False, report=True, plots=False, quiet=True, jobs=1,
                           output=task.output)
            if res.metrics is not None:
                metrics = {k: _plain(v) for k, v in res.metrics._asdict().items()}
    except Exception as exc:  # noqa: B902 (a failing seed is a result, not a crash)
        error = f'{type(exc).__name__}: {exc}'
        tb = traceback.format_exc(limit=-3)
        error += '\n' + tb
    metrics.update({k: _plain(v) for k, v in consumed_metrics(metrics).items()})
    verdict = judge(metrics, avoidable=avoidable, rules=task.divergence,
                    error=error.splitlines()[0] if error else '')
    return SeedResult(task.seed, task.duration_s, summary, avoidable, reasons, metrics,
                      verdict, error, time.monotonic() - t0, spec, task.output)


# -- the sweep ------------------------------------------------------------------------------------

def _cpus() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # (not Linux)
        return os.cpu_count() or 1


@contextlib.contextmanager
def open_executor(*, jobs: int | None = None, dask: str | None = None) -> Iterator[Executor]:
    """The executor of a sweep (a context manager that shuts it down).

    A process pool of `jobs` workers (default: the CPUs this process may use), or with `dask`
    the executor of the Dask scheduler at that address
    (`distributed.Client(address).get_executor()`; its workers need this package installed).
    """
    if dask:
        try:
            from distributed import Client
        except ImportError as exc:
            raise StressError('--dask needs the `distributed` package (requirements.txt)'
                              ) from exc
        client = Client(dask)
        try:
            yield client.get_executor()
        finally:
            client.close()
        return
    from concurrent.futures import ProcessPoolExecutor
    import multiprocessing

    n = _cpus() if jobs is None else int(jobs)
    if n < 1:
        raise StressError(f'jobs must be >= 1, got {jobs!r}')
    # spawn: fresh workers (no forked copy of a parent's threads); each imports once
    with ProcessPoolExecutor(max_workers=n,
                             mp_context=multiprocessing.get_context('spawn')) as ex:
        try:
            yield ex
        except BaseException:
            ex.shutdown(wait=False, cancel_futures=True)  # (Ctrl-C: not the queued seeds)
            raise


def run_stress(tasks: Sequence[SeedTask], executor: Executor, *,
               on_result: Callable[[SeedResult], None] | None = None) -> list[SeedResult]:
    """Run the tasks on the executor (any concurrent.futures.Executor); results by seed."""
    futures = [executor.submit(run_seed, task) for task in tasks]
    out = []
    for fut in as_completed(futures):
        res = fut.result()
        out.append(res)
        if on_result is not None:
            on_result(res)
    return sorted(out, key=lambda r: r.seed)


def exit_code(results: Sequence[SeedResult]) -> int:
    """1 if any seed failed (collided while avoidable, diverged, raised), else 0."""
    return 1 if any(r.verdict.failed for r in results) else 0


def rerun_command(seed: int, duration_s: float, *, write_scenario: bool = False,
                  output: str = 'effort') -> str:
    """The one command that reruns a seed (optionally writing its scenario for cell simulate)."""
    cmd = f'cell stress --seed {seed} --duration {duration_s:g}'
    if write_scenario:
        return cmd + f' --write-scenario stress_seed_{seed}.yaml'
    return cmd + ('' if output == 'effort' else f' --output {output}')


# -- output ---------------------------------------------------------------------------------------

def _fmt(v: Any, scale: float = 1.0, nd: int = 1) -> str:
    if v is None:
        return 'n/a'
    if isinstance(v, bool):
        return 'yes' if v else 'no'
    if isinstance(v, int):
        return str(int(v * scale)) if scale != 1.0 else str(v)
    if _is_nan(v):
        return 'nan'
    return f'{v * scale:.{nd}f}'


_COLUMNS = (  # header, width, value of a SeedResult
    ('seed', 5, lambda r: str(r.seed)),
    ('path', 13, lambda r: r.summary.get('path', '?')),
    ('elb', 4, lambda r: r.summary.get('follower_elbow', '?')),
    ('obstacles', 31, lambda r: r.summary.get('obstacles', '')),
    ('v m/s', 5, lambda r: _fmt(r.summary.get('max_speed_mps'), nd=2)),
    ('lat', 3, lambda r: _fmt(r.summary.get('latency_s'), 1e3, 0)),
    ('drop%', 5, lambda r: _fmt(r.summary.get('dropout'), 100.0)),
    ('avoid', 5, lambda r: _fmt(r.avoidable)),
    ('mesh mm', 7, lambda r: _fmt(r.metrics.get('min_clearance_m'), 1e3)),
    ('caps mm', 7, lambda r: _fmt(r.metrics.get('min_capsule_clearance_m'), 1e3)),
    ('coll', 4, lambda r: _fmt(_collisions(r.metrics))),
    ('sat%', 5, lambda r: _fmt(r.metrics.get('saturated_fraction'), 100.0)),
    ('jlim', 5, lambda r: _fmt(r.metrics.get('min_joint_limit_margin_rad'), 180 / math.pi)),
    ('spd', 4, lambda r: _fmt(r.metrics.get('peak_joint_speed_ratio'), nd=2)),
    ('jump', 5, lambda r: _fmt(r.metrics.get('max_orientation_jump_rad'), nd=2)),
    ('acc', 5, lambda r: _fmt(r.metrics.get('peak_joint_accel_radps2'), nd=0)),
    ('ovsp', 4, lambda r: _fmt(r.metrics.get('overspeed_steps'))),
    ('wall', 5, lambda r: _fmt(r.wall_s)),
    ('verdict', 7, lambda r: 'FAIL' if r.verdict.failed else 'ok'),
)


def format_table(results: Sequence[SeedResult]) -> str:
    """The per-seed table (units: speeds m/s, latency ms, clearances mm, margin deg)."""
    head = ' '.join(f'{h:>{w}s}' if i else f'{h:<{w}s}' for i, (h, w, _) in
                    enumerate(_COLUMNS))
    lines = [head, '-' * len(head)]
    for r in results:
        lines.append(' '.join(f'{f(r):>{w}s}' if i else f'{f(r):<{w}s}'
                              for i, (_, w, f) in enumerate(_COLUMNS)))
    return '\n'.join(lines)


def distribution(results: Sequence[SeedResult]) -> dict[str, dict[str, float | int | None]]:
    """Distribution (min / p5 / median / p95 / max) over the seeds of each DISTRIBUTION metric.

    In SI units; seeds whose value is missing or NaN are left out (`n` counts the ones used).
    """
    out: dict[str, dict[str, float | int | None]] = {}
    for label, name, _scale, _unit in DISTRIBUTION:
        vals = []
        for r in results:
            v = _collisions(r.metrics) if name == 'collision_episodes' else r.metrics.get(name)
            if v is not None and not _is_nan(float(v)):
                vals.append(float(v))
        if vals:
            a = np.array(vals)
            out[label] = {'metric': name, 'n': len(vals), 'min': float(a.min()),
                          'p5': float(np.percentile(a, 5)), 'median': float(np.median(a)),
                          'p95': float(np.percentile(a, 95)), 'max': float(a.max())}
        else:
            out[label] = {'metric': name, 'n': 0, 'min': None, 'p5': None, 'median': None,
                          'p95': None, 'max': None}
    return out


def format_distribution(results: Sequence[SeedResult]) -> str:
    """The distribution table over the seeds (display units)."""
    dist = distribution(results)
    lines = [f'{"over seeds":32s} {"n":>4s} {"min":>9s} {"p5":>9s} {"median":>9s} '
             f'{"p95":>9s} {"max":>9s}']
    for label, _name, scale, unit in DISTRIBUTION:
        d = dist[label]
        keys = ('min', 'p5', 'median', 'p95', 'max')
        cells = ' '.join(f'{_fmt(d[k], scale, 2):>9s}' for k in keys)
        name = f'{label} [{unit}]' if unit else label
        lines.append(f'{name:32s} {d["n"]:4d} {cells}')
    return '\n'.join(lines)


def format_failures(results: Sequence[SeedResult]) -> str:
    """The failing seeds, each with its reasons and its rerun command ('' if none)."""
    lines = []
    for r in results:
        if not r.verdict.failed:
            continue
        lines.append(f'seed {r.seed} FAILED ({"avoidable" if r.avoidable else "unavoidable"}):'
                     f' {"; ".join(r.verdict.reasons)}')
        lines.append(f'  rerun:  {rerun_command(r.seed, r.duration_s, output=r.output)}')
        out = '' if r.output == 'effort' else f' --output {r.output}'
        lines.append(f'  replay: {rerun_command(r.seed, r.duration_s, write_scenario=True)}'
                     f' && cell simulate --scenario stress_seed_{r.seed}.yaml{out}')
    return '\n'.join(lines)


def result_row(r: SeedResult) -> dict[str, Any]:
    """One CSV row of a seed: summary, classification, consumed metrics, verdict."""
    row: dict[str, Any] = {'seed': r.seed, 'duration_s': r.duration_s}
    row.update({k: r.summary.get(k) for k in ('path', 'follower_elbow', 'leader_elbow',
                                              'obstacles', 'walls', 'max_speed_mps',
                                              'latency_s', 'dropout', 'noise_m', 'gamma_mode',
                                              'follower_speed_mps')})
    row['avoidable'] = r.avoidable
    row.update({k: r.metrics.get(k) for k in CONSUMED})
    row.update(failed=r.verdict.failed, collided=r.verdict.collided,
               diverged=r.verdict.diverged, reasons='; '.join(r.verdict.reasons),
               unavoidable_because='; '.join(r.avoidability),
               error=r.error.splitlines()[0] if r.error else '', wall_s=round(r.wall_s, 2),
               rerun=rerun_command(r.seed, r.duration_s, output=r.output))
    return row


def write_outputs(out: str | Path, results: Sequence[SeedResult], *,
                  avoidability: AvoidabilityRules, divergence: DivergenceRules,
                  wall_s: float) -> tuple[Path, Path]:
    """Write stress.csv (one row a seed) and stress.json (rules, distribution, every seed)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rows = [result_row(r) for r in results]
    csv_path, json_path = out / 'stress.csv', out / 'stress.json'
    buf = io.StringIO()
    if rows:
        w = csv.DictWriter(buf, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    csv_path.write_text(buf.getvalue(), encoding='utf-8')
    doc = {
        'avoidability_rule': avoidability.describe(),
        'divergence_rule': divergence.describe(),
        'avoidability': asdict(avoidability), 'divergence': asdict(divergence),
        'seeds': len(results), 'failed': [r.seed for r in results if r.verdict.failed],
        'wall_s': wall_s, 'distribution': distribution(results),
        'results': [{**r._asdict(), 'verdict': r.verdict._asdict()} for r in results],
    }
    json_path.write_text(json.dumps(doc, indent=1, default=_json_default) + '\n',
                         encoding='utf-8')
    return csv_path, json_path


def _json_default(v: Any) -> Any:
    if isinstance(v, (np.integer, np.floating)):
        return v.item()
    if isinstance(v, np.ndarray):
        return v.tolist()
    return str(v)


# -- the command ----------------------------------------------------------------------------------

def seeds_of(args: Any) -> list[int]:
    """The seeds a command line asks for: --seed K (repeatable), else --first-seed + --seeds."""
    if args.seed:
        if min(args.seed) < 0:
            raise StressError(f'--seed must be >= 0, got {min(args.seed)}')
        return sorted(set(int(s) for s in args.seed))
    if args.seeds < 1 or args.first_seed < 0:
        raise StressError(f'--seeds must be >= 1 and --first-seed >= 0, got {args.seeds} '
                          f'and {args.first_seed}')
    return list(range(args.first_seed, args.first_seed + args.seeds))


def stress_cmd(args: Any) -> int:
    """`cell stress` (leader_follower_cell/cli.py declares the options)."""
    seeds = seeds_of(args)
    duration = float(args.duration)
    if args.write_scenario:
        target = Path(args.write_scenario)
        for s in seeds:
            spec = generate_scenario(s, duration_s=duration)
            path = target if len(seeds) == 1 and target.suffix in ('.yaml', '.yml') else \
                target / f'stress_seed_{s}.yaml'
            write_scenario(spec, path)
            print(f'seed {s}: wrote {path}; replay: cell simulate --scenario {path}')
        return 0
    avoid, div = AvoidabilityRules(), DivergenceRules()
    output = getattr(args, 'output', None) or 'effort'
    tasks = [SeedTask(s, duration, avoid, div, output=output) for s in seeds]
    where = f'Dask scheduler {args.dask}' if args.dask else \
        f'{args.jobs or _cpus()} process(es)'
    print(f'cell stress: {len(seeds)} seed(s) x {duration:g} s on {where}, {output} output')
    print(avoid.describe())
    print(div.describe())
    done = [0]

    def progress(r: SeedResult) -> None:
        done[0] += 1
        tag = 'FAIL' if r.verdict.failed else 'ok'
        print(f'  [{done[0]}/{len(seeds)}] seed {r.seed}: {tag} ({r.wall_s:.1f} s)',
              file=sys.stderr, flush=True)

    wall0 = time.monotonic()
    try:
        with open_executor(jobs=args.jobs, dask=args.dask) as ex:
            results = run_stress(tasks, ex, on_result=progress)
    except KeyboardInterrupt:
        print(f'\ninterrupted after {done[0]} of {len(seeds)} seeds', file=sys.stderr)
        return 130
    wall = time.monotonic() - wall0
    print()
    print(format_table(results))
    print()
    print(format_distribution(results))
    n_av = sum(1 for r in results if r.avoidable)
    n_fail = sum(1 for r in results if r.verdict.failed)
    print(f'\n{len(results)} seeds ({n_av} avoidable), {n_fail} failed; wall {wall:.1f} s')
    failures = format_failures(results)
    if failures:
        print(failures)
    if args.out:
        csv_path, json_path = write_outputs(args.out, results, avoidability=avoid,
                                            divergence=div, wall_s=wall)
        print(f'wrote {csv_path} and {json_path}')
    return exit_code(results)
