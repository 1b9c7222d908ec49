"""Pure core of plant_sim: numpy, pinocchio, coal, yaml only (no rclpy, no messages)."""
