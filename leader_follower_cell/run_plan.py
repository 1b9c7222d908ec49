"""What ``cell run`` starts: the nodes, their modules and config files, their parameters.

The plan of the processes of a run, resolved before any starts: the nodes and the recorder
(:data:`NODES`, :data:`RECORDER`), the module each runs (:data:`MODULES`), the
``config/*.yaml`` each reads first (:data:`CONFIG_FILES`), every node's parameters resolved
as ``cell simulate`` resolves the scenario (:func:`node_parameters`, written with
:func:`write_params_file`), the recorder's (:func:`recorder_parameters`), and the
environment of the realtime nodes (:data:`RT_NODES`).
The launch plan (:mod:`leader_follower_cell.launch_plan`) is built on the same functions.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from cell.node_params import MODES
from cell.node_runtime import RT_PRIORITY_ENV

NODES = ('leader_teleop', 'obstacle_camera', 'follower_controller', 'plant_sim',
         'cell_state_publisher')
RECORDER = 'cell_record'
MODULES = {
    'leader_teleop': 'leader_sim.teleop_node',
    'obstacle_camera': 'plant_sim.camera_node',
    'follower_controller': 'follower_controller.controller_node',
    'plant_sim': 'plant_sim.plant_node',
    'cell_state_publisher': 'cell.state_publisher_node',
    RECORDER: 'cell.record_node',
}
# The config/*.yaml each node reads (before the generated params file of the run).
CONFIG_FILES = {
    'leader_teleop': 'leader_sim.yaml',
    'obstacle_camera': 'obstacle_camera.yaml',
    'follower_controller': 'follower_controller.yaml',
    'plant_sim': 'plant_sim.yaml',
    'cell_state_publisher': 'state_publisher.yaml',
}

# the nodes that run SCHED_FIFO with --rt-priority: the control loop. The recorder stays at
# normal priority: at FIFO below the loop it lost more messages at 1 kHz (1025 vs 65 of
# ~64 k in 8 s, bench_realtime)
RT_NODES = ('plant_sim', 'follower_controller')


def recorder_parameters(out: Path, mode: str) -> dict[str, Any]:
    """The recorder's parameters in a run into bag directory ``out`` (runner and launch).

    Lockstep: ``sim_clock`` (log times on the sim time of the ``/clock`` it records, without
    rclpy's TimeSource: `cell.record_node`); realtime: the node clock.
    """
    if mode not in MODES:
        raise ValueError(f'mode must be one of {MODES}, got {mode!r}')
    return {'output': str(Path(out).resolve()), 'discovery_period_s': 0.1,
            'diagnostics_period_s': 0.5, 'sim_clock': mode == 'lockstep'}


def _node_env(env: dict[str, str], name: str, mode: str, rt_priority: int) -> dict[str, str]:
    """The environment of a node: with its SCHED_FIFO priority in realtime mode."""
    if not rt_priority or mode != 'realtime' or name not in RT_NODES:
        return env
    return {**env, RT_PRIORITY_ENV: str(int(rt_priority))}


def _plain(value: Any) -> Any:
    """A config value as params-file YAML (tuples -> lists, floats stay floats)."""
    if isinstance(value, tuple):
        return [_plain(v) for v in value]
    if isinstance(value, float):
        return float(value)
    return value


def _fields(cfg: Any) -> dict[str, Any]:
    import dataclasses

    return {f.name: _plain(getattr(cfg, f.name)) for f in dataclasses.fields(cfg)}


def node_parameters(scenario_name: str, *, mode: str, duration_s: float | None = None,
                    rate_hz: float | None = None, summary_path: Path | None = None,
                    output: str | None = None) -> dict[str, dict[str, Any]]:
    """Every node's parameters of a run: the configs ``cell simulate`` uses, resolved.

    Args:
        scenario_name: scenario name or file.
        mode: 'lockstep' or 'realtime'.
        duration_s: run length [s] (default the scenario's).
        rate_hz: realtime tick rate of plant, controller, leader and camera [Hz] (a divisor
            of the plant rate 1 / dt_s; default the plant rate).
        summary_path: where the plant writes its end-of-run summary (JSON).
        output: 'effort' or 'position': the controller's output and the plant's command
            interface (default the scenario's, which must agree).

    Returns:
        node name -> {parameter: value}.
    """
    import numpy as np

    from cell.core.scenario import load_scenario
    from leader_follower_cell.assembly import configs_for, run_output

    if mode not in MODES:
        raise ValueError(f'mode must be one of {MODES}, got {mode!r}')
    sc = load_scenario(scenario_name)
    cfg = configs_for(sc)
    lcfg, ccfg, pcfg, camcfg = cfg.leader, cfg.controller, cfg.plant, cfg.camera
    q_l0, q_f0 = cfg.leader_q0, cfg.follower_q0
    duration = sc.duration_s if duration_s is None else float(duration_s)
    lockstep = mode == 'lockstep'
    # The plant integrates at its dt_s (stability) and ticks every `substeps` steps; the
    # leader integrates at the plant's dt_s and publishes every `decimation` steps.
    dt = pcfg.dt_s
    substeps = 1
    if rate_hz is not None:
        substeps = int(round(1.0 / (float(rate_hz) * dt)))
        if substeps < 1 or abs(substeps * dt * float(rate_hz) - 1.0) > 1e-9:
            raise ValueError(f'rate_hz {rate_hz} must divide the plant rate {1.0 / dt:g} Hz')
        if lockstep and substeps != 1:
            raise ValueError('lockstep runs at the plant rate (it must equal cell simulate); '
                             '--rate-hz is for realtime runs')
    common = {'scenario': str(Path(sc.path).resolve()), 'mode': mode}
    # (no use_sim_time: the lockstep nodes read the clock themselves, see node_time_ns)
    sim = {'diagnostics_period_s': 0.25}
    plant = {**_fields(pcfg), **common, 'substeps': substeps, 'diagnostics_period_s': 0.25,
             'initial_q_rad': [float(x) for x in np.asarray(q_f0)],
             'duration_s': float(duration)}
    if summary_path is not None:
        plant['summary_path'] = str(summary_path)
    # lockstep: the leader publishes one tick ahead, the camera up to its next frame, but not
    # past the run's end
    ahead = {'lookahead_until_s': float(duration)} if lockstep else {}
    leader = {**_fields(lcfg), **common, **sim, **ahead, 'dt_s': float(dt),
              'publish_decimation': int(lcfg.publish_decimation) * substeps,
              'initial_q_rad': [float(x) for x in np.asarray(q_l0)]}
    camera = {**_fields(camcfg), **common, **sim, **ahead, 'dt_s': float(dt * substeps)}
    controller = {**_fields(ccfg), **common, **sim, 'publish_forward_command': True}
    try:
        controller['output'] = plant['command_interface'] = run_output(ccfg, pcfg, output)
    except ValueError as exc:
        raise ValueError(f'{sc.name}: {exc}') from exc
    # the viewer's tf: sim-time stamps in lockstep (tf_static at 0, diagnostics)
    state_publisher = {'use_sim_time': lockstep, 'diagnostics_period_s': 0.25}
    return {'plant_sim': plant, 'leader_teleop': leader, 'obstacle_camera': camera,
            'follower_controller': controller, 'cell_state_publisher': state_publisher}


def write_params_file(path: Path, node: str, params: dict[str, Any]) -> Path:
    """Write ``{node: {ros__parameters: params}}`` (same section key as config/*.yaml)."""
    import yaml

    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump({node: {'ros__parameters': params}}, sort_keys=False))
    return path
