name: spheres_hard
description: >
  Regression (issue "Safe on the real KR16-2 shape"): a harder spheres room than thesis 7.5:
  four spheres, circles of 0.45-0.5 m at up to 1 rad/s, linear ones at up to 0.6 m/s, gamma
  velocity, a smooth_random leader path. At ec6b76d it diverged at t = 7.7 s (A5 into its
  -130 deg limit, torques saturated, A4 turning 2.5 rad in 0.25 s, then collisions).
duration_s: 12.0
leader:
  path: {type: smooth_random, centre_xyz_m: [1.0, 0.0, 1.05], half_extent_m: [0.25, 0.4, 0.35],
         components: 3, seed: 11}
follower:
  initial: elbow_up
controller: {avoidance: full_body, gamma_mode: velocity}
camera: {rate_hz: 30.0, latency_s: 0.02, position_noise_m: 0.0005, dropout_prob: 0.02, seed: 1}
obstacles:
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
     motion: {type: circular, centre_m: [1.7, 0.0, 1.2], radius_m: 0.45, rate_radps: 1.0,
              normal: [1.0, 0.0, 0.0]}}
  - {id: 12, name: sphere_b, shape: {type: sphere, radius_m: 0.1},
     motion: {type: circular, centre_m: [2.0, 0.0, 1.55], radius_m: 0.5, rate_radps: -0.8,
              normal: [0.0, 0.0, 1.0], phase_rad: 1.0}}
  - {id: 13, name: sphere_c, shape: {type: sphere, radius_m: 0.09},
     motion: {type: linear, start_m: [1.45, -0.7, 0.7], velocity_mps: [0.0, 0.6, 0.0],
              period_s: 4.0}}
  - {id: 14, name: sphere_d, shape: {type: sphere, radius_m: 0.1},
     motion: {type: linear, start_m: [1.6, 0.5, 1.8], velocity_mps: [0.0, -0.4, -0.3],
              period_s: 5.0}}
