name: room_full_body
description: >
  Thesis 7.4: the room, whole robot subject to collision. A low reference drives the
  follower's forearm and wrist down towards the floor (an elbow-down start, as in the
  thesis, has no solution within the KR16's joint limits here: the A2 stop at +35 deg).
duration_s: 16.0
leader:
  path: {type: figure_eight, centre_xyz_m: [0.86, 0.0, 0.45], amplitude_m: [0.3, 0.35],
         period_s: 8.0, axes: [[0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]}
follower:
  initial: elbow_up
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
