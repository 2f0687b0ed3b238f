"""
The laws on the marker's corners in both images: classical stereo IBVS and PBVS.

Both triangulate the end effector's four corners (0_w) and place the same four corners at the
goal, the target's visual pose plus the offset (:func:`goal_corners`, again when the target
sample changes, warm-started from the last goal). The marker's twist is the robot's R J(q) dq
(v of the marker's centre, the origin of its frame). The target's motion is not fed forward
(e_d = 0): on a moving target both lag by its speed over lambda.
"""

import numpy as np
from vcs_ibvs.core.classical import camera_poses, stereo_features, stereo_interaction_matrix
from vcs_ibvs.core.pbvs import fit_pose
from vcs_ibvs.core.rotations import left_jacobian_inverse, log_so3
from vcs_ibvs.core.visual_laws.base import goal_corners, proportional, Task, task_condition, \
    twist_at_origin, visual_error, VisualLaw

INTERACTIONS = ('current', 'desired', 'mean')


class _CornerLaw(VisualLaw):
    """Triangulation and the goal's corners, shared by the two laws on points."""

    needs_features = True

    def __init__(self, camera, gain=2.0, damping_condition=100.0):
        self.camera = camera
        self.gain, self.damping_condition = float(gain), float(damping_condition)
        if not self.gain > 0:
            raise ValueError(f'gain must be positive, got {gain!r}')
        self.reset()

    def reset(self):
        """Forget the goal (it is placed again from the next samples)."""
        self._goal, self._goal_stamp = None, None

    def corners(self, features):
        """Return the triangulated corners of a :class:`FeatureSample`: (4, 3) in 0_w."""
        return self.camera.rig.triangulate(features.left, features.right) - \
            self.camera.origin_in_left

    def goal(self, inputs, corners):
        """Return the corners (4, 3) at the goal, placed again for a new target sample."""
        target = inputs.target
        if self._goal is None or target.stamp != self._goal_stamp:
            self._goal = goal_corners(self.camera, corners, target.position + inputs.offset_px,
                                      target.rotation, start=self._goal)
            self._goal_stamp = target.stamp
        return self._goal

    def reference(self, t, task, scale=1.0, integrate=True):
        """Return the P-law's dq_r = J^+ scale (-lambda e) (no state: nothing freezes)."""
        return proportional(task, self.gain, scale, self.damping_condition,
                            blocks=task.extra['blocks']), (), {}


class ClassicalStereo(_CornerLaw):
    """
    ``classical``: stereo IBVS, dq_r = -lambda (L W R J)^+ (s - s_d), eq. (1) re-derived.

    s: the 16 pixels of the four corners in both images; L: the stacked interaction matrix
    (:func:`stereo_interaction_matrix`) at the current depths (``interaction='current'``), at
    the goal's (``'desired'``) or their mean matrix (``'mean'``); W moves the marker's twist
    from its centre to 0_w's origin.
    """

    name = 'classical'

    def __init__(self, camera, gain=2.0, interaction='current', damping_condition=100.0):
        if interaction not in INTERACTIONS:
            raise ValueError(f'interaction {interaction!r} not in {INTERACTIONS}')
        self.interaction = interaction
        super().__init__(camera, gain, damping_condition)

    def project(self, points):
        """Return s (16) of corners (4, 3) in 0_w: ideal pixels in both images."""
        rig = self.camera.rig
        (_, t_l), (R_r, t_r) = camera_poses(rig, self.camera.origin_in_left)
        return stereo_features(rig.left.project(points + t_l, distort=False),
                               rig.right.project(points @ R_r.T + t_r, distort=False))

    def task(self, inputs):
        """Return the point task: s - s_d (px) and its Jacobian."""
        features = inputs.features['end_effector']
        P = self.corners(features)
        P_d = self.goal(inputs, P)
        rig, origin = self.camera.rig, self.camera.origin_in_left
        L = {'current': lambda: stereo_interaction_matrix(rig, origin, P),
             'desired': lambda: stereo_interaction_matrix(rig, origin, P_d),
             'mean': lambda: 0.5 * (stereo_interaction_matrix(rig, origin, P)
                                    + stereo_interaction_matrix(rig, origin, P_d))
             }[self.interaction]()
        J = L @ twist_at_origin(P.mean(axis=0)) @ inputs.robot_jacobian
        error = stereo_features(features.left, features.right) - self.project(P_d)
        dW = visual_error(inputs.end_effector, inputs.target, inputs.offset_px)[0]
        return Task(error, J, np.zeros(len(error)), dW, task_condition(J, blocks=False),
                    extra={'blocks': False})


class PositionBased(_CornerLaw):
    """
    ``pbvs``: dq_r = -lambda J^-1 [c - c_d, log(R R_d^T)] on the triangulated marker poses.

    c, c_d: the centres of the corners and of the goal's; R R_d^T: the rotation that turns the
    goal's corners into the current ones (a Kabsch fit); J = blockdiag(I, J_l^-1) R J(q).
    """

    name = 'pbvs'

    def task(self, inputs):
        """Return the pose task, m and rad, and its Jacobian."""
        P = self.corners(inputs.features['end_effector'])
        P_d = self.goal(inputs, P)
        c, c_d = P.mean(axis=0), P_d.mean(axis=0)
        R = fit_pose(P_d - c_d, P - c)[0]
        error = np.concatenate([c - c_d, log_so3(R)])
        T = np.eye(6)
        T[3:, 3:] = left_jacobian_inverse(error[3:])
        J = T @ inputs.robot_jacobian
        dW = visual_error(inputs.end_effector, inputs.target, inputs.offset_px)[0]
        return Task(error, J, np.zeros(6), dW, task_condition(J), extra={'blocks': True})
