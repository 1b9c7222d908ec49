"""What `cell stress` prints and writes: the per-seed table, the distribution, the failures."""

from __future__ import annotations

import csv
from dataclasses import asdict
import io
import json
import math
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from leader_follower_cell.stress.judgement import collisions_of, CONSUMED, is_nan
from leader_follower_cell.stress.rules import AvoidabilityRules, DivergenceRules
from leader_follower_cell.stress.sweep import SeedResult

# The distribution printed over the seeds: (label, metric, scale, unit).
DISTRIBUTION = (
    ('min mesh clearance', 'min_clearance_m', 1e3, 'mm'),
    ('collision episodes', 'collision_episodes', 1.0, ''),
    ('time saturated', 'saturated_fraction', 100.0, '%'),
    ('joint-limit margin', 'min_joint_limit_margin_rad', 180.0 / math.pi, 'deg'),
    ('peak joint speed ratio', 'peak_joint_speed_ratio', 1.0, ''),
    ('orientation jump in 0.1 s', 'max_orientation_jump_rad', 1.0, 'rad'),
    ('setpoint step / speed limit', 'max_setpoint_step_ratio', 1.0, ''),
)


def rerun_command(seed: int, duration_s: float, *, write_scenario: bool = False,
                  output: str = 'effort', lookahead: bool = False) -> str:
    """The one command that reruns a seed (optionally writing its scenario for cell simulate)."""
    cmd = f'cell stress --seed {seed} --duration {duration_s:g}'
    if lookahead:
        cmd += ' --lookahead'
    if write_scenario:
        return cmd + f' --write-scenario stress_seed_{seed}.yaml'
    return cmd + ('' if output == 'effort' else f' --output {output}')


def _fmt(v: Any, scale: float = 1.0, nd: int = 1) -> str:
    if v is None:
        return 'n/a'
    if isinstance(v, bool):
        return 'yes' if v else 'no'
    if isinstance(v, int):
        return str(int(v * scale)) if scale != 1.0 else str(v)
    if is_nan(v):
        return 'nan'
    return f'{v * scale:.{nd}f}'


_COLUMNS = (  # header, width, value of a SeedResult
    ('seed', 5, lambda r: str(r.seed)),
    ('path', 13, lambda r: r.summary.get('path', '?')),
    ('elb', 4, lambda r: r.summary.get('follower_elbow', '?')),
    ('obstacles', 31, lambda r: r.summary.get('obstacles', '')),
    ('v m/s', 5, lambda r: _fmt(r.summary.get('max_speed_mps'), nd=2)),
    ('lat', 3, lambda r: _fmt(r.summary.get('latency_s'), 1e3, 0)),
    ('drop%', 5, lambda r: _fmt(r.summary.get('dropout'), 100.0)),
    ('avoid', 5, lambda r: _fmt(r.avoidable)),
    ('mesh mm', 7, lambda r: _fmt(r.metrics.get('min_clearance_m'), 1e3)),
    ('caps mm', 7, lambda r: _fmt(r.metrics.get('min_capsule_clearance_m'), 1e3)),
    ('coll', 4, lambda r: _fmt(collisions_of(r.metrics))),
    ('sat%', 5, lambda r: _fmt(r.metrics.get('saturated_fraction'), 100.0)),
    ('jlim', 5, lambda r: _fmt(r.metrics.get('min_joint_limit_margin_rad'), 180 / math.pi)),
    ('spd', 4, lambda r: _fmt(r.metrics.get('peak_joint_speed_ratio'), nd=2)),
    ('jump', 5, lambda r: _fmt(r.metrics.get('max_orientation_jump_rad'), nd=2)),
    ('acc', 5, lambda r: _fmt(r.metrics.get('peak_joint_accel_radps2'), nd=0)),
    ('ovsp', 4, lambda r: _fmt(r.metrics.get('overspeed_steps'))),
    ('wall', 5, lambda r: _fmt(r.wall_s)),
    ('verdict', 7, lambda r: 'FAIL' if r.verdict.failed else 'ok'),
)


def format_table(results: Sequence[SeedResult]) -> str:
    """The per-seed table (units: speeds m/s, latency ms, clearances mm, margin deg)."""
    head = ' '.join(f'{h:>{w}s}' if i else f'{h:<{w}s}' for i, (h, w, _) in
                    enumerate(_COLUMNS))
    lines = [head, '-' * len(head)]
    for r in results:
        lines.append(' '.join(f'{f(r):>{w}s}' if i else f'{f(r):<{w}s}'
                              for i, (_, w, f) in enumerate(_COLUMNS)))
    return '\n'.join(lines)


def distribution(results: Sequence[SeedResult]) -> dict[str, dict[str, float | int | None]]:
    """Distribution (min / p5 / median / p95 / max) over the seeds of each DISTRIBUTION metric.

    In SI units; seeds whose value is missing or NaN are left out (`n` counts the ones used).
    """
    out: dict[str, dict[str, float | int | None]] = {}
    for label, name, _scale, _unit in DISTRIBUTION:
        vals = []
        for r in results:
            v = collisions_of(r.metrics) if name == 'collision_episodes' else r.metrics.get(name)
            if v is not None and not is_nan(float(v)):
                vals.append(float(v))
        if vals:
            a = np.array(vals)
            out[label] = {'metric': name, 'n': len(vals), 'min': float(a.min()),
                          'p5': float(np.percentile(a, 5)), 'median': float(np.median(a)),
                          'p95': float(np.percentile(a, 95)), 'max': float(a.max())}
        else:
            out[label] = {'metric': name, 'n': 0, 'min': None, 'p5': None, 'median': None,
                          'p95': None, 'max': None}
    return out


def format_distribution(results: Sequence[SeedResult]) -> str:
    """The distribution table over the seeds (display units)."""
    dist = distribution(results)
    lines = [f'{"over seeds":32s} {"n":>4s} {"min":>9s} {"p5":>9s} {"median":>9s} '
             f'{"p95":>9s} {"max":>9s}']
    for label, _name, scale, unit in DISTRIBUTION:
        d = dist[label]
        keys = ('min', 'p5', 'median', 'p95', 'max')
        cells = ' '.join(f'{_fmt(d[k], scale, 2):>9s}' for k in keys)
        name = f'{label} [{unit}]' if unit else label
        lines.append(f'{name:32s} {d["n"]:4d} {cells}')
    return '\n'.join(lines)


def _looked_ahead(r: SeedResult) -> bool:
    """Whether the seed ran with the controller's look-ahead (`cell stress --lookahead`)."""
    return bool((r.spec or {}).get('controller', {}).get('lookahead', False))


def format_failures(results: Sequence[SeedResult]) -> str:
    """The failing seeds, each with its reasons and its rerun command ('' if none)."""
    lines = []
    for r in results:
        if not r.verdict.failed:
            continue
        lines.append(f'seed {r.seed} FAILED ({"avoidable" if r.avoidable else "unavoidable"}):'
                     f' {"; ".join(r.verdict.reasons)}')
        la = _looked_ahead(r)
        rerun = rerun_command(r.seed, r.duration_s, output=r.output, lookahead=la)
        replay = rerun_command(r.seed, r.duration_s, write_scenario=True, lookahead=la)
        lines.append(f'  rerun:  {rerun}')
        out = '' if r.output == 'effort' else f' --output {r.output}'
        lines.append(f'  replay: {replay}'
                     f' && cell simulate --scenario stress_seed_{r.seed}.yaml{out}')
    return '\n'.join(lines)


def result_row(r: SeedResult) -> dict[str, Any]:
    """One CSV row of a seed: summary, classification, consumed metrics, verdict."""
    row: dict[str, Any] = {'seed': r.seed, 'duration_s': r.duration_s}
    row.update({k: r.summary.get(k) for k in ('path', 'follower_elbow', 'leader_elbow',
                                              'obstacles', 'walls', 'max_speed_mps',
                                              'latency_s', 'dropout', 'noise_m', 'gamma_mode',
                                              'follower_speed_mps')})
    row['avoidable'] = r.avoidable
    row.update({k: r.metrics.get(k) for k in CONSUMED})
    row.update(failed=r.verdict.failed, collided=r.verdict.collided,
               diverged=r.verdict.diverged, reasons='; '.join(r.verdict.reasons),
               unavoidable_because='; '.join(r.avoidability),
               error=r.error.splitlines()[0] if r.error else '', wall_s=round(r.wall_s, 2),
               rerun=rerun_command(r.seed, r.duration_s, output=r.output,
                                   lookahead=_looked_ahead(r)))
    return row


def write_outputs(out: str | Path, results: Sequence[SeedResult], *,
                  avoidability: AvoidabilityRules, divergence: DivergenceRules,
                  wall_s: float) -> tuple[Path, Path]:
    """Write stress.csv (one row a seed) and stress.json (rules, distribution, every seed)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rows = [result_row(r) for r in results]
    csv_path, json_path = out / 'stress.csv', out / 'stress.json'
    buf = io.StringIO()
    if rows:
        w = csv.DictWriter(buf, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    csv_path.write_text(buf.getvalue(), encoding='utf-8')
    doc = {
        'avoidability_rule': avoidability.describe(),
        'divergence_rule': divergence.describe(),
        'avoidability': asdict(avoidability), 'divergence': asdict(divergence),
        'seeds': len(results), 'failed': [r.seed for r in results if r.verdict.failed],
        'wall_s': wall_s, 'distribution': distribution(results),
        'results': [{**r._asdict(), 'verdict': r.verdict._asdict()} for r in results],
    }
    json_path.write_text(json.dumps(doc, indent=1, default=_json_default) + '\n',
                         encoding='utf-8')
    return csv_path, json_path


def _json_default(v: Any) -> Any:
    if isinstance(v, (np.integer, np.floating)):
        return v.item()
    if isinstance(v, np.ndarray):
        return v.tolist()
    return str(v)
