"""Benchmark: what one rclpy publish costs the publisher, by number of matched readers.

Run: ``.venv/bin/python bench/bench_publish.py [--n 3000] [--readers 1 2 3] [--depth 1000]``
(printed, not asserted).

A publisher process sends a JointState as CDR bytes (``Publisher.publish(bytes)``, what the
cell's nodes do) every 0.5 ms to 1..N subscriber processes (raw callbacks, EventsExecutor),
reliable keep-last QoS, on a fresh DDS domain; it times each ``publish`` call (median, p99).
This per-reader cost is what makes the cell's graph CPU-bound on two cores: a lockstep tick
publishes ~10 messages to ~20 readers (the recorder reads every one).
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
import subprocess
import sys
import time

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))


def _child(role: str, n: int, depth: int, readers: int) -> None:
    """A subscriber (counts until n) or the publisher (prints its timings as JSON)."""
    import numpy as np
    import rclpy
    from rclpy.experimental import EventsExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState

    from cell import cdr

    rclpy.init()
    node = rclpy.create_node(f'bench_publish_{role}_{os.getpid()}')
    qos = QoSProfile(depth=depth, reliability=ReliabilityPolicy.RELIABLE)
    ex = EventsExecutor()
    ex.add_node(node)
    deadline = time.monotonic() + 60.0
    if role == 'sub':
        count = [0]

        def on_bytes(_raw: bytes) -> None:
            count[0] += 1

        node.create_subscription(JointState, 'bench_publish/x', on_bytes, qos, raw=True)
        while count[0] < n and time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.1)
    else:
        pub = node.create_publisher(JointState, 'bench_publish/x', qos)
        z = np.zeros(6)
        raw = cdr.JointStateCodec([f'joint_a{i}' for i in range(1, 7)]).encode(1, z, z, z)
        while pub.get_subscription_count() < readers and time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.05)
        time.sleep(1.0)  # let the readers finish matching
        ts = np.empty(n)
        for k in range(n):
            t0 = time.perf_counter_ns()
            pub.publish(raw)
            ts[k] = time.perf_counter_ns() - t0
            time.sleep(0.0005)
        ts = ts[n // 10:] / 1e3
        print(json.dumps({'p50': float(np.median(ts)), 'p99': float(np.percentile(ts, 99))}))
    ex.shutdown()
    node.destroy_node()
    rclpy.shutdown()


def main() -> None:
    """Run one publisher against 1..N readers per row and print the table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--n', type=int, default=3000)
    ap.add_argument('--readers', type=int, nargs='+', default=[1, 2, 3])
    ap.add_argument('--depth', type=int, default=1000)
    ap.add_argument('--role', choices=('pub', 'sub'), help=argparse.SUPPRESS)
    ap.add_argument('--count', type=int, default=1, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.role:
        _child(args.role, args.n, args.depth, args.count)
        return
    from domain_coordinator import domain_id

    from cell.procs import ros_env

    print(f'publish(bytes) of a JointState, reliable keep last {args.depth}, one every 0.5 ms')
    print(f'{"readers":>8s} {"median us":>10s} {"p99 us":>8s}')
    me = [sys.executable, os.path.abspath(__file__), '--n', str(args.n), '--depth',
          str(args.depth)]
    for readers in args.readers:
        with domain_id() as dom:
            env = ros_env(dom)
            subs = [subprocess.Popen(me + ['--role', 'sub'], env=env, cwd=REPO)
                    for _ in range(readers)]
            try:
                out = subprocess.run(me + ['--role', 'pub', '--count', str(readers)],
                                     env=env, cwd=REPO, capture_output=True, text=True,
                                     timeout=300)
            finally:
                for p in subs:
                    p.terminate()
                for p in subs:
                    p.wait(timeout=10)
        if out.returncode != 0:
            sys.exit(f'publisher failed:\n{out.stderr[-2000:]}')
        r = json.loads(out.stdout.strip().splitlines()[-1])
        print(f'{readers:8d} {r["p50"]:10.1f} {r["p99"]:8.1f}')


if __name__ == '__main__':
    main()
