"""
The UR5 from the ``example-robot-data`` wheel in Pinocchio.

Kinematics of a marker on tool0, the geometric Jacobian, dynamics, and the regressor of the
paper's eq. (17).

Twists follow the core's convention: [v, w] in the base frame, v the velocity of the marker
origin (Pinocchio's LOCAL_WORLD_ALIGNED frame Jacobian).
"""

import glob
import os
import sysconfig

import numpy as np
import pinocchio as pin

JOINT_NAMES = ('shoulder_pan_joint', 'shoulder_lift_joint', 'elbow_joint', 'wrist_1_joint',
               'wrist_2_joint', 'wrist_3_joint')
PARAMETERS_PER_BODY = 10  # mass, first moments, inertia (Pinocchio's dynamic parameters)
# The UR controller's Base frame (RTDE TCP poses, the pendant) in the URDF's base_link: the
# fixed joint base_link-base_fixed_joint of ur_description, rpy 0 0 pi, xyz 0 0 0.
BASE_IN_BASE_LINK = np.diag([-1.0, -1.0, 1.0])


def ur5_urdf():
    """Return the path of ur5_robot.urdf shipped by the example-robot-data wheel."""
    roots = {sysconfig.get_path('purelib'), sysconfig.get_path('platlib')}
    for root in roots:
        pattern = os.path.join(root, 'cmeel.prefix', 'share', 'example-robot-data', 'robots',
                               'ur_description', 'urdf', 'ur5_robot.urdf')
        found = glob.glob(pattern)
        if found:
            return found[0]
    raise FileNotFoundError('ur5_robot.urdf not found: is the example-robot-data wheel '
                            f'installed? (looked under {sorted(roots)})')


class UR5Model:
    """
    UR5 kinematics and dynamics with a ``marker`` frame fixed to ``tool0``.

    ``marker_in_tool0`` is a 4x4 transform (the marker's pose in tool0). ``payload`` is
    (mass kg, centre of mass (3,) in the wrist_3 frame, m) added to the last link, e.g. for a
    simulated arm whose payload the controller does not know. ``kinematic_error`` (a
    :class:`~vcs_ibvs.arm.kinematic_error.KinematicError`) makes it a real arm's kinematics
    (joint placements and zeros off the URDF's). Work buffers are Pinocchio's ``data``; the
    model itself is not changed after construction.
    """

    def __init__(self, marker_in_tool0=None, urdf=None, payload=None, kinematic_error=None):
        self.model = pin.buildModelFromUrdf(urdf or ur5_urdf())
        if kinematic_error is not None:
            kinematic_error.apply(self.model)
        if payload is not None:
            mass, com = float(payload[0]), np.asarray(payload[1], float)
            if not mass >= 0 or com.shape != (3,) or not np.all(np.isfinite(com)):
                raise ValueError('payload must be (mass >= 0, centre of mass (3,))')
            point = pin.Inertia(mass, com, np.eye(3) * 1e-6 * max(mass, 1e-9))
            self.model.inertias[6] = self.model.inertias[6] + point
        names = tuple(self.model.names[1:])
        if names != JOINT_NAMES:
            raise ValueError(f'unexpected UR5 joints {names}')
        T = np.eye(4) if marker_in_tool0 is None else np.asarray(marker_in_tool0, float)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise ValueError('marker_in_tool0 must be a finite 4x4 transform')
        tool0 = self.tool0 = self.model.getFrameId('tool0')
        parent = self.model.frames[tool0]
        placement = parent.placement * pin.SE3(T[:3, :3], T[:3, 3])
        self.marker = self.model.addFrame(pin.Frame('marker', parent.parentJoint, tool0,
                                                    placement, pin.FrameType.OP_FRAME))
        self.data = self.model.createData()
        self.lower = self.model.lowerPositionLimit.copy()
        self.upper = self.model.upperPositionLimit.copy()
        self.velocity_limit = self.model.velocityLimit.copy()
        self.effort_limit = self.model.effortLimit.copy()

    @property
    def parameters(self):
        """Return the 60 dynamic parameters Theta (10 per link, Pinocchio's order)."""
        return np.concatenate([self.model.inertias[i].toDynamicParameters()
                               for i in range(1, self.model.njoints)])

    def marker_pose(self, q):
        """Return (R, p): the marker's orientation and position in the base frame."""
        pin.framesForwardKinematics(self.model, self.data, _q(q))
        M = self.data.oMf[self.marker]
        return M.rotation.copy(), M.translation.copy()

    def tool_position(self, q):
        """Return the position of tool0 (the flange) in the base frame (m)."""
        pin.framesForwardKinematics(self.model, self.data, _q(q))
        return self.data.oMf[self.tool0].translation.copy()

    def jacobian(self, q):
        """Return the 6x6 geometric Jacobian J(q): [v of the marker origin, w], base frame."""
        return pin.computeFrameJacobian(self.model, self.data, _q(q), self.marker,
                                        pin.LOCAL_WORLD_ALIGNED).copy()

    def mass_matrix(self, q):
        """Return M(q)."""
        M = pin.crba(self.model, self.data, _q(q))
        return np.triu(M) + np.triu(M, 1).T

    def gravity(self, q):
        """Return the gravity torque g(q)."""
        return pin.computeGeneralizedGravity(self.model, self.data, _q(q)).copy()

    def inverse_dynamics(self, q, dq, ddq):
        """Return M(q) ddq + C(q, dq) dq + g(q) (RNEA)."""
        return pin.rnea(self.model, self.data, _q(q), _q(dq), _q(ddq)).copy()

    def forward_dynamics(self, q, dq, tau):
        """Return ddq = M^-1 (tau - C dq - g) (ABA)."""
        return pin.aba(self.model, self.data, _q(q), _q(dq), _q(tau)).copy()

    def regressor(self, q, dq, dq_r, ddq_r):
        """
        Return Y_r (6x60) with Y_r Theta = M(q) ddq_r + C(q, dq) dq_r + g(q), eq. (17).

        Pinocchio's regressor Y(q, v, a) gives M a + C(q, v) v + g. C(q, a) b is bilinear and,
        with Christoffel symbols, symmetric in (a, b), so by polarisation
        C(q, dq) dq_r = [h(dq + dq_r) - h(dq - dq_r)] / 4 with h(v) = C(q, v) v, where g
        cancels: Y_r = Y(q, 0, ddq_r) + [Y(q, dq + dq_r, 0) - Y(q, dq - dq_r, 0)] / 4.
        """
        q, dq, dq_r, ddq_r = (_q(x) for x in (q, dq, dq_r, ddq_r))
        zero = np.zeros(6)
        Y = pin.computeJointTorqueRegressor
        base = Y(self.model, self.data, q, zero, ddq_r).copy()
        plus = Y(self.model, self.data, q, dq + dq_r, zero).copy()
        minus = Y(self.model, self.data, q, dq - dq_r, zero).copy()
        return base + 0.25 * (plus - minus)

    def coriolis_matrix(self, q, dq):
        """Return C(q, dq) of the Christoffel form (so dM/dt - 2 C is skew-symmetric)."""
        return pin.computeCoriolisMatrix(self.model, self.data, _q(q), _q(dq)).copy()


def _q(x):
    arr = np.asarray(x, float)
    if arr.shape != (6,) or not np.isfinite(arr).all():  # the method: a quarter of np.all's cost
        raise ValueError(f'joint vectors must be 6 finite values, got {arr!r}')
    return arr
