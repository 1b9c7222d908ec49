"""The joint-limit layer (`follower_controller.core.joint_limits`) against independent checks.

- inside the limits the layer is the identity (the thesis law exactly);
- the shaped q̈ satisfies the bounds written out here again from their definitions (module
  docstring), and the scale is the largest one that does (a bisection on those definitions);
- as a closed loop on a double integrator per joint, at the controller's period: a joint
  pushed at full acceleration toward its limit stops before it, a joint pushed to speed
  stays under its speed bound — the viability the braking bound promises.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from cell.core.cell_config import load_cell_config
from cell.core.robot import load_robot
from follower_controller.core import joint_limits as jl
from follower_controller.core.config import ControllerConfig

_LIMITS = load_robot(load_cell_config().follower).limits   # the KR 16-2's URDF limits
QMIN, QMAX, VLIM = _LIMITS.lower, _LIMITS.upper, _LIMITS.velocity


def _setup(cfg=ControllerConfig(), tmax=1e9, period=1e-3):
    lim = np.array([QMIN, QMAX, np.zeros(6), np.full(6, tmax),
                    np.asarray(cfg.joint_accel_max_radps2),
                    VLIM * cfg.joint_speed_fraction])
    sp = jl.safety_parameters(cfg, period)
    return lim, sp


def _bounds_py(q, v, lim, sp):
    """The per-joint bounds of the module docstring, item 1, written out again."""
    h, hv, b, m = sp[jl.SP_PERIOD], max(sp[jl.SP_HORIZON], sp[jl.SP_PERIOD]), \
        sp[jl.SP_BRAKE_FRACTION], sp[jl.SP_MARGIN]
    a, vc = lim[jl.LIM_ACCEL], lim[jl.LIM_SPEED]
    qn = q + h * v
    v_up = np.sqrt(2 * b * a * np.maximum(lim[jl.LIM_QMAX] - m - qn, 0.0))
    v_dn = -np.sqrt(2 * b * a * np.maximum(qn - lim[jl.LIM_QMIN] - m, 0.0))
    hi = np.minimum.reduce([a, (vc - v) / hv, (v_up - v) / h])
    lo = np.maximum.reduce([-a, (-vc - v) / hv, (v_dn - v) / h])
    hi, lo = np.maximum(hi, -a), np.minimum(lo, a)
    bad = lo > hi
    mid = 0.5 * (lo + hi)
    return np.where(bad, mid, lo), np.where(bad, mid, hi)


def _shape(qdd_a, qdd_s, q, v, M, c, lim, sp, J=None):
    out = np.empty(6)
    J = np.eye(6) if J is None else J
    s_a, s_s, code = jl.shape_acceleration(qdd_a, qdd_s, q, v, M, c, lim, sp, J, out)
    return out, s_a, s_s, code


def _redistribute_py(target, J, lo, hi):
    """The redistribution written with numpy (lstsq on the free columns, damped)."""
    x, fixed = target.copy(), np.zeros(len(target), bool)
    a = J @ target
    for _ in range(len(target)):
        viol = np.where(fixed, 0.0, np.maximum(x - hi, lo - x))
        if viol.max() <= 0.0:
            break
        fixed[int(viol.argmax())] = True
        x = np.where(fixed, np.clip(x, lo, hi), target)
        Jf = J[:, ~fixed]
        k = jl.REDISTRIBUTE_DAMPING
        # min |Jf d - r|^2 + k |d|^2 by the stacked least squares
        r = a - J @ x
        stack = np.vstack((Jf, math.sqrt(k) * np.eye(Jf.shape[1])))
        d = np.linalg.lstsq(stack, np.concatenate((r, np.zeros(Jf.shape[1]))), rcond=None)[0]
        x[~fixed] += d
    return x, fixed


def _feasible(x, lo, hi, M, c, tmax, base, tol=1e-9):
    """x within the bounds and torque limits, except the constraints `base` violates."""
    ok_lo = (x >= lo - tol) | (base < lo)
    ok_hi = (x <= hi + tol) | (base > hi)
    tau, tau0 = M @ x + c, M @ base + c
    ok_t = ((tau <= tmax + 1e-6) | (tau0 > tmax)) & ((tau >= -tmax - 1e-6) | (tau0 < -tmax))
    return bool(ok_lo.all() and ok_hi.all() and ok_t.all())


def test_inside_the_limits_the_layer_is_the_identity():
    lim, sp = _setup()
    rng = np.random.default_rng(1)
    M = np.diag([20.0, 30.0, 10.0, 1.0, 1.0, 0.2])
    for _ in range(200):
        q = rng.uniform(QMIN + 0.5, QMAX - 0.5)
        v = rng.uniform(-0.3, 0.3, 6)
        qa, qs = rng.normal(size=6), rng.normal(size=6)
        out, s_a, s_s, code = _shape(qa, qs, q, v, M, np.zeros(6), lim, sp)
        assert (s_a, s_s, code) == (1.0, 1.0, -1.0)
        assert out.tolist() == (qa + qs).tolist()


def test_with_the_layer_off_it_adds_the_parts():
    lim, sp = _setup(ControllerConfig(joint_safety=False))
    qa, qs = np.full(6, 1e3), np.full(6, -3e3)
    out, *scales = _shape(qa, qs, np.zeros(6), np.full(6, 10.0), np.eye(6), np.zeros(6), lim,
                          sp)
    assert out.tolist() == (qa + qs).tolist() and scales == [1.0, 1.0, -1.0]


@pytest.mark.parametrize('tmax', [1e9, 60.0])
def test_shaped_acceleration_is_feasible_and_the_scale_is_the_largest(tmax):
    lim, sp = _setup(tmax=tmax)
    rng = np.random.default_rng(2)
    infeasible_avoidance = 0
    for it in range(400):
        q = rng.uniform(QMIN, QMAX)
        v = rng.uniform(-1, 1, 6) * VLIM * 0.95
        A = rng.normal(size=(6, 6))
        M = A @ A.T + np.eye(6)
        c = rng.normal(size=6) * 5.0
        qa = rng.normal(size=6) * (3.0 if it % 2 else 30.0)
        qs = rng.normal(size=6) * 100.0
        J = rng.normal(size=(6, 6))
        out, s_a, s_s, code = _shape(qa, qs, q, v, M, c, lim, sp, J)
        lo, hi = _bounds_py(q, v, lim, sp)
        brake = np.clip(-v / sp[jl.SP_BRAKE_TIME], lo, hi)
        if not _feasible(qa, lo, hi, M, c, lim[jl.LIM_EFFORT], brake, tol=0.0):
            # avoidance alone does not fit: the whole law, redistributed, toward the brake
            assert s_s == s_a
            x, _ = _redistribute_py(qa + qs, J, lo, hi)
            base, d, s = brake, x - brake, s_a
            infeasible_avoidance += 1
        else:
            assert s_a == 1.0
            base, d, s = qa, qs, s_s
        np.testing.assert_allclose(out, base + s * d, rtol=0, atol=1e-9 * (1 + abs(out).max()))
        assert _feasible(out, lo, hi, M, c, lim[jl.LIM_EFFORT], base)
        if s < 1.0:   # no larger scale is feasible: bisection on the definitions
            s_up = min(1.0, s + 1e-6 + 1e-6 * s)
            assert not _feasible(base + s_up * d, lo, hi, M, c, lim[jl.LIM_EFFORT], base,
                                 tol=0.0)
            assert jl.describe_limit(code).startswith(f'A{int(code) % 8 + 1} ')
        elif base is qa:
            assert code == -1.0
    assert infeasible_avoidance > 20   # both branches ran (the test can fail)


def _closed_loop(q0, v0, qdd_wanted, steps, cfg=ControllerConfig(), period=1e-3):
    """Double integrators at the controller's period (exact zero-order hold)."""
    lim, sp = _setup(cfg, period=period)
    q, v = q0.copy(), v0.copy()
    qs, vs = [], []
    M = np.eye(6)
    for _ in range(steps):
        out, *_ = _shape(np.zeros(6), qdd_wanted(q, v), q, v, M, np.zeros(6), lim, sp)
        q = q + period * v + 0.5 * period ** 2 * out
        v = v + period * out
        qs.append(q)
        vs.append(v)
    return np.array(qs), np.array(vs), lim


def test_a_joint_at_its_bound_leaves_the_task_to_the_others():
    """Redistribution: the joint the bounds cut is fixed there and the other joints give the
    task acceleration it no longer gives (exactly, when they can: a 3-D task, 6 joints)."""
    rng = np.random.default_rng(4)
    for _ in range(50):
        J = rng.normal(size=(3, 6))
        target = rng.normal(size=6)
        j = int(rng.integers(6))
        lo, hi = np.full(6, -1e3), np.full(6, 1e3)
        lo[j], hi[j] = -10.0, 10.0
        target[j] = 25.0                       # only joint j is out, by 15
        fixed = np.empty(6)
        x = jl.redistribute(target, J, lo, hi, fixed)
        assert fixed.tolist() == [1.0 if i == j else 0.0 for i in range(6)]
        assert x[j] == 10.0
        # the task acceleration is kept to the damping's bias (k / sigma^2 of the residual)
        np.testing.assert_allclose(J @ x, J @ target, atol=1e-2 * np.abs(J @ target).max())
        x_ref, fixed_ref = _redistribute_py(target, J, lo, hi)
        np.testing.assert_allclose(x, x_ref, rtol=0, atol=1e-9)
        # plain clipping would lose it
        assert np.abs(J @ np.clip(target, lo, hi) - J @ target).max() > 1.0


@pytest.mark.parametrize('period', [1e-3, 4e-3])
def test_a_joint_pushed_at_its_limit_stops_before_it(period):
    cfg = ControllerConfig()
    # every joint at 90 % of its speed bound toward its upper limit, pushed on, 5 cm beyond
    # its braking distance at the layer's deceleration (b a_j) from the margin (a viable
    # start: A6 at 10 rad/s needs 1.7 rad to stop at 30 rad/s^2)
    v0 = 0.9 * VLIM * cfg.joint_speed_fraction
    a_brake = cfg.joint_brake_fraction * np.asarray(cfg.joint_accel_max_radps2)
    q0 = QMAX - cfg.joint_limit_margin_rad - v0 ** 2 / (2 * a_brake) - 0.05
    qs, vs, lim = _closed_loop(q0, v0, lambda q, v: np.full(6, 1e3), int(3.0 / period),
                               period=period)
    # it stops inside the limit: within the margin (up to one period's overshoot of the
    # discrete brake, h * v with v -> 0) and never beyond the hard limit
    assert (qs.max(axis=0) <= QMAX - cfg.joint_limit_margin_rad + 1e-3).all()
    assert abs(vs[-1]).max() < 1e-3
    # and it braked no harder than the acceleration bound
    acc = np.diff(np.vstack((v0, vs)), axis=0) / period
    assert (abs(acc) <= np.asarray(cfg.joint_accel_max_radps2) * (1 + 1e-9)).all()


def test_a_joint_pushed_to_speed_stays_under_its_bound():
    cfg = ControllerConfig()
    q0 = np.zeros(6)
    qs, vs, lim = _closed_loop(q0, np.zeros(6), lambda q, v: np.full(6, -1e3), 800)
    vc = VLIM * cfg.joint_speed_fraction
    assert (abs(vs) <= vc * (1 + 1e-9)).all()
    assert (abs(vs[-1]) > 0.95 * vc).any()   # (and it did reach it: the test can fail)


def test_speed_above_the_bound_is_brought_back_never_raised():
    """A state outside the set (a disturbance pushed a joint above its speed bound): the
    layer does not make it worse and brings it back at the acceleration bound."""
    cfg = ControllerConfig()
    vc = VLIM * cfg.joint_speed_fraction
    v0 = 1.2 * vc
    qs, vs, _ = _closed_loop(np.zeros(6) + 0.0, v0, lambda q, v: np.full(6, 1e3), 300)
    speed = abs(vs)
    assert (np.diff(speed, axis=0) <= 1e-12).all()
    assert (speed[-1] <= vc * (1 + 1e-6)).all()


def test_codes_name_the_limit():
    assert jl.describe_limit(-1) == ''
    assert jl.describe_limit(jl.limit_code(jl.KIND_POSITION, 4)) == 'A5 position'
    assert jl.describe_limit(jl.limit_code(jl.KIND_TORQUE, 0)) == 'A1 torque'
    assert math.isclose(jl.limit_code(jl.KIND_NONE, 3), -1)
