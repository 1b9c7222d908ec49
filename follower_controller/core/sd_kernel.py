"""Compiled (numba) kernels of the steepest-descent distance estimator (thesis ch. 4.2-4.4).

One call per control tick does everything :class:`~.sd_distance.SteepestDescentDistance`
does per tick, row by row ((segment, convex part) pairs) on the flat arrays of
:mod:`.sd_layout`: the part placements, the broad phase, the closed-form half-spaces, for
the other parts the cold start, the penetration check, the iterations of the discretised
steepest descent (4.12)-(4.17) with its warm-start state, the readout, the min over the
convex parts of each obstacle, and the obstacle point velocities. The shape functions are
those of :mod:`.sd_shape_kernels`. ``test/sd_reference.py`` transcribes the same equations
in numpy (the oracle of ``test_sd_kernel.py``).
"""

from __future__ import annotations

import math

from follower_controller.core.sd_layout import (  # noqa: F401 (OUT_*: the output columns)
    ACCEL_COS, ACCEL_MAX, ACCEL_MIN_M, C_CENTRE, C_LOCAL, C_RADIUS, C_SAX, CFG_COLD,
    CFG_COLD_ITER, CFG_COLD_STEP, CFG_CONTACT, CFG_COUNT, CFG_ERROR, CFG_H1, CFG_H2, CFG_ITER,
    CFG_MAX_CHILD, CFG_N_OBS, CFG_N_PARTS, CFG_N_SEG, CFG_PEN_CHECKS, CFG_RESTARTS,
    CFG_RHO_MODE, CFG_SIMPLE, CFG_TOL, CFG_TWIST, ERR_POSES, ERR_RADIUS, ERR_RHO,
    ERR_SEGMENTS, I_COMPOSED, I_KIND, I_NTERM, I_OBS, KAPPA_MAX_PER_M, KIND_HALF, KIND_QUAD,
    KIND_SUPER, KINK_COS, OUT_COLS, OUT_D, OUT_NORMAL, OUT_P_OBSTACLE, OUT_P_ROBOT,
    OUT_VELOCITY, RHO_ARRAY, RHO_NONE, S_ACCEL, S_D_PREV, S_INIT, S_KAPPA, S_N_PREV, S_OUT_CONV,
    S_OUT_D, S_OUT_EVAL, S_OUT_N, S_OUT_PEN, S_OUT_PO, S_OUT_PR, S_PEN, S_PSI, S_PSI_PREV,
    S_STEP_PREV, S_TRUST, TRUST_MIN_RATIO, WRONG_SIDE_M)
from follower_controller.core.sd_shape_kernels import (
    deepest_point, dot3, generic_eval, jit, nearest_boundary_quad, quad_forces, super_eval)

_INF = math.inf


@jit
def _closest(px, py, pz, ax, ay, az, dx, dy, dz, inv_l2):
    """(4.12): c = a + Sat((psi - a) . d / l^2) d."""
    p = dot3(px - ax, py - ay, pz - az, dx, dy, dz) * inv_l2
    p = min(max(p, 0.0), 1.0)
    return ax + p * dx, ay + p * dy, az + p * dz


@jit
def _advance(px, py, pz, cx, cy, cz, nx, ny, nz, tx, ty, tz, mx, my, mz, kappa, trust, accel,
             spx, spy, spz, h2):
    """The step of (4.15) (test oracle: sd_reference._descend).

    The curvature-corrected, over-relaxed, trust-clipped tangential step minus the clipped
    Newton (normal) step; returns the new psi, step, trust, accel and the tangential and
    normal step lengths.
    """
    ftn = math.sqrt(dot3(tx, ty, tz, tx, ty, tz))
    fn = dot3(cx - px, cy - py, cz - pz, nx, ny, nz)
    lam = 1.0 / max(1.0 + fn * min(kappa, KAPPA_MAX_PER_M), 0.5)
    sp = dot3(tx, ty, tz, spx, spy, spz)
    spn = math.sqrt(dot3(spx, spy, spz, spx, spy, spz))
    if sp > ACCEL_COS * ftn * spn and ftn > ACCEL_MIN_M:
        accel = min(2.0 * accel, ACCEL_MAX)
    else:
        accel = 1.0
    scale = min(lam * accel, trust / max(ftn, 1e-300))
    spx, spy, spz = scale * tx, scale * ty, scale * tz
    trust = min(max(0.5 * trust if sp < 0.0 else 2.0 * trust, TRUST_MIN_RATIO * h2), h2)
    return (px + spx - mx, py + spy - my, pz + spz - mz, spx, spy, spz, trust, accel,
            scale * ftn, math.sqrt(dot3(mx, my, mz, mx, my, mz)))


@jit
def _descend(st, row, lf, li, k, kind, ax, ay, az, dx, dy, dz, inv_l2, fixed, qx, qy, qz,
             h1, h2, n_iter, scratch, qs):
    """n_iter iterations of the discretised (4.15) for one row (oracle: sd_reference._descend).

    Returns (z, n, surf (psi minus the Newton correction), c, step_t, step_n) of the last
    evaluated psi; the state row holds the warm start.
    """
    if kind == KIND_QUAD:
        return _descend_quad(st, row, lf, li, k, ax, ay, az, dx, dy, dz, inv_l2, fixed, qx,
                             qy, qz, h1, h2, n_iter, qs)
    return _descend_smooth(st, row, lf, li, k, kind, ax, ay, az, dx, dy, dz, inv_l2, fixed,
                           qx, qy, qz, h1, h2, n_iter, scratch)


@jit
def _descend_quad(st, row, lf, li, k, ax, ay, az, dx, dy, dz, inv_l2, fixed, qx, qy, qz,
                  h1, h2, n_iter, qs):
    """_descend for quadric parts (analytic curvature, exact edges and corners)."""
    px, py, pz = st[row, S_PSI], st[row, S_PSI + 1], st[row, S_PSI + 2]
    kappa, trust, accel = st[row, S_KAPPA], st[row, S_TRUST], st[row, S_ACCEL]
    spx, spy, spz = st[row, S_STEP_PREV], st[row, S_STEP_PREV + 1], st[row, S_STEP_PREV + 2]
    eps = TRUST_MIN_RATIO * h2
    nt = li[k, I_NTERM]
    z = nx = ny = nz = sx = sy = sz = cx = cy = cz = step_t = step_n = 0.0
    ppx, ppy, ppz = px, py, pz
    for _ in range(n_iter):
        if fixed:
            cx, cy, cz = qx, qy, qz
        else:
            cx, cy, cz = _closest(px, py, pz, ax, ay, az, dx, dy, dz, inv_l2)
        (z, nx, ny, nz, tx, ty, tz, kappa, mx, my, mz, rx, ry,
         rz) = quad_forces(lf, k, nt, px, py, pz, cx, cy, cz, h1, eps, qs)
        sx, sy, sz = px - rx, py - ry, pz - rz
        ppx, ppy, ppz = px, py, pz
        px, py, pz, spx, spy, spz, trust, accel, step_t, step_n = _advance(
            px, py, pz, cx, cy, cz, nx, ny, nz, tx, ty, tz, mx, my, mz, kappa, trust, accel,
            spx, spy, spz, h2)
    _store(st, row, px, py, pz, ppx, ppy, ppz, nx, ny, nz, kappa, trust, accel, spx, spy, spz)
    return z, nx, ny, nz, sx, sy, sz, cx, cy, cz, step_t, step_n


@jit
def _descend_smooth(st, row, lf, li, k, kind, ax, ay, az, dx, dy, dz, inv_l2, fixed, qx, qy,
                    qz, h1, h2, n_iter, scratch):
    """_descend for superellipsoids and composites (secant curvature, kinks)."""
    px, py, pz = st[row, S_PSI], st[row, S_PSI + 1], st[row, S_PSI + 2]
    ppx, ppy, ppz = st[row, S_PSI_PREV], st[row, S_PSI_PREV + 1], st[row, S_PSI_PREV + 2]
    npx, npy, npz = st[row, S_N_PREV], st[row, S_N_PREV + 1], st[row, S_N_PREV + 2]
    kappa, trust, accel = st[row, S_KAPPA], st[row, S_TRUST], st[row, S_ACCEL]
    spx, spy, spz = st[row, S_STEP_PREV], st[row, S_STEP_PREV + 1], st[row, S_STEP_PREV + 2]
    if kind == KIND_SUPER:
        fbx, fby, fbz = lf[k, C_SAX], lf[k, C_SAX + 1], lf[k, C_SAX + 2]
    else:
        fbx, fby, fbz = 0.0, 0.0, 1.0
    z = nx = ny = nz = sx = sy = sz = cx = cy = cz = step_t = step_n = 0.0
    for _ in range(n_iter):
        if fixed:
            cx, cy, cz = qx, qy, qz
        else:
            cx, cy, cz = _closest(px, py, pz, ax, ay, az, dx, dy, dz, inv_l2)
        if kind == KIND_SUPER:
            z, gx, gy, gz = super_eval(lf, k, px, py, pz)
        else:
            z, gx, gy, gz = generic_eval(lf, li, k, px, py, pz, scratch)
        gn = math.sqrt(dot3(gx, gy, gz, gx, gy, gz))
        if gn < 1e-12:  # zero gradient: direction from the centre, else the axis
            pn = math.sqrt(dot3(px, py, pz, px, py, pz))
            if pn > 1e-12:
                nx, ny, nz = px / pn, py / pn, pz / pn
            else:
                nx, ny, nz = fbx, fby, fbz
            gn = 1e-12
        else:
            nx, ny, nz = gx / gn, gy / gn, gz / gn
        fx, fy, fz = cx - px, cy - py, cz - pz
        fn = dot3(fx, fy, fz, nx, ny, nz)
        tx, ty, tz = fx - fn * nx, fy - fn * ny, fz - fn * nz
        # a kink (the normal turned: an edge of a composite): also project off n_prev
        cos_nn = dot3(nx, ny, nz, npx, npy, npz)
        kink = cos_nn < KINK_COS
        if kink:
            mmx, mmy, mmz = npx - cos_nn * nx, npy - cos_nn * ny, npz - cos_nn * nz
            mm = dot3(mmx, mmy, mmz, mmx, mmy, mmz)
            if mm > 1e-12:
                coef = dot3(tx, ty, tz, mmx, mmy, mmz) / mm
                tx, ty, tz = tx - coef * mmx, ty - coef * mmy, tz - coef * mmz
        zeta = z / gn
        rx, ry, rz = zeta * nx, zeta * ny, zeta * nz
        zc = min(max(zeta, -h1), h1)
        mx, my, mz = zc * nx, zc * ny, zc * nz
        # secant curvature along the tangential displacement
        ex, ey, ez = px - ppx, py - ppy, pz - ppz
        de = dot3(ex, ey, ez, nx, ny, nz)
        ex, ey, ez = ex - de * nx, ey - de * ny, ez - de * nz
        l2 = dot3(ex, ey, ez, ex, ey, ez)
        if l2 > 1e-18 and not kink:
            k_new = dot3(nx - npx, ny - npy, nz - npz, ex, ey, ez) / l2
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


@jit
def _store(st, row, px, py, pz, ppx, ppy, ppz, nx, ny, nz, kappa, trust, accel, spx, spy,
           spz):
    """Write a pair's descent state back (psi, previous psi and normal, curvature, steps)."""
    st[row, S_PSI], st[row, S_PSI + 1], st[row, S_PSI + 2] = px, py, pz
    st[row, S_PSI_PREV], st[row, S_PSI_PREV + 1], st[row, S_PSI_PREV + 2] = ppx, ppy, ppz
    st[row, S_N_PREV], st[row, S_N_PREV + 1], st[row, S_N_PREV + 2] = nx, ny, nz
    st[row, S_KAPPA], st[row, S_TRUST], st[row, S_ACCEL] = kappa, trust, accel
    st[row, S_STEP_PREV], st[row, S_STEP_PREV + 1], st[row, S_STEP_PREV + 2] = spx, spy, spz


@jit
def _reset(st, row, px, py, pz, nx, ny, nz, trust):
    """Restart a state row at psi (no history)."""
    st[row, S_PSI], st[row, S_PSI + 1], st[row, S_PSI + 2] = px, py, pz
    st[row, S_PSI_PREV], st[row, S_PSI_PREV + 1], st[row, S_PSI_PREV + 2] = px, py, pz
    st[row, S_N_PREV], st[row, S_N_PREV + 1], st[row, S_N_PREV + 2] = nx, ny, nz
    st[row, S_KAPPA] = 0.0
    st[row, S_STEP_PREV] = st[row, S_STEP_PREV + 1] = st[row, S_STEP_PREV + 2] = 0.0
    st[row, S_ACCEL] = 1.0
    st[row, S_TRUST] = trust


@jit
def _cold_setup(st, row, lf, k, ax, ay, az, dx, dy, dz, inv_l2, step):
    """Restart psi at the part's bounding sphere point nearest to the segment (cold start)."""
    ox, oy, oz = lf[k, C_CENTRE], lf[k, C_CENTRE + 1], lf[k, C_CENTRE + 2]
    rad = lf[k, C_RADIUS]
    c0x, c0y, c0z = _closest(ox, oy, oz, ax, ay, az, dx, dy, dz, inv_l2)
    fx, fy, fz = c0x - ox, c0y - oy, c0z - oz
    dist0 = math.sqrt(dot3(fx, fy, fz, fx, fy, fz))
    if dist0 > rad:
        f = rad / dist0
        sx, sy, sz = ox + fx * f, oy + fy * f, oz + fz * f
    else:
        sx, sy, sz = c0x, c0y, c0z
    rx, ry, rz = sx - ox, sy - oy, sz - oz
    rn = math.sqrt(dot3(rx, ry, rz, rx, ry, rz))
    if rn > 1e-12:
        nx, ny, nz = rx / rn, ry / rn, rz / rn
    else:
        nx, ny, nz = 0.0, 0.0, 1.0
    _reset(st, row, sx, sy, sz, nx, ny, nz, step)
    st[row, S_INIT] = 1.0
    st[row, S_PEN] = 0.0


@jit
def _readout(st, row, ev, tol):
    """Distance, normal, witnesses (part frame) at the last evaluated psi (d_prev updated)."""
    z, nx, ny, nz, sx, sy, sz, cx, cy, cz, step_t, step_n = ev
    vx, vy, vz = cx - sx, cy - sy, cz - sz
    vn = math.sqrt(dot3(vx, vy, vz, vx, vy, vz))
    if vn > 1e-9:
        mx, my, mz = vx / vn, vy / vn, vz / vn
    else:
        mx, my, mz = nx, ny, nz
    pen = st[row, S_PEN] != 0.0
    if pen:
        mx, my, mz = nx, ny, nz
        vn = -vn
    st[row, S_D_PREV] = vn
    conv = step_n < tol and step_t < tol
    return vn, mx, my, mz, conv, pen


@jit
def _estimate_row(st, row, lf, li, k, kind, geo, a0, a1, a2, b0, b1, b2, cfg, scratch, qs):
    """One tick of the estimator on a bounded-part row (oracle: sd_reference._update_group)."""
    # segment in the part frame: R^T (x - p)
    ax = a0 * geo[k, 0] + a1 * geo[k, 3] + a2 * geo[k, 6]
    ay = a0 * geo[k, 1] + a1 * geo[k, 4] + a2 * geo[k, 7]
    az = a0 * geo[k, 2] + a1 * geo[k, 5] + a2 * geo[k, 8]
    bx = b0 * geo[k, 0] + b1 * geo[k, 3] + b2 * geo[k, 6]
    by = b0 * geo[k, 1] + b1 * geo[k, 4] + b2 * geo[k, 7]
    bz = b0 * geo[k, 2] + b1 * geo[k, 5] + b2 * geo[k, 8]
    dx, dy, dz = bx - ax, by - ay, bz - az
    l2 = dot3(dx, dy, dz, dx, dy, dz)
    inv_l2 = 1.0 / l2 if l2 > 1e-18 else 0.0
    h1, h2 = cfg[CFG_H1], cfg[CFG_H2]
    n_iter = int(cfg[CFG_ITER])
    tol = cfg[CFG_TOL]
    cold_step = cfg[CFG_COLD_STEP]
    # phase 0: cold start (first tick of the pair, or the far-side restart), 1: the tick's
    # iterations; one call site of the descent keeps the kernel small
    phase = 1
    if st[row, S_INIT] == 0.0:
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
                if st[row, S_D_PREV] <= cfg[CFG_CONTACT] or st[row, S_PEN] != 0.0:
                    cfg[CFG_PEN_CHECKS] += 1
                    qx, qy, qz, zd = deepest_point(lf, li, k, kind, ax, ay, az, dx, dy, dz,
                                                   scratch)
                    fixed = zd < 0.0
                    st[row, S_PEN] = 1.0 if fixed else 0.0
                    if fixed and kind == KIND_QUAD:
                        # the nearest face of an interior point is known in closed form
                        ux, uy, uz, nx, ny, nz = nearest_boundary_quad(lf, k, qx, qy, qz)
                        _reset(st, row, ux, uy, uz, nx, ny, nz, h2)
                else:
                    st[row, S_PEN] = 0.0
            e1, e2, it = h1, h2, n_iter
        ev = _descend(st, row, lf, li, k, kind, ax, ay, az, dx, dy, dz, inv_l2,
                      fixed and phase == 1, qx, qy, qz, e1, e2, it, scratch, qs)
        if phase == 0:
            st[row, S_D_PREV] = -_INF  # the distance is unknown: force the check
            phase = 1
            continue
        vn, mx, my, mz, conv, pen = _readout(st, row, ev, tol)
        z, nx, ny, nz, sx, sy, sz, cx, cy, cz, step_t, step_n = ev
        if restarted or pen or not dot3(cx - sx, cy - sy, cz - sz, nx, ny,
                                        nz) < -WRONG_SIDE_M:
            break
        # the far-side equilibrium: restart from the segment side now
        cfg[CFG_RESTARTS] += 1
        restarted = True
        fixed = False
        phase = 0
    # back to the world: R x + p
    st[row, S_OUT_D] = vn
    st[row, S_OUT_PR] = dot3(geo[k, 0], geo[k, 1], geo[k, 2], cx, cy, cz) + geo[k, 9]
    st[row, S_OUT_PR + 1] = dot3(geo[k, 3], geo[k, 4], geo[k, 5], cx, cy, cz) + geo[k, 10]
    st[row, S_OUT_PR + 2] = dot3(geo[k, 6], geo[k, 7], geo[k, 8], cx, cy, cz) + geo[k, 11]
    st[row, S_OUT_PO] = dot3(geo[k, 0], geo[k, 1], geo[k, 2], sx, sy, sz) + geo[k, 9]
    st[row, S_OUT_PO + 1] = dot3(geo[k, 3], geo[k, 4], geo[k, 5], sx, sy, sz) + geo[k, 10]
    st[row, S_OUT_PO + 2] = dot3(geo[k, 6], geo[k, 7], geo[k, 8], sx, sy, sz) + geo[k, 11]
    st[row, S_OUT_N] = dot3(geo[k, 0], geo[k, 1], geo[k, 2], mx, my, mz)
    st[row, S_OUT_N + 1] = dot3(geo[k, 3], geo[k, 4], geo[k, 5], mx, my, mz)
    st[row, S_OUT_N + 2] = dot3(geo[k, 6], geo[k, 7], geo[k, 8], mx, my, mz)
    st[row, S_OUT_CONV] = 1.0 if conv else 0.0
    st[row, S_OUT_PEN] = 1.0 if pen else 0.0


# --------------------------------------------------------------------------------------------
# the tick


@jit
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


@jit
def _place_parts(poses, lf, li, geo, n_parts):
    """World placement of every part: rot (9), pos (3), bounding-sphere centre (3) in geo."""
    for k in range(n_parts):
        o = li[k, I_OBS]
        if li[k, I_COMPOSED] != 0:
            for i in range(3):
                for j in range(4):
                    acc = poses[4 * o + i, 0] * lf[k, C_LOCAL + j]
                    for m in range(1, 4):
                        acc += poses[4 * o + i, m] * lf[k, C_LOCAL + 4 * m + j]
                    if j < 3:
                        geo[k, 3 * i + j] = acc
                    else:
                        geo[k, 9 + i] = acc
        else:
            for i in range(3):
                for j in range(3):
                    geo[k, 3 * i + j] = poses[4 * o + i, j]
                geo[k, 9 + i] = poses[4 * o + i, 3]
        cx, cy, cz = lf[k, C_CENTRE], lf[k, C_CENTRE + 1], lf[k, C_CENTRE + 2]
        geo[k, 12] = geo[k, 9] + dot3(geo[k, 0], geo[k, 1], geo[k, 2], cx, cy, cz)
        geo[k, 13] = geo[k, 10] + dot3(geo[k, 3], geo[k, 4], geo[k, 5], cx, cy, cz)
        geo[k, 14] = geo[k, 11] + dot3(geo[k, 6], geo[k, 7], geo[k, 8], cx, cy, cz)


@jit
def _halfspace_row(st, row, geo, k, a0, a1, a2, b0, b1, b2):
    """A half-space row, exact: the min of the end points' heights (closed form)."""
    nx, ny, nz = geo[k, 2], geo[k, 5], geo[k, 8]
    za = dot3(a0 - geo[k, 9], a1 - geo[k, 10], a2 - geo[k, 11], nx, ny, nz)
    zb = dot3(b0 - geo[k, 9], b1 - geo[k, 10], b2 - geo[k, 11], nx, ny, nz)
    wa = 1.0 if za < zb - 1e-12 else (0.0 if zb < za - 1e-12 else 0.5)
    wb = 1.0 - wa
    px, py, pz = wa * a0 + wb * b0, wa * a1 + wb * b1, wa * a2 + wb * b2
    dh = min(za, zb)
    st[row, S_OUT_D] = dh
    st[row, S_OUT_PR], st[row, S_OUT_PR + 1], st[row, S_OUT_PR + 2] = px, py, pz
    st[row, S_OUT_PO] = px - dh * nx
    st[row, S_OUT_PO + 1] = py - dh * ny
    st[row, S_OUT_PO + 2] = pz - dh * nz
    st[row, S_OUT_N], st[row, S_OUT_N + 1], st[row, S_OUT_N + 2] = nx, ny, nz
    st[row, S_OUT_CONV] = st[row, S_OUT_EVAL] = 1.0
    st[row, S_OUT_PEN] = 1.0 if dh < 0.0 else 0.0


@jit
def _outside_range(st, row, lf, geo, k, a0, a1, a2, d0, d1, d2, inv_w, rs, rho):
    """Broad phase: whether the row's bounding-sphere lower bound exceeds rho.

    If it does, the bound is the row's output (witnesses on the bounding sphere).
    """
    wx, wy, wz = geo[k, 12] - a0, geo[k, 13] - a1, geo[k, 14] - a2
    t = dot3(wx, wy, wz, d0, d1, d2) * inv_w
    t = min(max(t, 0.0), 1.0)
    nrx, nry, nrz = a0 + t * d0, a1 + t * d1, a2 + t * d2
    fx, fy, fz = nrx - geo[k, 12], nry - geo[k, 13], nrz - geo[k, 14]
    dist = math.sqrt(dot3(fx, fy, fz, fx, fy, fz))
    bound = dist - lf[k, C_RADIUS] - rs
    if dist > 1e-12:
        ux, uy, uz = fx / dist, fy / dist, fz / dist
    else:
        ux, uy, uz = 0.0, 0.0, 1.0
    if not bound <= rho:
        d_axis = bound + rs
        st[row, S_OUT_D] = d_axis
        st[row, S_OUT_PR] = nrx
        st[row, S_OUT_PR + 1] = nry
        st[row, S_OUT_PR + 2] = nrz
        st[row, S_OUT_PO] = nrx - ux * d_axis
        st[row, S_OUT_PO + 1] = nry - uy * d_axis
        st[row, S_OUT_PO + 2] = nrz - uz * d_axis
        st[row, S_OUT_N], st[row, S_OUT_N + 1], st[row, S_OUT_N + 2] = ux, uy, uz
        st[row, S_OUT_CONV] = st[row, S_OUT_EVAL] = st[row, S_OUT_PEN] = 0.0
        return True
    return False


@jit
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
    _place_parts(poses, lf, li, geo, n_parts)
    for s_i in range(n_seg):
        a0, a1, a2 = a_w[s_i, 0], a_w[s_i, 1], a_w[s_i, 2]
        b0, b1, b2 = b_w[s_i, 0], b_w[s_i, 1], b_w[s_i, 2]
        rs = r[s_i]
        d0, d1, d2 = b0 - a0, b1 - a1, b2 - a2
        l2w = dot3(d0, d1, d2, d0, d1, d2)
        inv_w = 1.0 / l2w if l2w > 1e-18 else 0.0
        for k in range(n_parts):
            row = s_i * n_parts + k
            kind = li[k, I_KIND]
            if kind == KIND_HALF:
                _halfspace_row(st, row, geo, k, a0, a1, a2, b0, b1, b2)
                continue
            if use_bp and _outside_range(st, row, lf, geo, k, a0, a1, a2, d0, d1, d2, inv_w,
                                         rs, rho_obs[li[k, I_OBS]]):
                continue
            st[row, S_OUT_EVAL] = 1.0
            _estimate_row(st, row, lf, li, k, kind, geo, a0 - geo[k, 9], a1 - geo[k, 10],
                          a2 - geo[k, 11], b0 - geo[k, 9], b1 - geo[k, 10], b2 - geo[k, 11],
                          cfg, scratch, qs)


@jit
def _output_row(st, row, rs, out, bout, o):
    out[o, 0] = st[row, S_OUT_D] - rs
    for j in range(9):
        out[o, 1 + j] = st[row, S_OUT_PR + j]
    if bout is not None:
        bout[o, 0] = st[row, S_OUT_CONV] != 0.0
        bout[o, 1] = st[row, S_OUT_EVAL] != 0.0
        bout[o, 2] = st[row, S_OUT_PEN] != 0.0


@jit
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
            o = li[k, I_OBS]
            d = st[s_i * n_parts + k, S_OUT_D] - rs
            if k == 0 or li[k - 1, I_OBS] != o:
                if best_k >= 0:
                    _output_row(st, s_i * n_parts + best_k, rs, out, bout,
                                s_i * n_obs + li[best_k, I_OBS])
                best_k = k
                best_d = d
            elif d < best_d:
                best_k = k
                best_d = d
        if best_k >= 0:
            _output_row(st, s_i * n_parts + best_k, rs, out, bout,
                        s_i * n_obs + li[best_k, I_OBS])


@jit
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


@jit
def _work(cfg, work):
    """Views of the work memory: placements (K, 15+), scratch (24,), children (M, 5+)."""
    n_parts = int(cfg[CFG_N_PARTS])
    m = int(cfg[CFG_MAX_CHILD])
    return work[:n_parts], work[n_parts], work[n_parts + 1:n_parts + 1 + m], n_parts + 1 + m


@jit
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


@jit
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
