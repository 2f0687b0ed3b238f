"""
``Bridge``: what the ``ur_driver`` node needs of its RTDE side, as ``typing.Protocol``.

Two implementations: ``URBridge`` (bridge.py, the bridge in this process) and
``BridgeProcess`` (supervisor.py, the bridge in a supervised child process, what the node
runs). Callbacks (``on_state(sample)``, ``on_event(status)``, ``log(level, message)``) are
given to their constructors and called from their own threads.
"""

from typing import Protocol, runtime_checkable


@runtime_checkable
class Bridge(Protocol):
    """A UR behind RTDE: commands in, samples and status out, faults latched until recover."""

    state: str        # health.STATES
    sample: object    # the newest health.Sample (None before the first)

    def start(self):
        """Start the bridge's threads (the connection follows, with back-off)."""

    def close(self, timeout):
        """Stop the arm and the control script (when healthy), disconnect, end the threads."""

    def submit(self, kind, values):
        """Check a 'velocity' or 'torque' command and hand it over (CommandRefused if not)."""

    def submit_reference(self, dq_r, ddq_r, stamp, adapt):
        """Check a joint reference for the joint loop and hand it over (CommandRefused)."""

    def halt(self, reason):
        """Stop the arm and latch 'commander' (``reason``: who else commands) until recover."""

    def recover(self, timeout):
        """Clear a latched fault; return (success, message)."""

    def reconnect_now(self, timeout):
        """Skip the back-off: try to reconnect at once; return (success, message)."""

    def status(self):
        """Return the status figures as a dict of plain values."""

    def log(self, level, message):
        """Hand ``message`` to the log callback ('error', 'warn' or 'info'); never raise."""
