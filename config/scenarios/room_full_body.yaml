name: room_full_body
description: >
  Thesis 7.4: the room, whole robot subject to collision. A low reference, far out
  towards the glass, drives the follower's forearm and wrist down to the floor (an
  elbow-down start, as in the thesis, has no solution within the KR16's joint limits
  here: the A2 stop at +35 deg).
duration_s: 16.0
leader:
  path: {type: figure_eight, centre_xyz_m: [0.7, 0.0, 0.4], amplitude_m: [0.3, 0.3],
         period_s: 8.0, axes: [[0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]}
follower:
  initial: elbow_up
controller: {avoidance: full_body}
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
