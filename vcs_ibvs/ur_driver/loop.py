"""
The RTDE loop: one cycle per sample, what each cycle sends, and the joint loop in it.

While running, each cycle sends one of: the held command (until ``command_timeout``), the
joint loop's output (``JointLoop`` tracking the reference of ``submit_reference``), the
ramp to rest (``speedJ(0)``, then ``speedStop`` at rest) or a watchdog kick. In a latched
fault only the ramp and the kick, and only while the script runs (``HOLDS``).
"""

from collections import deque
import queue
import time

import numpy as np
from vcs_ibvs.ur_driver.commands import CommandRefused, validate_command
from vcs_ibvs.ur_driver.connection import BLOCKING_TIMEOUT
from vcs_ibvs.ur_driver.health import AT_REST, HOLDS

# Velocity commands and joint references are scaled by ur_rtde's getSpeedScalingCombined():
# the trajectory limiter's speed_scaling times the speed slider's target_speed_fraction,
# ramped from 0 after a pause (as UR's ROS 2 driver does). Whether the controller also
# slows streamed speedJ by the slider, UR's documents do not agree; scaling here can at worst
# slow the arm twice, never speed it up.


class StepRecord:
    """
    What each joint-loop step met, for the status and ``step_log``: the evidence of a cause.

    Per step: the period since the last step, the age of the joint state it acts on (since
    the bridge read it) and its controller time stamp, the reference's age, the largest |tau|
    and |tau - tau_prev| (torque mode), the fastest joint, and the wall and thread CPU time
    of the step (wall much above CPU: the thread waited, for the CPU or for the GIL).
    ``step_log``: a CSV file of every step (empty: none).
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

    def add(self, t, cmd, sample, compute, compute_cpu):
        """Record the step at ``t`` that sent ``cmd`` (a JointCommand) on ``sample``."""
        period = t - self._last_t if self._last_t is not None else float('nan')
        self._last_t = t
        torque = cmd.values if cmd.mode == 'torque' else None
        step = float(np.abs(torque - self._last_torque).max()) if torque is not None and \
            self._last_torque is not None else float('nan')
        self._last_torque = torque
        row = (t, period * 1e3, (t - sample.received) * 1e3, sample.timestamp,
               cmd.reference_age * 1e3,
               float(np.abs(torque).max()) if torque is not None else float('nan'), step,
               float(np.abs(sample.qd).max()), compute * 1e3, compute_cpu * 1e3)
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


class RtdeLoop:
    """
    The I/O thread: run cycles in step with the stream until close().

    A mixin of ``URBridge``, whose ``__init__`` sets the state these methods use.
    """

    def _run(self):
        previous = None
        try:
            while not self._stop.is_set():
                start = time.monotonic()
                self._serve_requests()
                if not self._connected:
                    self._connect_when_due()
                    previous = None
                    continue
                try:
                    self._cycle()
                except Exception as error:  # a bug here must stop commands, not the thread
                    self.log('error', f'ur_bridge cycle failed: {error!r}')
                    self._lost(f'internal error {error!r}')
                period = 1.0 / (self.frequency or 125.0)
                with self._lock:
                    self._cycle_times.append(start)
                    self.counts['cycles'] += 1
                    if previous is not None and start - previous > 2.0 * period:
                        self.counts['overruns'] += 1
                previous = start
                if self._connected:
                    self._wait_for_sample(start + 1.5 * period)
        finally:
            self._shutdown()
            self._steps.close()

    def _wait_for_sample(self, until):
        """Sleep until the next RTDE sample arrives (the loop runs in step with the stream)."""
        last = self.sample.timestamp if self.sample else None
        rx = self._rx
        while time.monotonic() < until and not self._stop.is_set():
            if rx.getTimestamp() != last:
                return
            time.sleep(0.0002)

    def _serve_requests(self):
        while True:
            try:
                kind, done, result, args = self._requests.get_nowait()
            except queue.Empty:
                return
            try:
                act = {'recover': self._do_recover, 'reconnect': self._do_reconnect,
                       'halt': self._do_halt}[kind]
                result.append(act(*args))
            except Exception as error:  # a failure is the caller's answer, not the thread's end
                result.append((False, f'{kind} failed: {error}'))
            done.set()

    def _cycle(self):
        rx, cx = self._rx, self._cx
        try:
            if not rx.isConnected() or cx is not None and not cx.isConnected():
                which = 'receive' if not rx.isConnected() else 'control'
                self._lost(f'RTDE connection lost ({which} interface)')
                return
            sample = self._read_sample()
            if sample is not None:
                self._emit(self.on_state, sample)
            if self._check_health():
                self._watch_speed()
            if self.fault is not None:
                if self.fault in HOLDS:  # the script is up: bring the arm to rest, keep it idle
                    self._hold_step(cx)
                return
            self._command_step(cx)
        except (RuntimeError, TimeoutError) as error:
            # ur_rtde raises RuntimeError when a write fails and its own reconnect fails
            self._lost(f'RTDE error: {error}')

    def _hold_step(self, cx):
        """Bring a moving arm to rest, else kick the watchdog; send no command."""
        self._command, self._tracking, self._pending_reference = None, False, None
        if self.motion != 'idle':
            self._command_step(cx)
        elif self.config.watchdog_frequency > 0:
            cx.kickWatchdog()

    def _command_step(self, cx):
        cfg, cmd, now = self.config, self._command, time.monotonic()
        period = 1.0 / self.frequency
        if cmd is not None and now - cmd.stamp > cfg.command_timeout:
            self._command = cmd = None
            with self._lock:
                self.counts['timeouts'] += 1
        if cmd is not None:
            try:
                validate_command(cmd.kind, cmd.values, self.limits, self.sample.q,
                                 cfg.joint_limit_margin)
            except CommandRefused as refusal:  # the held command reached a joint limit
                self._command = cmd = None
                self._refuse(refusal)
                self.log('error', str(refusal))
        with self._lock:
            pending, self._pending_reference = self._pending_reference, None
        if pending is not None and self.fault is None:
            received, dq_r, ddq_r, stamp, adapt = pending
            scale = self.sample.speed_scaling
            self.joint_loop.set_reference(received, dq_r * scale, ddq_r * scale, stamp, adapt)
            self._tracking, self._command = True, None
            cmd = None
        if cmd is not None:
            self._tracking = False  # a direct command takes over from the joint reference
            values = cmd.values * (self.sample.speed_scaling if cmd.kind == 'velocity' else 1.0)
            self._send(cx, cmd.kind, values, period)
            return
        if self._tracking and self._joint_step(cx, now, period):
            return
        if self.motion == 'idle':
            if cfg.watchdog_frequency > 0:
                cx.kickWatchdog()
            return
        # no live command after motion: ramp down (real-time), then speedStop at rest
        if self._stop_started is None:
            self._stop_started = now
            self.motion = 'stopping'
        moving = np.abs(self.sample.qd).max() > AT_REST
        if moving and now - self._stop_started < 0.2 + 3.2 / cfg.stop_deceleration:
            cx.speedJ([0.0] * 6, cfg.stop_deceleration, period)
            return
        self._blocking('speedStop', cx.speedStop, BLOCKING_TIMEOUT, cfg.stop_deceleration)
        self.motion, self._stop_started = 'idle', None
        with self._lock:
            self.counts['speed_stops'] += 1

    def _send(self, cx, kind, values, period):
        if kind == 'velocity':
            cx.speedJ(values.tolist(), self.config.speedj_acceleration, period)
        else:
            cx.directTorque(values.tolist())
        self.motion, self._stop_started = kind, None
        with self._lock:
            self.counts['commands_sent'] += 1

    def _joint_step(self, cx, now, period):
        """Run the joint loop on the newest sample; return True if it sent a command."""
        loop, sample, cpu = self.joint_loop, self.sample, time.thread_time()
        fallback = loop.fallback
        cmd = loop.step(now, sample.q, sample.qd, sample.effort, now - sample.received,
                        sample.timestamp)
        if loop.fallback and not fallback:
            with self._lock:
                self.counts['fallbacks'] += 1
            self.log('warn', f'{loop.fallback}: the CPU cannot keep the torque loop in time')
            self._emit(self.on_event, self.status())
        self._joint_timing.mark(now)
        self.last_joint = cmd
        sent = self._joint_send(cx, loop, cmd, period)
        with self._lock:  # status() reads the records from another thread
            self._steps.add(now, cmd, sample, time.monotonic() - now, time.thread_time() - cpu)
        return sent

    def _joint_send(self, cx, loop, cmd, period):
        """Act on the joint loop's command: latch, stop, or send it."""
        if cmd.state == 'fault':
            self._runaway(loop.fault)
            return False
        if cmd.state == 'holding':  # the stale reference has been ramped to zero
            self._tracking = False
            loop.clear_reference()
            with self._lock:
                self.counts['reference_timeouts'] += 1
            self.log('warn', f'{cmd.reason}: arm stopped')
            return False
        self._send(cx, cmd.mode, cmd.values, period)
        return True
