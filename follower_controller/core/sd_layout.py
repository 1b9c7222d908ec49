"""The arrays the steepest-descent kernels read and write, and their packing (thesis ch. 4).

:func:`pack_layout` packs a layout's convex parts once per obstacle set; per tick only the
poses and velocities are written (``obuf``), then :mod:`.sd_kernel` runs.

Array layouts (column offsets are the ``C_*`` / ``S_*`` constants):

* ``lay_f`` (K + C, LAY_F_COLS), ``lay_i`` (K + C, LAY_I_COLS): rows 0..K-1 describe the
  convex parts, rows K.. the children of composite parts;
* ``state`` (S K, STATE_COLS): per row the warm-start state (psi, psi_prev, n_prev, kappa,
  trust, step_prev, accel, d_prev, penetrating, initialised; in the part frame) and the
  row's outputs of the last tick;
* ``obuf`` (4 N + ceil(6 N / 4), 4): the obstacle poses (rows 0..4N-1), then their linear
  velocities (3 N) and angular velocities (3 N), flat;
* ``work`` (K + 1 + max children + S N, WORK_COLS): work memory of the kernels;
* ``cfg`` (CFG_LEN,): the estimator settings and the counters of the last tick.
"""

from __future__ import annotations

import math

import numpy as np

from cell.core.obstacles import (
    Box, Composite, Cylinder, Ellipsoid, HalfSpace, Sphere, Superellipsoid)
from follower_controller.core.shapes import QuadricBatch, SuperellipsoidBatch, is_quadric

# the estimator's constants (see sd_distance's docstring)
KAPPA_MAX_PER_M = 1e4
KINK_COS = 0.9
WRONG_SIDE_M = 1e-4
ACCEL_COS = 0.95
ACCEL_MAX = 64.0
ACCEL_MIN_M = 1e-4
TRUST_MIN_RATIO = 1e-3

KIND_HALF, KIND_QUAD, KIND_SUPER, KIND_GENERIC = 0, 1, 2, 3
CHILD_HALF, CHILD_SPHERE, CHILD_ELLIPSOID, CHILD_SUPER, CHILD_BOX, CHILD_CYLINDER = range(6)

# lay_f columns of a part row
C_LOCAL = 0  # 16: composed local pose (row-major), identity if none
C_CENTRE = 16  # 3: bounding-sphere centre (part frame)
C_RADIUS = 19  # bounding-sphere radius (0 for unbounded parts)
C_QW = 20  # 9: quadric term weights w_kj (term-major)
C_QC = 29  # 3: term coefficients (fold factor included)
C_QB = 32  # 3: term biases
C_QS = 35  # 3: term sizes (smallest semi-axis)
C_QA = 38  # 9: term axes (unit axis of the smallest semi-axis, term-major)
C_SIA = 47  # 3: superellipsoid 1 / a
C_SSC = 50  # superellipsoid scale min(a)
C_SP1 = 51  # 2 / e1
C_SP2 = 52  # 2 / e2
C_SAX = 53  # 3: superellipsoid fallback axis
# lay_f columns of a child row (composites)
C_CR = 0  # 9: child rotation in the part frame (row-major)
C_CP = 9  # 3: child position
C_CPAR = 12  # up to 5 shape parameters
LAY_F_COLS = 56
# lay_i columns: part rows (obstacle index, kind, composed, first child row, n children,
# n quadric terms), child rows (child type)
I_OBS, I_KIND, I_COMPOSED, I_CHILD0, I_NCHILD, I_NTERM = range(6)
LAY_I_COLS = 6

# state columns
S_PSI = 0
S_PSI_PREV = 3
S_N_PREV = 6
S_KAPPA = 9
S_TRUST = 10
S_STEP_PREV = 11
S_ACCEL = 14
S_D_PREV = 15
S_PEN = 16
S_INIT = 17
S_OUT_D = 18  # distance to the axis
S_OUT_PR = 19  # 3: point on the axis (world)
S_OUT_PO = 22  # 3: point on the obstacle (world)
S_OUT_N = 25  # 3: normal (world)
S_OUT_CONV = 28
S_OUT_EVAL = 29
S_OUT_PEN = 30
STATE_COLS = 31

# cfg entries
CFG_H1, CFG_H2, CFG_COLD_STEP, CFG_COLD_ITER, CFG_ITER, CFG_TOL, CFG_CONTACT = range(7)
CFG_N_SEG, CFG_N_OBS, CFG_N_PARTS, CFG_SIMPLE, CFG_RHO_MODE, CFG_TWIST = range(7, 13)
CFG_MAX_CHILD = 13
# outputs of the last tick: error code, pairs checked for penetration / cold-started /
# restarted (far side), near() pair count
CFG_ERROR, CFG_PEN_CHECKS, CFG_COLD, CFG_RESTARTS, CFG_COUNT = range(14, 19)
CFG_LEN = 19
WORK_COLS = 24  # work rows: part placements (K), descent scratch (1), children (max), pairs
RHO_NONE, RHO_SCALAR, RHO_ARRAY = 0, 1, 2
ERR_SEGMENTS, ERR_RADIUS, ERR_POSES, ERR_RHO = 1, 2, 3, 4
OUT_COLS = 13  # output float columns: d, p_rob 3, p_obs 3, normal 3, velocity 3
# their offsets: distance, point_robot, point_obstacle, normal, point_obstacle_velocity
OUT_D, OUT_P_ROBOT, OUT_P_OBSTACLE, OUT_NORMAL, OUT_VELOCITY = 0, 1, 4, 7, 10


def _pack_part(lf: np.ndarray, li: np.ndarray, k: int, part, child_rows: list) -> None:
    """Row k of lay_f / lay_i: a convex part (its children are appended to child_rows)."""
    shape = part.shape
    li[k, I_OBS] = part.obs_index
    local = np.eye(4) if part.local_pose is None else np.asarray(part.local_pose, float)
    li[k, I_COMPOSED] = part.local_pose is not None
    lf[k, C_LOCAL:C_LOCAL + 16] = local.reshape(-1)
    lf[k, C_CENTRE:C_CENTRE + 3] = part.centre
    lf[k, C_RADIUS] = part.radius if math.isfinite(part.radius) else 0.0
    if isinstance(shape, HalfSpace):
        li[k, I_KIND] = KIND_HALF
    elif is_quadric(shape):
        li[k, I_KIND] = KIND_QUAD
        qb = QuadricBatch([shape])
        lf[k, C_QW:C_QW + 9] = qb.weight[0].reshape(-1)
        lf[k, C_QC:C_QC + 3] = qb.coef[0]
        lf[k, C_QB:C_QB + 3] = qb.bias[0]
        lf[k, C_QS:C_QS + 3] = qb.size[0]
        lf[k, C_QA:C_QA + 9] = qb.axis[0].reshape(-1)
        li[k, I_NTERM] = int(np.count_nonzero(qb.coef[0] > 0.0))
    elif isinstance(shape, Superellipsoid):
        li[k, I_KIND] = KIND_SUPER
        sb = SuperellipsoidBatch([shape])
        lf[k, C_SIA:C_SIA + 3] = sb.inv_a[0]
        lf[k, C_SSC] = sb.scale[0]
        lf[k, C_SP1] = sb.p1[0]
        lf[k, C_SP2] = sb.p2[0]
        lf[k, C_SAX:C_SAX + 3] = sb.axis[0]
    elif isinstance(shape, Composite) and shape.op == 'intersection':
        li[k, I_KIND] = KIND_GENERIC
        li[k, I_NCHILD] = len(shape.children)
        for child, pose in shape.children:
            child_rows.append((child, np.array(pose, dtype=float)))
    else:
        raise TypeError(f'not a convex part: {shape!r}')


def _pack_child(lf: np.ndarray, li: np.ndarray, c: int, child, pose: np.ndarray) -> None:
    """Row c of lay_f / lay_i: a primitive child of an intersection composite."""
    lf[c, C_CR:C_CR + 9] = pose[:3, :3].reshape(-1)
    lf[c, C_CP:C_CP + 3] = pose[:3, 3]
    par = lf[c, C_CPAR:C_CPAR + 5]
    if isinstance(child, HalfSpace):
        li[c, 0] = CHILD_HALF
    elif isinstance(child, Sphere):
        li[c, 0] = CHILD_SPHERE
        par[0] = child.radius_m
    elif isinstance(child, Ellipsoid):
        li[c, 0] = CHILD_ELLIPSOID
        par[:3] = child.semi_axes_m
    elif isinstance(child, Superellipsoid):
        li[c, 0] = CHILD_SUPER
        par[:3] = child.semi_axes_m
        par[3], par[4] = child.e1, child.e2
    elif isinstance(child, Box):
        li[c, 0] = CHILD_BOX
        par[:3] = child.size_m
    elif isinstance(child, Cylinder):
        li[c, 0] = CHILD_CYLINDER
        par[0], par[1] = child.radius_m, child.height_m
    else:
        raise TypeError(f'not a primitive: {child!r}')


def pack_layout(parts, n_seg: int, n_obs: int, cfg_values: dict) -> tuple[np.ndarray, ...]:
    """Flat arrays of a layout's convex parts (see the module docstring).

    Args:
        parts: the layout's parts (``distance_packing.Part``: obs_index, shape, local_pose,
            centre, radius), obstacle-major.
        n_seg: number of segments.
        n_obs: number of obstacles.
        cfg_values: h1, h2, cold_step, cold_iter, iter, tol, contact [SI].

    Returns:
        (lay_f, lay_i, cfg).
    """
    child_rows: list[tuple[object, np.ndarray]] = []
    n_parts = len(parts)
    n_child = sum(len(p.shape.children) for p in parts if isinstance(p.shape, Composite))
    lf = np.zeros((n_parts + n_child, LAY_F_COLS))
    li = np.zeros((n_parts + n_child, LAY_I_COLS), dtype=np.int64)
    for k, part in enumerate(parts):
        first_child = n_parts + len(child_rows)
        _pack_part(lf, li, k, part, child_rows)
        if li[k, I_KIND] == KIND_GENERIC:
            li[k, I_CHILD0] = first_child
    for i, (child, pose) in enumerate(child_rows):
        _pack_child(lf, li, n_parts + i, child, pose)
    cfg = np.zeros(CFG_LEN)
    cfg[CFG_H1] = cfg_values['h1']
    cfg[CFG_H2] = cfg_values['h2']
    cfg[CFG_COLD_STEP] = cfg_values['cold_step']
    cfg[CFG_COLD_ITER] = cfg_values['cold_iter']
    cfg[CFG_ITER] = cfg_values['iter']
    cfg[CFG_TOL] = cfg_values['tol']
    cfg[CFG_CONTACT] = cfg_values['contact']
    cfg[CFG_N_SEG] = n_seg
    cfg[CFG_N_OBS] = n_obs
    cfg[CFG_N_PARTS] = n_parts
    cfg[CFG_SIMPLE] = n_parts == n_obs
    cfg[CFG_MAX_CHILD] = max(1, int(li[:n_parts, I_NCHILD].max(initial=0)))
    return lf, li, cfg
