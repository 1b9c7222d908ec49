"""The scenario's obstacles as ground truth: each obstacle's state at time t.

Wraps `cell.core.obstacles` (shapes, analytic motions, `obstacles_from_config`). The camera
samples it at capture times (then adds noise, latency and dropouts) and the clearance
monitor uses it exactly; the controller never sees it. States of the last queried time are
cached, so the camera and the monitor ticking at the same t compute each motion once.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple, Sequence

import numpy as np

from cell.core.obstacles import Obstacle, ObstacleSpecError, ObstacleState, obstacles_from_config
from cell.core.obstacles import Static
from plant_sim.core.errors import WorldError


class WorldObstacle(NamedTuple):
    """One obstacle at one time: the obstacle, its state and its 4x4 world pose."""

    obstacle: Obstacle
    state: ObstacleState
    pose: np.ndarray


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
            out = []
            for o in self.obstacles:
                s = o.state(t_s)
                T = np.eye(4)
                T[:3, :3] = s.rotation
                T[:3, 3] = s.position
                out.append(WorldObstacle(o, s, T))
            self._states = out
            self._t = t_s
        return self._states

    def poses(self, t_s: float) -> list[np.ndarray]:
        """4x4 world poses of every obstacle at t_s [s]."""
        return [w.pose for w in self.states(t_s)]
