"""``leader_teleop``: the simulated leader arm, on the scenario's path or driven by live teleop.

Usage::

    python -m leader_sim.teleop_node --ros-args --params-file config/leader_sim.yaml
        -p scenario:=free_space -p mode:=realtime
    python -m leader_sim.teleop_node --ros-args -p teleop:=true -p mode:=realtime

A :class:`~leader_sim.core.leader.LeaderArm` (one parameter per ``LeaderConfig`` field, the
scenario's ``leader.pd`` / ``leader.config`` as defaults, like ``leader_follower_cell.assembly``)
follows the scenario's ``leader.path``, or -- with ``teleop:=true`` or a ``teleop`` path -- a
:class:`~leader_sim.core.paths.TwistTeleop` fed by ``leader/cmd_twist``
(``geometry_msgs/TwistStamped``; ``header.frame_id`` 'tool' / 'tool0' (or the same with
``leader_joint_prefix``) = tool frame, 'world' or empty = world; any other frame is rejected,
logged and counted, ``twist_rejected_frames`` in diagnostics; commands older than
``teleop_timeout_s`` decay to rest). ``leader_joint_prefix`` (default '') prefixes the joint
names of ``leader/joint_states`` (e.g. ``leader_``, as one ``joint_state_broadcaster`` for
both arms names them). ``initial_q_rad``
(default: the thesis IK of the path's start pose) sets the start configuration.

Per tick k it publishes, stamped t_k: ``leader/joint_states`` (position, velocity, effort =
motor torque) and ``leader/state`` (trajectory_msgs/JointTrajectory, one point: q, q̇, q̈ of
the step, the torque; the controller's one leader message per tick, from which it derives
the tool state with `cell.core.tool_kinematics.ToolKinematics`, bitwise this arm's); every
``tool_every()``-th tick (``tool_rate_hz``, 50 Hz) ``leader/ee_pose``, ``leader/ee_twist``,
``leader/ee_accel`` (the leader's own tool state in the world frame, for users and plots);
every 10th tick ``leader/reference_pose`` (the operator path); exactly as ``cell simulate``
does.

- lockstep: one step per ``clock`` message (use_sim_time). A scripted leader does not depend
  on the follower, so on clock k it also computes and publishes tick k+1 (look-ahead): the
  controller holds the leader state of a tick before the plant's state of that tick arrives,
  and the lockstep barrier never waits for this node. The messages are those clock-driven
  ticks would give (same steps, same order); none goes out past ``lookahead_until_s`` (the
  run's end, set by ``cell run``). With live teleop (``leader/cmd_twist``) there is no
  look-ahead. ``dt_s`` must be the plant's step; ``publish_decimation`` must be 1 (the
  controller waits for the leader state of every tick). A repeated clock (the plant resends
  a tick nobody answered) republishes the same messages.
- realtime: starts at the first ``follower/joint_states`` message (its stamp is the run's
  wall-clock epoch), wakes every ``publish_decimation * dt_s`` on a steady timer, integrates
  up to now on the ``dt_s`` grid (catching up when late) and publishes the last step, stamped
  epoch + k dt (``leader/reference_pose``: every 10th publication).

Diagnostics at 1 Hz: steps, saturated steps, teleop commands/rejected/timeouts, path error.
"""

from __future__ import annotations

import math
import sys
from typing import Any

from cell import cdr, topics
from cell.conversions import diagnostic_msg, stamp_ns
from cell.core.transforms import matrix_to_quat
from cell.lockstep import endpoint_counts, LockstepTicks, node_time_ns, StartGate
from cell.node_params import (declare_diagnostics_period, declare_joint_names, declare_mode,
                              declare_scenario, lookahead_until_ns, NodeStartError)
from cell.node_runtime import run_node, steady_timer, Throttle
from cell.params import declare_config
from cell.qos import qos_for
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import AccelStamped, PoseStamped, TwistStamped
import numpy as np
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory

NODE_NAME = 'leader_teleop'
JOINTS = ('joint_a1', 'joint_a2', 'joint_a3', 'joint_a4', 'joint_a5', 'joint_a6')
TOOL_FRAMES = ('tool', 'tool0')
WORLD_FRAMES = ('world', '')


def twist_frame(frame_id: str, tool_frames: Any = TOOL_FRAMES) -> str | None:
    """'tool' or 'world' for a cmd_twist's ``header.frame_id``; None: neither (rejected)."""
    if frame_id in tool_frames:
        return 'tool'
    if frame_id in WORLD_FRAMES:
        return 'world'
    return None


def leader_overrides(scenario: Any) -> dict[str, Any]:
    """The scenario's LeaderConfig overrides (``leader.pd`` and ``leader.config``)."""
    over: dict[str, Any] = {}
    for key in ('pd', 'config'):
        over.update(scenario.leader.get(key) or {})
    return over


class LeaderTeleopNode(Node):
    """The leader arm in the graph (module docstring)."""

    def __init__(self, **kwargs: Any) -> None:
        """Declare the parameters, build the arm and its path, create the endpoints.

        Args:
            **kwargs: passed to ``Node`` (``context``, ``parameter_overrides``, ...).

        Raises:
            NodeStartError, ParameterError, LeaderSimError: a bad parameter (named).
        """
        super().__init__(NODE_NAME, **kwargs)
        from cell.core.cell_config import load_cell_config
        from cell.core.robot import load_robot
        from leader_sim.core.config import LeaderConfig
        from leader_sim.core.leader import LeaderArm
        from leader_sim.core.paths import paths_from_config, TwistTeleop

        self.exit_code: int | None = None
        self.spin_timeout_s = 0.05
        scenario = declare_scenario(self)
        self.mode = declare_mode(self)
        over = leader_overrides(scenario)
        if over:
            LeaderConfig.from_dict({**{f: getattr(LeaderConfig(), f)
                                       for f in LeaderConfig.__dataclass_fields__}, **over},
                                   where=f'{scenario.path}: leader')
        self.config = cfg = declare_config(self, LeaderConfig, overrides=over)
        teleop = bool(self.declare_parameter('teleop', False).value)
        q0 = self.declare_parameter('initial_q_rad', Parameter.Type.DOUBLE_ARRAY).value
        if self.mode == 'lockstep' and cfg.publish_decimation != 1:
            raise NodeStartError(f'{NODE_NAME}: bad parameter publish_decimation: must be 1 in '
                                 f'lockstep mode (got {cfg.publish_decimation})')
        path = paths_from_config(scenario.leader['path'], where=f'{scenario.path}: leader.path',
                                 teleop_defaults=None)
        if isinstance(path, TwistTeleop):
            path = paths_from_config(scenario.leader['path'],
                                     where=f'{scenario.path}: leader.path',
                                     teleop_defaults=cfg.teleop_config())
        elif teleop:
            path = TwistTeleop(path.pose(0.0), cfg.teleop_config())
        self.path = path
        self.teleop = isinstance(path, TwistTeleop)
        if q0 is not None and len(q0) not in (0, 6):
            raise NodeStartError(f'{NODE_NAME}: bad parameter initial_q_rad: must be 6 '
                                 f'numbers (or empty), got {list(q0)}')
        q0 = np.array(q0, dtype=float) if q0 is not None and len(q0) == 6 else None
        if q0 is not None and not np.all(np.isfinite(q0)):
            raise NodeStartError(f'{NODE_NAME}: bad parameter initial_q_rad: not finite')
        cell = load_cell_config()
        self.arm = LeaderArm(load_robot(cell.leader), path, cfg, q0=q0)
        self._dt = cfg.dt_s
        self._dt_ns = int(round(cfg.dt_s * 1e9))

        def pub(cls: Any, topic: str) -> Any:
            return self.create_publisher(cls, topic, qos_for(topic))

        self._js_pub = pub(JointState, topics.LEADER_JOINT_STATES)
        joints = declare_joint_names(self, 'leader')  # published with the arm's prefix
        self._js_codec = cdr.JointStateCodec(joints)
        self._state_pub = pub(JointTrajectory, topics.LEADER_STATE)
        self._state_codec = cdr.MotionCodec(joints)
        self._tool_every = cfg.tool_every()
        prefix = joints[0][:-len(JOINTS[0])]
        self._tool_frames = frozenset(TOOL_FRAMES) | {prefix + f for f in TOOL_FRAMES}
        self.rejected_twist_frames = 0
        self._pose_pub = pub(PoseStamped, topics.LEADER_EE_POSE)
        self._twist_pub = pub(TwistStamped, topics.LEADER_EE_TWIST)
        self._accel_pub = pub(AccelStamped, topics.LEADER_EE_ACCEL)
        self._ref_pub = self.create_publisher(PoseStamped, topics.LEADER_REFERENCE,
                                              qos_for(topics.LEADER_EE_POSE))
        self._diag_pub = pub(DiagnosticArray, topics.DIAGNOSTICS)
        self._pubs = [self._js_pub, self._state_pub, self._pose_pub, self._twist_pub,
                      self._accel_pub, self._ref_pub]
        self._gate = StartGate(self, self._pubs)
        self._subs: list[Any] = []
        if self.teleop:
            self._subs.append(self.create_subscription(
                TwistStamped, topics.LEADER_CMD_TWIST, self._on_twist,
                qos_for(topics.LEADER_CMD_TWIST)))
        self.k = 0                      # index of the next tick to publish
        self._epoch_ns: int | None = None
        self._start_sub = None
        self._t_now = 0.0
        self.published = 0
        self._last_step: Any = None
        self._throttle = Throttle(1.0)
        # lockstep ticks, one ahead (teleop input must act when it arrives: none then), not
        # past lookahead_until_s (the run's end) [s]
        self._ticks = LockstepTicks(
            self, self._gate, self._lockstep_tick, lambda tick: self._publish(*tick),
            self._dt_ns, lookahead=not self.teleop, until_ns=lookahead_until_ns(
                self, self.declare_parameter('lookahead_until_s', math.inf).value))
        self._next_pub_k = 0            # realtime: first step index of the next publication
        if self.mode == 'lockstep':
            self._subs.append(self._ticks.subscribe())
        else:
            self._start_sub = self.create_subscription(
                JointState, topics.FOLLOWER_JOINT_STATES, self._on_first_state,
                qos_for(topics.FOLLOWER_JOINT_STATES))
            self._subs.append(self._start_sub)
        steady_timer(self, declare_diagnostics_period(self), self._publish_diagnostics)
        self.get_logger().info(f'{scenario.name}: {"teleop" if self.teleop else path.kind} '
                               f'path, dt {cfg.dt_s * 1e3:g} ms, {self.mode}')

    # -- publishing -----------------------------------------------------------------------

    def _publish(self, k: int, t_ns: int, ls: Any) -> None:
        tool = ls.tool
        # as CDR bytes (cell.cdr): ~10x cheaper than building and serializing messages
        self._js_pub.publish(self._js_codec.encode(t_ns, ls.q, ls.v, ls.effort_nm))
        self._state_pub.publish(self._state_codec.encode(t_ns, ls.q, ls.v, ls.qdd,
                                                         ls.effort_nm))
        every = self._tool_every
        if every and k % every == 0:   # the tool topics at their display rate
            pose, twist, accel = cdr.tool_state_bytes(t_ns, tool)
            self._pose_pub.publish(pose)
            self._twist_pub.publish(twist)
            self._accel_pub.publish(accel)
        if k % topics.REFERENCE_EVERY == 0:
            self._ref_pub.publish(cdr.encode_pose(t_ns, ls.reference.position,
                                                  matrix_to_quat(ls.reference.rotation)))
        self.published += 1
        self._last_step = ls

    # -- lockstep -------------------------------------------------------------------------

    def _lockstep_tick(self, t_ns: int) -> tuple[int, int, Any]:
        """Step to t_ns and publish that tick (`LockstepTicks`); what was published."""
        k = self.k
        ls = self.arm.step(t_ns * 1e-9, self._dt)
        self._publish(k, t_ns, ls)
        self.k = k + 1
        self._t_now = t_ns * 1e-9
        return k, t_ns, ls

    # -- realtime -------------------------------------------------------------------------

    def _on_first_state(self, msg: JointState) -> None:
        if self._epoch_ns is not None:
            return
        self._epoch_ns = stamp_ns(msg.header.stamp)
        steady_timer(self, self._dt * self.config.publish_decimation, self._on_timer)
        self.get_logger().info('started (first follower state)')

    def _on_timer(self) -> None:
        """Realtime: step up to now on the dt grid; publish the last step of each period."""
        if self._epoch_ns is None or not self._gate.ready():
            return
        if self._start_sub is not None:
            self._subs.remove(self._start_sub)
            self.destroy_subscription(self._start_sub)
            self._start_sub = None
        due = (self.get_clock().now().nanoseconds - self._epoch_ns) // self._dt_ns
        k = self.k
        ls, last = None, k
        while k <= due:
            self._t_now = k * self._dt_ns * 1e-9
            ls, last = self.arm.step(self._t_now, self._dt), k
            k += 1
        self.k = k
        if ls is not None and last >= self._next_pub_k:
            dec = self.config.publish_decimation
            self._publish(last // dec, self._epoch_ns + last * self._dt_ns, ls)
            self._next_pub_k = (last // dec + 1) * dec

    # -- teleop ---------------------------------------------------------------------------

    def _on_twist(self, msg: TwistStamped) -> None:
        from leader_sim.core.errors import LeaderSimError

        lin = msg.twist.linear
        ang = msg.twist.angular
        frame = twist_frame(msg.header.frame_id, self._tool_frames)
        if frame is None:
            self.rejected_twist_frames += 1
            if self._throttle('twist_frame'):
                self.get_logger().warning(
                    f'rejected cmd_twist: header.frame_id {msg.header.frame_id!r} is neither '
                    f'a tool frame ({", ".join(sorted(self._tool_frames))}) nor the world '
                    f'({", ".join(repr(f) for f in WORLD_FRAMES)}); '
                    f'{self.rejected_twist_frames} rejected')
            return
        try:
            self.path.command(self._t_now, (lin.x, lin.y, lin.z), (ang.x, ang.y, ang.z), frame)
        except LeaderSimError as exc:
            if self._throttle('twist'):
                self.get_logger().warning(f'rejected cmd_twist: {exc}')

    # -- misc -----------------------------------------------------------------------------

    def poll(self) -> None:
        """Open the start gate when a clock tick is waiting for it."""
        self._ticks.drain()

    def _publish_diagnostics(self) -> None:
        arm = self.arm
        values: dict[str, object] = {
            'steps': arm.steps, 'published': self.published,
            'saturated_steps': arm.saturated_steps, 'clock_gaps': self._ticks.gaps,
            'clock_out_of_order': self._ticks.out_of_order,
            'republished': self._ticks.republished,
            'teleop': self.teleop, **endpoint_counts(self._pubs, self._subs)}
        ls = self._last_step
        if ls is not None:
            values['path_position_error_m'] = f'{ls.position_error_m:.5f}'
            values['path_rotation_error_rad'] = f'{ls.rotation_error_rad:.5f}'
        if self.teleop:
            values.update({'twist_commands': self.path.commands,
                           'twist_rejected': self.path.rejected,
                           'twist_rejected_frames': self.rejected_twist_frames,
                           'twist_timeouts': self.path.timeouts,
                           'twist_timed_out': self.path.timed_out(self._t_now)})
        level = 1 if (self.teleop and (self.path.rejected or self.rejected_twist_frames)
                      ) or self._ticks.gaps else 0
        self._diag_pub.publish(diagnostic_msg(
            node_time_ns(self, self._ticks.last_clock_ns), f'{NODE_NAME}: leader',
            self.get_name(), level,
            f'{self.published} ticks published', values))

    def close(self) -> None:
        """Nothing to flush."""


def main(args: list[str] | None = None) -> int:
    """Run the leader until stopped."""
    return run_node(LeaderTeleopNode, NODE_NAME, args)


if __name__ == '__main__':
    sys.exit(main())
