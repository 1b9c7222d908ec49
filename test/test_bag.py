"""cell.bag: rosbag2 MCAP bags written by BagWriter, read back by rosbags, mcap and BagReader.

Serialization note (measured, rclpy 7.1.6 / Fast DDS): ``rclpy.serialization.serialize_message``
returns trailing bytes past the CDR payload when a message has an empty sequence of 8-byte
elements (e.g. a JointState without efforts), and rosbags' ``deserialize_cdr`` rejects more than
three trailing bytes. DDS itself sends the exact payload (what the recorder stores), so the
messages below fill every sequence.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import itertools
import os
from pathlib import Path
import pickle
import resource
import shutil
import signal
import subprocess
import sys
import textwrap
import threading
import time
from typing import Any

from builtin_interfaces.msg import Time
from cell.bag import (BagConfigError, BagError, BagReader, BagWriter, jazzy_typestore,
                      QosProfile, qos_profiles_to_yaml, recover_bag)
from cell.bag.mcap_writer import CHUNKS_IN_FLIGHT, McapWriter as CellMcapWriter
from cell.bag.rosbag2_yaml import load_yaml
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped, TwistStamped
from hypothesis import given, settings, strategies as st
from mcap.reader import make_reader, NonSeekingReader
from mcap.writer import CompressionType, Writer as McapWriter
import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from rosbags.rosbag2 import Reader as RosbagsReader
from rosbags.rosbag2 import StoragePlugin, Writer as RosbagsWriter
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension
from visualization_msgs.msg import Marker, MarkerArray, UVCoordinate
import yaml

T0 = 1_750_000_000_000_000_000
STREAM = QosProfile(depth=100)
LATEST = QosProfile(depth=10, durability='transient_local')


def joint_state(i: int) -> JointState:
    msg = JointState(name=[f'joint_a{k}' for k in range(1, 7)],
                     position=[i * 1e-3 + k for k in range(6)],
                     velocity=[0.5 * k for k in range(6)], effort=[float(i)] * 6)
    msg.header.stamp = Time(sec=i // 1000, nanosec=(i % 1000) * 1_000_000)
    msg.header.frame_id = 'world'
    return msg


def pose(i: int) -> PoseStamped:
    msg = PoseStamped()
    msg.header.frame_id = 'world'
    msg.pose.position.x = float(i)
    msg.pose.orientation.w = 1.0
    return msg


def twist(i: int) -> TwistStamped:
    msg = TwistStamped()
    msg.twist.angular.z = -float(i)
    return msg


def array(i: int) -> Float64MultiArray:
    msg = Float64MultiArray(data=[float(i), 0.25, -1.5])
    msg.layout.dim = [MultiArrayDimension(label='x', size=3, stride=3)]
    return msg


def markers(i: int) -> MarkerArray:
    out = MarkerArray()
    for k in range(3):
        m = Marker(ns='sphere', id=k, type=Marker.SPHERE, text=f'obstacle {i}',
                   points=[pose(k).pose.position], frame_locked=True)
        m.header.frame_id = 'world'
        m.scale.x = m.scale.y = m.scale.z = 0.1 * (k + 1)
        m.color.a = 1.0
        m.colors = [m.color]
        m.mesh_file.data = [1, 2, 3]
        m.mesh_file.filename = 'x.stl'
        m.texture.data = [7]
        m.texture.format = 'png'
        m.uv_coordinates = [UVCoordinate(u=0.5, v=0.25)]
        out.markers.append(m)
    return out


def diagnostics(i: int) -> DiagnosticArray:
    return DiagnosticArray(status=[DiagnosticStatus(
        level=DiagnosticStatus.WARN, name='x', message=f'tick {i}', hardware_id='h',
        values=[KeyValue(key='i', value=str(i))])])


def clock(i: int) -> Clock:
    return Clock(clock=Time(sec=i, nanosec=7))


TOPICS = {  # name: (type, factory, qos, period [ns])
    '/clock': ('rosgraph_msgs/msg/Clock', clock, QosProfile(), 1_000_000),
    '/leader/joint_states': ('sensor_msgs/msg/JointState', joint_state, STREAM, 1_000_000),
    '/leader/ee_pose': ('geometry_msgs/msg/PoseStamped', pose, STREAM, 1_000_000),
    '/leader/ee_twist': ('geometry_msgs/msg/TwistStamped', twist, STREAM, 1_000_000),
    '/plant/clearance': ('std_msgs/msg/Float64MultiArray', array, STREAM, 1_000_000),
    '/camera/obstacles': ('visualization_msgs/msg/MarkerArray', markers, LATEST, 33_000_000),
    '/diagnostics': ('diagnostic_msgs/msg/DiagnosticArray', diagnostics, LATEST, 1_000_000_000),
}


def write_bag(path: Path, duration_ns: int = 1_000_000_000, **kwargs: Any) -> dict[str, list]:
    """Write every topic of TOPICS for ``duration_ns``; per topic (time, message, bytes)."""
    written: dict[str, list] = {name: [] for name in TOPICS}
    events = []
    for name, (_type, make, _qos, period) in TOPICS.items():
        for k, t in enumerate(range(0, duration_ns, period)):
            events.append((T0 + t, name, k, make(k)))
    events.sort(key=lambda e: (e[0], e[1]))
    with BagWriter(path, **kwargs) as bag:
        for name, (type_name, _make, qos, _period) in TOPICS.items():
            bag.add_topic(name, type_name, qos_yaml=qos_profiles_to_yaml([qos]))
        for t, name, _k, msg in events:
            data = serialize_message(msg)
            bag.write(name, data, t)
            written[name].append((t, msg, data))
    return written


def ros_py(value: Any) -> Any:
    """An rclpy message as plain Python (dicts, lists, numbers, strings, bytes)."""
    if hasattr(value, 'get_fields_and_field_types'):
        return {f: (getattr(value, f)[0] if kind == 'octet' else ros_py(getattr(value, f)))
                for f, kind in value.get_fields_and_field_types().items()}
    if isinstance(value, (bytes, bytearray)):
        return list(value)
    if isinstance(value, (list, tuple)) or hasattr(value, 'tolist'):
        return [ros_py(v) for v in value]
    if hasattr(value, 'typecode'):  # array.array
        return [ros_py(v) for v in value]
    return value


def rosbags_py(value: Any) -> Any:
    """A rosbags message as plain Python."""
    if dataclasses.is_dataclass(value):
        names = [f[0] for f in jazzy_typestore().fielddefs[value.__msgtype__][1]]
        return {name: rosbags_py(getattr(value, name)) for name in names}
    if isinstance(value, np.ndarray):
        return [rosbags_py(v) for v in value.tolist()]
    if isinstance(value, (list, tuple)):
        return [rosbags_py(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value


def test_round_trip_read_by_rosbags(tmp_path: Path) -> None:
    bag = tmp_path / 'run'
    written = write_bag(bag, chunk_size=64 * 1024)
    store = jazzy_typestore()
    with RosbagsReader(bag) as reader:
        assert reader.ros_distro == 'jazzy'
        got: dict[str, list] = {name: [] for name in TOPICS}
        for conn, stamp, data in reader.messages():
            got[conn.topic].append((stamp, store.deserialize_cdr(data, conn.msgtype)))
        for conn in reader.connections:
            qos = conn.ext.offered_qos_profiles
            assert len(qos) == 1
            assert qos[0].depth == TOPICS[conn.topic][2].depth
            assert qos[0].durability.name.lower() == TOPICS[conn.topic][2].durability
            assert conn.msgdef.data == store.generate_msgdef(conn.msgtype, ros_version=2)[0]
    for name, originals in written.items():
        assert len(got[name]) == len(originals) > 0, name
        for (t, original, _data), (stamp, decoded) in zip(originals, got[name]):
            assert stamp == t
            assert rosbags_py(decoded) == ros_py(original), name


def test_metadata_is_rosbag2_v9(tmp_path: Path) -> None:
    bag = tmp_path / 'run'
    written = write_bag(bag, duration_ns=100_000_000)
    doc = yaml.safe_load((bag / 'metadata.yaml').read_text())
    info = doc['rosbag2_bagfile_information']
    total = sum(len(v) for v in written.values())
    first = min(e[0] for v in written.values() for e in v)
    last = max(e[0] for v in written.values() for e in v)
    assert info['version'] == 9
    assert info['storage_identifier'] == 'mcap'
    assert info['ros_distro'] == 'jazzy'
    assert info['compression_format'] == '' and info['compression_mode'] == ''
    assert info['message_count'] == total
    assert info['starting_time'] == {'nanoseconds_since_epoch': first}
    assert info['duration'] == {'nanoseconds': last - first}
    assert info['relative_file_paths'] == ['run_0.mcap']
    assert info['files'][0]['path'] == 'run_0.mcap'
    assert info['files'][0]['message_count'] == total
    store = jazzy_typestore()
    by_name = {t['topic_metadata']['name']: t for t in info['topics_with_message_count']}
    assert set(by_name) == set(TOPICS)
    for name, entry in by_name.items():
        meta = entry['topic_metadata']
        assert entry['message_count'] == len(written[name])
        assert meta['type'] == TOPICS[name][0]
        assert meta['serialization_format'] == 'cdr'
        assert meta['type_description_hash'] == store.hash_rihs01(meta['type'])
        assert meta['type_description_hash'].startswith('RIHS01_')
        (profile,) = meta['offered_qos_profiles']
        assert profile['history'] == 'keep_last'
        assert profile['reliability'] == 'reliable'
        assert profile['depth'] == TOPICS[name][2].depth
        assert profile['deadline'] == {'sec': 9223372036, 'nsec': 854775807}


def test_mcap_file_is_ros2_profile_with_full_schemas(tmp_path: Path) -> None:
    bag = tmp_path / 'run'
    write_bag(bag, duration_ns=50_000_000)
    with open(bag / 'run_0.mcap', 'rb') as f:
        reader = make_reader(f, validate_crcs=True)
        assert reader.get_header().profile == 'ros2'
        summary = reader.get_summary()
        assert summary is not None and summary.chunk_indexes
        assert {c.compression for c in summary.chunk_indexes} == {'zstd'}
        schemas = {s.name: s for s in summary.schemas.values()}
        js = schemas['sensor_msgs/msg/JointState']
        assert js.encoding == 'ros2msg'
        text = js.data.decode()
        assert 'MSG: std_msgs/Header' in text and 'MSG: builtin_interfaces/Time' in text
        for chan in summary.channels.values():
            assert chan.message_encoding == 'cdr'
            assert chan.metadata['topic_type_hash'].startswith('RIHS01_')
            assert 'reliability: reliable' in chan.metadata['offered_qos_profiles']
        names = [m.name for m in reader.iter_metadata()]
        assert names == ['rosbag2']


def test_bag_reader_dir_bare_mcap_and_db3_agree(tmp_path: Path) -> None:
    bag = tmp_path / 'run'
    written = write_bag(bag, duration_ns=200_000_000, chunk_size=8 * 1024)
    # The bytes written, not a second serialize_message: rclpy leaves CDR padding bytes
    # uninitialized, so serializing the same message twice can differ in them.
    expected = sorted(((t, n, data) for n, v in written.items() for t, _m, data in v),
                      key=lambda e: e[0])
    db3 = tmp_path / 'db3bag'
    with BagReader(bag) as reader, RosbagsWriter(db3, version=9,
                                                 storage_plugin=StoragePlugin.SQLITE3) as out:
        conns = {name: out.add_connection(name, info.type_name, typestore=jazzy_typestore())
                 for name, info in reader.topics.items()}
        for msg in reader:
            out.write(conns[msg.topic], msg.log_time_ns, msg.data)
    sources = [bag, bag / 'run_0.mcap', next(db3.glob('*.db3')), db3]
    for source in sources:
        with BagReader(source) as reader:
            assert not reader.truncated
            assert reader.message_count == len(expected)
            assert reader.start_time_ns == expected[0][0]
            assert reader.end_time_ns == expected[-1][0]
            got = [(m.log_time_ns, m.topic, m.data) for m in reader.messages()]
            assert [g[0] for g in got] == sorted(g[0] for g in got), source
            assert sorted(got) == sorted(expected), source
            only = list(reader.messages(['leader/ee_pose', '/clock']))
            assert {m.topic for m in only} == {'/leader/ee_pose', '/clock'}
            assert len(only) == len(written['/leader/ee_pose']) + len(written['/clock'])
            assert all(m.type_name == TOPICS[m.topic][0] for m in only)
            window = list(reader.messages(start_ns=T0 + 10_000_000, stop_ns=T0 + 20_000_000))
            assert window and all(T0 + 10_000_000 <= m.log_time_ns < T0 + 20_000_000
                                  for m in window)
    with BagReader(bag) as reader:
        assert reader.topics['/camera/obstacles'].offered_qos == (LATEST,)
        assert reader.ros_distro == 'jazzy'


@pytest.mark.parametrize('fraction', [0.999, 0.5, 0.1])
def test_truncated_mcap_yields_complete_chunks(tmp_path: Path, fraction: float) -> None:
    full = tmp_path / 'full'
    write_bag(full, duration_ns=300_000_000, chunk_size=16 * 1024)
    with BagReader(full) as reader:
        original = [(m.log_time_ns, m.topic, m.data) for m in reader]
    cut = tmp_path / 'cut'
    shutil.copytree(full, cut)
    mcap = cut / 'full_0.mcap'
    size = mcap.stat().st_size
    with open(mcap, 'r+b') as f:
        f.truncate(int(size * fraction))
    with pytest.raises(Exception):
        with RosbagsReader(cut) as reader:  # rosbags needs the footer
            list(reader.messages())
    for source in (cut, mcap):
        with BagReader(source) as reader:
            assert reader.truncated
            assert any('truncated' in w for w in reader.warnings)
            got = [(m.log_time_ns, m.topic, m.data) for m in reader]
        # A cut in the summary section loses nothing; a cut in the data loses the last chunk.
        assert 0 < len(got) <= len(original) if fraction > 0.99 else 0 < len(got) < len(original)
        assert len(got) == reader.message_count
        # Complete chunks only: every message recovered is an original one.
        assert set(got) <= set(original)
        assert [g[0] for g in got] == sorted(g[0] for g in got)
    fixed = tmp_path / 'fixed'
    assert recover_bag(cut, fixed) == len(got)
    with RosbagsReader(fixed) as reader:
        assert reader.message_count == len(got)


def test_bad_bags_raise_bag_error_naming_the_path(tmp_path: Path) -> None:
    empty = tmp_path / 'empty.mcap'
    empty.write_bytes(b'')
    garbage = tmp_path / 'garbage.mcap'
    garbage.write_bytes(os.urandom(4096))
    no_meta = tmp_path / 'no_meta'
    no_meta.mkdir()
    bad_yaml = tmp_path / 'bad_yaml'
    bad_yaml.mkdir()
    (bad_yaml / 'metadata.yaml').write_text('rosbag2_bagfile_information: [unclosed')
    missing_file = tmp_path / 'missing_file'
    write_bag(missing_file, duration_ns=10_000_000)
    (missing_file / 'missing_file_0.mcap').unlink()
    cases = {
        tmp_path / 'nope': 'no such file',
        empty: 'empty',
        garbage: 'neither an MCAP',
        no_meta: 'not a bag',
        bad_yaml: 'metadata',
        missing_file: 'missing',
    }
    for path, words in cases.items():
        with pytest.raises(BagError) as err:
            BagReader(path)
        assert str(path) in str(err.value) and words in str(err.value), err.value


def test_corrupt_chunk_in_complete_file_raises_while_reading(tmp_path: Path) -> None:
    bag = tmp_path / 'run'
    write_bag(bag, duration_ns=100_000_000, compression='none', chunk_size=4096)
    mcap = bag / 'run_0.mcap'
    with open(mcap, 'rb') as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    victim = chunks[len(chunks) // 2]
    data = bytearray(mcap.read_bytes())
    middle = victim.chunk_start_offset + victim.chunk_length // 2
    data[middle:middle + 64] = bytes(64)
    mcap.write_bytes(bytes(data))
    with pytest.raises(BagError) as err:
        with BagReader(mcap) as reader:
            list(reader)
    assert str(mcap) in str(err.value)


def test_bag_errors_survive_pickling() -> None:
    """A BagError crosses a process boundary (a multiprocessing pipe) unchanged."""
    for err in (BagError('/a/b', 'disk full'), BagConfigError('chunk_size', 3, 'too small')):
        copy = pickle.loads(pickle.dumps(err))
        assert type(copy) is type(err) and str(copy) == str(err)
        assert (copy.path, copy.reason) == (err.path, err.reason)
    assert (copy.field, copy.value) == ('chunk_size', 3)


def test_writer_config_is_validated(tmp_path: Path) -> None:
    with pytest.raises(BagConfigError) as err:
        BagWriter(tmp_path / 'a', compression='gzip')
    assert err.value.field == 'compression'
    with pytest.raises(BagConfigError) as err:
        BagWriter(tmp_path / 'b', flush_period_s=0.0)
    assert err.value.field == 'flush_period_s'
    (tmp_path / 'c').mkdir()
    (tmp_path / 'c' / 'x').write_text('x')
    with pytest.raises(BagError, match='exists'):
        BagWriter(tmp_path / 'c')
    with BagWriter(tmp_path / 'd') as bag:
        bag.add_topic('/x', 'std_msgs/msg/Float64MultiArray')
        with pytest.raises(BagError, match='not added'):
            bag.write('/y', b'', 0)
        with pytest.raises(BagError, match='already recorded'):
            bag.add_topic('/x', 'sensor_msgs/msg/JointState')
        with pytest.raises(BagError, match='typestore'):
            bag.add_topic('/z', 'nope_msgs/msg/Nope')


TYPES = ['sensor_msgs/msg/JointState', 'rosgraph_msgs/msg/Clock',
         'std_msgs/msg/Float64MultiArray']  # of the channels of _random_messages


def _random_messages(n: int) -> list[tuple[int, bytes, int]]:
    """(channel index 0-2, payload, log time [ns]): ~9 per 1 ms tick, sizes 0-300 bytes."""
    rng = np.random.default_rng(1)
    return [(int(rng.integers(0, 3)),
             rng.integers(0, 256, int(rng.integers(0, 300)), dtype=np.uint8).tobytes(),
             T0 + 1_000_000 * (k // 9) + int(rng.integers(0, 400_000))) for k in range(n)]


CHUNK_WRITER = 'cell.bag chunk writer'  # the worker thread's name


def _chunk_writers() -> list[threading.Thread]:
    """Live chunk writer threads (after giving any that is ending a moment to end)."""
    threads = [t for t in threading.enumerate() if t.name == CHUNK_WRITER]
    for thread in threads:
        thread.join(timeout=5.0)
    return [t for t in threads if t.is_alive()]


COMPRESSIONS = {'zstd': CompressionType.ZSTD, 'lz4': CompressionType.LZ4,
                'none': CompressionType.NONE}  # our names: mcap's Writer's


def _mcap_file(events: list[tuple[int, bytes, int]], batches: list[int], flushes: set[int], *,
               compression: str, writer: str, extras: bool = True) -> bytes:
    """An MCAP file of ``events``: mcap's own ``Writer.add_message`` or our writer's batches.

    ``writer``: ``mcap`` (the reference: mcap's public ``Writer``, its defaults), ``caller``
    (batches, chunks written on the calling thread) or ``worker`` (batches, chunks written on
    the background thread). ``batches``: batch sizes; ``flushes``: flush after these batches.
    With ``extras``, channels carry rosbag2's metadata, a second schema and a fourth channel
    (no messages) are registered after the first batch, so they land in a later chunk, and a
    ``rosbag2`` metadata record ends the data section, as ``BagWriter.close`` writes it.
    """
    stream = io.BytesIO()
    if writer == 'mcap':
        out: Any = McapWriter(stream, chunk_size=4096, compression=COMPRESSIONS[compression])
    else:
        out = CellMcapWriter(stream, chunk_size=4096, compression=compression,
                             background=writer == 'worker')
    out.start(profile='ros2', library='test')
    sid = out.register_schema('std_msgs/msg/Empty', 'ros2msg', b'')
    for i in range(3):
        out.register_channel(f'/t{i}', 'cdr', sid, {
            'offered_qos_profiles': qos_profiles_to_yaml([STREAM]),
            'topic_type_hash': f'RIHS01_{i:064x}'} if extras else {})
    k = 0
    for b, size in enumerate(batches):
        batch = [(i + 1, d, t, t + 5, k + j) for j, (i, d, t) in enumerate(events[k:k + size])]
        if writer == 'mcap':
            for cid, data, log_time, publish_time, sequence in batch:
                out.add_message(cid, log_time, data, publish_time, sequence)
        else:
            out.add_messages(batch)
        k += size
        if b == 0 and extras:
            late = out.register_schema('rosgraph_msgs/msg/Clock', 'ros2msg', b'time clock')
            assert out.register_channel('/late', 'cdr', late) == 4
        if b in flushes:
            out.flush()
    if extras:
        out.add_metadata('rosbag2', {'serialized_metadata': 'version: 9\n', 'ünï': 'cödé'})
    out.finish()
    assert not _chunk_writers()
    return stream.getvalue()


@pytest.mark.parametrize('compression', list(COMPRESSIONS))
def test_batched_mcap_path_writes_the_bytes_of_add_message(compression: str) -> None:
    """CellMcapWriter.add_messages against mcap's own (public) Writer.add_message: the same file.

    Chunks written on the calling thread or on the worker; batches of 1 to 200 messages (a
    chunk holds ~25, so chunks close inside batches, several per batch); flushes between.
    """
    events = _random_messages(3000)
    rng = np.random.default_rng(2)
    batches = []
    while sum(batches) < len(events):
        batches.append(int(rng.choice([1, 9, 9, 9, 40, 200])))
    flushes = set(rng.choice(len(batches), 8, replace=False).tolist())
    files = {w: _mcap_file(events, batches, flushes, compression=compression, writer=w)
             for w in ('mcap', 'caller', 'worker')}
    assert files['caller'] == files['mcap']
    assert files['worker'] == files['mcap']
    reader = make_reader(io.BytesIO(files['worker']), validate_crcs=True)
    summary = reader.get_summary()
    assert summary is not None and len(summary.chunk_indexes) > 50
    names = {'none': '', 'lz4': 'lz4', 'zstd': 'zstd'}
    assert {c.compression for c in summary.chunk_indexes} == {names[compression]}
    assert summary.statistics.message_count == len(events)
    assert [m.metadata for m in reader.iter_metadata()] == [
        {'serialized_metadata': 'version: 9\n', 'ünï': 'cödé'}]
    expected = sorted(((t, i + 1, d) for i, d, t in events), key=lambda e: e[0])
    assert [(m.log_time, c.id, m.data) for _s, c, m in reader.iter_messages()] == expected
    streamed = NonSeekingReader(io.BytesIO(files['worker']), validate_crcs=True)
    assert [(m.log_time, c.id, m.data) for _s, c, m in streamed.iter_messages(
        log_time_order=False)] == [(t, i + 1, d) for i, d, t in events]


def test_cell_bag_does_not_use_the_mcap_writer() -> None:
    """The writer packs MCAP itself: importing cell.bag and writing a bag loads no mcap.writer."""
    script = textwrap.dedent('''
        import sys, tempfile
        from cell.bag import BagWriter
        with tempfile.TemporaryDirectory() as tmp, BagWriter(tmp + '/b', chunk_size=4096) as bag:
            bag.write_batch([(bag.add_topic('/x', 'rosgraph_msgs/msg/Clock'), bytes(8), 1)])
        print(sorted(m for m in sys.modules if m.startswith('mcap.writer')))
    ''')
    proc = subprocess.run([sys.executable, '-c', script], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout == '[]\n'


@settings(max_examples=30, deadline=None)
@given(sizes=st.lists(st.integers(1, 120), min_size=1, max_size=40),
       flush_every=st.integers(1, 50), compression=st.sampled_from(list(COMPRESSIONS)))
def test_worker_writes_the_bytes_of_add_message_for_any_batching(
        sizes: list[int], flush_every: int, compression: str) -> None:
    """Law: however the messages are batched and flushed, the worker writes mcap's file."""
    events = _random_messages(sum(sizes))
    flushes = set(range(flush_every - 1, len(sizes), flush_every))
    reference = _mcap_file(events, sizes, flushes, compression=compression, writer='mcap')
    assert _mcap_file(events, sizes, flushes, compression=compression,
                      writer='worker') == reference


def test_write_batch_equals_write_and_rejects_unknown_channels(tmp_path: Path) -> None:
    """One batch per tick or one write per message: the same bag; bad ids write nothing."""
    events = _random_messages(2000)
    for name in ('single', 'batch'):
        with BagWriter(tmp_path / name / 'run', chunk_size=4096, flush_period_s=3600.0) as bag:
            cids = [bag.add_topic(f'/t{i}', t) for i, t in enumerate(TYPES)]
            if name == 'single':
                for i, d, t in events:
                    bag.write(f'/t{i}', d, t)
                continue
            for k in range(0, len(events), 9):
                bag.write_batch([(cids[i], d, t) for i, d, t in events[k:k + 9]])
            before = bag.message_count
            for bad in (0, 4, '/t0'):
                with pytest.raises(BagError, match='not added'):
                    bag.write_batch([(cids[0], b'x', T0), (bad, b'y', T0)])
            assert bag.message_count == before == len(events)
        with pytest.raises(BagError, match='closed'):
            bag.write_batch([(1, b'x', T0)])
    for file in ('run_0.mcap', 'metadata.yaml'):
        single = (tmp_path / 'single' / 'run' / file).read_bytes()
        assert (tmp_path / 'batch' / 'run' / file).read_bytes() == single
    # metadata.yaml (libyaml's emitter and parser when present): PyYAML's own text and data
    text = (tmp_path / 'single' / 'run' / 'metadata.yaml').read_text()
    assert text == yaml.safe_dump(yaml.safe_load(text), sort_keys=False)
    assert load_yaml(text) == yaml.safe_load(text)


def _write_ticks(path: Path, events: list[tuple[int, bytes, int]], *, background: bool,
                 compression: str, flush_at: set[int]) -> None:
    """Write ``events`` in batches of 1 to 60 messages; flush after the batches in flush_at."""
    sizes = itertools.cycle([9, 9, 1, 60, 9, 23])
    with BagWriter(path, compression=compression, chunk_size=4096, flush_period_s=3600.0,
                   _background=background) as bag:
        cids = [bag.add_topic(f'/t{i}', t) for i, t in enumerate(TYPES)]
        k = 0
        for b, size in enumerate(sizes):
            if k >= len(events):
                break
            bag.write_batch([(cids[i], d, t) for i, d, t in events[k:k + size]])
            k += size
            if b in flush_at:
                bag.flush()
        assert bag.flush_count == len(flush_at)


@pytest.mark.parametrize('compression', ['zstd', 'lz4', 'none'])
def test_background_writer_writes_the_bag_of_the_caller_thread_writer(
        tmp_path: Path, compression: str) -> None:
    """The chunk writer thread changes no byte of the bag; rosbags and BagReader read it."""
    events = _random_messages(3000)
    flush_at = {3, 40, 41, 97, 150}
    for name, background in (('caller', False), ('worker', True)):
        _write_ticks(tmp_path / name / 'run', events, background=background,
                     compression=compression, flush_at=flush_at)
        assert not _chunk_writers()
    for file in ('run_0.mcap', 'metadata.yaml'):
        caller = (tmp_path / 'caller' / 'run' / file).read_bytes()
        assert (tmp_path / 'worker' / 'run' / file).read_bytes() == caller, file
    bag = tmp_path / 'worker' / 'run'
    with open(bag / 'run_0.mcap', 'rb') as f:
        chunks = make_reader(f, validate_crcs=True).get_summary().chunk_indexes
    assert len(chunks) > 100
    expected = sorted(((t, f'/t{i}', d) for i, d, t in events), key=lambda e: e[0])
    with BagReader(bag) as reader:
        assert not reader.truncated
        assert [(m.log_time_ns, m.topic, m.data) for m in reader] == expected
    with RosbagsReader(bag) as reader:
        got = [(t, c.topic, bytes(d)) for c, t, d in reader.messages()]
    assert sorted(got, key=lambda e: e[0]) == expected


def _fail_writes(bag: BagWriter, how: str, stack: contextlib.ExitStack) -> None:
    """Make the ``.mcap``'s writes fail from now on: disk full, or a file size limit."""
    if how == 'disk full':  # the file descriptor now writes to /dev/full (ENOSPC)
        full = os.open('/dev/full', os.O_WRONLY)
        os.dup2(full, bag._file.fileno())
        os.close(full)
    else:  # the file may grow by 300 kB more (then EFBIG; Python ignores SIGXFSZ)
        limits = resource.getrlimit(resource.RLIMIT_FSIZE)
        resource.setrlimit(resource.RLIMIT_FSIZE,
                           (bag.mcap_path.stat().st_size + 300_000, limits[1]))
        stack.callback(resource.setrlimit, resource.RLIMIT_FSIZE, limits)


@pytest.mark.parametrize('background', [True, False], ids=['worker', 'caller'])
@pytest.mark.parametrize('how', ['disk full', 'file size limit'])
def test_failed_chunk_write_raises_bag_error_and_leaves_the_flushed_bag(
        tmp_path: Path, how: str, background: bool) -> None:
    """A chunk that cannot be written: BagError on the next calls, the last flush's bag kept.

    The error (raised on the worker or on the caller's thread) comes back as BagError from
    write, and from every later write, flush and close; no thread is left; the ``.mcap`` is
    cut after the last chunk written whole (the flush's) and reads back with every message
    written before the flush.
    """
    rng = np.random.default_rng(3)  # (incompressible payloads: compressed chunks are full)
    path = tmp_path / 'run'
    bag = BagWriter(path, chunk_size=1_500_000, flush_period_s=3600.0,
                    _background=background)
    with contextlib.ExitStack() as stack:
        stack.callback(_close_quietly, bag)
        cid = bag.add_topic('/x', 'std_msgs/msg/Float64MultiArray')
        ticks = ([(cid, rng.bytes(1000), T0 + k * 1_000_000) for _ in range(10)]
                 for k in itertools.count())
        written = []
        for _ in range(100):
            written += next(ticks)
            bag.write_batch(written[-10:])
        bag.flush()
        size = bag.mcap_path.stat().st_size
        meta = (path / 'metadata.yaml').read_bytes()
        _fail_writes(bag, how, stack)
        with pytest.raises(BagError, match='writing a chunk failed') as err:
            for _ in range(1000):  # 10 MB: the first full chunk cannot be written
                bag.write_batch(next(ticks))
        assert isinstance(err.value.__cause__, OSError)
        assert str(bag.mcap_path) in str(err.value)
        assert not _chunk_writers()  # the worker ended with the error
        for call in (lambda: bag.write_batch(next(ticks)), lambda: bag.write('/x', b'', T0),
                     bag.flush, lambda: bag.add_topic('/y', 'rosgraph_msgs/msg/Clock'),
                     bag.close):
            with pytest.raises(BagError, match='writing a chunk failed'):
                call()
        bag.close()  # (closed now: a no-op)
    assert not _chunk_writers()
    assert bag.mcap_path.stat().st_size == size
    assert (path / 'metadata.yaml').read_bytes() == meta
    with BagReader(path) as reader:
        assert reader.truncated
        assert [m.data for m in reader] == [data for _cid, data, _t in written]


def _close_quietly(bag: BagWriter) -> None:
    """Close a writer whatever happened to it (a test that failed half-way)."""
    with contextlib.suppress(BagError):
        bag.close()


def test_no_chunk_writer_outlives_its_writer(tmp_path: Path) -> None:
    """The thread starts with the first full chunk and has ended after close, also on error."""
    events = _random_messages(2000)
    with BagWriter(tmp_path / 'a', chunk_size=4096) as bag:
        cid = bag.add_topic('/x', 'std_msgs/msg/Float64MultiArray')
        assert not _chunk_writers()
        bag.write_batch([(cid, d, t) for _i, d, t in events])
        assert len(_chunk_writers()) == 1
    assert not _chunk_writers()
    with pytest.raises(ZeroDivisionError):
        with BagWriter(tmp_path / 'b', chunk_size=4096) as bag:
            cid = bag.add_topic('/x', 'std_msgs/msg/Float64MultiArray')
            bag.write_batch([(cid, d, t) for _i, d, t in events])
            1 / 0
    assert not _chunk_writers()
    with BagReader(tmp_path / 'b') as reader:  # closed properly on the way out
        assert not reader.truncated and reader.message_count == len(events)


def test_interpreter_exits_with_an_unclosed_writer(tmp_path: Path) -> None:
    """The worker is a daemon thread: a program that forgets close() still exits."""
    script = textwrap.dedent('''
        import sys
        from cell.bag import BagWriter
        bag = BagWriter(sys.argv[1], chunk_size=4096)
        cid = bag.add_topic('/x', 'std_msgs/msg/Float64MultiArray')
        bag.write_batch([(cid, bytes(1000), k) for k in range(100)])
        print('written', flush=True)
    ''')
    proc = subprocess.run([sys.executable, '-c', script, str(tmp_path / 'bag')],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0 and proc.stdout == 'written\n', proc.stderr


class _GatedStream(io.BytesIO):
    """A stream whose writes wait while ``gate`` is clear (a stalled disk)."""

    def __init__(self) -> None:
        super().__init__()
        self.gate = threading.Event()
        self.gate.set()

    def write(self, data: Any) -> int:
        self.gate.wait()
        return super().write(data)


def test_chunks_in_flight_are_bounded() -> None:
    """While the disk stalls, the caller waits once CHUNKS_IN_FLIGHT chunks are queued."""
    events = _random_messages(3000)
    stream = _GatedStream()
    writer = CellMcapWriter(stream, chunk_size=4096, compression='zstd')
    writer.start(profile='ros2', library='test')
    sid = writer.register_schema('std_msgs/msg/Empty', 'ros2msg', b'')
    for i in range(3):
        writer.register_channel(f'/t{i}', 'cdr', sid)
    stream.gate.clear()
    written = [0]

    def produce() -> None:
        for k in range(0, len(events), 9):
            writer.add_messages([(i + 1, d, t, t + 5, k + j)
                                 for j, (i, d, t) in enumerate(events[k:k + 9])])
            written[0] = k + 9

    producer = threading.Thread(target=produce)
    producer.start()
    try:
        seen, deadline = -1, time.monotonic() + 10.0
        while written[0] != seen and time.monotonic() < deadline:  # until it stops
            seen = written[0]
            time.sleep(0.2)
        assert producer.is_alive() and 0 < written[0] < len(events)
        # one chunk being written, two queued, the fourth waiting to be queued
        assert writer.stats.chunk_count == CHUNKS_IN_FLIGHT + 1
    finally:
        stream.gate.set()
        producer.join()
    writer.finish()
    assert not _chunk_writers()
    assert stream.getvalue() == _mcap_file(events, [9] * (len(events) // 9 + 1), set(),
                                           compression='zstd', writer='mcap', extras=False)


KILL_SCRIPT = textwrap.dedent('''
    import sys, time
    from cell.bag import BagWriter, QosProfile, qos_profiles_to_yaml
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState
    bag = BagWriter(sys.argv[1], flush_period_s=0.25, chunk_size=256 * 1024)
    bag.add_topic('/leader/joint_states', 'sensor_msgs/msg/JointState',
                  qos_yaml=qos_profiles_to_yaml([QosProfile(depth=100)]))
    print('started', flush=True)
    flushes, i, start = 0, 0, time.monotonic()
    while True:
        msg = JointState(name=['a'], position=[float(i)], velocity=[0.0], effort=[0.0])
        bag.write('/leader/joint_states', serialize_message(msg), time.time_ns())
        i += 1
        if bag.flush_count != flushes:
            flushes = bag.flush_count
            print('flushed', i, round(time.monotonic() - start, 3), flush=True)
        if i % 20 == 0:
            time.sleep(0.001)  # ~15 k msg/s
''')


def test_sigkilled_writer_leaves_a_readable_bag(tmp_path: Path) -> None:
    bag = tmp_path / 'killed'
    proc = subprocess.Popen([sys.executable, '-c', KILL_SCRIPT, str(bag)],
                            stdout=subprocess.PIPE, text=True)
    flushed_at = 0
    try:
        assert proc.stdout is not None
        assert proc.stdout.readline().strip() == 'started'
        start = time.monotonic()
        while time.monotonic() - start < 1.6:
            line = proc.stdout.readline()
            assert line.startswith('flushed'), line
            flushed_at = int(line.split()[1])
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
    assert proc.returncode == -signal.SIGKILL
    assert flushed_at > 1000
    with BagReader(bag) as reader:
        assert reader.truncated
        messages = list(reader)
    assert len(messages) >= flushed_at
    positions = [deserialize_message(m.data, JointState).position[0] for m in messages]
    assert positions == [float(i) for i in range(len(messages))]
    store = jazzy_typestore()
    assert store.deserialize_cdr(messages[-1].data, 'sensor_msgs/msg/JointState').position[0] \
        == len(messages) - 1
    # metadata.yaml was rewritten at the last flush, so rosbag2 tools see the bag.
    info = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert flushed_at <= info['message_count'] <= len(messages)
    # mcap's own streaming reader reads the same complete chunks before it hits the cut.
    seen = 0
    with open(bag / 'killed_0.mcap', 'rb') as f, pytest.raises(Exception):
        for _schema, _channel, _msg in NonSeekingReader(f).iter_messages(log_time_order=False):
            seen += 1
    assert seen >= flushed_at
    fixed = tmp_path / 'fixed'
    assert recover_bag(bag, fixed) == len(messages)
    with RosbagsReader(fixed) as reader:
        assert reader.message_count == len(messages)
