"""What the camera reports of one obstacle, and what the controller receives.

The camera (plant_sim) produces these, `cell.conversions` turns them into / out of
visualization_msgs/Marker, and the controller consumes them. The controller never sees
the scenario's ground-truth motion: only poses stamped with their capture time.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np


class ObstacleObservation(NamedTuple):
    """One obstacle as seen by the camera.

    Attributes:
        id: stable obstacle id (marker id).
        shape: a shape of `cell.core.obstacles` (HalfSpace, Sphere, Box, ...).
        pose: 4x4 world pose of the shape at capture time.
        stamp_s: capture time [s] (sim or wall time of the graph).
    """

    id: int
    shape: Any
    pose: np.ndarray
    stamp_s: float
