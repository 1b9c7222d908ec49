name: room_ee
description: >
  Thesis 7.2, fig. 7.4: four walls and the floor, end effector only, distance field. The
  operator backs the leader off (the camera reference goes through the glass) and down (the
  reference goes into the floor): the follower slides along them and keeps synchronizing in
  the free directions.
duration_s: 20.0
leader:
  path: {type: figure_eight, centre_xyz_m: [0.75, 0.0, 0.45], amplitude_m: [0.3, 0.35],
         period_s: 10.0, axes: [[1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]}
follower:
  initial: elbow_up
controller: {avoidance: end_effector, field_default: distance}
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
