"""`cell stress`, the command (leader_follower_cell/cli.py declares its options)."""

from __future__ import annotations

from pathlib import Path
import sys
import time
from typing import Any

from leader_follower_cell.stress.generator import generate_scenario, write_scenario
from leader_follower_cell.stress.rules import AvoidabilityRules, DivergenceRules, StressError
from leader_follower_cell.stress.sweep import (exit_code, open_executor, run_stress, SeedResult,
                                               SeedTask, usable_cpus, with_lookahead)
from leader_follower_cell.stress.table import (format_distribution, format_failures, format_table,
                                               write_outputs)


def seeds_of(args: Any) -> list[int]:
    """The seeds a command line asks for: --seed K (repeatable), else --first-seed + --seeds."""
    if args.seed:
        if min(args.seed) < 0:
            raise StressError(f'--seed must be >= 0, got {min(args.seed)}')
        return sorted(set(int(s) for s in args.seed))
    if args.seeds < 1 or args.first_seed < 0:
        raise StressError(f'--seeds must be >= 1 and --first-seed >= 0, got {args.seeds} '
                          f'and {args.first_seed}')
    return list(range(args.first_seed, args.first_seed + args.seeds))


def print_escapes(results: list[SeedResult]) -> None:
    """`--escape`: for each seed whose run cut a mesh, whether any follower path avoids it.

    Unavoidable seeds are searched too: how often the screen's 'unavoidable' is one in fact.
    """
    from leader_follower_cell.stress.escape import search_spec

    for r in results:
        clear = r.metrics.get('min_clearance_m')
        if r.spec and clear is not None and clear < 0.0:
            kind = 'avoidable' if r.avoidable else 'unavoidable by the rule'
            print(f'seed {r.seed} ({kind}, run {1e3 * clear:.1f} mm) escape search: '
                  f'{search_spec(r.spec).describe()}', flush=True)


def stress_cmd(args: Any) -> int:
    """`cell stress` (leader_follower_cell/cli.py declares the options)."""
    seeds = seeds_of(args)
    duration = float(args.duration)
    if args.write_scenario:
        target = Path(args.write_scenario)
        for s in seeds:
            spec = generate_scenario(s, duration_s=duration)
            if getattr(args, 'lookahead', False):
                spec = with_lookahead(spec)
            path = target if len(seeds) == 1 and target.suffix in ('.yaml', '.yml') else \
                target / f'stress_seed_{s}.yaml'
            write_scenario(spec, path)
            print(f'seed {s}: wrote {path}; replay: cell simulate --scenario {path}')
        return 0
    avoid, div = AvoidabilityRules(), DivergenceRules()
    output = getattr(args, 'output', None) or 'effort'
    lookahead = bool(getattr(args, 'lookahead', False))
    tasks = [SeedTask(s, duration, avoid, div, output=output, lookahead=lookahead)
             for s in seeds]
    where = f'Dask scheduler {args.dask}' if args.dask else \
        f'{args.jobs or usable_cpus()} process(es)'
    print(f'cell stress: {len(seeds)} seed(s) x {duration:g} s on {where}, {output} output'
          + (', look-ahead on' if lookahead else ''))
    print(avoid.describe())
    print(div.describe())
    done = [0]

    def progress(r: SeedResult) -> None:
        done[0] += 1
        tag = 'FAIL' if r.verdict.failed else 'ok'
        print(f'  [{done[0]}/{len(seeds)}] seed {r.seed}: {tag} ({r.wall_s:.1f} s)',
              file=sys.stderr, flush=True)

    wall0 = time.monotonic()
    try:
        with open_executor(jobs=args.jobs, dask=args.dask) as ex:
            results = run_stress(tasks, ex, on_result=progress)
    except KeyboardInterrupt:
        print(f'\ninterrupted after {done[0]} of {len(seeds)} seeds', file=sys.stderr)
        return 130
    wall = time.monotonic() - wall0
    print()
    print(format_table(results))
    print()
    print(format_distribution(results))
    n_av = sum(1 for r in results if r.avoidable)
    n_fail = sum(1 for r in results if r.verdict.failed)
    print(f'\n{len(results)} seeds ({n_av} avoidable), {n_fail} failed; wall {wall:.1f} s')
    failures = format_failures(results)
    if failures:
        print(failures)
    if getattr(args, 'escape', False):
        print_escapes(results)
    if args.out:
        csv_path, json_path = write_outputs(args.out, results, avoidability=avoid,
                                            divergence=div, wall_s=wall)
        print(f'wrote {csv_path} and {json_path}')
    return exit_code(results)
