# A real cell (launch/ur.launch.py's default): two cameras, a UR5 through ur_rtde. Safe start:
# servoing is DISABLED until you enable it, and joints are limited to 0.2 rad/s:
#   ros2 service call /visual_servo_controller/enable std_srvs/srv/SetBool "{data: true}"
# (false holds again). Raise max_joint_velocity only once the loop is proven on your cell.
# The rig and scene files come from the launch's rig:= and scene:= arguments (the output of
# vcs_ibvs_calibrate); see docs/running_on_your_cell.md.
ur_driver:
  ros__parameters:
    joint_loop_mode: velocity   # torque needs PolyScope >= 5.26
    max_joint_velocity: 0.2     # the driver's own clamp, rad/s, whatever the controller sends
    watchdog_frequency: 10.0
stereo_tracker:
  ros__parameters:
    image_transport: raw
    role_names: [end_effector, target]
    role_ids: [1, 2]
    # Two free-running (unsynchronised) cameras never give equal stamps: pair images up to
    # 17 ms apart, half the frame interval at 30 fps, so every frame finds its partner. The
    # price is up to 17 ms of skew between the views (1.7 mm at 0.1 m/s); hardware-triggered
    # cameras with equal stamps want 0.0.
    sync_slop: 0.017
virtual_composite:
  ros__parameters:
    angular_jacobian: exact
visual_servo_controller:
  ros__parameters:
    start_enabled: false        # servo only after the enable service is called
    max_joint_velocity: 0.2     # rad/s, every joint
    max_joint_acceleration: 1.0
    control_rate: 100.0
    stale_timeout: 0.1
    desired_offset_px: [118.0, 20.0, -100.0]   # X_sd = X_s(target) + offset: set yours
