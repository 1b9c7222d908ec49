"""Every scenario offline (DESIGN.md section 4): safe, finite, within limits, and the
thesis chapter 7 behaviour where the issue names one. Shortened runs; the full-length
numbers come from bench/bench_scenarios.py.

Ground truth only: clearances from the plant's coal monitor, sync errors recomputed from
the recorded follower joint states by FK against the recorded leader tool pose.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from cell.core.metrics import compute_metrics
from cell.core.scenario import list_scenarios
from cell.report import extract
from cell.simulate import simulate

SHORT_S = 5.0


@pytest.fixture(scope='module')
def runs(tmp_path_factory):
    cache: dict[tuple, object] = {}

    def run(name: str, duration_s: float = SHORT_S, **overrides):
        key = (name, duration_s, tuple(sorted(overrides.items())))
        if key not in cache:
            out = tmp_path_factory.mktemp(name)
            simulate(name, out=Path(out) / 'bag', duration_s=duration_s,
                     overrides=overrides or None, report=False, progress=False, quiet=True)
            cache[key] = extract(Path(out) / 'bag')
        return cache[key]
    return run


@pytest.mark.parametrize('name', list_scenarios())
def test_scenario_is_safe_finite_and_within_limits(runs, name):
    ex = runs(name)
    s = ex.series
    m = compute_metrics(s)
    assert m.nan_count == 0
    assert len(s.min_clearance_m) == len(s.t_s)
    assert m.collision_steps == 0, f'{name}: min clearance {m.min_clearance_m:.4f} m'
    assert m.min_clearance_m > 0.0
    assert np.all(np.abs(s.torque_nm) <= s.effort_limit_nm + 1e-9)
    assert m.missed_cycles == 0
