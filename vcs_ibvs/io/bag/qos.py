"""QoS profiles as rosbag2 records them (offered_qos_profiles)."""

import yaml


# RMW_DURATION_INFINITE as rosbag2 writes it: what recorded offers carry for unset durations.
INFINITE_DURATION = {'sec': 9223372036, 'nsec': 854775807}
_QOS_POLICIES = {
    'history': ('system_default', 'keep_last', 'keep_all', 'unknown'),
    'reliability': ('system_default', 'reliable', 'best_effort', 'unknown', 'best_available'),
    'durability': ('system_default', 'transient_local', 'volatile', 'unknown', 'best_available'),
    'liveliness': ('system_default', 'automatic', 'manual_by_topic', 'unknown',
                   'best_available'),
}
_QOS_DURATIONS = ('deadline', 'lifespan', 'liveliness_lease_duration')
_QOS_KEYS = ('history', 'depth', 'reliability', 'durability', 'deadline', 'lifespan',
             'liveliness', 'liveliness_lease_duration', 'avoid_ros_namespace_conventions')


def default_qos(depth=10):
    """Return the QoS offer recorded by default: keep_last, reliable, volatile, no deadlines."""
    return {'history': 'keep_last', 'depth': depth, 'reliability': 'reliable',
            'durability': 'volatile', 'deadline': dict(INFINITE_DURATION),
            'lifespan': dict(INFINITE_DURATION), 'liveliness': 'automatic',
            'liveliness_lease_duration': dict(INFINITE_DURATION),
            'avoid_ros_namespace_conventions': False}


def _qos_duration(value, where):
    if isinstance(value, dict) and set(value) == {'sec', 'nsec'}:
        sec, nsec = value['sec'], value['nsec']
    else:
        nanoseconds = getattr(value, 'nanoseconds', value)  # rclpy Duration or int ns
        if isinstance(nanoseconds, bool) or not isinstance(nanoseconds, int):
            raise ValueError(f'{where} must be {{sec, nsec}}, a Duration or int nanoseconds, '
                             f'got {value!r}')
        sec, nsec = divmod(nanoseconds, 1_000_000_000)
    for part in (sec, nsec):
        if isinstance(part, bool) or not isinstance(part, int) or part < 0:
            raise ValueError(f'{where} must have non-negative integer sec and nsec, got {value!r}')
    return {'sec': sec, 'nsec': nsec}


def qos_profile(qos):
    """
    Return one offered QoS profile as rosbag2 v9 stores it (a mapping of string enums).

    ``qos`` is an rclpy ``QoSProfile`` or a mapping with some of the keys of
    :func:`default_qos` (the others keep their default).
    """
    if isinstance(qos, dict):
        unknown = sorted(set(qos) - set(_QOS_KEYS))
        if unknown:
            raise ValueError(f'unknown QoS keys {unknown}; expected some of {list(_QOS_KEYS)}')
        given = dict(qos)
    elif all(hasattr(qos, key) for key in _QOS_KEYS):  # rclpy.qos.QoSProfile
        given = {key: getattr(qos, key) for key in _QOS_KEYS}
        for key in _QOS_POLICIES:
            given[key] = given[key].name.lower()
    else:
        raise ValueError(f'QoS must be an rclpy QoSProfile or a mapping, got {qos!r}')
    profile = default_qos()
    profile.update(given)
    for key, allowed in _QOS_POLICIES.items():
        if profile[key] not in allowed:
            raise ValueError(f'QoS {key} must be one of {list(allowed)}, got {profile[key]!r}')
    depth = profile['depth']
    if isinstance(depth, bool) or not isinstance(depth, int) or depth < 0:
        raise ValueError(f'QoS depth must be a non-negative int, got {depth!r}')
    for key in _QOS_DURATIONS:
        profile[key] = _qos_duration(profile[key], f'QoS {key}')
    profile['avoid_ros_namespace_conventions'] = bool(profile['avoid_ros_namespace_conventions'])
    return profile


def channel_qos(channel):
    """Return the offered QoS profiles of an MCAP channel (its YAML metadata), [] if unreadable."""
    try:
        profiles = yaml.safe_load(channel.metadata.get('offered_qos_profiles', '') or '[]')
        return [qos_profile(q) for q in profiles or []]
    except (yaml.YAMLError, ValueError, TypeError, AttributeError):
        return []  # unreadable offers: let the player choose, as rosbag2 does for []
