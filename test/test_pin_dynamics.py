"""The C++ step and kinematics (cell/core/_pin_dynamics.cpp) against their Python oracles.

`RigidBodyDynamics.step` and `RobotModel.kinematics` run in C++ on a Model rebuilt from
`model.saveToString()`. The step's oracle is the numpy transcription of its equations in
test/dynamics_reference.py (RK4 or semi-implicit Euler around `pin.aba`, friction, stops,
saturation), compared within rounding (`dynamics_reference.tolerances`, derived there),
from the same state at every step; the kinematics' oracle is `_reference_kinematics` (the
Pinocchio calls from Python, the same code: bit for bit, but for the twist J q̇, a 6x6
product that numpy hands to BLAS: ~1e-16 apart). `Arm.leader_step` (the whole
LeaderArm.step) is checked against its numpy oracle in test_leader.py; here only its
argument checks.
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest

import dynamics_reference as dr
from cell.core import _pin_dynamics as pd
from cell.core.cell_config import load_cell_config
from cell.core.dynamics import DynamicsConfig, DynamicsError, RigidBodyDynamics
from cell.core.robot import load_robot

PAYLOAD_KG, PAYLOAD_COM_M = 16.0, np.array([0.258, 0.0, 0.0])
CONFIGS = {
    'rk4': DynamicsConfig(),
    'rk4, Coulomb': DynamicsConfig(coulomb_nm=(5.0, 5.0, 3.0, 1.0, 1.0, 0.2)),
    'rk4, no saturation': DynamicsConfig(saturate=False, effort_scale=0.5),
    'euler': DynamicsConfig(integrator='semi_implicit_euler'),
    'euler, Coulomb': DynamicsConfig(integrator='semi_implicit_euler', coulomb_nm=3.0),
}


@pytest.fixture(scope='module')
def robot():
    """The follower with a payload (the plant's model: inertias changed after parsing)."""
    r = load_robot(load_cell_config().follower)
    r.add_payload(PAYLOAD_KG, PAYLOAD_COM_M)
    return r


def random_states(robot, rng, n, margin=0.05):
    """n random (q, v); with margin > 0, every other q has a joint up to margin [rad] past a limit.

    (So that the limit stops act, pushing or, when q̇ points back inside, not.)
    """
    lo, hi = robot.limits.lower, robot.limits.upper
    out = []
    for k in range(n):
        q = rng.uniform(lo, hi)
        if margin > 0.0 and k % 2:
            j = rng.integers(robot.nq)
            q[j] = hi[j] + rng.uniform(0.0, margin) if rng.random() < 0.5 else \
                lo[j] - rng.uniform(0.0, margin)
        out.append((q, rng.normal(0.0, 1.5, robot.nq)))
    return out


def assert_same(got, want, what):
    assert got.dtype == want.dtype, what
    assert np.array_equal(got, want), f'{what}: max |diff| {np.abs(got - want).max():.3e}'


def assert_close(got, want, tol, what):
    """A DynamicsStep against the oracle's Step: each field within its tolerance (`tol`),
    the clipped torque and the saturation mask exactly (a clip does not round)."""
    for field, t in tol.items():
        x, y = getattr(got, field), getattr(want, field)
        assert x.dtype == y.dtype == np.float64, f'{what}: {field}'
        err = np.abs(x - y).max()
        assert err <= t, f'{what}: {field} off by {err:.3e} > {t:.3e}'
    assert_same(got.tau_motor, want.tau_motor, f'{what}: tau_motor')
    assert_same(got.saturated, want.saturated, f'{what}: saturated')


# -- the model -------------------------------------------------------------------------------


def test_cpp_model_is_the_python_model(robot):
    """Round trip: the C++ Model serializes back to the Python string; aba/crba/nle agree."""
    arm = robot.native_arm()
    assert arm.model_string() == robot.model.saveToString()
    assert arm.nv == robot.nq
    data = robot.model.createData()
    rng = np.random.default_rng(1)
    for q, v in random_states(robot, rng, 50):
        tau = rng.normal(0.0, 100.0, robot.nq)
        assert_same(arm.aba(q, v, tau), pin.aba(robot.model, data, q, v, tau), 'aba')
        assert_same(arm.crba(q), pin.crba(robot.model, data, q), 'crba')
        assert_same(arm.nle(q, v), pin.nonLinearEffects(robot.model, data, q, v), 'nle')


def test_payload_added_after_the_twin_is_built_rebuilds_it():
    """kinematics() and step() follow a later add_payload (and the check can tell)."""
    r = load_robot(load_cell_config().follower)
    q, v = np.array([0.1, -1.2, 1.6, 0.2, 0.7, -0.3]), np.full(6, 0.3)
    dyn = RigidBodyDynamics(r, q0=q, v0=v)
    stale = r.native_arm()
    before = r.kinematics(q, v)
    r.add_payload(PAYLOAD_KG, PAYLOAD_COM_M)
    after, ref = r.kinematics(q, v), r._reference_kinematics(q, v)
    assert np.abs(after.M - before.M).max() > 0.1, 'the payload should change M'
    assert_same(after.M, ref.M, 'M after add_payload')
    assert_same(after.g, ref.g, 'g after add_payload')
    # the integrator's twin too: its step equals the oracle's on the new model ...
    tau = r.gravity(q)
    got = dyn.step(tau, 1e-3)
    want = dr.step(r.model, dr.params_of(dyn), q, v, tau, 1e-3)
    assert_close(got, want, dr.tolerances(r.model, dr.params_of(dyn), q, v, 1e-3, want),
                 'after add_payload')
    # ... and a twin of the model before the payload is told apart
    assert not np.array_equal(stale.aba(q, v, tau),
                              pin.aba(r.model, r.model.createData(), q, v, tau))


# -- the step --------------------------------------------------------------------------------


@pytest.mark.parametrize('name', CONFIGS)
def test_step_equals_the_numpy_oracle(robot, name):
    """Random states (stops acting), torques (saturating), 20-step trajectories: every step
    against the oracle's from the same state, within rounding (measured: ≤ 2 % of the
    tolerances of dynamics_reference.tolerances), and the state is the step's result."""
    cfg = CONFIGS[name]
    rng = np.random.default_rng(list(CONFIGS).index(name))
    eff = robot.limits.effort
    n_sat = n_stop = 0
    for q, v in random_states(robot, rng, 40):
        dyn = RigidBodyDynamics(robot, cfg, q0=q, v0=v)
        params = dr.params_of(dyn)
        for _ in range(20):
            tau = robot.gravity(q) + rng.normal(0.0, 0.6, robot.nq) * eff
            q0, v0 = dyn.q, dyn.v
            got = dyn.step(tau, 1e-3)
            want = dr.step(robot.model, params, q0, v0, tau, 1e-3)
            assert_close(got, want, dr.tolerances(robot.model, params, q0, v0, 1e-3, want),
                         name)
            assert_same(dyn.q, got.q, 'state q')
            assert_same(dyn.v, got.v, 'state v')
            n_sat += int(got.saturated.any())
            n_stop += int(np.any(got.tau_stop != 0.0))
    assert n_stop > 20, 'the limit stops must be exercised'
    assert n_sat > 50 if cfg.saturate else n_sat == 0, 'saturation must be exercised'


def test_oracle_comparison_can_fail(robot):
    """The tolerances are tight enough to see a wrong term: a stop 1 % too stiff, Coulomb
    friction left out, an RK4 weight moved between stages, each fails the comparison."""
    rng = np.random.default_rng(9)
    cfg = CONFIGS['rk4, Coulomb']
    q, v = random_states(robot, rng, 2)[1]  # past a limit: the stop acts
    dyn = RigidBodyDynamics(robot, cfg, q0=q, v0=v)
    tau = robot.gravity(q)
    got = dyn.step(tau, 1e-3)
    p = dr.params_of(dyn)
    assert np.any(got.tau_stop != 0.0)
    wrong = [p._replace(k=1.01 * p.k), p._replace(tau_c=0.0 * p.tau_c)]
    for bad in wrong:
        want = dr.step(robot.model, bad, q, v, tau, 1e-3)
        tol = dr.tolerances(robot.model, bad, q, v, 1e-3, want)
        with pytest.raises(AssertionError):
            assert_close(got, want, tol, 'a wrong oracle')
    want = dr.step(robot.model, p, q, v, tau, 1e-3)
    tol = dr.tolerances(robot.model, p, q, v, 1e-3, want)
    a1, a2, a3, a4 = want.stage_qdd
    moved = want._replace(v=v + 1e-3 / 6.0 * (a1 + 3.0 * a2 + a3 + a4))
    with pytest.raises(AssertionError):
        assert_close(got, moved, tol, 'RK4 weights moved')


def test_step_results_are_fresh_arrays(robot):
    """Results kept by a caller are not overwritten by the next step, nor are they the state."""
    dyn = RigidBodyDynamics(robot, q0=np.zeros(6))
    tau = robot.gravity(np.zeros(6)) + 50.0
    first = dyn.step(tau, 1e-3)
    kept = [x.copy() for x in first]
    second = dyn.step(tau, 1e-3)
    for x, y in zip(first, kept):
        assert np.array_equal(x, y)
    assert not np.array_equal(first.q, second.q)
    second.q[:] = 99.0  # a caller scribbling on its result does not move the arm
    assert np.all(dyn.q != 99.0)


def test_diverging_step_raises_and_keeps_the_state(robot):
    """A non-finite result raises DynamicsError naming the state, torque and stable step."""
    q, v = np.zeros(6), np.full(6, 1e160)  # q̇² overflows: q_new·q_new is inf
    dyn = RigidBodyDynamics(robot, q0=q, v0=v)
    with pytest.raises(DynamicsError, match='integration diverged') as err:
        dyn.step(np.zeros(6), 1e-3)
    msg = str(err.value)
    assert msg.startswith(f'integration diverged at q={q!r}, v={v!r}, tau=')
    assert f'dt_s=0.001 (max stable dt {dyn.max_stable_dt_s():.2e} s)' in msg
    assert_same(dyn.q, q, 'q after a diverged step')
    assert_same(dyn.v, v, 'v after a diverged step')


def test_bad_step_inputs_raise_dynamics_errors(robot):
    dyn = RigidBodyDynamics(robot, q0=np.zeros(6))
    for tau in (np.array([math.nan, 0, 0, 0, 0, 0]), np.full(6, math.inf), np.zeros(5)):
        with pytest.raises(DynamicsError, match='tau must be 6 finite numbers'):
            dyn.step(tau, 1e-3)
    for dt in (0.0, -1e-3, math.nan, math.inf):
        with pytest.raises(DynamicsError, match='dt_s'):
            dyn.step(np.zeros(6), dt)
    assert_same(dyn.q, np.zeros(6), 'q after rejected steps')


def test_arm_step_validates_its_arguments(robot):
    """Wrong shapes, dtypes or layouts: ValueError naming the argument, never a crash."""
    arm = robot.native_arm()
    P = RigidBodyDynamics(robot, q0=np.zeros(6))._P
    z = np.zeros(6)

    def call(tau=z, q=z, v=z, P=P, dt=1e-3):
        return arm.step(tau, q, v, P, dt, True)

    res = call()
    assert res[0] == pd.STEP_OK and len(res) == 10
    assert [x.dtype for x in res[1:]] == [np.float64] * 6 + [np.bool_] + [np.float64] * 2
    assert call(tau=np.full(6, math.nan))[0] == pd.STEP_BAD_TAU
    # inputs are converted when they can be, to the same numbers
    for got, want in zip(call(tau=[0.0] * 6, q=np.zeros(12)[::2])[1:], res[1:]):
        assert_same(got, want, 'step from converted inputs')
    cases = [
        ({'tau': np.zeros(5)}, 'tau must be 6 numbers'),
        ({'q': np.zeros((6, 1))}, 'q must be 6 numbers'),
        ({'v': 'fast'}, 'v must be 6 numbers'),
        ({'P': P[:7]}, r'P must be a C-contiguous float64 array of shape \(8, 6\)'),
        ({'P': np.asfortranarray(P)}, 'P must be a C-contiguous'),
        ({'P': P.astype(np.float32)}, 'P must be a C-contiguous float64'),
        ({'P': P.tolist()}, 'P must be'),
        ({'dt': 0.0}, 'dt_s must be > 0'),
        ({'dt': math.nan}, 'dt_s must be > 0'),
    ]
    for kwargs, msg in cases:
        with pytest.raises(ValueError, match=msg):
            call(**kwargs)


def test_arm_leader_step_validates_its_arguments():
    """Arm.leader_step (LeaderArm.step in one call): ValueError naming the argument."""
    cell = load_cell_config()
    r = load_robot(cell.leader)
    arm = r.native_arm()
    P = RigidBodyDynamics(r, q0=np.zeros(6))._P
    q = np.array([0.1, -1.2, 1.6, 0.2, 0.7, -0.3])
    ref = (np.array([1.0, 0.0, 1.0]), np.eye(3), *(np.zeros(3),) * 4)
    gains = np.zeros(pd.GAINS)

    def call(ref=ref, gains=gains, q=q, v=np.zeros(6), P=P, dt=1e-3):
        return arm.leader_step(ref, gains, q, v, P, dt, True)

    res = call()
    assert res[0] == pd.STEP_OK and len(res) == 9
    assert [x.dtype for x in res[1:5]] == [np.float64, np.bool_, np.float64, np.float64]
    assert res[8].dtype == np.float64 and res[8].shape == (6,)   # the step's q̈
    # the tool state's fields: views of one (8, 3) block of rows
    tool = res[5]
    assert [x.shape for x in tool] == [(3,), (3, 3)] + [(3,)] * 4
    rows = tool[0].base
    assert rows.shape == (8, 3) and all(x.base is rows for x in tool)
    assert all(x.flags.c_contiguous and x.flags.writeable for x in tool)
    # inputs are converted when they can be, to the same numbers
    converted = call(ref=([1, 0, 1], np.asfortranarray(np.eye(3)), *([0, 0, 0],) * 4),
                     q=q.tolist())
    for got, want in zip(converted[1:5] + converted[5], res[1:5] + res[5]):
        assert_same(got, want, 'leader_step from converted inputs')
    cases = [
        ({'ref': ref[:5]}, r'ref must be a ToolState \(6 fields\)'),
        ({'ref': list(ref)}, 'ref must be a ToolState'),
        ({'ref': (np.zeros(2), *ref[1:])}, 'ref.position must be 3 numbers'),
        ({'ref': (ref[0], np.eye(4), *ref[2:])}, 'ref.rotation must be a 3x3 matrix'),
        ({'ref': (*ref[:5], 'up')}, 'ref.angular_acceleration must be 3 numbers'),
        ({'gains': np.zeros(18)}, 'gains must be 19 numbers'),
        ({'q': np.zeros(5)}, 'q must be 6 numbers'),
        ({'v': None}, 'v must be 6 numbers'),
        ({'P': P[:, :5]}, r'P must be a C-contiguous float64 array of shape \(8, 6\)'),
        ({'dt': 0.0}, 'dt_s must be > 0'),
        ({'dt': math.inf}, 'dt_s must be > 0'),
    ]
    for kwargs, msg in cases:
        with pytest.raises(ValueError, match=msg):
            call(**kwargs)


def test_arm_construction_errors():
    r = load_robot(load_cell_config().follower)
    with pytest.raises(ValueError, match='model_string'):
        pd.Arm('not a model', 'tool0')
    with pytest.raises(ValueError, match="unknown ee_frame 'nowhere'"):
        pd.Arm(r.model.saveToString(), 'nowhere')


# -- the kinematics --------------------------------------------------------------------------


def test_kinematics_equals_the_reference(robot):
    rng = np.random.default_rng(2)
    for q, v in random_states(robot, rng, 100, margin=0.0):
        fast = robot.kinematics(q, v)
        ref = robot._reference_kinematics(q, v)
        for field, x, y in zip(fast._fields, fast, ref):
            if field == 'twist':  # numpy's J @ v goes through BLAS
                assert np.allclose(x, y, rtol=0.0, atol=1e-14 * (1.0 + np.abs(y).max()))
            else:
                assert_same(x, y, field)
        assert np.array_equal(fast.M, fast.M.T)
        assert fast.J.flags.c_contiguous and fast.M.flags.c_contiguous


def test_kinematics_of_the_leader_returns_fresh_arrays():
    cell = load_cell_config()
    r = load_robot(cell.leader)
    q1, q2 = np.array([0.1, -1.0, 1.4, 0.3, 0.5, 0.2]), np.array([-0.4, -1.3, 1.7, 0.0, 0.9, 0.0])
    v = np.full(6, 0.5)
    k1 = r.kinematics(q1, v)
    kept = [x.copy() for x in k1]
    k2 = r.kinematics(q2, v)
    for x, y in zip(k1, kept):
        assert np.array_equal(x, y)
    assert_same(k2.position, r.frame_pose(q2)[:3, 3], 'position vs frame_pose')


def test_robot_data_follows_kinematics(robot):
    """`data` after kinematics() holds that update (segments(), point_jacobian(), data.J)."""
    rng = np.random.default_rng(3)
    (q, v), (q2, _) = random_states(robot, rng, 2, margin=0.0)
    robot.kinematics(q, v)
    seg = robot.segments()
    J = robot.data.J.copy()
    robot._reference_kinematics(q, v)
    assert_same(robot.data.J, J, 'data.J')
    want = robot.segments(q)
    assert_same(seg.a, want.a, 'segments().a')
    # a later explicit update wins over the pending one
    robot.kinematics(q2, v)
    assert_same(robot.segments(q).b, want.b, 'segments(q) after kinematics(q2)')


def test_bad_kinematics_inputs_raise_value_errors(robot):
    for q, v, msg in [(np.zeros(5), np.zeros(6), 'q must be 6 numbers'),
                      (np.zeros(6), np.zeros(7), 'v must be 6 numbers'),
                      ('q', np.zeros(6), 'q must be 6 numbers'),
                      (np.zeros((2, 6)), np.zeros(6), 'q must be 6 numbers')]:
        with pytest.raises(ValueError, match=msg):
            robot.kinematics(q, v)
    # converted inputs give the same numbers as float64 arrays
    got = robot.kinematics([0.0, -1.0, 1.0, 0.0, 0.5, 0.0], np.zeros(6, dtype=int))
    want = robot.kinematics(np.array([0.0, -1.0, 1.0, 0.0, 0.5, 0.0]), np.zeros(6))
    assert_same(got.J, want.J, 'J from converted inputs')
