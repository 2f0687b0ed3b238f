"""
Console script ``bag_record``: record topics into a rosbag2 MCAP bag; Ctrl-C loses nothing.

``bag_record OUT_FOLDER TOPIC [TOPIC ...] [--ros-args ...]``. Each topic is subscribed as
serialized CDR (no decoding) once discovery tells its type; every message is written with
its receive time. On Ctrl-C (SIGINT) or SIGTERM the bag is flushed and closed, metadata.yaml
included, before the process exits.
"""

import argparse
import signal
import sys

import rclpy
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from vcs_ibvs.io.bag import BagWriter, message_class
from vcs_ibvs.nodes.common import split_ros_args


class BagRecorder(Node):
    """Subscribe the given topics raw and write every message to a bag."""

    def __init__(self, path, topics, **kwargs):
        super().__init__('bag_record', **kwargs)
        self.writer = BagWriter(path)
        self.wanted = [t if t.startswith('/') else '/' + t for t in topics]
        self.subs = {}
        self.recorded = 0
        # best effort subscribes to reliable and best-effort publishers alike
        self.qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.BEST_EFFORT)
        self.create_timer(0.1, self._discover)
        self._discover()

    def _discover(self):
        for topic, types in self.get_topic_names_and_types():
            if topic in self.wanted and topic not in self.subs and types:
                msg_type = types[0]
                self.writer.add_topic(topic, msg_type)
                self.subs[topic] = self.create_subscription(
                    message_class(msg_type), topic, lambda data, t=topic: self._write(t, data),
                    self.qos, raw=True)

    def _write(self, topic, data):
        if not self.writer.closed:
            self.writer.write(topic, data, self.get_clock().now().nanoseconds)
            self.recorded += 1

    def close(self):
        """Flush and close the bag (idempotent)."""
        self.writer.close()


def main(argv=None):
    """Record until Ctrl-C or SIGTERM, then close the bag; return the exit code."""
    argv, ros_args = split_ros_args(argv)
    parser = argparse.ArgumentParser(prog='bag_record', description=__doc__.splitlines()[1])
    parser.add_argument('bag', help='output bag folder (must not exist)')
    parser.add_argument('topics', nargs='+', help='topics to record')
    opts = parser.parse_args(argv)
    stop = []
    rclpy.init(args=['bag_record'] + ros_args,
               signal_handler_options=SignalHandlerOptions.NO)
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.append(True))
    node = None
    try:
        node = BagRecorder(opts.bag, opts.topics)
        while not stop and rclpy.ok():
            rclpy.spin_once(node, timeout_sec=0.05)
        return 0
    except (ValueError, FileExistsError) as exc:
        print(f'bag_record: {exc}', file=sys.stderr)
        return 1
    finally:
        if node is not None:
            node.close()
            print(f'bag_record: {node.recorded} messages written to {opts.bag}', file=sys.stderr)
            node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    sys.exit(main())
