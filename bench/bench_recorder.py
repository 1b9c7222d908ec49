"""Benchmarks of the bag writer and of ``cell_record`` at the cell's full rate.

Run: ``.venv/bin/python bench/bench_recorder.py`` (about a minute; ``--help`` for options).

1. Writer throughput, pre-serialized ``sensor_msgs/JointState`` (6 joints, 164 B), zstd chunks:
   :class:`cell.bag.BagWriter` next to the bare ``mcap`` Writer and rosbags' ``Writer``.
2. Recorder at the cell's rate: a publisher process sends the ten 1 kHz contract streams
   (``clock``, ``leader/*`` x4, ``follower/joint_states``, ``follower/effort_command``, the
   forward command, ``follower/controller/state``, ``plant/clearance``) plus the two 30 Hz
   marker topics, about 10.1 k msg/s; ``python -m cell.record_node`` records them, with each
   executor. Reported: messages published / in the bag, lost (published minus recorded,
   read back with rosbags), the recorder's CPU (user+system over the publishing window, % of
   one core).

Measured on the 2-core development machine (Python 3.11, rclpy 7.1.6, Fast DDS, 8 s runs; the
machine was shared with another CPU-bound job, load average ~2.4)::

    writer                         msg/s
    cell.bag.BagWriter              92.7 k
    mcap.writer.Writer             105.0 k
    rosbags.rosbag2.Writer         131.3 k

    executor          published  recorded   lost  counted lost  recorder CPU  rate
    events               80 486    80 486      0             0        53 %    10.06 k msg/s
    single_threaded      80 486    57 697  22 789        20 825       112 %    10.06 k msg/s

``counted lost`` is what the recorder itself reported (DDS message-lost events plus sequence
gaps; ``events`` has no sequence numbers, see :mod:`cell.record_node`). The default rclpy
executor saturates its core at this rate and drops 28 %; the EventsExecutor keeps up with half
a core. The writers' rates are lower than the peer numbers in NOTES.md (314 k / 261 k) because
of the shared load; their ratio is what matters (BagWriter costs ~1.3 us more per message than
the bare mcap Writer: topic lookup, per-topic counters, the flush deadline check).
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
import signal
import subprocess
import sys
import tempfile
import time
from typing import Any, NamedTuple

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

STREAM_HZ = 1000.0
MARKER_HZ = 30.0


class WriterResult(NamedTuple):
    """Throughput of one writer."""

    name: str
    messages: int
    seconds: float

    @property
    def rate(self) -> float:
        """Messages per second [1/s]."""
        return self.messages / self.seconds


class RecorderResult(NamedTuple):
    """One recorder run."""

    executor: str
    published: int
    recorded: int
    reported_lost: int
    cpu_percent: float
    seconds: float


def _joint_state_bytes() -> bytes:
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState
    msg = JointState(name=[f'joint_a{i}' for i in range(1, 7)], position=[0.1] * 6,
                     velocity=[0.2] * 6, effort=[0.3] * 6)
    return serialize_message(msg)


def bench_writers(count: int, workdir: Path) -> list[WriterResult]:
    """Write ``count`` pre-serialized JointStates with each writer."""
    from cell.bag import BagWriter, QosProfile, qos_profiles_to_yaml
    from mcap.writer import CompressionType, Writer as McapWriter
    from rosbags.rosbag2 import StoragePlugin, Writer as RosbagsWriter
    from rosbags.rosbag2.enums import CompressionFormat, CompressionMode
    from rosbags.typesys import get_typestore, Stores

    data = _joint_state_bytes()
    type_name = 'sensor_msgs/msg/JointState'
    t0 = 1_700_000_000_000_000_000
    results = []

    bag = BagWriter(workdir / 'cell_bag', flush_period_s=1.0)
    bag.add_topic('/js', type_name, qos_yaml=qos_profiles_to_yaml([QosProfile(depth=100)]))
    start = time.perf_counter()
    for i in range(count):
        bag.write('/js', data, t0 + i * 100_000)
    bag.close()
    results.append(WriterResult('cell.bag.BagWriter', count, time.perf_counter() - start))

    with open(workdir / 'raw.mcap', 'wb') as out:
        writer = McapWriter(out, compression=CompressionType.ZSTD)
        writer.start(profile='ros2')
        sid = writer.register_schema(type_name, 'ros2msg', b'')
        cid = writer.register_channel('/js', 'cdr', sid)
        start = time.perf_counter()
        for i in range(count):
            writer.add_message(cid, t0 + i * 100_000, data, t0 + i * 100_000)
        writer.finish()
        results.append(WriterResult('mcap.writer.Writer', count, time.perf_counter() - start))

    store = get_typestore(Stores.ROS2_JAZZY)
    writer = RosbagsWriter(workdir / 'rosbags_bag', version=9, storage_plugin=StoragePlugin.MCAP)
    writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    with writer:
        conn = writer.add_connection('/js', type_name, typestore=store)
        start = time.perf_counter()
        for i in range(count):
            writer.write(conn, t0 + i * 100_000, data)
    results.append(WriterResult('rosbags.rosbag2.Writer', count, time.perf_counter() - start))
    return results


# --------------------------------------------------------------------------------------------
# publisher process


def _sample_messages() -> dict[str, tuple[Any, bytes, str, float]]:
    """Per contract topic: (message class, CDR bytes, QoS key, rate [Hz])."""
    from cell.topics import CONTRACT, DIAGNOSTICS, LEADER_CMD_TWIST
    from geometry_msgs.msg import AccelStamped, PoseStamped, TwistStamped
    from rclpy.serialization import serialize_message
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray, MultiArrayDimension
    from visualization_msgs.msg import Marker, MarkerArray

    def joints() -> JointState:
        msg = JointState(name=[f'joint_a{i}' for i in range(1, 7)], position=[0.1] * 6,
                         velocity=[0.2] * 6, effort=[0.3] * 6)
        msg.header.frame_id = 'world'
        return msg

    def array(n: int) -> Float64MultiArray:
        msg = Float64MultiArray(data=[0.5] * n)
        msg.layout.dim = [MultiArrayDimension(label='x', size=n, stride=n)]
        return msg

    def markers() -> MarkerArray:
        out = MarkerArray()
        for i in range(8):
            m = Marker(ns='sphere', id=i, type=Marker.SPHERE, action=Marker.ADD)
            m.header.frame_id = 'world'
            m.scale.x = m.scale.y = m.scale.z = 0.2
            m.color.a = 1.0
            out.markers.append(m)
        return out

    samples = {
        'rosgraph_msgs/msg/Clock': Clock(),
        'sensor_msgs/msg/JointState': joints(),
        'geometry_msgs/msg/PoseStamped': PoseStamped(),
        'geometry_msgs/msg/TwistStamped': TwistStamped(),
        'geometry_msgs/msg/AccelStamped': AccelStamped(),
        'std_msgs/msg/Float64MultiArray': array(8),
        'visualization_msgs/msg/MarkerArray': markers(),
    }
    out = {}
    for spec in CONTRACT:
        if spec.name in (DIAGNOSTICS, LEADER_CMD_TWIST):
            continue
        msg = samples[spec.type_name]
        rate = STREAM_HZ if spec.qos in ('stream', 'clock') else MARKER_HZ
        out[spec.name] = (type(msg), serialize_message(msg), spec.qos, rate)
    return out


def _qos(key: str) -> Any:
    # The contract's profiles (cell/topics.py comment): 'stream' reliable keep-last 100,
    # 'latest' and 'clock' reliable keep-last 10; all volatile.
    from rclpy.qos import QoSProfile
    return QoSProfile(depth=100 if key == 'stream' else 10)


def publisher_main(duration_s: float, wait_s: float) -> None:
    """Publish the cell's topics for ``duration_s``; print per-topic counts as JSON."""
    import rclpy
    from rclpy.node import Node

    rclpy.init()
    node = Node('bench_publisher')
    samples = _sample_messages()
    pubs = {name: node.create_publisher(cls, name, _qos(key))
            for name, (cls, _data, key, _rate) in samples.items()}
    deadline = time.monotonic() + wait_s
    while time.monotonic() < deadline and any(
            p.get_subscription_count() < 1 for p in pubs.values()):
        time.sleep(0.02)
    ready = all(p.get_subscription_count() >= 1 for p in pubs.values())
    print(json.dumps({'ready': ready}), flush=True)
    counts = dict.fromkeys(samples, 0)
    fast = [(pubs[n].publish, d, n) for n, (_c, d, _k, r) in samples.items() if r == STREAM_HZ]
    slow = [(pubs[n].publish, d, n) for n, (_c, d, _k, r) in samples.items() if r != STREAM_HZ]
    start = time.monotonic()
    tick = 0
    period = 1.0 / STREAM_HZ
    slow_every = int(round(STREAM_HZ / MARKER_HZ))
    while True:
        now = time.monotonic()
        if now - start >= duration_s:
            break
        for publish, data, name in fast:
            publish(data)
            counts[name] += 1
        if tick % slow_every == 0:
            for publish, data, name in slow:
                publish(data)
                counts[name] += 1
        tick += 1
        delay = start + tick * period - time.monotonic()
        if delay > 0:
            time.sleep(delay)
    elapsed = time.monotonic() - start
    time.sleep(0.5)
    print(json.dumps({'counts': counts, 'seconds': elapsed}), flush=True)
    node.destroy_node()
    rclpy.try_shutdown()


# --------------------------------------------------------------------------------------------
# recorder runs


def _cpu_seconds(pid: int) -> float:
    with open(f'/proc/{pid}/stat') as f:
        parts = f.read().rsplit(')', 1)[1].split()
    return (int(parts[11]) + int(parts[12])) / os.sysconf('SC_CLK_TCK')


def bench_recorder(executor: str, duration_s: float, workdir: Path,
                   domain_id: int) -> RecorderResult:
    """Record the cell's topics with ``executor``; count what reached the bag."""
    from rosbags.rosbag2 import Reader

    env = dict(os.environ, ROS_DOMAIN_ID=str(domain_id), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               PYTHONUNBUFFERED='1')
    out = workdir / f'rec_{executor}'
    rec_log = open(workdir / f'rec_{executor}.log', 'wb')
    recorder = subprocess.Popen(
        [sys.executable, '-m', 'cell.record_node', '--ros-args', '-p', f'output:={out}',
         '-p', f'executor:={executor}', '-p', 'discovery_period_s:=0.05'],
        env=env, cwd=REPO, stdout=rec_log, stderr=subprocess.STDOUT)
    publisher = subprocess.Popen(
        [sys.executable, __file__, '--publish', str(duration_s)], env=env, cwd=REPO,
        stdout=subprocess.PIPE, text=True)
    try:
        assert publisher.stdout is not None
        ready = json.loads(publisher.stdout.readline())
        cpu0, t0 = _cpu_seconds(recorder.pid), time.monotonic()
        done = json.loads(publisher.stdout.readline())
        cpu1, t1 = _cpu_seconds(recorder.pid), time.monotonic()
        publisher.wait(timeout=30)
        time.sleep(0.5)
    finally:
        if publisher.poll() is None:
            os.kill(publisher.pid, signal.SIGKILL)
        os.kill(recorder.pid, signal.SIGINT)
        try:
            recorder.wait(timeout=20)
        except subprocess.TimeoutExpired:
            os.kill(recorder.pid, signal.SIGKILL)
            recorder.wait()
        rec_log.close()
    if not ready['ready']:
        print(f'warning: not every topic was subscribed before publishing ({executor})')
    counts = done['counts']
    with Reader(out) as reader:
        recorded = {c.topic: c.msgcount for c in reader.connections}
    got = sum(recorded.get('/' + name, 0) for name in counts)
    log = (workdir / f'rec_{executor}.log').read_text()
    reported = 0
    for line in log.splitlines():
        if 'closed' in line and ' lost' in line:
            reported = int(line.split(' lost')[0].rsplit(',', 1)[1].strip())
    return RecorderResult(executor, sum(counts.values()), got, reported,
                          100.0 * (cpu1 - cpu0) / (t1 - t0), done['seconds'])


def main() -> None:
    """Run the benchmarks and print the tables."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--publish', type=float, metavar='SECONDS', help=argparse.SUPPRESS)
    parser.add_argument('--duration', type=float, default=8.0, help='recorder run [s]')
    parser.add_argument('--writer-messages', type=int, default=200_000)
    parser.add_argument('--executors', default='events,single_threaded')
    parser.add_argument('--domain-id', type=int, default=91)
    args = parser.parse_args()
    if args.publish is not None:
        publisher_main(args.publish, wait_s=20.0)
        return
    with tempfile.TemporaryDirectory(prefix='bench_recorder_') as tmp:
        work = Path(tmp)
        print(f'{"writer":28s} {"msg/s":>10s}')
        for row in bench_writers(args.writer_messages, work):
            print(f'{row.name:28s} {row.rate:10.0f}')
        print()
        print(f'{"executor":16s} {"published":>9s} {"recorded":>9s} {"lost":>6s} '
              f'{"reported":>8s} {"CPU %":>6s} {"msg/s":>7s}')
        for executor in args.executors.split(','):
            r = bench_recorder(executor, args.duration, work, args.domain_id)
            print(f'{r.executor:16s} {r.published:9d} {r.recorded:9d} '
                  f'{r.published - r.recorded:6d} {r.reported_lost:8d} {r.cpu_percent:6.1f} '
                  f'{r.published / r.seconds:7.0f}', flush=True)


if __name__ == '__main__':
    main()
