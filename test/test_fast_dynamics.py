"""The compiled kernels of cell.core.fast_dynamics against the Python implementations."""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest

from cell.core import fast_dynamics as fd
from cell.core import obstacles as ob
from cell.core.cell_config import load_cell_config
from cell.core.dynamics import DynamicsConfig, RigidBodyDynamics
from cell.core.robot import load_robot
from cell.core.transforms import cross3
from leader_sim.core.paths import _exp_so3, paths_from_config, RotationChain
from leader_sim.core.paths import ScalarSines, Sinusoids
from plant_sim.core.world import World


@pytest.fixture(scope='module')
def follower():
    return load_robot(load_cell_config().follower)


def _reference_rk4(dyn: RigidBodyDynamics, q, v, tau_m, dt):
    """The numpy RK4 of RigidBodyDynamics before the kernels (module docstring there)."""
    n = q.size

    def acc(qq, vv):
        tau = tau_m + dyn.friction_torque(vv)
        tau = tau + dyn.stop_torque(qq, vv)
        return pin.aba(dyn._model, dyn._data, qq, vv, tau).copy()

    def deriv(x):
        return np.concatenate((x[n:], acc(x[:n], x[n:])))

    x = np.concatenate((q, v))
    k1 = np.concatenate((v, acc(q, v)))
    h = 0.5 * dt
    k2 = deriv(x + h * k1)
    k3 = deriv(x + h * k2)
    k4 = deriv(x + dt * k3)
    x_new = x + (dt / 6.0) * (k1 + k4 + 2.0 * (k2 + k3))
    return x_new[:n], x_new[n:], k1[n:]


@pytest.mark.parametrize('coulomb', [0.0, 3.0])
def test_rk4_kernels_match_numpy_rk4(follower, coulomb):
    cfg = DynamicsConfig(coulomb_nm=coulomb)
    rng = np.random.default_rng(3)
    lo, hi = follower.limits.lower, follower.limits.upper
    for _ in range(60):
        q = rng.uniform(lo - 0.02, hi + 0.02)  # inside and beyond the limit stops
        v = rng.normal(0.0, 1.0, 6)
        dyn = RigidBodyDynamics(follower, cfg, q0=q, v0=v)
        tau = follower.gravity(q) + rng.normal(0.0, 100.0, 6)
        tau_m, sat = dyn.saturate(tau)
        res = dyn.step(tau, 1e-3)
        q_ref, v_ref, a_ref = _reference_rk4(dyn, q, v, tau_m, 1e-3)
        tol = 0.0 if coulomb == 0.0 else 1e-12  # tanh: libm against numpy's own, ~1 ulp
        assert np.max(np.abs(res.q - q_ref)) <= tol
        assert np.max(np.abs(res.v - v_ref)) <= tol * 1e3
        assert np.max(np.abs(res.qdd - a_ref)) <= tol * 1e3
        assert np.array_equal(res.tau_motor, np.clip(tau, -dyn.effort_limit_nm,
                                                     dyn.effort_limit_nm))
        assert np.array_equal(res.saturated, sat)
        assert np.allclose(res.tau_friction, dyn.friction_torque(v), rtol=0, atol=1e-12)
        assert np.array_equal(res.tau_stop, dyn.stop_torque(q, v))


def test_saturate_kernel():
    rng = np.random.default_rng(4)
    e = rng.uniform(1.0, 100.0, 6)
    for _ in range(100):
        tau = rng.normal(0.0, 80.0, 6)
        out, sat, finite = fd.saturate(tau, e)
        assert finite and np.array_equal(out, np.clip(tau, -e, e))
        assert np.array_equal(sat, np.abs(tau) > e)
    assert not fd.saturate(np.array([0.0, np.nan, 0, 0, 0, 0]), e)[2]
    assert not fd.saturate(np.array([0.0, np.inf, 0, 0, 0, 0]), e)[2]


def _random_motions(rng):
    def v3(s=1.0):
        return tuple(float(x) for x in rng.normal(0.0, s, 3))
    period = float(rng.uniform(0.5, 5.0))
    yield ob.Linear(v3(), v3(0.3), v3(), None)
    yield ob.Linear(v3(), v3(0.3), v3(), period)
    for co in (False, True):
        yield ob.Circular(v3(), float(rng.uniform(0.1, 1.0)), float(rng.normal()),
                          v3(), float(rng.normal()), v3(), co)
    yield ob.CableSwing(v3(), float(rng.uniform(0.2, 2.0)), float(rng.uniform(-1.2, 1.2)),
                        None if rng.random() < 0.5 else float(rng.uniform(0.5, 4.0)),
                        (float(rng.normal()), float(rng.normal()), 0.3),
                        float(rng.normal()), float(rng.normal()), v3())
    yield ob.Falling(v3(), v3(0.5), float(rng.uniform(0.0, 12.0)),
                     None if rng.random() < 0.5 else period, v3())


def test_motion_kernel_matches_python_motions():
    rng = np.random.default_rng(5)
    for _ in range(40):
        motions = list(_random_motions(rng))
        table = np.array([ob.motion_row(m) for m in motions])
        for t in rng.uniform(-20.0, 50.0, 10):
            rows = fd.motion_states(table, float(t))
            for m, r in zip(motions, rows):
                s = m.state(float(t))
                got = (r[0:3], r[3:12].reshape(3, 3), r[12:15], r[15:18], r[18:21], r[21:24])
                for a, b in zip(got, s):
                    assert np.max(np.abs(a - b)) <= 1e-15 * (1.0 + np.max(np.abs(b)))
                T = ob.pose_matrix(r[0:3], r[3:12].reshape(3, 3))
                assert np.array_equal(r[24:40].reshape(4, 4), T)
    assert ob.motion_row(ob.Static((1.0, 2.0, 3.0))) is None


def test_world_states_match_motions_and_static_states_are_read_only():
    items = [
        {'id': 1, 'name': 'floor', 'shape': {'type': 'half_space'},
         'motion': {'type': 'static', 'position_m': [0.0, 0.0, 0.1], 'rpy_rad': [0.1, 0, 0]}},
        {'id': 2, 'name': 'ball', 'shape': {'type': 'sphere', 'radius_m': 0.1},
         'motion': {'type': 'falling', 'start_m': [1.7, 0.0, 2.5], 'period_s': 2.0}},
        {'id': 3, 'name': 'box', 'shape': {'type': 'box', 'size_m': [0.2, 0.3, 0.1]},
         'motion': {'type': 'cable_swing', 'pivot_m': [1.4, 0.3, 2.4], 'cable_length_m': 0.8,
                    'amplitude_rad': 0.3, 'spin_rate_radps': 0.5}},
    ]
    world = World.from_config(items)
    for t in (0.0, 0.37, 5.1):
        states = world.states(t)
        for w in states:
            s = w.obstacle.state(t)
            for a, b in zip(w.state, s):
                assert np.allclose(a, b, rtol=0.0, atol=1e-15)
            assert np.allclose(w.pose, s.pose(), rtol=0.0, atol=1e-15)
    fixed = world.states(1.0)[0]
    assert fixed.pose is world.states(2.0)[0].pose
    with pytest.raises(ValueError):
        fixed.pose[0, 3] = 1.0
    with pytest.raises(ValueError):
        fixed.state.position[0] = 1.0


def test_dls_kernel_matches_numpy_solve():
    rng = np.random.default_rng(6)
    for _ in range(100):
        J = rng.normal(0.0, 1.0, (6, 6))
        if rng.random() < 0.3:
            J[:, 5] = J[:, 4]  # singular J: the damping keeps the solve finite
        lam = float(rng.uniform(1e-4, 1e-2))
        r, v, h = rng.normal(size=6), rng.normal(size=6), rng.normal(size=6)
        A = rng.normal(size=(6, 6))
        M = A @ A.T + np.eye(6)
        kj = float(rng.uniform(0.0, 2.0))
        y = np.linalg.solve(J @ J.T + lam * np.eye(6), r)
        ref = M @ (J.T @ y - kj * v) + h
        got = fd.dls_torque(J, lam, r, v, kj, M, h)
        assert np.allclose(got, ref, rtol=1e-9, atol=1e-9 * (1.0 + np.abs(ref).max()))


def test_path_kernels_match_numpy():
    rng = np.random.default_rng(7)
    for k in (1, 2, 5):
        c, A = rng.normal(size=3), rng.normal(size=(k, 3))
        w, ph = rng.normal(size=k), rng.normal(size=k)
        sin = Sinusoids(c, A, w, ph)
        for tau in rng.uniform(-5.0, 30.0, 20):
            s, co = np.sin(w * tau + ph), np.cos(w * tau + ph)
            for a, b in zip(sin(float(tau)), (c + s @ A, (co * w) @ A, -(s * w * w) @ A)):
                assert np.allclose(a, b, rtol=0.0, atol=1e-14)
    path = paths_from_config({'type': 'smooth_random'})
    for t in rng.uniform(0.0, 10.0, 20):
        s = path.state(float(t))
        assert np.allclose(s.rotation @ s.rotation.T, np.eye(3), atol=1e-12)
        assert all(np.all(np.isfinite(x)) for x in s)
    dp, ddp, w, dw = (rng.normal(size=3) for _ in range(4))
    d1, d2 = 0.7, 0.3
    out = fd.warp_derivatives(dp, ddp, w, dw, d1, d2)
    assert np.array_equal(out, np.array([dp * d1, w * d1, ddp * (d1 * d1) + dp * d2,
                                         dw * (d1 * d1) + w * d2]))
    assert math.isfinite(float(out.sum()))


def _reference_chain(factors, tau):
    """RotationChain.__call__ before the kernels: numpy and Python scalars throughout."""
    F = None
    w = np.zeros(3)
    dw = np.zeros(3)
    for f in factors:
        if isinstance(f, np.ndarray):
            F = f.copy() if F is None else F @ f
            continue
        axis, theta = f
        th, dth, ddth = theta(tau)
        if F is None:
            F = np.eye(3)
        u = F @ axis
        dw = dw + cross3(w, u) * dth + u * ddth
        w = w + u * dth
        F = F @ _exp_so3(axis, th)
    return (np.eye(3) if F is None else F), w, dw


def _random_chain(rng):
    factors = []
    for _ in range(int(rng.integers(0, 6))):
        if rng.random() < 0.3:
            factors.append(_exp_so3(_unit(rng), float(rng.uniform(-3.0, 3.0))))
        else:
            k = int(rng.integers(1, 4))
            factors.append((_unit(rng), ScalarSines(
                rng.normal(0.0, 0.5, k), rng.normal(0.0, 2.0, k), rng.uniform(0.0, 6.3, k),
                float(rng.normal()))))
    return tuple(factors)


def _unit(rng):
    a = rng.normal(size=3)
    return a / np.linalg.norm(a)


def test_rotation_chain_kernels_equal_the_numpy_chain_bitwise():
    """chain_angles + chain_rates with numpy's products: the very numbers of the old chain."""
    rng = np.random.default_rng(8)
    chains = [_random_chain(rng) for _ in range(200)]
    chains.append(paths_from_config({'type': 'smooth_random'})._orientation.factors)
    chains.append(paths_from_config({'type': 'sweep', 'wobble': [
        {'axis': [0, 1, 0], 'amplitude_rad': 0.2, 'period_s': 3.0}]})._orientation.factors)
    for factors in chains:
        chain = RotationChain(factors)
        for tau in rng.uniform(-5.0, 40.0, 5):
            for a, b in zip(chain(float(tau)), _reference_chain(factors, float(tau))):
                assert np.array_equal(a, b)
