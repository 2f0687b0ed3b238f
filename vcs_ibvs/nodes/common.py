"""What every node shares: its main loop, parameter declaration and diagnostics messages."""

import os
import signal
import sys

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import ParameterDescriptor
import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.signals import SignalHandlerOptions

LEVELS = {'ok': DiagnosticStatus.OK, 'warn': DiagnosticStatus.WARN,
          'error': DiagnosticStatus.ERROR, 'stale': DiagnosticStatus.STALE}


def declare(node, name, default, description, read_only=False):
    """Declare a parameter with a descriptor and return its value."""
    node.declare_parameter(name, default, ParameterDescriptor(description=description,
                                                              read_only=read_only))
    return node.get_parameter(name).value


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


def _interrupt(*_):
    raise KeyboardInterrupt


def run(node_class, args=None):
    """
    Init rclpy, spin one node of ``node_class`` until SIGINT/SIGTERM, then clean up.

    rclpy's own signal handlers are off: they would shut the context down before the node
    could send its last messages (a zero command, a stop to the robot) in ``destroy_node``.
    """
    os.environ.setdefault('AMENT_PREFIX_PATH', sys.prefix)
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, _interrupt)
    node = None
    try:
        node = node_class()
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
