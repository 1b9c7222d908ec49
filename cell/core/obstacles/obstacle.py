"""An obstacle of a scenario: a stable id, a name, a shape, a motion and a repulsive field."""

from __future__ import annotations

from dataclasses import dataclass, field as dc_field

import numpy as np

from cell.core.obstacles.fields import ObstacleSpecError
from cell.core.obstacles.motions import Motion, MOTION_TYPES, ObstacleState, Static
from cell.core.obstacles.shapes import Shape, SHAPE_TYPES

FIELDS = ('distance', 'ttc')


@dataclass(frozen=True)
class Obstacle:
    """An obstacle of a scenario.

    Attributes:
        id: stable integer id (the marker id; >= 0).
        name: human-readable name (travels in the marker ``ns``; no '/').
        shape: the shape in the obstacle frame.
        motion: the motion of the obstacle frame.
        field: repulsive field of the controller for this obstacle: ``'distance'`` (5.1) or
            ``'ttc'`` time to collision (5.3-5.4).
    """

    id: int
    name: str
    shape: Shape
    motion: Motion = dc_field(default_factory=lambda: Static((0.0, 0.0, 0.0)))
    field: str = 'distance'

    def __post_init__(self) -> None:
        """Validate id, name, shape, motion and field."""
        if isinstance(self.id, bool) or not isinstance(self.id, (int, np.integer)):
            raise ObstacleSpecError('id', 'must be an integer', self.id)
        if not 0 <= int(self.id) <= 2 ** 31 - 1:
            raise ObstacleSpecError('id', 'must be in [0, 2^31 - 1]', self.id)
        object.__setattr__(self, 'id', int(self.id))
        if not isinstance(self.name, str) or '/' in self.name:
            raise ObstacleSpecError('name', "must be a string without '/'", self.name)
        if not isinstance(self.shape, SHAPE_TYPES):
            raise ObstacleSpecError('shape', 'must be a shape', self.shape)
        if not isinstance(self.motion, MOTION_TYPES):
            raise ObstacleSpecError('motion', 'must be a motion', self.motion)
        if self.field not in FIELDS:
            raise ObstacleSpecError('field', f'must be one of {FIELDS}', self.field)

    def state(self, t_s: float) -> ObstacleState:
        """State of the obstacle frame at time ``t_s`` [s]."""
        return self.motion.state(t_s)
