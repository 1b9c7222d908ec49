"""Running `cell stress`'s seeds: one seed end to end, and the sweep on an executor."""

from __future__ import annotations

from concurrent.futures import as_completed, Executor
import contextlib
import os
from pathlib import Path
import tempfile
import time
import traceback
from typing import Any, Callable, Iterator, NamedTuple, Sequence

import numpy as np

from leader_follower_cell.stress.avoidability import classify
from leader_follower_cell.stress.generator import (generate_scenario, scenario_summary,
                                                   write_scenario)
from leader_follower_cell.stress.judgement import consumed_metrics, judge
from leader_follower_cell.stress.rules import (AvoidabilityRules, DivergenceRules, StressError,
                                               Verdict)


class SeedTask(NamedTuple):
    """What one worker runs.

    Attributes:
        seed: the generator's seed.
        duration_s: simulated time [s].
        avoidability: the rules of `classify`.
        divergence: the rules of `judge`.
        spec: a scenario dict to run instead of the generated one (None: generate).
        output: what drives the follower, 'effort' or 'position' (`simulate`'s output).
        lookahead: run the controller with its look-ahead (controller.lookahead).
    """

    seed: int
    duration_s: float
    avoidability: AvoidabilityRules = AvoidabilityRules()
    divergence: DivergenceRules = DivergenceRules()
    spec: dict[str, Any] | None = None
    output: str = 'effort'
    lookahead: bool = False


class SeedResult(NamedTuple):
    """One seed's outcome (plain data: it crosses process and machine boundaries).

    Attributes:
        seed: the seed.
        duration_s: simulated time [s].
        summary: what was generated (`scenario_summary`).
        avoidable: the classification (None if the scenario could not be classified).
        avoidability: its reasons (`Avoidability.reasons`).
        metrics: every metric of the run by name (CONSUMED ones None when absent).
        verdict: the judgement.
        error: the run's exception (its last traceback line), or ''.
        wall_s: wall time of the seed, generation to metrics [s].
        spec: the scenario dict that ran.
        output: what drove the follower ('effort' or 'position').
    """

    seed: int
    duration_s: float
    summary: dict[str, Any]
    avoidable: bool | None
    avoidability: tuple[str, ...]
    metrics: dict[str, Any]
    verdict: Verdict
    error: str
    wall_s: float
    spec: dict[str, Any]
    output: str = 'effort'


def _plain(v: Any) -> Any:
    """Metric values as plain Python numbers (numpy scalars do not survive JSON)."""
    if isinstance(v, (np.integer,)):
        return int(v)
    if isinstance(v, (np.floating,)):
        return float(v)
    return v


def run_seed(task: SeedTask) -> SeedResult:
    """Generate, classify, simulate and judge one seed; never raises for a failing run.

    The run is `leader_follower_cell.simulate.simulate` on the scenario's YAML (one process, no
    plots), its bag in a temporary directory removed afterwards.
    """
    t0 = time.monotonic()
    spec: dict[str, Any] = dict(task.spec) if task.spec is not None else {}
    summary: dict[str, Any] = {}
    avoidable: bool | None = None
    reasons: tuple[str, ...] = ()
    metrics: dict[str, Any] = {}
    error = ''
    try:
        if task.spec is None:
            spec = generate_scenario(task.seed, duration_s=task.duration_s)
        if task.lookahead:
            spec = with_lookahead(spec)
        summary = scenario_summary(spec)
        with tempfile.TemporaryDirectory(prefix=f'cell-stress-{task.seed}-') as tmp:
            from cell.core.scenario import load_scenario
            from leader_follower_cell.simulate import simulate

            path = write_scenario(spec, Path(tmp) / f'{spec["name"]}.yaml')
            verdict = classify(load_scenario(path), task.avoidability)
            avoidable, reasons = verdict.avoidable, verdict.reasons
            summary['follower_speed_mps'] = verdict.follower_speed_mps
            res = simulate(path, out=Path(tmp) / 'bag', duration_s=task.duration_s,
                           progress=False, report=True, plots=False, quiet=True, jobs=1,
                           output=task.output)
            if res.metrics is not None:
                metrics = {k: _plain(v) for k, v in res.metrics._asdict().items()}
    except Exception as exc:  # noqa: B902 (a failing seed is a result, not a crash)
        error = f'{type(exc).__name__}: {exc}'
        tb = traceback.format_exc(limit=-3)
        error += '\n' + tb
    metrics.update({k: _plain(v) for k, v in consumed_metrics(metrics).items()})
    verdict = judge(metrics, avoidable=avoidable, rules=task.divergence,
                    error=error.splitlines()[0] if error else '')
    return SeedResult(task.seed, task.duration_s, summary, avoidable, reasons, metrics,
                      verdict, error, time.monotonic() - t0, spec, task.output)


def with_lookahead(spec: dict[str, Any]) -> dict[str, Any]:
    """The scenario dict with the controller's look-ahead on (`cell stress --lookahead`)."""
    return {**spec, 'controller': {**spec.get('controller', {}), 'lookahead': True}}


# -- the sweep ------------------------------------------------------------------------------------

def usable_cpus() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # (not Linux)
        return os.cpu_count() or 1


@contextlib.contextmanager
def open_executor(*, jobs: int | None = None, dask: str | None = None) -> Iterator[Executor]:
    """The executor of a sweep (a context manager that shuts it down).

    A process pool of `jobs` workers (default: the CPUs this process may use), or with `dask`
    the executor of the Dask scheduler at that address
    (`distributed.Client(address).get_executor()`; its workers need this package installed).
    """
    if dask:
        try:
            from distributed import Client
        except ImportError as exc:
            raise StressError('--dask needs the `distributed` package (requirements.txt)'
                              ) from exc
        client = Client(dask)
        try:
            yield client.get_executor()
        finally:
            client.close()
        return
    from concurrent.futures import ProcessPoolExecutor
    import multiprocessing

    n = usable_cpus() if jobs is None else int(jobs)
    if n < 1:
        raise StressError(f'jobs must be >= 1, got {jobs!r}')
    # spawn: fresh workers (no forked copy of a parent's threads); each imports once
    with ProcessPoolExecutor(max_workers=n,
                             mp_context=multiprocessing.get_context('spawn')) as ex:
        try:
            yield ex
        except BaseException:
            ex.shutdown(wait=False, cancel_futures=True)  # (Ctrl-C: not the queued seeds)
            raise


def run_stress(tasks: Sequence[SeedTask], executor: Executor, *,
               on_result: Callable[[SeedResult], None] | None = None) -> list[SeedResult]:
    """Run the tasks on the executor (any concurrent.futures.Executor); results by seed."""
    futures = [executor.submit(run_seed, task) for task in tasks]
    out = []
    for fut in as_completed(futures):
        res = fut.result()
        out.append(res)
        if on_result is not None:
            on_result(res)
    return sorted(out, key=lambda r: r.seed)


def exit_code(results: Sequence[SeedResult]) -> int:
    """1 if any seed failed (collided while avoidable, diverged, raised), else 0."""
    return 1 if any(r.verdict.failed for r in results) else 0
