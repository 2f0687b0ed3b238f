"""Raw images at camera rate through the perception node processes: a raw bag, the simulator."""

import os

import pytest
from vcs_ibvs.generators.make_raw_bag import write_raw_bag
from vcs_ibvs.studies.raw_replay import camera_sim, replay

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
    # every image arrives (best effort lost a third of the pairs); the tracker tracks them
    # but on a loaded machine skips some to keep its latency (pair_queue)
    for side in ('left', 'right'):
        assert tracker[f'sync_dropped_{side}'] == '0', got
    assert got['features'] >= 0.8 * got['frames'], got
