"""The simulated obstacle camera: capture rate, latency, noise and dropouts.

Frames are captured at t_k = t0 + k / rate_hz from the ground-truth World *at t_k exactly*
(the motions are analytic), so the observations do not depend on how often `tick` is
called. Each frame is released (published) at t_k + latency_s (+ a uniform jitter; frames
never overtake one another) and every observation is stamped with its capture time t_k,
so a consumer can estimate obstacle velocities and compensate the latency.

Per frame, in a fixed order from one seeded numpy Generator: the frame-loss draw, the
jitter draw, then per obstacle (scenario order) a dropout draw, 3 position noise and 3
rotation noise draws. The noise is Gaussian: p + N(0, σ_p² I) and Exp([N(0, σ_r² I)]×) R
(a random rotation vector in the world frame). Same seed, same stream of observations.

Cost: the draws are the Generator's own calls (the stream above); the noise on every pose
of a frame is one call into C++ (`cell.core._motions.noisy_poses`, Rodrigues and numpy's
product Exp R in its BLAS order: the bits of the numpy code it replaced) on the World's pose
block, and the frame's observations hold views of its one (n, 4, 4) array of noisy poses.
"""

from __future__ import annotations

from collections import deque
import math
from typing import NamedTuple

import numpy as np

from cell.core._motions import noisy_poses
from cell.core.observation import ObstacleObservation
from plant_sim.core.config import CameraConfig
from plant_sim.core.errors import PlantSimError
from plant_sim.core.world import World

_new = tuple.__new__  # NamedTuples without their Python __new__


class _Frame(NamedTuple):
    release_s: float
    stamp_s: float
    observations: list[ObstacleObservation]


def newest_per_obstacle(observations: list[ObstacleObservation]
                        ) -> tuple[list[ObstacleObservation], int]:
    """The observations of one message: each obstacle once, its newest (and the dropped count).

    Frames released together (a latency jitter longer than the frame period) observe an
    obstacle several times; a MarkerArray holds each marker id once, and the newest capture
    is the one a tracker would keep. Order: by each kept observation's last position.
    """
    newest: dict[int, ObstacleObservation] = {}
    for o in observations:
        newest.pop(o.id, None)
        newest[o.id] = o
    return list(newest.values()), len(observations) - len(newest)


class CameraModel:
    """Camera over a World (module docstring).

    Args:
        world: the ground truth.
        config: rate, latency, noise, dropouts, seed.
    """

    def __init__(self, world: World, config: CameraConfig | None = None) -> None:
        self.world = world
        self.config = config if config is not None else CameraConfig()
        self._rng = np.random.default_rng(self.config.seed)
        self._k = 0
        self._pending: deque[_Frame] = deque()
        self._last_release = -math.inf
        self._last_tick = -math.inf
        self.frames_captured = 0
        self.frames_lost = 0
        self.frames_released = 0
        self.observations_dropped = 0
        self._labels = [(o.id, o.shape) for o in world.obstacles]
        self._next_s = self.capture_time(0)  # capture time of frame _k
        self._eps = 1e-9 / self.config.rate_hz

    def capture_time(self, k: int) -> float:
        """Capture time of frame k [s] (t0 + k / rate, no accumulated rounding)."""
        return self.config.t0_s + k / self.config.rate_hz

    def _capture(self, t_c: float) -> None:
        cfg = self.config
        rng = self._rng
        lost = rng.random() < cfg.frame_dropout_prob
        jitter = rng.random() * cfg.latency_jitter_s
        draws = np.empty((len(self._labels), 6))
        kept = []
        p_drop = cfg.dropout_prob
        for k, row in enumerate(draws):  # the stream order of the module docstring
            if not rng.random() < p_drop:
                kept.append(k)
            rng.standard_normal(out=row)  # (the same stream as two draws of 3)
        poses = noisy_poses(self.world.pose_block(t_c), draws, cfg.position_noise_m,
                            cfg.rotation_noise_rad)
        labels = self._labels
        obs = [_new(ObstacleObservation, (*labels[k], poses[k], t_c)) for k in kept]
        self.observations_dropped += len(draws) - len(kept)
        self.frames_captured += 1
        if lost:
            self.frames_lost += 1
            return
        release = max(t_c + cfg.latency_s + jitter, self._last_release)
        self._last_release = release
        self._pending.append(_Frame(release, t_c, obs))

    def tick(self, t_s: float) -> list[ObstacleObservation] | None:
        """Observations released by t_s [s] since the last tick, or None if none were.

        Captures every frame with capture time <= t_s first; returns the observations of all
        frames whose release time has arrived, in capture order (each stamped with its own
        capture time). A released frame whose obstacles all dropped out gives []: the camera
        published an empty frame. A lost frame is never released.

        Raises:
            PlantSimError: non-finite or decreasing t_s.
        """
        if not math.isfinite(t_s):
            raise PlantSimError(f'camera tick time must be finite, got {t_s!r}')
        if t_s < self._last_tick:
            raise PlantSimError(f'camera tick time went back: {t_s} < {self._last_tick}')
        self._last_tick = t_s
        while self._next_s <= t_s + self._eps:
            self._capture(self._next_s)
            self._k += 1
            self._next_s = self.capture_time(self._k)
        out: list[ObstacleObservation] | None = None
        while self._pending and self._pending[0].release_s <= t_s + 1e-12:
            frame = self._pending.popleft()
            self.frames_released += 1
            out = (out or []) + frame.observations
        return out
