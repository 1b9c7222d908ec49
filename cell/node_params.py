"""The parameters every node of the graph declares alike, each validated with its name.

- :func:`declare_scenario`, :func:`declare_mode`: the scenario (a name in config/scenarios or a
  YAML file) and ``lockstep`` | ``realtime``;
- :func:`declare_diagnostics_period`, :func:`declare_stamp_tolerance`: the diagnostics period
  and how far ahead of the node's clock a message may be stamped;
- :func:`declare_joint_names`: an arm's joint names with its prefix;
- :func:`lookahead_until_ns`: the run's end, past which no tick is published ahead.

A bad value raises :class:`NodeStartError` naming the parameter; :func:`cell.node_runtime.run_node`
prints it and exits with code 2.
"""

from __future__ import annotations

import math
from typing import Any

MODES = ('lockstep', 'realtime')


class NodeStartError(ValueError):
    """A node cannot start: a bad parameter or scenario (the message names it)."""


def declare_mode(node: Any) -> str:
    """Declare ``mode`` ('lockstep' | 'realtime') and return it.

    Raises:
        NodeStartError: another value.
    """
    mode = node.declare_parameter('mode', 'lockstep').value
    if mode not in MODES:
        raise NodeStartError(f'{node.get_name()}: bad parameter mode: must be one of '
                             f'{", ".join(MODES)}, got {mode!r}')
    return str(mode)


def declare_scenario(node: Any, default: str = 'free_space') -> Any:
    """Declare ``scenario`` (a name in config/scenarios or a YAML file) and load it.

    Raises:
        NodeStartError: no such scenario, or a malformed one (the message names it).
    """
    from cell.core.scenario import load_scenario

    name = node.declare_parameter('scenario', default).value
    try:
        return load_scenario(name)
    except ValueError as exc:
        raise NodeStartError(f'{node.get_name()}: bad parameter scenario: {exc}') from exc


def declare_diagnostics_period(node: Any) -> float:
    """Declare ``diagnostics_period_s`` (default 1.0; the runner uses 0.25) and return it.

    Raises:
        NodeStartError: not in (0, 60] s.
    """
    period = float(node.declare_parameter('diagnostics_period_s', 1.0).value)
    if not (math.isfinite(period) and 0.0 < period <= 60.0):
        raise NodeStartError(f'{node.get_name()}: bad parameter diagnostics_period_s: must be '
                             f'in (0, 60] s, got {period}')
    return period


STAMP_TOLERANCE_S = 0.1


def declare_stamp_tolerance(node: Any) -> int:
    """Declare ``stamp_tolerance_s`` (default 0.1 s) and return it in [ns].

    A message stamped more than this ahead of the node's clock (sim time: the newest tick the
    node knows; realtime: the node's ROS clock) is rejected, named and counted: it answers no
    tick the graph has reached (a stamp +1000 s once froze the plant and crashed the
    controller). 0.1 s is 100 ticks at 1 kHz: far beyond the one tick the leader and the
    camera publish ahead in lockstep and the clock offsets of one machine.

    Raises:
        NodeStartError: not in [0, 10] s.
    """
    tol = float(node.declare_parameter('stamp_tolerance_s', STAMP_TOLERANCE_S).value)
    if not (math.isfinite(tol) and 0.0 <= tol <= 10.0):
        raise NodeStartError(f'{node.get_name()}: bad parameter stamp_tolerance_s: must be '
                             f'in [0, 10] s, got {tol}')
    return int(round(tol * 1e9))


# The KR16's joints, as the URDF names them (a prefix per arm is a parameter)
JOINT_NAMES = ('joint_a1', 'joint_a2', 'joint_a3', 'joint_a4', 'joint_a5', 'joint_a6')
ARMS = ('leader', 'follower')


def declare_joint_names(node: Any, arm: str) -> tuple[str, ...]:
    """Declare ``<arm>_joint_prefix`` (default '') and return the arm's joint names.

    A JointState of that arm is matched by name: its joints are ``<prefix>joint_a1`` ...
    ``<prefix>joint_a6`` in any order, among any other joints (one
    ``joint_state_broadcaster`` for both arms publishes ``leader_joint_a1`` ...
    ``follower_joint_a6`` in one message: the extra joints are ignored); a message lacking
    one of the six is rejected. What the node publishes for that arm carries the same names.

    Raises:
        NodeStartError: ``arm`` unknown, or the prefix holds whitespace.
    """
    if arm not in ARMS:
        raise NodeStartError(f'{node.get_name()}: unknown arm {arm!r} (one of {ARMS})')
    name = f'{arm}_joint_prefix'
    prefix = str(node.declare_parameter(name, '').value)
    if any(c.isspace() for c in prefix):
        raise NodeStartError(f'{node.get_name()}: bad parameter {name}: must hold no '
                             f'whitespace, got {prefix!r}')
    return tuple(prefix + j for j in JOINT_NAMES)


def lookahead_until_ns(node: Any, value: Any) -> float:
    """``lookahead_until_s`` [s] as ns (inf allowed): no tick is published ahead past it.

    Raises:
        NodeStartError: not a positive number.
    """
    try:
        until = float(value)
    except (TypeError, ValueError):
        until = math.nan
    if not until > 0.0:
        raise NodeStartError(f'{node.get_name()}: bad parameter lookahead_until_s: must be a '
                             f'positive time [s] (or .inf), got {value!r}')
    return until * 1e9 + 0.5  # (a tick stamped exactly at the end is still published)
