"""Every scenario in both outputs (effort, position), offline and optionally in the graph.

Run: .venv/bin/python bench/compare_outputs.py [--only NAME ...] [--duration S] [--graph]
         [--out DIR]

Prints one row per scenario and output: tracking error (RMS after the first second), projected
error in contact, min mesh clearance, collision episodes, recovery time, peak joint speed
(of the limit) and acceleration. The position output runs the thesis law on its reference
model and the robot's position servo (4 ms cycle, 8 ms pipeline, 10 Hz): what a KR16 on RSI
would do. With ``--graph`` each run is repeated through ``cell run`` (lockstep, the full ROS
graph) and the row also says the largest joint difference from the offline run and the
graph's collision episodes. Bags go to DIR/<scenario>-<output>[-graph] (default
out/compare_outputs).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
import shutil
import subprocess
import sys

import numpy as np

from cell.core.scenario import list_scenarios
from follower_controller.core.config import OUTPUTS
from leader_follower_cell.simulate import simulate

COLUMNS = (
    ('rms_position_error_after_1s_m', 'rms e mm', 1e3),
    ('rms_projected_error_in_contact_m', 'proj mm', 1e3),
    ('min_clearance_m', 'mesh clr mm', 1e3), ('collision_episodes', 'coll', 1),
    ('recovery_time_max_s', 'recov ms', 1e3), ('peak_joint_speed_ratio', 'spd', 1),
    ('peak_joint_accel_radps2', 'acc', 1),
)


def _trajectory(bag: Path) -> np.ndarray:
    """Follower joint positions by stamp (rosbags, not the package's reader)."""
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import get_typestore, Stores

    store = get_typestore(Stores.ROS2_JAZZY)
    rows = {}
    with Reader(bag) as reader:
        conns = [c for c in reader.connections if c.topic == '/follower/joint_states']
        for c, _, raw in reader.messages(connections=conns):
            m = store.deserialize_cdr(raw, c.msgtype)
            rows[m.header.stamp.sec * 10**9 + m.header.stamp.nanosec] = np.array(m.position)
    return np.array([rows[k] for k in sorted(rows)])


def _graph(name: str, output: str, out: Path, duration: float | None) -> dict:
    """`cell run` of the scenario (lockstep) into out; its metrics."""
    cmd = [sys.executable, '-m', 'leader_follower_cell.cli', 'run', '--scenario', name,
           '--output', output, '--record', str(out), '--no-plots']
    if duration is not None:
        cmd += ['--duration', str(duration)]
    res = subprocess.run(cmd, capture_output=True, text=True)
    if res.returncode != 0:
        raise RuntimeError(f'cell run {name} --output {output}: exit {res.returncode}\n'
                           f'{res.stdout[-2000:]}{res.stderr[-2000:]}')
    return json.loads((out / 'metrics.json').read_text())


def main() -> None:
    """Run and print."""
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument('--only', nargs='*', default=None)
    ap.add_argument('--duration', type=float, default=None)
    ap.add_argument('--graph', action='store_true', help='also run each through cell run')
    ap.add_argument('--out', default='out/compare_outputs')
    args = ap.parse_args()
    root = Path(args.out)
    head = f'{"scenario":<28} {"output":<9}' + ''.join(f'{h:>12}' for _, h, _ in COLUMNS)
    if args.graph:
        head += f'{"graph dq":>12}{"graph coll":>11}'
    print(head)
    print('-' * len(head))
    for name in args.only or list_scenarios():
        for output in OUTPUTS:
            out = root / f'{name}-{output}'
            shutil.rmtree(out, ignore_errors=True)
            res = simulate(name, out=out, duration_s=args.duration, plots=False, quiet=True,
                           output=output)
            m = res.metrics._asdict()
            row = f'{name:<28} {output:<9}' + ''.join(
                f'{m[k] * s:>12.1f}' if k != 'peak_joint_speed_ratio' else f'{m[k]:>12.2f}'
                for k, _, s in COLUMNS)
            if args.graph:
                gout = root / f'{name}-{output}-graph'
                shutil.rmtree(gout, ignore_errors=True)
                gm = _graph(name, output, gout, args.duration)
                dq = np.abs(_trajectory(gout) - _trajectory(out)).max()
                row += f'{dq:>12.1e}{gm["collision_episodes"]:>11d}'
            print(row, flush=True)


if __name__ == '__main__':
    main()
