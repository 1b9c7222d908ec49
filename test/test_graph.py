"""The whole graph as separate processes: ``cell run`` in lockstep, its bag, determinism.

Two lockstep runs of the same short scenario (the real entry point in a subprocess, each on
its own reserved domain) are read back with ``rosbags`` (not our reader): every contract topic
that has a publisher is in the bag, every message deserializes, nothing collides; the two
runs agree to 1e-9 rad and both equal ``cell simulate`` of the same scenario bit for bit.
"""

from __future__ import annotations

import json
from pathlib import Path
import shutil
import sys
from typing import Any

import numpy as np
import pytest
from ros_helpers import ManagedProcess, ros_env
from rosbags.rosbag2 import Reader
from rosbags.typesys import get_typestore, Stores

SCENARIO = 'spheres_full_body_elbow_up'
DURATION_S = 1.5
N_TICKS = 1501
TICK_TOPICS = ('clock', 'follower/joint_states', 'follower/effort_command',
               'follower/effort_controller/commands', 'follower/controller/state',
               'plant/clearance', 'leader/joint_states', 'leader/state')
# the leader's tool topics at their display rate (leader_sim.yaml tool_rate_hz: 50 Hz)
TOOL_TOPICS = ('leader/ee_pose', 'leader/ee_twist', 'leader/ee_accel')
TOOL_EVERY = 20

pytestmark = pytest.mark.slow


def _run_command(out: Path, domain_id: int, *extra: str,
                 duration_s: float = DURATION_S) -> list[str]:
    """``cell run`` (through the cli once it has the subcommand, else the runner module)."""
    from leader_follower_cell import cli

    args = ['--scenario', SCENARIO, '--mode', 'lockstep', '--duration', str(duration_s),
            '--record', str(out), '--domain-id', str(domain_id), '--no-plots',
            '--timeout', '400', *extra]
    parser = cli.build_parser()
    subs = [a for a in parser._actions if a.__class__.__name__ == '_SubParsersAction']
    if subs and 'run' in subs[0].choices:
        return [sys.executable, '-m', 'leader_follower_cell.cli', 'run', *args]
    return [sys.executable, '-m', 'leader_follower_cell.runner', *args]


def _cell_run(tmp: Path, name: str, *extra: str,
              duration_s: float = DURATION_S) -> tuple[int, Path, str]:
    out = tmp / name
    with ros_env() as ros:
        with ManagedProcess(_run_command(out, ros.domain_id, *extra, duration_s=duration_s),
                            env=ros.env,
                            log_path=tmp / f'{name}.log') as proc:
            code = proc.wait(420.0)
            text = proc.output()
    return code, out, text


@pytest.fixture(scope='module')
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[int, Path, str]]:
    tmp = tmp_path_factory.mktemp('graph')
    out = {'a': _cell_run(tmp, 'run_a'), 'b': _cell_run(tmp, 'run_b')}
    yield out
    shutil.rmtree(tmp, ignore_errors=True)


def _read(bag: Path) -> dict[str, list[tuple[int, Any]]]:
    store = get_typestore(Stores.ROS2_JAZZY)
    msgs: dict[str, list[tuple[int, Any]]] = {}
    with Reader(bag) as reader:
        for conn, t_ns, raw in reader.messages():
            msgs.setdefault(conn.topic.lstrip('/'), []).append(
                (t_ns, store.deserialize_cdr(raw, conn.msgtype)))
    return msgs


def _stamp(msg: Any) -> int:
    return int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)


def _tick_of(topic: str, msg: Any) -> int | None:
    """The tick stamp [ns] a message belongs to (None: the message carries none)."""
    if topic == 'clock':
        return int(msg.clock.sec) * 1_000_000_000 + int(msg.clock.nanosec)
    if topic == 'camera/obstacles':
        return _stamp(msg.markers[0])                       # the camera's tick tag
    if topic in ('follower/controller/state', 'plant/clearance'):
        return int(round(msg.position[0] * 1e9))            # 'stamp_s' (cell.core.records)
    if topic == 'follower/effort_controller/commands':
        return None
    return _stamp(msg)


def _trajectory(bag: Path) -> np.ndarray:
    """Follower joint positions by tick (one row per distinct stamp, in stamp order)."""
    store = get_typestore(Stores.ROS2_JAZZY)
    rows: dict[int, np.ndarray] = {}
    with Reader(bag) as reader:
        conns = [c for c in reader.connections if c.topic == '/follower/joint_states']
        for conn, _, raw in reader.messages(connections=conns):
            m = store.deserialize_cdr(raw, conn.msgtype)
            rows[_stamp(m)] = np.asarray(m.position, dtype=float)
    return np.array([rows[s] for s in sorted(rows)])


def test_lockstep_run_records_every_contract_topic_readable_by_rosbags(runs: dict) -> None:
    from cell import topics

    code, bag, text = runs['a']
    assert code == 0, text
    msgs = _read(bag)  # rosbags deserializes every message of every topic
    expected = {t.name for t in topics.CONTRACT} - {topics.LEADER_CMD_TWIST}
    assert expected | {'leader/reference_pose'} <= set(msgs), sorted(msgs)
    ticks = [k * 1_000_000 for k in range(N_TICKS)]
    for topic in TICK_TOPICS:  # one message per tick (a resent tick would repeat a stamp)
        stamps = sorted({_tick_of(topic, m) for _, m in msgs[topic]})
        assert stamps == (ticks if stamps[0] is not None else [None]), topic
        assert len(msgs[topic]) >= N_TICKS, (topic, len(msgs[topic]))
    cmds = [m for _, m in msgs['follower/effort_command']]
    assert all(len(m.position) == len(m.velocity) == len(m.effort) == 6 for m in cmds)
    # every 10th tick's reference, once per tick (a resent leader tick, after the plant's
    # documented resend of an unanswered state on a loaded machine, may send it again)
    ref_ticks = {_stamp(m) for _, m in msgs['leader/reference_pose']}
    assert ref_ticks == {k * 1_000_000 for k in range(0, N_TICKS, 10)}, sorted(ref_ticks)
    for topic in TOOL_TOPICS:   # (the controller derives the tool state from leader/state)
        tool_ticks = {_stamp(m) for _, m in msgs[topic]}
        assert tool_ticks == {k * 1_000_000 for k in range(0, N_TICKS, TOOL_EVERY)}, topic
    # leader/state: one point, q̈ included, its q and q̇ those of leader/joint_states
    js = {_stamp(m): m for _, m in msgs['leader/joint_states']}
    for _, m in msgs['leader/state'][::97]:
        (pt,) = m.points
        j = js[_stamp(m)]
        assert list(m.joint_names) == list(j.name) and len(pt.accelerations) == 6
        assert np.array_equal(pt.positions, j.position)
        assert np.array_equal(pt.velocities, j.velocity)
        assert np.array_equal(pt.effort, j.effort)
    assert len(msgs['follower/controller/markers']) >= 40      # 30 Hz over 1.5 s
    # the camera: an array on the ticks that release a frame (30 Hz), a tag-only one where
    # none came for 50 ms, each tagged with its tick; never one per tick
    tags = [_tick_of('camera/obstacles', m) for _, m in msgs['camera/obstacles']]
    frames = [m for _, m in msgs['camera/obstacles'] if len(m.markers) > 1]
    # (a tick the plant resends on a loaded machine, its documented resend of an unanswered
    # state, may release that tick's array once more: a repeat, in order, never a new tick)
    repeats = len(tags) - len(set(tags))
    assert len(frames) >= 40 and len(tags) <= len(frames) + N_TICKS // 50 + 2 + 2 * repeats
    assert tags == sorted(tags) and set(tags) <= set(ticks), tags
    assert repeats <= 3, tags
    assert max(tags) == ticks[-1]                          # the run's end is covered
    # each tag numbers its array (0, 1, 2, ...: none lost), and the controller saw no gap
    seqs = [m.markers[0].id for _, m in msgs['camera/obstacles']]
    assert seqs == sorted(seqs) and sorted(set(seqs)) == list(range(len(set(seqs)))), seqs
    ctrl = [{kv.key: kv.value for kv in st.values} for _, m in msgs['diagnostics']
            for st in m.status if st.name.startswith('follower_controller')]
    assert ctrl and ctrl[-1]['camera_gaps'] == '0', ctrl[-1:]
    nodes = {st.name.split(':')[0] for _, m in msgs['diagnostics'] for st in m.status}
    assert {'plant_sim', 'leader_teleop', 'obstacle_camera', 'follower_controller',
            'cell_record'} <= nodes
    metrics = json.loads((bag / 'metrics.json').read_text())
    assert metrics['collision_steps'] == 0 and metrics['min_clearance_m'] > 0.0
    assert metrics['missed_cycles'] == 0
    summary = json.loads((bag / 'logs' / 'plant_summary.json').read_text())
    assert summary['timeouts'] == 0 and summary['rejected_commands'] == 0
    assert summary['steps'] == N_TICKS - 1
    assert 'metrics of' in text and 'real time' in text


def test_lockstep_is_deterministic_and_equals_cell_simulate(runs: dict, tmp_path: Path) -> None:
    from leader_follower_cell.simulate import simulate

    (code_a, bag_a, text_a), (code_b, bag_b, text_b) = runs['a'], runs['b']
    assert code_a == 0, text_a
    assert code_b == 0, text_b
    qa, qb = _trajectory(bag_a), _trajectory(bag_b)
    assert qa.shape == qb.shape == (N_TICKS, 6)
    assert np.abs(qa - qb).max() <= 1e-9
    sim = simulate(SCENARIO, out=tmp_path / 'sim', duration_s=DURATION_S, report=False,
                   quiet=True)
    qs = _trajectory(sim.bag)
    assert qs.shape == qa.shape
    assert np.array_equal(qa, qs), np.abs(qa - qs).max()   # bit for bit
    assert np.abs(qa[-1] - qa[0]).max() > 0.05      # the arm did move
    # the camera's frames: on the ticks ``cell simulate`` records them, the same markers
    frames_a, frames_s = _camera_frames(bag_a), _camera_frames(sim.bag)
    assert sorted(frames_a) == sorted(frames_s) and len(frames_s) >= 40
    for tick, markers in frames_s.items():
        assert markers == frames_a[tick], tick


def _camera_frames(bag: Path) -> dict[int, list[tuple]]:
    """The camera's frames by tick: (ns, id, type, stamp, pose, scale) of each observation.

    The graph's arrays start with the tick tag (its stamp the tick); ``cell simulate`` logs
    the frame untagged at its tick.
    """
    out = {}
    for t_ns, m in _read(bag)['camera/obstacles']:
        tick = t_ns
        if m.markers and m.markers[0].ns == 'camera_tick':
            tick = _stamp(m.markers[0])
        obs = [(o.ns, o.id, o.type, _stamp(o), o.pose.position.x, o.pose.position.y,
                o.pose.position.z, o.pose.orientation.x, o.pose.orientation.y,
                o.pose.orientation.z, o.pose.orientation.w, o.scale.x, o.scale.y, o.scale.z)
               for o in m.markers if o.action == 0]
        if obs:  # (a frame whose obstacles all dropped out carries none, as a tag-only array)
            out[tick] = obs
    return out


def test_position_output_in_the_graph_equals_cell_simulate(tmp_path: Path) -> None:
    """``cell run --output position``: the controller publishes the stamped echo every tick
    and the setpoints every 4 ms, the plant's servo takes them, and the run equals ``cell
    simulate --output position`` of the same scenario (to 1e-6 rad, as the effort mode)."""
    from leader_follower_cell.simulate import simulate

    duration, ticks = 0.6, 601
    code, bag, text = _cell_run(tmp_path, 'pos', '--output', 'position', duration_s=duration)
    assert code == 0, text
    msgs = _read(bag)
    assert 'follower/effort_command' not in msgs and 'follower/effort_controller/commands' \
        not in msgs, sorted(msgs)
    echo = {_stamp(m) for _, m in msgs['follower/position_command']}
    assert echo == {k * 1_000_000 for k in range(ticks)}   # every state answered
    setpoints = [np.asarray(m.data) for _, m in msgs['follower/position_controller/commands']]
    assert len(setpoints) == len(range(0, ticks, 4)), len(setpoints)
    plant = [st for _, m in msgs['diagnostics'] for st in m.status
             if st.name.startswith('plant_sim')][-1]
    values = {kv.key: kv.value for kv in plant.values}
    assert values['missed_cycles'] == '0' and values['rsi_stopped'] == 'False', values
    assert int(values['setpoints']) == len(setpoints) - 1   # (the last answers the end state)
    sim = simulate(SCENARIO, out=tmp_path / 'sim', duration_s=duration, report=False,
                   quiet=True, output='position')
    qa, qs = _trajectory(bag), _trajectory(sim.bag)
    assert qa.shape == qs.shape == (ticks, 6)
    assert np.abs(qa - qs).max() <= 1e-6
    assert np.abs(qa[-1] - qa[0]).max() > 0.01      # the arm did move


def test_nodes_get_the_cells_fast_dds_defaults(monkeypatch) -> None:
    """`ros_env` hands every node config/fastdds_profiles.xml (a 50 ms writer heartbeat:
    with Fast DDS's 3 s, a slow topic's tail waited for a repair past the run's end), and
    keeps a profiles file the caller chose."""
    import xml.etree.ElementTree as ET

    from cell import procs

    monkeypatch.delenv('FASTRTPS_DEFAULT_PROFILES_FILE', raising=False)
    path = Path(procs.ros_env(7)['FASTRTPS_DEFAULT_PROFILES_FILE'])
    ns = {'f': 'http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles'}
    writer = ET.parse(path).getroot().find('f:data_writer', ns)
    assert writer.get('is_default_profile') == 'true'
    period = writer.find('f:times/f:heartbeatPeriod', ns)
    assert (int(period.find('f:sec', ns).text), int(period.find('f:nanosec', ns).text)) == \
        (0, 50_000_000)
    monkeypatch.setenv('FASTRTPS_DEFAULT_PROFILES_FILE', '/elsewhere.xml')
    assert procs.ros_env(7)['FASTRTPS_DEFAULT_PROFILES_FILE'] == '/elsewhere.xml'
