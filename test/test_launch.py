"""launch/cell.launch.py, tested without the launch package (PyPI has no launch wheel).

What can be checked honestly here:

- the file parses and uses only the standard launch / launch_ros API, builds one launch_ros
  ``Node`` per entry of :func:`leader_follower_cell.launch_plan.plan` from that entry's fields,
  reads every launch argument it declares, and calls ``plan`` with keywords ``plan`` takes;
- the plan is ``cell run``'s graph: the same nodes (recorder first), each a setup.py console
  entry point, with the shipped params file then the runner's own resolved parameters;
- every parameter the launch passes is declared by its node: each node is built in-process
  with the plan's parameters as launch_ros passes them (``--params-file`` files, a dict as a
  ``/**`` file) in a namespace, and reports each key as declared;
- the plan runs: its nodes started as processes the way launch_ros starts them, in a
  namespace, answer every tick of a short run, all of it in the bag (cell_launch_gate).
"""

from __future__ import annotations

import ast
import inspect
from pathlib import Path
import runpy

from cell.node_runtime import RT_PRIORITY_ENV
from leader_follower_cell.launch_plan import GATE, plan, START_TIMEOUT_S
from leader_follower_cell.run_plan import recorder_parameters
from leader_follower_cell.runner import CONFIG_FILES, node_parameters, NODES, RECORDER
import pytest
from ros_helpers import ros_env
import yaml

ROOT = Path(__file__).resolve().parents[1]
LAUNCH = ROOT / 'launch' / 'cell.launch.py'
STANDARD = {
    'launch': {'LaunchDescription'},
    'launch.actions': {'DeclareLaunchArgument', 'EmitEvent', 'OpaqueFunction',
                       'RegisterEventHandler'},
    'launch.event_handlers': {'OnProcessExit'},
    'launch.events': {'Shutdown'},
    'launch.substitutions': {'LaunchConfiguration'},
    'launch_ros.actions': {'Node'},
}


def _tree() -> ast.Module:
    return ast.parse(LAUNCH.read_text(), filename=str(LAUNCH))


def _calls(tree: ast.AST, name: str) -> list[ast.Call]:
    return [n for n in ast.walk(tree) if isinstance(n, ast.Call)
            and isinstance(n.func, ast.Name) and n.func.id == name]


def test_launch_file_builds_a_standard_node_per_plan_entry():
    tree = _tree()
    compile(tree, str(LAUNCH), 'exec')
    imports = {n.module: {a.name for a in n.names} for n in tree.body
               if isinstance(n, ast.ImportFrom) and n.module.startswith('launch')}
    assert imports == STANDARD
    assert any(isinstance(n, ast.FunctionDef) and n.name == 'generate_launch_description'
               for n in tree.body)
    (node,) = _calls(tree, 'Node')
    kw = {k.arg: ast.unparse(k.value) for k in node.keywords}
    assert kw['package'] == 'PACKAGE' and kw['executable'] == 'entry.executable'
    assert kw['name'] == 'entry.executable'  # node name = executable name (STYLE.md)
    assert kw['parameters'] == 'list(entry.parameters)' and kw['additional_env'] == 'entry.env'
    assert kw['namespace'] == "arg('namespace')"
    # the loop runs over plan()'s entries
    loops = [n for n in ast.walk(tree) if isinstance(n, ast.For)
             and ast.unparse(n.target) == 'entry']
    assert len(loops) == 1 and ast.unparse(loops[0].iter) == 'nodes'
    (call,) = _calls(tree, 'plan')
    assert {k.arg for k in call.keywords} <= set(inspect.signature(plan).parameters)
    # every declared argument is read, every read argument is declared
    args = next(n.value for n in tree.body if isinstance(n, ast.Assign)
                and ast.unparse(n.targets[0]) == 'ARGUMENTS')
    declared = {a[0] for a in ast.literal_eval(args)}
    read = {c.args[0].value for c in _calls(tree, 'arg')}
    assert declared == read
    # the shutdown follows the plant's exit, or the gate's failure
    handlers = [ast.unparse(h) for h in _calls(tree, 'OnProcessExit')]
    assert len(handlers) == 2
    assert "by_name['plant_sim']" in handlers[0] and 'by_name[GATE]' in handlers[1]
    assert 'event.returncode' in handlers[1]
    # the PACKAGE it names is the package
    from leader_follower_cell.launch_plan import PACKAGE
    assert PACKAGE == 'leader_follower_cell'


def test_plan_is_the_runners_graph(tmp_path):
    console = {s.split('=')[0].strip()
               for s in runpy.run_path(str(ROOT / 'setup.py'), run_name='x')['CONSOLE_SCRIPTS']}
    from cell.core.cell_config import config_dir

    entries = plan('room_ee', record=tmp_path / 'bag', duration_s=3.0)
    assert [e.executable for e in entries] == [RECORDER, *NODES, GATE]
    assert {e.executable for e in entries} <= console
    want = node_parameters('room_ee', mode='lockstep', duration_s=3.0)
    for e in entries:
        if e.executable == RECORDER:
            assert e.parameters[0] == str(config_dir() / 'cell_record.yaml')
            assert e.parameters[1]['output'] == str((tmp_path / 'bag').resolve())
            # as cell run starts it: log times on the recorded /clock in lockstep
            assert e.parameters[1] == recorder_parameters(tmp_path / 'bag', 'lockstep')
            assert e.parameters[1]['sim_clock'] is True
            continue
        if e.executable == GATE:   # the runner's start step, as a node
            assert e.parameters == ({'mode': 'lockstep', 'timeout_s': START_TIMEOUT_S,
                                     'output': 'effort'},)
            continue
        path, params = e.parameters
        assert path == str(config_dir() / CONFIG_FILES[e.executable])
        extra = {'start_timeout_s': START_TIMEOUT_S} if e.executable == 'plant_sim' else {}
        assert params == {**want[e.executable], **extra}
    # a user's params file comes last, for every node; realtime priorities as cell run sets them
    user = tmp_path / 'mine.yaml'
    entries = plan('room_ee', mode='realtime', rate_hz=250.0, params_file=user, rt_priority=50)
    assert all(e.parameters[-1] == str(user.resolve()) for e in entries if e.executable != GATE)
    (rec,) = [e for e in entries if e.executable == RECORDER]
    assert rec.parameters[1]['sim_clock'] is False   # realtime: the node clock
    prio = {e.executable for e in entries if e.env.get(RT_PRIORITY_ENV) == '50'}
    assert prio == {'plant_sim', 'follower_controller'}
    with pytest.raises(ValueError, match='rt_priority'):
        plan('room_ee', rt_priority=100)


def _node_classes():
    from cell.record_node import CellRecordNode
    from cell.state_publisher_node import StatePublisherNode
    from follower_controller.controller_node import FollowerControllerNode
    from leader_follower_cell.launch_gate import LaunchGateNode
    from leader_sim.teleop_node import LeaderTeleopNode
    from plant_sim.camera_node import ObstacleCameraNode
    from plant_sim.plant_node import PlantNode

    return {RECORDER: CellRecordNode, 'leader_teleop': LeaderTeleopNode,
            'obstacle_camera': ObstacleCameraNode, 'follower_controller': FollowerControllerNode,
            'plant_sim': PlantNode, 'cell_state_publisher': StatePublisherNode,
            GATE: LaunchGateNode}


def test_plan_in_position_output_sets_every_end(tmp_path):
    """``output:=position``: the controller outputs position, the plant takes it, the gate waits
    for the plant's position subscription (``cell run --output position`` alike)."""
    entries = {e.executable: e for e in plan('room_ee', record=tmp_path / 'bag',
                                             duration_s=1.0, output='position')}
    assert entries['follower_controller'].parameters[1]['output'] == 'position'
    assert entries['plant_sim'].parameters[1]['command_interface'] == 'position'
    assert entries[GATE].parameters[0]['output'] == 'position'
    with pytest.raises(ValueError, match='output'):
        plan('room_ee', record=tmp_path / 'bag2', output='velocity')


def test_every_parameter_the_launch_passes_is_declared_by_its_node(tmp_path):
    classes = _node_classes()
    entries = plan('room_ee', record=tmp_path / 'bag', duration_s=2.0)
    with ros_env() as ros:
        for e in entries:
            args = ['--ros-args', '-r', '__ns:=/cell1']
            keys: set[str] = set()
            for i, p in enumerate(e.parameters):
                if isinstance(p, dict):  # launch_ros writes a dict as a /** params file
                    f = tmp_path / f'{e.executable}_{i}.yaml'
                    f.write_text(yaml.safe_dump({'/**': {'ros__parameters': p}}))
                    p, section = str(f), p
                else:
                    section = yaml.safe_load(Path(p).read_text())['/**']['ros__parameters']
                keys |= set(section)
                args += ['--params-file', p]
            node = ros.adopt(classes[e.executable](context=ros.context, cli_args=args))
            try:
                assert node.get_name() == e.executable
                assert node.get_namespace() == '/cell1'
                undeclared = sorted(k for k in keys if not node.has_parameter(k))
                assert not undeclared, (e.executable, undeclared)
                if e.executable == 'follower_controller':  # the scenario's, not the default
                    assert node.config.avoidance == 'end_effector'
                if e.executable == GATE:  # it sees the six nodes built above in /cell1
                    assert node.mode == 'lockstep'
                    assert not [m for m in node.missing() if m.startswith('node ')]
            finally:
                if e.executable == RECORDER:
                    node.close_bag()


@pytest.mark.slow
def test_the_plan_runs_as_ros2_launch_would_run_it_in_a_namespace(tmp_path):
    """Each plan entry as its own process, started as launch_ros starts a Node.

    ``--ros-args -r __ns:=/cell1 --params-file ...`` each: the gate starts the plant once the
    graph is ready, every tick of the run is answered, and the bag holds every tick of the
    namespaced topics beside the absolute ``/clock``.
    """
    import json

    from leader_follower_cell.runner import MODULES

    modules = {**MODULES, GATE: 'leader_follower_cell.launch_gate'}
    from ros_helpers import ManagedProcess, python_module
    from rosbags.rosbag2 import Reader

    duration = 0.5
    out = tmp_path / 'bag'
    summary = tmp_path / 'plant_summary.json'
    entries = plan('free_space', record=out, duration_s=duration)
    entries = [e._replace(parameters=(*e.parameters, {'summary_path': str(summary)}))
               if e.executable == 'plant_sim' else e for e in entries]
    with ros_env() as ros:
        procs: dict[str, ManagedProcess] = {}
        try:
            for e in entries:   # (launch starts them at once; the recorder first, as cell run)
                args = ['--ros-args', '-r', '__ns:=/cell1']
                for i, p in enumerate(e.parameters):
                    if isinstance(p, dict):
                        f = tmp_path / f'{e.executable}_{i}.yaml'
                        f.write_text(yaml.safe_dump({'/**': {'ros__parameters': p}}))
                        p = str(f)
                    args += ['--params-file', p]
                procs[e.executable] = ManagedProcess(
                    python_module(modules[e.executable], *args), env={**ros.env, **e.env},
                    log_path=tmp_path / f'{e.executable}.log')
            plant = procs['plant_sim']
            code = plant.wait(600.0)
            assert code == 0, plant.output()[-3000:]
            assert procs[GATE].wait(60.0) == 0, procs[GATE].output()[-2000:]
            for name in NODES:
                if name != 'plant_sim':
                    assert procs[name].stop(grace_s=10.0) in (0, -2), procs[name].output()[-2000:]
            assert procs[RECORDER].stop(grace_s=20.0) in (0, -2), procs[RECORDER].output()[-2000:]
        finally:
            for p in procs.values():
                if p.returncode is None:
                    p.stop(grace_s=3.0)
    with Reader(out) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
    # (for a failure below: where each start gate opened, what the recorder saw)
    tails = [f'--- {n}\n' + (tmp_path / f'{n}.log').read_text()[-1500:]
             for n in ('follower_controller', GATE, RECORDER)]
    logs = '\n'.join(tails)
    # every tick was answered, none held or timed out, nothing rejected
    s = json.loads(summary.read_text())
    ticks = int(round(duration / 0.001))
    assert s['ticks'] == ticks and s['commands'] >= ticks, s  # (+1: the last state's answer)
    assert s['timeouts'] == s['rejected_commands'] == s['hold_steps'] == 0, s
    assert s['leader_missing'] == 0, s
    # and the bag holds every tick (the gate started the plant once the recorder had subscribed)
    assert counts.get('/clock', 0) >= ticks and '/cell1/clock' not in counts, counts  # absolute
    for topic in ('/cell1/follower/joint_states', '/cell1/follower/effort_command',
                  '/cell1/leader/joint_states', '/cell1/plant/clearance',
                  '/cell1/follower/controller/state'):
        assert counts.get(topic, 0) >= ticks, (topic, counts, logs)
    # the camera's frames (30 Hz, released 20 ms after capture; none of the ticks between)
    frames = int((duration - 0.02) * 30.0) + 1
    assert frames <= counts.get('/cell1/camera/obstacles', 0) <= frames + ticks // 50 + 1, \
        (counts, logs)
