"""
The laws on the composite visual pose (eq. 18-20): the paper's sliding mode and a P-law.

Both use the task of the visual servo (:mod:`vcs_ibvs.core.servo`): dW = [X_s - X_sd,
log(R_s R_t^T)] and its exact rate, J_e = blockdiag(I, J_l^-1(log R_e)) J_img R J(q),
e_d = blockdiag(I, J_l^-1) [dX_t, R_e w_t].
"""

import numpy as np
from vcs_ibvs.core.rotations import left_jacobian_inverse
from vcs_ibvs.core.sliding_mode import SlidingModeGains, SlidingModeLaw
from vcs_ibvs.core.visual_laws.base import proportional, Task, task_condition, visual_error, \
    VisualLaw


def composite_task(inputs):
    """Return the :class:`Task` of the composite error (module docstring)."""
    ee, target = inputs.end_effector, inputs.target
    J_s = ee.jacobian @ inputs.robot_jacobian                              # eq. (18)
    error, R_e = visual_error(ee, target, inputs.offset_px)
    T = np.eye(6)
    T[3:, 3:] = left_jacobian_inverse(error[3:])
    desired_rate = T @ np.concatenate([inputs.target_rate[:3], R_e @ inputs.target_rate[3:]])
    return Task(error, T @ J_s, desired_rate, None, task_condition(J_s))


class CompositeSlidingMode(VisualLaw):
    """
    ``composite_sosm``: the adaptive second-order sliding mode of eq. (18)-(20) (the default).

    The status's ``outside_linear_zone`` is, per row, the share of its ticks with
    |S_sdelta| / epsilon > 1: where tanh(S_sdelta / epsilon) is switching rather than linear
    (the rest of the time K_2's term is a second integral gain K_2 / epsilon).
    """

    name = 'composite_sosm'

    def __init__(self, gains=None):
        self.sliding = SlidingModeLaw(gains if gains is not None else SlidingModeGains())
        self.ticks, self.outside = 0, np.zeros(6, int)

    @property
    def state(self):
        """Return the integrals and S_s(t0) of eq. (19)-(20)."""
        return self.sliding.state

    def reset(self):
        """Forget the integrals and S_s(t0) (the zone counts run on)."""
        self.sliding.reset()

    def task(self, inputs):
        """Return the composite task."""
        return composite_task(inputs)

    def reference(self, t, task, scale=1.0, integrate=True):
        """Return eq. (18)-(20)'s dq_r, why the integrals froze, S_sdelta."""
        dq_r, _, _, S_delta = self.sliding.reference(t, task.jacobian, task.error, task.rate,
                                                     task.desired_rate, scale, integrate)
        eps = self.sliding.gains.sign_epsilon
        self.ticks += 1
        self.outside += (eps > 0) & (np.abs(S_delta) > eps)
        frozen = tuple(why for why in self.sliding.state.frozen if why != 'caller')
        return dq_r, frozen, {'S_delta': S_delta}

    def linear_zone_share(self):
        """Return, per row, the share of ticks with |S_sdelta| beyond epsilon (NaN: none)."""
        return self.outside / self.ticks if self.ticks else np.full(6, np.nan)

    def status(self):
        """Return ``outside_linear_zone``: the share per row, as text."""
        return {'outside_linear_zone': ' '.join(f'{v:.3f}' for v in self.linear_zone_share())}


class CompositeProportional(VisualLaw):
    """``composite_p``: dq_r = J_e^-1 (e_d - lambda dW) on the same composite task."""

    name = 'composite_p'

    def __init__(self, gain=2.0, damping_condition=100.0):
        self.gain, self.damping_condition = float(gain), float(damping_condition)
        if not self.gain > 0:
            raise ValueError(f'gain must be positive, got {gain!r}')

    def task(self, inputs):
        """Return the composite task."""
        return composite_task(inputs)

    def reference(self, t, task, scale=1.0, integrate=True):
        """Return the P-law's dq_r (no state: nothing freezes)."""
        return proportional(task, self.gain, scale, self.damping_condition), (), {}
