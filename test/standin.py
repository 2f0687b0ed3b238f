"""
The UR controller stand-in as a test fixture: its own process, its control interface.

``StandIn.run(snippet)`` runs a ur_rtde client snippet (after ``PRELUDE``) in its own process:
ur_rtde's constructors block in C++ holding the GIL, so a client cannot share an interpreter
with a test that must time out. The snippet prints one JSON line through ``out(...)``. In it,
``wait(predicate, timeout)`` returns whether the predicate came true in time (a result to
report), ``until(predicate, timeout, what)`` returns its value or ends the client with an
error naming what it waited for (``StandIn.run`` shows it); ``unlock(dashboard)`` unlocks a
protective stop once the unlock delay has passed.
"""

import json
import os
import signal
import subprocess
import sys
import tempfile

from vcs_ibvs.ur_standin.ur_controller_sim import control, spawn


ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PRELUDE = """
import json, os, socket, sys, time
import dashboard_client, rtde_control, rtde_io, rtde_receive
HOST = sys.argv[1]


def ctl(command):
    with socket.create_connection((HOST, 30200), timeout=5) as s:
        s.sendall((command + '\\n').encode())
        line = s.makefile().readline()
    return json.loads(line) if command == 'state' else line.strip()


def wait(predicate, timeout, interval=0.002):
    end = time.perf_counter() + timeout
    while not predicate() and time.perf_counter() < end:
        time.sleep(interval)
    return predicate()


def until(predicate, timeout, what, interval=0.002):
    # wait() that fails: the client dies naming what it waited for (test/waiting.py)
    value = wait(predicate, timeout, interval)
    if not value:
        raise TimeoutError(f'timed out after {timeout:g} s waiting for {what}')
    return value


def unlock(dashboard, timeout=5.0):
    # unlock the protective stop as soon as the robot allows it (its --unlock-delay)
    def tried():
        try:
            dashboard.unlockProtectiveStop()
            return True
        except Exception:  # 'Cannot unlock protective stop until ...'
            return False
    return until(tried, timeout, 'the protective stop to unlock (the unlock delay)', 0.05)


def out(**values):
    print(json.dumps(values), flush=True)
    os._exit(0)  # skip the client destructors: they talk to the robot

"""


class StandIn:
    """A stand-in process on ``host`` that dies with the test process."""

    def __init__(self, host, *args):
        self.host = host
        self.log = tempfile.TemporaryFile()
        try:
            self.proc = spawn(host, *args, stderr=self.log)
        except RuntimeError as exc:
            raise RuntimeError(f'{exc} {self.stderr()}') from None

    def stderr(self):
        """Return what the stand-in wrote to stderr."""
        self.log.seek(0)
        return self.log.read().decode(errors='replace')

    def ctl(self, command):
        """Send one control-interface command; return the reply (parsed for 'state')."""
        return control(self.host, command)

    def run(self, snippet, timeout=40):
        """Run ``snippet`` (after PRELUDE) in a client process; return its JSON line."""
        done = subprocess.run([sys.executable, '-c', PRELUDE + snippet, self.host], cwd=ROOT,
                              capture_output=True, text=True, timeout=timeout)
        lines = [x for x in done.stdout.splitlines() if x.startswith('{')]
        assert lines, f'client failed ({done.returncode}): {done.stdout}\n{done.stderr}'
        return json.loads(lines[-1])

    def stop(self):
        """Terminate the stand-in (kill it if it does not exit); return its exit code."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        return self.proc.returncode
