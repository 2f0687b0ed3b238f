"""The simulation library, no ROS: the closed loop, the kinematic study's simulation, scenarios."""
