"""
``URBridge``: the bridge's parts composed, its caller side and its status (see the package).

The parts, each handed what it works on: ``RtdeLink`` (connection.py, ur_rtde's interfaces),
``HealthWatch`` (health.py, faults and recovery), ``CommandIntake`` (commands.py, the caller's
commands), ``RtdeRobot`` (rtde_robot.py, what is sent), the ``JointLoopHost`` of the joint
loop (core/joint_loop_host.py) and ``RtdeLoop`` (loop.py, the I/O thread); what they share:
``BridgeState``, ``Drive``, ``Outlets`` and ``Requests`` (state.py).
"""

import threading
import time

import numpy as np
from vcs_ibvs.core.joint_loop import JointLoop
from vcs_ibvs.core.joint_loop_host import JointLoopHost, StepRecord
from vcs_ibvs.ur_driver.commands import CommandIntake, Limits, refusal_age, Refusals
from vcs_ibvs.ur_driver.connection import RtdeFactory, RtdeLink
from vcs_ibvs.ur_driver.controller import format_version, generation
from vcs_ibvs.ur_driver.health import HealthWatch
from vcs_ibvs.ur_driver.loop import RtdeLoop
from vcs_ibvs.ur_driver.rtde_robot import RtdeRobot
from vcs_ibvs.ur_driver.state import BridgeState, Drive, Outlets, Requests


class URBridge:
    """
    Run the RTDE connection, health checks and commands in a thread (see the package docstring).

    ``on_state(sample)`` is called for every new RTDE sample and ``on_event(status)`` on every
    state change, both from the bridge's thread. ``limits`` defaults to the UR5's. With
    ``reconnected`` the first connection counts as a reconnect (a restarted client process).
    ``model``: the joint loop's robot model (default: the UR5's).
    """

    def __init__(self, config, limits=None, factory=None, on_state=None, on_event=None,
                 log=None, reconnected=False, model=None):
        config.validate()
        self.config = config
        self.limits = limits or Limits.ur5()
        factory = factory or RtdeFactory()
        self.outlets = Outlets(on_state, on_event, log)
        self.shared = BridgeState(self.outlets, self.status)
        self.drive, self.requests, self.refusals = Drive(), Requests(), Refusals()
        self.link = RtdeLink(config, factory, self.shared, self.drive, self.outlets, reconnected)
        self.robot = RtdeRobot(config, self.link, self.shared, self.drive)
        self.host = None
        if config.joint_loop is not None:
            if model is None:
                from vcs_ibvs.arm.ur5 import UR5Model
                model = UR5Model()
            self.host = JointLoopHost(JointLoop(model, config.joint_loop, config.theta0),
                                      self.robot, steps=StepRecord(config.step_log))
        self.health = HealthWatch(config, factory, self.link, self.shared, self.drive,
                                  self.host)
        if self.host is not None:
            self.host.report = self.health.on_joint_loop
        self.intake = CommandIntake(config, self.limits, self.shared, self.drive, self.link,
                                    self.host, self.refusals)
        self.loop = RtdeLoop(config, self.link, self.health, self.robot, self.host,
                             self.refusals, self.shared, self.drive, self.requests, self.limits)
        self._stop = threading.Event()
        self._thread = None

    # what the parts know, read as the bridge's
    state = property(lambda self: self.shared.state, doc='The bridge state (health.STATES).')
    fault = property(lambda self: self.shared.fault, doc='The latched fault, or None.')
    sample = property(lambda self: self.shared.sample, doc='The newest RTDE sample.')
    motion = property(lambda self: self.drive.motion, doc='What the arm is sent.')
    frequency = property(lambda self: self.link.frequency, doc='The RTDE rate (Hz).')
    version = property(lambda self: self.link.version, doc='The controller version.')
    joint_loop = property(lambda self: self.host.loop if self.host else None,
                          doc='The JointLoop, or None without one.')

    def start(self):
        """Start the I/O thread."""
        if self._thread is None:
            self._thread = threading.Thread(target=self.loop.run, args=(self._stop,),
                                            name='ur_bridge', daemon=True)
            self._thread.start()

    def close(self, timeout=5.0):
        """Stop the arm and the control script (when healthy), disconnect, end the thread."""
        self._stop.set()
        self.requests.wake.set()
        if self._thread is not None:
            self._thread.join(timeout)

    def submit(self, kind, values):
        """Check a command and hand it to the I/O thread (``CommandIntake.submit``)."""
        return self.intake.submit(kind, values)

    def submit_reference(self, dq_r, ddq_r, stamp=float('nan'), adapt=True):
        """Check a joint reference and hand it over (``CommandIntake.submit_reference``)."""
        return self.intake.submit_reference(dq_r, ddq_r, stamp, adapt)

    def recover(self, timeout=15.0):
        """Ask the I/O thread to clear a latched fault; return (success, message)."""
        return self._ask('recover', timeout)

    def reconnect_now(self, timeout=1.0):
        """Skip the back-off: try to reconnect at once; return (success, message)."""
        return self._ask('reconnect', timeout)

    def halt(self, reason):
        """Stop the arm and latch 'commander' (``reason``: who else commands) until recover."""
        self.requests.post('halt', reason)

    def _ask(self, kind, timeout):
        if self._thread is None or not self._thread.is_alive():
            return False, 'the bridge is not running'
        return self.requests.ask(kind, timeout)

    def log(self, level, message):
        """Hand ``message`` to the log callback ('error', 'warn' or 'info'); never raise."""
        self.outlets.log(level, message)

    def status(self):
        """Return the status figures as a dict of plain values."""
        shared, link = self.shared, self.link
        joint = self.host.figures() if self.host is not None else \
            {'reference_timeouts': 0, 'fallbacks': 0}
        text, when = self.refusals.last
        with shared.lock:
            times = list(self.loop.cycle_times)
            rate = (len(times) - 1) / (times[-1] - times[0]) if len(times) > 10 and \
                times[-1] > times[0] else 0.0
            periods = np.diff(times) if len(times) > 10 else np.zeros(1)
            sample, version = shared.sample, link.version
            status = {
                'state': shared.state, 'robot_ip': self.config.robot_ip,
                'controller_version': format_version(version),
                'generation': generation(version),
                'rtde_frequency': link.frequency or 0.0, 'loop_rate': round(rate, 1),
                'loop_period_p99_ms': round(float(np.percentile(periods, 99)) * 1e3, 3),
                'motion': self.drive.motion, 'fault': shared.fault or '',
                'torque_mode': ('unknown' if version is None else
                                'available' if not link.torque_error else 'unavailable'),
                'torque_error': link.torque_error or '',
                'last_error': shared.last_error,
                'state_reason': shared.state_reason,
                'last_refusal': text,
                'last_refusal_age_s': refusal_age(when),
                'next_attempt_in': round(max(0.0, link.next_attempt - time.monotonic()), 2)
                if shared.state == 'disconnected' else 0.0,
                'watchdog_frequency': self.config.watchdog_frequency,
                'command_timeout': self.config.command_timeout,
                'safety_mode': sample.safety_mode if sample else -1,
                'speed_scaling': sample.speed_scaling if sample else 1.0,
            }
            status.update(shared.counts)
        status.update(joint)
        status.update(self.refusals.figures())
        return status
