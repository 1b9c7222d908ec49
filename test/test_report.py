"""`cell report` (leader_follower_cell/report.py) on a short simulated bag: the clearance of the
real shape and the controller's capsule view, the joint series, the metrics and the plot.

The recorded clearances are checked against a fresh monitor run on the recorded joint
states (follower and leader, read from the bag separately); the joint-space metrics against
numpy on the recorded joint states.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from cell import topics
from cell.core.cell_config import load_cell_config
from cell.core.metrics import compute_metrics
from cell.core.records import CLEARANCE_PREFIX, clearance_pair_fields
from cell.core.robot import load_robot
from cell.core.scenario import load_scenario
from leader_follower_cell.report import extract, read_bag, report
from leader_follower_cell.simulate import simulate
from plant_sim.core.monitor import ClearanceMonitor
from plant_sim.core.world import World

SCENARIO = 'spheres_full_body_elbow_up'


@pytest.fixture(scope='module')
def bag(tmp_path_factory):
    out = tmp_path_factory.mktemp('report') / 'bag'
    simulate(SCENARIO, out=out, duration_s=0.4, report=False, progress=False, quiet=True,
             jobs=1)
    return out


def test_clearance_layout_reads_old_and_new_prefixes():
    assert CLEARANCE_PREFIX[-1] == 'capsule_min_clearance_m'
    pairs = ['follower/link_2~sphere_b', 'follower/link_3~floor']
    assert clearance_pair_fields(list(CLEARANCE_PREFIX) + pairs) == (4, pairs)
    assert clearance_pair_fields(['stamp_s', 'min_clearance_m', 'collision'] + pairs) == (
        3, pairs)


def test_recorded_clearances_are_the_monitors_on_the_recorded_states(bag):
    ex = extract(bag)
    s = ex.series
    assert len(s.capsule_min_clearance_m) == len(s.min_clearance_m) == len(s.t_s) == 401
    cell = load_cell_config()
    msgs = read_bag(bag, {topics.LEADER_JOINT_STATES})
    ql = np.array([np.asarray(m.position) for _, m in msgs[topics.LEADER_JOINT_STATES]])
    mon = ClearanceMonitor.for_cell(cell, World(load_scenario(SCENARIO).obstacles))
    for k in range(0, 401, 50):
        rep = mon.check(s.clearance_t_s[k], ex.follower_q[k], ql[k])
        assert s.min_clearance_m[k] == pytest.approx(rep.min_distance_m, abs=1e-9)
        assert s.capsule_min_clearance_m[k] == pytest.approx(rep.capsule_min_distance_m,
                                                             abs=1e-9)
        assert bool(s.collision[k]) == rep.collision
        assert ex.clearance_pairs[rep.min_pair][k] == pytest.approx(rep.min_distance_m,
                                                                    abs=1e-9)
    # the real shape and the capsules are different numbers (the capsules are not the meshes)
    assert np.any(np.abs(s.capsule_min_clearance_m - s.min_clearance_m) > 1e-3)
    assert set(ex.clearance_pairs) == set(mon.pair_names)


def test_joint_metrics_of_the_recorded_states(bag):
    ex = extract(bag)
    s = ex.series
    follower = load_robot(load_cell_config().follower)
    v = s.joint_velocity_radps
    assert v.shape == (401, 6) and np.all(np.isfinite(v))
    m = compute_metrics(s)
    assert m.peak_joint_speed_ratio == pytest.approx(
        max(abs(v[k, j]) / follower.limits.velocity[j] for k in range(401) for j in range(6)))
    margins = [min(q - follower.limits.lower[j], follower.limits.upper[j] - q)
               for row in ex.follower_q for j, q in enumerate(row)]
    assert m.min_joint_limit_margin_rad == pytest.approx(min(margins))
    acc = [abs(v[k + 1, j] - v[k, j]) / (s.t_s[k + 1] - s.t_s[k])
           for k in range(400) for j in range(6)]
    assert m.peak_joint_accel_radps2 == pytest.approx(max(acc))
    assert m.min_capsule_clearance_m == pytest.approx(float(s.capsule_min_clearance_m.min()))


def test_report_writes_both_clearances(bag):
    m = report(bag, plots=True, quiet=True)
    saved = json.loads((bag / 'metrics.json').read_text())
    for name in ('min_clearance_m', 'min_capsule_clearance_m', 'peak_joint_speed_ratio',
                 'min_joint_limit_margin_rad', 'max_orientation_jump_rad',
                 'peak_joint_accel_radps2', 'overspeed_steps', 'collision_episodes'):
        assert saved[name] == pytest.approx(getattr(m, name)), name
    assert (bag / 'sync.png').stat().st_size > 10_000
