"""Calibration of a real cell: the stereo rig, the robot base and the tool marker."""
