# The simulated cell's calibration (vcs_ibvs.arm.scene): what `vcs_ibvs_calibrate hand-eye`
# writes for a real cell. Poses in the left camera frame (x right, y down, z forward;
# p_left = R p + t), metres. config/sim_scene.yaml adds the simulation's target and start.
rig: stereo_paper.yaml            # relative to this file
robot_base_in_left:               # base_link z up (= -y_left), x towards the left camera
  frame: base_link                # base_link (the URDF's) | base (the UR controller's, as RTDE
                                  # and the pendant give poses: Rz(pi) from base_link)
  R: [[0.0, 1.0, 0.0], [0.0, 0.0, -1.0], [-1.0, 0.0, 0.0]]
  t: [-0.4, 0.3, 1.65]
end_effector:                     # a marker plate on the flange, facing out along tool0 z
  marker_id: 1
  side: 0.15                      # outer black border, m
  in_tool0:
    R: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
    t: [0.0, 0.0, 0.01]
