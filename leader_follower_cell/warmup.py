"""Compile, or load from numba's cache, every numba kernel the cell's nodes use.

The numba hot loops (the controller's: distance estimator, task terms, forces, joint bounds
and the offset composition of `cell.core.sync_reference`; the leader, the plant and the world
are C++) are kernels cached under ``.numba_cache/<digest of their sources>/``
(`cell.core.numba_cache`). A cold cache costs tens of seconds of compilation in the first
process that calls them; five nodes starting at once on a cold cache would each pay it.
``cell warmup`` (run by ``scripts/bootstrap.sh`` after an install) steps every shipped scenario
for a few ticks through :func:`leader_follower_cell.simulate.simulate` (the same cores, configs
and call paths as the nodes), so later processes only load: about a second per process.
"""

from __future__ import annotations

from pathlib import Path
import tempfile
import time
from typing import Sequence


def warm(scenarios: Sequence[str] | None = None, *, ticks: int = 5) -> float:
    """Step each scenario (default: all shipped) for ``ticks`` ticks; wall time [s]."""
    from cell.core.scenario import list_scenarios
    from leader_follower_cell.simulate import simulate

    t0 = time.monotonic()
    names = list(scenarios) if scenarios is not None else list_scenarios()
    with tempfile.TemporaryDirectory(prefix='cell-warmup-') as tmp:
        runs = [(name, None) for name in names]
        if names:  # the scenarios use the default backend (steepest descent); also coal
            runs.append((names[0], {'distance_backend': 'coal'}))
        for i, (name, overrides) in enumerate(runs):
            simulate(name, out=Path(tmp) / str(i), duration_s=ticks * 1e-3,
                     overrides=overrides, report=False, plots=False, quiet=True)
    return time.monotonic() - t0
