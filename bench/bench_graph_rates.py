"""Benchmark: the graph at robot rates -- CPU per tick per process, lockstep vs its floor.

Run: ``.venv/bin/python bench/bench_graph_rates.py [--duration 10] [--scenario NAME]
[--floor-ticks 3000] [--realtime 250 1000] [--realtime-duration 5] [--baseline CHECKOUT]
[--rounds 1]`` (printed, not asserted; issue 13).

One run prints, side by side:

- CPU time per tick of each process of the lockstep graph (``cell run`` in lockstep mode,
  recording on; :func:`leader_follower_cell.runner.run`, which starts the graph), and their
  total: each process's utime + stime from ``/proc/PID/stat``, sampled whenever the plant's
  diagnostics (4 Hz in ``cell run``, with its tick count) arrive; per window of >= 1 s (the
  first, start-up, window left out) Δcpu / Δticks, printed as the median over the windows
  and as the mean over the whole run;
- the messages per tick the recorder wrote (its own ``messages`` counter), the whole graph's
  message load as one number, and per topic (the bag's ``metadata.yaml`` counts over the
  run's ticks: which topics go out every tick, which at a lower rate);
- the lockstep rate (ticks per wall second over the same windows, and x real time at the
  plant's 1 kHz) next to the rate of ``bench/bench_lockstep_floor.py`` (two rclpy processes,
  no work), measured in the same run before and after the graph runs, and their ratio;
- with ``--realtime R...``: short realtime runs at those rates (recording on, normal priority):
  % late commands and state->command latency p50/p99, as ``bench/bench_realtime.py``
  reports them from the plant's summary, and the CPU per tick of the same processes.

``--baseline CHECKOUT`` runs the same measurement with another checkout's code (its
``.venv``; e.g. ``/work/main``) interleaved with this one, ``--rounds`` times, alternating
which goes first: a before/after comparison under the same machine load. Each graph run is
a child process (``--child``) so that each checkout's code is imported from its own tree.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
import shutil
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from typing import Any

REPO = Path(__file__).resolve().parents[1]
BENCH = Path(__file__).resolve().parent
CLK_TCK = os.sysconf('SC_CLK_TCK')
WINDOW_S = 1.0  # the shortest window [s]


# -- /proc ---------------------------------------------------------------------------------

def cpu_s(pid: int) -> float | None:
    """CPU time (utime + stime) of a process [s] (/proc/PID/stat), None once it is gone."""
    try:
        text = Path(f'/proc/{pid}/stat').read_text()
    except OSError:
        return None
    fields = text[text.rindex(')') + 2:].split()  # after "pid (comm) ": state is field 3
    return (int(fields[11]) + int(fields[12])) / CLK_TCK  # fields 14, 15 of proc(5)


def children_by_name(modules: dict[str, str]) -> dict[str, int]:
    """The node processes this process started: name -> pid (``python -m MODULE``)."""
    by_module = {m: n for n, m in modules.items()}
    me = os.getpid()
    out = {}
    for d in Path('/proc').iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / 'stat').read_text()
            if int(stat[stat.rindex(')') + 2:].split()[1]) != me:
                continue
            argv = (d / 'cmdline').read_bytes().split(b'\0')
        except (OSError, ValueError):
            continue
        for i, a in enumerate(argv[:-1]):
            if a == b'-m' and argv[i + 1].decode() in by_module:
                out[by_module[argv[i + 1].decode()]] = int(d.name)
    return out


# -- the graph, measured (child process) ---------------------------------------------------

class _Monitor:
    """Reads the diagnostics of a run's domain; at each plant diagnostics, samples the CPU."""

    def __init__(self, domain: int, modules: dict[str, str]) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        import rclpy
        from rclpy.context import Context
        from rclpy.experimental import EventsExecutor
        from rclpy.signals import SignalHandlerOptions

        from cell import topics
        from cell.qos import qos_for

        self._modules = modules
        self.samples: list[tuple[float, int, int | None, dict[str, float]]] = []
        self._recorder_messages: int | None = None
        self._context = Context()
        rclpy.init(context=self._context, domain_id=domain,
                   signal_handler_options=SignalHandlerOptions.NO)
        self._node = rclpy.create_node('bench_graph_rates', context=self._context)
        self._node.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, self._on_diag,
                                       qos_for(topics.DIAGNOSTICS))
        self._executor = EventsExecutor(context=self._context)
        self._executor.add_node(self._node)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        while not self._stop.is_set():
            self._executor.spin_once(timeout_sec=0.05)

    def _on_diag(self, msg: Any) -> None:
        for st in msg.status:
            node = st.name.split(':')[0].strip()
            values = {kv.key: kv.value for kv in st.values}
            if node == 'cell_record' and 'messages' in values:
                self._recorder_messages = int(values['messages'])
            if node != 'plant_sim' or 'ticks' not in values:
                continue
            pids = children_by_name(self._modules)
            cpu = {n: c for n, p in pids.items() if (c := cpu_s(p)) is not None}
            self.samples.append((time.monotonic(), int(values['ticks']),
                                 self._recorder_messages, cpu))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)
        self._executor.shutdown()
        self._node.destroy_node()
        self._context.try_shutdown()


def _windows(samples: list, names: list[str]) -> dict[str, Any]:
    """Per-process CPU per tick [ms] over windows of >= 1 s, rate [ticks/s], messages per tick."""
    live = [s for s in samples if s[1] > 0]
    live = [s for s in live if all(n in s[3] for n in names)]
    if len(live) < 3:
        return {'error': f'only {len(live)} diagnostics samples while running'}
    live = live[1:]  # the first window holds the start-up
    spaced = [live[0]]  # windows of >= 1 s (the CPU counters tick at 1 / CLK_TCK)
    for s in live[1:]:
        if s[0] - spaced[-1][0] >= WINDOW_S:
            spaced.append(s)
    per: dict[str, list[float]] = {n: [] for n in names + ['total']}
    rates, msgs = [], []
    for a, b in zip(spaced, spaced[1:]):
        dk = b[1] - a[1]
        if dk <= 0:
            continue
        tot = 0.0
        for n in names:
            d = b[3][n] - a[3][n]
            per[n].append(1e3 * d / dk)
            tot += d
        per['total'].append(1e3 * tot / dk)
        rates.append(dk / (b[0] - a[0]))
        if a[2] is not None and b[2] is not None:
            msgs.append((b[2] - a[2]) / dk)
    a, b = live[0], live[-1]
    dk = b[1] - a[1]
    mean = {n: 1e3 * (b[3][n] - a[3][n]) / dk for n in names}
    mean['total'] = sum(mean.values())
    return {'cpu_ms_median': {n: statistics.median(v) for n, v in per.items() if v},
            'cpu_ms_max': {n: max(v) for n, v in per.items() if v},
            'cpu_ms_mean': mean, 'windows': len(rates), 'ticks': dk,
            'rate_median': statistics.median(rates) if rates else float('nan'),
            'rate_mean': dk / (b[0] - a[0]),
            'msgs_per_tick': statistics.median(msgs) if msgs else None}


def measure_graph(scenario: str, mode: str, duration_s: float,
                  rate_hz: float | None = None) -> dict[str, Any]:
    """One ``cell run`` (recording on), measured by :class:`_Monitor`."""
    from domain_coordinator import domain_id

    from leader_follower_cell.runner import MODULES, run

    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    bag = Path(tempfile.mkdtemp(prefix='bench-graph-rates-')) / 'run'
    try:
        with domain_id() as dom:
            mon = _Monitor(int(dom), MODULES)
            try:
                code, s = run(scenario, mode=mode, duration_s=duration_s, rate_hz=rate_hz,
                              record=bag, domain_id=int(dom), report=False, plots=False,
                              quiet=True)
            finally:
                mon.close()
        per_topic = _topic_counts(bag)
    finally:
        shutil.rmtree(bag.parent, ignore_errors=True)
    names = [n for n in MODULES if n in (mon.samples[-1][3] if mon.samples else {})]
    out = {'exit': code, 'summary': {k: s.get(k) for k in ('real_time_factor', 'wall_s',
                                                           'recorder_lost', 'plant')},
           'processes': names, **_windows(mon.samples, names)}
    ticks = (s.get('plant') or {}).get('steps') if isinstance(s.get('plant'), dict) else None
    ticks = int(ticks) + 1 if ticks else int(round(duration_s * (rate_hz or 1000.0))) + 1
    out['topic_msgs_per_tick'] = {t: n / ticks for t, n in sorted(per_topic.items())}
    return out


def _topic_counts(bag: Path) -> dict[str, int]:
    """Messages per topic in a bag (its metadata.yaml); {} when it has none."""
    import yaml

    try:
        info = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    except (OSError, KeyError, TypeError, yaml.YAMLError):
        return {}
    return {t['topic_metadata']['name']: int(t['message_count'])
            for t in info.get('topics_with_message_count', [])}


def child(args: argparse.Namespace) -> None:
    """Measure with this interpreter's checkout; one JSON line on stdout."""
    res: dict[str, Any] = {'commit': _commit(Path.cwd())}
    res['lockstep'] = measure_graph(args.scenario, 'lockstep', args.duration)
    res['realtime'] = {}
    for rate in args.realtime:
        res['realtime'][str(rate)] = measure_graph(args.scenario, 'realtime',
                                                   args.realtime_duration, rate)
    print(json.dumps(res))


# -- the parent: variants side by side ----------------------------------------------------

def _commit(repo: Path) -> str:
    try:
        head = subprocess.run(['git', '-C', str(repo), 'rev-parse', '--short', 'HEAD'],
                              capture_output=True, text=True, check=True).stdout.strip()
        dirty = subprocess.run(['git', '-C', str(repo), 'status', '--porcelain',
                                '--untracked-files=no'], capture_output=True, text=True,
                               check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return '?'
    return head + ('+dirty' if dirty else '')


def _run_child(checkout: Path, python: str, args: argparse.Namespace) -> dict[str, Any]:
    cmd = [python, str(Path(__file__).resolve()), '--child', '--scenario', args.scenario,
           '--duration', str(args.duration), '--realtime-duration',
           str(args.realtime_duration), '--realtime', *[str(r) for r in args.realtime]]
    env = {k: v for k, v in os.environ.items() if k not in ('PYTHONPATH', 'VIRTUAL_ENV')}
    env['PYTHONPATH'] = str(checkout)  # that checkout's code, whatever this file's tree
    out = subprocess.run(cmd, cwd=checkout, env=env, capture_output=True, text=True,
                         timeout=600 + 40 * (args.duration + args.realtime_duration
                                             * len(args.realtime)))
    lines = [ln for ln in out.stdout.splitlines() if ln.startswith('{')]
    if out.returncode != 0 or not lines:
        raise RuntimeError(f'graph run in {checkout} failed (exit {out.returncode}):\n'
                           f'{out.stderr[-3000:]}')
    return json.loads(lines[-1])


def _floor(ticks: int) -> float:
    sys.path.insert(0, str(BENCH))
    import bench_lockstep_floor

    return bench_lockstep_floor.measure(ticks)['rate']


def _fmt(x: Any, spec: str = '.3f') -> str:
    return '-' if x is None or x != x else format(x, spec)


def report(variants: list[tuple[str, list[dict]]], floors: list[float],
           args: argparse.Namespace, load: tuple[list[float], list[float]]) -> str:
    """The side-by-side table (one column per variant and round)."""
    cols = [(f'{label} r{i + 1}' if len(runs) > 1 else label, run)
            for label, runs in variants for i, run in enumerate(runs)]
    w = max(22, *(len(c[0]) + 2 for c in cols))
    lines = [f'scenario {args.scenario}; lockstep {args.duration:g} s sim, recording on; '
             f'load average {", ".join(f"{x:.2f}" for x in load[0])} at the start, '
             f'{", ".join(f"{x:.2f}" for x in load[1])} at the end ({os.cpu_count()} CPUs)']
    lines.append(f'{"":24s}' + ''.join(f'{c[0]:>{w}s}' for c in cols))
    lines.append(f'{"commit":24s}' + ''.join(f'{c[1]["commit"]:>{w}s}' for c in cols))

    def block(title: str, key: str) -> None:
        lines.append(title)
        names = []
        for _, r in cols:
            for n in r[key].get('processes', []):
                if n not in names:
                    names.append(n)
        for n in names + ['total']:
            cells = []
            for _, r in cols:
                m = r[key]
                med = m.get('cpu_ms_median', {}).get(n)
                mean = m.get('cpu_ms_mean', {}).get(n)
                cells.append(f'{_fmt(med)} ({_fmt(mean)})')
            lines.append(f'  {n:22s}' + ''.join(f'{c:>{w}s}' for c in cells))
        lines.append(f'  {"messages / tick":22s}' + ''.join(
            f'{_fmt(r[key].get("msgs_per_tick"), ".2f"):>{w}s}' for _, r in cols))
        topics = sorted({t for _, r in cols for t in r[key].get('topic_msgs_per_tick', {})})
        for t in topics:   # (from the bag: every topic's messages over the run's ticks)
            lines.append(f'  {t.lstrip("/")[-22:]:22s}' + ''.join(
                f'{_fmt(r[key].get("topic_msgs_per_tick", {}).get(t), ".3f"):>{w}s}'
                for _, r in cols))
        lines.append(f'  {"windows (>= 1 s)":22s}' + ''.join(
            f'{r[key].get("windows", 0):>{w}d}' for _, r in cols))
        for _, r in cols:
            if 'error' in r[key] or r[key].get('exit'):
                lines.append(f'  ! {r["commit"]}: exit {r[key].get("exit")} '
                             f'{r[key].get("error", "")}')

    block('lockstep: CPU per tick [ms], median over >= 1-s windows (mean over the run)',
          'lockstep')
    floor = statistics.median(floors) if floors else float('nan')
    lines.append(f'  {"rate ticks/s (x RT)":22s}' + ''.join(
        f'{_fmt(r["lockstep"].get("rate_median"), ".0f")} '
        f'({_fmt(r["lockstep"].get("rate_median", float("nan")) / 1000, ".2f")}x)'
        .rjust(w) for _, r in cols))
    lines.append(f'  {"floor ticks/s":22s}' + f'{_fmt(floor, ".0f")}'.rjust(w) * len(cols)
                 + f'   (bench_lockstep_floor, {len(floors)} runs: '
                 f'{", ".join(f"{f:.0f}" for f in floors)})')
    lines.append(f'  {"graph / floor":22s}' + ''.join(
        f'{_fmt(r["lockstep"].get("rate_median", float("nan")) / floor * 100, ".1f")} %'
        .rjust(w) for _, r in cols))
    for rate in args.realtime:
        key = str(rate)
        lines.append('')
        lines.append(f'realtime {rate:g} Hz, {args.realtime_duration:g} s, recording on, '
                     'normal priority')
        sys.path.insert(0, str(BENCH))
        from bench_realtime import _row  # the plant summary's late / latency, as it reads it

        rows = [_row('realtime', rate, {**r['realtime'][key]['summary'],
                                        'duration_s': args.realtime_duration})
                for _, r in cols]
        lines.append(f'  {"late %":22s}' + ''.join(
            f'{_fmt(x["late_pct"], ".2f")} ({x["late"]})'.rjust(w) for x in rows))
        lines.append(f'  {"state->cmd p50 / p99 ms":22s}' + ''.join(
            f'{_fmt(x["p50"])} / {_fmt(x["p99"])}'.rjust(w) for x in rows))
        lines.append(f'  {"recorder lost":22s}' + ''.join(
            f'{str(x["lost"]):>{w}s}' for x in rows))
        lines.append(f'  {"CPU total ms / tick":22s}' + ''.join(
            f'{_fmt(r["realtime"][key].get("cpu_ms_median", {}).get("total"))}'.rjust(w)
            for _, r in cols))
    return '\n'.join(lines)


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark and print the table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--scenario', default='spheres_full_body_elbow_up')
    ap.add_argument('--duration', type=float, default=10.0, help='lockstep sim time [s]')
    ap.add_argument('--floor-ticks', type=int, default=3000)
    ap.add_argument('--realtime', type=float, nargs='*', default=[], metavar='HZ',
                    help='realtime runs at these rates (default none)')
    ap.add_argument('--realtime-duration', type=float, default=5.0)
    ap.add_argument('--baseline', type=Path, help='another checkout, run side by side')
    ap.add_argument('--rounds', type=int, default=1)
    ap.add_argument('--child', action='store_true', help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        child(args)
        return 0
    variants: list[tuple[str, Path, str]] = [('this', REPO, sys.executable)]
    if args.baseline is not None:
        base = args.baseline.resolve()
        py = base / '.venv' / 'bin' / 'python'
        if not py.exists():
            sys.exit(f'--baseline {base}: no {py}')
        variants.append(('baseline', base, str(py)))
    results: dict[str, list[dict]] = {label: [] for label, _, _ in variants}
    load0 = list(os.getloadavg())
    floors = [_floor(args.floor_ticks)]
    for rnd in range(args.rounds):
        order = variants if rnd % 2 == 0 else variants[::-1]
        for label, checkout, py in order:
            t0 = time.monotonic()
            results[label].append(_run_child(checkout, py, args))
            print(f'{label} round {rnd + 1}: {time.monotonic() - t0:.0f} s', file=sys.stderr,
                  flush=True)
        floors.append(_floor(args.floor_ticks))
    print(report([(label, results[label]) for label, _, _ in variants], floors, args,
                 (load0, list(os.getloadavg()))))
    return 0


if __name__ == '__main__':
    sys.exit(main())
