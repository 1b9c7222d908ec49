"""Compiled (numba) kernels of the steepest-descent distance estimator (thesis ch. 4.2-4.4).

One call per control tick does everything :class:`~.distance.SteepestDescentDistance` does
per tick, row by row ((segment, convex part) pairs) on flat float64/int64 arrays packed once
per layout (:func:`pack_layout`): the part placements, the broad phase, the closed-form
half-spaces, for the other parts the cold start, the penetration check, the iterations of
the discretised steepest descent (4.12)-(4.17) with its warm-start state, the readout, the
min over the convex parts of each obstacle, and the obstacle point velocities.

The arithmetic follows the numpy implementation of :mod:`.distance` expression by
expression (the numpy path stays callable as the reference, see ``test_sd_kernel.py``);
the shape functions are those of :mod:`.shapes`:

* quadric parts (sphere, ellipsoid, box, cylinder): the folded terms
  ``t_k = c_k (sum_j w_kj x_j^2 - 1)`` of :class:`~.shapes.QuadricBatch` (Z = max_k t_k);
* superellipsoids: :class:`~.shapes.SuperellipsoidBatch` (the gauge of nested p-norms);
* intersection composites: the Z1 fold (4.4)-(4.5) of their children's functions
  (:func:`~.shapes.evaluate_local`), gradient ``J_beta^T P`` (4.21)-(4.26).

Array layouts (column offsets are the ``_C_*`` / ``_S_*`` constants):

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

from cell.core import numba_cache  # noqa: F401 (first: drops stale kernel caches)
import numba
import numpy as np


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
_C_LOCAL = 0  # 16: composed local pose (row-major), identity if none
_C_CENTRE = 16  # 3: bounding-sphere centre (part frame)
_C_RADIUS = 19  # bounding-sphere radius (0 for unbounded parts)
_C_QW = 20  # 9: quadric term weights w_kj (term-major)
_C_QC = 29  # 3: term coefficients (fold factor included)
_C_QB = 32  # 3: term biases
_C_QS = 35  # 3: term sizes (smallest semi-axis)
_C_QA = 38  # 9: term axes (unit axis of the smallest semi-axis, term-major)
_C_SIA = 47  # 3: superellipsoid 1 / a
_C_SSC = 50  # superellipsoid scale min(a)
_C_SP1 = 51  # 2 / e1
_C_SP2 = 52  # 2 / e2
_C_SAX = 53  # 3: superellipsoid fallback axis
# lay_f columns of a child row (composites)
_C_CR = 0  # 9: child rotation in the part frame (row-major)
_C_CP = 9  # 3: child position
_C_CPAR = 12  # up to 5 shape parameters
LAY_F_COLS = 56
# lay_i columns: part rows (obstacle index, kind, composed, first child row, n children,
# n quadric terms), child rows (child type)
_I_OBS, _I_KIND, _I_COMPOSED, _I_CHILD0, _I_NCHILD, _I_NTERM = range(6)
LAY_I_COLS = 6

# state columns
_S_PSI = 0
_S_PSI_PREV = 3
_S_N_PREV = 6
_S_KAPPA = 9
_S_TRUST = 10
_S_STEP_PREV = 11
_S_ACCEL = 14
_S_D_PREV = 15
_S_PEN = 16
_S_INIT = 17
_S_OUT_D = 18  # distance to the axis
_S_OUT_PR = 19  # 3: point on the axis (world)
_S_OUT_PO = 22  # 3: point on the obstacle (world)
_S_OUT_N = 25  # 3: normal (world)
_S_OUT_CONV = 28
_S_OUT_EVAL = 29
_S_OUT_PEN = 30
STATE_COLS = 31
STATE_FIELDS = (('psi', 0, 3), ('psi_prev', 3, 3), ('n_prev', 6, 3), ('kappa', 9, 1),
                ('trust', 10, 1), ('step_prev', 11, 3), ('accel', 14, 1), ('d_prev', 15, 1),
                ('penetrating', 16, 1), ('initialised', 17, 1))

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

_GOLDEN = (math.sqrt(5.0) - 1.0) / 2.0
_INF = math.inf

# no NRT: every array is passed in (no allocation, no reference counting in the kernels)
_jit = numba.njit(cache=True, nogil=True, error_model='numpy', _nrt=False)


# --------------------------------------------------------------------------------------------
# shape functions (shapes.py), one point


@_jit
def _dot(a0, a1, a2, b0, b1, b2):
    """Dot product a . b of two 3-vectors given by their components."""
    return a0 * b0 + a1 * b1 + a2 * b2


@_jit
def _sign(x):
    if x > 0.0:
        return 1.0
    if x < 0.0:
        return -1.0
    return 0.0


@_jit
def _quad_terms(lf, k, x, y, z):
    """Quadric forms q_k and folded terms t_k of part k (QuadricBatch.evaluate_terms)."""
    xx, yy, zz = x * x, y * y, z * z
    q0 = _dot(lf[k, _C_QW], lf[k, _C_QW + 1], lf[k, _C_QW + 2], xx, yy, zz)
    q1 = _dot(lf[k, _C_QW + 3], lf[k, _C_QW + 4], lf[k, _C_QW + 5], xx, yy, zz)
    q2 = _dot(lf[k, _C_QW + 6], lf[k, _C_QW + 7], lf[k, _C_QW + 8], xx, yy, zz)
    t0 = q0 * lf[k, _C_QC] + lf[k, _C_QB]
    t1 = q1 * lf[k, _C_QC + 1] + lf[k, _C_QB + 1]
    t2 = q2 * lf[k, _C_QC + 2] + lf[k, _C_QB + 2]
    return q0, q1, q2, t0, t1, t2


@_jit
def _argmax3(t0, t1, t2):
    i, m = 0, t0
    if t1 > m:
        i, m = 1, t1
    if t2 > m:
        i = 2
    return i


@_jit
def _pnorm(a, b, p):
    """p-norm of (a, b) >= 0 and its partials (shapes._pnorm_grad_rows)."""
    m = max(a, b)
    if m > 0.0:
        ta, tb = a / m, b / m
        n = (ta ** p + tb ** p) ** (1.0 / p)
        pm1 = p - 1.0
        return m * n, (ta / n) ** pm1, (tb / n) ** pm1
    return m * 1.0, 0.0, 0.0


@_jit
def _super_eval(lf, k, x, y, z):
    """Superellipsoid Z and grad Z of part k (SuperellipsoidBatch.evaluate)."""
    i0, i1, i2 = lf[k, _C_SIA], lf[k, _C_SIA + 1], lf[k, _C_SIA + 2]
    r, dr1, dr2 = _pnorm(abs(x) * i0, abs(y) * i1, lf[k, _C_SP2])
    g, dgr, dg3 = _pnorm(r, abs(z) * i2, lf[k, _C_SP1])
    s = lf[k, _C_SSC]
    sg = s * g
    return (0.5 * s * (g * g - 1.0), sg * (dgr * dr1 * _sign(x) * i0),
            sg * (dgr * dr2 * _sign(y) * i1), sg * (dg3 * _sign(z) * i2))


@_jit
def _fold_weights2(b0, b1):
    """Z1(b0, b1) and its partials (4.21-4.26, shapes.composition_weights)."""
    diff = b0 - b1
    phi = 1.0 + _sign(diff)
    return b0 + b1 + abs(diff), phi, 2.0 - phi


@_jit
def _primitive_eval(lf, li, c, x, y, z):
    """Z and grad Z of the primitive child row c at a point of its frame (evaluate_local)."""
    kind = li[c, 0]
    if kind == CHILD_HALF:
        return z, 0.0, 0.0, 1.0
    if kind == CHILD_SPHERE or kind == CHILD_ELLIPSOID:
        if kind == CHILD_SPHERE:
            rr = lf[c, _C_CPAR]
            i0 = 1.0 / (rr * rr)
            i1, i2, s = i0, i0, rr
        else:
            a0, a1, a2 = lf[c, _C_CPAR], lf[c, _C_CPAR + 1], lf[c, _C_CPAR + 2]
            i0, i1, i2 = 1.0 / (a0 * a0), 1.0 / (a1 * a1), 1.0 / (a2 * a2)
            s = min(a0, min(a1, a2))
        q = x * x * i0 + y * y * i1 + z * z * i2
        return 0.5 * s * (q - 1.0), s * x * i0, s * y * i1, s * z * i2
    if kind == CHILD_SUPER:
        a0, a1, a2 = lf[c, _C_CPAR], lf[c, _C_CPAR + 1], lf[c, _C_CPAR + 2]
        s = min(a0, min(a1, a2))
        p1, p2 = 2.0 / lf[c, _C_CPAR + 3], 2.0 / lf[c, _C_CPAR + 4]
        r, dr1, dr2 = _pnorm(abs(x) / a0, abs(y) / a1, p2)
        g, dgr, dg3 = _pnorm(r, abs(z) / a2, p1)
        sg = s * g
        return (0.5 * s * (g * g - 1.0), sg * (dgr * dr1 * _sign(x) / a0),
                sg * (dgr * dr2 * _sign(y) / a1), sg * (dg3 * _sign(z) / a2))
    if kind == CHILD_BOX:
        h0, h1, h2 = 0.5 * lf[c, _C_CPAR], 0.5 * lf[c, _C_CPAR + 1], 0.5 * lf[c, _C_CPAR + 2]
        b0 = (x * x - h0 * h0) / (2.0 * h0)
        b1 = (y * y - h1 * h1) / (2.0 * h1)
        b2 = (z * z - h2 * h2) / (2.0 * h2)
        diff1 = b1 - b2
        phi1 = 1.0 + _sign(diff1)
        acc = b1 + b2 + abs(diff1)
        diff0 = b0 - acc
        phi0 = 1.0 + _sign(diff0)
        acc = b0 + acc + abs(diff0)
        p0 = phi0
        carry = 2.0 - phi0
        p1 = phi1 * carry
        p2 = carry * (2.0 - phi1)
        return acc, p0 * (x / h0), p1 * (y / h1), p2 * (z / h2)
    # cylinder: Z1(radial, slab)
    rr = lf[c, _C_CPAR]
    hh = 0.5 * lf[c, _C_CPAR + 1]
    i0 = 1.0 / (rr * rr)
    q = (x * x + y * y) * i0
    br = 0.5 * rr * (q - 1.0)
    bz = (z * z - hh * hh) / (2.0 * hh)
    zz, pr, pz = _fold_weights2(br, bz)
    return zz, pr * (rr * x * i0), pr * (rr * y * i0), pz * (z / hh)


@_jit
def _row_dot(lf, c, j0, step, x, y, z):
    """x lf[c, j0] + y lf[c, j0 + step] + z lf[c, j0 + 2 step]: a row or column of R times v."""
    return x * lf[c, j0] + y * lf[c, j0 + step] + z * lf[c, j0 + 2 * step]


@_jit
def _generic_eval(lf, li, k, x, y, z, scratch):
    """Z and grad Z of an intersection composite part: the Z1 fold of its children (4.4)."""
    c0 = li[k, _I_CHILD0]
    nc = li[k, _I_NCHILD]
    for i in range(nc):
        c = c0 + i
        ux, uy, uz = x - lf[c, _C_CP], y - lf[c, _C_CP + 1], z - lf[c, _C_CP + 2]
        # local = (x - p) @ R, gradient @ R^T
        lx = _row_dot(lf, c, _C_CR, 3, ux, uy, uz)
        ly = _row_dot(lf, c, _C_CR + 1, 3, ux, uy, uz)
        lz = _row_dot(lf, c, _C_CR + 2, 3, ux, uy, uz)
        v, gx, gy, gz = _primitive_eval(lf, li, c, lx, ly, lz)
        scratch[i, 0] = v
        scratch[i, 1] = _row_dot(lf, c, _C_CR, 1, gx, gy, gz)
        scratch[i, 2] = _row_dot(lf, c, _C_CR + 3, 1, gx, gy, gz)
        scratch[i, 3] = _row_dot(lf, c, _C_CR + 6, 1, gx, gy, gz)
    # right fold: phi_i = 1 + sign(b_i - Z^{i+1}), stored in column 4
    acc = scratch[nc - 1, 0]
    for i in range(nc - 2, -1, -1):
        diff = scratch[i, 0] - acc
        scratch[i, 4] = 1.0 + _sign(diff)
        acc = scratch[i, 0] + acc + abs(diff)
    carry = 1.0
    gx = gy = gz = 0.0
    for i in range(nc):
        if i < nc - 1:
            p = scratch[i, 4] * carry
            carry = carry * (2.0 - scratch[i, 4])
        else:
            p = carry
        gx += p * scratch[i, 1]
        gy += p * scratch[i, 2]
        gz += p * scratch[i, 3]
    return acc, gx, gy, gz


@_jit
def _value(lf, li, k, kind, x, y, z, scratch):
    """Z of part k at a point of its frame."""
    if kind == KIND_QUAD:
        q0, q1, q2, t0, t1, t2 = _quad_terms(lf, k, x, y, z)
        return max(t0, max(t1, t2))
    if kind == KIND_SUPER:
        return _super_eval(lf, k, x, y, z)[0]
    return _generic_eval(lf, li, k, x, y, z, scratch)[0]


# --------------------------------------------------------------------------------------------
# forces (4.10, 4.13, 4.14) and the discretised descent (4.15-4.17)


@_jit
def _quad_term(lf, k, i, nt, t, px, py, pz):
    """Term i of part k: (|grad t_i|, valid, unit normal n_i, zeta_i = t_i / |grad t_i|).

    Unused slots (i >= nt) are invalid with a zero normal and zeta = -inf.
    """
    if i >= nt:
        return 0.0, False, 0.0, 0.0, 0.0, -_INF
    c2 = 2.0 * lf[k, _C_QC + i]
    gx = c2 * lf[k, _C_QW + 3 * i] * px
    gy = c2 * lf[k, _C_QW + 3 * i + 1] * py
    gz = c2 * lf[k, _C_QW + 3 * i + 2] * pz
    gn = math.sqrt(_dot(gx, gy, gz, gx, gy, gz))
    valid = gn > 1e-12
    safe = gn if valid else 1.0
    return gn, valid, gx / safe, gy / safe, gz / safe, t / safe if valid else -_INF


@_jit
def _tangent_excess(n0, n1, n2, zi, tx, ty, tz):
    """Excess of the tangential step over term i's boundary (tangent-cone clipping)."""
    return max(_dot(n0, n1, n2, tx, ty, tz) - max(-zi, 0.0), 0.0)


@_jit
def _quad_forces(lf, k, nt, px, py, pz, cx, cy, cz, h1, eps, qs):
    """distance._forces_quadric for one row: edges and corners treated exactly.

    The nt used folded terms (sphere, ellipsoid: 1, cylinder: 2, box: 3) are visited; the
    unused slots contribute exact zeros to every sum, so skipping them changes nothing.
    qs (work memory) is not needed by this register-only version.
    """
    q0, q1, q2, t0, t1, t2 = _quad_terms(lf, k, px, py, pz)
    am = _argmax3(t0, t1, t2)
    z = t0 if am == 0 else (t1 if am == 1 else t2)
    fx, fy, fz = cx - px, cy - py, cz - pz
    g0, v0, a0, a1, a2, z0 = _quad_term(lf, k, 0, nt, t0, px, py, pz)
    g1, v1, b0, b1, b2, z1 = _quad_term(lf, k, 1, nt, t1, px, py, pz)
    g2, v2, e0, e1, e2, z2 = _quad_term(lf, k, 2, nt, t2, px, py, pz)
    # the near-active term along which F points most outward (first maximum)
    sel = -1
    best = -_INF
    if z0 >= -eps:
        sel, best = 0, _dot(a0, a1, a2, fx, fy, fz)
    if z1 >= -eps:
        proj = _dot(b0, b1, b2, fx, fy, fz)
        if sel < 0 or proj > best:
            sel, best = 1, proj
    if z2 >= -eps:
        proj = _dot(e0, e1, e2, fx, fy, fz)
        if sel < 0 or proj > best:
            sel, best = 2, proj
    inside = sel < 0
    depth = 0.0
    if inside:  # inside every term: the term with the nearest boundary
        depth = _INF
        sel = 0
        for i in range(nt):
            vi = v0 if i == 0 else (v1 if i == 1 else v2)
            qi = q0 if i == 0 else (q1 if i == 1 else q2)
            if vi or lf[k, _C_QC + i] > 0.0:
                dk = lf[k, _C_QS + i] * (1.0 - math.sqrt(min(qi, 1.0)))
            else:
                dk = _INF
            if dk < depth:
                depth = dk
                sel = i
    if sel == 0:
        nx, ny, nz, gsel = a0, a1, a2, g0
    elif sel == 1:
        nx, ny, nz, gsel = b0, b1, b2, g1
    else:
        nx, ny, nz, gsel = e0, e1, e2, g2
    if gsel <= 1e-12:  # psi at the centre of the selected term: its shortest axis
        ax = lf[k, _C_QA + 3 * sel]
        ay = lf[k, _C_QA + 3 * sel + 1]
        az = lf[k, _C_QA + 3 * sel + 2]
        sgn = -1.0 if _dot(ax, ay, az, fx, fy, fz) > 0.0 else 1.0
        nx, ny, nz = sgn * ax, sgn * ay, sgn * az
        gsel = 1e-12
    fn = _dot(fx, fy, fz, nx, ny, nz)
    tx, ty, tz = fx - fn * nx, fy - fn * ny, fz - fn * nz
    # clip the tangential step at the other terms' boundaries (tangent cone)
    x0 = 0.0 if sel == 0 else _tangent_excess(a0, a1, a2, z0, tx, ty, tz)
    x1 = 0.0 if sel == 1 or nt < 2 else _tangent_excess(b0, b1, b2, z1, tx, ty, tz)
    x2 = 0.0 if sel == 2 or nt < 3 else _tangent_excess(e0, e1, e2, z2, tx, ty, tz)
    ex = x0 * a0 + x1 * b0 + x2 * e0
    ey = x0 * a1 + x1 * b1 + x2 * e1
    ez = x0 * a2 + x1 * b2 + x2 * e2
    tx, ty, tz = tx - ex, ty - ey, tz - ez
    ftn = math.sqrt(_dot(tx, ty, tz, tx, ty, tz))
    m = max(ftn, 1e-300)
    dx, dy, dz = tx / m, ty / m, tz / m
    c2 = 2.0 * lf[k, _C_QC + sel]
    kappa = _dot(c2 * lf[k, _C_QW + 3 * sel], c2 * lf[k, _C_QW + 3 * sel + 1],
                 c2 * lf[k, _C_QW + 3 * sel + 2], dx * dx, dy * dy, dz * dz) / gsel
    if inside:
        rx, ry, rz = -depth * nx, -depth * ny, -depth * nz
    else:  # Newton step of every violated term
        p0 = max(z0, 0.0) if v0 else 0.0
        p1 = max(z1, 0.0) if v1 else 0.0
        p2 = max(z2, 0.0) if v2 else 0.0
        rx = p0 * a0 + p1 * b0 + p2 * e0
        ry = p0 * a1 + p1 * b1 + p2 * e1
        rz = p0 * a2 + p1 * b2 + p2 * e2
    cn = math.sqrt(_dot(rx, ry, rz, rx, ry, rz))
    sc = min(1.0, h1 / max(cn, 1e-300))
    return z, nx, ny, nz, tx, ty, tz, kappa, rx * sc, ry * sc, rz * sc, rx, ry, rz


@_jit
def _closest(px, py, pz, ax, ay, az, dx, dy, dz, inv_l2):
    """(4.12): c = a + Sat((psi - a) . d / l^2) d."""
    p = _dot(px - ax, py - ay, pz - az, dx, dy, dz) * inv_l2
    p = min(max(p, 0.0), 1.0)
    return ax + p * dx, ay + p * dy, az + p * dz


@_jit
def _advance(px, py, pz, cx, cy, cz, nx, ny, nz, tx, ty, tz, mx, my, mz, kappa, trust, accel,
             spx, spy, spz, h2):
    """The step of (4.15), as in distance._descend.

    The curvature-corrected, over-relaxed, trust-clipped tangential step minus the clipped
    Newton (normal) step; returns the new psi, step, trust, accel and the tangential and
    normal step lengths.
    """
    ftn = math.sqrt(_dot(tx, ty, tz, tx, ty, tz))
    fn = _dot(cx - px, cy - py, cz - pz, nx, ny, nz)
    lam = 1.0 / max(1.0 + fn * min(kappa, KAPPA_MAX_PER_M), 0.5)
    sp = _dot(tx, ty, tz, spx, spy, spz)
    spn = math.sqrt(_dot(spx, spy, spz, spx, spy, spz))
    if sp > ACCEL_COS * ftn * spn and ftn > ACCEL_MIN_M:
        accel = min(2.0 * accel, ACCEL_MAX)
    else:
        accel = 1.0
    scale = min(lam * accel, trust / max(ftn, 1e-300))
    spx, spy, spz = scale * tx, scale * ty, scale * tz
    trust = min(max(0.5 * trust if sp < 0.0 else 2.0 * trust, TRUST_MIN_RATIO * h2), h2)
    return (px + spx - mx, py + spy - my, pz + spz - mz, spx, spy, spz, trust, accel,
            scale * ftn, math.sqrt(_dot(mx, my, mz, mx, my, mz)))


@_jit
def _descend(st, row, lf, li, k, kind, ax, ay, az, dx, dy, dz, inv_l2, fixed, qx, qy, qz,
             h1, h2, n_iter, scratch, qs):
    """distance._descend for one row: n_iter iterations of the discretised (4.15).

    Returns (z, n, surf (psi minus the Newton correction), c, step_t, step_n) of the last
    evaluated psi; the state row holds the warm start.
    """
    if kind == KIND_QUAD:
        return _descend_quad(st, row, lf, li, k, ax, ay, az, dx, dy, dz, inv_l2, fixed, qx,
                             qy, qz, h1, h2, n_iter, qs)
    return _descend_smooth(st, row, lf, li, k, kind, ax, ay, az, dx, dy, dz, inv_l2, fixed,
                           qx, qy, qz, h1, h2, n_iter, scratch)


@_jit
def _descend_quad(st, row, lf, li, k, ax, ay, az, dx, dy, dz, inv_l2, fixed, qx, qy, qz,
                  h1, h2, n_iter, qs):
    """_descend for quadric parts (analytic curvature, exact edges and corners)."""
    px, py, pz = st[row, _S_PSI], st[row, _S_PSI + 1], st[row, _S_PSI + 2]
    kappa, trust, accel = st[row, _S_KAPPA], st[row, _S_TRUST], st[row, _S_ACCEL]
    spx, spy, spz = st[row, _S_STEP_PREV], st[row, _S_STEP_PREV + 1], st[row, _S_STEP_PREV + 2]
    eps = TRUST_MIN_RATIO * h2
    nt = li[k, _I_NTERM]
    z = nx = ny = nz = sx = sy = sz = cx = cy = cz = step_t = step_n = 0.0
    ppx, ppy, ppz = px, py, pz
    for _ in range(n_iter):
        if fixed:
            cx, cy, cz = qx, qy, qz
        else:
            cx, cy, cz = _closest(px, py, pz, ax, ay, az, dx, dy, dz, inv_l2)
        (z, nx, ny, nz, tx, ty, tz, kappa, mx, my, mz, rx, ry,
         rz) = _quad_forces(lf, k, nt, px, py, pz, cx, cy, cz, h1, eps, qs)
        sx, sy, sz = px - rx, py - ry, pz - rz
        ppx, ppy, ppz = px, py, pz
        px, py, pz, spx, spy, spz, trust, accel, step_t, step_n = _advance(
            px, py, pz, cx, cy, cz, nx, ny, nz, tx, ty, tz, mx, my, mz, kappa, trust, accel,
            spx, spy, spz, h2)
    _store(st, row, px, py, pz, ppx, ppy, ppz, nx, ny, nz, kappa, trust, accel, spx, spy, spz)
    return z, nx, ny, nz, sx, sy, sz, cx, cy, cz, step_t, step_n


@_jit
def _descend_smooth(st, row, lf, li, k, kind, ax, ay, az, dx, dy, dz, inv_l2, fixed, qx, qy,
                    qz, h1, h2, n_iter, scratch):
    """_descend for superellipsoids and composites (secant curvature, kinks)."""
    px, py, pz = st[row, _S_PSI], st[row, _S_PSI + 1], st[row, _S_PSI + 2]
    ppx, ppy, ppz = st[row, _S_PSI_PREV], st[row, _S_PSI_PREV + 1], st[row, _S_PSI_PREV + 2]
    npx, npy, npz = st[row, _S_N_PREV], st[row, _S_N_PREV + 1], st[row, _S_N_PREV + 2]
    kappa, trust, accel = st[row, _S_KAPPA], st[row, _S_TRUST], st[row, _S_ACCEL]
    spx, spy, spz = st[row, _S_STEP_PREV], st[row, _S_STEP_PREV + 1], st[row, _S_STEP_PREV + 2]
    if kind == KIND_SUPER:
        fbx, fby, fbz = lf[k, _C_SAX], lf[k, _C_SAX + 1], lf[k, _C_SAX + 2]
    else:
        fbx, fby, fbz = 0.0, 0.0, 1.0
    z = nx = ny = nz = sx = sy = sz = cx = cy = cz = step_t = step_n = 0.0
    for _ in range(n_iter):
        if fixed:
            cx, cy, cz = qx, qy, qz
        else:
            cx, cy, cz = _closest(px, py, pz, ax, ay, az, dx, dy, dz, inv_l2)
        if kind == KIND_SUPER:
            z, gx, gy, gz = _super_eval(lf, k, px, py, pz)
        else:
            z, gx, gy, gz = _generic_eval(lf, li, k, px, py, pz, scratch)
        gn = math.sqrt(_dot(gx, gy, gz, gx, gy, gz))
        if gn < 1e-12:  # zero gradient: direction from the centre, else the axis
            pn = math.sqrt(_dot(px, py, pz, px, py, pz))
            if pn > 1e-12:
                nx, ny, nz = px / pn, py / pn, pz / pn
            else:
                nx, ny, nz = fbx, fby, fbz
            gn = 1e-12
        else:
            nx, ny, nz = gx / gn, gy / gn, gz / gn
        fx, fy, fz = cx - px, cy - py, cz - pz
        fn = _dot(fx, fy, fz, nx, ny, nz)
        tx, ty, tz = fx - fn * nx, fy - fn * ny, fz - fn * nz
        # a kink (the normal turned: an edge of a composite): also project off n_prev
        cos_nn = _dot(nx, ny, nz, npx, npy, npz)
        kink = cos_nn < KINK_COS
        if kink:
            mmx, mmy, mmz = npx - cos_nn * nx, npy - cos_nn * ny, npz - cos_nn * nz
            mm = _dot(mmx, mmy, mmz, mmx, mmy, mmz)
            if mm > 1e-12:
                coef = _dot(tx, ty, tz, mmx, mmy, mmz) / mm
                tx, ty, tz = tx - coef * mmx, ty - coef * mmy, tz - coef * mmz
        zeta = z / gn
        rx, ry, rz = zeta * nx, zeta * ny, zeta * nz
        zc = min(max(zeta, -h1), h1)
        mx, my, mz = zc * nx, zc * ny, zc * nz
        # secant curvature along the tangential displacement
        ex, ey, ez = px - ppx, py - ppy, pz - ppz
        de = _dot(ex, ey, ez, nx, ny, nz)
        ex, ey, ez = ex - de * nx, ey - de * ny, ez - de * nz
        l2 = _dot(ex, ey, ez, ex, ey, ez)
        if l2 > 1e-18 and not kink:
            k_new = _dot(nx - npx, ny - npy, nz - npz, ex, ey, ez) / l2
            kappa = min(max(k_new, 0.0), KAPPA_MAX_PER_M)
        sx, sy, sz = px - rx, py - ry, pz - rz
        ppx, ppy, ppz = px, py, pz
        npx, npy, npz = nx, ny, nz
        px, py, pz, spx, spy, spz, trust, accel, step_t, step_n = _advance(
            px, py, pz, cx, cy, cz, nx, ny, nz, tx, ty, tz, mx, my, mz, kappa, trust, accel,
            spx, spy, spz, h2)
    _store(st, row, px, py, pz, ppx, ppy, ppz, npx, npy, npz, kappa, trust, accel, spx, spy,
           spz)
    return z, nx, ny, nz, sx, sy, sz, cx, cy, cz, step_t, step_n


@_jit
def _store(st, row, px, py, pz, ppx, ppy, ppz, nx, ny, nz, kappa, trust, accel, spx, spy,
           spz):
    """Write a pair's descent state back (psi, previous psi and normal, curvature, steps)."""
    st[row, _S_PSI], st[row, _S_PSI + 1], st[row, _S_PSI + 2] = px, py, pz
    st[row, _S_PSI_PREV], st[row, _S_PSI_PREV + 1], st[row, _S_PSI_PREV + 2] = ppx, ppy, ppz
    st[row, _S_N_PREV], st[row, _S_N_PREV + 1], st[row, _S_N_PREV + 2] = nx, ny, nz
    st[row, _S_KAPPA], st[row, _S_TRUST], st[row, _S_ACCEL] = kappa, trust, accel
    st[row, _S_STEP_PREV], st[row, _S_STEP_PREV + 1], st[row, _S_STEP_PREV + 2] = spx, spy, spz


@_jit
def _reset(st, row, px, py, pz, nx, ny, nz, trust):
    """Restart a state row at psi (no history)."""
    st[row, _S_PSI], st[row, _S_PSI + 1], st[row, _S_PSI + 2] = px, py, pz
    st[row, _S_PSI_PREV], st[row, _S_PSI_PREV + 1], st[row, _S_PSI_PREV + 2] = px, py, pz
    st[row, _S_N_PREV], st[row, _S_N_PREV + 1], st[row, _S_N_PREV + 2] = nx, ny, nz
    st[row, _S_KAPPA] = 0.0
    st[row, _S_STEP_PREV] = st[row, _S_STEP_PREV + 1] = st[row, _S_STEP_PREV + 2] = 0.0
    st[row, _S_ACCEL] = 1.0
    st[row, _S_TRUST] = trust


@_jit
def _cold_setup(st, row, lf, k, ax, ay, az, dx, dy, dz, inv_l2, step):
    """Restart psi at the part's bounding sphere point nearest to the segment (cold start)."""
    ox, oy, oz = lf[k, _C_CENTRE], lf[k, _C_CENTRE + 1], lf[k, _C_CENTRE + 2]
    rad = lf[k, _C_RADIUS]
    c0x, c0y, c0z = _closest(ox, oy, oz, ax, ay, az, dx, dy, dz, inv_l2)
    fx, fy, fz = c0x - ox, c0y - oy, c0z - oz
    dist0 = math.sqrt(_dot(fx, fy, fz, fx, fy, fz))
    if dist0 > rad:
        f = rad / dist0
        sx, sy, sz = ox + fx * f, oy + fy * f, oz + fz * f
    else:
        sx, sy, sz = c0x, c0y, c0z
    rx, ry, rz = sx - ox, sy - oy, sz - oz
    rn = math.sqrt(_dot(rx, ry, rz, rx, ry, rz))
    if rn > 1e-12:
        nx, ny, nz = rx / rn, ry / rn, rz / rn
    else:
        nx, ny, nz = 0.0, 0.0, 1.0
    _reset(st, row, sx, sy, sz, nx, ny, nz, step)
    st[row, _S_INIT] = 1.0
    st[row, _S_PEN] = 0.0


@_jit
def _quad_depth_value(lf, k, x, y, z):
    """Minus the Euclidean depth of a point in quadric part k (distance._quadric_depth_value).

    max over the used terms of size_k (sqrt q_k - 1): exact for boxes, cylinders and spheres
    (minus the distance to the nearest face inside, a lower bound of the distance outside),
    negative exactly inside, convex along a segment.
    """
    q0, q1, q2, t0, t1, t2 = _quad_terms(lf, k, x, y, z)
    v = -_INF
    for i in range(3):
        if lf[k, _C_QC + i] > 0.0:
            qi = q0 if i == 0 else (q1 if i == 1 else q2)
            v = max(v, lf[k, _C_QS + i] * (math.sqrt(qi) - 1.0))
    return v


@_jit
def _depth_value(lf, li, k, kind, x, y, z, scratch):
    """The function the penetration check minimises: the Euclidean depth for quadrics, Z else."""
    if kind == KIND_QUAD:
        return _quad_depth_value(lf, k, x, y, z)
    return _value(lf, li, k, kind, x, y, z, scratch)


@_jit
def _deepest(lf, li, k, kind, ax, ay, az, dx, dy, dz, scratch):
    """Deepest point of a segment (distance._deepest_points): 9 samples + 12 golden steps.

    One evaluation site (e < 9: the samples; 9, 10: the golden pair; then the steps).
    """
    jbest = 0
    zbest = _INF
    lo = hi = best_p = x1 = x2 = f1 = f2 = 0.0
    left = False
    for e in range(9 + 2 + 12):
        if e < 9:
            x = e / 8.0
        elif e == 9:
            lo = max(jbest - 1, 0) / 8.0
            hi = min(jbest + 1, 8) / 8.0
            best_p = jbest / 8.0
            x1 = hi - _GOLDEN * (hi - lo)
            x2 = lo + _GOLDEN * (hi - lo)
            x = x1
        elif e == 10:
            x = x2
        else:
            left = f1 < f2
            if left:
                hi = x2
                x = hi - _GOLDEN * (hi - lo)
            else:
                lo = x1
                x = lo + _GOLDEN * (hi - lo)
        fv = _depth_value(lf, li, k, kind, ax + x * dx, ay + x * dy, az + x * dz, scratch)
        if e < 9:
            if fv < zbest:
                zbest = fv
                jbest = e
        elif e == 9:
            f1 = fv
        elif e == 10:
            f2 = fv
        else:
            if left:
                x1, x2, f1, f2 = x, x1, fv, f1
            else:
                x1, x2, f1, f2 = x2, x, f2, fv
            if f1 < zbest:
                zbest = f1
                best_p = x1
            if f2 < zbest:
                zbest = f2
                best_p = x2
    return ax + best_p * dx, ay + best_p * dy, az + best_p * dz, zbest


@_jit
def _nearest_boundary_quad(lf, k, x, y, z):
    """Nearest boundary point and normal of an interior point of a quadric part."""
    q0, q1, q2, t0, t1, t2 = _quad_terms(lf, k, x, y, z)
    sel = 0
    dbest = _INF
    for i in range(3):
        qi = q0 if i == 0 else (q1 if i == 1 else q2)
        dk = lf[k, _C_QS + i] * (1.0 - math.sqrt(min(qi, 1.0))) if lf[k, _C_QC + i] > 0.0 else _INF
        if dk < dbest:
            dbest = dk
            sel = i
    c2 = 2.0 * lf[k, _C_QC + sel]
    gx = c2 * lf[k, _C_QW + 3 * sel] * x
    gy = c2 * lf[k, _C_QW + 3 * sel + 1] * y
    gz = c2 * lf[k, _C_QW + 3 * sel + 2] * z
    gn = math.sqrt(_dot(gx, gy, gz, gx, gy, gz))
    if gn > 1e-12:
        nx, ny, nz = gx / gn, gy / gn, gz / gn
    else:
        nx, ny, nz = lf[k, _C_QA + 3 * sel], lf[k, _C_QA + 3 * sel + 1], lf[k, _C_QA + 3 * sel + 2]
    return x + dbest * nx, y + dbest * ny, z + dbest * nz, nx, ny, nz


@_jit
def _readout(st, row, ev, tol):
    """Distance, normal, witnesses (part frame) at the last evaluated psi (d_prev updated)."""
    z, nx, ny, nz, sx, sy, sz, cx, cy, cz, step_t, step_n = ev
    vx, vy, vz = cx - sx, cy - sy, cz - sz
    vn = math.sqrt(_dot(vx, vy, vz, vx, vy, vz))
    if vn > 1e-9:
        mx, my, mz = vx / vn, vy / vn, vz / vn
    else:
        mx, my, mz = nx, ny, nz
    pen = st[row, _S_PEN] != 0.0
    if pen:
        mx, my, mz = nx, ny, nz
        vn = -vn
    st[row, _S_D_PREV] = vn
    conv = step_n < tol and step_t < tol
    return vn, mx, my, mz, conv, pen


@_jit
def _estimate_row(st, row, lf, li, k, kind, geo, a0, a1, a2, b0, b1, b2, cfg, scratch, qs):
    """One tick of the estimator on a bounded-part row (distance._update_group, one row)."""
    # segment in the part frame: R^T (x - p)
    ax = a0 * geo[k, 0] + a1 * geo[k, 3] + a2 * geo[k, 6]
    ay = a0 * geo[k, 1] + a1 * geo[k, 4] + a2 * geo[k, 7]
    az = a0 * geo[k, 2] + a1 * geo[k, 5] + a2 * geo[k, 8]
    bx = b0 * geo[k, 0] + b1 * geo[k, 3] + b2 * geo[k, 6]
    by = b0 * geo[k, 1] + b1 * geo[k, 4] + b2 * geo[k, 7]
    bz = b0 * geo[k, 2] + b1 * geo[k, 5] + b2 * geo[k, 8]
    dx, dy, dz = bx - ax, by - ay, bz - az
    l2 = _dot(dx, dy, dz, dx, dy, dz)
    inv_l2 = 1.0 / l2 if l2 > 1e-18 else 0.0
    h1, h2 = cfg[CFG_H1], cfg[CFG_H2]
    n_iter = int(cfg[CFG_ITER])
    tol = cfg[CFG_TOL]
    cold_step = cfg[CFG_COLD_STEP]
    # phase 0: cold start (first tick of the pair, or the far-side restart), 1: the tick's
    # iterations; one call site of the descent keeps the kernel small
    phase = 1
    if st[row, _S_INIT] == 0.0:
        cfg[CFG_COLD] += 1
        phase = 0
    restarted = checked = fixed = False
    qx = qy = qz = 0.0
    while True:
        if phase == 0:
            _cold_setup(st, row, lf, k, ax, ay, az, dx, dy, dz, inv_l2, cold_step)
            e1 = e2 = cold_step
            it = int(cfg[CFG_COLD_ITER])
        else:
            if not checked and not restarted:  # penetration check for pairs near contact
                checked = True
                if st[row, _S_D_PREV] <= cfg[CFG_CONTACT] or st[row, _S_PEN] != 0.0:
                    cfg[CFG_PEN_CHECKS] += 1
                    qx, qy, qz, zd = _deepest(lf, li, k, kind, ax, ay, az, dx, dy, dz, scratch)
                    fixed = zd < 0.0
                    st[row, _S_PEN] = 1.0 if fixed else 0.0
                    if fixed and kind == KIND_QUAD:
                        # the nearest face of an interior point is known in closed form
                        ux, uy, uz, nx, ny, nz = _nearest_boundary_quad(lf, k, qx, qy, qz)
                        _reset(st, row, ux, uy, uz, nx, ny, nz, h2)
                else:
                    st[row, _S_PEN] = 0.0
            e1, e2, it = h1, h2, n_iter
        ev = _descend(st, row, lf, li, k, kind, ax, ay, az, dx, dy, dz, inv_l2,
                      fixed and phase == 1, qx, qy, qz, e1, e2, it, scratch, qs)
        if phase == 0:
            st[row, _S_D_PREV] = -_INF  # the distance is unknown: force the check
            phase = 1
            continue
        vn, mx, my, mz, conv, pen = _readout(st, row, ev, tol)
        z, nx, ny, nz, sx, sy, sz, cx, cy, cz, step_t, step_n = ev
        if restarted or pen or not _dot(cx - sx, cy - sy, cz - sz, nx, ny,
                                        nz) < -WRONG_SIDE_M:
            break
        # the far-side equilibrium: restart from the segment side now
        cfg[CFG_RESTARTS] += 1
        restarted = True
        fixed = False
        phase = 0
    # back to the world: R x + p
    st[row, _S_OUT_D] = vn
    st[row, _S_OUT_PR] = _dot(geo[k, 0], geo[k, 1], geo[k, 2], cx, cy, cz) + geo[k, 9]
    st[row, _S_OUT_PR + 1] = _dot(geo[k, 3], geo[k, 4], geo[k, 5], cx, cy, cz) + geo[k, 10]
    st[row, _S_OUT_PR + 2] = _dot(geo[k, 6], geo[k, 7], geo[k, 8], cx, cy, cz) + geo[k, 11]
    st[row, _S_OUT_PO] = _dot(geo[k, 0], geo[k, 1], geo[k, 2], sx, sy, sz) + geo[k, 9]
    st[row, _S_OUT_PO + 1] = _dot(geo[k, 3], geo[k, 4], geo[k, 5], sx, sy, sz) + geo[k, 10]
    st[row, _S_OUT_PO + 2] = _dot(geo[k, 6], geo[k, 7], geo[k, 8], sx, sy, sz) + geo[k, 11]
    st[row, _S_OUT_N] = _dot(geo[k, 0], geo[k, 1], geo[k, 2], mx, my, mz)
    st[row, _S_OUT_N + 1] = _dot(geo[k, 3], geo[k, 4], geo[k, 5], mx, my, mz)
    st[row, _S_OUT_N + 2] = _dot(geo[k, 6], geo[k, 7], geo[k, 8], mx, my, mz)
    st[row, _S_OUT_CONV] = 1.0 if conv else 0.0
    st[row, _S_OUT_PEN] = 1.0 if pen else 0.0


# --------------------------------------------------------------------------------------------
# the tick


@_jit
def _check_inputs(a_w, b_w, r, poses, n_rows, rho_obs, cfg):
    """Error code of the inputs (0: fine), checked before any state changes."""
    for i in range(a_w.shape[0]):
        for j in range(3):
            if not (math.isfinite(a_w[i, j]) and math.isfinite(b_w[i, j])):
                return ERR_SEGMENTS
    for i in range(r.shape[0]):
        if not math.isfinite(r[i]):
            return ERR_SEGMENTS
    for i in range(r.shape[0]):
        if r[i] < 0.0:
            return ERR_RADIUS
    for i in range(n_rows):
        for j in range(4):
            if not math.isfinite(poses[i, j]):
                return ERR_POSES
    if int(cfg[CFG_RHO_MODE]) == RHO_ARRAY:
        for i in range(rho_obs.shape[0]):
            if math.isnan(rho_obs[i]):
                return ERR_RHO
    return 0


@_jit
def _rows_tick(a_w, b_w, r, poses, rho_obs, lf, li, st, cfg, geo, qs, scratch):
    """Every row of the layout for one tick: fills the state's output columns."""
    n_seg = int(cfg[CFG_N_SEG])
    n_parts = int(cfg[CFG_N_PARTS])
    mode = int(cfg[CFG_RHO_MODE])
    use_bp = mode != RHO_NONE
    if mode == RHO_ARRAY:
        use_bp = False
        for i in range(rho_obs.shape[0]):
            if not math.isinf(rho_obs[i]):
                use_bp = True
    # part placements: rot (9), pos (3), world centre (3)
    for k in range(n_parts):
        o = li[k, _I_OBS]
        if li[k, _I_COMPOSED] != 0:
            for i in range(3):
                for j in range(4):
                    acc = poses[4 * o + i, 0] * lf[k, _C_LOCAL + j]
                    for m in range(1, 4):
                        acc += poses[4 * o + i, m] * lf[k, _C_LOCAL + 4 * m + j]
                    if j < 3:
                        geo[k, 3 * i + j] = acc
                    else:
                        geo[k, 9 + i] = acc
        else:
            for i in range(3):
                for j in range(3):
                    geo[k, 3 * i + j] = poses[4 * o + i, j]
                geo[k, 9 + i] = poses[4 * o + i, 3]
        cx, cy, cz = lf[k, _C_CENTRE], lf[k, _C_CENTRE + 1], lf[k, _C_CENTRE + 2]
        geo[k, 12] = geo[k, 9] + _dot(geo[k, 0], geo[k, 1], geo[k, 2], cx, cy, cz)
        geo[k, 13] = geo[k, 10] + _dot(geo[k, 3], geo[k, 4], geo[k, 5], cx, cy, cz)
        geo[k, 14] = geo[k, 11] + _dot(geo[k, 6], geo[k, 7], geo[k, 8], cx, cy, cz)
    for s_i in range(n_seg):
        a0, a1, a2 = a_w[s_i, 0], a_w[s_i, 1], a_w[s_i, 2]
        b0, b1, b2 = b_w[s_i, 0], b_w[s_i, 1], b_w[s_i, 2]
        rs = r[s_i]
        d0, d1, d2 = b0 - a0, b1 - a1, b2 - a2
        l2w = _dot(d0, d1, d2, d0, d1, d2)
        inv_w = 1.0 / l2w if l2w > 1e-18 else 0.0
        for k in range(n_parts):
            row = s_i * n_parts + k
            kind = li[k, _I_KIND]
            if kind == KIND_HALF:  # exact: min of the end points' heights
                nx, ny, nz = geo[k, 2], geo[k, 5], geo[k, 8]
                za = _dot(a0 - geo[k, 9], a1 - geo[k, 10], a2 - geo[k, 11], nx, ny, nz)
                zb = _dot(b0 - geo[k, 9], b1 - geo[k, 10], b2 - geo[k, 11], nx, ny, nz)
                wa = 1.0 if za < zb - 1e-12 else (0.0 if zb < za - 1e-12 else 0.5)
                wb = 1.0 - wa
                px, py, pz = wa * a0 + wb * b0, wa * a1 + wb * b1, wa * a2 + wb * b2
                dh = min(za, zb)
                st[row, _S_OUT_D] = dh
                st[row, _S_OUT_PR], st[row, _S_OUT_PR + 1], st[row, _S_OUT_PR + 2] = px, py, pz
                st[row, _S_OUT_PO] = px - dh * nx
                st[row, _S_OUT_PO + 1] = py - dh * ny
                st[row, _S_OUT_PO + 2] = pz - dh * nz
                st[row, _S_OUT_N], st[row, _S_OUT_N + 1], st[row, _S_OUT_N + 2] = nx, ny, nz
                st[row, _S_OUT_CONV] = st[row, _S_OUT_EVAL] = 1.0
                st[row, _S_OUT_PEN] = 1.0 if dh < 0.0 else 0.0
                continue
            if use_bp:  # bounding-sphere lower bound
                wx, wy, wz = geo[k, 12] - a0, geo[k, 13] - a1, geo[k, 14] - a2
                t = _dot(wx, wy, wz, d0, d1, d2) * inv_w
                t = min(max(t, 0.0), 1.0)
                nrx, nry, nrz = a0 + t * d0, a1 + t * d1, a2 + t * d2
                fx, fy, fz = nrx - geo[k, 12], nry - geo[k, 13], nrz - geo[k, 14]
                dist = math.sqrt(_dot(fx, fy, fz, fx, fy, fz))
                bound = dist - lf[k, _C_RADIUS] - rs
                if dist > 1e-12:
                    ux, uy, uz = fx / dist, fy / dist, fz / dist
                else:
                    ux, uy, uz = 0.0, 0.0, 1.0
                if not bound <= rho_obs[li[k, _I_OBS]]:
                    d_axis = bound + rs
                    st[row, _S_OUT_D] = d_axis
                    st[row, _S_OUT_PR] = nrx
                    st[row, _S_OUT_PR + 1] = nry
                    st[row, _S_OUT_PR + 2] = nrz
                    st[row, _S_OUT_PO] = nrx - ux * d_axis
                    st[row, _S_OUT_PO + 1] = nry - uy * d_axis
                    st[row, _S_OUT_PO + 2] = nrz - uz * d_axis
                    st[row, _S_OUT_N], st[row, _S_OUT_N + 1], st[row, _S_OUT_N + 2] = ux, uy, uz
                    st[row, _S_OUT_CONV] = st[row, _S_OUT_EVAL] = st[row, _S_OUT_PEN] = 0.0
                    continue
            st[row, _S_OUT_EVAL] = 1.0
            _estimate_row(st, row, lf, li, k, kind, geo, a0 - geo[k, 9], a1 - geo[k, 10],
                          a2 - geo[k, 11], b0 - geo[k, 9], b1 - geo[k, 10], b2 - geo[k, 11],
                          cfg, scratch, qs)


@_jit
def _output_row(st, row, rs, out, bout, o):
    out[o, 0] = st[row, _S_OUT_D] - rs
    for j in range(9):
        out[o, 1 + j] = st[row, _S_OUT_PR + j]
    if bout is not None:
        bout[o, 0] = st[row, _S_OUT_CONV] != 0.0
        bout[o, 1] = st[row, _S_OUT_EVAL] != 0.0
        bout[o, 2] = st[row, _S_OUT_PEN] != 0.0


@_jit
def _reduce(r, lf, li, st, cfg, out, bout):
    """Rows -> (segment, obstacle) outputs: the part of minimum distance (first on ties)."""
    n_seg = int(cfg[CFG_N_SEG])
    n_obs = int(cfg[CFG_N_OBS])
    n_parts = int(cfg[CFG_N_PARTS])
    simple = cfg[CFG_SIMPLE] != 0.0
    for s_i in range(n_seg):
        rs = r[s_i]
        if simple:
            for k in range(n_parts):
                _output_row(st, s_i * n_parts + k, rs, out, bout, s_i * n_obs + k)
            continue
        best_k = -1
        best_d = _INF
        for k in range(n_parts):
            o = li[k, _I_OBS]
            d = st[s_i * n_parts + k, _S_OUT_D] - rs
            if k == 0 or li[k - 1, _I_OBS] != o:
                if best_k >= 0:
                    _output_row(st, s_i * n_parts + best_k, rs, out, bout,
                                s_i * n_obs + li[best_k, _I_OBS])
                best_k = k
                best_d = d
            elif d < best_d:
                best_k = k
                best_d = d
        if best_k >= 0:
            _output_row(st, s_i * n_parts + best_k, rs, out, bout,
                        s_i * n_obs + li[best_k, _I_OBS])


@_jit
def _velocity(obuf, n_obs, o, px, py, pz):
    """Velocity v + w x (p - origin) of obstacle o's material point at p (obuf layout)."""
    t0 = 16 * n_obs  # flat index of the first velocity
    j0, j1 = t0 + 3 * o, t0 + 3 * (n_obs + o)
    vx = obuf[j0 // 4, j0 % 4]
    vy = obuf[(j0 + 1) // 4, (j0 + 1) % 4]
    vz = obuf[(j0 + 2) // 4, (j0 + 2) % 4]
    wx = obuf[j1 // 4, j1 % 4]
    wy = obuf[(j1 + 1) // 4, (j1 + 1) % 4]
    wz = obuf[(j1 + 2) // 4, (j1 + 2) % 4]
    rx = px - obuf[4 * o, 3]
    ry = py - obuf[4 * o + 1, 3]
    rz = pz - obuf[4 * o + 2, 3]
    return vx + (wy * rz - wz * ry), vy + (wz * rx - wx * rz), vz + (wx * ry - wy * rx)


@_jit
def _work(cfg, work):
    """Views of the work memory: placements (K, 15+), scratch (24,), children (M, 5+)."""
    n_parts = int(cfg[CFG_N_PARTS])
    m = int(cfg[CFG_MAX_CHILD])
    return work[:n_parts], work[n_parts], work[n_parts + 1:n_parts + 1 + m], n_parts + 1 + m


@_jit
def update_tick(a_w, b_w, r, obuf, rho_obs, lf, li, st, cfg, work, out, bout):
    """One tick over all pairs: fills out (P, OUT_COLS) and bout (P, 3) (conv, eval, pen).

    Returns the error code (0: fine; then nothing was changed).
    """
    n_obs = int(cfg[CFG_N_OBS])
    err = _check_inputs(a_w, b_w, r, obuf, 4 * n_obs, rho_obs, cfg)
    cfg[CFG_ERROR] = err
    if err:
        return err
    cfg[CFG_PEN_CHECKS] = cfg[CFG_COLD] = cfg[CFG_RESTARTS] = 0.0
    geo, qs, scratch, _ = _work(cfg, work)
    _rows_tick(a_w, b_w, r, obuf, rho_obs, lf, li, st, cfg, geo, qs, scratch)
    _reduce(r, lf, li, st, cfg, out, bout)
    use_twist = cfg[CFG_TWIST] != 0.0
    for p in range(out.shape[0]):
        if use_twist:
            v = _velocity(obuf, n_obs, p % n_obs, out[p, 4], out[p, 5], out[p, 6])
            out[p, 10], out[p, 11], out[p, 12] = v
        else:
            out[p, 10] = out[p, 11] = out[p, 12] = 0.0
    return 0


@_jit
def near_tick(a_w, b_w, r, obuf, rho_obs, lf, li, st, cfg, work, out, iout):
    """One tick; only the pairs within their obstacle's range, compacted into out / iout.

    out (P, OUT_COLS) and iout (P, 2) (segment, obstacle) receive the K pairs with
    ``d <= range`` in pair order, K in cfg[CFG_COUNT]. Returns the smallest distance over all
    pairs (inf without pairs), NaN on an input error (code in cfg[CFG_ERROR]).
    """
    n_obs = int(cfg[CFG_N_OBS])
    err = _check_inputs(a_w, b_w, r, obuf, 4 * n_obs, rho_obs, cfg)
    cfg[CFG_ERROR] = err
    if err:
        return math.nan
    cfg[CFG_PEN_CHECKS] = cfg[CFG_COLD] = cfg[CFG_RESTARTS] = 0.0
    geo, qs, scratch, first = _work(cfg, work)
    _rows_tick(a_w, b_w, r, obuf, rho_obs, lf, li, st, cfg, geo, qs, scratch)
    n_pairs = out.shape[0]
    full = work[first:first + n_pairs]
    _reduce(r, lf, li, st, cfg, full, None)
    use_twist = cfg[CFG_TWIST] != 0.0
    min_d = _INF
    n = 0
    for p in range(n_pairs):
        d = full[p, 0]
        if d < min_d:
            min_d = d
        o = p % n_obs
        if d <= rho_obs[o]:
            for j in range(10):
                out[n, j] = full[p, j]
            if use_twist:
                v = _velocity(obuf, n_obs, o, full[p, 4], full[p, 5], full[p, 6])
                out[n, 10], out[n, 11], out[n, 12] = v
            else:
                out[n, 10] = out[n, 11] = out[n, 12] = 0.0
            iout[n, 0] = p // n_obs
            iout[n, 1] = o
            n += 1
    cfg[CFG_COUNT] = n
    return min_d


# --------------------------------------------------------------------------------------------
# packing (once per layout)


def pack_layout(parts, n_seg: int, n_obs: int, cfg_values: dict) -> tuple[np.ndarray, ...]:
    """Flat arrays of a layout's convex parts (see the module docstring).

    Args:
        parts: the layout's parts (``distance._Part``: obs_index, shape, local_pose, centre,
            radius), obstacle-major.
        n_seg: number of segments.
        n_obs: number of obstacles.
        cfg_values: h1, h2, cold_step, cold_iter, iter, tol, contact [SI].

    Returns:
        (lay_f, lay_i, cfg).
    """
    from cell.core.obstacles import (
        Box, Composite, Cylinder, Ellipsoid, HalfSpace, Sphere, Superellipsoid)
    from follower_controller.core.shapes import QuadricBatch, SuperellipsoidBatch, is_quadric

    child_rows: list[tuple[int, np.ndarray]] = []
    n_parts = len(parts)
    n_child = sum(len(p.shape.children) for p in parts if isinstance(p.shape, Composite))
    lf = np.zeros((n_parts + n_child, LAY_F_COLS))
    li = np.zeros((n_parts + n_child, LAY_I_COLS), dtype=np.int64)
    for k, part in enumerate(parts):
        shape = part.shape
        li[k, _I_OBS] = part.obs_index
        local = np.eye(4) if part.local_pose is None else np.asarray(part.local_pose, float)
        li[k, _I_COMPOSED] = part.local_pose is not None
        lf[k, _C_LOCAL:_C_LOCAL + 16] = local.reshape(-1)
        lf[k, _C_CENTRE:_C_CENTRE + 3] = part.centre
        lf[k, _C_RADIUS] = part.radius if math.isfinite(part.radius) else 0.0
        if isinstance(shape, HalfSpace):
            li[k, _I_KIND] = KIND_HALF
        elif is_quadric(shape):
            li[k, _I_KIND] = KIND_QUAD
            qb = QuadricBatch([shape])
            lf[k, _C_QW:_C_QW + 9] = qb.weight[0].reshape(-1)
            lf[k, _C_QC:_C_QC + 3] = qb.coef[0]
            lf[k, _C_QB:_C_QB + 3] = qb.bias[0]
            lf[k, _C_QS:_C_QS + 3] = qb.size[0]
            lf[k, _C_QA:_C_QA + 9] = qb.axis[0].reshape(-1)
            li[k, _I_NTERM] = int(np.count_nonzero(qb.coef[0] > 0.0))
        elif isinstance(shape, Superellipsoid):
            li[k, _I_KIND] = KIND_SUPER
            sb = SuperellipsoidBatch([shape])
            lf[k, _C_SIA:_C_SIA + 3] = sb.inv_a[0]
            lf[k, _C_SSC] = sb.scale[0]
            lf[k, _C_SP1] = sb.p1[0]
            lf[k, _C_SP2] = sb.p2[0]
            lf[k, _C_SAX:_C_SAX + 3] = sb.axis[0]
        elif isinstance(shape, Composite) and shape.op == 'intersection':
            li[k, _I_KIND] = KIND_GENERIC
            li[k, _I_CHILD0] = n_parts + len(child_rows)
            li[k, _I_NCHILD] = len(shape.children)
            for child, pose in shape.children:
                child_rows.append((child, np.array(pose, dtype=float)))
        else:
            raise TypeError(f'not a convex part: {shape!r}')
    for i, (child, pose) in enumerate(child_rows):
        c = n_parts + i
        lf[c, _C_CR:_C_CR + 9] = pose[:3, :3].reshape(-1)
        lf[c, _C_CP:_C_CP + 3] = pose[:3, 3]
        par = lf[c, _C_CPAR:_C_CPAR + 5]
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
    simple = n_parts == n_obs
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
    cfg[CFG_SIMPLE] = simple
    cfg[CFG_MAX_CHILD] = max(1, int(li[:n_parts, _I_NCHILD].max(initial=0)))
    return lf, li, cfg
