"""Latency from a stamp that stays meaningful on a replay (issue 22, item 3)."""

import math

import pytest
from vcs_ibvs.nodes.stamp_latency import REPLAY_OFFSET_S, StampLatencies

pytestmark = pytest.mark.unit


def test_live_stamps_give_their_age():
    lat = StampLatencies()
    assert lat.clock == '' and math.isnan(float(lat.values('x_ms')['x_ms_median']))
    for k in range(10):
        lat.add_stamp(100.0 + k * 0.033 + 0.020, 100.0 + k * 0.033)  # 20 ms late each
    figures = lat.values('x_ms')
    assert lat.clock == 'live' and figures['x_ms_clock'] == 'live'
    assert float(figures['x_ms_median']) == pytest.approx(20.0, abs=0.1)


def test_a_replayed_bags_stamps_give_the_nodes_delay_not_the_bags_age():
    """Before: a bag recorded 3 years ago read 98 039 361 113 ms."""
    lat = StampLatencies()
    recorded = 1.6e9  # the recording's clock
    now = recorded + 9.8e7
    for k in range(30):
        lat.add_stamp(now + k * 0.033 + (0.010 if k % 2 else 0.030), recorded + k * 0.033)
    figures = lat.values('x_ms')
    assert figures['x_ms_clock'] == 'replay'
    assert 0.0 <= float(figures['x_ms_p99']) <= 20.0 + 0.1  # from the first message's offset
    lat.add_stamp(now + 3600.0, recorded + 1.0)  # another bag: a new offset, not an hour
    assert float(lat.values('x_ms')['x_ms_p99']) <= 20.0 + 0.1
    assert REPLAY_OFFSET_S == 5.0
