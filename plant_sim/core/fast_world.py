"""Compiled (numba) kernels of the ground truth's per-tick glue (plant_sim.core).

* `write_placements` (monitor.py): copies both arms' joint positions into the monitor's
  configuration and the poses of the moving obstacles, from the World's motion rows
  (`world.World.motion_rows`), into the placements of their geometry objects, seen through a
  view of the GeometryModel's placements (`monitor._placement_view`): one call instead of
  one `pin.SE3` and one property assignment per moving geometry. Plain copies, so the
  placements hold the very numbers `pin.SE3(R, p)` would.
* `noisy_poses` (camera.py): the camera's noise on every obstacle pose of a frame,
  p + σ_p n_p and Exp(σ_r n_r) R, from the frame's standard normal draws. Rodrigues is the
  camera's former Python float arithmetic; the product Exp R is numpy's 3x3 OpenBLAS gemm as
  its Haswell kernels (also Zen's) sum it, C_ij = 0 + fma(a_i2, b_2j, fma(a_i1, b_1j,
  a_i0 b_0j)) (leader_sim.core.fast_paths explains it; `cell.core.fast_blas.gemm3`), so
  the poses are the same bits.
"""

from __future__ import annotations

import math

from cell.core import numba_cache  # noqa: F401 (first: drops stale kernel caches)
import numba
from numba import float64, int64, types, void
import numpy as np

from cell.core.fast_blas import gemm3 as _gemm3, rodrigues

_JIT = dict(cache=True, error_model='numpy', nogil=True)


_RO = types.Array(float64, 1, 'A', readonly=True)  # (also takes writable arrays)


@numba.njit(void(_RO, _RO, float64[::1], float64[:, ::1], int64[::1], int64[::1],
                 float64[:, :]), **_JIT)
def write_placements(q_f, q_l, q, rows, src, dst, P):  # pragma: no cover (compiled)
    """Set q = (q_f, q_l) and P[dst[m]] = the pose of motion row src[m] (R column major, t).

    Args:
        q_f: follower joint positions [rad].
        q_l: leader joint positions (empty: no leader) [rad].
        q: the monitor's configuration (both arms), overwritten.
        rows: motion rows (World.motion_rows): p (0-2), R (3-11, row major), ...
        src: motion row of each moving geometry.
        dst: its geometry index (the row of P).
        P: (n_geometries, 12) placements, an SE3's memory (Eigen: R column major, then t).
    """
    nf = q_f.shape[0]
    for i in range(nf):
        q[i] = q_f[i]
    for i in range(q_l.shape[0]):
        q[nf + i] = q_l[i]
    for m in range(src.shape[0]):
        j = src[m]
        g = dst[m]
        for r in range(3):
            for c in range(3):
                P[g, 3 * c + r] = rows[j, 3 + 3 * r + c]
            P[g, 9 + r] = rows[j, r]


@numba.njit(void(float64[:, :, ::1], float64[:, ::1], float64, float64, float64[:, :, ::1]),
            **_JIT)
def noisy_poses(T0, d, sigma_p, sigma_r, out):  # pragma: no cover (compiled)
    """out[k] = pose T0[k] with the noise of the draws d[k] (camera module docstring).

    p + d[k, 0:3] σ_p; with σ_r > 0 also R ← Exp([w]×) R, w = d[k, 3:6] σ_r (the identity
    for |w| < 1e-12).
    """
    E = np.empty((3, 3))
    for k in range(T0.shape[0]):
        for i in range(4):
            for j in range(4):
                out[k, i, j] = T0[k, i, j]
        for i in range(3):
            out[k, i, 3] = T0[k, i, 3] + d[k, i] * sigma_p
        if sigma_r > 0.0:
            w0 = d[k, 3] * sigma_r
            w1 = d[k, 4] * sigma_r
            w2 = d[k, 5] * sigma_r
            th = math.sqrt(w0 * w0 + w1 * w1 + w2 * w2)
            if th < 1e-12:
                for i in range(3):
                    for j in range(3):
                        E[i, j] = 1.0 if i == j else 0.0
            else:
                r = rodrigues(w0 / th, w1 / th, w2 / th, th)
                for m in range(9):
                    E[m // 3, m % 3] = r[m]
            _gemm3(E, T0[k, :3, :3], out[k, :3, :3])
