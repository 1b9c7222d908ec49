"""`cell report BAG`: metrics table and plots of a recorded run (DESIGN.md section 5).

The bag is read through :class:`cell.bag.BagReader` -- a rosbag2 directory (with or without
``metadata.yaml``), a bare ``.mcap``, or what a killed recorder or a truncated copy leaves:
every complete chunk -- and its messages are deserialized with rosbags' typestore
(independently of our own writer). The sync error is recomputed from ground truth: follower
joint states through FK against the leader's recorded tool pose composed with the
synchronization offset.

A bag of a run with faults also holds what the nodes rejected (the recorder records every
message): wrong names or sizes, NaN/inf, unnormalised quaternions, malformed records. The
report skips them, as the nodes did, and says how many per topic (``Extracted.skipped``); it
keeps one message per stamp (a lockstep state resent), in stamp order.
"""

from __future__ import annotations

from collections import defaultdict
import json
import math
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from cell import topics
from cell.core.cell_config import CellConfig, load_cell_config
from cell.core.metrics import compute_metrics, format_metrics, Metrics, RunSeries
from cell.core.records import clearance_pair_fields, parse_label
from cell.core.robot import load_robot, RobotModel
from cell.core.transforms import quat_to_matrix, rotation_angle, TransformError


class ReportError(RuntimeError):
    """The bag cannot be reported on (missing, unreadable, lacks the needed topics)."""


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


def _ns(stamp: Any) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def read_bag(path: Path, wanted: set[str], *, skipped: dict[str, int] | None = None,
             warnings: list[str] | None = None) -> dict[str, list[tuple[int, Any]]]:
    """Deserialize the wanted topics of a bag: topic -> [(log_ns, msg)].

    Read by :class:`cell.bag.BagReader` (every complete chunk of a truncated bag), decoded by
    rosbags. A message that does not decode is counted in ``skipped`` (by topic); the
    reader's notes go to ``warnings``.

    Raises:
        ReportError: no bag, or nothing readable.
    """
    from rosbags.typesys import get_typestore, Stores

    from cell.bag import BagError, BagReader

    store = get_typestore(Stores.ROS2_JAZZY)
    out: dict[str, list[tuple[int, Any]]] = defaultdict(list)
    try:
        with BagReader(path) as reader:
            if warnings is not None:
                warnings.extend(reader.warnings)
            for m in reader.messages(wanted):
                topic = m.topic.lstrip('/')
                try:
                    msg = store.deserialize_cdr(m.data, m.type_name)
                except Exception:  # noqa: B902 - rosbags raises several types on bad CDR
                    if skipped is not None:
                        skipped[topic] = skipped.get(topic, 0) + 1
                    continue
                out[topic].append((m.log_time_ns, msg))
    except BagError as exc:
        raise ReportError(f'cannot read bag {path}: {exc}') from exc
    return out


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


def _valid_record(m: Any, label: str) -> bool:
    """A Float64MultiArray of the layout ``label`` (its field count of values, stamp finite)."""
    dims = m.layout.dim
    return (len(dims) > 0 and dims[0].label == label
            and len(m.data) == len(parse_label(label)) and len(m.data) > 0
            and math.isfinite(float(m.data[0])))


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


def extract(path: Path, cell: CellConfig | None = None,
            follower: RobotModel | None = None) -> Extracted:
    """Pull the run series out of a bag."""
    cell = cell or load_cell_config()
    follower = follower or load_robot(cell.follower)
    wanted = {topics.FOLLOWER_JOINT_STATES, topics.LEADER_EE_POSE,
              topics.FOLLOWER_EFFORT_COMMAND, topics.CONTROLLER_STATE,
              topics.PLANT_CLEARANCE, topics.LEADER_REFERENCE}
    skipped: dict[str, int] = {}
    warnings: list[str] = []
    msgs = read_bag(path, wanted, skipped=skipped, warnings=warnings)
    names = list(follower.JOINT_NAMES)

    def stamp(m: Any) -> int:
        return _ns(m.header.stamp)

    def keep(topic: str, valid: Any, stamp_of: Any = stamp) -> list[tuple[int, Any]]:
        return _keep(msgs.get(topic, []), valid, stamp_of, topic, skipped)

    def records(topic: str) -> list[tuple[int, Any]]:
        items = msgs.get(topic, [])
        label = next((m.layout.dim[0].label for _, m in items if len(m.layout.dim)), '')
        return keep(topic, lambda m: _valid_record(m, label), lambda m: float(m.data[0]))

    fj = keep(topics.FOLLOWER_JOINT_STATES, lambda m: _valid_joint_state(m, names, 'position'))
    lp = keep(topics.LEADER_EE_POSE, _valid_pose)
    if not fj or not lp:
        raise ReportError(f'{path}: needs valid {topics.FOLLOWER_JOINT_STATES} and '
                          f'{topics.LEADER_EE_POSE} messages (got {sorted(msgs)}, skipped '
                          f'{skipped})')
    order = [list(fj[0][1].name).index(j) for j in names]
    f_stamp = np.array([_ns(m.header.stamp) for _, m in fj])
    f_log = np.array([t for t, _ in fj])
    q = np.array([np.asarray(m.position)[order] for _, m in fj])
    v = np.array([np.asarray(m.velocity)[order] if len(m.velocity) == len(m.name)
                  else np.full(len(order), np.nan) for _, m in fj])
    l_stamp = np.array([_ns(m.header.stamp) for _, m in lp])
    l_pos = np.array([[m.pose.position.x, m.pose.position.y, m.pose.position.z]
                      for _, m in lp])
    l_rot = np.array([quat_to_matrix(np.array([m.pose.orientation.x, m.pose.orientation.y,
                                               m.pose.orientation.z, m.pose.orientation.w]))
                      for _, m in lp])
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
    t_s = (f_stamp - f_stamp[0]) * 1e-9

    # Log times are receive times: the per-step records are kept in the order of the stamp
    # they answer.
    cmd = keep(topics.FOLLOWER_EFFORT_COMMAND, lambda m: _valid_joint_state(m, names, 'effort'))
    cmd_stamp = np.array([_ns(m.header.stamp) for _, m in cmd], dtype=np.int64)
    cmd_log = np.array([t for t, _ in cmd], dtype=np.int64)
    tau = np.array([np.asarray(m.effort)[order] for _, m in cmd]) if cmd else np.zeros((0, 6))
    state_log_by_stamp = dict(zip(f_stamp.tolist(), f_log.tolist()))
    lat = np.array([(lt - state_log_by_stamp[s]) * 1e-9 for s, lt in zip(cmd_stamp, cmd_log)
                    if s in state_log_by_stamp])
    answered = set(cmd_stamp.tolist())
    missed = int(sum(1 for s in f_stamp[:-1] if int(s) not in answered))

    cs = records(topics.CONTROLLER_STATE)
    if cs:
        fields = parse_label(cs[0][1].layout.dim[0].label)
        arr = np.array([np.asarray(m.data) for _, m in cs])
        col = {f: arr[:, i] for i, f in enumerate(fields)}
        ctrl_t = (col['stamp_s'] * 1e9 - f_stamp[0]) * 1e-9
    else:
        col, ctrl_t = defaultdict(lambda: np.zeros(0)), np.zeros(0)

    cl = records(topics.PLANT_CLEARANCE)
    pairs: dict[str, np.ndarray] = {}
    if cl:
        fields = parse_label(cl[0][1].layout.dim[0].label)
        arr = np.array([np.asarray(m.data) for _, m in cl])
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

    ref = keep(topics.LEADER_REFERENCE, _valid_pose)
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
        position_upper_rad=follower.limits.upper.copy())
    return Extracted(series, x_f, x_d, l_pos[li], ref_pos, q, pairs,
                     np.asarray(col['sync_error_m']), skipped, tuple(warnings))


def plot(ex: Extracted, out_dir: Path, title: str = '') -> list[Path]:
    """Plots in the style of the thesis figs. 7.1-7.13; returns the PNG paths."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    s = ex.series
    out_dir.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(5, 1, figsize=(10, 13), sharex=True)
    axis_names = 'xyz'
    for i in range(3):
        ax[0].plot(s.t_s, ex.desired_position[:, i], '--', lw=1.0, color=f'C{i}',
                   label=f'reference {axis_names[i]}')
        ax[0].plot(s.t_s, ex.follower_position[:, i], lw=1.4, color=f'C{i}',
                   label=f'follower {axis_names[i]}')
    ax[0].set_ylabel('camera position [m]')
    ax[0].legend(ncol=3, fontsize=7, loc='upper right')
    ax[0].set_title(title or 'synchronization: desired (leader tool + offset) vs follower')
    e = np.linalg.norm(s.sync_error_m, axis=1)
    ax[1].semilogy(s.t_s, np.maximum(e, 1e-7) * 1e3, label='|position error| (FK, truth)')
    if len(s.projected_error_m):
        ax[1].semilogy(s.ctrl_t_s, np.maximum(s.projected_error_m, 1e-7) * 1e3,
                       label='projected error (free directions)', alpha=0.8)
    ax[1].semilogy(s.t_s, np.maximum(s.orientation_error_rad, 1e-7) * 1e3,
                   label='orientation error [mrad]', alpha=0.7)
    ax[1].set_ylabel('error [mm] / [mrad]')
    ax[1].legend(fontsize=7)
    if len(s.min_clearance_m):
        ax[2].plot(s.clearance_t_s, s.min_clearance_m * 1e3, 'k', lw=1.4,
                   label='min, real shape (truth)')
        low = min(-5.0, float(np.nanmin(s.min_clearance_m)) * 1e3 - 5)
        if len(s.capsule_min_clearance_m):
            ax[2].plot(s.clearance_t_s, s.capsule_min_clearance_m * 1e3, '--', color='0.35',
                       lw=1.2, label="min, controller's capsules")
            caps = s.capsule_min_clearance_m[np.isfinite(s.capsule_min_clearance_m)]
            if len(caps):
                low = min(low, float(caps.min()) * 1e3 - 5)
        # the closest 12 pairs of the real shape (each pair's smallest distance)
        close = sorted(((float(np.nanmin(d)), name) for name, d in ex.clearance_pairs.items()
                        if len(d) and np.nanmin(d) < 0.5))[:12]
        for _, name in close:
            ax[2].plot(s.clearance_t_s, ex.clearance_pairs[name] * 1e3, lw=0.8, label=name)
        ax[2].axhline(0.0, color='r', lw=0.8)
        ax[2].set_ylim(bottom=low, top=500)
        ax[2].legend(fontsize=6, ncol=2)
    ax[2].set_ylabel('clearance [mm]')
    if len(s.det_j):
        ax[3].plot(s.ctrl_t_s, s.det_j, label='det J')
        ax3b = ax[3].twinx()
        ax3b.plot(s.ctrl_t_s, s.active_contacts, 'C1', lw=0.8, label='active contacts')
        ax3b.set_ylabel('active contacts')
    ax[3].set_ylabel('det J')
    if len(s.torque_nm):
        tc = s.t_s[:len(s.torque_nm)]
        for j in range(6):
            ax[4].plot(tc, s.torque_nm[:, j] / s.effort_limit_nm[j], lw=0.8, label=f'A{j + 1}')
        ax[4].legend(ncol=6, fontsize=7)
    ax[4].set_ylabel('torque / limit')
    ax[4].set_xlabel('time [s]')
    fig.tight_layout()
    p1 = out_dir / 'sync.png'
    fig.savefig(p1, dpi=90)
    plt.close(fig)
    paths = [p1]
    fig, ax = plt.subplots(1, 2, figsize=(11, 5))
    for a, (i, j) in zip(ax, ((0, 1), (1, 2))):
        if len(ex.reference_position):
            ref = ex.reference_position
            a.plot(ref[:, i], ref[:, j], ':', color='0.5', label='operator path (leader ref)')
        a.plot(ex.leader_position[:, i], ex.leader_position[:, j], lw=1.0, label='leader tool')
        a.plot(ex.desired_position[:, i], ex.desired_position[:, j], '--', lw=1.0,
               label='follower reference')
        a.plot(ex.follower_position[:, i], ex.follower_position[:, j], lw=1.4,
               label='follower camera')
        a.set_xlabel(f'{"xyz"[i]} [m]')
        a.set_ylabel(f'{"xyz"[j]} [m]')
        a.axis('equal')
    ax[0].legend(fontsize=7)
    fig.tight_layout()
    p2 = out_dir / 'paths.png'
    fig.savefig(p2, dpi=90)
    plt.close(fig)
    paths.append(p2)
    return paths


def report(path: Path, *, plots: bool = True, quiet: bool = False) -> Metrics:
    """Compute (and print) the metrics of a bag, write plots and metrics.json beside it."""
    path = Path(path)
    if not path.exists():
        raise ReportError(f'no bag at {path}')
    ex = extract(path)
    m = compute_metrics(ex.series)
    out_dir = path if path.is_dir() else path.parent
    try:
        (out_dir / 'metrics.json').write_text(json.dumps(m._asdict(), indent=1) + '\n')
        if plots:
            plot(ex, out_dir, title=path.name)
    except OSError as exc:
        raise ReportError(f'cannot write the report into {out_dir}: {exc.strerror}') from exc
    if not quiet:
        for note in ex.warnings:
            print(f'note: {note}')
        if ex.skipped:
            print('skipped (rejected by the nodes too, or undecodable): '
                  + ', '.join(f'{t} {n}' for t, n in sorted(ex.skipped.items())))
        print(format_metrics(m, title=f'metrics of {path}'))
    return m
