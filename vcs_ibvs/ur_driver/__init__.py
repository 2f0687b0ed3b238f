"""The ``ur_driver`` node's RTDE side, no ROS: ``URBridge`` and its supervised child process."""
