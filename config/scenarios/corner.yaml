name: corner
description: >
  Thesis 6.10: the reference goes into the corner of the glass partition and the right
  wall; both contacts active, the follower keeps synchronizing on the free axis (z).
duration_s: 16.0
leader:
  path: {type: corner, start_xyz_m: [0.88, 0.0, 1.05], corner_xyz_m: [0.6, 0.85, 1.05],
         approach_s: 4.0, overshoot_m: 0.1, free_axis: [0.0, 0.0, 1.0],
         free_amplitude_m: 0.2, free_period_s: 4.0}
follower:
  initial: elbow_up
controller: {avoidance: end_effector}
camera: {rate_hz: 30.0, latency_s: 0.02, position_noise_m: 0.0005, dropout_prob: 0.02, seed: 1}
obstacles:
  # The follower's room (thesis 7.2): floor, glass partition towards the leader, back and
  # side walls. Half-spaces: the free side is +z of the pose (outward normal).
  - {id: 1, name: floor, shape: {type: halfspace}, motion: {type: static, position_m: [0.0, 0.0, 0.0]}}
  - {id: 2, name: glass, shape: {type: halfspace},
     motion: {type: static, position_m: [1.2, 0.0, 0.0], rpy_rad: [0.0, 1.5707963267948966, 0.0]}}
  - {id: 3, name: back_wall, shape: {type: halfspace},
     motion: {type: static, position_m: [3.4, 0.0, 0.0], rpy_rad: [0.0, -1.5707963267948966, 0.0]}}
  - {id: 4, name: left_wall, shape: {type: halfspace},
     motion: {type: static, position_m: [0.0, -0.85, 0.0], rpy_rad: [-1.5707963267948966, 0.0, 0.0]}}
  - {id: 5, name: right_wall, shape: {type: halfspace},
     motion: {type: static, position_m: [0.0, 0.85, 0.0], rpy_rad: [1.5707963267948966, 0.0, 0.0]}}
