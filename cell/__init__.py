"""cell package of leader_follower_cell."""
