# Cell layout, world frame: z up, floor at z = 0 [m, rad]. Both robots stand on 0.4 m
# pedestals, so their tools reach down to the floor while the columns stay clear of it.
# The leader stands at the origin facing +x; the follower faces it across a shared
# workspace 2.5 m away. Base poses: xyz [m] and rpy [rad] (fixed-axis roll, pitch, yaw).
leader:
  urdf: robots/kr16.urdf
  capsules: robots/kr16_capsules.yaml
  base_xyz_m: [0.0, 0.0, 0.4]
  base_rpy_rad: [0.0, 0.0, 0.0]
  ee_frame: tool0
follower:
  urdf: robots/kr16.urdf
  capsules: robots/kr16_capsules.yaml
  base_xyz_m: [2.5, 0.0, 0.4]
  base_rpy_rad: [0.0, 0.0, 3.141592653589793]
  ee_frame: camera
# Synchronization offset: the desired follower tool pose is T_leader_tool * T_offset.
# Here the camera sits 0.6 m out along the leader tool's z axis and looks back at it
# (rotated pi about the tool's y axis), i.e. it watches the leader's tool from 0.6 m.
sync_offset:
  xyz_m: [0.0, 0.0, 0.6]
  rpy_rad: [0.0, 3.141592653589793, 0.0]
