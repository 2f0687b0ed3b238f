"""
The joint loop of the cascade: eq. (17) beside the robot, at its rate, on fresh joint states.

  S_q = dq - dq_r,   tau = -K_d S_q + Y_r(q, dq, dq_r, ddq_r) Theta,
  dTheta/dt = -Gamma Y_r^T S_q                                                 (17)

The visual loop (eq. 18-20, :class:`vcs_ibvs.core.servo.VisualServo`) sends the joint
reference dq_r and its rate ddq_r at the camera's pace, late by the image latency; this loop
runs where the joint states are (a robot's RTDE loop, a simulator's step), so the damping
-K_d S_q acts on states a few milliseconds old rather than on the far end of a message bus.

Between references dq_r is carried forward with ddq_r for at most ``extrapolation_s``, then
held. A reference older than ``reference_timeout`` (by the loop's own clock at its arrival, not
the stamp, which may come from another computer) is ramped to zero at ``stop_deceleration``
(one factor for every joint: the arm stops along its path; a braking reference carried forward
stops at zero with its rate), then held at zero: in torque mode tau = g(q) - K_d dq, in
velocity mode zero speed. The reference is limited to ``max_velocity`` (direction kept), the
torque clipped to ``max_torque``; Theta adapts only while a live servoing reference is tracked
(not a hold: the visual loop marks its references) and the torque is not saturated, and is
projected onto the box theta0 +- (``theta_bound[0]`` |theta0| + ``theta_bound[1]``) around the
nominal parameters (a persistent disturbance cannot drive it anywhere). Time going backwards (a
restarted simulator's clock) drops the reference, which belongs to the old time line: the loop
ramps to zero and waits for a new one. With ``robot_gravity_compensation`` the command is tau
less the model's gravity (the part a UR adds itself); the clip and the saturation test act on
the whole tau, the torque the actuator sees. Eq. (17)'s regressor has friction columns
(:mod:`vcs_ibvs.core.friction`): the joint friction the robot does not cancel itself, f_v dq_r
+ f_c tanh(dq_r / ``friction_speed``), is fed forward from Theta's friction part, which starts
at ``friction_viscous``, ``friction_coulomb`` and adapts with the rest (never below zero), so
the inertial part does not absorb it; a joint slower than ``adapt_min_speed`` (or whose
reference is) leaves its S_q out of the adaptation: at rest its Coulomb friction can be any
torque within +- f_c, and a joint held by it integrated into gravity parameters (ur_rtde
1.6.5's control script passes zero friction scales to direct_torque, so a UR under
directTorque cancels none of it; without this term a light joint with a small K_d stalls at
|S_q| = Coulomb / K_d). The loop watches what it causes:
a joint faster than ``speed_envelope`` or an RMS of |S_q| over the last ``divergence_time``
above ``divergence_bound`` (a sustained lag or an oscillation) latches a fault (the caller
stops the arm and sends nothing until :meth:`JointLoop.clear_fault`).

A hold holds position. While the reference in force is a hold of the visual loop (``adapt``
False) that has reached zero, the loop holds the joints where that ramp ended, q_h (state
``position_hold``): in torque mode a joint position loop on top of the damping and the model's
gravity, tau = Y_r(q, dq, 0, 0) Theta - K_h,d dq + u, u = K_h,p (q_h - q) + K_h,i int (q_h - q)
dt, with the gains of three poles at w on the nominal inertia M_ii(q_h) (K_h,p = 3 w^2 M_ii,
K_h,i = w^3 M_ii, K_h,d = max(K_d, 3 w M_ii)), so a constant load the model does not know (a
gripper, a part) leaves no steady sag. w is ``hold_bandwidth``, or less where the loop runs
slower than it should: w T <= ``hold_w_t`` with T the loop's measured mean period (at 250 Hz,
w = 50 rad/s oscillated up in simulation); u, what the hold adds to the model, is
bounded by ``hold_max_torque`` per joint (the largest unmodelled load it will carry). In
velocity mode the hold is zero speed, as before. A drift from q_h beyond ``hold_drift_joint``
at a joint or ``hold_drift_tool`` at tool0 latches ``hold_drift``: a hold that cannot hold is
reported, never silent. The hold's u is the loop's estimate of the unmodelled load: it is fed
forward when servoing resumes (no drop of the arm at the switch) and the next hold starts
from it; it is forgotten on a fault's clearing and when time goes backwards. Where the robot
held the arm itself before the loop took over (at the start, after the driver's own stop, a
fault's clearing), the first torque step starts the estimate from the torque the robot applied
then, ``effort`` - g(q) (a bumpless transfer: the robot's own hold knew the payload).

Jitter (torque mode; every bound off by default, ur_driver sets them). Eq. (17)'s damping
-K_d S_q acts on a joint state some time T old, and the robot applies each torque until the
next: stable while K_d T / M_ii stays well below 1, so K_d is bounded by ``damping_k_t``
M_ii(q) / T, T the worst of the periods and joint-state ages (``state_age`` of
:meth:`JointLoop.step`) of the last second (``worst_period``). The torque moves by at most
``max_torque_rate`` times the mean period a step (one late period cannot kick the arm). The
speed watch is predictive (in torque mode): a joint whose dq + ddq T passes ``speed_envelope``
latches the overspeed before it happens (ddq between the last two joint states that differ, on
their own time stamps); with ``speed_guard_holds`` a command whose own model acceleration
would take a joint there within ``speed_guard_holds`` T is scaled back, and one that still
would within T latches it before it is sent (``_guard_speed``). A period or a joint-state age
beyond ``fallback_period``, or a reference older than ``fallback_reference_age``, makes the
loop fall back to velocity mode for good (``fallback`` says why; :attr:`JointLoop.mode` is
then velocity): the robot's own velocity loop does not depend on the driver's timing.
:func:`fallback_reason` is that decision.

The robot model is duck-typed: ``regressor(q, dq, dq_r, ddq_r)``, ``gravity(q)``,
``mass_matrix(q)``, ``tool_position(q)``, ``parameters``.
"""

from collections import deque
from dataclasses import dataclass, field

import numpy as np
from vcs_ibvs.core.friction import friction_regressor
from vcs_ibvs.core.joint_loop_settings import fallback_reason, JointLoopSettings
from vcs_ibvs.core.loop_timing import WindowMax
from vcs_ibvs.core.validation import as_array

PERIOD_BLEND = 0.02  # weight of a new period in the loop's running mean period
WORST_WINDOW = 1.0   # s: the worst delay is the largest of this long
SPEED_GUARD_START = 0.02  # s: the worst period assumed until WORST_WINDOW of steps is known
STATES = ('idle', 'tracking', 'position_hold', 'stopping', 'holding', 'fault')


@dataclass
class JointReference:
    """
    A joint reference: dq_r and ddq_r (rad/s, rad/s^2), its arrival and visual stamp.

    ``received`` is by the loop's clock, ``stamp`` the visual one; ``adapt`` is False for a
    hold (the visual loop ramping to zero): Theta does not adapt on it.
    """

    received: float
    dq_r: np.ndarray
    ddq_r: np.ndarray
    stamp: float = float('nan')
    adapt: bool = True


@dataclass
class JointCommand:
    """One step: ``values`` (N m or rad/s by mode) and what the status and logs show."""

    mode: str
    values: np.ndarray
    state: str
    reason: str
    dq_r: np.ndarray
    S_q: np.ndarray
    limited: tuple = ()
    reference_age: float = float('nan')   # s since the reference arrived
    stamp: float = float('nan')           # the visual stamp of the reference


@dataclass
class _Watch:
    samples: deque = field(default_factory=deque)   # (t, |S_q|^2) of the last window


@dataclass
class _PositionHold:
    """Where a hold began (q_h, tool0 there), its gains and the integral of q_h - q."""

    q: np.ndarray
    tool: np.ndarray
    inertia: np.ndarray        # the nominal M_ii(q_h)
    integral: np.ndarray       # N m: the integral term, K_h,i int (q_h - q) dt


class JointLoop:
    """
    Eq. (17) on a joint reference, with the checks of the module docstring.

    ``theta0``: the initial (nominal) dynamic parameters (default: the model's). Feed
    :meth:`set_reference` as references arrive and :meth:`step` at the robot's rate.
    """

    def __init__(self, model, settings=None, theta0=None):
        self.settings = s = settings or JointLoopSettings()
        self.model = model
        theta = model.parameters if theta0 is None else theta0
        inertial = as_array(theta, (None,), 'theta0')
        self.inertial = len(inertial)   # Theta = [inertial, friction (f_v, f_c)]
        self.theta0 = np.concatenate([inertial, s.friction_viscous, s.friction_coulomb])
        self.theta = self.theta0.copy()
        relative, absolute = s.theta_bound
        width = absolute + (relative * np.abs(self.theta0) if np.isfinite(relative) else np.inf)
        self.theta_low, self.theta_high = self.theta0 - width, self.theta0 + width
        self.theta_low[self.inertial:] = np.maximum(self.theta_low[self.inertial:], 0.0)
        self.gamma = np.broadcast_to(np.asarray(s.gamma, float), self.theta.shape).copy()
        if np.any(self.gamma < 0) or not np.all(np.isfinite(self.gamma)):
            raise ValueError('gamma must be finite and non-negative')
        self.reference = None
        self.fault = None
        self._dq_r = np.zeros(6)   # the last dq_r the loop used (the ramp starts there)
        self._t = None
        self._q = None
        self._watch = _Watch()
        self._held = None          # the position hold in force (None while not holding)
        self.period = None         # s: the running mean of the loop's periods
        self.load = np.zeros(6)    # N m: the hold's estimate of the unmodelled load
        self._handover = True      # the robot holds the arm: take the load from its effort
        self.worst_period = None   # s: the longest of period and state age, last WORST_WINDOW
        self._worst = WindowMax(WORST_WINDOW)
        self.ddq = np.zeros(6)     # rad/s^2: the joints' acceleration between fresh states
        self._moved = None         # (t, dq) of the last joint state that differed
        self._tau = None           # the last torque sent (the rate limit's start)
        self.fallback = ''         # why torque mode fell back to velocity ('' if it did not)
        self._first_t = None       # the first step's time (the worst period is known after)
        self._accel = np.zeros(6)  # rad/s^2: the model's acceleration under the last torque
        self._cancelling = (np.zeros(6), np.zeros(6))  # N m of it to cancel (load, friction)

    @property
    def mode(self):
        """Return the mode in force: the settings' one, or velocity after a fallback."""
        return 'velocity' if self.fallback else self.settings.mode

    def set_reference(self, received, dq_r, ddq_r, stamp=float('nan'), adapt=True):
        """
        Take a reference (ValueError unless 6 finite values each); ignored while faulted.

        ``adapt=False``: a hold reference, tracked without adapting Theta.
        """
        ref = JointReference(float(received), as_array(dq_r, (6,), 'dq_r').copy(),
                             as_array(ddq_r, (6,), 'ddq_r').copy(), float(stamp), bool(adapt))
        if self.fault is None:
            self.reference = ref

    def clear_reference(self):
        """Forget the reference (the driver stops the arm itself, the loop hands over)."""
        self.reference = None
        self._handover, self._tau = True, None

    def clear_fault(self):
        """Clear a latched fault; the loop then holds until a new reference arrives."""
        self.fault = None
        self.reference = None
        self._watch = _Watch()
        self._held, self.load, self._handover = None, np.zeros(6), True
        self._tau = None

    def step(self, t, q, dq, effort=None, state_age=0.0, state_time=None):
        """
        Return the :class:`JointCommand` at time ``t`` (s) for the joint state (q, dq).

        ``effort``: the joint torques the robot applies (N m, gravity included), if it tells;
        read on the first step after the robot held the arm itself (module docstring).
        ``state_age``: s since the joint state was read (a stale one delays the damping);
        ``state_time``: its own time stamp (s, the robot's clock; default ``t - state_age``),
        on which the joints' acceleration is estimated (states read in bursts keep their
        spacing there).
        """
        cmd = self._step(t, q, dq, effort, state_age, state_time)
        if cmd.mode != 'torque' or cmd.state == 'fault' or not self.settings.speed_guard_holds:
            self._accel = np.zeros(6)
            return cmd
        return self._guard_speed(cmd, np.asarray(q, float), np.asarray(dq, float), state_age)

    def _step(self, t, q, dq, effort, state_age, state_time):
        s = self.settings
        q, dq = np.asarray(q, float), np.asarray(dq, float)
        if self._handover:
            self._take_over(q, effort)
        if q.shape != (6,) or dq.shape != (6,) or not np.all(np.isfinite(q)) \
                or not np.all(np.isfinite(dq)):
            return self._latch(t, self._q, None, 'invalid_state', 'joint state invalid (not '
                               '6 finite values)')
        back = 0.0 if self._t is None else self._t - t
        dt = 0.0 if self._t is None or back > 0 else t - self._t
        self._t, self._q = t, q
        if self._first_t is None or back > 0:
            self._first_t = t
        if dt > 0:
            self.period = dt if self.period is None else \
                (1 - PERIOD_BLEND) * self.period + PERIOD_BLEND * dt
            self.worst_period = self._worst.add(t, max(dt, state_age))
            self._estimate_acceleration(t - state_age if state_time is None else state_time,
                                        dq)
            if s.mode == 'torque' and not self.fallback:
                self._fall_back(fallback_reason(s, dt, state_age))
        if back > 0:
            # the reference's arrival time and the divergence window belong to the old time
            # line: a reference kept would never go stale
            self.reference, self._watch = None, _Watch()
            self._held, self.load, self._handover = None, np.zeros(6), True
        if self.fault is None:
            self._watch_motion(t, dq, dt)
        if self.fault is not None:
            return self._hold(t, q, dq, dt, 'fault', f'fault: {self.fault}')
        if back > 0:
            return self._hold(t, q, dq, dt, 'stopping', f'time went backwards by {back:.3g} s:'
                              ' the joint reference was dropped; stopping')
        ref = self.reference
        if ref is None:
            return self._hold(t, q, dq, dt, 'idle', 'no joint reference yet')
        age = max(0.0, t - ref.received)
        if s.mode == 'torque' and not self.fallback:
            self._fall_back(fallback_reason(s, 0.0, 0.0, age))
        if age > s.reference_timeout:
            return self._hold(t, q, dq, dt, 'stopping', f'joint reference is stale ('
                              f'{age * 1e3:.0f} ms > {s.reference_timeout * 1e3:.0f} ms)',
                              age=age, stamp=ref.stamp)
        ahead = min(age, s.extrapolation_s)
        dq_r = ref.dq_r + ref.ddq_r * ahead
        braking = ref.dq_r * ref.ddq_r < 0  # a reference slowing down stops at zero
        ddq_r = ref.ddq_r.copy() if age < s.extrapolation_s else np.zeros(6)
        stopped = braking & (dq_r * ref.dq_r < 0)
        dq_r[stopped] = ddq_r[stopped] = 0.0   # and stays there: its rate follows the clamp
        limited = ()
        if not ref.adapt and not np.any(dq_r):  # the visual loop's hold, at rest
            return self._position_hold(t, q, dq, dt, age, ref.stamp)
        self._held = None
        ratio = float(np.max(np.abs(dq_r) / s.max_velocity))
        if ratio > 1:
            dq_r, ddq_r, limited = dq_r / ratio, ddq_r / ratio, ('velocity',)
        return self._command(q, dq, dq_r, ddq_r, dt, 'tracking', 'tracking the joint '
                             'reference', limited, adapt=ref.adapt, age=age, stamp=ref.stamp)

    # -- below the step ------------------------------------------------------------------

    def _fall_back(self, reason):
        """Leave torque mode for velocity mode for good (until a new loop), if ``reason``."""
        if reason:
            self.fallback = f'{reason}: torque mode fell back to velocity mode (speedJ)'
            self._tau = None

    def _estimate_acceleration(self, t, dq):
        """Estimate ddq between the last two joint states that differ (a stale one repeats)."""
        if self._moved is not None and np.any(dq != self._moved[1]) and t > self._moved[0]:
            self.ddq = (dq - self._moved[1]) / (t - self._moved[0])
        if self._moved is None or np.any(dq != self._moved[1]):
            self._moved = (t, dq.copy())

    def _take_over(self, q, effort):
        """Start the load estimate from the robot's own torque (torque mode, once)."""
        self._handover = False
        if self.settings.mode != 'torque' or effort is None:
            return
        effort = np.asarray(effort, float)
        if effort.shape != (6,) or not np.all(np.isfinite(effort)) or not np.any(effort) or \
                q.shape != (6,) or not np.all(np.isfinite(q)):
            return  # a robot that reports no torque: nothing to take over
        bound = self.settings.hold_max_torque
        self.load = np.clip(effort - self.model.gravity(q), -bound, bound)

    def overspeed(self, dq, ddq=None):
        """
        Return the fault text if a joint is or will be beyond ``speed_envelope``, else ''.

        With ``ddq`` (rad/s^2) the speed the joint reaches within the measured worst period,
        dq + ddq T: a fault before the envelope is passed, not after.
        """
        envelope, dq = self.settings.speed_envelope, np.asarray(dq, float)
        horizon = 0.0 if ddq is None or self.worst_period is None else self.worst_period
        ahead = dq + (0.0 if ddq is None else np.asarray(ddq, float)) * horizon
        over = np.flatnonzero(np.maximum(np.abs(dq), np.abs(ahead)) > envelope)
        if not over.size:
            return ''
        i = int(over[0])
        if abs(dq[i]) > envelope[i]:
            return (f'overspeed: joint {i + 1} at {dq[i]:.3g} rad/s beyond the envelope '
                    f'{envelope[i]:.3g} rad/s')
        return (f'overspeed: joint {i + 1} at {dq[i]:.3g} rad/s would reach {ahead[i]:.3g} '
                f'rad/s within the worst period {horizon * 1e3:.1f} ms, beyond the envelope '
                f'{envelope[i]:.3g} rad/s')

    def acceleration(self, q, tau, M=None):
        """
        Return the model's joint acceleration under the torque ``tau`` as sent (rad/s^2).

        ``M``: M(q) if the caller has it (it is built otherwise).

        M(q)^-1 times the part of tau that is not the model's gravity, the hold's load
        estimate or the friction feed-forward, each meant to cancel a torque the arm meets:
        friction only opposes, so a clipped torque cancels at most itself of it (a joint at
        rest against its friction stays there).
        """
        load, friction = self._cancelling
        total = np.asarray(tau, float) - load
        if not self.settings.robot_gravity_compensation:
            total = total - self.model.gravity(q)
        along = np.sign(friction) == np.sign(total)
        friction = np.where(along, np.sign(friction) * np.minimum(np.abs(friction),
                                                                  np.abs(total)), friction)
        M = self.model.mass_matrix(q) if M is None else M
        return np.linalg.solve(M, total - friction)

    def _guard_speed(self, cmd, q, dq, state_age):
        """
        Keep a torque command from taking a joint past ``speed_envelope`` (torque mode).

        The speed now is dq + a_prev age (the last torque sent acts from the state's reading
        until this one arrives). A command whose acceleration a would take a joint past the
        envelope within ``speed_guard_holds`` worst periods T (the robot holds a torque until
        the next arrives: a late step) is scaled back to one that would not (``limited``
        'speed'); one that would still pass it within T (a joint beyond the envelope already)
        latches the overspeed before it is sent. The measured ddq lags a torque that flips
        each period (an oscillating loop); the command's own effect does not. Until a second
        of steps is known, T is at least ``SPEED_GUARD_START``.
        """
        s = self.settings
        envelope = s.speed_envelope
        horizon = self.worst_period or 0.0
        if self._first_t is None or self._t - self._first_t < WORST_WINDOW:
            horizon = max(horizon, SPEED_GUARD_START)  # no worst period known yet
        M = self.model.mass_matrix(q)   # once a step: ~40 us each at 500 Hz
        accel = self.acceleration(q, cmd.values, M)
        now = dq + self._accel * state_age
        long = s.speed_guard_holds * horizon
        allowed = np.clip(accel, (-envelope - now) / long, (envelope - now) / long)
        if np.any(allowed != accel):
            values = cmd.values + M @ (allowed - accel)
            cmd.values = np.clip(values, -s.max_torque, s.max_torque)
            cmd.limited += ('speed',)
            self._tau = cmd.values
            accel = self.acceleration(q, cmd.values, M)
        ahead = now + accel * horizon
        over = np.flatnonzero(np.abs(ahead) > envelope * (1 + 1e-9))
        if over.size:
            i = int(over[0])
            self.fault = (f'overspeed: joint {i + 1} at {now[i]:.3g} rad/s would reach '
                          f'{ahead[i]:.3g} rad/s under the torque commanded within '
                          f'{horizon * 1e3:.1f} ms, beyond the envelope {envelope[i]:.3g} rad/s')
            self._accel = np.zeros(6)
            return JointCommand(cmd.mode, np.zeros(6), 'fault', f'fault: {self.fault}',
                                cmd.dq_r, cmd.S_q, cmd.limited, cmd.reference_age, cmd.stamp)
        self._accel = accel
        return cmd

    def _watch_motion(self, t, dq, dt):
        s = self.settings
        # predictive in torque mode, where a torque held too long keeps accelerating; in velocity
        # mode the robot's own loop holds the commanded speed (within max_velocity)
        fast = self.overspeed(dq, self.ddq if self.mode == 'torque' else None)
        if fast:
            self.fault = fast
            return
        # the RMS of |S_q| over the last divergence_time: an offset and an oscillation alike
        window = self._watch.samples
        window.append((t, float(np.sum((dq - self._dq_r) ** 2))))
        while len(window) > 1 and window[1][0] <= t - s.divergence_time:
            window.popleft()
        if window[0][0] <= t - s.divergence_time:
            rms = float(np.sqrt(np.mean([v for _, v in window])))
            if rms > s.divergence_bound:
                self.fault = (f'diverged: |S_q| RMS {rms:.3g} rad/s over {s.divergence_time:g} '
                              f's above {s.divergence_bound:g}')

    def _position_hold(self, t, q, dq, dt, age, stamp):
        """Hold the joints where the hold began (module docstring); latch a drift."""
        s, zero = self.settings, np.zeros(6)
        held = self._held
        if held is None:
            held = self._held = self._begin_hold(q)
        drift = self._drift(q, held)
        if drift:
            self.fault = drift
            self._held = None
            return self._hold(t, q, dq, dt, 'fault', f'fault: {drift}', age=age, stamp=stamp)
        self._dq_r = zero
        limited = ()
        if self.mode == 'velocity':
            values = zero.copy()
        else:
            w = s.hold_bandwidth if self.period is None else \
                min(s.hold_bandwidth, s.hold_w_t / self.period)
            error = held.q - q
            # anti-windup: the integral alone never asks for more than the bound
            held.integral = np.clip(held.integral + w ** 3 * held.inertia * error * dt,
                                    -s.hold_max_torque, s.hold_max_torque)
            u = 3 * w * w * held.inertia * error + held.integral
            if np.any(np.abs(u) > s.hold_max_torque):
                limited = ('hold',)
            self.load = np.clip(u, -s.hold_max_torque, s.hold_max_torque)
            values, saturated = self._torque(q, dq, zero, zero, dt, adapt=False,
                                             damping=np.maximum(s.K_d, 3 * w * held.inertia))
            if saturated:
                limited += ('torque',)
        return JointCommand(self.mode, values, 'position_hold', 'holding the joints where the '
                            "visual loop's hold began", zero, dq.copy(), limited, age, stamp)

    def _begin_hold(self, q):
        # bumpless: the integral starts from the load the last hold found
        return _PositionHold(q.copy(), np.asarray(self.model.tool_position(q), float).copy(),
                             np.diag(self.model.mass_matrix(q)).copy(), self.load.copy())

    def _drift(self, q, held):
        """Return the 'hold_drift' fault text if q left the hold's bounds, else ''."""
        s = self.settings
        joint = np.abs(q - held.q)
        i = int(np.argmax(joint))
        why = ': the hold cannot carry the load (hold_max_torque) or something pushes the arm'
        if joint[i] > s.hold_drift_joint:
            return (f'hold_drift: joint {i + 1} {joint[i]:.3g} rad from where the hold began '
                    f'(bound {s.hold_drift_joint:g} rad){why}')
        tool = float(np.linalg.norm(np.asarray(self.model.tool_position(q)) - held.tool))
        if tool > s.hold_drift_tool:
            return (f'hold_drift: tool0 {tool * 1e3:.1f} mm from where the hold began (bound '
                    f'{s.hold_drift_tool * 1e3:g} mm){why}')
        return ''

    def _hold(self, t, q, dq, dt, state, reason, age=float('nan'), stamp=float('nan')):
        """Ramp dq_r to zero at stop_deceleration, then hold it there."""
        s = self.settings
        step = s.stop_deceleration * dt
        previous = self._dq_r
        # one factor for every joint: the fastest slows at stop_deceleration, the rest in
        # proportion, so the arm stops along its path (direction kept)
        fastest = float(np.max(np.abs(previous)))
        dq_r = previous * (1.0 - step / fastest) if fastest > step * (1 + 1e-9) \
            else np.zeros(6)
        ddq_r = (dq_r - previous) / dt if dt > 0 else np.zeros(6)
        if state == 'stopping' and not np.any(dq_r):
            state = 'holding'
        return self._command(q, dq, dq_r, ddq_r, dt, state, reason, (), adapt=False, age=age,
                             stamp=stamp)

    def _latch(self, t, q, dq, kind, reason):
        if self.fault is None:
            self.fault = f'{kind}: {reason}'
        zero = np.zeros(6)
        values = zero if q is None or self.mode == 'velocity' else \
            self._torque(q, zero, zero, zero, 0.0, adapt=False)[0]
        return JointCommand(self.mode, values, 'fault', f'fault: {self.fault}', zero,
                            zero)

    def _command(self, q, dq, dq_r, ddq_r, dt, state, reason, limited, adapt, age, stamp):
        self._dq_r = dq_r
        S_q = dq - dq_r
        if self.mode == 'velocity':
            values = dq_r.copy()
        else:
            values, saturated = self._torque(q, dq, dq_r, ddq_r, dt, adapt)
            if saturated:
                limited += ('torque',)
        return JointCommand(self.mode, values, state, reason, dq_r.copy(), S_q,
                            limited, age, stamp)

    def regressor(self, q, dq, dq_r, ddq_r):
        """Return eq. (17)'s Y_r with its friction columns: [model's Y_r, Y_f(dq_r)]."""
        return np.hstack([self.model.regressor(q, dq, dq_r, ddq_r),
                          friction_regressor(dq_r, self.settings.friction_speed)])

    @property
    def friction(self):
        """Return the friction estimate (f_v, f_c): N m s/rad and N m per joint."""
        n = self.inertial
        return self.theta[n:n + 6].copy(), self.theta[n + 6:].copy()

    def _torque(self, q, dq, dq_r, ddq_r, dt, adapt, damping=None):
        """
        Return (eq. 17's torque less what the robot adds, saturated?); adapt Theta.

        The hold's load estimate is added (the position hold's own u, or the last hold's
        when servoing); ``damping``: the hold's, instead of K_d. Saturated and clipped is the
        whole tau the actuator sees (with ``robot_gravity_compensation`` the robot's gravity
        share too), then the robot's share is taken off the command.
        """
        s = self.settings
        S_q = dq - dq_r
        Y = self.regressor(q, dq, dq_r, ddq_r)
        K_d = s.K_d if damping is None else damping
        if np.isfinite(s.damping_k_t) and self.worst_period:
            # a damping that acts on a state T old: K_d T / M_ii within damping_k_t
            K_d = np.minimum(K_d, s.damping_k_t * np.diag(self.model.mass_matrix(q)) /
                             self.worst_period)
        tau = -K_d * S_q + Y @ self.theta + self.load                              # (17)
        # what cancels a torque the arm meets (speed_ahead leaves it out of the acceleration)
        n = self.inertial
        self._cancelling = (self.load.copy(), Y[:, n:] @ self.theta[n:])
        # the actuator sees the whole tau, the robot's own gravity share included
        saturated = bool(np.any(np.abs(tau) > s.max_torque))
        values = np.clip(tau, -s.max_torque, s.max_torque)
        if s.robot_gravity_compensation:
            values = values - self.model.gravity(q)   # the part the robot adds itself
        if self._tau is not None and self.period and np.all(np.isfinite(values)):
            # one late period cannot kick the arm: the step is bounded by the mean period's
            step = s.max_torque_rate * self.period
            limited = np.clip(values, self._tau - step, self._tau + step)
            saturated |= bool(np.any(limited != values))
            values = limited
        if adapt and not saturated and dt > 0:
            # eq. 17 projected onto the box around theta0 (for a diagonal Gamma the projection
            # of the gradient law is the clip)
            moving = (np.abs(dq) > s.adapt_min_speed) & (np.abs(dq_r) > s.adapt_min_speed)
            self.theta = np.clip(self.theta - self.gamma * (Y.T @ (S_q * moving)) * dt,  # (17)
                                 self.theta_low, self.theta_high)
        if not np.all(np.isfinite(values)):
            values = np.zeros(6)
        self._tau = values
        return values, saturated
