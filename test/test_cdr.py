"""The CDR codecs (cell.cdr) against rclpy's own serializer, the independent reference."""

from __future__ import annotations

from geometry_msgs.msg import AccelStamped, PoseStamped, TwistStamped
from hypothesis import given, settings, strategies as st
import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from geometry_msgs.msg import Point
from sensor_msgs.msg import JointState
from std_msgs.msg import ColorRGBA, Float64MultiArray
from visualization_msgs.msg import Marker, MarkerArray

from cell import cdr
from cell.conversions import (
    accel_msg, array_msg, clock_msg, ConversionError, joint_state_arrays, joint_state_msg,
    marker_record, markers_to_obstacles, obstacles_from_records, observation_record,
    observation_to_marker, pose_msg, tool_state_from_msgs, twist_msg)
from cell.core.observation import ObstacleObservation
from cell.core.scenario import list_scenarios, load_scenario
from cell.core.sync_reference import ToolState
from cell.core.records import CONTROLLER_STATE_FIELDS, layout_label
from cell.core.transforms import matrix_to_quat, rpy_to_matrix

JOINTS = [f'joint_a{i}' for i in range(1, 7)]
finite = st.floats(-1e6, 1e6, allow_nan=False)
vec6 = st.lists(finite, min_size=6, max_size=6)
stamps = st.integers(0, 2 ** 31 * 10 ** 9 - 1)


def _same_bytes(ours: bytes, msg) -> None:
    """Our bytes equal rclpy's serialization of ``msg`` except in alignment gaps.

    rclpy leaves its padding uninitialised, so a differing byte is allowed where ours is
    zero; rclpy reading our bytes back must give ``msg`` exactly (a differing value byte
    would change it).
    """
    theirs = serialize_message(msg)
    assert len(ours) == len(theirs)
    diff = [i for i in range(len(ours)) if ours[i] != theirs[i]]
    assert all(ours[i] == 0 for i in diff), diff
    assert deserialize_message(ours, type(msg)) == msg


@settings(max_examples=100, deadline=None)
@given(t=stamps, p=vec6, v=vec6, e=vec6)
def test_joint_state_bytes_equal_rclpy(t, p, v, e):
    """encode matches serialize_message(joint_state_msg(...)); decode joint_state_arrays."""
    codec = cdr.JointStateCodec(JOINTS)
    raw = codec.encode(t, np.array(p), v, e)
    _same_bytes(raw, joint_state_msg(t, JOINTS, p, v, e))
    # three arrays (the per-tick fast path) and lists (the general path): the same bytes
    assert codec.encode(t, np.array(p), np.array(v), np.array(e)) == raw
    ref = joint_state_arrays(deserialize_message(raw, JointState), JOINTS)
    got = codec.decode(raw)
    assert got.stamp_ns == ref.stamp_ns == t
    for a, b in zip(got[1:], ref[1:]):
        np.testing.assert_array_equal(a, b)


def test_joint_state_general_path_reorders_and_validates():
    """Other joint order and frame id: the general parser, same results and errors."""
    codec = cdr.JointStateCodec(JOINTS)
    msg = joint_state_msg(7, JOINTS[::-1], np.arange(6.0), np.arange(6.0) * 2)
    msg.header.frame_id = 'base'
    raw = serialize_message(msg)
    got = codec.decode(raw)
    np.testing.assert_array_equal(got.position, np.arange(6.0)[::-1])
    np.testing.assert_array_equal(got.effort, np.zeros(6))
    bad_names = serialize_message(joint_state_msg(7, ['a'] * 6, np.zeros(6), np.zeros(6)))
    with pytest.raises(ConversionError, match='joint names'):
        codec.decode(bad_names)
    nan = codec.encode(7, [0, 0, float('nan'), 0, 0, 0], np.zeros(6), np.zeros(6))
    with pytest.raises(ConversionError, match='non-finite'):
        codec.decode(nan)
    short = serialize_message(joint_state_msg(7, JOINTS, np.zeros(5), np.zeros(6)))
    with pytest.raises(ConversionError, match='5 values'):
        codec.decode(short)
    missing = codec.encode(7, np.zeros(6), None, None)
    # (an empty sequence: rclpy pads it to 8 and appends 4 bytes, which rosbags rejects;
    # ours is the plain CDR that both read)
    back = deserialize_message(missing, JointState)
    assert list(back.velocity) == [] and list(back.position) == [0.0] * 6
    with pytest.raises(ConversionError, match='velocity has 0 values'):
        codec.decode(missing)
    assert codec.decode(missing, require=('position',)).velocity.tolist() == [0.0] * 6


def _trajectory_msg(t, names, p, v, a, e, points=1, tfs=(0, 0)):
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

    msg = JointTrajectory()
    msg.header.stamp.sec, msg.header.stamp.nanosec = t // 10 ** 9, t % 10 ** 9
    msg.joint_names = list(names)
    for _ in range(points):
        pt = JointTrajectoryPoint()
        pt.positions, pt.velocities = [float(x) for x in p], [float(x) for x in v]
        pt.accelerations, pt.effort = [float(x) for x in a], [float(x) for x in e]
        pt.time_from_start.sec, pt.time_from_start.nanosec = tfs
        msg.points.append(pt)
    return msg


@settings(max_examples=100, deadline=None)
@given(t=stamps, p=vec6, v=vec6, a=vec6, e=vec6)
def test_one_point_trajectory_bytes_equal_rclpy(t, p, v, a, e):
    """MotionCodec (leader/state) writes rclpy's bytes and reads rclpy's and its own back."""
    codec = cdr.MotionCodec(JOINTS)
    raw = codec.encode(t, np.array(p), np.array(v), np.array(a), np.array(e))
    msg = _trajectory_msg(t, JOINTS, p, v, a, e)
    _same_bytes(raw, msg)
    for buf in (raw, serialize_message(msg)):   # (rclpy's padding: the general path)
        got = codec.decode(buf)
        assert got.stamp_ns == t and got.acceleration_error == ''
        for arr, want in zip(got[1:5], (p, v, a, e)):
            assert arr.tolist() == want


def test_one_point_trajectory_general_path_reorders_and_validates():
    """Another joint order or frame: names matched; not one state or bad values: named."""
    from trajectory_msgs.msg import JointTrajectory

    codec = cdr.MotionCodec(JOINTS)
    x = np.arange(6.0)
    names = ['other', *JOINTS[::-1]]   # a superset in another order
    msg = _trajectory_msg(9, names, [7.0, *x[::-1]], [7.0, *(2 * x)[::-1]],
                          [7.0, *(3 * x)[::-1]], [7.0, *(4 * x)[::-1]])
    msg.header.frame_id = 'base'
    got = codec.decode(serialize_message(msg))
    for arr, k in zip(got[1:5], (1, 2, 3, 4)):
        np.testing.assert_array_equal(arr, k * x)

    def fails(m, match):
        with pytest.raises(ConversionError, match=match):
            codec.decode(serialize_message(m))

    z = np.zeros(6)
    fails(_trajectory_msg(9, JOINTS, z, z, z, z, points=2), 'has 2 points, expected 1')
    fails(JointTrajectory(), 'has 0 points|joint_names')
    fails(_trajectory_msg(9, JOINTS, z, z, z, z, tfs=(0, 5)), 'time_from_start')
    fails(_trajectory_msg(9, JOINTS[:5], z[:5], z[:5], z[:5], z[:5]), 'joint_names lack')
    fails(_trajectory_msg(9, JOINTS, z[:5], z, z, z), 'positions has 5 values')
    nan = z.copy()
    nan[2] = np.nan
    with pytest.raises(ConversionError, match='positions has non-finite'):
        codec.decode(codec.encode(9, nan, z, z, z))
    with pytest.raises(ConversionError, match='velocities has non-finite'):
        codec.decode(codec.encode(9, z, nan, z, z))
    with pytest.raises(ConversionError, match='accelerations has 5 values'):
        codec.encode(9, z, z, z[:5], z)
    # accelerations missing or not finite: the joint state stands, the tool does not
    got = codec.decode(codec.encode(9, x, x, nan, x))
    assert got.acceleration is None and 'accelerations has non-finite' in \
        got.acceleration_error
    np.testing.assert_array_equal(got.position, x)
    got = codec.decode(serialize_message(_trajectory_msg(9, JOINTS, x, x, [], x)))
    assert got.acceleration is None and 'accelerations has 0 values' in got.acceleration_error
    for cut in (0, 11, 60, 200, 355):
        with pytest.raises(ConversionError):
            codec.decode(codec.encode(9, x, x, x, x)[:cut])


@pytest.mark.parametrize('cut', [0, 3, 11, 40, 100, 283])
def test_truncated_bytes_raise_named_error(cut):
    """Any truncation gives a ConversionError, never an IndexError or garbage."""
    raw = cdr.JointStateCodec(JOINTS).encode(5, np.ones(6), np.ones(6), np.ones(6))
    with pytest.raises(ConversionError):
        cdr.JointStateCodec(JOINTS).decode(raw[:cut])
    with pytest.raises(ConversionError):
        cdr.POSE.decode(raw[:min(cut, 40)])


def test_unknown_encapsulation_is_rejected():
    """Not CDR: named error."""
    raw = bytearray(cdr.JointStateCodec(JOINTS).encode(5, np.ones(6), np.ones(6)))
    raw[1] = 7
    with pytest.raises(ConversionError, match='encapsulation'):
        cdr.JointStateCodec(JOINTS).decode(bytes(raw))


@settings(max_examples=60, deadline=None)
@given(t=stamps, p=st.lists(finite, min_size=3, max_size=3),
       rpy=st.tuples(*[st.floats(-3.1, 3.1)] * 3), v=vec6, a=vec6)
def test_tool_state_bytes_equal_rclpy(t, p, rpy, v, a):
    """Pose/twist/accel bytes equal rclpy's; the decoded ToolState equals the msg path."""
    R = rpy_to_matrix(np.array(rpy))
    pose = pose_msg(t, np.array(p), R)
    twist = twist_msg(t, np.array(v[:3]), np.array(v[3:]))
    accel = accel_msg(t, np.array(a[:3]), np.array(a[3:]))
    raw_p = cdr.encode_pose(t, np.array(p), matrix_to_quat(R))
    raw_t = cdr.encode_vectors(cdr.TWIST, t, np.array(v[:3]), np.array(v[3:]))
    raw_a = cdr.encode_vectors(cdr.ACCEL, t, np.array(a[:3]), np.array(a[3:]))
    _same_bytes(raw_p, pose)
    _same_bytes(raw_t, twist)
    _same_bytes(raw_a, accel)
    ref = tool_state_from_msgs(deserialize_message(raw_p, PoseStamped),
                               deserialize_message(raw_t, TwistStamped),
                               deserialize_message(raw_a, AccelStamped))
    got = cdr.tool_state_from_bytes(raw_p, raw_t, raw_a)
    for x, y in zip(got, ref):
        np.testing.assert_allclose(x, y, rtol=0.0, atol=1e-15)
    assert cdr.stamp_of(raw_p) == cdr.stamp_of(raw_a) == t
    # what cell simulate hands its controller instead of decoding: the decoded state exactly
    tool = ToolState(np.array(p), R, np.array(v[:3]), np.array(v[3:]), np.array(a[:3]),
                     np.array(a[3:]))
    quat = matrix_to_quat(R)
    raws = cdr.tool_state_bytes(t, tool, quat)
    assert raws == cdr.tool_state_bytes(t, tool) == (raw_p, raw_t, raw_a)
    for x, y in zip(cdr.tool_state_received(tool, quat), got):
        np.testing.assert_array_equal(x, y)


def test_tool_state_rejects_bad_quaternion_and_other_frames():
    """An unnormalised quaternion is named; another frame id still decodes (general path)."""
    raw_t = cdr.encode_vectors(cdr.TWIST, 1, np.zeros(3), np.zeros(3))
    bad = cdr.POSE.encode(1, [0, 0, 0, 0.5, 0, 0, 0.5])
    with pytest.raises(ConversionError, match='orientation'):
        cdr.tool_state_from_bytes(bad, raw_t, raw_t)
    msg = pose_msg(3, np.array([1.0, 2.0, 3.0]), np.eye(3), frame_id='map_frame_long')
    stamp, vals = cdr.POSE.decode(serialize_message(msg))
    assert stamp == 3 and vals == (1.0, 2.0, 3.0, 0.0, 0.0, 0.0, 1.0)


@settings(max_examples=40, deadline=None)
@given(t=stamps)
def test_clock_bytes_equal_rclpy(t):
    """encode_clock is serialize_message(clock_msg(t)), byte for byte (no padding)."""
    assert cdr.encode_clock(t) == serialize_message(clock_msg(t))
    assert cdr.decode_clock(serialize_message(clock_msg(t))) == t


def test_clock_decode_rejects_malformed_bytes():
    """Short bytes and a foreign encapsulation raise ConversionError; big endian decodes."""
    raw = cdr.encode_clock(3_000_000_007)
    for bad in (raw[:7], b'\x09\x09\x00\x00' + raw[4:]):
        with pytest.raises(ConversionError):
            cdr.decode_clock(bad)
    big = b'\x00\x00\x00\x00' + (3).to_bytes(4, 'big') + (7).to_bytes(4, 'big')
    assert cdr.decode_clock(big) == 3_000_000_007


@settings(max_examples=40, deadline=None)
@given(values=st.lists(finite, max_size=9))
def test_float64_array_bytes_equal_rclpy(values):
    """The forward command (empty layout): rclpy's bytes and message."""
    _same_bytes(cdr.encode_float64_array(np.array(values)), Float64MultiArray(data=values))
    assert cdr.encode_float64_array(values) == cdr.encode_float64_array(np.array(values))


@settings(max_examples=40, deadline=None)
@given(values=st.lists(finite, min_size=len(CONTROLLER_STATE_FIELDS),
                       max_size=len(CONTROLLER_STATE_FIELDS)))
def test_array_bytes_equal_rclpy(values):
    """The per-step record arrays: byte-identical to serialize_message(array_msg(...))."""
    codec = cdr.ArrayCodec(layout_label(CONTROLLER_STATE_FIELDS), len(CONTROLLER_STATE_FIELDS))
    raw = codec.encode(np.array(values))
    _same_bytes(raw, array_msg(CONTROLLER_STATE_FIELDS, np.array(values)))
    back = deserialize_message(raw, Float64MultiArray)
    assert list(back.data) == values
    with pytest.raises(ConversionError):
        codec.encode(values[:-1])


# -- MarkerArray ---------------------------------------------------------------------------

text = st.text(st.characters(codec='utf-8', exclude_characters='\x00'), max_size=12)
f64 = st.floats(-1e6, 1e6, allow_nan=False, width=64)
f32 = st.floats(0.0, 1.0, width=32)


@st.composite
def markers(draw):
    """Any Marker: strings of any length, with or without points, colours, texture, mesh."""
    m = Marker()
    m.header.stamp.sec = draw(st.integers(0, 2 ** 31 - 1))
    m.header.stamp.nanosec = draw(st.integers(0, 10 ** 9 - 1))
    m.header.frame_id, m.ns, m.text = draw(text), draw(text), draw(text)
    m.id, m.type = draw(st.integers(-5, 10 ** 6)), draw(st.integers(0, 12))
    m.action = draw(st.sampled_from([0, 2, 3]))
    p, o = m.pose.position, m.pose.orientation
    p.x, p.y, p.z, o.x, o.y, o.z, o.w = draw(st.tuples(*[f64] * 7))
    m.scale.x, m.scale.y, m.scale.z = draw(st.tuples(*[f64] * 3))
    m.color.r, m.color.g, m.color.b, m.color.a = draw(st.tuples(*[f32] * 4))
    m.frame_locked = draw(st.booleans())
    if draw(st.booleans()):  # points, and the parts the general parser skips
        m.points = [Point(x=draw(f64), z=draw(f64)) for _ in range(draw(st.integers(0, 3)))]
        m.colors = [ColorRGBA(g=0.5) for _ in range(draw(st.integers(0, 2)))]
        m.texture_resource, m.mesh_resource = draw(text), draw(text)
        m.texture.format = draw(text)
        m.texture.data = draw(st.binary(max_size=5))
        m.mesh_file.filename = draw(text)
        m.mesh_file.data = draw(st.binary(max_size=7))
        m.mesh_use_embedded_materials = draw(st.booleans())
    return m


@settings(max_examples=150, deadline=None)
@given(ms=st.lists(markers(), max_size=5))
def test_marker_array_decode_equals_rclpy(ms):
    """decode_marker_array of rclpy's bytes gives every marker's fields (fast or general)."""
    raw = serialize_message(MarkerArray(markers=ms))
    ref = [marker_record(m) for m in deserialize_message(raw, MarkerArray).markers]
    assert cdr.decode_marker_array(raw) == ref
    # ours: the same markers with their optional parts empty, read back by rclpy
    ours = cdr.encode_marker_array(ref)
    bare = MarkerArray(markers=[Marker(header=m.header, ns=m.ns, id=m.id, type=m.type,
                                       action=m.action, pose=m.pose, scale=m.scale,
                                       color=m.color, text=m.text, points=m.points)
                                for m in ms])
    _same_bytes(ours, bare)
    assert cdr.decode_marker_array(ours) == ref


def test_marker_array_truncated_or_foreign_bytes_raise():
    """Truncation anywhere raises ConversionError (never IndexError or a struct.error)."""
    m = Marker(ns='sphere/ball', text='{"e1": 1}')
    m.header.frame_id = 'world'
    raw = cdr.encode_marker_array([marker_record(m)] * 2)
    for cut in range(len(raw)):
        with pytest.raises(ConversionError):
            cdr.decode_marker_array(raw[:cut])
    with pytest.raises(ConversionError, match='encapsulation'):
        cdr.decode_marker_array(b'\x07\x07\x00\x00' + raw[4:])


@pytest.mark.parametrize('scenario', list_scenarios())
def test_camera_records_equal_the_marker_path(scenario):
    """Every scenario obstacle: observation_record is observation_to_marker's fields, its
    bytes read back by rclpy are that marker, and both decode to the same observations."""
    sc = load_scenario(scenario)
    rng = np.random.default_rng(7)
    obs = []
    for o in sc.obstacles:
        pose = np.eye(4)
        pose[:3, 3] = rng.normal(size=3)
        obs.append(ObstacleObservation(o.id, o.shape, pose, float(rng.uniform(0, 30))))
    by_id = {o.id: o for o in sc.obstacles}
    records = [observation_record(by_id[o.id], o) for o in obs]
    msg = MarkerArray(markers=[observation_to_marker(by_id[o.id], o) for o in obs])
    # (through rclpy once: the colour is float32 on the wire)
    _same_bytes(cdr.encode_marker_array(records),
                deserialize_message(serialize_message(msg), MarkerArray))
    ref = markers_to_obstacles(msg)
    got = obstacles_from_records(cdr.decode_marker_array(cdr.encode_marker_array(records)))
    assert [(a.id, a.shape, a.stamp_s) for a in got] == [(b.id, b.shape, b.stamp_s) for b in ref]
    for a, b in zip(got, ref):
        np.testing.assert_array_equal(a.pose, b.pose)
