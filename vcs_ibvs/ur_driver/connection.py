"""
ur_rtde's interfaces: probe, construct once, reconnect with back-off, mark lost, close.

ur_rtde's non-real-time calls can block for 300 s on a dead connection, so each runs in a
helper thread with a deadline (``_blocking``); one that overruns it marks the connection
lost, and reconnection is retried with back-off.
"""

import threading
import time

import numpy as np
from vcs_ibvs.ur_driver.controller import default_frequency, format_version, generation, \
    probe_controller, torque_refusal
from vcs_ibvs.ur_driver.health import AT_REST

RECEIVE_VARIABLES = ['timestamp', 'actual_q', 'actual_qd', 'target_moment', 'robot_mode',
                     'safety_mode', 'safety_status_bits', 'runtime_state', 'speed_scaling',
                     'target_speed_fraction']
BLOCKING_TIMEOUT = 3.0    # s allowed to speedStop/stopScript/setWatchdog on a healthy robot
RECONNECT_TIMEOUT = 15.0  # s allowed to reconnect() (script upload waits up to 5 s)
# Disconnected ur_rtde objects are kept, never destroyed: ~RTDEReceiveInterface sleeps 500 ms
# holding the GIL (the destructor runs inside Python's deallocation), which would stall every
# thread of the process, another bridge's watchdog kicks included, whenever the GC got to it.
_RETIRED = []


class RtdeFactory:
    """Make the ur_rtde 1.6.5 objects (replaced by a fake in unit tests)."""

    def probe(self, host, timeout):
        """Return the controller version of ``host`` (see ``probe_controller``)."""
        return probe_controller(host, timeout)

    def receive(self, host, frequency):
        """Return a connected RTDEReceiveInterface streaming RECEIVE_VARIABLES."""
        import rtde_receive
        return rtde_receive.RTDEReceiveInterface(host, frequency, RECEIVE_VARIABLES)

    def control(self, host, frequency):
        """Return a connected RTDEControlInterface with its control script running."""
        import rtde_control
        return rtde_control.RTDEControlInterface(host, frequency,
                                                 flags=rtde_control.RTDEControlInterface
                                                 .FLAG_UPLOAD_SCRIPT)

    def unlock_protective_stop(self, host, timeout):
        """Unlock a protective stop through the dashboard; raise with the robot's reply."""
        import dashboard_client
        client = dashboard_client.DashboardClient(host)
        client.connect(int(timeout * 1000))
        try:
            client.unlockProtectiveStop()
        finally:
            client.disconnect()


class RtdeConnection:
    """
    Connect, reconnect with back-off, lose and close the connection.

    A mixin of ``URBridge``, whose ``__init__`` sets the state these methods use.
    """

    def _do_reconnect(self):
        if self._connected:
            return False, 'already connected'
        self._next_attempt = 0.0
        self._delay = self.config.reconnect_min_delay
        return True, 'reconnecting now'

    def _connect_when_due(self):
        wait = self._next_attempt - time.monotonic()
        if wait > 0:
            self._wake.wait(min(wait, 0.05))
            self._wake.clear()
            return
        host, cfg = self.config.robot_ip, self.config
        with self._lock:
            self.counts['connect_attempts'] += 1
        if self.state not in ('disconnected', 'connecting'):
            self._set_state('connecting')
        try:
            version = tuple(self.factory.probe(host, cfg.connect_timeout))
            self._open(version)
        except Exception as error:  # the robot may refuse in many ways: report, retry
            self._next_attempt = time.monotonic() + self._delay
            message = f'cannot connect to the robot at {host}: {error}; retrying in ' \
                f'{self._delay:g} s'
            self._delay = min(self._delay * 2.0, cfg.reconnect_max_delay)
            self._set_state('disconnected', message)
            return
        self._delay = cfg.reconnect_min_delay
        with self._lock:
            reconnect = self._reconnected or self.counts['connects'] > 0
            self.counts['connects'] += 1
        self._connected = True
        self._command = None
        self._stop_started = None
        self.motion = 'idle'
        if self.fault == 'program_stopped':
            self.fault = None  # the (re)connect started the control script again
        self._read_sample()
        self._stop_if_moving()
        if self._check_health() and reconnect and not cfg.resume_after_reconnect:
            self.fault = 'reconnected'
            self._set_state('reconnected', f'reconnected to the robot at {host}: holding, '
                            'nothing is sent until ~/recover (resume_after_reconnect is false)')
        if self.fault is None:
            self._set_state('running')
            self.log('info', f'connected to {host}: PolyScope {format_version(version)} '
                     f'({generation(version)}), RTDE {self.frequency:g} Hz'
                     + (f'; {self.torque_error}' if self.torque_error else ''))

    def _open(self, version):
        """Construct (first time) or reconnect the interfaces; start the script, arm watchdog."""
        host, cfg = self.config.robot_ip, self.config
        maximum = default_frequency(version)
        frequency = min(cfg.rtde_frequency, maximum) if cfg.rtde_frequency else maximum
        with self._lock:
            self.version, self.frequency = version, frequency
            self.torque_error = torque_refusal(version)
        if self._rx is None:
            self._rx = self.factory.receive(host, frequency)
        elif not self._rx.isConnected():
            self._blocking('receive reconnect', self._rx.reconnect, RECONNECT_TIMEOUT)
            if self.frequency != maximum:
                with self._lock:
                    self.frequency = maximum  # ur_rtde's reconnect() uses the version default
        rx = self._rx
        if not rx.isConnected():
            raise ConnectionError('the receive interface did not connect')
        if rx.isEmergencyStopped() or rx.isProtectiveStopped():
            # The script cannot start now: connect the control interface on recovery.
            self.fault = 'emergency_stop' if rx.isEmergencyStopped() else 'protective_stop'
            return
        self._open_control()

    def _open_control(self):
        host = self.config.robot_ip
        if self._cx is None:
            self._cx = self.factory.control(host, self.frequency)
        elif not self._cx.isConnected():
            self._blocking('control reconnect', self._cx.reconnect, RECONNECT_TIMEOUT)
        if not self._cx.isConnected():
            raise ConnectionError('the control interface did not connect')
        if not self._cx.isProgramRunning():
            # the registers still hold the last command: make it the no-op before the script
            # starts and reads it (ur_rtde clears instead of kicking while the program is off)
            self._cx.kickWatchdog()
            self._blocking('reuploadScript', self._cx.reuploadScript, RECONNECT_TIMEOUT)
            deadline = time.monotonic() + 5.0
            while not self._cx.isProgramRunning() and time.monotonic() < deadline:
                time.sleep(0.01)
            if not self._cx.isProgramRunning():
                raise ConnectionError('the control script did not start')
        self._arm_watchdog()

    def _arm_watchdog(self):
        if self.config.watchdog_frequency > 0:
            if not self._blocking('setWatchdog', self._cx.setWatchdog, BLOCKING_TIMEOUT,
                                  self.config.watchdog_frequency):
                raise ConnectionError('setWatchdog failed')

    def _blocking(self, name, fn, timeout, *args):
        """
        Call a blocking ur_rtde method in a helper thread; return its result.

        Overrunning ``timeout`` raises TimeoutError: the object is then stuck in C++ (a dead
        connection), is never touched or destroyed again, and the connection counts as lost.
        """
        result, done = [], threading.Event()

        def call():
            try:
                result.append((True, fn(*args)))
            except Exception as error:  # handed to the I/O thread below
                result.append((False, error))
            done.set()
        threading.Thread(target=call, name=f'ur_bridge {name}', daemon=True).start()
        if not done.wait(timeout):
            _RETIRED.append((self._rx, self._cx))
            self._rx = self._cx = None
            self._lost(f'{name} did not return within {timeout:g} s: connection abandoned')
            raise TimeoutError(f'{name} did not return within {timeout:g} s')
        ok, value = result[0]
        if not ok:
            raise value
        return value

    def _lost(self, message):
        """Mark the connection lost: nothing more is sent until a reconnect."""
        was = self._connected
        self._connected = False
        self._command = None
        self.motion = 'idle'
        self._next_attempt = time.monotonic() + self._delay
        if was:
            with self._lock:
                self.counts['disconnects'] += 1
            self._set_state('disconnected', f'{message}; reconnecting (first attempt in '
                            f'{self._delay:g} s)')

    def _shutdown(self):
        """Bring the arm to rest and end the control script if the connection is healthy."""
        rx, cx = self._rx, self._cx
        self._command = None
        try:
            healthy = self._connected and cx is not None and rx.isConnected() and \
                cx.isConnected() and cx.isProgramRunning() and not rx.isProtectiveStopped() \
                and not rx.isEmergencyStopped()
            if healthy:
                period = 1.0 / self.frequency
                deadline = time.monotonic() + 0.2 + 3.2 / self.config.stop_deceleration
                while np.abs(rx.getActualQd()).max() > AT_REST and time.monotonic() < deadline \
                        and cx.isConnected():
                    cx.speedJ([0.0] * 6, self.config.stop_deceleration, period)
                    time.sleep(period)
                self._blocking('speedStop', cx.speedStop, BLOCKING_TIMEOUT,
                               self.config.stop_deceleration)
                with self._lock:
                    self.counts['speed_stops'] += 1
            if self._cx is not None and self._cx.isConnected():
                self._blocking('stopScript', self._cx.stopScript, BLOCKING_TIMEOUT)
        except Exception as error:  # shutting down: report and go on disconnecting
            self.log('error', f'shutdown stop failed: {error}')
        for obj in (self._cx, self._rx):
            if obj is not None:
                try:
                    obj.disconnect()
                except Exception as error:  # already gone
                    self.log('warn', f'disconnect: {error}')
                _RETIRED.append(obj)
        self._rx = self._cx = None
        self._connected = False
        self._set_state('stopped')
