"""
What the parts of a bridge share, each in one small object the parts are handed explicitly.

``Outlets``: the caller's callbacks (samples, status events, log lines), which never raise
into the I/O thread. ``BridgeState``: the state machine (state, latched fault, why), the
newest sample and the counts, under one lock. ``Drive``: the command path (the held command,
what the arm does, when its stop ramp began). ``Requests``: what callers ask of the I/O
thread (recover, reconnect, halt), answered there.
"""

import queue
import threading

from vcs_ibvs.ur_driver.health import FAULTS

COUNTS = ('commands_sent', 'timeouts', 'speed_stops', 'connects', 'connect_attempts',
          'disconnects', 'recoveries', 'overruns', 'cycles')


class Outlets:
    """The caller's callbacks: ``on_state(sample)``, ``on_event(status)``, ``log(level, text)``."""

    def __init__(self, on_state=None, on_event=None, log=None):
        self.on_state = on_state or (lambda sample: None)
        self.on_event = on_event or (lambda status: None)
        self._log = log or (lambda level, message: None)

    def log(self, level, message):
        """Hand ``message`` to the log callback ('error', 'warn' or 'info'); never raise."""
        try:
            self._log(level, message)
        except Exception:  # logging must not take the I/O loop down
            pass

    def emit(self, callback, value):
        """Call ``callback(value)``; a failure is logged, never raised."""
        try:
            callback(value)
        except Exception as error:  # a failing consumer must not take the I/O loop down
            self.log('warn', f'bridge callback failed: {error!r}')


class BridgeState:
    """
    The bridge's state machine, its newest sample and its counts, under :attr:`lock`.

    ``status()`` returns the bridge's status, emitted to ``outlets.on_event`` on every
    change of state (:meth:`enter`) and on :meth:`report`.
    """

    def __init__(self, outlets, status):
        self.lock = threading.Lock()
        self.outlets, self._status = outlets, status
        self.state = 'connecting'
        self.fault = None          # the latched fault (FAULTS), None while healthy
        self.state_reason = ''
        self.last_error = ''
        self.sample = None         # the newest health.Sample
        self.counts = dict.fromkeys(COUNTS, 0)

    def count(self, name):
        """Add one to the count ``name``."""
        with self.lock:
            self.counts[name] += 1

    def enter(self, state, error=None):
        """Enter ``state`` (``error``: why, logged); emit the status if anything changed."""
        changed = state != self.state or (error and error != self.last_error)
        with self.lock:
            self.state = state
            self.state_reason = error or ('' if state == 'running' else self.state_reason)
            if error:
                self.last_error = error
        if error:
            severe = state in FAULTS and state != 'reconnected' or state == 'disconnected'
            self.outlets.log('error' if severe else 'warn', error)
        if changed:
            self.report()

    def report(self):
        """Emit the bridge's status to ``on_event``."""
        self.outlets.emit(self.outlets.on_event, self._status())


class Drive:
    """The command path: the held command, the arm's ``motion``, when its stop ramp began."""

    def __init__(self):
        self.command = None        # commands.Command, held until command_timeout
        self.motion = 'idle'       # 'idle', 'stopping', 'velocity' or 'torque'
        self.stop_started = None   # monotonic s the ramp to rest began (None: not yet)

    def stop(self):
        """Ramp a moving arm to rest from the next cycle on (the loop sends the ramp)."""
        if self.motion != 'idle':
            self.motion, self.stop_started = 'stopping', None

    def idle(self):
        """Forget the held command and the motion: nothing is sent (a lost connection)."""
        self.command, self.motion = None, 'idle'


class Requests:
    """Requests to the I/O thread: ``(kind, done, result, args)``; ``wake`` ends its waits."""

    def __init__(self):
        self._queue = queue.Queue()
        self.wake = threading.Event()

    def post(self, kind, *args):
        """Queue a request; return (done event, result list) to wait on."""
        done, result = threading.Event(), []
        self._queue.put((kind, done, result, args))
        self.wake.set()
        return done, result

    def ask(self, kind, timeout):
        """Queue a request and wait for its answer, (success, message)."""
        done, result = self.post(kind)
        if not done.wait(timeout):
            return False, f'{kind} still in progress after {timeout:g} s'
        return result[0]

    def serve(self, handlers):
        """Answer every queued request with ``handlers[kind](*args)`` (in the I/O thread)."""
        while True:
            try:
                kind, done, result, args = self._queue.get_nowait()
            except queue.Empty:
                return
            try:
                result.append(handlers[kind](*args))
            except Exception as error:  # a failure is the caller's answer, not the thread's end
                result.append((False, f'{kind} failed: {error}'))
            done.set()
