"""Initial configurations from world tool poses (cell/core/initial_pose.py).

The check is forward kinematics: whatever the IK picks must put the ee frame at the pose
asked for, respect the limits and the elbow choice, and be the admissible one nearest the
preferred configuration.
"""

from __future__ import annotations

import math

from hypothesis import given, settings
from hypothesis import strategies as st
import numpy as np
import pytest

from cell.core.cell_config import load_cell_config
from cell.core.initial_pose import (
    configuration_from_spec, follower_start, initial_configuration, InitialPoseError,
    tool0_in_base)
from cell.core.robot import load_robot
from cell.core.transforms import pose, rot_y


@pytest.fixture(scope='module')
def cell():
    return load_cell_config()


@pytest.fixture(scope='module')
def leader(cell):
    return load_robot(cell.leader)


@pytest.fixture(scope='module')
def follower(cell):
    return load_robot(cell.follower)


def assert_reaches(robot, q, T):
    T_fk = robot.frame_pose(q)
    assert np.abs(T_fk[:3, 3] - T[:3, 3]).max() < 1e-9
    assert np.abs(T_fk[:3, :3] - T[:3, :3]).max() < 1e-9
    lo, hi = robot.limits.lower, robot.limits.upper
    assert np.all((q >= lo - 1e-12) & (q <= hi + 1e-12))


def front_pose(robot):
    """Tool pointing +x, 1.1 m in front of and 1.0 m above the base: both elbows reach."""
    return robot.base_pose @ pose(np.array([1.1, 0.0, 1.0]), rot_y(math.pi / 2))


def random_q(rng, robot):
    lo, hi = robot.limits.lower, robot.limits.upper
    q = rng.uniform(0.9 * lo, 0.9 * hi)
    q[4] = math.copysign(max(abs(q[4]), 0.2), q[4])  # away from the wrist singularity
    return q


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2 ** 31 - 1), st.sampled_from(['leader', 'follower']))
def test_recovers_the_configuration_it_was_built_from(cell, seed, which):
    """FK(q*) -> IK with q* preferred and its own elbow gives back q* (follower: camera)."""
    robot = load_robot(cell.leader if which == 'leader' else cell.follower)
    q_star = random_q(np.random.default_rng(seed), robot)
    T = robot.frame_pose(q_star)
    elbow = 'up' if robot.elbow_up(q_star) else 'down'
    res = initial_configuration(robot, T, elbow=elbow, preferred_q=q_star)
    assert_reaches(robot, res.q, T)
    assert res.distance_rad < 1e-6
    assert np.abs(res.q - q_star).max() < 1e-6


@pytest.mark.parametrize('elbow', ['up', 'down'])
def test_elbow_choice(leader, elbow):
    T = front_pose(leader)
    res = initial_configuration(leader, T, elbow=elbow)
    assert_reaches(leader, res.q, T)
    assert res.elbow_up == (elbow == 'up') == leader.elbow_up(res.q)
    assert res.candidates >= 1


def test_follower_pose_of_the_cell_offset(cell, follower):
    """The follower's camera at the synchronization offset of a leader tool pose."""
    T_leader = front_pose(load_robot(cell.leader))
    T = T_leader @ cell.sync_offset
    for elbow in ('up', 'down'):
        res = initial_configuration(follower, T, elbow=elbow)
        assert_reaches(follower, res.q, T)
    # the tool0 pose handed to the IK is the camera pose minus the fixed camera offset
    q = initial_configuration(follower, T).q
    T_t0 = np.linalg.inv(follower.base_pose) @ follower.frame_pose(q, 'tool0')
    assert np.allclose(tool0_in_base(follower, T), T_t0, atol=1e-9)


def test_nearest_to_preferred_uses_2pi_equivalents(leader):
    """A4/A6 turn ±350°: a preferred q6 near +2π picks the +2π twin of the solution."""
    q = np.array([0.1, -1.2, 1.5, 0.3, 0.8, -0.4])
    T = leader.frame_pose(q)
    pref = q.copy()
    pref[5] += 2 * math.pi
    res = initial_configuration(leader, T, elbow='any', preferred_q=pref)
    assert res.q[5] == pytest.approx(q[5] + 2 * math.pi, abs=1e-9)
    assert_reaches(leader, res.q, T)


def test_unreachable_pose_names_the_pose(leader):
    T = pose(np.array([3.0, 0.5, 1.0]), rot_y(math.pi / 2))
    with pytest.raises(InitialPoseError, match=r'leader start at xyz \[3\.0000, 0\.5000, '
                       r'1\.0000\] m.*unreachable.*out of reach') as info:
        initial_configuration(leader, T, name='leader start')
    assert np.allclose(info.value.pose, T)
    with pytest.raises(InitialPoseError, match='not a finite'):
        initial_configuration(leader, np.full((4, 4), math.nan))


def test_missing_elbow_is_reported(leader):
    """A pose only one elbow reaches within the limits: the other elbow is refused."""
    found = None
    rng = np.random.default_rng(5)
    for _ in range(400):
        T = leader.frame_pose(random_q(rng, leader))
        sols = leader.inverse_kinematics(np.linalg.inv(leader.base_pose) @ T)
        ups = {leader.elbow_up(q) for q, ok in zip(sols.solutions, sols.within_limits) if ok}
        if len(ups) == 1:
            found = (T, 'down' if ups == {True} else 'up')
            break
    assert found is not None
    T, missing = found
    with pytest.raises(InitialPoseError, match=f'no elbow-{missing} solution'):
        initial_configuration(leader, T, elbow=missing)


def test_spec(leader):
    T = front_pose(leader)
    assert configuration_from_spec(leader, 'elbow_down', T).elbow_up is False
    assert configuration_from_spec(leader, None, T).elbow_up is True
    q = configuration_from_spec(leader, {'q_deg': [0, -90, 90, 0, 10, 0]}, T).q
    assert np.allclose(q, np.radians([0, -90, 90, 0, 10, 0]))
    with pytest.raises(InitialPoseError, match=r'initial.q_deg\[1\]'):
        configuration_from_spec(leader, {'q_deg': [0, 60, 90, 0, 10, 0]}, T)
    with pytest.raises(ValueError, match='initial must be'):
        configuration_from_spec(leader, 'sideways', T)
    with pytest.raises(ValueError, match='6 finite'):
        configuration_from_spec(leader, {'q_rad': [0, 1]}, T)
    with pytest.raises(ValueError, match='elbow must be'):
        initial_configuration(leader, T, elbow='left')


def test_follower_start(cell, follower):
    T_leader = front_pose(load_robot(cell.leader))
    res = follower_start(follower, T_leader, cell.sync_offset, 'elbow_down')
    assert_reaches(follower, res.q, T_leader @ cell.sync_offset)
    assert not res.elbow_up
