"""
The seam of the visual loop: what a law is given, what it returns, and what it may share.

A law is one class with three methods: :meth:`VisualLaw.task` turns a :class:`LawInput` (the
visual samples of both markers, the features if the law needs them, the robot's marker
Jacobian in 0_w and the joint state) into a :class:`Task`: its error e (m rows), its task
Jacobian J (m x 6, joint space: de/dt = J dq - e_d) and the target's part e_d;
:meth:`VisualLaw.reference` turns the task into the joint reference dq_r and its own
diagnostics; :meth:`VisualLaw.reset` forgets its state when servoing (re)starts. The
supervision is not the law's: :class:`vcs_ibvs.core.servo.VisualServo` checks staleness and
finiteness, holds on the task's condition number, carries the error forward over the
samples' age (e + J dq age), limits dq_r and forms ddq_r. No ROS here.
"""

from dataclasses import dataclass, field

import numpy as np
from vcs_ibvs.core.pbvs import fit_pose
from vcs_ibvs.core.rotations import exp_so3, log_so3
from vcs_ibvs.core.sliding_mode import equilibrate


@dataclass
class LawInput:
    """One tick's inputs: the samples (``VisualSample``), the goal offset, J in 0_w, dq."""

    t: float
    end_effector: object
    target: object
    target_rate: np.ndarray      # the target's estimated visual velocity [dX_t, w_t]
    offset_px: np.ndarray        # the goal: the target's visual pose plus this
    robot_jacobian: np.ndarray   # R6 J(q): the marker's twist [v, w] in 0_w per joint rate
    dq: np.ndarray
    features: dict = None        # role: FeatureSample (the corners), for a law that needs them


@dataclass
class FeatureSample:
    """A marker's corners: stamp (s), undistorted pixels (4, 2) in the left and right image."""

    stamp: float
    left: np.ndarray
    right: np.ndarray


@dataclass
class Task:
    """A law's task: e (m), J (m x 6) with de/dt = J dq - e_d, and what the status shows."""

    error: np.ndarray
    jacobian: np.ndarray
    desired_rate: np.ndarray
    visual_error: np.ndarray     # dW = [X_s - X_sd (px), log(R_s R_t^T)] for the status;
    #                              None: the error itself is dW
    condition: float             # of the (row-equilibrated) task Jacobian
    rate: np.ndarray = None      # J dq - e_d, set by the supervisor
    extra: dict = field(default_factory=dict)   # what the law's reference needs besides


class VisualLaw:
    """The interface (module docstring); ``needs_features``: the corners of both markers."""

    name = ''
    needs_features = False

    def reset(self):
        """Forget the law's state (servoing starts again)."""

    def task(self, inputs):
        """Return the :class:`Task` of ``inputs`` (ValueError if it cannot be formed)."""
        raise NotImplementedError

    def reference(self, t, task, scale=1.0, integrate=True):
        """
        Return (dq_r, frozen, diagnostics) for ``task``.

        ``scale`` in [0, 1]: the supervisor's slowdown; ``integrate`` False: the supervisor
        says the arm does not follow (a law with integrals does not let them grow).
        ``frozen``: why the law's integrals did not grow (a tuple of words).
        """
        raise NotImplementedError

    def status(self):
        """Return the law's figures for the controller's status, {name: value}."""
        return {}


def visual_error(end_effector, target, offset_px):
    """Return (dW, R_e): the composite error [X_s - X_t - offset, log(R_s R_t^T)], R_s R_t^T."""
    R_e = end_effector.rotation @ target.rotation.T
    return np.concatenate([end_effector.position - target.position - offset_px,
                           log_so3(R_e)]), R_e


def task_condition(J, blocks=True):
    """Return the condition number of J, each 3-row block over its norm if ``blocks``."""
    sv = np.linalg.svd(equilibrate(J)[1] if blocks else J, compute_uv=False)
    return float(sv[0] / sv[-1]) if sv[-1] > 0 else float('inf')


def damped_least_squares(J, b, damping_condition, blocks=True):
    """
    Return argmin |D (J x - b)|, damped past ``damping_condition`` (x = J^-1 b when square).

    D: each 3-row block over its norm (``blocks``, rows of mixed units) or the identity.
    """
    if blocks:
        D, Je = equilibrate(J)
        b = D * b
    else:
        Je = J
    U, sv, Vt = np.linalg.svd(Je, full_matrices=False)
    cond = float(sv[0] / sv[-1]) if sv[-1] > 0 else float('inf')
    lam2 = 0.0 if cond <= damping_condition else (sv[0] / damping_condition) ** 2
    return Vt.T @ (sv * (U.T @ b) / (sv * sv + lam2))


def proportional(task, gain, scale, damping_condition, blocks=True):
    """Return dq_r = J^-1 scale (e_d - gain e): a P-law on any task (damped, least squares)."""
    b = scale * (task.desired_rate - gain * task.error)
    return damped_least_squares(task.jacobian, b, damping_condition, blocks)


def twist_at_origin(point):
    """Return W (6x6): the twist at 0_w's origin from one at ``point`` (v_o = v_p + p x w)."""
    W = np.eye(6)
    p = np.asarray(point, float)
    W[:3, 3:] = np.array([[0.0, -p[2], p[1]], [p[2], 0.0, -p[0]], [-p[1], p[0], 0.0]])
    return W


def goal_corners(camera, corners, position, rotation, start=None, iterations=30):
    """
    Return the corners (4, 3, 0_w) of the marker ``corners`` moved to the visual pose given.

    Newton on the exact composite Jacobian, rigid moves about the corners' centre; ``start``
    (the last goal) warm-starts it with the same shape (a Kabsch fit of the corners onto it).
    ValueError if it does not converge.
    """
    P = np.asarray(corners, float)
    if start is not None:
        R, t = fit_pose(P, np.asarray(start, float))
        P = P @ R.T + t
    for _ in range(iterations):
        pose = camera.visual_pose_of_corners(P)
        e = np.concatenate([pose.position - position, log_so3(pose.rotation @ rotation.T)])
        if np.linalg.norm(e) < 1e-9:
            return P
        twist = np.linalg.solve(camera.jacobian(pose, 'exact'), -e)
        c = P.mean(axis=0)
        P = c + twist[:3] + (P - c) @ exp_so3(twist[3:]).T
    raise ValueError('the goal of the marker could not be placed (Newton did not converge)')
