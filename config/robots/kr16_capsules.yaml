# Collision capsules of the KR 16-2 (radii from ../shared/kr16.md, estimates).
# Each capsule is the segment between two points, each fixed in a URDF link frame
# (coordinates in that link's frame [m]), swept by a sphere of radius_m.
# Used by the controller (segment + inflated obstacle, thesis 4.2) and by the plant's
# ground-truth monitor (coal capsules). `self_pairs`: non-adjacent pairs checked for
# self collision (adjacent links share a joint and always touch).
capsules:
  - name: column          # base top -> A2 axis, turns with A1
    link_a: link_1
    point_a: [0.0, 0.0, -0.375]
    link_b: link_2
    point_b: [0.0, 0.0, 0.0]
    radius_m: 0.20
  - name: upper_arm       # A2 axis -> A3 axis
    link_a: link_2
    point_a: [0.0, 0.0, 0.0]
    link_b: link_3
    point_b: [0.0, 0.0, 0.0]
    radius_m: 0.12
  - name: forearm         # A3 axis -> wrist centre
    link_a: link_3
    point_a: [0.0, 0.0, 0.0]
    link_b: link_5
    point_b: [0.0, 0.0, 0.0]
    radius_m: 0.09
  - name: wrist           # wrist centre -> flange
    link_a: link_5
    point_a: [0.0, 0.0, 0.0]
    link_b: link_6
    point_b: [0.158, 0.0, 0.0]
    radius_m: 0.07
  - name: tool            # camera tool: flange -> 0.15 m beyond
    link_a: link_6
    point_a: [0.158, 0.0, 0.0]
    link_b: link_6
    point_b: [0.308, 0.0, 0.0]
    radius_m: 0.06
self_pairs:
  - [column, forearm]
  - [column, wrist]
  - [column, tool]
  - [upper_arm, wrist]
  - [upper_arm, tool]
