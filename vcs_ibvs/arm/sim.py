"""
An arm simulator: UR5 forward dynamics stepped at a fixed rate, in torque or velocity mode.

Torque mode applies the commanded joint torques (clipped to the effort limits) and viscous
friction through ABA, then Coulomb friction as a velocity-level stick-slip step, both less
the fraction the robot's own controller compensates (``friction_compensation``, as a UR's
directTorque does); with ``gravity_compensation`` the gravity torque of the robot's own model
is added to the command (a UR adds it; an unknown payload is not in it). Velocity mode
approximates a UR's own joint-velocity loop: the joint acceleration follows
``velocity_gain (dq_cmd - dq)``, limited to ``acceleration_limit``, the inner loop
compensating the arm's own dynamics and friction. ``stop(deceleration)`` is the velocity
mode with its reference ramped from the current speed to zero at ``deceleration`` (a UR's
stopj, or speedJ(0, a)).
Semi-implicit Euler integration; joints stop at their position limits. The arm may carry a
payload its controller does not know (``ArmSimConfig.payload``). ``step()`` is deterministic.
"""

from dataclasses import dataclass

import numpy as np
from vcs_ibvs.arm.ur5 import UR5Model

MODES = ('torque', 'velocity', 'stop')


@dataclass
class ArmSimConfig:
    """Simulator settings; per-joint values may be scalars."""

    rate_hz: float = 1000.0
    viscous: object = 0.5          # N m s / rad
    coulomb: object = 0.8          # N m
    coulomb_speed: float = 0.01    # rad/s, width of the smoothed Coulomb step
    velocity_gain: float = 40.0    # 1/s, the inner velocity loop's bandwidth
    acceleration_limit: float = 8.0  # rad/s^2 in velocity mode
    payload: tuple = None          # (mass kg, centre of mass (3,) in wrist_3, m)
    # fractions (viscous, Coulomb) of its friction that the robot's own controller cancels in
    # torque mode, as a UR does under directTorque (ur_rtde's default scales are about these)
    friction_compensation: tuple = (0.9, 0.8)
    # torque mode adds the gravity torque of the robot's own model (without the unknown
    # payload), as a UR does: commands are then torques on top of gravity compensation
    gravity_compensation: bool = False


class ArmSim:
    """A simulated UR5; ``mode`` is 'torque' or 'velocity'; commands hold until replaced."""

    def __init__(self, q0, config=None, marker_in_tool0=None):
        self.config = config or ArmSimConfig()
        if not self.config.rate_hz > 0:
            raise ValueError('rate_hz must be positive')
        self.arm = UR5Model(marker_in_tool0, payload=self.config.payload)
        self.own_model = UR5Model(marker_in_tool0) if self.config.gravity_compensation else None
        self.dt = 1.0 / self.config.rate_hz
        self.q = np.array(q0, float)
        if self.q.shape != (6,) or not np.all(np.isfinite(self.q)):
            raise ValueError('q0 must be 6 finite joint positions')
        if np.any(self.q < self.arm.lower) or np.any(self.q > self.arm.upper):
            raise ValueError('q0 is outside the joint limits')
        self.dq = np.zeros(6)
        self.t = 0.0
        self.mode = 'velocity'
        self.command = np.zeros(6)
        self._tau, self._tau_of = np.zeros(6), None
        self.viscous = np.broadcast_to(np.asarray(self.config.viscous, float), (6,))
        self.coulomb = np.broadcast_to(np.asarray(self.config.coulomb, float), (6,))
        scales = np.asarray(self.config.friction_compensation, float)
        if scales.shape != (2,) or np.any(scales < 0) or np.any(scales > 1):
            raise ValueError('friction_compensation must be (viscous, Coulomb) in [0, 1]')
        # what is left of the friction in torque mode, after the robot's own compensation
        self.residual = (self.viscous * (1 - scales[0]), self.coulomb * (1 - scales[1]))

    @property
    def tau(self):
        """
        Return the joint torques of the last step (N m).

        In velocity mode the torque the inner loop needed, M ddq + C dq + g less friction, is
        computed when asked for, from that step's (q, dq, ddq): the stand-in's 500 Hz ticks
        report it only in the states a stream takes.
        """
        if self._tau_of is not None:
            q, dq, ddq = self._tau_of
            self._tau, self._tau_of = self.arm.inverse_dynamics(q, dq, ddq) - self.friction(dq), \
                None
        return self._tau

    def set_torque(self, tau):
        """Switch to torque mode with joint torques ``tau`` (N m)."""
        self._set('torque', tau)

    def set_velocity(self, dq):
        """Switch to velocity mode with joint velocities ``dq`` (rad/s)."""
        self._set('velocity', dq)

    def stop(self, deceleration):
        """Ramp every joint from its current speed to rest at ``deceleration`` (rad/s^2)."""
        if not deceleration > 0:
            raise ValueError(f'deceleration must be positive, got {deceleration!r}')
        if self.mode != 'stop':
            self.command = self.dq.copy()
        self.mode, self.deceleration = 'stop', float(deceleration)

    def _set(self, mode, value):
        arr = np.asarray(value, float)
        if arr.shape != (6,) or not np.all(np.isfinite(arr)):
            raise ValueError(f'{mode} command must be 6 finite values, got {value!r}')
        self.mode, self.command = mode, arr.copy()

    def friction(self, dq):
        """Return the friction torque at joint velocities ``dq`` (smoothed Coulomb, viscous)."""
        return (-self.viscous * dq
                - self.coulomb * np.tanh(dq / self.config.coulomb_speed))

    def step(self):
        """Advance one period."""
        c, arm = self.config, self.arm
        if self.mode == 'torque':
            command = self.command
            if self.own_model is not None:
                command = command + self.own_model.gravity(self.q)
            self._tau, self._tau_of = np.clip(command, -arm.effort_limit, arm.effort_limit), None
            ddq = arm.forward_dynamics(self.q, self.dq, self._tau - self.residual[0] * self.dq)
            dq = self._coulomb(self.dq + ddq * self.dt)
        else:
            if self.mode == 'stop':
                slower = np.maximum(np.abs(self.command) - self.deceleration * self.dt, 0.0)
                self.command = np.sign(self.command) * slower
            ddq = np.clip(c.velocity_gain * (self.command - self.dq), -c.acceleration_limit,
                          c.acceleration_limit)
            self._tau_of = (self.q.copy(), self.dq.copy(), ddq)
            dq = self.dq + ddq * self.dt
        self.dq = dq
        self.q = self.q + self.dq * self.dt
        low, high = self.q < arm.lower, self.q > arm.upper
        self.q = np.clip(self.q, arm.lower, arm.upper)
        self.dq[(low & (self.dq < 0)) | (high & (self.dq > 0))] = 0.0
        self.t += self.dt

    def _coulomb(self, dq):
        """
        Apply Coulomb friction implicitly, as an impulse through the whole inertia M(q).

        Each joint's friction impulse p_i lies in [-f_c dt, f_c dt]: at its bound against a
        joint that keeps moving, inside it on a joint it stops (the joint sticks). The joints
        couple through M^-1 (the shoulder, elbow and wrist 1 share one plane), so the impulses
        are found together: the joints that stick (an impulse inside its bound brings them to
        rest with the others' friction applied) and those that slide (at the bound, opposing
        their motion) are sorted out by active sets, a 6x6 solve each. An explicit smoothed
        step was numerically stiff on the light wrist (M_66 = 0.017 kg m^2 at 1 kHz); a
        per-joint step of f_c dt / M_ii left out the coupling: the arm met M diag(M)^-1 f_c,
        not f_c, a friction no model of the arm has (the adaptation learnt it as gravity).
        """
        bound = self.residual[1] * self.dt
        if not np.any(bound):
            return dq
        M = self.arm.mass_matrix(self.q)
        p = M @ dq                       # every joint at rest: the common case at a goal
        if np.all(np.abs(p) <= bound):
            return np.zeros(6)
        p = bound * np.sign(dq)          # every joint sliding: the common case in motion
        v = dq - np.linalg.solve(M, p)
        if np.all(v * p >= 0):
            return v
        inverse = np.linalg.inv(M)
        # first guess: a joint its own friction could stop this step sticks, the rest slide
        stuck = np.abs(dq) <= bound * np.diag(inverse)
        for _ in range(13):   # each pass moves a joint between the sets; 2-3 passes usually
            slide = ~stuck
            p[slide] = bound[slide] * np.sign(p[slide])
            if stuck.any():
                rhs = dq[stuck] - inverse[np.ix_(stuck, slide)] @ p[slide]
                p[stuck] = np.linalg.solve(inverse[np.ix_(stuck, stuck)], rhs)
            over = stuck & (np.abs(p) > bound)        # cannot be held: it slides
            v = dq - inverse @ p
            reversed_ = slide & (v * p < 0)            # friction would reverse it: it sticks
            if not over.any() and not reversed_.any():
                break
            stuck = (stuck & ~over) | reversed_
        return dq - inverse @ p

    def advance(self, seconds):
        """Step for ``seconds`` of simulated time."""
        for _ in range(int(round(seconds / self.dt))):
            self.step()
