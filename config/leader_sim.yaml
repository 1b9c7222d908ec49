# Simulated leader arm (leader_teleop node). ROS 2 params file, keyed /** (the node it is
# given to, in any namespace):
#   ros2 run leader_follower_cell leader_teleop --ros-args --params-file config/leader_sim.yaml
# Defaults and validation live in leader_sim/core/config.py (LeaderConfig). The operator
# path comes from the scenario (`leader.path`, docs/scenario_format.md); a scenario's
# `leader.pd` / `leader.config` set these fields by name, and a key here beats them (no
# shipped scenario sets one of these).
/**:
  ros__parameters:
    dt_s: 0.001
    # Deliberately soft task-space PD without acceleration feed-forward (thesis ch. 7):
    # the leader visibly lags its path (a few cm on the default figure eight).
    kp_pos_per_s2: 16.0
    kd_pos_per_s: 5.0
    kp_rot_per_s2: 16.0
    kd_rot_per_s: 5.0
    accel_feedforward: 0.0       # 0 = badly tuned leader, 1 = ideal computed torque
    max_accel_mps2: 8.0
    max_angular_accel_radps2: 16.0
    dls_damping: 0.001           # J+ = J^T (J J^T + lambda I)^-1 (thesis ch. 7)
    joint_damping_per_s: 0.0           # extra joint damping (adds lag; 0: the designed loop)
    friction_compensation: true
    elbow: up                    # initial IK branch: up | down | any
    payload_kg: 0.0
    integrator: rk4
    viscous_nm_s_per_rad: [4.0, 4.0, 2.0, 0.2, 0.2, 0.02]
    coulomb_nm: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    coulomb_smoothing_radps: 0.5
    limit_stop_omega_radps: 1000.0
    limit_stop_damping_ratio: 1.0
    effort_scale: 1.0
    publish_decimation: 1        # publish every n-th step (1 kHz)
    tool_rate_hz: 50.0           # leader/ee_pose, ee_twist, ee_accel (0 = off)
    teleop_timeout_s: 0.1        # MoveIt Servo incoming_command_timeout
    teleop_max_linear_mps: 0.5
    teleop_max_angular_radps: 1.0
