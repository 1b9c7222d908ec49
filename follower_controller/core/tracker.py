"""Obstacle tracker: velocity from stamped camera poses, latency compensation, forgetting.

The controller never sees ground-truth obstacle motion (DESIGN section 3): per obstacle id
it keeps the last observed pose and estimates linear and angular velocity by filtered
finite differences of successive observations (first-order low-pass with time constant
τ on (p_k - p_{k-1}) / Δt and on R_{k-1} Log(R_{k-1}ᵀ R_k) / Δt; the first difference is
taken as is). `predict(now)` extrapolates with constant velocity from the capture stamp to
`now` (at most `max_extrapolation_s`), which compensates the camera latency. An obstacle
unseen for `timeout_s` is forgotten. A new shape for a known id restarts its track.
"""

from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Any, Iterable, NamedTuple

import numpy as np
import pinocchio as pin

from cell.core.observation import ObstacleObservation
from cell.core.transforms import cross3
from follower_controller.core.fast_kernels import extrapolate


class TrackedObstacle(NamedTuple):
    """An obstacle as the controller believes it is now.

    Attributes:
        id: obstacle id.
        shape: its shape (`cell.core.obstacles`).
        pose: 4x4 world pose extrapolated to the query time.
        linear_velocity: velocity of the pose origin, world [m/s].
        angular_velocity: world [rad/s].
        stamp_s: capture time of the last observation [s].
        age_s: query time minus stamp_s [s].
    """

    id: int
    shape: Any
    pose: np.ndarray
    linear_velocity: np.ndarray
    angular_velocity: np.ndarray
    stamp_s: float
    age_s: float

    def point_velocity(self, p: np.ndarray) -> np.ndarray:
        """Velocity of the obstacle's material point at world p [m/s] (rigid body)."""
        return self.linear_velocity + cross3(self.angular_velocity, p - self.pose[:3, 3])


class TrackedArrays(NamedTuple):
    """The tracks at one instant as arrays (`ObstacleTracker.predict_arrays`), track order.

    Attributes:
        ids: obstacle ids (N).
        shapes: their shapes (N).
        key: (id, shape) per track; the same list object until the set of tracks or their
            estimates change (`ObstacleTracker.version`).
        poses: (N, 4, 4) world poses extrapolated to the query time.
        twist: (2N, 3) the linear velocities of the pose origins (rows 0..N-1), then the
            angular velocities (rows N..2N-1), world [m/s, rad/s].
        age: (N,) query time minus the capture stamp of the last observation [s].
    """

    ids: list[int]
    shapes: list[Any]
    key: list[tuple[int, Any]]
    poses: np.ndarray
    twist: np.ndarray
    age: np.ndarray


class TrackStack(NamedTuple):
    """The tracks as arrays, not extrapolated (`ObstacleTracker.stack`), track order.

    Attributes as in `TrackedArrays`, and the state `fast_kernels.extrapolate` reads.
    """

    ids: list[int]
    shapes: list[Any]
    key: list[tuple[int, Any]]
    T: np.ndarray            # (N, 4, 4) the last observed poses
    twist: np.ndarray        # (2N, 3) v rows, then ω rows
    v: np.ndarray            # (N, 3) its v rows (a view)
    w: np.ndarray            # (N, 3) its ω rows (a view)
    stamp: np.ndarray        # (N,)
    motion: np.ndarray       # (N,) 0 at rest, 1 moving, 2 turning
    stamps: list[float]
    oldest: float            # the oldest stamp


@dataclass(frozen=True)
class TrackerConfig:
    """Tracker settings (a slice of ControllerConfig).

    Attributes:
        velocity_tau_s: low-pass time constant of the velocity estimate [s].
        timeout_s: forget an obstacle unseen this long [s].
        max_extrapolation_s: longest latency compensation [s].
        max_speed_mps: estimated linear speed clip [m/s] (angular: 10x this in rad/s).
    """

    velocity_tau_s: float = 0.05
    timeout_s: float = 0.5
    max_extrapolation_s: float = 0.15
    max_speed_mps: float = 10.0


class _Track:
    __slots__ = ('shape', 'T', 'Tl', 'stamp', 'v', 'w', 'n', 'moving', 'turning')

    def __init__(self, shape: Any, T: np.ndarray, Tl: list, stamp: float) -> None:
        self.shape = shape
        self.T = np.array(T, dtype=float)
        self.Tl = Tl          # the pose as nested lists (cheap comparisons)
        self.stamp = stamp
        # v, ω as Python floats: a frame updates them in float arithmetic, and the arrays
        # are built once per frame for all tracks (`ObstacleTracker._stacked`)
        self.v = [0.0, 0.0, 0.0]
        self.w = [0.0, 0.0, 0.0]
        self.n = 1
        self.moving = self.turning = False


def _clip3(x: list[float], limit: float) -> list[float]:
    """Scale a float 3-vector down to norm ``limit`` if longer."""
    n = math.sqrt(x[0] * x[0] + x[1] * x[1] + x[2] * x[2])
    if n > limit:
        k = limit / n
        return [x[0] * k, x[1] * k, x[2] * k]
    return x


class ObstacleTracker:
    """Per-id pose/velocity estimate from the camera stream (see module docstring)."""

    def __init__(self, config: TrackerConfig | None = None) -> None:
        self.config = config or TrackerConfig()
        self._tracks: dict[int, _Track] = {}
        self._cache_t: float | None = None   # the time of the cached prediction
        self._cache_arrays: TrackedArrays | None = None
        self._cache: list[TrackedObstacle] | None = None  # its objects (built on demand)
        self._stack: TrackStack | None = None   # the tracks as arrays for `predict` (None: stale)
        # changes whenever the set of tracks or their estimates may have changed (a frame,
        # a reset, a track forgotten): what callers may cache per camera frame
        self.version = 0

    def reset(self) -> None:
        """Forget every obstacle."""
        self._tracks.clear()
        self._cache_t = None
        self._stack = None
        self.version += 1

    def __len__(self) -> int:
        return len(self._tracks)

    def update(self, observations: Iterable[ObstacleObservation]) -> None:
        """Ingest one camera frame. Older-or-equal stamps of a known id are ignored."""
        cfg = self.config
        for obs in observations:
            T = obs.pose
            if type(T) is not np.ndarray or T.dtype != np.float64:
                T = np.asarray(T, dtype=float)
            if T.shape != (4, 4):
                continue
            # on Python floats: a numpy call costs more than these 16-number loops
            Tl = T.tolist()
            stamp = float(obs.stamp_s)
            tr = self._tracks.get(obs.id)
            if (tr is not None and not tr.moving and Tl == tr.Tl and tr.stamp < stamp < math.inf
                    and tr.shape == obs.shape):
                # at rest and not moved (the pose equals a stored one, so it is finite): the
                # velocity filter stays at zero (static obstacles cost next to nothing)
                tr.stamp = stamp
                tr.n += 1
                continue
            if not math.isfinite(sum(Tl[0]) + sum(Tl[1]) + sum(Tl[2]) + sum(Tl[3])):
                continue
            if not math.isfinite(stamp):
                continue
            if tr is None or tr.shape != obs.shape:
                self._tracks[obs.id] = _Track(obs.shape, T, Tl, stamp)
                continue
            dt = stamp - tr.stamp
            if dt <= 0.0:
                continue
            T0l = tr.Tl
            r0, r1, r2 = Tl[0], Tl[1], Tl[2]
            s0, s1, s2 = T0l[0], T0l[1], T0l[2]
            a = 1.0 if tr.n == 1 else dt / (cfg.velocity_tau_s + dt)
            # v ← v + a (v_raw - v), v_raw = (p_k - p_{k-1}) / Δt
            v0, v1, v2 = tr.v
            v = _clip3([v0 + a * ((r0[3] - s0[3]) / dt - v0), v1 + a * ((r1[3] - s1[3]) / dt - v1),
                        v2 + a * ((r2[3] - s2[3]) / dt - v2)], cfg.max_speed_mps)
            w0, w1, w2 = tr.w
            if tr.turning or r0[:3] != s0[:3] or r1[:3] != s1[:3] or r2[:3] != s2[:3]:
                # ω_raw = R_{k-1} Log(R_{k-1}ᵀ R_k) / Δt
                g0, g1, g2 = pin.log3(tr.T[:3, :3].T @ T[:3, :3]).tolist()
                w = _clip3([w0 + a * ((s0[0] * g0 + s0[1] * g1 + s0[2] * g2) / dt - w0),
                            w1 + a * ((s1[0] * g0 + s1[1] * g1 + s1[2] * g2) / dt - w1),
                            w2 + a * ((s2[0] * g0 + s2[1] * g1 + s2[2] * g2) / dt - w2)],
                           10.0 * cfg.max_speed_mps)
            else:
                w = _clip3([w0 + a * (0.0 - w0), w1 + a * (0.0 - w1), w2 + a * (0.0 - w2)],
                           10.0 * cfg.max_speed_mps)
            tr.v = v
            tr.w = w
            tr.T = T.copy()
            tr.Tl = Tl
            tr.stamp = stamp
            tr.n += 1
            tr.turning = w[0] != 0.0 or w[1] != 0.0 or w[2] != 0.0
            tr.moving = tr.turning or v[0] != 0.0 or v[1] != 0.0 or v[2] != 0.0
        self._cache_t = None
        self._stack = None
        self.version += 1

    def _stacked(self) -> TrackStack:
        """The tracks as arrays (rebuilt after a frame, a reset or a forgotten track)."""
        if self._stack is None:
            trs = list(self._tracks.values())
            n = len(trs)
            stamps = [tr.stamp for tr in trs]
            ids, shapes = list(self._tracks), [tr.shape for tr in trs]
            twist: list[float] = []  # flat: numpy builds an array from it faster than rows
            for tr in trs:
                twist += tr.v
            for tr in trs:
                twist += tr.w
            tw = np.array(twist, dtype=float).reshape(2 * n, 3)
            self._stack = TrackStack(
                ids, shapes, list(zip(ids, shapes)),
                np.array([tr.T for tr in trs], dtype=float).reshape(n, 4, 4),
                tw, tw[:n], tw[n:], np.array(stamps, dtype=float),
                np.array([2 if tr.turning else int(tr.moving) for tr in trs], dtype=np.int64),
                stamps, min(stamps, default=0.0))
        return self._stack

    def stack(self, now_s: float) -> TrackStack:
        """The tracks at now_s as arrays, not extrapolated; forgets those unseen for timeout_s.

        For a caller that extrapolates them in its own kernel (`fast_kernels.extrapolate`);
        the arrays change with the next frame, reset or forgotten track (`version`).
        """
        st = self._stacked()
        timeout = self.config.timeout_s
        if st.ids and now_s - st.oldest > timeout:
            for oid in [o for o, tr in self._tracks.items() if now_s - tr.stamp > timeout]:
                del self._tracks[oid]
            self._stack = None
            self._cache_t = None
            self.version += 1
            st = self._stacked()
        return st

    def predict_arrays(self, now_s: float) -> TrackedArrays:
        """`predict` as arrays: the same poses, velocities and ages (see `TrackedArrays`).

        Constant velocity from the capture stamp: p + h v, and R ← Exp(h ω) R for a turning
        obstacle, h = clip(now - stamp, 0, max_extrapolation_s) (`fast_kernels.extrapolate`,
        one call for all tracks); forgets the obstacles unseen for timeout_s.
        """
        if self._cache_t == now_s:
            return self._cache_arrays  # type: ignore[return-value]
        cfg = self.config
        st = self.stack(now_s)
        poses = np.empty_like(st.T)
        age = np.empty_like(st.stamp)
        extrapolate(st.T, st.v, st.w, st.stamp, st.motion, now_s, cfg.max_extrapolation_s,
                    poses, age)
        arrays = TrackedArrays(st.ids, st.shapes, st.key, poses, st.twist, age)
        self._cache_t = now_s
        self._cache_arrays = arrays
        self._cache = None
        return arrays

    def predict(self, now_s: float) -> list[TrackedObstacle]:
        """Obstacles extrapolated to now_s; forgets those unseen for timeout_s.

        Constant velocity from the capture stamp: p + h v, and R ← Exp(h ω) R for a turning
        obstacle, h = clip(now - stamp, 0, max_extrapolation_s) (`fast_kernels.extrapolate`).
        The objects of `predict_arrays` (cached per now_s).
        """
        arrays = self.predict_arrays(now_s)
        if self._cache is None:
            st = self._stacked()
            self._cache = list(map(TrackedObstacle, arrays.ids, arrays.shapes, arrays.poses,
                                   st.v.copy(), st.w.copy(), st.stamps, arrays.age.tolist()))
        return self._cache
