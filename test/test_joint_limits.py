"""The joint-limit layer (`follower_controller.core.joint_limits`) against independent checks.

- inside the limits the layer is the identity (the thesis law exactly);
- the shaped q̈ satisfies the bounds written out here again from their definitions (module
  docstring), and the scale is the largest one that does (a bisection on those definitions);
- as a closed loop on a double integrator per joint, at the controller's period: a joint
  pushed at full acceleration toward its limit stops before it, a joint pushed to speed
  stays under its speed bound — the viability the braking bound promises;
- the clearance guard: its bound from the velocity damper's definition, its q̈ optimal by
  the KKT conditions of its objective (convex: they are sufficient), and as a closed loop a
  point the synchronization pulls into an approaching obstacle stops at the margin.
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


NO_ROWS = np.zeros((0, 7))


def _shape(qdd_a, qdd_s, q, v, M, c, lim, sp, rows=NO_ROWS):
    out = np.empty(6)
    s_a, s_s, code = jl.shape_acceleration(qdd_a, qdd_s, q, v, M, c, lim, sp, rows, out)
    return out, s_a, s_s, code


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
        out, s_a, s_s, code = _shape(qa, qs, q, v, M, c, lim, sp)
        lo, hi = _bounds_py(q, v, lim, sp)
        brake = np.clip(-v / sp[jl.SP_BRAKE_TIME], lo, hi)
        if not _feasible(qa, lo, hi, M, c, lim[jl.LIM_EFFORT], brake, tol=0.0):
            # avoidance alone does not fit: the whole law toward the brake
            assert s_s == s_a
            base, d, s = brake, qa + qs - brake, s_a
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


# -- the clearance guard ------------------------------------------------------------------------


def test_guard_bound_is_the_velocity_damper():
    cfg = ControllerConfig()
    _, sp = _setup(cfg)
    h, ds, ac, hc = (sp[jl.SP_PERIOD], cfg.clearance_guard_margin_m,
                     cfg.clearance_guard_decel_mps2, cfg.clearance_guard_horizon_s)
    for d, d_dot in [(0.15, 0.0), (0.05, -0.8), (0.012, -0.3), (0.005, -0.2), (-0.01, 0.1)]:
        room = d + h * d_dot - ds
        v_min = -math.sqrt(2 * ac * room) if room > 0 else 0.0
        assert jl.guard_bound(d, d_dot, sp) == pytest.approx((v_min - d_dot) / hc, rel=1e-12)
    # far and still: the row allows closing at the damper's speed; inside the margin and
    # closing: it asks to open
    assert jl.guard_bound(0.15, 0.0, sp) < 0.0 < jl.guard_bound(0.005, -0.2, sp)


def _guard_objective_gradient(x, x0, rows, lim):
    n = x.shape[0]
    w = 1.0 / lim[jl.LIM_ACCEL] ** 2
    r = rows[:, n] - rows[:, :n] @ x
    return w * (x - x0) - jl.GUARD_WEIGHT * rows[:, :n].T @ np.maximum(r, 0.0)


def test_guard_is_optimal_by_the_kkt_conditions():
    lim, sp = _setup()
    rng = np.random.default_rng(11)
    moved = 0
    for _ in range(300):
        x0 = rng.normal(size=6) * 10.0
        lo = -np.asarray(lim[jl.LIM_ACCEL]) * rng.uniform(0.0, 1.0, 6)
        hi = np.asarray(lim[jl.LIM_ACCEL]) * rng.uniform(0.0, 1.0, 6)
        x0 = np.clip(x0, lo, hi)
        k = int(rng.integers(1, 5))
        rows = np.empty((k, 7))
        rows[:, :6] = rng.normal(size=(k, 6)) * 0.5 * (rng.random((k, 6)) < 0.7)
        rows[:, 6] = rows[:, :6] @ x0 + rng.normal(size=k) * 5.0   # some kept, some not
        x = x0.copy()
        changed = jl.clearance_guard(x, rows, lo, hi, lim)
        if (rows[:, 6] - rows[:, :6] @ x0).max() <= 0.0:
            assert not changed and x.tolist() == x0.tolist()
            continue
        moved += 1
        assert changed and (x >= lo).all() and (x <= hi).all()
        g = _guard_objective_gradient(x, x0, rows, lim)
        # stationarity to 1e-6 of the gradient the guard started from; a joint within
        # 1e-7 a_max of a bound is at it
        tol = 1e-6 * np.abs(_guard_objective_gradient(x0, x0, rows, lim)).max()
        near = 1e-7 * np.asarray(lim[jl.LIM_ACCEL])
        at_lo, at_hi = x <= lo + near, x >= hi - near
        inside = ~(at_lo | at_hi)
        assert np.abs(g[inside]).max(initial=0.0) <= tol
        assert (g[at_lo & ~at_hi] >= -tol).all() and (g[at_hi & ~at_lo] <= tol).all()
    assert moved > 100   # (the guard acted: the test can fail)


def test_guard_stops_a_point_pulled_into_an_approaching_obstacle():
    """One joint moving a point along the normal (lever 0.5 m/rad); the synchronization pulls
    it at full acceleration toward an obstacle that approaches at 0.2 m/s; the guard holds
    the clearance at its margin (to one period's discretisation) and moves the point back
    with the obstacle."""
    cfg = ControllerConfig()
    lim, sp = _setup(cfg)
    lever, dt = 0.5, 1e-3
    q, v = np.zeros(6), np.zeros(6)
    d0, v_obs = 0.15, 0.2
    ds = []
    for k in range(2000):
        t = k * dt
        d = d0 + lever * q[0] - v_obs * min(t, 0.6)     # the obstacle stops after 0.6 s
        d_dot = lever * v[0] - (v_obs if t < 0.6 else 0.0)
        rows = np.zeros((1, 7))
        rows[0, 0] = lever
        rows[0, 6] = jl.guard_bound(d, d_dot, sp)
        qs = np.zeros(6)
        qs[0] = -1e3                                      # pulled into it
        out, *_ = _shape(np.zeros(6), qs, q, v, np.eye(6), np.zeros(6), lim, sp, rows)
        q = q + dt * v + 0.5 * dt * dt * out
        v = v + dt * out
        ds.append(d)
    ds = np.array(ds)
    margin = cfg.clearance_guard_margin_m
    # the row is a first-order approach over h_c: against an obstacle closing at v_obs the
    # point lags the margin by v_obs h_c (plus the discrete step's ~ a h²)
    lag = v_obs * cfg.clearance_guard_horizon_s + 2e-4
    assert ds.min() >= margin - lag
    assert ds[-1] == pytest.approx(margin, abs=lag)   # it rests at the margin, not beyond
    assert ds[:300].min() < 0.05                       # (it was pulled in: the test can fail)


def test_guard_off_leaves_the_shaped_acceleration():
    cfg = ControllerConfig(clearance_guard=False)
    lim, sp = _setup(cfg)
    rows = np.array([[1.0, 0, 0, 0, 0, 0, 50.0]])
    qa, qs = np.zeros(6), np.full(6, -5.0)
    out, *_ = _shape(qa, qs, np.zeros(6), np.zeros(6), np.eye(6), np.zeros(6), lim, sp, rows)
    assert out.tolist() == (qa + qs).tolist()


def test_codes_name_the_guard():
    assert jl.describe_limit(jl.CLEARANCE_CODE) == 'clearance guard'
