"""The clearance guard's rows (`fast_kernels.guard_rows`) against the robot's kinematics.

A row is a = J_pᵀ n (a self pair: J_piᵀ n - J_pjᵀ n) and b = `joint_limits.guard_bound`(d, ḋ).
The oracle is forward kinematics alone: the capsule axes of the real KR 16-2 at q ± ε e_j
(Pinocchio's placements through `_Capsules.axes_at`), a material point of each axis followed
by central differences. What the guard does with its rows is tested in test_joint_limits.py.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from cell.core.cell_config import load_cell_config
from cell.core.robot import load_robot
from follower_controller.core import fast_kernels as fk
from follower_controller.core import joint_limits as jl
from follower_controller.core.config import ControllerConfig
from follower_controller.core.controller import _Capsules

EPS = 1e-6   # rad: the central difference's error ~ ε² |∂³p| (< 1e-11 m/rad here)
TOL = 1e-7   # m/rad (round-off of the difference: 1e-16 / 1e-6 per coordinate, with margin)


def _setup():
    robot = load_robot(load_cell_config().follower)
    return robot, _Capsules(robot), robot.model.createData()


def _states(seed, n=40):
    """(robot, capsules, data with the joint Jacobians at q, q, q̇, rng) at random states."""
    robot, caps, data = _setup()
    rng = np.random.default_rng(seed)
    for _ in range(n):
        q = rng.uniform(robot.limits.lower, robot.limits.upper)
        v = rng.uniform(-1.0, 1.0, 6)
        pin.computeJointJacobians(robot.model, data, q)
        yield caps, data, q, v, rng


def _point(caps, q, s, u):
    a, b = caps.axes_at(q)
    return a[s] + u * (b[s] - a[s])


def _dp_dq(caps, q, s, u):
    """∂p/∂q (3, nv) of the material point u of capsule s's axis, by central differences."""
    cols = []
    for j in range(q.shape[0]):
        e = np.zeros_like(q)
        e[j] = EPS
        cols.append((_point(caps, q + e, s, u) - _point(caps, q - e, s, u)) / (2 * EPS))
    return np.array(cols).T


def _unit(rng):
    x = rng.normal(size=3)
    return x / np.linalg.norm(x)


def _expected(a_full, v, d, d_other, sp):
    """The row as the guard defines it, from the FD coefficients."""
    b = jl.guard_bound(d, float(a_full @ v) - d_other, sp)
    a = np.where(np.abs(a_full) < fk.GUARD_MIN_LEVER_M, 0.0, a_full)
    return a, b


def test_obstacle_rows_are_the_points_normal_kinematics():
    sp = jl.safety_parameters(ControllerConfig())
    kept = 0
    for caps, data, q, v, rng in _states(7):
        s = int(rng.integers(0, caps.n_env))
        u = float(rng.uniform(0.0, 1.0))
        n, v_obs = _unit(rng), rng.normal(size=3) * 0.3
        d = float(rng.uniform(-0.01, 0.15))
        near = np.zeros((1, 13))
        near[0, fk.NEAR_D] = d
        near[0, fk.NEAR_P:fk.NEAR_P + 3] = _point(caps, q, s, u)
        near[0, fk.NEAR_N:fk.NEAR_N + 3] = n
        near[0, fk.NEAR_V:fk.NEAR_V + 3] = v_obs
        rows = np.zeros((1, 7))
        m = fk.guard_rows(near, np.array([[s, 0]]), np.ones(caps.count, np.int64),
                          np.zeros((0, fk.PAIR_OUT_SIZE)), np.zeros((0, 3), np.int64),
                          np.zeros((0, 6)), data.J, caps.support, v, sp, rows)
        assert m == 1
        a, b = _expected(n @ _dp_dq(caps, q, s, u), v, d, float(n @ v_obs), sp)
        np.testing.assert_allclose(rows[0, :6], a, rtol=0, atol=TOL)
        assert abs(rows[0, 6] - b) <= 1e-5 * (1 + abs(b))   # b ~ ḋ / h_c: TOL / 5 ms
        kept += int(np.count_nonzero(a))
    assert kept > 60   # (rows with real coefficients: the test can fail)


def test_self_rows_move_both_points():
    sp = jl.safety_parameters(ControllerConfig())
    pairs = None
    for caps, data, q, v, rng in _states(8):
        if pairs is None:
            pairs = np.array([[fk.PAIR_SELF, i, j] for i in range(caps.count)
                              for j in range(caps.count) if i != j], dtype=np.int64)
        k = int(rng.integers(0, len(pairs)))
        _, i, j = pairs[k]
        ui, uj = rng.uniform(0.0, 1.0, 2)
        n, d = _unit(rng), float(rng.uniform(-0.01, 0.08))
        hit = np.zeros((1, fk.PAIR_OUT_SIZE))
        hit[0, 0], hit[0, 1] = k, d
        hit[0, 2:5], hit[0, 5:8] = _point(caps, q, i, ui), _point(caps, q, j, uj)
        hit[0, 8:11] = n
        rows = np.zeros((1, 7))
        m = fk.guard_rows(np.zeros((0, 13)), np.zeros((0, 2), np.int64),
                          np.ones(caps.count, np.int64), hit, pairs, np.zeros((0, 6)), data.J,
                          caps.support, v, sp, rows)
        assert m == 1
        a_full = n @ (_dp_dq(caps, q, i, ui) - _dp_dq(caps, q, j, uj))
        a, b = _expected(a_full, v, d, 0.0, sp)
        np.testing.assert_allclose(rows[0, :6], a, rtol=0, atol=2 * TOL)
        assert abs(rows[0, 6] - b) <= 1e-5 * (1 + abs(b))


def test_guard_off_writes_no_rows():
    robot, caps, data = _setup()
    sp = jl.safety_parameters(ControllerConfig(clearance_guard=False))
    near = np.zeros((1, 13))
    near[0, fk.NEAR_N] = 1.0
    rows = np.zeros((1, 7))
    pin.computeJointJacobians(robot.model, data, np.zeros(6))
    assert fk.guard_rows(near, np.array([[0, 0]]), np.ones(caps.count, np.int64),
                         np.zeros((0, fk.PAIR_OUT_SIZE)), np.zeros((0, 3), np.int64),
                         np.zeros((0, 6)), data.J, caps.support, np.zeros(6), sp, rows) == 0
