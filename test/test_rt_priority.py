"""Realtime scheduling of the control loop (`cell run --rt-priority`).

The priority is set by the node process itself before rclpy starts its DDS threads
(`cell.node_runtime._realtime_priority`); a subprocess shows what it got, so that the test
process keeps its own policy. Where the machine refuses SCHED_FIFO the node must say so
and go on at normal priority.
"""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from cell.node_runtime import RT_PRIORITY_ENV
from leader_follower_cell.runner import _node_env, RT_NODES, run

PROBE = ('import os; from cell.node_runtime import _realtime_priority; '
         '_realtime_priority("probe"); '
         'print(os.sched_getscheduler(0) == os.SCHED_FIFO, os.sched_getparam(0).sched_priority)')


def _probe(value: str) -> subprocess.CompletedProcess:
    env = {**os.environ, RT_PRIORITY_ENV: value}
    return subprocess.run([sys.executable, '-c', PROBE], env=env, capture_output=True,
                          text=True, timeout=60, check=True)


def test_the_node_gets_fifo_or_says_why_not():
    """SCHED_FIFO at the given priority, or one line naming the refusal."""
    res = _probe('7')
    fifo, prio = res.stdout.split()
    if fifo == 'True':
        assert prio == '7' and res.stderr == ''
    else:
        assert 'no realtime priority' in res.stderr and prio == '0'


@pytest.mark.parametrize('value', ['0', '100', 'high'])
def test_a_bad_priority_is_ignored_with_a_message(value):
    """Out of 1-99 or not a number: normal priority, and the node says it ignored it."""
    res = _probe(value)
    assert res.stdout.split()[0] == 'False'
    assert f'ignoring {RT_PRIORITY_ENV}' in res.stderr


def test_only_the_control_loop_in_realtime_mode_gets_the_priority():
    """Plant and controller in realtime mode; never the others, never in lockstep."""
    env = {'A': '1'}
    for name in ('plant_sim', 'follower_controller', 'leader_teleop', 'obstacle_camera',
                 'cell_record'):
        got = _node_env(env, name, 'realtime', 50)
        assert (got.get(RT_PRIORITY_ENV) == '50') == (name in RT_NODES)
        assert RT_PRIORITY_ENV not in _node_env(env, name, 'lockstep', 50)
        assert RT_PRIORITY_ENV not in _node_env(env, name, 'realtime', 0)
    assert env == {'A': '1'}


def test_run_refuses_a_bad_priority():
    """`cell run` checks the value before starting anything."""
    with pytest.raises(ValueError, match='rt_priority'):
        run('free_space', mode='realtime', duration_s=0.1, rt_priority=120)
