"""Run metrics (DESIGN.md section 5), computed from time series a bag holds.

Pure: the report (`cell/report.py`) extracts the series from a bag with rosbags and calls
`compute_metrics`. The sync error here is ground truth: the follower tool pose from its
recorded joint states through forward kinematics, against the leader's recorded tool pose
composed with the synchronization offset — not what the controller believed.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np


class RunSeries(NamedTuple):
    """Time series of one run, on the follower-state time base where noted.

    t_s (N,), sync_error_m (N, 3) follower tool minus desired [m], orientation_error_rad
    (N,), torque_nm (N, 6) commanded, effort_limit_nm (6,), clearance_t_s (K,),
    min_clearance_m (K,), collision (K,) bool, ctrl_t_s (C,), projected_error_m (C,),
    active_contacts (C,), solve_time_s (C,), latency_s (L,) state -> command,
    missed_cycles int, det_j (C,).
    """

    t_s: np.ndarray
    sync_error_m: np.ndarray
    orientation_error_rad: np.ndarray
    torque_nm: np.ndarray
    effort_limit_nm: np.ndarray
    clearance_t_s: np.ndarray
    min_clearance_m: np.ndarray
    collision: np.ndarray
    ctrl_t_s: np.ndarray
    projected_error_m: np.ndarray
    active_contacts: np.ndarray
    solve_time_s: np.ndarray
    latency_s: np.ndarray
    missed_cycles: int
    det_j: np.ndarray


class Metrics(NamedTuple):
    """The metrics table of a run (units in the names)."""

    duration_s: float
    min_clearance_m: float
    collision_steps: int
    collision_episodes: int
    rms_position_error_m: float
    max_position_error_m: float
    rms_position_error_after_1s_m: float
    rms_orientation_error_rad: float
    max_orientation_error_rad: float
    contact_fraction: float
    rms_projected_error_in_contact_m: float
    recovery_time_max_s: float
    torque_saturation_fraction: float
    solve_time_p50_s: float
    solve_time_p99_s: float
    latency_p50_s: float
    latency_p99_s: float
    latency_max_s: float
    missed_cycles: int
    nan_count: int


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x)))) if len(x) else float('nan')


def _pct(x: np.ndarray, p: float) -> float:
    return float(np.percentile(x, p)) if len(x) else float('nan')


def episodes(mask: np.ndarray) -> list[tuple[int, int]]:
    """(start, end) index pairs of the runs of True in a boolean array (end exclusive)."""
    m = np.concatenate([[False], np.asarray(mask, bool), [False]])
    d = np.diff(m.astype(np.int8))
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)))


def recovery_times(t_s: np.ndarray, err_m: np.ndarray, contact_t_s: np.ndarray,
                   contact: np.ndarray, *, threshold_m: float = 0.005) -> list[float]:
    """Time from the end of each contact episode until |error| < threshold [s].

    An episode that never recovers before the run ends counts as (run end - episode end).
    """
    out = []
    for _s, e in episodes(contact):
        t_end = contact_t_s[min(e, len(contact_t_s) - 1)]
        after = t_s >= t_end
        if not np.any(after):
            continue
        ok = np.flatnonzero(after & (err_m < threshold_m))
        out.append(float((t_s[ok[0]] if len(ok) else t_s[-1]) - t_end))
    return out


def compute_metrics(s: RunSeries) -> Metrics:
    """Compute the metrics table from the series of a run."""
    e = np.linalg.norm(s.sync_error_m, axis=1) if len(s.sync_error_m) else np.zeros(0)
    t0 = s.t_s[0] if len(s.t_s) else 0.0
    late = s.t_s >= t0 + 1.0
    contact = s.active_contacts > 0
    proj_c = s.projected_error_m[contact]
    rec = recovery_times(s.t_s, e, s.ctrl_t_s, contact)
    sat = np.abs(s.torque_nm) >= (s.effort_limit_nm - 1e-9)
    nan_count = int(sum(np.count_nonzero(~np.isfinite(a)) for a in
                        (s.sync_error_m, s.orientation_error_rad, s.torque_nm)))
    return Metrics(
        duration_s=float(s.t_s[-1] - t0) if len(s.t_s) else 0.0,
        min_clearance_m=float(np.min(s.min_clearance_m)) if len(s.min_clearance_m)
        else float('nan'),
        collision_steps=int(np.count_nonzero(s.collision)),
        collision_episodes=len(episodes(s.collision)),
        rms_position_error_m=_rms(e),
        max_position_error_m=float(np.max(e)) if len(e) else float('nan'),
        rms_position_error_after_1s_m=_rms(e[late]),
        rms_orientation_error_rad=_rms(s.orientation_error_rad),
        max_orientation_error_rad=float(np.max(s.orientation_error_rad))
        if len(s.orientation_error_rad) else float('nan'),
        contact_fraction=float(np.mean(contact)) if len(contact) else 0.0,
        rms_projected_error_in_contact_m=_rms(proj_c),
        recovery_time_max_s=max(rec) if rec else 0.0,
        torque_saturation_fraction=float(np.mean(np.any(sat, axis=1))) if len(sat) else 0.0,
        solve_time_p50_s=_pct(s.solve_time_s, 50),
        solve_time_p99_s=_pct(s.solve_time_s, 99),
        latency_p50_s=_pct(s.latency_s, 50),
        latency_p99_s=_pct(s.latency_s, 99),
        latency_max_s=float(np.max(s.latency_s)) if len(s.latency_s) else float('nan'),
        missed_cycles=int(s.missed_cycles),
        nan_count=nan_count,
    )


_UNITS = {'_m': ('mm', 1e3), '_rad': ('mrad', 1e3), '_s': ('ms', 1e3)}


def format_metrics(m: Metrics, title: str = '') -> str:
    """A human-readable table (lengths in mm, angles in mrad, times in ms)."""
    lines = [title] if title else []
    for name, value in m._asdict().items():
        unit, scale = '', 1.0
        for suffix, (u, k) in _UNITS.items():
            if name.endswith(suffix) and name != 'duration_s':
                unit, scale = u, k
                name = name[: -len(suffix)]
                break
        if name == 'duration_s':
            name, unit = 'duration', 's'
        if isinstance(value, int):
            text = f'{value:d}'
        else:
            text = f'{value * scale:.3f}'
        lines.append(f'  {name:36s} {text:>12s} {unit}')
    return '\n'.join(lines)
