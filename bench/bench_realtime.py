"""Benchmark of the ROS graph: realtime loop timing at 250/500/1000 Hz, lockstep speed.

Run: ``.venv/bin/python bench/bench_realtime.py [--duration 30] [--rates 250 500 1000]
[--scenario NAME] [--lockstep-duration 5] [--rt-priorities 0 50]`` (printed, not asserted).

Each row is one ``cell run`` (:func:`leader_follower_cell.runner.run`: the five processes, recorder
included, on a fresh DDS domain). Realtime rows: the plant ticks on a steady timer at the rate (the
plant integrates at 1 kHz, ``substeps`` per tick; the leader publishes every ``1000 / rate``-th of
its 1 kHz steps); reported from the plant's end-of-run summary:

- ``late``: commands for state k not received before step k+1 is due (the plant then holds the
  previous command), and their share of the ticks;
- ``unanswered``: states for which no command ever arrived (the controller's subscription keeps
  only the newest state, so a controller that falls behind skips states);
- state->command latency (publication of state k to reception of its command) p50/p99/max;
- ``lost``: messages the recorder lost (its own count: DDS message-lost events).

The lockstep row gives the real-time factor (simulated / wall time, from the plant's start to
its last tick).
"""

from __future__ import annotations

import argparse
import math
import os
from pathlib import Path
import shutil
import sys
import tempfile
import time
from typing import Any

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))


def _row(mode: str, rate: float, s: dict[str, Any]) -> dict[str, Any]:
    p = s.get('plant', {})
    ticks = int(p.get('ticks', 0))
    lat = p.get('latency_ms', {})
    answered = int(p.get('latency_samples', 0))
    return {'mode': mode, 'rate_hz': rate, 'duration_s': s.get('duration_s', math.nan),
            'ticks': ticks, 'late': int(p.get('late_commands', 0)),
            'late_pct': 100.0 * int(p.get('late_commands', 0)) / ticks if ticks else math.nan,
            'unanswered': max(ticks + 1 - answered, 0) if ticks else 0,
            'p50': lat.get('p50', math.nan), 'p99': lat.get('p99', math.nan),
            'max': lat.get('max', math.nan), 'lost': s.get('recorder_lost'),
            'rtf': p.get('real_time_factor', math.nan), 'exit': s.get('exit', '?')}


def _table(rows: list[dict[str, Any]]) -> str:
    head = (f'{"mode":9s} {"rate Hz":>7s} {"dur s":>6s} {"ticks":>6s} {"late":>6s} '
            f'{"late %":>7s} {"unansw.":>7s} {"lat p50":>8s} {"p99":>7s} {"max":>7s} '
            f'{"lost":>5s} {"RTF":>6s}')
    lines = [head, '-' * len(head)]
    for r in rows:
        lines.append(
            f'{r["mode"]:9s} {r["rate_hz"]:7.0f} {r["duration_s"]:6.1f} {r["ticks"]:6d} '
            f'{r["late"]:6d} {r["late_pct"]:7.2f} {r["unanswered"]:7d} {r["p50"]:8.3f} '
            f'{r["p99"]:7.3f} {r["max"]:7.3f} {str(r["lost"]):>5s} {r["rtf"]:6.2f}'
            + ('' if r['exit'] == 0 else f'  (exit {r["exit"]})'))
    lines.append('latency in ms (state published -> its command received, at the plant)')
    return '\n'.join(lines)


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark and print the table."""
    from leader_follower_cell.runner import run

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--duration', type=float, default=30.0, help='realtime run length [s]')
    ap.add_argument('--rates', type=float, nargs='+', default=[250.0, 500.0, 1000.0])
    ap.add_argument('--scenario', default='spheres_full_body_elbow_up')
    ap.add_argument('--lockstep-duration', type=float, default=5.0,
                    help='lockstep run length [s] (0: skip)')
    ap.add_argument('--rt-priorities', type=int, nargs='+', default=[0, 50], metavar='P',
                    help='realtime rows for each: plant and controller SCHED_FIFO at P '
                    '(0: normal priority); default both side by side')
    ap.add_argument('--keep', action='store_true', help='keep the bags (printed)')
    args = ap.parse_args(argv)
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    root = Path(tempfile.mkdtemp(prefix='bench-realtime-'))
    rows = []
    try:
        for rate in args.rates:
            for prio in args.rt_priorities:
                mode = 'realtime' if not prio else f'rt fifo{prio}'
                t0 = time.monotonic()
                code, s = run(args.scenario, mode='realtime', duration_s=args.duration,
                              rate_hz=rate, record=root / f'realtime-{rate:g}-{prio}',
                              report=False, plots=False, quiet=True, rt_priority=prio)
                s['exit'] = code
                rows.append(_row(mode, rate, s))
                print(f'{mode} {rate:g} Hz: exit {code}, {time.monotonic() - t0:.0f} s',
                      file=sys.stderr, flush=True)
        if args.lockstep_duration > 0:
            code, s = run(args.scenario, mode='lockstep', duration_s=args.lockstep_duration,
                          record=root / 'lockstep', report=False, plots=False, quiet=True)
            s['exit'] = code
            rows.append(_row('lockstep', 1000.0, s))
        print(f'scenario {args.scenario}; load average at the end '
              f'{", ".join(f"{x:.2f}" for x in os.getloadavg())}')
        print(_table(rows))
    finally:
        if args.keep:
            print(f'bags in {root}')
        else:
            shutil.rmtree(root, ignore_errors=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
