"""follower_controller package of leader_follower_cell."""
