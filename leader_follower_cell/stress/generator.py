"""The scenario generator of `cell stress`: one seeded scenario nobody tuned for, per seed.

See :mod:`leader_follower_cell.stress` for what is drawn and why.
"""

from __future__ import annotations

import functools
import math
from pathlib import Path
import tempfile
from typing import Any, Callable, Mapping, NamedTuple, Sequence

import numpy as np
import yaml

from leader_follower_cell.stress.avoidability import obstacle_speed_mps
from leader_follower_cell.stress.geometry import cell_geometry, CellGeometry, clearances
from leader_follower_cell.stress.rules import AvoidabilityRules, StressError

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


def _follow_path(geo: CellGeometry, path_cfg: dict[str, Any], duration_s: float, dt_s: float,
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


class _Walk(NamedTuple):
    """The accepted leader path of a seed and both arms along it (`_draw_path`)."""

    rng: np.random.Generator  # the generator of the accepted draw (the later draws use it)
    kind: str  # the path type
    path: dict[str, Any]  # the path dict
    leader_elbow: str
    follower_elbow: str
    times: np.ndarray  # every _FEASIBILITY_DT_S [s]
    leader_q: np.ndarray  # (n, 6) the leader's configurations
    follower_q: np.ndarray  # (n, 6) the follower's desired configurations


def generate_scenario(seed: int, *, duration_s: float = 10.0) -> dict[str, Any]:
    """The scenario dict of one seed (package docstring); deterministic in (seed, duration_s).

    Draws until the path is within reach of both arms (thesis IK, on the drawn elbow
    branches) at every `_FEASIBILITY_DT_S` and the leader's tool speed is at most
    MAX_LEADER_SPEED_MPS; the obstacles are then aimed at where the follower's meshes will be
    (about 85 % placed clear of the robots by the avoidability margins, the others
    anywhere).

    Raises:
        StressError: a bad seed or duration, or no feasible path in _MAX_ATTEMPTS draws.
    """
    seed = _checked_seed(seed, duration_s)
    geo = cell_geometry()
    walk = _draw_path(geo, seed, duration_s)
    rng = walk.rng
    clear_of_robots = functools.partial(
        _clear_of_robots, geo, geo.follower.body_poses(walk.follower_q[0]), walk.times,
        [geo.leader.body_poses(q) for q in walk.leader_q])
    obstacles = _walls(rng, clear_of_robots)
    obstacles += _obstacles(rng, geo, walk, duration_s, clear_of_robots)
    camera = _camera(rng, seed)
    controller = {'avoidance': 'full_body', 'leader_avoidance': True,
                  'gamma_mode': str(rng.choice(['off', 'velocity']))}
    return {
        'name': f'stress_seed_{seed}',
        'description': (f'cell stress seed {seed} (generated, leader_follower_cell/stress/): '
                        f'{walk.kind} leader '
                        f'path, follower elbow-{walk.follower_elbow}, leader '
                        f'elbow-{walk.leader_elbow}, '
                        f'{sum(1 for o in obstacles if o["id"] >= 10)} obstacles.'),
        'duration_s': float(duration_s),
        'leader': {'path': walk.path, 'config': {'elbow': walk.leader_elbow}},
        'follower': {'initial': f'elbow_{walk.follower_elbow}'},
        'controller': controller,
        'camera': camera,
        'obstacles': obstacles,
    }


def _checked_seed(seed: int, duration_s: float) -> int:
    """The seed as an int, after checking it and the duration."""
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise StressError(f'seed must be an integer >= 0, got {seed!r}')
    if not (isinstance(duration_s, (int, float)) and math.isfinite(duration_s)
            and duration_s > 0.0):
        raise StressError(f'duration_s must be a number > 0, got {duration_s!r}')
    return int(seed)


def _draw_path(geo: CellGeometry, seed: int, duration_s: float) -> _Walk:
    """Draw a leader path and the elbow branches until both arms can follow it."""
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
            times, ql, qf, _ = walk
            return _Walk(rng, kind, path, leader_elbow, follower_elbow, times, ql, qf)
    raise StressError(f'seed {seed}: no leader path within reach in {_MAX_ATTEMPTS} draws')


def _clear_of_robots(geo: CellGeometry, start_bodies: Sequence[np.ndarray], times: np.ndarray,
                     leader_poses: Sequence[Sequence[np.ndarray]],
                     entry: dict[str, Any]) -> bool:
    """Whether an obstacle entry keeps the avoidability margins (plus some) from the robots."""
    from cell.core.obstacles import obstacles_from_config

    rules = AvoidabilityRules()
    ob = obstacles_from_config([entry])[0]
    start, column, leader = clearances(geo, ob, start_bodies, times, leader_poses)
    return (start >= rules.start_margin_m + 0.05 and column >= rules.column_margin_m
            + 0.03 and leader >= rules.leader_margin_m + 0.03)


def _walls(rng: np.random.Generator,
           clear_of_robots: Callable[[dict[str, Any]], bool]) -> list[dict[str, Any]]:
    """The floor, and each wall of ROOM half the time where the follower does not start at it."""
    walls = []
    for name, (oid, xyz, rpy) in ROOM.items():
        wall = {'id': oid, 'name': name, 'shape': {'type': 'halfspace'},
                'motion': {'type': 'static', 'position_m': list(xyz), 'rpy_rad': _rv(rpy, 16)}}
        if name == 'floor' or (rng.random() < 0.5 and clear_of_robots(wall)):
            walls.append(wall)
    return walls


def _obstacles(rng: np.random.Generator, geo: CellGeometry, walk: _Walk, duration_s: float,
               clear_of_robots: Callable[[dict[str, Any]], bool]) -> list[dict[str, Any]]:
    """One to four obstacles, each aimed at a body of the follower at a time along the walk."""
    times, qf = walk.times, walk.follower_q
    obstacles = []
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
    return obstacles


def _camera(rng: np.random.Generator, seed: int) -> dict[str, Any]:
    """The camera's rate, latency, noise and dropouts (within the MAX_* ranges)."""
    latency = rng.uniform(0.0, MAX_LATENCY_S)
    jitter = rng.uniform(0.0, MAX_LATENCY_S - latency) if rng.random() < 0.5 else 0.0
    missing = rng.uniform(0.0, MAX_DROPOUT)  # P(an obstacle is missing from a frame)
    frame_share = rng.uniform(0.0, 0.5)
    frame_drop = missing * frame_share
    obstacle_drop = 1.0 - (1.0 - missing) / (1.0 - frame_drop)
    return {'rate_hz': float(rng.choice([15.0, 30.0, 60.0])), 'latency_s': _r(latency, 5),
            'latency_jitter_s': _r(jitter, 5), 'position_noise_m': _r(
                rng.uniform(0.0, MAX_NOISE_M), 6),
            'rotation_noise_rad': _r(rng.uniform(0.0, 0.01), 5),
            'dropout_prob': _r(max(0.0, obstacle_drop), 5),
            'frame_dropout_prob': _r(frame_drop, 5), 'seed': seed}


def scenario_yaml(spec: Mapping[str, Any]) -> str:
    """The scenario dict as the YAML `cell simulate --scenario FILE` reads."""
    head = (f'# {spec.get("name", "stress")}: generated by `cell stress` '
            f'(leader_follower_cell/stress/); '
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
