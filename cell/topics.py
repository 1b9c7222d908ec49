"""The topic contract of the cell (DESIGN.md section 1): names, types and QoS.

Every name is relative, so a namespace or a remap (``--ros-args -r``) moves it. The one
place that knows topic names; nodes, the recorder, the runner and the report import it.
"""

from __future__ import annotations

from typing import NamedTuple

CLOCK = 'clock'  # in bags and the contract '/clock'; nodes use CLOCK_ABSOLUTE (below)
CLOCK_ABSOLUTE = '/clock'  # ROS's sim clock: absolute, so a namespace does not move it
LEADER_JOINT_STATES = 'leader/joint_states'
# the leader's one message per tick for the controller: a one-point JointTrajectory (q, q̇, q̈,
# torque at the stamp, cell.cdr.trajectory); the tool topics below at a display rate
LEADER_STATE = 'leader/state'
LEADER_EE_POSE = 'leader/ee_pose'
LEADER_EE_TWIST = 'leader/ee_twist'
LEADER_EE_ACCEL = 'leader/ee_accel'
LEADER_CMD_TWIST = 'leader/cmd_twist'
CAMERA_OBSTACLES = 'camera/obstacles'
FOLLOWER_JOINT_STATES = 'follower/joint_states'
FOLLOWER_EFFORT_COMMAND = 'follower/effort_command'
FOLLOWER_EFFORT_FORWARD = 'follower/effort_controller/commands'
# position output (follower_controller/core/position_output.py): the stamped echo per tick,
# the setpoints of a ros2_control forward position controller (or RSI) on the robot's cycle
FOLLOWER_POSITION_COMMAND = 'follower/position_command'
FOLLOWER_POSITION_FORWARD = 'follower/position_controller/commands'
CONTROLLER_STATE = 'follower/controller/state'
CONTROLLER_MARKERS = 'follower/controller/markers'
PLANT_CLEARANCE = 'plant/clearance'
DIAGNOSTICS = 'diagnostics'
# the operator path's pose (for plots; not in CONTRACT: only the recorder reads it), sent
# with every REFERENCE_EVERY-th leader tick
LEADER_REFERENCE = 'leader/reference_pose'
REFERENCE_EVERY = 10
# what a viewer (Foxglove, RViz) needs to show the arms: tf2's two topics and one
# robot_description per arm (robot_state_publisher's, with prefixed link names), published by
# cell_state_publisher (cell/state_publisher_node.py) and written by cell simulate
TF = 'tf'
TF_STATIC = 'tf_static'
LEADER_ROBOT_DESCRIPTION = 'leader/robot_description'
FOLLOWER_ROBOT_DESCRIPTION = 'follower/robot_description'


class TopicSpec(NamedTuple):
    """One row of the contract: relative name, ROS type name, QoS profile key."""

    name: str
    type_name: str
    qos: str


# QoS keys (see cell.qos for the profiles): 'stream' = reliable, keep-last 1000, volatile
# (1 kHz streams survive a 1 s stall of a reader without loss); 'latest' = reliable,
# keep-last 10; 'clock' = reliable keep-last 1000 (compatible with rclpy's best-effort
# TimeSource subscriber).
CONTRACT: tuple[TopicSpec, ...] = (
    TopicSpec(CLOCK, 'rosgraph_msgs/msg/Clock', 'clock'),
    TopicSpec(LEADER_JOINT_STATES, 'sensor_msgs/msg/JointState', 'stream'),
    TopicSpec(LEADER_STATE, 'trajectory_msgs/msg/JointTrajectory', 'stream'),
    TopicSpec(LEADER_EE_POSE, 'geometry_msgs/msg/PoseStamped', 'stream'),
    TopicSpec(LEADER_EE_TWIST, 'geometry_msgs/msg/TwistStamped', 'stream'),
    TopicSpec(LEADER_EE_ACCEL, 'geometry_msgs/msg/AccelStamped', 'stream'),
    TopicSpec(LEADER_CMD_TWIST, 'geometry_msgs/msg/TwistStamped', 'latest'),
    TopicSpec(CAMERA_OBSTACLES, 'visualization_msgs/msg/MarkerArray', 'stream'),
    TopicSpec(FOLLOWER_JOINT_STATES, 'sensor_msgs/msg/JointState', 'stream'),
    TopicSpec(FOLLOWER_EFFORT_COMMAND, 'sensor_msgs/msg/JointState', 'stream'),
    TopicSpec(FOLLOWER_EFFORT_FORWARD, 'std_msgs/msg/Float64MultiArray', 'stream'),
    # the records: sensor_msgs/JointState as named values (name = field names, position =
    # values, cell.core.records, docs/records.md), which Foxglove and PlotJuggler show by name
    TopicSpec(CONTROLLER_STATE, 'sensor_msgs/msg/JointState', 'stream'),
    TopicSpec(CONTROLLER_MARKERS, 'visualization_msgs/msg/MarkerArray', 'latest'),
    TopicSpec(PLANT_CLEARANCE, 'sensor_msgs/msg/JointState', 'stream'),
    TopicSpec(DIAGNOSTICS, 'diagnostic_msgs/msg/DiagnosticArray', 'latest'),
)

# What the controller publishes in place of the effort command in position mode (`output:
# position`): the stamped echo each tick (position = the setpoint q_r, velocity = q̇_r, effort =
# the law's torque), the setpoints on the robot's cycle.
POSITION_OUTPUT: tuple[TopicSpec, ...] = (
    TopicSpec(FOLLOWER_POSITION_COMMAND, 'sensor_msgs/msg/JointState', 'stream'),
    TopicSpec(FOLLOWER_POSITION_FORWARD, 'std_msgs/msg/Float64MultiArray', 'stream'),
)

BY_NAME: dict[str, TopicSpec] = {t.name: t for t in CONTRACT + POSITION_OUTPUT}

# The viewer topics (not in CONTRACT: no control node reads them). QoS keys, profiles in
# cell.state_publisher_node (tf2's and robot_state_publisher's): 'tf' = reliable, keep-last
# 100, volatile; 'latched' = reliable, keep-last 1, transient-local (a late subscriber, a
# viewer or the recorder, still gets the one message).
VIEWER: tuple[TopicSpec, ...] = (
    TopicSpec(TF, 'tf2_msgs/msg/TFMessage', 'tf'),
    TopicSpec(TF_STATIC, 'tf2_msgs/msg/TFMessage', 'latched'),
    TopicSpec(LEADER_ROBOT_DESCRIPTION, 'std_msgs/msg/String', 'latched'),
    TopicSpec(FOLLOWER_ROBOT_DESCRIPTION, 'std_msgs/msg/String', 'latched'),
)
