# A standard parallel stereo pair: 12 cm baseline, 640x480, f about 600 px. The paper's placement
# of 0_w is singular here (z_l = 0), so 0_w is the workspace center, 1 m in front of the pair.
# Cameras: ROS camera_calibration format (one block per camera, or a path to such a file).
# Extrinsics: p_left = R_lr p_right + t_lr (t_lr = right camera center in the left frame, m).
name: parallel
left:
  image_width: 640
  image_height: 480
  camera_name: left
  camera_matrix: {rows: 3, cols: 3, data: [602.5, 0.0, 319.5, 0.0, 600.0, 239.5, 0.0, 0.0, 1.0]}
  distortion_model: plumb_bob
  distortion_coefficients: {rows: 1, cols: 5, data: [-0.12, 0.05, 0.0005, -0.0003, 0.0]}
  rectification_matrix: {rows: 3, cols: 3, data: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]}
right:
  image_width: 640
  image_height: 480
  camera_name: right
  camera_matrix: {rows: 3, cols: 3, data: [598.0, 0.0, 322.1, 0.0, 597.0, 241.7, 0.0, 0.0, 1.0]}
  distortion_model: plumb_bob
  distortion_coefficients: {rows: 1, cols: 5, data: [-0.1, 0.04, -0.0004, 0.0002, 0.0]}
  rectification_matrix: {rows: 3, cols: 3, data: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]}
extrinsics:
  R_lr: [[1, 0, 0], [0, 1, 0], [0, 0, 1]]
  t_lr: [0.12, 0, 0]
workspace_center: [0.06, 0, 1]
virtual_camera:
  origin: workspace_center  # paper | workspace_center | [x, y, z] in the left frame
  rotation_deg: 0  # chosen for this rig by the Monte-Carlo sweep (README)
