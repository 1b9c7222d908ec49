name: room_ee
description: >
  Thesis 7.2, fig. 7.4: four walls and the floor, end effector only, distance field. The
  operator backs the leader off (the camera reference goes through the front limit) and
  down: the follower slides along the limit and keeps synchronizing in the free
  directions.
duration_s: 20.0
leader:
  # The operator backs off and down: the camera reference goes through the front
  # limit while it slides down, then comes back (free directions: y and z).
  path: {type: line, start_xyz_m: [0.9, 0.0, 1.0], end_xyz_m: [0.65, 0.0, 0.7],
         travel_s: 4.0, mode: back_and_forth}
follower:
  initial: elbow_up
controller: {avoidance: end_effector, field_default: distance, gamma_mode: 'off'}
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
