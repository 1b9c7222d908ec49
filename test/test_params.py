"""Parameters as a ROS user meets them: shipped files, namespaces, precedence, run-time changes.

- every shipped config/<node>.yaml is keyed ``/**`` and holds only fields of its node's config
  (typed as rclpy types them), and none that a shipped scenario sets;
- real nodes in a namespace (``-r __ns:=/cell1``) given the shipped file read it, and the
  scenario still wins over it (room_ee: end_effector avoidance);
- a parameter change at run time through the parameter service is refused with the field and
  the rule (a bad value, or a setting read at start-up only), or handed to the node's ``live``
  callback (:func:`cell.params.declare_config`);
- the renamed unit-suffix parameters are still read under their old names, with a warning;
- ``/clock`` stays absolute in a namespace.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

from cell.core.params_file import read_params_file, RENAMED
from cell.core.robot_state import StatePublisherConfig
from cell.params import declare_config
from cell.record_node import CellRecordNode, RecordConfig
from cell.replay import ReplayConfig
from follower_controller.core.config import ControllerConfig
from leader_sim.core.config import LeaderConfig
from plant_sim.core.config import CameraConfig, PlantConfig
import pytest
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from ros_helpers import ros_env, spin_until
import yaml

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / 'config'
# node parameter file -> the config dataclass whose fields it holds
FILES: dict[str, type] = {
    'follower_controller.yaml': ControllerConfig,
    'plant_sim.yaml': PlantConfig,
    'obstacle_camera.yaml': CameraConfig,
    'leader_sim.yaml': LeaderConfig,
    'cell_record.yaml': RecordConfig,
    'leader_replay.yaml': ReplayConfig,
    'state_publisher.yaml': StatePublisherConfig,
}
# the scenario section that sets fields of the same config
SECTIONS = {'follower_controller.yaml': ('controller',), 'plant_sim.yaml': ('plant',),
            'obstacle_camera.yaml': ('camera',), 'leader_sim.yaml': ('leader.pd', 'leader.config')}
SCENARIOS = sorted([*(CONFIG / 'scenarios').glob('*.yaml'), *(ROOT / 'test' / 'scenarios').glob(
    '*.yaml')])


def _params(name: str) -> dict[str, Any]:
    doc = yaml.safe_load((CONFIG / name).read_text())
    assert list(doc) == ['/**'], f'{name}: keyed {list(doc)}, want only /**'
    return doc['/**']['ros__parameters']


def _section(doc: dict, path: str) -> dict:
    for part in path.split('.'):
        doc = doc.get(part) or {}
    return doc


def test_every_node_has_a_parameter_file():
    from leader_follower_cell.runner import CONFIG_FILES, NODES, RECORDER

    assert set(CONFIG_FILES) == set(NODES)
    assert {CONFIG_FILES[n] for n in NODES} | {f'{RECORDER}.yaml', 'leader_replay.yaml'} == \
        set(FILES)
    assert {p.name for p in CONFIG.glob('*.yaml')} == set(FILES) | {'cell.yaml'}


@pytest.mark.parametrize('name', sorted(FILES))
def test_shipped_file_holds_fields_of_its_node_typed_as_rclpy_types_them(name):
    cls = FILES[name]
    params = _params(name)
    defaults = {f.name: f.default for f in dataclasses.fields(cls)}
    assert params and set(params) <= set(defaults), sorted(set(params) - set(defaults))
    for key, value in params.items():
        default = defaults[key]
        if isinstance(default, tuple):
            assert isinstance(value, list), key
            continue
        # 200.0, not 200: rclpy refuses an integer for a double parameter
        assert type(value) is type(default), (key, value, default)
    # and the file reads back as the defaults (the file holds no other tuning than the code)
    if name in ('follower_controller.yaml',):
        assert ControllerConfig.from_params_file(CONFIG / name) == ControllerConfig()
    elif hasattr(cls, 'from_params_file'):
        assert cls.from_params_file(CONFIG / name) == cls()
    else:   # (a replay needs a bag: given on the command line, as the file says)
        base = {'bag': 'x.mcap'} if cls is ReplayConfig else {}
        assert cls(**{**base, **{k: tuple(v) if isinstance(v, list) else v
                                 for k, v in params.items()}}) == cls(**base)


@pytest.mark.parametrize('name', sorted(SECTIONS))
def test_shipped_file_leaves_every_key_a_scenario_sets_to_the_scenario(name):
    keys = set(_params(name))
    for path in SCENARIOS:
        doc = yaml.safe_load(path.read_text())
        for sec in SECTIONS[name]:
            clash = keys & set(_section(doc, sec))
            assert not clash, f'{path.name} sets {sorted(clash)} in {sec}: {name} would win'


def test_read_params_file_sections_and_old_names(tmp_path):
    p = tmp_path / 'p.yaml'
    p.write_text('/**:\n  ros__parameters:\n    dt_s: 0.002\n    use_sim_time: true\n'
                 '/**/leader_teleop:\n  ros__parameters:\n    kp_pos_1_s2: 25.0\n')
    with pytest.warns(DeprecationWarning, match='kp_pos_1_s2 is deprecated, use kp_pos_per_s2'):
        got = read_params_file(p, 'leader_teleop', {f.name for f in
                                                    dataclasses.fields(LeaderConfig)})
    assert got == {'dt_s': 0.002, 'kp_pos_per_s2': 25.0}
    assert LeaderConfig.from_dict(got).kp_pos_per_s2 == 25.0
    # every new name is a field of the leader's or the plant's config, no old name is
    fields = {f.name for c in (LeaderConfig, PlantConfig) for f in dataclasses.fields(c)}
    assert set(RENAMED.values()) <= fields and not set(RENAMED) & fields


# -- real nodes --------------------------------------------------------------------------------


def _ns_args(*files: Path, **params: Any) -> list[str]:
    args = ['--ros-args', '-r', '__ns:=/cell1']
    for f in files:
        args += ['--params-file', str(f)]
    for k, v in params.items():
        args += ['-p', f'{k}:={v}']
    return args


def _client(ros, executor, node_name: str) -> AsyncParameterClient:
    """A parameter client of ``node_name`` (what ``ros2 param set`` uses), services ready."""
    client_node = ros.node('param_setter')
    client = AsyncParameterClient(client_node, node_name)
    executor.add_node(client_node)
    assert spin_until(executor, lambda: client.services_are_ready(), 30.0)
    return client


def _set(executor, client: AsyncParameterClient, params: list[Parameter]) -> list[Any]:
    """Set parameters through the parameter service; the SetParametersResult of each."""
    fut = client.set_parameters(params)
    assert spin_until(executor, fut.done, 30.0)
    return list(fut.result().results)


def test_controller_in_a_namespace_reads_the_shipped_file_and_the_scenario_wins(tmp_path):
    from follower_controller.controller_node import FollowerControllerNode

    tuned = tmp_path / 'tuned.yaml'
    doc = yaml.safe_load((CONFIG / 'follower_controller.yaml').read_text())
    doc['/**']['ros__parameters']['kd_per_s'] = 41.0
    tuned.write_text(yaml.safe_dump(doc))
    with ros_env() as ros:
        node = ros.adopt(FollowerControllerNode(
            context=ros.context, cli_args=_ns_args(tuned, scenario='room_ee')))
        assert node.get_namespace() == '/cell1'
        assert node.config.kd_per_s == 41.0            # the file applies in the namespace
        assert node.config.avoidance == 'end_effector'  # and does not undo the scenario
        assert node.controller.config.avoidance == 'end_effector'
        # only the tool body's capsules see the camera's obstacles (end_effector)
        seen = node.controller._seen
        assert 0 < seen.sum() < len(seen)
        assert node.config.gamma_mode == 'off'          # room_ee's, over the default

        executor = SingleThreadedExecutor(context=ros.context)
        executor.add_node(node)
        client = _client(ros, executor, '/cell1/follower_controller')
        bad = _set(executor, client, [Parameter('kp_per_s2', value=-5.0)])
        assert not bad[0].successful and 'kp_per_s2' in bad[0].reason, bad[0].reason
        fixed = _set(executor, client, [Parameter('kp_per_s2', value=300.0)])
        assert not fixed[0].successful
        assert 'kp_per_s2 is read at start-up only' in fixed[0].reason, fixed[0].reason
        # nothing changed, neither the parameter nor the running controller
        assert node.get_parameter('kp_per_s2').value == 400.0
        assert node.controller.config.kp_per_s2 == 400.0
        # the one field the node applies at run time (it reads it per state, the core never)
        live = _set(executor, client, [Parameter('leader_timeout_s', value=0.08)])
        assert live[0].successful, live[0].reason
        assert node.config.leader_timeout_s == 0.08 and node.config.kp_per_s2 == 400.0
        bad = _set(executor, client, [Parameter('leader_timeout_s', value=-1.0)])
        assert not bad[0].successful and 'leader_timeout_s' in bad[0].reason
        assert node.config.leader_timeout_s == 0.08
        executor.shutdown()


def test_plant_and_leader_in_a_namespace_use_the_absolute_clock():
    from leader_sim.teleop_node import LeaderTeleopNode
    from plant_sim.plant_node import PlantNode

    from leader_follower_cell.runner import node_parameters

    q0 = node_parameters('free_space', mode='lockstep')['plant_sim']['initial_q_rad']
    with ros_env() as ros:
        plant = ros.adopt(PlantNode(context=ros.context, cli_args=_ns_args(
            CONFIG / 'plant_sim.yaml', scenario='free_space', initial_q_rad=q0)))
        leader = ros.adopt(LeaderTeleopNode(context=ros.context, cli_args=_ns_args(
            CONFIG / 'leader_sim.yaml', scenario='free_space')))
        assert plant.config == PlantConfig(initial_q_rad=plant.config.initial_q_rad)
        pubs = {n for n, _ in plant.get_publisher_names_and_types_by_node('plant_sim', '/cell1')}
        subs = {n for n, _ in leader.get_subscriber_names_and_types_by_node(
            'leader_teleop', '/cell1')}
        assert '/clock' in pubs and '/cell1/follower/joint_states' in pubs
        assert '/clock' in subs and '/cell1/clock' not in subs | pubs


def test_plant_without_initial_q_rad_names_it():
    """Where the follower starts comes from the composition (cell run, the launch plan): a plant
    started without it stops in one line naming the parameter, a bad PlantConfig field first."""
    from cell.node_params import NodeStartError
    from cell.params import ParameterError
    from plant_sim.plant_node import PlantNode

    with ros_env() as ros:
        with pytest.raises(NodeStartError, match='bad parameter initial_q_rad: required'):
            PlantNode(context=ros.context, cli_args=_ns_args(
                CONFIG / 'plant_sim.yaml', scenario='free_space'))
        with pytest.raises(ParameterError, match='dt_s'):
            PlantNode(context=ros.context, cli_args=_ns_args(
                CONFIG / 'plant_sim.yaml', scenario='free_space', dt_s=-0.001))


def test_recorder_in_a_namespace_reads_its_file_and_refuses_changes(tmp_path):
    with ros_env() as ros:
        out = tmp_path / 'bag'
        node = ros.adopt(CellRecordNode(context=ros.context, cli_args=_ns_args(
            CONFIG / 'cell_record.yaml', output=str(out))))
        try:
            assert node.config == RecordConfig(output=str(out))
            assert node.get_namespace() == '/cell1'
            executor = SingleThreadedExecutor(context=ros.context)
            executor.add_node(node)
            client = _client(ros, executor, '/cell1/cell_record')
            bad = _set(executor, client, [Parameter('compression', value='gzip')])
            assert not bad[0].successful and 'compression' in bad[0].reason, bad[0].reason
            fixed = _set(executor, client, [Parameter('qos_depth', value=10)])
            assert 'qos_depth is read at start-up only' in fixed[0].reason
            assert node.config.qos_depth == 1000
            executor.shutdown()
        finally:
            node.close_bag()


def test_declare_config_live_fields_are_applied_others_refused():
    applied: list[CameraConfig] = []
    with ros_env() as ros:
        node = ros.node('camera_like', parameter_overrides=[Parameter('latency_s', value=0.05)])
        cfg = declare_config(node, CameraConfig, overrides={'rate_hz': 15.0},
                             live=({'position_noise_m', 'dropout_prob'}, applied.append))
        assert cfg.latency_s == 0.05 and cfg.rate_hz == 15.0   # parameter > override > default
        assert not node.set_parameters([Parameter('dropout_prob', value=1.5)])[0].successful
        assert applied == []
        r = node.set_parameters([Parameter('dropout_prob', value=0.5)])
        assert r[0].successful, r[0].reason
        assert applied and applied[-1].dropout_prob == 0.5 and applied[-1].rate_hz == 15.0
        r = node.set_parameters([Parameter('seed', value=3)])
        assert not r[0].successful and 'seed is read at start-up only' in r[0].reason
        assert len(applied) == 1
        # parameters that are not the config's are left alone
        node.declare_parameter('other', 1.0)
        assert node.set_parameters([Parameter('other', value=2.0)])[0].successful


def test_declare_config_reads_a_renamed_parameter_under_its_old_name():
    with ros_env() as ros:
        node = ros.node('leader_like', parameter_overrides=[
            Parameter('kp_pos_1_s2', value=25.0)])
        cfg = declare_config(node, LeaderConfig)
        assert cfg.kp_pos_per_s2 == 25.0 and node.get_parameter('kp_pos_per_s2').value == 25.0
