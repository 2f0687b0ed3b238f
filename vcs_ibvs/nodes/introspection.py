"""A node class's parameters without running it: the table that ``--help`` prints."""

import math
import re
import sys
import textwrap

from rclpy.node import Node
from vcs_ibvs.nodes.executors import EXECUTORS


class _Declared(BaseException):
    """The first call into rclpy of a node class whose declarations are being recorded."""


class _Declarations(Node):
    """
    Where ``super().__init__`` of a node class lands in :func:`declarations`: no rclpy.

    ``declare`` records each parameter and returns its default; the first use of anything
    else of Node (a publisher, a timer, the logger) raises _Declared, which ends the node's
    constructor there: its parameters are declared first, and nothing after them runs.
    """

    def __init__(self, node_name, **kwargs):  # Node's own __init__ is never run
        object.__setattr__(self, 'recorded', (node_name, []))

    def __getattribute__(self, name):
        if name in _NODE_API:
            raise _Declared(name)
        return object.__getattribute__(self, name)

    def record(self, name, default, description, read_only, allowed, check):
        """Record one declaration; return its default (a list for an array)."""
        rule = _check_rule(check)
        if rule:
            allowed = rule if allowed in ('a string', 'a list of strings') else \
                f'{allowed}, {rule}'
        self.recorded[1].append((name, default, description, read_only, allowed))
        return list(default) if isinstance(default, (list, tuple)) else default


_NODE_API = frozenset(n for n in dir(Node) if not n.startswith('__'))


def _check_rule(check):
    """Return what a ``declare`` check allows, from its docstring ('``declare`` check: ...')."""
    line = ((getattr(check, '__doc__', None) or '').strip().splitlines() or [''])[0]
    match = re.match(r'``declare`` check[^:]*: (.*?)\.?$', line)
    return match.group(1) if match else ''


def declarations(node_class):
    """
    Return (node name, [(name, default, description, read_only, allowed)]) of a node class.

    Runs the class's constructor on a stand-in for rclpy's Node (see _Declarations), so
    that ``--help`` is made by the same ``declare`` calls as the node: no table to keep.
    """
    stub_class = type(f'{node_class.__name__}Declarations', (node_class, _Declarations), {})
    stub = stub_class.__new__(stub_class)
    try:
        stub.__init__()
    except _Declared:
        pass
    return object.__getattribute__(stub, 'recorded')


def _ros_value(value):
    """Return a value as written after ``-p NAME:=`` (YAML): true, 'raw', [1.0, 2.0], .nan."""
    if isinstance(value, (list, tuple)):
        return '[' + ', '.join(_ros_value(v) for v in value) + ']'
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, float) and math.isnan(value):
        return '.nan'
    return repr(value)


def parameter_help(node_class, prog=None):
    """Return a node's ``--help``: what it does, then each parameter, default and bounds."""
    name, params = declarations(node_class)
    prog = prog or name
    doc = (sys.modules[node_class.__module__].__doc__ or '').strip()
    lines = [f'usage: {prog} [-h] [--executor {{{",".join(EXECUTORS)}}}] [--ros-args [-p '
             'NAME:=VALUE ...] [--params-file FILE]]', '',
             doc.splitlines()[0].replace('``', '') if doc else name, '',
             'parameters, NAME:=DEFAULT (set at start-up with --ros-args -p NAME:=VALUE or',
             '--params-file FILE; read-only unless said):']
    for pname, default, description, read_only, allowed in params:
        lines.append(f'  {pname}:={_ros_value(default)}')
        text = f"{description}; {allowed}{'' if read_only else '; settable while running'}"
        lines += textwrap.wrap(text, 99, initial_indent=' ' * 6, subsequent_indent=' ' * 6)
    lines += ['', 'and, as every node, use_sim_time:=false (take the time from /clock)', '',
              'options:', '  --executor events|single',
              "      rclpy's executor: events (default; EventsExecutor, a third of the CPU "
              'per message;', '      single under use_sim_time) or single '
              '(SingleThreadedExecutor)']
    return '\n'.join(lines)
