"""StereoSynchronizer and CameraInfoCache on synthetic stamp sequences, without rclpy."""

from types import SimpleNamespace

import numpy as np
import pytest
from vcs_ibvs.vision.sync import (CameraInfoCache, NS_PER_S, stamp_ns, stamp_of, StereoPair,
                                  StereoSynchronizer)

pytestmark = pytest.mark.unit

MS = 1_000_000
PERIOD = NS_PER_S // 30  # 30 Hz
JITTER = 2 * MS
SLOP = 5 * MS
T0 = 1_700_000_000 * NS_PER_S


def feed(sync, events):
    """Feed ``(side, stamp, item)`` events in order and return every pair emitted."""
    pairs = []
    for side, stamp, item in events:
        pairs += sync.add(side, stamp, item)
    return pairs


def frames(side, stamps, start=0):
    """Return events for ``side`` whose items are ``(side, frame index)``."""
    return [(side, int(s), (side, start + i)) for i, s in enumerate(stamps)]


def lockstep(left, right):
    """Interleave two event lists left, right, left, right, ..."""
    events = []
    for i in range(max(len(left), len(right))):
        events += left[i:i + 1] + right[i:i + 1]
    return events


def jittered(rng, n, jitter=JITTER):
    """Return left and right stamps of ``n`` frames at 30 Hz with independent jitter."""
    base = T0 + np.arange(n, dtype=np.int64) * PERIOD
    left = base + rng.integers(-jitter, jitter + 1, n)
    right = base + rng.integers(-jitter, jitter + 1, n)
    return left, right


def shuffled_arrival(rng, left_events, right_events, max_lag=3 * PERIOD):
    """Merge two streams in a random arrival order that stays in order per stream."""
    merged = []
    for events in (left_events, right_events):
        stamps = np.array([e[1] for e in events], dtype=np.int64)
        arrival = np.maximum.accumulate(stamps + rng.integers(0, max_lag, len(events)))
        arrival += np.arange(len(events))  # strictly increasing, so ties keep stream order
        merged += [(int(a), rng.random(), e) for a, e in zip(arrival, events)]
    merged.sort(key=lambda m: (m[0], m[1]))
    return [e for _, _, e in merged]


def indices(pairs):
    """Return the ``(left index, right index)`` of pairs built from ``frames`` items."""
    return [(p.left[1], p.right[1]) for p in pairs]


def assert_monotonic(pairs):
    """Check that pairs come out strictly increasing in time on both sides."""
    for before, after in zip(pairs, pairs[1:]):
        assert after.stamp_left > before.stamp_left
        assert after.stamp_right > before.stamp_right


def test_stamp_helpers():
    assert stamp_ns(12, 345) == 12 * NS_PER_S + 345
    assert stamp_ns(0, NS_PER_S - 1) == NS_PER_S - 1
    msg = SimpleNamespace(header=SimpleNamespace(stamp=SimpleNamespace(sec=3, nanosec=7)))
    assert stamp_of(msg) == 3 * NS_PER_S + 7
    with pytest.raises(ValueError):
        stamp_ns(1, NS_PER_S)
    with pytest.raises(ValueError):
        stamp_ns(1, -1)
    with pytest.raises(TypeError):
        stamp_ns(1.5, 0)
    with pytest.raises(TypeError):
        stamp_of(SimpleNamespace(data=b''))


def test_arguments_are_checked():
    with pytest.raises(ValueError):
        StereoSynchronizer(slop_ns=-1)
    with pytest.raises(ValueError):
        StereoSynchronizer(queue_size=0)
    with pytest.raises(TypeError):
        StereoSynchronizer(slop_ns=0.005)
    with pytest.raises(TypeError):
        StereoSynchronizer(callback=42)
    sync = StereoSynchronizer()
    with pytest.raises(TypeError):
        sync.add_left(1.0, 'float seconds are refused')
    with pytest.raises(ValueError):
        sync.add('center', 1, 'x')


def test_exact_pairs_identical_stamps_with_drops_on_either_side():
    stamps = [T0 + k * PERIOD for k in range(10)]
    left = frames('left', [s for k, s in enumerate(stamps) if k != 8])
    right = frames('right', [s for k, s in enumerate(stamps) if k not in (3, 6)])
    sync = StereoSynchronizer()
    pairs = feed(sync, lockstep(left, right))
    got = [(p.stamp_left, p.stamp_right) for p in pairs]
    assert got == [(s, s) for k, s in enumerate(stamps) if k not in (3, 6, 8)]
    assert sync.stats() == {'pairs': 7, 'dropped_left': 2, 'dropped_right': 1, 'resets': 0}
    assert sync.pending() == {'left': 0, 'right': 0}


def test_exact_drops_everything_older_than_a_match():
    sync = StereoSynchronizer()
    feed(sync, frames('left', [10, 20, 30]))
    assert sync.pending() == {'left': 3, 'right': 0}
    pairs = sync.add_right(30, 'r30')
    assert pairs == [StereoPair(('left', 2), 'r30', 30, 30)]
    assert sync.dropped_left == 2
    assert sync.pending() == {'left': 0, 'right': 0}
    assert sync.add_right(40, 'r40') == []
    assert sync.add_left(35, 'l35') == []  # right is already past 35: it can never match
    assert sync.dropped_left == 3


@pytest.mark.parametrize('seed', [0, 1, 2])
def test_jitter_within_slop_pairs_every_frame_once(seed):
    rng = np.random.default_rng(seed)
    n = 300
    left, right = jittered(rng, n)
    sync = StereoSynchronizer(slop_ns=SLOP)
    pairs = feed(sync, shuffled_arrival(rng, frames('left', left), frames('right', right)))
    # The last frame is only known to be optimal once a later one arrives.
    assert len(pairs) >= n - 1
    assert indices(pairs) == [(i, i) for i in range(len(pairs))]
    assert_monotonic(pairs)
    assert all(abs(p.stamp_left - p.stamp_right) <= SLOP for p in pairs)
    assert sync.dropped_left == sync.dropped_right == 0
    more = feed(sync, lockstep(frames('left', [left[-1] + PERIOD], n),
                               frames('right', [right[-1] + PERIOD], n)))
    assert indices(pairs + more)[:n] == [(i, i) for i in range(n)]


@pytest.mark.parametrize('missing_side', ['left', 'right'])
def test_missing_frame_does_not_cause_a_mismatched_pair(missing_side):
    rng = np.random.default_rng(7)
    n, missing = 40, 17
    left, right = jittered(rng, n)
    streams = {'left': frames('left', left), 'right': frames('right', right)}
    del streams[missing_side][missing]
    sync = StereoSynchronizer(slop_ns=SLOP)
    pairs = feed(sync, lockstep(streams['left'], streams['right']))
    expected = [(i, i) for i in range(n - 1) if i != missing]
    assert indices(pairs) == expected
    assert_monotonic(pairs)
    other = 'right' if missing_side == 'left' else 'left'
    assert sync.stats()[f'dropped_{other}'] == 1
    assert sync.stats()[f'dropped_{missing_side}'] == 0


@pytest.mark.parametrize('slop', [0, SLOP])
def test_cross_stream_reordering_right_three_frames_late(slop):
    rng = np.random.default_rng(3)
    n, lag = 30, 3
    left, right = jittered(rng, n, jitter=JITTER if slop else 0)
    if not slop:
        right = left.copy()
    left_events, right_events = frames('left', left), frames('right', right)
    events = left_events[:lag]
    for i in range(lag, n):
        events += [left_events[i], right_events[i - lag]]
    events += right_events[n - lag:]
    sync = StereoSynchronizer(slop_ns=slop, queue_size=5)
    pairs = feed(sync, events)
    assert len(pairs) >= n - 1
    assert indices(pairs) == [(i, i) for i in range(len(pairs))]
    assert sync.dropped_left == sync.dropped_right == 0


@pytest.mark.parametrize('slop', [0, SLOP])
def test_duplicate_stamp_is_dropped_and_the_first_message_kept(slop):
    t = [T0 + k * PERIOD for k in range(4)]
    sync = StereoSynchronizer(slop_ns=slop)
    events = [('left', t[0], 'l0'), ('right', t[0], 'r0'),
              ('left', t[1], 'l1 first'), ('left', t[1], 'l1 duplicate'),
              ('right', t[1], 'r1'), ('right', t[1], 'r1 late duplicate'),
              ('left', t[2], 'l2'), ('right', t[2], 'r2')]
    pairs = feed(sync, events)
    assert [(p.left, p.right) for p in pairs] == [('l0', 'r0'), ('l1 first', 'r1'),
                                                  ('l2', 'r2')]
    assert sync.stats() == {'pairs': 3, 'dropped_left': 1, 'dropped_right': 1, 'resets': 0}


def test_queue_overflow_drops_the_oldest_and_counts_them():
    sync = StereoSynchronizer(queue_size=3)
    stamps = [T0 + k * PERIOD for k in range(10)]
    assert feed(sync, frames('left', stamps)) == []
    assert sync.dropped_left == 7
    assert sync.pending() == {'left': 3, 'right': 0}
    pairs = feed(sync, frames('right', stamps))
    assert indices(pairs) == [(7, 7), (8, 8), (9, 9)]
    assert sync.stats() == {'pairs': 3, 'dropped_left': 7, 'dropped_right': 7, 'resets': 0}


def test_queue_overflow_in_approximate_mode():
    rng = np.random.default_rng(11)
    left, right = jittered(rng, 12)
    sync = StereoSynchronizer(slop_ns=SLOP, queue_size=2)
    events = frames('left', left) + frames('right', right)  # right 12 frames late
    pairs = feed(sync, events)
    assert indices(pairs) == [(10, 10)]
    assert sync.dropped_left == 10
    assert sync.dropped_right == 10
    assert sync.pending() == {'left': 1, 'right': 1}


@pytest.mark.parametrize('slop', [0, SLOP])
def test_stamp_going_backwards_clears_both_queues_and_counts_one_reset(slop):
    stamps = [T0 + k * PERIOD for k in range(6)]
    sync = StereoSynchronizer(slop_ns=slop)
    first = feed(sync, lockstep(frames('left', stamps), frames('right', stamps[:4])))
    assert len(first) == 4
    assert sync.pending()['left'] == 2
    # Bag loop: both streams restart at the first stamp, left first.
    second = feed(sync, lockstep(frames('left', stamps, 100), frames('right', stamps, 100)))
    assert sync.resets == 1
    assert sync.dropped_left == 2  # the two left frames queued before the loop
    assert indices(second) == [(100 + i, 100 + i) for i in range(6)]
    assert [p.stamp_left for p in second] == stamps


@pytest.mark.parametrize('slop, pending', [(0, {'left': 0, 'right': 1}),
                                           (SLOP, {'left': 1, 'right': 1})])
def test_half_matched_pair_is_never_emitted(slop, pending):
    emitted = []
    sync = StereoSynchronizer(slop_ns=slop, callback=lambda *args: emitted.append(args))
    assert sync.add_left(T0, 'l') == []
    # Within the slop, but a left frame nearer to +2 ms may still come: wait for ever.
    assert sync.add_right(T0 + 2 * MS, 'r') == []
    assert emitted == []
    assert sync.pairs == 0
    assert sync.pending() == pending


def test_half_matched_head_displaced_by_a_nearer_frame_is_dropped():
    sync = StereoSynchronizer(slop_ns=SLOP)
    sync.add_left(T0, 'l0')
    sync.add_right(T0 + 2 * MS, 'r')
    # Left 3 ms is nearer to the right frame than left 0 ms, which is dropped; right could
    # still see a frame nearer to 3 ms, so nothing is emitted yet.
    assert sync.add_left(T0 + 3 * MS, 'l3') == []
    assert sync.stats() == {'pairs': 0, 'dropped_left': 1, 'dropped_right': 0, 'resets': 0}
    assert sync.pending() == {'left': 1, 'right': 1}
    assert sync.add_left(T0 + PERIOD, 'l33') == []  # right itself must get past 3 ms
    pairs = sync.add_right(T0 + PERIOD + MS, 'r34')
    assert [(p.left, p.right) for p in pairs] == [('l3', 'r')]


def test_nearer_right_frame_arriving_later_wins():
    sync = StereoSynchronizer(slop_ns=10 * MS)
    assert sync.add_left(100 * MS, 'l100') == []
    assert sync.add_right(93 * MS, 'r93') == []  # within slop, but 93..107 could come
    assert sync.add_right(99 * MS, 'r99') == []  # nearer: r93 is dropped, still improvable
    assert sync.dropped_right == 1
    pairs = sync.add_right(105 * MS, 'r105')  # right is past 100: r99 is now final
    assert pairs == [StereoPair('l100', 'r99', 100 * MS, 99 * MS)]
    assert sync.pending() == {'left': 0, 'right': 1}


def test_approximate_pair_is_emitted_when_the_next_frame_proves_it():
    sync = StereoSynchronizer(slop_ns=SLOP)
    assert sync.add_left(T0, 'l0') == []
    assert sync.add_right(T0 + 3 * MS, 'r0') == []  # a left frame nearer to +3 ms may come
    pairs = sync.add_left(T0 + PERIOD, 'l1')
    assert [(p.left, p.right) for p in pairs] == [('l0', 'r0')]


def test_exact_match_in_approximate_mode_is_emitted_at_once():
    sync = StereoSynchronizer(slop_ns=SLOP)
    assert sync.add_right(T0, 'r0') == []
    assert sync.add_left(T0, 'l0') == [StereoPair('l0', 'r0', T0, T0)]


def test_callback_gets_each_pair_once():
    calls = []
    sync = StereoSynchronizer(callback=lambda *args: calls.append(args))
    feed(sync, lockstep(frames('left', [1, 2, 3]), frames('right', [1, 3])))
    assert calls == [(('left', 0), ('right', 0), 1, 1), (('left', 2), ('right', 1), 3, 3)]


@pytest.mark.parametrize('seed', range(5))
def test_random_streams_keep_the_invariants(seed):
    rng = np.random.default_rng(100 + seed)
    n = 400
    left, right = jittered(rng, n)
    keep_left, keep_right = rng.random(n) > 0.1, rng.random(n) > 0.1
    streams = []
    for side, stamps, keep in (('left', left, keep_left), ('right', right, keep_right)):
        events = [e for e, k in zip(frames(side, stamps), keep) if k]
        dups = rng.random(len(events)) < 0.05
        streams.append([x for e, d in zip(events, dups) for x in ([e, e] if d else [e])])
    sync = StereoSynchronizer(slop_ns=SLOP, queue_size=10)
    pairs = feed(sync, shuffled_arrival(rng, *streams))
    common = [i for i in range(n) if keep_left[i] and keep_right[i]]
    assert indices(pairs) == [(i, i) for i in common[:len(pairs)]]
    assert len(pairs) >= len(common) - 1
    assert_monotonic(pairs)
    pending = sync.pending()
    assert len(streams[0]) == sync.pairs + sync.dropped_left + pending['left']
    assert len(streams[1]) == sync.pairs + sync.dropped_right + pending['right']


def test_camera_info_cache():
    cache = CameraInfoCache()
    assert cache.get('left') is None
    assert cache.age_ns('left', T0) is None
    assert not cache.ready()
    cache.update('left', T0, 'left info')
    info = SimpleNamespace(header=SimpleNamespace(stamp=SimpleNamespace(sec=5, nanosec=0)))
    cache.update_msg('right', info)
    assert cache.get('left') == 'left info'
    assert cache.get('right') is info
    assert cache.stamp('right') == 5 * NS_PER_S
    assert cache.age_ns('left', T0 + 250 * MS) == 250 * MS
    assert cache.ready()
    cache.update('left', T0 - PERIOD, 'older stamp, newer message')
    assert cache.get('left') == 'older stamp, newer message'
    with pytest.raises(ValueError):
        cache.get('middle')
