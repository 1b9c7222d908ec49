"""Exact signed distances with coal (GJK, EPA for penetration): the ``coal`` backend.

The distance between a capsule (length 0 for a zero-length segment) and each convex part
(:mod:`cell.core.coal_geometry`: primitives exact, superellipsoids and intersections as
inscribed convex meshes), with the closed form for half-spaces. Each tick is one call into
the C++ extension ``_coal_pairs`` (``_coal_pairs.cpp``, built by ``pip install -e .``): the
broad phase, coal's distance for every pair within range (GJK warm-started per pair from
its last result), the axis witness points, the min over parts and the point velocities,
written into numpy buffers, so no coal result crosses into Python one attribute at a time.
The oracle of ``test/test_coal_pairs.py`` evaluates the same pairs through one
``pin.GeometryModel`` (``test/coal_reference.py``).
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np
import pinocchio as pin

from cell.core import coal_geometry
from cell.core.obstacles import Shape
from follower_controller.core import sd_layout as _sdl
from follower_controller.core.distance_packing import (
    _coal_pairs, COAL_PAIRS_IMPORT_ERROR, Layout, PackedBackend, PackedInputs)
from follower_controller.core.distance_types import (
    DistanceConfig, DistanceError, PairDistances, PosedObstacle)


def capsule_placement(a_local: np.ndarray, b_local: np.ndarray) -> tuple[pin.SE3, float]:
    """Placement (coal capsule: axis = local z, centred) of the segment a -> b, and its length.

    Args:
        a_local: (3,) start point in the frame the placement is expressed in [m].
        b_local: (3,) end point [m].
    """
    a = np.asarray(a_local, dtype=float)
    b = np.asarray(b_local, dtype=float)
    d0, d1, d2 = (b - a).tolist()
    length = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
    return pin.SE3(np.array(_rotation_z_to_rows(d0, d1, d2, length)), 0.5 * (a + b)), length


def _rotation_z_to_rows(d0: float, d1: float, d2: float, length: float) -> list[list[float]]:
    """Rows of the rotation taking +z to d / |d| (identity for zero length).

    The shortest arc, ``R = I + [v]x + [v]x^2 / (1 + c)`` with ``v = z x u``, ``c = u_z``
    (u = d / |d|); ``diag(1, -1, -1)`` when u is close to -z.
    """
    if length <= 1e-12:
        return [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
    ux, uy, uz = d0 / length, d1 / length, d2 / length
    if uz < -1.0 + 1e-9:
        return [[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]]
    k = 1.0 / (1.0 + uz)
    kx = ux * k
    return [[1.0 - ux * kx, -uy * kx, ux], [-uy * kx, 1.0 - uy * uy * k, uy], [-ux, -uy, uz]]


class _CoalLayout(PackedInputs):
    """A layout packed for ``_coal_pairs.PairSet``: the convex parts as coal geometry."""

    def __init__(self, layout: Layout) -> None:
        super().__init__(layout)
        if _coal_pairs is None:
            raise DistanceError(
                'the compiled coal pair batch (follower_controller/core/_coal_pairs.cpp) is '
                f'not built ({COAL_PAIRS_IMPORT_ERROR}); scripts/bootstrap.sh builds it '
                '(pip install -e .)')
        specs = [coal_geometry.part_spec(p.shape) for p in layout.parts]
        eye = np.eye(4)
        self.pairs = _coal_pairs.PairSet(
            np.array([sp.kind for sp in specs], dtype=np.int64).reshape(-1),
            np.array([sp.params for sp in specs], dtype=float).reshape(-1, 4),
            np.array([eye if p.local_pose is None else p.local_pose
                      for p in layout.parts], dtype=float).reshape(-1, 4, 4),
            layout.part_obs.astype(np.int64), np.ascontiguousarray(layout.centre_local),
            np.ascontiguousarray(layout.radius, dtype=float), [sp.mesh for sp in specs],
            layout.n_obs)


class CoalDistance(PackedBackend):
    """Exact signed distances with coal (GJK/EPA) between capsules and convex parts.

    Each tick is one call into ``_coal_pairs`` (C++): bounding-sphere broad phase, coal's
    distance for every pair within range, the axis witness points, min over parts, point
    velocities, written into numpy buffers.
    """

    def __init__(self, config: DistanceConfig | None = None) -> None:
        """Create the backend (geometry is built on the first update)."""
        super().__init__(config or DistanceConfig(distance_backend='coal'))
        self._bound_radius: np.ndarray | None = None

    def bind_robot(self, model: pin.Model, data: pin.Data, joints: Sequence[int],
                   placements: Sequence[pin.SE3], radius: np.ndarray,
                   length: np.ndarray) -> None:
        """Fix capsule s on joint ``joints[s]`` at ``placements[s]`` (axis = local z, centred).

        From then on the radii are the bound ones (when ``seg_a`` has one row per bound
        capsule); the capsule axes passed as ``seg_a``, ``seg_b`` are those of the
        configuration in ``data``.

        Args:
            model: the robot's Pinocchio model.
            data: its data (kept current by the caller).
            joints: (S,) parent joint of each capsule.
            placements: (S,) capsule placement in its joint frame.
            radius: (S,) capsule radii [m].
            length: (S,) capsule axis lengths [m].
        """
        del model, data, placements, length  # the axes come in world coordinates
        if len(joints) != np.shape(radius)[0]:
            raise DistanceError(f'bind_robot: {len(joints)} joints but '
                                f'{np.shape(radius)[0]} radii')
        self._bound_radius = np.asarray(radius, dtype=float).copy()
        self.reset()

    def _kernel_layout(self, seg_a: np.ndarray, seg_b: np.ndarray, radius: np.ndarray,
                       key: list[tuple[int, Shape]],
                       obstacles: Sequence[PosedObstacle] | None = None) -> tuple:
        bound = self._bound_radius
        if bound is not None and np.shape(seg_a) == (bound.shape[0], 3):
            radius = bound
        return super()._kernel_layout(seg_a, seg_b, radius, key, obstacles)

    def _pack(self, layout: Layout, old: PackedInputs | None) -> _CoalLayout:
        return _CoalLayout(layout)

    def _tick_all(self, kl: _CoalLayout, a: np.ndarray, b: np.ndarray, r: np.ndarray,
                  rho_arr: np.ndarray, rho: object) -> PairDistances:
        """One `PairSet.update` over every pair."""
        res = kl.pairs.update_result(a, b, r, kl.obuf, kl.use_twist, rho_arr,
                                     kl.rho_mode != _sdl.RHO_NONE, PairDistances,
                                     kl.layout.out_seg, kl.layout.out_obs)
        if type(res) is int:
            self._raise(res, rho)
        return res

    def _tick_near(self, kl: _CoalLayout, a: np.ndarray, b: np.ndarray, r: np.ndarray,
                   rho_arr: np.ndarray, range_m: object,
                   buffers: tuple[np.ndarray, np.ndarray] | None = None
                   ) -> tuple[np.ndarray, np.ndarray, float]:
        """One `PairSet.near`: the (rows, index, min distance) of the pairs within range."""
        if buffers is None:
            n = kl.n_pairs
            out, iout = np.empty((n, _sdl.OUT_COLS)), np.empty((n, 2), dtype=np.int64)
        else:
            out, iout = buffers
        err, k, min_d = kl.pairs.near(a, b, r, kl.obuf, kl.use_twist, rho_arr,
                                      kl.rho_mode != _sdl.RHO_NONE, out, iout)
        if err:
            self._raise(err, range_m)
        return out[:k], iout[:k], min_d
