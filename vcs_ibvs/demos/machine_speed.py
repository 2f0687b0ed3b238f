"""
How fast this machine is just now: a fixed piece of work timed in CPU, and the host's steal.

A shared machine (a virtual machine beside others on its host) runs the same work at speeds
that differ by 1.5-2x from one hour to the next, with no steal time reported: the UR demo's
cell used 68 % of a core in one run and 157 % in another an hour later, for the same frames.
A run's figures then say little without the machine's speed beside them. ``reference_cpu_ms``
times a fixed workload like the nodes' (Python arithmetic and containers, an OpenCV adaptive
threshold of a 640x480 image, a small numpy product) in this thread's CPU time, so that a
preemption does not count, only a slower core; ``steal_share`` reads the CPU time the host
took from this machine, from /proc/stat.
"""

import functools
import os
import time

import cv2
import numpy as np
from vcs_ibvs.vision.opencv_threads import opencv_threads


def _workload(image, matrix):
    """Do the fixed work: what a node does per message, in kind (4-8 ms of CPU here)."""
    total, table = 0.0, {}
    for i in range(20000):
        total += (i * 0.5) ** 0.5
        table[i % 97] = total
    for _ in range(10):
        cv2.adaptiveThreshold(image, 255, cv2.ADAPTIVE_THRESH_MEAN_C, cv2.THRESH_BINARY, 13, 7)
    for _ in range(200):
        matrix = matrix @ matrix.T / 6.0
    return total, matrix


@functools.lru_cache(maxsize=1)
def _inputs():
    """Return the workload's image and matrix (made once: not part of what is timed)."""
    image = np.random.default_rng(0).integers(0, 256, (480, 640), dtype=np.uint8)
    image.flags.writeable = False
    return image, np.eye(6)


def reference_cpu_ms(repeats=1):
    """Return the median CPU time (ms, this thread's) of ``repeats`` runs of the fixed work."""
    image, matrix = _inputs()
    with opencv_threads(1):
        times = []
        for _ in range(int(repeats)):
            start = time.thread_time()
            _workload(image, matrix)
            times.append((time.thread_time() - start) * 1e3)
    return float(np.median(times))


def cpu_times(path='/proc/stat'):
    """Return (total, steal) CPU ticks of all cores since boot; None off Linux."""
    if not os.path.exists(path):
        return None
    with open(path, encoding='ascii') as f:
        fields = [int(v) for v in f.readline().split()[1:]]
    # user nice system idle iowait irq softirq steal guest guest_nice: guest is in user
    return sum(fields[:8]), fields[7]


def steal_share(before, after):
    """Return the share (0-1) of the CPU time between two ``cpu_times`` the host took."""
    if before is None or after is None or after[0] <= before[0]:
        return float('nan')
    return (after[1] - before[1]) / (after[0] - before[0])
