"""Follower controller (thesis ch. 6, DESIGN section 3): closed loop on the KR16 model.

The plant in these tests is the same RobotModel integrated with ABA by RK4 at 1 kHz (a
private pinocchio Data), the controller runs at 1 kHz with the torque held over the step.
Obstacle distances come from closed forms written here (half-space, sphere), independent
of the controller's distance backend.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import NamedTuple

import numpy as np
import pinocchio as pin
import pytest
import yaml

from cell.core.cell_config import load_cell_config
from cell.core.observation import ObstacleObservation
from cell.core.obstacles import HalfSpace, Sphere
from cell.core.robot import load_robot
from cell.core.sync_reference import compose_offset, ToolState
from follower_controller.core.config import ControllerConfig
from follower_controller.core.controller import ControllerInput, FollowerController
from follower_controller.core.errors import ControllerConfigError, ControllerInputError
from follower_controller.core.tracker import ObstacleTracker, TrackerConfig

ROOT = Path(__file__).resolve().parents[1]
DT = 1e-3
Q0 = np.array([0.0, -1.3, 1.6, 0.3, 0.8, 0.2])
LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
# the camera tool's capsule (by name: the file's order is the fit's, self_only ones last)
TOOL = [c['name'] for c in yaml.safe_load(
    (ROOT / 'config/robots/kr16_capsules.yaml').read_text())['capsules']].index('tool')


# -- fixtures and helpers ---------------------------------------------------------------------


@pytest.fixture(scope='module')
def cell():
    return load_cell_config()


@pytest.fixture(scope='module')
def follower(cell):
    return load_robot(cell.follower)


@pytest.fixture(scope='module')
def leader(cell):
    return load_robot(cell.leader)


class PairDistances(NamedTuple):
    distance: np.ndarray
    point_robot: np.ndarray
    point_obstacle: np.ndarray
    normal: np.ndarray
    seg_index: np.ndarray
    obs_index: np.ndarray
    converged: np.ndarray


def closed_form_distance(seg_a, seg_b, radius, obstacles, influence_m=math.inf):
    """Capsule vs half-space / sphere, closed form (test-only backend)."""
    rows = []
    for j, ob in enumerate(obstacles):
        shape, T = ob.shape, ob.pose
        for i in range(len(seg_a)):
            a, b, r = seg_a[i], seg_b[i], radius[i]
            if isinstance(shape, HalfSpace):
                n, o = T[:3, 2], T[:3, 3]
                sa, sb = float((a - o) @ n), float((b - o) @ n)
                p = a if sa < sb else (b if sb < sa else 0.5 * (a + b))
                s = min(sa, sb)
                rows.append((s - r, p, p - s * n, n, i, j))
            elif isinstance(shape, Sphere):
                c, R = T[:3, 3], shape.radius_m
                ab = b - a
                u = min(1.0, max(0.0, float((c - a) @ ab) / float(ab @ ab)))
                p = a + u * ab
                diff = p - c
                L = float(np.linalg.norm(diff))
                n = diff / L if L > 1e-12 else np.array([0.0, 0.0, 1.0])
                rows.append((L - r - R, p, c + R * n, n, i, j))
            else:
                raise TypeError(shape)
    rows = [x for x in rows if x[0] <= influence_m]
    if not rows:
        z = np.zeros((0, 3))
        return PairDistances(np.zeros(0), z, z, z, np.zeros(0, int), np.zeros(0, int),
                             np.zeros(0, bool))
    d, p, po, n, i, j = zip(*rows)
    return PairDistances(np.array(d), np.array(p), np.array(po), np.array(n), np.array(i),
                         np.array(j), np.ones(len(d), bool))


class Plant:
    """The follower model integrated with ABA, RK4, torque held over the step."""

    def __init__(self, robot, q, v=None):
        self.model = robot.model
        self.data = robot.model.createData()
        self.q = np.array(q, float)
        self.v = np.zeros(6) if v is None else np.array(v, float)

    def _f(self, q, v, tau):
        return v, pin.aba(self.model, self.data, q, v, tau)

    def step(self, tau, dt=DT):
        q, v = self.q, self.v
        k1 = self._f(q, v, tau)
        k2 = self._f(q + dt / 2 * k1[0], v + dt / 2 * k1[1], tau)
        k3 = self._f(q + dt / 2 * k2[0], v + dt / 2 * k2[1], tau)
        k4 = self._f(q + dt * k3[0], v + dt * k3[1], tau)
        self.q = q + dt / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
        self.v = v + dt / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])

    def ee(self, robot):
        pin.forwardKinematics(self.model, self.data, self.q)
        pin.updateFramePlacements(self.model, self.data)
        return self.data.oMf[robot.ee_id].homogeneous.copy()


def linear_ode(kp, kd, x0, v0, t):
    """Closed-form solution of ẍ = -kp x - kd ẋ (kd² < 4 kp here)."""
    a, wd = kd / 2.0, math.sqrt(4.0 * kp - kd * kd) / 2.0
    return math.exp(-a * t) * (x0 * math.cos(wd * t) + (v0 + a * x0) / wd * math.sin(wd * t))


def tool_state(p, R, v=None, w=None, a=None, al=None):
    z = np.zeros(3)
    return ToolState(np.asarray(p, float), np.asarray(R, float),
                     z if v is None else np.asarray(v, float), z if w is None else w,
                     z if a is None else np.asarray(a, float), z if al is None else al)


def make(follower, leader=None, **over):
    # The test plants integrate the frictionless model: no friction to feed forward. These
    # tests check the thesis law itself: the joint-limit layer (test_joint_limits.py) off.
    base = dict(ramp_time_s=0.0, joint_limit_avoidance=False, joint_safety=False,
                friction_viscous_nm_s_per_rad=(0.0,) * 6)
    base.update(over)
    return FollowerController(ControllerConfig(**base), follower, leader, np.eye(4),
                              distance_fn=closed_form_distance)


def tool_clearance(robot, q, n, o):
    """Signed clearance of every follower capsule to a half-space (n, o), independent."""
    seg = robot.segments(q)
    s = np.minimum((seg.a - o) @ n, (seg.b - o) @ n) - seg.radius
    return s


# -- the model update and the computed torque -------------------------------------------------


def test_capsule_axes_match_the_robot_model(follower):
    ctrl = make(follower)
    rng = np.random.default_rng(1)
    for _ in range(5):
        q = rng.uniform(follower.limits.lower, follower.limits.upper)
        pin.forwardKinematics(follower.model, follower.data, q)
        a, b = ctrl._caps.axes(follower.data)
        seg = follower.segments(q)
        np.testing.assert_allclose(a, seg.a, atol=1e-12)
        np.testing.assert_allclose(b, seg.b, atol=1e-12)


def _independent_torque(follower, cfg, q, v, ref):
    """τ = M J⁺(U - J̇q̇) + h computed here with Pinocchio and numpy only (6.80, 6.91)."""
    m, d = follower.model, follower.model.createData()
    fid = follower.ee_id
    M = pin.crba(m, d, q)
    M = np.triu(M) + np.triu(M, 1).T
    h = pin.rnea(m, d, q, v, np.zeros(6))
    J = pin.computeFrameJacobian(m, d, q, fid, LWA)
    pin.forwardKinematics(m, d, q, v, np.zeros(6))
    pin.updateFramePlacements(m, d)
    dJdq = pin.getFrameClassicalAcceleration(m, d, fid, LWA).vector
    T = d.oMf[fid]
    x, R = T.translation, T.rotation
    tw = J @ v
    e, de = x - ref.position, tw[:3] - ref.linear_velocity
    U_p = ref.linear_acceleration - cfg.kp_per_s2 * e - cfg.kd_per_s * de
    roll, pitch, yaw = pin.rpy.matrixToRpy(R.T @ ref.rotation)
    Phi = np.array([yaw, pitch, roll])

    def B_of(P):
        f, t = P[0], P[1]
        return np.array([[0, -math.sin(f), math.cos(f) * math.cos(t)],
                         [0, math.cos(f), math.sin(f) * math.cos(t)],
                         [1, 0, -math.sin(t)]])
    B = B_of(Phi)
    dPhi = np.linalg.solve(B, R.T @ (ref.angular_velocity - tw[3:]))
    hh = 1e-7
    Bdot = (B_of(Phi + hh * dPhi) - B_of(Phi - hh * dPhi)) / (2 * hh)
    U_o = (ref.angular_acceleration - (pin.skew(tw[3:]) @ R @ B + R @ Bdot) @ dPhi
           + R @ B @ (cfg.kpo_per_s2 * Phi + cfg.kdo_per_s * dPhi))
    U = np.concatenate((U_p, U_o))
    k = cfg.dls_damping  # (J Jᵀ + k I), the leader's convention
    Jp = J.T @ np.linalg.solve(J @ J.T + k * np.eye(6), np.eye(6))
    # identified viscous friction fed forward: tau = M J+ (U - J̇q̇) + h + b q̇
    return M @ Jp @ (U - dJdq) + h + np.asarray(cfg.friction_viscous_nm_s_per_rad) * v


def test_torque_equals_the_independent_computed_torque(follower):
    ctrl = make(follower, avoidance='off')
    rng = np.random.default_rng(2)
    for k in range(10):
        q = Q0 + rng.normal(size=6) * 0.3
        v = rng.normal(size=6) * 0.3
        T = follower.frame_pose(q)
        ref = tool_state(T[:3, 3] + rng.normal(size=3) * 0.02,
                         T[:3, :3] @ pin.exp3(rng.normal(size=3) * 0.05),
                         rng.normal(size=3) * 0.2, rng.normal(size=3) * 0.2,
                         rng.normal(size=3), rng.normal(size=3))
        ctrl.reset()
        out = ctrl.step(ControllerInput(0.01 * k, q, v, ref))
        assert not out.status.saturated
        ref_tau = _independent_torque(follower, ctrl.config, q, v, ref)
        np.testing.assert_allclose(out.tau, ref_tau, rtol=1e-7, atol=1e-6)


def test_free_space_error_follows_the_linear_ode(follower):
    """Perfect model, free space: ë = -k_p e - k_d ė and Φ̈_e = -k_do Φ̇_e - k_po Φ_e (5.12,
    5.18) against the closed-form solutions (underdamped gains, so a swap would show)."""
    kp, kd, kpo, kdo = 400.0, 30.0, 400.0, 28.0
    ctrl = make(follower, avoidance='off', kp_per_s2=kp, kd_per_s=kd, kpo_per_s2=kpo,
                kdo_per_s=kdo)
    plant = Plant(follower, Q0)
    T0 = follower.frame_pose(Q0)
    R0d = T0[:3, :3] @ pin.exp3(np.array([0.04, -0.03, 0.05]))
    w = np.array([0.2, -0.1, 0.15])

    def ref(t):
        p = T0[:3, 3] + np.array([0.02, -0.01, 0.015]) + np.array(
            [0.05 * math.sin(2 * t), 0.04 * (1 - math.cos(2 * t)), 0.02 * t])
        v = np.array([0.1 * math.cos(2 * t), 0.08 * math.sin(2 * t), 0.02])
        a = np.array([-0.2 * math.sin(2 * t), 0.16 * math.cos(2 * t), 0.0])
        return tool_state(p, pin.exp3(w * t) @ R0d, v, w, a, np.zeros(3))
    r0 = ref(0.0)
    e0 = T0[:3, 3] - r0.position
    de0 = -r0.linear_velocity
    from sync_law_reference import orientation_error
    err0 = orientation_error(T0[:3, :3], r0.rotation, np.zeros(3), w, damping=0.0)
    worst_p = worst_o = 0.0
    for k in range(600):
        t = k * DT
        out = ctrl.step(ControllerInput(t, plant.q, plant.v, ref(t)))
        assert not out.status.saturated
        plant.step(out.tau)
        T = plant.ee(follower)
        r = ref(t + DT)
        e = T[:3, 3] - r.position
        phi = np.array(pin.rpy.matrixToRpy(T[:3, :3].T @ r.rotation))[::-1]
        worst_p = max(worst_p, float(np.abs(e - linear_ode(kp, kd, e0, de0, t + DT)).max()))
        worst_o = max(worst_o, float(np.abs(
            phi - linear_ode(kpo, kdo, err0.phi, err0.dphi, t + DT)).max()))
    # Zero-order hold of τ over 1 ms vs the continuous ODE: a few percent of the initial error.
    assert worst_p < 0.03 * np.abs(e0).max() + 1e-5
    assert worst_o < 0.03 * np.abs(err0.phi).max() + 1e-5
    assert np.linalg.norm(e) < 1e-4


# -- walls and corners ---------------------------------------------------------------------------


def _wall_run(follower, n, o, target_offset, duration, mode, walls):
    """Reference pushed through wall(s) and sliding along: returns the run's records."""
    ctrl = make(follower, avoidance=mode)
    plant = Plant(follower, Q0)
    T0 = follower.frame_pose(Q0)
    rec = []
    for k in range(int(duration / DT)):
        t = k * DT
        s = min(1.0, t / 0.5)
        s = s * s * (3 - 2 * s)
        slide = np.array([0.0, 0.06 * math.sin(1.5 * t), 0.04 * math.sin(1.0 * t)])
        dslide = np.array([0.0, 0.09 * math.cos(1.5 * t), 0.04 * math.cos(1.0 * t)])
        aslide = np.array([0.0, -0.135 * math.sin(1.5 * t), -0.04 * math.sin(1.0 * t)])
        ref = tool_state(T0[:3, 3] + s * target_offset + slide, T0[:3, :3],
                         dslide, None, aslide)
        frame = [ObstacleObservation(i, HalfSpace(), Tw, t) for i, Tw in enumerate(walls)]
        out = ctrl.step(ControllerInput(t, plant.q, plant.v, ref,
                                        obstacles=frame if k % 33 == 0 else None))
        assert np.all(np.isfinite(out.tau))
        clear = min(float(tool_clearance(follower, plant.q, nn, oo)
                          [[c.name for c in follower.capsules].index('tool')])
                    for nn, oo in zip(n, o))
        rec.append((t, out.status, clear, plant.ee(follower)[:3, 3] - ref.position))
        plant.step(out.tau)
    return rec


def _wall_pose(n, o):
    R = np.eye(3)
    z = n / np.linalg.norm(n)
    x = np.cross([0.0, 1.0, 0.0], z)
    if np.linalg.norm(x) < 1e-6:
        x = np.cross([1.0, 0.0, 0.0], z)
    x /= np.linalg.norm(x)
    R = np.column_stack((x, np.cross(z, x), z))
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, o
    return T


@pytest.mark.parametrize('mode', ['end_effector', 'full_body'])
def test_wall_is_not_crossed_and_the_tangential_error_converges(follower, mode):
    """A static wall 8 cm in front of the tool; the reference goes 10 cm behind it and
    slides along: the tool never crosses, the error in the wall plane converges."""
    T0 = follower.frame_pose(Q0)
    seg = follower.segments(Q0)
    n = np.array([1.0, 0.0, 0.0])
    x_tool = min(seg.a[TOOL] @ n, seg.b[TOOL] @ n) - seg.radius[TOOL]
    o = np.array([x_tool - 0.08, 0.0, 0.0])
    depth = (T0[:3, 3] @ n) - o @ n + 0.10
    rec = _wall_run(follower, [n], [o], -depth * n, 2.5, mode, [_wall_pose(n, o)])
    assert min(r[2] for r in rec) > 0.0
    contact = [r for r in rec if r[0] > 1.5]
    assert all(r[1].active_contacts >= 1 for r in contact)
    S = np.eye(3) - np.outer(n, n)
    tangential = max(float(np.linalg.norm(S @ r[3])) for r in contact)
    if mode == 'end_effector':
        assert tangential < 2e-3
    assert max(r[1].projected_error_norm_m for r in contact) < 3e-3
    # The normal error stays: the reference is behind the wall (infeasible direction).
    assert min(abs(float(r[3] @ n)) for r in contact) > 0.05


def test_corner_free_axis_error_converges(follower):
    """Two walls (6.10): the reference goes into the corner; sync on the remaining free axis."""
    seg = follower.segments(Q0)
    n1, n2 = np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0])
    tool = TOOL
    x_tool = min(seg.a[tool] @ n1, seg.b[tool] @ n1) - seg.radius[tool]
    z_tool = min(seg.a[tool] @ n2, seg.b[tool] @ n2) - seg.radius[tool]
    o1 = np.array([x_tool - 0.08, 0.0, 0.0])
    o2 = np.array([0.0, 0.0, z_tool - 0.08])
    rec = _wall_run(follower, [n1, n2], [o1, o2], np.array([-0.25, 0.0, -0.25]), 2.5,
                    'end_effector', [_wall_pose(n1, o1), _wall_pose(n2, o2)])
    assert min(r[2] for r in rec) > 0.0
    late = [r for r in rec if r[0] > 1.5]
    assert all(r[1].active_contacts == 2 for r in late)
    assert max(abs(float(r[3][1])) for r in late) < 2e-3        # free axis y
    assert max(r[1].projected_error_norm_m for r in late) < 3e-3


def test_gamma_keeps_the_projected_error_on_a_rotating_wall(follower):
    """A wall turning at 0.5 rad/s (seen at 30 Hz, 10 ms latency, tracked): without γ the
    error in its tangent plane keeps a centimetre-level disturbance (k_d Ṡ e + 2 Ṡ ė + S̈ e,
    6.33); with γ (6.47, 'velocity' and 'full') it converges to micrometres."""
    T0 = follower.frame_pose(Q0)
    seg = follower.segments(Q0)
    n0 = np.array([1.0, 0.0, 0.0])
    x_tool = min(seg.a[TOOL] @ n0, seg.b[TOOL] @ n0) - seg.radius[TOOL]
    o = np.array([x_tool - 0.06, T0[1, 3], T0[2, 3]])
    w = np.array([0.0, 0.0, 0.5])

    def run(mode):
        ctrl = make(follower, avoidance='end_effector', gamma_mode=mode)
        plant = Plant(follower, Q0)
        worst = 0.0
        for k in range(1800):
            t = k * DT
            s = min(1.0, t / 0.5)
            s = s * s * (3 - 2 * s)
            ref = tool_state(T0[:3, 3] + s * np.array([-0.2, 0.0, 0.0])
                             + [0.0, 0.05 * math.sin(2 * t), 0.0], T0[:3, :3],
                             [0.0, 0.1 * math.cos(2 * t), 0.0], None,
                             [0.0, -0.2 * math.sin(2 * t), 0.0])
            frame = None
            if k % 33 == 0:
                stamp = t - 0.01
                frame = [ObstacleObservation(0, HalfSpace(),
                                             _wall_pose(pin.exp3(w * stamp) @ n0, o), stamp)]
            out = ctrl.step(ControllerInput(t, plant.q, plant.v, ref, obstacles=frame))
            plant.step(out.tau)
            if t > 1.2:
                assert out.status.active_contacts == 1
                worst = max(worst, out.status.projected_error_norm_m)
        return worst
    off, vel, full = run('off'), run('velocity'), run('full')
    assert off > 5e-3
    assert vel < 5e-5 and full < 5e-5


# -- dyssynchrony, stale reference ------------------------------------------------------------


def _max_torque_ratio(follower, cfg_over, ref_offset, rot_offset, n=800):
    ctrl = make(follower, avoidance='off', **cfg_over)
    plant = Plant(follower, Q0)
    T0 = follower.frame_pose(Q0)
    ref = tool_state(T0[:3, 3] + ref_offset, T0[:3, :3] @ pin.exp3(rot_offset))
    worst, sat, ramping = 0.0, False, False
    for k in range(n):
        out = ctrl.step(ControllerInput(k * DT, plant.q, plant.v, ref))
        g = follower.gravity(plant.q)
        worst = max(worst, float(np.max(np.abs(out.tau - g) / follower.limits.effort)))
        sat |= out.status.saturated
        ramping |= out.status.ramping
        plant.step(out.tau)
    return worst, sat, ramping, out.status


def test_large_initial_error_is_ramped_in_without_a_torque_spike(follower):
    off, rot = np.array([0.25, -0.3, 0.2]), np.array([0.0, 0.6, 0.3])
    spike, sat, _, _ = _max_torque_ratio(follower, dict(ramp_time_s=0.0), off, rot, n=60)
    assert sat and spike > 0.3                      # without the ramp: saturation
    worst, sat, ramping, status = _max_torque_ratio(follower, dict(ramp_time_s=0.5), off, rot,
                                                    n=2600)
    assert ramping and not sat
    assert worst < 0.25                             # < 25 % of the effort limits above gravity
    assert status.position_error_norm_m < 1e-3 and status.orientation_error_rad < 1e-3


def test_stale_reference_holds_then_ramps_back(follower):
    ctrl = make(follower, avoidance='off', ramp_time_s=0.3)
    plant = Plant(follower, Q0)
    T0 = follower.frame_pose(Q0)

    def ref(t):
        return tool_state(T0[:3, 3] + np.array([0.0, 0.1 * math.sin(t), 0.0]), T0[:3, :3],
                          np.array([0.0, 0.1 * math.cos(t), 0.0]), None,
                          np.array([0.0, -0.1 * math.sin(t), 0.0]))
    held = None
    peak = 0.0
    for k in range(2200):
        t = k * DT
        stale = 600 <= k < 1400
        out = ctrl.step(ControllerInput(t, plant.q, plant.v, None if stale else ref(t)))
        st = out.status
        if stale:
            assert st.holding and not st.ramping
            if held is None:
                held = st.desired_position.copy()
            np.testing.assert_array_equal(st.desired_position, held)
        else:
            assert not st.holding
        if 1400 <= k < 1500:
            assert st.ramping
            peak = max(peak, float(np.max(np.abs(out.tau - follower.gravity(plant.q))
                                          / follower.limits.effort)))
        plant.step(out.tau)
    assert np.linalg.norm(plant.v) < 5.0
    assert peak < 0.2 and not st.saturated
    assert st.position_error_norm_m < 1e-3


def test_stale_at_start_holds_the_current_pose(follower):
    ctrl = make(follower, avoidance='off')
    out = ctrl.step(ControllerInput(0.0, Q0, np.zeros(6), None))
    np.testing.assert_allclose(out.status.desired_position, follower.frame_pose(Q0)[:3, 3])
    assert out.status.holding
    np.testing.assert_allclose(out.tau, follower.gravity(Q0), atol=1e-6)


def test_invalid_reference_is_treated_as_stale_and_bad_state_raises(follower):
    ctrl = make(follower, avoidance='off')
    T0 = follower.frame_pose(Q0)
    bad = tool_state(T0[:3, 3] * np.nan, T0[:3, :3])
    assert ctrl.step(ControllerInput(0.0, Q0, np.zeros(6), bad)).status.holding
    with pytest.raises(ControllerInputError, match='q'):
        ctrl.step(ControllerInput(0.0, Q0 * np.nan, np.zeros(6), None))
    with pytest.raises(ControllerInputError, match='v'):
        ctrl.step(ControllerInput(0.0, Q0, np.zeros(5), None))


# -- never NaN ----------------------------------------------------------------------------------


@pytest.mark.parametrize('q', [
    np.array([0.0, -1.3, 1.6, 0.3, 0.0, 0.2]),                       # q5 = 0 (wrist)
    np.array([0.0, -1.0, math.radians(-2.99), 0.0, 0.5, 0.0]),        # stretched elbow
    np.array([0.0, -1.0, math.radians(-2.99), 0.0, 0.0, 0.0]),        # both
])
def test_singular_poses_are_finite(follower, q):
    ctrl = make(follower, avoidance='full_body', joint_limit_avoidance=True)
    T = follower.frame_pose(q)
    walls = [ObstacleObservation(0, Sphere(0.1), _wall_pose(np.array([0, 0, 1.0]),
                                                            T[:3, 3] + [0.05, 0, 0.1]), 0.0)]
    ref = tool_state(T[:3, 3] + [0.05, 0.05, 0.0], T[:3, :3] @ pin.exp3(np.array([0.1, 0, 0])),
                     [0.5, 0.0, 0.0])
    out = ctrl.step(ControllerInput(0.0, q, np.ones(6) * 0.3, ref, obstacles=walls))
    assert np.all(np.isfinite(out.tau))
    assert abs(out.status.det_j) < 1e-3
    assert np.all(np.abs(out.tau) <= follower.limits.effort + 1e-9)


@pytest.mark.parametrize('theta', [math.pi / 2, -math.pi / 2, math.pi / 2 - 1e-6])
def test_orientation_error_at_ninety_degrees_is_finite(follower, theta):
    ctrl = make(follower, avoidance='off')
    T = follower.frame_pose(Q0)
    Rd = T[:3, :3] @ pin.rpy.rpyToMatrix(0.2, theta, 0.1)
    out = ctrl.step(ControllerInput(0.0, Q0, np.ones(6) * 0.2, tool_state(T[:3, 3], Rd)))
    assert np.all(np.isfinite(out.tau))


@pytest.mark.parametrize('where', ['on_axis', 'inside', 'touching'])
def test_obstacle_at_zero_distance_or_inside_is_finite(follower, where):
    ctrl = make(follower, avoidance='full_body')
    seg = follower.segments(Q0)
    tip = seg.b[TOOL]
    radius = {'on_axis': 0.05, 'inside': 0.02, 'touching': 0.05}[where]
    centre = tip if where != 'touching' else tip + np.array([0.0, 0.0, 0.06 + 0.05])
    obs = [ObstacleObservation(3, Sphere(radius), _wall_pose(np.array([0, 0, 1.0]), centre),
                               0.0)]
    T = follower.frame_pose(Q0)
    out = ctrl.step(ControllerInput(0.0, Q0, np.zeros(6), tool_state(T[:3, 3], T[:3, :3]),
                                    obstacles=obs))
    assert np.all(np.isfinite(out.tau))
    assert out.status.min_clearance_m <= 1e-9
    assert out.status.active_contacts >= 1


def test_zero_length_normal_from_the_backend_is_finite(follower):
    def degenerate(seg_a, seg_b, radius, obstacles):
        n = len(seg_a)
        z = np.zeros((n, 3))
        return PairDistances(np.zeros(n), seg_a.copy(), seg_a.copy(), z, np.arange(n),
                             np.zeros(n, int), np.ones(n, bool))
    ctrl = FollowerController(ControllerConfig(), follower, None, np.eye(4),
                              distance_fn=degenerate)
    T = follower.frame_pose(Q0)
    out = ctrl.step(ControllerInput(0.0, Q0, np.zeros(6), tool_state(T[:3, 3], T[:3, :3]),
                                    obstacles=[ObstacleObservation(1, Sphere(0.1), np.eye(4),
                                                                   0.0)]))
    assert np.all(np.isfinite(out.tau))
    assert out.status.active_contacts == 0


# -- leader arm, self collision, TTC ------------------------------------------------------------


def _separation_acceleration(robot, q, tau, cap, p, n, cap_b=None, p_b=None):
    """n · p̈ of a capsule point (q̇ = 0: p̈ = J_p q̈), q̈ = M⁻¹(τ - g) by the model."""
    qdd = robot.forward_dynamics(q, np.zeros(6), tau)
    robot.kinematics(q, np.zeros(6))
    a = robot.point_jacobian(cap, p) @ qdd
    if cap_b is not None:
        a = a - robot.point_jacobian(cap_b, p_b) @ qdd
    return float(n @ a)


def test_leader_arm_is_an_obstacle(follower, leader):
    """The leader's capsules near the follower's forearm push it away (full body)."""
    from repulsion_reference import segment_pairs
    q_f = np.array([0.0, -1.0, 1.0, 0.0, 0.8, 0.0])
    seg_f = follower.segments(q_f)
    # Search a leader pose whose capsules come within 8 cm of the follower's arm.
    rng = np.random.default_rng(5)
    best = None
    for _ in range(4000):
        q_l = rng.uniform(leader.limits.lower * 0.7, leader.limits.upper * 0.7)
        seg_l = leader.segments(q_l)
        ia, ib = np.meshgrid(range(len(follower.capsules)), range(len(leader.capsules)),
                             indexing='ij')
        ia, ib = ia.ravel(), ib.ravel()
        r = segment_pairs(seg_f.a[ia], seg_f.b[ia], seg_f.radius[ia], seg_l.a[ib], seg_l.b[ib],
                          seg_l.radius[ib])
        k = int(np.argmin(r.distance))
        if 0.03 < r.distance[k] < 0.08:
            best = (q_l, ia[k], r.point_a[k], r.normal[k], r.distance[k])
            break
    assert best is not None
    q_l, cap, p, n, dist = best
    T = follower.frame_pose(q_f)
    ref = tool_state(T[:3, 3], T[:3, :3])
    with_leader = make(follower, leader, avoidance='full_body', self_collision=False)
    without = make(follower, None, avoidance='full_body', self_collision=False)
    inp = ControllerInput(0.0, q_f, np.zeros(6), ref, leader_q=q_l, leader_v=np.zeros(6))
    out_w, out_0 = with_leader.step(inp), without.step(inp)
    assert out_w.status.active_contacts >= 1 and out_0.status.active_contacts == 0
    assert out_w.status.min_clearance_m == pytest.approx(dist, abs=1e-12)
    acc_w = _separation_acceleration(follower, q_f, out_w.tau, int(cap), p, n)
    acc_0 = _separation_acceleration(follower, q_f, out_0.tau, int(cap), p, n)
    assert acc_w > acc_0 + 0.1


def test_self_collision_pair_is_pushed_apart(follower):
    """Non-adjacent capsules (upper arm / tool) within ρ₀ get opposite forces (6.11)."""
    from repulsion_reference import segment_pairs
    pairs = follower.self_pairs
    rng = np.random.default_rng(6)
    found = None
    for _ in range(20000):
        q = rng.uniform(follower.limits.lower, follower.limits.upper)
        seg = follower.segments(q)
        r = segment_pairs(seg.a[pairs[:, 0]], seg.b[pairs[:, 0]], seg.radius[pairs[:, 0]],
                          seg.a[pairs[:, 1]], seg.b[pairs[:, 1]], seg.radius[pairs[:, 1]])
        k = int(np.argmin(r.distance))
        if 0.02 < r.distance[k] < 0.05:
            found = (q, k, r)
            break
    assert found is not None
    q, k, r = found
    T = follower.frame_pose(q)
    ref = tool_state(T[:3, 3], T[:3, :3])
    on = make(follower, avoidance='full_body', self_collision=True)
    off = make(follower, avoidance='full_body', self_collision=False)
    inp = ControllerInput(0.0, q, np.zeros(6), ref)
    o_on, o_off = on.step(inp), off.step(inp)
    assert o_on.status.active_contacts >= 1 and o_off.status.active_contacts == 0
    ca, cb = int(pairs[k, 0]), int(pairs[k, 1])
    sep_on = _separation_acceleration(follower, q, o_on.tau, ca, r.point_a[k], r.normal[k], cb,
                                      r.point_b[k])
    sep_off = _separation_acceleration(follower, q, o_off.tau, ca, r.point_a[k], r.normal[k],
                                       cb, r.point_b[k])
    assert sep_on > sep_off


def test_ttc_field_uses_the_tracked_obstacle_velocity(follower):
    """A ball flying at the tool, seen by a 30 Hz camera with 20 ms latency: the TTC field
    pushes before the ball is within ρ₀ of a distance field; a receding ball does not."""
    T = follower.frame_pose(Q0)
    tip = follower.segments(Q0).b[TOOL]
    ref = tool_state(T[:3, 3], T[:3, :3])
    u = np.array([0.0, 1.0, 0.0])

    def run(speed, start):
        ctrl = make(follower, avoidance='end_effector')
        fields = {7: 'ttc'}
        out = None
        for k in range(200):
            t = k * DT
            obs = None
            if k % 33 == 0:
                stamp = t - 0.02
                c = tip - (start - speed * stamp) * u
                obs = [ObstacleObservation(7, Sphere(0.05), _wall_pose(u, c), stamp)]
            out = ctrl.step(ControllerInput(t, Q0, np.zeros(6), ref, obstacles=obs,
                                            obstacle_fields=fields))
        return out, ctrl
    out, ctrl = run(2.0, 0.8)
    tracked = ctrl.tracker.predict(0.199)[0]
    np.testing.assert_allclose(tracked.linear_velocity, 2.0 * u, atol=1e-6)
    gap = 0.8 - 2.0 * 0.199 - 0.05 - follower.capsules[TOOL].radius_m
    assert gap > ControllerConfig().rho0_m        # beyond a distance field's reach
    assert out.status.active_contacts == 1
    out_r, _ = run(-2.0, 0.3)                      # receding
    assert out_r.status.active_contacts == 0


@pytest.mark.parametrize('backend', ['coal', 'steepest_descent'])
def test_distance_backends_in_the_loop(follower, backend):
    """The real backends (follower_controller.core.distance) behind the controller: the
    clearance it reports matches the closed form; a half-space and a sphere both act."""
    ctrl = FollowerController(ControllerConfig(ramp_time_s=0.0, distance_backend=backend,
                                               avoidance='full_body'),
                              follower, None, np.eye(4))
    seg = follower.segments(Q0)
    tip = seg.b[TOOL]
    centre = tip + np.array([0.0, 0.12 + 0.06 + 0.05, 0.0])
    wall = _wall_pose(np.array([0.0, 0.0, 1.0]), np.array([0.0, 0.0, 0.0]))
    obs = [ObstacleObservation(4, Sphere(0.05), _wall_pose(np.array([0, 0, 1.0]), centre), 0.0),
           ObstacleObservation(5, HalfSpace(), wall, 0.0)]
    T = follower.frame_pose(Q0)
    ref = tool_state(T[:3, 3], T[:3, :3])
    for k in range(30):
        out = ctrl.step(ControllerInput(k * DT, Q0, np.zeros(6), ref,
                                        obstacles=obs if k == 0 else None))
    expect = closed_form_distance(seg.a, seg.b, seg.radius,
                                  [o._replace(stamp_s=0.0) for o in obs]).distance.min()
    tol = 1e-6 if backend == 'coal' else 1e-3
    assert out.status.min_clearance_m == pytest.approx(expect, abs=tol)
    assert out.status.active_contacts >= 1
    assert np.all(np.isfinite(out.tau))
    # the closest-point lines of the markers are the step's witness points: the sphere's
    # point lies on it, and the line's length minus the capsule radius is the clearance
    lines = ctrl.closest_lines()
    on_sphere = [(pr, po) for pr, po in lines if abs(np.linalg.norm(po - centre) - 0.05) < 1e-3]
    assert on_sphere
    gaps = [np.linalg.norm(pr - po) - seg.radius[TOOL] for pr, po in on_sphere]
    sphere = closed_form_distance(seg.a, seg.b, seg.radius, [obs[0]]).distance.min()
    assert min(gaps) == pytest.approx(sphere, abs=tol)


# -- tracker --------------------------------------------------------------------------------------


def test_tracker_estimates_velocity_and_compensates_latency():
    tr = ObstacleTracker(TrackerConfig(velocity_tau_s=0.05, timeout_s=0.3,
                                       max_extrapolation_s=0.1))
    v, w = np.array([0.3, -0.2, 0.1]), np.array([0.0, 0.5, -0.4])
    p0, R0 = np.array([1.0, 0.0, 0.5]), pin.exp3(np.array([0.1, 0.2, 0.3]))

    def pose(t):
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = pin.exp3(w * t) @ R0, p0 + v * t
        return T
    shape = Sphere(0.1)
    for k in range(10):
        tr.update([ObstacleObservation(1, shape, pose(k / 30), k / 30)])
    now = 9 / 30 + 0.05
    o = tr.predict(now)[0]
    np.testing.assert_allclose(o.linear_velocity, v, atol=1e-9)
    np.testing.assert_allclose(o.angular_velocity, w, atol=1e-9)
    np.testing.assert_allclose(o.pose, pose(now), atol=1e-9)
    np.testing.assert_allclose(o.point_velocity(o.pose[:3, 3] + [0.1, 0, 0]),
                               v + np.cross(w, [0.1, 0, 0]), atol=1e-9)
    # Older and duplicate stamps are ignored; a new shape restarts the track.
    tr.update([ObstacleObservation(1, shape, pose(0.0), 0.0)])
    np.testing.assert_allclose(tr.predict(now)[0].pose, pose(now), atol=1e-9)
    tr.update([ObstacleObservation(1, Sphere(0.2), pose(0.4), 0.4)])
    np.testing.assert_array_equal(tr.predict(0.45)[0].linear_velocity, 0.0)
    # Forgotten after the timeout.
    assert tr.predict(0.4 + 0.31) == []


# -- configuration ------------------------------------------------------------------------------


def test_params_file_holds_every_field_but_the_scenarios_with_ros_types():
    path = ROOT / 'config' / 'follower_controller.yaml'
    doc = yaml.safe_load(path.read_text())
    params = doc['/**']['ros__parameters']
    # the keys a scenario's controller: section sets are left to the scenario
    # (test_params.py checks that no shipped scenario sets a key of a shipped file)
    assert set(params) == set(ControllerConfig.field_names()) - {
        'avoidance', 'field_default', 'gamma_mode', 'leader_avoidance', 'lookahead'}
    defaults = ControllerConfig()
    for name, value in params.items():
        default = getattr(defaults, name)
        if isinstance(default, tuple):   # YAML lists for tuple fields, float elements
            assert isinstance(value, list) and all(type(x) is type(y) for x, y in
                                                   zip(value, default)), name
            continue
        assert type(value) is type(default), name   # 200.0, not 200
    cfg = ControllerConfig.from_params_file(path)
    assert cfg == defaults


def test_config_names_the_bad_field(tmp_path):
    with pytest.raises(ControllerConfigError, match='kp_per_s2'):
        ControllerConfig(kp_per_s2=-1.0)
    with pytest.raises(ControllerConfigError, match='gamma_mode'):
        ControllerConfig.from_dict({'gamma_mode': 'sometimes'})
    with pytest.raises(ControllerConfigError, match='kp_per_sec2'):
        ControllerConfig.from_dict({'kp_per_sec2': 1.0})
    with pytest.raises(ControllerConfigError, match='rho0_m'):
        ControllerConfig(rho0_m=float('nan'))
    with pytest.raises(ControllerConfigError, match='self_collision'):
        ControllerConfig(self_collision='yes')
    f = tmp_path / 'p.yaml'
    f.write_text('/**:\n  ros__parameters:\n    use_sim_time: true\n    kp_per_s2: 100.0\n'
                 'follower_controller:\n  ros__parameters:\n    kd_per_s: 20.0\n')
    cfg = ControllerConfig.from_params_file(f, rho0_m=0.2)
    assert (cfg.kp_per_s2, cfg.kd_per_s, cfg.rho0_m) == (100.0, 20.0, 0.2)
    f.write_text('other_node:\n  ros__parameters: {}\n')
    with pytest.raises(ControllerConfigError, match='follower_controller'):
        ControllerConfig.from_params_file(f)
    assert ControllerConfig.from_dict(kp_per_s2=1).kp_per_s2 == 1.0


def test_sync_offset_is_applied_with_the_shared_function(follower, cell):
    ctrl = FollowerController(ControllerConfig(ramp_time_s=0.0), follower, None,
                              cell.sync_offset, distance_fn=closed_form_distance)
    lead = tool_state([0.8, 0.1, 1.0], pin.exp3(np.array([0.0, 1.2, 0.1])), [0.1, 0, 0],
                      np.array([0.0, 0.3, 0.0]))
    out = ctrl.step(ControllerInput(0.0, Q0, np.zeros(6), lead))
    ref = compose_offset(lead, cell.sync_offset)
    np.testing.assert_allclose(out.status.desired_position, ref.position)
    np.testing.assert_allclose(out.status.desired_rotation, ref.rotation)
