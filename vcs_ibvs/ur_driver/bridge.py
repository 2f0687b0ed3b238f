"""
The ur_rtde bridge of the ``ur_driver`` node: connection, health, commands; no ROS.

``URBridge`` owns one ``RTDEReceiveInterface`` and one ``RTDEControlInterface`` (ur_rtde 1.6.5)
and runs all RTDE I/O in its own thread, a loop at the RTDE rate (500 Hz e-Series, 125 Hz
CB3) in step with the stream: each cycle starts when a new sample has arrived, or 1.5 periods
after the last one if none has. Callers hand it the latest command (``submit``) and get the
state through ``on_state`` (each new RTDE sample) and ``on_event`` (state changes), both
called from that thread.

What ur_rtde 1.6.5 does that shapes the loop (see the project's ur-rtde-protocol notes):

- Its Python constructors hold the GIL and block in C++ (the RTDE connect has no timeout; the
  control constructor waits for the first data package without checking the connection). So
  every connection attempt starts with ``probe_controller``, a Python handshake with socket
  timeouts (RTDE 30004 up to the first data package, the dashboard's welcome line on 29999,
  a connect to 30003) that also reads the controller version. The constructors run only
  after it passed, each at most once per bridge; later attempts use ``reconnect()``, which
  releases the GIL, so a dead robot never stalls the caller's threads.
- Real-time commands (speedJ, directTorque, kickWatchdog) return True when disconnected, and
  non-real-time ones (speedStop, stopScript, setWatchdog, reuploadScript) can block for 300 s on
  a dead connection. So every cycle checks ``isConnected()`` of both interfaces, the safety
  status bits and ``isProgramRunning()`` before anything is sent; return values are not
  trusted. Non-real-time calls are made only on a healthy connection, each in a helper thread
  with a deadline: a call that overruns it marks the connection lost.
- A held command expires ``command_timeout`` after it arrived. The arm is then ramped down with
  ``speedJ(0, stop_deceleration)`` (real-time, keeps the watchdog fed) and, once at rest,
  ``speedStop`` ends the script's speed thread (speedStop blocks until the arm is still and
  sends no watchdog kicks meanwhile, so it is issued only at rest).
- ``setWatchdog(watchdog_frequency)`` after every connect and recovery; every cycle sends a
  command or ``kickWatchdog()``. If the loop stalls longer than 1/f the controller stops the
  program, and the bridge reports ``program_stopped``.
- A protective or emergency stop, and a program that stopped for any other reason (watchdog,
  pendant), latch a fault: the held command is dropped, commands are refused, nothing is sent.
  Only ``recover()`` clears it: dashboard ``unlock protective stop`` (needed for a protective
  stop), ``reuploadScript()``, the watchdog again. A protective or emergency stop stays
  latched across reconnects; ``program_stopped`` clears when a reconnect restarts the script.
- directTorque acts only from PolyScope 5.26 in ur_rtde 1.6.5's script (below, the branch is
  empty and the robot ignores the command): torque commands are refused elsewhere with an
  error naming the controller version. Torques go to directTorque unchanged (the robot adds
  its own gravity compensation).
- The controller keeps its RTDE input registers across a program stop and start (UR documents
  no reset; ur_rtde's constructor and ``reconnect()`` write the no-op command 0 before they
  upload the script, ``reuploadScript()`` does not). A script restarted after a fault would
  otherwise find the interrupted speedJ in its command register and run it again, with no
  command being sent. So before every ``reuploadScript()`` the bridge writes command 0
  (``kickWatchdog()``: ur_rtde sends its clear command while the program is stopped), and
  an arm found moving after a restart is ramped to rest. The arm moves again only on a
  command that arrived after the recovery.
- Connection loss: the state becomes ``disconnected``, the held command is dropped, and
  reconnection is retried with exponential back-off between ``reconnect_min_delay`` and
  ``reconnect_max_delay``. After a reconnect the bridge holds (state ``reconnected``: no
  command is sent, the watchdog is kicked) until ``recover()``, unless
  ``resume_after_reconnect``: a publisher that kept streaming must not move the arm without
  an operator. ``close()`` stops the arm (speedStop) and ends the script (stopScript) if the
  connection is healthy.
"""

from collections import deque
from dataclasses import dataclass
import math
import queue
import socket
import struct
import threading
import time

import numpy as np
from vcs_ibvs.core.joint_loop import JointLoop, JointLoopSettings, LoopTiming

RTDE_PORT, DASHBOARD_PORT, SCRIPT_PORT = 30004, 29999, 30003
STATES = ('connecting', 'running', 'disconnected', 'protective_stop', 'emergency_stop',
          'program_stopped', 'runaway', 'reconnected', 'recovering', 'stopped')
# latched until recover(), most severe first; 'reconnected' is the hold after a reconnect
FAULTS = ('emergency_stop', 'protective_stop', 'program_stopped', 'runaway', 'reconnected')
HOLDS = ('runaway', 'reconnected')  # faults in which the script keeps running: stop, then idle
REFUSAL_REASONS = ('length', 'non_finite', 'velocity_limit', 'effort_limit', 'joint_limit',
                   'torque_unsupported', 'no_joint_loop', 'connecting', 'disconnected',
                   'protective_stop', 'emergency_stop', 'program_stopped', 'runaway',
                   'reconnected', 'recovering', 'stopped')
RECEIVE_VARIABLES = ['timestamp', 'actual_q', 'actual_qd', 'target_moment', 'robot_mode',
                     'safety_mode', 'safety_status_bits', 'runtime_state', 'speed_scaling',
                     'target_speed_fraction']
# Velocity commands and joint references are scaled by ur_rtde's getSpeedScalingCombined():
# the trajectory limiter's speed_scaling times the speed slider's target_speed_fraction,
# ramped from 0 after a pause (as UR's ROS 2 driver does). Whether the controller also
# slows streamed speedJ by the slider, UR's documents do not agree; scaling here can at worst
# slow the arm twice, never speed it up.
TORQUE_MIN_VERSION = (5, 26)
AT_REST = 0.01            # rad/s: below this on every joint the arm counts as still
BLOCKING_TIMEOUT = 3.0    # s allowed to speedStop/stopScript/setWatchdog on a healthy robot
RECONNECT_TIMEOUT = 15.0  # s allowed to reconnect() (script upload waits up to 5 s)
# Disconnected ur_rtde objects are kept, never destroyed: ~RTDEReceiveInterface sleeps 500 ms
# holding the GIL (the destructor runs inside Python's deallocation), which would stall every
# thread of the process, another bridge's watchdog kicks included, whenever the GC got to it.
_RETIRED = []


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
class BridgeConfig:
    """Settings of a ``URBridge`` (the ``ur_driver`` parameters of the same names)."""

    robot_ip: str
    rtde_frequency: float = 0.0
    command_timeout: float = 0.05
    # above the visual loop's reference acceleration (4 rad/s^2): with 2 the arm lagged a
    # starting reference by |S_q| > 1 rad/s and the divergence watch stopped it
    speedj_acceleration: float = 10.0
    stop_deceleration: float = 10.0
    watchdog_frequency: float = 10.0
    reconnect_min_delay: float = 0.5
    reconnect_max_delay: float = 8.0
    connect_timeout: float = 1.0
    joint_limit_margin: float = 0.05
    resume_after_reconnect: bool = False
    rt_priority: int = 0           # SCHED_FIFO priority of the RTDE client process (0: normal)
    joint_loop: object = None      # JointLoopSettings (or its dict): track joint references
    theta0: object = None          # the joint loop's initial dynamic parameters

    def __post_init__(self):
        if isinstance(self.joint_loop, dict):
            self.joint_loop = JointLoopSettings(**self.joint_loop)

    def validate(self):
        """Raise ValueError naming the first setting out of range."""
        if not isinstance(self.robot_ip, str) or not self.robot_ip.strip():
            raise ValueError('robot_ip is not set: give the address of the robot, e.g. '
                             '-p robot_ip:=192.168.56.101')
        resolve_host(self.robot_ip)
        checks = [
            ('rtde_frequency', self.rtde_frequency, 0.0 <= self.rtde_frequency <= 500.0,
             '0 (from the controller version) or up to 500 Hz'),
            ('command_timeout', self.command_timeout, 0.0 < self.command_timeout <= 1.0,
             'in (0, 1] s'),
            ('speedj_acceleration', self.speedj_acceleration,
             0.0 < self.speedj_acceleration <= 40.0, 'in (0, 40] rad/s^2'),
            ('stop_deceleration', self.stop_deceleration,
             0.0 < self.stop_deceleration <= 40.0, 'in (0, 40] rad/s^2'),
            ('watchdog_frequency', self.watchdog_frequency,
             self.watchdog_frequency == 0.0 or 1.0 <= self.watchdog_frequency <= 500.0,
             '0 (off) or in [1, 500] Hz'),
            ('reconnect_min_delay', self.reconnect_min_delay,
             0.0 < self.reconnect_min_delay <= 60.0, 'in (0, 60] s'),
            ('reconnect_max_delay', self.reconnect_max_delay,
             self.reconnect_min_delay <= self.reconnect_max_delay <= 600.0,
             'in [reconnect_min_delay, 600] s'),
            ('connect_timeout', self.connect_timeout, 0.0 < self.connect_timeout <= 30.0,
             'in (0, 30] s'),
            ('joint_limit_margin', self.joint_limit_margin,
             0.0 <= self.joint_limit_margin <= 0.5, 'in [0, 0.5] rad'),
            ('rt_priority', self.rt_priority, 0 <= self.rt_priority <= 99, '0 to 99'),
        ]
        for name, value, ok, allowed in checks:
            if not (isinstance(value, (int, float)) and math.isfinite(value) and ok):
                raise ValueError(f'{name} = {value!r} is out of range: {allowed}')
        if self.command_timeout and self.watchdog_frequency and \
                1.0 / self.watchdog_frequency < 0.01:
            raise ValueError(f'watchdog_frequency = {self.watchdog_frequency} Hz leaves less '
                             'than 10 ms between kicks: use at most 100 Hz')


def resolve_host(host):
    """Return the IP address of ``host`` (an address or a name); ValueError if there is none."""
    try:
        return socket.getaddrinfo(host, RTDE_PORT, type=socket.SOCK_STREAM)[0][4][0]
    except (socket.gaierror, UnicodeError, ValueError) as error:
        cause = error.strerror if isinstance(error, socket.gaierror) else str(error)
        raise ValueError(f'robot_ip = {host!r} is neither an IP address nor a host name this '
                         f'machine resolves ({cause})') from None


def format_version(version):
    """Return 'major.minor.bugfix' (and '.build' when non-zero) of a version tuple."""
    if version is None:
        return 'unknown'
    parts = list(version[:3]) + ([version[3]] if len(version) > 3 and version[3] else [])
    return '.'.join(str(v) for v in parts)


def generation(version):
    """Return 'CB3' or 'e-Series' (or 'PolyScope X') of a controller version."""
    if version is None:
        return 'unknown'
    return 'CB3' if version[0] < 5 else 'e-Series' if version[0] < 10 else 'PolyScope X'


def default_frequency(version):
    """Return ur_rtde's default RTDE rate for ``version``: 125 Hz on CB3, 500 Hz otherwise."""
    return 125.0 if version[0] <= 3 else 500.0


def torque_refusal(version):
    """Return None if directTorque acts on ``version``, else the error message."""
    if version[0] == 5 and tuple(version[1:2]) >= TORQUE_MIN_VERSION[1:]:
        return None
    return (f'torque mode refused: directTorque needs PolyScope >= 5.26 (the control '
            f'script of ur_rtde 1.6.5 calls direct_torque only from 5.26 and ignores the command '
            f'below); this controller runs {format_version(version)} ({generation(version)})')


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


def _recv_frame(sock, deadline):
    """Read one RTDE message; return (type, payload)."""
    header = _recv_exact(sock, 3, deadline)
    size, ptype = struct.unpack('>HB', header)
    if size < 3:
        raise ConnectionError(f'RTDE header announces {size} bytes')
    return ptype, _recv_exact(sock, size - 3, deadline)


def _recv_exact(sock, n, deadline):
    data = b''
    while len(data) < n:
        left = deadline - time.monotonic()
        if left <= 0:
            raise TimeoutError('timed out')
        sock.settimeout(left)
        chunk = sock.recv(n - len(data))
        if not chunk:
            raise ConnectionError('closed the connection')
        data += chunk
    return data


def _request(sock, ptype, payload, deadline, accept=()):
    sock.sendall(struct.pack('>HB', 3 + len(payload), ptype) + payload)
    while True:
        got, reply = _recv_frame(sock, deadline)
        if got == ptype:
            return reply
        if got not in accept:  # text messages may precede a reply
            raise ConnectionError(f'answered RTDE request {ptype} with type {got}')


def probe_controller(host, timeout=1.0):
    """
    Check that ``host`` serves a UR controller and return its version (4 ints).

    Does in Python, with ``timeout`` s per port, what ur_rtde's constructors do without one:
    RTDE (30004) protocol version 2, controller version, a one-variable output recipe, START and
    the first data package; the dashboard's (29999) welcome line; a connect to the script port
    (30003). Raises OSError with the port and the cause.
    """
    def step(port, what, action):
        deadline = time.monotonic() + timeout
        try:
            with socket.create_connection((host, port), timeout=timeout) as sock:
                sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                return action(sock, deadline)
        except (OSError, ConnectionError, struct.error) as error:
            cause = error.strerror if isinstance(error, OSError) and error.strerror else \
                str(error) or type(error).__name__
            raise OSError(f'{host}:{port} ({what}): {cause}') from None

    def rtde(sock, deadline):
        if _request(sock, 86, struct.pack('>H', 2), deadline)[:1] != b'\x01':
            raise ConnectionError('refused RTDE protocol version 2')
        version = struct.unpack('>4I', _request(sock, 118, b'', deadline, (77,))[:16])
        reply = _request(sock, 79, struct.pack('>d', 10.0) + b'timestamp', deadline, (77,))
        if b'NOT_FOUND' in reply:
            raise ConnectionError('does not offer the RTDE output "timestamp"')
        if _request(sock, 83, b'', deadline, (77,))[:1] != b'\x01':
            raise ConnectionError('refused to start RTDE synchronisation')
        while _recv_frame(sock, deadline)[0] != 85:
            pass
        return version

    def dashboard(sock, deadline):
        line = b''
        while not line.endswith(b'\n'):
            line += _recv_exact(sock, 1, deadline)
        return line

    def script(sock, deadline):
        return True

    version = step(RTDE_PORT, 'RTDE', rtde)
    step(DASHBOARD_PORT, 'dashboard', dashboard)
    step(SCRIPT_PORT, 'script port', script)
    return version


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


@dataclass
class Command:
    """The latest command: 'velocity' or 'torque' values and when it arrived (monotonic s)."""

    kind: str
    values: np.ndarray
    stamp: float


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


class URBridge:
    """
    Run the RTDE connection, health checks and commands in a thread (see the module docstring).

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
        self.sample = None
        self.refused = dict.fromkeys(REFUSAL_REASONS, 0)
        self.counts = {'commands_sent': 0, 'timeouts': 0, 'speed_stops': 0, 'connects': 0,
                       'connect_attempts': 0, 'disconnects': 0, 'recoveries': 0,
                       'overruns': 0, 'cycles': 0, 'reference_timeouts': 0}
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

    # -- caller side -----------------------------------------------------------------------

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
            self._command = None
            self._refuse(refusal)
            raise
        self._command = Command(kind, arr, time.monotonic())
        return arr

    def submit_reference(self, dq_r, ddq_r, stamp=float('nan'), adapt=True):
        """
        Validate a joint reference for the joint loop and hand it over; return dq_r.

        Refused (CommandRefused) as a velocity command is, and when no joint loop is
        configured or it runs in torque mode on a controller without directTorque.
        ``adapt=False``: a hold of the visual loop, tracked without adapting Theta.
        """
        try:
            if self.joint_loop is None:
                raise CommandRefused('no_joint_loop', 'joint reference refused: no joint loop '
                                     'is configured (BridgeConfig.joint_loop)')
            dq_r = self._check('velocity', dq_r, self.joint_loop.settings.mode == 'torque',
                               what='joint reference')
            ddq_r = np.asarray(ddq_r, float).reshape(-1)
            if ddq_r.shape != (6,) or not np.all(np.isfinite(ddq_r)):
                raise CommandRefused('non_finite', f'joint reference: ddq_r must be 6 finite '
                                     f'values, got {ddq_r.tolist()}')
        except CommandRefused as refusal:
            self._refuse(refusal)
            raise
        with self._lock:
            self._pending_reference = (time.monotonic(), dq_r, ddq_r, float(stamp), bool(adapt))
        return dq_r

    def _check(self, kind, values, needs_torque, what=None):
        """Return the checked values of a command, or raise CommandRefused."""
        what = what or f'{kind} command'
        arr = validate_command(kind, values, self.limits, None, self.config.joint_limit_margin)
        with self._lock:
            state, sample, torque_error = self.state, self.sample, self.torque_error
        refuse_unless_running(what, state, self.state_reason, needs_torque and torque_error)
        validate_command(kind, arr, self.limits, sample.q if sample else None,
                         self.config.joint_limit_margin)
        return arr

    def recover(self, timeout=15.0):
        """Ask the I/O thread to clear a latched fault; return (success, message)."""
        return self._ask('recover', timeout)

    def reconnect_now(self, timeout=1.0):
        """Skip the back-off: try to reconnect at once; return (success, message)."""
        return self._ask('reconnect', timeout)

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
        return {'joint_loop_mode': self.joint_loop.settings.mode,
                'tracking': self._tracking,
                'joint_loop_rate': round(timing['rate_hz'], 1),
                'joint_loop_period_ms_median': round(timing['period_ms_median'], 3),
                'joint_loop_period_ms_p99': round(timing['period_ms_p99'], 3),
                'S_q': round(float(np.abs(cmd.S_q).max()), 4) if cmd else 0.0,
                'reference_age_ms': round(cmd.reference_age * 1e3, 1) if cmd else float('nan')}

    def _ask(self, kind, timeout):
        if self._thread is None or not self._thread.is_alive():
            return False, 'the bridge is not running'
        done, result = threading.Event(), []
        self._requests.put((kind, done, result))
        self._wake.set()
        if not done.wait(timeout):
            return False, f'{kind} still in progress after {timeout:g} s'
        return result[0]

    def _refuse(self, refusal):
        with self._lock:
            self.refused[refusal.reason] = self.refused.get(refusal.reason, 0) + 1
            self.last_error = str(refusal)

    # -- I/O thread --------------------------------------------------------------------------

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
                kind, done, result = self._requests.get_nowait()
            except queue.Empty:
                return
            try:
                result.append(self._do_recover() if kind == 'recover' else self._do_reconnect())
            except Exception as error:  # a failure is the caller's answer, not the thread's end
                result.append((False, f'{kind} failed: {error}'))
            done.set()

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
        loop = self.joint_loop
        cmd = loop.step(now, self.sample.q, self.sample.qd)
        self._joint_timing.mark(now)
        self.last_joint = cmd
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
        self._send(cx, loop.settings.mode, cmd.values, period)
        return True

    def _watch_speed(self):
        """Latch 'runaway' when a joint leaves the joint loop's speed envelope (any command)."""
        if self.joint_loop is None or self.fault is not None:
            return
        fast = self.joint_loop.overspeed(self.sample.qd)
        if fast:
            self._runaway(fast)

    def _runaway(self, reason):
        """Stop the arm (ramp, speedStop), latch 'runaway' until recover()."""
        self.fault = 'runaway'
        self._command, self._tracking, self._pending_reference = None, False, None
        if self.motion != 'idle':
            self.motion, self._stop_started = 'stopping', None
        self._set_state('runaway', f'{reason}: arm stopped, commands refused until ~/recover')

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
