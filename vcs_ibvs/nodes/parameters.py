"""A node's parameters: declared with their bounds and checks, refused in one line."""

import array
import difflib
import math
import os
import re

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.exceptions import InvalidTopicNameException
from rclpy.parameter import Parameter
from rclpy.validate_full_topic_name import validate_full_topic_name
from vcs_ibvs.nodes.introspection import _Declarations

_INT64 = (-2 ** 63, 2 ** 63 - 1)
_KINDS = {bool: ('true or false', 'booleans'), int: ('an integer', 'integers'),
          float: ('a number', 'numbers'), str: ('a string', 'strings')}


class ParameterError(ValueError):
    """A refused parameter value; the message is one line: name, value and what is allowed."""

    def __init__(self, name, value, allowed):
        self.name, self.value, self.allowed = name, value, allowed
        self.node = None  # the refusing node's name, set by declare
        super().__init__(f'{name}:={_show(value)} refused: must be {allowed}')


def declare(node, name, default, description, read_only=False, *, low=None, high=None,
            above=None, choices=None, length=None, allow_nan=False, check=None):
    """
    Declare a parameter with a descriptor and return its value; ParameterError if refused.

    The type is the default's; an integer is taken for a double (``K_p:=2``). Numbers are
    finite (NaN too with ``allow_nan``) with ``low <= v <= high`` and ``v > above`` (each may
    be None); in an array every element is, and a bound may be a sequence, one per element.
    ``choices``: the allowed strings; ``length``: the array's length; ``check(value)`` raises
    ValueError('<what is allowed, a noun phrase>') for what bounds cannot say (a refusal
    reads ``<name>:=<value> refused: must be <what is allowed>``). The bounds go into the
    descriptor (FloatingPointRange/IntegerRange, inclusive, an open bound as the next double,
    and ``additional_constraints``): ``ros2 param describe`` shows them.
    """
    is_array = isinstance(default, (list, tuple))
    kind = type(default[0] if is_array else default)
    bounds = (low, high, above)
    if low is not None and above is not None:
        raise TypeError(f'{name}: give low or above, not both')
    if any(isinstance(b, (list, tuple)) for b in bounds) and length is None:
        raise TypeError(f'{name}: bounds per element need the length')
    allowed = _allowed(kind, is_array, length, bounds, choices, allow_nan)
    if isinstance(node, _Declarations):  # --help: record, and go on with the default
        return node.record(name, default, description, read_only, allowed, check)
    # dynamic typing so that any override reaches the checks below, which refuse it with
    # one line; rclpy would raise its own multi-line exceptions (and take no int for a double)
    node.declare_parameter(name, default, ParameterDescriptor(description=description,
                                                              dynamic_typing=True))
    raw = node.get_parameter(name).value
    try:
        value = [_coerce(v, kind) for v in raw] if is_array else _coerce(raw, kind)
        if is_array and length is not None and len(value) != length:
            raise TypeError
        for i, v in enumerate(value if is_array else [value]):
            _check_element(v, [_at(b, i) for b in bounds], choices, allow_nan)
    except (TypeError, ValueError):
        raise _refused(node, ParameterError(name, raw, allowed)) from None
    if check is not None:
        try:
            check(value)
        except ValueError as exc:
            raise _refused(node, ParameterError(name, value, str(exc))) from None
    ptype = Parameter.Type.from_parameter_value(list(default) if is_array else default)
    node.set_descriptor(name, _descriptor(description, read_only, ptype, kind, bounds, allowed,
                                          allow_nan),
                        Parameter(name, ptype, value).get_parameter_value())
    return value


def declare_opencv_threads(node):
    """
    Declare ``opencv_threads`` (default 1) and set ``cv2.setNumThreads`` from it.

    One thread leaves the cores to the other nodes: OpenCV's pool (a thread per core) cost
    the camera simulator's render 55 % more CPU on two busy cores, for no time saved.
    """
    import cv2  # here: the parameter module serves nodes without OpenCV too
    threads = declare(node, 'opencv_threads', 1, "OpenCV's worker threads (cv2.setNumThreads; "
                      '1 leaves the cores to the other nodes; 0 runs sequentially too; -1: '
                      "OpenCV's default, a thread per core)", True, low=-1, high=64)
    cv2.setNumThreads(threads)
    return threads


def existing_file(value):
    """``declare`` check: '' (the node's shipped file) or the path of an existing file."""
    if value and not os.path.isfile(value):
        raise ValueError("'' (the shipped file) or the path of an existing file")


def topic_prefix(value):
    """``declare`` check: a prefix of valid topic names, e.g. /stereo ('' for none)."""
    try:
        validate_full_topic_name(f"/{value.removeprefix('/')}/left" if value else '/left')
    except InvalidTopicNameException:
        raise ValueError("a topic prefix such as '/stereo' (letters, digits, _ and inner /)"
                         ) from None


def topic_name(value):
    """``declare`` check: a full topic name, such as /a/b."""
    try:
        validate_full_topic_name(value)
    except InvalidTopicNameException:
        raise ValueError("a full topic name such as '/a/b' (letters, digits, _ and inner /)"
                         ) from None


def topic_names(value):
    """``declare`` check: distinct names (at least one), each usable in a topic name."""
    if not value or len(set(value)) != len(value) or \
            not all(re.fullmatch(r'[A-Za-z][A-Za-z0-9_]*', v) for v in value):
        raise ValueError('distinct names, at least one, of letters, digits and _')


def frame_name(value):
    """``declare`` check: a tf frame id (letters, digits, _ and inner /)."""
    if not re.fullmatch(r'[A-Za-z0-9_]+(/[A-Za-z0-9_]+)*', value):
        raise ValueError('a frame id: letters, digits, _ and inner /')


def distinct(value):
    """``declare`` check: no value twice."""
    if len(set(value)) != len(value):
        raise ValueError('distinct values')


def _refused(node, error):
    error.node = node.get_name()
    return error


def _at(bound, i):
    return bound[i] if isinstance(bound, (list, tuple)) else bound


def _coerce(value, kind):
    if kind is float and type(value) is int:
        return float(value)
    if type(value) is not kind:  # bool is no int here, nor a number
        raise TypeError
    return value


def _check_element(v, bounds, choices, allow_nan):
    low, high, above = bounds
    if choices is not None and v not in choices:
        raise ValueError
    if isinstance(v, float) and (allow_nan and math.isnan(v)):
        return
    if isinstance(v, float) and not math.isfinite(v):
        raise ValueError
    if (low is not None and not v >= low) or (high is not None and not v <= high) or \
            (above is not None and not v > above):
        raise ValueError


def _num(v):
    return f'{v:g}' if isinstance(v, float) else str(v)


def _interval(low, high, above):
    """Return 'in [a, b]', 'in (a, b]', '>= a', '> a', '<= b' or ''."""
    if low is not None:
        opening, start = '[', _num(low)
    elif above is not None:
        opening, start = '(', _num(above)
    else:
        return f'<= {_num(high)}' if high is not None else ''
    if high is not None:
        return f'in {opening}{start}, {_num(high)}]'
    return ('>= ' if opening == '[' else '> ') + start


def _allowed(kind, is_array, length, bounds, choices, allow_nan):
    """Return what a value may be, e.g. 'a number in (0, 3.15]', '6 numbers, each > 0'."""
    one, many = _KINDS[kind]
    if any(isinstance(b, (list, tuple)) for b in bounds):  # one interval per element
        return f'{length} {many} in ' + ', '.join(
            _interval(*[_at(b, i) for b in bounds]).removeprefix('in ') for i in range(length))
    each = _interval(*bounds)
    if choices is not None:
        each = 'one of ' + ', '.join(repr(c) for c in choices)
    if is_array:
        text = f'{length} {many}' if length is not None else f'a list of {many}'
        return f'{text}, each {each}' if each else text
    if choices is not None:
        return each
    text = f'{one} {each}' if each else 'a finite number' if kind is float else one
    return f'NaN or {text}' if allow_nan else text


def _descriptor(description, read_only, ptype, kind, bounds, allowed, allow_nan):
    d = ParameterDescriptor(description=description, read_only=read_only, type=ptype.value,
                            additional_constraints=allowed)
    low, high, above = ([v for v in (b if isinstance(b, (list, tuple)) else [b])
                         if v is not None] for b in bounds)
    if kind not in (int, float) or allow_nan or not (low or high or above):
        return d  # rclpy would refuse NaN against a range
    if kind is float:
        lo = min(low + [math.nextafter(a, math.inf) for a in above], default=-math.inf)
        d.floating_point_range = [FloatingPointRange(from_value=float(lo), to_value=float(
            max(high, default=math.inf)), step=0.0)]
    else:
        lo = min(low + [a + 1 for a in above], default=_INT64[0])
        d.integer_range = [IntegerRange(from_value=lo, to_value=max(high, default=_INT64[1]),
                                        step=0)]
    return d


def _show(value):
    if isinstance(value, (list, tuple, array.array)):
        return '[' + ', '.join(_show(v) for v in value) + ']'
    return repr(value)


def warn_undeclared(node, also_declared=()):
    """
    Warn in one line of the parameters given to ``node`` that it never declared.

    rclpy ignores them silently: a misspelt name would leave the default in force. Each is
    named with the closest declared name, if one is close. ``also_declared``: names that
    other nodes of the process declared (a ``-p`` applies to every node of a process).
    """
    declared = list(node._parameters)
    unknown = sorted(set(getattr(node, '_parameter_overrides', {})) - set(declared)
                     - set(also_declared))
    if unknown:
        named = []
        for name in unknown:
            close = difflib.get_close_matches(name, declared, n=1, cutoff=0.6)
            named.append(f'{name} (did you mean {close[0]}?)' if close else name)
        node.get_logger().warning(f"unknown parameter{'s' if len(named) > 1 else ''} "
                                  f"{', '.join(named)}: ignored")
    return unknown
