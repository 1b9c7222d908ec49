name: spheres_full_body_elbow_down
description: >
  Thesis 7.5 (fig. 7.13): the room with moving spheres, full-body avoidance, elbow-down start.
  No gamma feedforward, as in the thesis run.
duration_s: 20.0
leader:
  path: {type: smooth_random, centre_xyz_m: [1.0, 0.0, 1.05], half_extent_m: [0.2, 0.35, 0.3],
         components: 3, seed: 7}
follower:
  initial: elbow_down
controller: {avoidance: full_body, gamma_mode: 'off'}
camera: {rate_hz: 30.0, latency_s: 0.02, position_noise_m: 0.0005, dropout_prob: 0.02, seed: 1}
obstacles:
  # The follower's room (thesis 7.2): floor, back and side walls, and towards the leader
  # a virtual wall (front_limit: the follower's configured workspace limit; the leader may
  # reach across it). Half-spaces: the free side is +z of the pose (outward normal); each
  # origin sits where the camera sees the plane (its pose noise acts about that point).
  - {id: 1, name: floor, shape: {type: halfspace}, motion: {type: static, position_m: [1.6, 0.0, 0.0]}}
  - {id: 2, name: front_limit, shape: {type: halfspace},
     motion: {type: static, position_m: [1.2, 0.0, 0.8], rpy_rad: [0.0, 1.5707963267948966, 0.0]}}
  - {id: 3, name: back_wall, shape: {type: halfspace},
     motion: {type: static, position_m: [3.4, 0.0, 0.8], rpy_rad: [0.0, -1.5707963267948966, 0.0]}}
  - {id: 4, name: left_wall, shape: {type: halfspace},
     motion: {type: static, position_m: [1.6, -0.85, 0.8], rpy_rad: [-1.5707963267948966, 0.0, 0.0]}}
  - {id: 5, name: right_wall, shape: {type: halfspace},
     motion: {type: static, position_m: [1.6, 0.85, 0.8], rpy_rad: [1.5707963267948966, 0.0, 0.0]}}
  - {id: 11, name: sphere_a, shape: {type: sphere, radius_m: 0.12},
     motion: {type: circular, centre_m: [1.7, 0.0, 1.2], radius_m: 0.45, rate_radps: 0.6,
              normal: [1.0, 0.0, 0.0]}}
  - {id: 12, name: sphere_b, shape: {type: sphere, radius_m: 0.1},
     motion: {type: circular, centre_m: [2.0, 0.0, 1.55], radius_m: 0.5, rate_radps: -0.45,
              normal: [0.0, 0.0, 1.0], phase_rad: 1.0}}
  - {id: 13, name: sphere_c, shape: {type: sphere, radius_m: 0.09},
     motion: {type: linear, start_m: [1.45, -0.7, 0.7], velocity_mps: [0.0, 0.35, 0.0],
              period_s: 8.0}}
