"""Benchmark: per-call cost of the leader's operator paths, median and p99.

Run: .venv/bin/python bench/bench_paths.py [--n 5000]
Rows: `state(t)` of every path kind as the scenarios configure them (config/scenarios/),
with an orientation wobble, and the twist teleop at 1 kHz (a tool-frame command every
20 ms, and timed out), and one teleop command. The leader and the leader_teleop node call
`state` once per 1 ms tick.
"""

from __future__ import annotations

import argparse

import numpy as np

from bench_plant import timed  # (this directory is on sys.path when run as a script)
from leader_sim.core.paths import paths_from_config

WOBBLE = [{'axis': [0, 1, 1], 'amplitude_rad': 0.2, 'period_s': 5.0}]
PATHS = {
    'hold': {'type': 'hold'},
    'figure_eight': {'type': 'figure_eight', 'centre_xyz_m': [0.88, 0.0, 1.15],
                     'amplitude_m': [0.1, 0.05], 'period_s': 10.0},
    'line (through the floor)': {'type': 'line', 'start_xyz_m': [0.9, 0.1, 1.2],
                                 'end_xyz_m': [0.9, 0.1, -0.1], 'travel_s': 4.0,
                                 'mode': 'back_and_forth'},
    'corner': {'type': 'corner', 'start_xyz_m': [0.88, 0.0, 1.05],
               'corner_xyz_m': [0.6, 0.85, 1.05]},
    'smooth_random': {'type': 'smooth_random', 'centre_xyz_m': [1.0, 0.0, 1.05],
                      'half_extent_m': [0.2, 0.35, 0.3], 'components': 3, 'seed': 7},
    'sweep': {'type': 'sweep', 'pivot_xyz_m': [0.0, 0.0, 1.075],
              'start_xyz_m': [0.95, 0.0, 1.1], 'radial_amplitude_m': 0.15},
    'figure_eight + wobble': {'type': 'figure_eight', 'wobble': WOBBLE},
}


def main() -> None:
    """Print the benchmark table."""
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument('--n', type=int, default=5000)
    n = ap.parse_args().n
    rows = []
    for name, spec in PATHS.items():
        path = paths_from_config(spec)
        rows.append((f'{name}: state(t)', timed(lambda k: path.state(0.5 + k * 1e-3), n)))
    tel = paths_from_config({'type': 'teleop'})

    def teleop(k: int) -> object:
        t = 1e-3 * (k + 1)
        if k % 20 == 0:
            tel.command(t, [0.3, 0.1, -0.2], [0.2, 0.5, 0.1], 'tool')
        return tel.state(t)

    rows.append(('teleop: state(t), tool-frame command every 20 ms', timed(teleop, n)))
    idle = paths_from_config({'type': 'teleop'})
    rows.append(('teleop: state(t), timed out', timed(lambda k: idle.state(1e-3 * (k + 1)), n)))
    rows.append(('teleop: command', timed(
        lambda k: tel.command(100.0, [0.3, 0.1, -0.2], [0.2, 0.5, 0.1], 'tool'), n)))
    print(f'{"what":52s} {"median us":>10s} {"p99 us":>10s}')
    for name, t in rows:
        print(f'{name:52s} {np.median(t):10.1f} {np.percentile(t, 99):10.1f}')


if __name__ == '__main__':
    main()
