name: ball_inside_arm
description: >
  Regression (issue "Safe on the real KR16-2 shape"): room_ball_ee plus a static sphere
  (r 0.1 m at [1.8, 0, 1.3]) that appears inside the forearm at t = 0. At ec6b76d: 937
  collision steps with walls, floor and the arm itself, joint speeds up to 133 rad/s,
  torques saturated 72 % of the time.
duration_s: 14.0
leader:
  path: {type: figure_eight, centre_xyz_m: [0.88, 0.0, 1.15], amplitude_m: [0.1, 0.05],
         period_s: 10.0, axes: [[0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]}
follower:
  initial: elbow_up
controller: {avoidance: full_body_position, gamma_mode: velocity}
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
  - {id: 10, name: ball, shape: {type: sphere, radius_m: 0.1},
     motion: {type: linear, start_m: [1.5, 0.04, 2.6], velocity_mps: [0.0, 0.0, -0.5],
              period_s: 10.0}}
  - {id: 20, name: intruder, shape: {type: sphere, radius_m: 0.1},
     motion: {type: static, position_m: [1.8, 0.0, 1.3]}}
