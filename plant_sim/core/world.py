"""The scenario's obstacles as ground truth: each obstacle's state at time t.

Wraps `cell.core.obstacles` (shapes, analytic motions, `obstacles_from_config`). The camera
samples it at capture times (then adds noise, latency and dropouts) and the clearance
monitor uses it exactly; the controller never sees it. States of the last queried time are
cached, so the camera and the monitor ticking at the same t compute each motion once.

Cost (the World is queried every 1 ms tick): static obstacles are evaluated once, at
construction, and their states and poses are shared read-only; the moving ones are evaluated
together by one compiled kernel (`cell.core.fast_dynamics.motion_states`, the same
arithmetic as the motions' `state`), whose output rows the states and poses are views of.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple, Sequence

import numpy as np

from cell.core import fast_dynamics as fd
from cell.core.obstacles import (
    MOTION_COLS, motion_row, Obstacle, ObstacleSpecError, ObstacleState)
from cell.core.obstacles import obstacles_from_config, Static
from plant_sim.core.errors import WorldError


class WorldObstacle(NamedTuple):
    """One obstacle at one time: the obstacle, its state and its 4x4 world pose."""

    obstacle: Obstacle
    state: ObstacleState
    pose: np.ndarray


def _frozen(obstacle: Obstacle, state: ObstacleState) -> WorldObstacle:
    """Build the WorldObstacle of a constant state, read-only (shared by every query)."""
    T = np.eye(4)
    T[:3, :3] = state.rotation
    T[:3, 3] = state.position
    for a in (*state, T):
        a.flags.writeable = False
    return WorldObstacle(obstacle, state, T)


class World:
    """Ground-truth obstacle states of a scenario.

    Args:
        obstacles: the scenario's obstacles (unique ids).
    """

    def __init__(self, obstacles: Sequence[Obstacle] = ()) -> None:
        self.obstacles: tuple[Obstacle, ...] = tuple(obstacles)
        ids = [o.id for o in self.obstacles]
        if len(set(ids)) != len(ids):
            raise WorldError(f'obstacle ids must be unique, got {ids}')
        self.ids = tuple(ids)
        self.moving = tuple(not isinstance(o.motion, Static) for o in self.obstacles)
        self._t: float | None = None
        self._states: list[WorldObstacle] = []
        # Static obstacles: one read-only WorldObstacle each, for all times.
        self._fixed: list[WorldObstacle | None] = [
            None if m else _frozen(o, o.state(0.0)) for o, m in zip(self.obstacles, self.moving)]
        self._moving_k = [k for k, m in enumerate(self.moving) if m]
        self._table = np.array([motion_row(self.obstacles[k].motion) for k in self._moving_k],
                               dtype=float).reshape(-1, MOTION_COLS)
        if self._moving_k:
            fd.motion_states(self._table, 0.0)  # compile (or load) the kernel now

    @classmethod
    def from_config(cls, items: Any, path: str = 'obstacles') -> World:
        """Build from a scenario's `obstacles:` list (cell.core.obstacles format).

        Raises:
            WorldError: naming the offending field (e.g. obstacles[2].shape.radius_m).
        """
        try:
            return cls(obstacles_from_config(items, path))
        except ObstacleSpecError as exc:
            raise WorldError(str(exc)) from exc

    def __len__(self) -> int:
        """Number of obstacles."""
        return len(self.obstacles)

    def states(self, t_s: float) -> list[WorldObstacle]:
        """Every obstacle's state and pose at t_s [s], in scenario order (cached per t)."""
        if not math.isfinite(t_s):
            raise WorldError(f't_s must be finite, got {t_s!r}')
        if self._t != t_s:
            out = list(self._fixed)
            if self._moving_k:
                rows = fd.motion_states(self._table, t_s)
                obstacles = self.obstacles
                # one view per column block, iterated: row views without per-row slicing
                blocks = (rows[:, 0:3], rows[:, 3:12].reshape(-1, 3, 3), rows[:, 12:15],
                          rows[:, 15:18], rows[:, 18:21], rows[:, 21:24],
                          rows[:, 24:40].reshape(-1, 4, 4))
                for k, p, R, v, w, a, alpha, T in zip(self._moving_k, *blocks):
                    out[k] = WorldObstacle(obstacles[k], ObstacleState(p, R, v, w, a, alpha), T)
            self._states = out  # type: ignore[assignment]
            self._t = t_s
        return self._states

    def poses(self, t_s: float) -> list[np.ndarray]:
        """4x4 world poses of every obstacle at t_s [s]."""
        return [w.pose for w in self.states(t_s)]
