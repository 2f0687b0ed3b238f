"""
Console script ``vcs_ibvs_foxglove``: the pipeline served live to Foxglove over its WebSocket.

Listens to the pipeline's topics (``vcs_ibvs.topics``) and serves, with the Foxglove SDK's
WebSocket server (Foxglove's desktop or web app: *Open connection*, ``ws://HOST:PORT``; the
layout ``config/foxglove_layout.json`` opens every channel):

- ``/vcs/view/{left,right}/image`` (CompressedImage, JPEG) and ``.../annotations``
  (ImageAnnotations, in the image's raw pixels): each role's corners with its first corner
  marked and its id, the tracker's search window for the next image, and the end effector
  marker's goal (the measured target's visual pose plus the controller's offset, through the
  composite model; needs the scene's ``desired_offset_px`` or ``--offset-px``);
- ``/vcs/view/tf`` (FrameTransforms) and ``/vcs/view/scene`` (SceneUpdate), rooted at the
  robot's ``base_link``: the UR5's links from ``/joint_states`` through the Pinocchio model
  (meshes from example-robot-data, served as assets, and a skeleton), both cameras as frusta,
  each marker as measured (its corners triangulated) and, in simulation, as it truly is,
  the goal;
- JSON time series: ``/vcs/view/visual_error`` (dW = X_s - X_sd in px, the rotation
  log(R_s R_sd^T) in deg, their norms), ``/vcs/view/joints`` (speeds and the visual loop's
  references, rad/s, by UR joint name), ``/vcs/view/latency`` (each stage's median and p99
  from the status topics, ms), ``/vcs/view/controller`` (state, reason, condition, errors).

It never slows the pipeline: it is its own process; a ROS subscription exists only while a
client subscribes to a channel that needs it (no viewer: no subscription at all); callbacks
only keep the newest message's bytes (raw subscriptions: a message is deserialized when it
is drawn, a camera_info only when its bytes change); a sending thread converts and encodes
at ``--rate`` at most, measures the markers' poses and the goal at the scene's 10 Hz, and
drops what it cannot keep up with; the server keeps at most ``BACKLOG`` messages per
client and drops a slow client's oldest, for that client only. Works on a ``bag_play``
replay as on a live run.

``vcs_ibvs_foxglove [--port 8765] [--host 127.0.0.1] [--scene FILE] [--offset-px U V W]
[--transport raw|compressed] [--rate HZ] [--write-layout FILE] [--ros-args ...]``
"""

from collections import deque
import os
import sys
import threading
import time
import warnings

import cv2
from diagnostic_msgs.msg import DiagnosticArray
import foxglove
from geometry_msgs.msg import PolygonStamped, PoseStamped
import numpy as np
import rclpy
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import CameraInfo, CompressedImage, Image, JointState
from trajectory_msgs.msg import JointTrajectory
from vcs_ibvs import stopping, topics
from vcs_ibvs.arm.scene import load_scene
from vcs_ibvs.arm.ur5 import JOINT_NAMES, ur5_urdf
from vcs_ibvs.cli import ArgumentParser, niceness, number
from vcs_ibvs.io import ros
from vcs_ibvs.nodes.common import init, split_ros_args
from vcs_ibvs.nodes.executors import make_executor
from vcs_ibvs.nodes.processes import lower_priority
from vcs_ibvs.resources import config_path
from vcs_ibvs.viz import foxglove_messages as fm
from vcs_ibvs.viz import geometry
from vcs_ibvs.viz.cell_view import CellView, FeaturePairs, STAGES
from vcs_ibvs.viz.foxglove_channels import (annotations_channel, CHANNELS, Channels,
                                            CONTROLLER, image_channel, JOINTS, LATENCY,
                                            LAYOUT, layout_text, SCENE, TF, VISUAL_ERROR)

BACKLOG = 64            # messages kept per client before its oldest are dropped
FRUSTUM_DEPTH_M = 0.3
SCENE_EVERY_S = 0.1     # the scene and the transforms at 10 Hz
MESHES_EVERY_S = 2.0    # the frame-locked meshes again, for a client that joined late


def inputs(transport='raw'):
    """
    Return [(ROS topic, message type, the channels that need it)] of the viewer.

    A topic is subscribed only while a client subscribes to one of its channels.
    """
    both_images = tuple(annotations_channel(s) for s in topics.SIDES)
    image_type = Image if transport == 'raw' else CompressedImage
    out = [(topics.image(side, transport=transport), image_type,
            (image_channel(side), annotations_channel(side))) for side in topics.SIDES]
    out += [(topics.camera_info(side), CameraInfo, both_images) for side in topics.SIDES]
    for role in topics.ROLES:
        out += [(topics.features(role), PolygonStamped, both_images + (SCENE,)),
                (topics.ground_truth(role), PoseStamped, (SCENE,)),
                (topics.visual_pose(role), PoseStamped, (VISUAL_ERROR,))]
    out += [(topics.JOINT_STATES, JointState, (TF, SCENE, JOINTS)),
            (topics.JOINT_REFERENCE, JointTrajectory, (JOINTS,))]
    out += [(status, DiagnosticArray, (LATENCY, CONTROLLER)) for status in topics.STATUS_TOPICS]
    return out


class Drawing(CellView):
    """The cell's view as Foxglove messages, and the robot's meshes as assets (no server)."""

    def __init__(self, scene, offset_px=None):
        super().__init__(scene, offset_px)
        urdf = ur5_urdf()
        self.asset_root = geometry.package_root(urdf)
        with warnings.catch_warnings():
            warnings.simplefilter('ignore')  # Pinocchio: package dirs given twice
            self.meshes = [(link, geometry.package_url(path, self.asset_root), pose, scale)
                           for link, path, pose, scale in
                           geometry.visual_meshes(self.model, urdf)]

    def asset(self, url):
        """Return the bytes of a ``package://`` asset under the URDF's share/, or None."""
        if not url.startswith('package://'):
            return None
        path = os.path.realpath(os.path.join(self.asset_root, url[len('package://'):]))
        if not path.startswith(os.path.realpath(self.asset_root) + os.sep):
            return None  # nothing outside the robot's package
        try:
            with open(path, 'rb') as f:
                return f.read()
        except OSError:
            return None

    @staticmethod
    def image(msg):
        """Return a Foxglove CompressedImage of a ROS Image (JPEG) or CompressedImage."""
        stamp = ros.to_ns(msg.header.stamp)
        if isinstance(msg, CompressedImage):
            return fm.compressed_image(stamp, msg.header.frame_id, msg.data, msg.format)
        arr = ros.image_to_array(msg)
        if arr.dtype != np.uint8:
            arr = (arr >> 8).astype(np.uint8)
        ok, jpeg = cv2.imencode('.jpg', arr, [cv2.IMWRITE_JPEG_QUALITY, 80])
        if not ok:
            raise ValueError('JPEG encoding failed')
        return fm.jpeg_image(stamp, msg.header.frame_id, jpeg.tobytes())

    def annotations(self, stamp_ns, by_role, measure=True):
        """
        Return {side: ImageAnnotations} of one stereo pair's features {role: message}.

        ``measure``: the markers' poses and the goal from this pair too (else the last ones).
        """
        return {side: fm.image_annotations(stamp_ns, o.corners, o.windows, o.goal, o.labels)
                for side, o in self.feature_messages(by_role, measure).items()}

    def transforms(self, stamp_ns, q):
        """Return the FrameTransforms: cameras in base_link, and links at joint positions q."""
        return fm.transforms(stamp_ns, self.frames(q))

    def scene_update(self, stamp_ns, q, meshes=False):
        """Return the SceneUpdate: frusta, robot skeleton (and meshes), markers, goal."""
        entities = [fm.lines_entity(stamp_ns, f'{side}_camera_optical_frame',
                                    f'camera/{side}', geometry.frustum(cam, FRUSTUM_DEPTH_M),
                                    'camera', label=f'{side} camera')
                    for side, cam in (('left', self.rig.left), ('right', self.rig.right))]
        if q is not None:
            entities.append(fm.polyline_entity(stamp_ns, 'base_link', 'robot/skeleton',
                                               self.links.skeleton(q), 'robot'))
        if meshes:
            entities += fm.mesh_entities(stamp_ns, self.meshes)
        left = 'left_camera_optical_frame'
        for role, p in self.measured.items():
            entities.append(fm.marker_entity(stamp_ns, left, f'marker/{role}/measured', p.R,
                                             p.t, self.sides[role], role, f'{role} measured'))
        for role, p in self.truth.items():
            entities.append(fm.polyline_entity(stamp_ns, left, f'marker/{role}/true',
                                               self.marker_corners(role, p), role,
                                               thickness=0.003, loop=True))
        if self.goal is not None:
            entities.append(fm.polyline_entity(stamp_ns, left, 'goal', self.goal, 'goal',
                                               thickness=0.006, loop=True))
        return fm.scene_update(entities)


class Inbox:
    """
    The newest message per topic, and every feature message (callbacks only store).

    Callbacks store the serialized bytes (raw subscriptions); a message is deserialized in
    the sending thread when it is read, once: the 500 Hz joint states of an e-Series arm
    and both cameras' infos cost nothing until drawn, at most ``--rate`` times a second.
    ``types``: {topic: message type}.
    """

    def __init__(self, types):
        self.types = dict(types)
        self.latest = {}                     # topic: (sequence, bytes)
        self.features = deque(maxlen=64)     # (role, bytes)
        self._decoded = {}                   # topic: (sequence, msg), the reader's own
        self._sequence = 0

    def put(self, topic, data):
        """Keep ``data`` (a serialized message) as the newest of ``topic``."""
        self._sequence += 1
        self.latest[topic] = (self._sequence, data)

    def new(self, topic, seen):
        """Return the newest message of ``topic`` if newer than ``seen[topic]``, else None."""
        return self._unread(topic, seen, 0)

    def changed(self, topic, seen):
        """Return the newest message of ``topic`` if its bytes changed since the last one read."""
        return self._unread(topic, seen, 1)

    def newest(self, topic):
        """Return the newest message of ``topic`` (None before one)."""
        item = self.latest.get(topic)
        return None if item is None else self._decode(topic, item)

    def _unread(self, topic, seen, part):
        """Return the newest message unless ``seen[topic]`` is its ``part`` (0 seq, 1 bytes)."""
        item = self.latest.get(topic)
        if item is None or seen.get(topic) == item[part]:
            return None
        seen[topic] = item[part]
        return self._decode(topic, item)

    def feature(self):
        """Return the oldest feature message (role, msg) not read yet, or None."""
        if not self.features:
            return None
        role, data = self.features.popleft()
        return role, deserialize_message(data, PolygonStamped)

    def _decode(self, topic, item):
        decoded = self._decoded.get(topic)
        if decoded is None or decoded[0] != item[0]:
            decoded = (item[0], deserialize_message(item[1], self.types[topic]))
            self._decoded[topic] = decoded
        return decoded[1]


class FoxgloveView(Node):
    """Subscribe to what the clients want; a thread converts and sends it."""

    def __init__(self, drawing, channels, transport='raw', rate_hz=30.0, **kwargs):
        super().__init__(f'vcs_ibvs_foxglove_{os.getpid()}', start_parameter_services=False,
                         **kwargs)
        self.drawing, self.channels = drawing, channels
        self.inputs = inputs(transport)
        self.inbox = Inbox((topic, msg_type) for topic, msg_type, _ in self.inputs)
        self.subscriptions_made = {}
        self.period_s = 1.0 / rate_hz
        self.sent = dict.fromkeys(CHANNELS, 0)
        self.errors = 0
        self._stop = threading.Event()
        self.create_timer(0.25, self.reconcile)
        self.reconcile()
        self._thread = threading.Thread(target=self._send_loop, name='foxglove_send',
                                        daemon=True)
        self._thread.start()

    def reconcile(self):
        """Make the subscriptions some client's channels need; destroy the others."""
        for topic, msg_type, needed_by in self.inputs:
            wanted = any(self.channels.wanted(c) for c in needed_by)
            made = self.subscriptions_made.get(topic)
            if wanted and made is None:
                depth = 1 if msg_type in (Image, CompressedImage) else 10
                # best effort: a slow viewer never holds a reliable publisher back
                qos = QoSProfile(depth=depth, reliability=ReliabilityPolicy.BEST_EFFORT)
                self.subscriptions_made[topic] = self.create_subscription(
                    msg_type, topic, self._callback(topic), qos, raw=True)
            elif not wanted and made is not None:
                self.destroy_subscription(made)
                del self.subscriptions_made[topic]

    def _callback(self, topic):
        for role in topics.ROLES:
            if topic == topics.features(role):
                return lambda msg, r=role: self.inbox.features.append((r, msg))
        return lambda data: self.inbox.put(topic, data)

    def stop(self):
        """Stop the sending thread."""
        self._stop.set()
        self._thread.join(timeout=5.0)

    def _send_loop(self):
        seen, pairs = {}, FeaturePairs()
        clock = {'scene': 0.0, 'meshes': -1e9, 'measured': -1e9}
        while not self._stop.wait(self.period_s):
            try:
                self.send_once(seen, pairs, clock, time.monotonic())
            except Exception as exc:  # a bad message costs its drawing, never the viewer
                self.errors += 1
                self.get_logger().warning(f'not drawn: {exc}', throttle_duration_sec=5.0)

    def _log(self, channel, message, stamp_ns):
        self.channels.log(channel, message, stamp_ns)
        self.sent[channel] += 1

    def send_once(self, seen, pairs, clock, now_s):
        """Convert and send what is new since the last call (the sending thread's step)."""
        d, inbox = self.drawing, self.inbox
        for side in topics.SIDES:
            msg = inbox.new(topics.image(side, transport='raw'), seen) or \
                inbox.new(topics.image(side, transport='compressed'), seen)
            if msg is not None and self.channels.wanted(image_channel(side)):
                self._log(image_channel(side), d.image(msg), ros.to_ns(msg.header.stamp))
        for side in topics.SIDES:
            info = inbox.changed(topics.camera_info(side), seen)  # the same bytes each frame
            if info is not None:
                d.camera_info(side, info)
        done = []
        while (feature := inbox.feature()) is not None:
            done += pairs.add(*feature)
        for k, (stamp, pair) in enumerate(done):
            # the markers' poses and the goal at the scene's rate (the newest pair), the
            # corners of every pair
            measure = k == len(done) - 1 and now_s - clock['measured'] >= SCENE_EVERY_S
            clock['measured'] = now_s if measure else clock['measured']
            for side, annotations in d.annotations(stamp, pair, measure).items():
                self._log(annotations_channel(side), annotations, stamp)
        state = inbox.newest(topics.JOINT_STATES)
        if now_s - clock['scene'] >= SCENE_EVERY_S:
            clock['scene'] = now_s
            for role in topics.ROLES:
                msg = inbox.new(topics.ground_truth(role), seen)
                if msg is not None:
                    d.ground_truth(role, msg)
            q = None if state is None else ros.joint_state_arrays(state, JOINT_NAMES,
                                                                  velocities=False)[0]
            stamp = time.time_ns() if state is None else ros.to_ns(state.header.stamp)
            self._log(TF, d.transforms(stamp, q), stamp)
            meshes = now_s - clock['meshes'] >= MESHES_EVERY_S
            clock['meshes'] = now_s if meshes else clock['meshes']
            self._log(SCENE, d.scene_update(stamp, q, meshes), stamp)
        self._send_series(seen, state)

    def _send_series(self, seen, state):
        d, inbox = self.drawing, self.inbox
        ee = inbox.new(topics.visual_pose('end_effector'), seen)
        target = inbox.newest(topics.visual_pose('target'))
        if ee is not None and target is not None:
            error = d.visual_error(ee, target)
            if error is not None:
                self._log(VISUAL_ERROR, error, ros.to_ns(ee.header.stamp))
        reference = inbox.new(topics.JOINT_REFERENCE, seen)
        if inbox.new(topics.JOINT_STATES, seen) is not None or reference is not None:
            stamp = state or reference
            self._log(JOINTS, d.joints(state, reference or inbox.newest(
                topics.JOINT_REFERENCE)), ros.to_ns(stamp.header.stamp))
        statuses, fresh = {}, None
        for topic, _ in STAGES:
            msg = inbox.new(topic, seen)
            fresh = fresh or msg
            msg = inbox.newest(topic)
            if msg is not None:
                statuses[topic] = msg
        if fresh is not None:
            self._log(LATENCY, d.latency(statuses), ros.to_ns(fresh.header.stamp))
        if topics.CONTROLLER_STATUS in statuses and \
                seen.get('controller') != seen.get(topics.CONTROLLER_STATUS):
            seen['controller'] = seen.get(topics.CONTROLLER_STATUS)
            status = statuses[topics.CONTROLLER_STATUS]
            self._log(CONTROLLER, d.controller(status), ros.to_ns(status.header.stamp))


def serve(args, context):
    """Start the server and the node; return (server, node)."""
    scene = load_scene(args.scene, require_simulation=False)
    offset = args.offset_px if args.offset_px is not None else scene.desired_offset_px
    drawing = Drawing(scene, offset)
    fox = foxglove.Context()
    channels = Channels(fox)
    server = foxglove.start_server(name='vcs_ibvs', host=args.host, port=args.port,
                                   context=fox, asset_handler=drawing.asset,
                                   message_backlog_size=BACKLOG)
    node = FoxgloveView(drawing, channels, args.transport, args.rate, context=context)
    return server, node


def build_parser():
    """Return the command line parser."""
    parser = ArgumentParser(prog='vcs_ibvs_foxglove',
                            description=__doc__.strip().splitlines()[0])
    parser.add_argument('--port', type=number(low=0, high=65535, integer=True), default=8765,
                        help='WebSocket port (0: any free one, printed)')
    parser.add_argument('--host', default='127.0.0.1', help='address to listen on '
                        '(0.0.0.0: every interface)')
    parser.add_argument('--scene', default=None, help='scene or cell file: rig, robot base, '
                        'markers (default: the shipped config/sim_scene.yaml)')
    parser.add_argument('--offset-px', type=float, nargs=3, metavar=('U', 'V', 'W'),
                        help="the controller's desired_offset_px (default: the scene's)")
    parser.add_argument('--transport', choices=('raw', 'compressed'), default='raw',
                        help='image topics to show: image_raw or image_raw/compressed')
    parser.add_argument('--rate', type=number(above=0.0, high=100.0), default=30.0,
                        help='most sends per second of each channel (Hz)')
    parser.add_argument('--nice', type=niceness, default='idle', metavar='N|idle',
                        help="the viewer's CPU priority: idle (Linux SCHED_IDLE: it runs "
                        'only on a core nothing else wants, so it never takes one '
                        'from the loop, and shows nothing while the machine is full, as under '
                        'the lockstep vcs_ibvs_demo, which passes 10), or a niceness 0-19 added '
                        "to the process; on two cores at 0 it added 37 %% to the UR demo's "
                        'median latency, at 10 15 %%, at idle 2-8 %% (docs/troubleshooting.md)')
    parser.add_argument('--write-layout', metavar='FILE', help='write the Foxglove layout '
                        'and exit')
    return parser


@stopping.claimed()
def main(argv=None):
    """Serve until Ctrl-C; return the exit code."""
    own, ros_args = split_ros_args(argv)
    parser = build_parser()
    args = parser.parse_args(own)
    if args.write_layout:
        with open(args.write_layout, 'w', encoding='utf-8') as f:
            f.write(layout_text())
        return 0
    lower_priority(args.nice)  # before the node's threads: they inherit it
    context = rclpy.Context()
    init(parser.prog, ros_args, context)
    try:
        server, node = serve(args, context)
    except (ValueError, OSError, RuntimeError) as exc:
        rclpy.try_shutdown(context=context)
        print(f'{parser.prog}: {exc}', file=sys.stderr)
        return 2
    print(f'{parser.prog}: serving ws://{args.host}:{server.port} (layout: '
          f'{config_path(LAYOUT)})', flush=True)
    executor = make_executor(sim_time=node.get_parameter('use_sim_time').value,
                             context=context)
    executor.add_node(node)
    try:
        while not stopping.requested.is_set():
            executor.spin_once(timeout_sec=0.1)
    finally:
        node.stop()
        server.stop()
        executor.remove_node(node)
        node.destroy_node()
        executor.shutdown()
        rclpy.try_shutdown(context=context)
    return 0


if __name__ == '__main__':
    sys.exit(main())
