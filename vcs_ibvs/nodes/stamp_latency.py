"""
Latency from a message's stamp to now, that stays meaningful on a replay.

A live source stamps its messages on the same clock the node reads (within the network's and
the processes' delays: milliseconds); a recorded bag replayed, or a camera whose clock is
wrong, stamps them hours or days away. :class:`StampLatencies` measures now - stamp; when the
first message of a source is more than ``REPLAY_OFFSET_S`` away from the clock it takes that
offset as the source's and reports the latency from it (``clock`` 'replay'), so the figures
are the node's own delay, not the age of the recording. A jump of the offset by more than
``REPLAY_OFFSET_S`` (another bag, a replay started again) takes the new one.
"""

from vcs_ibvs.nodes.status import Latencies

REPLAY_OFFSET_S = 5.0   # s: a stamp this far from the clock is not a live one


class StampLatencies(Latencies):
    """:class:`Latencies` of now - stamp, from the source's own offset on a replay."""

    def __init__(self, size=2000):
        super().__init__(size)
        self.offset = None    # s: the replay's offset (0 while live; None before the first)

    @property
    def clock(self):
        """Return 'live', 'replay' (stamps far from the clock) or '' before the first."""
        if self.offset is None:
            return ''
        return 'replay' if self.offset else 'live'

    def add_stamp(self, now, stamp):
        """Record the latency of a message stamped ``stamp`` and handled at ``now`` (s)."""
        raw = float(now) - float(stamp)
        if self.offset is None or abs(raw - self.offset) > REPLAY_OFFSET_S:
            self.offset = raw if abs(raw) > REPLAY_OFFSET_S else 0.0
        self.add(raw - self.offset)

    def values(self, key, digits=1, upper='p99'):
        """Return :meth:`Latencies.values` and ``<key>_clock`` (live, replay)."""
        return {**super().values(key, digits, upper), f'{key}_clock': self.clock}
