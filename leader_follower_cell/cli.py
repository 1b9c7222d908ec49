"""`cell`: the cell's command line (launch-free runner, offline simulator, report, bench).

Subcommands are added as the capabilities land; `cell main` is the README's main job
and always runs the most complete job available.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path
import sys
import time

import numpy as np

from follower_controller.core.config import OUTPUTS


def _cmd_model(_args: argparse.Namespace) -> int:
    """Print the robot summary and one IK/FK round trip."""
    from cell.core.cell_config import load_cell_config
    from cell.core.robot import load_robot

    cell = load_cell_config()
    robot = load_robot(cell.follower)
    lim = robot.limits
    print(f'follower: {robot.model.name}, {robot.nq} joints, ee frame {robot.ee_frame!r}')
    print(f'{"joint":10s} {"lower deg":>10s} {"upper deg":>10s} {"vel deg/s":>10s} '
          f'{"effort N m":>10s}')
    for i, name in enumerate(robot.JOINT_NAMES):
        print(f'{name:10s} {math.degrees(lim.lower[i]):10.1f} {math.degrees(lim.upper[i]):10.1f}'
              f' {math.degrees(lim.velocity[i]):10.1f} {lim.effort[i]:10.1f}')
    print(f'capsules: {", ".join(f"{c.name} r={c.radius_m:.2f} m" for c in robot.capsules)}')
    q = np.radians([10.0, -80.0, 70.0, 20.0, 40.0, -30.0])
    T = robot.frame_pose(q, 'tool0')
    base_inv = np.linalg.inv(robot.base_pose)
    res = robot.inverse_kinematics(base_inv @ T)
    print(f'FK(q = {np.degrees(q).round(1).tolist()} deg): tool0 at '
          f'{T[:3, 3].round(4).tolist()} m (world)')
    print(f'IK: {len(res.solutions)} solutions (Delta = {res.deltas[0]:.3f}, '
          f'{res.deltas[1]:.3f})')
    for s in res.solutions:
        err = np.abs(robot.frame_pose(s, 'tool0') - T).max()
        tag = 'elbow-up  ' if robot.elbow_up(s) else 'elbow-down'
        lim_ok = 'in limits' if np.all((s >= lim.lower) & (s <= lim.upper)) else 'OUT of limits'
        print(f'  {np.degrees(s).round(2).tolist()} deg  {tag}  {lim_ok:13s} '
              f'|FK - T| = {err:.1e}')
    return 0


def _default_out(scenario: str, kind: str) -> Path:
    stamp = time.strftime('%Y%m%d-%H%M%S')
    name = Path(scenario).stem
    return Path('bags') / 'runs' / f'{stamp}-{kind}-{name}'


def _overrides(pairs: list[str]) -> dict[str, object]:
    """``--set FIELD=VALUE`` items as a dict (ValueError naming the bad item)."""
    out: dict[str, object] = {}
    for kv in pairs:
        key, eq, text = kv.partition('=')
        key = key.strip()
        if not eq or not key:
            raise ValueError(f'--set {kv!r}: expected FIELD=VALUE')
        try:
            out[key] = _yaml_value(text)
        except ValueError as exc:  # yaml.YAMLError is one
            reason = ' '.join(str(exc).split())
            raise ValueError(f'--set {key}: cannot parse {text!r} ({reason})') from None
    return out


def _cmd_simulate(args: argparse.Namespace) -> int:
    """Run a scenario offline (no DDS) into a bag, print metrics, write plots.

    A bad argument, scenario, override or output directory: one line naming it, exit 2.
    Ctrl-C stops the run with its bag closed, holding every tick computed (exit 130).
    """
    from leader_follower_cell.runner import check_output_dir
    from leader_follower_cell.simulate import simulate, SimulateConfigError

    out = Path(args.out) if args.out else _default_out(args.scenario, 'sim')
    try:
        overrides = _overrides(args.set or [])
        check_output_dir(out)
    except (ValueError, FileExistsError) as exc:
        print(f'cell simulate: {exc}', file=sys.stderr)
        return 2
    try:
        simulate(args.scenario, out=out, duration_s=args.duration,
                 overrides=overrides or None, plots=not args.no_plots, jobs=args.jobs,
                 output=args.output)
    except (SimulateConfigError, FileExistsError) as exc:
        print(f'cell simulate: {exc}', file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f'\ninterrupted; the bag holds the ticks run so far: {out}', file=sys.stderr)
        return 130
    return 0


def _cmd_report(args: argparse.Namespace) -> int:
    """Metrics table and plots of a recorded bag (one line and exit 1 if it cannot)."""
    from leader_follower_cell.report import report, ReportError

    try:
        report(Path(args.bag), plots=not args.no_plots)
    except ReportError as exc:
        print(f'cell report: {exc}', file=sys.stderr)
        return 1
    return 0


def _cmd_scenarios(_args: argparse.Namespace) -> int:
    """List the shipped scenarios."""
    from cell.core.scenario import list_scenarios, load_scenario

    for name in list_scenarios():
        sc = load_scenario(name)
        print(format_scenario_line(name, sc.duration_s, sc.description))
    return 0


def format_scenario_line(name: str, duration_s: float, description: str,
                         width: int = 99) -> str:
    """One scenario of `cell scenarios`: name, duration, the description wrapped at words."""
    import textwrap

    head = f'{name:30s} {duration_s:5.1f} s  '
    text = ' '.join(description.split()) or '(no description)'
    return textwrap.fill(text, width=width, initial_indent=head,
                         subsequent_indent=' ' * len(head), break_long_words=False,
                         break_on_hyphens=False)


def _cmd_warmup(_args: argparse.Namespace) -> int:
    """Compile or load every numba kernel (leader_follower_cell.warmup)."""
    from leader_follower_cell.warmup import warm

    print(f'cell warmup: kernels ready in {warm():.1f} s')
    return 0


def _cmd_stress(args: argparse.Namespace) -> int:
    """The seeded stress suite (leader_follower_cell.stress): exit code 1 if any seed fails."""
    from leader_follower_cell.stress import stress_cmd

    return stress_cmd(args)


def _yaml_value(text: str) -> object:
    """A --set value: YAML scalars, but only true/false are booleans (not on/off/yes/no)."""
    import yaml

    try:
        value = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ValueError(str(exc)) from None
    if isinstance(value, bool) and text.strip().lower() not in ('true', 'false'):
        return text
    return value


def _cmd_main(args: argparse.Namespace) -> int:
    """The README's main job: the scenario through the full ROS graph, recorded."""
    from leader_follower_cell.runner import run_cmd

    run_args = build_parser().parse_args(
        ['run', '--scenario', args.scenario, '--mode', args.mode]
        + (['--duration', repr(args.duration)] if args.duration else [])
        + (['--record', args.record] if args.record else [])
        + (['--domain-id', str(args.domain_id)] if args.domain_id is not None else [])
        + (['--no-plots'] if args.no_plots else []))
    return run_cmd(run_args)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of `cell`."""
    from leader_follower_cell.runner import seconds

    ap = argparse.ArgumentParser(prog='cell', description=__doc__)
    sub = ap.add_subparsers(dest='cmd', required=True)
    p = sub.add_parser('model', help='robot summary and an IK/FK round trip')
    p.set_defaults(func=_cmd_model)
    p = sub.add_parser('simulate', help='run a scenario offline (no DDS) into an MCAP bag')
    p.add_argument('--scenario', required=True, help='scenario name or YAML file')
    p.add_argument('--duration', type=seconds, default=None,
                   help='override duration [s] (finite, > 0)')
    p.add_argument('--out', default=None, help='bag directory (default bags/runs/...)')
    p.add_argument('--set', action='append', metavar='FIELD=VALUE',
                   help='controller override, e.g. --set gamma_mode=off')
    p.add_argument('--output', choices=OUTPUTS, default=None,
                   help='what drives the follower: effort (torques; the default unless the '
                        'scenario sets controller.output) or position '
                        "(setpoints every 4 ms to the robot's own position servo, as RSI or "
                        'a ros2_control forward position controller)')
    p.add_argument('--jobs', type=int, choices=(1, 2), default=None,
                   help='processes: 2 runs the camera, leader, monitor and bag beside the '
                        'controller and plant (default: 2 on two or more CPUs, for runs of '
                        '0.5 s or more)')
    p.add_argument('--no-plots', action='store_true')
    p.set_defaults(func=_cmd_simulate)
    p = sub.add_parser('report', help='metrics table and plots of a bag')
    p.add_argument('bag')
    p.add_argument('--no-plots', action='store_true')
    p.set_defaults(func=_cmd_report)
    p = sub.add_parser('scenarios', help='list the scenarios')
    p.set_defaults(func=_cmd_scenarios)
    p = sub.add_parser('stress', help='seeded stress suite: generated scenarios, judged on '
                                      'the meshes (exit 1 if a seed fails)')
    p.add_argument('--seeds', type=int, default=100, help='number of seeds (default 100)')
    p.add_argument('--first-seed', type=int, default=0, help='first seed (default 0)')
    p.add_argument('--seed', type=int, action='append', metavar='K',
                   help='run just this seed (repeatable; overrides --seeds)')
    p.add_argument('--duration', type=seconds, default=10.0,
                   help='simulated time per seed [s] (default 10)')
    p.add_argument('--jobs', type=int, default=None,
                   help='worker processes (default: the CPUs this process may use)')
    p.add_argument('--dask', default=None, metavar='ADDRESS',
                   help='run on the Dask scheduler at ADDRESS (its concurrent.futures '
                        'executor) instead of local processes')
    p.add_argument('--output', choices=OUTPUTS, default=None,
                   help='what drives the follower (as cell simulate --output; default effort)')
    p.add_argument('--out', default=None, metavar='DIR',
                   help='write stress.csv and stress.json into DIR')
    p.add_argument('--write-scenario', default=None, metavar='PATH',
                   help='write the generated scenario YAML (a file for one seed, else a '
                        'directory) for `cell simulate --scenario`, and run nothing')
    p.add_argument('--lookahead', action='store_true',
                   help='run the controller with its look-ahead over the predicted obstacle '
                        'motion (controller.lookahead; follower_controller/core/lookahead.py)')
    p.add_argument('--escape', action='store_true',
                   help='for each seed whose run cut a mesh, search offline for a follower path '
                        'that avoids it (leader_follower_cell/stress/escape.py): is it avoidable?')
    p.set_defaults(func=_cmd_stress)
    p = sub.add_parser('warmup', help='compile (or load) the numba kernels once')
    p.set_defaults(func=_cmd_warmup)
    from leader_follower_cell.runner import add_run_parser
    add_run_parser(sub)
    p = sub.add_parser('main', help="the README's main job: `cell run` of a scenario "
                                    '(lockstep, recorded, reported)')
    p.add_argument('--scenario', default='spheres_full_body_elbow_up',
                   help='scenario name or YAML file (default spheres_full_body_elbow_up)')
    p.add_argument('--duration', type=seconds, default=None,
                   help='run length [s] (sim time; finite, > 0)')
    p.add_argument('--record', default=None, metavar='DIR',
                   help='bag directory (default bags/runs/<stamp>-run-<scenario>)')
    p.add_argument('--mode', choices=('lockstep', 'realtime'), default='lockstep')
    p.add_argument('--domain-id', type=int, default=None,
                   help='DDS domain (default: $ROS_DOMAIN_ID when set, else a free one)')
    p.add_argument('--no-plots', action='store_true')
    p.set_defaults(func=_cmd_main)
    return ap


def main(argv: list[str] | None = None) -> int:
    """Entry point of the `cell` console script."""
    args = build_parser().parse_args(argv)
    return int(args.func(args) or 0)


if __name__ == '__main__':
    sys.exit(main())
