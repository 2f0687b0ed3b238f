"""
A stop request (SIGINT, SIGTERM) is taken from a program's first instruction on.

Importing the package calls :func:`install` (``vcs_ibvs/__init__.py``, the first code a console
script runs), and from then on a signal is *held*: neither lost (a program started with ``&``
from a shell script inherits SIGINT ignored, and Python kept it ignored until a loop set its
handler) nor raised as KeyboardInterrupt inside whatever import runs (OpenCV's loader swallows
one, numpy's turns it into an ImportError). Then one of:

- a loop *claims* the signals (:func:`claimed`, a decorator or a ``with``): inside, a signal
  only sets :data:`requested`, which the loop polls; one held before is in it already, so the
  program stops as on a later one (zero command, hold, bag closed). On leaving the outermost
  claim, Python's handling is back.
- a tool that ends on KeyboardInterrupt calls :func:`release` where it takes one: a held
  signal is delivered there, as if it came then (and a SIGINT ignored stays ignored).
- nobody does (a test imports a node module, a script uses a class): once the main thread has
  run no import for GRACE_S, a held signal is delivered as Python would have.

Handlers are set and restored by the main thread only. The handler takes no lock (a handler
that waits for a lock its interrupted thread holds never returns).
"""

import _thread
import functools
import signal
import sys
import threading
import time

SIGNALS = (signal.SIGINT, signal.SIGTERM)
#: seconds without an import after which a held, unclaimed signal goes to Python's handling
GRACE_S = 0.5
_POLL_S = 0.02


class Request:
    """A flag with threading.Event's is_set, set, clear and wait, and no lock to take."""

    def __init__(self):
        self._set = False

    def is_set(self):
        return self._set

    def set(self):  # noqa: A003 (threading.Event's name)
        self._set = True

    def clear(self):
        self._set = False

    def wait(self, timeout):
        """Return whether set, within ``timeout`` s (polled every 10 ms)."""
        end = time.monotonic() + timeout
        while not self._set and time.monotonic() < end:
            time.sleep(min(0.01, max(0.0, end - time.monotonic())))
        return self._set


#: set by a signal while a loop claims them (:func:`claimed`), or by one held before
requested = Request()
_saved = {}  # signal: its handler before install, restored by release and by the last claim
_held = []  # signals received while nobody claimed them, not yet delivered
_state = {'depth': 0, 'kick': False, 'watching': False}


def _main_thread():
    return threading.current_thread() is threading.main_thread()


def install():
    """Hold SIGINT and SIGTERM from now on (main thread only; idempotent)."""
    if _main_thread():
        for sig in SIGNALS:
            if signal.getsignal(sig) is not _on_signal:
                old = signal.signal(sig, _on_signal)
                _saved.setdefault(sig, signal.SIG_DFL if old is None else old)


def _restore():
    if _main_thread():
        for sig, handler in _saved.items():
            signal.signal(sig, handler)
        _saved.clear()


def release():
    """
    Give SIGINT and SIGTERM back to Python's handling; deliver a held one now.

    For a tool that ends on KeyboardInterrupt, where it can take one; from the main thread,
    outside a claim.
    """
    held = _held[:1]
    _held.clear()
    _restore()
    if held:
        signal.raise_signal(held[0])


def _on_signal(signum, frame):
    if _state['depth']:
        _state['kick'] = False
        requested.set()
    elif _state['kick']:  # from the watcher: nobody claimed the held signal
        _state['kick'] = False
        if not _held:
            _held.append(signum)
        release()
    else:
        _held.append(signum)
        if not _state['watching']:
            _state['watching'] = True
            _thread.start_new_thread(_watch, (threading.main_thread().ident,))


def _importing(main):
    """Return whether the thread ``main`` is inside an import."""
    frame = sys._current_frames().get(main)
    while frame is not None:
        if frame.f_code.co_filename.startswith('<frozen importlib'):
            return True
        frame = frame.f_back
    return False


def _watch(main):
    """Send a held signal again once no import ran for GRACE_S and nobody claimed it."""
    while True:
        _wait_quiet(main)
        _state['watching'] = False
        if not _held or _state['depth'] or _state['kick']:
            return
        _state['watching'] = True  # one more came as it ended: watch on


def _wait_quiet(main):
    quiet_since = time.monotonic()
    while _held and not _state['depth']:
        time.sleep(_POLL_S)
        if _importing(main):
            quiet_since = time.monotonic()
        held = _held[:1]
        if held and not _state['depth'] and time.monotonic() - quiet_since >= GRACE_S:
            _state['kick'] = True  # _on_signal, on the main thread, releases
            signal.pthread_kill(main, held[0])
            return


def claimed():
    """
    Return a block (``with``) or a decorator whose loop stops on :data:`requested`.

    Inside, SIGINT and SIGTERM only set ``requested`` (the ``with`` value); entering clears
    it unless a signal was held. Claims nest (a program calling another's main); leaving the
    outermost gives the signals back to Python's handling.
    """
    return _Claim()


class _Claim:

    def __enter__(self):
        if not _state['depth']:
            install()
            requested.clear()
            if _held:
                requested.set()
                _held.clear()
        _state['depth'] += 1
        return requested

    def __exit__(self, *exc):
        _state['depth'] -= 1
        if not _state['depth']:
            _restore()

    def __call__(self, function):
        @functools.wraps(function)
        def claiming(*args, **kwargs):
            with self:
                return function(*args, **kwargs)
        return claiming
