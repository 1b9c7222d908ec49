"""Operator paths, twist teleop and the soft leader arm (leader_sim/core).

Paths: the analytic twist and acceleration equal central finite differences of the pose
(angular ones through log(R(t+h) R(t-h)ᵀ)). Leader: lags its path but tracks it with a
bounded error, converges when the path holds, and its published tool ToolState is the
finite difference of its own forward kinematics; its step (one C++ call) equals the numpy
oracle of test/leader_reference.py within rounding, tick by tick from the same state (on
every path and scenario, both integrators, with and without friction compensation,
saturating), and raises errors naming the input. Teleop: integration, clamps, timeout.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

import dynamics_reference as dr
import leader_reference as lr
from cell.core.cell_config import load_cell_config
from cell.core.dynamics import DynamicsError
from cell.core.robot import load_robot
from cell.core.scenario import list_scenarios, load_scenario
from cell.core.transforms import pose, rot_y
from leader_follower_cell.assembly import leader_config_for
from leader_sim.core.config import LeaderConfig, TeleopConfig
from leader_sim.core.errors import LeaderConfigError, LeaderSimError, PathError
from cell.core.tool_kinematics import ToolKinematics
from leader_sim.core.leader import LeaderArm
from leader_sim.core.paths import paths_from_config, TwistTeleop

ROOT = Path(__file__).resolve().parents[1]
WOBBLE = [{'axis': [1, 0, 0], 'amplitude_rad': 0.3, 'period_s': 3.0},
          {'axis': [0, 1, 1], 'amplitude_rad': 0.2, 'period_s': 5.0, 'phase_rad': 0.4}]
SPECS = [
    {'type': 'hold', 'xyz_m': [1.0, 0.1, 1.2]},
    {'type': 'figure_eight', 'wobble': WOBBLE},
    {'type': 'figure_eight', 'axes': [[1, 0, 0], [0, 1, 0]], 'period_s': 5.0, 'ramp_s': 0.0},
    {'type': 'line', 'start_xyz_m': [1.1, 0, 1.1], 'end_xyz_m': [1.2, 0.3, 0.6],
     'travel_s': 3.0},
    {'type': 'line', 'start_xyz_m': [1.1, 0, 1.1], 'end_xyz_m': [1.2, 0.3, 0.6],
     'mode': 'back_and_forth', 'wobble': WOBBLE[:1]},
    {'type': 'corner', 'corner_xyz_m': [1.4, 0.4, 1.1], 'free_axis': [0, 0, 1]},
    {'type': 'smooth_random', 'seed': 7},
    {'type': 'sweep', 'radial_amplitude_m': 0.15, 'wobble': WOBBLE[1:]},
]
TIMES = [0.31, 0.77, 1.3, 2.5, 5.13]  # not at the C² ramp end t = 1 (τ''' jumps)


@pytest.fixture(scope='module')
def cell():
    return load_cell_config()


def _ids(spec):
    return spec['type'] + ('+wobble' if 'wobble' in spec else '')


@pytest.mark.parametrize('spec', SPECS, ids=_ids)
def test_path_derivatives_equal_finite_differences(spec):
    path = paths_from_config(spec)
    h = 1e-4
    for t in TIMES:
        s, sp, sm = path.state(t), path.state(t + h), path.state(t - h)
        v_fd = (sp.position - sm.position) / (2 * h)
        w_fd = pin.log3(sp.rotation @ sm.rotation.T) / (2 * h)
        a_fd = (sp.linear_velocity - sm.linear_velocity) / (2 * h)
        al_fd = (sp.angular_velocity - sm.angular_velocity) / (2 * h)
        assert np.allclose(s.linear_velocity, v_fd, atol=1e-6), t
        assert np.allclose(s.angular_velocity, w_fd, atol=1e-6), t
        assert np.allclose(s.linear_acceleration, a_fd, atol=1e-5), t
        assert np.allclose(s.angular_acceleration, al_fd, atol=1e-5), t
        assert np.allclose(s.rotation.T @ s.rotation, np.eye(3), atol=1e-12)


@pytest.mark.parametrize('spec', SPECS, ids=_ids)
def test_paths_start_from_rest(spec):
    path = paths_from_config(spec)
    s0 = path.state(0.0)
    if spec.get('ramp_s', 1.0) > 0.0:
        for x in s0[2:]:
            assert np.allclose(x, 0.0, atol=1e-12)
    before = path.state(-1.0)
    assert np.allclose(before.position, s0.position)


def test_smooth_random_stays_in_its_box():
    spec = {'type': 'smooth_random', 'seed': 11, 'centre_xyz_m': [1.0, 0.0, 1.0],
            'half_extent_m': [0.2, 0.1, 0.3], 'rotation_amplitude_rad': 0.25,
            'components': 4}
    path = paths_from_config(spec)
    R0 = path.state(-1.0).rotation @ np.eye(3)
    P, ang = [], []
    for t in np.linspace(0.0, 300.0, 3001):
        s = path.state(float(t))
        P.append(s.position)
        ang.append(np.linalg.norm(pin.log3(R0.T @ s.rotation)))
    P = np.array(P)
    half = np.array(spec['half_extent_m'])
    # bounded by the amplitude sum (exact) and actually using most of it
    dev = np.abs(P - spec['centre_xyz_m']).max(axis=0)
    assert np.all(dev <= half + 1e-12)
    assert np.all(dev > 0.5 * half)
    rot0 = paths_from_config({**spec, 'rotation_amplitude_rad': 0.0}).state(0.0).rotation
    assert max(np.linalg.norm(pin.log3(rot0.T @ paths_from_config(spec).state(float(t))
                                       .rotation)) for t in range(0, 300, 7)) <= 3 * 0.25
    other = paths_from_config({**spec, 'seed': 12}).state(3.0).position
    assert not np.allclose(other, paths_from_config(spec).state(3.0).position)
    assert np.array_equal(paths_from_config(spec).state(3.0).position,
                          paths_from_config(spec).state(3.0).position)


def test_line_reaches_its_end_and_holds():
    spec = {'type': 'line', 'start_xyz_m': [1.0, 0.0, 1.0], 'end_xyz_m': [1.0, 0.0, -0.3],
            'travel_s': 2.0, 'ramp_s': 0.5}
    path = paths_from_config(spec)
    s = path.state(10.0)
    assert np.allclose(s.position, [1.0, 0.0, -0.3])
    assert np.allclose(s.linear_velocity, 0.0)


@pytest.mark.parametrize('spec, field', [
    ({'type': 'spiral'}, 'leader.path.type'),
    ({'type': 'figure_eight', 'period_s': -1.0}, 'leader.path.period_s'),
    ({'type': 'figure_eight', 'radius': 1.0}, 'leader.path.radius'),
    ({'type': 'line', 'start_xyz_m': [1, 0, 1]}, 'leader.path.end_xyz_m'),
    ({'type': 'line', 'end_xyz_m': [1, 0], 'start_xyz_m': [1, 0, 1]}, 'leader.path.end_xyz_m'),
    ({'type': 'line', 'end_xyz_m': [1, 0, 0], 'mode': 'twice'}, 'leader.path.mode'),
    ({'type': 'corner', 'corner_xyz_m': [1.1, 0.0, 1.1]}, 'leader.path.corner_xyz_m'),
    ({'type': 'smooth_random', 'components': 0}, 'leader.path.components'),
    ({'type': 'sweep', 'start_xyz_m': [0, 0, 1]}, 'leader.path.start_xyz_m'),
    ({'type': 'hold', 'wobble': [{'axis': [0, 0, 0], 'amplitude_rad': 0.1,
                                  'period_s': 1.0}]}, 'leader.path.wobble[0].axis'),
    ({'type': 'hold', 'rpy_rad': [0, 'x', 0]}, 'leader.path.rpy_rad'),
    ({'type': 'teleop', 'timeout_s': -1.0}, 'timeout_s'),
])
def test_path_config_errors_name_the_field(spec, field):
    with pytest.raises(PathError, match=field.replace('[', r'\[').replace(']', r'\]')):
        paths_from_config(spec)


# -- the leader arm -----------------------------------------------------------------------


def run_leader(cell, spec, T, config=None):
    robot = load_robot(cell.leader)
    arm = LeaderArm(robot, paths_from_config(spec), config)
    steps = [arm.step(k * arm.config.dt_s) for k in range(int(round(T / arm.config.dt_s)))]
    return robot, arm, steps


def test_leader_starts_at_the_path_pose(cell):
    robot = load_robot(cell.leader)
    path = paths_from_config({'type': 'figure_eight'})
    arm = LeaderArm(robot, path)
    T0 = path.pose(0.0)
    assert np.allclose(robot.frame_pose(arm.dynamics.q), T0, atol=1e-9)
    assert np.all(arm.dynamics.v == 0.0)
    assert robot.elbow_up(arm.dynamics.q)
    down = LeaderArm(load_robot(cell.leader), path, LeaderConfig(elbow='down'))
    assert not robot.elbow_up(down.dynamics.q)


def test_leader_lags_but_tracks(cell):
    """Soft PD, no feed-forward: a visible (> 5 mm) but bounded (< 6 cm) lag; the ideal
    computed-torque tracker (feed-forward 1) on the same path is 5x better."""
    spec = {'type': 'figure_eight'}
    _, arm, steps = run_leader(cell, spec, 6.0)
    err = np.array([s.position_error_m for s in steps])
    assert 0.005 < err.max() < 0.06
    assert arm.saturated_steps == 0
    # lag: the leader is *behind* the reference: its position now is closer to where the
    # reference was a little earlier than to where the reference is
    P = np.array([s.tool.position for s in steps])
    R = np.array([s.reference.position for s in steps])
    lags = [np.sqrt(np.mean(np.sum((P[1000 + d:] - R[1000:len(R) - d]) ** 2, axis=1)))
            for d in range(0, 400, 20)]
    assert int(np.argmin(lags)) > 0
    _, _, ideal = run_leader(cell, spec, 6.0, LeaderConfig(accel_feedforward=1.0))
    # (the ideal tracker is exact up to the damped inverse and the torque hold)
    assert max(s.position_error_m for s in ideal) < 0.2 * err.max()


def test_leader_converges_when_the_path_holds(cell):
    spec = {'type': 'line', 'start_xyz_m': [1.1, 0.0, 1.5], 'end_xyz_m': [1.0, 0.3, 1.2],
            'travel_s': 1.5, 'ramp_s': 0.3, 'wobble': []}
    _, _, steps = run_leader(cell, spec, 6.0)
    assert max(s.position_error_m for s in steps) > 0.005
    assert steps[-1].position_error_m < 1e-3
    assert steps[-1].rotation_error_rad < 1e-3


def test_leader_tool_state_matches_finite_differences_of_its_fk(cell):
    """Published twist J q̇ and acceleration J q̈ + J̇q̇ vs central differences of FK(q_k).

    The acceleration FD carries the O(dt) error of the torque's zero-order hold (measured
    4e-3 m/s², 2e-2 rad/s² at 1 ms, 4x less at 0.25 ms), so its tolerance is set from that;
    J̇q̇ is several times larger, so leaving it out fails the check (asserted).
    """
    spec = {'type': 'figure_eight', 'period_s': 5.0, 'wobble': WOBBLE}
    robot, arm, steps = run_leader(cell, spec, 1.0)
    dt = arm.config.dt_s
    fk = [robot.frame_pose(s.q) for s in steps]
    tol_a = np.array([1e-2] * 3 + [4e-2] * 3)
    missing_dJdq_detected = 0
    for k in range(200, len(steps) - 1, 37):
        s = steps[k]
        assert np.allclose(s.tool.position, fk[k][:3, 3], atol=1e-12)
        assert np.allclose(s.tool.rotation, fk[k][:3, :3], atol=1e-12)
        v_fd = (fk[k + 1][:3, 3] - fk[k - 1][:3, 3]) / (2 * dt)
        w_fd = pin.log3(fk[k + 1][:3, :3] @ fk[k - 1][:3, :3].T) / (2 * dt)
        assert np.allclose(s.tool.linear_velocity, v_fd, atol=1e-5)
        assert np.allclose(s.tool.angular_velocity, w_fd, atol=1e-5)
        tw_p = np.concatenate(steps[k + 1].tool[2:4])
        tw_m = np.concatenate(steps[k - 1].tool[2:4])
        acc_fd = (tw_p - tw_m) / (2 * dt)
        acc = np.concatenate((s.tool.linear_acceleration, s.tool.angular_acceleration))
        assert np.all(np.abs(acc - acc_fd) < tol_a), k
        kin = robot.kinematics(s.q, s.v)
        if np.any(np.abs(acc - kin.dJdq - acc_fd) > tol_a):
            missing_dJdq_detected += 1
    assert missing_dJdq_detected >= 10


def test_leader_kinematics_is_the_steps_tool_state_bit_for_bit(cell):
    """ToolKinematics.tool(q, q̇, q̈) of each step's (q, v, qdd) is the step's tool, bitwise.

    The controller derives the leader's tool state from leader/state (q, q̇, q̈) this way, so
    it must be the leader's own to the bit (the lockstep graph equals ``cell simulate``).
    Independently: Pinocchio's Python FK, frame Jacobian and classical acceleration, J q̈ +
    J̇q̇ (within rounding); and q̈ is the joint acceleration the step applied (a central
    difference of q̇ within the zero-order hold's O(dt)).
    """
    spec = {'type': 'figure_eight', 'period_s': 5.0, 'wobble': WOBBLE}
    robot, arm, steps = run_leader(cell, spec, 0.6)
    kin = ToolKinematics(load_robot(cell.leader))   # another model: its own Data
    for s in steps:
        got = kin.tool(s.q, s.v, s.qdd)
        for a, b, name in zip(got, s.tool, s.tool._fields):
            assert np.array_equal(a, b), (s.t_s, name)
    ref = load_robot(cell.leader)
    for k in range(50, len(steps) - 1, 41):
        s = steps[k]
        st = ref._reference_kinematics(s.q, s.v)
        acc = st.J @ s.qdd + st.dJdq
        got = kin.tool(s.q, s.v, s.qdd)
        assert np.allclose(got.position, st.position, atol=1e-13, rtol=0)
        assert np.allclose(got.rotation, st.rotation, atol=1e-13, rtol=0)
        assert np.allclose(np.concatenate(got[2:4]), st.J @ s.v, atol=1e-12, rtol=0)
        assert np.allclose(np.concatenate(got[4:6]), acc, atol=1e-10, rtol=0)
        qdd_fd = (steps[k + 1].v - steps[k - 1].v) / (2 * arm.config.dt_s)
        assert np.allclose(s.qdd, qdd_fd, atol=0.05 + 0.01 * np.abs(s.qdd).max()), k
    with pytest.raises(ValueError, match='qdd'):
        kin.tool(s.q, s.v, np.zeros(5))


def test_leader_tool_rate_is_a_decimation_of_the_publications():
    assert LeaderConfig().tool_every() == 20                      # 50 Hz at 1 kHz
    assert LeaderConfig(tool_rate_hz=1000.0).tool_every() == 1
    assert LeaderConfig(tool_rate_hz=0.0).tool_every() == 0       # off
    assert LeaderConfig(tool_rate_hz=50.0, publish_decimation=4).tool_every() == 5
    with pytest.raises(LeaderConfigError, match='tool_rate_hz'):
        LeaderConfig(tool_rate_hz=2000.0)
    with pytest.raises(LeaderConfigError, match='tool_rate_hz'):
        LeaderConfig(tool_rate_hz=-1.0)


def test_leader_effort_is_the_applied_torque(cell):
    robot, arm, steps = run_leader(cell, {'type': 'sweep'}, 0.2)
    s = steps[-1]
    assert np.all(np.abs(s.effort_nm) <= robot.limits.effort)
    assert s.t_s == pytest.approx(0.199)
    assert arm.t_s == pytest.approx(0.2)


# -- the C++ step against its numpy oracle (test/leader_reference.py) ----------------------

# High gains, a fifth of the effort: the motors saturate and U is clipped (from a start off
# the path); feed-forward and joint damping on, so every term of the law acts.
SATURATING = dict(kp_pos_per_s2=900.0, kd_pos_per_s=60.0, kp_rot_per_s2=900.0, kd_rot_per_s=60.0,
                  max_accel_mps2=30.0, max_angular_accel_radps2=60.0, effort_scale=0.2,
                  accel_feedforward=0.5, joint_damping_per_s=0.5)
COULOMB = (8.0, 8.0, 4.0, 1.0, 1.0, 0.2)
CONFIGS = {
    'rk4': {},
    'euler': {'integrator': 'semi_implicit_euler'},
    'rk4, uncompensated': {'friction_compensation': False},
    'rk4, saturating': SATURATING,
    'euler, saturating, uncompensated': {**SATURATING, 'integrator': 'semi_implicit_euler',
                                         'friction_compensation': False},
    'rk4, Coulomb, uncompensated': {'coulomb_nm': COULOMB, 'friction_compensation': False},
    'rk4, Coulomb, compensated, saturating': {**SATURATING, 'coulomb_nm': COULOMB},
}
START_OFFSET_RAD = np.array([0.3, -0.2, 0.25, 0.4, -0.3, 0.5])  # of the saturating runs
TICKS = 1000


def teleop_commands(k, path):
    """A varying world/tool twist command every 10th tick until 0.7 s, then none (timeout)."""
    if k % 10 or k > 700:
        return
    t = k * 1e-3
    lin = [0.2 * math.sin(2.0 * t), 0.15 * math.cos(1.3 * t), 0.1 * math.sin(3.0 * t)]
    ang = [0.3 * math.cos(t), 0.2 * math.sin(2.5 * t), 0.4 * math.sin(0.7 * t)]
    path.command(t, lin, ang, frame='tool' if k % 20 else 'world')


def make_leader(cell, spec, config, *, offset=None, teleop_start=None):
    """A LeaderArm on the path (or a teleop from teleop_start), its start moved by offset."""
    path = TwistTeleop(teleop_start) if teleop_start is not None else paths_from_config(spec)
    arm = LeaderArm(load_robot(cell.leader), path, config)
    if offset is not None:
        arm.dynamics.reset(arm.dynamics.q + offset)
    return arm


def _flat(xs):
    return np.concatenate([np.ravel(x) for x in xs])


def check_step(arm, s, what):
    """One LeaderStep `s` (and the state it left) against the oracle from s.q, s.v.

    The law's τ, saturated, against the applied torque; the integrator step under that
    torque against the state now; the tool rows and the error norms: each within the
    tolerances derived in leader_reference / dynamics_reference (rounding only).
    """
    p = dr.params_of(arm.dynamics)
    dt = arm.config.dt_s
    o = lr.leader_step(arm.robot, arm.config, p, s.reference, s.q, s.v, dt, s.effort_nm)
    st = dr.tolerances(arm.robot.model, p, s.q, s.v, dt, o.step)
    tol = lr.tolerances(o, st)
    law = np.clip(o.control.tau, -p.effort, p.effort)

    def near(got, want, t, name):
        err = np.abs(np.asarray(got) - want).max()
        assert err <= t, f'{what}, t={s.t_s}: {name} off by {err:.3e} > {t:.3e}'

    near(s.effort_nm, law, tol['tau'], 'tau')
    clear = np.abs(np.abs(o.control.tau) - p.effort) > tol['tau']  # not at the limit
    assert np.array_equal(s.saturated[clear], (np.abs(o.control.tau) > p.effort)[clear]), what
    near(arm.dynamics.q, o.step.q, st['q'], 'q after the step')
    near(arm.dynamics.v, o.step.v, st['v'], 'v after the step')
    near(s.tool.position, o.tool[0], tol['position'], 'tool position')
    near(s.tool.rotation, o.tool[1], tol['rotation'], 'tool rotation')
    near(_flat(s.tool[2:4]), _flat(o.tool[2:4]), tol['twist'], 'tool twist')
    near(_flat(s.tool[4:6]), _flat(o.tool[4:6]), tol['acceleration'], 'tool acceleration')
    near(s.position_error_m, np.linalg.norm(o.control.e_p), tol['position_error'], '|e_p|')
    near(s.rotation_error_rad, np.linalg.norm(o.control.e_o), tol['rotation_error'], '|e_o|')


def run_checked(arm, ticks=TICKS, *, every=None, teleop=False, what=''):
    """Step over `ticks` (every(k) before tick k), each step against the oracle."""
    steps = []
    for k in range(ticks):
        if every is not None:
            every(k)
        if teleop:
            teleop_commands(k, arm.path)
        s = arm.step(k * arm.config.dt_s)
        check_step(arm, s, what)
        steps.append(s)
    return steps


PATHS = {_ids(spec): spec for spec in SPECS}
PATHS['teleop'] = None
# every path with the default config, every config on the figure eight with wobble
CASES = ([(path, 'rk4') for path in PATHS]
         + [('figure_eight+wobble', config) for config in CONFIGS if config != 'rk4'])


@pytest.mark.parametrize('path_name, config_name', CASES)
def test_step_equals_the_numpy_oracle(cell, path_name, config_name):
    """Every tick of 1000 against leader_reference from the same state: τ, saturation, the
    next state, tool rows, errors (measured: ≤ 2 % of the derived tolerances)."""
    over = CONFIGS[config_name]
    saturating = over.get('effort_scale') == SATURATING['effort_scale']
    teleop_start = None
    if path_name == 'teleop':
        tool = pose(np.array([1.0, 0.0, 0.7]), rot_y(math.pi / 2))
        teleop_start = load_robot(cell.leader).base_pose @ tool
    arm = make_leader(cell, PATHS[path_name], LeaderConfig(**over),
                      offset=START_OFFSET_RAD if saturating else None,
                      teleop_start=teleop_start)
    steps = run_checked(arm, teleop=teleop_start is not None, what=f'{path_name}, {config_name}')
    assert arm.steps == TICKS and arm.t_s == pytest.approx(TICKS * arm.config.dt_s)
    assert arm.saturated_steps == sum(bool(s.saturated.any()) for s in steps)
    if saturating:
        assert arm.saturated_steps > 100
    steps[-1].q[:] = 99.0  # a caller scribbling on a result does not move the arm
    assert np.all(arm.dynamics.q != 99.0)


@pytest.mark.parametrize('name', list_scenarios())
def test_step_equals_the_numpy_oracle_on_the_scenarios(cell, name):
    """The scenarios' leader paths and configs (leader_follower_cell.assembly), 1000 ticks."""
    scenario = load_scenario(name)
    run_checked(make_leader(cell, scenario.leader['path'], leader_config_for(scenario)),
                what=name)


def test_closed_loop_equals_the_oracle_integrated_alone(cell):
    """The oracle run as a leader of its own over 3 s stays within 1e-12 rad of the C++ one
    (measured 3e-16): without saturation the soft PD damps rounding differences. (A
    saturating semi-implicit Euler loop amplifies them, 0.4 rad after 3 s: there only the
    per-step comparison above is meaningful.)"""
    arm = make_leader(cell, {'type': 'figure_eight', 'wobble': WOBBLE}, LeaderConfig())
    p = dr.params_of(arm.dynamics)
    q, v = arm.dynamics.q, arm.dynamics.v
    worst = 0.0
    for k in range(3000):
        s = arm.step(k * 1e-3)
        kin = lr.kinematics(arm.robot.model, arm.robot.ee_frame, q, v)
        step = dr.step(arm.robot.model, p, q, v, lr.control(arm.config, p, kin, s.reference,
                                                            v).tau, 1e-3)
        q, v = step.q, step.v
        worst = max(worst, np.abs(arm.dynamics.q - q).max())
    assert worst < 1e-12
    assert np.abs(q - s.q).max() > 1e-4  # it moved


def test_oracle_comparison_can_fail(cell):
    """A law with the damping of the inverse or the joint damping changed by 1 %, or the
    friction compensation left out, fails check_step (the tolerances can tell)."""
    arm = make_leader(cell, {'type': 'figure_eight', 'wobble': WOBBLE},
                      LeaderConfig(**SATURATING), offset=START_OFFSET_RAD)
    for k in range(50):
        s = arm.step(k * 1e-3)
    check_step(arm, s, 'the true law')
    good = arm.config
    for wrong in (dict(dls_damping=1.01 * good.dls_damping),
                  dict(joint_damping_per_s=1.01 * good.joint_damping_per_s),
                  dict(friction_compensation=False)):
        arm.config = LeaderConfig(**{**SATURATING, **wrong})
        with pytest.raises(AssertionError):
            check_step(arm, s, 'a wrong law')
    arm.config = good


def test_step_follows_a_payload_added_on_the_way(cell):
    """add_payload after 500 ticks: the C++ twin is rebuilt (the oracle, on robot.model,
    has the payload), and the payload changes the motion from then on."""
    arm = make_leader(cell, {'type': 'figure_eight'}, LeaderConfig())
    before = arm.dynamics.native_inputs(1e-3)[0]

    def payload(k):
        if k == 500:
            arm.robot.add_payload(5.0, np.array([0.0, 0.0, 0.1]))

    a = run_checked(arm, every=payload, what='payload')
    assert arm.dynamics.native_inputs(1e-3)[0] is not before
    b = run_checked(make_leader(cell, {'type': 'figure_eight'}, LeaderConfig()), what='none')
    qa, qb = (np.array([s.q for s in x]) for x in (a, b))
    assert np.array_equal(qa[:501], qb[:501])
    assert np.abs(qa[-1] - qb[-1]).max() > 1e-6


def _errors(arm, t, dt):
    """(exception type, message) of arm.step(t, dt), or None if it stepped."""
    try:
        arm.step(t, dt)
    except (LeaderSimError, DynamicsError) as exc:
        return type(exc), str(exc)
    return None


def test_step_errors_name_the_input_and_leave_the_state(cell):
    """Non-finite t, dt ≤ 0 or not finite, a non-finite torque, a diverging state: each
    raises its error, and neither the state nor the counters move."""
    arm = make_leader(cell, {'type': 'figure_eight'}, LeaderConfig())
    for k in range(10):
        arm.step(k * 1e-3)
    q, v = arm.dynamics.q, arm.dynamics.v
    cases = [(math.nan, 1e-3, LeaderSimError, 'finite t_s'),
             (math.inf, 1e-3, LeaderSimError, 'finite t_s'),
             (0.01, 0.0, LeaderSimError, 'dt_s > 0'), (0.01, -1e-3, LeaderSimError, 'dt_s > 0'),
             (0.01, math.nan, LeaderSimError, 'dt_s > 0'),
             (0.01, math.inf, DynamicsError, 'dt_s must be > 0')]
    for t, dt, kind, msg in cases:
        got = _errors(arm, t, dt)
        assert got is not None and got[0] is kind and msg in got[1], (t, dt, got)
    arm._gains[0] = math.nan  # a non-finite torque: a NaN gain
    got = _errors(arm, 0.01, 1e-3)
    assert got[0] is DynamicsError and got[1].startswith('tau must be 6 finite numbers, got')
    arm._gains[0] = arm.config.kp_pos_per_s2
    # a diverging state: a finite torque held over a step so long that the state overflows
    got = _errors(arm, 0.01, 1e200)
    assert got[0] is DynamicsError and 'integration diverged' in got[1]
    assert arm.steps == 10 and arm.t_s == pytest.approx(0.01)
    assert np.array_equal(arm.dynamics.q, q) and np.array_equal(arm.dynamics.v, v)


# -- teleop --------------------------------------------------------------------------------


def teleop(**kw):
    T0 = pose(np.array([1.0, 0.0, 1.0]), rot_y(math.pi / 2))
    return TwistTeleop(T0, TeleopConfig(**kw))


def test_teleop_integrates_a_world_twist_and_times_out():
    tel = teleop()
    cfg = tel.config
    dt = 0.001
    states = []
    for k in range(1, 2001):
        t = k * dt
        if t <= 1.0 and k % 10 == 0:
            tel.command(t, [0.1, 0.0, 0.0], [0.0, 0.0, 0.0])
        states.append(tel.state(t))
    ramp = 0.1 / cfg.max_linear_accel_mps2
    # at t = 1 s: the first command (stamp 0.01 s) acts from the interval [0.009, 0.01] on,
    # at 0.1 m/s, minus the acceleration ramp v^2 / (2 a)
    s1 = states[999]
    assert s1.position[0] - 1.0 == pytest.approx(0.1 * (1.0 - 0.009) - 0.5 * 0.1 * ramp,
                                                 abs=1e-9)
    assert s1.linear_velocity[0] == pytest.approx(0.1)
    # the last command (t = 1.0) times out at 1.1 s; then the tool decelerates to rest
    assert states[1099].linear_velocity[0] == pytest.approx(0.1)
    assert states[1099 + int(ramp / dt) + 2].linear_velocity[0] == pytest.approx(0.0)
    assert np.allclose(states[-1].linear_velocity, 0.0)
    assert np.allclose(states[-1].position, states[-200].position)
    assert tel.timeouts == 1 and tel.timed_out(2.0)
    # trapezoidal integration: central differences of the position = the velocity
    k = 500
    v_fd = (states[k + 1].position - states[k - 1].position) / (2 * dt)
    assert np.allclose(v_fd, states[k].linear_velocity, atol=1e-9)


def test_teleop_tool_frame_and_clamps():
    tel = teleop(max_angular_accel_radps2=1000.0, max_linear_accel_mps2=1000.0)
    tel.command(0.0, [0.0, 0.0, 0.0], [0.0, 0.0, 10.0], frame='tool')
    for k in range(1, 51):
        s = tel.state(k * 0.001)
        tel.command(k * 0.001, [0.0, 0.0, 0.0], [0.0, 0.0, 10.0], frame='tool')
    # clamped at 1 rad/s about the tool z axis, expressed in the world
    assert np.linalg.norm(s.angular_velocity) == pytest.approx(tel.config.max_angular_radps)
    assert np.allclose(s.angular_velocity, s.rotation[:, 2] * 1.0, atol=1e-9)
    tel.command(0.05, [10.0, 10.0, 0.0], [0.0, 0.0, 0.0], frame='world')
    s = tel.state(0.1)
    assert np.linalg.norm(s.linear_velocity) == pytest.approx(tel.config.max_linear_mps)


def test_teleop_workspace_clamp_and_bad_commands():
    tel = teleop(workspace_max_m=(1.05, 0.9, 1.8))
    for k in range(1, 1001):
        tel.command(k * 0.001, [0.3, 0.0, 0.0], [0.0, 0.0, 0.0])
        s = tel.state(k * 0.001)
    assert s.position[0] == pytest.approx(1.05)
    assert s.linear_velocity[0] == pytest.approx(0.0, abs=1e-3)
    with pytest.raises(PathError, match='cmd_twist'):
        tel.command(1.0, [math.nan, 0.0, 0.0], [0.0, 0.0, 0.0])
    with pytest.raises(PathError, match='frame'):
        tel.command(1.0, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], frame='base')
    assert tel.rejected == 2 and tel.commands == 1000


def test_leader_follows_teleop(cell):
    robot = load_robot(cell.leader)
    T0 = robot.base_pose @ pose(np.array([1.0, 0.0, 0.7]), rot_y(math.pi / 2))
    tel = TwistTeleop(T0)
    arm = LeaderArm(robot, tel)
    for k in range(1500):
        t = k * 0.001
        if k < 1000:
            tel.command(t, [0.0, 0.1, 0.0], [0.0, 0.0, 0.2])
        s = arm.step(t)
    # 0.1 m/s until the last command (0.999 s) times out; the start and stop ramps cancel
    assert s.reference.position[1] - T0[1, 3] == pytest.approx(
        0.1 * (0.999 + tel.config.timeout_s), abs=2e-3)
    assert s.position_error_m < 0.02


# -- config --------------------------------------------------------------------------------


def test_leader_config_file_and_errors():
    cfg = LeaderConfig.from_params_file(ROOT / 'config' / 'leader_sim.yaml')
    assert cfg == LeaderConfig()
    with pytest.raises(LeaderConfigError, match='kp_pos_per_s2'):
        LeaderConfig(kp_pos_per_s2=-1.0)
    with pytest.raises(LeaderConfigError, match='elbow'):
        LeaderConfig(elbow='left')
    with pytest.raises(LeaderConfigError, match='accel_feedforward'):
        LeaderConfig(accel_feedforward=2.0)
    with pytest.raises(LeaderConfigError, match='viscous_nm_s_per_rad'):
        LeaderConfig(viscous_nm_s_per_rad=(1.0, 2.0))
    with pytest.raises(LeaderConfigError, match='leader.kd'):
        LeaderConfig.from_dict({'kd': 3.0})
    with pytest.raises(LeaderConfigError, match='workspace_min_m'):
        TeleopConfig(workspace_min_m=(2.0, 0.0, 0.0))


def test_leader_config_with_scenario():
    cfg = LeaderConfig().with_scenario({'path': {'type': 'hold'}, 'initial': 'elbow_down',
                                        'config': {'kp_pos_per_s2': 30.0}})
    assert cfg.elbow == 'down' and cfg.kp_pos_per_s2 == 30.0
    with pytest.raises(LeaderConfigError, match='leader.config.kp'):
        LeaderConfig().with_scenario({'config': {'kp': 30.0}})
    with pytest.raises(LeaderConfigError, match='leader.config.kd_pos_per_s'):
        LeaderConfig().with_scenario({'config': {'kd_pos_per_s': -1.0}})
    with pytest.raises(LeaderConfigError, match='leader.pd'):
        LeaderConfig().with_scenario({'pd': {'kp': 30.0}})
    with pytest.raises(LeaderConfigError, match='leader.initial'):
        LeaderConfig().with_scenario({'initial': 'sideways'})
