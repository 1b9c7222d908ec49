"""The scenario's obstacles as ground truth: each obstacle's state at time t.

Wraps `cell.core.obstacles` (shapes, analytic motions, `obstacles_from_config`). The camera
samples it at capture times (then adds noise, latency and dropouts) and the clearance
monitor uses it exactly; the controller never sees it. States of the last queried time are
cached, so the camera and the monitor ticking at the same t compute each motion once.

Cost (the World is queried every 1 ms tick): static obstacles are evaluated once, at
construction, and their states and poses are shared read-only; the moving ones are evaluated
together by one C++ call (`cell.core._motions.motion_states`, the arithmetic of the motions'
`state`, ~1 us for five), whose output rows the states and poses are views of.
`motion_rows` hands out those rows themselves (the clearance monitor reads its placements
from them), so a tick that needs no WorldObstacle builds none.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple, Sequence

import numpy as np

from cell.core._motions import motion_states as _motion_states
from cell.core.obstacles import (
    MOTION_COLS, motion_row, Obstacle, ObstacleSpecError, ObstacleState)
from cell.core.obstacles import obstacles_from_config, Static
from plant_sim.core.errors import WorldError

_new = tuple.__new__  # NamedTuples without their Python __new__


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
        # indices of the moving obstacles: the rows of `motion_rows`
        self.moving_indices = tuple(k for k, m in enumerate(self.moving) if m)
        self._table = np.array([motion_row(self.obstacles[k].motion)
                                for k in self.moving_indices],
                               dtype=float).reshape(-1, MOTION_COLS)
        self._rows = _motion_states(self._table, 0.0)
        self._rows_t = 0.0
        # every obstacle's pose: the static ones, and placeholders that pose_block overwrites
        self._poses = np.array([w.pose if w is not None else np.eye(4) for w in self._fixed],
                               dtype=float).reshape(-1, 4, 4)
        self._moving_idx = np.array(self.moving_indices, dtype=np.intp)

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

    def motion_rows(self, t_s: float) -> np.ndarray:
        """State rows of the moving obstacles at t_s [s] (cached per t; do not modify).

        One row per moving obstacle, in scenario order (`moving_indices`), the columns of
        `cell.core._motions.motion_states`: p (0-2), R (3-11, row major), v, ω, a, α
        (12-23), the 4x4 pose (24-39, row major).
        """
        if self._rows_t != t_s:
            if not math.isfinite(t_s):
                raise WorldError(f't_s must be finite, got {t_s!r}')
            self._rows = _motion_states(self._table, t_s)
            self._rows_t = t_s
        return self._rows

    def states(self, t_s: float) -> list[WorldObstacle]:
        """Every obstacle's state and pose at t_s [s], in scenario order (cached per t)."""
        if self._t != t_s:
            if not math.isfinite(t_s):
                raise WorldError(f't_s must be finite, got {t_s!r}')
            out = list(self._fixed)
            if self.moving_indices:
                rows = self.motion_rows(t_s)
                obstacles = self.obstacles
                # one view per column block, iterated: row views without per-row slicing
                blocks = (rows[:, 0:3], rows[:, 3:12].reshape(-1, 3, 3), rows[:, 12:15],
                          rows[:, 15:18], rows[:, 18:21], rows[:, 21:24],
                          rows[:, 24:40].reshape(-1, 4, 4))
                for k, p, R, v, w, a, alpha, T in zip(self.moving_indices, *blocks):
                    out[k] = _new(WorldObstacle, (obstacles[k], _new(
                        ObstacleState, (p, R, v, w, a, alpha)), T))
            self._states = out  # type: ignore[assignment]
            self._t = t_s
        return self._states

    def pose_block(self, t_s: float) -> np.ndarray:
        """4x4 world poses of every obstacle at t_s [s], one fresh (n, 4, 4) array."""
        T = self._poses.copy()
        if self.moving_indices:
            T[self._moving_idx] = self.motion_rows(t_s)[:, 24:40].reshape(-1, 4, 4)
        elif not math.isfinite(t_s):
            raise WorldError(f't_s must be finite, got {t_s!r}')
        return T

    def poses(self, t_s: float) -> list[np.ndarray]:
        """4x4 world poses of every obstacle at t_s [s]."""
        return [w.pose for w in self.states(t_s)]
