"""
The ur_rtde client in a supervised child process: a crash in ur_rtde cannot end ur_driver.

ur_rtde 1.6.5's control interface handles a failed read in its own receive thread: it
resets the socket (``RTDE::disconnect``) and, in ``reconnect()``, replaces the robot-state
object, while a ``speedJ()`` in another thread may be using both. A cable pulled mid-motion
can so end the process with SIGSEGV, in C++ where no Python handler runs (measured: one
crash in 135 kills of the stand-in mid-speedJ). So ``BridgeProcess`` runs the whole
``URBridge`` (every ur_rtde object and call) in a child, ``python -m vcs_ibvs.ur_driver.client
--fd N`` (client.py), and talks to it over a socket pair (pickled tuples). It offers the
bridge's interface (``start``, ``submit``, ``recover``, ``reconnect_now``, ``status``,
``close``, ``state``) to the node.

When the child dies, the parent reports ``disconnected`` with the cause (the signal), and
starts a new child after ``reconnect_min_delay`` (doubling up to ``reconnect_max_delay`` while
it keeps dying). The robot stops the arm meanwhile: the RTDE watchdog ends the control script
once no input arrives, and a new client stops an arm it finds moving. The new child counts
its first connection as a reconnect, so the driver holds until ``~/recover`` unless
``resume_after_reconnect``. The child ends with its parent (PR_SET_PDEATHSIG, or the socket's
end of file), stopping the arm and the script first when the connection is healthy. The
status counts add up over the children: a dead child's are kept as it last reported them.

A side benefit: ur_rtde's constructors hold the GIL while they block in C++, which now stalls
only the child, never the node's executor.
"""

from dataclasses import asdict
import itertools
from multiprocessing.connection import Connection
import signal
import socket
import subprocess
import sys
import threading
import time

from vcs_ibvs.lifetime import die_with_parent
from vcs_ibvs.ur_driver.commands import check_command, CommandRefused, Limits, refusal_age, \
    Refusals, require_joint_loop
from vcs_ibvs.ur_driver.state import COUNTS, Outlets

KINDS = ('velocity', 'torque')
REPLY_TIMEOUT = 1.0  # s a status request may take before the last known status is used
JOINT_COUNTS = ('reference_timeouts', 'fallbacks')  # the joint loop host's, in the child
UNCONNECTED = ('connecting', 'disconnected', 'stopped')  # every other state has a connection


def count_keys(status):
    """Return the keys of ``status`` that count events (they add up across children)."""
    return [k for k in status if k in COUNTS or k in JOINT_COUNTS or k.startswith('refused_')]


def add_counts(status, counts):
    """Add ``counts`` {key: n} to the figures of ``status`` (in place; a missing one is 0)."""
    for key, count in counts.items():
        status[key] = int(status.get(key, 0)) + count


class BridgeProcess:
    """``URBridge``'s interface (``interface.Bridge``), with the bridge in a child process."""

    def __init__(self, config, limits=None, on_state=None, on_event=None, log=None):
        config.validate()
        self.config = config
        self.limits = limits or Limits.ur5()
        self.outlets = Outlets(on_state, on_event, log)
        self._send_lock = threading.Lock()
        self._spawn_lock = threading.Lock()  # close() and a child's start, one at a time
        self._lock = threading.Lock()
        self._closing = threading.Event()
        self._ids = itertools.count(1)
        self._replies = {}
        self._proc = self._conn = self._thread = None
        self.refusals = Refusals()  # refused here, before the child
        self._last_refusal_log = {}
        self.restarts = 0
        self.last_exit = ''
        self._carried = {}  # the counts of the children that died, as they last reported them
        self.state = 'connecting'
        self.sample = None
        self._status = {'state': 'connecting', 'robot_ip': config.robot_ip, 'last_error': ''}

    # -- the node's side ---------------------------------------------------------------------

    @property
    def pid(self):
        """Return the child's process id (None before start)."""
        return self._proc.pid if self._proc is not None else None

    def start(self):
        """Start the supervisor thread: it starts the child, reads it, restarts it."""
        if self._thread is None:
            self._thread = threading.Thread(target=self._supervise, name='ur_client',
                                            daemon=True)
            self._thread.start()

    def _spawn(self, reconnected):
        """
        Start a child (``reconnected``: it holds after connecting); return its socket.

        Returns (None, None) once close() has begun: a child started after close() returned
        would connect to the robot with nobody to end it.
        """
        with self._spawn_lock:
            if self._closing.is_set():
                return None, None
            parent, child = socket.socketpair()
            # PR_SET_PDEATHSIG follows the thread that forks: this one lives as long as we do
            proc = subprocess.Popen(
                [sys.executable, '-m', 'vcs_ibvs.ur_driver.client', '--fd',
                 str(child.fileno())],
                pass_fds=(child.fileno(),), preexec_fn=lambda: die_with_parent(signal.SIGTERM))
            child.close()
            conn = Connection(parent.detach())
            with self._send_lock:  # the setup goes first, before any command
                conn.send(('setup', asdict(self.config), asdict(self.limits), reconnected))
                self._proc, self._conn = proc, conn
        return conn, proc

    def submit(self, kind, values):
        """
        Check a command as ``URBridge.submit`` does and hand it to the child; return it.

        Raises CommandRefused at once when it is malformed, beyond the limits, or the bridge
        is not running; the child refuses what it alone can know (a joint near its limit).
        """
        try:
            if kind not in KINDS:
                raise ValueError(f'unknown command kind {kind!r}')
            arr = self._check_running(kind, values, f'{kind} command', kind == 'torque')
        except CommandRefused as refusal:
            self.refusals.count(refusal)
            raise
        self._send(('submit', kind, arr.tolist()))
        return arr

    def submit_reference(self, dq_r, ddq_r, stamp=float('nan'), adapt=True):
        """Check a joint reference as ``URBridge.submit_reference`` does; hand it over."""
        try:
            require_joint_loop(self.config.joint_loop)
            self._check_running('velocity', dq_r, 'joint reference',
                                self.config.joint_loop.mode == 'torque')
        except CommandRefused as refusal:
            self.refusals.count(refusal)
            raise
        self._send(('reference', [float(v) for v in dq_r], [float(v) for v in ddq_r],
                    float(stamp), bool(adapt)))

    def halt(self, reason):
        """Have the child stop the arm and latch 'commander' (see ``URBridge.halt``)."""
        self._send(('halt', reason))

    def _check_running(self, kind, values, what, needs_torque):
        """Return the checked values; CommandRefused unless the bridge runs and can."""
        with self._lock:
            state, status = self.state, self._status
        return check_command(kind, values, self.limits, self.config.joint_limit_margin,
                             (state, status.get('state_reason', ''),
                              needs_torque and status.get('torque_error')), what)

    def recover(self, timeout=15.0):
        """Ask the child to clear a latched fault; return (success, message)."""
        return self._ask('recover', timeout)

    def reconnect_now(self, timeout=1.0):
        """Skip the back-off; return (success, message)."""
        return self._ask('reconnect', timeout)

    def status(self):
        """
        Return the child's status figures, with what was refused here and the restarts.

        The counts are the driver's: those of the children that died (as of their last
        report: a status request or a change) are added to the running child's.
        """
        with self._lock:
            carried = dict(self._carried)  # an answering child was alive, not in these
        answer = self._ask('status', REPLY_TIMEOUT)
        with self._lock:
            if not isinstance(answer, dict):
                carried = dict(self._carried)  # _died folds and zeroes _status under the lock
            status = dict(answer if isinstance(answer, dict) else self._status)
            add_counts(status, carried)
            if not isinstance(answer, dict) and self.state == 'disconnected':
                status['state'] = 'disconnected'
            # a new child knows no error yet: the last one is still the old child's death
            status['last_error'] = status.get('last_error') or self._status.get('last_error', '')
            add_counts(status, self.refusals.figures())  # with the child's
            status['client_restarts'] = self.restarts
            status['client_last_exit'] = self.last_exit
            # the newer of the child's last refusal and of those made here
            text, when = self.refusals.last
            age = refusal_age(when)
            if text and not age >= float(status.get('last_refusal_age_s', float('nan'))):
                status['last_refusal'], status['last_refusal_age_s'] = text, age
        return status

    def close(self, timeout=8.0):
        """Let the child stop the arm and the script, then end it (killed if it hangs)."""
        with self._spawn_lock:  # no child starts after this
            self._closing.set()
            proc = self._proc
        if proc is not None:
            self._send(('close',))
            try:
                proc.wait(timeout)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(5)
        if self._thread is not None:
            self._thread.join(1.0)
        with self._lock:
            self.state = self._status['state'] = 'stopped'

    def log(self, level, message):
        """Hand ``message`` to the log callback; never raise."""
        self.outlets.log(level, message)

    # -- talking to the child ----------------------------------------------------------------

    def _send(self, message):
        with self._send_lock:
            try:
                self._conn.send(message)
                return True
            except (OSError, ValueError):  # the child is gone: the reader reports it
                return False

    def _ask(self, kind, timeout):
        key, done = next(self._ids), threading.Event()
        with self._lock:
            self._replies[key] = [done, None]
        try:
            if self._proc is None or self._proc.poll() is not None or \
                    not self._send((kind, key)):
                return False, f'{kind}: the RTDE client process is not running'
            if not done.wait(timeout):
                return False, f'{kind} still in progress after {timeout:g} s'
            return self._replies[key][1]
        finally:
            with self._lock:
                self._replies.pop(key, None)

    def _supervise(self):
        """Run children one after the other until close(): read each, report its death."""
        reconnected = False
        while not self._closing.is_set():
            conn, proc = self._spawn(reconnected)
            if conn is None:  # closed before it started
                return
            while True:
                try:
                    message = conn.recv()
                except (EOFError, OSError):
                    break
                self._dispatch(message)
            conn.close()
            try:
                code = proc.wait(5.0)
            except subprocess.TimeoutExpired:
                proc.kill()
                code = proc.wait(5.0)
            if self._closing.is_set() or self._closing.wait(self._died(code)):
                return
            reconnected = True

    def _dispatch(self, message):
        kind = message[0]
        if kind == 'state':
            self.sample = message[1]
            self.outlets.emit(self.outlets.on_state, message[1])
        elif kind in ('event', 'closed'):
            with self._lock:
                self._status = message[1]
                self.state = message[1]['state']
            self.outlets.emit(self.outlets.on_event, self.status_now())
        elif kind == 'log':
            self.log(message[1], message[2])
        elif kind == 'refused':
            now = time.monotonic()  # a streaming publisher: one line a second per reason
            if now - self._last_refusal_log.get(message[1], -1.0) >= 1.0:
                self._last_refusal_log[message[1]] = now
                self.log('error', f'{message[2]} (refused: {message[1]}; nothing sent)')
        elif kind == 'reply':
            with self._lock:
                if isinstance(message[2], dict):  # a status: the child's counts, now
                    self._status.update({k: message[2][k] for k in count_keys(message[2])})
                slot = self._replies.get(message[1])
            if slot is not None:
                slot[1] = message[2]
                slot[0].set()

    def status_now(self):
        """Return the last status the child reported (no request), with the local counts."""
        with self._lock:
            status = dict(self._status)
            add_counts(status, self._carried)
            status['client_restarts'] = self.restarts
            status['client_last_exit'] = self.last_exit
        return status

    def _died(self, code):
        """Report the child's death; return how long to wait before the next one."""
        cause = f'signal {signal.Signals(-code).name}' if code < 0 else f'exit code {code}'
        with self._lock:
            self.restarts += 1
            self.last_exit = cause
            counts = {k: int(self._status[k]) for k in count_keys(self._status)}
            if self.state not in UNCONNECTED:  # it died with the connection
                counts['disconnects'] = counts.get('disconnects', 0) + 1
            add_counts(self._carried, counts)
            self._status.update(dict.fromkeys(counts, 0))  # now in _carried
            delay = min(self.config.reconnect_min_delay * 2 ** min(self.restarts - 1, 10),
                        self.config.reconnect_max_delay)
            message = (f'the RTDE client process died ({cause}): the robot stops the arm '
                       f'(watchdog); starting a new client in {delay:g} s')
            self.state = 'disconnected'
            self._status = dict(self._status, state='disconnected', last_error=message)
        self.log('error', message)
        self.outlets.emit(self.outlets.on_event, self.status_now())
        return delay
