"""
Waiting on a condition with a deadline: how a test waits for something to happen.

A fixed sleep is a guess at how long a process, a thread or DDS takes; on a loaded machine the
guess is wrong and the test flakes. ``wait_until`` polls a predicate until it holds and fails
the test past the deadline, naming what it waited for. A sleep stays only where the passing
time is the stimulus (a deliberate silence, a stall, a pacing of commands); then a comment
says so. The client snippets ``StandIn.run`` starts have the same as ``until`` (``standin``).
"""

import time


def wait_until(predicate, timeout, what, interval=0.005):
    """
    Return ``predicate()`` once it is true; fail past ``timeout`` s, naming ``what``.

    ``what`` is a description, or a callable returning one (called on failure only, e.g. to
    report the state last seen).
    """
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() >= deadline:
            said = what() if callable(what) else what
            raise AssertionError(f'timed out after {timeout:g} s waiting for {said}')
        time.sleep(interval)
