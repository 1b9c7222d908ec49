"""`cell simulate`: the four cores stepped in one process, no DDS, recorded like the graph.

The loop at tick k (t_k = k dt), in the order the lockstep graph uses:
  1. the camera releases the frames whose capture time + latency has come (t_k);
  2. the leader publishes its state at t_k (then integrates to t_{k+1});
  3. the controller answers the follower state k with a torque stamped t_k, seeing the leader
     and the camera only through their messages (pose quaternions, marker encodings);
  4. the ground-truth monitor checks state k; the plant integrates to t_{k+1}.
The bag has the topics and types of the ROS graph (DESIGN.md section 1), so one report
reads both; log times are sim times (a command is logged at t_k + its solve time).

Two stages. The closed loop (camera, leader, controller, plant) is the part where every tick
needs the previous one; the ground-truth monitor, the messages' encoding and the bag only
read what the loop produced (no result flows back). The loop packs each tick into a row of
floats (`_Row`: the follower and leader states, the leader's tool state and quaternion, the
torque, the controller's state record, the path reference) and hands blocks of rows, with
the camera's marker records of those ticks, to the recording stage (`_Recording`), which
checks, encodes and writes them tick by tick in the graph's publish order. With ``jobs=2``
the recording stage runs in a second process (forked after assembly, so it has the same
monitor and world; rows cross a pipe as float64, exactly), so on two cores the loop no
longer waits for it; with ``jobs=1`` it runs in the loop's process. Both give the same
messages: the stage is the same code on the same numbers (test_simulate.py).
"""

from __future__ import annotations

import multiprocessing
import os
from pathlib import Path
import pickle
import signal
import sys
import time
import traceback
from typing import Any, NamedTuple

import numpy as np

from cell import cdr, topics
from cell.assembly import assemble, CellParts
from cell.bag import BagWriter
from cell.core.metrics import Metrics
from cell.core.records import CLEARANCE_PREFIX, CONTROLLER_STATE_FIELDS, layout_label
from cell.core.transforms import matrix_to_quat
from cell.qos import offered_qos_yaml

JOINTS = ('joint_a1', 'joint_a2', 'joint_a3', 'joint_a4', 'joint_a5', 'joint_a6')
LEADER_REFERENCE = 'leader/reference_pose'
REFERENCE_EVERY = 10  # ticks between two leader/reference_pose messages
BLOCK_TICKS = 50  # ticks per block handed to the recording stage
MIN_PIPELINED_TICKS = 500  # shorter runs: a second process costs more than it saves
_N_STATE = len(CONTROLLER_STATE_FIELDS)
_SOLVE_TIME = CONTROLLER_STATE_FIELDS.index('solve_time_s')


class _Row:
    """Offsets of one tick's row (float64): what the recording stage needs of the loop."""

    FOLLOWER = 0  # q, v, effort of follower state k (18)
    LEADER = 18  # q, v, effort of the leader at t_k (18)
    POSE = 36  # leader tool position, quaternion (x, y, z, w) (7), as sent on leader/ee_pose
    TWIST = 43  # J q̇: linear, angular (6)
    ACCEL = 49  # J q̈ + J̇q̇: linear, angular (6)
    TAU = 55  # the command (6)
    STATE = 61  # follower/controller/state values (controller_state_values)
    REFERENCE = STATE + _N_STATE  # path reference position (3) and rotation (9, row-major)
    SIZE = REFERENCE + 12
    LOOP = STATE  # the part packed from arrays in one concatenate


class SimResult(NamedTuple):
    """What a simulation produced: the bag directory, steps, wall time, metrics."""

    bag: Path
    steps: int
    wall_s: float
    metrics: Metrics | None


class RecordingStageError(RuntimeError):
    """The recording stage (second process) failed; the message has its traceback."""


def _progress(k: int, n: int, t0: float, stream: Any) -> None:
    frac = k / max(n, 1)
    el = time.monotonic() - t0
    eta = el / frac - el if frac > 0 else 0.0
    bar = '#' * int(30 * frac)
    stream.write(f'\r  [{bar:30s}] {100 * frac:5.1f} %  {el:6.1f} s elapsed, eta {eta:5.1f} s')
    stream.flush()


def controller_state_values(t_s: float, st: Any) -> np.ndarray:
    """The follower/controller/state array of one controller status."""
    e = st.position_error
    d = st.desired_position
    return np.array([t_s, st.position_error_norm_m, e[0], e[1], e[2], st.orientation_error_rad,
                     st.projected_error_norm_m, st.min_clearance_m, float(st.active_contacts),
                     st.solve_time_s, st.det_j, float(st.saturated), float(st.holding),
                     0.0 if st.ramping else 1.0, d[0], d[1], d[2]])


def _cpus() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # (not Linux)
        return os.cpu_count() or 1


# -- the recording stage ----------------------------------------------------------------------

class _Recording:
    """Ground-truth monitor, message encoding and bag of the rows of the closed loop.

    Args:
        parts: the assembled cell (its monitor and scenario).
        out: the bag directory (created by the caller, empty).
        dt_ns: the tick [ns].
    """

    def __init__(self, parts: CellParts, out: Path, dt_ns: int) -> None:
        self.monitor = parts.monitor
        self.dt_ns = dt_ns
        sc = parts.scenario
        self._obstacles = {o.id: o for o in sc.obstacles}
        self.bag = bag = BagWriter(out)
        channel: dict[str, int] = {}  # topic -> bag channel id
        for spec in topics.CONTRACT:
            if spec.name in (topics.LEADER_CMD_TWIST, topics.FOLLOWER_EFFORT_FORWARD):
                continue
            channel[spec.name] = bag.add_topic('/' + spec.name, spec.type_name,
                                               qos_yaml=offered_qos_yaml(spec.qos))
        channel[LEADER_REFERENCE] = bag.add_topic('/' + LEADER_REFERENCE,
                                                  'geometry_msgs/msg/PoseStamped',
                                                  qos_yaml=offered_qos_yaml('stream'))
        self._channels = tuple(channel[name] for name in (
            topics.CLOCK, topics.FOLLOWER_JOINT_STATES, topics.CAMERA_OBSTACLES,
            topics.LEADER_JOINT_STATES, topics.LEADER_EE_POSE, topics.LEADER_EE_TWIST,
            topics.LEADER_EE_ACCEL, LEADER_REFERENCE, topics.FOLLOWER_EFFORT_COMMAND,
            topics.CONTROLLER_STATE, topics.PLANT_CLEARANCE))
        # the per-tick topics through the nodes' CDR codecs (bytes out, as over DDS)
        clearance_fields = CLEARANCE_PREFIX + tuple(self.monitor.pair_names)
        self._js = cdr.JointStateCodec(JOINTS)
        self._record = cdr.ArrayCodec(layout_label(CONTROLLER_STATE_FIELDS), _N_STATE)
        self._clearance = cdr.ArrayCodec(layout_label(clearance_fields),
                                         len(clearance_fields))

    def write(self, k0: int, rows: np.ndarray, camera: dict[int, list]) -> None:
        """Check, encode and write ticks k0, k0 + 1, ... (one row each) in publish order.

        ``camera``: the marker records (`cell.conversions.MarkerFields`) released at a tick,
        by row index.
        """
        (c_clock, c_follower, c_camera, c_leader, c_pose, c_twist, c_accel, c_reference,
         c_command, c_record, c_clearance) = self._channels
        js, record, clearance = self._js.encode, self._record.encode, self._clearance.encode
        check, write_batch, dt_ns = self.monitor.check, self.bag.write_batch, self.dt_ns
        F, L, P, TW, AC, TAU, S, REF = (_Row.FOLLOWER, _Row.LEADER, _Row.POSE, _Row.TWIST,
                                        _Row.ACCEL, _Row.TAU, _Row.STATE, _Row.REFERENCE)
        for i, row in enumerate(rows):
            k = k0 + i
            t_ns = k * dt_ns
            t = t_ns * 1e-9
            q = row[F:F + 6]
            tick = [(c_clock, cdr.encode_clock(t_ns), t_ns),
                    (c_follower, js(t_ns, q, row[F + 6:F + 12], row[F + 12:F + 18]), t_ns)]
            records = camera.get(i)
            if records is not None:
                tick.append((c_camera, cdr.encode_marker_array(records), t_ns))
            lq = row[L:L + 6]
            tick += ((c_leader, js(t_ns, lq, row[L + 6:L + 12], row[L + 12:L + 18]), t_ns),
                     (c_pose, cdr.POSE.encode(t_ns, row[P:P + 7].tolist()), t_ns),
                     (c_twist, cdr.TWIST.encode(t_ns, row[TW:TW + 6].tolist()), t_ns),
                     (c_accel, cdr.ACCEL.encode(t_ns, row[AC:AC + 6].tolist()), t_ns))
            if k % REFERENCE_EVERY == 0:
                tick.append((c_reference, cdr.encode_pose(
                    t_ns, row[REF:REF + 3], matrix_to_quat(row[REF + 3:REF + 12].reshape(3, 3))),
                    t_ns))
            state = row[S:S + _N_STATE]
            t_cmd = t_ns + int(state[_SOLVE_TIME] * 1e9)
            tick += ((c_command, js(t_ns, q, row[F + 6:F + 12], row[TAU:TAU + 6]), t_cmd),
                     (c_record, record(state), t_cmd))
            # ground truth at state k
            rep = check(t, q, lq)
            tick.append((c_clearance, clearance(
                [t, rep.min_distance_m, float(rep.collision),
                 *np.asarray(rep.distances_m, float).tolist()]), t_cmd))
            write_batch(tick)

    def close(self) -> None:
        """Close the bag (summary, footer, metadata.yaml)."""
        self.bag.close()

    def abort(self) -> None:
        """Close the bag after a failure of the stage (a second error is not raised)."""
        try:
            self.bag.close()
        except Exception:  # noqa: B902 (the caller raises the first error)
            pass


def _portable(exc: BaseException) -> BaseException:
    """The exception if it survives pickling (to cross the pipe), else a RecordingStageError."""
    try:
        pickle.loads(pickle.dumps(exc))
        return exc
    except Exception:
        return RecordingStageError(f'{type(exc).__name__}: {exc}')


def _recording_process(conn: Any, parts: CellParts, out: Path, dt_ns: int) -> None:
    """The recording stage in its own process: blocks in, ('done',) or ('error', ...) out.

    Ctrl-C is the loop's to handle (it then sends 'abort'); a closed pipe (the loop's
    process died) also ends the stage. The bag is closed in every case.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    rec = None
    try:
        rec = _Recording(parts, out, dt_ns)
        conn.send(('ready',))
        while True:
            msg = conn.recv()
            if msg[0] == 'block':
                rec.write(*msg[1:])
            elif msg[0] == 'end':
                rec.close()
                conn.send(('done',))
                return
            else:  # 'abort'
                return
    except EOFError:
        return
    except BaseException as exc:  # noqa: B902 (everything goes back to the loop)
        conn.send(('error', _portable(exc), traceback.format_exc()))
    finally:
        if rec is not None:
            rec.close()


class _Pipeline:
    """The recording stage in a second process (forked now), fed block by block.

    The constructor returns when the stage is ready (its bag open), as the in-process stage
    is once constructed. The pipe's buffer bounds what is in flight: ``send`` waits while
    the stage is behind.
    """

    def __init__(self, parts: CellParts, out: Path, dt_ns: int) -> None:
        ctx = multiprocessing.get_context('fork')  # (the assembled cell, without pickling)
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(target=_recording_process, args=(child, parts, out, dt_ns),
                                 name='cell-simulate-recording', daemon=True)
        self._proc.start()
        child.close()
        try:
            msg = self._receive()
            if msg[0] != 'ready':
                self._raise(msg)
        except BaseException:
            self.abort()
            raise

    def write(self, k0: int, rows: np.ndarray, camera: dict[int, list]) -> None:
        """Hand a block to the stage (raises the stage's error if it has failed)."""
        if self._conn.poll():  # (the stage only writes when it fails)
            self._raise(self._receive())
        try:
            self._conn.send(('block', k0, rows, camera))
        except (BrokenPipeError, ConnectionResetError):
            self._raise(self._receive())

    def close(self) -> None:
        """Wait until the stage has written everything and closed the bag."""
        try:
            self._conn.send(('end',))
        except (BrokenPipeError, ConnectionResetError):
            pass
        msg = self._receive()
        if msg[0] != 'done':
            self._raise(msg)
        self._proc.join(30.0)

    def abort(self) -> None:
        """Stop the stage now (it closes the bag with what it has); ends it by its PID."""
        if self._proc.is_alive():
            try:
                self._conn.send(('abort',))
            except OSError:
                pass
            self._proc.join(10.0)
            if self._proc.is_alive() and self._proc.pid is not None:
                os.kill(self._proc.pid, signal.SIGKILL)
                self._proc.join(5.0)
        self._conn.close()

    def _receive(self) -> tuple:
        try:
            return self._conn.recv()
        except EOFError:  # it died without a word
            self._proc.join(5.0)
            return ('error', RecordingStageError(
                f'the recording process (pid {self._proc.pid}) exited with code '
                f'{self._proc.exitcode}'), '')

    def _raise(self, msg: tuple) -> None:
        _, exc, tb = msg
        if tb:
            sys.stderr.write(f'recording process (pid {self._proc.pid}):\n{tb}')
        raise exc


# -- the closed loop --------------------------------------------------------------------------

def simulate(scenario: str | Path, *, out: Path, duration_s: float | None = None,
             overrides: dict[str, Any] | None = None, progress: bool | None = None,
             report: bool = True, plots: bool = True, quiet: bool = False,
             jobs: int | None = None) -> SimResult:
    """Run a scenario offline and write its bag (and metrics/plots) into `out`.

    ``jobs``: 2 runs the recording stage in a second process (module docstring), 1 in this
    one; default 2 when this process may use two CPUs and the run has at least
    MIN_PIPELINED_TICKS ticks.
    """
    from cell.conversions import obstacles_from_records, observation_record
    from follower_controller.core.controller import ControllerInput

    if jobs is not None and jobs not in (1, 2):
        raise ValueError(f'jobs must be 1 or 2, got {jobs!r}')
    parts: CellParts = assemble(scenario, overrides=overrides)
    sc = parts.scenario
    dt = parts.plant_config.dt_s
    dt_ns = int(round(dt * 1e9))
    duration = sc.duration_s if duration_s is None else float(duration_s)
    n_steps = int(round(duration / dt))
    progress = (duration > 3.0 and sys.stderr.isatty()) if progress is None else progress
    if jobs is None:
        jobs = 2 if _cpus() >= 2 and n_steps >= MIN_PIPELINED_TICKS else 1
    out = Path(out)
    if out.exists() and any(out.iterdir()):
        raise FileExistsError(f'{out} exists and is not empty')
    out.mkdir(parents=True, exist_ok=True)
    fields = sc.obstacle_fields()
    obstacles_by_id = {o.id: o for o in sc.obstacles}
    plant, leader, camera, ctrl = parts.plant, parts.leader, parts.camera, parts.controller
    stage: _Recording | _Pipeline = (_Pipeline(parts, out, dt_ns) if jobs == 2
                                     else _Recording(parts, out, dt_ns))
    concatenate = np.concatenate
    wall0 = time.monotonic()
    k0, filled = 0, 0  # the open block: its first tick, its completed rows
    rows = np.empty((BLOCK_TICKS, _Row.SIZE))  # (reused: each block is written or sent)
    marks: dict[int, list] = {}  # the open block's camera records, by row
    try:
        for k in range(n_steps + 1):
            row = rows[filled]
            t = k * dt_ns * 1e-9
            st = plant.state
            # camera
            released = camera.tick(t)
            obs = None
            if released is not None:
                records = [observation_record(obstacles_by_id[o.id], o) for o in released]
                marks[filled] = records
                obs = obstacles_from_records(records)  # (what decoding their bytes gives)
            # leader
            ls = leader.step(t, dt)
            tool = ls.tool
            quat = matrix_to_quat(tool.rotation)
            # controller: its inputs as decoded from their messages (CDR carries float64
            # exactly: the joint states as they are, the leader's rotation through its
            # quaternion)
            out_c = ctrl.step(ControllerInput(
                t, st.q, st.v, cdr.tool_state_received(tool, quat), ls.q, ls.v, obs, fields))
            concatenate((st.q, st.v, st.effort_nm, ls.q, ls.v, ls.effort_nm, tool.position,
                         quat, tool.linear_velocity, tool.angular_velocity,
                         tool.linear_acceleration, tool.angular_acceleration, out_c.tau),
                        out=row[:_Row.LOOP])
            row[_Row.STATE:_Row.REFERENCE] = controller_state_values(t, out_c.status)
            if k % REFERENCE_EVERY == 0:
                ref = ls.reference
                row[_Row.REFERENCE:_Row.REFERENCE + 3] = ref.position
                row[_Row.REFERENCE + 3:] = ref.rotation.reshape(-1)
            filled += 1
            if filled == BLOCK_TICKS or k == n_steps:
                stage.write(k0, rows[:filled], marks)
                k0, filled, marks = k + 1, 0, {}
            # integrate to k + 1
            if k < n_steps:
                plant.step(out_c.tau)  # (the command's effort, exactly)
            if progress and k % 200 == 0:
                _progress(k, n_steps, wall0, sys.stderr)
    except BaseException:
        # keep what was computed: the open block's completed ticks, then a closed bag
        try:
            if filled:
                stage.write(k0, rows[:filled], marks)
            stage.close()
        except BaseException:  # noqa: B902 (the stage failed: the first error is raised)
            stage.abort()
        raise
    stage.close()
    wall = time.monotonic() - wall0
    if progress:
        _progress(n_steps, n_steps, wall0, sys.stderr)
        sys.stderr.write('\n')
    metrics = None
    if report:
        from cell.report import report as do_report
        metrics = do_report(out, plots=plots, quiet=quiet)
    if not quiet:
        print(f'simulated {duration:.2f} s in {wall:.2f} s wall '
              f'({duration / wall:.1f}x real time), bag: {out}')
    return SimResult(out, n_steps + 1, wall, metrics)
