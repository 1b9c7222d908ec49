"""Joint states matched by name, with a joint-name prefix per arm; cmd_twist frames checked.

A ROS cell often runs one ``joint_state_broadcaster`` for both arms: one JointState holding
``leader_joint_a1`` ... ``follower_joint_a6`` (and more). Every node that reads joint states
takes the six joints of its arm (``<arm>_joint_prefix`` + joint_a1..a6) from any superset in
any order, ignores the rest, and rejects -- and counts -- a message lacking one of them.
The fast CDR path and the general one agree (checked against rclpy's own serialization).
"""

from __future__ import annotations

from cell import cdr
from cell.conversions import ConversionError, joint_state_arrays, joint_state_msg
from cell.node_params import JOINT_NAMES
from geometry_msgs.msg import TwistStamped
from leader_follower_cell.runner import node_parameters
from leader_sim.teleop_node import LeaderTeleopNode, twist_frame
import numpy as np
from pathlib import Path
from plant_sim.plant_node import PlantNode
import pytest
from rclpy.experimental import EventsExecutor
from rclpy.qos import QoSProfile
from rclpy.serialization import serialize_message
from ros_helpers import parameter_list, ros_env, spin_nodes_until
from sensor_msgs.msg import JointState

STREAM = QoSProfile(depth=100)
LEADER = tuple(f'leader_{j}' for j in JOINT_NAMES)
FOLLOWER = tuple(f'follower_{j}' for j in JOINT_NAMES)


def _both_arms(t_ns: int, q_leader: np.ndarray, q_follower: np.ndarray,
               drop: str | None = None) -> JointState:
    """One broadcaster's message: both arms interleaved, a gripper, optionally a joint less."""
    names, q = ['gripper'], [0.04]
    for a, b, qa, qb in zip(LEADER, FOLLOWER, q_leader, q_follower):
        names += [b, a]
        q += [float(qb), float(qa)]
    keep = [i for i, n in enumerate(names) if n != drop]
    names = [names[i] for i in keep]
    q = np.array(q)[keep]
    return joint_state_msg(t_ns, names, q, 2.0 * q, 3.0 * q)


def _both_arms_trajectory(t_ns: int, q_leader: np.ndarray, q_follower: np.ndarray,
                          drop: str | None = None) -> bytes:
    """`_both_arms` as a one-point JointTrajectory (leader/state), q̈ = 4 q: rclpy's bytes."""
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

    js = _both_arms(t_ns, q_leader, q_follower, drop)
    msg = JointTrajectory(header=js.header, joint_names=list(js.name))
    q = np.asarray(js.position)
    msg.points = [JointTrajectoryPoint(positions=q.tolist(), velocities=(2.0 * q).tolist(),
                                       accelerations=(4.0 * q).tolist(),
                                       effort=(3.0 * q).tolist())]
    return serialize_message(msg)


def test_superset_in_any_order_gives_the_arms_joints():
    ql, qf = np.arange(6.0), 10.0 + np.arange(6.0)
    msg = _both_arms(5, ql, qf)
    for names, q in ((LEADER, ql), (FOLLOWER, qf)):
        got = joint_state_arrays(msg, names)
        np.testing.assert_array_equal(got.position, q)
        np.testing.assert_array_equal(got.velocity, 2.0 * q)
        np.testing.assert_array_equal(got.effort, 3.0 * q)
        # the CDR codec: same arrays from the bytes rclpy writes (the general path)
        back = cdr.JointStateCodec(names).decode(serialize_message(msg))
        np.testing.assert_array_equal(back.position, q)
        np.testing.assert_array_equal(back.effort, 3.0 * q)
    # a NaN in a joint the arm does not have is none of its business
    msg.position[0] = float('nan')                       # the gripper
    joint_state_arrays(msg, FOLLOWER)


@pytest.mark.parametrize('drop', ['follower_joint_a4', 'follower_joint_a1'])
def test_a_missing_joint_is_rejected_and_named(drop):
    msg = _both_arms(5, np.zeros(6), np.zeros(6), drop=drop)
    with pytest.raises(ConversionError, match=f"lack \\['{drop}'\\]"):
        joint_state_arrays(msg, FOLLOWER)
    with pytest.raises(ConversionError, match='lack'):
        cdr.JointStateCodec(FOLLOWER).decode(serialize_message(msg))
    joint_state_arrays(msg, LEADER)                      # the other arm is complete


def test_repeated_names_and_sizes_are_rejected():
    msg = _both_arms(5, np.zeros(6), np.zeros(6))
    msg.name[0] = 'follower_joint_a2'                    # the gripper renamed: twice
    with pytest.raises(ConversionError, match='twice'):
        joint_state_arrays(msg, FOLLOWER)
    msg = _both_arms(5, np.zeros(6), np.zeros(6))
    msg.velocity = msg.velocity[:6]
    with pytest.raises(ConversionError, match='velocity has 6 values, expected 13'):
        joint_state_arrays(msg, FOLLOWER)


def test_twist_frames():
    tool = ('tool', 'tool0', 'leader_tool0')
    assert twist_frame('tool0', tool) == 'tool' and twist_frame('leader_tool0', tool) == 'tool'
    assert twist_frame('world', tool) == 'world' and twist_frame('', tool) == 'world'
    for other in ('base_link', 'map', 'camera', 'follower_tool0'):
        assert twist_frame(other, tool) is None


def test_plant_reads_and_writes_prefixed_names(tmp_path: Path) -> None:
    """A plant with both prefixes: it publishes follower_joint_a*, takes commands from a
    both-arms superset, rejects (counts) the one lacking a follower joint, and steps on."""
    params = node_parameters('free_space', mode='lockstep', duration_s=0.006)
    bad_tick = 3
    with ros_env() as ros:
        plant = ros.adopt(PlantNode(context=ros.context, parameter_overrides=parameter_list(
            params['plant_sim'], autostart=True, monitor_leader=False,
            summary_path=str(tmp_path / 'summary.json'),
            follower_joint_prefix='follower_', leader_joint_prefix='leader_')))
        node = ros.node('fake_controller')
        pub = node.create_publisher(JointState, 'follower/effort_command', STREAM)
        states: dict[int, JointState] = {}

        def answer(msg: JointState) -> None:
            k = (msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec) // 1_000_000
            states[k] = msg
            q = np.array(msg.position)
            cmd = _both_arms(0, np.zeros(6), q,
                             drop='follower_joint_a5' if k == bad_tick else None)
            cmd.header = msg.header
            cmd.effort = [0.0] * len(cmd.name)
            pub.publish(cmd)

        node.create_subscription(JointState, 'follower/joint_states', answer, STREAM)
        ex = EventsExecutor(context=ros.context)
        ex.add_node(plant)
        ex.add_node(node)
        assert spin_nodes_until(ex, [plant], lambda: plant.exit_code is not None, 30.0)
        ex.shutdown()
    assert plant.exit_code == 0
    assert all(list(m.name) == list(FOLLOWER) for m in states.values())
    assert plant.rejected['names'] == 1 and sum(plant.rejected.values()) == 1
    assert plant.commands >= 6 - 1 and plant.plant.hold_steps == 1


def test_leader_teleop_rejects_a_twist_in_an_unknown_frame(tmp_path: Path) -> None:
    """cmd_twist in 'map': rejected, logged, counted; 'tool0' and 'world' are taken."""
    params = node_parameters('free_space', mode='realtime', duration_s=1.0)
    with ros_env() as ros:
        leader = ros.adopt(LeaderTeleopNode(
            context=ros.context, parameter_overrides=parameter_list(
                params['leader_teleop'], teleop=True, leader_joint_prefix='leader_')))
        node = ros.node('operator')
        pub = node.create_publisher(TwistStamped, 'leader/cmd_twist', 10)
        ex = EventsExecutor(context=ros.context)
        ex.add_node(leader)
        ex.add_node(node)
        assert spin_nodes_until(ex, [leader], lambda: pub.get_subscription_count() > 0, 10.0)
        for frame in ('map', 'tool0', 'world', 'base_link', ''):
            msg = TwistStamped()
            msg.header.frame_id = frame
            msg.twist.linear.x = 0.01
            pub.publish(msg)
        assert spin_nodes_until(ex, [leader], lambda: (
            leader.rejected_twist_frames + leader.path.commands + leader.path.rejected) >= 5,
            10.0)
        ex.shutdown()
    assert leader.rejected_twist_frames == 2
    assert leader.path.commands == 3 and leader.path.rejected == 0
    assert leader._js_codec.names == list(LEADER)        # what it publishes: prefixed names


def test_controller_takes_each_arm_from_one_broadcaster_message() -> None:
    """The same both-arms message on follower/joint_states (and as a one-point trajectory on
    leader/state): the controller takes each arm's six joints; one lacking a joint is
    rejected and counted."""
    from follower_controller.controller_node import FollowerControllerNode

    params = node_parameters('free_space', mode='lockstep', duration_s=0.05)
    ql, qf = 0.1 * np.arange(6.0), -0.2 * np.arange(6.0)
    with ros_env() as ros:
        ctrl = ros.adopt(FollowerControllerNode(
            context=ros.context, parameter_overrides=parameter_list(
                params['follower_controller'], wait_for_camera=False,
                leader_joint_prefix='leader_', follower_joint_prefix='follower_')))
        good = serialize_message(_both_arms(1_000_000, ql, qf))
        ctrl._on_leader(_both_arms_trajectory(1_000_000, ql, qf))
        leader = ctrl._leader.get(1_000_000)
        np.testing.assert_array_equal(leader.position, ql)
        np.testing.assert_array_equal(leader.velocity, 2.0 * ql)
        np.testing.assert_array_equal(leader.acceleration, 4.0 * ql)
        ctrl._on_state(good)                        # the tick is complete: answered at once
        assert ctrl.commands == 1 and not ctrl._states
        echo = cdr.JointStateCodec(['follower_' + j for j in JOINT_NAMES]).decode(
            ctrl._last_cmd)
        assert echo.stamp_ns == 1_000_000
        np.testing.assert_array_equal(echo.position, qf)
        ctrl._on_leader(_both_arms_trajectory(2_000_000, ql, qf, drop='leader_joint_a3'))
        ctrl._on_state(serialize_message(
            _both_arms(2_000_000, ql, qf, drop='follower_joint_a6')))
        assert ctrl.rejected_leader['js'] == 1 and ctrl.rejected_states == 1
        assert not ctrl._states and ctrl.commands == 1               # the bad one not queued
        # plain names (no prefix) are another arm's: rejected too
        ctrl._on_state(serialize_message(joint_state_msg(
            3_000_000, JOINT_NAMES, qf, qf, qf)))
        assert ctrl.rejected_states == 2
