"""``URBridge``: the bridge's state, its caller side and its outputs (see the package)."""

from collections import deque
import queue
import threading
import time

import numpy as np
from vcs_ibvs.core.friction import friction_status
from vcs_ibvs.core.joint_loop import JointLoop, LoopTiming
from vcs_ibvs.ur_driver.commands import CommandIntake, Limits, refusal_age, REFUSAL_REASONS
from vcs_ibvs.ur_driver.connection import RtdeConnection, RtdeFactory
from vcs_ibvs.ur_driver.controller import format_version, generation
from vcs_ibvs.ur_driver.health import FAULTS, HealthWatch
from vcs_ibvs.ur_driver.loop import RtdeLoop, StepRecord


class URBridge(CommandIntake, RtdeConnection, HealthWatch, RtdeLoop):
    """
    Run the RTDE connection, health checks and commands in a thread (see the package docstring).

    ``on_state(sample)`` is called for every new RTDE sample and ``on_event(status)`` on every
    state change, both from the bridge's thread. ``limits`` defaults to the UR5's. With
    ``reconnected`` the first connection counts as a reconnect (a restarted client process).
    """

    def __init__(self, config, limits=None, factory=None, on_state=None, on_event=None,
                 log=None, reconnected=False, model=None):
        config.validate()
        self.config = config
        self.limits = limits or Limits.ur5()
        self.factory = factory or RtdeFactory()
        self.on_state = on_state or (lambda sample: None)
        self.on_event = on_event or (lambda status: None)
        self._log_callback = log or (lambda level, message: None)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._wake = threading.Event()
        self._requests = queue.Queue()
        self._thread = None
        self._rx = self._cx = None
        self._connected = False
        self._command = None
        self.state = 'connecting'
        self.fault = None
        self.version = None
        self.frequency = None
        self.torque_error = None
        self.motion = 'idle'
        self.last_error = ''
        self.state_reason = ''
        self.last_refusal = ('', None)   # (text, monotonic time) of the last refused command
        self.sample = None
        self.refused = dict.fromkeys(REFUSAL_REASONS, 0)
        self.counts = {'commands_sent': 0, 'timeouts': 0, 'speed_stops': 0, 'connects': 0,
                       'connect_attempts': 0, 'disconnects': 0, 'recoveries': 0,
                       'overruns': 0, 'cycles': 0, 'reference_timeouts': 0, 'fallbacks': 0}
        self._delay = config.reconnect_min_delay
        self._next_attempt = 0.0
        self._cycle_times = deque(maxlen=500)
        self._stop_started = None
        self._reconnected = bool(reconnected)
        self.joint_loop = None
        if config.joint_loop is not None:
            if model is None:
                from vcs_ibvs.arm.ur5 import UR5Model
                model = UR5Model()
            self.joint_loop = JointLoop(model, config.joint_loop, config.theta0)
        self._tracking = False        # the joint loop drives the arm
        self._pending_reference = None
        self.last_joint = None
        self._joint_timing = LoopTiming()
        self._steps = StepRecord(config.step_log if self.joint_loop is not None else '')

    def start(self):
        """Start the I/O thread."""
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name='ur_bridge', daemon=True)
            self._thread.start()

    def close(self, timeout=5.0):
        """Stop the arm and the control script (when healthy), disconnect, end the thread."""
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout)

    def recover(self, timeout=15.0):
        """Ask the I/O thread to clear a latched fault; return (success, message)."""
        return self._ask('recover', timeout)

    def reconnect_now(self, timeout=1.0):
        """Skip the back-off: try to reconnect at once; return (success, message)."""
        return self._ask('reconnect', timeout)

    def halt(self, reason):
        """Stop the arm and latch 'commander' (``reason``: who else commands) until recover."""
        self._requests.put(('halt', threading.Event(), [], (reason,)))
        self._wake.set()

    def status(self):
        """Return the status figures as a dict of plain values."""
        with self._lock:
            times = list(self._cycle_times)
            rate = (len(times) - 1) / (times[-1] - times[0]) if len(times) > 10 and \
                times[-1] > times[0] else 0.0
            periods = np.diff(times) if len(times) > 10 else np.zeros(1)
            status = {
                'state': self.state, 'robot_ip': self.config.robot_ip,
                'controller_version': format_version(self.version),
                'generation': generation(self.version),
                'rtde_frequency': self.frequency or 0.0, 'loop_rate': round(rate, 1),
                'loop_period_p99_ms': round(float(np.percentile(periods, 99)) * 1e3, 3),
                'motion': self.motion, 'fault': self.fault or '',
                'torque_mode': ('unknown' if self.version is None else
                                'available' if not self.torque_error else 'unavailable'),
                'torque_error': self.torque_error or '',
                'last_error': self.last_error,
                'state_reason': self.state_reason,
                'last_refusal': self.last_refusal[0],
                'last_refusal_age_s': refusal_age(self.last_refusal[1]),
                'next_attempt_in': round(max(0.0, self._next_attempt - time.monotonic()), 2)
                if self.state == 'disconnected' else 0.0,
                'watchdog_frequency': self.config.watchdog_frequency,
                'command_timeout': self.config.command_timeout,
                'safety_mode': self.sample.safety_mode if self.sample else -1,
                'speed_scaling': self.sample.speed_scaling if self.sample else 1.0,
            }
            status.update(self.counts)
            status.update(self._joint_status())
            status['refused_total'] = sum(self.refused.values())
            status.update({f'refused_{k}': v for k, v in self.refused.items()})
        return status

    def _joint_status(self):
        """Return the joint loop's figures for the status (empty without one)."""
        if self.joint_loop is None:
            return {}
        timing, cmd = self._joint_timing.figures(), self.last_joint
        return {'joint_loop_mode': self.joint_loop.mode,
                'joint_loop_fallback': self.joint_loop.fallback,
                'tracking': self._tracking,
                'joint_state': cmd.state if cmd and self._tracking else '',
                'joint_loop_rate': round(timing['rate_hz'], 1),
                'joint_loop_period_ms_median': round(timing['period_ms_median'], 3),
                'joint_loop_period_ms_p99': round(timing['period_ms_p99'], 3),
                'joint_loop_period_ms_max': round(timing['period_ms_max'], 3),
                **self._steps.figures(),
                'S_q': round(float(np.abs(cmd.S_q).max()), 4) if cmd else 0.0,
                **friction_status(*self.joint_loop.friction),
                'reference_age_ms': round(cmd.reference_age * 1e3, 1) if cmd else float('nan')}

    def _ask(self, kind, timeout):
        if self._thread is None or not self._thread.is_alive():
            return False, 'the bridge is not running'
        done, result = threading.Event(), []
        self._requests.put((kind, done, result, ()))
        self._wake.set()
        if not done.wait(timeout):
            return False, f'{kind} still in progress after {timeout:g} s'
        return result[0]

    def _set_state(self, state, error=None):
        changed = state != self.state or (error and error != self.last_error)
        with self._lock:
            self.state = state
            self.state_reason = error or ('' if state == 'running' else self.state_reason)
            if error:
                self.last_error = error
        if error:
            severe = state in FAULTS and state != 'reconnected' or state == 'disconnected'
            self.log('error' if severe else 'warn', error)
        if changed:
            self._emit(self.on_event, self.status())

    def log(self, level, message):
        """Hand ``message`` to the log callback ('error', 'warn' or 'info'); never raise."""
        try:
            self._log_callback(level, message)
        except Exception:  # logging must not take the I/O loop down
            pass

    def _emit(self, callback, value):
        try:
            callback(value)
        except Exception as error:  # a failing consumer must not take the I/O loop down
            self.log('warn', f'bridge callback failed: {error!r}')
