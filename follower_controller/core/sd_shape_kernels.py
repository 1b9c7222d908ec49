"""The shape functions Z, grad Z at one point, compiled for the steepest-descent kernel.

The implicit functions of :mod:`.shapes` (thesis 4.1-4.6, 4.21-4.26) on one point of a
part's frame, reading the part's row of ``lay_f`` / ``lay_i`` (:mod:`.sd_layout`):

* quadric parts (sphere, ellipsoid, box, cylinder): the folded terms
  ``t_k = c_k (sum_j w_kj x_j^2 - 1)`` of :class:`~.shapes.QuadricBatch` (Z = max_k t_k),
  with the forces of (4.10, 4.13, 4.14) treated exactly at edges and corners;
* superellipsoids: :class:`~.shapes.SuperellipsoidBatch` (the gauge of nested p-norms);
* intersection composites: the Z1 fold (4.4)-(4.5) of their children's functions
  (:func:`~.shapes.evaluate_local`), gradient ``J_beta^T P`` (4.21)-(4.26);
* the depth of a point inside a part and the deepest point of a segment, for the
  penetration check.
"""

from __future__ import annotations

import math

from cell.core import numba_cache  # noqa: F401 (first: drops stale kernel caches)
import numba

from follower_controller.core.sd_layout import (
    C_CP, C_CPAR, C_CR, C_QA, C_QB, C_QC, C_QS, C_QW, C_SIA, C_SP1, C_SP2, C_SSC,
    CHILD_BOX, CHILD_ELLIPSOID, CHILD_HALF, CHILD_SPHERE, CHILD_SUPER, I_CHILD0, I_NCHILD,
    KIND_QUAD, KIND_SUPER)

_INF = math.inf
GOLDEN = (math.sqrt(5.0) - 1.0) / 2.0
# no NRT: every array is passed in (no allocation, no reference counting in the kernels)
jit = numba.njit(cache=True, nogil=True, error_model='numpy', _nrt=False)


@jit
def dot3(a0, a1, a2, b0, b1, b2):
    """Dot product a . b of two 3-vectors given by their components."""
    return a0 * b0 + a1 * b1 + a2 * b2


@jit
def sign(x):
    if x > 0.0:
        return 1.0
    if x < 0.0:
        return -1.0
    return 0.0


@jit
def quad_terms(lf, k, x, y, z):
    """Quadric forms q_k and folded terms t_k of part k (QuadricBatch.evaluate_terms)."""
    xx, yy, zz = x * x, y * y, z * z
    q0 = dot3(lf[k, C_QW], lf[k, C_QW + 1], lf[k, C_QW + 2], xx, yy, zz)
    q1 = dot3(lf[k, C_QW + 3], lf[k, C_QW + 4], lf[k, C_QW + 5], xx, yy, zz)
    q2 = dot3(lf[k, C_QW + 6], lf[k, C_QW + 7], lf[k, C_QW + 8], xx, yy, zz)
    t0 = q0 * lf[k, C_QC] + lf[k, C_QB]
    t1 = q1 * lf[k, C_QC + 1] + lf[k, C_QB + 1]
    t2 = q2 * lf[k, C_QC + 2] + lf[k, C_QB + 2]
    return q0, q1, q2, t0, t1, t2


@jit
def argmax3(t0, t1, t2):
    i, m = 0, t0
    if t1 > m:
        i, m = 1, t1
    if t2 > m:
        i = 2
    return i


@jit
def pnorm(a, b, p):
    """p-norm of (a, b) >= 0 and its partials (shapes._pnorm_grad_rows)."""
    m = max(a, b)
    if m > 0.0:
        ta, tb = a / m, b / m
        n = (ta ** p + tb ** p) ** (1.0 / p)
        pm1 = p - 1.0
        return m * n, (ta / n) ** pm1, (tb / n) ** pm1
    return m * 1.0, 0.0, 0.0


@jit
def super_eval(lf, k, x, y, z):
    """Superellipsoid Z and grad Z of part k (SuperellipsoidBatch.evaluate)."""
    i0, i1, i2 = lf[k, C_SIA], lf[k, C_SIA + 1], lf[k, C_SIA + 2]
    r, dr1, dr2 = pnorm(abs(x) * i0, abs(y) * i1, lf[k, C_SP2])
    g, dgr, dg3 = pnorm(r, abs(z) * i2, lf[k, C_SP1])
    s = lf[k, C_SSC]
    sg = s * g
    return (0.5 * s * (g * g - 1.0), sg * (dgr * dr1 * sign(x) * i0),
            sg * (dgr * dr2 * sign(y) * i1), sg * (dg3 * sign(z) * i2))


@jit
def fold_weights2(b0, b1):
    """Z1(b0, b1) and its partials (4.21-4.26, shapes.composition_weights)."""
    diff = b0 - b1
    phi = 1.0 + sign(diff)
    return b0 + b1 + abs(diff), phi, 2.0 - phi


@jit
def primitive_eval(lf, li, c, x, y, z):
    """Z and grad Z of the primitive child row c at a point of its frame (evaluate_local)."""
    kind = li[c, 0]
    if kind == CHILD_HALF:
        return z, 0.0, 0.0, 1.0
    if kind == CHILD_SPHERE or kind == CHILD_ELLIPSOID:
        if kind == CHILD_SPHERE:
            rr = lf[c, C_CPAR]
            i0 = 1.0 / (rr * rr)
            i1, i2, s = i0, i0, rr
        else:
            a0, a1, a2 = lf[c, C_CPAR], lf[c, C_CPAR + 1], lf[c, C_CPAR + 2]
            i0, i1, i2 = 1.0 / (a0 * a0), 1.0 / (a1 * a1), 1.0 / (a2 * a2)
            s = min(a0, min(a1, a2))
        q = x * x * i0 + y * y * i1 + z * z * i2
        return 0.5 * s * (q - 1.0), s * x * i0, s * y * i1, s * z * i2
    if kind == CHILD_SUPER:
        a0, a1, a2 = lf[c, C_CPAR], lf[c, C_CPAR + 1], lf[c, C_CPAR + 2]
        s = min(a0, min(a1, a2))
        p1, p2 = 2.0 / lf[c, C_CPAR + 3], 2.0 / lf[c, C_CPAR + 4]
        r, dr1, dr2 = pnorm(abs(x) / a0, abs(y) / a1, p2)
        g, dgr, dg3 = pnorm(r, abs(z) / a2, p1)
        sg = s * g
        return (0.5 * s * (g * g - 1.0), sg * (dgr * dr1 * sign(x) / a0),
                sg * (dgr * dr2 * sign(y) / a1), sg * (dg3 * sign(z) / a2))
    if kind == CHILD_BOX:
        h0, h1, h2 = 0.5 * lf[c, C_CPAR], 0.5 * lf[c, C_CPAR + 1], 0.5 * lf[c, C_CPAR + 2]
        b0 = (x * x - h0 * h0) / (2.0 * h0)
        b1 = (y * y - h1 * h1) / (2.0 * h1)
        b2 = (z * z - h2 * h2) / (2.0 * h2)
        diff1 = b1 - b2
        phi1 = 1.0 + sign(diff1)
        acc = b1 + b2 + abs(diff1)
        diff0 = b0 - acc
        phi0 = 1.0 + sign(diff0)
        acc = b0 + acc + abs(diff0)
        p0 = phi0
        carry = 2.0 - phi0
        p1 = phi1 * carry
        p2 = carry * (2.0 - phi1)
        return acc, p0 * (x / h0), p1 * (y / h1), p2 * (z / h2)
    # cylinder: Z1(radial, slab)
    rr = lf[c, C_CPAR]
    hh = 0.5 * lf[c, C_CPAR + 1]
    i0 = 1.0 / (rr * rr)
    q = (x * x + y * y) * i0
    br = 0.5 * rr * (q - 1.0)
    bz = (z * z - hh * hh) / (2.0 * hh)
    zz, pr, pz = fold_weights2(br, bz)
    return zz, pr * (rr * x * i0), pr * (rr * y * i0), pz * (z / hh)


@jit
def row_dot(lf, c, j0, step, x, y, z):
    """Row or column of a child rotation times (x, y, z), from lf[c, j0] with stride step."""
    return x * lf[c, j0] + y * lf[c, j0 + step] + z * lf[c, j0 + 2 * step]


@jit
def generic_eval(lf, li, k, x, y, z, scratch):
    """Z and grad Z of an intersection composite part: the Z1 fold of its children (4.4)."""
    c0 = li[k, I_CHILD0]
    nc = li[k, I_NCHILD]
    for i in range(nc):
        c = c0 + i
        ux, uy, uz = x - lf[c, C_CP], y - lf[c, C_CP + 1], z - lf[c, C_CP + 2]
        # local = (x - p) @ R, gradient @ R^T
        lx = row_dot(lf, c, C_CR, 3, ux, uy, uz)
        ly = row_dot(lf, c, C_CR + 1, 3, ux, uy, uz)
        lz = row_dot(lf, c, C_CR + 2, 3, ux, uy, uz)
        v, gx, gy, gz = primitive_eval(lf, li, c, lx, ly, lz)
        scratch[i, 0] = v
        scratch[i, 1] = row_dot(lf, c, C_CR, 1, gx, gy, gz)
        scratch[i, 2] = row_dot(lf, c, C_CR + 3, 1, gx, gy, gz)
        scratch[i, 3] = row_dot(lf, c, C_CR + 6, 1, gx, gy, gz)
    # right fold: phi_i = 1 + sign(b_i - Z^{i+1}), stored in column 4
    acc = scratch[nc - 1, 0]
    for i in range(nc - 2, -1, -1):
        diff = scratch[i, 0] - acc
        scratch[i, 4] = 1.0 + sign(diff)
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


@jit
def value(lf, li, k, kind, x, y, z, scratch):
    """Z of part k at a point of its frame."""
    if kind == KIND_QUAD:
        q0, q1, q2, t0, t1, t2 = quad_terms(lf, k, x, y, z)
        return max(t0, max(t1, t2))
    if kind == KIND_SUPER:
        return super_eval(lf, k, x, y, z)[0]
    return generic_eval(lf, li, k, x, y, z, scratch)[0]


# --------------------------------------------------------------------------------------------
# forces on quadric parts (4.10, 4.13, 4.14): edges and corners exactly


@jit
def quad_term(lf, k, i, nt, t, px, py, pz):
    """Term i of part k: (|grad t_i|, valid, unit normal n_i, zeta_i = t_i / |grad t_i|).

    Unused slots (i >= nt) are invalid with a zero normal and zeta = -inf.
    """
    if i >= nt:
        return 0.0, False, 0.0, 0.0, 0.0, -_INF
    c2 = 2.0 * lf[k, C_QC + i]
    gx = c2 * lf[k, C_QW + 3 * i] * px
    gy = c2 * lf[k, C_QW + 3 * i + 1] * py
    gz = c2 * lf[k, C_QW + 3 * i + 2] * pz
    gn = math.sqrt(dot3(gx, gy, gz, gx, gy, gz))
    valid = gn > 1e-12
    safe = gn if valid else 1.0
    return gn, valid, gx / safe, gy / safe, gz / safe, t / safe if valid else -_INF


@jit
def tangent_excess(n0, n1, n2, zi, tx, ty, tz):
    """Excess of the tangential step over term i's boundary (tangent-cone clipping)."""
    return max(dot3(n0, n1, n2, tx, ty, tz) - max(-zi, 0.0), 0.0)


@jit
def _nearest_term(lf, k, nt, v0, v1, v2, q0, q1, q2):
    """For psi inside every term of part k: (the term whose boundary is nearest, its depth)."""
    depth = _INF
    sel = 0
    for i in range(nt):
        vi = v0 if i == 0 else (v1 if i == 1 else v2)
        qi = q0 if i == 0 else (q1 if i == 1 else q2)
        if vi or lf[k, C_QC + i] > 0.0:
            dk = lf[k, C_QS + i] * (1.0 - math.sqrt(min(qi, 1.0)))
        else:
            dk = _INF
        if dk < depth:
            depth = dk
            sel = i
    return sel, depth


@jit
def quad_forces(lf, k, nt, px, py, pz, cx, cy, cz, h1, eps, qs):
    """Forces (4.10, 4.13, 4.14) on a quadric part, edges and corners treated exactly.

    The oracle is sd_reference._forces_quadric.

    The nt used folded terms (sphere, ellipsoid: 1, cylinder: 2, box: 3) are visited; the
    unused slots contribute exact zeros to every sum, so skipping them changes nothing.
    qs (work memory) is not needed by this register-only version.
    """
    q0, q1, q2, t0, t1, t2 = quad_terms(lf, k, px, py, pz)
    am = argmax3(t0, t1, t2)
    z = t0 if am == 0 else (t1 if am == 1 else t2)
    fx, fy, fz = cx - px, cy - py, cz - pz
    g0, v0, a0, a1, a2, z0 = quad_term(lf, k, 0, nt, t0, px, py, pz)
    g1, v1, b0, b1, b2, z1 = quad_term(lf, k, 1, nt, t1, px, py, pz)
    g2, v2, e0, e1, e2, z2 = quad_term(lf, k, 2, nt, t2, px, py, pz)
    # the near-active term along which F points most outward (first maximum)
    sel = -1
    best = -_INF
    if z0 >= -eps:
        sel, best = 0, dot3(a0, a1, a2, fx, fy, fz)
    if z1 >= -eps:
        proj = dot3(b0, b1, b2, fx, fy, fz)
        if sel < 0 or proj > best:
            sel, best = 1, proj
    if z2 >= -eps:
        proj = dot3(e0, e1, e2, fx, fy, fz)
        if sel < 0 or proj > best:
            sel, best = 2, proj
    inside = sel < 0
    depth = 0.0
    if inside:  # inside every term: the term with the nearest boundary
        sel, depth = _nearest_term(lf, k, nt, v0, v1, v2, q0, q1, q2)
    if sel == 0:
        nx, ny, nz, gsel = a0, a1, a2, g0
    elif sel == 1:
        nx, ny, nz, gsel = b0, b1, b2, g1
    else:
        nx, ny, nz, gsel = e0, e1, e2, g2
    if gsel <= 1e-12:  # psi at the centre of the selected term: its shortest axis
        ax = lf[k, C_QA + 3 * sel]
        ay = lf[k, C_QA + 3 * sel + 1]
        az = lf[k, C_QA + 3 * sel + 2]
        sgn = -1.0 if dot3(ax, ay, az, fx, fy, fz) > 0.0 else 1.0
        nx, ny, nz = sgn * ax, sgn * ay, sgn * az
        gsel = 1e-12
    fn = dot3(fx, fy, fz, nx, ny, nz)
    tx, ty, tz = fx - fn * nx, fy - fn * ny, fz - fn * nz
    # clip the tangential step at the other terms' boundaries (tangent cone)
    x0 = 0.0 if sel == 0 else tangent_excess(a0, a1, a2, z0, tx, ty, tz)
    x1 = 0.0 if sel == 1 or nt < 2 else tangent_excess(b0, b1, b2, z1, tx, ty, tz)
    x2 = 0.0 if sel == 2 or nt < 3 else tangent_excess(e0, e1, e2, z2, tx, ty, tz)
    ex = x0 * a0 + x1 * b0 + x2 * e0
    ey = x0 * a1 + x1 * b1 + x2 * e1
    ez = x0 * a2 + x1 * b2 + x2 * e2
    tx, ty, tz = tx - ex, ty - ey, tz - ez
    ftn = math.sqrt(dot3(tx, ty, tz, tx, ty, tz))
    m = max(ftn, 1e-300)
    dx, dy, dz = tx / m, ty / m, tz / m
    c2 = 2.0 * lf[k, C_QC + sel]
    kappa = dot3(c2 * lf[k, C_QW + 3 * sel], c2 * lf[k, C_QW + 3 * sel + 1],
                 c2 * lf[k, C_QW + 3 * sel + 2], dx * dx, dy * dy, dz * dz) / gsel
    if inside:
        rx, ry, rz = -depth * nx, -depth * ny, -depth * nz
    else:  # Newton step of every violated term
        p0 = max(z0, 0.0) if v0 else 0.0
        p1 = max(z1, 0.0) if v1 else 0.0
        p2 = max(z2, 0.0) if v2 else 0.0
        rx = p0 * a0 + p1 * b0 + p2 * e0
        ry = p0 * a1 + p1 * b1 + p2 * e1
        rz = p0 * a2 + p1 * b2 + p2 * e2
    cn = math.sqrt(dot3(rx, ry, rz, rx, ry, rz))
    sc = min(1.0, h1 / max(cn, 1e-300))
    return z, nx, ny, nz, tx, ty, tz, kappa, rx * sc, ry * sc, rz * sc, rx, ry, rz


# --------------------------------------------------------------------------------------------
# depth inside a part (the penetration check)


@jit
def quad_depth_value(lf, k, x, y, z):
    """Minus the Euclidean depth of a point in quadric part k (sd_reference._quadric_depth_value).

    max over the used terms of size_k (sqrt q_k - 1): exact for boxes, cylinders and spheres
    (minus the distance to the nearest face inside, a lower bound of the distance outside),
    negative exactly inside, convex along a segment.
    """
    q0, q1, q2, t0, t1, t2 = quad_terms(lf, k, x, y, z)
    v = -_INF
    for i in range(3):
        if lf[k, C_QC + i] > 0.0:
            qi = q0 if i == 0 else (q1 if i == 1 else q2)
            v = max(v, lf[k, C_QS + i] * (math.sqrt(qi) - 1.0))
    return v


@jit
def depth_value(lf, li, k, kind, x, y, z, scratch):
    """The function the penetration check minimises: the Euclidean depth for quadrics, Z else."""
    if kind == KIND_QUAD:
        return quad_depth_value(lf, k, x, y, z)
    return value(lf, li, k, kind, x, y, z, scratch)


@jit
def nearest_boundary_quad(lf, k, x, y, z):
    """Nearest boundary point and normal of an interior point of a quadric part."""
    q0, q1, q2, t0, t1, t2 = quad_terms(lf, k, x, y, z)
    sel = 0
    dbest = _INF
    for i in range(3):
        qi = q0 if i == 0 else (q1 if i == 1 else q2)
        dk = lf[k, C_QS + i] * (1.0 - math.sqrt(min(qi, 1.0))) if lf[k, C_QC + i] > 0.0 else _INF
        if dk < dbest:
            dbest = dk
            sel = i
    c2 = 2.0 * lf[k, C_QC + sel]
    gx = c2 * lf[k, C_QW + 3 * sel] * x
    gy = c2 * lf[k, C_QW + 3 * sel + 1] * y
    gz = c2 * lf[k, C_QW + 3 * sel + 2] * z
    gn = math.sqrt(dot3(gx, gy, gz, gx, gy, gz))
    if gn > 1e-12:
        nx, ny, nz = gx / gn, gy / gn, gz / gn
    else:
        nx, ny, nz = lf[k, C_QA + 3 * sel], lf[k, C_QA + 3 * sel + 1], lf[k, C_QA + 3 * sel + 2]
    return x + dbest * nx, y + dbest * ny, z + dbest * nz, nx, ny, nz


@jit
def deepest_point(lf, li, k, kind, ax, ay, az, dx, dy, dz, scratch):
    """Deepest point of a segment: 9 samples, then 12 golden-section steps.

    The oracle is sd_reference._deepest_points. One evaluation site (e < 9: the samples;
    9, 10: the golden pair; then the steps).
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
            x1 = hi - GOLDEN * (hi - lo)
            x2 = lo + GOLDEN * (hi - lo)
            x = x1
        elif e == 10:
            x = x2
        else:
            left = f1 < f2
            if left:
                hi = x2
                x = hi - GOLDEN * (hi - lo)
            else:
                lo = x1
                x = lo + GOLDEN * (hi - lo)
        fv = depth_value(lf, li, k, kind, ax + x * dx, ay + x * dy, az + x * dz, scratch)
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
