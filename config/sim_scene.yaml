# The closed-loop simulation (vcs_ibvs.arm.scene): the cell of sim_cell.yaml (a UR5 in front of
# the paper's rig) plus the simulation's target, start and offset.
# Poses in the left camera frame (x right, y down, z forward; p_left = R p + t), metres.
cell: sim_cell.yaml               # the cell calibration: rig, robot base, tool marker
target:                           # on a stand, facing halfway between the two cameras
  marker_id: 2
  side: 0.15
  R: [[0.7071067811865476, 0.0, 0.7071067811865475], [0.0, -1.0, 0.0],
      [0.7071067811865475, 0.0, -0.7071067811865476]]
  t: [-0.1956, 0.0455, 1.4834]    # where the paper's offset puts the goal at 0_w + (0.08, 0.08, 0)
  path:
    kind: static                  # static | lissajous | recorded
    amplitude: [0.06, 0.03, 0.04]     # lissajous: m
    rotation_amplitude_deg: [0.0, 8.0, 0.0]
    period_s: 12.0
    start_s: 8.0                  # still until then, so the arm first reaches it
# The start: the tool marker 0.26 m and 30 deg from its goal (reached at
# q = [0.6855, -0.8985, 1.7549, -3.998, -1.4709, 3.1416]), on the same IK branch, placed so
# that the two markers do not overlap in either image on the way and face both cameras.
initial_positions: [0.9077, -0.8465, 1.0484, -3.3055, -1.8368, 3.6499]
desired_offset_px: [118.0, 20.0, -100.0]   # the paper's: X_sd = X_s(target) + offset
