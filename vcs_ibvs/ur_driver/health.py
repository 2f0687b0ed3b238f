"""
The robot's health as the bridge watches it: its states, latched faults, recovery.

Each cycle reads the safety bits and the program state (the return values of ur_rtde's
real-time calls are not trusted); a fault latches until ``recover()``. With a joint loop,
a joint that leaves its speed envelope, whatever commands it, latches ``runaway``.
"""

from dataclasses import dataclass
import math
import time

import numpy as np

STATES = ('connecting', 'running', 'disconnected', 'protective_stop', 'emergency_stop',
          'program_stopped', 'runaway', 'commander', 'reconnected', 'recovering', 'stopped')
# latched until recover(), most severe first; 'reconnected' is the hold after a reconnect;
# 'commander': another node publishes commands (the node's CommanderGuard)
FAULTS = ('emergency_stop', 'protective_stop', 'program_stopped', 'runaway', 'commander',
          'reconnected')
# faults in which the script keeps running: stop, then idle
HOLDS = ('runaway', 'commander', 'reconnected')
AT_REST = 0.01            # rad/s: below this on every joint the arm counts as still


@dataclass
class Sample:
    """One RTDE state sample."""

    timestamp: float
    q: tuple
    qd: tuple
    effort: tuple
    safety_mode: int
    runtime_state: int
    received: float
    speed_scaling: float = 1.0


class HealthWatch:
    """
    Read samples, latch faults, stop a runaway arm, recover.

    A mixin of ``URBridge``, whose ``__init__`` sets the state these methods use.
    """

    def _read_sample(self):
        rx = self._rx
        timestamp = rx.getTimestamp()
        if self.sample is not None and timestamp == self.sample.timestamp:
            return None
        scaling = float(rx.getSpeedScalingCombined())
        sample = Sample(timestamp, tuple(rx.getActualQ()), tuple(rx.getActualQd()),
                        tuple(rx.getTargetMoment()), int(rx.getSafetyMode()),
                        int(rx.getRuntimeState()), time.monotonic(),
                        min(max(scaling, 0.0), 1.0) if math.isfinite(scaling) else 0.0)
        with self._lock:
            self.sample = sample
        return sample

    def _stop_if_moving(self):
        """After a (re)start, ramp an arm that is found moving to rest (nothing commands it)."""
        if self.sample is not None and np.abs(self.sample.qd).max() > AT_REST:
            self.motion, self._stop_started = 'stopping', None
            self.log('warn', 'the arm moves although nothing commands it: stopping it')

    def _check_health(self):
        """Latch a fault from the safety bits and the program state; return True if healthy."""
        rx, cx = self._rx, self._cx
        fault = None
        if rx.isEmergencyStopped():
            fault = 'emergency_stop'
        elif rx.isProtectiveStopped():
            fault = 'protective_stop'
        elif cx is None or not cx.isProgramRunning():
            fault = 'program_stopped'
        if fault and (self.fault is None or FAULTS.index(fault) < FAULTS.index(self.fault)):
            # a stop's safety bits may arrive a sample after the program's end: upgrade
            self.fault = fault
            self._command = None
            self.motion = 'idle'
            message = {
                'emergency_stop': 'emergency stop: commands refused; release it, power on and '
                                  'release the brakes, then call ~/recover',
                'protective_stop': 'protective stop: commands refused until ~/recover (after '
                                   'the cause is cleared)',
                'program_stopped': 'the control script stopped (watchdog expired, stopped '
                                   'from the pendant, or a program was started): commands '
                                   'refused until ~/recover',
                'reconnected': 'reconnected: commands refused until ~/recover',
            }[fault]
            self._set_state(fault, message)
        elif self.fault and self.state != self.fault:
            self._set_state(self.fault)
        return self.fault is None

    def _watch_speed(self):
        """Latch 'runaway' when a joint leaves, or will leave, the joint loop's speed envelope."""
        if self.joint_loop is None or self.fault is not None:
            return
        loop = self.joint_loop  # predictive while it tracks in torque mode (JointLoop)
        torque = self._tracking and loop.mode == 'torque'
        fast = loop.overspeed(self.sample.qd, loop.ddq if torque else None)
        if fast:
            self._runaway(fast)

    def _runaway(self, reason, fault='runaway'):
        """Stop the arm (ramp, speedStop), latch ``fault`` until recover()."""
        self.fault = fault
        self._command, self._tracking, self._pending_reference = None, False, None
        if self.motion != 'idle':
            self.motion, self._stop_started = 'stopping', None
        self._set_state(fault, f'{reason}: arm stopped, commands refused until ~/recover')

    def _do_halt(self, reason):
        """Latch 'commander' (unless a more severe fault is latched already), or restate it."""
        if self.fault is None or FAULTS.index(self.fault) >= FAULTS.index('commander'):
            self._runaway(reason, 'commander')
        return True, self.fault

    def _do_recover(self):
        if self.fault is None:
            return (True, 'nothing to recover: running') if self._connected else \
                (False, f'not connected: {self.last_error}')
        if not self._connected:
            return False, f'not connected to the robot: {self.last_error}'
        rx, fault = self._rx, self.fault
        if rx.isEmergencyStopped():
            return False, ('the emergency stop is active: release it, power on and release '
                           'the brakes on the pendant, then call ~/recover again')
        self._set_state('recovering')
        try:
            if rx.isProtectiveStopped():
                self.factory.unlock_protective_stop(self.config.robot_ip,
                                                    self.config.connect_timeout + 1.0)
                deadline = time.monotonic() + 2.0
                while rx.isProtectiveStopped() and time.monotonic() < deadline:
                    time.sleep(0.01)
                if rx.isProtectiveStopped():
                    raise RuntimeError('the protective stop is still active after the unlock')
            self._open_control()
        except Exception as error:  # reported to the caller; the fault stays latched
            message = f'recovery from {fault} failed: {error}'
            self._set_state(fault, message)
            if not self._connected:
                return False, message
            return False, message
        self.fault = None
        self._command = None  # only a command newer than the recovery moves the arm
        self._tracking, self._pending_reference = False, None
        if self.joint_loop is not None:
            self.joint_loop.clear_fault()
        self.motion = 'idle'
        self._read_sample()
        self._stop_if_moving()
        with self._lock:
            self.counts['recoveries'] += 1
        self._set_state('running')
        return True, f'recovered from {fault}: control script running'
