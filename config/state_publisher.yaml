# cell_state_publisher (cell/state_publisher_node.py): robot_state_publisher for both arms.
# Defaults and validation: cell.core.robot_state.StatePublisherConfig.
/**:
  ros__parameters:
    cell_config: cell.yaml               # arms' URDFs and base poses (relative to config/)
    frame_prefixes: [leader/, follower/]  # tf prefix of each arm's links (leader, follower)
    world_frame: world                   # the fixed frame both bases stand in
    publish_frequency_hz: 50.0           # highest /tf rate per arm, by joint-state stamp; 0 = all
    diagnostics_period_s: 1.0
