"""Message types of a bag: their definitions (rosbag2's layout), type hashes and classes."""

import functools
import importlib
import json
import os
import re
import sys
import sysconfig


# rosbag2_cpp local_message_definition_source.cpp, Jazzy.
_PACKAGE_TYPENAME_RE = re.compile(r'^([a-zA-Z0-9_]+)/(?:msg/|srv/)?([a-zA-Z0-9_]+)$', re.ASCII)
_MSG_FIELD_TYPE_RE = re.compile(r'(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+', re.ASCII)
_IDL_FIELD_TYPE_RE = re.compile(r'(?:^|\n)#include\s+(?:"|<)([a-zA-Z0-9_/]+)\.idl(?:"|>)',
                                re.ASCII)
_PRIMITIVE_TYPES = frozenset((
    'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16', 'uint16', 'int32',
    'uint32', 'int64', 'uint64', 'string'))
_MAX_RECURSION_DEPTH = 50
_DELIMITER = '=' * 80 + '\n'
_FORMATS = (('MSG', '.msg', 'ros2msg'), ('IDL', '.idl', 'ros2idl'))


def normalize_type(msg_type):
    """Return ``pkg/msg/Type`` for ``pkg/msg/Type`` or ``pkg/Type``, else raise ValueError."""
    match = (re.fullmatch(r'([A-Za-z0-9_]+)/(?:msg/)?([A-Za-z0-9_]+)', msg_type, re.ASCII)
             if isinstance(msg_type, str) else None)
    if match is None:
        raise ValueError(f'message type {msg_type!r} is not of the form pkg/msg/Type')
    return f'{match[1]}/msg/{match[2]}'


def share_prefixes():
    """Return the install prefixes whose ``share/<pkg>/msg/`` is searched, in search order."""
    candidates = [p for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p]
    candidates += [sys.prefix, sysconfig.get_path('data')]
    prefixes, seen = [], set()
    for prefix in candidates:
        real = os.path.realpath(prefix)
        if real not in seen:
            seen.add(real)
            prefixes.append(prefix)
    return tuple(prefixes)


class _DefinitionNotFound(Exception):
    """A definition file of a (possibly nested) type is not installed."""


def _interface_file(package, name, extension, prefixes):
    for prefix in prefixes:
        path = os.path.join(prefix, 'share', package, 'msg', name + extension)
        if os.path.isfile(path):
            return path
    raise _DefinitionNotFound(f'{package}/msg/{name}{extension}')


@functools.lru_cache(maxsize=None)
def _load_spec(topic_type, fmt, extension, prefixes):
    """Return the verbatim text of one definition file and its dependencies, sorted."""
    match = _PACKAGE_TYPENAME_RE.match(topic_type)
    if match is None:
        raise _DefinitionNotFound(topic_type)
    package, name = match.groups()
    with open(_interface_file(package, name, extension, prefixes), 'rb') as f:
        text = f.read().decode('utf-8')
    if fmt == 'MSG':
        dependencies = set()
        for field in _MSG_FIELD_TYPE_RE.finditer(text):
            field_type = field[1]
            if field_type not in _PRIMITIVE_TYPES:
                dependencies.add(field_type if '/' in field_type else f'{package}/{field_type}')
    else:
        dependencies = {include[1] for include in _IDL_FIELD_TYPE_RE.finditer(text)}
    return text, tuple(sorted(dependencies))  # std::set order


def _delimiter(fmt, topic_type):
    return f'{_DELIMITER}{fmt}: {topic_type}\n'


def _full_text(root_type, fmt, extension, prefixes):
    seen = set()

    def append_recursive(topic_type, depth):
        if depth <= 0:
            raise ValueError(f'reached max recursion depth resolving definition of {root_type}')
        text, dependencies = _load_spec(topic_type, fmt, extension, prefixes)
        parts = [text]
        for dependency in dependencies:
            if dependency not in seen:
                seen.add(dependency)
                parts += ['\n', _delimiter(fmt, dependency),
                          append_recursive(dependency, depth - 1)]
        return ''.join(parts)

    text = append_recursive(root_type, _MAX_RECURSION_DEPTH)
    return text if fmt == 'MSG' else _delimiter(fmt, root_type) + text


@functools.lru_cache(maxsize=None)
def _message_definition(msg_type, prefixes):
    missing = []
    for fmt, extension, encoding in _FORMATS:
        try:
            return encoding, _full_text(msg_type, fmt, extension, prefixes)
        except _DefinitionNotFound as exc:
            missing.append(str(exc))
    where = ', '.join(os.path.join(p, 'share') for p in prefixes)
    raise ValueError(f'unknown message type {msg_type!r}: definition file {missing[0]} '
                     f'(or {missing[1]}) not found under {where}')


def message_definition(msg_type):
    """
    Return ``(encoding, text)`` of the MCAP schema that rosbag2 writes for ``msg_type``.

    The text is the type's ``.msg`` file verbatim, then each nested type it uses (depth
    first, each once, in sorted order), every one preceded by a line of 80 ``=`` and
    ``MSG: pkg/Type``; the encoding is ``ros2msg``. Without ``.msg`` files rosbag2's
    ``.idl`` fallback (``ros2idl``) is used. Raise ValueError naming the type when neither
    is installed.
    """
    return _message_definition(normalize_type(msg_type), share_prefixes())


def type_description_hash(msg_type):
    """Return the type's RIHS01 hash from its installed ``.json`` description, or ''."""
    msg_type = normalize_type(msg_type)
    package, _, name = msg_type.split('/')
    try:
        with open(_interface_file(package, name, '.json', share_prefixes()), 'rb') as f:
            entries = json.load(f).get('type_hashes', [])
        return next((str(e['hash_string']) for e in entries if e.get('type_name') == msg_type),
                    '')
    except (_DefinitionNotFound, OSError, ValueError, AttributeError, KeyError, TypeError):
        return ''


@functools.lru_cache(maxsize=None)
def message_class(msg_type):
    """Import the rclpy message class of ``msg_type`` (``pkg.msg.Type``); ValueError if none."""
    package, _, name = normalize_type(msg_type).split('/')
    try:
        module = importlib.import_module(f'{package}.msg')
    except ImportError as exc:
        raise ValueError(f'unknown message type {msg_type!r}: cannot import {package}.msg '
                         f'({exc})') from None
    cls = getattr(module, name, None)
    if not hasattr(cls, 'get_fields_and_field_types'):
        raise ValueError(f'unknown message type {msg_type!r}: {package}.msg has no message '
                         f'class {name}')
    return cls


def _type_of(msg):
    """Return ``pkg/msg/Type`` of an rclpy message object, or None for anything else."""
    cls = type(msg)
    parts = getattr(cls, '__module__', '').split('.')
    if len(parts) >= 2 and parts[1] == 'msg' and hasattr(cls, 'get_fields_and_field_types'):
        return f'{parts[0]}/msg/{cls.__name__}'
    return None
