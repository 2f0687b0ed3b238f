"""
ROS-free vision helpers for the vcs_ibvs nodes.

Nothing here imports rclpy: messages are only read through their attributes, so the
helpers are unit-tested on synthetic data.
"""
