name: leader_proximity
description: >
  The leader arm sweeps through the shared workspace and reaches towards the follower: the
  follower avoids the leader's links (and its own) with full-body avoidance.
duration_s: 16.0
leader:
  path: {type: sweep, pivot_xyz_m: [0.0, 0.0, 1.075], start_xyz_m: [0.95, 0.0, 1.1],
         amplitude_rad: 0.5, period_s: 8.0, axis: [0.0, 0.0, 1.0],
         radial_amplitude_m: 0.15, radial_period_s: 4.0}
follower:
  initial: elbow_up
controller: {avoidance: full_body, leader_avoidance: true}
camera: {rate_hz: 30.0, latency_s: 0.02, position_noise_m: 0.0005, dropout_prob: 0.02, seed: 1}
obstacles:
  - {id: 1, name: floor, shape: {type: halfspace}, motion: {type: static, position_m: [1.6, 0.0, 0.0]}}
