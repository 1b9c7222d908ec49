name: room_ee_ttc
description: >
  Thesis fig. 7.5: the room of room_ee with the time-to-collision field; the reference
  moves down through the floor and back up. The thesis avoided with the end effector
  only; the real KR 16-2's wrist (link_4/link_5 meshes) then reaches the floor 35 mm
  deep while the camera stays 47 mm above it, so here every capsule avoids (position
  part of the mapped force: full_body_position).
duration_s: 16.0
leader:
  path: {type: line, start_xyz_m: [0.9, 0.1, 1.2], end_xyz_m: [0.9, 0.1, -0.1],
         travel_s: 4.0, mode: back_and_forth}
follower:
  initial: elbow_up
controller: {avoidance: full_body_position, field_default: ttc}
camera: {rate_hz: 30.0, latency_s: 0.02, position_noise_m: 0.0005, dropout_prob: 0.02, seed: 1}
obstacles:
  # The follower's room (thesis 7.2): floor, back and side walls, and towards the leader
  # a virtual wall (front_limit: the follower's configured workspace limit; the leader may
  # reach across it). Half-spaces: the free side is +z of the pose (outward normal); each
  # origin sits where the camera sees the plane (its pose noise acts about that point).
  - {id: 1, name: floor, shape: {type: halfspace}, motion: {type: static, position_m: [1.6, 0.0, 0.0]}, field: ttc}
  - {id: 2, name: front_limit, shape: {type: halfspace},
     motion: {type: static, position_m: [1.2, 0.0, 0.8], rpy_rad: [0.0, 1.5707963267948966, 0.0]}, field: ttc}
  - {id: 3, name: back_wall, shape: {type: halfspace},
     motion: {type: static, position_m: [3.4, 0.0, 0.8], rpy_rad: [0.0, -1.5707963267948966, 0.0]}, field: ttc}
  - {id: 4, name: left_wall, shape: {type: halfspace},
     motion: {type: static, position_m: [1.6, -0.85, 0.8], rpy_rad: [-1.5707963267948966, 0.0, 0.0]}, field: ttc}
  - {id: 5, name: right_wall, shape: {type: halfspace},
     motion: {type: static, position_m: [1.6, 0.85, 0.8], rpy_rad: [1.5707963267948966, 0.0, 0.0]}, field: ttc}
