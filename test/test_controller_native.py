"""The controller's model update in C++ (`Arm.task_model`) against the Python Pinocchio calls.

`FollowerController.step` starts with computeAllTerms, updateFramePlacement, the
LOCAL_WORLD_ALIGNED frame Jacobian and its time variation; they run in one call into
`cell/core/_pin_dynamics.cpp`, and the four calls from Python stay as the reference
(`FollowerController(..., _reference=True)`, `_reference_task_model`). Both run the same
Pinocchio code (the instantiations of libpinocchio_default), so the arrays and then the
torques and statuses of whole runs are compared bit for bit: closed loop through the
scenarios (the parts of `leader_follower_cell.assembly.assemble`, stepped as
`leader_follower_cell.simulate` does) and open loop along the scripted trajectory and room of
bench/bench_controller.py (stale references, leader dropouts, TTC fields, both distance backends).
"""

from __future__ import annotations

from pathlib import Path
import sys

import numpy as np
import pinocchio as pin
import pytest

from cell.conversions import obstacles_from_records, observation_record
from cell.core.cell_config import load_cell_config
from cell.core.robot import load_robot, RobotModel
from follower_controller.core.config import ControllerConfig
from follower_controller.core.controller import ControllerInput, FollowerController
from leader_follower_cell.assembly import assemble

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / 'bench'))
import bench_controller  # noqa: E402 (the benchmark's scripted run, from bench/)

LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
PAYLOAD_KG, PAYLOAD_COM_M = 16.0, np.array([0.258, 0.0, 0.0])
Q0 = bench_controller.Q0


@pytest.fixture(scope='module')
def cell():
    return load_cell_config()


def assert_same(got, want, what):
    got, want = np.asarray(got), np.asarray(want)
    assert got.dtype == want.dtype and got.shape == want.shape, what
    assert np.array_equal(got, want), f'{what}: max |diff| {np.abs(got - want).max():.3e}'


def assert_same_output(a, b, what):
    """Torques and every status field equal (but the wall time of the step)."""
    assert_same(a.tau, b.tau, f'{what}: tau')
    for field, x, y in zip(a.status._fields, a.status, b.status):
        if field != 'solve_time_s':
            assert_same(x, y, f'{what}: {field}')


def python_task_model(robot, data, q, v):
    """The four Pinocchio calls of the controller's step from Python (and data's arrays)."""
    model, ee = robot.model, robot.ee_id
    pin.computeAllTerms(model, data, q, v)
    T = pin.updateFramePlacement(model, data, ee).homogeneous
    J = pin.getFrameJacobian(model, data, ee, LWA)
    dJ = pin.getFrameJacobianTimeVariation(model, data, ee, LWA)
    return T, J, dJ, data.M.copy(), data.nle.copy(), data.J.copy()


# -- Arm.task_model --------------------------------------------------------------------------


@pytest.mark.parametrize('which', ['follower', 'follower + payload', 'leader, flange'])
def test_task_model_equals_the_python_calls(cell, which):
    """Random states: T, J, J̇, M (mirrored, as Python sees it), nle, data.J bit for bit."""
    if which == 'leader, flange':
        robot = RobotModel(cell.leader.urdf, base_pose=cell.leader.base_pose, ee_frame='flange')
    else:
        robot = load_robot(cell.follower)
        if which == 'follower + payload':
            robot.add_payload(PAYLOAD_KG, PAYLOAD_COM_M)
    arm = robot.native_arm()
    data = robot.model.createData()
    rng = np.random.default_rng(7)
    names = ('T', 'J', 'Jdot', 'M', 'nle', 'Jw')
    for _ in range(200):
        q = rng.uniform(robot.limits.lower, robot.limits.upper)
        v = rng.normal(0.0, 1.5, robot.nq)
        got = arm.task_model(q, v)
        assert len(got) == len(names)
        for name, x, y in zip(names, got, python_task_model(robot, data, q, v)):
            assert_same(x, y, name)
            assert x.flags.c_contiguous and x.flags.owndata, name
        assert np.array_equal(got[3], got[3].T), 'M symmetric'


def test_task_model_arrays_are_fresh(cell):
    """A kept result is not overwritten by the next call."""
    robot = load_robot(cell.follower)
    arm = robot.native_arm()
    first = arm.task_model(Q0, np.full(6, 0.3))
    kept = [x.copy() for x in first]
    second = arm.task_model(Q0 + 0.2, np.full(6, -0.4))
    for x, y, z in zip(first, kept, second):
        assert np.array_equal(x, y)
        assert not np.shares_memory(x, z)
    assert not np.array_equal(first[1], second[1])


def test_task_model_validates_its_arguments(cell):
    """Wrong sizes or types: ValueError naming the argument; convertible inputs converted."""
    arm = load_robot(cell.follower).native_arm()
    z = np.zeros(6)
    for q, v, msg in [(np.zeros(5), z, 'q must be 6 numbers'),
                      (z, np.zeros(7), 'v must be 6 numbers'),
                      ('q', z, 'q must be 6 numbers'),
                      (z, None, 'v must be 6 numbers'),
                      (np.zeros((2, 6)), z, 'q must be 6 numbers'),
                      (z, np.zeros((6, 1)), 'v must be 6 numbers')]:
        with pytest.raises(ValueError, match=msg):
            arm.task_model(q, v)
    q = np.array([0.1, -1.0, 1.2, 0.0, 0.5, 0.3])
    want = arm.task_model(q, np.ones(6))
    for qq, vv in [(q.tolist(), np.ones(6, dtype=int)),
                   (np.repeat(q, 2)[::2], np.ones(6, dtype=np.float32))]:
        for x, y in zip(arm.task_model(qq, vv), want):
            assert_same(x, y, 'task_model from converted inputs')


# -- the controller --------------------------------------------------------------------------


def test_reference_flag_selects_the_path(cell):
    fol, lea = load_robot(cell.follower), load_robot(cell.leader)
    assert FollowerController(ControllerConfig(), fol, lea, np.eye(4))._native is not None
    assert FollowerController(ControllerConfig(), fol, lea, np.eye(4),
                              _reference=True)._native is None


# (scenario, ticks, controller overrides): each has active contacts within its ticks but
# free_space, which runs the controller without avoidance
SCENARIOS = [('leader_proximity', 600, None), ('swinging_box', 600, None),
             ('spheres_full_body_elbow_up', 1600, None),
             ('free_space', 400, {'avoidance': 'off'})]


@pytest.mark.parametrize('name, ticks, overrides', SCENARIOS, ids=[s[0] for s in SCENARIOS])
def test_closed_loop_scenarios_equal_the_reference(name, ticks, overrides):
    """The scenario's controller and a reference twin, fed the same inputs tick by tick.

    The plant follows the native controller's torques; the camera frames go through the
    records the node decodes (as in `leader_follower_cell.simulate`).
    """
    parts = assemble(name, overrides=overrides)
    cell = parts.cell
    ctrl = parts.controller
    ref = FollowerController(parts.controller_config, load_robot(cell.follower),
                             load_robot(cell.leader), cell.sync_offset, _reference=True)
    assert ctrl._native is not None
    fields = parts.scenario.obstacle_fields()
    by_id = {o.id: o for o in parts.scenario.obstacles}
    dt = parts.plant_config.dt_s
    contacts = 0
    for k in range(ticks):
        t = k * dt
        st = parts.plant.state
        released = parts.camera.tick(t)
        obs = None if released is None else obstacles_from_records(
            [observation_record(by_id[o.id], o) for o in released])
        ls = parts.leader.step(t, dt)
        inp = ControllerInput(t, st.q, st.v, ls.tool, ls.q, ls.v, obs, fields)
        a, b = ctrl.step(inp), ref.step(inp)
        assert_same_output(a, b, f'{name} tick {k}')
        contacts += a.status.active_contacts > 0
        parts.plant.step(a.tau)
    if overrides is None:
        assert contacts > 0, 'the run should reach the obstacles'


def _scripted_input(k, T0, q_l0, dropouts):
    """Tick k of bench_controller's run, with a stale reference over ticks 300-400 (and with
    `dropouts` no leader state every 50th tick)."""
    inp = bench_controller.scripted_input(k, T0, q_l0)
    if 300 <= k < 400:
        inp = inp._replace(leader_tool=None)  # stale: hold, then ramp back in
    if dropouts and k % 50 == 7:
        inp = inp._replace(leader_q=None)
    return inp


_NEAR_LEADER = [0.548, -0.921, -1.836, -1.934, 1.253, 1.651]
OPEN_LOOP = {
    'free space': (dict(avoidance='off'), None),
    'full body, steepest_descent': (dict(avoidance='full_body'), None),
    'full body, coal, TTC default': (dict(avoidance='full_body', distance_backend='coal',
                                          field_default='ttc', leader_field='ttc'), None),
    'end effector, TTC leader, velocity gamma': (
        dict(avoidance='end_effector', leader_field='ttc', gamma_mode='velocity'), None),
    'full body, leader near, dropouts': (dict(avoidance='full_body', leader_field='ttc',
                                              self_rho0_m=0.45), _NEAR_LEADER),
    'end effector, leader near, dropouts': (dict(avoidance='end_effector', self_rho0_m=0.45),
                                            _NEAR_LEADER),
}


@pytest.mark.parametrize('case', OPEN_LOOP)
def test_scripted_run_equals_the_reference(cell, case):
    """bench_controller's room, moving spheres and leader: 600 ticks, bit for bit."""
    over, q_l0 = OPEN_LOOP[case]
    cfg = ControllerConfig(joint_limit_avoidance=True, **over)
    ctrls = [FollowerController(cfg, load_robot(cell.follower), load_robot(cell.leader),
                                np.eye(4), _reference=reference) for reference in (False, True)]
    T0 = load_robot(cell.follower).frame_pose(Q0)
    q_l0 = np.array(q_l0 if q_l0 is not None else [0.4, -1.2, 1.3, 0.0, 0.6, 0.0])
    contacts = holds = 0
    for k in range(600):
        inp = _scripted_input(k, T0, q_l0, dropouts=q_l0 is not None)
        a, b = (c.step(inp) for c in ctrls)
        assert_same_output(a, b, f'{case} tick {k}')
        contacts += a.status.active_contacts > 0
        holds += a.status.holding
        if k % 97 == 0:
            for (p, o), (pr, orf) in zip(*(c.closest_lines() for c in ctrls)):
                assert_same(p, pr, 'closest line, robot point')
                assert_same(o, orf, 'closest line, obstacle point')
    assert holds == 100
    assert contacts > 0 if cfg.avoidance != 'off' else contacts == 0


def test_payload_after_construction_rebuilds_the_twin(cell):
    """An add_payload after the controller is built reaches its C++ model update."""
    fol, fol_ref = load_robot(cell.follower), load_robot(cell.follower)
    cfg = ControllerConfig(avoidance='off')
    ctrl = FollowerController(cfg, fol, None, np.eye(4))
    ref = FollowerController(cfg, fol_ref, None, np.eye(4), _reference=True)
    T0 = fol.frame_pose(Q0)
    inp = _scripted_input(1, T0, np.zeros(6), dropouts=False)
    before = ctrl.step(inp)
    assert_same_output(before, ref.step(inp), 'before the payload')
    stale = ctrl._native.arm()
    for r in (fol, fol_ref):
        r.add_payload(PAYLOAD_KG, PAYLOAD_COM_M)
    inp = inp._replace(t_s=2e-3)
    after = ctrl.step(inp)
    assert ctrl._native.arm() is not stale
    assert_same_output(after, ref.step(inp), 'after the payload')
    assert np.abs(after.tau - before.tau).max() > 1.0, 'the payload should change the torques'
