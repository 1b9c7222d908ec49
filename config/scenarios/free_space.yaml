name: free_space
description: >
  Thesis 7.1: no obstacles. A figure-eight in the y-z plane that takes the follower's
  wrist through q5 = 0 (camera axis along the forearm) over and over: det J crosses zero.
duration_s: 20.0
leader:
  path: {type: figure_eight, centre_xyz_m: [0.88, 0.0, 1.3], amplitude_m: [0.35, 0.25],
         period_s: 8.0, axes: [[0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]}
follower:
  initial: elbow_up
controller: {avoidance: full_body}
camera: {rate_hz: 30.0, latency_s: 0.02, position_noise_m: 0.0005, dropout_prob: 0.02, seed: 1}
obstacles: []
