# The simulated loop (vcs_ibvs_sim and launch/sim.launch.py): one block per node, ROS 2
# parameter-file format. Empty strings select the shipped files: config/sim_scene.yaml (the
# cell) and config/stereo_paper.yaml (the rig the scene uses).
sim_arm:
  ros__parameters:
    initial_positions: [0.9077, -0.8465, 1.0484, -3.3055, -1.8368, 3.6499]  # = the scene's
    sim_rate: 1000.0
    publish_rate: 500.0
    payload_mass: 0.0
    gravity_compensation: true
    joint_loop_mode: velocity   # how the joint reference is tracked: velocity or torque (eq. 17)
    joint_loop_rate: 500.0
    gamma: 0.0
stereo_camera_sim:
  ros__parameters:
    scene_config: ''
    rate: 30.0
    supersample: 3
    target_motion: scene
stereo_tracker:
  ros__parameters:
    image_transport: raw
    role_names: [end_effector, target]
    role_ids: [1, 2]            # = the scene's marker ids
virtual_composite:
  ros__parameters:
    rig_config: ''
    angular_jacobian: exact
visual_servo_controller:
  ros__parameters:
    scene_config: ''
    start_enabled: true         # the simulation servos from the start (the node's default: false)
    control_rate: 100.0
    desired_offset_px: [118.0, 20.0, -100.0]
    stale_timeout: 0.1
