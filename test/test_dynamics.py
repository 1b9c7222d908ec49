"""The shared rigid-body integrator (cell/core/dynamics.py) against independent checks.

Energy from Pinocchio's energy functions (not the integrator), M q̈ + h from CRBA + RNEA
(not ABA), RK4's convergence order against a fine reference, hand-written friction and
saturation laws, and the joint-limit stop's static penetration τ / k.
"""

from __future__ import annotations

import math

from hypothesis import given, settings
from hypothesis import strategies as st
import numpy as np
import pinocchio as pin
import pytest

from cell.core.cell_config import load_cell_config
from cell.core.dynamics import DynamicsConfig, DynamicsError, RigidBodyDynamics
from cell.core.robot import load_robot

NO_FRICTION = DynamicsConfig(viscous_nm_s_per_rad=(0.0,) * 6)
# A swing that stays inside the joint limits for 0.6 s (checked in the test): the forearm
# falls through 2 rad while the wrist spins.
Q_SWING = np.array([0.2, -1.57, 0.6, 0.3, 0.5, 0.0])
V_SWING = np.array([0.0, 0.0, 0.0, 1.0, 0.0, 2.0])


@pytest.fixture(scope='module')
def robot():
    return load_robot(load_cell_config().follower)


def energy(robot, q, v):
    d = robot.model.createData()
    return (pin.computeKineticEnergy(robot.model, d, q, v)
            + pin.computePotentialEnergy(robot.model, d, q))


def run(robot, config, q0, v0, tau, dt, T):
    dyn = RigidBodyDynamics(robot, config, q0=q0, v0=v0)
    qs = [dyn.q]
    for _ in range(int(round(T / dt))):
        qs.append(dyn.step(tau, dt).q)
    return dyn, np.array(qs)


def test_energy_is_conserved_without_friction(robot):
    """Gravity-only swing, no friction: |ΔE| over 0.6 s at 1 ms below 1e-6 J (RK4).

    Measured 3e-9 J; semi-implicit Euler, the rejected alternative, drifts by ~1e-2 J on the
    same swing (the integrator choice of cell/core/dynamics.py).
    """
    E0 = energy(robot, Q_SWING, V_SWING)
    dyn, qs = run(robot, NO_FRICTION, Q_SWING, V_SWING, np.zeros(6), 1e-3, 0.6)
    lo, hi = robot.limits.lower, robot.limits.upper
    assert np.all((qs >= lo) & (qs <= hi)), 'the swing touched a limit stop'
    assert np.abs(qs - Q_SWING).max() > 1.5, 'not much of a swing'
    assert abs(energy(robot, dyn.q, dyn.v) - E0) < 1e-6
    assert abs(dyn.energy_j() - energy(robot, dyn.q, dyn.v)) < 1e-9
    euler = DynamicsConfig(viscous_nm_s_per_rad=(0.0,) * 6, integrator='semi_implicit_euler')
    dyn_e, _ = run(robot, euler, Q_SWING, V_SWING, np.zeros(6), 1e-3, 0.6)
    assert abs(energy(robot, dyn_e.q, dyn_e.v) - E0) > 1e-3


def test_viscous_friction_dissipates(robot):
    """With friction the energy only decreases: dE/dt = -b q̇² <= 0 (checked per 10 ms)."""
    dyn = RigidBodyDynamics(robot, DynamicsConfig(), q0=Q_SWING, v0=V_SWING)
    E = [dyn.energy_j()]
    for k in range(500):
        dyn.step(np.zeros(6), 1e-3)
        if k % 10 == 9:
            E.append(dyn.energy_j())
    assert np.all(np.diff(E) < 1e-6)
    assert E[-1] < E[0] - 0.1


def test_work_of_motor_and_friction_is_the_energy_change(robot):
    """E(T) − E(0) = ∫ (τ_m + τ_f(q̇)) · q̇ dt, with the friction law written out here.

    A held torque and viscous plus Coulomb friction, 0.3 s inside the limits (no stop
    work); E from Pinocchio's energy functions, the power integrated by Simpson's rule over
    the step's states. Measured |ΔE − W| = 3e-10 J at 1 ms (16x less at 0.5 ms: RK4's
    order), of 7.2 J friction work; a missing or mis-signed term (Coulomb: ~1 J) is far off.
    """
    cfg = DynamicsConfig(coulomb_nm=(5.0, 5.0, 3.0, 1.0, 1.0, 0.2))
    tau = np.array([30.0, 40.0, -20.0, 5.0, -3.0, 1.0])
    dt, n = 1e-3, 300
    dyn = RigidBodyDynamics(robot, cfg, q0=Q_SWING, v0=V_SWING)
    qs, vs = [dyn.q], [dyn.v]
    for _ in range(n):
        res = dyn.step(tau, dt)
        qs.append(res.q)
        vs.append(res.v)
    qs, vs = np.array(qs), np.array(vs)
    assert np.all((qs >= robot.limits.lower) & (qs <= robot.limits.upper))
    b, tc = np.array(cfg.viscous_nm_s_per_rad), np.array(cfg.coulomb_nm)
    power = np.sum((tau - b * vs - tc * np.tanh(vs / cfg.coulomb_smoothing_radps)) * vs, axis=1)
    work = dt / 3.0 * (power[0] + power[-1] + 4.0 * power[1:-1:2].sum()
                       + 2.0 * power[2:-1:2].sum())
    dE = energy(robot, qs[-1], vs[-1]) - energy(robot, Q_SWING, V_SWING)
    friction_work = dt * np.sum(np.sum((-b * vs - tc * np.tanh(vs / 0.5)) * vs, axis=1))
    assert friction_work < -5.0
    assert abs(dE - work) < 1e-8


def test_rk4_converges_with_fourth_order(robot):
    """Error vs a 0.125 ms reference shrinks ~16x when dt halves (2 ms -> 1 ms)."""
    v0 = V_SWING
    T = 0.4
    _, ref = run(robot, NO_FRICTION, Q_SWING, v0, np.zeros(6), 1.25e-4, T)
    _, q2 = run(robot, NO_FRICTION, Q_SWING, v0, np.zeros(6), 2e-3, T)
    _, q1 = run(robot, NO_FRICTION, Q_SWING, v0, np.zeros(6), 1e-3, T)
    e2 = np.abs(q2[-1] - ref[-1]).max()
    e1 = np.abs(q1[-1] - ref[-1]).max()
    assert e1 < 1e-7
    assert 10.0 < e2 / e1 < 22.0


@settings(max_examples=25, deadline=None)
@given(st.lists(st.floats(-1.0, 1.0), min_size=18, max_size=18))
def test_step_acceleration_satisfies_the_equation_of_motion(robot, x):
    """M(q) q̈ + h(q, q̇) = τ_m + τ_f + τ_s with M from CRBA and h from RNEA (not ABA)."""
    x = np.array(x)
    lo, hi = robot.limits.lower, robot.limits.upper
    q = lo + (hi - lo) * (0.5 + 0.55 * x[:6])  # sometimes beyond a limit: stops act
    v = 2.0 * x[6:12]
    tau = robot.limits.effort * 1.2 * x[12:]  # sometimes saturated
    cfg = DynamicsConfig(coulomb_nm=(5.0, 5.0, 3.0, 1.0, 1.0, 0.2))
    dyn = RigidBodyDynamics(robot, cfg, q0=q, v0=v)
    res = dyn.step(tau, 1e-3)
    M = robot.mass_matrix(q)
    h = robot.nonlinear_effects(q, v)
    lhs = M @ res.qdd + h
    rhs = res.tau_motor + res.tau_friction + res.tau_stop
    assert np.allclose(lhs, rhs, rtol=1e-9, atol=1e-6 * (1.0 + np.abs(rhs).max()))
    b = np.array(cfg.viscous_nm_s_per_rad)
    tc = np.array(cfg.coulomb_nm)
    assert np.allclose(res.tau_friction, -b * v - tc * np.tanh(v / cfg.coulomb_smoothing_radps))


def test_stop_torque_law(robot):
    """Inside the limits no stop torque; beyond, a push-only spring-damper k e + c q̇."""
    dyn = RigidBodyDynamics(robot, q0=np.zeros(6))
    lo, hi = robot.limits.lower, robot.limits.upper
    k, c = dyn.stop_stiffness_nm_per_rad, dyn.stop_damping_nm_s_per_rad
    mid = 0.5 * (lo + hi)
    assert np.all(dyn.stop_torque(mid, np.ones(6)) == 0.0)
    q = hi + 0.01
    assert np.allclose(dyn.stop_torque(q, np.zeros(6)), -k * 0.01)
    v_in = np.full(6, 0.5)
    assert np.allclose(dyn.stop_torque(q, v_in), -(k * 0.01 + c * 0.5))
    # moving out fast: the damper would pull; the stop only pushes (clipped at zero)
    assert np.all(dyn.stop_torque(q, np.full(6, -1e6)) == 0.0)
    q = lo - 0.02
    assert np.allclose(dyn.stop_torque(q, np.zeros(6)), k * 0.02)
    # the step's own stop torque at its start (the C++ law), beyond either limit
    cases = ((hi + 0.01, v_in, -(k * 0.01 + c * 0.5)), (lo - 0.02, np.zeros(6), k * 0.02),
             (hi + 0.01, np.full(6, -1e6), np.zeros(6)))
    for q, v, want in cases:
        dyn.reset(q, v)
        assert np.allclose(dyn.step(np.zeros(6), 1e-6).tau_stop, want, rtol=1e-12, atol=0.0)
    # frequency scaling: k = I_min w^2 and c = 2 zeta I_min w
    w = dyn.config.limit_stop_omega_radps
    assert np.allclose(k, dyn.inertia_min * w * w)
    assert np.allclose(c, 2.0 * dyn.config.limit_stop_damping_ratio * dyn.inertia_min * w)


@pytest.mark.parametrize('joint', [1, 2, 5])
def test_joint_limit_stop_holds(robot, joint):
    """Pushing a joint into its upper limit at full torque: it stops there and stays.

    The joint comes to rest, the resting penetration matches the static balance of the stop
    spring, e = (τ_sat − g(q)) / k, and the overshoot on impact (A6 hits at ~40 rad/s) stays
    below 1.5 e + 5 mrad.
    """
    hi = robot.limits.upper
    q0 = np.array([0.0, -0.8, 0.8, 0.0, 0.6, 0.0])
    q0[joint] = hi[joint] - 0.05
    tau = robot.gravity(q0)
    tau[joint] += robot.limits.effort[joint] * 10.0  # saturates at the effort limit
    dyn = RigidBodyDynamics(robot, q0=q0)
    k = dyn.stop_stiffness_nm_per_rad[joint]
    worst = -np.inf
    for _ in range(600):
        res = dyn.step(tau, 1e-3)
        worst = max(worst, res.q[joint] - hi[joint])
    assert res.saturated[joint]
    assert abs(res.v[joint]) < 1e-2
    e_pred = (res.tau_motor[joint] - robot.gravity(res.q)[joint]) / k
    assert res.q[joint] - hi[joint] == pytest.approx(e_pred, rel=0.2)
    assert 0.0 < worst < 1.5 * e_pred + 0.005
    assert e_pred < 0.03  # a stiff stop: under 2 degrees even for the light A6


def test_saturation_clips_at_effort_limits(robot):
    dyn = RigidBodyDynamics(robot, q0=Q_SWING)
    eff = robot.limits.effort
    cmd = np.array([2.0, -2.0, 0.5, -0.5, 3.0, 0.0]) * eff
    tau_m, sat = dyn.saturate(cmd)
    assert np.array_equal(sat, [True, True, False, False, True, False])
    assert np.array_equal(tau_m, np.clip(cmd, -eff, eff))
    res = dyn.step(cmd, 1e-3)
    other = RigidBodyDynamics(robot, q0=Q_SWING)
    res2 = other.step(np.clip(cmd, -eff, eff), 1e-3)
    assert np.array_equal(res.q, res2.q) and np.array_equal(res.v, res2.v)
    free = RigidBodyDynamics(robot, DynamicsConfig(saturate=False), q0=Q_SWING)
    tau_free, sat_free = free.saturate(cmd)
    assert np.array_equal(tau_free, cmd) and not sat_free.any()
    for bad in (np.array([0.0, math.nan, 0, 0, 0, 0]), np.full(6, math.inf), np.zeros(5)):
        for d in (dyn, free):
            with pytest.raises(DynamicsError, match='tau must be 6 finite numbers'):
                d.saturate(bad)
    half = RigidBodyDynamics(robot, DynamicsConfig(effort_scale=0.5), q0=Q_SWING)
    assert np.allclose(half.effort_limit_nm, 0.5 * eff)


def test_deterministic(robot):
    rng = np.random.default_rng(3)
    taus = rng.uniform(-200, 200, (300, 6))
    out = []
    for _ in range(2):
        dyn = RigidBodyDynamics(robot, q0=Q_SWING)
        for tau in taus:
            dyn.step(tau, 1e-3)
        out.append((dyn.q.tobytes(), dyn.v.tobytes()))
    assert out[0] == out[1]


def test_step_leaves_the_robot_model_data_alone(robot):
    """The integrator has its own pin.Data: the RobotModel's cached kinematics survive."""
    robot.kinematics(Q_SWING, np.zeros(6))
    before = robot.data.oMi[6].homogeneous.copy()
    RigidBodyDynamics(robot, q0=np.zeros(6)).step(np.zeros(6), 1e-3)
    assert np.array_equal(robot.data.oMi[6].homogeneous, before)


def test_bad_inputs_raise(robot):
    dyn = RigidBodyDynamics(robot, q0=Q_SWING)
    with pytest.raises(DynamicsError, match='tau'):
        dyn.step(np.array([math.nan, 0, 0, 0, 0, 0]), 1e-3)
    with pytest.raises(DynamicsError, match='tau'):
        dyn.step(np.zeros(5), 1e-3)
    with pytest.raises(DynamicsError, match='dt_s'):
        dyn.step(np.zeros(6), 0.0)
    with pytest.raises(DynamicsError, match='q must be'):
        dyn.reset(np.full(6, math.inf))


@pytest.mark.parametrize('kwargs, field', [
    ({'integrator': 'euler'}, 'integrator'),
    ({'viscous_nm_s_per_rad': (1.0, 2.0)}, 'viscous_nm_s_per_rad'),
    ({'coulomb_nm': (-1.0,) * 6}, 'coulomb_nm'),
    ({'limit_stop_omega_radps': 0.0}, 'limit_stop_omega_radps'),
    ({'limit_stop_damping_ratio': -1.0}, 'limit_stop_damping_ratio'),
    ({'saturate': 'yes'}, 'saturate'),
])
def test_config_errors_name_the_field(kwargs, field):
    with pytest.raises(DynamicsError, match=field):
        DynamicsConfig(**kwargs)
    with pytest.raises(DynamicsError, match='bogus'):
        DynamicsConfig.from_dict({'bogus': 1})


def test_stability_bound(robot):
    """The default stops and friction allow the 1 ms plant step; a stiffer stop does not."""
    assert RigidBodyDynamics(robot, q0=Q_SWING).max_stable_dt_s() > 1e-3
    stiff = RigidBodyDynamics(robot, DynamicsConfig(limit_stop_omega_radps=5000.0), q0=Q_SWING)
    assert stiff.max_stable_dt_s() < 1e-3
