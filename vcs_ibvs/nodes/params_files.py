"""
The ``--params-file`` files of a node's command line: a block for the node, no stray key.

rcl gives a node the blocks of a parameter file whose node key matches its fully qualified
name (``/ns/node``; a key without the leading ``/`` is the same key, ``ns: node:`` nests it,
``*`` stands for one name and ``**`` for any number) and ignores every other block without a
word: a misspelt key (``visual_servo_controler:``) left every parameter of the node at its
default. :func:`check` refuses a file that has no block for the node (every node of the
package starts through ``nodes.common.run``, which calls it before building the node) and
returns a warning for each key that names no node of the package, with the closest name.
The node's name is taken after the command line's remapping (``-r __node:=``, ``-r __ns:=``,
also as ``<node>:__node:=``), as rcl takes it.
"""

import difflib

from rclpy.logging import get_logger
from rclpy.node import Node
import yaml

# the nodes nodes.common.run starts (a test checks this against their classes)
PACKAGE_NODES = ('stereo_tracker', 'virtual_composite', 'visual_servo_controller', 'ur_driver',
                 'sim_arm', 'stereo_camera_sim')
# the ROS arguments that take a value (rcl's); the value is never an option itself
_WITH_VALUE = frozenset({'-p', '--param', '-r', '--remap', '--params-file', '-e', '--enclave',
                         '--log-level', '--log-config-file', '--log-file-name'})
_WILDCARDS = ('*', '**')


class ParamsFileRefused(ValueError):
    """A parameter file that has no block for the node; ``node``: the node's name."""

    def __init__(self, node, message):
        self.node = node  # nodes.common.refusal_line prints '<node>: <message>'
        super().__init__(message)


class _Named(BaseException):
    """The name a node class gives rclpy's Node: its constructor stops there."""


class _NameOnly(Node):
    def __init__(self, node_name, *args, **kwargs):  # Node's own __init__ is never run
        raise _Named(node_name)


def class_node_name(node_class):
    """Return the node name ``node_class`` gives rclpy's Node, without building the node."""
    stub_class = type(f'{node_class.__name__}Name', (node_class, _NameOnly), {})
    try:
        stub_class.__new__(stub_class).__init__()
    except _Named as named:
        return named.args[0]
    raise TypeError(f'{node_class.__name__} builds no rclpy Node')


class RosArguments:
    """The ``--params-file`` files and the ``-r`` remapping rules of a command line, in order."""

    def __init__(self, files, remaps):
        self.files, self.remaps = files, remaps


def parse(args):
    """Return the :class:`RosArguments` of a command line (from ``--ros-args`` to ``--``)."""
    files, remaps = [], []
    inside, i = False, 0
    while i < len(args):
        arg = args[i]
        if arg == '--ros-args':
            inside = True
        elif arg == '--':
            inside = False
        elif inside and arg in _WITH_VALUE and i + 1 < len(args):
            i += 1
            if arg == '--params-file':
                files.append(args[i])
            elif arg in ('-r', '--remap'):
                remaps.append(args[i])
        i += 1
    return RosArguments(files, remaps)


def node_name(name, remaps):
    """Return the fully qualified name of node ``name`` after the remapping rules ``remaps``."""
    new = {'__node': name, '__ns': '/'}
    for kind in new:  # the first rule for this node wins, as in rcl
        for rule in remaps:
            lhs, _, value = rule.partition(':=')
            target, _, lhs = lhs.rpartition(':')
            if lhs == kind and target in ('', name) and value:
                new[kind] = value
                break
    return '/' + '/'.join(_names(new['__ns']) + [new['__node']])


def _names(key):
    return [n for n in str(key).split('/') if n]


def node_keys(data):
    """Return the node keys of a parameter file's YAML data: ``/ns/node``, wildcards kept."""
    keys = []

    def walk(block, prefix):
        for key, value in block.items():
            if key == 'ros__parameters':
                keys.append('/' + '/'.join(prefix))
            elif isinstance(value, dict):
                walk(value, prefix + _names(key))
    if isinstance(data, dict):
        walk(data, [])
    return keys


def key_matches(key, fqn):
    """Return whether rcl gives the block of node key ``key`` to the node named ``fqn``."""
    def match(pattern, names):
        if not pattern:
            return not names
        if pattern[0] == '**':
            return any(match(pattern[1:], names[i:]) for i in range(len(names) + 1))
        return bool(names) and pattern[0] in ('*', names[0]) and match(pattern[1:], names[1:])
    return match(_names(key), _names(fqn))


def _did_you_mean(key, known):
    """Return `` (did you mean <name>?)`` if a known node name is close to the key's, or ''."""
    close = difflib.get_close_matches((_names(key) or [''])[-1], known, n=1, cutoff=0.6)
    return f' (did you mean {close[0]}?)' if close else ''


def check(name, ros_args):
    """
    Check the ``--params-file`` files of ``ros_args`` for node ``name``; return warnings.

    Raises ParamsFileRefused (one line) for a file none of whose node keys is this node's. A
    file that cannot be read or parsed is left to rcl, which refuses it itself. The warnings
    (one line each) name the keys that are neither this node nor a node of the package.
    """
    args = parse(ros_args)
    fqn = node_name(name, args.remaps)
    own = _names(fqn)[-1]
    known = sorted(set(PACKAGE_NODES) | {own})
    warnings = []
    for path in args.files:
        try:
            with open(path, encoding='utf-8') as f:
                keys = node_keys(yaml.safe_load(f))
        except (OSError, yaml.YAMLError):
            continue
        if not any(key_matches(k, fqn) for k in keys):
            listed = ', '.join(f"'{k.lstrip('/')}'{_did_you_mean(k, known)}"
                               for k in keys) or 'no node keys'
            raise ParamsFileRefused(own, f'params file {path} has no block for {fqn} '
                                    f'({"node keys: " if keys else ""}{listed}): every '
                                    'parameter would keep its default')
        for key in keys:
            last = (_names(key) or ['**'])[-1]
            if last not in _WILDCARDS and last not in known and not key_matches(key, fqn):
                warnings.append(f"params file {path}: node key '{key.lstrip('/')}' names no "
                                f'node of vcs_ibvs{_did_you_mean(key, known)}: no vcs_ibvs '
                                'node takes its parameters')
    return warnings


def check_node_class(node_class, ros_args):
    """
    :func:`check` for the node ``node_class`` builds, before it is built (``common.run``).

    Logs the warnings under the node's name; raises ParamsFileRefused.
    """
    if not parse(ros_args).files:
        return
    name = class_node_name(node_class)
    logger = get_logger('.'.join(_names(node_name(name, parse(ros_args).remaps))))
    for line in check(name, ros_args):
        logger.warning(line)
