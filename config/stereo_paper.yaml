# Satisfies the paper's assumptions (Sec. III-A): the right camera's center lies on the x axis of
# 0_w, which sits on the left optical axis at z_l = 1.25 m (the paper's placement), z_r = 1.2 m.
# The right camera looks across the workspace, 11 deg off the virtual camera's -x axis.
# Cameras: ROS camera_calibration format (one block per camera, or a path to such a file).
# Extrinsics: p_left = R_lr p_right + t_lr (t_lr = right camera center in the left frame, m).
name: paper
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
  R_lr: [[0.164398987305357, 0, -0.986393923832144], [-0, 1, 0], [0.986393923832144, 0, 0.164398987305357]]
  t_lr: [1.2, 0, 1.25]
workspace_center: [0, 0, 1.25]
virtual_camera:
  origin: paper  # paper | workspace_center | [x, y, z] in the left frame
  rotation_deg: 90  # the paper's orthogonal virtual camera
