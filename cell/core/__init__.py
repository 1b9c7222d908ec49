"""Pure core of cell: numpy, pinocchio, coal, yaml only (no rclpy, no messages)."""
