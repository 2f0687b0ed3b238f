"""
Kinematic P-laws of Sec. IV-A: u = -lambda J^-1 e for the composite model, classical IBVS, PBVS.

Each law measures a :class:`StereoObservation` (the marker's four corners in both cameras,
undistorted pixels, ArUco order), forms its error against the desired observation and returns
the object's twist [v, w] in 0_w, v being the velocity of the marker center p4. The law never
knows where the observation came from, so one law serves the simulations and the nodes.
Observations may carry a batch in leading dimensions; the law then returns a batch of twists.
"""

from dataclasses import dataclass, fields, is_dataclass, replace

import numpy as np
from vcs_ibvs.core import classical
from vcs_ibvs.core.composite import ANGULAR_MODES, paper_points, VirtualCompositeCamera
from vcs_ibvs.core.pbvs import fit_pose
from vcs_ibvs.core.rotations import log_so3, orientation_error, zyz_rate_matrix
from vcs_ibvs.core.validation import as_array, as_batch, first_index, SingularConfigurationError

ORIENTATION_ERRORS = ('zyz', 'axis_angle')
CLASSICAL_INVERSES = ('mean_matrix', 'mean_pinv', 'current', 'desired')


@dataclass(frozen=True)
class StereoObservation:
    """Four marker corners in the left and right images: undistorted pixels, (..., 4, 2) each."""

    left: np.ndarray
    right: np.ndarray

    def __post_init__(self):
        left = as_batch(self.left, (4, 2), 'observation.left')
        right = as_batch(self.right, (4, 2), 'observation.right')
        if left.shape != right.shape:
            raise ValueError(f'observation.left {left.shape} and .right {right.shape} differ')
        object.__setattr__(self, 'left', left)
        object.__setattr__(self, 'right', right)


def condition_number(J):
    """
    Return the 2-norm condition number of J, (...) for a batch (inf where singular).

    From the eigenvalues of J^T J (several times cheaper than an SVD in batches); reliable
    up to about 1e7, beyond which it only says "huge", which is all a guard needs.
    """
    lam = np.linalg.eigvalsh(np.swapaxes(J, -1, -2) @ J)
    with np.errstate(divide='ignore', invalid='ignore'):
        cond = np.where(lam[..., 0] > 0, np.sqrt(lam[..., -1] / lam[..., 0]), np.inf)
    return float(cond) if cond.ndim == 0 else cond


def least_squares(J, e):
    """Return argmin |J x - e| for tall J of full column rank, batched (normal equations)."""
    Jt = np.swapaxes(J, -1, -2)
    return np.linalg.solve(Jt @ J, Jt @ e[..., None])[..., 0]


def select(measurement, index):
    """Return the batch entries ``index`` of a measurement (a dataclass or tuple of arrays)."""
    if is_dataclass(measurement):
        return replace(measurement, **{f.name: getattr(measurement, f.name)[index]
                                       for f in fields(measurement)})
    return tuple(x[index] for x in measurement)


class KinematicLaw:
    """
    Shared P-law loop: measure, error against the desired measurement, solve, scale by -gain.

    Subclasses define ``measure(obs)``, ``error(m, m_d)`` and ``solve(m, m_d, e)``.
    ``last_error`` and ``last_condition`` keep the latest figures for logs and plots.
    """

    def __init__(self, gain=1.0, max_condition=1e6):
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

    def command(self, observation, desired=None):
        """
        Return the 6-D object twist [v, w] in 0_w (v of the marker center), (..., 6).

        ``desired`` overrides the stored desired measurement (e.g. a subset of a batch).
        """
        desired = self.desired if desired is None else desired
        if desired is None:
            raise RuntimeError('set_desired() must be called before command()')
        m = self.measure(observation)
        e = self.error(m, desired)
        self.last_error = e
        return -self.gain * self.solve(m, desired, e)

    def check_condition(self, cond):
        """Store the condition number(s) and refuse any above ``max_condition``."""
        self.last_condition = cond
        bad = np.asarray(cond) > self.max_condition
        if bad.any():
            where = f' (batch entry {first_index(bad)})' if bad.ndim else ''
            worst = float(np.max(cond))
            raise SingularConfigurationError(
                f'Jacobian condition number {worst:.3g} exceeds {self.max_condition:.3g}{where}')

    def checked_solve(self, J, e):
        """Return J^-1 e (least squares for tall J), refusing a near-singular J."""
        self.check_condition(condition_number(J))
        if J.shape[-1] == J.shape[-2]:
            return np.linalg.solve(J, e[..., None])[..., 0]
        return least_squares(J, e)


class CompositeLaw(KinematicLaw):
    """
    u = -lambda (J_img^0)^-1 dW_s of Sec. IV-A.2 on the virtual composite model.

    ``angular_jacobian``: 'paper' (eq. 12) or 'exact'. ``orientation_error``: 'zyz'
    (the paper: B(s) times the wrapped ZYZ difference, eq. 14) or 'axis_angle'
    (log(R_s R_sd^T), defined everywhere except at a half turn).
    """

    def __init__(self, camera, gain=1.0, angular_jacobian='exact',
                 orientation_error='axis_angle', max_condition=1e6):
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
        if self.orientation_error == 'zyz':
            d = orientation_error(m.rotation, m_d.rotation, 'zyz')
            e_w = (zyz_rate_matrix(m.zyz) @ d[..., None])[..., 0]
        else:
            e_w = log_so3(m.rotation @ np.swapaxes(m_d.rotation, -1, -2))
        return np.concatenate([m.position - m_d.position, e_w], axis=-1)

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
                 max_condition=1e6):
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
            self.check_condition(np.maximum(condition_number(L), condition_number(L_d)))
            u = 0.5 * (least_squares(L, e) + least_squares(L_d, e))  # mean of pinv's, applied
        else:
            J = {'mean_matrix': 0.5 * (L + L_d), 'current': L, 'desired': L_d}[self.inverse]
            u = self.checked_solve(J, e)
        return classical.twist_at_point(u, m[1][..., 3, :])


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
        return np.concatenate([m[1] - m_d[1], log_so3(m[0] @ np.swapaxes(m_d[0], -1, -2))],
                              axis=-1)

    def solve(self, m, m_d, e):
        self.last_condition = np.ones(e.shape[:-1])
        return e
