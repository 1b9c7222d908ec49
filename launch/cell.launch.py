"""The cell's graph, as ``cell run`` starts it, for installs that have ``ros2 launch``.

Usage::

    ros2 launch leader_follower_cell cell.launch.py scenario:=room_ee
    ros2 launch leader_follower_cell cell.launch.py scenario:=corner mode:=realtime \
        duration_s:=10.0 record:=/tmp/corner params_file:=my_overrides.yaml namespace:=cell1

Starts ``cell_record`` and ``leader_teleop``, ``obstacle_camera``, ``follower_controller``,
``plant_sim``: each with its shipped config/<node>.yaml, then the scenario resolved as
``cell simulate`` resolves it, then ``params_file`` if given (it wins). The node set and the
parameters come from :func:`leader_follower_cell.launch_plan.plan`, the runner's own functions, so
launch and ``cell run`` cannot drift apart (test/test_launch.py). ``cell_launch_gate`` does the
runner's start step (the plant starts once every node and the recorder have subscribed); when the
plant exits after ``duration_s``, or the gate fails, the launch shuts down (``cell report BAG``
prints the metrics). In a ``namespace`` the topics move with it; ``/clock`` stays absolute.
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, EmitEvent, OpaqueFunction, RegisterEventHandler
from launch.event_handlers import OnProcessExit
from launch.events import Shutdown
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

ARGUMENTS = (
    ('scenario', 'spheres_full_body_elbow_up', 'scenario name (cell scenarios) or file'),
    ('mode', 'lockstep', 'lockstep | realtime'),
    ('duration_s', '', 'run length [s]; empty: the duration_s of the scenario'),
    ('record', '', 'bag directory; empty: bags/runs/<stamp>-run-<scenario>'),
    ('rate_hz', '', 'realtime tick rate [Hz] (a divisor of 1 kHz); empty: 1 kHz'),
    ('params_file', '', 'a params file given to every node last (it wins)'),
    ('namespace', '', 'ROS namespace of every node'),
    ('rt_priority', '0', 'realtime mode: SCHED_FIFO priority of plant and controller (0: off)'),
    ('output', '', 'effort | position (setpoints to the robot servo); empty: the scenario'),
)


def _nodes(context, *args, **kwargs):
    """The Node actions of the plan, and the shutdown once the plant exits."""
    from leader_follower_cell.launch_plan import GATE, PACKAGE, plan

    def arg(name):
        return LaunchConfiguration(name).perform(context)

    duration, rate = arg('duration_s'), arg('rate_hz')
    nodes = plan(arg('scenario'), mode=arg('mode'),
                 duration_s=float(duration) if duration else None,
                 record=arg('record') or None, rate_hz=float(rate) if rate else None,
                 params_file=arg('params_file') or None, rt_priority=int(arg('rt_priority')),
                 output=arg('output') or None)
    actions = []
    for entry in nodes:
        actions.append(Node(package=PACKAGE, executable=entry.executable, name=entry.executable,
                            namespace=arg('namespace'), parameters=list(entry.parameters),
                            additional_env=entry.env, output='screen',
                            sigterm_timeout='15'))
    by_name = {e.executable: a for a, e in zip(actions, nodes)}
    actions.append(RegisterEventHandler(OnProcessExit(
        target_action=by_name['plant_sim'],
        on_exit=[EmitEvent(event=Shutdown(reason='plant_sim exited'))])))
    actions.append(RegisterEventHandler(OnProcessExit(
        target_action=by_name[GATE],
        on_exit=lambda event, _context: [EmitEvent(event=Shutdown(
            reason='the graph did not become ready'))] if event.returncode else [])))
    return actions


def generate_launch_description():
    """Declare the arguments; the nodes are made once their values are known."""
    return LaunchDescription([
        *(DeclareLaunchArgument(name, default_value=default, description=text)
          for name, default, text in ARGUMENTS),
        OpaqueFunction(function=_nodes),
    ])
