"""
Console script ``bag_play``: replay a rosbag2 MCAP bag with its recorded timing.

``bag_play BAG [--rate R] [--loop] [--start-offset S] [--remap FROM:=TO ...] [--topics T ...]
[--wait-for T ... | --no-wait] [--wait-timeout S] [--catch-up] [--ros-args ...]``. Messages are
published as recorded (serialized CDR, no decoding), each at its log time divided by the rate,
relative to the first one played, with the QoS the bag recorded for the topic (MCAP channel
metadata ``offered_qos_profiles``: ``vcs_ibvs.io.qos_match.offered``; reliable, volatile,
keep_last 10 where none is recorded) and ROS 2's QoS overrides
(``-p qos_overrides./topic.publisher.reliability:=best_effort``). ``--loop`` starts over
(stamps then go backwards, which the tracker's pairing treats as a restart). A topic whose
message type is not installed is skipped with a warning, as rosbag2 does; a bag that was not
closed plays what is intact, with a warning of what was recovered.

Every frame reaches the nodes: before the first message it waits until each of its camera
topics (Image, CompressedImage, CameraInfo; ``--wait-for`` names others) has a matching
subscription, then SETTLE_S more, and after the first frame's messages until every reliable
subscriber has acknowledged them (up to ACK_TIMEOUT_S): a subscriber discovered late would
lose the frames before it; after ``--wait-timeout`` seconds without one it plays
nothing and exits 1, naming the topics nobody subscribes to (``--no-wait`` plays at once). A
player that falls behind (a loaded machine) plays the rest later instead of in a burst
(``--catch-up``: at once, as rosbag2), and it exits LINGER_S after the last message.
"""

import math
import sys
import time

import rclpy
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import String
from vcs_ibvs import stopping
from vcs_ibvs.cli import ArgumentParser, refuse, usage_error, UsageError
from vcs_ibvs.io import qos, recorded_rig
from vcs_ibvs.io.bag import BagReader, message_class
from vcs_ibvs.io.qos_match import offered
from vcs_ibvs.nodes.common import init, split_ros_args


#: message types whose topics are waited for by default: what perception nodes consume
CAMERA_TYPES = ('sensor_msgs/msg/Image', 'sensor_msgs/msg/CompressedImage',
                'sensor_msgs/msg/CameraInfo')
#: seconds the default waits for subscribers
WAIT_TIMEOUT = 30.0
#: seconds played later once every subscriber is matched: a publisher sees a subscription
#: before that subscriber has matched the publisher, and best-effort messages sent in between
#: are lost (30-80 ms measured with Fast DDS on this machine)
SETTLE_S = 0.5
#: seconds the first frame may wait for its reliable subscribers' acknowledgments: a
#: subscriber that matches after the settling (its side of discovery late) gets again only
#: what the publisher still keeps (depth 10). A full test run lost 21 of 90 raw pairs at
#: --rate 2 as if so; acknowledged, the first frame says the subscriber hears from then on
ACK_TIMEOUT_S = 5.0
#: a message this late (s) moves the rest of the bag later instead (unless --catch-up)
MAX_LATE_S = 0.02
#: seconds the publishers stay after the last message: a subscriber that has not read the
#: last messages yet when their publisher's process ends loses them (seen with a loaded
#: tracker: the last pair of a bag missing)
LINGER_S = 1.0


def timing_problem(rate, start_offset):
    """Return what is wrong with a rate and a start offset (s), or '' when both are valid."""
    if not (rate > 0 and math.isfinite(rate)):
        return f'--rate must be a positive number, got {rate:g}'
    if not (start_offset >= 0 and math.isfinite(start_offset)):
        return f'--start-offset must be a non-negative number of seconds, got {start_offset:g}'
    return ''


class BagPlayer(Node):
    """Publish a bag's messages at their recorded pace from a timer."""

    def __init__(self, path, rate=1.0, loop=False, start_offset=0.0, remap=None, topics=None,
                 wait_for=None, wait_timeout=WAIT_TIMEOUT, catch_up=False, **kwargs):
        problem = timing_problem(rate, start_offset)
        if problem:
            raise ValueError(problem)
        super().__init__('bag_play', **kwargs)
        self.reader = BagReader(path)
        for warning in self.reader.warnings:
            self.get_logger().warning(warning)
        duration = self.reader.duration_ns
        if round(start_offset * 1e9) > duration:
            raise UsageError(f'{path}: start offset {start_offset:g} s is beyond the end of '
                             f'the bag (duration {duration / 1e9:.3f} s)')
        self.rate, self.loop = float(rate), bool(loop)
        self.start_ns = self.reader.start_ns + round(start_offset * 1e9)
        self.topics = topics
        remap = remap or {}
        self.pubs, self.skipped = {}, {}
        recorded = self.reader.offered_qos()
        for topic, msg_type in self.reader.topics().items():
            if topics and topic not in topics:
                continue
            try:
                msg_class = message_class(msg_type)
            except ValueError as exc:  # rosbag2 too plays the rest of the bag
                self.skipped[topic] = msg_type
                self.get_logger().warning(f'skipping topic {topic}: {exc}')
                continue
            self.pubs[topic] = qos.publisher(self, msg_class, remap.get(topic, topic),
                                             qos.from_names(offered(recorded.get(topic))))
        if not self.pubs:
            if self.skipped:
                raise ValueError(f'{path}: no topic to play: the message types of '
                                 + ', '.join(f'{t} ({m})' for t, m in self.skipped.items())
                                 + ' are not installed')
            if not self.reader.topics():
                raise ValueError(f'{path}: the bag holds no topic')
            raise UsageError(f'--topics {" ".join(topics)}: none is in {path} '
                             f'({", ".join(self.reader.topics())})')
        rig = recorded_rig.from_custom_data((self.reader.metadata or {}).get('custom_data'))
        if rig is not None:  # latched: a composite node started later hears it too
            self.rig_pub = qos.publisher(self, String, recorded_rig.TOPIC, QoSProfile(
                depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL,
                reliability=ReliabilityPolicy.RELIABLE))
            self.rig_pub.publish(String(data=rig[1]))
            self.get_logger().info(f'recorded with rig {rig[0]!r}: on {recorded_rig.TOPIC}')
        self.played = 0
        self.done = False
        self.catch_up = bool(catch_up)
        self.shifted_s = 0.0  # how much later than recorded the bag played, in all
        self.error = ''  # why nothing was played (no subscriber in time), else ''
        self.waiting = self._wait_topics(wait_for)
        self.wait_timeout = float(wait_timeout)
        self._wait0 = time.monotonic()
        self._ready_at = None  # when every subscriber was matched
        self._acked = not self.waiting  # the first frame acknowledged (or nothing waited for)
        self._found = {}
        if self.waiting:
            self.get_logger().info(
                f'waiting up to {self.wait_timeout:g} s for a subscriber on each of '
                f'{", ".join(self._shown(t) for t in self.waiting)} (--no-wait plays at once)')
        else:
            if wait_for is None:
                self.get_logger().info('no camera topic to wait for: playing at once '
                                       '(--wait-for TOPIC waits for a subscriber of others)')
            self._restart()
        self.timer = self.create_timer(0.002, self._tick)

    def _shown(self, topic):
        """Return the name a recorded topic is published under, with its recorded one."""
        name = self.pubs[topic].topic_name
        return name if name == topic else f'{name} (recorded as {topic})'

    def _wait_topics(self, wait_for):
        """Return the played topics to wait for: ``wait_for``, or by default the camera ones."""
        if wait_for is None:
            return [t for t in self.pubs if self.reader.topics()[t] in CAMERA_TYPES]
        recorded = {pub.topic_name: t for t, pub in self.pubs.items()}  # remapped names too
        recorded.update((t, t) for t in self.pubs)
        unknown = [t for t in wait_for if t not in recorded]
        if unknown:
            raise UsageError(f'--wait-for {" ".join(unknown)}: not a topic this bag plays '
                             f'({", ".join(self.pubs)})')
        return list(dict.fromkeys(recorded[t] for t in wait_for))

    def _wait(self):
        """Return whether playing may start: every waited topic matched, then settled."""
        now = time.monotonic()
        counts = {t: self.pubs[t].get_subscription_count() for t in self.waiting}
        for topic, count in counts.items():
            if count and count != self._found.get(topic):
                self.get_logger().info(f'{self._shown(topic)}: {count} subscriber'
                                       f'{"s" if count > 1 else ""} after '
                                       f'{now - self._wait0:.1f} s')
        self._found = counts
        missing = [t for t, n in counts.items() if not n]
        if not missing:
            if self._ready_at is None:
                self._ready_at = now
            if now - self._ready_at < SETTLE_S:
                return False
            self.get_logger().info(f'every topic waited for has a subscriber after '
                                   f'{now - self._wait0:.1f} s: playing')
            self.waiting = []
            self._restart()
            return True
        self._ready_at = None
        if now - self._wait0 >= self.wait_timeout:
            found = [f'{self._shown(t)} {n}' for t, n in counts.items() if n]
            self.error = (f'no subscriber after {self.wait_timeout:g} s on '
                          f'{", ".join(self._shown(t) for t in missing)}'
                          + (f' (found: {", ".join(found)})' if found else '')
                          + '; nothing played: start the nodes that subscribe them first, '
                          'raise --wait-timeout, or play at once with --no-wait')
            self.done = True
            self.timer.cancel()
        return False

    def _wait_for_acks(self):
        """Wait for the first frame's acknowledgments; play the rest that much later."""
        self._acked = True
        start = time.monotonic()
        late = [self._shown(t) for t, p in self.pubs.items()
                if not p.wait_for_all_acked(Duration(seconds=max(
                    0.0, ACK_TIMEOUT_S - (time.monotonic() - start))))]
        waited = time.monotonic() - start
        self._wall0 += waited
        if late:
            self.get_logger().warning(
                f'the first frame was not acknowledged within {ACK_TIMEOUT_S:g} s on '
                f'{", ".join(late)}: playing on (a subscriber there may miss frames)')
        elif waited > 0.05:
            self.get_logger().info(f'the first frame acknowledged after {waited:.2f} s')

    def _restart(self):
        self._messages = (m for m in self.reader.messages(list(self.pubs))
                          if m[2] >= self.start_ns)
        self._next = next(self._messages, None)
        self._wall0 = time.monotonic()
        self._last_ns = None

    def _tick(self):
        if self.waiting and not self._wait():
            return
        now = time.monotonic() - self._wall0
        while self._next is not None:
            topic, _, log_ns, data = self._next
            due = (log_ns - self.start_ns) / 1e9 / self.rate
            if due > now:
                if not self._acked and self.played:
                    self._wait_for_acks()
                return
            if now - due > MAX_LATE_S and log_ns != self._last_ns and not self.catch_up:
                # behind (a loaded machine): the rest of the bag moves later rather than
                # coming in a burst, which a tracker that takes the newest pair would skip
                self._wall0 += now - due
                self.shifted_s += now - due
                now = due
            self.pubs[topic].publish(bytes(data))
            self._last_ns = log_ns
            self.played += 1
            self._next = next(self._messages, None)
        if self.loop:
            self._restart()
        else:
            self.done = True
            self.timer.cancel()


def parse(argv):
    """Return (options, ROS arguments) of a command line."""
    argv, ros_args = split_ros_args(argv)
    parser = ArgumentParser(prog='bag_play', description=__doc__.splitlines()[1])
    parser.add_argument('bag', help='bag folder (with metadata.yaml) or .mcap file')
    parser.add_argument('--rate', type=float, default=1.0, help='playback speed factor')
    parser.add_argument('--loop', action='store_true', help='start over at the end')
    parser.add_argument('--start-offset', type=float, default=0.0,
                        help='skip the first S seconds of the bag')
    parser.add_argument('--remap', nargs='*', default=[], metavar='FROM:=TO',
                        help='publish a recorded topic under another name')
    parser.add_argument('--topics', nargs='*', default=None, help='play only these topics')
    wait = parser.add_mutually_exclusive_group()
    wait.add_argument('--wait-for', nargs='+', metavar='TOPIC',
                      help='recorded topics that need a subscriber before playing (default: '
                           'the Image, CompressedImage and CameraInfo topics)')
    wait.add_argument('--no-wait', action='store_true',
                      help='play at once, without waiting for subscribers')
    parser.add_argument('--catch-up', action='store_true',
                        help='when behind, publish the late messages at once, as rosbag2 does '
                             '(default: the rest of the bag plays later, without a burst)')
    parser.add_argument('--wait-timeout', type=float, default=WAIT_TIMEOUT, metavar='S',
                        help='give up (exit 1, nothing played) when a topic waited for has '
                             'no subscriber after S seconds (inf: wait as long as it '
                             'takes)')
    opts = parser.parse_args(argv)
    problem = timing_problem(opts.rate, opts.start_offset)
    if not problem and not opts.wait_timeout > 0:
        problem = f'--wait-timeout must be a positive number of seconds (inf: no limit), ' \
                  f'got {opts.wait_timeout:g}'
    opts.wait_for = [] if opts.no_wait else opts.wait_for
    if problem:
        parser.error(problem)
    remap = {}
    for item in opts.remap:
        if ':=' not in item:
            parser.error(f'--remap takes FROM:=TO, got {item!r}')
        src, dst = item.split(':=', 1)
        remap[src] = dst
    opts.remap = remap
    return opts, ros_args


@stopping.claimed()
def main(argv=None):
    """Play a bag until its end or Ctrl-C (one while it starts too); return the exit code."""
    opts, ros_args = parse(argv)
    init('bag_play', ros_args)
    stop = stopping.requested
    node = None
    try:
        node = BagPlayer(opts.bag, opts.rate, opts.loop, opts.start_offset, opts.remap,
                         opts.topics, opts.wait_for, opts.wait_timeout, opts.catch_up)
        while rclpy.ok() and not node.done and not stop.is_set():
            rclpy.spin_once(node, timeout_sec=0.05)
        if stop.is_set():
            return 0
        if node.error:
            return refuse('bag_play', node.error)
        linger = time.monotonic() + LINGER_S
        while rclpy.ok() and time.monotonic() < linger and not stop.is_set():
            rclpy.spin_once(node, timeout_sec=0.05)
        late = f', {node.shifted_s:.3f} s later than recorded (a loaded machine)' \
            if node.shifted_s else ''
        node.get_logger().info(f'played {node.played} messages{late}')
        return 0
    except UsageError as exc:  # an argument wrong for this bag
        return usage_error('bag_play', exc)
    except (ValueError, FileNotFoundError) as exc:
        return refuse('bag_play', exc)
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    sys.exit(main())
