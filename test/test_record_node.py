"""cell_record end to end (the real entry point in a subprocess), its config, and spin_until."""

from __future__ import annotations

from pathlib import Path
import signal
import time

from builtin_interfaces.msg import Time
from cell.bag import BagReader, jazzy_typestore
from cell.record_node import CellRecordNode, RecordConfig, RecordError
from cell.topics import (FOLLOWER_JOINT_STATES, LEADER_EE_POSE, LEADER_JOINT_STATES,
                         PLANT_CLEARANCE)
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
from mcap.reader import make_reader
import pytest
from rclpy.executors import SingleThreadedExecutor
from rclpy.experimental import EventsExecutor
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile
from rclpy.serialization import deserialize_message
from ros_helpers import ManagedProcess, python_module, ros_env, spin_for, spin_until
from rosbags.rosbag2 import Reader as RosbagsReader
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
import yaml

STREAM_QOS = QoSProfile(depth=1000)  # the contract's 'stream' profile (cell/qos.py)
RATE_HZ = 1000.0


def _stamp(i: int) -> Time:
    return Time(sec=i // 1000, nanosec=(i % 1000) * 1_000_000)


def _make(topic: str, i: int) -> object:
    """Message number ``i`` on ``topic``; the index is recoverable from the message."""
    if topic == LEADER_EE_POSE:
        msg = PoseStamped()
        msg.header.stamp = _stamp(i)
        msg.pose.position.x = float(i)
        return msg
    if topic == PLANT_CLEARANCE:
        return Float64MultiArray(data=[float(i), 0.1])
    msg = JointState(name=[f'joint_a{k}' for k in range(1, 7)], position=[float(i)] * 6,
                     velocity=[0.0] * 6, effort=[1.0] * 6)
    msg.header.stamp = _stamp(i)
    return msg


def _index(type_name: str, msg: object) -> int:
    if type_name == 'geometry_msgs/msg/PoseStamped':
        return int(msg.pose.position.x)
    if type_name == 'std_msgs/msg/Float64MultiArray':
        return int(msg.data[0])
    return int(msg.position[0])


TYPES = {LEADER_JOINT_STATES: JointState, LEADER_EE_POSE: PoseStamped,
         FOLLOWER_JOINT_STATES: JointState, PLANT_CLEARANCE: Float64MultiArray}


def _record(tmp_path: Path, duration_s: float, executor: str,
            stop_signal: int) -> tuple[Path, dict[str, int], list, str, int]:
    """Publish TYPES at 1 kHz for ``duration_s`` into a recorder subprocess, then stop it."""
    bag = tmp_path / 'bag'
    with ros_env() as ros:
        node = ros.node('test_publisher')
        pubs = {t: node.create_publisher(cls, t, STREAM_QOS) for t, cls in TYPES.items()}
        diags: list[DiagnosticArray] = []
        node.create_subscription(DiagnosticArray, 'diagnostics', diags.append, 10)
        ex = SingleThreadedExecutor(context=ros.context)
        ex.add_node(node)
        args = python_module('cell.record_node', '--ros-args', '-p', f'output:={bag}',
                             '-p', 'discovery_period_s:=0.05', '-p', f'executor:={executor}')
        with ManagedProcess(args, env=ros.env, log_path=tmp_path / 'recorder.log') as rec:
            assert spin_until(ex, lambda: all(p.get_subscription_count() >= 1
                                              for p in pubs.values()), 15.0), rec.output()
            counts = dict.fromkeys(TYPES, 0)
            start = time.monotonic()
            n = int(duration_s * RATE_HZ)
            for i in range(n):
                for topic, pub in pubs.items():
                    pub.publish(_make(topic, i))
                    counts[topic] += 1
                if i % 100 == 0:
                    ex.spin_once(timeout_sec=0.0)
                delay = start + (i + 1) / RATE_HZ - time.monotonic()
                if delay > 0:
                    time.sleep(delay)

            def all_recorded() -> bool:
                if not diags:
                    return False
                values = {kv.key: kv.value for kv in diags[-1].status[0].values}
                return all(values.get(f'/{t}/messages') == str(n) for t in TYPES)

            recorded = spin_until(ex, all_recorded, 5.0)
            rec.send(stop_signal)
            code = rec.wait(15.0)
            output = rec.output()
        assert recorded, diags[-1] if diags else output
        spin_for(ex, 0.0)
        ex.shutdown()
    return bag, counts, diags, output, code


def test_recorder_records_every_message_sigint(tmp_path: Path) -> None:
    bag, counts, diags, output, code = _record(tmp_path, 2.0, 'events', signal.SIGINT)
    assert code == 0, output
    assert ' 0 lost' in output
    status = diags[-1].status[0]
    assert status.name.startswith('cell_record')
    values = {kv.key: kv.value for kv in status.values}
    assert values['lost'] == '0'
    store = jazzy_typestore()
    got: dict[str, list[int]] = {f'/{t}': [] for t in TYPES}
    with RosbagsReader(bag) as reader:
        assert reader.ros_distro == 'jazzy'
        conns = [c for c in reader.connections if c.topic in got]
        assert len(conns) == len(TYPES)
        for conn in conns:
            (offer,) = conn.ext.offered_qos_profiles
            assert offer.reliability.name == 'RELIABLE'
            assert offer.durability.name == 'VOLATILE'
        for conn, _stamp_ns, data in reader.messages(connections=conns):
            got[conn.topic].append(_index(conn.msgtype,
                                          store.deserialize_cdr(data, conn.msgtype)))
    for topic, n in counts.items():
        assert n == 2000
        assert got[f'/{topic}'] == list(range(n)), topic  # every message, once, in order
    meta = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert meta['version'] == 9 and meta['ros_distro'] == 'jazzy'
    recorded = {t['topic_metadata']['name']: t['message_count']
                for t in meta['topics_with_message_count']}
    assert all(recorded[f'/{t}'] == counts[t] for t in TYPES)


def test_recorder_single_threaded_sigterm_uses_dds_timestamps(tmp_path: Path) -> None:
    bag, counts, _diags, output, code = _record(tmp_path, 1.0, 'single_threaded',
                                                signal.SIGTERM)
    assert code == 0, output
    assert ' 0 lost' in output
    with open(next(bag.glob('*.mcap')), 'rb') as f:  # the footer was written: clean close
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        topics = {c.id: c.topic for c in summary.channels.values()}
        per_topic: dict[str, int] = {}
        for _schema, channel, msg in reader.iter_messages():
            per_topic[channel.topic] = per_topic.get(channel.topic, 0) + 1
            # log time = DDS reception, publish time = DDS source timestamp
            assert 0 < msg.publish_time <= msg.log_time < msg.publish_time + 1_000_000_000
        assert set(topics.values()) >= {f'/{t}' for t in TYPES}
    assert all(per_topic[f'/{t}'] == counts[t] == 1000 for t in TYPES)


def test_sigkilled_recorder_leaves_bag_readable_to_last_flush(tmp_path: Path) -> None:
    bag = tmp_path / 'bag'
    with ros_env() as ros:
        node = ros.node('test_publisher')
        pub = node.create_publisher(JointState, LEADER_JOINT_STATES, STREAM_QOS)
        diags: list[DiagnosticArray] = []
        node.create_subscription(DiagnosticArray, 'diagnostics', diags.append, 10)
        ex = SingleThreadedExecutor(context=ros.context)
        ex.add_node(node)
        args = python_module('cell.record_node', '--ros-args', '-p', f'output:={bag}',
                             '-p', 'discovery_period_s:=0.05', '-p', 'flush_period_s:=0.5',
                             '-p', 'diagnostics_period_s:=0.2')
        with ManagedProcess(args, env=ros.env, log_path=tmp_path / 'recorder.log') as rec:
            assert spin_until(ex, lambda: pub.get_subscription_count() >= 1, 15.0), \
                rec.output()

            def flushed_messages() -> int:
                if not diags:
                    return 0
                values = {kv.key: kv.value for kv in diags[-1].status[0].values}
                return int(values['messages']) if int(values['flushes']) >= 1 else 0

            i = 0
            start = time.monotonic()
            while time.monotonic() - start < 1.6 or flushed_messages() < 500:
                pub.publish(_make(LEADER_JOINT_STATES, i))
                i += 1
                ex.spin_once(timeout_sec=0.001)
                assert time.monotonic() - start < 10.0, rec.output()
            rec.send(signal.SIGKILL)
            assert rec.wait(10.0) == -signal.SIGKILL
        ex.shutdown()
    with BagReader(bag) as reader:
        assert reader.truncated
        got = [m for m in reader.messages([LEADER_JOINT_STATES])]
    indices = [int(deserialize_message(m.data, JointState).position[0]) for m in got]
    assert len(indices) >= 400  # at least what the first flushes held
    assert indices == list(range(len(indices)))  # a complete prefix, nothing corrupt


def test_record_node_in_process_with_parameter_overrides(tmp_path: Path) -> None:
    bag = tmp_path / 'bag'
    with ros_env() as ros:
        overrides = [Parameter('output', value=str(bag)),
                     Parameter('topics', value=[PLANT_CLEARANCE]),
                     Parameter('executor', value='single_threaded'),
                     Parameter('discovery_period_s', value=0.05)]
        recorder = ros.adopt(CellRecordNode(context=ros.context, parameter_overrides=overrides))
        assert recorder.config.topics == (PLANT_CLEARANCE,)
        node = ros.node('test_publisher')
        wanted = node.create_publisher(Float64MultiArray, PLANT_CLEARANCE, STREAM_QOS)
        other = node.create_publisher(JointState, LEADER_JOINT_STATES, STREAM_QOS)
        ex = SingleThreadedExecutor(context=ros.context)
        ex.add_node(node)
        ex.add_node(recorder)
        assert spin_until(ex, lambda: wanted.get_subscription_count() >= 1, 10.0)
        for i in range(50):
            wanted.publish(_make(PLANT_CLEARANCE, i))
            other.publish(_make(LEADER_JOINT_STATES, i))
        assert spin_until(ex, lambda: recorder._writer.message_count >= 50, 5.0)
        assert other.get_subscription_count() == 0  # not selected
        recorder.close_bag()
        ex.shutdown()
    with RosbagsReader(bag) as reader:
        assert {c.topic: c.msgcount for c in reader.connections} == {f'/{PLANT_CLEARANCE}': 50}


def test_record_config_selection_and_validation() -> None:
    all_topics = RecordConfig()
    assert all_topics.selects('/leader/joint_states', frozenset())
    assert not all_topics.selects('/_hidden/topic', frozenset())
    listed = RecordConfig(topics=('leader/joint_states',), regex='^/plant/',
                          exclude_regex='markers')
    resolved = frozenset({'/leader/joint_states'})
    assert listed.selects('/leader/joint_states', resolved)
    assert listed.selects('/plant/clearance', resolved)
    assert not listed.selects('/plant/markers', resolved)
    assert not listed.selects('/follower/joint_states', resolved)
    for field, value in (('regex', '('), ('qos_depth', 0), ('executor', 'multi'),
                         ('flush_period_s', 0.0), ('compression', 'gzip')):
        with pytest.raises(RecordError) as err:
            RecordConfig(**{field: value})
        assert err.value.field == field


def test_recorder_bad_parameter_exits_2(tmp_path: Path) -> None:
    with ros_env() as ros:
        args = python_module('cell.record_node', '--ros-args', '-p',
                             f'output:={tmp_path / "bag"}', '-p', 'qos_depth:=0')
        with ManagedProcess(args, env=ros.env, log_path=tmp_path / 'rec.log') as rec:
            assert rec.wait(20.0) == 2
            assert 'qos_depth' in rec.output()


def test_spin_until_checks_the_predicate() -> None:
    with ros_env() as ros:
        node = ros.node('spin_until_test')
        for ex in (SingleThreadedExecutor(context=ros.context),
                   EventsExecutor(context=ros.context)):
            ex.add_node(node)
            # Never true: False, and only after the timeout.
            calls = []
            start = time.monotonic()
            assert spin_until(ex, lambda: calls.append(1) or False, 0.3) is False
            elapsed = time.monotonic() - start
            assert 0.3 <= elapsed < 1.0
            assert len(calls) > 2  # it kept checking
            # Made true by a callback the executor runs: True soon after.
            fired: list[float] = []
            timer = node.create_timer(0.1, lambda: fired.append(time.monotonic()))
            start = time.monotonic()
            assert spin_until(ex, lambda: bool(fired), 5.0) is True
            assert time.monotonic() - start < 1.0
            # A callback that comes too late: False.
            fired.clear()
            timer.cancel()
            node.destroy_timer(timer)
            slow = node.create_timer(2.0, lambda: fired.append(time.monotonic()))
            assert spin_until(ex, lambda: bool(fired), 0.2) is False
            node.destroy_timer(slow)
            # Already true: True without spinning.
            assert spin_until(ex, lambda: True, 0.0) is True
            ex.remove_node(node)
            ex.shutdown()
