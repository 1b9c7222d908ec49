"""``plant_sim``: the follower plant node (Pinocchio forward dynamics, /clock, ground truth).

Usage::

    python -m plant_sim.plant_node --ros-args --params-file config/plant_sim.yaml
        -p scenario:=free_space -p autostart:=true -p 'initial_q_rad:=[Q1, Q2, Q3, Q4, Q5, Q6]'

Owns a :class:`~plant_sim.core.plant.FollowerPlant` and a ground-truth
:class:`~plant_sim.core.monitor.ClearanceMonitor` over the scenario's
:class:`~plant_sim.core.world.World`. Parameters: one per ``PlantConfig`` field (scenario
``plant:`` overrides as defaults; ``initial_q_rad`` is required unless the scenario's
``plant:`` sets it: ``cell run`` and the launch file pass the thesis-IK start of the scenario,
as ``leader_follower_cell.assembly.initial_configurations`` computes it), plus

- ``scenario`` (name or file), ``duration_s`` (sim time; 0 = run until stopped; default the
  scenario's), ``start`` (the runner sets it through the parameter service) / ``autostart``;
- ``lockstep_timeout_s`` (1.0): wall time a lockstep state waits for its command before that
  is a fault; ``max_consecutive_timeouts`` (3): then the arm brakes to a stop and the node
  exits with code 3; ``resend_after_s`` (0.2):
  a state still unanswered after this is published again with its clock (every node handles
  the tick by stamp, so a repeat is idempotent and a message lost to DDS -- e.g. a volatile
  reader not yet matched at tick 0 -- costs a delay, not a different trajectory);
- ``start_timeout_s`` (10.0): the start gate opens anyway after this; it is also tick 0's
  command timeout (the first tick may wait for DDS discovery to complete, resending);
- ``summary_path``: a JSON file written at exit (counters, latency percentiles);
- ``stop`` (the runner sets it when a node of the graph died): brake the arm to a stop, then
  exit 0;
- ``stamp_tolerance_s`` (0.1): a leader joint state stamped further ahead of the plant's clock
  (lockstep: the tick k; realtime: the ROS clock) is rejected and counted
  (``rejected_leader_stamps``); a command must answer a published state: one stamped after the
  newest state is rejected (``rejected_stamp``), whatever the tolerance.

Stopping (a persistent lockstep fault, or ``stop``): commands are no longer applied; the core's
fault behaviour holds the arm (gravity compensation + damping) for ``brake_after_s``, then the
brakes close; states, clock and clearance are still published -- in lockstep one tick per
executor round, without waiting for commands -- so the bag records the stop; once every
joint is at rest under the brakes the node exits. Diagnostics say ``stop_reason`` and
``at_rest`` (level ERROR).

Topics: publishes ``clock`` (lockstep), ``follower/joint_states`` (position, velocity,
effort = applied torque; stamped t_k), ``plant/clearance`` (sensor_msgs/JointState as named
values: ``name`` = the ``cell.core.records`` fields, ``position`` = the values,
docs/records.md: stamp, min, collision and the capsule min, then one distance per monitored
pair; the monitor measures the robot's real shape, its URDF collision meshes) and ``diagnostics``
(1 Hz; level ERROR with the joint and its speed once the plant's overspeed stop latched);
subscribes ``follower/effort_command`` and ``leader/joint_states`` (the leader arm is
monitored).

Lockstep (per tick k, the order of ``cell simulate``): publish clock k and state k; as soon
as the leader state stamped t_k arrives, check the clearance of state k and publish it; when
the command stamped t_k arrives, step (then tick k+1). A command that fails validation
(non-finite, wrong size, wrong names) is rejected and counted, and the state is stepped at
once with the plant core's fault behaviour (gravity-compensated damped hold, brake after
``brake_after_s``). A missing command past ``lockstep_timeout_s`` of wall time is a fault:
logged, counted, stepped with the hold; after ``max_consecutive_timeouts`` of them in a row
the arm brakes to a stop and the run ends with exit code 3. (``command_timeout_s`` -- 50 ms --
is the realtime staleness limit; in lockstep it would turn an ordinary preemption of a loaded
machine into a different trajectory, so lockstep has its own, longer limit.)

``substeps`` (1): plant steps of ``dt_s`` per tick (a tick = one published state and one
command), so the control rate can be below the stable integration rate (the runner uses it for
250 and 500 Hz; lockstep runs that must equal ``cell simulate`` use 1).

Realtime: a steady-clock timer ticks every ``substeps * dt_s`` with the latest valid command
(zero-order hold; the core holds once it is older than ``command_timeout_s``); stamps are
wall-clock (start + k dt). A command for state k that has not arrived when step k+1 is due
is late (counted); state->command latency is measured per command (publication of state k to
reception of its command) and reported as p50/p99/max in diagnostics and the summary. The
command and leader subscriptions keep only the newest sample (zero-order hold needs no more).

The node publishes nothing until started (``start`` or ``autostart``) and its publishers
are matched with every subscription the graph shows (:class:`cell.lockstep.StartGate`). After
``duration_s`` it stops itself and exits 0.
"""

from __future__ import annotations

from collections import deque
import json
import math
from pathlib import Path
import sys
import time
from typing import Any

from cell import cdr, topics
from cell.conversions import ConversionError, diagnostic_msg
from cell.lockstep import endpoint_counts, StampBuffer, StartGate
from cell.node_params import (declare_diagnostics_period, declare_joint_names, declare_scenario,
                              declare_stamp_tolerance, NodeStartError)
from cell.node_runtime import EXIT_FAULT, percentiles_ms, run_node, steady_timer, Throttle
from cell.params import declare_config
from cell.qos import latest_only_qos, qos_for
from diagnostic_msgs.msg import DiagnosticArray
import numpy as np
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

NODE_NAME = 'plant_sim'
JOINTS = ('joint_a1', 'joint_a2', 'joint_a3', 'joint_a4', 'joint_a5', 'joint_a6')
LATENCY_WINDOW = 200_000
LEADER_CAPACITY = 2000  # lockstep: leader states kept by stamp (cell.lockstep.StampBuffer)


class PlantNode(Node):
    """The follower plant in the graph (module docstring)."""

    def __init__(self, **kwargs: Any) -> None:
        """Declare the parameters, build plant, world and monitor, create the endpoints.

        Args:
            **kwargs: passed to ``Node`` (``context``, ``parameter_overrides``, ...).

        Raises:
            NodeStartError, ParameterError, PlantSimError: a bad parameter (named).
        """
        super().__init__(NODE_NAME, **kwargs)
        from cell.core.cell_config import load_cell_config
        from cell.core.records import CLEARANCE_PREFIX
        from cell.core.robot import load_robot
        from plant_sim.core.config import PlantConfig
        from plant_sim.core.monitor import ClearanceMonitor
        from plant_sim.core.plant import FollowerPlant
        from plant_sim.core.world import World

        self.exit_code: int | None = None
        self.spin_timeout_s = 0.01
        scenario = declare_scenario(self)
        cell = load_cell_config()
        self.config = cfg = declare_config(self, PlantConfig, overrides=dict(scenario.plant))
        if not cfg.initial_q_rad:
            # where the follower starts follows from the leader's start (its path, its IK):
            # the composition resolves it (leader_follower_cell.assembly), not this node
            raise NodeStartError(f'{NODE_NAME}: bad parameter initial_q_rad: required (6 '
                                 'joint positions [rad]; cell run and launch/cell.launch.py '
                                 'pass the scenario start, leader_follower_cell.runner.'
                                 'node_parameters)')
        self.scenario = scenario
        self.lockstep = cfg.mode == 'lockstep'
        p = self.declare_parameter
        self.duration_s = float(p('duration_s', float(scenario.duration_s)).value)
        p('start', False)
        p('stop', False)
        self._stamp_tol_ns = declare_stamp_tolerance(self)
        self._autostart = bool(p('autostart', False).value)
        self._lockstep_timeout_s = float(p('lockstep_timeout_s', 1.0).value)
        self._resend_s = float(p('resend_after_s', 0.2).value)
        self._max_timeouts = int(p('max_consecutive_timeouts', 3).value)
        self._start_timeout_s = start_timeout = float(p('start_timeout_s', 10.0).value)
        self._summary_path = str(p('summary_path', '').value)
        diag_period = declare_diagnostics_period(self)
        checks = (('duration_s', self.duration_s, 0.0 <= self.duration_s, '>= 0'),
                  ('lockstep_timeout_s', self._lockstep_timeout_s,
                   0.0 < self._lockstep_timeout_s, '> 0'),
                  ('start_timeout_s', start_timeout, 0.0 < start_timeout, '> 0'),
                  ('resend_after_s', self._resend_s, 0.0 < self._resend_s, '> 0'))
        for name, value, ok, rule in checks:
            if not (math.isfinite(value) and ok):
                raise NodeStartError(f'{NODE_NAME}: bad parameter {name}: must be {rule}, '
                                     f'got {value}')
        if self._max_timeouts < 1:
            raise NodeStartError(f'{NODE_NAME}: bad parameter max_consecutive_timeouts: must '
                                 f'be >= 1, got {self._max_timeouts}')

        self.world = World(scenario.obstacles)
        self.monitor = ClearanceMonitor.for_cell(cell, self.world, leader=cfg.monitor_leader,
                                                 self_pairs=cfg.monitor_self)
        self.plant = FollowerPlant(load_robot(cell.follower), cfg,
                                   q0=np.array(cfg.initial_q_rad, dtype=float))
        # position interface: the robot's own servo takes the setpoints (position_servo)
        self.servo = None
        if cfg.command_interface == 'position':
            from plant_sim.core.position_servo import PositionServo
            self.servo = PositionServo(self.plant, cfg.servo_config())
        self._command_topic = (topics.FOLLOWER_POSITION_COMMAND if self.servo is not None
                               else topics.FOLLOWER_EFFORT_COMMAND)
        self._command_field = 'position' if self.servo is not None else 'effort'
        self._servo_stamp = -1   # the stamp of the last setpoint the servo sampled
        self._clearance_fields = CLEARANCE_PREFIX + tuple(self.monitor.pair_names)
        self._nan_pairs = np.full(len(self.monitor.pair_names), np.nan)
        # the per-tick topics leave and arrive as CDR bytes (cell.cdr)
        # joints matched by name (a superset accepted); each arm's names carry its prefix
        self._js_codec = cdr.JointStateCodec(declare_joint_names(self, 'follower'))
        self._leader_codec = cdr.JointStateCodec(declare_joint_names(self, 'leader'))
        # named values (name = the fields, position = the values; cell.core.records)
        self._clearance_codec = cdr.JointStateCodec(self._clearance_fields)
        self._substeps = int(p('substeps', 1).value)
        if self._substeps < 1:
            raise NodeStartError(f'{NODE_NAME}: bad parameter substeps: must be >= 1, got '
                                 f'{self._substeps}')
        self._tick_s = cfg.dt_s * self._substeps
        self._dt_ns = int(round(self._tick_s * 1e9))  # one tick (= substeps plant steps)
        self._n_steps = (int(round(self.duration_s / self._tick_s)) if self.duration_s > 0.0
                         else None)

        self._state_pub = self.create_publisher(JointState, topics.FOLLOWER_JOINT_STATES,
                                                qos_for(topics.FOLLOWER_JOINT_STATES))
        self._clear_pub = self.create_publisher(JointState, topics.PLANT_CLEARANCE,
                                                qos_for(topics.PLANT_CLEARANCE))
        self._diag_pub = self.create_publisher(DiagnosticArray, topics.DIAGNOSTICS,
                                               qos_for(topics.DIAGNOSTICS))
        gated = [self._state_pub, self._clear_pub]
        self._clock_pub = None
        if self.lockstep:
            self._clock_pub = self.create_publisher(Clock, topics.CLOCK_ABSOLUTE,
                                                    qos_for(topics.CLOCK))
            gated.append(self._clock_pub)
        self._gate = StartGate(self, gated, timeout_s=start_timeout)
        self._pubs = gated
        # realtime: only the newest command / leader state matters (zero-order hold)
        qos = qos_for if self.lockstep else latest_only_qos
        self._subs = [self.create_subscription(
            JointState, self._command_topic, self._on_command, qos(self._command_topic),
            raw=True)]
        if cfg.monitor_leader:
            self._subs.append(self.create_subscription(
                JointState, topics.LEADER_JOINT_STATES, self._on_leader,
                qos(topics.LEADER_JOINT_STATES), raw=True))

        # run state
        self.started = False
        self.finished = False
        self.k = 0
        self._epoch_ns = 0
        self._t_ns = 0
        self._cmd: np.ndarray | None = None          # lockstep: answer to state k
        self._cmd_bad = False                        # lockstep: state k got a rejected answer
        self._leader_q = StampBuffer(LEADER_CAPACITY)  # lockstep: leader q by stamp
        self._last_leader_q: np.ndarray | None = None
        self._clearance_done = False
        self.min_clearance_m = math.inf               # smallest ground truth so far (progress)
        self._overspeed_logged = False
        self._wait_start = 0.0
        self._rt_cmd: tuple[np.ndarray, int, float] | None = None  # tau, stamp, receive mono
        self._pub_mono: dict[int, float] = {}        # stamp -> publication time (latency)
        self._answered: set[int] = set()
        self._stop_code: int | None = None           # braking to a stop, then exit with it
        self.stop_reason = ''
        # counters
        self.commands = 0
        self.rejected = {'nonfinite': 0, 'size': 0, 'names': 0, 'stamp': 0}
        self.stale_commands = 0
        self.late_commands = 0
        self.timeouts = 0
        self.resends = 0
        self._resends_k = 0
        self._consecutive_timeouts = 0
        self.leader_missing = 0
        self.rejected_leader = 0
        self.rejected_leader_stamps = 0
        self.latency_s: deque[float] = deque(maxlen=LATENCY_WINDOW)
        self._throttle = Throttle(1.0)
        self._wall_start = 0.0
        steady_timer(self, diag_period, self._publish_diagnostics)
        self._rt_timer = None
        self.get_logger().info(
            f'{scenario.name}: {cfg.mode}, dt {cfg.dt_s * 1e3:g} ms x {self._substeps}, '
            f'{"until stopped" if self._n_steps is None else f"{self._n_steps} ticks"}, '
            f'{len(self.monitor.pair_names)} monitored pairs; waiting for start')

    # -- validation -----------------------------------------------------------------------

    def _parse_command(self, raw: bytes) -> tuple[int | None, np.ndarray | None]:
        """(stamp, effort or setpoint) of a command; None: rejected, counted, logged at 1 Hz.

        The stamp is None when not even the header could be read (malformed bytes).
        """
        try:
            cmd = self._js_codec.decode(raw, require=(self._command_field,))
            return cmd.stamp_ns, getattr(cmd, self._command_field)
        except ConversionError as exc:
            text = str(exc)
            kind = ('names' if 'names' in text else 'nonfinite' if 'non-finite' in text
                    else 'size')
            self.rejected[kind] += 1
            try:
                s: int | None = cdr.stamp_of(raw)
            except ConversionError:
                s = None
            if self._throttle('reject'):
                self.get_logger().warning(
                    f'rejected {self._command_field} command stamped {s} ns: {text} '
                    f'(rejected so far: {self.rejected})')
            return s, None

    # -- callbacks ------------------------------------------------------------------------

    def _on_command(self, raw: bytes) -> None:
        recv = time.monotonic()
        if not self.started or self.finished or self._stop_code is not None:
            return
        s, tau = self._parse_command(raw)
        if s is None:
            return
        if s > self._t_ns:
            # it answers no state this plant published: never applied (a command stamped
            # +1000 s once made a realtime plant ignore every later one)
            self.rejected['stamp'] += 1
            if self._throttle('reject_stamp'):
                self.get_logger().warning(
                    f'rejected effort command stamped {s * 1e-9:.6f} s: no state with that '
                    f'stamp was published (newest {self._t_ns * 1e-9:.6f} s; rejected so '
                    f'far: {self.rejected})')
            return
        if tau is not None:
            self.commands += 1
            pub = self._pub_mono.pop(s, None)
            if pub is not None:
                self.latency_s.append(recv - pub)
                if not self.lockstep:
                    self._answered.add(s)
        if self.lockstep:
            if s != self._t_ns:
                self.stale_commands += 1
                if self._throttle('stale'):
                    self.get_logger().warning(
                        f'ignored a command stamped {s} ns while waiting for {self._t_ns} ns')
                return
            if self._cmd is not None or self._cmd_bad:
                return
            if tau is None:
                self._cmd_bad = True
            else:
                self._cmd = tau
            self._try_advance()
            return
        if tau is None:
            return
        if self._rt_cmd is None or s >= self._rt_cmd[1]:
            self._rt_cmd = (tau, s, recv)

    def _on_leader(self, raw: bytes) -> None:
        try:
            ls = self._leader_codec.decode(raw)
            q = ls.position
        except ConversionError as exc:
            self.rejected_leader += 1
            if self._throttle('leader'):
                self.get_logger().warning(f'rejected leader joint state: {exc}')
            return
        s = ls.stamp_ns
        now = self._t_ns if self.lockstep else self.get_clock().now().nanoseconds
        if s > now + self._stamp_tol_ns:
            self.rejected_leader_stamps += 1
            if self._throttle('leader_stamp'):
                self.get_logger().warning(
                    f'rejected leader joint state stamped {s * 1e-9:.6f} s: '
                    f'{(s - now) * 1e-9:.3f} s ahead of the plant clock ({now * 1e-9:.6f} s, '
                    f'tolerance {self._stamp_tol_ns * 1e-9:g} s; '
                    f'{self.rejected_leader_stamps} so far)')
            return
        self._last_leader_q = q
        if not self.lockstep or not self.started or self.finished:
            return
        if s < self._t_ns:
            return
        self._leader_q.put(s, q)
        if s == self._t_ns:
            self._check_clearance()
            self._try_advance()

    # -- ticks ----------------------------------------------------------------------------

    def _start(self) -> None:
        self.started = True
        self._wall_start = time.monotonic()
        self.k = 0
        if self.lockstep:
            self._epoch_ns = 0
        else:
            self._epoch_ns = self.get_clock().now().nanoseconds
        self.get_logger().info('started')
        self._publish_state()
        if not self.lockstep:
            self._check_clearance()
            if not self._at_end():
                self._rt_timer = steady_timer(self, self._tick_s, self._rt_step)

    def _publish_state(self) -> None:
        self._t_ns = t_ns = self._epoch_ns + self.k * self._dt_ns
        st = self.plant.state
        # the state first: it is what the controller waits for (a publish costs 40-70 us
        # with one to three matched readers, bench_publish.py)
        self._state_pub.publish(self._js_codec.encode(t_ns, st.q, st.v, st.effort_nm))
        now = time.monotonic()
        if self._clock_pub is not None:
            self._clock_pub.publish(cdr.encode_clock(t_ns))  # (bytes: no message object)
        self._pub_mono[t_ns] = now
        if len(self._pub_mono) > 1000:
            for key in sorted(self._pub_mono)[:500]:
                del self._pub_mono[key]
        self._wait_start = now
        self._resends_k = 0
        self._cmd = None
        self._cmd_bad = False
        self._clearance_done = False
        if st.mode == 'overspeed_stop' and not self._overspeed_logged:
            self._overspeed_logged = True
            self.get_logger().error(f'{self.plant.overspeed.message()}: stopping (every '
                                    f'joint ramps to rest, then the brakes hold)')
        if self.lockstep:
            self._leader_q.drop_before(t_ns)
            if t_ns in self._leader_q:
                self._check_clearance()

    def _check_clearance(self) -> None:
        """Ground truth at state k (leader q stamped t_k in lockstep, the latest in realtime)."""
        if self._clearance_done:
            return
        if self.monitor.nq_leader:
            q_l = self._leader_q.get(self._t_ns) if self.lockstep else self._last_leader_q
            if q_l is None:
                return
        else:
            q_l = None
        self._clearance_done = True
        t_rel = (self._t_ns - self._epoch_ns) * 1e-9 if not self.lockstep else self._t_ns * 1e-9
        per_pair = self.k % self.config.clearance_decimation == 0
        st = self.plant.state
        rep = self.monitor.check(t_rel, st.q, q_l, per_pair=per_pair)
        t_stamp = self._t_ns * 1e-9
        dist = rep.distances_m if rep.distances_m is not None else self._nan_pairs
        if rep.min_distance_m < self.min_clearance_m:
            self.min_clearance_m = float(rep.min_distance_m)
        self._clear_pub.publish(self._clearance_codec.encode(self._t_ns, [
            t_stamp, rep.min_distance_m, float(rep.collision), rep.capsule_min_distance_m,
            *np.asarray(dist, float).tolist()]))

    def _at_end(self) -> bool:
        return self._n_steps is not None and self.k >= self._n_steps

    def _try_advance(self) -> None:
        """Lockstep: step once the command (and the leader state for the monitor) are in."""
        if self.finished or (self._cmd is None and not self._cmd_bad):
            return
        if not self._clearance_done:
            if self.monitor.nq_leader and self._t_ns not in self._leader_q:
                return  # wait for the leader (its timeout is the command's)
            self._check_clearance()
        self._advance(self._cmd)

    def _advance(self, tau: np.ndarray | None) -> None:
        if tau is not None:
            self._consecutive_timeouts = 0
        if self._at_end():
            self._finish()
            return
        for _ in range(self._substeps):
            self._plant_step(tau, stamp=self._t_ns)
        self.k += 1
        self._publish_state()

    def _plant_step(self, command: np.ndarray | None, age_s: float = 0.0,
                    stamp: int | None = None) -> None:
        """One plant step under a command: the torque, or the setpoint through the servo.

        Position interface: the servo samples the command only at its cycle boundaries (as
        RSI samples the newest correction), and only one it has not sampled before (by
        ``stamp``) and younger than ``command_timeout_s``; between them it runs on, and a
        boundary without such a setpoint is a missed cycle (the robot stops,
        `PositionServo`).
        """
        servo = self.servo
        if servo is None:
            self.plant.step(command, command_age_s=age_s)
            return
        if (command is not None and servo.at_boundary and stamp is not None
                and stamp > self._servo_stamp and age_s <= self.config.command_timeout_s):
            self._servo_stamp = stamp
            if not servo.receive(command) and self._throttle('setpoint'):
                self.get_logger().warning(
                    f'position servo refused a setpoint: {servo.counters()}')
        was_stopped = servo.stopped
        servo.step()
        if servo.stopped and not was_stopped:
            self.get_logger().error(f'position servo: missed cycle at step {self.plant.steps}: '
                                    'the robot stops (RSI), latched')

    def _rt_step(self) -> None:
        """Realtime: one step under the latest command (zero-order hold)."""
        if self.finished:
            return
        now = time.monotonic()
        if self._t_ns not in self._answered and self._stop_code is None:
            self.late_commands += 1
        cmd = self._rt_cmd if self._stop_code is None else None
        for i in range(self._substeps):
            if cmd is None:
                self._plant_step(None)
            else:
                self._plant_step(cmd[0], now - cmd[2] + i * self.config.dt_s, cmd[1])
        self.k += 1
        self._publish_state()
        self._check_clearance()
        if len(self._answered) > 2000:
            self._answered = {s for s in self._answered if s >= self._t_ns - 1000 * self._dt_ns}
        if self._at_end() or (self._stop_code is not None and self.at_rest()):
            self._finish()

    def _timeout(self) -> None:
        """Lockstep: no (valid) command for state k within lockstep_timeout_s of wall time."""
        if self._cmd is not None or self._cmd_bad:
            # the command is in but the leader state for the monitor is not: monitor with
            # the latest leader configuration
            self.leader_missing += 1
            if self._throttle('leader_missing'):
                self.get_logger().warning(
                    f'no leader state stamped {self._t_ns * 1e-9:.3f} s within '
                    f'{self._lockstep_timeout_s} s; monitoring with the latest one')
            self._check_clearance_with_latest_leader()
            self._clearance_done = True
            self._advance(self._cmd)
            return
        self.timeouts += 1
        self._consecutive_timeouts += 1
        self.get_logger().error(
            f'FAULT: no command for the state stamped {self._t_ns * 1e-9:.3f} s within '
            f'{time.monotonic() - self._wait_start:.2f} s (wall); holding (gravity '
            f'compensation + damping, brake after {self.config.brake_after_s} s) '
            f'[{self._consecutive_timeouts} in a row, {self.timeouts} in total]')
        if self._consecutive_timeouts >= self._max_timeouts:
            self._begin_stop(f'FAULT persists: {self._consecutive_timeouts} states without a '
                             'command', EXIT_FAULT)
            return
        self._check_clearance_with_latest_leader()
        self._advance(None)

    def _check_clearance_with_latest_leader(self) -> None:
        """Lockstep: ground truth at state k without waiting, with the newest leader q."""
        if (not self._clearance_done and self.monitor.nq_leader
                and self._t_ns not in self._leader_q and self._last_leader_q is not None):
            self._leader_q.put(self._t_ns, self._last_leader_q)
        self._check_clearance()

    # -- stopping -------------------------------------------------------------------------

    def at_rest(self) -> bool:
        """True when the brakes hold the arm and no joint moves."""
        return self.plant.braked and not np.any(self.plant.state.v)

    def _begin_stop(self, reason: str, code: int) -> None:
        """Brake the arm to a stop as a robot controller does, then exit with ``code``.

        Commands are no longer applied: the core holds (gravity compensation + damping) for
        ``brake_after_s``, then the brakes close; states, clock and clearance go on being
        published (in lockstep without waiting for commands), so the bag shows the stop.
        """
        if self._stop_code is not None or self.finished:
            return
        self._stop_code = code
        self.stop_reason = reason
        self.spin_timeout_s = 0.0  # lockstep: one tick per executor round, no idle wait
        self.get_logger().error(
            f'{reason}: braking the arm to a stop (hold {self.config.brake_after_s} s, then '
            f'the brakes), then exit {code}')
        if self.at_rest():
            self._finish()

    def _stop_tick(self) -> None:
        """Lockstep, stopping: step state k with the fault behaviour at once."""
        self._check_clearance_with_latest_leader()
        self._advance(None)
        if not self.finished and self.at_rest():
            self._finish()

    def poll(self) -> None:
        """Between executor events: the start gate and the lockstep command watchdog."""
        if self.finished:
            return
        if not self.started:
            if ((self._autostart or self.get_parameter('start').value)
                    and self._gate.ready()):
                self._start()
            return
        if self._stop_code is None and self.get_parameter('stop').value:
            self._begin_stop('stop requested', 0)
        if not self.lockstep or self.finished:
            return
        if self._stop_code is not None:
            self._stop_tick()
            return
        waited = time.monotonic() - self._wait_start
        # tick 0 may wait for DDS discovery to finish (resending): the start timeout applies
        limit = self._start_timeout_s if self.k == 0 else self._lockstep_timeout_s
        if waited > limit:
            self._timeout()
        elif waited > self._resend_s * (self._resends_k + 1) and self._cmd is None \
                and not self._cmd_bad:
            self._resend()

    def _resend(self) -> None:
        """Lockstep: publish clock k and state k again (a message of the tick was lost)."""
        self._resends_k += 1
        self.resends += 1
        st = self.plant.state
        self._clock_pub.publish(cdr.encode_clock(self._t_ns))
        self._state_pub.publish(self._js_codec.encode(self._t_ns, st.q, st.v, st.effort_nm))
        if self._throttle('resend'):
            self.get_logger().warning(
                f'no command for the state stamped {self._t_ns * 1e-9:.3f} s after '
                f'{self._resend_s * self._resends_k:.2f} s: resent clock and state '
                f'({self.resends} resends in total)')

    # -- end ------------------------------------------------------------------------------

    def summary(self, window: int | None = None) -> dict[str, Any]:
        """Counters and latency percentiles of the run so far (of the last ``window``)."""
        p = self.plant
        wall = time.monotonic() - self._wall_start if self.started else 0.0
        return {
            'mode': self.config.mode, 'dt_s': self.config.dt_s, 'substeps': self._substeps,
            'ticks': self.k, 'rate_hz': 1.0 / self._tick_s, 'steps': p.steps,
            'sim_time_s': p.steps * self.config.dt_s, 'wall_s': wall,
            'real_time_factor': p.steps * self.config.dt_s / wall if wall > 0 else 0.0,
            'commands': self.commands, 'rejected_commands': sum(self.rejected.values()),
            'rejected': dict(self.rejected), 'stale_commands': self.stale_commands,
            'late_commands': self.late_commands, 'timeouts': self.timeouts,
            'resends': self.resends,
            'leader_missing': self.leader_missing, 'rejected_leader': self.rejected_leader,
            'hold_steps': p.hold_steps, 'brake_steps': p.brake_steps,
            'saturated_steps': p.saturated_steps, 'overspeed_steps': p.overspeed_steps,
            'overspeed_stop': p.overspeed.message() if p.overspeed is not None else '',
            'stop_steps': p.stop_steps,
            'latency_ms': percentiles_ms(list(self.latency_s)[-window:] if window
                                         else list(self.latency_s)),
            'latency_samples': len(self.latency_s), 'mode_last': p.state.mode,
            'rejected_leader_stamps': self.rejected_leader_stamps,
            'stop_reason': self.stop_reason, 'at_rest': self.at_rest(),
            # (None until the first check; -inf: a collision of unknown depth)
            'min_clearance_m': None if self.min_clearance_m == math.inf
            else self.min_clearance_m,
            'command_interface': self.config.command_interface,
            **(self.servo.counters() if self.servo is not None else {}),
        }

    def _finish(self, code: int | None = None) -> None:
        """End the run (exit code ``code``; default 0, or the stop's code while stopping)."""
        if code is None:
            code = self._stop_code or 0
        self.finished = True
        if self._rt_timer is not None:
            self._rt_timer.cancel()
        s = self.summary()
        self.get_logger().info(
            f'done: {s["steps"]} steps in {s["wall_s"]:.2f} s wall '
            f'({s["real_time_factor"]:.2f}x real time), {s["late_commands"]} late, '
            f'{s["timeouts"]} timeouts, {s["rejected_commands"]} rejected commands, latency '
            f'p50 {s["latency_ms"]["p50"]:.3f} ms p99 {s["latency_ms"]["p99"]:.3f} ms')
        self._publish_diagnostics()
        if self._summary_path:
            Path(self._summary_path).write_text(json.dumps(s, indent=1) + '\n')
        self.exit_code = code

    def _publish_diagnostics(self) -> None:
        s = self.summary(window=None if self.finished else 2000)
        lat = s['latency_ms']
        faults = (s['timeouts'] + s['rejected_commands'] + s['rejected_leader']
                  + s['rejected_leader_stamps'] + s['overspeed_steps'])
        level = 0 if not faults and s['mode_last'] == 'command' else 1
        phase = ('done' if self.finished else 'running' if self.started
                 else 'waiting for start')
        msg = f'{phase}, step {s["steps"]}, mode {s["mode_last"]}'
        if s['overspeed_stop']:  # the robot's speed monitoring stopped it: an error
            level = 2
            msg += f'; {s["overspeed_stop"]}'
        elif s['overspeed_steps']:  # above a joint's limit, below the stop's threshold
            msg += f'; {s["overspeed_steps"]} steps above a joint speed limit'
        if self.stop_reason:
            level = 2
            msg += f'; {self.stop_reason}: {"at rest" if s["at_rest"] else "braking"}'
        if self.servo is not None:   # the position interface's watchdogs (RSI)
            if self.servo.stopped:
                level = 2
                msg += (f'; position servo stopped (missed cycle: {s["missed_cycles"]}, '
                        f'rejected setpoints {s["rejected_setpoints"]}, jumps '
                        f'{s["rejected_jumps"]}); release needed')
            elif s['rejected_setpoints'] or s['rejected_jumps']:
                level = max(level, 1)
        values = {k: v for k, v in s.items() if k not in ('latency_ms', 'rejected')}
        values.update({f'rejected_{k}': v for k, v in self.rejected.items()})
        values.update(endpoint_counts(self._pubs, self._subs))
        values.update({'latency_p50_ms': f'{lat["p50"]:.4f}', 'latency_p99_ms':
                       f'{lat["p99"]:.4f}', 'latency_max_ms': f'{lat["max"]:.4f}'})
        t_ns = self._t_ns if self.lockstep else self.get_clock().now().nanoseconds
        self._diag_pub.publish(diagnostic_msg(t_ns, f'{NODE_NAME}: plant', self.get_name(),
                                              level, msg, values))

    def close(self) -> None:
        """Write the summary if the run was interrupted."""
        if self.started and not self.finished and self._summary_path:
            Path(self._summary_path).write_text(json.dumps(self.summary(), indent=1) + '\n')


def main(args: list[str] | None = None) -> int:
    """Run the plant until it is done (exit 0), stopped, or faulted (exit 3)."""
    return run_node(PlantNode, NODE_NAME, args)


if __name__ == '__main__':
    sys.exit(main())
