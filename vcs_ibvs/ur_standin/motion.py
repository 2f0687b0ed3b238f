"""How the stand-in's arm follows the script's motions: speedJ, servoJ, moveJ, stops, torque."""


import numpy as np
from vcs_ibvs.ur_standin.safety import LIMITED_MOTIONS, SafetyLimits

PROGRAM_STOP_DECEL, PROTECTIVE_STOP_DECEL, ESTOP_DECEL = 10.0, 20.0, 40.0
ZERO6 = (0.0,) * 6


class ArmDriver:
    """
    Realise a script ``Motion`` on an ``ArmSim`` each tick (see the module docstring).

    The motions named by ``limited`` go through the trajectory limiter: scaled by ``slider``
    (speeds by it, accelerations by its square, as a slower clock would) and then by the
    factor that keeps them within ``limits``; ``scaling`` is that factor (RTDE
    speed_scaling).
    """

    def __init__(self, sim, nominal, limits=None, limited=LIMITED_MOTIONS['movej']):
        self.sim, self.nominal = sim, nominal
        self.limits = limits or SafetyLimits()
        self.limited = tuple(limited)
        self.slider, self.scaling = 1.0, 1.0
        self.ref = np.zeros(6)
        self.target_q = sim.q.copy()
        self.applied_torque = self.applied_q = None
        self.limit = np.minimum(nominal.velocity_limit, 3.14)

    def _ramp(self, target, acceleration, dt):
        delta = np.asarray(target, float) - self.ref
        lead = np.abs(delta).max()
        step = max(acceleration, 0.0) * dt
        self.ref = self.ref + (delta if lead <= step else delta * (step / lead))

    def _factor(self, velocity):
        """Return the trajectory limiter's factor for joint ``velocity`` here (1 if none)."""
        if not np.any(velocity):
            return 1.0
        tool = self.nominal.jacobian(self.sim.q)[:3] @ velocity
        return self.limits.speed_factor(velocity, tool)

    def apply(self, motion, dt):
        """Set the arm's command for one tick of ``dt`` seconds."""
        sim, kind = self.sim, motion.kind
        self.applied_torque = self.applied_q = None
        self.scaling = 1.0
        if kind == 'torque':
            self._torque(motion)
            return
        s = self.slider if kind in self.limited else 1.0
        if kind == 'speed':
            target = np.asarray(motion.target, float) * s
            if kind in self.limited:
                self.scaling = self._factor(target)
            self._ramp(target * self.scaling, motion.acceleration * s * s, dt)
        elif kind == 'servo':
            ref = (np.asarray(motion.target) - sim.q) / max(motion.lookahead, dt) * s
            ref = np.clip(ref, -self.limit, self.limit)
            if kind in self.limited:
                self.scaling = self._factor(ref)
            self.ref = ref * self.scaling
        elif kind == 'move':
            self._move(motion, dt, s)
        else:  # idle or stop
            decel = motion.acceleration if kind == 'stop' and motion.acceleration > 0 else \
                PROGRAM_STOP_DECEL
            self._ramp(ZERO6, decel, dt)
        self.ref = np.clip(self.ref, -self.limit, self.limit)
        sim.set_velocity(self.ref)
        self.target_q = self.target_q + self.ref * dt

    def _torque(self, motion):
        sim = self.sim
        sv, sc = np.asarray(motion.viscous, float), np.asarray(motion.coulomb, float)
        tau = np.asarray(motion.torque, float) + self.nominal.gravity(sim.q)
        if hasattr(sim, 'residual'):
            # ArmSim models the controller's friction compensation itself: set its scales
            sim.residual = (sim.viscous * (1.0 - sv), sim.coulomb * (1.0 - sc))
        else:
            viscous = sim.viscous * sim.dq
            tau = tau + sv * viscous + sc * (-sim.friction(sim.dq) - viscous)
        sim.set_torque(tau)
        self.applied_torque, self.applied_q = tau, sim.q.copy()
        self.ref = sim.dq.copy()
        self.target_q = sim.q.copy()

    def _move(self, motion, dt, slider=1.0):
        error = np.asarray(motion.target) - self.sim.q
        lead = np.abs(error).max()
        if lead < 1e-6:
            self.ref = np.zeros(6)
            return
        direction = error / lead
        a = max(motion.acceleration * slider * slider, 1e-3)
        requested = max(motion.speed, 0.0) * slider
        planned = min(requested, np.sqrt(2.0 * a * lead), lead / dt)  # the trapezoid's speed
        cap = requested * self._factor(direction * requested)
        if planned > cap:  # the limiter binds (not while braking into the target)
            self.scaling = cap / planned
        speed = min(planned, cap, np.abs(self.ref).max() + a * dt)
        self.ref = direction * speed

    def done(self, motion):
        """Return whether a 'stop' or 'move' has finished (arm at rest, at the target)."""
        still = np.abs(self.sim.dq).max() < 1e-3
        if motion.kind == 'move':
            return still and np.abs(np.asarray(motion.target) - self.sim.q).max() < 1e-4
        return still and np.abs(self.ref).max() < 1e-9
