"""What launch/cell.launch.py starts: the nodes of ``cell run``, as plain data (no launch import).

``cell run`` (:mod:`leader_follower_cell.runner`) and ``ros2 launch leader_follower_cell
cell.launch.py`` start the same graph: the recorder ``cell_record`` and the nodes of
:data:`leader_follower_cell.run_plan.NODES`, each with its shipped params file (config/<file>.yaml,
:data:`leader_follower_cell.run_plan.CONFIG_FILES`), then every setting of the scenario resolved as
``cell simulate`` resolves it (:func:`leader_follower_cell.run_plan.node_parameters`, the runner's
own function), then the user's params file if one is given (it wins over both). No
``use_sim_time``: in lockstep the nodes read ``/clock`` themselves
(:func:`cell.lockstep.node_time_ns`); other ROS nodes watching the graph (RViz, ``ros2 bag``)
should set ``use_sim_time:=true``.

The runner's start step (wait until every node and the recorder have subscribed, then set the
plant's ``start`` parameter) is a node here, ``cell_launch_gate``
(:mod:`leader_follower_cell.launch_gate`), started last; the plant's first state waits up to
``start_timeout_s`` (:data:`START_TIMEOUT_S`) for its command. When the plant exits (after
``duration_s``) the launch shuts down the rest; read the bag with ``cell report BAG``.

Kept free of ``launch`` imports so the tests check the plan here (node set, executables,
declared parameters) on a machine without the launch package (PyPI has no launch wheel).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, NamedTuple

PACKAGE = 'leader_follower_cell'
START_TIMEOUT_S = 120.0  # the gate waits this long for the graph, the plant's first state too [s]
GATE = 'cell_launch_gate'  # the runner's start step as a node (leader_follower_cell.launch_gate)


class NodePlan(NamedTuple):
    """One node of the graph: executable (= node name), params files then dicts, env."""

    executable: str
    parameters: tuple[Any, ...]  # str paths and {name: value} dicts, lowest precedence first
    env: dict[str, str]


def plan(scenario: str, *, mode: str = 'lockstep', duration_s: float | None = None,
         record: str | Path | None = None, rate_hz: float | None = None,
         params_file: str | Path | None = None, rt_priority: int = 0,
         output: str | None = None) -> list[NodePlan]:
    """The nodes of a run (module docstring): the recorder first, as ``cell run``, the gate last.

    Args:
        scenario: scenario name or file.
        mode: 'lockstep' or 'realtime'.
        duration_s: run length [s] (default the scenario's).
        record: the bag directory (default ``bags/runs/<stamp>-run-<scenario>``).
        rate_hz: realtime tick rate [Hz] (as ``cell run --rate-hz``).
        params_file: a params file of the user's, given to every node after the others.
        rt_priority: SCHED_FIFO priority of plant and controller in realtime mode (0: off).
        output: 'effort' or 'position' (as ``cell run --output``; default the scenario's).

    Raises:
        ValueError, CellConfigError, ScenarioError: a bad scenario or setting (named).
    """
    from cell import procs
    from cell.core.cell_config import config_dir
    from cell.node_runtime import RT_PRIORITY_ENV
    from leader_follower_cell.run_plan import (CONFIG_FILES, node_parameters, NODES, RECORDER,
                                               recorder_parameters, RT_NODES)
    from leader_follower_cell.runner import default_record_dir

    if not 0 <= int(rt_priority) <= 99:
        raise ValueError(f'rt_priority must be 0 (off) or 1-99, got {rt_priority}')
    params = node_parameters(scenario, mode=mode, duration_s=duration_s, rate_hz=rate_hz,
                             output=output)
    out = Path(record) if record else default_record_dir(scenario)
    user = (str(Path(params_file).resolve()),) if params_file else ()
    # the cell's Fast DDS defaults, unless the caller names its own profiles file (as cell run)
    env = ({} if procs.FASTDDS_PROFILES_ENV in os.environ
           else {procs.FASTDDS_PROFILES_ENV: str(procs.fastdds_profiles())})
    nodes = [NodePlan(RECORDER, (str(config_dir() / 'cell_record.yaml'),
                                 recorder_parameters(out, mode), *user), env)]
    for name in NODES:
        p = dict(params[name])
        if name == 'plant_sim':
            p.update(start_timeout_s=START_TIMEOUT_S)
        node_env = dict(env)
        if rt_priority and mode == 'realtime' and name in RT_NODES:
            node_env[RT_PRIORITY_ENV] = str(int(rt_priority))
        nodes.append(NodePlan(name, (str(config_dir() / CONFIG_FILES[name]), p, *user),
                              node_env))
    nodes.append(NodePlan(GATE, ({'mode': mode, 'timeout_s': START_TIMEOUT_S,
                                  'output': params['follower_controller']['output']},), env))
    return nodes
