"""leader_replay: the pure scheduler, and the real entry point replaying bags to a subscriber."""

from __future__ import annotations

from pathlib import Path
import shutil
from typing import Any

from builtin_interfaces.msg import Time
from cell.bag import BagWriter, QosProfile, qos_profiles_to_yaml
from cell.replay import CLOCK_TOPIC, parse_remap, ReplayConfig, ReplayError, schedule, \
    SourceMessage
from geometry_msgs.msg import PoseStamped
import numpy as np
import pytest
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSProfile
from rclpy.serialization import serialize_message
from ros_helpers import ManagedProcess, python_module, ros_env, spin_for, spin_until
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

T0 = 1_760_000_000_000_000_000
MS = 1_000_000
JS, POSE = '/leader/joint_states', '/leader/ee_pose'
STREAM = qos_profiles_to_yaml([QosProfile(depth=100)])


# -- pure scheduler ------------------------------------------------------------------------

def _msgs(*times_ms: float, topic: str = JS) -> list[SourceMessage]:
    return [SourceMessage(topic, 'sensor_msgs/msg/JointState', T0 + int(t * MS), bytes([i]))
            for i, t in enumerate(times_ms)]


def test_schedule_rate_offset_and_filters() -> None:
    source = sorted(_msgs(0, 10, 20, 30) + _msgs(5, 25, topic=POSE),
                    key=lambda m: m.log_time_ns)
    cfg = ReplayConfig(bag='x', rate=2.0, start_offset_s=0.008, topics=(JS.lstrip('/'),),
                       remap=(f'{JS}:=/replayed/js',))
    events = list(schedule(lambda: source, cfg, bag_start_ns=T0))
    assert [(e.offset_ns, e.topic, e.data) for e in events] == [
        (1 * MS, '/replayed/js', bytes([1])),  # (10 - 8) / 2
        (6 * MS, '/replayed/js', bytes([2])),
        (11 * MS, '/replayed/js', bytes([3]))]


def test_schedule_clock_per_message_and_at_rate() -> None:
    source = _msgs(0, 0, 4, 10)
    per_msg = list(schedule(lambda: source, ReplayConfig(bag='x', clock=True),
                            bag_start_ns=T0))
    clocks = [(e.offset_ns, e.bag_time_ns) for e in per_msg if e.is_clock]
    assert clocks == [(0, T0), (4 * MS, T0 + 4 * MS), (10 * MS, T0 + 10 * MS)]
    assert per_msg[0].is_clock and not per_msg[1].is_clock  # clock first
    at_rate = list(schedule(lambda: source, ReplayConfig(bag='x', clock=True, rate=0.5,
                                                         clock_rate_hz=100.0),
                            bag_start_ns=T0))
    clocks = [(e.offset_ns, e.bag_time_ns) for e in at_rate if e.is_clock]
    # wall offsets every 10 ms up to the last message (20 ms), bag time advancing at rate 0.5
    assert clocks == [(k * 10 * MS, T0 + k * 5 * MS) for k in range(3)]
    assert [e.offset_ns for e in at_rate] == sorted(e.offset_ns for e in at_rate)


def test_schedule_loop_and_bag_clock_dropped() -> None:
    source = _msgs(0, 10) + [SourceMessage(CLOCK_TOPIC, 'rosgraph_msgs/msg/Clock',
                                           T0 + 12 * MS, b'c')]
    source.sort(key=lambda m: m.log_time_ns)
    cfg = ReplayConfig(bag='x', loop=True, clock=True)
    events = schedule(lambda: source, cfg, bag_start_ns=T0)
    data = [(e.offset_ns, e.data) for e, _ in zip(events, range(12)) if not e.is_clock]
    assert data == [(0, b'\x00'), (10 * MS, b'\x01'), (10 * MS, b'\x00'), (20 * MS, b'\x01'),
                    (20 * MS, b'\x00'), (30 * MS, b'\x01')]
    assert list(schedule(lambda: [], ReplayConfig(bag='x', loop=True), bag_start_ns=T0)) == []


def test_replay_config_validation() -> None:
    assert parse_remap('/a:=/b') == ('/a', '/b')
    for field, value in (('rate', 0.0), ('rate', float('nan')), ('start_offset_s', -1.0),
                         ('clock_rate_hz', -5.0), ('remap', ('a=b',)), ('bag', ''),
                         ('wait_for_subscribers', -1), ('qos_depth', 0)):
        with pytest.raises(ReplayError) as err:
            ReplayConfig(**{'bag': 'x', field: value})
        assert err.value.field == field


# -- entry point ---------------------------------------------------------------------------

def _joint_state(i: int) -> JointState:
    msg = JointState(name=['joint_a1', 'joint_a2'], position=[float(i), 0.0],
                     velocity=[0.0, 0.0], effort=[0.0, 0.0])
    msg.header.stamp = Time(sec=i)
    return msg


def _pose(i: int) -> PoseStamped:
    msg = PoseStamped()
    msg.pose.position.x = float(i)
    return msg


def _write_leader_bag(path: Path, *, js_period_ms: float, pose_period_ms: float,
                      duration_ms: float, gap_ms: tuple[float, float] | None = None,
                      chunk_size: int = 16 * 1024) -> list[tuple[int, str, int]]:
    """A leader bag: (log time, topic, index) per message, index = value in the message."""
    events = []
    for topic, period in ((JS, js_period_ms), (POSE, pose_period_ms)):
        t, i = 0.0, 0
        while t < duration_ms:
            if not (gap_ms and gap_ms[0] <= t < gap_ms[1]):
                events.append((T0 + int(t * MS), topic, i))
                i += 1
            t += period
    events.sort()
    with BagWriter(path, chunk_size=chunk_size) as bag:
        bag.add_topic(JS, 'sensor_msgs/msg/JointState', qos_yaml=STREAM)
        bag.add_topic(POSE, 'geometry_msgs/msg/PoseStamped', qos_yaml=STREAM)
        for t, topic, i in events:
            msg = _joint_state(i) if topic == JS else _pose(i)
            bag.write(topic, serialize_message(msg), t)
    return events


class _Collector:
    """Subscribes with message info; keeps (topic, index, source ts, received ts)."""

    def __init__(self, node: Any, topics: dict[str, type]) -> None:
        self.got: list[tuple[str, int, int, int]] = []
        self.clock: list[tuple[int, int]] = []
        qos = QoSProfile(depth=1000)
        for topic, cls in topics.items():
            node.create_subscription(cls, topic, self._make(topic), qos)
        node.create_subscription(Clock, CLOCK_TOPIC, self._on_clock, qos)

    def _make(self, topic: str) -> Any:
        def on_msg(msg: Any, info: dict[str, int]) -> None:
            index = int(msg.position[0]) if hasattr(msg, 'position') else int(
                msg.pose.position.x)
            self.got.append((topic, index, info['source_timestamp'],
                             info['received_timestamp']))
        return on_msg

    def _on_clock(self, msg: Clock, info: dict[str, int]) -> None:
        self.clock.append((msg.clock.sec * 1_000_000_000 + msg.clock.nanosec,
                           info['received_timestamp']))


def replay_leader_bag(tmp: Path, *, duration_ms: float = 1500.0, timeout_s: float = 20.0
                      ) -> tuple[list[tuple[int, str, int]], _Collector, bool, int | None, str]:
    """A 1 kHz / 250 Hz leader bag with a 100 ms gap, replayed with ``--clock`` to this process.

    Also the run that ``bench/bench_replay.py`` times. Returns (the bag's events, what the
    collector received, whether all arrived, the replay's exit code, its output).
    """
    bag = tmp / 'leader'
    events = _write_leader_bag(bag, js_period_ms=1.0, pose_period_ms=4.0,
                               duration_ms=duration_ms, gap_ms=(600.0, 700.0))
    with ros_env() as ros:
        node = ros.node('replay_listener')
        sink = _Collector(node, {JS: JointState, POSE: PoseStamped})
        ex = SingleThreadedExecutor(context=ros.context)
        ex.add_node(node)
        args = python_module('leader_sim.replay_node', str(bag), '--clock',
                             '--wait-for-subscribers', '1', '--delay', '0.3')
        # nice -10 (when permitted): the scheduler is under test, not the other load of a
        # shared 2-core machine (at nice 0 next to a busy process, 1 run in 10 saw 5-30 ms
        # preemptions).
        with ManagedProcess(args, env=ros.env, log_path=tmp / 'replay.log',
                            nice=-10) as proc:
            done = spin_until(ex, lambda: len(sink.got) >= len(events), timeout_s)
            code = proc.wait(10.0)
            spin_for(ex, 0.2)
            output = proc.output()
        ex.shutdown()
    return events, sink, done, code, output


def test_replay_every_message_once_in_order_with_clock(tmp_path: Path) -> None:
    events, sink, done, code, output = replay_leader_bag(tmp_path)
    assert done and code == 0, output
    for topic in (JS, POSE):
        indices = [g[1] for g in sink.got if g[0] == topic]
        expected = [i for _t, tp, i in events if tp == topic]
        assert indices == expected, topic  # each exactly once, in order
    # No wall-clock assertion here (the suite must pass on a loaded machine): the timing of
    # the same replay is measured by bench/bench_replay.py.
    assert 'published %d messages' % len(events) in output
    # /clock: one per distinct message time, from the bag's time axis, non-decreasing
    clock_times = [c[0] for c in sink.clock]
    assert clock_times == sorted({t for t, _tp, _i in events})


def test_replay_rate_topics_remap_clock_rate_and_loop(tmp_path: Path) -> None:
    bag = tmp_path / 'short'
    events = _write_leader_bag(bag, js_period_ms=10.0, pose_period_ms=10.0, duration_ms=200.0)
    n_js = sum(1 for e in events if e[1] == JS)
    with ros_env() as ros:
        node = ros.node('replay_listener')
        sink = _Collector(node, {'/replayed/js': JointState, JS: JointState,
                                 POSE: PoseStamped})
        ex = SingleThreadedExecutor(context=ros.context)
        ex.add_node(node)
        args = python_module('leader_sim.replay_node', str(bag), '--rate', '2', '--loop',
                             '--topics', JS, '--remap', f'{JS}:=/replayed/js',
                             '--clock', '100', '--wait-for-subscribers', '1', '--delay',
                             '0.2')
        with ManagedProcess(args, env=ros.env, log_path=tmp_path / 'replay.log') as proc:
            assert spin_until(ex, lambda: len(sink.got) >= 2 * n_js + 5, 20.0), proc.output()
            assert proc.stop(grace_s=30.0) == 0, proc.output()
        spin_for(ex, 0.1)
        ex.shutdown()
    topics = {g[0] for g in sink.got}
    assert topics == {'/replayed/js'}
    indices = [g[1] for g in sink.got]
    assert indices[:2 * n_js] == list(range(n_js)) * 2  # looped, in order
    # /clock at 100 Hz of wall time, the bag time advancing 20 ms per tick (rate 2); the
    # first pass lasts 95 ms, so its ticks are the first 10 (the loop then jumps back).
    first = sink.clock[:9]
    bag_steps = np.diff([c[0] for c in first]) / 1e6
    assert np.allclose(bag_steps, 20.0, atol=0.01), bag_steps
    assert sink.clock[0][0] == T0
    assert any(b[0] < a[0] for a, b in zip(sink.clock, sink.clock[1:]))  # looped back


def test_bad_bags_exit_nonzero_with_a_clear_message(tmp_path: Path) -> None:
    garbage = tmp_path / 'garbage.mcap'
    garbage.write_bytes(b'not a bag at all' * 64)
    good = tmp_path / 'good'
    _write_leader_bag(good, js_period_ms=1.0, pose_period_ms=4.0, duration_ms=300.0,
                      chunk_size=4096)
    truncated = tmp_path / 'truncated'
    shutil.copytree(good, truncated)
    mcap = truncated / 'good_0.mcap'
    with open(mcap, 'r+b') as f:
        f.truncate(mcap.stat().st_size // 2)
    cases = [
        ([str(tmp_path / 'missing')], 'no such file'),
        ([str(garbage)], 'neither an MCAP'),
        ([str(truncated)], 'truncated'),
        ([str(good), '--rate', '0'], 'rate'),
        ([str(good), '--topics', '/nope'], 'not in the bag'),
    ]
    with ros_env() as ros:
        for args, words in cases:
            log = tmp_path / f'case{cases.index((args, words))}.log'
            with ManagedProcess(python_module('leader_sim.replay_node', *args), env=ros.env,
                                log_path=log) as proc:
                code = proc.wait(20.0)
                output = proc.output()
            assert code == 2, (args, output)
            assert 'leader_replay: error:' in output and words in output, output
        # --allow-truncated replays what is complete and succeeds.
        args = [str(truncated), '--allow-truncated', '--rate', '20']
        with ManagedProcess(python_module('leader_sim.replay_node', *args), env=ros.env,
                            log_path=tmp_path / 'allow.log') as proc:
            assert proc.wait(20.0) == 0, proc.output()
            assert 'published' in proc.output()


COMMITTED = Path(__file__).resolve().parents[1] / 'bags'


@pytest.mark.parametrize('name', ['leader_figure_eight', 'leader_through_floor'])
def test_committed_leader_bags_replay_in_order_each_once(tmp_path: Path, name: str) -> None:
    """A committed leader bag (read with rosbags, not our reader) is republished in order,
    each message exactly once (its timing at --rate 4: bench/bench_replay.py)."""
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import get_typestore, Stores

    bag = COMMITTED / name
    store = get_typestore(Stores.ROS2_JAZZY)
    with Reader(bag) as reader:
        conns = [c for c in reader.connections if c.topic == '/leader/joint_states']
        expected = [(t, store.deserialize_cdr(raw, c.msgtype).header.stamp)
                    for c, t, raw in reader.messages(connections=conns)]
    stamps = [s.sec * 1_000_000_000 + s.nanosec for _t, s in expected][:500]
    got: list[tuple[int, int]] = []
    with ros_env() as ros:
        node = ros.node('committed_listener')
        node.create_subscription(
            JointState, '/leader/joint_states',
            lambda m, info: got.append((m.header.stamp.sec * 1_000_000_000
                                        + m.header.stamp.nanosec,
                                        info['received_timestamp'])), QoSProfile(depth=1000))
        ex = SingleThreadedExecutor(context=ros.context)
        ex.add_node(node)
        args = python_module('leader_sim.replay_node', str(bag), '--rate', '4.0',
                             '--topics', '/leader/joint_states', '--wait-for-subscribers', '1',
                             '--delay', '0.3')
        with ManagedProcess(args, env=ros.env, log_path=tmp_path / 'replay.log',
                            nice=-10) as proc:
            assert spin_until(ex, lambda: len(got) >= len(stamps), 30.0), proc.output()
            proc.stop()
        ex.shutdown()
    assert [g[0] for g in got[:len(stamps)]] == stamps   # in order, each exactly once


def test_a_type_this_install_lacks_is_skipped_unless_asked_for(tmp_path: Path) -> None:
    """A run bag holds /tf (cell run writes it; tf2_msgs has no PyPI wheel): replaying the
    whole bag skips that topic with a warning and replays the rest; naming it with --topics
    fails with the reason."""
    import importlib.util

    from cell.core.robot_state import Edge
    from cell.tf_messages import encode_tf_message

    if importlib.util.find_spec('tf2_msgs') is not None:
        pytest.skip('tf2_msgs imports here: nothing to skip')
    extra = tmp_path / 'with_tf'
    with BagWriter(extra) as bag:
        bag.add_topic(JS, 'sensor_msgs/msg/JointState', qos_yaml=STREAM)
        bag.add_topic('/tf', 'tf2_msgs/msg/TFMessage', qos_yaml=STREAM)
        edge = Edge('world', 'leader/base_link', np.zeros(3), np.array([0.0, 0.0, 0.0, 1.0]))
        for i in range(50):
            bag.write(JS, serialize_message(_joint_state(i)), T0 + i * MS)
            bag.write('/tf', encode_tf_message(T0 + i * MS, [edge]), T0 + i * MS)
    with ros_env() as ros:
        with ManagedProcess(python_module('leader_sim.replay_node', str(extra), '--rate', '20'),
                            env=ros.env, log_path=tmp_path / 'all.log') as proc:
            assert proc.wait(30.0) == 0, proc.output()
            out = proc.output()
        assert 'skipping topic /tf (50 messages)' in out and 'tf2_msgs/msg/TFMessage' in out, out
        assert 'replaying' in out and '1 topics, 50 messages' in out, out
        with ManagedProcess(python_module('leader_sim.replay_node', str(extra), '--topics', '/tf'),
                            env=ros.env, log_path=tmp_path / 'tf.log') as proc:
            assert proc.wait(30.0) == 2, proc.output()
            assert 'cannot import tf2_msgs/msg/TFMessage' in proc.output(), proc.output()
