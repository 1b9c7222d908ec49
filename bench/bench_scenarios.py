"""Run every scenario offline at full length and print one metrics table (for the notes).

Run: .venv/bin/python bench/bench_scenarios.py [--only NAME ...] [--out DIR] [--duration S]
         [--jobs 1 2]
Also runs swinging_box with gamma_mode off (for the gamma ratio) and reports the
real-time factor of each run, once per ``--jobs`` value (`leader_follower_cell.simulate`: 1 = one
process, 2 = the recording stage in a second one; default both, one after the other per scenario,
so machine load hits both alike); the metrics are the last run's. Bags and plots go to
DIR/<scenario> (default out/scenarios).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
import shutil

from cell.core.scenario import list_scenarios
from leader_follower_cell.simulate import simulate

COLUMNS = (
    ('min_clearance_m', 'min clr mm', 1e3), ('collision_steps', 'coll', 1),
    ('rms_position_error_after_1s_m', 'rms e mm', 1e3), ('max_position_error_m', 'max e mm', 1e3),
    ('rms_orientation_error_rad', 'rms o mrad', 1e3), ('contact_fraction', 'contact', 1),
    ('rms_projected_error_in_contact_m', 'proj mm', 1e3),
    ('recovery_time_max_s', 'recov s', 1), ('torque_saturation_fraction', 'sat', 1),
    ('solve_time_p50_s', 'solve50 us', 1e6), ('solve_time_p99_s', 'solve99 us', 1e6),
)


def main() -> None:
    """Run and print."""
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument('--only', nargs='*', default=None)
    ap.add_argument('--out', default='out/scenarios')
    ap.add_argument('--duration', type=float, default=None)
    ap.add_argument('--jobs', type=int, nargs='+', choices=(1, 2), default=[1, 2])
    args = ap.parse_args()
    runs = [(n, None) for n in (args.only or list_scenarios())]
    if args.only is None or 'swinging_box' in args.only:
        runs.append(('swinging_box', {'gamma_mode': 'off'}))
    rows = []
    for name, over in runs:
        tag = name + ('' if not over else '+' + ','.join(f'{k}={v}' for k, v in over.items()))
        out = Path(args.out) / tag
        factors = {}
        for jobs in args.jobs:
            shutil.rmtree(out, ignore_errors=True)
            res = simulate(name, out=out, duration_s=args.duration, overrides=over,
                           quiet=True, progress=False, jobs=jobs)
            factors[jobs] = (res.steps - 1) * 1e-3 / res.wall_s
        m = res.metrics._asdict()
        for jobs, f in factors.items():
            m[f'realtime_factor_jobs{jobs}'] = f
        rows.append((tag, m))
        print(f'{tag}: done (' + ', '.join(f'{f:.2f}x real time with {j} job(s)'
                                           for j, f in factors.items()) + ')', flush=True)
    head = f'{"scenario":40s}' + ''.join(f'{h:>11s}' for _, h, _ in COLUMNS) + ''.join(
        f'{f"rt x j{j}":>9s}' for j in args.jobs)
    print(head)
    for tag, m in rows:
        cells = ''.join(f'{m[k] * s:11.3f}' if isinstance(m[k], float) else f'{m[k]:11d}'
                        for k, _, s in COLUMNS)
        print(f'{tag:40s}{cells}' + ''.join(f'{m[f"realtime_factor_jobs{j}"]:9.2f}'
                                            for j in args.jobs))
    Path(args.out).mkdir(parents=True, exist_ok=True)
    (Path(args.out) / 'summary.json').write_text(json.dumps(dict(rows), indent=1))


if __name__ == '__main__':
    main()
