"""The UR controller stand-in as a test fixture: its own process, its control interface."""

import ctypes
import json
import os
import select
import signal
import socket
import subprocess
import sys
import tempfile


ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _die_with_parent():
    ctypes.CDLL('libc.so.6', use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG


class StandIn:
    """A stand-in process on ``host`` that dies with the test process."""

    def __init__(self, host, *args):
        self.host = host
        self.log = tempfile.TemporaryFile()
        self.proc = subprocess.Popen(
            [sys.executable, '-m', 'vcs_ibvs.robot.ur_controller_sim', '--host', host, *args],
            cwd=ROOT, stdout=subprocess.PIPE, stderr=self.log, text=True,
            preexec_fn=_die_with_parent)
        ready, _, _ = select.select([self.proc.stdout], [], [], 30)
        line = self.proc.stdout.readline().strip() if ready else ''
        if line != f'ready {host}':
            self.stop()
            raise RuntimeError(f'stand-in did not start: {line!r} {self.stderr()}')

    def stderr(self):
        """Return what the stand-in wrote to stderr."""
        self.log.seek(0)
        return self.log.read().decode(errors='replace')

    def ctl(self, command):
        """Send one control-interface command; return the reply (parsed for 'state')."""
        with socket.create_connection((self.host, 30200), timeout=5) as s:
            s.sendall((command + '\n').encode())
            line = s.makefile().readline()
        return json.loads(line) if command == 'state' else line.strip()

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
