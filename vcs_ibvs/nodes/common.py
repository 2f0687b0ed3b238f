"""What every node shares: its main loop, parameter declaration and diagnostics messages."""

import array
from collections import deque
from collections.abc import Mapping
import contextlib
import difflib
import gc
import math
import os
import re
import sys
import tempfile
import textwrap
import threading

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
import numpy as np
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
import rclpy
from rclpy.exceptions import InvalidTopicNameException, ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
try:  # rclpy >= 7.1 (Jazzy's wheels have it)
    from rclpy.experimental import EventsExecutor
except ImportError:  # pragma: no cover - an older rclpy
    EventsExecutor = None
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.signals import SignalHandlerOptions
from rclpy.validate_full_topic_name import validate_full_topic_name
from vcs_ibvs import stopping
from vcs_ibvs.cli import ArgumentParser, EXIT_USAGE
from vcs_ibvs.nodes import params_files

LEVELS = {'ok': DiagnosticStatus.OK, 'warn': DiagnosticStatus.WARN,
          'error': DiagnosticStatus.ERROR, 'stale': DiagnosticStatus.STALE}
EXIT_REFUSED = EXIT_USAGE  # exit code of a node that refused its settings (as argparse's)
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


def split_ros_args(argv):
    """Return (own arguments, ROS arguments from ``--ros-args`` on) of a command line."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if '--ros-args' in argv:
        i = argv.index('--ros-args')
        return argv[:i], argv[i:]
    return argv, []


def diagnostics(node, name, level, message, values):
    """Return a DiagnosticArray with one status of ``values`` ({key: value})."""
    status = DiagnosticStatus(level=LEVELS[level], name=name, message=message,
                              hardware_id=node.get_fully_qualified_name())
    status.values = [KeyValue(key=str(k), value=str(v)) for k, v in values.items()]
    msg = DiagnosticArray(status=[status])
    msg.header.stamp = node.get_clock().now().to_msg()
    return msg


class RecentCounts(Mapping):
    """
    Event counts per key: the mapping holds the totals, ``recent(t)`` the last ``window_s``.

    A status level taken from the recent counts returns to OK once a fault is gone, while
    the totals keep its history. Times are seconds of the caller's clock (a node's, so
    simulated time works); a clock that jumps back (bag loop) empties the window. Keys beyond
    ``max_keys`` are counted under ``other``, so texts that vary cannot grow the status.
    """

    def __init__(self, window_s, keys=(), max_keys=20):
        if not window_s > 0:
            raise ValueError(f'window_s must be > 0, got {window_s!r}')
        self.window_s = float(window_s)
        self.max_keys = int(max_keys)
        self._totals = dict.fromkeys(keys, 0)
        self._events = deque()  # (t, key), oldest first

    def __getitem__(self, key):
        return self._totals[key]

    def __iter__(self):
        return iter(self._totals)

    def __len__(self):
        return len(self._totals)

    def add(self, key, t):
        """Count one event of ``key`` at time ``t`` (s); return the key it was counted under."""
        if key not in self._totals and len(self._totals) >= self.max_keys:
            key = 'other'
        self._totals[key] = self._totals.get(key, 0) + 1
        self._prune(t)
        self._events.append((t, key))
        return key

    def recent(self, t):
        """Return {key: count} of the events in (t - window_s, t], every known key included."""
        self._prune(t)
        out = dict.fromkeys(self._totals, 0)
        for _, key in self._events:
            out[key] += 1
        return out

    def _prune(self, t):
        if self._events and t < self._events[-1][0]:
            self._events.clear()  # the clock went back: these events are of another timeline
        while self._events and self._events[0][0] <= t - self.window_s:
            self._events.popleft()


class Latencies:
    """
    The last ``size`` durations of one kind (s), reported in ms as ``<key>_median``/``_p99``.

    A node measures what its status tells a user about time: a stamp to a publish, a tick.
    Before the first one the figures read ``nan`` (nothing measured yet, not zero). One
    thread may add while another reads (the tracker's worker and its status timer): reading
    a deque that grows meanwhile raised ``deque mutated during iteration``.
    """

    def __init__(self, size=2000):
        self._s = deque(maxlen=int(size))
        self._lock = threading.Lock()

    def __len__(self):
        return len(self._s)

    def add(self, seconds):
        """Record one duration in seconds."""
        with self._lock:
            self._s.append(float(seconds))

    def values(self, key, digits=1, upper='p99'):
        """
        Return {``key``_median: ..., ``key``_p99: ...} in ms as text of ``digits`` decimals.

        ``upper='max'``: ``key``_max, the largest, instead of the 99th percentile.
        """
        with self._lock:
            ms = [v * 1e3 for v in self._s] or [math.nan]
        top = float(np.max(ms)) if upper == 'max' else float(np.percentile(ms, 99))
        return {f'{key}_median': f'{float(np.median(ms)):.{digits}f}',
                f'{key}_{upper}': f'{top:.{digits}f}'}

    def median(self):
        """Return the median in seconds (NaN before the first)."""
        with self._lock:
            return float(np.median(self._s)) if self._s else math.nan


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


def warn_undeclared(node):
    """
    Warn in one line of the parameters given to ``node`` that it never declared.

    rclpy ignores them silently: a misspelt name would leave the default in force. Each is
    named with the closest declared name, if one is close.
    """
    declared = list(node._parameters)
    unknown = sorted(set(getattr(node, '_parameter_overrides', {})) - set(declared))
    if unknown:
        named = []
        for name in unknown:
            close = difflib.get_close_matches(name, declared, n=1, cutoff=0.6)
            named.append(f'{name} (did you mean {close[0]}?)' if close else name)
        node.get_logger().warning(f"unknown parameter{'s' if len(named) > 1 else ''} "
                                  f"{', '.join(named)}: ignored")
    return unknown


def _program():
    return os.path.basename(sys.argv[0] if sys.argv else '').removesuffix('.py') or 'node'


@contextlib.contextmanager
def _stderr_to(file):
    """Redirect file descriptor 2 (C code's stderr too) to ``file`` inside the block."""
    sys.stderr.flush()
    saved = os.dup(2)
    try:
        os.dup2(file.fileno(), 2)
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)


def _rcl_message(exc):
    """Return an RCLError's message without rcl's source locations (one line)."""
    text = re.sub(r',? at /\S+:\d+', '', ' '.join(str(exc).split()))
    return text.removeprefix('failed to initialize rcl: ')


def init(prog, ros_args, context=None):
    """
    Init rclpy (its signal handlers off) with ``--ros-args ...``; exit 2 if rcl refuses them.

    A malformed ``-p``, a parameter file rcl cannot read or a bad ``--log-level`` is one
    line on stderr, ``<prog>: <rcl's message>``, without rcl's source locations.
    """
    os.environ.setdefault('AMENT_PREFIX_PATH', sys.prefix)
    with tempfile.TemporaryFile() as rcl_log:
        try:  # rcl logs its own line ('Failed to parse global arguments') before raising
            with _stderr_to(rcl_log):
                rclpy.init(args=[prog] + list(ros_args), context=context,
                           signal_handler_options=SignalHandlerOptions.NO)
        except _rclpy.RCLError as exc:
            print(f'{prog}: {_rcl_message(exc)}', file=sys.stderr)
            sys.exit(EXIT_REFUSED)
        rcl_log.seek(0)
        sys.stderr.write(rcl_log.read().decode(errors='replace'))  # whatever else it said


EXECUTORS = ('events', 'single')


def make_executor(kind='events', context=None, sim_time=False):
    """
    Return the executor a node spins in: ``events`` (rclpy's EventsExecutor) or ``single``.

    The EventsExecutor dispatches in C++: 160-210 us of CPU per JointState message against
    470-490 us for the SingleThreadedExecutor (``python -m vcs_ibvs.studies.executor_cost``),
    which in the UR demo's seven processes on two cores is the difference between a saturated and a
    loaded machine. ``single`` is used instead when the node runs on ``/clock``
    (``sim_time``): rclpy 7.1's EventsExecutor fired a 100 ms timer every 2 ms of simulated
    time there (test_executors), and when rclpy has no EventsExecutor (before 7.1).
    """
    if kind not in EXECUTORS:
        raise ValueError(f'executor must be one of {EXECUTORS}, not {kind!r}')
    if kind == 'events' and EventsExecutor is not None and not sim_time:
        return EventsExecutor(context=context)
    return SingleThreadedExecutor(context=context)


@stopping.claimed()
def run(node_class, args=None):
    """
    Init rclpy, spin one node of ``node_class`` until SIGINT/SIGTERM, then clean up.

    ``args``: the command line without the program (default: ``sys.argv[1:]``); before
    ``--ros-args`` only ``-h``/``--help`` is taken, which prints the node's parameters
    (:func:`parameter_help`) and returns without rclpy, and ``--executor events|single``
    (:func:`make_executor`). Once the node is built, the objects of the start-up are moved
    out of the garbage collector's reach (``gc.freeze``): a full collection over them cost
    8-10 ms, a stall of the node at a random moment.
    rclpy's own signal handlers are off: they would shut the context down before the node
    could send its last messages (a zero command, a stop to the robot) in ``destroy_node``.
    The signals only set a flag (:func:`vcs_ibvs.stopping.claimed`) that the spin loop checks
    every 0.1 s: an exception raised from a signal handler inside rclpy's C++ (a message being
    taken) ended a node with ``RuntimeError: Unable to convert call argument`` instead of a
    clean stop. A signal since the program's first instruction counts (one during the imports
    was lost): the node is still built, then destroyed at once, the path of a later one.
    A setting refused (by the constructor: ParameterError or any ValueError; by rclpy: a
    malformed ``-p``, a parameter file it cannot read, a value of the wrong type for one of
    its own parameters) is one line on stderr, ``<node>: <message>``, and exit code 2: no
    traceback. Parameters given but never declared are warned of (:func:`warn_undeclared`).
    """
    own, ros_args = split_ros_args(args)
    parser = ArgumentParser(prog=_program(), add_help=False, usage='%(prog)s [-h] [--executor '
                            f'{{{",".join(EXECUTORS)}}}] [--ros-args '
                            '...]')
    parser.add_argument('-h', '--help', action='store_true')
    parser.add_argument('--executor', choices=EXECUTORS, default='events')
    opts = parser.parse_args(own)
    if opts.help:
        print(parameter_help(node_class, parser.prog))
        return
    init(parser.prog, ros_args)
    node = refused = None
    try:
        try:
            params_files.check_node_class(node_class, ros_args)  # a file without its block
            node = node_class()
        except (ValueError, ParameterException) as exc:  # only the constructor's: one raised
            refused = exc                                 # while spinning is a bug
        else:
            warn_undeclared(node)
            executor = make_executor(opts.executor,
                                     sim_time=node.get_parameter('use_sim_time').value)
            gc.freeze()
            executor.add_node(node)
            while not stopping.requested.is_set():
                executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    if refused is not None:
        print(refusal_line(refused), file=sys.stderr)
        sys.exit(EXIT_REFUSED)


def refusal_line(exc, who=None):
    """
    Return ``<who>: <message of exc>`` on one line, for a refused setting.

    ``who``: the refusing node of a ParameterError from ``declare``, else ``who``, else the
    program's name.
    """
    who = getattr(exc, 'node', None) or who or _program()
    return f"{who}: {' '.join(str(exc).split()) or type(exc).__name__}"
