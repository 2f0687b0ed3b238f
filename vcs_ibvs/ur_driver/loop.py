"""
The RTDE loop: one cycle per sample, what each cycle sends, and the joint loop in it.

While running, each cycle sends one of: the held command (until ``command_timeout``), the
joint loop's output (the ``JointLoopHost`` tracking the reference of ``submit_reference``),
the ramp to rest (``speedJ(0)``, then ``speedStop`` at rest) or a watchdog kick. In a latched
fault only the ramp and the kick, and only while the script runs (``HOLDS``). While
disconnected, it probes and connects when the back-off allows (``RtdeLink``), then checks the
robot's health and holds after a reconnect.
"""

from collections import deque
import time

import numpy as np
from vcs_ibvs.ur_driver.commands import CommandRefused, validate_command
from vcs_ibvs.ur_driver.connection import BLOCKING_TIMEOUT
from vcs_ibvs.ur_driver.controller import format_version, generation
from vcs_ibvs.ur_driver.health import AT_REST, HOLDS

# Velocity commands and joint references are scaled by ur_rtde's getSpeedScalingCombined():
# the trajectory limiter's speed_scaling times the speed slider's target_speed_fraction,
# ramped from 0 after a pause (as UR's ROS 2 driver does). Whether the controller also
# slows streamed speedJ by the slider, UR's documents do not agree; scaling here can at worst
# slow the arm twice, never speed it up.

ASLEEP_SHARE = 0.7  # of a period after a cycle's start, before polling for the next sample


class RtdeLoop:
    """
    The I/O thread: run cycles in step with the stream until ``stop`` is set.

    Its parts: ``link`` (RtdeLink), ``health`` (HealthWatch), ``robot`` (RtdeRobot: what is
    sent), ``host`` (JointLoopHost, None without a joint loop), ``refusals`` (a held command
    refused at a limit is counted there), and the shared ``shared`` (BridgeState), ``drive``
    (Drive), ``requests`` (Requests).
    """

    def __init__(self, config, link, health, robot, host, refusals, shared, drive, requests,
                 limits):
        self.config, self.limits = config, limits
        self.link, self.health, self.robot, self.host = link, health, robot, host
        self.refusals, self.shared, self.drive, self.requests = refusals, shared, drive, \
            requests
        self.cycle_times = deque(maxlen=500)   # monotonic starts of the last cycles
        self.handlers = {'recover': health.recover, 'reconnect': link.reconnect_now,
                         'halt': health.halt}

    def run(self, stop):
        """Run cycles until ``stop`` (an Event) is set; then stop the arm and disconnect."""
        previous = None
        try:
            while not stop.is_set():
                start = time.monotonic()
                self.requests.serve(self.handlers)
                if not self.link.connected:
                    self._connect_when_due()
                    previous = None
                    continue
                try:
                    self._cycle()
                except Exception as error:  # a bug here must stop commands, not the thread
                    self.shared.outlets.log('error', f'ur_bridge cycle failed: {error!r}')
                    self.link.lose(f'internal error {error!r}')
                period = 1.0 / (self.link.frequency or 125.0)
                with self.shared.lock:
                    self.cycle_times.append(start)
                    self.shared.counts['cycles'] += 1
                    if previous is not None and start - previous > 2.0 * period:
                        self.shared.counts['overruns'] += 1
                previous = start
                if self.link.connected:
                    self._wait_for_sample(start, period, stop)
        finally:
            self.link.shutdown()
            if self.host is not None:
                self.host.close()

    def _wait_for_sample(self, start, period, stop):
        """
        Sleep until the next RTDE sample arrives (the loop runs in step with the stream).

        The cycle started on a sample, so the next comes about ``period`` after ``start``:
        sleep through ``ASLEEP_SHARE`` of it at once, then poll every 0.2 ms, for up to 1.5
        periods. (Polling all the period woke the thread 40 times per sample at 125 Hz.)
        """
        last = self.shared.sample.timestamp if self.shared.sample else None
        rx = self.link.rx
        time.sleep(max(0.0, start + ASLEEP_SHARE * period - time.monotonic()))
        until = start + 1.5 * period
        while time.monotonic() < until and not stop.is_set():
            if rx.getTimestamp() != last:
                return
            time.sleep(0.0002)

    def _connect_when_due(self):
        """Probe and connect when the back-off allows; check the health, hold on a reconnect."""
        link, shared, cfg, host = self.link, self.shared, self.config, self.config.robot_ip
        if not link.due(self.requests.wake):
            return
        shared.count('connect_attempts')
        if shared.state not in ('disconnected', 'connecting'):
            shared.enter('connecting')
        try:
            version = tuple(link.factory.probe(host, cfg.connect_timeout))
            stopped = link.connect(version)
        except Exception as error:  # the robot may refuse in many ways: report, retry
            shared.enter('disconnected', link.failed(error))
            return
        if stopped:
            shared.fault = stopped  # the script cannot start now: on recovery
        reconnect = link.connected_now()
        self.drive.idle()
        self.drive.stop_started = None
        if shared.fault == 'program_stopped':
            shared.fault = None  # the (re)connect started the control script again
        self.health.read_sample()
        self.health.stop_if_moving()
        if self.health.check() and reconnect and not cfg.resume_after_reconnect:
            shared.fault = 'reconnected'
            shared.enter('reconnected', f'reconnected to the robot at {host}: holding, nothing '
                         'is sent until ~/recover (resume_after_reconnect is false)')
        if shared.fault is None:
            shared.enter('running')
            shared.outlets.log('info', f'connected to {host}: PolyScope '
                               f'{format_version(version)} ({generation(version)}), RTDE '
                               f'{link.frequency:g} Hz'
                               + (f'; {link.torque_error}' if link.torque_error else ''))

    def _cycle(self):
        rx, cx = self.link.rx, self.link.cx
        try:
            if not rx.isConnected() or cx is not None and not cx.isConnected():
                which = 'receive' if not rx.isConnected() else 'control'
                self.link.lose(f'RTDE connection lost ({which} interface)')
                return
            sample = self.health.read_sample()
            if sample is not None:
                self.shared.outlets.emit(self.shared.outlets.on_state, sample)
            if self.health.check():
                self.health.watch_speed()
            if self.shared.fault is not None:
                if self.shared.fault in HOLDS:  # the script is up: bring the arm to rest, idle
                    self._hold_step(cx)
                return
            self._command_step(cx)
        except (RuntimeError, TimeoutError) as error:
            # ur_rtde raises RuntimeError when a write fails and its own reconnect fails
            self.link.lose(f'RTDE error: {error}')

    def _hold_step(self, cx):
        """Bring a moving arm to rest, else kick the watchdog; send no command."""
        self.drive.command = None
        if self.host is not None:
            self.host.release()
        if self.drive.motion != 'idle':
            self._command_step(cx)
        elif self.config.watchdog_frequency > 0:
            cx.kickWatchdog()

    def _command_step(self, cx):
        cfg, drive, host, now = self.config, self.drive, self.host, time.monotonic()
        cmd, sample = drive.command, self.shared.sample
        if cmd is not None and now - cmd.stamp > cfg.command_timeout:
            drive.command = cmd = None
            self.shared.count('timeouts')
        if cmd is not None:
            try:
                validate_command(cmd.kind, cmd.values, self.limits, sample.q,
                                 cfg.joint_limit_margin)
            except CommandRefused as refusal:  # the held command reached a joint limit
                drive.command = cmd = None
                self.refusals.count(refusal)
                self.shared.outlets.log('error', str(refusal))
        if host is not None and host.pending and self.shared.fault is None:
            drive.command = cmd = None  # a joint reference takes over from a direct command
        if cmd is not None:
            if host is not None:  # a direct command takes over from the joint reference
                host.release(keep_pending=True)
            values = cmd.values * (sample.speed_scaling if cmd.kind == 'velocity' else 1.0)
            self.robot.send(cmd.kind, values)
            return
        if host is not None and host.step():
            return
        if drive.motion == 'idle':
            if cfg.watchdog_frequency > 0:
                cx.kickWatchdog()
            return
        # no live command after motion: ramp down (real-time), then speedStop at rest
        if drive.stop_started is None:
            drive.stop_started = now
            drive.motion = 'stopping'
        moving = np.abs(sample.qd).max() > AT_REST
        if moving and now - drive.stop_started < 0.2 + 3.2 / cfg.stop_deceleration:
            cx.speedJ([0.0] * 6, cfg.stop_deceleration, 1.0 / self.link.frequency)
            return
        self.link.blocking('speedStop', cx.speedStop, BLOCKING_TIMEOUT, cfg.stop_deceleration)
        drive.motion, drive.stop_started = 'idle', None
        self.shared.count('speed_stops')
