"""Benchmark: leader_replay's timing (the numbers the test suite no longer asserts).

Run: ``.venv/bin/python bench/bench_replay.py [--duration-ms 1500]`` (printed, not asserted).

Writes a leader bag (1 kHz joint states, 250 Hz poses, a 100 ms gap), replays it with
``leader_replay --clock`` (niced -10 where permitted) to a subscriber in this process on a
fresh DDS domain, and prints the inter-message timing error (t_i - t_{i-1}) - (bag_i -
bag_{i-1}) and the drift, as received (DDS reception times here) and as sent (DDS source
timestamps, taken at publish time in the replay process). The target was p99 < 2 ms; on a
machine shared with a CPU-bound job reception stalls of 10-25 ms happen, which is why the
test suite asserts order and completeness only.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
import sys
import tempfile

import numpy as np

REPO = Path(__file__).resolve().parents[1]
for extra in (REPO, REPO / 'test'):
    if str(extra) not in sys.path:
        sys.path.insert(0, str(extra))


def timing_errors(events: list[tuple[int, str, int]], got: list[tuple[str, int, int, int]],
                  column: int) -> dict[str, float]:
    """Inter-message timing error: (t_i - t_{i-1}) - (bag_i - bag_{i-1}) [ms]."""
    bag_time = {(topic, i): t for t, topic, i in events}
    pairs = sorted((bag_time[(g[0], g[1])], g[column]) for g in got)
    bag = np.array([p[0] for p in pairs], dtype=np.int64)
    wall = np.array([p[1] for p in pairs], dtype=np.int64)
    inter = np.abs(np.diff(wall) - np.diff(bag)) / 1e6
    drift = (wall - wall[0]) - (bag - bag[0])
    drift = np.abs(drift - np.median(drift)) / 1e6
    return {'inter_p50_ms': float(np.percentile(inter, 50)),
            'inter_p99_ms': float(np.percentile(inter, 99)),
            'inter_max_ms': float(inter.max()),
            'abs_p99_ms': float(np.percentile(drift, 99)), 'abs_max_ms': float(drift.max())}


def main() -> None:
    """Replay once and print the timing as JSON."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--duration-ms', type=float, default=1500.0)
    args = ap.parse_args()
    from test_replay import replay_leader_bag

    with tempfile.TemporaryDirectory() as tmp:
        events, sink, done, _code, _out = replay_leader_bag(
            Path(tmp), duration_ms=args.duration_ms, timeout_s=60.0)
    if not done:
        print(f'incomplete: {len(sink.got)} of {len(events)} messages received')
    print(json.dumps({'messages': len(events), 'received': timing_errors(events, sink.got, 3),
                      'sent': timing_errors(events, sink.got, 2)}, indent=1))


if __name__ == '__main__':
    main()
