"""What every node shares: its main loop (:func:`run`), rclpy's init and the executor."""

import contextlib
import gc
import os
import re
import sys
import tempfile

import rclpy
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.signals import SignalHandlerOptions
from vcs_ibvs import stopping
from vcs_ibvs.cli import ArgumentParser, EXIT_USAGE
from vcs_ibvs.io import dds_profile
from vcs_ibvs.nodes import params_files
from vcs_ibvs.nodes.executors import EXECUTORS, make_executor
from vcs_ibvs.nodes.introspection import parameter_help
from vcs_ibvs.nodes.parameters import warn_undeclared

EXIT_REFUSED = EXIT_USAGE  # exit code of a node that refused its settings (as argparse's)


def split_ros_args(argv):
    """Return (own arguments, ROS arguments from ``--ros-args`` on) of a command line."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if '--ros-args' in argv:
        i = argv.index('--ros-args')
        return argv[:i], argv[i:]
    return argv, []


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

    Fast DDS reads the package's profile (:func:`vcs_ibvs.io.dds_profile.use_shipped_profile`:
    room for raw images) unless the environment names another.

    A malformed ``-p``, a parameter file rcl cannot read or a bad ``--log-level`` is one
    line on stderr, ``<prog>: <rcl's message>``, without rcl's source locations.
    """
    os.environ.setdefault('AMENT_PREFIX_PATH', sys.prefix)
    try:
        dds_profile.use_shipped_profile()  # before the process's first participant
    except ValueError as exc:
        print(f'{prog}: {exc}', file=sys.stderr)
        sys.exit(EXIT_REFUSED)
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


@stopping.claimed()
def run(node_class, args=None, compose=None):
    """
    Init rclpy, spin one node of ``node_class`` until SIGINT/SIGTERM, then clean up.

    ``node_class`` may be a tuple of classes: one node of each, built in order, in one
    process and on one executor; ``compose(*nodes)`` then connects them (direct calls where
    separate processes would take a topic). ``--help`` prints each node's parameters.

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
    classes = node_class if isinstance(node_class, tuple) else (node_class,)
    if opts.help:
        print('\n\n'.join(parameter_help(c, parser.prog) for c in classes))
        return
    init(parser.prog, ros_args)
    nodes, refused = [], None
    try:
        try:
            for c in classes:
                params_files.check_node_class(c, ros_args)  # a file without its block
            for c in classes:
                nodes.append(c())
            if compose is not None:
                compose(*nodes)
        except (ValueError, ParameterException) as exc:  # only the constructor's: one raised
            refused = exc                                 # while spinning is a bug
        else:
            declared = {name for node in nodes for name in node._parameters}
            for node in nodes:  # a -p for all of them is declared by one
                warn_undeclared(node, also_declared=declared)
            executor = make_executor(opts.executor,
                                     sim_time=nodes[0].get_parameter('use_sim_time').value)
            gc.freeze()
            for node in nodes:
                executor.add_node(node)
            while not stopping.requested.is_set():
                executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        for node in nodes:  # in order: a node built first may call a later one (compose)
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
