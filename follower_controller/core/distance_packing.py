"""Obstacles packed for the compiled distance backends, and their shared per-tick interface.

An obstacle list becomes a :class:`Layout`: its convex parts
(:func:`cell.core.obstacles.convex_parts`, each with its bounding sphere) and the
(segment, part) pair rows, row ``s * K + k``. :class:`PackedInputs` holds one layout's
per-tick inputs (poses, twists, ranges) in the flat buffers that ``_sd_estimator`` and
``_coal_pairs`` read, and the output buffers of ``tick_packed``. :class:`PackedBackend` is
the interface both backends share (``update`` and ``near`` on `PosedObstacle` lists, and
the controller's ``packed`` + ``tick_packed``); a backend provides the packed layout of an
obstacle set and its two compiled ticks (every pair, the pairs within range).
"""

from __future__ import annotations

import math
import operator
from typing import NamedTuple, Sequence

import numpy as np

from cell.core.obstacles import bounding_sphere, convex_parts, Shape
from follower_controller.core import sd_layout as _sdl
from follower_controller.core.distance_types import (
    _near_empty, _near_pairs, _range_message, DistanceConfig, DistanceInputError,
    NearPairs, PairDistances, PosedObstacle)
try:  # built by `pip install -e .` (setup.py); the backends say so when it is missing
    from follower_controller.core import _coal_pairs
    COAL_PAIRS_IMPORT_ERROR = ''
    _pack_obstacles = _coal_pairs.pack_obstacles
except ImportError as exc:  # pragma: no cover - depends on the build
    _coal_pairs = _pack_obstacles = None
    COAL_PAIRS_IMPORT_ERROR = str(exc)

_GET_ID_SHAPE = operator.attrgetter('id', 'shape')
_GET_POSE = operator.attrgetter('pose')
_GET_LIN = operator.attrgetter('linear_velocity')
_GET_ANG = operator.attrgetter('angular_velocity')
_KERNEL_ERRORS = {_sdl.ERR_SEGMENTS: 'segments and radii must be finite',
                  _sdl.ERR_RADIUS: 'radius must be >= 0',
                  _sdl.ERR_POSES: 'obstacle poses must be finite'}
_Z3 = (0.0, 0.0, 0.0)
_EYE4 = np.eye(4)  # the pose of a layout's stand-in obstacle (the layout reads no pose)


class Part(NamedTuple):
    """One convex part of an obstacle, with its bounding sphere."""

    obs_index: int
    obs_id: int
    sub_index: int
    shape: Shape
    local_pose: np.ndarray | None  # None = identity (part frame = obstacle frame)
    centre: np.ndarray  # bounding-sphere centre in the part frame
    radius: float  # bounding-sphere radius [m] (inf for half-spaces)


class Layout:
    """Convex parts of an obstacle list and the (segment, part) pair rows ``s * K + k``."""

    def __init__(self, n_seg: int, obstacles: Sequence[PosedObstacle]) -> None:
        """Split the obstacles into convex parts; ``n_seg`` segments."""
        self.key = (n_seg, tuple((o.id, o.shape) for o in obstacles))
        parts: list[Part] = []
        for oi, obs in enumerate(obstacles):
            for sub, (shape, pose) in enumerate(convex_parts(obs.shape)):
                centre, radius = bounding_sphere(shape)
                ident = bool(np.allclose(pose, np.eye(4), atol=0.0))
                parts.append(Part(oi, int(obs.id), sub, shape, None if ident else pose,
                                  centre, radius))
        self.parts = parts
        self.n_seg = n_seg
        self.n_obs = len(obstacles)
        self.n_parts = len(parts)
        self.part_obs = np.array([p.obs_index for p in parts], dtype=int)
        self.centre_local = np.array([p.centre for p in parts]).reshape(-1, 3)
        radius = np.array([p.radius for p in parts])
        self.bounded = np.isfinite(radius)
        # unbounded parts (half-spaces) are always evaluated exactly; radius 0 keeps the
        # broad-phase arithmetic finite for them
        self.radius = np.where(self.bounded, radius, 0.0)
        k = self.n_parts
        self.row_seg = np.repeat(np.arange(n_seg), k)
        self.row_part = np.tile(np.arange(k), n_seg)
        # pair -> obstacle reduction (output pair = s * N + obstacle)
        self.out_seg = np.repeat(np.arange(n_seg), self.n_obs)
        self.out_obs = np.tile(np.arange(self.n_obs), n_seg)

    def row_key(self, row: int) -> tuple[int, int, int]:
        """(segment, obstacle id, part index) of a pair row: what a warm start is kept by."""
        part = self.parts[int(self.row_part[row])]
        return int(self.row_seg[row]), part.obs_id, part.sub_index


def check_segments(seg_a: np.ndarray, seg_b: np.ndarray,
                   radius: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The segments as float arrays; DistanceInputError on a bad shape, NaN/inf, r < 0."""
    a = np.asarray(seg_a, dtype=float)
    b = np.asarray(seg_b, dtype=float)
    r = np.asarray(radius, dtype=float).reshape(-1)
    if a.ndim != 2 or a.shape[1] != 3 or b.shape != a.shape or r.shape[0] != a.shape[0]:
        raise DistanceInputError(f'seg_a, seg_b must be (S, 3) and radius (S,), got '
                                 f'{a.shape}, {b.shape}, {r.shape}')
    if not math.isfinite(float(a.sum() + b.sum())):
        raise DistanceInputError('segments and radii must be finite')
    if r.size:
        r_min, r_sum = float(r.min()), float(r.sum())
        if not math.isfinite(r_sum):
            raise DistanceInputError('segments and radii must be finite')
        if r_min < 0.0:
            raise DistanceInputError('radius must be >= 0')
    return a, b, r


def empty_pairs(n_seg: int, n_obs: int) -> PairDistances:
    """The result of a tick without obstacles (or without segments)."""
    n = n_seg * n_obs
    z3 = np.zeros((n, 3))
    return PairDistances(np.full(n, np.inf), z3, z3.copy(), z3.copy(),
                         np.repeat(np.arange(n_seg), n_obs), np.tile(np.arange(n_obs), n_seg),
                         np.zeros(n, bool), np.zeros(n, bool), np.zeros(n, bool), z3.copy())


class PackedInputs:
    """A layout's obstacle inputs packed for a compiled backend, and its output buffers.

    ``obuf`` holds the obstacle poses (4 rows each), then the linear and the angular
    velocities (flat, ``twist``): the layout ``_sd_estimator`` and ``_coal_pairs`` read.
    """

    def __init__(self, layout: Layout) -> None:
        self.layout = layout
        self.key = list(layout.key[1])
        self.n_seg, self.n_obs = layout.n_seg, layout.n_obs
        n = self.n_obs
        # the poses, then the linear and the angular velocities (views of one buffer)
        self.obuf = np.zeros((4 * n + (6 * n + 3) // 4, 4))
        self.poses = self.obuf[:4 * n]
        self.twist = self.obuf[4 * n:].reshape(-1)[:6 * n]
        self.poses4 = self.poses.reshape(n, 4, 4)  # views for `tick_packed` callers
        self.twist2 = self.twist.reshape(2 * n, 3)
        self.use_twist = False
        self.rho = np.zeros(self.n_obs)
        self.rho_value: float | None = None  # the scalar range in self.rho
        self.rho_mode = _sdl.RHO_NONE
        self.n_pairs = self.n_seg * self.n_obs
        self.out = (np.empty((self.n_pairs, _sdl.OUT_COLS)),   # `tick_packed` buffers
                    np.empty((self.n_pairs, 2), dtype=np.int64))

    def same_key(self, key: list[tuple[int, Shape]]) -> bool:
        """Whether ``key`` is this layout's obstacle set.

        An equal list is adopted, so that the next call with it is an identity check.
        """
        if key is self.key:
            return True
        if key != self.key:
            return False
        self.key = key
        return True

    def ranges(self, rho: float | np.ndarray) -> np.ndarray:
        """Range per obstacle (and the broad-phase mode in ``rho_mode``)."""
        if (type(rho) is np.ndarray and rho.shape == (self.n_obs,) and rho.dtype == np.float64
                and rho.flags.c_contiguous):   # the controller's per-obstacle ranges
            self.rho_value = None
            self.rho_mode = _sdl.RHO_ARRAY
            return rho
        if type(rho) is float or np.ndim(rho) == 0:
            v = float(rho)  # type: ignore[arg-type]
            if v != self.rho_value:
                self.rho.fill(v)
                self.rho_value = v if v == v else None
                self.rho_mode = _sdl.RHO_NONE if math.isinf(v) else _sdl.RHO_SCALAR
            return self.rho
        arr = np.ascontiguousarray(rho, dtype=float).reshape(-1)
        if arr.shape != (self.n_obs,):
            raise DistanceInputError(_range_message(self.n_obs, rho))
        self.rho_value = None
        self.rho_mode = _sdl.RHO_ARRAY
        return arr


def pair_distances(kl: PackedInputs, out: np.ndarray, flags: np.ndarray) -> PairDistances:
    """`PairDistances` (views) of a compiled tick's output rows and flags."""
    return PairDistances(out[:, 0], out[:, 1:4], out[:, 4:7], out[:, 7:10],
                         kl.layout.out_seg, kl.layout.out_obs, flags[:, 0], flags[:, 1],
                         flags[:, 2], out[:, 10:13])


class PackedBackend:
    """The per-tick interface shared by both backends, on packed inputs (:class:`PackedInputs`).

    A subclass provides the packed layout of an obstacle set (``_pack``), one compiled tick
    over every pair (``_tick_all``) and one over the pairs within range (``_tick_near``).
    """

    def __init__(self, config: DistanceConfig) -> None:
        """A backend with no layout yet (made on the first tick)."""
        self.config = config
        self._kl: PackedInputs | None = None

    def reset(self) -> None:
        """Forget the packed layout (and any warm starts)."""
        self._kl = None

    def update(self, seg_a: np.ndarray, seg_b: np.ndarray, radius: np.ndarray,
               obstacles: Sequence[PosedObstacle], *,
               rho_max_m: float | np.ndarray | None = None) -> PairDistances:
        """Advance one control tick and report all pair distances.

        Args:
            seg_a: (S, 3) segment start points, world [m].
            seg_b: (S, 3) segment end points, world [m].
            radius: (S,) capsule radii [m].
            obstacles: posed obstacles (ids stable over time).
            rho_max_m: broad-phase range, one value or one per obstacle [m]; None: the
                config's ``rho_max_m``. Pairs beyond it report the bounding-sphere lower
                bound and ``evaluated = False`` (the estimator keeps their warm start).

        Returns:
            :class:`PairDistances` over S x len(obstacles) pairs.
        """
        rho = self.config.rho_max_m if rho_max_m is None else rho_max_m
        kl, a, b, r, rho_arr = self._kernel_inputs(seg_a, seg_b, radius, obstacles, rho, True)
        if kl is None:
            return empty_pairs(a.shape[0], 0)
        return self._tick_all(kl, a, b, r, rho_arr, rho)

    def near(self, seg_a: np.ndarray, seg_b: np.ndarray, radius: np.ndarray,
             obstacles: Sequence[PosedObstacle], range_m: float | np.ndarray, *,
             velocities: bool = True) -> NearPairs:
        """Only the pairs within their obstacle's range (the controller's per-tick call).

        Same distances as :meth:`update` with ``rho_max_m = range_m``, but only the pairs
        within range are returned; the others enter ``min_distance_m`` (with their
        broad-phase lower bound where they were not evaluated).

        Args:
            seg_a: (S, 3) segment start points, world [m].
            seg_b: (S, 3) segment end points, world [m].
            radius: (S,) capsule radii [m].
            obstacles: posed obstacles.
            range_m: influence distance, one value or one per obstacle [m].
            velocities: fill ``point_obstacle_velocity`` (else zeros).
        """
        kl, a, b, r, rho_arr = self._kernel_inputs(seg_a, seg_b, radius, obstacles, range_m,
                                                   velocities)
        if kl is None:
            return _near_empty(math.inf)
        return _near_pairs(*self._tick_near(kl, a, b, r, rho_arr, range_m))

    def _kernel_layout(self, seg_a: np.ndarray, seg_b: np.ndarray, radius: np.ndarray,
                       key: list[tuple[int, Shape]],
                       obstacles: Sequence[PosedObstacle] | None = None) -> tuple:
        """Checked segments and the packed layout of the obstacle set ``key``.

        A new layout if the set changed (``obstacles``: the objects of key, else stand-ins
        are made from key).

        Returns:
            (packed layout or None without obstacles, a, b, r).
        """
        a = np.ascontiguousarray(seg_a, dtype=float)
        b = np.ascontiguousarray(seg_b, dtype=float)
        r = np.ascontiguousarray(radius, dtype=float).reshape(-1)
        shape = a.shape
        if shape != b.shape or shape != (r.shape[0], 3):
            raise DistanceInputError(f'seg_a, seg_b must be (S, 3) and radius (S,), got '
                                     f'{a.shape}, {b.shape}, {r.shape}')
        if not key:
            check_segments(a, b, r)
            return None, a, b, r
        kl = self._kl
        if kl is None or kl.n_seg != a.shape[0] or not kl.same_key(key):
            check_segments(a, b, r)  # before the relayout, as the reference
            kl = self._relayout_packed(a.shape[0], key, obstacles)
        return kl, a, b, r

    def _relayout_packed(self, n_seg: int, key: list[tuple[int, Shape]],
                         obstacles: Sequence[PosedObstacle] | None) -> PackedInputs:
        if obstacles is None:
            obstacles = [PosedObstacle(i, shape, _EYE4) for i, shape in key]
        new = self._pack(Layout(n_seg, obstacles), self._kl)
        new.key = key
        self._kl = new
        return new

    def packed(self, n_seg: int, key: list[tuple[int, Shape]]) -> PackedInputs:
        """The packed inputs of obstacle set ``key`` for a caller that fills them itself.

        Write the tick's obstacle poses into ``poses4`` (N, 4, 4), the ranges into ``rho``
        (N,) and, if any, the linear then angular velocities into ``twist2`` (2N, 3), then
        call :meth:`tick_packed`: no copies and no per-tick checks beyond the kernel's
        (finite inputs). The object stays valid while ``key`` (same list, or equal) and
        ``n_seg`` stay; a new one is made (warm starts carried over) when they change.
        """
        kl = self._kl
        if kl is None or kl.n_seg != n_seg or not kl.same_key(key):
            kl = self._relayout_packed(n_seg, key, None)
        return kl

    def tick_packed(self, kl: PackedInputs, seg_a: np.ndarray, seg_b: np.ndarray,
                    radius: np.ndarray, use_twist: bool) -> tuple[np.ndarray, np.ndarray, float]:
        """The pairs within range of the inputs written into :meth:`packed`'s buffers.

        Args:
            kl: the object :meth:`packed` returned for this tick.
            seg_a: (S, 3) C-contiguous float64 segment start points, world [m].
            seg_b: (S, 3) C-contiguous float64 segment end points, world [m].
            radius: (S,) C-contiguous float64 capsule radii [m].
            use_twist: ``twist2`` holds the obstacle velocities (else zero velocities).

        Returns:
            (rows (K, NEAR_COLS): distance, point_robot (3), point_obstacle (3), normal (3),
            point_obstacle_velocity (3) (the NEAR_* columns); index (K, 2): segment,
            obstacle; min_distance_m). The arrays are views of buffers that the next call
            overwrites.
        """
        kl.use_twist = use_twist
        kl.rho_mode = _sdl.RHO_ARRAY
        kl.rho_value = None
        return self._tick_near(kl, seg_a, seg_b, radius, kl.rho, kl.rho, kl.out)

    def _kernel_inputs(self, seg_a: np.ndarray, seg_b: np.ndarray, radius: np.ndarray,
                       obstacles: Sequence[PosedObstacle], rho: float | np.ndarray,
                       velocities: bool) -> tuple:
        """Checked segments, the packed layout (relayout if needed), poses, twists, ranges.

        Returns:
            (packed layout or None without obstacles, a, b, r, range per obstacle).
        """
        kl = self._kl
        in_cxx = _pack_obstacles is not None and type(obstacles) is list
        packed = -1
        if kl is not None and in_cxx:
            # the obstacle set of the last tick: pack (C++ checks the ids and shapes)
            packed = _pack_obstacles(obstacles, kl.obuf, kl.key)
            if packed >= 0:
                same, a, b, r = self._kernel_layout(seg_a, seg_b, radius, kl.key)
                if same is not kl:  # another segment count: packed into the old layout
                    packed = -1
        if packed < 0:
            kl, a, b, r = self._kernel_layout(seg_a, seg_b, radius,
                                              list(map(_GET_ID_SHAPE, obstacles)), obstacles)
            if kl is None:
                return None, a, b, r, None
            if in_cxx:
                packed = _pack_obstacles(obstacles, kl.obuf)
        if packed >= 0:  # every pose and velocity was a float64 array: packed in C++
            kl.use_twist = velocities and packed == 1
            return kl, a, b, r, kl.ranges(rho)
        np.concatenate(list(map(_GET_POSE, obstacles)), out=kl.poses)
        kl.use_twist = False
        if velocities:
            # linear velocities of all obstacles, then their angular velocities
            tw = list(map(_GET_LIN, obstacles)) + list(map(_GET_ANG, obstacles))
            try:
                np.concatenate(tw, out=kl.twist)
                kl.use_twist = True
            except ValueError:  # some not given (None)
                given = [x is not None for x in tw]
                if any(given):
                    np.concatenate([x if g else _Z3 for x, g in zip(tw, given)], out=kl.twist)
                    kl.use_twist = True
        return kl, a, b, r, kl.ranges(rho)

    def _raise(self, err: int, rho: object) -> None:
        if err == _sdl.ERR_RHO:
            raise DistanceInputError(_range_message(self._kl.n_obs, rho))  # type: ignore
        raise DistanceInputError(_KERNEL_ERRORS[err])

    def _pack(self, layout: Layout, old: PackedInputs | None) -> PackedInputs:
        raise NotImplementedError

    def _tick_all(self, kl, a: np.ndarray, b: np.ndarray, r: np.ndarray,
                  rho_arr: np.ndarray, rho: object) -> PairDistances:
        raise NotImplementedError

    def _tick_near(self, kl, a: np.ndarray, b: np.ndarray, r: np.ndarray,
                   rho_arr: np.ndarray, range_m: object,
                   buffers: tuple[np.ndarray, np.ndarray] | None = None
                   ) -> tuple[np.ndarray, np.ndarray, float]:
        raise NotImplementedError
