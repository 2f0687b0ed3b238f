"""
A calibrated CPU load beside the cell: busy ``fraction`` of every 10 ms, for the whole run.

``python -m vcs_ibvs.demos.cpu_load --fraction 0.5`` spins for 5 ms of CPU in every
10 ms window (by its thread's CPU time, within the window) and sleeps the rest, as another
process on a control PC would: what it takes from the cell is a share of one core,
arriving in bursts of up to ``fraction`` x 10 ms. A fraction above 1 runs ceil(fraction)
such processes, each ``fraction / n``. ``start_load`` runs it from a demo as children that
die with it (SIGKILL, PR_SET_PDEATHSIG), ``stop_load`` ends them (the demo measures the
share of a core they really had: lower than asked where the machine had no idle core).
"""

import argparse
import math
import signal
import subprocess
import sys
import time

from vcs_ibvs.lifetime import die_with_parent

WINDOW = 0.010  # s: the load's period


def busy(fraction, window=WINDOW, seconds=math.inf):
    """
    Use ``fraction`` of every ``window`` s of CPU and sleep the rest, for ``seconds``.

    Calibrated by this thread's CPU time, not the clock: a spin that is preempted goes on
    until it had its share or the window is over.
    """
    end = time.monotonic() + seconds
    start = time.monotonic()
    while start < end:
        spin_until, cpu_until = start + window, time.thread_time() + fraction * window
        while time.thread_time() < cpu_until and time.monotonic() < spin_until:
            pass
        start += window
        delay = start - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        else:
            start = time.monotonic()  # behind (no CPU given): keep the pace, not the debt


def start_load(fraction):
    """Start the load (``fraction`` of a core, 0 for none); return its processes."""
    if not fraction:
        return []
    n = max(1, math.ceil(fraction - 1e-9))
    return [subprocess.Popen([sys.executable, '-m', 'vcs_ibvs.demos.cpu_load',
                              '--fraction', repr(fraction / n)], preexec_fn=die_with_parent)
            for _ in range(n)]


def stop_load(procs):
    """End the load's processes (SIGTERM, then SIGKILL after 5 s)."""
    for proc in procs:
        proc.send_signal(signal.SIGTERM)
    for proc in procs:
        try:
            proc.wait(5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)


def main(argv=None):
    """Run the load until killed."""
    parser = argparse.ArgumentParser(prog='cpu_load', description=__doc__.splitlines()[1])
    parser.add_argument('--fraction', type=float, required=True,
                        help='busy share of every 10 ms, in (0, 1]')
    parser.add_argument('--seconds', type=float, default=math.inf, help='run this long')
    args = parser.parse_args(argv)
    if not 0 < args.fraction <= 1:
        parser.error(f'--fraction must be in (0, 1], got {args.fraction:g}')
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))
    signal.signal(signal.SIGINT, lambda *_: sys.exit(0))
    busy(args.fraction, seconds=args.seconds)
    return 0


if __name__ == '__main__':
    sys.exit(main())
