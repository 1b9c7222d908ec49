"""The graph's nodes in one process: convergence, bad input, the plant's fault behaviour.

Launch-free: each test has its own ``rclpy.Context`` on its own domain (``ros_env``), the nodes
take ``parameter_overrides``, one ``EventsExecutor`` spins them all (``spin_until``, which
also calls each node's ``poll``). Only the entry-point test starts a subprocess.
"""

from __future__ import annotations

from pathlib import Path
import time
from typing import Any

from cell.core.cell_config import load_cell_config
from cell.core.robot import load_robot
from cell.core.sync_reference import compose_offset, ToolState
from cell.core.transforms import quat_to_matrix, rotation_angle
from cell.node_runtime import EXIT_BAD_PARAMETER, EXIT_FAULT
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from follower_controller.controller_node import FollowerControllerNode
from geometry_msgs.msg import PoseStamped, TwistStamped
from leader_follower_cell.runner import node_parameters
from leader_sim.teleop_node import LeaderTeleopNode
import numpy as np
import pinocchio as pin
from plant_sim.camera_node import ObstacleCameraNode
from plant_sim.plant_node import PlantNode
import pytest
from rclpy.experimental import EventsExecutor
from rclpy.qos import QoSProfile
from ros_helpers import (ManagedProcess, parameter_list, python_module, ros_env,
                         spin_nodes_until, spin_until)
from sensor_msgs.msg import JointState

JOINTS = ('joint_a1', 'joint_a2', 'joint_a3', 'joint_a4', 'joint_a5', 'joint_a6')
STREAM = QoSProfile(depth=100)
HOLD_SCENARIO = '''\
name: hold_test
description: static leader pose, no obstacles (node tests)
duration_s: 1.6
leader:
  path: {type: hold, xyz_m: [1.05, 0.0, 1.35]}
follower:
  initial: elbow_up
camera: {rate_hz: 30.0, latency_s: 0.02, seed: 3}
obstacles: []
'''


def _ns(stamp: Any) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


_overrides = parameter_list
_spin = spin_nodes_until


@pytest.fixture
def hold_scenario(tmp_path: Path) -> Path:
    path = tmp_path / 'hold_test.yaml'
    path.write_text(HOLD_SCENARIO)
    return path


def test_graph_in_one_process_converges_on_a_static_reference(hold_scenario: Path) -> None:
    """Leader (hold path), camera, controller and plant on one executor; the follower starts
    6 cm off the reference (perturbed joints) and converges onto it (checked by FK)."""
    params = node_parameters(str(hold_scenario), mode='lockstep')
    q0 = np.array(params['plant_sim']['initial_q_rad']) + np.array(
        [0.03, -0.04, 0.05, 0.0, 0.05, -0.05])
    states: list[tuple[int, np.ndarray]] = []
    ctrl: list[np.ndarray] = []
    poses: dict[int, PoseStamped] = {}
    with ros_env() as ros:
        c = ros.context
        nodes = [
            ros.adopt(LeaderTeleopNode(context=c, parameter_overrides=_overrides(
                params['leader_teleop']))),
            ros.adopt(ObstacleCameraNode(context=c, parameter_overrides=_overrides(
                params['obstacle_camera']))),
            ros.adopt(FollowerControllerNode(context=c, parameter_overrides=_overrides(
                params['follower_controller']))),
            ros.adopt(PlantNode(context=c, parameter_overrides=_overrides(
                params['plant_sim'], initial_q_rad=q0.tolist(), autostart=True))),
        ]
        plant = nodes[-1]
        probe = ros.node('probe')
        probe.create_subscription(JointState, 'follower/joint_states', lambda m: states.append(
            (_ns(m.header.stamp), np.array(m.position))), STREAM)
        probe.create_subscription(JointState, 'follower/controller/state',
                                  lambda m: ctrl.append(np.array(m.position)), STREAM)
        probe.create_subscription(PoseStamped, 'leader/ee_pose',
                                  lambda m: poses.__setitem__(_ns(m.header.stamp), m), STREAM)
        ex = EventsExecutor(context=c)
        for n in [*nodes, probe]:
            ex.add_node(n)
        assert _spin(ex, nodes, lambda: plant.exit_code is not None, 120.0)
        assert _spin(ex, nodes, lambda: len(ctrl) == 1601, 5.0)
        ex.shutdown()
    assert plant.exit_code == 0
    # every tick once, in order; a state unanswered for resend_after_s (a stall of the loaded
    # machine) is published again with its stamp (the contract), and counted
    stamps = [s for s, _ in states]
    unique = [s for i, s in enumerate(stamps) if i == 0 or s != stamps[i - 1]]
    assert unique == [k * 1_000_000 for k in range(1601)]
    assert len(stamps) - len(unique) == plant.resends
    states = [x for i, x in enumerate(states) if i == 0 or x[0] != states[i - 1][0]]
    assert plant.summary()['timeouts'] == 0 and plant.plant.hold_steps == 0
    cell = load_cell_config()
    robot = load_robot(cell.follower)

    def error(k: int) -> tuple[float, float]:
        """Position / orientation error of state k against the leader's pose + offset."""
        m = poses[k * 1_000_000]
        o = m.pose.orientation
        R = quat_to_matrix(np.array([o.x, o.y, o.z, o.w]))
        p = np.array([m.pose.position.x, m.pose.position.y, m.pose.position.z])
        z = np.zeros(3)
        des = compose_offset(ToolState(p, R, z, z, z, z), cell.sync_offset)
        T = robot.frame_pose(states[k][1])
        return (float(np.linalg.norm(T[:3, 3] - des.position)),
                rotation_angle(T[:3, :3].T @ des.rotation))

    e0, r0 = error(0)
    e1, r1 = error(1600)
    assert e0 > 0.03 and r0 > 0.03          # a real initial error ...
    assert e1 < 1e-3 and r1 < 2e-3          # ... gone after 1.6 s (ramp 0.5 s, k_p 400 /s^2)
    assert abs(ctrl[-1][1] - e1) < 1e-4     # the controller's own sync error agrees


def _plant(ros: Any, tmp_path: Path, **extra: Any) -> PlantNode:
    params = node_parameters('free_space', mode=extra.pop('mode', 'lockstep'),
                             duration_s=extra.pop('duration_s', 0.05))
    return ros.adopt(PlantNode(context=ros.context, parameter_overrides=_overrides(
        params['plant_sim'], autostart=True, monitor_leader=False,
        summary_path=str(tmp_path / 'summary.json'), **extra)))


def test_bad_commands_are_rejected_counted_and_the_plant_holds(tmp_path: Path) -> None:
    """NaN, wrong size, wrong names: each rejected and counted; that tick steps with the
    gravity-compensated damped hold τ = g(q) − k M(q) q̇ (recomputed here with Pinocchio)."""
    bad = {3: 'nonfinite', 5: 'size', 7: 'names'}
    with ros_env() as ros:
        plant = _plant(ros, tmp_path, duration_s=0.012)
        node = ros.node('fake_controller')
        pub = node.create_publisher(JointState, 'follower/effort_command', STREAM)
        states: dict[int, JointState] = {}
        diags: list[DiagnosticArray] = []
        node.create_subscription(DiagnosticArray, 'diagnostics', diags.append, 10)
        model = plant.plant.robot.model
        data = model.createData()

        def gravity(q: np.ndarray) -> np.ndarray:
            return pin.computeGeneralizedGravity(model, data, q).copy()

        def answer(msg: JointState) -> None:
            k = _ns(msg.header.stamp) // 1_000_000
            states[k] = msg
            tau = gravity(np.array(msg.position))
            cmd = JointState(header=msg.header, name=list(JOINTS), position=msg.position,
                             velocity=msg.velocity, effort=tau.tolist())
            if bad.get(k) == 'nonfinite':
                cmd.effort = [float('nan')] + tau.tolist()[1:]
            elif bad.get(k) == 'size':
                cmd.effort = tau.tolist()[:5]
            elif bad.get(k) == 'names':
                cmd.name = ['j1', 'j2', 'j3', 'j4', 'j5', 'j6']
            pub.publish(cmd)

        node.create_subscription(JointState, 'follower/joint_states', answer, STREAM)
        ex = EventsExecutor(context=ros.context)
        ex.add_node(plant)
        ex.add_node(node)
        assert _spin(ex, [plant], lambda: plant.exit_code is not None, 30.0)
        assert _spin(ex, [plant], lambda: 12 in states and bool(diags), 5.0)
        ex.shutdown()
    assert plant.exit_code == 0
    assert plant.rejected == {'nonfinite': 1, 'size': 1, 'names': 1, 'stamp': 0}
    assert plant.plant.hold_steps == 3 and plant.timeouts == 0
    values = {kv.key: kv.value for kv in diags[-1].status[0].values}
    assert values['rejected_commands'] == '3' and values['rejected_names'] == '1'
    k_hold = plant.config.hold_damping_per_s
    for k in bad:
        s = states[k]
        q, v = np.array(s.position), np.array(s.velocity)
        expected = gravity(q) - k_hold * (pin.crba(model, data, q) @ v)
        applied = np.array(states[k + 1].effort)  # effort of state k+1: torque over step k
        assert np.allclose(applied, expected, rtol=1e-9, atol=1e-9), (k, applied, expected)
    good = np.array(states[2].effort)
    assert np.allclose(good, gravity(np.array(states[1].position)), atol=1e-9)


def test_lockstep_watchdog_holds_then_brakes_to_a_stop_with_exit_code_3(tmp_path: Path) -> None:
    """Nobody answers: tick 0 waits start_timeout_s (resending), each next tick
    lockstep_timeout_s; every timeout is a counted fault stepped with the hold, and after
    max_consecutive_timeouts the plant brakes the arm to a stop without waiting any longer
    (hold brake_after_s, then the brakes) and exits with code 3 (never a silent wait)."""
    resent: list[int] = []
    with ros_env() as ros:
        plant = _plant(ros, tmp_path, lockstep_timeout_s=0.15, start_timeout_s=0.5,
                       resend_after_s=0.1, max_consecutive_timeouts=3, duration_s=5.0,
                       brake_after_s=0.1)
        node = ros.node('listener')
        node.create_subscription(JointState, 'follower/joint_states',
                                 lambda m: resent.append(_ns(m.header.stamp)), STREAM)
        ex = EventsExecutor(context=ros.context)
        ex.add_node(plant)
        ex.add_node(node)
        assert _spin(ex, [plant], lambda: plant.exit_code is not None, 30.0)
        ex.shutdown()
    p = plant.plant
    assert plant.exit_code == EXIT_FAULT
    assert plant.timeouts == 3 and plant.stop_reason.startswith('FAULT persists')
    # hold for brake_after_s (100 steps of 1 ms, the two timed-out ticks included), then brake
    assert p.hold_steps == 100 and p.brake_steps >= 1 and plant.k < 5000
    assert plant.at_rest() and p.state.mode == 'brake' and not np.any(p.state.v)
    assert resent.count(0) >= 3          # state 0 resent while waiting (every 0.1 s)
    assert (tmp_path / 'summary.json').exists()


def test_realtime_stale_command_hold_then_brake(tmp_path: Path) -> None:
    """Realtime: commands for 0.1 s, then none: after command_timeout_s the plant holds
    (gravity compensation + damping), after brake_after_s it brakes (q̇ = 0)."""
    efforts: list[tuple[int, str]] = []
    with ros_env() as ros:
        plant = _plant(ros, tmp_path, mode='realtime', duration_s=0.6, brake_after_s=0.2)
        node = ros.node('fake_controller')
        pub = node.create_publisher(JointState, 'follower/effort_command', STREAM)
        model = plant.plant.robot.model
        data = model.createData()
        t_first: list[int] = []

        def answer(msg: JointState) -> None:
            s = _ns(msg.header.stamp)
            if not t_first:
                t_first.append(s)
            efforts.append((s, plant.plant.state.mode))
            if s - t_first[0] < 100_000_000:
                tau = pin.computeGeneralizedGravity(model, data, np.array(msg.position))
                pub.publish(JointState(header=msg.header, name=list(JOINTS),
                                       position=msg.position, velocity=msg.velocity,
                                       effort=tau.tolist()))

        node.create_subscription(JointState, 'follower/joint_states', answer, STREAM)
        ex = EventsExecutor(context=ros.context)
        ex.add_node(plant)
        ex.add_node(node)
        assert _spin(ex, [plant], lambda: plant.exit_code is not None, 30.0)
        ex.shutdown()
    p = plant.plant
    assert plant.exit_code == 0 and p.steps == 600
    assert p.hold_steps > 0 and p.brake_steps > 0
    assert np.all(p.state.v == 0.0) and p.state.mode == 'brake'
    modes = [m for _, m in efforts]
    assert modes.index('hold') < modes.index('brake')
    assert 'command' in modes[:modes.index('hold')]
    assert plant.summary()['commands'] > 0


def test_controller_rejects_bad_states_and_leader_messages() -> None:
    """NaN follower state: rejected, no command; a leader state with NaN accelerations: its
    tool rejected (the joint state used), the controller holds its last desired pose (status
    'holding'); NaN leader positions: the whole leader state rejected, holding too; good
    input: a command stamped with the state it answers, echoing its q and q̇. The leader comes
    as one ``leader/state`` message per tick (q, q̇, q̈): the controller takes nothing else
    of the leader (a tool pose on ``leader/ee_pose`` changes nothing)."""
    from cell import cdr
    from trajectory_msgs.msg import JointTrajectory

    params = node_parameters('free_space', mode='lockstep')
    q0 = np.array(params['plant_sim']['initial_q_rad'])
    cmds: list[JointState] = []
    status: list[np.ndarray] = []
    with ros_env() as ros:
        ctrl = ros.adopt(FollowerControllerNode(context=ros.context, parameter_overrides=(
            _overrides(params['follower_controller'], wait_for_camera=False,
                       use_sim_time=False))))
        node = ros.node('fake_graph')
        pubs = {t: node.create_publisher(c, t, STREAM) for t, c in (
            ('follower/joint_states', JointState), ('leader/state', JointTrajectory))}
        node.create_subscription(JointState, 'follower/effort_command', cmds.append, STREAM)
        node.create_subscription(JointState, 'follower/controller/state',
                                 lambda m: status.append(np.array(m.position)), STREAM)
        ex = EventsExecutor(context=ros.context)
        ex.add_node(ctrl)
        ex.add_node(node)
        assert spin_until(ex, lambda: all(p.get_subscription_count() for p in pubs.values())
                          and ctrl._cmd_pub.get_subscription_count() > 0, 10.0)
        cell = load_cell_config()
        leader_robot = load_robot(cell.leader)
        from leader_sim.core.leader import LeaderArm
        from leader_sim.core.paths import paths_from_config
        from cell.core.scenario import load_scenario
        from cell.conversions import joint_state_msg
        arm = LeaderArm(leader_robot, paths_from_config(
            load_scenario('free_space').leader['path']),
            q0=np.array(params['leader_teleop']['initial_q_rad']))
        codec = cdr.MotionCodec(JOINTS)

        def tick(k: int, *, bad_state: bool = False, bad_accel: bool = False,
                 bad_leader_q: bool = False) -> None:
            t_ns = k * 1_000_000
            ls = arm.step(t_ns * 1e-9, 0.001)
            lq, qdd = ls.q.copy(), ls.qdd.copy()
            if bad_accel:
                qdd[4] = float('nan')
            if bad_leader_q:
                lq[1] = float('nan')
            pubs['leader/state'].publish(codec.encode(t_ns, lq, ls.v, qdd, ls.effort_nm))
            z = np.zeros(3)
            q = q0.copy()
            if bad_state:
                q[2] = float('nan')
            pubs['follower/joint_states'].publish(joint_state_msg(t_ns, JOINTS, q, z.repeat(2),
                                                                  z.repeat(2)))

        tick(0)
        assert spin_until(ex, lambda: len(cmds) == 1, 5.0)
        tick(1, bad_state=True)
        tick(2, bad_accel=True)
        assert spin_until(ex, lambda: len(cmds) == 2, 5.0)
        tick(3)
        assert spin_until(ex, lambda: len(cmds) == 3 and len(status) == 3, 5.0)
        tick(4, bad_leader_q=True)
        tick(5)
        assert spin_until(ex, lambda: len(cmds) == 5 and len(status) == 5, 5.0)
        ex.shutdown()
    assert [_ns(c.header.stamp) for c in cmds] == [0, 2_000_000, 3_000_000, 4_000_000,
                                                   5_000_000]
    assert np.array_equal(np.array(cmds[0].position), q0)
    assert all(len(c.effort) == 6 and np.all(np.isfinite(c.effort)) for c in cmds)
    assert ctrl.rejected_states == 1
    assert ctrl.rejected_leader == {'js': 1, 'tool': 1}
    holding = [s[12] for s in status]                 # records.py: 'holding'
    assert holding == [0.0, 1.0, 0.0, 1.0, 0.0]


def test_controller_counts_a_lost_camera_array() -> None:
    """The camera numbers its arrays (the tick tag's id); one that never arrives is counted.

    Lockstep, waiting for the camera: arrays built by the camera's own encoder
    (``frame_bytes``) tag ticks 0, 1, 3 with numbers 0, 1, 3 -- number 2 (tick 2) is dropped.
    Every state is still answered (tag 3 covers tick 2), the gap is counted once
    (``camera_gaps`` 1, WARN), and a repeated array (the camera's resend) is no gap, nor is
    a restarted camera's number 0 after it."""
    from cell import cdr
    from cell.conversions import joint_state_msg
    from plant_sim.camera_node import frame_bytes
    from trajectory_msgs.msg import JointTrajectory
    from visualization_msgs.msg import MarkerArray

    params = node_parameters('free_space', mode='lockstep')
    q0 = np.array(params['plant_sim']['initial_q_rad'])
    lq0 = np.array(params['leader_teleop']['initial_q_rad'])
    cmds: list[JointState] = []
    diags: list[DiagnosticArray] = []
    with ros_env() as ros:
        ctrl = ros.adopt(FollowerControllerNode(context=ros.context, parameter_overrides=(
            _overrides(params['follower_controller'], use_sim_time=False))))
        node = ros.node('fake_graph')
        pubs = {t: node.create_publisher(c, t, STREAM) for t, c in (
            ('follower/joint_states', JointState), ('leader/state', JointTrajectory),
            ('camera/obstacles', MarkerArray))}
        node.create_subscription(JointState, 'follower/effort_command', cmds.append, STREAM)
        node.create_subscription(DiagnosticArray, 'diagnostics', diags.append, 10)
        ex = EventsExecutor(context=ros.context)
        ex.add_node(ctrl)
        ex.add_node(node)
        assert spin_until(ex, lambda: all(p.get_subscription_count() for p in pubs.values())
                          and ctrl._cmd_pub.get_subscription_count() > 0, 10.0)
        codec, z = cdr.MotionCodec(JOINTS), np.zeros(6)
        sent = {}
        for k in range(5):
            t_ns = k * 1_000_000
            if k in (0, 1, 3, 4):   # (the array of tick 2, number 2, is lost)
                sent[k] = frame_bytes(None, {}, t_ns, seq=k)
                pubs['camera/obstacles'].publish(sent[k])
            pubs['leader/state'].publish(codec.encode(t_ns, lq0, z, z, z))
            pubs['follower/joint_states'].publish(joint_state_msg(t_ns, JOINTS, q0, z, z))
            if k == 3:
                pubs['camera/obstacles'].publish(sent[3])   # a resend: no gap
        # the camera restarted: it numbers from 0 again (no gap), then loses its number 1
        for k, seq in ((5, 0), (6, 2)):
            t_ns = k * 1_000_000
            pubs['camera/obstacles'].publish(frame_bytes(None, {}, t_ns, seq=seq))
            pubs['leader/state'].publish(codec.encode(t_ns, lq0, z, z, z))
            pubs['follower/joint_states'].publish(joint_state_msg(t_ns, JOINTS, q0, z, z))
        assert spin_until(ex, lambda: len(cmds) == 7, 10.0)
        ctrl._publish_diagnostics()
        assert spin_until(ex, lambda: any(st.name.startswith('follower_controller')
                                          for m in diags for st in m.status), 5.0)
        ex.shutdown()
    assert [_ns(c.header.stamp) for c in cmds] == [k * 1_000_000 for k in range(7)]
    assert ctrl.camera_gaps == 2
    (st,) = [st for m in diags for st in m.status if st.name.startswith('follower_controller')]
    values = {kv.key: kv.value for kv in st.values}
    assert values['camera_gaps'] == '2' and st.level == DiagnosticStatus.WARN


def test_bad_parameter_stops_start_up_with_exit_code_2(tmp_path: Path) -> None:
    """The real entry point: a bad parameter value names the parameter, exit code 2."""
    with ros_env() as ros:
        with ManagedProcess(python_module('plant_sim.plant_node', '--ros-args', '-p',
                                          'dt_s:=-0.001'), env=ros.env,
                            log_path=tmp_path / 'plant.log') as proc:
            code = proc.wait(60.0)
            out = proc.output()
    assert code == EXIT_BAD_PARAMETER, out
    assert 'dt_s' in out and 'cannot start' in out


def test_live_teleop_moves_the_leader_reference() -> None:
    """Realtime leader driven by leader/cmd_twist (MoveIt Servo style): a +y twist moves the
    operator reference (leader/reference_pose) and the arm follows it."""
    params = node_parameters('free_space', mode='realtime')
    refs: list[np.ndarray] = []
    tools: list[np.ndarray] = []
    with ros_env() as ros:
        leader = ros.adopt(LeaderTeleopNode(context=ros.context, parameter_overrides=_overrides(
            params['leader_teleop'], teleop=True)))
        node = ros.node('operator')
        twist_pub = node.create_publisher(TwistStamped, 'leader/cmd_twist', 10)
        state_pub = node.create_publisher(JointState, 'follower/joint_states', STREAM)

        def position(m: PoseStamped) -> np.ndarray:
            return np.array([m.pose.position.x, m.pose.position.y, m.pose.position.z])

        node.create_subscription(PoseStamped, 'leader/reference_pose',
                                 lambda m: refs.append(position(m)), STREAM)
        node.create_subscription(PoseStamped, 'leader/ee_pose',
                                 lambda m: tools.append(position(m)), STREAM)
        ex = EventsExecutor(context=ros.context)
        ex.add_node(leader)
        ex.add_node(node)
        assert spin_until(ex, lambda: state_pub.get_subscription_count() > 0
                          and twist_pub.get_subscription_count() > 0, 10.0)
        start = JointState(name=list(JOINTS), position=[0.0] * 6, velocity=[0.0] * 6,
                           effort=[0.0] * 6)
        start.header.stamp = node.get_clock().now().to_msg()
        state_pub.publish(start)                      # the run's epoch: the leader starts
        assert _spin(ex, [leader], lambda: len(refs) > 5, 10.0)
        end = time.monotonic() + 0.8
        while time.monotonic() < end:
            cmd = TwistStamped()
            cmd.header.frame_id = 'world'
            cmd.twist.linear.y = 0.2
            twist_pub.publish(cmd)
            _spin(ex, [leader], lambda: False, 0.02)
        ex.shutdown()
    assert leader.teleop and leader.path.commands > 10
    d_ref = refs[-1] - refs[0]
    d_tool = tools[-1] - tools[0]
    assert d_ref[1] > 0.08 and abs(d_ref[0]) < 1e-6 and abs(d_ref[2]) < 1e-6
    assert d_tool[1] > 0.005
