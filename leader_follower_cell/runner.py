"""`cell run`: the launch-free runner of the graph.

Runner (``cell run --scenario NAME|FILE [--mode lockstep|realtime] [--duration S]
[--record DIR] [--domain-id N] [--rate-hz HZ] [--rt-priority P] [--timeout S] [--no-plots]
[--summary-json FILE]``; also ``python -m leader_follower_cell.runner ...`` with the same flags):

1. resolves the scenario exactly as ``cell simulate`` does (:mod:`leader_follower_cell.assembly`:
   configs from ``config/*.yaml`` + scenario overrides, initial configurations of both arms) and
   writes one ROS params file per node with every resolved setting
   (``<bag>/logs/params/<node>.yaml``, passed after ``config/<x>.yaml``, so it wins: rcl lets a
   params file beat ``-p``);
2. takes the DDS domain from ``--domain-id``, else from ``ROS_DOMAIN_ID`` when set, else
   reserves a free one (``domain_coordinator``), and says which in its first line
   (:func:`choose_domain`; a given one must hold no cell node: two graphs on one domain
   would answer each other's ticks); every child
   gets ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` (:func:`cell.procs.ros_env`); the bag
   directory must be creatable and writable (checked first, one line if not);
3. starts ``cell_record`` (``python -m cell.record_node``) into the bag directory, then
   ``leader_teleop``, ``obstacle_camera``, ``follower_controller`` and ``plant_sim``
   (``python -m <module> --ros-args --params-file ...``), each in its own session with its log
   in ``<bag>/logs/<node>.log``;
4. waits (an rclpy node of its own, always with timeouts) until every node is on the graph,
   every node has its input subscriptions, and the recorder has subscribed to every contract
   topic that has a publisher, and every node reports (diagnostics,
   :func:`cell.lockstep.endpoint_counts`) each of its publishers and subscriptions matched with
   every peer the runner's graph view shows; then sets the plant's ``start`` parameter through
   the parameter service (``AsyncParameterClient``);
5. waits for the plant to exit (it stops itself after ``duration_s``), printing a progress line
   every second (sim time, ticks, the smallest ground-truth clearance so far: the plant's
   diagnostics), while watching the others:
   if a node dies, the plant is told to brake the arm to a stop (its ``stop`` parameter) and
   the runner waits for it to exit (at most ``STOP_WAIT_S``), then everything is stopped
   (SIGINT, SIGKILL after a grace period, by PID; the recorder last, so the stop is in the bag)
   and the dead node's log tail is printed (exit code 1);
6. stops the leader, camera and controller, waits until the recorder's message count stops
   growing (its diagnostics), stops the recorder last, prints the run summary (wall time,
   real-time factor, the plant's late commands and latency, the recorder's losses), then the
   metrics table, writes the plots into the bag directory (``leader_follower_cell.report.report``)
   and prints where the bag, the report (``metrics.json``), the plots and the logs are.

The run's parts, one concept per module: the process plan (which nodes, their modules, config
files and resolved parameters: :mod:`leader_follower_cell.run_plan`), the readiness checks
before the plant starts (:mod:`leader_follower_cell.readiness`), the runner's own node
(:mod:`leader_follower_cell.run_watcher`) and what it prints
(:mod:`leader_follower_cell.run_text`); this module is the run itself and its command line,
and still exports every name those modules hold that it exported before.

The node side of its protocol lives in the foundation, so the node packages need not import
this module: the common parameters in :mod:`cell.node_params`, the ticks by stamp and the start
gate in :mod:`cell.lockstep`, the main loop, signals and exit codes in :mod:`cell.node_runtime`.
"""

from __future__ import annotations

import argparse
import json
import math
import os
from pathlib import Path
import shutil
import signal
import sys
import tempfile
import time
from typing import Any

from cell.node_params import MODES
from cell.node_runtime import EXIT_BAD_PARAMETER, EXIT_ERROR, EXIT_OK
from follower_controller.core.config import OUTPUTS
# (the readiness checks and RT_NODES are not used here: re-exported, names this module had)
from leader_follower_cell.readiness import (expected_subscriptions, graph_missing,  # noqa: F401
                                            keep_diagnostics, recorded_topics)
from leader_follower_cell.run_plan import (_node_env, CONFIG_FILES, MODULES,  # noqa: F401
                                           node_parameters, NODES, RECORDER,
                                           recorder_parameters, RT_NODES, write_params_file)
from leader_follower_cell.run_text import (format_outputs, format_progress, format_summary,
                                           log_tail, recorder_lost)
from leader_follower_cell.run_watcher import RunWatcher

PROGRESS_PERIOD_S = 1.0
# how long a node has to exit on SIGINT at the end of a run before it is killed [s]
STOP_GRACE_S = 15.0
# ROS 2's domain ids (rmw: 0-232; above 101 collides with ephemeral ports on Linux)
MAX_DOMAIN_ID = 232
STOP_WAIT_S = 30.0
# How long a given --domain-id is watched for another graph's nodes before the run starts
# (the ROS graph of a participant already there showed up after 0-0.7 s here); one found
# later, while the graph gets ready, also stops the run before the plant starts.
DOMAIN_CHECK_S = 2.5


def default_record_dir(scenario: str) -> Path:
    """``bags/runs/<stamp>-run-<scenario>``."""
    return Path('bags') / 'runs' / f'{time.strftime("%Y%m%d-%H%M%S")}-run-{Path(scenario).stem}'


def check_output_dir(out: Path) -> None:
    """Fail early, in one line, unless the bag directory ``out`` can be created and written.

    Raises:
        FileExistsError: ``out`` exists and is not an empty directory.
        ValueError: it cannot be created or written (the reason and the directory named).
    """
    out = Path(out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise FileExistsError(f'{out} exists and is not empty')
    parent = out.absolute()
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        raise ValueError(f'cannot create {out}: {parent} is not a directory')
    try:
        os.rmdir(tempfile.mkdtemp(prefix='.cell-probe-', dir=parent))
    except OSError as exc:
        raise ValueError(f'cannot write {out}: {exc.strerror} in {parent}') from None


def choose_domain(domain_id: int | None, environ: Any) -> tuple[int | None, str]:
    """(domain, where it comes from): --domain-id, else ROS_DOMAIN_ID, else None (reserve).

    Raises:
        ValueError: a domain id outside 0-232, or ROS_DOMAIN_ID not an integer (named).
    """
    if domain_id is not None:
        if not 0 <= int(domain_id) <= MAX_DOMAIN_ID:
            raise ValueError(f'--domain-id must be in 0-{MAX_DOMAIN_ID}, got {domain_id}')
        return int(domain_id), '--domain-id'
    text = str(environ.get('ROS_DOMAIN_ID', '')).strip()
    if not text:
        return None, 'free, reserved by domain_coordinator'
    try:
        value = int(text)
    except ValueError:
        raise ValueError(f'ROS_DOMAIN_ID must be an integer domain id, got {text!r}') from None
    if not 0 <= value <= MAX_DOMAIN_ID:
        raise ValueError(f'ROS_DOMAIN_ID must be in 0-{MAX_DOMAIN_ID}, got {value}')
    return value, 'ROS_DOMAIN_ID'


def run(scenario: str, *, mode: str = 'lockstep', duration_s: float | None = None,
        record: Path | None = None, domain_id: int | None = None, rate_hz: float | None = None,
        plots: bool = True, report: bool = True, timeout_s: float | None = None,
        quiet: bool = False, rt_priority: int = 0,
        output: str | None = None) -> tuple[int, dict[str, Any]]:
    """Run the graph for a scenario (module docstring); (exit code, run summary).

    ``rt_priority`` (1-99; 0: off; realtime mode only): the plant and the controller run
    SCHED_FIFO at that priority (`_realtime_priority`, as ros2_control's loop does), the
    other nodes at normal priority.
    """
    if not 0 <= int(rt_priority) <= 99:
        raise ValueError(f'rt_priority must be 0 (off) or 1-99, got {rt_priority}')
    import contextlib

    from cell import procs
    from cell.core.scenario import load_scenario

    sc = load_scenario(scenario)
    duration = sc.duration_s if duration_s is None else float(duration_s)
    out = Path(record) if record is not None else default_record_dir(scenario)
    check_output_dir(out)
    scratch = Path(tempfile.mkdtemp(prefix='cell-run-'))
    summary_file = scratch / 'plant_summary.json'
    params = node_parameters(scenario, mode=mode, duration_s=duration, rate_hz=rate_hz,
                             summary_path=summary_file, output=output)
    output = params['follower_controller']['output']
    say = (lambda *a: None) if quiet else (lambda *a: print(*a, flush=True))
    if timeout_s is None:
        timeout_s = 120.0 + 20.0 * duration
    domain_id, domain_source = choose_domain(domain_id, os.environ)
    reservation = contextlib.nullcontext(domain_id) if domain_id is not None else None
    if reservation is None:
        import domain_coordinator
        reservation = domain_coordinator.domain_id()
    summary: dict[str, Any] = {'bag': str(out), 'mode': mode, 'scenario': sc.name,
                               'duration_s': duration}
    did = reservation.__enter__()
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env = procs.ros_env(int(did))
    started: list[Any] = []
    watcher: RunWatcher | None = None
    code = EXIT_OK
    try:
        say(f'cell run: {sc.name}, {mode}, {duration:g} s, domain {did} ({domain_source}), '
            f'bag {out}')
        watcher = RunWatcher(int(did))
        if domain_id is not None:  # (a reserved domain is free by construction)
            watcher.check_alone(DOMAIN_CHECK_S)
        rec = _start_recorder(out, scratch, env, mode, rt_priority, started)
        by_name = _start_nodes(out, params, env, mode, rt_priority, started, say)
        _wait_until_ready(watcher, started, mode, output, say)
        watcher.start_plant()
        plant = by_name['plant_sim']
        wall = _watch_the_run(watcher, started, plant, duration, timeout_s, say)
        summary['wall_s'] = wall
        summary['real_time_factor'] = duration / wall if wall > 0 else math.nan
        code = _end_the_run(watcher, by_name, rec, out, summary, say)
    except _Dead as dead:
        for p in dead.procs:
            print(log_tail(p), file=sys.stderr)
        print(f'cell run: {", ".join(p.name for p in dead.procs)} died; stopping the graph',
              file=sys.stderr)
        code = EXIT_ERROR
    except (RuntimeError, OSError) as exc:
        print(f'cell run: {exc}', file=sys.stderr)
        code = EXIT_ERROR
    except KeyboardInterrupt:
        print('cell run: interrupted; stopping the graph', file=sys.stderr)
        code = 130
    finally:
        _stop_the_graph(watcher, started, reservation, out, scratch)
    code = _report_the_run(out, summary_file, summary, code, duration, sc=sc, report=report,
                           plots=plots, quiet=quiet, say=say)
    return code, summary


def _start_recorder(out: Path, scratch: Path, env: dict[str, str], mode: str, rt_priority: int,
                    started: list[Any]) -> Any:
    """Start ``cell_record`` into ``out`` (added to ``started``); wait until it created it."""
    from cell import procs

    args = ['--ros-args']
    for key, value in recorder_parameters(out, mode).items():  # (as the launch plan's)
        args += ['-p', f'{key}:={str(value).lower() if isinstance(value, bool) else value}']
    rec = procs.start(RECORDER, MODULES[RECORDER], args,
                      env=_node_env(env, RECORDER, mode, rt_priority), log_dir=scratch)
    started.append(rec)
    deadline = time.monotonic() + 30.0
    while not out.exists():
        if not rec.alive() or time.monotonic() > deadline:
            raise RuntimeError(f'the recorder did not create {out}\n{log_tail(rec)}')
        time.sleep(0.05)
    return rec


def _start_nodes(out: Path, params: dict[str, dict[str, Any]], env: dict[str, str], mode: str,
                 rt_priority: int, started: list[Any], say: Any) -> dict[str, Any]:
    """Start every node with its params files (added to ``started``); node name -> process."""
    from cell import procs
    from cell.core.cell_config import config_dir

    logs = out / 'logs'
    for name in NODES:
        pfile = write_params_file(logs / 'params' / f'{name}.yaml', name, params[name])
        args = ['--ros-args', '--params-file', str(config_dir() / CONFIG_FILES[name]),
                '--params-file', str(pfile)]
        started.append(procs.start(name, MODULES[name], args,
                                   env=_node_env(env, name, mode, rt_priority),
                                   log_dir=logs))
    say('started ' + ', '.join(f'{p.name} (pid {p.pid})' for p in started))
    return {p.name: p for p in started}


def _wait_until_ready(watcher: RunWatcher, started: list[Any], mode: str, output: str,
                      say: Any) -> None:
    """Wait until the graph is ready for the plant to start (`RunWatcher.missing`).

    Raises:
        _Dead: a process died meanwhile.
        RuntimeError: not ready after 90 s (what is missing named).
    """
    t_ready = time.monotonic()
    while True:
        dead = [p for p in started if not p.alive()]
        if dead:
            raise _Dead(dead)
        missing = watcher.missing(mode, output)
        if not missing:
            break
        if time.monotonic() - t_ready > 90.0:
            raise RuntimeError(f'graph not ready after 90 s, missing: {missing}')
        watcher.spin(0.1)
    say(f'graph ready in {time.monotonic() - t_ready:.1f} s; starting the plant')


def _watch_the_run(watcher: RunWatcher, started: list[Any], plant: Any, duration: float,
                   timeout_s: float, say: Any) -> float:
    """Wait for the plant to exit, printing progress; the run's wall time [s].

    A node that dies mid-run has the plant brake the arm first (`_brake_to_stop`).

    Raises:
        _Dead: another process died (also while the plant ended).
        RuntimeError: the run did not end within ``timeout_s``.
    """
    t0 = time.monotonic()
    next_progress = t0 + PROGRESS_PERIOD_S
    while plant.alive():
        if time.monotonic() >= next_progress:
            next_progress += PROGRESS_PERIOD_S
            say(format_progress(watcher.diagnostics.get('plant_sim', {}), duration,
                                time.monotonic() - t0))
        dead = [p for p in started if p is not plant and not p.alive()]
        if dead:
            _brake_to_stop(watcher, plant, dead)
            raise _Dead(dead)
        if time.monotonic() - t0 > timeout_s:
            raise RuntimeError(f'the run did not end within {timeout_s:.0f} s')
        watcher.spin(0.1)
    dead = [p for p in started if p is not plant and not p.alive()]
    if dead:  # died while the plant ended: in lockstep it braked the arm itself (a fault)
        print(f'cell run: {", ".join(p.name for p in dead)} died; plant_sim stopped the '
              f'arm itself (exit {plant.popen.returncode})', file=sys.stderr, flush=True)
        raise _Dead(dead)
    return time.monotonic() - t0


def _end_the_run(watcher: RunWatcher, by_name: dict[str, Any], rec: Any, out: Path,
                 summary: dict[str, Any], say: Any) -> int:
    """The plant has exited: stop the other nodes, drain and stop the recorder; the exit code.

    Adds the plant's exit code, the recorder's losses and the viewer's tf to ``summary``.
    """
    from cell import procs

    code = EXIT_OK
    plant = by_name['plant_sim']
    plant_code = plant.popen.returncode
    summary['plant_exit'] = plant_code
    if plant_code != 0:
        say(log_tail(plant))
        code = EXIT_ERROR
    others = [by_name[n] for n in NODES if n != 'plant_sim']
    # SIGINT, then SIGKILL after the grace (an error): 5 s was too short on a loaded
    # machine, where a node's rclpy shutdown took longer and a complete run ended rc 1
    codes = procs.stop(others, grace_s=STOP_GRACE_S)
    for p in others:
        if codes[p.name] not in (0, -signal.SIGINT):
            say(log_tail(p))
            code = EXIT_ERROR
    # let the recorder drain: its message count stops growing
    n0 = len(watcher.recorder_counts)
    end = time.monotonic() + 10.0
    while time.monotonic() < end:
        watcher.spin(0.1)
        c = watcher.recorder_counts[n0:]
        if len(c) >= 2 and c[-1] == c[-2]:
            break
    procs.stop([rec], grace_s=15.0)
    lost = recorder_lost(rec.tail(20))
    summary['recorder_lost'] = lost
    from cell.bag import BagError
    from cell.viewer_bag import add_viewer_topics  # tf where DDS had none (no tf2_msgs)
    try:
        summary['tf_added'] = add_viewer_topics(out)
    except BagError as exc:
        say(f'cell run: no tf added to the bag: {exc}')
    return code


def _stop_the_graph(watcher: RunWatcher | None, started: list[Any], reservation: Any,
                    out: Path, scratch: Path) -> None:
    """Whatever happened: stop what still runs (the recorder last), copy the scratch logs."""
    from cell import procs

    if watcher is not None:
        watcher.close()
    live = [p for p in started if p.alive()]
    procs.stop([p for p in live if p.name != RECORDER], grace_s=5.0)
    procs.stop([p for p in live if p.name == RECORDER], grace_s=15.0)  # the recorder last
    reservation.__exit__(None, None, None)
    if out.exists():
        (out / 'logs').mkdir(exist_ok=True)
        for f in scratch.iterdir():
            shutil.copy(f, out / 'logs' / f.name)
    shutil.rmtree(scratch, ignore_errors=True)


def _report_the_run(out: Path, summary_file: Path, summary: dict[str, Any], code: int,
                    duration: float, *, sc: Any, report: bool, plots: bool, quiet: bool,
                    say: Any) -> int:
    """Print the plant's final counts, the summary and the metrics; the run's exit code."""
    plant_summary = {}
    if (out / 'logs' / summary_file.name).exists():
        plant_summary = json.loads((out / 'logs' / summary_file.name).read_text())
    summary['plant'] = plant_summary
    summary['exit'] = code
    if plant_summary:  # the last progress line: the plant's own final counts
        say(format_progress(plant_summary, duration, summary.get('wall_s', math.nan))
            + ' (end)')
    if 'plant_exit' in summary:  # the run happened (maybe with a fault): summary and metrics
        say(format_summary(summary))
        if report:
            from leader_follower_cell.report import report as do_report, ReportError
            try:
                m = do_report(out, plots=plots, quiet=quiet, scenario=str(sc.path))
                summary['metrics'] = m if isinstance(m, dict) else m._asdict()
            except ReportError as exc:
                print(f'cell run: no report: {exc}', file=sys.stderr)
                code = code or EXIT_ERROR
    if out.exists():
        say(format_outputs(out))
    return code


def _brake_to_stop(watcher: RunWatcher, plant: Any, dead: list[Any]) -> None:
    """A node died mid-run: have the plant brake the arm to a stop, wait until it exits.

    A real cell's robot brakes to rest when its controller, camera or leader goes; ending
    the graph at once would leave the arm moving in the last state of the bag. The plant's
    ``stop`` parameter starts that stop (:class:`plant_sim.plant_node.PlantNode`); the
    recorder, stopped last, keeps it in the bag.
    """
    names = ', '.join(p.name for p in dead)
    print(f'cell run: {names} died; braking the arm to a stop before ending the graph',
          file=sys.stderr, flush=True)
    try:
        watcher.set_plant_parameter('stop', True, timeout_s=5.0)
    except RuntimeError as exc:
        print(f'cell run: could not ask plant_sim to stop: {exc}', file=sys.stderr)
        return
    end = time.monotonic() + STOP_WAIT_S
    while plant.alive() and time.monotonic() < end:
        watcher.spin(0.1)
    if plant.alive():
        print(f'cell run: plant_sim did not stop within {STOP_WAIT_S:g} s', file=sys.stderr)
    else:
        print(f'cell run: plant_sim stopped the arm (exit {plant.popen.returncode})',
              file=sys.stderr, flush=True)


class _Dead(Exception):
    def __init__(self, procs: list[Any]) -> None:
        super().__init__(', '.join(p.name for p in procs))
        self.procs = procs


def seconds(text: str) -> float:
    """An argparse type: a finite time > 0 [s] (nan, inf, 0 and negatives are refused)."""
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value > 0.0):
        raise argparse.ArgumentTypeError(f'must be a finite time > 0 s, got {text!r}')
    return value


def add_run_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Add the ``run`` subcommand to the ``cell`` CLI's subparsers."""
    p = subparsers.add_parser('run', help='start the ROS graph of a scenario (launch-free), '
                              'record it, print the metrics')
    p.add_argument('--scenario', required=True, help='scenario name or YAML file')
    p.add_argument('--mode', choices=MODES, default='lockstep')
    p.add_argument('--duration', type=seconds, default=None,
                   help='run length [s] (sim time; finite, > 0)')
    p.add_argument('--record', default=None, metavar='DIR',
                   help='bag directory (default bags/runs/<stamp>-run-<scenario>)')
    p.add_argument('--domain-id', type=int, default=None,
                   help='DDS domain (default: $ROS_DOMAIN_ID when set, else a free one '
                        'reserved with domain_coordinator; the startup line says which)')
    p.add_argument('--rate-hz', type=float, default=None,
                   help='realtime tick rate [Hz], a divisor of the plant rate (default: the '
                   'plant rate, 1 kHz)')
    p.add_argument('--rt-priority', type=int, default=0, metavar='P',
                   help='realtime mode: run the plant and the controller SCHED_FIFO at '
                   'priority P (1-99; needs CAP_SYS_NICE or an rtprio limit, else they say '
                   'so and run at normal priority); default 0: normal priority. 50 makes '
                   '250 Hz on time on two cores; at 1 kHz, where the loop alone fills them, '
                   'it starves the other nodes')
    p.add_argument('--output', choices=OUTPUTS, default=None,
                   help='what drives the follower: effort (torques) or position (setpoints '
                        "every 4 ms to the robot's own position servo); default the "
                        "scenario's (effort)")
    p.add_argument('--timeout', type=float, default=None, help='wall-clock limit [s]')
    p.add_argument('--no-plots', action='store_true')
    p.add_argument('--summary-json', default=None, metavar='FILE',
                   help='also write the run summary (and metrics) as JSON')
    p.set_defaults(func=run_cmd)
    return p


def run_cmd(args: argparse.Namespace) -> int:
    """``cell run``: the exit code (0 ok, 1 a node failed, 2 bad arguments)."""
    try:
        code, summary = run(args.scenario, mode=args.mode, duration_s=args.duration,
                            record=Path(args.record) if args.record else None,
                            domain_id=args.domain_id, rate_hz=args.rate_hz,
                            plots=not args.no_plots, timeout_s=args.timeout,
                            rt_priority=args.rt_priority, output=args.output)
    except (ValueError, FileExistsError) as exc:
        print(f'cell run: {exc}', file=sys.stderr)
        return EXIT_BAD_PARAMETER
    if getattr(args, 'summary_json', None):
        Path(args.summary_json).write_text(json.dumps(summary, indent=1, default=str) + '\n')
    return code


def main(argv: list[str] | None = None) -> int:
    """``python -m leader_follower_cell.runner ...`` (the same flags as ``cell run``)."""
    ap = argparse.ArgumentParser(prog='cell')
    add_run_parser(ap.add_subparsers(dest='cmd', required=True))
    args = ap.parse_args(['run', *(sys.argv[1:] if argv is None else argv)])
    return int(args.func(args))


if __name__ == '__main__':
    sys.exit(main())
