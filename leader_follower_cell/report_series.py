"""The run's series from a bag's messages: validated, one per stamp, into arrays.

The sync error is recomputed from ground truth: follower joint states through FK against the
leader's tool pose composed with the synchronization offset; the leader's pose is the FK of
its recorded joint states (every tick), or where a bag has none its recorded ``ee_pose``
(which the leader publishes at a display rate, 50 Hz, since issue 13). A bag of a run with
faults also holds what the nodes rejected (the recorder records every message): wrong names
or sizes, NaN/inf, unnormalised quaternions, malformed records. They are skipped, as the nodes
did, and counted per topic (``Extracted.skipped``); one message is kept per stamp (a lockstep
state resent), in stamp order.
"""

from __future__ import annotations

from collections import defaultdict
import math
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from cell import topics
from cell.core.cell_config import CellConfig, load_cell_config
from cell.core.metrics import RunSeries
from cell.core.records import clearance_pair_fields, parse_label
from cell.core.robot import load_robot, RobotModel
from cell.core.transforms import quat_to_matrix, rotation_angle, TransformError
from leader_follower_cell.report_bag import (MissingTopicsError, read_bag, read_obstacles,
                                             stamp_ns)


class Extracted(NamedTuple):
    """Raw arrays pulled out of a bag, keyed by what they are."""

    series: RunSeries
    follower_position: np.ndarray   # (N, 3) follower tool position [m]
    desired_position: np.ndarray    # (N, 3)
    leader_position: np.ndarray     # (N, 3) leader tool position [m]
    reference_position: np.ndarray  # (R, 3) leader operator path, if recorded (else empty)
    follower_q: np.ndarray          # (N, 6)
    clearance_pairs: dict[str, np.ndarray]
    ctrl_sync_error_m: np.ndarray
    skipped: dict[str, int] = {}    # topic -> messages left out (invalid, undecodable)
    warnings: tuple[str, ...] = ()  # the reader's notes (truncated bag, no metadata.yaml)
    obstacles: dict[str, np.ndarray] = {}  # obstacle 'ns/id' -> (F, 4) centre xyz, radius [m]


def arm_joint_names(got: list[str], joints: Any, arm: str) -> list[str]:
    """The arm's joint names as a bag's JointState names them: plain, or with a prefix.

    ``joints`` are the URDF names (joint_a1 ...); a message may carry them with the arm's
    ``<arm>_joint_prefix`` among other joints. The plain names win; else the one prefix
    under which all six are present (with several, the one naming the arm). Nothing found:
    the plain names (the messages are then skipped as invalid, and counted).
    """
    have = set(got)
    joints = list(joints)
    if all(j in have for j in joints):
        return joints
    prefixes = sorted({n[:-len(joints[0])] for n in got if n.endswith(joints[0])})
    full = [p for p in prefixes if all(p + j in have for j in joints)]
    if not full:
        return joints
    best = next((p for p in full if arm in p), full[0])
    return [best + j for j in joints]


def _finite(values: Any) -> bool:
    return bool(np.all(np.isfinite(np.asarray(values, dtype=float))))


def _valid_joint_state(m: Any, names: list[str], field: str) -> bool:
    """Every joint named once, ``field`` one finite value per name (velocity may be empty)."""
    got = list(m.name)
    if len(set(got)) != len(got) or not set(names) <= set(got):
        return False
    if len(m.position) != len(got) or not _finite(m.position):
        return False
    if len(m.velocity) not in (0, len(got)) or not _finite(m.velocity):
        return False
    values = getattr(m, field)
    return len(values) == len(got) and _finite(values)


def _valid_pose(m: Any) -> bool:
    p, o = m.pose.position, m.pose.orientation
    if not _finite([p.x, p.y, p.z]):
        return False
    try:
        quat_to_matrix(np.array([o.x, o.y, o.z, o.w], dtype=float))
    except TransformError:
        return False
    return True


def record_fields(m: Any) -> tuple[list[str], Any]:
    """(field names, values) of a record message: the named-vector layout or the old array.

    ``follower/controller/state`` and ``plant/clearance`` are sensor_msgs/JointState
    messages: ``name`` = the field names, ``position`` = their values (docs/records.md).
    Bags written before that hold std_msgs/Float64MultiArray with the names '|'-joined in
    ``layout.dim[0].label``; both read alike.
    """
    if hasattr(m, 'layout'):
        dims = m.layout.dim
        return (parse_label(dims[0].label) if len(dims) else []), m.data
    return list(m.name), m.position


def _valid_record(m: Any, fields: list[str]) -> bool:
    """A record of the field names ``fields`` (one value each, its stamp_s finite)."""
    names, values = record_fields(m)
    return (len(names) > 0 and names == fields and len(values) == len(fields)
            and math.isfinite(float(values[0])))


def _keep(items: list[tuple[int, Any]], valid: Any, stamp_of: Any, topic: str,
          skipped: dict[str, int]) -> list[tuple[int, Any]]:
    """The valid messages, one per stamp (the first received), in stamp order."""
    seen: dict[Any, tuple[int, Any]] = {}
    bad = 0
    for item in items:
        if not valid(item[1]):
            bad += 1
            continue
        seen.setdefault(stamp_of(item[1]), item)
    if bad:
        skipped[topic] = skipped.get(topic, 0) + bad
    return [seen[k] for k in sorted(seen)]


def _latest_index(t_query: np.ndarray, t_src: np.ndarray) -> np.ndarray:
    """Index of the latest source sample at or before each query time (clamped at 0)."""
    return np.clip(np.searchsorted(t_src, t_query, side='right') - 1, 0, len(t_src) - 1)


class _Messages:
    """A bag's decoded messages, kept valid and one per stamp (`_keep`), skips counted."""

    def __init__(self, msgs: dict[str, list[tuple[int, Any]]], skipped: dict[str, int]
                 ) -> None:
        self.msgs, self.skipped = msgs, skipped

    def keep(self, topic: str, valid: Any, stamp_of: Any = None) -> list[tuple[int, Any]]:
        """The valid messages of a topic, one per stamp (the header's, by default)."""
        return _keep(self.msgs.get(topic, []), valid, stamp_of or _header_ns, topic,
                     self.skipped)

    def records(self, topic: str) -> tuple[list[str], np.ndarray]:
        """(fields, (n, fields) values) of a record topic: one layout, one per stamp."""
        items = self.msgs.get(topic, [])
        fields = next((record_fields(m)[0] for _, m in items if record_fields(m)[0]), [])
        kept = self.keep(topic, lambda m: _valid_record(m, fields),
                         lambda m: float(record_fields(m)[1][0]))
        if not kept:
            return [], np.zeros((0, 0))
        return fields, np.array([np.asarray(record_fields(m)[1], dtype=float)
                                 for _, m in kept])


def _header_ns(m: Any) -> int:
    return stamp_ns(m.header.stamp)


def extract(path: Path, cell: CellConfig | None = None,
            follower: RobotModel | None = None) -> Extracted:
    """Pull the run series out of a bag."""
    cell = cell or load_cell_config()
    follower = follower or load_robot(cell.follower)
    wanted = {topics.FOLLOWER_JOINT_STATES, topics.LEADER_EE_POSE, topics.LEADER_JOINT_STATES,
              topics.FOLLOWER_EFFORT_COMMAND, topics.FOLLOWER_POSITION_COMMAND,
              topics.FOLLOWER_POSITION_FORWARD, topics.CONTROLLER_STATE,
              topics.PLANT_CLEARANCE, topics.LEADER_REFERENCE}
    skipped: dict[str, int] = {}
    warnings: list[str] = []
    seen: list[str] = []
    msgs = read_bag(path, wanted, skipped=skipped, warnings=warnings, topics_seen=seen)
    names = arm_joint_names(
        next((list(m.name) for _, m in msgs.get(topics.FOLLOWER_JOINT_STATES, [])), []),
        follower.JOINT_NAMES, 'follower')
    bag = _Messages(msgs, skipped)
    fj = bag.keep(topics.FOLLOWER_JOINT_STATES,
                  lambda m: _valid_joint_state(m, names, 'position'))
    lp = bag.keep(topics.LEADER_EE_POSE, _valid_pose)
    leader_names = arm_joint_names(
        next((list(m.name) for _, m in msgs.get(topics.LEADER_JOINT_STATES, [])), []),
        follower.JOINT_NAMES, 'leader')
    lj = bag.keep(topics.LEADER_JOINT_STATES,
                  lambda m: _valid_joint_state(m, leader_names, 'position'))
    if not fj or not (lp or lj):
        raise MissingTopicsError(
            f'{path}: needs valid {topics.FOLLOWER_JOINT_STATES} and {topics.LEADER_EE_POSE} '
            f'messages (got {sorted(msgs)}, skipped {skipped})',
            missing=[t for t, got in ((topics.FOLLOWER_JOINT_STATES, fj),
                                      (topics.LEADER_EE_POSE, lp)) if not got],
            leader_pose=lp, reference=bag.keep(topics.LEADER_REFERENCE, _valid_pose),
            clearance=bag.records(topics.PLANT_CLEARANCE), follower_states=len(fj),
            present=seen, skipped=skipped, warnings=tuple(warnings))
    order = [list(fj[0][1].name).index(j) for j in names]
    f_stamp = np.array([stamp_ns(m.header.stamp) for _, m in fj])
    f_log = np.array([t for t, _ in fj])
    q = np.array([np.asarray(m.position)[order] for _, m in fj])
    v = np.array([np.asarray(m.velocity)[order] if len(m.velocity) == len(m.name)
                  else np.full(len(order), np.nan) for _, m in fj])
    x_f, x_d, e_rot, l_at = _sync(cell, follower, q, f_stamp,
                                  _leader_poses(cell, lj, leader_names, lp))
    t_s = (f_stamp - f_stamp[0]) * 1e-9
    tau, lat, missed = _commands(bag, names, order, f_stamp, f_log)
    sp_t, sp = _setpoints(msgs.get(topics.FOLLOWER_POSITION_FORWARD, []),
                          msgs.get(topics.FOLLOWER_POSITION_COMMAND, []), order)
    col, ctrl_t = _controller_columns(bag, f_stamp)
    cl_t, cl_min, cl_col, cl_caps, pairs = _clearance(bag, f_stamp)
    ref = bag.keep(topics.LEADER_REFERENCE, _valid_pose)
    ref_pos = np.array([[m.pose.position.x, m.pose.position.y, m.pose.position.z]
                        for _, m in ref]) if ref else np.zeros((0, 3))
    series = RunSeries(
        t_s=t_s, sync_error_m=x_f - x_d, orientation_error_rad=e_rot, torque_nm=tau,
        effort_limit_nm=follower.limits.effort.copy(), clearance_t_s=cl_t,
        min_clearance_m=cl_min, collision=cl_col, ctrl_t_s=ctrl_t,
        projected_error_m=np.asarray(col['projected_error_m']),
        active_contacts=np.asarray(col['active_contacts']),
        solve_time_s=np.asarray(col['solve_time_s']), latency_s=lat, missed_cycles=missed,
        det_j=np.asarray(col['det_j']), capsule_min_clearance_m=cl_caps,
        joint_position_rad=q, joint_velocity_radps=v,
        velocity_limit_radps=follower.limits.velocity.copy(),
        position_lower_rad=follower.limits.lower.copy(),
        position_upper_rad=follower.limits.upper.copy(),
        setpoint_t_s=(sp_t - f_stamp[0]) * 1e-9, setpoint_rad=sp)
    return Extracted(series, x_f, x_d, l_at, ref_pos, q, pairs,
                     np.asarray(col['sync_error_m']), skipped, tuple(warnings),
                     read_obstacles(path))


def _setpoints(forward: list[tuple[int, Any]], echo: list[tuple[int, Any]],
               order: list[int]) -> tuple[np.ndarray, np.ndarray]:
    """The position output's setpoints in the order of the states they answered, and their stamps.

    The forward topic (Float64MultiArray) has no stamp, and its log times may be out of order
    (`cell simulate` logs a command at its state's stamp plus the measured solve time, which
    jitters by more than a cycle on a loaded machine); a setpoint is the position of the echo
    (follower/position_command) of its tick, bit for bit, which gives its stamp. A model at
    rest repeats a position: its repeats take that position's stamps in turn (their steps are
    0 whichever they get). A setpoint no echo matches is left out.
    ((S,) stamps [ns], (S, 6) setpoints [rad])
    """
    stamps_of: dict[tuple[float, ...], list[int]] = defaultdict(list)
    for s in sorted((stamp_ns(m.header.stamp), tuple(np.asarray(m.position, float).tolist()))
                    for _, m in echo if len(m.position) == len(order)):
        stamps_of[s[1]].append(s[0])
    taken: dict[tuple[float, ...], int] = defaultdict(int)
    rows = []
    for _, m in forward:
        key = tuple(np.asarray(m.data, dtype=float).tolist())
        cands = stamps_of.get(key) if len(key) == len(order) else None
        if cands:
            rows.append((cands[min(taken[key], len(cands) - 1)], np.asarray(key)[order]))
            taken[key] += 1
    rows.sort(key=lambda r: r[0])
    return (np.array([r[0] for r in rows], dtype=np.int64),
            np.array([r[1] for r in rows]).reshape(-1, len(order)))


def _leader_poses(cell: CellConfig, lj: list[tuple[int, Any]], names: list[str],
                  lp: list[tuple[int, Any]]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The leader's tool poses: (stamps (L,) [ns], positions (L, 3) [m], rotations (L, 3, 3)).

    The FK of its joint states when the bag has at least as many of them as tool poses
    (every tick), else the recorded ``leader/ee_pose`` messages.
    """
    if lj and len(lj) >= len(lp):
        leader = load_robot(cell.leader)
        order = [list(lj[0][1].name).index(j) for j in names]
        stamps, pos, rot = [], [], []
        for _, m in lj:
            if list(m.name) != list(lj[0][1].name):
                order = [list(m.name).index(j) for j in names]
            T = leader.frame_pose(np.asarray(m.position, dtype=float)[order])
            stamps.append(stamp_ns(m.header.stamp))
            pos.append(T[:3, 3])
            rot.append(T[:3, :3])
        return np.array(stamps), np.array(pos), np.array(rot)
    l_stamp = np.array([stamp_ns(m.header.stamp) for _, m in lp])
    l_pos = np.array([[m.pose.position.x, m.pose.position.y, m.pose.position.z]
                      for _, m in lp])
    l_rot = np.array([quat_to_matrix(np.array([m.pose.orientation.x, m.pose.orientation.y,
                                               m.pose.orientation.z, m.pose.orientation.w]))
                      for _, m in lp])
    return l_stamp, l_pos, l_rot


def _sync(cell: CellConfig, follower: RobotModel, q: np.ndarray, f_stamp: np.ndarray,
          leader: tuple[np.ndarray, np.ndarray, np.ndarray]
          ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The sync error's parts from ground truth: follower FK against the leader's tool pose.

    Returns (follower tool position (N, 3), desired position (N, 3), orientation error (N,)
    [rad], the leader tool position at each follower state (N, 3)) [m]: the desired pose is
    the latest leader pose at or before each follower state (`_leader_poses`), composed with
    the offset.
    """
    l_stamp, l_pos, l_rot = leader
    li = _latest_index(f_stamp, l_stamp)
    off = cell.sync_offset
    x_f = np.empty((len(q), 3))
    e_rot = np.empty(len(q))
    x_d = l_pos[li] + np.einsum('nij,j->ni', l_rot[li], off[:3, 3])
    R_d = l_rot[li] @ off[:3, :3]
    for k, qk in enumerate(q):
        T = follower.frame_pose(qk)
        x_f[k] = T[:3, 3]
        e_rot[k] = rotation_angle(T[:3, :3].T @ R_d[k])
    return x_f, x_d, e_rot, l_pos[li]


def _commands(bag: _Messages, names: list[str], order: list[int], f_stamp: np.ndarray,
              f_log: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """(torques (n, 6) [N m], state->command latencies [s], states never answered).

    Log times are receive times: the per-step records are kept in the order of the stamp
    they answer. The command echo: the effort command's, or in position mode the position
    output's (its effort field holds the law's torque, its stamp the state it answered, as
    the effort's).
    """
    cmd = bag.keep(topics.FOLLOWER_EFFORT_COMMAND,
                   lambda m: _valid_joint_state(m, names, 'effort'))
    if not cmd:
        cmd = bag.keep(topics.FOLLOWER_POSITION_COMMAND,
                       lambda m: _valid_joint_state(m, names, 'effort'))
    cmd_stamp = np.array([stamp_ns(m.header.stamp) for _, m in cmd], dtype=np.int64)
    cmd_log = np.array([t for t, _ in cmd], dtype=np.int64)
    tau = np.array([np.asarray(m.effort)[order] for _, m in cmd]) if cmd else np.zeros((0, 6))
    state_log_by_stamp = dict(zip(f_stamp.tolist(), f_log.tolist()))
    lat = np.array([(lt - state_log_by_stamp[s]) * 1e-9 for s, lt in zip(cmd_stamp, cmd_log)
                    if s in state_log_by_stamp])
    answered = set(cmd_stamp.tolist())
    missed = int(sum(1 for s in f_stamp[:-1] if int(s) not in answered))
    return tau, lat, missed


def _controller_columns(bag: _Messages, f_stamp: np.ndarray) -> tuple[Any, np.ndarray]:
    """The controller state record's columns by field, and their times [s] from the start."""
    fields, arr = bag.records(topics.CONTROLLER_STATE)
    if fields:
        col = {f: arr[:, i] for i, f in enumerate(fields)}
        ctrl_t = (col['stamp_s'] * 1e9 - f_stamp[0]) * 1e-9
    else:
        col, ctrl_t = defaultdict(lambda: np.zeros(0)), np.zeros(0)
    return col, ctrl_t


def _clearance(bag: _Messages, f_stamp: np.ndarray) -> tuple[np.ndarray, np.ndarray,
                                                             np.ndarray, np.ndarray,
                                                             dict[str, np.ndarray]]:
    """The ground truth's clearance record.

    Returns (times [s] from the start, min clearance [m], collision flags, the capsules' min
    clearance [m] (empty in a bag from before it was recorded), pair name -> distances [m]).
    """
    fields, arr = bag.records(topics.PLANT_CLEARANCE)
    pairs: dict[str, np.ndarray] = {}
    if fields:
        column = {f: i for i, f in enumerate(fields)}
        cl_t = (arr[:, column['stamp_s']] * 1e9 - f_stamp[0]) * 1e-9
        cl_min, cl_col = arr[:, column['min_clearance_m']], arr[:, column['collision']] > 0.5
        # (a bag from before the capsule clearance was recorded: none)
        cl_caps = (arr[:, column['capsule_min_clearance_m']]
                   if 'capsule_min_clearance_m' in column else np.zeros(0))
        first, names = clearance_pair_fields(fields)
        for i, f in enumerate(names, start=first):
            pairs[f] = arr[:, i]
    else:
        cl_t, cl_min, cl_col = np.zeros(0), np.zeros(0), np.zeros(0, bool)
        cl_caps = np.zeros(0)
    return cl_t, cl_min, cl_col, cl_caps, pairs
