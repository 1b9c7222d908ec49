"""`cell simulate`: the four cores stepped in one process, no DDS, recorded like the graph.

The loop at tick k (t_k = k dt), in the order the lockstep graph uses:
  1. the camera releases the frames whose capture time + latency has come (t_k);
  2. the leader publishes its state at t_k (then integrates to t_{k+1});
  3. the controller answers the follower state k with a torque stamped t_k, seeing the leader
     and the camera only through their messages (pose quaternions, marker encodings);
  4. the ground-truth monitor checks state k; the plant integrates to t_{k+1}.
The bag has the topics and types of the ROS graph (DESIGN.md section 1), so one report
reads both; log times are sim times (a command is logged at t_k + its solve time).
"""

from __future__ import annotations

from pathlib import Path
import sys
import time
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


class SimResult(NamedTuple):
    """What a simulation produced: the bag directory, steps, wall time, metrics."""

    bag: Path
    steps: int
    wall_s: float
    metrics: Metrics | None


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


def simulate(scenario: str | Path, *, out: Path, duration_s: float | None = None,
             overrides: dict[str, Any] | None = None, progress: bool | None = None,
             report: bool = True, plots: bool = True, quiet: bool = False) -> SimResult:
    """Run a scenario offline and write its bag (and metrics/plots) into `out`."""
    from cell.conversions import obstacles_from_records, observation_record

    parts: CellParts = assemble(scenario, overrides=overrides)
    sc = parts.scenario
    dt = parts.plant_config.dt_s
    dt_ns = int(round(dt * 1e9))
    duration = sc.duration_s if duration_s is None else float(duration_s)
    n_steps = int(round(duration / dt))
    progress = (duration > 3.0 and sys.stderr.isatty()) if progress is None else progress
    out = Path(out)
    if out.exists() and any(out.iterdir()):
        raise FileExistsError(f'{out} exists and is not empty')
    out.mkdir(parents=True, exist_ok=True)
    names = parts.monitor.pair_names
    clearance_fields = CLEARANCE_PREFIX + tuple(names)
    fields = sc.obstacle_fields()
    obstacles_by_id = {o.id: o for o in sc.obstacles}

    bag = BagWriter(out)
    channel: dict[str, int] = {}  # topic -> bag channel id
    for spec in topics.CONTRACT:
        if spec.name in (topics.LEADER_CMD_TWIST, topics.FOLLOWER_EFFORT_FORWARD):
            continue
        channel[spec.name] = bag.add_topic('/' + spec.name, spec.type_name,
                                           qos_yaml=offered_qos_yaml(spec.qos))
    channel[LEADER_REFERENCE] = bag.add_topic('/' + LEADER_REFERENCE,
                                              'geometry_msgs/msg/PoseStamped',
                                              qos_yaml=offered_qos_yaml('stream'))
    c_clock, c_follower, c_camera, c_reference, c_command, c_record, c_clearance = (
        channel[name] for name in (
            topics.CLOCK, topics.FOLLOWER_JOINT_STATES, topics.CAMERA_OBSTACLES,
            LEADER_REFERENCE, topics.FOLLOWER_EFFORT_COMMAND, topics.CONTROLLER_STATE,
            topics.PLANT_CLEARANCE))
    c_leader = tuple(channel[name] for name in (
        topics.LEADER_JOINT_STATES, topics.LEADER_EE_POSE, topics.LEADER_EE_TWIST,
        topics.LEADER_EE_ACCEL))

    plant, leader, camera, ctrl, monitor = (parts.plant, parts.leader, parts.camera,
                                            parts.controller, parts.monitor)
    from follower_controller.core.controller import ControllerInput

    # the per-tick topics through the nodes' CDR codecs (bytes in, bytes out, as over DDS);
    # each tick's messages go to the bag in one batch, in the order they are published
    js_codec = cdr.JointStateCodec(JOINTS)
    record_codec = cdr.ArrayCodec(layout_label(CONTROLLER_STATE_FIELDS),
                                  len(CONTROLLER_STATE_FIELDS))
    clearance_codec = cdr.ArrayCodec(layout_label(clearance_fields), len(clearance_fields))
    wall0 = time.monotonic()
    for k in range(n_steps + 1):
        t_ns = k * dt_ns
        t = t_ns * 1e-9
        st = plant.state
        js = js_codec.encode(t_ns, st.q, st.v, st.effort_nm)
        tick = [(c_clock, cdr.encode_clock(t_ns), t_ns), (c_follower, js, t_ns)]
        # camera
        released = camera.tick(t)
        obs = None
        if released is not None:
            records = [observation_record(obstacles_by_id[o.id], o) for o in released]
            tick.append((c_camera, cdr.encode_marker_array(records), t_ns))
            obs = obstacles_from_records(records)  # (what decoding those bytes gives)
        # leader
        ls = leader.step(t, dt)
        lj = js_codec.encode(t_ns, ls.q, ls.v, ls.effort_nm)
        quat = matrix_to_quat(ls.tool.rotation)
        tool_raw = cdr.tool_state_bytes(t_ns, ls.tool, quat)
        tick.extend((c, raw, t_ns) for c, raw in zip(c_leader, (lj, *tool_raw)))
        if k % 10 == 0:
            tick.append((c_reference, cdr.encode_pose(
                t_ns, ls.reference.position, matrix_to_quat(ls.reference.rotation)), t_ns))
        # controller: its inputs as decoded from their messages (CDR carries float64
        # exactly: the joint states as they are, the leader's rotation through its quaternion)
        out_c = ctrl.step(ControllerInput(
            t, st.q, st.v, cdr.tool_state_received(ls.tool, quat), ls.q, ls.v, obs, fields))
        cmd = js_codec.encode(t_ns, st.q, st.v, out_c.tau)
        t_cmd = t_ns + int(out_c.status.solve_time_s * 1e9)
        tick.append((c_command, cmd, t_cmd))
        tick.append((c_record, record_codec.encode(
            controller_state_values(t, out_c.status)), t_cmd))
        # ground truth at state k, then integrate to k + 1
        rep = monitor.check(t, st.q, ls.q)
        tick.append((c_clearance, clearance_codec.encode(
            [t, rep.min_distance_m, float(rep.collision),
             *np.asarray(rep.distances_m, float).tolist()]), t_cmd))
        bag.write_batch(tick)
        if k < n_steps:
            plant.step(out_c.tau)  # (the command's effort, exactly)
        if progress and k % 200 == 0:
            _progress(k, n_steps, wall0, sys.stderr)
    wall = time.monotonic() - wall0
    bag.close()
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
