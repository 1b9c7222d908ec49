"""Operator paths, twist teleop and the soft leader arm (leader_sim/core).

Paths: the analytic twist and acceleration equal central finite differences of the pose
(angular ones through log(R(t+h) R(t-h)ᵀ)). Leader: lags its path but tracks it with a
bounded error, converges when the path holds, and its published tool ToolState is the
finite difference of its own forward kinematics; its step in one C++ call equals the
separate calls it replaced bit for bit (on every path, integrator, with and without
friction compensation, saturating) and raises their errors. Teleop: integration, clamps,
timeout.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from blas_order import gemm3_matches, gemv6_matches
from cell.core.cell_config import load_cell_config
from cell.core.dynamics import DynamicsError
from cell.core.robot import load_robot
from cell.core.scenario import list_scenarios, load_scenario
from cell.core.transforms import pose, rot_y
from leader_follower_cell.assembly import leader_config_for
from leader_sim.core.config import LeaderConfig, TeleopConfig
from leader_sim.core.errors import LeaderConfigError, LeaderSimError, PathError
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


def test_leader_effort_is_the_applied_torque(cell):
    robot, arm, steps = run_leader(cell, {'type': 'sweep'}, 0.2)
    s = steps[-1]
    assert np.all(np.abs(s.effort_nm) <= robot.limits.effort)
    assert s.t_s == pytest.approx(0.199)
    assert arm.t_s == pytest.approx(0.2)


# -- the step in one C++ call vs the separate calls ----------------------------------------

# High gains, a fifth of the effort: the motors saturate and U is clipped (from a start off
# the path); feed-forward and joint damping on, so every term of the law acts.
SATURATING = dict(kp_pos_per_s2=900.0, kd_pos_per_s=60.0, kp_rot_per_s2=900.0, kd_rot_per_s=60.0,
                  max_accel_mps2=30.0, max_angular_accel_radps2=60.0, effort_scale=0.2,
                  accel_feedforward=0.5, joint_damping_per_s=0.5)
COULOMB = (8.0, 8.0, 4.0, 1.0, 1.0, 0.2)
FUSED_CONFIGS = {
    'rk4': {},
    'euler': {'integrator': 'semi_implicit_euler'},
    'rk4, uncompensated': {'friction_compensation': False},
    'rk4, saturating': SATURATING,
    'euler, saturating, uncompensated': {**SATURATING, 'integrator': 'semi_implicit_euler',
                                         'friction_compensation': False},
    'rk4, Coulomb, uncompensated': {'coulomb_nm': COULOMB, 'friction_compensation': False},
}
START_OFFSET_RAD = np.array([0.3, -0.2, 0.25, 0.4, -0.3, 0.5])  # of the saturating runs
TICKS = 1000
# numpy's products round here as the C++ step's emulations of them (test/blas_order.py):
# bitwise equality; on another CPU's OpenBLAS kernel, the closed loops within ROUNDING
BITWISE = gemm3_matches() and gemv6_matches()
ROUNDING = 1e-9


def teleop_commands(k, paths):
    """A varying world/tool twist command every 10th tick until 0.7 s, then none (timeout)."""
    if k % 10 or k > 700:
        return
    t = k * 1e-3
    lin = [0.2 * math.sin(2.0 * t), 0.15 * math.cos(1.3 * t), 0.1 * math.sin(3.0 * t)]
    ang = [0.3 * math.cos(t), 0.2 * math.sin(2.5 * t), 0.4 * math.sin(0.7 * t)]
    for path in paths:
        path.command(t, lin, ang, frame='tool' if k % 20 else 'world')


def fused_and_separate(cell, spec, config, *, offset=None, teleop_start=None):
    """Two leaders on the same path from the same start: one C++ call a step, and the
    separate calls (`_reference`); the fused one's robot.kinematics is never called."""
    def path():
        return TwistTeleop(teleop_start) if teleop_start is not None \
            else paths_from_config(spec)

    fused = LeaderArm(load_robot(cell.leader), path(), config)
    q0 = fused.dynamics.q + (0.0 if offset is None else offset)
    fused.dynamics.reset(q0)
    separate = LeaderArm(load_robot(cell.leader), path(), config, q0=q0, _reference=True)

    def forbidden(*_args):
        raise AssertionError('the fused step calls robot.kinematics')

    fused.robot.kinematics = forbidden
    return fused, separate


def run_both(fused, separate, ticks=TICKS, *, teleop=False, every=None):
    """Step both over `ticks` (calling every(k) before tick k); the LeaderSteps of each."""
    out = ([], [])
    for k in range(ticks):
        if every is not None:
            every(k)
        if teleop:
            teleop_commands(k, (fused.path, separate.path))
        out[0].append(fused.step(k * fused.config.dt_s))
        out[1].append(separate.step(k * separate.config.dt_s))
    return out


def stacked(steps):
    """Each LeaderStep field over the run as one array (the tool and reference as rows)."""
    cols = {f: np.array([getattr(s, f) for s in steps])
            for f in ('t_s', 'q', 'v', 'effort_nm', 'saturated', 'position_error_m',
                      'rotation_error_rad')}
    for name in ('tool', 'reference'):
        cols[name] = np.array([np.concatenate([np.ravel(x) for x in getattr(s, name)])
                               for s in steps])
    return cols


def assert_same_run(fused, separate, a, b, what, atol=None):
    """The two runs are bitwise equal (atol: per-field tolerances instead), counters and
    final states included."""
    got, want = stacked(a), stacked(b)
    if not BITWISE:
        atol = {f: max(ROUNDING, (atol or {}).get(f, 0.0)) for f in got if f != 'saturated'}
    for field in got:
        x, y = got[field], want[field]
        assert x.dtype == y.dtype, f'{what}: {field}'
        if atol is None or field not in atol:
            assert np.array_equal(x, y), \
                f'{what}: {field} max |diff| {np.abs(x.astype(float) - y).max():.3e}'
        else:
            assert np.allclose(x, y, rtol=0.0, atol=atol[field]), \
                f'{what}: {field} max |diff| {np.abs(x - y).max():.3e}'
    assert (fused.steps, fused.t_s) == (separate.steps, separate.t_s), what
    assert fused.saturated_steps == separate.saturated_steps or not BITWISE, what
    if atol is None:
        assert np.array_equal(fused.dynamics.q, separate.dynamics.q), what
        assert np.array_equal(fused.dynamics.v, separate.dynamics.v), what


PATHS = {_ids(spec): spec for spec in SPECS}
PATHS['teleop'] = None
# every path with the default config, every config on the figure eight with wobble
CASES = ([(path, 'rk4') for path in PATHS]
         + [('figure_eight+wobble', config) for config in FUSED_CONFIGS if config != 'rk4'])


@pytest.mark.parametrize('path_name, config_name', CASES)
def test_fused_step_equals_the_separate_calls(cell, path_name, config_name):
    """Bit for bit over 1000 ticks: q, q̇, τ, saturation, errors, tool rows, counters."""
    over = FUSED_CONFIGS[config_name]
    saturating = over.get('effort_scale') == SATURATING['effort_scale']
    teleop_start = None
    if path_name == 'teleop':
        tool = pose(np.array([1.0, 0.0, 0.7]), rot_y(math.pi / 2))
        teleop_start = load_robot(cell.leader).base_pose @ tool
    fused, separate = fused_and_separate(
        cell, PATHS[path_name], LeaderConfig(**over),
        offset=START_OFFSET_RAD if saturating else None, teleop_start=teleop_start)
    a, b = run_both(fused, separate, teleop=teleop_start is not None)
    assert_same_run(fused, separate, a, b, f'{path_name}, {config_name}')
    if saturating:
        assert fused.saturated_steps > 100
    a[-1].q[:] = 99.0  # a caller scribbling on a result does not move the arm
    assert np.all(fused.dynamics.q != 99.0)


@pytest.mark.parametrize('name', list_scenarios())
def test_fused_step_equals_the_separate_calls_on_the_scenarios(cell, name):
    """The scenarios' leader paths and configs (leader_follower_cell.assembly), 1000 ticks."""
    scenario = load_scenario(name)
    fused, separate = fused_and_separate(cell, scenario.leader['path'],
                                         leader_config_for(scenario))
    a, b = run_both(fused, separate)
    assert_same_run(fused, separate, a, b, name)


def test_fused_step_follows_a_payload_added_on_the_way(cell):
    """add_payload after 500 ticks: the fused step's C++ twin is rebuilt (still bitwise)."""
    fused, separate = fused_and_separate(cell, {'type': 'figure_eight'}, LeaderConfig())
    before = fused.dynamics.native_inputs(1e-3)[0]

    def payload(k):
        if k == 500:
            for arm in (fused, separate):
                arm.robot.add_payload(5.0, np.array([0.0, 0.0, 0.1]))

    a, b = run_both(fused, separate, every=payload)
    assert_same_run(fused, separate, a, b, 'payload')
    assert fused.dynamics.native_inputs(1e-3)[0] is not before
    # the payload changed the motion (from tick 500 on), so the check could tell
    _, c = run_both(*fused_and_separate(cell, {'type': 'figure_eight'}, LeaderConfig()))
    assert np.array_equal(stacked(a[:500])['q'], stacked(c[:500])['q'])
    assert not np.array_equal(stacked(a[501:])['q'], stacked(c[501:])['q'])


def test_fused_step_with_coulomb_compensation_differs_by_rounding_only(cell):
    """Coulomb friction compensated: the C++ step takes libm's tanh where
    RigidBodyDynamics.friction_torque takes numpy's (leader.py module docstring).

    They differ in the last bit of τ_c tanh(q̇/v_s) (τ_c ≤ 8 N m: ~1e-15 N m) for about a
    quarter of the states. From the same state, a step's τ and tool rows then agree to
    1e-12 (measured ≤ 6e-14 N m, ≤ 3e-14 in the tool rows, saturating, |τ| up to 370 N m);
    over a closed-loop run (soft default gains) the two runs stay within 1e-11 of each
    other (measured ≤ 4e-13 N m, ≤ 2e-15 rad). Both do differ, so neither check is vacuous.
    """
    saturating = LeaderConfig(coulomb_nm=COULOMB, **SATURATING)
    fused, separate = fused_and_separate(cell, {'type': 'figure_eight', 'wobble': WOBBLE},
                                         saturating, offset=START_OFFSET_RAD)

    def same_state(_k):
        separate.dynamics.reset(fused.dynamics.q, fused.dynamics.v)

    a, b = run_both(fused, separate, every=same_state)
    tol = 1e-12
    assert_same_run(fused, separate, a, b, 'Coulomb compensated, per step', atol={
        'effort_nm': tol, 'position_error_m': tol, 'rotation_error_rad': tol, 'tool': tol})
    assert not np.array_equal(stacked(a)['effort_nm'], stacked(b)['effort_nm'])
    assert fused.saturated_steps > 100
    fused, separate = fused_and_separate(cell, {'type': 'figure_eight', 'wobble': WOBBLE},
                                         LeaderConfig(coulomb_nm=COULOMB))
    a, b = run_both(fused, separate)
    tol = 1e-11
    assert_same_run(fused, separate, a, b, 'Coulomb compensated, closed loop', atol={
        'q': tol, 'v': tol, 'effort_nm': tol, 'position_error_m': tol,
        'rotation_error_rad': tol, 'tool': tol})
    assert not np.array_equal(stacked(a)['q'], stacked(b)['q'])


def _errors(arm, t, dt):
    """(exception type, message) of arm.step(t, dt), or None if it stepped."""
    try:
        arm.step(t, dt)
    except (LeaderSimError, DynamicsError) as exc:
        return type(exc), str(exc)
    return None


def test_fused_step_raises_the_errors_of_the_separate_calls(cell):
    """Non-finite t, dt ≤ 0 or not finite, a non-finite torque, a diverging state: the same
    exception and message from both, and neither the state nor the counters move."""
    fused, separate = fused_and_separate(cell, {'type': 'figure_eight'}, LeaderConfig())
    run_both(fused, separate, 10)
    cases = [(math.nan, 1e-3, LeaderSimError), (math.inf, 1e-3, LeaderSimError),
             (0.01, 0.0, LeaderSimError), (0.01, -1e-3, LeaderSimError),
             (0.01, math.nan, LeaderSimError), (0.01, math.inf, DynamicsError)]
    for t, dt, kind in cases:
        got = [_errors(arm, t, dt) for arm in (fused, separate)]
        assert got[0] is not None and got[0][0] is kind, (t, dt, got)
        assert got[0] == got[1], (t, dt)
    # a non-finite torque: a NaN gain
    for arm in (fused, separate):
        arm._gains[0] = math.nan
    got = [_errors(arm, 0.01, 1e-3) for arm in (fused, separate)]
    assert got[0][0] is DynamicsError and 'tau must be 6 finite numbers' in got[0][1]
    assert got[0] == got[1]
    for arm in (fused, separate):
        arm._gains[0] = arm.config.kp_pos_per_s2
    # a diverging state: a finite torque held over a step so long that the state overflows
    q, v = fused.dynamics.q, fused.dynamics.v
    got = [_errors(arm, 0.01, 1e200) for arm in (fused, separate)]
    assert got[0][0] is DynamicsError and 'integration diverged' in got[0][1]
    assert got[0] == got[1]
    assert fused.steps == separate.steps == 10
    assert np.array_equal(fused.dynamics.q, q) and np.array_equal(fused.dynamics.v, v)
    assert np.array_equal(separate.dynamics.q, q)
    assert fused.t_s == separate.t_s == pytest.approx(0.01)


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
