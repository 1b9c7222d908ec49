"""The planar three-link arm sweeping through obstacles (fig. 4.8 style), shared by tests."""

from __future__ import annotations

import numpy as np


def sweeping_arm(t: float) -> np.ndarray:
    """Joint points (4, 3) of the planar arm (links 0.6, 0.5, 0.35 m in the xz plane) at t."""
    q = np.array([1.05 + 0.45 * np.sin(1.3 * t), -1.25 + 0.55 * np.sin(1.9 * t + 0.4),
                  -0.6 + 0.7 * np.sin(2.3 * t + 1.0)])
    ang = np.cumsum(q)
    return np.cumsum([[0.0, 0.0, 0.0]] + [[li * np.cos(g), 0.0, li * np.sin(g)]
                                          for li, g in zip((0.6, 0.5, 0.35), ang)], axis=0)
