"""A loop's timing: its periods (rate, jitter) and the largest value over a time window."""

from collections import deque
from dataclasses import dataclass, field

import numpy as np


class WindowMax:
    """The largest value of the last ``window`` s (a monotonic deque: O(1) a step)."""

    def __init__(self, window):
        self.window, self.items = window, deque()

    def add(self, t, value):
        items = self.items
        while items and items[-1][1] <= value:
            items.pop()
        items.append((t, value))
        while items[0][0] < t - self.window:
            items.popleft()
        return items[0][1]


@dataclass
class LoopTiming:
    """Periods between the last steps of a loop, for its rate and jitter (median, p99)."""

    periods: deque = field(default_factory=lambda: deque(maxlen=5000))
    last: float = None

    def mark(self, t):
        """Record a step at ``t`` (s, monotonic)."""
        if self.last is not None and t > self.last:
            self.periods.append(t - self.last)
        self.last = t

    def figures(self):
        """Return {'rate_hz', 'period_ms_median', 'period_ms_p99', 'period_ms_max'} (NaN: none)."""
        if not self.periods:
            return dict.fromkeys(('rate_hz', 'period_ms_median', 'period_ms_p99',
                                  'period_ms_max'), float('nan'))
        p = np.asarray(self.periods)
        return {'rate_hz': float(1.0 / p.mean()),
                'period_ms_median': float(np.median(p) * 1e3),
                'period_ms_p99': float(np.percentile(p, 99) * 1e3),
                'period_ms_max': float(p.max() * 1e3)}
