"""Benchmark: one full model update (FK, J, J̇q̇, M, h) from Python, median and p99.

Run: .venv/bin/python bench/bench_model.py [--n 20000]
Prints, side by side in one run, Pinocchio's computeAllTerms alone (the reference) and
our RobotModel.kinematics() (computeAllTerms + frames + J + classical J̇q̇ + copies).
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import pinocchio as pin

from cell.core.cell_config import load_cell_config
from cell.core.robot import load_robot


def _time(fn, args_list) -> np.ndarray:
    out = np.empty(len(args_list))
    for i, a in enumerate(args_list):
        t0 = time.perf_counter_ns()
        fn(*a)
        out[i] = time.perf_counter_ns() - t0
    return out / 1e3


def main() -> None:
    """Print the benchmark table."""
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument('--n', type=int, default=20000)
    n = ap.parse_args().n
    robot = load_robot(load_cell_config().follower)
    rng = np.random.default_rng(0)
    qs = rng.uniform(robot.limits.lower, robot.limits.upper, (n, 6))
    vs = rng.uniform(-1, 1, (n, 6))
    args = list(zip(qs, vs))
    m, d = robot.model, robot.data
    rows = []
    for _ in range(2):  # warm-up pass, then measured pass (interleaved per round)
        rows = [
            ('pin.computeAllTerms alone', _time(lambda q, v: pin.computeAllTerms(m, d, q, v),
                                                args)),
            ('RobotModel.kinematics (FK,J,J̇q̇,M,h,g)', _time(robot.kinematics, args)),
            ('RobotModel.segments (5 capsules)', _time(lambda q, v: robot.segments(), args)),
        ]
    print(f'{"what":44s} {"median us":>10s} {"p99 us":>10s}')
    for name, t in rows:
        print(f'{name:44s} {np.median(t):10.2f} {np.percentile(t, 99):10.2f}')


if __name__ == '__main__':
    main()
