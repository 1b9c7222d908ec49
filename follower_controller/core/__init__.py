"""Pure core of follower_controller: numpy, pinocchio, coal, yaml only (no rclpy, no messages)."""
