"""The fault matrix: DESIGN.md section 6 and issue 16, each fault injected into a running graph.

Launch-free. The graph runs in this process (leader, camera, controller, plant and the
recorder on one ``EventsExecutor``, their own ``rclpy.Context`` on a reserved domain,
``ros_env``), or as ``cell run`` where the runner is what is tested; faults come from a
``rogue`` node publishing on the contract topics, or from killing, restarting or stopping
nodes. Every test asserts the safe behaviour, the counter in ``diagnostics`` (the messages
the nodes publish, not their attributes alone) and a bag readable to its last complete chunk
(``cell.bag.BagReader``, then ``cell report`` on it). Nothing here asserts on wall-clock time.

Faults (DESIGN.md section 6; issue 16 items in brackets) and their tests:

- odd stamps -- a leader backlog stamped +1000 s [1], a leader state +1e6 s [3], a command
  +1000 s [2] --, NaN / wrong-size / wrong-name commands and states, bad markers, and the
  report of that bag [5]: ``test_lockstep_rejects_bad_input_and_odd_stamps_and_runs_on``;
- realtime: a command +1000 s [2], a leader state +1e6 s [3], a stale leader reference, an
  unnormalised quaternion, a leader backlog [1], nodes restarted mid-run rejoin, a stale
  command at the plant (hold, then brake) and the runner's ``stop``:
  ``test_realtime_faults_hold_reject_rejoin_and_brake``;
- the controller or the camera killed in lockstep, the plant brakes to a stop [4, 8]:
  ``test_lockstep_node_killed_the_plant_brakes_to_a_stop``;
- the recorder killed (SIGKILL): the bag to its last chunk, its report, without
  ``metadata.yaml``, a truncated bag on replay [5]:
  ``test_recorder_killed_bag_reads_to_its_last_chunk``;
- ``leader_replay --loop`` into a realtime graph [8]: ``test_leader_replay_loop_drives_the_graph``;
- ``cell run``: the controller killed with SIGKILL in lockstep, ``ROS_DOMAIN_ID`` unset,
  paths with spaces [4, 8]: ``test_cell_run_brakes_when_the_controller_is_killed``;
- two runs on one domain, a non-writable ``--out`` [8]:
  ``test_cell_run_refuses_a_used_domain_and_an_unwritable_out``;
- CLI and config edges [6]: ``test_cli_and_config_edges_end_in_one_line``;
- an overspeed below the stop threshold: diagnostics WARN [6]:
  ``test_overspeed_raises_the_diagnostics_level``;
- an unreachable reference: ``test_unreachable_reference_stops_at_the_boundary``.

A test replaced ``test_graph.py::test_cell_run_stops_everything_when_a_node_dies`` (the runner
now brakes the arm before it ends the graph); the timing of ``test_replay.py`` went to
``bench/bench_replay.py`` [7].
"""

from __future__ import annotations

from collections import defaultdict
import os
from pathlib import Path
import re
import shutil
import signal
import sys
from typing import Any, Callable, Iterable

from cell import topics
from cell.bag import BagReader
from cell import cdr
from cell.conversions import joint_state_msg
from cell.core.cell_config import CellConfigError, load_cell_config
from cell.core.scenario import load_scenario, ScenarioError
from cell.node_runtime import EXIT_FAULT
from cell.qos import qos_for
from cell.record_node import CellRecordNode
from diagnostic_msgs.msg import DiagnosticArray
from follower_controller.controller_node import FollowerControllerNode
from leader_follower_cell import cli
from leader_follower_cell.report import extract, report
from leader_follower_cell.runner import node_parameters
from leader_sim.teleop_node import LeaderTeleopNode
import numpy as np
from plant_sim.camera_node import ObstacleCameraNode
from plant_sim.plant_node import PlantNode
import pytest
from rclpy.experimental import EventsExecutor
from rclpy.parameter import Parameter
from ros_helpers import (ManagedProcess, parameter_list, python_module, REPO, ros_env,
                         spin_nodes_until)
from rosbags.typesys import get_typestore, Stores
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory
from visualization_msgs.msg import Marker, MarkerArray

JOINTS = ('joint_a1', 'joint_a2', 'joint_a3', 'joint_a4', 'joint_a5', 'joint_a6')
SEC = 1_000_000_000
MS = 1_000_000
SCENARIO = '''\
name: {name}
description: fault matrix (test_faults.py) - a held leader pose, a floor and a static ball
duration_s: 2.0
leader:
  path: {{type: hold, xyz_m: {xyz}}}
follower:
  initial: {initial}
camera: {{rate_hz: 30.0, latency_s: 0.02, seed: 3}}
obstacles:
  - {{id: 1, name: floor, shape: {{type: halfspace}},
     motion: {{type: static, position_m: [1.6, 0.0, 0.0]}}}}
  - {{id: 2, name: ball, shape: {{type: sphere, radius_m: 0.1}},
     motion: {{type: static, position_m: [1.6, 0.9, 1.6]}}}}
'''
GRAPH = ('leader_teleop', 'obstacle_camera', 'follower_controller', 'plant_sim')
FACTORIES = {'leader_teleop': LeaderTeleopNode, 'obstacle_camera': ObstacleCameraNode,
             'follower_controller': FollowerControllerNode, 'plant_sim': PlantNode}
TYPES = {topics.FOLLOWER_JOINT_STATES: JointState, topics.FOLLOWER_EFFORT_COMMAND: JointState,
         topics.FOLLOWER_POSITION_COMMAND: JointState,
         topics.LEADER_JOINT_STATES: JointState, topics.LEADER_STATE: JointTrajectory,
         topics.CAMERA_OBSTACLES: MarkerArray}
STORE = get_typestore(Stores.ROS2_JAZZY)


def write_scenario(directory: Path, name: str = 'faults',
                   xyz: Iterable[float] = (1.05, 0.0, 1.35), initial: str = 'elbow_up') -> Path:
    """The fault scenario as a file named by its stem (``name`` must equal it)."""
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / f'{name}.yaml'
    path.write_text(SCENARIO.format(name=name, xyz=list(xyz), initial=initial))
    return path


class Graph:
    """The cell's nodes in this process, a recorder, a rogue publisher and a diagnostics log."""

    def __init__(self, ros: Any, tmp_path: Path, *, mode: str, duration_s: float,
                 nodes: Iterable[str] = GRAPH, rate_hz: float | None = None,
                 record: bool = True, scenario: Path | None = None,
                 overrides: dict[str, dict[str, Any]] | None = None) -> None:
        self.ros = ros
        self.tmp = tmp_path
        path = scenario or write_scenario(tmp_path)
        self.params = node_parameters(str(path), mode=mode, duration_s=duration_s,
                                      rate_hz=rate_hz)
        self.overrides = {'plant_sim': {'summary_path': str(tmp_path / 'plant.json')},
                          **(overrides or {})}
        self.ex = EventsExecutor(context=ros.context)
        self.nodes: dict[str, Any] = {}
        for name in nodes:
            self.add(name)
        self.bag = tmp_path / 'bag'
        self.recorder = None
        if record:
            self.recorder = ros.adopt(CellRecordNode(
                context=ros.context, parameter_overrides=parameter_list(
                    {'output': str(self.bag), 'discovery_period_s': 0.05,
                     'diagnostics_period_s': 0.25})))
            self.ex.add_node(self.recorder)
        self.rogue = ros.node('rogue')
        self.ex.add_node(self.rogue)
        self.pubs = {t: self.rogue.create_publisher(c, t, qos_for(t)) for t, c in TYPES.items()}
        self.diags: dict[str, list[tuple[int, dict[str, str], str]]] = defaultdict(list)
        self.rogue.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, self._on_diag,
                                       qos_for(topics.DIAGNOSTICS))

    # -- nodes --------------------------------------------------------------------------

    def add(self, name: str, **extra: Any) -> Any:
        """Create (or re-create: a restart) a node of the graph and spin it."""
        values = {**self.params[name], **self.overrides.get(name, {}), **extra}
        node = self.ros.adopt(FACTORIES[name](context=self.ros.context,
                                              parameter_overrides=parameter_list(values)))
        self.nodes[name] = node
        self.ex.add_node(node)
        return node

    def kill(self, name: str) -> None:
        """The node is gone at once (its process killed): no more callbacks, no goodbye."""
        node = self.nodes.pop(name)
        # its inputs go first, so that no event already queued for them reaches a node
        # whose publishers are gone (the EventsExecutor delivers what it queued)
        for sub in list(node.subscriptions):
            node.destroy_subscription(sub)
        for timer in list(node.timers):
            node.destroy_timer(timer)
        self.spin(lambda: False, 0.05)
        self.ex.remove_node(node)
        node.destroy_node()

    @property
    def plant(self) -> PlantNode:
        return self.nodes['plant_sim']

    @property
    def controller(self) -> FollowerControllerNode:
        return self.nodes['follower_controller']

    def spin(self, predicate: Callable[[], bool], timeout_s: float) -> bool:
        """Spin everything (polling the graph nodes) until ``predicate`` or the deadline."""
        return spin_nodes_until(self.ex, list(self.nodes.values()), predicate, timeout_s)

    def start(self, recorded: Iterable[str] = (topics.FOLLOWER_JOINT_STATES,
                                               topics.PLANT_CLEARANCE, topics.LEADER_STATE,
                                               topics.FOLLOWER_EFFORT_COMMAND,
                                               topics.CONTROLLER_STATE)) -> None:
        """Once the recorder reads the per-tick topics, start the plant (as the runner does)."""
        def recording() -> bool:
            subs = [self.rogue.get_subscriptions_info_by_topic('/' + t) for t in recorded]
            return all(any(s.node_name == 'cell_record' for s in ss) for ss in subs)
        assert self.spin(recording, 30.0), 'the recorder did not subscribe'
        self.plant.set_parameters([Parameter('start', value=True)])
        assert self.spin(lambda: self.plant.started, 30.0)

    def run_to_end(self, timeout_s: float = 120.0) -> int:
        """Spin until the plant exits; its exit code."""
        assert self.spin(lambda: self.plant.exit_code is not None, timeout_s)
        return self.plant.exit_code

    # -- faults and observations ----------------------------------------------------------

    def publish(self, topic: str, msg: Any) -> None:
        self.pubs[topic].publish(msg)

    def _on_diag(self, msg: DiagnosticArray) -> None:
        for st in msg.status:
            values = {kv.key: kv.value for kv in st.values}
            level = int(st.level[0]) if isinstance(st.level, bytes) else int(st.level)
            self.diags[st.name.split(':')[0].strip()].append((level, values, st.message))

    def diag(self, node: str) -> dict[str, str]:
        """The newest diagnostics values of ``node``."""
        return self.diags[node][-1][1] if self.diags[node] else {}

    def message(self, node: str) -> str:
        """The newest diagnostics message of ``node``."""
        return self.diags[node][-1][2] if self.diags[node] else ''

    def level(self, node: str) -> int:
        """The newest diagnostics level of ``node`` (-1: none yet)."""
        return self.diags[node][-1][0] if self.diags[node] else -1

    def wait_diag(self, node: str, key: str, check: Callable[[str], bool],
                  timeout_s: float = 10.0) -> bool:
        """Spin until the newest diagnostics of ``node`` has ``key`` passing ``check``."""
        return self.spin(lambda: key in self.diag(node) and check(self.diag(node)[key]),
                         timeout_s)

    def close_bag(self) -> Path:
        if self.recorder is not None:
            self.recorder.close_bag()
        return self.bag

    def close(self) -> None:
        self.ex.shutdown()


def read_back(bag: Path, *, truncated: bool = False) -> dict[str, list[Any]]:
    """Every message of the bag, decoded by rosbags: topic -> [(log_ns, msg)]."""
    out: dict[str, list[Any]] = defaultdict(list)
    with BagReader(bag) as reader:
        assert reader.truncated == truncated, reader.warnings
        for m in reader.messages():
            out[m.topic.lstrip('/')].append((m.log_time_ns, STORE.deserialize_cdr(
                m.data, m.type_name)))
        assert sum(len(v) for v in out.values()) == reader.message_count
    return out


def stamp_ns(msg: Any) -> int:
    return int(msg.header.stamp.sec) * SEC + int(msg.header.stamp.nanosec)


def plant_states(msgs: dict[str, list[Any]]) -> list[Any]:
    """The plant's joint states (6 finite positions: the rogue's are rejected), stamp order."""
    out = {stamp_ns(m): m for _, m in msgs[topics.FOLLOWER_JOINT_STATES]
           if len(m.position) == 6 and np.all(np.isfinite(m.position))}
    return [out[s] for s in sorted(out)]


def leader_set(t_ns: int, q: np.ndarray, *, bad_accel: bool = False) -> dict[str, Any]:
    """A well-formed leader state at ``t_ns`` (the rogue's): the plant's joint state and the
    controller's ``leader/state``, optionally with non-finite accelerations (its tool)."""
    z = np.zeros(6)
    qdd = np.full(6, np.nan) if bad_accel else z
    return {topics.LEADER_JOINT_STATES: joint_state_msg(t_ns, JOINTS, q, z),
            topics.LEADER_STATE: cdr.MotionCodec(JOINTS).encode(t_ns, q, z, qdd, z)}


def bad_markers() -> list[MarkerArray]:
    """A sphere of scale 0 and a marker of an unknown type (no camera tick tag)."""
    out = []
    for mtype, scale in ((Marker.SPHERE, 0.0), (97, 0.2)):
        m = Marker(ns='rogue', id=77, type=mtype, action=Marker.ADD)
        m.header.frame_id = 'world'
        m.pose.orientation.w = 1.0
        m.scale.x = m.scale.y = m.scale.z = scale
        out.append(MarkerArray(markers=[m]))
    return out


# -- in-process graphs -------------------------------------------------------------------------

def test_lockstep_rejects_bad_input_and_odd_stamps_and_runs_on(tmp_path: Path) -> None:
    """Issue 16 items 1, 2, 3, 5 and DESIGN.md 6 (NaN/wrong-size/wrong-name commands and
    states, bad markers), into a lockstep run at tick 300: 250 leader poses stamped +1000 s
    (the controller's self-pruning buffer raised KeyError), a leader state stamped +1e6 s with
    q = 0 (it made 8 false collisions), a valid command stamped +1000 s, NaN / 5-value /
    misnamed commands and states, two bad markers. Each is rejected and counted, in the
    diagnostics too; the run goes on unchanged (equal to ``cell simulate``, no hold, no
    collision), and ``cell report`` reads the bag, skipping what the nodes rejected."""
    from leader_follower_cell.simulate import simulate

    with ros_env() as ros:
        g = Graph(ros, tmp_path, mode='lockstep', duration_s=0.8)
        try:
            g.start()
            assert g.spin(lambda: g.plant.k >= 300, 120.0)
            q0 = np.zeros(6)
            for i in range(250):
                g.publish(topics.LEADER_STATE, leader_set(1000 * SEC + i * MS, q0)[
                    topics.LEADER_STATE])
            for msg_topic, msg in leader_set(1_000_000 * SEC, q0).items():  # plant, controller
                g.publish(msg_topic, msg)
            past = 5 * MS  # a tick long done: counted, never applied
            tau = np.zeros(6)
            for cmd in (joint_state_msg(past, JOINTS, q0, q0, [np.nan, *tau[1:]]),
                        joint_state_msg(past, JOINTS, q0, q0, tau[:5]),
                        joint_state_msg(past, [f'j{i}' for i in range(6)], q0, q0, tau),
                        joint_state_msg(1000 * SEC, JOINTS, q0, q0, tau)):
                g.publish(topics.FOLLOWER_EFFORT_COMMAND, cmd)
            for state in (joint_state_msg(past, JOINTS, [np.nan, *q0[1:]], q0, q0),
                          joint_state_msg(past, JOINTS, q0[:5], q0, q0)):
                g.publish(topics.FOLLOWER_JOINT_STATES, state)
            for arr in bad_markers():
                g.publish(topics.CAMERA_OBSTACLES, arr)
            assert g.run_to_end() == 0
            ctrl, plant = g.controller, g.plant
            assert g.wait_diag('follower_controller', 'rejected_camera', lambda v: v == '2')
            assert g.wait_diag('plant_sim', 'rejected_stamp', lambda v: v == '1')
            bag = g.close_bag()
        finally:
            g.close()
    n_ticks = 801
    assert plant.k == n_ticks - 1 and plant.timeouts == 0 and plant.plant.hold_steps == 0
    assert plant.rejected == {'nonfinite': 1, 'size': 1, 'names': 1, 'stamp': 1}
    assert plant.rejected_leader_stamps == 1
    assert ctrl.rejected_stamps == {'state': 0, 'leader': 251, 'camera': 0}
    assert ctrl.rejected_states == 2 and ctrl.rejected_camera == 2
    assert ctrl.controller_errors == 0 and ctrl.commands == n_ticks
    d, dp = g.diag('follower_controller'), g.diag('plant_sim')
    assert d['rejected_stamps_leader'] == '251' and d['rejected_states'] == '2'
    assert g.level('follower_controller') == 1                    # WARN: bad input seen
    assert dp['rejected_stamp'] == '1' and dp['rejected_names'] == '1'
    assert dp['rejected_leader_stamps'] == '1' and g.level('plant_sim') == 1
    msgs = read_back(bag)
    assert len(msgs[topics.LEADER_STATE]) >= n_ticks + 251         # nothing lost, rogue too
    ex = extract(bag)
    assert ex.skipped == {topics.FOLLOWER_EFFORT_COMMAND: 3, topics.FOLLOWER_JOINT_STATES: 2}
    m = report(bag, plots=False, quiet=True)
    assert m.collision_steps == 0 and m.min_clearance_m > 0.0      # no false collision
    q_graph = np.array([s.position for s in plant_states(msgs)])
    sim = simulate(write_scenario(tmp_path / 'again'), out=tmp_path / 'sim', duration_s=0.8,
                   report=False, quiet=True, jobs=1)
    q_sim = np.array([s.position for s in plant_states(read_back(sim.bag))])
    assert q_graph.shape == q_sim.shape == (n_ticks, 6)
    assert np.abs(q_graph - q_sim).max() <= 1e-6                   # the run went on unchanged


def test_realtime_faults_hold_reject_rejoin_and_brake(tmp_path: Path) -> None:
    """A realtime graph at 250 Hz, one fault after the other: a valid command stamped +1000 s
    (it latched the plant: every later command ignored), a leader state stamped +1e6 s; the
    leader killed (stale reference: the controller holds), a rogue leader state with
    non-finite accelerations (its tool rejected) and a backlog of 2500 leader states (what a
    stopped and resumed process receives: only the newest is kept) meanwhile; the leader
    restarted (it rejoins: the hold ends), the camera restarted (frames again); then the
    controller killed: the plant holds, brakes, and on ``stop`` ends at rest -- the bag's
    last states at zero speed."""
    with ros_env() as ros:
        g = Graph(ros, tmp_path, mode='realtime', duration_s=30.0, rate_hz=250.0)
        try:
            g.start()
            plant = g.plant
            assert g.spin(lambda: plant.k >= 100 and plant.commands > 50, 60.0)
            now = plant.get_clock().now().nanoseconds
            q0 = np.zeros(6)
            # (the realtime plant keeps only the newest command and leader state: a rogue
            # sample can be superseded before it is taken, so it comes a few times)
            for i in range(20):
                g.publish(topics.FOLLOWER_EFFORT_COMMAND, joint_state_msg(
                    now + 1000 * SEC + i, JOINTS, q0, q0, np.zeros(6)))
                for msg_topic, msg in leader_set(now + 1_000_000 * SEC + i, q0).items():
                    g.publish(msg_topic, msg)
                g.spin(lambda: False, 0.005)
            assert g.spin(lambda: plant.rejected['stamp'] >= 1
                          and plant.rejected_leader_stamps >= 1, 10.0)
            n_cmd = plant.commands
            assert g.spin(lambda: plant.commands > n_cmd + 50, 30.0)  # not latched
            assert plant.plant.state.mode == 'command'
            # the leader goes: stale reference, a bad quaternion, a backlog
            g.kill('leader_teleop')
            ctrl = g.controller
            now = plant.get_clock().now().nanoseconds
            q_last = ctrl._latest_leader[0].position.copy()   # where the leader stopped
            for msg_topic, msg in leader_set(now, q0, bad_accel=True).items():
                g.publish(msg_topic, msg)
            assert g.spin(lambda: ctrl.rejected_leader['tool'] >= 1, 10.0)
            # a backlog beyond the lockstep buffer (2000) of the stopped leader's states, in
            # bursts of 100: realtime keeps only the newest (each message is a whole leader
            # state), nothing pending
            for sent in range(0, 2500, 100):
                for i in range(sent, sent + 100):
                    g.publish(topics.LEADER_STATE, leader_set(
                        now - 10 * SEC + i * MS, q_last)[topics.LEADER_STATE])
                g.spin(lambda: False, 0.02)
            assert g.spin(lambda: getattr(ctrl._latest_leader[0], 'stamp_ns', 0)
                          > now - 10 * SEC + 2000 * MS, 20.0)
            assert len(ctrl._leader) == 0
            assert g.spin(lambda: ctrl.stale_leader_ticks > 20 and ctrl.holding_ticks > 20,
                          20.0)
            g.add('leader_teleop')
            mark = [ctrl.commands, ctrl.stale_leader_ticks]

            def rejoined() -> bool:  # 50 commands in a row on a fresh reference
                if ctrl.stale_leader_ticks != mark[1]:
                    mark[:] = [ctrl.commands, ctrl.stale_leader_ticks]
                return ctrl.commands - mark[0] >= 50
            assert g.spin(rejoined, 60.0)                               # the hold ended
            frames = ctrl.camera_frames
            g.kill('obstacle_camera')
            g.add('obstacle_camera')
            assert g.spin(lambda: ctrl.camera_frames > frames + 3, 30.0)  # rejoined
            assert g.wait_diag('follower_controller', 'rejected_leader_tool',
                               lambda v: int(v) >= 1)
            assert g.level('follower_controller') >= 1
            # the controller goes: hold, brake; the runner's stop: at rest, exit
            g.kill('follower_controller')
            assert g.spin(lambda: plant.plant.brake_steps > 0, 30.0)
            plant.set_parameters([Parameter('stop', value=True)])
            assert g.run_to_end() == 0
            assert g.wait_diag('plant_sim', 'at_rest', lambda v: v == 'True')
            bag = g.close_bag()
        finally:
            g.close()
    assert plant.stop_reason == 'stop requested' and plant.at_rest()
    assert plant.plant.hold_steps > 0
    assert g.level('plant_sim') == 2
    dp = g.diag('plant_sim')
    assert dp['rejected_stamp'] == str(plant.rejected['stamp'])
    assert dp['rejected_leader_stamps'] == str(plant.rejected_leader_stamps)
    assert ctrl.rejected_stamps['leader'] == 20 and ctrl.controller_errors == 0
    msgs = read_back(bag)
    states = plant_states(msgs)
    assert np.all(np.asarray(states[-1].velocity) == 0.0)           # the bag shows the stop
    assert np.any(np.abs([s.velocity for s in states]) > 0.0)
    report(bag, plots=False, quiet=True)


@pytest.mark.parametrize('victim', ['follower_controller', 'obstacle_camera'])
def test_lockstep_node_killed_the_plant_brakes_to_a_stop(tmp_path: Path, victim: str) -> None:
    """Issue 16 items 4 and 8: the controller (or the camera, whose tick the controller waits
    for) killed in a lockstep run: the plant's watchdog counts the missing commands, then
    brakes the arm to a stop without waiting any longer -- hold for brake_after_s, brakes --
    and exits 3 at rest; the bag holds the stop."""
    with ros_env() as ros:
        g = Graph(ros, tmp_path, mode='lockstep', duration_s=5.0, overrides={
            'plant_sim': {'summary_path': str(tmp_path / 'plant.json'),
                          'lockstep_timeout_s': 0.2, 'brake_after_s': 0.1}})
        try:
            g.start()
            assert g.spin(lambda: g.plant.k >= 300, 120.0)
            g.kill(victim)
            assert g.run_to_end() == EXIT_FAULT
            plant = g.plant
            assert g.wait_diag('plant_sim', 'at_rest', lambda v: v == 'True')
            bag = g.close_bag()
        finally:
            g.close()
    assert plant.timeouts == 3 and plant.stop_reason.startswith('FAULT persists')
    assert plant.at_rest() and plant.k < 5000
    d = g.diag('plant_sim')
    assert g.level('plant_sim') == 2 and d['timeouts'] == '3' and d['at_rest'] == 'True'
    states = plant_states(read_back(bag))
    assert stamp_ns(states[-1]) == plant.k * MS                   # every state recorded
    assert np.all(np.asarray(states[-1].velocity) == 0.0)
    report(bag, plots=False, quiet=True)


def test_recorder_killed_bag_reads_to_its_last_chunk(tmp_path: Path) -> None:
    """DESIGN.md 6 and issue 16 item 5: ``cell_record`` (its real entry point) SIGKILLed in a
    lockstep run: the graph runs on; the bag reads to its last flushed chunk through
    ``BagReader`` (rosbags alone refuses it), and ``cell report`` reads it -- also as a
    directory without ``metadata.yaml``; ``leader_replay`` refuses it as truncated, and with
    ``--allow-truncated`` replays its complete chunks."""
    bag = tmp_path / 'killed bag'
    with ros_env() as ros:
        g = Graph(ros, tmp_path, mode='lockstep', duration_s=1.2, record=False)
        rec = ManagedProcess(python_module(
            'cell.record_node', '--ros-args', '-p', f'output:={bag}', '-p',
            'flush_period_s:=0.2', '-p', 'discovery_period_s:=0.05', '-p',
            'diagnostics_period_s:=0.25'), env=ros.env, log_path=tmp_path / 'record.log')
        try:
            with rec:
                g.start()
                assert g.spin(lambda: g.plant.k >= 600, 120.0)
                assert g.wait_diag('cell_record', 'messages', lambda v: int(v) > 3000)
                rec.send(signal.SIGKILL)
                assert rec.wait(10.0) == -signal.SIGKILL
                assert g.run_to_end() == 0                          # the graph runs on
        finally:
            g.close()
    assert g.plant.timeouts == 0
    msgs = read_back(bag, truncated=True)
    states = plant_states(msgs)
    assert 0 < len(states) <= 1201 and stamp_ns(states[0]) == 0
    m = report(bag, plots=False, quiet=True)
    assert m is not None
    bare = tmp_path / 'no metadata'
    shutil.copytree(bag, bare, ignore=shutil.ignore_patterns('metadata.yaml', 'logs'))
    assert not (bare / 'metadata.yaml').exists()
    assert len(plant_states(read_back(bare, truncated=True))) == len(states)
    report(bare, plots=False, quiet=True)
    assert cli.main(['report', str(bare), '--no-plots']) == 0
    with ros_env() as ros:
        for extra, code, words in (([], 2, 'truncated'),
                                   (['--allow-truncated', '--rate', '20'], 0, 'published')):
            with ManagedProcess(python_module('leader_sim.replay_node', str(bag), *extra),
                                env=ros.env, log_path=tmp_path / f'replay{code}.log') as proc:
                assert proc.wait(60.0) == code, proc.output()
                assert words in proc.output()


def test_leader_replay_loop_drives_the_graph(tmp_path: Path) -> None:
    """Issue 16 item 8: ``leader_replay --loop`` of a committed leader bag's last 0.5 s (its
    recorded stamps, in the past, repeating at every pass) drives a realtime controller and
    plant: every pass is accepted (no stamp rejected: past stamps are no fault), commands go
    out after many passes, no controller error; the recorder's bag reads back."""
    leader_topics = [topics.LEADER_JOINT_STATES, topics.LEADER_STATE]
    passes: list[int] = []
    with ros_env() as ros:
        g = Graph(ros, tmp_path, mode='realtime', duration_s=30.0, rate_hz=250.0,
                  nodes=('follower_controller', 'plant_sim'),
                  overrides={'follower_controller': {'wait_for_camera': False}})
        last = [0]

        def on_js(raw: JointState) -> None:
            s = stamp_ns(raw)
            if s < last[0]:
                passes.append(s)
            last[0] = s

        g.rogue.create_subscription(JointState, topics.LEADER_JOINT_STATES, on_js,
                                    qos_for(topics.LEADER_JOINT_STATES))
        args = python_module('leader_sim.replay_node', str(REPO / 'bags' / 'leader_figure_eight'),
                             '--loop', '--rate', '4', '--start-offset', '19.5', '--topics',
                             *leader_topics, '--wait-for-subscribers', '1')
        try:
            g.start(recorded=(topics.FOLLOWER_JOINT_STATES, topics.FOLLOWER_EFFORT_COMMAND))
            with ManagedProcess(args, env=ros.env, log_path=tmp_path / 'replay.log') as proc:
                ctrl = g.controller
                assert g.spin(lambda: len(passes) >= 4 and ctrl.commands > 200, 60.0), \
                    proc.output()
                n, stale = ctrl.commands, ctrl.stale_leader_ticks
                assert g.spin(lambda: len(passes) >= 6 and ctrl.commands > n + 100, 60.0)
                # while it replays, the replayed leader/state is the reference (from a bag
                # without it every tick would be without a leader: stale)
                during = (ctrl.stale_leader_ticks - stale, ctrl.commands - n)
                assert proc.stop(grace_s=10.0) == 0, proc.output()
            g.plant.set_parameters([Parameter('stop', value=True)])
            assert g.run_to_end() == 0
            assert g.wait_diag('follower_controller', 'rejected_stamps_leader',
                               lambda v: v == '0')
            bag = g.close_bag()
        finally:
            g.close()
    assert ctrl.rejected_stamps == {'state': 0, 'leader': 0, 'camera': 0}
    assert ctrl.rejected_leader == {'js': 0, 'tool': 0} and ctrl.controller_errors == 0
    assert during[0] < during[1] / 2, during
    assert g.diag('follower_controller')['rejected_leader_tool'] == '0'
    read_back(bag)


def test_overspeed_raises_the_diagnostics_level(tmp_path: Path) -> None:
    """Issue 16 item 6: a joint above its speed limit (a rogue controller's full torque on A1,
    the overspeed stop off) is counted and the plant's diagnostics say WARN, not OK."""
    with ros_env() as ros:
        g = Graph(ros, tmp_path, mode='lockstep', duration_s=0.6, nodes=('plant_sim',),
                  overrides={'plant_sim': {'overspeed_stop': False, 'monitor_leader': False}})
        limit = g.plant.plant.robot.limits.effort

        def answer(msg: JointState) -> None:
            tau = np.zeros(6)
            tau[0] = limit[0]
            g.publish(topics.FOLLOWER_EFFORT_COMMAND, joint_state_msg(
                stamp_ns(msg), JOINTS, msg.position, msg.velocity, tau))

        g.rogue.create_subscription(JointState, topics.FOLLOWER_JOINT_STATES, answer,
                                    qos_for(topics.FOLLOWER_JOINT_STATES))
        try:
            g.start(recorded=(topics.FOLLOWER_JOINT_STATES, topics.PLANT_CLEARANCE))
            assert g.run_to_end() == 0
            assert g.wait_diag('plant_sim', 'overspeed_steps', lambda v: int(v) > 0)
            bag = g.close_bag()
        finally:
            g.close()
    assert g.plant.plant.overspeed_steps > 0 and g.plant.plant.overspeed is None
    assert g.level('plant_sim') == 1
    assert 'above a joint speed limit' in g.message('plant_sim')
    assert len(plant_states(read_back(bag))) == 601


def test_unreachable_reference_stops_at_the_boundary(tmp_path: Path) -> None:
    """DESIGN.md 6: a leader pose whose camera reference is out of the follower's reach:
    the follower moves toward it within its limits and stops at the boundary, no NaN, no
    controller error, the limits reported in the diagnostics."""
    # the leader reaches behind its base: the camera reference is ~2.6 m from the follower's
    # base (its reach: 1.6 m). From KUKA HOME the follower stretches toward it and comes to
    # rest in 3 s (cell simulate); this run starts near that rest (so it is short), 4 degrees
    # off on A2/A3: it moves to the boundary again and stays there.
    scenario = write_scenario(tmp_path / 'far', name='far', xyz=(-0.7, 0.0, 1.0),
                              initial='{q_deg: [0.0, -2.0, 1.0, -167.0, -1.0, 345.0]}')
    with ros_env() as ros:
        g = Graph(ros, tmp_path, mode='lockstep', duration_s=1.5, scenario=scenario)
        try:
            g.start()
            assert g.run_to_end() == 0
            ctrl = g.controller
            assert g.wait_diag('follower_controller', 'commands', lambda v: v == '1501')
            bag = g.close_bag()
        finally:
            g.close()
    assert ctrl.controller_errors == 0 and g.plant.plant.overspeed is None
    states = plant_states(read_back(bag))
    q = np.array([s.position for s in states])
    v = np.array([s.velocity for s in states])
    assert np.all(np.isfinite(q)) and np.all(np.isfinite(v))
    m = report(bag, plots=False, quiet=True)
    assert m.collision_steps == 0
    e = np.linalg.norm(extract(bag).series.sync_error_m, axis=1)
    assert e[-1] > 0.5                                              # out of reach ...
    assert np.abs(v[-200:]).max() < 0.05 * np.abs(v).max()          # ... and at rest there
    # the limit layer slowed the sync part (DLS near the stretched singular pose), said so
    assert int(g.diag('follower_controller')['sync_scaled_ticks']) > 0
    assert 'limits bound' in g.message('follower_controller')


def test_clearance_guard_says_so_in_diagnostics(tmp_path: Path) -> None:
    """Issue 11 item 4: a ball that appears inside the forearm (test/scenarios/
    ball_inside_arm.yaml) makes the clearance guard override the law from the first ticks;
    the controller's diagnostics count the guarded ticks and its message says so (WARN),
    and the recorded controller state names the guard as the binding limit."""
    from cell.core.records import CONTROLLER_STATE_FIELDS
    from follower_controller.core.joint_limits import CLEARANCE_CODE

    scenario = REPO / 'test' / 'scenarios' / 'ball_inside_arm.yaml'
    with ros_env() as ros:
        g = Graph(ros, tmp_path, mode='lockstep', duration_s=0.5, scenario=scenario)
        try:
            g.start()
            assert g.run_to_end() == 0
            assert g.wait_diag('follower_controller', 'commands', lambda v: v == '501')
            bag = g.close_bag()
        finally:
            g.close()
    assert int(g.diag('follower_controller')['guarded_ticks']) > 0
    assert 'guarded' in g.message('follower_controller')
    assert g.level('follower_controller') == 1
    names = CONTROLLER_STATE_FIELDS
    codes = [m.position[names.index('limit_code')]
             for _, m in read_back(bag)[topics.CONTROLLER_STATE]]
    assert float(CLEARANCE_CODE) in codes


# -- the runner and the command line -------------------------------------------------------

def test_position_interface_watchdogs_reject_and_stop_as_rsi(tmp_path: Path) -> None:
    """Issue 14 item 4: the plant's position interface (lockstep) driven by a rogue that
    answers every state with a setpoint, one NaN (tick 41, between boundaries: rejected,
    counted, nothing happens) and one jump of 0.5 rad on A1 (tick 100, a boundary: beyond
    speed limit × cycle, rejected, so that cycle is missed and the robot stops, latched, later
    setpoints ignored). The diagnostics count each and say ERROR; the bag holds every
    setpoint the rogue sent."""
    q0 = None
    sent: list[int] = []

    with ros_env() as ros:
        g = Graph(ros, tmp_path, mode='lockstep', duration_s=0.3, nodes=('plant_sim',),
                  overrides={'plant_sim': {'summary_path': str(tmp_path / 'plant.json'),
                                           'command_interface': 'position',
                                           'monitor_leader': False}})
        try:
            def answer(msg: JointState) -> None:
                nonlocal q0
                s = stamp_ns(msg)
                k = s // MS
                if q0 is None:
                    q0 = np.array(msg.position)
                sp = q0 + np.r_[np.zeros(5), 1e-4 * k]          # A6 at 0.1 rad/s
                if k == 41:
                    sp[2] = np.nan
                if k == 100:
                    sp[0] += 0.5
                g.publish(topics.FOLLOWER_POSITION_COMMAND,
                          joint_state_msg(s, JOINTS, sp, np.zeros(6), np.zeros(6)))
                sent.append(k)

            g.rogue.create_subscription(JointState, topics.FOLLOWER_JOINT_STATES, answer,
                                        qos_for(topics.FOLLOWER_JOINT_STATES))
            g.start(recorded=(topics.FOLLOWER_JOINT_STATES, topics.FOLLOWER_POSITION_COMMAND))
            assert g.run_to_end() == 0
            assert g.wait_diag('plant_sim', 'rsi_stopped', lambda v: v == 'True')

            def echo_recorded() -> bool:
                # the rogue's answer to the last state may still be in flight when the plant
                # exits: close the bag once it has every setpoint sent
                st = g.recorder.topic_stats.get('/' + topics.FOLLOWER_POSITION_COMMAND)
                return 300 in sent and st is not None and st.message_count == len(sent)
            assert g.spin(echo_recorded, 30.0), (len(sent), sent[-3:])
            bag = g.close_bag()
        finally:
            g.close()
    plant = g.plant
    servo = plant.servo
    assert plant.rejected['nonfinite'] == 1 and servo.rejected_jumps == 1
    assert servo.missed_cycles == 1 and servo.stopped
    assert servo.setpoints == len(range(0, 100, 4))         # the boundaries before the jump
    assert servo.ignored_setpoints == len(range(104, 300, 4))
    d = g.diag('plant_sim')
    assert d['rejected_jumps'] == '1' and d['missed_cycles'] == '1'
    assert d['rejected_nonfinite'] == '1' and g.level('plant_sim') == 2
    assert 'position servo stopped' in g.message('plant_sim')
    states = plant_states(read_back(bag))
    q = np.array([m.position for m in states])
    # the ramp on A6 was followed until the stop; from the stop on the plant holds (gravity
    # compensation and damping: A6 slows from 0.1 rad/s at 20/s) instead of ramping on
    assert q[90, 5] - q[0, 5] > 0.005
    assert plant.plant.hold_steps >= 199 and q[-1, 5] - q[100, 5] < 0.1 / 20.0 + 1e-4
    echo = read_back(bag)[topics.FOLLOWER_POSITION_COMMAND]
    assert sorted(stamp_ns(m) // MS for _, m in echo) == sorted(sent)   # every setpoint


def test_cell_run_brakes_when_the_controller_is_killed(tmp_path: Path) -> None:
    """Issue 16 items 4 and 8 through the real entry point: ``cell run`` in lockstep with
    ``ROS_DOMAIN_ID`` unset (it reserves a free domain), a scenario file and a bag directory
    whose paths hold spaces; the controller killed with SIGKILL mid-run. The runner has the
    plant brake the arm to a stop, waits for it, then stops the others by PID (the recorder
    last), prints the dead node's log tail and exits 1; the bag is complete and shows the
    stop; no process is left."""
    import time

    scenario = write_scenario(tmp_path / 'scenario dir')
    out = tmp_path / 'bag dir' / 'run one'
    env = {k: v for k, v in os.environ.items() if k != 'ROS_DOMAIN_ID'}
    env.update(PYTHONUNBUFFERED='1', ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    args = [sys.executable, '-m', 'leader_follower_cell.cli', 'run', '--scenario', str(scenario),
            '--mode', 'lockstep', '--duration', '60', '--record', str(out), '--no-plots']
    with ManagedProcess(args, env=env, log_path=tmp_path / 'run.log') as proc:
        assert proc.wait_for_output('starting the plant', 180.0), proc.output()
        pids = dict((n, int(p)) for n, p in re.findall(r'(\w+) \(pid (\d+)\)', proc.output()))
        assert spin_until_file_grows(out, 120.0)
        time.sleep(0.5)  # (mid-run: not an assertion on time)
        os.kill(pids['follower_controller'], signal.SIGKILL)
        code = proc.wait(180.0)
        text = proc.output()
    assert code == 1, text
    assert re.search(r'domain \d+', text)
    # the runner asks the plant to stop, or (when the runner's poll comes after the plant's
    # lockstep timeout, on a loaded machine) the plant has braked the arm itself
    asked = 'braking the arm to a stop' in text and 'plant_sim stopped the arm (exit 0)' in text
    itself = 'plant_sim stopped the arm itself (exit' in text
    assert asked or itself, text
    assert '--- follower_controller (exit -9)' in text and 'died' in text
    for name, pid in pids.items():
        assert not os.path.exists(f'/proc/{pid}') or \
            open(f'/proc/{pid}/stat').read().split()[2] == 'Z', name
    import json
    summary = json.loads((out / 'logs' / 'plant_summary.json').read_text())
    assert summary['at_rest'] is True
    assert (summary['stop_reason'] == 'stop requested' if asked
            else summary['stop_reason'].startswith('FAULT persists')), summary['stop_reason']
    states = plant_states(read_back(out))
    assert np.all(np.asarray(states[-1].velocity) == 0.0)
    assert stamp_ns(states[-1]) == summary['ticks'] * MS
    report(out, plots=False, quiet=True)


def spin_until_file_grows(bag: Path, timeout_s: float) -> bool:
    """True once the bag's MCAP holds more than its header (the run is recording)."""
    import time

    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if any(f.stat().st_size > 100_000 for f in bag.glob('*.mcap')):
            return True
        time.sleep(0.05)
    return False


def test_cell_run_refuses_a_used_domain_and_an_unwritable_out(tmp_path: Path, capsys) -> None:
    """Issue 16 item 8: ``cell run --domain-id D`` where a cell node already runs on D stops
    before it starts a node (one line, exit 1, no bag); a ``--record`` / ``--out`` that cannot
    be created is refused in one line (exit 2) by ``cell run`` and ``cell simulate``."""
    with ros_env() as ros:
        other = ros.node('plant_sim')  # another graph's plant on this domain
        assert other is not None
        out = tmp_path / 'second run'
        args = [sys.executable, '-m', 'leader_follower_cell.cli', 'run', '--scenario',
                'free_space', '--duration', '0.1', '--record', str(out), '--domain-id',
                str(ros.domain_id), '--no-plots']
        with ManagedProcess(args, env=ros.env, log_path=tmp_path / 'run.log') as proc:
            code = proc.wait(120.0)  # (discovery needs no spinning of the other node)
            text = proc.output()
    assert code == 1, text
    # seen before any node starts (as a rule), or while the graph gets ready: never run
    before = f'domain {ros.domain_id} is in use by another cell graph' in text
    assert before or f'two cell graphs on domain {ros.domain_id}' in text, text
    assert 'starting the plant' not in text
    if before:
        assert 'started ' not in text and not any(out.glob('*.mcap'))
    blocker = tmp_path / 'a file'
    blocker.write_text('')
    for cmd in (['run', '--scenario', 'free_space', '--record', str(blocker / 'bag')],
                ['simulate', '--scenario', 'free_space', '--out', str(blocker / 'bag')]):
        assert cli.main(cmd) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and 'is not a directory' in err[0], err


def test_cli_and_config_edges_end_in_one_line(tmp_path: Path, capsys) -> None:
    """Issue 16 item 6: bad durations, ``--set`` items and scenario files end in one line that
    names the cause (argparse's usage + error for flags), never a traceback; ``cell_record
    --help`` prints its usage and records nothing; ``duration_s: .inf``, a ``name`` other
    than the file's stem and a non-numeric ``rpy_rad`` are refused, naming the field."""
    for value in ('nan', 'inf', '-1', '0'):
        with pytest.raises(SystemExit) as exc:
            cli.main(['simulate', '--scenario', 'free_space', '--duration', value, '--out',
                      str(tmp_path / 'x')])
        assert exc.value.code == 2
        assert 'must be a finite time > 0 s' in capsys.readouterr().err
    base = ['simulate', '--scenario', 'free_space', '--duration', '0.01', '--no-plots']
    cases = [(['--set', 'gamma_mode'], 'expected FIELD=VALUE'),
             (['--set', 'k_p=[1,'], '--set k_p: cannot parse'),
             (['--set', 'no_such_field=1'], 'no_such_field'),
             (['--duration', '0.0001'], 'shorter than one step')]
    for i, (extra, words) in enumerate(cases):
        assert cli.main([*base, *extra, '--out', str(tmp_path / f'out{i}')]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and words in err[0], err
    bad = tmp_path / 'bad'
    inf = write_scenario(bad, name='inf')
    inf.write_text(inf.read_text().replace('duration_s: 2.0', 'duration_s: .inf'))
    renamed = write_scenario(bad, name='renamed')
    renamed.write_text(renamed.read_text().replace('name: renamed', 'name: other'))
    for path, words in ((inf, 'duration_s must be a finite time'),
                        (renamed, "name 'other' differs from the file name 'renamed'")):
        with pytest.raises(ScenarioError, match=re.escape(words)):
            load_scenario(path)
        assert cli.main(['simulate', '--scenario', str(path), '--out',
                         str(tmp_path / f'o_{path.stem}')]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and words in err[0], err
    cell_yaml = (REPO / 'config' / 'cell.yaml').read_text()
    broken = re.sub(r'(sync_offset:(?:.|\n)*?rpy_rad: )\[[^\]]*\]', r'\1[0.0, pi, 0.0]',
                    cell_yaml, count=1)
    assert broken != cell_yaml
    (tmp_path / 'cell.yaml').write_text(broken)
    with pytest.raises(CellConfigError, match='sync_offset.rpy_rad must be 3 finite numbers'):
        load_cell_config(tmp_path / 'cell.yaml')
    with ManagedProcess([str(Path(sys.executable).parent / 'cell_record'), '--help'],
                        env=dict(os.environ), log_path=tmp_path / 'help.log',
                        cwd=tmp_path) as proc:
        assert proc.wait(60.0) == 0, proc.output()
        assert 'cell_record' in proc.output() and 'recording to' not in proc.output()
    assert not list(tmp_path.glob('rosbag2_*'))                     # nothing recorded
