"""The QoS decision of io.qos_match: a subscription's from the offers, a player's from a bag's."""

import pytest
from vcs_ibvs.io.bag import default_qos
from vcs_ibvs.io.qos_match import DEFAULT_REQUEST, offered, requested

pytestmark = pytest.mark.unit


def offer(reliability='reliable', durability='volatile', **more):
    return {'reliability': reliability, 'durability': durability, **more}


def test_no_publisher_gives_the_default():
    assert requested([]) == DEFAULT_REQUEST == {'reliability': 'reliable',
                                                'durability': 'volatile'}
    mine = {'reliability': 'best_effort', 'durability': 'volatile'}
    assert requested([], mine) == mine


@pytest.mark.parametrize('offers, want', [
    ([offer()], ('reliable', 'volatile')),
    ([offer(), offer()], ('reliable', 'volatile')),
    ([offer('best_effort')], ('best_effort', 'volatile')),
    ([offer(), offer('best_effort')], ('best_effort', 'volatile')),   # any best effort
    ([offer(durability='transient_local')], ('reliable', 'transient_local')),
    ([offer(durability='transient_local'), offer()], ('reliable', 'volatile')),
    ([offer('best_effort', 'transient_local')], ('best_effort', 'transient_local')),
])
def test_a_subscription_hears_every_publisher(offers, want):
    got = requested(offers)
    assert (got['reliability'], got['durability']) == want


def test_system_default_offers_count_as_reliable_volatile():
    assert requested([offer('system_default', 'system_default')]) == DEFAULT_REQUEST


def test_nothing_recorded_plays_reliable_volatile():
    assert offered([]) == {'reliability': 'reliable', 'durability': 'volatile',
                           'history': 'keep_last', 'depth': 10}
    assert offered([], depth=3)['depth'] == 3


def test_a_player_takes_the_recorded_offers():
    sensor = dict(default_qos(5), reliability='best_effort')
    assert offered([sensor]) == {'reliability': 'best_effort', 'durability': 'volatile',
                                 'history': 'keep_last', 'depth': 5}
    latched = dict(default_qos(1), durability='transient_local')
    assert offered([latched])['durability'] == 'transient_local'
    # mixed: reliable serves both kinds of subscriber; latched only if every one was
    mixed = offered([sensor, latched])
    assert (mixed['reliability'], mixed['durability'], mixed['depth']) == \
        ('reliable', 'volatile', 5)
    assert offered([dict(default_qos(0), history='keep_all')])['history'] == 'keep_all'
    assert offered([dict(default_qos(0))])['depth'] == 10   # depth 0: the player's own
