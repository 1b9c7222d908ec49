"""leader_sim package of leader_follower_cell."""
