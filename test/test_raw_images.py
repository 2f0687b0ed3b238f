"""Raw images at camera rate through the perception node processes: a raw bag, the simulator."""

import os
import time

from geometry_msgs.msg import PolygonStamped
import pytest
from rclpy.qos import QoSProfile, ReliabilityPolicy
from vcs_ibvs import topics
from vcs_ibvs.generators.make_raw_bag import write_raw_bag
from vcs_ibvs.io import ros
from vcs_ibvs.io.bag import BagReader
from vcs_ibvs.nodes.inprocess import Harness
from vcs_ibvs.nodes.processes import node_process, stop, wait_for
from vcs_ibvs.studies.raw_replay import camera_sim, Counter, replay, tracker_status

pytestmark = [pytest.mark.process, pytest.mark.slow]


@pytest.fixture(scope='module')
def raw_bag(tmp_path_factory):
    """Write the raw bag: 90 mono8 640x480 pairs at 30 fps (written here, not shipped)."""
    path = tmp_path_factory.mktemp('raw') / 'raw'
    assert len(write_raw_bag(path, 90, 30.0)) == 90
    return os.fspath(path)


@pytest.mark.parametrize('rate', [1.0, 2.0])
def test_a_raw_bag_gets_features_for_every_pair(raw_bag, rate):
    # before the subscriptions matched bag_play's reliable offer: 40-65 of 90 at --rate 1
    got = replay(raw_bag, rate)
    assert got['features'] >= 89, got
    assert got['poses'] >= 89, got
    for side in ('left', 'right'):
        assert got['tracker'][f'sync_dropped_{side}'] == '0', got


def test_the_camera_simulator_raw_at_30_hz_reaches_the_tracker_frame_by_frame():
    got = camera_sim(10.0)
    assert got['frames'] >= 200, got            # the simulator kept near its 30 Hz
    tracker = got['tracker']
    # every image arrives (best effort lost up to a third of the pairs); a tracker slower
    # than the camera skips pairs to keep its latency (pair_queue): 10-20 % of them at 24-37
    # ms a pair beside the renderer on the loaded two cores (docs/perception.md)
    for side in ('left', 'right'):
        assert tracker[f'sync_dropped_{side}'] == '0', got
    assert got['features'] >= 0.6 * got['frames'], got


def test_a_best_effort_camera_reaches_the_tracker_process(raw_bag):
    # in the node's own executor (EventsExecutor) the subscriptions are re-made best effort
    first = {}
    reader = BagReader(raw_bag)
    for topic, _, msg in reader.read_messages():
        first.setdefault(topic, msg)
    h = Harness()
    features = Counter(h, PolygonStamped, [topics.features('target')])
    status = tracker_status(h)
    best_effort = QoSProfile(depth=5, reliability=ReliabilityPolicy.BEST_EFFORT)
    pubs = {t: h.publisher(type(m), t, best_effort) for t, m in first.items()}
    procs = {'stereo_tracker': node_process('stereo_tracker', None, 'events')}
    before = {}

    def counted(key):  # the status's count over the 60 counted pairs
        return int(status.get(key, 0)) - int(before.get(key, 0))

    def pair(k, start):  # the k-th pair at 30 Hz from ``start``; return its stamp
        wait_for(h.executor, lambda: time.monotonic() >= start + k / 30.0, 1.0, '', procs)
        stamp = time.time_ns()
        for topic, msg in first.items():
            msg.header.stamp = ros.from_ns(stamp)
            pubs[topic].publish(msg)
        return stamp

    try:
        wait_for(h.executor, lambda: all(p.get_subscription_count() for p in pubs.values()),
                 30.0, 'the tracker did not match the best-effort publishers', procs)
        # pairs until the probe hears features: the whole path is up (in a loaded run the
        # probe heard none of the first 8 pairs' features, which the tracker published)
        start = time.monotonic()
        warm_up = 0
        while not features.stamps:
            if warm_up >= 900:
                raise AssertionError(f'no features heard for {warm_up} pairs: {status}')
            pair(warm_up, start)
            warm_up += 1
        # the status's counts before the counted pairs: one published after the last
        # warm-up pair was done with
        wait_for(h.executor, lambda: time.monotonic() - features.last > 0.5, 10.0, '', procs)
        status.clear()
        wait_for(h.executor, lambda: 'sync_pairs' in status, 10.0, 'no tracker status', procs)
        before = dict(status)
        start = time.monotonic()
        sent = [pair(k, start) for k in range(60)]  # 2 s at 30 Hz
        wait_for(h.executor, lambda: time.monotonic() - features.last > 1.0, 10.0,
                 'the features did not stop coming', procs)
        h.spin_until(lambda: counted('sync_pairs') >= len(sent), 5.0)  # 1 Hz
    finally:
        for proc in procs.values():
            stop(proc)
        h.close()
    # both images of every pair but one arrive (a subscription that kept reliable would hear
    # none of a best-effort publisher). With Fast DDS's 512 KiB shared-memory segment best
    # effort lost raw images: 42 of 60 pairs here, 29 in a CI run (the plain
    # subscriber: 68 and 82 of 90); the package's profile (config/fastdds_images.xml) has
    # room for them. A pair the tracker skipped (slower than 30 Hz) has no features.
    assert counted('sync_pairs') >= len(sent) - 1, (before, status)
    skipped = counted('pairs_skipped')
    assert len(features.stamps & set(sent)) >= len(sent) - 1 - skipped, (len(features.stamps),
                                                                         status)
