"""The compiled kernels (`fast_kernels`, `sync_reference`) against the Python formulas.

Each kernel is compared, on random inputs, with the Python implementation it replaced
(sync_law, repulsion, numpy; projection: test/projection_reference.py), to round-off.
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest

from cell.core.sync_reference import compose_offset, compose_offset_rows, ToolState
from cell.core.transforms import cross3
from follower_controller.core import fast_kernels as fk
from follower_controller.core import ramp_in
import sync_law_reference as sl
from follower_controller.core.config import ControllerConfig
from follower_controller.core.joint_limits import safety_parameters
from repulsion_reference import joint_limit_repulsion
from sync_law_reference import sat3
from projection_reference import (
    constrained_basis_rows, free_projector_rows, gamma_rows, ProjectorFilter)

RTOL = 1e-12
NO_ROWS = np.zeros((0, 7))   # no clearance guard rows


def _close(a, b, tol=RTOL):
    a, b = np.asarray(a, float), np.asarray(b, float)
    np.testing.assert_allclose(a, b, rtol=tol, atol=tol * max(1.0, float(np.abs(b).max())))


def _rot(rng) -> np.ndarray:
    return pin.exp3(rng.normal(size=3) * rng.uniform(0.0, 3.0))


def _tool(rng) -> ToolState:
    return ToolState(rng.normal(size=3), _rot(rng), *(rng.normal(size=(4, 3))))


def test_exp3_matches_pinocchio():
    rng = np.random.default_rng(1)
    for scale in (3.0, 1.0, 1e-3, 1e-5, 1e-9, 0.0):
        for _ in range(20):
            v = rng.normal(size=3) * scale
            _close(fk.exp3(*v), pin.exp3(v), 1e-14)


def test_compose_offset_matches_the_formulas():
    rng = np.random.default_rng(2)
    for _ in range(50):
        ld = _tool(rng)
        off = np.eye(4)
        off[:3, :3], off[:3, 3] = _rot(rng), rng.normal(size=3)
        r_w = ld.rotation @ off[:3, 3]
        w, al = ld.angular_velocity, ld.angular_acceleration
        wxr = cross3(w, r_w)
        ref = (ld.position + r_w, ld.rotation @ off[:3, :3], ld.linear_velocity + wxr, w,
               ld.linear_acceleration + cross3(al, r_w) + cross3(w, wxr), al)
        for got, want in zip(compose_offset(ld, off), ref):
            _close(got, want)
        assert compose_offset_rows(ld, off)[1] < 1e-12
    bad = ToolState(np.zeros(3), np.diag([1.0, 1.0, 1.1]), *np.zeros((4, 3)))
    assert compose_offset_rows(bad, np.eye(4))[1] == pytest.approx(0.21)
    nan = ToolState(np.array([0.0, math.nan, 0.0]), np.eye(3), *np.zeros((4, 3)))
    assert compose_offset_rows(nan, np.eye(4))[1] == math.inf
    as_int = ToolState(np.zeros(3, int), np.eye(3, dtype=int), *np.zeros((4, 3), int))
    assert compose_offset(as_int, np.eye(4)).position.tolist() == [0.0, 0.0, 0.0]


def _hermite_basis(u: float) -> tuple[float, ...]:
    """H0, H0', H0'', H1, H1', H1'' at u: the quintics with zero end slopes and curvatures
    (H0: 1 -> 0, H1: slope 1 at 0), solved from their boundary conditions (independent of
    the closed forms in the kernel)."""
    def rows(x):
        return [[x ** k for k in range(6)], [k * x ** (k - 1) if k else 0.0 for k in range(6)],
                [k * (k - 1) * x ** (k - 2) if k > 1 else 0.0 for k in range(6)]]

    A = np.array(rows(0.0) + rows(1.0))
    out = []
    for rhs in ([1, 0, 0, 0, 0, 0], [0, 1, 0, 0, 0, 0]):
        c = np.linalg.solve(A, np.array(rhs, float))
        out += [sum(r[k] * c[k] for k in range(6)) for r in rows(u)]
    return tuple(out)


def _ramp_reference(ref: ToolState, ramp: ramp_in.RampOffset, t_s: float) -> ToolState:
    """The numpy implementation `fast_kernels.ramp_rows` replaced."""
    T = ramp.duration_s
    u = max((t_s - ramp.t0_s) / T, 0.0)
    h0, h0d, h0dd, h1, h1d, h1dd = _hermite_basis(u)
    axis_w = ref.rotation @ ramp.xi0
    return ToolState(
        ref.position + h0 * ramp.dp0 + (T * h1) * ramp.dv0,
        ref.rotation @ pin.exp3(h0 * ramp.xi0),
        ref.linear_velocity + (h0d / T) * ramp.dp0 + h1d * ramp.dv0,
        ref.angular_velocity + (h0d / T) * axis_w,
        ref.linear_acceleration + (h0dd / (T * T)) * ramp.dp0 + (h1dd / T) * ramp.dv0,
        ref.angular_acceleration + (h0dd / (T * T)) * axis_w
        + (h0d / T) * cross3(ref.angular_velocity, axis_w))


def test_ramp_matches_the_formulas():
    rng = np.random.default_rng(3)
    for _ in range(30):
        ref = _tool(rng)
        ramp = ramp_in.make_ramp(0.0, rng.normal(size=3), rng.normal(size=3), _rot(rng), ref,
                                 min_duration_s=0.3, accel_max_mps2=5.0,
                                 angular_accel_max_radps2=5.0)
        for t in (-0.1, 0.0, 0.01, 0.5 * ramp.duration_s, 0.999 * ramp.duration_s):
            got, running = ramp_in.apply_ramp(ref, ramp, t)
            assert running
            for g, w in zip(got, _ramp_reference(ref, ramp, t)):
                _close(g, w)
        assert ramp_in.apply_ramp(ref, ramp, ramp.duration_s) == (ref, False)


def _task_state(rng):
    J = rng.normal(size=(6, 6))
    Jd = rng.normal(size=(6, 6))
    v = rng.normal(size=6)
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = _rot(rng), rng.normal(size=3)
    des = np.empty((8, 3))
    des[0], des[1:4], des[4:] = rng.normal(size=3), _rot(rng), rng.normal(size=(4, 3))
    return J, Jd, v, T, des


def test_task_terms_match_numpy_and_sync_law():
    rng = np.random.default_rng(4)
    lam2, damping = 1e-6, 0.03
    for _ in range(50):
        J, Jd, v, T, des = _task_state(rng)
        A_inv, s = np.empty((6, 6)), np.empty(fk.TASK_SIZE)
        fk.task_terms(J, Jd, v, T, des, lam2, damping, A_inv, s)
        tw = J @ v
        _close(A_inv, np.linalg.inv(J @ J.T + lam2 * np.eye(6)), 1e-10)
        _close(s[fk.TS_TWIST:fk.TS_TWIST + 6], tw)
        _close(s[fk.TS_DJDQ:fk.TS_DJDQ + 6], Jd @ v)
        _close(s[fk.TS_E:fk.TS_E + 3], T[:3, 3] - des[0])
        _close(s[fk.TS_DE:fk.TS_DE + 3], tw[:3] - des[4])
        phi, dphi = sl.orientation_terms(T[:3, :3], des[1:4], tw[3:].tolist(),
                                         des[5].tolist(), damping)
        _close(s[fk.TS_PHI:fk.TS_PHI + 3], phi)
        _close(s[fk.TS_DPHI:fk.TS_DPHI + 3], dphi, 1e-10)
        assert s[fk.TS_DET] == pytest.approx(np.linalg.det(J), rel=1e-10)


def _torque_reference(cfg, J, A_inv, s, des, sync, T, M, nle, q, v, extra, P, lim):
    """The Python/numpy step tail `fast_kernels.torque` replaced."""
    e, de = s[fk.TS_E:fk.TS_E + 3].tolist(), s[fk.TS_DE:fk.TS_DE + 3].tolist()
    phi = tuple(s[fk.TS_PHI:fk.TS_PHI + 3].tolist())
    dphi = tuple(s[fk.TS_DPHI:fk.TS_DPHI + 3].tolist())
    omega = s[fk.TS_TWIST + 3:fk.TS_TWIST + 6].tolist()
    e_fb, s1 = sat3(e, cfg.position_error_max_m)
    de_fb, s2 = sat3(de, cfg.velocity_error_max_mps)
    phi_fb, s3 = sat3(list(phi), cfg.orientation_error_max_rad)
    dphi_fb, s4 = sat3(list(dphi), cfg.angular_velocity_error_max_radps)
    a_d = des[6].tolist()
    u_p = [a_d[i] - cfg.kp_per_s2 * e_fb[i] - cfg.kd_per_s * de_fb[i] + extra[6 + i]
           for i in range(3)]
    pd = [cfg.kpo_per_s2 * phi_fb[i] + cfg.kdo_per_s * dphi_fb[i] + extra[9 + i]
          for i in range(3)]
    u_p, s5 = sat3(u_p, cfg.linear_accel_max_mps2)
    u_o = sl.orientation_command(T[:3, :3].tolist(), omega, des[7].tolist(), phi, dphi, pd)
    u_o, s6 = sat3(u_o, cfg.angular_accel_max_radps2)
    U = np.array(u_p + u_o) + extra[:6]
    qdd = J.T @ (A_inv @ (U - s[fk.TS_DJDQ:fk.TS_DJDQ + 6]))
    qdd = qdd + joint_limit_repulsion(q, lim[0], lim[1], rho0_rad=cfg.joint_limit_rho0_rad,
                                      eta=cfg.joint_limit_eta_rad3ps2,
                                      max_radps2=cfg.joint_limit_accel_max_radps2)
    tau = M @ qdd + nle + lim[2] * v
    clipped = np.minimum(np.maximum(tau, -lim[3]), lim[3])
    e_sync = T[:3, 3] - sync[0]
    return (clipped, e_sync, np.linalg.norm(e_sync), np.linalg.norm(P @ e_sync),
            sl.rotation_angle(sync[1:4], T[:3, :3]),
            any([s1, s2, s3, s4, s5, s6]) or bool(np.any(clipped != tau)))


def test_torque_matches_sync_law():
    rng = np.random.default_rng(5)
    cfg = ControllerConfig(joint_safety=False)  # the thesis law as is (test_joint_limits.py)
    prm, sp = fk.law_parameters(cfg), safety_parameters(cfg)
    for k in range(60):
        J, Jd, v, T, des = _task_state(rng)
        A_inv, s = np.empty((6, 6)), np.empty(fk.TASK_SIZE)
        fk.task_terms(J, Jd, v, T, des, 1e-6, 0.03, A_inv, s)
        s[fk.TS_E:fk.TS_E + 12] *= rng.uniform(0.01, 2.0)   # saturated or not
        sync = des.copy()
        sync[0] += rng.normal(size=3) * 0.1
        Mq = rng.normal(size=(6, 6))
        M = Mq @ Mq.T + np.eye(6)
        nle, q = rng.normal(size=6), rng.uniform(-3.0, 3.0, size=6)
        lim = np.array([np.full(6, -3.1), np.full(6, 3.1), rng.uniform(0, 4, 6),
                        np.full(6, 1e9 if k % 2 else 50.0), np.full(6, 20.0), np.full(6, 3.0)])
        extra = rng.normal(size=12) if k % 3 else np.zeros(12)
        n = rng.normal(size=3)
        P = np.eye(3) - np.outer(n, n) / (n @ n)
        out = np.empty(fk.OUT_SIZE)
        fk.torque(J, A_inv, s, des, sync, T, M, nle, q, v, extra, P, lim, prm, True, sp, NO_ROWS,
                  out)
        tau, e_sync, e_n, ep_n, ang, sat = _torque_reference(cfg, J, A_inv, s, des, sync, T,
                                                             M, nle, q, v, extra, P, lim)
        _close(out[:6], tau, 1e-11)
        _close(out[6:9], e_sync)
        f = out[fk.OUT_FLAGS:]
        assert f[0] == pytest.approx(e_n, rel=1e-12)
        assert f[1] == pytest.approx(ep_n, rel=1e-12)
        assert f[2] == pytest.approx(ang, rel=1e-12, abs=1e-14)
        assert bool(f[3]) == sat and f[4] == 0.0
        assert f[5:].tolist() == [1.0, 1.0, -1.0]  # (layer off: no scaling)
    nle[0] = math.nan
    M[0, 0] = math.inf
    fk.torque(J, A_inv, s, des, sync, T, M, nle, q, v, extra, P, lim, prm, False, sp, NO_ROWS,
              out)
    assert out[fk.OUT_FLAGS + 4] == 1.0 and out[0] == 0.0
    _close(out[1:6], np.clip(nle[1:], -lim[3, 1:], lim[3, 1:]))


def _contacts_reference(cfg, body, points, forces, group, Jw, support, A_inv, J, T, s, t,
                        pos: ProjectorFilter, ori: ProjectorFilter):
    """The Python `_contacts` that `fast_kernels.contacts` replaced."""
    full = cfg.avoidance == 'full_body'
    keys = sorted(set(group.tolist()))
    wr = np.concatenate((forces, np.cross(points, forces)), axis=1)
    G = (wr @ Jw) * support[body]
    onehot = np.zeros((len(keys), len(body)))
    onehot[[keys.index(g) for g in group.tolist()], range(len(body))] = 1.0
    Wg = (onehot @ G) @ (A_inv @ J).T
    if not full:
        Wg[:, 3:] = 0.0
    Wgl = Wg.tolist()
    # γ and β see the errors the PD sees: saturated as in `torque`
    e, de, phi, dphi = (sat3(s[fk.TS_E + 3 * i:fk.TS_E + 3 * i + 3].tolist(), bound)[0]
                        for i, bound in enumerate((cfg.position_error_max_m,
                                                   cfg.velocity_error_max_mps,
                                                   cfg.orientation_error_max_rad,
                                                   cfg.angular_velocity_error_max_radps)))
    W = [sum(col) for col in zip(*Wgl)]
    wp, _ = sat3(W[:3], cfg.repulsion_max_mps2)
    wo, _ = sat3(W[3:], cfg.repulsion_angular_max_radps2)
    strength = [w[0] ** 2 + w[1] ** 2 + w[2] ** 2 for w in Wgl]
    fmin2 = cfg.contact_force_min_mps2 ** 2
    act = sorted((k for k in range(len(keys)) if strength[k] > fmin2),
                 key=lambda k: -strength[k])
    gamma, beta, P, nb = [0.0] * 3, [0.0] * 3, None, 0
    if act:
        basis = constrained_basis_rows([Wgl[k][:3] for k in act], cfg.contact_merge_angle_rad)
        nb = len(basis)
        P = free_projector_rows(basis)
        dP, ddP = pos.update_rows(t, P, (tuple(keys[k] for k in act), nb))
        gamma, _ = sat3(gamma_rows(P, dP, ddP, e, de, cfg.kd_per_s, cfg.gamma_mode),
                        cfg.gamma_max_mps2)
    else:
        pos.reset()
    if full:
        # the rate inverse is the map of the actual angles (not a feedback term): raw Φ
        phi_raw = s[fk.TS_PHI:fk.TS_PHI + 3]
        Binv = sl.rate_inverse_rows(phi_raw[0], phi_raw[1], cfg.rpy_singularity_damping)
        Rl = T[:3, :3].tolist()
        Fo = [sl.matvec3(Binv, sl.matvec3_t(Rl, w[3:])) for w in Wgl]
        o_s = [f[0] ** 2 + f[1] ** 2 + f[2] ** 2 for f in Fo]
        o_act = sorted((k for k in range(len(keys)) if o_s[k] > fmin2), key=lambda k: -o_s[k])
        if o_act:
            ob = constrained_basis_rows([Fo[k] for k in o_act], cfg.contact_merge_angle_rad)
            Po = free_projector_rows(ob)
            dPo, ddPo = ori.update_rows(t, Po, (tuple(keys[k] for k in o_act), len(ob)))
            b = gamma_rows(Po, dPo, ddPo, phi, dphi, cfg.kdo_per_s, cfg.gamma_mode)
            beta, _ = sat3([-b[0], -b[1], -b[2]], cfg.gamma_max_mps2)
        else:
            ori.reset()
    return np.array(wp + wo + gamma + beta), P, nb


@pytest.mark.parametrize('avoidance', ['full_body', 'full_body_position', 'end_effector'])
@pytest.mark.parametrize('gamma_mode', ['velocity', 'full'])
def test_contacts_match_the_python_contacts(avoidance, gamma_mode):
    rng = np.random.default_rng(6)
    cfg = ControllerConfig(avoidance=avoidance, gamma_mode=gamma_mode)
    cp = fk.contact_parameters(cfg)
    support = np.tril(np.ones((6, 6)))
    pos, ori = ProjectorFilter(cfg.normal_filter_tau_s), ProjectorFilter(cfg.normal_filter_tau_s)
    fpos, fori = np.zeros(fk.FILTER_SIZE), np.zeros(fk.FILTER_SIZE)
    kpos, kori = np.zeros(40, np.int64), np.zeros(40, np.int64)
    J, Jd, v, T, des = _task_state(rng)
    Jw = rng.normal(size=(6, 6))
    body0 = rng.integers(0, 6, size=4)
    for tick in range(80):
        t = tick * 1e-3
        J = J + 1e-3 * rng.normal(size=(6, 6))
        A_inv, s = np.empty((6, 6)), np.empty(fk.TASK_SIZE)
        fk.task_terms(J, Jd, v, T, des, 1e-6, cfg.rpy_singularity_damping, A_inv, s)
        K = 4 if tick < 40 else int(rng.integers(1, 6))
        body = body0 if K == 4 else rng.integers(0, 6, size=K)
        points = rng.normal(size=(K, 3))
        forces = rng.normal(size=(K, 3)) * (0.5 if tick % 7 else 1e-4)
        group = np.array([3, -1, 3, 7][:K] + [-2] * max(0, K - 4), dtype=np.int64)
        out, normals = np.empty(fk.CONTACT_OUT_SIZE), np.empty((3, 3))
        active = fk.contacts(body, points, forces, group, Jw, support, A_inv, J, T, s, cp,
                             fpos, kpos, fori, kori, t, out, normals)
        if not active:
            kpos[0] = 0
        ref, P, nb = _contacts_reference(cfg, body, points, forces, group, Jw, support, A_inv,
                                         J, T, s, t, pos, ori)
        _close(out[:fk.CO_SAT], ref, 1e-9)
        assert bool(active) == (P is not None) and int(out[fk.CO_NB]) == nb
        if P is not None:
            _close(out[fk.CO_P:fk.CO_P + 9], np.ravel(P), 1e-10)


def test_extrapolate_matches_the_tracker_formulas():
    rng = np.random.default_rng(7)
    n = 6
    T = np.tile(np.eye(4), (n, 1, 1))
    for i in range(n):
        T[i, :3, :3], T[i, :3, 3] = _rot(rng), rng.normal(size=3)
    v, w = rng.normal(size=(n, 3)), rng.normal(size=(n, 3))
    stamp = rng.uniform(0.0, 0.3, size=n)
    motion = np.array([0, 1, 2, 2, 1, 0], dtype=np.int64)
    out, age = np.empty_like(T), np.empty(n)
    fk.extrapolate(T, v, w, stamp, motion, 0.2, 0.15, out, age)
    for i in range(n):
        h = min(max(0.2 - stamp[i], 0.0), 0.15)
        want = T[i].copy()
        if h > 0.0 and motion[i]:
            want[:3, 3] += h * v[i]
            if motion[i] == 2:
                want[:3, :3] = pin.exp3(h * w[i]) @ T[i, :3, :3]
        _close(out[i], want)
        assert age[i] == 0.2 - stamp[i]


def test_body_twists_and_point_speed():
    rng = np.random.default_rng(8)
    support = np.tril(np.ones((6, 6)))
    v, Jw = rng.normal(size=6), rng.normal(size=(6, 6))
    tw = np.empty((6, 6))
    fk.body_twists(support, v, Jw, tw)
    _close(tw, (support * v) @ Jw.T)
    a, b = rng.normal(size=(6, 3)), rng.normal(size=(6, 3))
    speeds = [np.linalg.norm(tw[s, :3] + np.cross(tw[s, 3:], p))
              for s in range(6) for p in (a[s], b[s])]
    assert fk.max_point_speed(tw, a, b) == pytest.approx(max(speeds), rel=1e-12)


# -- capsule axes and the leader/self capsule pairs -----------------------------------------


@pytest.fixture(scope='module')
def arms():
    from cell.core.cell_config import load_cell_config
    from cell.core.robot import load_robot
    cc = load_cell_config()
    return load_robot(cc.follower), load_robot(cc.leader)


def test_capsule_axes_match_pinocchio(arms):
    from follower_controller.core.controller import _Capsules
    rng = np.random.default_rng(9)
    for robot in arms:
        caps = _Capsules(robot)
        assert caps.chain is not None
        data = robot.model.createData()
        for _ in range(100):
            q = rng.uniform(-math.pi, math.pi, robot.nq)
            pin.forwardKinematics(robot.model, data, q)
            a, b = caps.axes(data, q)
            a0, b0 = caps.axes(data)   # from Pinocchio's placements
            np.testing.assert_allclose(a, a0, rtol=0.0, atol=1e-12)
            np.testing.assert_allclose(b, b0, rtol=0.0, atol=1e-12)
            seg = robot.segments(q)
            np.testing.assert_allclose(a, seg.a, rtol=0.0, atol=1e-12)
            np.testing.assert_allclose(b, seg.b, rtol=0.0, atol=1e-12)
            a1, b1 = caps.axes_at(q)
            np.testing.assert_array_equal(a1, a)


class _CoalArmScene:
    """The coal oracle of `controller._ArmScene`: both arms in one Pinocchio model,
    ``coal.Capsule`` pairs, one ``pin.computeDistances`` (the implementation it replaced)."""

    def __init__(self, follower, caps, leader, lcaps, self_pairs):
        import coal
        from follower_controller.core.distance import capsule_placement
        m = pin.Model(leader.model)
        for i in range(1, m.njoints):
            m.names[i] = 'leader/' + m.names[i]
        for f in m.frames:
            f.name = 'leader/' + f.name
        self.model = pin.appendModel(follower.model, m, 0, pin.SE3.Identity())
        self.data = self.model.createData()
        self.nq_f = follower.nq
        gm = pin.GeometryModel()
        ids = []
        for c, off in ((caps, 0), (lcaps, follower.model.njoints - 1)):
            ids.append([])
            for k in range(c.count):
                pl, length = capsule_placement(c.pab[k, :3, 0], c.pab[k, :3, 1])
                ids[-1].append(gm.addGeometryObject(pin.GeometryObject(
                    f'g{off}_{k}', c.joint[k] + off, pl,
                    coal.Capsule(float(c.radius[k]), length))))
        self.pairs = []
        for i in range(caps.n_env):   # (self_only capsules meet no leader capsule)
            for j in range(lcaps.n_env):
                gm.addCollisionPair(pin.CollisionPair(ids[0][i], ids[1][j]))
                self.pairs.append((-1, i, j, caps.radius[i], lcaps.radius[j]))
        for i, j in self_pairs.tolist():
            gm.addCollisionPair(pin.CollisionPair(ids[0][i], ids[0][j]))
            self.pairs.append((-2, i, j, caps.radius[i], caps.radius[j]))
        self.gm, self.gd = gm, pin.GeometryData(gm)
        for req in self.gd.distanceRequests:
            req.enable_signed_distance = True

    def update(self, q, lq):
        """[(kind, i, j, d, point_i, point_j, normal)] of every pair."""
        qc = np.concatenate((q, lq))
        pin.forwardKinematics(self.model, self.data, qc)
        pin.updateGeometryPlacements(self.model, self.data, self.gm, self.gd)
        pin.computeDistances(self.gm, self.gd)
        out = []
        for (kind, i, j, ri, rj), res in zip(self.pairs, self.gd.distanceResults):
            p1, p2 = res.getNearestPoint1(), res.getNearestPoint2()
            d = res.min_distance
            w = p1 - p2
            if d > 1e-9 and np.linalg.norm(w) > 1e-12:
                n = w / np.linalg.norm(w)
            else:
                n = -res.normal
            out.append((kind, i, j, d, p1 + ri * n, p2 - rj * n, n))
        return out


def test_capsule_pairs_match_coal(arms):
    """The closed-form leader/self pairs against coal's capsule distances, to 1e-9."""
    from follower_controller.core.controller import _ArmScene, _Capsules
    follower, leader = arms
    caps, lcaps = _Capsules(follower), _Capsules(leader)
    self_pairs = np.asarray(follower.self_pairs, dtype=int).reshape(-1, 2)
    oracle = _CoalArmScene(follower, caps, leader, lcaps, self_pairs)
    scene = _ArmScene(follower, caps, leader, lcaps, self_pairs, math.inf, math.inf)
    rng = np.random.default_rng(10)
    base = np.array([0.4, -1.2, 1.3, 0.0, 0.6, 0.0])
    n_overlap = n_cross = 0
    for k in range(300):
        q = rng.uniform(-math.pi, math.pi, 6)
        # a leader near the follower half of the time, often overlapping it
        lq = rng.uniform(-math.pi, math.pi, 6) if k % 2 else base + rng.normal(size=6) * 0.6
        a, b = caps.axes(follower.data, q)
        la, lb = lcaps.axes_at(lq)
        hits, min_d = scene.update(q, lq, True, (a, b))
        assert scene.update(q, lq, True) == (hits, min_d)
        want = oracle.update(q, lq)
        assert len(hits) == len(want)
        assert min_d == pytest.approx(min(w[3] for w in want), abs=1e-9)
        for h, w in zip(hits, want):
            assert (h.kind, h.i, h.j) == w[:3]
            assert h.distance == pytest.approx(w[3], abs=1e-9)
            n_overlap += w[3] < 0.0
            np.testing.assert_allclose(h.point_i, w[4], rtol=0.0, atol=1e-9)
            np.testing.assert_allclose(h.point_j, w[5], rtol=0.0, atol=1e-9)
            gap = np.subtract(h.point_i, h.point_j)
            if np.linalg.norm(gap) > 1e-9:
                np.testing.assert_allclose(h.normal, w[6], rtol=0.0, atol=1e-9)
            else:   # crossing axes (coal: some unit normal): the common perpendicular
                n_cross += 1
                ea = b[h.i] - a[h.i]
                eb = (lb[h.j] - la[h.j]) if h.kind == -1 else (b[h.j] - a[h.j])
                assert np.linalg.norm(h.normal) == pytest.approx(1.0, abs=1e-12)
                assert abs(np.dot(h.normal, ea)) < 1e-9 and abs(np.dot(h.normal, eb)) < 1e-9
    # (crossing axes occur only with capsules sharing an end point; the fitted ones do not:
    # test_segment_closest_degenerate_cases covers that branch)
    assert n_overlap > 10
    # the leader off, ranges: only the self pairs within range
    scene = _ArmScene(follower, caps, leader, lcaps, self_pairs, 0.2, 0.3)
    q = rng.uniform(-math.pi, math.pi, 6)
    a, b = caps.axes(follower.data, q)
    hits, min_d = scene.update(q, None, True, (a, b))
    want = [w for w in oracle.update(q, base) if w[0] == -2]
    assert min_d == pytest.approx(min(w[3] for w in want), abs=1e-9)
    assert [(h.i, h.j) for h in hits] == [w[1:3] for w in want if w[3] <= 0.3]
    assert scene.update(q, None, False) == ([], math.inf)


def test_segment_closest_degenerate_cases():
    p, q = np.zeros(3), np.array([1.0, 0.0, 0.0])
    assert fk.segment_closest(p, p, p + 1.0, p + 1.0) == (0.0, 0.0)   # two points
    s, t = fk.segment_closest(p, p, np.array([0.5, 1.0, 0.0]), np.array([0.5, -1.0, 0.0]))
    assert (s, t) == (0.0, 0.5)
    s, t = fk.segment_closest(p, q, np.array([2.0, 1.0, 0.0]), np.array([2.0, 1.0, 0.0]))
    assert (s, t) == (1.0, 0.0)
    s, t = fk.segment_closest(p, q, np.array([0.0, 1.0, 0.0]), np.array([1.0, 1.0, 0.0]))
    assert t == pytest.approx(s)   # parallel: one pair of the closest set
    out = np.empty((1, fk.PAIR_OUT_SIZE))   # crossing axes: a unit normal anyway
    a = np.array([[-1.0, 0.0, 0.0]])
    b = np.array([[1.0, 0.0, 0.0]])
    la, lb = np.array([[0.0, -1.0, 0.0]]), np.array([[0.0, 1.0, 0.0]])
    nh, d = fk.capsule_pairs(a, b, la, lb, np.array([0.1]), np.array([0.1]),
                             np.array([[fk.PAIR_LEADER, 0, 0]], dtype=np.int64),
                             np.array([0.5]), out)
    assert (nh, d) == (1.0, -0.2)
    assert np.linalg.norm(out[0, 8:11]) == pytest.approx(1.0)
    assert abs(out[0, 8]) < 1e-12 and abs(out[0, 9]) < 1e-12   # the common perpendicular


# -- repulsion pairs ------------------------------------------------------------------------


def _point_vel(w, p):
    """v_O + ω × p on floats (the controller's former per-pair Python)."""
    return [w[0] + w[4] * p[2] - w[5] * p[1], w[1] + w[5] * p[0] - w[3] * p[2],
            w[2] + w[3] * p[1] - w[4] * p[0]]


def _obstacle_forces_python(near, index, ttc, gid, tw, cfg):
    """The per-pair Python loop `fast_kernels.obstacle_forces` replaced."""
    from follower_controller.core.repulsion import distance_field_scalar, ttc_field_scalar
    out = []
    for row, (s, j) in zip(near.tolist(), index.tolist()):
        d, p, n, vo = row[0], row[1:4], row[7:10], row[10:13]
        if ttc[j]:
            vr = _point_vel(tw[s].tolist(), p)
            d_dot = (n[0] * (vr[0] - vo[0]) + n[1] * (vr[1] - vo[1])
                     + n[2] * (vr[2] - vo[2]))
            mag = ttc_field_scalar(d, d_dot, cfg.ttc0_s, cfg.eta_ttc_m_s,
                                   cfg.repulsion_max_mps2, cfg.ttc_guard_rho0_m,
                                   cfg.eta_distance_m4ps2)
        else:
            mag = distance_field_scalar(d, cfg.rho0_m, cfg.eta_distance_m4ps2,
                                        cfg.repulsion_max_mps2)
        if mag > 0.0:
            out.append((s, p, [mag * n[0], mag * n[1], mag * n[2]], gid[j]))
    return out


def _arm_forces_python(hits, pairs, tw, ltw, cfg):
    """The per-hit Python loop `fast_kernels.arm_forces` replaced."""
    from follower_controller.core.repulsion import distance_field_scalar, ttc_field_scalar
    fmax = cfg.repulsion_max_mps2
    out = []
    for row in hits.tolist():
        kind, i, j = pairs[int(row[0])].tolist()
        d, ci, cj, n = row[1], row[2:5], row[5:8], row[8:11]
        if kind == fk.PAIR_SELF:
            mag = distance_field_scalar(d, cfg.self_rho0_m, cfg.self_eta_m4ps2, fmax)
            if mag > 0.0:
                f = [mag * n[0], mag * n[1], mag * n[2]]
                out += [(i, ci, f, fk.GROUP_SELF), (j, cj, [-f[0], -f[1], -f[2]], fk.GROUP_SELF)]
            continue
        if cfg.leader_field == 'ttc':
            vr = _point_vel(tw[i].tolist(), ci)
            vo = _point_vel(ltw[j].tolist(), cj) if len(ltw) else [0.0, 0.0, 0.0]
            d_dot = sum(n[k] * (vr[k] - vo[k]) for k in range(3))
            mag = ttc_field_scalar(d, d_dot, cfg.ttc0_s, cfg.eta_ttc_m_s, fmax,
                                   cfg.ttc_guard_rho0_m, cfg.eta_distance_m4ps2)
        else:
            mag = distance_field_scalar(d, cfg.rho0_m, cfg.eta_distance_m4ps2, fmax)
        if mag > 0.0:
            out.append((i, ci, [mag * n[0], mag * n[1], mag * n[2]], fk.GROUP_LEADER))
    return out


def _rows(n, body, pts, frc, grp, start=0):
    return [(int(body[k]), pts[k].tolist(), frc[k].tolist(), int(grp[k]))
            for k in range(start, n)]


def _unit_rows(rng, n):
    x = rng.normal(size=(n, 3))
    return x / np.linalg.norm(x, axis=1)[:, None]


def test_obstacle_forces_match_the_python_loop():
    rng = np.random.default_rng(21)
    cfg = ControllerConfig()
    fp = fk.field_parameters(cfg)
    for _ in range(30):
        k, n_obs = int(rng.integers(0, 40)), 7
        near = np.empty((k, 13))
        near[:, 0] = rng.uniform(-0.02, 1.2 * cfg.ttc_influence_m, k)
        near[:3, 0] = [0.0, 1e-101, cfg.rho0_m][:k]
        near[:, 1:7] = rng.normal(size=(k, 6))
        near[:, 7:10] = _unit_rows(rng, k)
        near[:, 10:13] = rng.normal(size=(k, 3))
        index = np.column_stack((rng.integers(0, 6, k), rng.integers(0, n_obs, k)))
        ttc = rng.integers(0, 2, n_obs)
        gid = rng.integers(0, 100, n_obs)
        tw = rng.normal(size=(6, 6))
        body, pts, frc, grp = (np.zeros(k, np.int64), np.zeros((k, 3)), np.zeros((k, 3)),
                               np.zeros(k, np.int64))
        m = fk.obstacle_forces(near, index, ttc, gid, tw, fp, np.ones(6, np.int64), body, pts,
                               frc, grp)
        want = _obstacle_forces_python(near, index, ttc, gid, tw, cfg)
        assert _rows(m, body, pts, frc, grp) == want


@pytest.mark.parametrize('leader_field', ['distance', 'ttc'])
def test_arm_forces_match_the_python_loop(leader_field):
    rng = np.random.default_rng(22)
    cfg = ControllerConfig(leader_field=leader_field)
    fp = fk.field_parameters(cfg)
    pairs = np.array([[fk.PAIR_LEADER, i, j] for i in range(6) for j in range(5)]
                     + [[fk.PAIR_SELF, i, j] for i in range(4) for j in range(i + 2, 6)],
                     dtype=np.int64)
    for it in range(30):
        h = int(rng.integers(0, 25))
        hits = np.empty((h, fk.PAIR_OUT_SIZE))
        hits[:, 0] = rng.integers(0, len(pairs), h)
        hits[:, 1] = rng.uniform(-0.01, 0.2, h)
        hits[:, 2:8] = rng.normal(size=(h, 6))
        hits[:, 8:11] = _unit_rows(rng, h)
        tw = rng.normal(size=(6, 6))
        ltw = rng.normal(size=(5, 6)) if it % 2 else np.zeros((0, 6))
        start = int(rng.integers(0, 3))
        m = start + 2 * h
        body, pts, frc, grp = (np.zeros(m, np.int64), np.zeros((m, 3)), np.zeros((m, 3)),
                               np.zeros(m, np.int64))
        n = fk.arm_forces(hits, pairs, tw, ltw, fp, start, body, pts, frc, grp)
        want = _arm_forces_python(hits, pairs, tw, ltw, cfg)
        assert _rows(n, body, pts, frc, grp, start) == want


def test_field_kernels_match_repulsion_scalars():
    from follower_controller.core.repulsion import distance_field_scalar, ttc_field_scalar
    rng = np.random.default_rng(23)
    ds = np.concatenate(([0.0, -1e-3, 1e-101, 1e-100, 1e-200, 0.18], rng.uniform(-0.01, 0.3, 200)))
    for d in ds.tolist():
        assert fk._field(d, 0.18, 0.2, 200.0) == distance_field_scalar(d, 0.18, 0.2, 200.0)
        for dd in (-5.0, -0.3, -1e-9, 0.0, 0.4):
            assert (fk._ttc_field(d, dd, 0.5, 0.5, 200.0, 0.04, 0.2)
                    == ttc_field_scalar(d, dd, 0.5, 0.5, 200.0, 0.04, 0.2))


def test_tracker_predict_arrays_match_predict():
    """`ObstacleTracker.predict_arrays` holds what `predict` returns as objects."""
    from cell.core.obstacles import Sphere
    from cell.core.observation import ObstacleObservation
    from follower_controller.core.tracker import ObstacleTracker
    rng = np.random.default_rng(24)
    tr = ObstacleTracker()
    shapes = [Sphere(0.1), Sphere(0.2), Sphere(0.3)]
    poses = [np.eye(4) for _ in shapes]
    for f in range(6):
        for i, T in enumerate(poses):
            T[:3, 3] += rng.normal(size=3) * 0.01 * i
            if i == 2:
                T[:3, :3] = pin.exp3(rng.normal(size=3) * 0.05) @ T[:3, :3]
        tr.update([ObstacleObservation(i, s, T.copy(), 0.03 * f) for i, (s, T) in
                   enumerate(zip(shapes, poses)) if not (f == 5 and i == 0)])
        now = 0.03 * f + 0.01
        arr = tr.predict_arrays(now)
        objs = tr.predict(now)
        assert tr.predict_arrays(now) is arr and tr.predict(now) is objs
        n = len(objs)
        assert arr.ids == [o.id for o in objs] and arr.key == [(o.id, o.shape) for o in objs]
        for k, o in enumerate(objs):
            assert arr.poses[k].tolist() == o.pose.tolist()
            assert arr.twist[k].tolist() == o.linear_velocity.tolist()
            assert arr.twist[n + k].tolist() == o.angular_velocity.tolist()
            assert arr.age[k] == o.age_s
    assert tr.predict_arrays(10.0).ids == [] and tr.predict(10.0) == []


def test_tracker_update_matches_the_numpy_filter():
    """`ObstacleTracker.update` (Python floats) gives the velocities of the numpy formulas
    it replaced: v ← v + a ((p_k - p_{k-1}) / Δt - v), ω ← ω + a (R_{k-1} Log(R_{k-1}ᵀ R_k)
    / Δt - ω), a = Δt / (τ + Δt) (1 for the first difference), clipped."""
    from cell.core.obstacles import Box
    from cell.core.observation import ObstacleObservation
    from follower_controller.core.tracker import ObstacleTracker, TrackerConfig

    def clip(x, limit):
        n = np.sqrt(x @ x)
        return x * (limit / n) if n > limit else x

    cfg = TrackerConfig(max_speed_mps=1.0)
    tr = ObstacleTracker(cfg)
    rng = np.random.default_rng(7)
    shape = Box((0.1, 0.2, 0.3))
    T = np.eye(4)
    v, w, T0, t0 = np.zeros(3), np.zeros(3), None, 0.0
    for f in range(12):
        t = 0.033 * f
        if 3 <= f < 9:  # moves, turns (fast at f == 4: the clips), then rests
            T = T.copy()
            T[:3, 3] += rng.normal(size=3) * (0.2 if f == 4 else 0.01)
            T[:3, :3] = pin.exp3(rng.normal(size=3) * (0.6 if f == 4 else 0.05)) @ T[:3, :3]
        tr.update([ObstacleObservation(5, shape, T.copy(), t)])
        if T0 is not None and (f < 3 or f >= 9) and not (v.any() or w.any()):
            pass  # at rest: unchanged
        elif T0 is not None:
            dt = t - t0
            a = 1.0 if f == 1 else dt / (cfg.velocity_tau_s + dt)
            v = clip(v + a * ((T[:3, 3] - T0[:3, 3]) / dt - v), cfg.max_speed_mps)
            w_raw = T0[:3, :3] @ pin.log3(T0[:3, :3].T @ T[:3, :3]) / dt
            w = clip(w + a * (w_raw - w), 10.0 * cfg.max_speed_mps)
        T0, t0 = T.copy(), t
        o = tr.predict(t)[0]
        np.testing.assert_allclose(o.linear_velocity, v, rtol=0, atol=1e-12)
        np.testing.assert_allclose(o.angular_velocity, w, rtol=0, atol=1e-12)


def test_twists_ttc_ranges_is_body_twists_then_ttc_ranges():
    """The merged kernel writes what `body_twists` and `ttc_ranges` write, bit for bit."""
    from follower_controller.core.config import ControllerConfig
    rng = np.random.default_rng(11)
    cfg = ControllerConfig()
    support = (rng.random((7, 6)) < 0.6).astype(float)
    v, Jw = rng.normal(size=6), rng.normal(size=(6, 6))
    a, b = rng.normal(size=(7, 3)), rng.normal(size=(7, 3))
    v_obs = np.array([-1.0, 0.0, 0.3, 5.0, -1.0])
    tw_ref, r_ref = np.empty((7, 6)), np.empty(5)
    fk.body_twists(support, v, Jw, tw_ref)
    fk.ttc_ranges(tw_ref, a, b, v_obs, cfg.rho0_m, cfg.ttc_influence_m, cfg.ttc_guard_rho0_m,
                  cfg.ttc0_s, r_ref)
    tw, r = np.empty((7, 6)), np.empty(5)
    fk.twists_ttc_ranges(support, v, Jw, a, b, v_obs, fk.range_parameters(cfg), tw, r)
    assert tw.tolist() == tw_ref.tolist() and r.tolist() == r_ref.tolist()


def test_leader_capsule_pairs_is_capsule_axes_then_capsule_pairs(arms):
    """The merged kernel gives the leader axes and the hit rows of the two kernels."""
    from follower_controller.core.controller import _ArmScene, _Capsules
    follower, leader = arms
    caps, lcaps = _Capsules(follower), _Capsules(leader)
    self_pairs = np.asarray(follower.self_pairs, dtype=int).reshape(-1, 2)
    scene = _ArmScene(follower, caps, leader, lcaps, self_pairs, 0.3, 0.1)
    scene.hit_rows(np.zeros(6), np.zeros(6), True)  # activates the pairs
    rng = np.random.default_rng(12)
    for _ in range(50):
        q, lq = rng.uniform(-math.pi, math.pi, 6), rng.uniform(-math.pi, math.pi, 6)
        a, b = caps.axes(follower.data, q)
        la, lb = np.empty((lcaps.count, 3)), np.empty((lcaps.count, 3))
        fk.capsule_axes(lq, lcaps.chain, lcaps.local, la, lb)
        out_ref, out = np.empty_like(scene._out), np.empty_like(scene._out)
        want = fk.capsule_pairs(a, b, la, lb, caps.radius, lcaps.radius, scene.active,
                                scene._rho, out_ref)
        la2, lb2 = np.empty_like(la), np.empty_like(lb)
        got = fk.leader_capsule_pairs(lq, lcaps.chain, lcaps.local, la2, lb2, a, b, caps.radius,
                                      lcaps.radius, scene.active, scene._rho, out)
        assert got == want and la2.tolist() == la.tolist() and lb2.tolist() == lb.tolist()
        k = int(want[0])
        assert out[:k].tolist() == out_ref[:k].tolist()
        rows, min_d = scene.hit_rows(q, lq, True, (a, b))
        assert min_d == want[1] and rows.tolist() == out_ref[:k].tolist()


# -- the two kernels of an avoiding tick ----------------------------------------------------


@pytest.mark.parametrize('leader_on', [True, False])
def test_step_geometry_is_the_kernels_in_sequence(arms, leader_on):
    """`step_geometry` writes what its kernels write one after the other, bit for bit
    (with the arm inputs in the order `_ArmScene.pair_inputs` gives them)."""
    from follower_controller.core.controller import _ArmScene, _Capsules
    follower, leader = arms
    caps, lcaps = _Capsules(follower), _Capsules(leader)
    self_pairs = np.asarray(follower.self_pairs, dtype=int).reshape(-1, 2)
    scene = _ArmScene(follower, caps, leader, lcaps, self_pairs, 0.3, 0.2)
    cfg = ControllerConfig()
    rp = fk.range_parameters(cfg)
    rng = np.random.default_rng(31)
    n_obs, nb = 5, caps.count
    for _ in range(20):
        J, Jd, v, T, des = _task_state(rng)
        q, lq = rng.uniform(-math.pi, math.pi, 6), rng.uniform(-math.pi, math.pi, 6)
        oT = np.tile(np.eye(4), (n_obs, 1, 1))
        oT[:, :3, 3] = rng.normal(size=(n_obs, 3))
        tw6 = rng.normal(size=(2 * n_obs, 3))
        stamp, motion = rng.uniform(0.0, 0.2, n_obs), np.array([0, 1, 2, 2, 1])
        support, Jw = caps.support, rng.normal(size=(6, 6))
        v_obs = np.array([-1.0, 0.0, 0.4, -1.0, 2.0])
        want = [np.empty((6, 6)), np.empty(fk.TASK_SIZE), np.empty((nb, 3)), np.empty((nb, 3)),
                np.empty((n_obs, 4, 4)), np.empty(n_obs), np.empty((nb, 6)), np.empty(n_obs)]
        got = [np.empty_like(x) for x in want]
        fk.task_terms(J, Jd, v, T, des, 1e-6, 0.03, want[0], want[1])
        fk.capsule_axes(q, caps.chain, caps.local, want[2], want[3])
        fk.extrapolate(oT, tw6[:n_obs], tw6[n_obs:], stamp, motion, 0.2, 0.15, want[4],
                       want[5])
        fk.twists_ttc_ranges(support, v, Jw, want[2], want[3], v_obs, rp, want[6], want[7])
        hits_ref = np.empty_like(scene._out)
        inputs = scene.pair_inputs(lq if leader_on else None, True)
        _, lchain, llocal, la, lb, fr, lr, act, rho, hits = inputs
        if leader_on:
            la_ref, lb_ref = np.empty_like(la), np.empty_like(lb)
            pairs_ref = fk.leader_capsule_pairs(lq, lcaps.chain, lcaps.local, la_ref, lb_ref,
                                                want[2], want[3], caps.radius, lcaps.radius,
                                                act, rho, hits_ref)
        else:
            pairs_ref = fk.capsule_pairs(want[2], want[3], la, lb, caps.radius, lr, act, rho,
                                         hits_ref)
        res = fk.step_geometry(J, Jd, v, T, des, 1e-6, 0.03, got[0], got[1], q, caps.chain,
                               caps.local, True, got[2], got[3], oT, tw6[:n_obs], tw6[n_obs:],
                               stamp, motion, 0.2, 0.15, got[4], got[5], support, Jw, v_obs,
                               rp, got[6], got[7], lq, *inputs)
        assert res == pairs_ref
        for g, w in zip(got, want):
            assert g.tolist() == w.tolist()
        k = int(res[0])
        assert hits[:k].tolist() == hits_ref[:k].tolist()
        if leader_on:
            assert la.tolist() == la_ref.tolist() and lb.tolist() == lb_ref.tolist()


@pytest.mark.parametrize('avoidance', ['full_body', 'full_body_position', 'end_effector'])
def test_step_forces_is_the_kernels_in_sequence(avoidance):
    """`step_forces` gives what `obstacle_forces`, `arm_forces`, `contacts` and `torque` give
    one after the other (with the controller's filter resets), bit for bit."""
    rng = np.random.default_rng(32)
    cfg = ControllerConfig(avoidance=avoidance, leader_field='ttc')
    fp, cp, prm = fk.field_parameters(cfg), fk.contact_parameters(cfg), fk.law_parameters(cfg)
    pairs = np.array([[fk.PAIR_LEADER, i, j] for i in range(6) for j in range(5)]
                     + [[fk.PAIR_SELF, i, j] for i in range(4) for j in range(i + 2, 6)],
                     dtype=np.int64)
    support = np.tril(np.ones((6, 6)))
    J, Jd, v, T, des = _task_state(rng)
    Mq = rng.normal(size=(6, 6))
    M, nle, q = Mq @ Mq.T + np.eye(6), rng.normal(size=6), rng.uniform(-3.0, 3.0, 6)
    lim = np.array([np.full(6, -3.1), np.full(6, 3.1), rng.uniform(0, 4, 6), np.full(6, 80.0),
                    np.full(6, 20.0), np.full(6, 3.0)])
    sp = safety_parameters(cfg)  # (the layer on: both paths run it)
    seen = (np.arange(6) >= (5 if avoidance == 'end_effector' else 0)).astype(np.int64)
    sync = des.copy()
    filt = [[np.zeros(fk.FILTER_SIZE), np.zeros(40, np.int64), np.zeros(fk.FILTER_SIZE),
             np.zeros(40, np.int64)] for _ in range(2)]   # reference, merged
    for tick in range(60):
        t = tick * 1e-3
        J = J + 1e-3 * rng.normal(size=(6, 6))
        A_inv, s = np.empty((6, 6)), np.empty(fk.TASK_SIZE)
        fk.task_terms(J, Jd, v, T, des, 1e-6, cfg.rpy_singularity_damping, A_inv, s)
        k = 0 if tick % 5 == 0 else int(rng.integers(0, 8))
        near = np.empty((k, 13))
        near[:, 0] = rng.uniform(-0.02, 0.3, k)
        near[:, 1:7] = rng.normal(size=(k, 6))
        near[:, 7:10] = _unit_rows(rng, k)
        near[:, 10:13] = rng.normal(size=(k, 3))
        index = np.column_stack((rng.integers(0, 6, k), rng.integers(0, 4, k)))
        ttc, gid = rng.integers(0, 2, 4), np.array([3, 7, 8, 3])
        h = 0 if tick % 5 == 0 else int(rng.integers(0, 4))
        hits = np.empty((h, fk.PAIR_OUT_SIZE))
        hits[:, 0] = rng.integers(0, len(pairs), h)
        hits[:, 1] = rng.uniform(-0.01, 0.2, h)
        hits[:, 2:8] = rng.normal(size=(h, 6))
        hits[:, 8:11] = _unit_rows(rng, h)
        tw, ltw, Jw = rng.normal(size=(6, 6)), rng.normal(size=(5, 6)), rng.normal(size=(6, 6))
        m = k + 2 * h
        bufs = [(np.zeros(m, np.int64), np.zeros((m, 3)), np.zeros((m, 3)),
                 np.zeros(m, np.int64)) for _ in range(2)]
        outs = [(np.empty(fk.CONTACT_OUT_SIZE), np.empty((3, 3)), np.empty(fk.OUT_SIZE))
                for _ in range(2)]
        # reference: the kernels one after the other, as the controller called them
        fpos, kpos, fori, kori = filt[0]
        co, normals, out = outs[0]
        n = fk.obstacle_forces(near, index, ttc, gid, tw, fp, seen, *bufs[0])
        n = fk.arm_forces(hits, pairs, tw, ltw, fp, n, *bufs[0])
        extra, P, active = np.zeros(12), np.eye(3), 0.0
        if n:
            b = [x[:n] for x in bufs[0]]
            active = fk.contacts(*b, Jw, support, A_inv, J, T, s, cp, fpos, kpos, fori, kori,
                                 t, co, normals)
            extra = co[:fk.CO_SAT]
            if active:
                P = co[fk.CO_P:fk.CO_P + 9].reshape(3, 3)
            else:
                kpos[0] = 0
        else:
            kpos[0] = kori[0] = 0
        grows = [np.zeros((max(m, 1), 7)) for _ in range(2)]
        ng = fk.guard_rows(near, index, seen, hits, pairs, ltw, Jw, support, v, sp, grows[0])
        fk.torque(J, A_inv, s, des, sync, T, M, nle, q, v, extra, P, lim, prm, bool(active),
                  sp, grows[0][:ng], out)
        co2, normals2, out2 = outs[1]
        got = fk.step_forces(near, index, ttc, gid, tw, seen, hits, pairs, ltw, fp, *bufs[1], Jw,
                             support, A_inv, J, T, s, cp, *filt[1][:4], t, co2, normals2,
                             des, sync, M, nle, q, v, lim, prm, sp, grows[1], out2)
        assert grows[1][:ng].tolist() == grows[0][:ng].tolist()
        assert got == active and out2.tolist() == out.tolist()
        assert [x[:n].tolist() for x in bufs[1]] == [x[:n].tolist() for x in bufs[0]]
        assert [x.tolist() for x in filt[1]] == [x.tolist() for x in filt[0]]
        if n:
            assert co2[:fk.CO_P].tolist() == co[:fk.CO_P].tolist()
        else:
            assert co2[:fk.CO_P].tolist() == [0.0] * fk.CO_P
        if active:
            nb = int(co[fk.CO_NB])
            assert co2[fk.CO_P:].tolist() == co[fk.CO_P:].tolist()
            assert normals2[:nb].tolist() == normals[:nb].tolist()
