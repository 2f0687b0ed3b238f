# The simulation of Sec. IV-A: a square driven from a start pose to a goal pose, both given in
# the paper's world frame W. The paper does not say where W sits relative to the rig; here W
# has 0_w's axes (the left camera's) and its origin is placed so that the midpoint of start and
# goal, W (0.4, 0.6, 1.25) m, is 0_w's origin: start and goal are then -/+ (0.2, 0.1, 0.25) m
# about 0_w, 1.0 m and 1.5 m in front of the left camera.
rig: stereo_paper.yaml          # relative to this file
world_in_0w:
  R: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
  t: [-0.4, -0.6, -1.25]        # W's origin in 0_w, metres: p_0w = R p_W + t
start:
  position: [0.2, 0.5, 1.0]     # W, metres
  zyz_deg: [0.0, 0.0, 0.0]      # R = Rz(phi) Ry(theta) Rz(psi)
goal:
  position: [0.6, 0.7, 1.5]
  zyz_deg: [-140.0, -30.0, -20.0]
square_side: 0.1                # metres (not given in the paper)
