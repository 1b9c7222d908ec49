"""cell_state_publisher: the tf tree against FK composed by hand from the URDF, the node on DDS.

The independent method: the URDF's joint origins (xyz, rpy) and axes read with ElementTree and
composed with numpy (Rodrigues for the joint rotation), never through Pinocchio; compared with
the edges the state publisher's core computes (Pinocchio) to 1e-9 m / 1e-9, and the whole
chain world -> camera with the controller's own model (``cell.core.robot.RobotModel``). The
node runs on real DDS in its own domain: a late subscriber gets both descriptions (latched),
joint states go in through a real publisher, bad ones are rejected and counted by kind.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET

from cell import topics
from cell.core.cell_config import load_cell_config
from cell.core.robot import load_robot
from cell.core.robot_state import (ArmTransforms, cell_arms, check_prefix, prefixed_urdf,
                                   RobotStateError, StatePublisherConfig, TfThrottle)
from cell.params import ParameterError
from cell.state_publisher_node import (DESCRIPTION_TOPICS, StatePublisherNode, tf_message_type,
                                       viewer_qos)
from cell.tf_messages import encode_string, encode_tf_message
from diagnostic_msgs.msg import DiagnosticArray
from hypothesis import given, settings, strategies as st
import numpy as np
import pytest
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile
from rclpy.serialization import serialize_message
from ros_helpers import ros_env, spin_until
from rosbags.typesys import get_typestore, Stores
from sensor_msgs.msg import JointState
from std_msgs.msg import String

JOINTS = ('joint_a1', 'joint_a2', 'joint_a3', 'joint_a4', 'joint_a5', 'joint_a6')
STORE = get_typestore(Stores.ROS2_JAZZY)
CELL = load_cell_config()
URDF = CELL.leader.urdf


# -- the oracle: the URDF composed by hand --------------------------------------------------

def _rpy(r: float, p: float, y: float) -> np.ndarray:
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), \
        math.cos(y), math.sin(y)
    Rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    Ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    Rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return Rz @ Ry @ Rx  # URDF: fixed-axis roll, pitch, yaw


def _axis_angle(axis: np.ndarray, angle: float) -> np.ndarray:
    k = axis / np.linalg.norm(axis)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K


def _hom(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T


def hand_edges(q: np.ndarray) -> dict[tuple[str, str], np.ndarray]:
    """(parent link, child link) -> 4x4 of every URDF joint at q (joint_a1..a6 order)."""
    root = ET.parse(URDF).getroot()
    qs = dict(zip(JOINTS, q))
    out = {}
    for j in root.findall('joint'):
        o = j.find('origin')
        xyz = np.array([float(v) for v in o.get('xyz', '0 0 0').split()])
        rpy = [float(v) for v in o.get('rpy', '0 0 0').split()]
        T = _hom(_rpy(*rpy), xyz)
        if j.get('type') == 'revolute':
            axis = np.array([float(v) for v in j.find('axis').get('xyz').split()])
            T = T @ _hom(_axis_angle(axis, qs[j.get('name')]), np.zeros(3))
        out[(j.find('parent').get('link'), j.find('child').get('link'))] = T
    return out


def _quat_matrix(x: float, y: float, z: float, w: float) -> np.ndarray:
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def edge_matrices(transforms: list) -> dict[tuple[str, str], np.ndarray]:
    """(parent, child) -> 4x4 of deserialized geometry_msgs/TransformStamped."""
    out = {}
    for ts in transforms:
        t, r = ts.transform.translation, ts.transform.rotation
        assert abs(r.x ** 2 + r.y ** 2 + r.z ** 2 + r.w ** 2 - 1.0) < 1e-12
        R = _quat_matrix(r.x, r.y, r.z, r.w)
        out[(ts.header.frame_id, ts.child_frame_id)] = _hom(R, np.array([t.x, t.y, t.z]))
    return out


def _chain(edges: dict[tuple[str, str], np.ndarray], root: str, leaf: str) -> np.ndarray:
    """Compose the edges from root to leaf (a tree: each child has one parent)."""
    parent = {c: (p, T) for (p, c), T in edges.items()}
    T = np.eye(4)
    frame = leaf
    while frame != root:
        p, E = parent[frame]
        T = E @ T
        frame = p
    return T


LIMITS = load_robot(CELL.leader).limits


def _random_q(rng: np.random.Generator) -> np.ndarray:
    return rng.uniform(LIMITS.lower, LIMITS.upper)


# -- core -----------------------------------------------------------------------------------

def test_edges_equal_the_urdf_composed_by_hand() -> None:
    leader, follower = cell_arms(StatePublisherConfig())
    rng = np.random.default_rng(7)
    fixed = hand_edges(np.zeros(6))
    for arm, placement in ((leader, CELL.leader), (follower, CELL.follower)):
        static = edge_matrices(STORE.deserialize_cdr(
            encode_tf_message(0, arm.static()), 'tf2_msgs/msg/TFMessage').transforms)
        p = arm.prefix
        np.testing.assert_allclose(static[('world', p + 'base_link')], placement.base_pose,
                                   atol=1e-12)
        for (a, b), T in fixed.items():
            if (p + a, p + b) in static:
                np.testing.assert_allclose(static[(p + a, p + b)], T, atol=1e-9)
        assert {k for k in static if k[0] != 'world'} == {
            (p + a, p + b) for (a, b) in fixed if (a, b) not in hand_moving_pairs()}
        for _ in range(50):
            q = _random_q(rng)
            moving = edge_matrices(STORE.deserialize_cdr(
                encode_tf_message(1, arm.moving(q)), 'tf2_msgs/msg/TFMessage').transforms)
            hand = hand_edges(q)
            assert set(moving) == {(p + a, p + b) for (a, b) in hand_moving_pairs()}
            for (a, b) in hand_moving_pairs():
                np.testing.assert_allclose(moving[(p + a, p + b)], hand[(a, b)], atol=1e-9)
            # the whole chain, world -> camera, against the controller's model of the arm
            T = _chain({**static, **moving}, 'world', p + 'camera')
            by_hand = placement.base_pose @ _chain(
                {(p + a, p + b): E for (a, b), E in hand.items()}, p + 'base_link', p + 'camera')
            np.testing.assert_allclose(T, by_hand, atol=1e-9)


def hand_moving_pairs() -> set[tuple[str, str]]:
    root = ET.parse(URDF).getroot()
    return {(j.find('parent').get('link'), j.find('child').get('link'))
            for j in root.findall('joint') if j.get('type') == 'revolute'}


def test_chain_equals_the_controllers_model_at_its_ee_frames() -> None:
    """world -> tool0 (leader) / camera (follower) from the edges = RobotModel.kinematics."""
    from cell.core.robot import RobotModel

    leader, follower = cell_arms(StatePublisherConfig())
    rng = np.random.default_rng(3)
    for arm, placement in ((leader, CELL.leader), (follower, CELL.follower)):
        model = RobotModel(placement.urdf, base_pose=placement.base_pose,
                           ee_frame=placement.ee_frame)
        for _ in range(20):
            q = _random_q(rng)
            edges = edge_matrices(STORE.deserialize_cdr(
                encode_tf_message(0, arm.static() + arm.moving(q)),
                'tf2_msgs/msg/TFMessage').transforms)
            T = _chain(edges, 'world', arm.prefix + placement.ee_frame)
            ks = model.kinematics(q, np.zeros(6))
            np.testing.assert_allclose(T[:3, 3], ks.position, atol=1e-9)
            np.testing.assert_allclose(T[:3, :3], ks.rotation, atol=1e-9)


def test_prefixed_description_names_every_link_once_per_arm() -> None:
    text = URDF.read_text()
    a, b = (ET.fromstring(prefixed_urdf(text, p)) for p in ('leader/', 'follower/'))
    names = [{link.get('name') for link in r.findall('link')} for r in (a, b)]
    original = {link.get('name') for link in ET.fromstring(text).findall('link')}
    assert names[0] == {'leader/' + n for n in original}
    assert names[1] == {'follower/' + n for n in original}
    assert not names[0] & names[1]
    for r, n in zip((a, b), names):
        for j in r.findall('joint'):
            assert j.find('parent').get('link') in n and j.find('child').get('link') in n
        meshes = [m.get('filename') for m in r.iter('mesh')]
        assert meshes and all(m.startswith('package://leader_follower_cell/config/robots/')
                              for m in meshes)
    assert prefixed_urdf(text, '') == text


def test_encoders_are_what_rosbags_and_rclpy_serialize() -> None:
    leader, _ = cell_arms(StatePublisherConfig())
    data = encode_tf_message(1_234_567_890_123, leader.static() + leader.moving(
        np.array([0.1, -1.2, 1.3, 0.4, 0.5, 0.6])))
    msg = STORE.deserialize_cdr(data, 'tf2_msgs/msg/TFMessage')
    assert len(msg.transforms) == 11
    assert msg.transforms[0].header.stamp.sec == 1234 and \
        msg.transforms[0].header.stamp.nanosec == 567_890_123
    assert STORE.serialize_cdr(msg, 'tf2_msgs/msg/TFMessage') == data
    assert encode_string(leader.description) == serialize_message(
        String(data=leader.description))
    tf_type = tf_message_type()
    if tf_type is not None:
        from rclpy.serialization import deserialize_message
        assert serialize_message(deserialize_message(data, tf_type)) == data


@settings(max_examples=200, deadline=None)
@given(st.lists(st.integers(min_value=0, max_value=10**10), min_size=1, max_size=60),
       st.sampled_from([0.0, 20.0, 50.0, 1000.0]))
def test_throttle_publishes_the_first_state_of_each_period(stamps: list[int],
                                                           hz: float) -> None:
    th = TfThrottle(hz)
    out = [s for s in stamps if th.due(s)]
    period = int(round(1e9 / hz)) if hz else 0
    keys = [s // period if period else s for s in out]
    assert keys == sorted(set(keys))  # strictly increasing periods, one state each
    expected, last = [], None
    for s in stamps:
        k = s // period if period else s
        if last is None or k > last:
            expected.append(s)
            last = k
    assert out == expected


def test_bad_settings_name_the_field(tmp_path) -> None:
    for bad in ('/leader/', 'leader', 'le ader/', 'a//b/'):
        with pytest.raises(RobotStateError, match='frame_prefix'):
            check_prefix(bad)
    with pytest.raises(RobotStateError, match='frame_prefixes must differ'):
        StatePublisherConfig(frame_prefixes=('a/', 'a/'))
    with pytest.raises(RobotStateError, match='publish_frequency_hz'):
        StatePublisherConfig(publish_frequency_hz=math.nan)
    with pytest.raises(RobotStateError, match='world_frame'):
        StatePublisherConfig(world_frame='')
    with pytest.raises(RobotStateError, match='q must be 6 finite'):
        ArmTransforms(URDF, base_pose=np.eye(4), prefix='x/').moving(np.full(6, np.nan))
    bad_urdf = tmp_path / 'two.urdf'
    bad_urdf.write_text('<robot name="r"><link name="a"/><link name="b"/>'
                        '<joint name="j" type="revolute"><parent link="a"/><child link="b"/>'
                        '<axis xyz="0 0 1"/><limit lower="-1" upper="1" velocity="1" '
                        'effort="1"/></joint></robot>')
    with pytest.raises(RobotStateError, match='movable joints'):
        ArmTransforms(bad_urdf, base_pose=np.eye(4), prefix='x/')


# -- the node on DDS ------------------------------------------------------------------------

def _js(t_ns: int, names: list[str], position: list[float]) -> JointState:
    msg = JointState()
    msg.header.stamp.sec, msg.header.stamp.nanosec = t_ns // 10**9, t_ns % 10**9
    msg.name, msg.position = names, position
    msg.velocity = [0.0] * len(position)
    msg.effort = [0.0] * len(position)
    return msg


def test_node_publishes_latched_descriptions_tf_and_counts_rejects() -> None:
    with ros_env() as ros:
        node = ros.adopt(StatePublisherNode(context=ros.context, parameter_overrides=[
            Parameter('publish_frequency_hz', value=0.0),
            Parameter('diagnostics_period_s', value=0.1)]))
        ex = SingleThreadedExecutor(context=ros.context)
        ex.add_node(node)
        for _ in range(20):  # the descriptions are out before anyone subscribes
            ex.spin_once(timeout_sec=0.01)
        late = ros.node('late_viewer')
        ex.add_node(late)
        got: dict[str, str] = {}
        for arm, topic in DESCRIPTION_TOPICS.items():
            late.create_subscription(String, topic, lambda m, a=arm: got.__setitem__(a, m.data),
                                     viewer_qos(topic))
        assert spin_until(ex, lambda: len(got) == 2, 10.0), got
        trees = dict(zip(('leader', 'follower'), cell_arms(StatePublisherConfig())))
        assert got == {a: t.description for a, t in trees.items()}
        diags: list = []
        late.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, diags.append,
                                 QoSProfile(depth=100))
        tf_type = tf_message_type()
        received: list = []
        if tf_type is not None:
            late.create_subscription(tf_type, topics.TF, received.append,
                                     viewer_qos(topics.TF))
        pubs = {a: late.create_publisher(JointState, t, QoSProfile(depth=1000))
                for a, t in (('leader', topics.LEADER_JOINT_STATES),
                             ('follower', topics.FOLLOWER_JOINT_STATES))}
        assert spin_until(ex, lambda: all(node.count_publishers(p.topic_name) >= 1 and
                                          p.get_subscription_count() >= 1
                                          for p in pubs.values()), 10.0)
        rng = np.random.default_rng(11)
        q = {a: _random_q(rng) for a in pubs}
        for a, p in pubs.items():
            p.publish(_js(2_000_000, list(JOINTS), q[a].tolist()))
            p.publish(_js(3_000_000, list(JOINTS), [math.nan] + q[a].tolist()[1:]))  # NaN
            p.publish(_js(4_000_000, list(JOINTS), q[a].tolist()[:5]))              # size
            p.publish(_js(5_000_000, ['j1', 'j2', 'j3', 'j4', 'j5', 'j6'], q[a].tolist()))
        pubs['leader'].publish(b'\x00\x01\x00\x00\x07')                           # malformed
        # the joint order of a message is its own: the same q, names reversed
        pubs['follower'].publish(_js(6_000_000, list(JOINTS[::-1]), q['follower'][::-1].tolist()))

        def counted() -> bool:
            s = node.summary()
            return s['received_leader'] >= 5 and s['received_follower'] >= 5
        assert spin_until(ex, counted, 10.0), node.summary()
        s = node.summary()
        assert (s['rejected_leader_nonfinite'], s['rejected_leader_size'],
                s['rejected_leader_names'], s['rejected_leader_malformed']) == (1, 1, 1, 1)
        assert (s['rejected_follower_nonfinite'], s['rejected_follower_size'],
                s['rejected_follower_names'], s['rejected_follower_malformed']) == (1, 1, 1, 0)
        assert s['rejected_leader'] == 4 and s['rejected_follower'] == 3
        assert s['tf_leader'] == 1 and s['tf_follower'] == 2  # valid states only
        assert s['tf_on_dds'] == (tf_type is not None)
        for arm, stamp in (('leader', 2_000_000), ('follower', 6_000_000)):
            msg = STORE.deserialize_cdr(node.last_tf[arm], 'tf2_msgs/msg/TFMessage')
            p = trees[arm].prefix
            hand = hand_edges(q[arm])
            edges = edge_matrices(msg.transforms)
            assert {ts.header.stamp.nanosec for ts in msg.transforms} == {stamp}
            for (a, b) in hand_moving_pairs():
                np.testing.assert_allclose(edges[(p + a, p + b)], hand[(a, b)], atol=1e-9)
        if tf_type is not None:
            assert spin_until(ex, lambda: len(received) >= 3, 10.0)

        def diag_says_rejects() -> bool:
            for arr in diags:
                values = {kv.key: kv.value for st in arr.status for kv in st.values}
                if values.get('rejected_leader') == '4' and values.get(
                        'rejected_follower') == '3':
                    return arr.status[0].level == b'\x01'
            return False
        assert spin_until(ex, diag_says_rejects, 10.0)
        ex.shutdown()


def test_node_bad_parameter_names_it() -> None:
    with ros_env() as ros:
        with pytest.raises(ParameterError, match='publish_frequency_hz'):
            StatePublisherNode(context=ros.context, parameter_overrides=[
                Parameter('publish_frequency_hz', value=-1.0)])
        with pytest.raises(ParameterError, match='frame_prefixes'):
            StatePublisherNode(context=ros.context, parameter_overrides=[
                Parameter('frame_prefixes', value=['leader', 'follower/'])])
