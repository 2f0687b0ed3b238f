"""
Command checks: the joint limits, why a command is refused, and the bridge's intake.

A command is checked when it arrives (``submit``, in the caller's thread: its shape and
limits, the bridge's state, the last joint positions; ``check_command``, which
``BridgeProcess`` uses too) and again in every cycle that sends it (a held command that has
reached a position limit is dropped).
"""

from dataclasses import dataclass
import threading
import time

import numpy as np

REFUSAL_REASONS = ('length', 'non_finite', 'velocity_limit', 'effort_limit', 'joint_limit',
                   'torque_unsupported', 'no_joint_loop', 'connecting', 'disconnected',
                   'protective_stop', 'emergency_stop', 'program_stopped', 'runaway',
                   'commander', 'reconnected', 'recovering', 'stopped')


class CommandRefused(ValueError):
    """A command the bridge does not send; ``reason`` is one of REFUSAL_REASONS."""

    def __init__(self, reason, message):
        super().__init__(message)
        self.reason = reason


@dataclass
class Limits:
    """Joint limits: positions ``lower``/``upper`` (rad), ``velocity`` (rad/s), ``effort`` (Nm)."""

    lower: tuple
    upper: tuple
    velocity: tuple
    effort: tuple

    @classmethod
    def ur5(cls):
        """Return the limits of the UR5 model (example-robot-data URDF)."""
        from vcs_ibvs.arm.ur5 import UR5Model
        return cls.of(UR5Model())

    @classmethod
    def of(cls, model):
        """Return the limits of a robot model (``lower``, ``upper``, velocity, effort)."""
        return cls(tuple(model.lower), tuple(model.upper), tuple(model.velocity_limit),
                   tuple(model.effort_limit))


@dataclass
class Command:
    """The latest command: 'velocity' or 'torque' values and when it arrived (monotonic s)."""

    kind: str
    values: np.ndarray
    stamp: float


def validate_command(kind, values, limits, q=None, margin=0.05):
    """
    Return ``values`` as a (6,) float array, or raise CommandRefused.

    ``kind`` is 'velocity' (rad/s, |qd| <= limits.velocity) or 'torque' (N m, |tau| <=
    limits.effort). With the joint positions ``q``, a command that drives a joint within
    ``margin`` of a position limit (or beyond it) further outward is refused.
    """
    try:
        arr = np.asarray(values, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise CommandRefused('non_finite', f'{kind} command is not numeric') from None
    if arr.shape != (6,):
        raise CommandRefused('length', f'{kind} command has {arr.size} values, expected 6 '
                             '(UR joint order)')
    if not np.all(np.isfinite(arr)):
        raise CommandRefused('non_finite', f'{kind} command has non-finite values '
                             f'{arr.tolist()}')
    bound, unit, reason = ((limits.velocity, 'rad/s', 'velocity_limit') if kind == 'velocity'
                           else (limits.effort, 'N m', 'effort_limit'))
    over = np.flatnonzero(np.abs(arr) > np.asarray(bound))
    if over.size:
        i = int(over[0])
        raise CommandRefused(reason, f'{kind} command joint {i}: |{arr[i]:g}| exceeds the '
                             f'limit {bound[i]:g} {unit}')
    if q is not None:
        q = np.asarray(q, float)
        low = (q <= np.asarray(limits.lower) + margin) & (arr < 0)
        high = (q >= np.asarray(limits.upper) - margin) & (arr > 0)
        bad = np.flatnonzero(low | high)
        if bad.size:
            i = int(bad[0])
            edge = 'lower' if low[i] else 'upper'
            limit = limits.lower[i] if low[i] else limits.upper[i]
            raise CommandRefused('joint_limit', f'{kind} command joint {i}: moves outward at '
                                 f'q = {q[i]:.4f} rad, within {margin:g} rad of its {edge} '
                                 f'limit {limit:.4f}')
    return arr


def refusal_age(when):
    """Return the seconds since ``when`` (monotonic, rounded to 10 ms), NaN for None."""
    return float('nan') if when is None else round(time.monotonic() - when, 2)


def refuse_unless_running(what, state, reason, torque_error=''):
    """
    Raise CommandRefused unless the bridge is running and the command can be applied.

    ``reason``: why the bridge is in ``state``; ``torque_error``: set when the command needs
    directTorque and this controller cannot (the refusal's text).
    """
    if state != 'running':
        kind = state if state in REFUSAL_REASONS else 'disconnected'
        raise CommandRefused(kind, f'{what} refused: driver is {state}'
                             + (f' ({reason})' if reason else ''))
    if torque_error:
        raise CommandRefused('torque_unsupported', torque_error)


def check_command(kind, values, limits, margin, running, what=None, q=None):
    """
    Return the checked values of a command, or raise CommandRefused.

    Its shape and limits first, then the bridge's state: ``running`` is (state, reason,
    torque_error or '' when the command needs no directTorque), as ``refuse_unless_running``
    takes them; with the joint positions ``q``, the position limits (``validate_command``).
    """
    what = what or f'{kind} command'
    arr = validate_command(kind, values, limits, None, margin)
    refuse_unless_running(what, *running)
    if q is not None:
        validate_command(kind, arr, limits, q, margin)
    return arr


def require_joint_loop(settings):
    """Raise CommandRefused('no_joint_loop') unless a joint loop is configured (``settings``)."""
    if settings is None:
        raise CommandRefused('no_joint_loop', 'joint reference refused: no joint loop is '
                             'configured (BridgeConfig.joint_loop)')


class Refusals:
    """The commands refused, by reason, and the last one (its text, when)."""

    def __init__(self):
        self._lock = threading.Lock()
        self.counts = dict.fromkeys(REFUSAL_REASONS, 0)
        self.last = ('', None)   # (text, monotonic time) of the last refused command

    def count(self, refusal):
        """Count the CommandRefused ``refusal``."""
        with self._lock:
            self.counts[refusal.reason] = self.counts.get(refusal.reason, 0) + 1
            self.last = (str(refusal), time.monotonic())

    def figures(self):
        """Return 'refused_total' and 'refused_<reason>' for every reason."""
        with self._lock:
            counts = dict(self.counts)
        return {'refused_total': sum(counts.values()),
                **{f'refused_{k}': v for k, v in counts.items()}}


class CommandIntake:
    """
    The caller side of commands: check, refuse (counted in ``refusals``) or hand over.

    A command goes to ``drive`` (the Drive's held command), a joint reference to ``host``
    (the JointLoopHost, None without a joint loop); ``shared`` (the BridgeState) and ``link``
    (the RtdeLink: whether directTorque acts) tell whether the bridge can apply them.
    """

    def __init__(self, config, limits, shared, drive, link, host, refusals):
        self.config, self.limits = config, limits
        self.shared, self.drive, self.link, self.host = shared, drive, link, host
        self.refusals = refusals

    def submit(self, kind, values):
        """
        Validate a command and hand it to the I/O thread; return it as an array.

        Raises CommandRefused (counted by reason, stored as the last error) when the command
        is malformed, beyond the limits, a torque on a controller without directTorque, or the
        bridge is not running. A refused command also cancels the held one.
        """
        try:
            if kind not in ('velocity', 'torque'):
                raise ValueError(f'unknown command kind {kind!r}')
            arr = self._check(kind, values, kind == 'torque')
        except CommandRefused as refusal:
            self.drive.command = None
            self.refusals.count(refusal)
            raise
        self.drive.command = Command(kind, arr, time.monotonic())
        return arr

    def submit_reference(self, dq_r, ddq_r, stamp=float('nan'), adapt=True):
        """
        Validate a joint reference for the joint loop and hand it over; return dq_r.

        Refused (CommandRefused) as a velocity command is, and when no joint loop is
        configured or it runs in torque mode on a controller without directTorque.
        ``adapt=False``: a hold of the visual loop, tracked without adapting Theta.
        """
        try:
            require_joint_loop(self.config.joint_loop)
            dq_r = self._check('velocity', dq_r, self.config.joint_loop.mode == 'torque',
                               what='joint reference')
            ddq_r = np.asarray(ddq_r, float).reshape(-1)
            if ddq_r.shape != (6,) or not np.all(np.isfinite(ddq_r)):
                raise CommandRefused('non_finite', f'joint reference: ddq_r must be 6 finite '
                                     f'values, got {ddq_r.tolist()}')
        except CommandRefused as refusal:
            self.refusals.count(refusal)
            raise
        self.host.set_reference(time.monotonic(), dq_r, ddq_r, float(stamp), bool(adapt))
        return dq_r

    def _check(self, kind, values, needs_torque, what=None):
        """Return the checked values of a command, or raise CommandRefused."""
        with self.shared.lock:
            state, reason, sample = self.shared.state, self.shared.state_reason, \
                self.shared.sample
            torque_error = self.link.torque_error
        return check_command(kind, values, self.limits, self.config.joint_limit_margin,
                             (state, reason, needs_torque and torque_error), what,
                             sample.q if sample else None)
