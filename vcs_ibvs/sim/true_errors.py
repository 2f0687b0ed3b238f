"""
The true errors of a simulated exposure, from the camera simulator's ground-truth marker poses.

The visual error dW of exact corners through the scene's composite camera, and the Cartesian
error of the tool marker against the pose whose visual pose is the goal (Fig. 4 and 6 of the
paper plot these). ``vcs_ibvs_sim`` reports them live, the run report from a recorded bag.
"""

import numpy as np
from vcs_ibvs.core.composite import VirtualCompositeCamera
from vcs_ibvs.core.marker import Marker
from vcs_ibvs.core.rotations import log_so3
from vcs_ibvs.sim.closed_loop import GoalPoses


class TrueErrors:
    """
    The true errors of one exposure from the camera simulator's ground-truth marker poses.

    ``poses`` is {role: (t, R)} as ``/vcs/ground_truth/<role>`` carries them (t from the
    composite camera's origin, in the left camera's axes). ``offset_px`` is the controller's
    desired offset (default: the scene's).
    """

    def __init__(self, scene, offset_px=None):
        self.camera = VirtualCompositeCamera.from_yaml(scene.rig_file)
        self.offset_px = np.asarray(scene.desired_offset_px if offset_px is None
                                    else offset_px, float)
        self.sides = {'end_effector': scene.end_effector_side, 'target': scene.target_side}
        self.goals = GoalPoses(self.camera, self.offset_px)

    def markers(self, poses):
        """Return {role: Marker} in the left camera frame."""
        origin = self.camera.origin_in_left
        return {r: Marker(0, side, poses[r][1], poses[r][0] + origin)
                for r, side in self.sides.items()}

    def visual(self, poses):
        """Return dW = [X_s - X_sd (px), log(R_s R_sd^T) (rad)] of the exact corners."""
        origin = self.camera.origin_in_left
        v = {r: self.camera.visual_pose_of_corners(m.corners() - origin)
             for r, m in self.markers(poses).items()}
        return np.concatenate([
            v['end_effector'].position - v['target'].position - self.offset_px,
            log_so3(v['end_effector'].rotation @ v['target'].rotation.T)])

    def cartesian(self, poses):
        """Return the tool marker's [position (m), log rotation (rad)] from its goal pose."""
        markers = self.markers(poses)
        R_g, t_g = self.goals(markers['target'])
        ee = markers['end_effector']
        return np.concatenate([ee.t - t_g, log_so3(ee.R @ R_g.T)])


def norms(error):
    """Return (|position| px, rotation angle deg) of a visual error dW."""
    return float(np.linalg.norm(error[:3])), float(np.degrees(np.linalg.norm(error[3:])))
