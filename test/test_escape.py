"""`cell stress --escape`: the offline search for a collision-free follower path.

Made cases with known answers: a sphere parked on the follower's reference (the reference
cuts it; a path around it exists) and a box round the follower's column (no path can leave
it). The found path is re-checked independently of the monitor the search scores with: coal
on the URDF's meshes (`stress.geometry`), at the path's own samples, and its limits by
finite differences here.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from leader_follower_cell.stress.escape import search_escape, SPEED_FRACTION
from leader_follower_cell.stress.geometry import cell_geometry, obstacle_distance

SMALL = dict(until_s=2.0, iterations=12, population=24, elite=6)


def _scenario(tmp_path: Path, name: str, obstacles: list[dict]) -> Path:
    spec = {'name': name, 'duration_s': 2.0,
            'leader': {'path': {'type': 'line', 'start_xyz_m': [0.9, -0.25, 1.2],
                                'end_xyz_m': [0.9, 0.25, 1.2], 'travel_s': 2.0,
                                'mode': 'once'}},
            'follower': {'initial': 'elbow_up'},
            'controller': {'avoidance': 'full_body'},
            'camera': {'rate_hz': 30.0, 'latency_s': 0.02, 'seed': 1},
            'obstacles': obstacles}
    path = tmp_path / f'{name}.yaml'
    path.write_text(yaml.safe_dump(spec), encoding='utf-8')
    return path


def _tool_at(path: Path, t_s: float) -> np.ndarray:
    """Where the follower's reference puts its tool frame at t_s (a no-obstacle search)."""
    r = search_escape(path, until_s=2.0, iterations=1, population=2, elite=1, spread_rad=1e-9)
    k = int(round(t_s / (r.times_s[1] - r.times_s[0])))
    return cell_geometry().follower.robot.frame_pose(r.q[k])[:3, 3]


def _obstacle_clearance(path: Path, result) -> float:
    """Least coal distance of the path's follower meshes to the scenario's obstacles [m]."""
    from cell.core.coal_geometry import to_coal_parts
    from cell.core.scenario import load_scenario

    geo = cell_geometry()
    scenario = load_scenario(path)
    worst = np.inf
    for t, q in zip(result.times_s, result.q):
        poses = geo.follower.body_poses(q)
        for ob in scenario.obstacles:
            parts = to_coal_parts(ob.shape)
            P = ob.state(float(t)).pose()
            worst = min(worst, min(obstacle_distance(parts, P, b.geometry, T)
                                   for b, T in zip(geo.follower.bodies, poses)))
    return worst


def test_a_path_around_a_sphere_on_the_reference(tmp_path) -> None:
    free = _scenario(tmp_path, 'escape_free', [])
    tool = _tool_at(free, 1.5)
    sphere = {'id': 11, 'name': 'parked', 'shape': {'type': 'sphere', 'radius_m': 0.08},
              'motion': {'type': 'static', 'position_m': [float(x) for x in tool]}}
    path = _scenario(tmp_path, 'escape_sphere', [sphere])
    r = search_escape(path, **SMALL)
    assert r.reference_clearance_m < -0.03          # the reference goes through it
    assert r.escape, r.describe()
    assert r.clearance_m >= 0.0
    # independently: coal on the meshes at the samples, limits by finite differences
    assert _obstacle_clearance(path, r) >= r.clearance_m - 1e-6
    v = np.abs(np.diff(r.q, axis=0)) / np.diff(r.times_s)[:, None]
    vmax = cell_geometry().follower.robot.limits.velocity
    assert np.all(v <= SPEED_FRACTION * vmax + 1e-9)
    assert np.allclose(r.q[0], search_escape(free, **SMALL).q[0])   # starts where the run does
    assert 'an escape exists' in r.describe()


def test_no_path_leaves_a_box_round_the_column(tmp_path) -> None:
    geo = cell_geometry()
    base = geo.follower.robot.base_pose[:3, 3]
    box = {'id': 12, 'name': 'cage', 'shape': {'type': 'box', 'size_m': [0.5, 0.5, 0.3]},
           'motion': {'type': 'static',
                      'position_m': [float(base[0]), float(base[1]), float(base[2]) + 0.3]}}
    path = _scenario(tmp_path, 'escape_cage', [box])
    r = search_escape(path, until_s=1.0, iterations=2, population=8, elite=2)
    assert r.reference_clearance_m < 0.0 and r.clearance_m < 0.0
    assert not r.escape
    assert r.describe().startswith('no escape found')


def test_bad_arguments_are_named(tmp_path) -> None:
    path = _scenario(tmp_path, 'escape_args', [])
    with pytest.raises(ValueError, match='dt_s'):
        search_escape(path, dt_s=0.0)
    with pytest.raises(ValueError, match='commit_knots'):
        search_escape(path, window_knots=2, commit_knots=3)


def test_stress_escape_prints_a_line_per_seed_that_cut_a_mesh(tmp_path, capsys) -> None:
    from leader_follower_cell.stress.command import print_escapes
    from leader_follower_cell.stress.rules import Verdict
    from leader_follower_cell.stress.sweep import SeedResult

    geo = cell_geometry()
    base = geo.follower.robot.base_pose[:3, 3]
    spec = yaml.safe_load(_scenario(tmp_path, 'escape_cli', [
        {'id': 12, 'name': 'cage', 'shape': {'type': 'box', 'size_m': [0.5, 0.5, 0.3]},
         'motion': {'type': 'static',
                    'position_m': [float(base[0]), float(base[1]), float(base[2]) + 0.3]}}
    ]).read_text())
    spec['duration_s'] = 0.5

    def result(seed: int, clearance: float) -> SeedResult:
        return SeedResult(seed, 0.5, {}, False, ('cage',), {'min_clearance_m': clearance},
                          Verdict(False, False, False, ()), '', 0.0, spec)

    print_escapes([result(7, -0.2), result(8, 0.05)])
    out = capsys.readouterr().out
    assert 'seed 7 (unavoidable by the rule, run -200.0 mm) escape search: no escape found' in out
    assert 'seed 8' not in out   # a clear run is not searched
