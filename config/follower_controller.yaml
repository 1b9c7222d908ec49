# follower_controller: synchronization with obstacle avoidance (thesis ch. 6, DESIGN.md 3).
# Load with: ros2 run leader_follower_cell follower_controller --ros-args --params-file <this>
# Keyed /**: it applies to the node it is given to, in any namespace and under any name.
# The fields of follower_controller.core.config.ControllerConfig (defaults and validation
# live there); floats written as 200.0 (rclpy types parameters strictly). Units are in the
# names. A key here beats the scenario's `controller:` section (ROS parameters win), so the
# keys the shipped scenarios set are left out (commented, with their defaults): uncomment
# one only to force it in every scenario.
/**:
  ros__parameters:
    # -- task-space gains (scalar: 6.17). ω_n = sqrt(k_p) = 20 rad/s, ζ = k_d / (2 ω_n) = 1:
    #    critically damped, 5 ms ≪ 1/ω_n = 50 ms, i.e. well below the 1 kHz loop (ω_n dt = 0.02).
    kp_per_s2: 400.0
    kd_per_s: 40.0
    # Orientation (5.18): Φ̈_e = -k_do Φ̇_e - k_po Φ_e (5.17/6.21 print the gains swapped).
    kpo_per_s2: 400.0
    kdo_per_s: 40.0
    # Damped least-squares J⁺ = Jᵀ(JJᵀ + k I)⁻¹, the thesis's "damping constant 10⁻³" (ch. 7)
    # read as k, as the leader reads it (leader_sim.yaml dls_damping): one convention.
    dls_damping: 0.001
    # B(Φ_e)⁻¹ near θ_e = ±90°: 1/cos θ -> cos θ / max(cos² θ, λ²): exact for |θ_e| < 88.3°.
    rpy_singularity_damping: 0.03
    # -- dyssynchrony (2.1): saturated feedback, bounded task accelerations, ramp-in.
    position_error_max_m: 0.25
    velocity_error_max_mps: 2.0
    # k_po Φ_max <= k_do ω_max (240 > 160 at 0.6): the saturated PD closes an orientation
    # error at ω_max = 4 rad/s at most, instead of as fast as the wrist can turn.
    orientation_error_max_rad: 0.4
    angular_velocity_error_max_radps: 4.0
    linear_accel_max_mps2: 100.0
    angular_accel_max_radps2: 200.0
    ramp_time_s: 0.5
    ramp_accel_max_mps2: 2.0
    ramp_angular_accel_max_radps2: 4.0
    # Torques are clipped at this fraction of the URDF effort limits (saturated flag).
    torque_limit_scale: 1.0
    # identified viscous joint friction, fed forward (tau += b qdot) [N m s/rad]
    friction_viscous_nm_s_per_rad: [4.0, 4.0, 2.0, 0.2, 0.2, 0.02]
    # -- avoidance: full_body (5.33, thesis 7.4/7.5) | full_body_position (every capsule, the
    #    mapped force on the position only) | end_effector (thesis 7.2/7.3: the tool body's
    #    capsules only, W_p = Σ F) | off
    # avoidance: full_body   (set by the scenarios)
    distance_backend: steepest_descent   # steepest_descent (4.15/4.32) | coal
    # field_default: distance              # distance (5.1) | ttc (5.3-5.4), per obstacle id   (set by the scenarios)
    leader_field: distance
    # Distance field F = η (1/d - 1/ρ₀)/d²: ρ₀ = 0.18 m; η = 0.2 m⁴/s² stops a 1 m/s approach
    # ~0.13 m from the surface, 2 m/s at ~0.10 m; against a reference far behind a wall
    # (saturated pull k_p e_max = 100 m/s²) the tool rests ~0.10 m off it.
    rho0_m: 0.18
    eta_distance_m4ps2: 0.2
    # TTC field F = η (1/T_c - 1/T₀)/T_c², T₀ = 0.5 s; guard: a distance field with ρ₀ = 4 cm.
    ttc0_s: 0.5
    eta_ttc_m_s: 0.5
    ttc_guard_rho0_m: 0.04
    ttc_influence_m: 1.0
    # Above the sync law's largest pull (kp e_max + kd v_max = 180 m/s²) with margin: at 200
    # a sphere pushed the elbow-down forearm 28 mm deep (spheres_full_body_elbow_down, 15.4 s).
    repulsion_max_mps2: 500.0
    repulsion_angular_max_radps2: 200.0
    # Self collision (6.11): non-adjacent capsule pairs and joint-limit repulsion (6.98).
    self_collision: true
    self_rho0_m: 0.08
    self_eta_m4ps2: 0.02
    # leader_avoidance: true   (set by the scenarios)
    joint_limit_avoidance: true
    joint_limit_rho0_rad: 0.15
    joint_limit_eta_rad3ps2: 0.01
    joint_limit_accel_max_radps2: 100.0
    # -- γ / β (6.47/6.54/6.93): off | velocity (no Ë term, as the thesis runs 7.3) | full
    # gamma_mode: velocity   (set by the scenarios)
    normal_filter_tau_s: 0.005
    gamma_max_mps2: 50.0
    contact_force_min_mps2: 0.001
    contact_merge_angle_rad: 0.2
    # -- obstacle tracker (velocity from the stamped camera poses, latency compensation)
    tracker_velocity_tau_s: 0.05
    tracker_timeout_s: 0.5
    tracker_max_extrapolation_s: 0.15
    tracker_max_speed_mps: 10.0
    # The node declares the leader reference stale after this (then the controller holds).
    leader_timeout_s: 0.05
    # -- the robot's own limits on q̈ (follower_controller/core/joint_limits.py): beyond
    #    them the sync part is scaled down first, then the avoidance part (toward a brake).
    joint_safety: true
    # [rad/s²] ~4x KUKA's path-planning values (312/312/312/660/660/1230 °/s², kr16.md) on
    # A1-A3, where the torque limits allow ~20-40 rad/s² at typical poses; the wrist less.
    joint_accel_max_radps2: [20.0, 20.0, 25.0, 40.0, 40.0, 60.0]
    joint_speed_fraction: 0.9        # of the URDF limits; the plant stops the robot above 1.0
    joint_velocity_horizon_s: 0.02
    joint_limit_margin_rad: 0.02     # stop this far before the URDF position limits
    joint_brake_fraction: 0.5        # deceleration kept in reserve to stop before a limit
    joint_brake_time_s: 0.1
    # -- the clearance guard (joint_limits.clearance_guard, with joint_safety): every pair
    #    within range closes no faster than it can still stop this far off (on the capsules,
    #    which cover the meshes by >= 10 mm) at this deceleration along its normal; where the
    #    law would, q̈ moves by the least change that keeps every pair so (the velocity damper
    #    of Faverjon & Tournassoud 1987 at the acceleration level). The guard outranks the
    #    synchronization: pinned at its joint limits, the arm still moves out of the way.
    clearance_guard: true
    clearance_guard_margin_m: 0.01
    clearance_guard_decel_mps2: 5.0
    clearance_guard_horizon_s: 0.005
    # -- the look-ahead (follower_controller/core/lookahead.py, README): detours planned over
    #    the obstacles' predicted motion when the reference's path would close into a trap.
    #    Off by default (it costs tracking and time); a scenario turns it on.
    # lookahead: false   (set by a scenario: controller.lookahead)
    lookahead_enter_m: 0.03
    # -- output: effort (torques on follower/effort_command) or position (a position-controlled
    #    robot, KUKA RSI or a ros2_control forward position controller: the law drives a
    #    reference model whose setpoints go out every position_cycle_s; README, "Position-
    #    controlled robots"). The plant's command_interface must match.
    output: effort
    position_cycle_s: 0.004
    position_resync_tolerance_rad: 0.05
    # the robot's own position loop as identified on it (the simulated KRC's: plant_sim's
    # servo_* settings): the stage's expected robot state, against which it re-seeds
    position_servo_delay_cycles: 1
    position_servo_bandwidth_hz: 10.0
    position_servo_damping: 1.0
