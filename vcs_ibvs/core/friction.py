"""
The joint friction columns of eq. (17)'s regressor: viscous and Coulomb, per joint.

Eq. (17)'s Y_r Theta holds the rigid-body dynamics only; a joint's friction that the robot
does not cancel itself then ends up in Theta's inertial part (a first moment of link 6 grew
16-fold on wrist 3's 0.16 N m of Coulomb friction). With these columns beside Y_r the
friction has its own parameters, Theta_f = [f_v (6), f_c (6)]:

  Y_f(dq_r) Theta_f = f_v dq_r + f_c tanh(dq_r / speed),

the feed-forward of the joint loop, adapted by the same law, dTheta/dt = -Gamma Y^T S_q.
"""

import numpy as np

FRICTION_PARAMETERS = 12   # viscous and Coulomb, per joint


def friction_regressor(dq_r, speed):
    """Return Y_f (6x12) = [diag(dq_r), diag(tanh(dq_r / speed))] for the reference dq_r."""
    dq_r = np.asarray(dq_r, float)
    return np.hstack([np.diag(dq_r), np.diag(np.tanh(dq_r / speed))])


def friction_status(viscous, coulomb):
    """Return a status's friction figures: {'friction_viscous': [6], 'friction_coulomb': [6]}."""
    return {name: [round(float(v), 4) for v in values]
            for name, values in (('friction_viscous', viscous), ('friction_coulomb', coulomb))}
