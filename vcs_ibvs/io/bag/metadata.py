"""A bag's metadata.yaml: the constants, yaml-cpp's layout, the v9 mapping and its checks."""

import json
import re

from vcs_ibvs.io.bag.qos import _QOS_DURATIONS
import yaml

METADATA_FILE = 'metadata.yaml'
METADATA_VERSION = 9
STORAGE_IDENTIFIER = 'mcap'
SERIALIZATION_FORMAT = 'cdr'
PROFILE = 'ros2'
_NO_MESSAGE_TIME = 2 ** 63 - 1  # rosbag2's starting_time of a bag without messages
_LIBRARY = 'vcs_ibvs.io.bag (python mcap)'


_PLAIN_RE = re.compile(r'[A-Za-z_/][A-Za-z0-9_/.\-]*\Z')
_YAML_WORDS = frozenset(('true', 'false', 'yes', 'no', 'on', 'off', 'y', 'n', 'null', '~'))


def _yaml_scalar(value):
    if value is None:
        return '~'
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, int):
        return str(value)
    if isinstance(value, (list, dict)):  # only empty ones get here
        return '[]' if isinstance(value, list) else '{}'
    text = str(value)
    if _PLAIN_RE.match(text) and text.lower() not in _YAML_WORDS:
        return text
    return json.dumps(text)  # a valid YAML double-quoted scalar


def _yaml_lines(value, indent):
    pad = ' ' * indent
    lines = []
    if isinstance(value, dict):
        for key, item in value.items():
            if isinstance(item, (dict, list)) and item:
                lines.append(f'{pad}{_yaml_scalar(key)}:')
                lines += _yaml_lines(item, indent + 2)
            elif isinstance(item, list):  # yaml-cpp puts an empty block sequence below its key
                lines += [f'{pad}{_yaml_scalar(key)}:', f'{pad}  []']
            else:
                lines.append(f'{pad}{_yaml_scalar(key)}: {_yaml_scalar(item)}')
        return lines
    for item in value:
        if isinstance(item, (dict, list)) and item:
            nested = _yaml_lines(item, indent + 2)
            lines.append(f'{pad}- {nested[0][indent + 2:]}')
            lines += nested[1:]
        else:
            lines.append(f'{pad}- {_yaml_scalar(item)}')
    return lines


def dump_yaml(value):
    """Return ``value`` as block YAML laid out like yaml-cpp's emitter (rosbag2's output)."""
    if isinstance(value, (dict, list)) and value:
        return '\n'.join(_yaml_lines(value, 0))
    return _yaml_scalar(value)


def _bag_metadata(topics, files, custom_data, ros_distro):
    """
    Return the rosbag2 v9 metadata mapping of a bag.

    ``topics``: mappings with ``name``, ``type``, ``qos`` (list of profiles), ``hash``,
    ``count`` and optionally ``format``; ``files``: ``(file name, first log time or None,
    last log time, message count)`` per MCAP file.
    """
    def times(first, last):
        if first is None:
            return {'nanoseconds_since_epoch': _NO_MESSAGE_TIME}, {'nanoseconds': 0}
        return {'nanoseconds_since_epoch': first}, {'nanoseconds': last - first}

    firsts = [f[1] for f in files if f[1] is not None]
    lasts = [f[2] for f in files if f[1] is not None]
    start, duration = times(min(firsts) if firsts else None, max(lasts, default=0))
    entries = []
    for name, first, last, count in files:
        file_start, file_duration = times(first, last)
        entries.append({'path': name, 'starting_time': file_start, 'duration': file_duration,
                        'message_count': count})
    return {
        'version': METADATA_VERSION,
        'storage_identifier': STORAGE_IDENTIFIER,
        'duration': duration,
        'starting_time': start,
        'message_count': sum(f[3] for f in files),
        'topics_with_message_count': [
            {'topic_metadata': {'name': t['name'], 'type': t['type'],
                                'serialization_format': t.get('format', SERIALIZATION_FORMAT),
                                'offered_qos_profiles': [dict(q) for q in t['qos']],
                                'type_description_hash': t['hash']},
             'message_count': t['count']} for t in topics],
        'compression_format': '',
        'compression_mode': '',
        'relative_file_paths': [f[0] for f in files],
        'files': entries,
        'custom_data': dict(custom_data or {}) or None,
        'ros_distro': ros_distro,
    }


class _Check:
    """Typed look-ups in metadata that raise ValueError naming the file and the key."""

    def __init__(self, source):
        self.source = source

    def fail(self, where, problem):
        raise ValueError(f'{self.source}: invalid rosbag2 metadata: {where} {problem}')

    def get(self, mapping, key, where, kinds, kind_name):
        if not isinstance(mapping, dict):
            self.fail(where, f'must be a mapping, got {mapping!r}')
        path = f'{where}.{key}'
        if key not in mapping:
            self.fail(path, 'is missing')
        value = mapping[key]
        if isinstance(value, bool) and bool not in kinds or not isinstance(value, kinds):
            self.fail(path, f'must be {kind_name}, got {value!r}')
        return value

    def integer(self, mapping, key, where):
        value = self.get(mapping, key, where, (int,), 'a non-negative integer')
        if value < 0:
            self.fail(f'{where}.{key}', f'must be a non-negative integer, got {value}')
        return value

    def string(self, mapping, key, where):
        return self.get(mapping, key, where, (str,), 'a string')

    def nested_integer(self, mapping, key, inner, where):
        return self.integer(self.get(mapping, key, where, (dict,), 'a mapping'), inner,
                            f'{where}.{key}')


def _check_qos(check, profiles, where):
    if not isinstance(profiles, list):
        check.fail(where, f'must be a list of QoS profiles (metadata version 9), got '
                          f'{profiles!r}')
    for i, profile in enumerate(profiles):
        at = f'{where}[{i}]'
        history = check.get(profile, 'history', at, (str, int), 'a policy name')
        if history in ('keep_last', 1):
            check.integer(profile, 'depth', at)
        for key in ('reliability', 'durability', 'liveliness'):
            check.get(profile, key, at, (str, int), 'a policy name')
        for key in _QOS_DURATIONS:
            duration = check.get(profile, key, at, (dict,), 'a {sec, nsec} mapping')
            check.integer(duration, 'sec', f'{at}.{key}')
            check.integer(duration, 'nsec', f'{at}.{key}')
        check.get(profile, 'avoid_ros_namespace_conventions', at, (bool,), 'a boolean')


def validate_metadata(data, source='metadata.yaml'):
    """
    Check parsed metadata.yaml content the way Jazzy's rosbag2 decoder does.

    Every key that the file's version requires must be present with the right type, as
    ``ros2 bag info``/``play`` would otherwise fail. Return the
    ``rosbag2_bagfile_information`` mapping; raise ValueError naming ``source`` and the key.
    """
    check = _Check(source)
    if not isinstance(data, dict) or 'rosbag2_bagfile_information' not in data:
        check.fail('rosbag2_bagfile_information', 'is missing (not a rosbag2 metadata file)')
    root = 'rosbag2_bagfile_information'
    info = check.get(data, root, '', (dict,), 'a mapping')
    version = check.integer(info, 'version', root)
    if version < 1:
        check.fail(f'{root}.version', f'must be at least 1, got {version}')
    check.string(info, 'storage_identifier', root)
    check.nested_integer(info, 'duration', 'nanoseconds', root)
    check.nested_integer(info, 'starting_time', 'nanoseconds_since_epoch', root)
    check.integer(info, 'message_count', root)
    topics = check.get(info, 'topics_with_message_count', root, (list,), 'a list')
    for i, topic in enumerate(topics):
        at = f'{root}.topics_with_message_count[{i}]'
        meta = check.get(topic, 'topic_metadata', at, (dict,), 'a mapping')
        for key in ('name', 'type', 'serialization_format'):
            check.string(meta, key, f'{at}.topic_metadata')
        if version >= 9:
            _check_qos(check, check.get(meta, 'offered_qos_profiles', f'{at}.topic_metadata',
                                        (list,), 'a list of QoS profiles'),
                       f'{at}.topic_metadata.offered_qos_profiles')
        elif version >= 4:
            check.string(meta, 'offered_qos_profiles', f'{at}.topic_metadata')
        if version >= 7:
            check.string(meta, 'type_description_hash', f'{at}.topic_metadata')
        check.integer(topic, 'message_count', at)
    paths = check.get(info, 'relative_file_paths', root, (list,), 'a list')
    for i, path in enumerate(paths):
        if not isinstance(path, str) or not path:
            check.fail(f'{root}.relative_file_paths[{i}]', f'must be a file name, got {path!r}')
    if version >= 3:
        check.string(info, 'compression_format', root)
        check.string(info, 'compression_mode', root)
    if version >= 5:
        files = check.get(info, 'files', root, (list,), 'a list')
        for i, entry in enumerate(files):
            at = f'{root}.files[{i}]'
            check.string(entry, 'path', at)
            check.nested_integer(entry, 'starting_time', 'nanoseconds_since_epoch', at)
            check.nested_integer(entry, 'duration', 'nanoseconds', at)
            check.integer(entry, 'message_count', at)
    if version >= 6:
        custom = check.get(info, 'custom_data', root, (dict, type(None)), 'a mapping')
        for key, value in (custom or {}).items():
            if isinstance(value, (dict, list)) or value is None:
                check.fail(f'{root}.custom_data.{key}', f'must be a string, got {value!r}')
    if version >= 8:
        check.string(info, 'ros_distro', root)
    return info


def read_metadata(path):
    """Load and validate a metadata.yaml file; see :func:`validate_metadata`."""
    try:
        with open(path, 'rb') as f:
            text = f.read().decode('utf-8')
    except OSError as exc:
        raise ValueError(f'{path}: cannot read rosbag2 metadata: {exc.strerror}') from None
    except UnicodeDecodeError as exc:
        raise ValueError(f'{path}: rosbag2 metadata is not UTF-8 text: {exc}') from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ValueError(f'{path}: rosbag2 metadata is not valid YAML: {exc}') from None
    return validate_metadata(data, path)


def _seconds(nanoseconds):
    return f'{nanoseconds // 1_000_000_000}.{nanoseconds % 1_000_000_000:09d}'
