"""A node's status: diagnostics messages, counts over a recent window, latency figures."""

from collections import deque
from collections.abc import Mapping
import math
import threading

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
import numpy as np

LEVELS = {'ok': DiagnosticStatus.OK, 'warn': DiagnosticStatus.WARN,
          'error': DiagnosticStatus.ERROR, 'stale': DiagnosticStatus.STALE}


def diagnostics(node, name, level, message, values):
    """Return a DiagnosticArray with one status of ``values`` ({key: value})."""
    status = DiagnosticStatus(level=LEVELS[level], name=name, message=message,
                              hardware_id=node.get_fully_qualified_name())
    status.values = [KeyValue(key=str(k), value=str(v)) for k, v in values.items()]
    msg = DiagnosticArray(status=[status])
    msg.header.stamp = node.get_clock().now().to_msg()
    return msg


class RecentCounts(Mapping):
    """
    Event counts per key: the mapping holds the totals, ``recent(t)`` the last ``window_s``.

    A status level taken from the recent counts returns to OK once a fault is gone, while
    the totals keep its history. Times are seconds of the caller's clock (a node's, so
    simulated time works); a clock that jumps back (bag loop) empties the window. Keys beyond
    ``max_keys`` are counted under ``other``, so texts that vary cannot grow the status.
    """

    def __init__(self, window_s, keys=(), max_keys=20):
        if not window_s > 0:
            raise ValueError(f'window_s must be > 0, got {window_s!r}')
        self.window_s = float(window_s)
        self.max_keys = int(max_keys)
        self._totals = dict.fromkeys(keys, 0)
        self._events = deque()  # (t, key), oldest first

    def __getitem__(self, key):
        return self._totals[key]

    def __iter__(self):
        return iter(self._totals)

    def __len__(self):
        return len(self._totals)

    def add(self, key, t):
        """Count one event of ``key`` at time ``t`` (s); return the key it was counted under."""
        if key not in self._totals and len(self._totals) >= self.max_keys:
            key = 'other'
        self._totals[key] = self._totals.get(key, 0) + 1
        self._prune(t)
        self._events.append((t, key))
        return key

    def recent(self, t):
        """Return {key: count} of the events in (t - window_s, t], every known key included."""
        self._prune(t)
        out = dict.fromkeys(self._totals, 0)
        for _, key in self._events:
            out[key] += 1
        return out

    def _prune(self, t):
        if self._events and t < self._events[-1][0]:
            self._events.clear()  # the clock went back: these events are of another timeline
        while self._events and self._events[0][0] <= t - self.window_s:
            self._events.popleft()


class Latencies:
    """
    The last ``size`` durations of one kind (s), reported in ms as ``<key>_median``/``_p99``.

    A node measures what its status tells a user about time: a stamp to a publish, a tick.
    Before the first one the figures read ``nan`` (nothing measured yet, not zero). One
    thread may add while another reads (the tracker's worker and its status timer): reading
    a deque that grows meanwhile raised ``deque mutated during iteration``.
    """

    def __init__(self, size=2000):
        self._s = deque(maxlen=int(size))
        self._lock = threading.Lock()

    def __len__(self):
        return len(self._s)

    def add(self, seconds):
        """Record one duration in seconds."""
        with self._lock:
            self._s.append(float(seconds))

    def values(self, key, digits=1, upper='p99'):
        """
        Return {``key``_median: ..., ``key``_p99: ...} in ms as text of ``digits`` decimals.

        ``upper='max'``: ``key``_max, the largest, instead of the 99th percentile.
        """
        with self._lock:
            ms = [v * 1e3 for v in self._s] or [math.nan]
        top = float(np.max(ms)) if upper == 'max' else float(np.percentile(ms, 99))
        return {f'{key}_median': f'{float(np.median(ms)):.{digits}f}',
                f'{key}_{upper}': f'{top:.{digits}f}'}

    def median(self):
        """Return the median in seconds (NaN before the first)."""
        with self._lock:
            return float(np.median(self._s)) if self._s else math.nan
