"""Child processes that do not outlive their parent (Linux ``PR_SET_PDEATHSIG``)."""

import ctypes
import signal

PR_SET_PDEATHSIG = 1


def die_with_parent(signum=signal.SIGKILL):
    """Ask the kernel to send ``signum`` to this process when its parent dies (preexec_fn)."""
    ctypes.CDLL('libc.so.6', use_errno=True).prctl(PR_SET_PDEATHSIG, int(signum))
