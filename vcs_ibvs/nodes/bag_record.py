"""
Console script ``bag_record``: record topics into a rosbag2 MCAP bag; Ctrl-C loses nothing.

``bag_record OUT_FOLDER TOPIC [TOPIC ...] [--max-chunk-interval S] [--max-chunk-size BYTES]
[--ros-args ...]``. Each topic is subscribed as serialized CDR (no decoding) once discovery
tells its type; every message is written with its receive time. On Ctrl-C (SIGINT) or SIGTERM
the bag is flushed and closed, metadata.yaml included, before the process exits. A chunk goes
to the file every S seconds (default 0.5) or BYTES bytes, whichever comes first, so a crash
(``kill -9``) loses at most about S seconds: ``bag_reindex OUT_FOLDER`` repairs such a bag.
"""

import math
import sys
import threading

import rclpy
from rclpy.clock import Clock, ClockType
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from vcs_ibvs import stopping
from vcs_ibvs.cli import ArgumentParser, refuse
from vcs_ibvs.io import qos, recorded_rig
from vcs_ibvs.io.bag import BagWriter, DEFAULT_CHUNK_SIZE, message_class
from vcs_ibvs.nodes.common import init, split_ros_args

#: seconds of data a chunk holds at most before it goes to the file (what a crash can lose)
MAX_CHUNK_INTERVAL = 0.5


class BagRecorder(Node):
    """
    Subscribe the given topics raw and write every message to a bag.

    ``publish_times``: record each message's send time (its callbacks take the message
    info); rclpy 7.1's EventsExecutor calls no such callback (SystemError), so a recorder
    spun by it records the receive time as the publish time too. ``timed_topics`` are
    recorded with their send times whatever spins this node: by a companion node that a
    SingleThreadedExecutor spins in its own thread (the Python executor's cost only for those
    topics), until :meth:`close`.
    """

    def __init__(self, path, topics, chunk_interval=MAX_CHUNK_INTERVAL,
                 chunk_size=DEFAULT_CHUNK_SIZE, rig=None, publish_times=True, timed_topics=(),
                 **kwargs):
        super().__init__('bag_record', **kwargs)
        self.publish_times = publish_times
        self.lock = threading.Lock()  # the writer, for the companion's thread
        # the rig the images are taken with, so that a replay can be checked against it
        custom = recorded_rig.custom_data(rig) if rig else None
        self.writer = BagWriter(path, chunk_size=chunk_size, chunk_interval=chunk_interval,
                                custom_data=custom)
        timed = {_absolute(t) for t in timed_topics}
        self.wanted = [t for t in map(_absolute, topics) if t not in timed]
        self.subs = {}
        self.recorded = 0
        self.create_timer(0.1, lambda: self._discover(self, self.wanted, self.publish_times))
        # wall time, also on simulated time: the bound is on what a crash loses
        self.create_timer(min(0.1, chunk_interval / 2), self._flush_if_due,
                          clock=Clock(clock_type=ClockType.STEADY_TIME))
        self._discover(self, self.wanted, self.publish_times)
        self.companion = self.companion_spin = None
        if timed:
            self.companion = Node('bag_record_send_times', **kwargs)
            self._timed_discovery = self.companion.create_timer(
                0.1, lambda: self._discover_timed(timed))
            self.companion_spin = SingleThreadedExecutor(context=self.context)
            self.companion_spin.add_node(self.companion)
            threading.Thread(target=self.companion_spin.spin, name='bag_record_send_times',
                             daemon=True).start()

    def _discover(self, node, wanted, publish_times):
        for topic, types in node.get_topic_names_and_types():
            if topic in wanted and topic not in self.subs and types:
                msg_type = types[0]
                # as rosbag2: the publishers' offers recorded, the subscription adapted to
                # them (reliable from reliable publishers: best effort lost raw images)
                with self.lock:
                    self.writer.add_topic(topic, msg_type, qos.offers(node, topic))
                write = (lambda data, info, t=topic: self._write(t, data, info)) \
                    if publish_times else (lambda data, t=topic: self._write(t, data))
                self.subs[topic] = qos.adaptive(node, message_class(msg_type), topic, write, 100,
                                                raw=True)

    def _discover_timed(self, timed):
        """Subscribe the timed topics on the companion; its discovery stops once all are."""
        self._discover(self.companion, timed, True)
        if all(topic in self.subs for topic in timed):
            self._timed_discovery.cancel()  # the Python executor's wake-ups only for messages

    def _write(self, topic, data, info=None):
        # log time: the receive time on the node's clock (what a replay plays by); publish
        # time: the publisher's send time (DDS source timestamp), as rosbag2 records it
        with self.lock:
            if not self.writer.closed:
                self.writer.write(topic, data, self.get_clock().now().nanoseconds,
                                  info and info.get('source_timestamp') or None)
                self.recorded += 1

    def _flush_if_due(self):
        with self.lock:
            self.writer.flush_if_due()

    def close(self):
        """Stop the companion (if any), flush and close the bag (idempotent)."""
        if self.companion_spin is not None:
            self.companion_spin.shutdown()
            self.companion.destroy_node()
            self.companion_spin = None
        with self.lock:
            self.writer.close()


def _absolute(topic):
    return topic if topic.startswith('/') else '/' + topic


@stopping.claimed()
def main(argv=None):
    """Record until Ctrl-C or SIGTERM (one while it starts too), then close the bag."""
    argv, ros_args = split_ros_args(argv)
    parser = ArgumentParser(prog='bag_record', description=__doc__.splitlines()[1])
    parser.add_argument('bag', help='output bag folder (must not exist)')
    parser.add_argument('topics', nargs='+', help='topics to record')
    parser.add_argument('--max-chunk-interval', type=float,
                        default=MAX_CHUNK_INTERVAL, metavar='S',
                        help='write a chunk to the file at least every S seconds (what a '
                             'crash can lose)')
    parser.add_argument('--rig', metavar='FILE', help="the cameras' rig file, recorded in the "
                        "bag's metadata: virtual_composite then refuses a replay with another")
    parser.add_argument('--max-chunk-size', type=int, default=DEFAULT_CHUNK_SIZE,
                        metavar='BYTES', help='write a chunk once it holds BYTES bytes (as '
                                              'rosbag2)')
    opts = parser.parse_args(argv)
    for name, value in (('--max-chunk-interval', opts.max_chunk_interval),
                        ('--max-chunk-size', opts.max_chunk_size)):
        if not (value > 0 and math.isfinite(value)):
            parser.error(f'{name} must be positive, got {value}')
    init('bag_record', ros_args)
    node = failed = None
    closed = True
    try:
        node = BagRecorder(opts.bag, opts.topics, opts.max_chunk_interval, opts.max_chunk_size,
                           opts.rig)
        while not stopping.requested.is_set() and rclpy.ok():
            rclpy.spin_once(node, timeout_sec=0.05)
    except (ValueError, FileExistsError, FileNotFoundError) as exc:
        return refuse('bag_record', exc)
    except OSError as exc:
        if node is None:  # the bag could not be created
            return refuse('bag_record', exc)
        failed = exc  # writing failed (a full disk): what reached the file is kept
    finally:
        if node is not None:
            try:
                node.close()
            except OSError as exc:  # the last chunk and the summary did not fit either
                failed, closed = failed or exc, False
            if failed is None:
                print(f'bag_record: {node.recorded} messages written to {opts.bag}',
                      file=sys.stderr)
            node.destroy_node()
        rclpy.try_shutdown()
    if failed is not None:
        return refuse('bag_record', write_failure(opts.bag, failed, node.recorded, closed))
    return 0


def write_failure(bag, error, received, closed):
    """Return the one line of a recording that could not go on writing: what was kept."""
    kept = ('the bag was closed with what its file holds' if closed else
            'the chunks already in its file are kept (bag_info reads them); repair the bag '
            f'with: bag_reindex {bag}')
    return f'{bag}: {error.strerror or error} after {received} messages received; {kept}'


if __name__ == '__main__':
    sys.exit(main())
