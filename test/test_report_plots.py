"""What the report's plots show, tested on data (which pairs, which planes), not on pixels.

Also the record layout a ROS user plots by name (docs/records.md): a bag of ``cell simulate``
read back with rosbags (independent of our writer) holds ``follower/controller/state`` and
``plant/clearance`` as sensor_msgs/JointState whose names are the ``cell.core.records``
fields and whose values are those the report extracts; the obstacles read from
``camera/obstacles`` are the scenario's spheres; a leader-only bag gives the leader part.
"""

from __future__ import annotations

import json
from pathlib import Path
import shutil
import subprocess
import sys

import numpy as np
import pytest
from rosbags.highlevel import AnyReader

from cell.core.records import CLEARANCE_PREFIX, CONTROLLER_STATE_FIELDS
from cell.core.scenario import load_scenario
from leader_follower_cell.report import (arm_joint_names, closest_pairs, contact_intervals,
                                         extract, influence_distance_m, pair_group,
                                         principal_planes, read_obstacles, report)
from leader_follower_cell.simulate import simulate

SCENARIO = 'spheres_full_body_elbow_up'
REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope='module')
def bag(tmp_path_factory):
    out = tmp_path_factory.mktemp('plots') / 'bag'
    simulate(SCENARIO, out=out, duration_s=0.3, report=False, progress=False, quiet=True,
             jobs=1)
    return out


# -- plot logic on data -------------------------------------------------------------------

def test_pair_groups_follow_the_monitors_names():
    assert pair_group('follower/link_3~ball') == 'ball'
    assert pair_group('follower/link_3~box#2') == 'box'          # a composite's part
    assert pair_group('follower/link_3~leader/link_2') == 'leader'
    assert pair_group('follower/link_1~follower/link_5') == 'self'


def test_closest_pair_per_obstacle_not_the_first_labels():
    """One curve per obstacle, closest first; the run's closest pair is never cut off."""
    t = np.linspace(0.0, 1.0, 11)
    pairs = {f'follower/a{i:02d}~far{i:02d}': np.full(11, 0.3 + 0.01 * i) for i in range(15)}
    pairs['follower/link_1~zeta'] = 0.2 - 0.25 * t            # the closest: -0.05, last label
    pairs['follower/link_2~zeta'] = np.full(11, 0.1)           # same obstacle, farther
    pairs['follower/link_3~box#0'] = np.full(11, 0.12)
    pairs['follower/link_4~box#1'] = np.full(11, 0.08)         # the box's closest part
    pairs['follower/link_4~leader/link_2'] = np.full(11, 0.15)
    pairs['follower/link_1~follower/link_5'] = np.full(11, 0.4)
    pairs['follower/link_6~unseen'] = np.full(11, np.nan)      # never measured: left out
    got = closest_pairs(pairs)
    assert got[0] == ('follower/link_1~zeta', pytest.approx(-0.05))
    assert [n for n, _ in got[:3]] == ['follower/link_1~zeta', 'follower/link_4~box#1',
                                       'follower/link_4~leader/link_2']
    groups = [pair_group(n) for n, _ in got]
    assert len(groups) == len(set(groups)) == 12              # one per group, at most 12
    assert [d for _, d in got] == sorted(d for _, d in got)
    # the first 12 labels in order would have shown none of these
    assert 'follower/link_1~zeta' not in sorted(pairs)[:12]
    # every group when the limit allows
    assert len(closest_pairs(pairs, limit=100)) == 15 + 4


def test_contact_intervals():
    t = np.arange(10) * 0.1
    d = np.array([0.1, -0.01, -0.02, 0.05, 0.0, -0.1, 0.2, 0.2, -0.3, -0.3])
    assert contact_intervals(t, d) == [(pytest.approx(0.1), pytest.approx(0.2)),
                                       (pytest.approx(0.5), pytest.approx(0.5)),
                                       (pytest.approx(0.8), pytest.approx(0.9))]
    assert contact_intervals(t, np.abs(d)) == []


@pytest.mark.parametrize('axes, planes', [
    ((0, 2), ((0, 2), (0, 1))),     # a figure in x-z, wider in x: x-z first, then x-y
    ((2, 0), ((0, 2), (1, 2))),     # the same, wider in z: x-z, then y-z
    ((1, 2), ((1, 2), (0, 1))),     # y-z, wider in y
])
def test_principal_planes_follow_the_motion(axes, planes):
    s = np.linspace(0.0, 2.0 * np.pi, 200)
    p = np.zeros((200, 3)) + [1.0, 0.5, 0.8]
    p[:, axes[0]] += 0.4 * np.sin(s)
    p[:, axes[1]] += 0.2 * np.sin(2.0 * s)
    p[:, 3 - axes[0] - axes[1]] += 1e-4 * np.cos(s)            # almost flat in the third
    assert principal_planes(p) == planes
    p[5] = np.nan                                              # a NaN row does not matter
    assert principal_planes(p) == planes


def test_prefixed_joint_names_in_a_bag():
    plain = ['joint_a1', 'joint_a2', 'joint_a3', 'joint_a4', 'joint_a5', 'joint_a6']
    both = [f'{arm}_{j}' for arm in ('leader', 'follower') for j in plain] + ['gripper']
    assert arm_joint_names(plain[::-1], plain, 'follower') == plain
    assert arm_joint_names(both, plain, 'follower') == [f'follower_{j}' for j in plain]
    assert arm_joint_names(both, plain, 'leader') == [f'leader_{j}' for j in plain]
    assert arm_joint_names(['x_joint_a1'], plain, 'follower') == plain  # (then rejected)


# -- a simulated bag ----------------------------------------------------------------------

def test_records_are_named_values_a_viewer_plots_by_name(bag):
    """Read with rosbags: JointState, name = the fields, position = what the report reads."""
    seen: dict[str, list] = {'/follower/controller/state': [], '/plant/clearance': []}
    with AnyReader([bag]) as reader:
        conns = [c for c in reader.connections if c.topic in seen]
        assert {c.msgtype for c in conns} == {'sensor_msgs/msg/JointState'}
        for conn, _, raw in reader.messages(connections=conns):
            seen[conn.topic].append(reader.deserialize(raw, conn.msgtype))
    # (logged at the tick + the solve time: stamp order is not log order)
    state, clear = (sorted(seen[t], key=lambda m: m.position[0])
                    for t in ('/follower/controller/state', '/plant/clearance'))
    assert len(state) == len(clear) == 301
    for m in state:
        assert list(m.name) == list(CONTROLLER_STATE_FIELDS)
        assert len(m.position) == len(m.name) and len(m.velocity) == len(m.effort) == 0
        stamp = m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec
        assert m.position[0] == pytest.approx(stamp, abs=1e-9)   # stamp_s = header.stamp
    assert list(clear[0].name[:4]) == list(CLEARANCE_PREFIX)
    assert len(clear[0].name) > 4                                 # one name per pair
    ex = extract(bag)
    i = CONTROLLER_STATE_FIELDS.index('sync_error_m')
    np.testing.assert_array_equal(ex.ctrl_sync_error_m, [m.position[i] for m in state])
    np.testing.assert_array_equal(ex.series.min_clearance_m, [m.position[1] for m in clear])
    name = clear[0].name[4]
    np.testing.assert_array_equal(ex.clearance_pairs[name], [m.position[4] for m in clear])


def test_obstacles_drawn_are_the_scenarios(bag):
    """The camera's markers give each sphere's centre (within the camera noise) and radius."""
    sc = load_scenario(SCENARIO)
    obs = read_obstacles(bag)
    spheres = [o for o in sc.obstacles if type(o.shape).__name__ == 'Sphere']
    assert spheres and len(obs) == len(spheres)
    by_id = {int(k.rpartition('/')[2]): v for k, v in obs.items()}
    for o in spheres:
        track = by_id[o.id]
        assert track.shape[1] == 4
        np.testing.assert_allclose(track[:, 3], o.shape.radius_m, rtol=1e-12)
        # the centre stays within the reach of its motion over the run (0.3 s) + noise
        start = o.motion.state(0.0).position
        assert np.max(np.linalg.norm(track[:, :3] - start, axis=1)) < 0.5


def test_rho0_band_is_the_scenarios(bag):
    from leader_follower_cell.assembly import controller_config_for

    rho0 = controller_config_for(load_scenario(SCENARIO)).rho0_m
    assert influence_distance_m(bag, SCENARIO) == rho0
    assert influence_distance_m(bag, None) is None               # unknown scenario: no band
    hard = REPO / 'test' / 'scenarios' / 'spheres_hard.yaml'      # a scenario file
    assert influence_distance_m(bag, str(hard)) == controller_config_for(
        load_scenario(hard)).rho0_m


def test_report_titles_with_the_scenario(bag, capsys):
    report(bag, scenario=SCENARIO)
    out = capsys.readouterr().out
    assert f'wrote {bag / "metrics.json"}, {bag / "sync.png"}, {bag / "paths.png"}' in out
    assert (bag / 'paths.png').stat().st_size > 0


def test_leader_only_bag_reports_the_leader_part(tmp_path):
    """The committed leader bag: rc 0, the leader's path, what is missing; no traceback."""
    src = REPO / 'bags' / 'leader_figure_eight'
    dst = tmp_path / 'leader_figure_eight'
    shutil.copytree(src, dst)
    proc = subprocess.run([sys.executable, '-m', 'leader_follower_cell.cli', 'report', str(dst)],
                          capture_output=True, text=True, cwd=REPO, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert 'Traceback' not in proc.stderr
    assert 'leader-only bag: no follower/joint_states' in proc.stdout
    assert 'the follower part (sync error, torques, latency, clearance) is missing' in proc.stdout
    summary = json.loads((dst / 'metrics.json').read_text())
    assert summary['part'] == 'leader only'
    assert summary['missing'] == ['follower/joint_states']
    assert summary['leader_samples'] > 100 and summary['leader_peak_speed_mps'] > 0.0
    assert (dst / 'paths.png').exists()
    assert 'the bag holds: clock, leader/ee_accel, leader/ee_pose' in proc.stdout
    # its figure-eight lies in y-z (bags/README.md): the plots' first plane
    from leader_follower_cell.report import read_bag
    poses = read_bag(dst, {'leader/ee_pose'})['leader/ee_pose']
    p = np.array([[m.pose.position.x, m.pose.position.y, m.pose.position.z] for _, m in poses])
    assert principal_planes(p) == ((1, 2), (0, 1))


def test_partial_bags_report_what_they_hold(bag, tmp_path):
    """A bag cut to plant/clearance: the ground-truth part (rc 0, the same minimum as the
    full report); a bag of /clock only: one line naming what it holds, rc 1."""
    cut = tmp_path / 'clearance_only'
    subprocess.run([sys.executable, 'scripts/extract_topics.py', str(bag), str(cut),
                    '^/plant/clearance$'], check=True, cwd=REPO, capture_output=True,
                   timeout=300)
    proc = subprocess.run([sys.executable, '-m', 'leader_follower_cell.cli', 'report', str(cut)],
                          capture_output=True, text=True, cwd=REPO, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert 'a partial bag: no follower/joint_states, leader/ee_pose' in proc.stdout
    summary = json.loads((cut / 'metrics.json').read_text())
    full = extract(bag).series
    assert summary['min_clearance_m'] == float(np.nanmin(full.min_clearance_m))
    assert summary['clearance_samples'] == 301
    assert summary['collision_steps'] == int(full.collision.sum())
    clock = tmp_path / 'clock_only'
    subprocess.run([sys.executable, 'scripts/extract_topics.py', str(bag), str(clock),
                    '^/clock$'], check=True, cwd=REPO, capture_output=True, timeout=300)
    proc = subprocess.run([sys.executable, '-m', 'leader_follower_cell.cli', 'report', str(clock)],
                          capture_output=True, text=True, cwd=REPO, timeout=300)
    assert proc.returncode == 1 and 'Traceback' not in proc.stderr
    assert proc.stderr.strip().count('\n') == 0
    assert 'nothing to report' in proc.stderr and 'the bag holds clock' in proc.stderr


def test_title_from_the_default_bag_name(tmp_path):
    from leader_follower_cell.report import _scenario_of

    assert _scenario_of(tmp_path / '20261225-021500-sim-room_ee', None) == 'room_ee'
    assert _scenario_of(tmp_path / '20261225-021500-run-corner', None) == 'corner'
    assert _scenario_of(tmp_path / 'my_bag', None) is None
    assert _scenario_of(tmp_path / 'my_bag', 'corner') == 'corner'
