"""
The driver seam: one host of the joint loop of eq. (17) (:class:`JointLoop`) for any robot.

A robot driver hosts the joint loop the same way whatever the robot. :class:`JointLoopHost`
takes joint references as they arrive (refused while a fault is latched) and, at the robot's
rate, steps the loop on the robot's newest state and acts on the command it returns:

- ``fault`` (the loop latched one: diverged, overspeed, hold drift, an invalid state): stop
  the robot, latch, refuse references until :meth:`JointLoopHost.clear_fault`;
- ``holding`` (a stale reference the loop has ramped to zero): stop tracking and hand the arm
  to the robot's own stop (the loop forgets the reference; counted in ``reference_timeouts``);
- anything else: apply it (a torque or a velocity, by the loop's mode).

Between steps, whatever commands the arm (a direct command too), :meth:`JointLoopHost.watch`
latches a joint beyond ``speed_envelope``. The host keeps the loop's timing, optionally a
:class:`StepRecord` of every step, and reports the status figures the drivers publish
(:meth:`JointLoopHost.figures`).

A robot is a :class:`Robot`: ``read()`` returns its :class:`RobotState`, ``apply(mode, values)``
sends a torque (N m) or a velocity (rad/s) command, ``stop()`` brings the arm to rest by the
robot's own means (its velocity loop's ramp). sim_arm's adapter drives ArmSim, ur_driver's
sends directTorque/speedJ over RTDE (docs/architecture.md, "Adding a robot driver"). No ROS
here. Thread-safe where a driver's caller and its loop are two threads: references, the
latch and the figures from either, :meth:`JointLoopHost.step` from the loop's own thread.
"""

from collections import deque
from dataclasses import dataclass
import threading
import time
from typing import Protocol, runtime_checkable

import numpy as np
from vcs_ibvs.core.friction import friction_status
from vcs_ibvs.core.joint_loop import JointReference
from vcs_ibvs.core.loop_timing import LoopTiming
from vcs_ibvs.core.validation import as_array


@dataclass
class RobotState:
    """
    A robot's joint state for one step of the joint loop.

    ``t``: the step's time on the loop's clock (s); ``effort``: the joint torques the robot
    applies (N m, gravity included; None: it does not tell); ``age``: s since the state was
    read from the robot; ``stamp``: its own time stamp (s, the robot's clock; None: t - age);
    ``speed_scaling``: the robot's speed slider in [0, 1], which scales the references.
    """

    t: float
    q: object
    dq: object
    effort: object = None
    age: float = 0.0
    stamp: float = None
    speed_scaling: float = 1.0


@runtime_checkable
class Robot(Protocol):
    """What the host needs of a robot: read its state, apply a command, stop it."""

    def read(self) -> RobotState:
        """Return the newest joint state."""

    def apply(self, mode, values):
        """Send ``values``: joint torques (N m) if ``mode`` is 'torque', else speeds (rad/s)."""

    def stop(self):
        """Bring the arm to rest by the robot's own means (its velocity loop's ramp)."""


class StepRecord:
    """
    What each joint-loop step met, for the status and a step log: the evidence of a cause.

    Per step: the period since the last step, the age of the joint state it acts on (since
    the driver read it) and its robot time stamp, the reference's age, the largest |tau| and
    |tau - tau_prev| (torque mode), the fastest joint, and the wall and thread CPU time of
    the step (wall much above CPU: the thread waited, for the CPU or for the GIL).
    ``path``: a CSV file of every step (empty: none).
    """

    COLUMNS = ('t', 'period_ms', 'state_age_ms', 'sample_t', 'reference_age_ms', 'torque_max',
               'torque_step_max', 'joint_speed_max', 'compute_ms', 'compute_cpu_ms', 'mode',
               'state')

    def __init__(self, path=''):
        self.rows = deque(maxlen=5000)
        self.file = open(path, 'w', encoding='ascii') if path else None  # noqa: SIM115
        if self.file:
            self.file.write(','.join(self.COLUMNS) + '\n')
        self._last_t = self._last_torque = None

    def add(self, t, cmd, state, compute, compute_cpu):
        """Record the step at ``t`` that made ``cmd`` (a JointCommand) on ``state``."""
        period = t - self._last_t if self._last_t is not None else float('nan')
        self._last_t = t
        torque = cmd.values if cmd.mode == 'torque' else None
        step = float(np.abs(torque - self._last_torque).max()) if torque is not None and \
            self._last_torque is not None else float('nan')
        self._last_torque = torque
        row = (t, period * 1e3, state.age * 1e3,
               float('nan') if state.stamp is None else state.stamp, cmd.reference_age * 1e3,
               float(np.abs(torque).max()) if torque is not None else float('nan'), step,
               float(np.abs(state.dq).max()), compute * 1e3, compute_cpu * 1e3)
        self.rows.append(row)
        if self.file:
            self.file.write(','.join(f'{v:.6g}' for v in row) + f',{cmd.mode},{cmd.state}\n')

    def figures(self):
        """Return the status figures of the steps kept (NaN with none)."""
        names = ('state_age_ms', 'reference_age_ms', 'torque_step_max', 'compute_ms',
                 'compute_cpu_ms')
        if not self.rows:
            return {f'step_{n}_{end}': float('nan') for n in names for end in ('p99', 'max')}
        rows = np.asarray(self.rows)
        out = {}
        for n in names:
            column = rows[:, self.COLUMNS.index(n)]
            column = column[np.isfinite(column)]
            for end, value in (('p99', lambda c: np.percentile(c, 99)), ('max', np.max)):
                out[f'step_{n}_{end}'] = round(float(value(column)), 3) if column.size \
                    else float('nan')
        return out

    def close(self):
        """Close the step log."""
        if self.file:
            self.file.close()
            self.file = None


class JointLoopHost:
    """
    Host ``loop`` (a JointLoop) on ``robot`` (a :class:`Robot`); see the module docstring.

    ``report(kind, text)`` tells the driver what happened: 'fault' (latched, the robot was
    stopped), 'stale' (a stale reference was ramped to zero, the robot was stopped),
    'fallback' (torque mode fell back to velocity mode). ``steps``: a StepRecord, or None.
    """

    def __init__(self, loop, robot, report=None, steps=None):
        self.loop, self.robot = loop, robot
        self.report = report or (lambda kind, text: None)
        self.steps = steps
        self.timing = LoopTiming()
        self.fault = None          # the latched fault's text (None: none)
        self.tracking = False      # the joint loop drives the arm
        self.last = None           # the last JointCommand
        self.reference_timeouts = 0
        self.fallbacks = 0
        self._pending = None       # the newest reference, taken by the next step
        self._lock = threading.Lock()

    @property
    def pending(self):
        """Return True if a reference waits for the next step."""
        return self._pending is not None

    @property
    def active(self):
        """Return True if the next step has anything to do (tracking, or a reference waits)."""
        return self.tracking or self._pending is not None

    def set_reference(self, received, dq_r, ddq_r, stamp=float('nan'), adapt=True):
        """
        Hand over a joint reference for the next step; return False (refused) while faulted.

        ``received``: its arrival by the loop's clock (s); ValueError unless dq_r and ddq_r
        are 6 finite values each; ``adapt=False``: a hold of the visual loop.
        """
        ref = JointReference(float(received), as_array(dq_r, (6,), 'dq_r').copy(),
                             as_array(ddq_r, (6,), 'ddq_r').copy(), float(stamp), bool(adapt))
        with self._lock:
            if self.fault is not None:
                return False
            self._pending = ref
        return True

    def release(self, keep_pending=False):
        """Stop tracking (a direct command, or the driver's own stop, takes over)."""
        with self._lock:
            if not keep_pending:
                self._pending = None
            self.tracking = False

    def latch(self, reason):
        """Latch the fault ``reason``: stop tracking and the robot, report; refuse references."""
        with self._lock:
            self.fault, self._pending, self.tracking = reason, None, False
        self.robot.stop()
        self.report('fault', reason)

    def clear_fault(self):
        """Clear the latch and the loop's; the loop then waits for a new reference."""
        with self._lock:
            self.fault, self._pending, self.tracking = None, None, False
        self.loop.clear_fault()

    def watch(self, dq, ahead=True):
        """
        Latch 'overspeed' on a joint beyond the envelope, whatever commands the arm.

        With ``ahead``, while the loop tracks in torque mode, a joint that will be beyond it
        within the worst period (JointLoop.overspeed). Return the fault's text, or ''.
        """
        if self.fault is not None:
            return ''
        loop = self.loop
        predict = ahead and self.tracking and loop.mode == 'torque'
        fast = loop.overspeed(dq, loop.ddq if predict else None)
        if fast:
            self.latch(fast)
        return fast

    def step(self):
        """
        Take the waiting reference, step the loop on the robot's state, act on its command.

        Return True if a command was applied (nothing is done unless :attr:`active`).
        """
        with self._lock:
            ref, self._pending = self._pending, None
        if ref is None and not self.tracking:
            return False
        wall, cpu = time.monotonic(), time.thread_time()
        state = self.robot.read()
        loop = self.loop
        if ref is not None:
            scale = state.speed_scaling
            loop.set_reference(ref.received, ref.dq_r * scale, ref.ddq_r * scale, ref.stamp,
                               ref.adapt)
            self.tracking = True
        fallback = loop.fallback
        cmd = loop.step(state.t, state.q, state.dq, state.effort, state.age, state.stamp)
        if loop.fallback and not fallback:
            with self._lock:
                self.fallbacks += 1
            self.report('fallback', f'{loop.fallback}: the CPU cannot keep the torque loop in '
                        'time')
        self.timing.mark(state.t)
        self.last = cmd
        sent = self._act(cmd)
        if self.steps is not None:
            with self._lock:  # figures() reads the records from another thread
                self.steps.add(state.t, cmd, state, time.monotonic() - wall,
                               time.thread_time() - cpu)
        return sent

    def _act(self, cmd):
        """Act on the loop's command: latch, stop and hand over, or apply it."""
        if cmd.state == 'fault':
            self.latch(self.loop.fault)
            return False
        if cmd.state == 'holding':  # the stale reference has been ramped to zero
            self.tracking = False
            self.loop.clear_reference()
            with self._lock:
                self.reference_timeouts += 1
            self.robot.stop()
            self.report('stale', f'{cmd.reason}: arm stopped')
            return False
        self.robot.apply(cmd.mode, cmd.values)
        return True

    def figures(self):
        """Return the status figures of the joint loop, rounded as the drivers publish them."""
        timing, cmd = self.timing.figures(), self.last
        with self._lock:
            steps = self.steps.figures() if self.steps is not None else {}
            counts = {'reference_timeouts': self.reference_timeouts,
                      'fallbacks': self.fallbacks}
        return {'joint_loop_mode': self.loop.mode,
                'joint_loop_fallback': self.loop.fallback,
                'tracking': self.tracking,
                'joint_state': cmd.state if cmd and self.tracking else '',
                'joint_loop_rate': round(timing['rate_hz'], 1),
                'joint_loop_period_ms_median': round(timing['period_ms_median'], 3),
                'joint_loop_period_ms_p99': round(timing['period_ms_p99'], 3),
                'joint_loop_period_ms_max': round(timing['period_ms_max'], 3),
                **steps,
                'S_q': round(float(np.abs(cmd.S_q).max()), 4) if cmd else 0.0,
                'reference_age_ms': round(cmd.reference_age * 1e3, 1) if cmd else float('nan'),
                **friction_status(*self.loop.friction),
                **counts}

    def close(self):
        """Close the step log."""
        if self.steps is not None:
            self.steps.close()
