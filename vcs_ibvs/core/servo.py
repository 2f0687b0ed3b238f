"""
The visual servo task and its safety supervisor around eq. (18)-(20): the cascade's outer loop.

Task: the desired visual pose is the target's plus a pixel offset (the paper's Sec. IV-B used
[118, 20, -100] px) with the target's visual orientation; the error is
dW = [X_s - (X_s,target + offset), log(R_s R_s,target^T)] and J_s = J_img R J(q) (eq. 18),
R = blockdiag(R_0w_base, R_0w_base) from the rig-to-base calibration (0_w has the left
camera's axes), J(q) the marker's geometric Jacobian in the base frame.

The rotation error's rate is exact: d/dt log(R_e) = J_l^-1(log R_e) (w_s - R_e w_t),
R_e = R_s R_t^T, so the law's task Jacobian is blockdiag(I, J_l^-1) J_s (w_s - w_t alone is
wrong by O(|log R_e| |w|)).

The law is an object (:mod:`vcs_ibvs.core.visual_laws`: the composite task above and eq. 18-20
by default, or a P-law, classical stereo IBVS, PBVS): it forms its task (error e, Jacobian J,
the target's part e_d) and the reference dq_r; this class supervises any of them, on the
task's condition number and with e carried forward by J dq over the samples' age.

Supervisor: every tick it checks what a controller must not trust, and holds when in doubt:
no or stale visual data (older than ``stale_s`` at the tick, or stamped more than
``future_tolerance_s`` after it: clock skew between the camera and the control computer; such
a sample is dropped, never acted on later when the clock has caught up with its stamp),
non-finite poses, Jacobians or joint states, J_s's condition number past ``condition_stop``
(slowing down linearly from ``condition_slowdown``), the clock going backwards (the law is
reset). Hold is a reference ramped to zero at the acceleration limit. The joint reference
dq_r is scaled (direction kept) to the velocity limits, rate-limited to the acceleration
limits (a step of at most one nominal period ``period_s``, however long the gap since the
last tick), and each joint's speed towards a position limit is bounded by the speed it can
still stop from within the distance left (the limit less ``joint_limit_margin``), so no limit
is crossed; ddq_r is its low-passed backward difference. Anti-windup: eq. 19's integrals do
not grow while dq_r is limited, while the arm does not follow the last reference (a joint
further than ``windup_bound`` from it: a torque clip, friction, a stopped robot), while
slowing down or damped near a singularity. Its
output is the joint reference (dq_r, ddq_r, the visual stamp) that the joint loop of eq. (17)
tracks beside the robot (:mod:`vcs_ibvs.core.joint_loop`), or that a velocity-controlled
robot takes as is. No non-finite reference leaves :meth:`VisualServo.tick`. The robot model
is duck-typed: ``jacobian(q)``, ``lower``/``upper``.
"""

from dataclasses import dataclass, field

import numpy as np
from vcs_ibvs.core.rotations import log_so3
from vcs_ibvs.core.sliding_mode import SlidingModeGains
from vcs_ibvs.core.validation import as_array, as_rotation, SingularConfigurationError
from vcs_ibvs.core.visual_laws import FeatureSample, LawInput
from vcs_ibvs.core.visual_laws.composite import CompositeSlidingMode

SERVOING = 'servoing'


def _vector6(value, name, positive=True):
    arr = np.broadcast_to(np.asarray(value, float), (6,)).copy()
    if not np.all(np.isfinite(arr)) or (positive and np.any(arr <= 0)):
        raise ValueError(f'{name} must be 6 finite positive values, got {value!r}')
    return arr


@dataclass
class ServoSettings:
    """Task, limits and supervisor thresholds (per-joint values may be scalars)."""

    offset_px: object = (118.0, 20.0, -100.0)
    gains: object = field(default_factory=SlidingModeGains)
    stale_s: float = 0.1
    future_tolerance_s: float = 0.02    # a sample stamped later than the tick by more is refused
    max_velocity: object = 1.0          # rad/s
    max_acceleration: object = 4.0      # rad/s^2
    condition_slowdown: float = 100.0
    condition_stop: float = 1000.0
    joint_limit_margin: float = 0.02    # rad: where the braking towards a position limit ends
    predict: bool = True                # carry the visual error forward by J_s dq over the age
    period_s: float = 0.01              # nominal tick period: the longest step of the rate limit
    # rad/s: a joint further than this from the last reference freezes the integrals. Above
    # the steady lags of the joint loop that the integrals must carry (wrist 3's leftover
    # Coulomb friction over its K_d: 0.16 rad/s, 0.006 with it fed forward; an unknown 1.5 kg
    # payload on 80 % of the masses, not adapted: 0.32 rad/s); inf: off
    windup_bound: float = 0.5

    def __post_init__(self):
        self.offset_px = as_array(self.offset_px, (3,), 'offset_px')
        if not isinstance(self.gains, SlidingModeGains):
            self.gains = SlidingModeGains(**self.gains)
        for name in ('max_velocity', 'max_acceleration'):
            setattr(self, name, _vector6(getattr(self, name), name))
        if not self.stale_s > 0:
            raise ValueError('stale_s must be positive')
        if not 0 <= self.future_tolerance_s <= self.stale_s:
            raise ValueError('future_tolerance_s must be in [0, stale_s]')
        if not 1 <= self.condition_slowdown < self.condition_stop:
            raise ValueError('need 1 <= condition_slowdown < condition_stop')
        for name in ('period_s', 'windup_bound'):
            if not getattr(self, name) > 0:
                raise ValueError(f'{name} must be positive, got {getattr(self, name)!r}')
        if not self.joint_limit_margin >= 0:
            raise ValueError(f'joint_limit_margin must be >= 0, got {self.joint_limit_margin!r}')


@dataclass
class VisualSample:
    """One visual pose: stamp (s), X_s (px), R_s, and for the end effector J_img (6x6)."""

    stamp: float
    position: np.ndarray
    rotation: np.ndarray
    jacobian: np.ndarray = None


@dataclass
class ServoCommand:
    """One tick's joint reference and everything the status and the plots show."""

    values: np.ndarray         # the joint reference dq_r (rad/s), zero-ramped in a hold
    ddq_r: np.ndarray          # its rate (rad/s^2)
    state: str                 # disabled | waiting | hold | servoing
    reason: str
    error: np.ndarray = None   # dW (px, rad) when known
    condition: float = float('nan')
    scale: float = 1.0         # slowdown factor of the reference
    limited: tuple = ()        # which limits were active: velocity, acceleration, position
    stamp: float = float('nan')   # the end effector's visual stamp it was computed from
    frozen: tuple = ()         # why eq. 19's integrals did not grow: limited, lag, slowdown,
    #                            damped

    @property
    def dq_r(self):
        """Return the law's reference while servoing, else None."""
        return self.values if self.state == SERVOING else None


class VisualServo:
    """
    Eq. (18)-(20) on a visual target with the checks of the module docstring.

    ``base_in_0w`` is the rotation of the robot base frame in 0_w; ``law`` a
    :class:`vcs_ibvs.core.visual_laws.VisualLaw` (default: eq. 18-20 with the settings'
    gains), whose task and reference this class supervises. Feed :meth:`observe_end_effector`,
    :meth:`observe_target` (and :meth:`observe_features` for a law on the corners) as visual
    data arrive, :meth:`tick` at the visual loop's rate.
    """

    def __init__(self, model, base_in_0w, settings=None, law=None):
        self.settings = settings or ServoSettings()
        self.model = model
        R = as_rotation(base_in_0w, 'base_in_0w')
        self.R6 = np.zeros((6, 6))
        self.R6[:3, :3] = self.R6[3:, 3:] = R
        self.law = law if law is not None else CompositeSlidingMode(self.settings.gains)
        self.features = {}
        self.end_effector = None
        self.target = None
        self.target_rate = np.zeros(6)
        self.enabled = True
        self.state = 'waiting'
        self.last_values = np.zeros(6)
        self.last_ddq = np.zeros(6)
        self.last_t = None
        self.last_q = None
        self.limited = False

    # -- inputs -------------------------------------------------------------------------

    def observe_end_effector(self, stamp, position, rotation, jacobian):
        """Store the tool marker's visual pose and J_img; ValueError if not finite."""
        self.end_effector = VisualSample(float(stamp), _finite(position, (3,), 'position'),
                                         _rotation(rotation),
                                         _finite(jacobian, (6, 6), 'jacobian'))

    def observe_target(self, stamp, position, rotation):
        """Store the target's visual pose and update its estimated visual velocity."""
        new = VisualSample(float(stamp), _finite(position, (3,), 'position'),
                           _rotation(rotation))
        old = self.target
        if old is not None and new.stamp > old.stamp:
            dt = new.stamp - old.stamp
            rate = np.concatenate([(new.position - old.position) / dt,
                                   log_so3(new.rotation @ old.rotation.T) / dt])
            if dt < 0.5:  # a low-pass: one stray frame should not jerk the arm
                self.target_rate = 0.5 * self.target_rate + 0.5 * rate
            else:
                self.target_rate = np.zeros(6)
        self.target = new

    def observe_features(self, role, stamp, left, right):
        """Store a marker's corners (undistorted pixels, (4, 2) per image); ValueError."""
        self.features[role] = FeatureSample(float(stamp), _finite(left, (4, 2), 'left'),
                                            _finite(right, (4, 2), 'right'))

    def set_enabled(self, enabled):
        """Enable or disable servoing; disabled means hold."""
        self.enabled = bool(enabled)

    # -- the tick -----------------------------------------------------------------------

    def hold(self, t, reason):
        """Return a hold command at ``t`` without a fresh joint state (the last one is used)."""
        return self._hold(t, self.last_q, None, 'hold', self._clock(t) or reason)

    def tick(self, t, q, dq):
        """Return the :class:`ServoCommand` at time ``t`` (s) for joint state (q, dq)."""
        s = self.settings
        went_back = self._clock(t)
        if went_back:
            return self._hold(t, self.last_q, None, 'hold', went_back)
        q, dq = np.asarray(q, float), np.asarray(dq, float)
        if q.shape != (6,) or dq.shape != (6,) or not np.all(np.isfinite(q)) \
                or not np.all(np.isfinite(dq)):
            return self._hold(t, None, None, 'hold', 'joint state invalid (not 6 finite)')
        self.last_q = q
        if not self.enabled:
            return self._hold(t, q, dq, 'disabled', 'disabled by the enable service')
        ee, target = self.end_effector, self.target
        if ee is None or target is None:
            missing = ' and '.join(n for n, v in (('end_effector', ee), ('target', target))
                                   if v is None)
            return self._hold(t, q, dq, 'waiting', f'waiting for the {missing} visual pose')
        samples = [('end_effector', 'visual pose', ee), ('target', 'visual pose', target)]
        if self.law.needs_features:
            missing = [role for role, _, _ in samples if role not in self.features]
            if missing:
                return self._hold(t, q, dq, 'waiting', f'waiting for the {" and ".join(missing)}'
                                  f' features (the {self.law.name} law needs the corners)')
            samples += [(role, 'features', self.features[role]) for role, _, _ in samples]
        for role, kind, sample in samples:
            name = f'{role} {kind}'
            age = t - sample.stamp
            if age > s.stale_s:
                return self._hold(t, q, dq, 'hold', f'{name} is stale '
                                  f'({age * 1e3:.0f} ms > {s.stale_s * 1e3:.0f} ms)')
            if age < -s.future_tolerance_s:  # a negative age would never go stale
                # dropped: kept, it would be servoed on once the clock reached its stamp,
                # seconds after it was taken
                if kind == 'features':
                    del self.features[role]
                else:
                    setattr(self, role, None)
                return self._hold(t, q, dq, 'hold', f'{name} is stamped in the '
                                  f'future ({-age * 1e3:.0f} ms ahead of the control clock, '
                                  f'tolerance {s.future_tolerance_s * 1e3:.0f} ms): are the '
                                  'camera and control clocks synchronised?')
        try:
            task = self._task(t, self.R6 @ self.model.jacobian(q), dq, ee, target)
        except (ValueError, SingularConfigurationError) as exc:
            return self._hold(t, q, dq, 'hold', f'the {self.law.name} task failed: {exc}')
        if not np.all(np.isfinite(task.jacobian)) or not np.all(np.isfinite(task.error)):
            return self._hold(t, q, dq, 'hold', 'the task (J_s) is not finite')
        cond = task.condition
        if cond > s.condition_stop:
            return self._hold(t, q, dq, 'hold', f'J_s near singular (condition {cond:.3g} > '
                              f'{s.condition_stop:.3g})', condition=cond)
        scale = min(1.0, (s.condition_stop - cond) / (s.condition_stop - s.condition_slowdown))
        if self.state != SERVOING:
            self.law.reset()
        # the arm not following its last reference (torque clip, friction, a stopped robot):
        # the integrals would only wind up
        lagging = bool(np.max(np.abs(dq - self.last_values)) > s.windup_bound)
        frozen = tuple(why for why, on in (('limited', self.limited), ('lag', lagging)) if on)
        dq_r, law_frozen, _ = self.law.reference(t, task, scale, integrate=not frozen)
        frozen += law_frozen
        error = task.error if task.visual_error is None else task.visual_error
        dq_r, limited, braking = self._limit_reference(t, q, dq_r)
        self.limited = bool(limited)  # no integration while the reference is limited
        if not np.all(np.isfinite(dq_r)):
            return self._hold(t, q, dq, 'hold', 'the law returned a non-finite reference',
                              condition=cond)
        reason = 'servoing' if scale >= 1 else f'slowing down near a singularity ({scale:.2f})'
        if braking:
            reason += f'; {braking}'
        return self._emit(t, SERVOING, reason, dq_r, error=error, condition=cond, scale=scale,
                          limited=limited, stamp=ee.stamp, frozen=frozen)

    def _clock(self, t):
        """
        Reset if the clock went backwards; return the reason, or '' if it did not.

        Time goes back under use_sim_time with a looped bag or a restarted simulator. The
        law's integrals and S_s(t0) belong to the old time line, and so do visual samples
        stamped after ``t``; the reference itself ramps down from where it was.
        """
        if self.last_t is None or t >= self.last_t:
            return ''
        back = self.last_t - t
        self.law.reset()
        late = t + self.settings.future_tolerance_s
        if self.end_effector is not None and self.end_effector.stamp > late:
            self.end_effector = None
        if self.target is not None and self.target.stamp > late:
            self.target = None
        self.features = {role: f for role, f in self.features.items() if f.stamp <= late}
        self.target_rate = np.zeros(6)
        self.last_t, self.limited = None, False
        return (f'time went backwards by {back:.3g} s (a restarted simulator or a looped bag '
                'under use_sim_time?): the law was reset; holding')

    def _task(self, t, J_robot, dq, ee, target):
        """
        Return the law's :class:`Task` with its rate, carried forward to ``t``.

        The rate is J dq - e_d; with ``predict`` the error is carried forward over the
        samples' age, e + J dq age(end effector) - e_d age(target), and so is the status's
        visual error where it is the task's own.
        """
        s = self.settings
        task = self.law.task(LawInput(t, ee, target, self.target_rate, s.offset_px, J_robot, dq,
                                      self.features))
        task.rate = task.jacobian @ dq - task.desired_rate
        if s.predict:
            ee_age, target_age = max(0.0, t - ee.stamp), max(0.0, t - target.stamp)
            task.error = task.error + task.jacobian @ dq * ee_age - \
                task.desired_rate * target_age
        return task

    def _limit_reference(self, t, q, dq_r):
        """
        Return (dq_r, limits that acted, braking reason) for the law's dq_r.

        dq_r is scaled into the velocity limits, rate-limited against the last command and
        bounded by the position limits.
        """
        s, limited = self.settings, ()
        ratio = float(np.max(np.abs(dq_r) / s.max_velocity))
        if ratio > 1:
            dq_r, limited = dq_r / ratio, ('velocity',)
        previous = self.last_values
        # one nominal period at most: after a gap (a late tick, a hold) the command must not
        # jump by the acceleration times the gap
        dt = 0.0 if self.last_t is None else min(max(0.0, t - self.last_t), s.period_s)
        step = s.max_acceleration * dt
        clipped = np.clip(dq_r, previous - step, previous + step)
        if not np.allclose(clipped, dq_r):
            limited += ('acceleration',)
        # position limits last: they win over smoothness
        m, a, T = s.joint_limit_margin, s.max_acceleration, s.period_s
        up = braking_speed(self.model.upper - m - q, a, T)
        down = braking_speed(q - self.model.lower - m, a, T)
        bounded = np.clip(clipped, -down, up)
        braking = ''
        pushed = np.flatnonzero(bounded != clipped)
        if pushed.size:
            limited += ('position',)
            at = [int(j) + 1 for j in pushed if up[j] == 0 or down[j] == 0]
            slowing = [int(j) + 1 for j in pushed if up[j] > 0 and down[j] > 0]
            braking = '; '.join(
                f'joint{"s" if len(js) > 1 else ""} {", ".join(map(str, js))} {what}'
                for js, what in ((at, 'at its position limit'),
                                 (slowing, 'braking for its position limit')) if js)
        return bounded, limited, braking

    def _hold(self, t, q, dq, state, reason, condition=float('nan')):
        """Return the hold: the reference ramped to zero at the acceleration limit."""
        s = self.settings
        # one nominal period when the time since the last tick is unknown or long
        dt = s.period_s if self.last_t is None else min(max(0.0, t - self.last_t), s.period_s)
        step = s.max_acceleration * dt
        values = np.clip(np.zeros(6), self.last_values - step, self.last_values + step)
        return self._emit(t, state, reason, values, condition=condition)

    def _emit(self, t, state, reason, values, **extra):
        """Record and return the tick's reference with ddq_r, its low-passed rate."""
        dt = 0.0 if self.last_t is None else t - self.last_t
        if dt > 0:
            blend = dt / (self.settings.gains.ddq_time_constant + dt)
            raw = (values - self.last_values) / dt
            self.last_ddq = (1 - blend) * self.last_ddq + blend * raw
        if state != SERVOING and not np.any(values):
            self.last_ddq = np.zeros(6)  # at rest: nothing to carry forward
        self.state, self.last_t, self.last_values = state, t, values
        return ServoCommand(values=values.copy(), ddq_r=self.last_ddq.copy(), state=state,
                            reason=reason, **extra)


def braking_speed(distance, deceleration, reaction_s):
    """
    Return the fastest speed (>= 0, per joint) that still stops within ``distance``.

    v^2 / (2 a) + v T <= d: braking at ``deceleration`` a after moving on for one
    ``reaction_s`` T (the reference acts a tick before the next one can brake), the discrete
    form of ros2_control's v <= sqrt(2 a d); zero at or past the limit.
    """
    d = np.maximum(np.asarray(distance, float), 0.0)
    return deceleration * (np.sqrt(reaction_s * reaction_s + 2.0 * d / deceleration)
                           - reaction_s)


def _finite(value, shape, name):
    return as_array(value, shape, name)  # refuses non-finite values


def _rotation(value):
    return as_rotation(value, 'rotation')
