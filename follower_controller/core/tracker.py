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
from follower_controller.core.fast_kernels import extrapolate
from follower_controller.core.repulsion import cross3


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


class _Stack(NamedTuple):
    """The tracks as arrays for `ObstacleTracker.predict_arrays` (see `TrackedArrays`)."""

    ids: list[int]
    shapes: list[Any]
    key: list[tuple[int, Any]]
    T: np.ndarray            # (N, 4, 4) the last observed poses
    twist: np.ndarray        # (2N, 3) v rows, then ω rows
    stamp: np.ndarray        # (N,)
    motion: np.ndarray       # (N,) 0 at rest, 1 moving, 2 turning
    vs: list[np.ndarray]     # the tracks' own v, ω arrays (`TrackedObstacle` fields)
    ws: list[np.ndarray]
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
    __slots__ = ('shape', 'T', 'Tl', 'R', 'stamp', 'v', 'w', 'n', 'moving', 'turning')

    def __init__(self, shape: Any, T: np.ndarray, Tl: list, stamp: float) -> None:
        self.shape = shape
        self.T = np.array(T, dtype=float)
        self.Tl = Tl          # the pose as nested lists (cheap comparisons)
        self.R = self.T[:3, :3]
        self.stamp = stamp
        self.v = np.zeros(3)
        self.w = np.zeros(3)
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
        self._stack: _Stack | None = None   # the tracks as arrays for `predict` (None: stale)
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
            if not math.isfinite(sum(Tl[0]) + sum(Tl[1]) + sum(Tl[2]) + sum(Tl[3])):
                continue
            stamp = float(obs.stamp_s)
            if not math.isfinite(stamp):
                continue
            tr = self._tracks.get(obs.id)
            if tr is None or tr.shape != obs.shape:
                self._tracks[obs.id] = _Track(obs.shape, T, Tl, stamp)
                continue
            dt = stamp - tr.stamp
            if dt <= 0.0:
                continue
            T0l = tr.Tl
            if not tr.moving and Tl == T0l:
                # at rest and not moved: the velocity filter stays at zero (static obstacles
                # cost next to nothing per frame)
                tr.stamp = stamp
                tr.n += 1
                continue
            v_raw = [(Tl[0][3] - T0l[0][3]) / dt, (Tl[1][3] - T0l[1][3]) / dt,
                     (Tl[2][3] - T0l[2][3]) / dt]
            if tr.turning or Tl[0][:3] != T0l[0][:3] or Tl[1][:3] != T0l[1][:3] \
                    or Tl[2][:3] != T0l[2][:3]:
                lg = pin.log3(tr.R.T @ T[:3, :3]).tolist()
                w_raw = [(T0l[i][0] * lg[0] + T0l[i][1] * lg[1] + T0l[i][2] * lg[2]) / dt
                         for i in range(3)]
            else:
                w_raw = [0.0, 0.0, 0.0]
            a = 1.0 if tr.n == 1 else dt / (cfg.velocity_tau_s + dt)
            v0, w0 = tr.v.tolist(), tr.w.tolist()
            v = _clip3([v0[i] + a * (v_raw[i] - v0[i]) for i in range(3)], cfg.max_speed_mps)
            w = _clip3([w0[i] + a * (w_raw[i] - w0[i]) for i in range(3)],
                       10.0 * cfg.max_speed_mps)
            tr.v = np.array(v)
            tr.w = np.array(w)
            tr.T = T.copy()
            tr.Tl = Tl
            tr.R = tr.T[:3, :3]
            tr.stamp = stamp
            tr.n += 1
            tr.turning = w[0] != 0.0 or w[1] != 0.0 or w[2] != 0.0
            tr.moving = tr.turning or v[0] != 0.0 or v[1] != 0.0 or v[2] != 0.0
        self._cache_t = None
        self._stack = None
        self.version += 1

    def _stacked(self) -> _Stack:
        """The tracks as arrays (rebuilt after a frame, a reset or a forgotten track)."""
        if self._stack is None:
            trs = list(self._tracks.values())
            n = len(trs)
            stamps = [tr.stamp for tr in trs]
            ids, shapes = list(self._tracks), [tr.shape for tr in trs]
            vs, ws = [tr.v for tr in trs], [tr.w for tr in trs]
            self._stack = _Stack(
                ids, shapes, list(zip(ids, shapes)),
                np.array([tr.T for tr in trs], dtype=float).reshape(n, 4, 4),
                np.array(vs + ws, dtype=float).reshape(2 * n, 3),
                np.array(stamps, dtype=float),
                np.array([2 if tr.turning else int(tr.moving) for tr in trs], dtype=np.int64),
                vs, ws, stamps, min(stamps, default=0.0))
        return self._stack

    def predict_arrays(self, now_s: float) -> TrackedArrays:
        """`predict` as arrays: the same poses, velocities and ages (see `TrackedArrays`).

        Constant velocity from the capture stamp: p + h v, and R ← Exp(h ω) R for a turning
        obstacle, h = clip(now - stamp, 0, max_extrapolation_s) (`fast_kernels.extrapolate`,
        one call for all tracks); forgets the obstacles unseen for timeout_s.
        """
        if self._cache_t == now_s:
            return self._cache_arrays  # type: ignore[return-value]
        cfg = self.config
        st = self._stacked()
        if st.ids and now_s - st.oldest > cfg.timeout_s:
            for oid in [o for o, tr in self._tracks.items() if now_s - tr.stamp > cfg.timeout_s]:
                del self._tracks[oid]
            self._stack = None
            self.version += 1
            st = self._stacked()
        poses = np.empty_like(st.T)
        age = np.empty(len(st.ids))
        n = len(st.ids)
        extrapolate(st.T, st.twist[:n], st.twist[n:], st.stamp, st.motion, now_s,
                    cfg.max_extrapolation_s, poses, age)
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
                                   st.vs, st.ws, st.stamps, arrays.age.tolist()))
        return self._cache
