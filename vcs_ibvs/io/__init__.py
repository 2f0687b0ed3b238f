"""ROS 2 I/O: message <-> numpy conversions, rosbag2 MCAP bags as Jazzy writes them."""  # noqa: A005, E501
