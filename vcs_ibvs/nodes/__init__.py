"""rclpy nodes, one per file, thin: parameters, topics and timers around core objects."""
