"""
Which QoS matches a topic's other side, as rosbag2 decides it: no ROS, policies by name.

A profile here is a mapping with ``reliability`` and ``durability`` as rosbag2 writes them
(``reliable``/``best_effort``, ``transient_local``/``volatile``; others such as
``system_default`` count as the DDS default, reliable and volatile), and for an offer also
``history`` and ``depth``.
"""

RELIABLE, BEST_EFFORT = 'reliable', 'best_effort'
TRANSIENT_LOCAL, VOLATILE = 'transient_local', 'volatile'
#: before any publisher is found: the DDS default, which every reliable publisher (bag_play's
#: default, the camera simulator's) matches without a re-subscription
DEFAULT_REQUEST = {'reliability': RELIABLE, 'durability': VOLATILE}


def _reliable(profile):
    return profile.get('reliability') != BEST_EFFORT


def _latched(profile):
    return profile.get('durability') == TRANSIENT_LOCAL


def requested(offers, default=None):
    """
    Return {reliability, durability} of a subscription that hears every publisher of ``offers``.

    Reliable only if every offer is, transient local only if every offer is (a reliable or
    latched request does not match a best-effort or volatile offer); ``default``
    (DEFAULT_REQUEST) when there is no offer.
    """
    if not offers:
        return dict(default or DEFAULT_REQUEST)
    return {'reliability': RELIABLE if all(map(_reliable, offers)) else BEST_EFFORT,
            'durability': TRANSIENT_LOCAL if all(map(_latched, offers)) else VOLATILE}


def offered(recorded, depth=10):
    """
    Return {reliability, durability, history, depth} to publish a topic recorded with offers.

    Reliable unless every recorded offer was best effort (a reliable publisher also serves
    best-effort subscribers), transient local only if every one was; keep_all if one was, else
    keep_last with the largest recorded depth. No offer recorded: reliable, volatile,
    keep_last ``depth``.
    """
    if not recorded:
        return {'reliability': RELIABLE, 'durability': VOLATILE, 'history': 'keep_last',
                'depth': depth}
    keep_all = any(p.get('history') == 'keep_all' for p in recorded)
    depths = [int(p.get('depth') or 0) for p in recorded]
    return {'reliability': RELIABLE if any(map(_reliable, recorded)) else BEST_EFFORT,
            'durability': TRANSIENT_LOCAL if all(map(_latched, recorded)) else VOLATILE,
            'history': 'keep_all' if keep_all else 'keep_last',
            'depth': max(depths) if max(depths) > 0 else depth}
