# Simulated obstacle camera (obstacle_camera node). ROS 2 params file, keyed /**:
#   ros2 run leader_follower_cell obstacle_camera --ros-args --params-file config/obstacle_camera.yaml
# Defaults and validation live in plant_sim/core/config.py (CameraConfig). A key here beats
# the scenario's `camera:` mapping, so the keys the shipped scenarios set are left out
# (commented, with their defaults).
/**:
  ros__parameters:
    # rate_hz: 30.0   (set by the scenarios)
    # latency_s: 0.02   (set by the scenarios)
    latency_jitter_s: 0.0
    # position_noise_m: 0.0005   (set by the scenarios)
    rotation_noise_rad: 0.002
    # dropout_prob: 0.02   (set by the scenarios)
    frame_dropout_prob: 0.0
    # seed: 1   (set by the scenarios)
    t0_s: 0.0
