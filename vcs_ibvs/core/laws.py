"""
Kinematic P-laws of Sec. IV-A: u = -lambda J^-1 e for the composite model, classical IBVS, PBVS.

Each law measures a :class:`StereoObservation` (the marker's four corners in both cameras,
undistorted pixels, ArUco order), forms its error against the desired observation and returns
the object's twist [v, w] in 0_w, v being the velocity of the marker center p4. The law never
knows where the observation came from, so one law serves the simulations and the nodes.
"""

from dataclasses import dataclass

import numpy as np
from vcs_ibvs.core import classical
from vcs_ibvs.core.composite import ANGULAR_MODES, paper_points, VirtualCompositeCamera
from vcs_ibvs.core.pbvs import fit_pose
from vcs_ibvs.core.rotations import log_so3, orientation_error, zyz_rate_matrix
from vcs_ibvs.core.validation import as_array, SingularConfigurationError

ORIENTATION_ERRORS = ('zyz', 'axis_angle')
CLASSICAL_INVERSES = ('mean_matrix', 'mean_pinv', 'current', 'desired')


@dataclass(frozen=True)
class StereoObservation:
    """Four marker corners in the left and right images: undistorted pixels, (4, 2) each."""

    left: np.ndarray
    right: np.ndarray

    def __post_init__(self):
        object.__setattr__(self, 'left', as_array(self.left, (4, 2), 'observation.left'))
        object.__setattr__(self, 'right', as_array(self.right, (4, 2), 'observation.right'))


def condition_number(J):
    """Return the 2-norm condition number of J (inf when singular)."""
    sv = np.linalg.svd(J, compute_uv=False)
    return float(sv[0] / sv[-1]) if sv[-1] > 0 else float('inf')


class KinematicLaw:
    """
    Shared P-law loop: measure, error against the desired measurement, solve, scale by -gain.

    Subclasses define ``measure(obs)``, ``error(m, m_d)`` and ``solve(m, m_d, e)``.
    ``last_error`` and ``last_condition`` keep the latest figures for logs and plots.
    """

    def __init__(self, gain=1.0, max_condition=1e8):
        self.gain = float(gain)
        if not self.gain > 0:
            raise ValueError(f'gain must be positive, got {gain!r}')
        self.max_condition = float(max_condition)
        self.desired = None
        self.last_error = None
        self.last_condition = None

    def set_desired(self, observation):
        """Store the desired measurement, from the desired images."""
        self.desired = self.measure(observation)

    def command(self, observation):
        """Return the 6-D object twist [v, w] in 0_w (v of the marker center)."""
        if self.desired is None:
            raise RuntimeError('set_desired() must be called before command()')
        m = self.measure(observation)
        e = self.error(m, self.desired)
        self.last_error = e
        return -self.gain * self.solve(m, self.desired, e)

    def checked_solve(self, J, e):
        """Return J^-1 e (least squares for tall J), refusing a near-singular J."""
        self.last_condition = condition_number(J)
        if self.last_condition > self.max_condition:
            raise SingularConfigurationError(
                f'Jacobian condition number {self.last_condition:.3g} exceeds '
                f'{self.max_condition:.3g}')
        return np.linalg.lstsq(J, e, rcond=None)[0]


class CompositeLaw(KinematicLaw):
    """
    u = -lambda (J_img^0)^-1 dW_s of Sec. IV-A.2 on the virtual composite model.

    ``angular_jacobian``: 'paper' (eq. 12) or 'exact'. ``orientation_error``: 'zyz'
    (the paper: B(s) times the wrapped ZYZ difference, eq. 14) or 'axis_angle'
    (log(R_s R_sd^T), defined everywhere except at a half turn).
    """

    def __init__(self, camera, gain=1.0, angular_jacobian='exact',
                 orientation_error='axis_angle', max_condition=1e8):
        super().__init__(gain, max_condition)
        if not isinstance(camera, VirtualCompositeCamera):
            raise ValueError('camera must be a VirtualCompositeCamera')
        if angular_jacobian not in ANGULAR_MODES:
            raise ValueError(f'angular_jacobian {angular_jacobian!r} not in {ANGULAR_MODES}')
        if orientation_error not in ORIENTATION_ERRORS:
            raise ValueError(f'orientation_error {orientation_error!r} not in '
                             f'{ORIENTATION_ERRORS}')
        self.camera = camera
        self.angular_jacobian = angular_jacobian
        self.orientation_error = orientation_error

    def measure(self, observation):
        return self.camera.visual_pose(observation.left, observation.right)

    def error(self, m, m_d):
        e = np.empty(6)
        e[:3] = m.position - m_d.position
        if self.orientation_error == 'zyz':
            e[3:] = zyz_rate_matrix(m.zyz) @ orientation_error(m.rotation, m_d.rotation, 'zyz')
        else:
            e[3:] = log_so3(m.rotation @ m_d.rotation.T)
        return e

    def solve(self, m, m_d, e):
        return self.checked_solve(self.camera.jacobian(m, self.angular_jacobian), e)


class ClassicalLaw(KinematicLaw):
    """
    u = -lambda L^+ (s - s_d) of Sec. IV-A.1 on the 16 stereo features of p1..p4.

    Depths come from stereo triangulation. ``inverse``: 'mean_matrix' (pinv of
    (L + L_d)/2), 'mean_pinv' ((pinv L + pinv L_d)/2), 'current' or 'desired'.
    ``lever_arm=False`` is the ablation that drops S(t) R from each camera's twist map.
    """

    def __init__(self, rig, origin_in_left, gain=1.0, inverse='mean_matrix', lever_arm=True,
                 max_condition=1e8):
        super().__init__(gain, max_condition)
        if inverse not in CLASSICAL_INVERSES:
            raise ValueError(f'inverse {inverse!r} not in {CLASSICAL_INVERSES}')
        self.rig = rig
        self.origin_in_left = as_array(origin_in_left, (3,), 'origin_in_left')
        self.inverse = inverse
        self.lever_arm = lever_arm

    def measure(self, observation):
        pl, pr = paper_points(observation.left), paper_points(observation.right)
        points = self.rig.triangulate(pl, pr) - self.origin_in_left
        L = classical.stereo_interaction_matrix(self.rig, self.origin_in_left, points,
                                                self.lever_arm)
        return classical.stereo_features(pl, pr), points, L

    def error(self, m, m_d):
        return m[0] - m_d[0]

    def solve(self, m, m_d, e):
        L, L_d = m[2], m_d[2]
        if self.inverse == 'mean_pinv':
            self.last_condition = max(condition_number(L), condition_number(L_d))
            if self.last_condition > self.max_condition:
                raise SingularConfigurationError(
                    f'interaction matrix condition number {self.last_condition:.3g} exceeds '
                    f'{self.max_condition:.3g}')
            u = classical.mean_pseudo_inverse(L, L_d) @ e
        else:
            J = {'mean_matrix': 0.5 * (L + L_d), 'current': L, 'desired': L_d}[self.inverse]
            u = self.checked_solve(J, e)
        return classical.twist_at_point(u, m[1][3])


class PBVSLaw(KinematicLaw):
    """
    u = -lambda [p - p_d, log(R R_d^T)]: pose from triangulated corners and a Kabsch fit.

    ``model`` holds the marker's four corners in its own frame (ArUco order, centered).
    """

    def __init__(self, rig, origin_in_left, model, gain=1.0):
        super().__init__(gain)
        self.rig = rig
        self.origin_in_left = as_array(origin_in_left, (3,), 'origin_in_left')
        self.model = as_array(model, (4, 3), 'model')

    def measure(self, observation):
        points = self.rig.triangulate(observation.left, observation.right)
        return fit_pose(self.model, points - self.origin_in_left)

    def error(self, m, m_d):
        return np.concatenate([m[1] - m_d[1], log_so3(m[0] @ m_d[0].T)])

    def solve(self, m, m_d, e):
        self.last_condition = 1.0
        return e
