"""Pure core of leader_sim: numpy, pinocchio, coal, yaml only (no rclpy, no messages)."""
