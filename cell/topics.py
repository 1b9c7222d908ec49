"""The topic contract of the cell (DESIGN.md section 1): names, types and QoS.

Every name is relative, so a namespace or a remap (``--ros-args -r``) moves it. The one
place that knows topic names; nodes, the recorder, the runner and the report import it.
"""

from __future__ import annotations

from typing import NamedTuple

CLOCK = 'clock'  # in bags and the contract '/clock'; nodes use CLOCK_ABSOLUTE (below)
CLOCK_ABSOLUTE = '/clock'  # ROS's sim clock: absolute, so a namespace does not move it
LEADER_JOINT_STATES = 'leader/joint_states'
LEADER_EE_POSE = 'leader/ee_pose'
LEADER_EE_TWIST = 'leader/ee_twist'
LEADER_EE_ACCEL = 'leader/ee_accel'
LEADER_CMD_TWIST = 'leader/cmd_twist'
CAMERA_OBSTACLES = 'camera/obstacles'
FOLLOWER_JOINT_STATES = 'follower/joint_states'
FOLLOWER_EFFORT_COMMAND = 'follower/effort_command'
FOLLOWER_EFFORT_FORWARD = 'follower/effort_controller/commands'
CONTROLLER_STATE = 'follower/controller/state'
CONTROLLER_MARKERS = 'follower/controller/markers'
PLANT_CLEARANCE = 'plant/clearance'
DIAGNOSTICS = 'diagnostics'
# the operator path's pose (for plots; not in CONTRACT: only the recorder reads it), sent
# with every REFERENCE_EVERY-th leader tick
LEADER_REFERENCE = 'leader/reference_pose'
REFERENCE_EVERY = 10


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
    TopicSpec(LEADER_EE_POSE, 'geometry_msgs/msg/PoseStamped', 'stream'),
    TopicSpec(LEADER_EE_TWIST, 'geometry_msgs/msg/TwistStamped', 'stream'),
    TopicSpec(LEADER_EE_ACCEL, 'geometry_msgs/msg/AccelStamped', 'stream'),
    TopicSpec(LEADER_CMD_TWIST, 'geometry_msgs/msg/TwistStamped', 'latest'),
    TopicSpec(CAMERA_OBSTACLES, 'visualization_msgs/msg/MarkerArray', 'stream'),
    TopicSpec(FOLLOWER_JOINT_STATES, 'sensor_msgs/msg/JointState', 'stream'),
    TopicSpec(FOLLOWER_EFFORT_COMMAND, 'sensor_msgs/msg/JointState', 'stream'),
    TopicSpec(FOLLOWER_EFFORT_FORWARD, 'std_msgs/msg/Float64MultiArray', 'stream'),
    TopicSpec(CONTROLLER_STATE, 'std_msgs/msg/Float64MultiArray', 'stream'),
    TopicSpec(CONTROLLER_MARKERS, 'visualization_msgs/msg/MarkerArray', 'latest'),
    TopicSpec(PLANT_CLEARANCE, 'std_msgs/msg/Float64MultiArray', 'stream'),
    TopicSpec(DIAGNOSTICS, 'diagnostic_msgs/msg/DiagnosticArray', 'latest'),
)

BY_NAME: dict[str, TopicSpec] = {t.name: t for t in CONTRACT}
