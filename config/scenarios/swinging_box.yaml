name: swinging_box
description: >
  Thesis 6.6-6.7: a box hanging from a cable in front of the camera swings and spins; the
  reference moves up into it, so the follower must track on a moving, rotating surface
  (no front limit here: the box hangs where it would stand).
  Compare gamma_mode velocity (default) with off.
duration_s: 16.0
leader:
  path: {type: figure_eight, centre_xyz_m: [0.88, 0.0, 1.2], amplitude_m: [0.25, 0.3],
         period_s: 8.0, axes: [[0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]}
follower:
  initial: elbow_up
controller: {avoidance: end_effector, gamma_mode: velocity}
camera: {rate_hz: 30.0, latency_s: 0.02, position_noise_m: 0.0005, dropout_prob: 0.02, seed: 1}
obstacles:
  # The follower's room (thesis 7.2): floor, back and side walls, and towards the leader
  # a virtual wall (front_limit: the follower's configured workspace limit; the leader may
  # reach across it). Half-spaces: the free side is +z of the pose (outward normal); each
  # origin sits where the camera sees the plane (its pose noise acts about that point).
  - {id: 1, name: floor, shape: {type: halfspace}, motion: {type: static, position_m: [1.6, 0.0, 0.0]}}
  - {id: 3, name: back_wall, shape: {type: halfspace},
     motion: {type: static, position_m: [3.4, 0.0, 0.8], rpy_rad: [0.0, -1.5707963267948966, 0.0]}}
  - {id: 4, name: left_wall, shape: {type: halfspace},
     motion: {type: static, position_m: [1.6, -0.85, 0.8], rpy_rad: [-1.5707963267948966, 0.0, 0.0]}}
  - {id: 5, name: right_wall, shape: {type: halfspace},
     motion: {type: static, position_m: [1.6, 0.85, 0.8], rpy_rad: [1.5707963267948966, 0.0, 0.0]}}
  - {id: 20, name: hanging_box, shape: {type: box, size_m: [0.25, 0.4, 0.25]},
     motion: {type: cable_swing, pivot_m: [1.3, 0.0, 2.72], cable_length_m: 1.15,
              amplitude_rad: 0.3, swing_direction: [0.0, 1.0, 0.0], spin_rate_radps: 0.25}}
