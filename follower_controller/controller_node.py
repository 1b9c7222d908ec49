"""``follower_controller``: synchronization with full-body obstacle avoidance, as a node.

Usage::

    python -m follower_controller.controller_node --ros-args
        --params-file config/follower_controller.yaml -p scenario:=room_ee -p use_sim_time:=true

A :class:`~follower_controller.core.controller.FollowerController` (one parameter per
``ControllerConfig`` field, the scenario's ``controller:`` section as defaults; its obstacle
``field`` choices are read from the scenario) answers every ``follower/joint_states`` message
with a torque on ``follower/effort_command`` (``sensor_msgs/JointState``: names, position and
velocity echo the state, effort = τ; stamp = the state it answers). Also published:
``follower/controller/state`` (sensor_msgs/JointState as named values: ``name`` = the
``cell.core.records`` fields, ``position`` = ``cell.core.records.controller_state_values``;
docs/records.md), optionally ``follower/effort_controller/commands``
(``publish_forward_command``; Float64MultiArray of τ for a ros2_control forward command
controller). With ``output:=position`` (a position-controlled robot: KUKA RSI, ros2_control's
forward position controller) the law answers the state of a reference model of the arm
(:mod:`follower_controller.core.position_output`) and the node publishes, in place of the
effort command, ``follower/position_command`` each state (JointState: position = the setpoint
q_r, velocity = q̇_r, effort = the law's τ; stamp = the state it answers) and the setpoints on
``follower/position_controller/commands`` (Float64MultiArray) every ``position_cycle_s``
(4 ms). Also ``follower/controller/markers`` (link capsules, closest-point lines of the
obstacle pairs within ρ₀, the desired tool pose; at most ``markers_rate_hz``, 0 = off) and
``diagnostics`` (1 Hz).

The leader comes in one message per tick, ``leader/state`` (trajectory_msgs/JointTrajectory,
one point: q, q̇, q̈ at the stamp, :mod:`cell.cdr.trajectory`); the node derives the leader's
tool state (pose, J q̇, J q̈ + J̇q̇) from it with the leader's model
(`cell.core.tool_kinematics.ToolKinematics`: the code the leader's own step runs, so the bits
are the leader's), when a tick uses it. The leader's ``ee_pose`` / ``ee_twist`` /
``ee_accel`` are for users, at a display rate; this node does not read them.

- lockstep: state k is computed once the node holds the leader state stamped t_k
  (``leader/state``) and a camera MarkerArray
  tagged t_k or later (the camera publishes an array on the ticks that release a frame, each
  tagged with its tick stamp by a DELETE marker in namespace ``camera_tick``, and a tag-only
  one when it has released none for a while: an array tagged T says the ticks since the
  previous array released no frame, ``cell.lockstep.SparseTicks``; the frame of tick k is
  the array tagged t_k, if any; ``wait_for_camera:=false`` for a graph without camera).
  Waiting is event-driven: every callback stores its message and computes whatever became
  complete, so the inputs of each tick are exactly those of ``cell simulate`` however the
  processes are scheduled. Everything is keyed by stamp, so a repeated message is harmless: a
  repeated state that was already answered gets the same command again (the plant resends a
  state whose command it did not receive).
- realtime: each state is computed at once (its subscription keeps only the newest sample, so
  a controller that falls behind skips states instead of answering a backlog of stale ones),
  with the latest complete leader state (when it was received more than ``leader_timeout_s``
  ago the reference is stale: leader tool None, the controller holds its last desired pose,
  and the arm's last known configuration stays an obstacle) and the observations of the
  camera frames received since the previous state. Times given to the core are relative to
  the first state's stamp.

Parameter precedence is ``cell.params``': ROS parameters (params files, ``-p``) win over the
scenario's ``controller:`` values, which win over the defaults. ``cell run`` passes every
value resolved the way ``cell simulate`` resolves it (scenario over config/*.yaml).

Rejected with counters (and a log line at most once per second): follower states and leader
states with wrong names or sizes, non-finite positions or velocities, not one point
(``rejected_leader_joint_states``: that tick's leader joint state and tool are None), leader
states whose accelerations are missing or not finite (``rejected_leader_tool``: the tool is
None, the joint state is used), camera markers that fail to decode, and any of these stamped
more than ``stamp_tolerance_s`` (0.1 s) ahead of the node's clock (lockstep: the last tick
computed; realtime: the ROS clock), which answer no tick the graph has reached
(``rejected_stamps_*``). A lost camera array is counted (``camera_gaps``, WARN): each
array's tick tag carries its sequence number (``plant_sim.camera_node.tick_record``), and
one that skips numbers says how many arrays did not arrive since the first one received (a
repeat or an older number, a resend or a restarted camera, is no gap). Pending leader
states and camera ticks are kept by stamp in bounded buffers (``PENDING_CAPACITY``; the
oldest other stamp is evicted and counted), so a backlog -- a stopped and resumed process, a
burst of odd stamps -- can neither grow them nor evict the stamp just received.
"""

from __future__ import annotations

import bisect
from collections import deque
import math
import sys
import time
from typing import Any, NamedTuple, Sequence

from cell import cdr, topics
from cell.conversions import (ConversionError, diagnostic_msg, MarkerFields,
                              obstacles_from_records)
from cell.core.records import CONTROLLER_STATE_FIELDS, controller_state_values
from cell.lockstep import endpoint_counts, node_time_ns, StampBuffer, StartGate
from cell.node_params import (declare_diagnostics_period, declare_joint_names, declare_mode,
                              declare_scenario, declare_stamp_tolerance, NodeStartError)
from cell.node_runtime import percentiles_ms, run_node, steady_timer, Throttle
from cell.params import declare_config
from cell.qos import latest_only_qos, qos_for
from diagnostic_msgs.msg import DiagnosticArray
from follower_controller.core.controller import ControllerInput
from follower_controller.core.errors import ControllerError
from follower_controller.core.joint_limits import CLEARANCE_CODE, describe_limit
import numpy as np
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from trajectory_msgs.msg import JointTrajectory
from visualization_msgs.msg import Marker, MarkerArray

NODE_NAME = 'follower_controller'
JOINTS = ('joint_a1', 'joint_a2', 'joint_a3', 'joint_a4', 'joint_a5', 'joint_a6')
TICK_NS = 'camera_tick'  # the camera's tick tag (plant_sim.camera_node.tick_marker)
_BAD = object()   # a rejected leader state (its stamp is known)
# Pending stamps kept at most (2 s at 1 kHz, twice a keep-last-1000 subscription's backlog);
# beyond, the oldest other stamp is evicted and counted (cell.lockstep.StampBuffer)
PENDING_CAPACITY = 2000


class LeaderInput(NamedTuple):
    """The leader at one stamp, as the controller core takes it (None: missing or rejected)."""

    tool: Any
    q: np.ndarray | None
    v: np.ndarray | None


_ARROW_ON_Z = np.array([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])


def controller_markers(t_ns: int, robot: Any, q: np.ndarray, status: Any,
                       lines: Sequence[tuple[np.ndarray, np.ndarray]] = (),
                       frame_id: str = 'world') -> bytes:
    """Markers of one controller tick, serialized: capsules, closest-point lines, desired pose.

    Written by :func:`cell.cdr.encode_marker_array` (building Marker objects took ~1 ms, a
    stall of the 1 kHz loop at every marker tick).

    Args:
        t_ns: stamp [ns].
        robot: a follower RobotModel (its own instance: the FK runs on its data).
        q: follower joint positions [rad].
        status: the ControllerStatus of the tick.
        lines: (robot point, obstacle point) pairs [m] (fig. 4.8).
        frame_id: the fixed frame.
    """
    from cell.core.transforms import matrix_to_quat

    sec, nsec = int(t_ns) // 1_000_000_000, int(t_ns) % 1_000_000_000
    seg = robot.segments(q)
    unit, zero = (0.0, 0.0, 0.0, 1.0), (0.0, 0.0, 0.0)

    def marker(ns: str, mid: int, mtype: int, scale: tuple, color: tuple,
               points: tuple = (), position: tuple = zero,
               orientation: tuple = unit) -> MarkerFields:
        return MarkerFields(sec, nsec, frame_id, ns, mid, mtype, Marker.ADD, position,
                            orientation, scale, color, '', points)

    out = [marker('capsules', i, Marker.LINE_LIST, (2.0 * r, 0.0, 0.0), (0.2, 0.5, 0.9, 0.5),
                  (tuple(a), tuple(b)))
           for i, (r, a, b) in enumerate(zip(seg.radius.tolist(), seg.a.tolist(),
                                             seg.b.tolist()))]
    out.append(marker('closest_points', 0, Marker.LINE_LIST, (0.005, 0.0, 0.0),
                      (1.0, 0.1, 0.1, 1.0),
                      tuple(tuple(map(float, p)) for a, b in lines for p in (a, b))))
    # the arrow points along the marker's x axis: turn it onto the tool's z (approach) axis
    rz = np.asarray(status.desired_rotation) @ _ARROW_ON_Z
    out.append(marker('reference', 0, Marker.ARROW, (0.15, 0.015, 0.015), (0.1, 0.9, 0.2, 1.0),
                      position=tuple(map(float, status.desired_position)),
                      orientation=tuple(matrix_to_quat(rz).tolist())))
    return cdr.encode_marker_array(out)


class FollowerControllerNode(Node):
    """The follower controller in the graph (module docstring)."""

    def __init__(self, **kwargs: Any) -> None:
        """Declare the parameters, build the controller, create the endpoints.

        Args:
            **kwargs: passed to ``Node`` (``context``, ``parameter_overrides``, ...).

        Raises:
            NodeStartError, ParameterError, ControllerError: a bad parameter (named).
        """
        super().__init__(NODE_NAME, **kwargs)
        from cell.core.cell_config import load_cell_config
        from cell.core.robot import load_robot
        from cell.core.tool_kinematics import ToolKinematics
        from follower_controller.core.config import ControllerConfig
        from follower_controller.core.controller import FollowerController

        self.exit_code: int | None = None
        self.spin_timeout_s = 0.05
        scenario = declare_scenario(self)
        self.mode = declare_mode(self)
        self.lockstep = self.mode == 'lockstep'
        self._stamp_tol_ns = declare_stamp_tolerance(self)
        ControllerConfig.from_dict(scenario.controller)  # unknown keys / bad values: named
        # live: leader_timeout_s is read by this node per state (the core never sees it)
        self.config = cfg = declare_config(
            self, ControllerConfig, overrides=dict(scenario.controller),
            live=(('leader_timeout_s',), lambda new: setattr(self, 'config', new)))
        p = self.declare_parameter
        self._forward = bool(p('publish_forward_command', False).value)
        self._marker_rate = float(p('markers_rate_hz', 30.0).value)
        self._wait_camera = bool(p('wait_for_camera', True).value)
        self._follower_joints = declare_joint_names(self, 'follower')
        self._leader_joints = declare_joint_names(self, 'leader')
        if not (math.isfinite(self._marker_rate) and 0.0 <= self._marker_rate <= 1000.0):
            raise NodeStartError(f'{NODE_NAME}: bad parameter markers_rate_hz: must be in '
                                 f'[0, 1000], got {self._marker_rate}')
        self.fields = scenario.obstacle_fields()
        cell = load_cell_config()
        self.controller = FollowerController(cfg, load_robot(cell.follower),
                                             load_robot(cell.leader), cell.sync_offset)
        self._viz_robot = load_robot(cell.follower)
        # the leader's tool state from leader/state: the leader's own code, its own Data
        self._leader_kin = ToolKinematics(load_robot(cell.leader))
        self._warm_up(scenario)

        def pub(cls: Any, topic: str) -> Any:
            return self.create_publisher(cls, topic, qos_for(topic))

        # position output: the law on a reference model, its setpoints on the robot's cycle
        self._position = None
        if cfg.output == 'position':
            from follower_controller.core.position_output import (PositionOutput,
                                                                  position_output_config)
            self._position = PositionOutput(load_robot(cell.follower),
                                            position_output_config(cfg))
            self._cmd_pub = pub(JointState, topics.FOLLOWER_POSITION_COMMAND)
            self._fwd_pub = pub(Float64MultiArray, topics.FOLLOWER_POSITION_FORWARD)
        else:
            self._cmd_pub = pub(JointState, topics.FOLLOWER_EFFORT_COMMAND)
            self._fwd_pub = pub(Float64MultiArray, topics.FOLLOWER_EFFORT_FORWARD) \
                if self._forward else None
        self._prev_s: int | None = None   # the stamp computed before (position output's dt)
        self._state_pub = pub(JointState, topics.CONTROLLER_STATE)
        self._marker_pub = pub(MarkerArray, topics.CONTROLLER_MARKERS)
        self._diag_pub = pub(DiagnosticArray, topics.DIAGNOSTICS)
        gated = [self._cmd_pub, self._state_pub]
        if self._fwd_pub is not None:
            gated.append(self._fwd_pub)
        self._gate = StartGate(self, gated)
        self._pubs = gated + [self._marker_pub]
        self._subs: list[Any] = []

        def sub(cls: Any, topic: str, cb: Any, qos: Any = None, raw: bool = False) -> None:
            self._subs.append(self.create_subscription(cls, topic, cb, qos or qos_for(topic),
                                                       raw=raw))

        # The per-tick topics arrive and leave as CDR bytes (cell.cdr: ~10x cheaper than
        # message objects). Realtime: answer the newest state, never a backlog.
        # joints matched by name (a superset accepted), each arm's names with its prefix
        self._js_codec = cdr.JointStateCodec(self._follower_joints)
        self._leader_codec = cdr.MotionCodec(self._leader_joints)
        # the record: named values (name = the fields, position = the values; records.py)
        self._record_codec = cdr.JointStateCodec(CONTROLLER_STATE_FIELDS)
        sub(JointState, topics.FOLLOWER_JOINT_STATES, self._on_state,
            None if self.lockstep else latest_only_qos(topics.FOLLOWER_JOINT_STATES), raw=True)
        sub(JointTrajectory, topics.LEADER_STATE, self._on_leader, raw=True)
        sub(MarkerArray, topics.CAMERA_OBSTACLES, self._on_camera, raw=True)

        # lockstep barrier
        self._states: list[tuple[int, Any, float]] = []  # (stamp, arrays, recv), stamp order
        self._camera = StampBuffer(PENDING_CAPACITY)            # tick stamp -> observations
        self._camera_through_ns = -1                            # the newest camera tag
        self._last_done_ns = -1                                 # last state computed
        self._last_cmd: bytes | None = None
        self._leader = StampBuffer(PENDING_CAPACITY)            # stamp -> JointMotion/_BAD
        # realtime
        self._latest_leader: tuple[Any, float] | None = None    # (JointMotion/_BAD, recv)
        self._rt_obs: list = []
        self._epoch_ns: int | None = 0 if self.lockstep else None
        self._last_marker_t = -math.inf
        # counters
        self.states = 0
        self.commands = 0
        self.rejected_states = 0
        self.rejected_leader = {'js': 0, 'tool': 0}
        self.rejected_camera = 0
        self.rejected_stamps = {'state': 0, 'leader': 0, 'camera': 0}  # ahead of the clock
        self.dropped_states = 0
        self.controller_errors = 0
        self.stale_leader_ticks = 0
        self.holding_ticks = 0
        # the robot's limits (joint_limits): ticks that slowed the sync part / the avoidance
        # part, the binding limit seen most recently and the smallest sync scale
        self.sync_scaled_ticks = 0
        self.avoid_scaled_ticks = 0
        self.guarded_ticks = 0   # ticks the clearance guard moved q̈ (joint_limits)
        self._guarded_at_last_diag = 0
        self.last_limit = ''
        self.min_sync_scale = 1.0
        self._held_at_last_diag = 0
        self.camera_frames = 0
        self.pairing_errors = 0
        self.untagged_camera = 0
        self.camera_gaps = 0            # camera arrays lost (their tags' sequence numbers)
        self._camera_seq: int | None = None
        self.republished = 0
        self._solve_s: deque[float] = deque(maxlen=2000)
        self._wait_s: deque[float] = deque(maxlen=2000)
        self._throttle = Throttle(1.0)
        steady_timer(self, declare_diagnostics_period(self), self._publish_diagnostics)
        self.get_logger().info(
            f'{scenario.name}: avoidance {cfg.avoidance}, {cfg.distance_backend}, gamma '
            f'{cfg.gamma_mode}, {len(self.fields)} obstacles, {self.mode}')

    def _warm_up(self, scenario: Any) -> None:
        """One throw-away step with the scenario's obstacles, then a reset.

        The first call of a numba kernel loads it from the cache (about 0.3 s for the
        distance estimator): paid here, before the start gate opens, not at the first tick
        (a realtime run would otherwise start with a burst of late commands).
        """
        from cell.core.obstacles import pose_matrix
        from cell.core.observation import ObstacleObservation

        obs = []
        for o in scenario.obstacles:
            st = o.motion.state(0.0)
            obs.append(ObstacleObservation(o.id, o.shape, pose_matrix(st.position, st.rotation),
                                           0.0))
        q = np.array([0.4, -1.2, 1.3, 0.0, 0.6, 0.0])
        try:
            self.controller.step(ControllerInput(0.0, q, np.zeros(6), None, q, np.zeros(6),
                                                 obs or None, self.fields))
        finally:
            self.controller.reset()

    # -- inputs ---------------------------------------------------------------------------

    def _joint_state(self, raw: bytes, what: str, counter: Any,
                     codec: Any = None) -> tuple[int | None, Any]:
        """(stamp, arrays) of JointState bytes; arrays None (counted, logged) if rejected."""
        try:
            fs = (codec or self._js_codec).decode(raw)
            return fs.stamp_ns, fs
        except ConversionError as exc:
            counter()
            try:
                s: int | None = cdr.stamp_of(raw)
            except ConversionError:
                s = None
            if self._throttle(what):
                self.get_logger().warning(f'rejected {what} stamped {s} ns: {exc}')
            return s, None

    def _now_ns(self) -> int:
        """The node's clock [ns]: lockstep the last tick computed (sim time), else ROS time."""
        if self.lockstep:
            return max(self._last_done_ns, 0)
        return self.get_clock().now().nanoseconds

    def _stamp_ok(self, s: int, what: str, kind: str) -> bool:
        """False (counted, logged at 1 Hz) for a stamp beyond the clock + stamp_tolerance_s."""
        now = self._now_ns()
        if s <= now + self._stamp_tol_ns:
            return True
        self.rejected_stamps[kind] += 1
        if self._throttle(f'stamp_{kind}'):
            self.get_logger().warning(
                f'rejected {what} stamped {s * 1e-9:.6f} s: {(s - now) * 1e-9:.3f} s ahead of '
                f'the node clock ({now * 1e-9:.6f} s, tolerance {self._stamp_tol_ns * 1e-9:g} '
                f's; {self.rejected_stamps[kind]} so far)')
        return False

    def _count_rejected_state(self) -> None:
        self.rejected_states += 1

    def _on_state(self, raw: bytes) -> None:
        recv = time.monotonic()
        self.states += 1
        s, fs = self._joint_state(raw, 'follower state', self._count_rejected_state)
        if s is None or not self._stamp_ok(s, 'follower state', 'state'):
            return
        if self._epoch_ns is None:
            self._epoch_ns = s
        if self.lockstep:
            if s <= self._last_done_ns:
                if s == self._last_done_ns and self._last_cmd is not None:
                    self._cmd_pub.publish(self._last_cmd)  # the plant resent the state
                    self.republished += 1
                return
            if fs is None:
                # rejected (counted): not queued, so it neither takes the tick of a valid
                # state with its stamp nor holds back the queue; the plant, unanswered,
                # resends and then treats the missing command as its fault
                return
            if any(q[0] == s for q in self._states):
                return
            if len(self._states) >= PENDING_CAPACITY:
                self.dropped_states += 1
                if self._throttle('dropped_state'):
                    self.get_logger().error(
                        f'{len(self._states)} states wait for their leader state or camera '
                        f'frame: dropped the state stamped {s * 1e-9:.6f} s')
                return
            # in stamp order: a state stamped ahead (within the tolerance) waits behind the
            # ticks before it instead of blocking them
            bisect.insort(self._states, (s, fs, recv), key=lambda item: item[0])
            self._drain()
            return
        if fs is None:
            return
        leader = LeaderInput(None, None, None)
        if self._latest_leader is not None:
            motion, t_recv = self._latest_leader
            leader = self._leader_input(motion)
            if recv - t_recv > self.config.leader_timeout_s:
                # stale reference: hold the last desired pose; the arm's last known
                # configuration stays an obstacle (at rest)
                self.stale_leader_ticks += 1
                leader = LeaderInput(None, leader.q, None)
        else:
            self.stale_leader_ticks += 1
        obs = self._rt_obs or None
        self._rt_obs = []
        if self._gate.ready():
            self._compute(s, fs, leader, obs, recv)

    def _on_leader(self, raw: bytes) -> None:
        """A leader state (leader/state): kept by stamp, or rejected (counted)."""
        what = 'leader state'
        try:
            motion: Any = self._leader_codec.decode(raw)
            s = motion.stamp_ns
        except ConversionError as exc:
            self.rejected_leader['js'] += 1
            try:
                s = cdr.stamp_of(raw)
            except ConversionError:
                s = None
            if self._throttle(what):
                self.get_logger().warning(f'rejected {what} stamped {s} ns: {exc}')
            if s is None:
                return
            motion = _BAD
        if motion is not _BAD and motion.acceleration is None:
            # the joint state is valid; only the tool state derived from it is not
            self.rejected_leader['tool'] += 1
            if self._throttle('leader_tool'):
                self.get_logger().warning(f'rejected leader tool state stamped {s} ns: '
                                          f'{motion.acceleration_error}')
        if not self._stamp_ok(s, what, 'leader'):
            return
        if self.lockstep:
            if s <= self._last_done_ns:
                return  # that tick is computed (a resent or late message)
            self._leader.put(s, motion)
            self._drain()
            return
        self._latest_leader = (motion, time.monotonic())  # converted when a state uses it

    def _leader_input(self, motion: Any) -> LeaderInput:
        """The controller's leader input of a leader state: the tool derived from it."""
        if motion is _BAD:
            return LeaderInput(None, None, None)
        tool = None
        if motion.acceleration is not None:
            tool = self._leader_kin.tool(motion.position, motion.velocity, motion.acceleration)
        return LeaderInput(tool, motion.position, motion.velocity)

    def _on_camera(self, raw: bytes) -> None:
        obs: list | None = None
        tick: int | None = None
        try:
            markers = cdr.decode_marker_array(raw)
        except ConversionError as exc:
            self.rejected_camera += 1
            if self._throttle('camera'):
                self.get_logger().warning(f'rejected camera message: {exc}')
            return
        if markers and not self._stamp_ok(max(m.sec * 1_000_000_000 + m.nanosec
                                              for m in markers), 'camera message', 'camera'):
            return
        if markers and markers[0].ns == TICK_NS:
            tick = markers[0].sec * 1_000_000_000 + markers[0].nanosec
            self._note_camera_seq(markers[0].id)
        if any(m.action == Marker.ADD for m in markers):
            self.camera_frames += 1
            try:
                obs = obstacles_from_records(markers) or None
            except ValueError as exc:
                self.rejected_camera += 1
                if self._throttle('camera'):
                    self.get_logger().warning(f'rejected camera frame: {exc}')
                obs = None
        if self.lockstep:
            if tick is None:
                # not from our camera: no tick to pair with; used at the next state computed
                self.untagged_camera += 1
                if obs:
                    self._rt_obs.extend(obs)
                return
            if tick > self._camera_through_ns:
                self._camera_through_ns = tick   # no frame in the ticks before, but ours
            if tick > self._last_done_ns:
                if obs is not None:
                    self._camera.put(tick, obs)
                self._drain()
            return
        if obs and self._epoch_ns is not None:
            stamps = {m.id: m.sec * 1_000_000_000 + m.nanosec for m in markers}
            epoch = self._epoch_ns
            self._rt_obs.extend(o._replace(stamp_s=(stamps[o.id] - epoch) * 1e-9) for o in obs)

    def _note_camera_seq(self, seq: int) -> None:
        """Count the arrays lost before this one (its tag's sequence number, id).

        From the first array received on (a node that starts late lost nothing); a number
        at or below the last is a repeat (the camera resent the array of a repeated clock)
        or a restarted camera, numbering from 0 again: no gap.
        """
        last = self._camera_seq
        if last is None or seq <= last:
            if last is None or seq < last:
                self._camera_seq = seq
            return
        lost = seq - last - 1
        self._camera_seq = seq
        if lost > 0:
            self.camera_gaps += lost
            if self._throttle('camera_gap'):
                self.get_logger().warning(
                    f'camera array {seq} follows {last}: {lost} array(s) lost '
                    f'({self.camera_gaps} so far)')

    # -- lockstep barrier -----------------------------------------------------------------

    def _drain(self) -> None:
        """Compute every state whose leader state and camera message are in (in order)."""
        if not self._gate.ready():
            return
        while self._states:
            s, fs, recv = self._states[0]
            if self._wait_camera and s > self._camera_through_ns:
                return
            motion = self._leader.get(s)
            if motion is None:
                return
            del self._states[0]
            self._last_done_ns = s
            obs = self._camera.pop(s, None)
            self._camera.drop_through(s)
            self._leader.drop_through(s)
            if self._rt_obs:
                obs = (obs or []) + self._rt_obs
                self._rt_obs = []
            if obs:
                late = [o.stamp_s for o in obs if o.stamp_s * 1e9 > s + 1]
                if late:
                    self.pairing_errors += 1
                    if self._throttle('pairing'):
                        self.get_logger().error(
                            f'camera frame captured at {late[0]:.3f} s paired with the state '
                            f'at {s * 1e-9:.3f} s: the camera and state streams are out of '
                            'step (a lost message?)')
            self._last_cmd = None
            self._wait_s.append(time.monotonic() - recv)
            self._compute(s, fs, self._leader_input(motion), obs, recv)

    # -- the tick -------------------------------------------------------------------------

    def _compute(self, s: int, fs: Any, leader: LeaderInput, obs: list | None,
                 recv: float) -> None:
        t = (s - self._epoch_ns) * 1e-9
        position = self._position
        q, v = fs.position, fs.velocity
        if position is not None:   # the law answers the reference model's state
            q, v = position.law_state(q, v)
        try:
            out = self.controller.step(ControllerInput(
                t, q, v, leader.tool, leader.q, leader.v, obs, self.fields))
        except ControllerError as exc:
            self.controller_errors += 1
            if self._throttle('controller'):
                self.get_logger().error(f'controller step at {t:.3f} s failed: {exc}')
            return
        tau = out.tau
        if position is None:
            cmd = self._js_codec.encode(s, fs.position, fs.velocity, tau)
            self._cmd_pub.publish(cmd)
            if self._fwd_pub is not None:
                self._fwd_pub.publish(cdr.encode_float64_array(tau))
        else:
            # over the time since the state before (1 ms at first), as the law's own period
            since = 1e-3 if self._prev_s is None else (s - self._prev_s) * 1e-9
            dt = min(max(since, 1e-4), 0.02)
            setpoint, due = position.output(tau, dt, s)
            cmd = self._js_codec.encode(s, setpoint, position.v, tau)
            self._cmd_pub.publish(cmd)
            if due:
                self._fwd_pub.publish(cdr.encode_float64_array(setpoint))
        self._prev_s = s
        self._last_cmd = cmd
        st = out.status
        self._state_pub.publish(self._record_codec.encode(
            s, controller_state_values(s * 1e-9, st)))
        self.commands += 1
        self._solve_s.append(st.solve_time_s)
        if st.holding:
            self.holding_ticks += 1
        if st.limit_code >= 0:
            self._note_limit(st)
        if self._marker_rate > 0.0 and t - self._last_marker_t >= 1.0 / self._marker_rate:
            self._last_marker_t = t
            self._publish_markers(s, t, fs.position, st)

    def _note_limit(self, st: Any) -> None:
        """A tick on which the robot's limits (or the clearance guard) bound q̈."""
        if st.limit_code == CLEARANCE_CODE:
            self.guarded_ticks += 1
        elif st.avoid_scale < 1.0:
            self.avoid_scaled_ticks += 1
        else:
            self.sync_scaled_ticks += 1
        self.min_sync_scale = min(self.min_sync_scale, st.sync_scale)
        self.last_limit = describe_limit(st.limit_code)

    def _publish_markers(self, s: int, t: float, q: np.ndarray, status: Any) -> None:
        lines = self.controller.closest_lines()  # the witness points the step used
        self._marker_pub.publish(controller_markers(s, self._viz_robot, q, status, lines))

    # -- misc -----------------------------------------------------------------------------

    def poll(self) -> None:
        """Lockstep: compute what waited for the start gate."""
        if self.lockstep and self._states:
            self._drain()

    def _publish_diagnostics(self) -> None:
        solve = percentiles_ms(list(self._solve_s))
        wait = percentiles_ms(list(self._wait_s))
        values: dict[str, object] = {
            'states': self.states, 'commands': self.commands,
            'rejected_states': self.rejected_states,
            'rejected_leader_joint_states': self.rejected_leader['js'],
            'rejected_leader_tool': self.rejected_leader['tool'],
            'rejected_camera': self.rejected_camera, 'camera_frames': self.camera_frames,
            'controller_errors': self.controller_errors,
            'stale_leader_ticks': self.stale_leader_ticks, 'holding_ticks': self.holding_ticks,
            'pairing_errors': self.pairing_errors, 'untagged_camera': self.untagged_camera,
            'camera_gaps': self.camera_gaps,
            'republished_commands': self.republished, 'output': self.config.output,
            **{f'rejected_stamps_{k}': v for k, v in self.rejected_stamps.items()},
            'evicted_leader_stamps': self._leader.evicted,
            'evicted_camera_ticks': self._camera.evicted, 'dropped_states': self.dropped_states,
            'solve_p50_ms': f'{solve["p50"]:.4f}', 'solve_p99_ms': f'{solve["p99"]:.4f}',
            'barrier_wait_p50_ms': f'{wait["p50"]:.4f}',
            'barrier_wait_p99_ms': f'{wait["p99"]:.4f}',
            'queued_states': len(self._states), 'queued_camera': len(self._camera),
            'sync_scaled_ticks': self.sync_scaled_ticks,
            'avoid_scaled_ticks': self.avoid_scaled_ticks,
            'guarded_ticks': self.guarded_ticks,
            'min_sync_scale': f'{self.min_sync_scale:.3f}', 'last_limit': self.last_limit,
            **endpoint_counts(self._pubs, self._subs)}
        if self._position is not None:   # the reference model restarted from the robot
            values['position_resyncs'] = self._position.resyncs
            values['position_clipped_setpoints'] = self._position.clipped_setpoints
        bad = (self.rejected_states + sum(self.rejected_leader.values()) + self.rejected_camera
               + sum(self.rejected_stamps.values()) + self._leader.evicted
               + self._camera.evicted + self.dropped_states
               + self.controller_errors + self.pairing_errors + self.camera_gaps)
        # the message says when the robot's limits bind (the follower slowed: sync scaled;
        # or held: avoidance scaled toward a brake) and when the clearance guard overrode the
        # law; WARN while it held or was guarded since the last report
        limited = self.sync_scaled_ticks + self.avoid_scaled_ticks + self.guarded_ticks
        held_now = (self.avoid_scaled_ticks > self._held_at_last_diag
                    or self.guarded_ticks > self._guarded_at_last_diag)
        self._held_at_last_diag = self.avoid_scaled_ticks
        self._guarded_at_last_diag = self.guarded_ticks
        level = (2 if self.controller_errors or self.pairing_errors
                 else 1 if bad or held_now else 0)
        message = f'{self.commands} commands'
        if limited:
            message += (f'; limits bound on {limited} ticks (slowed {self.sync_scaled_ticks}, '
                        f'held {self.avoid_scaled_ticks}, guarded {self.guarded_ticks}; last: '
                        f'{self.last_limit})')
        self._diag_pub.publish(diagnostic_msg(
            node_time_ns(self, self._last_done_ns if self.lockstep else None),
            f'{NODE_NAME}: controller', self.get_name(), level, message, values))

    def close(self) -> None:
        """Nothing to flush."""


def main(args: list[str] | None = None) -> int:
    """Run the controller until stopped."""
    return run_node(FollowerControllerNode, NODE_NAME, args)


if __name__ == '__main__':
    sys.exit(main())
