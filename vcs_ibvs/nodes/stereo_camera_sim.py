"""
Node ``stereo_camera_sim``: the fixed stereo pair of the simulated cell, rendered.

Subscribes ``/joint_states`` (any source: ``sim_arm``, ``ur_driver``, a bag) and renders, at
``rate``, both cameras' images of the tool marker (forward kinematics of the scene's UR5 and
tool mounting) and of the target marker (still, on the scene's scripted path, or replaying a
bag's ``/vcs/ground_truth/target`` motion about the scene's target pose), with the rig's
lens distortion (:class:`StereoRenderer`). Publishes ``<ns>/{left,right}/image_raw`` (or
``.../image_raw/compressed``), ``<ns>/{left,right}/camera_info`` and the ground truth
``/vcs/ground_truth/{end_effector,target}`` (PoseStamped in ``vcs_0w``: marker centre minus
0_w's origin, marker rotation; 0_w has the left camera's axes), all with the exposure's
stamp. Without recent joint states only the target is drawn (the arm's pose is unknown).

The executor's timer only stamps each frame (the exposure) and hands it to a render thread,
which renders and publishes it: a slow render never delays the executor's other callbacks
(joint states, status), and a slow subscriber never delays a frame. A frame stamped while
the previous one is still rendering waits; a newer one replaces it (``frames_skipped``).
"""

from dataclasses import replace
import os
import threading

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
import numpy as np
from rclpy.node import Node
from sensor_msgs.msg import CameraInfo, CompressedImage, Image, JointState
from vcs_ibvs import topics
from vcs_ibvs.arm.scene import load_scene, PATH_KINDS, recorded_path
from vcs_ibvs.arm.ur5 import JOINT_NAMES
from vcs_ibvs.core.composite import VirtualCompositeCamera
from vcs_ibvs.io import qos, ros
from vcs_ibvs.io.bag import BagReader
from vcs_ibvs.nodes.common import run
from vcs_ibvs.nodes.parameters import declare, declare_opencv_threads, existing_file, \
    topic_prefix
from vcs_ibvs.nodes.status import diagnostics, Latencies
from vcs_ibvs.vision.families import check_ids
from vcs_ibvs.vision.render import DICTIONARIES, Effects, StereoRenderer

FRAME_IDS = {'left': 'left_camera_optical_frame', 'right': 'right_camera_optical_frame'}
GROUND_TRUTH_FRAME = 'vcs_0w'


def bag_target_samples(path, topic=topics.ground_truth('target')):
    """Return [(time s, R, t)] of the PoseStamped messages of ``topic`` in a bag."""
    samples = []
    with BagReader(path) as reader:
        for _, msg_type, _, data in reader.messages(topic):
            msg = reader.deserialize(msg_type, data)
            t, R = ros.pose_from_msg(msg)
            samples.append((ros.to_ns(msg.header.stamp) * 1e-9, R, t))
    if not samples:
        raise ValueError(f'bag {path} has no {topic} messages')
    return samples


def target_motion(value):
    """``declare`` check of ``target_motion``: scene, static, lissajous or bag:<existing path>."""
    if value not in ('scene', *PATH_KINDS[:2]) and not (
            value.startswith('bag:') and os.path.exists(value[4:])):
        raise ValueError(f"'scene', {', '.join(repr(k) for k in PATH_KINDS[:2])} or "
                         "'bag:<path of a bag>'")


class StereoCameraSimNode(Node):
    """Render the stereo pair of the simulated cell from joint states."""

    def __init__(self, **kwargs):
        super().__init__('stereo_camera_sim', **kwargs)
        scene_file = declare(self, 'scene_config', '', 'scene YAML (default: shipped '
                             'config/sim_scene.yaml)', True, check=existing_file)
        rate = declare(self, 'rate', 30.0, 'frames per second', True, low=0.1, high=120.0)
        supersample = declare(self, 'supersample', 3, 'render at this many times the '
                              'resolution, then area-average (antialiasing)', True, low=1,
                              high=8)
        motion = declare(self, 'target_motion', 'scene', "'scene' (the scene file's path), "
                         f"one of {PATH_KINDS[:2]}, or 'bag:<path>' (its target ground truth)",
                         True, check=target_motion)
        self.ns = declare(self, 'stereo_namespace', topics.STEREO_NAMESPACE,
                          'prefix of left/ and right/', True, check=topic_prefix)
        transport = declare(self, 'image_transport', 'raw', "'raw' (Image) or 'compressed' "
                            '(CompressedImage)', True, choices=('raw', 'compressed'))
        self.jpeg_quality = declare(self, 'jpeg_quality', 0, 'compressed images: 0 for PNG '
                                    '(lossless), else JPEG of this quality (1-100)', True,
                                    low=0, high=100)
        noise = declare(self, 'noise_sigma', 0.0, 'sensor noise sigma (grey levels)', True,
                        low=0.0, high=128.0)
        blur = declare(self, 'blur_sigma', 0.0, 'Gaussian blur sigma (px)', True, low=0.0,
                       high=20.0)
        self.prefix = declare(self, 'tf_prefix', '', 'prefix of the joint names', True)
        self.joint_timeout = declare(self, 'joint_state_timeout', 0.5, 'draw the tool marker '
                                     'only if joint states are newer than this (s)', True,
                                     low=0.001, high=60.0)
        seed = declare(self, 'seed', 0, 'seed of the background texture and noise', True,
                       low=0)
        dictionary = declare(self, 'dictionary', 'DICT_4X4_50', 'OpenCV ArUco dictionary of '
                             "the scene's markers (the tracker's)", True,
                             choices=sorted(DICTIONARIES))
        self.scene = load_scene(scene_file or None)
        check_ids(dictionary, (self.scene.end_effector_id, self.scene.target_id),
                  f"scene {scene_file or 'config/sim_scene.yaml'}")
        self.scene = self.scene.with_target_path(self._target_path(motion))
        self.camera = VirtualCompositeCamera.from_yaml(self.scene.rig_file)
        self.robot = self.scene.robot()
        declare_opencv_threads(self)
        self.renderer = StereoRenderer(self.camera.rig, dictionary, supersample=supersample,
                                       background_seed=seed, background_noise=0.0)
        self.effects = Effects(blur_sigma=blur, noise_sigma=noise)
        self.rng = np.random.default_rng(seed)
        self.compressed = transport == 'compressed'
        self.joints = (None, None)  # the last joint positions and their arrival (ns), as one
        self.counts = {'frames': 0, 'joint_states': 0, 'joint_states_refused': 0,
                       'frames_without_arm': 0, 'frames_skipped': 0, 'render_errors': 0}
        self.last_error = ''
        self.latency_s = Latencies()  # exposure stamp to the images and truth published
        self.t0 = self.get_clock().now().nanoseconds
        image_type = CompressedImage if self.compressed else Image
        suffix = 'image_raw/compressed' if self.compressed else 'image_raw'
        self.image_pubs = {s: qos.publisher(self, image_type, f'{self.ns}/{s}/{suffix}', 5)
                           for s in FRAME_IDS}
        self.info_pubs = {s: qos.publisher(self, CameraInfo, f'{self.ns}/{s}/camera_info', 5)
                          for s in FRAME_IDS}
        self.truth_pubs = {r: qos.publisher(self, PoseStamped, topics.ground_truth(r), 10)
                           for r in ('end_effector', 'target')}
        self.status_pub = qos.publisher(self, DiagnosticArray, topics.CAMERA_SIM_STATUS, 10)
        qos.subscription(self, JointState, topics.JOINT_STATES, self._on_joints, 10)
        # the timer stamps a frame, the render thread renders and publishes it
        self._frames = threading.Condition()
        self._stamp = None  # the stamp (ns) of the frame waiting to be rendered
        self._rendering = self._stopping = False
        self._thread = threading.Thread(target=self._render_frames, name='stereo_camera_sim',
                                        daemon=True)
        self._thread.start()
        self.create_timer(1.0 / rate, self._on_frame_time)
        self.create_timer(1.0, self._publish_status)
        self.get_logger().info(
            f'rendering rig {self.camera.rig.name!r} at {rate:g} Hz ({transport}) on '
            f'{self.ns}/left|right/{suffix}, the arm from /joint_states')

    def _target_path(self, motion):
        path = self.scene.target_path
        if motion == 'scene':
            return path
        if motion.startswith('bag:'):
            return recorded_path(bag_target_samples(motion[4:]), self.scene.target_R,
                                 self.scene.target_t)
        if motion in PATH_KINDS[:2]:
            return replace(path, kind=motion)
        raise ValueError(f"target_motion must be 'scene', 'static', 'lissajous' or "
                         f"'bag:<path>', not {motion!r}")

    def _on_joints(self, msg):
        try:
            q, _ = ros.joint_state_arrays(msg, [self.prefix + n for n in JOINT_NAMES],
                                          velocities=False)
        except ValueError as exc:
            self.counts['joint_states_refused'] += 1
            self.last_error = str(exc)
            self.get_logger().warn(str(exc), throttle_duration_sec=5.0)
            return
        self.joints = (q, self.get_clock().now().nanoseconds)
        self.counts['joint_states'] += 1

    def _on_frame_time(self):
        """Stamp the next frame (its exposure) and hand it to the render thread."""
        now = self.get_clock().now().nanoseconds
        with self._frames:
            if self._stamp is not None:  # never started: the newer frame replaces it
                self.counts['frames_skipped'] += 1
            self._stamp = now
            self._frames.notify_all()

    def _render_frames(self):
        """Render and publish each stamped frame, in the render thread, until the node stops."""
        while True:
            with self._frames:
                self._frames.wait_for(lambda: self._stopping or self._stamp is not None)
                if self._stopping:
                    return
                stamp, self._stamp, self._rendering = self._stamp, None, True
            try:
                self._render(stamp)
            except Exception as exc:  # noqa: B902 - a frame lost, never the camera
                self.counts['render_errors'] += 1
                self.last_error = f'render: {exc}'
                self.get_logger().error(self.last_error, throttle_duration_sec=5.0)
            finally:
                with self._frames:
                    self._rendering = False
                    self._frames.notify_all()

    def wait_until_idle(self, timeout_s):
        """
        Wait until every stamped frame is rendered and published; False after ``timeout_s``.

        For a lockstep simulation (``sim_bringup.Lockstep``): no simulated time passes while
        a frame renders.
        """
        with self._frames:
            return self._frames.wait_for(
                lambda: self._stopping or not (self._rendering or self._stamp is not None),
                timeout_s)

    def destroy_node(self):
        """Stop the render thread (after the frame it renders), then the node."""
        with self._frames:
            self._stopping = True
            self._frames.notify_all()
        self._thread.join(timeout=5.0)
        super().destroy_node()

    def _render(self, now):
        """Render the frame of exposure stamp ``now`` (ns) and publish images and truth."""
        markers = {'target': self.scene.target_marker((now - self.t0) * 1e-9)}
        q, q_time = self.joints
        if q is not None and (now - q_time) * 1e-9 <= self.joint_timeout:
            markers['end_effector'] = self.scene.end_effector_marker(self.robot, q)
        else:
            self.counts['frames_without_arm'] += 1
        left, right, _ = self.renderer.render(list(markers.values()), self.effects, self.rng)
        for side, image in (('left', left), ('right', right)):  # info first: the tracker
            frame = FRAME_IDS[side]                               # pairs images with it
            cam = self.camera.rig.left if side == 'left' else self.camera.rig.right
            self.info_pubs[side].publish(ros.camera_info_msg(cam, now, frame))
            if not self.compressed:
                msg = ros.array_to_image(image, now, frame)
            elif self.jpeg_quality:
                msg = ros.array_to_compressed(image, now, frame, 'jpeg', self.jpeg_quality)
            else:
                msg = ros.array_to_compressed(image, now, frame)
            self.image_pubs[side].publish(msg)
        origin = self.camera.origin_in_left
        for role, marker in markers.items():
            self.truth_pubs[role].publish(ros.pose_msg(now, GROUND_TRUTH_FRAME,
                                                       marker.t - origin, marker.R))
        self.counts['frames'] += 1
        self.latency_s.add((self.get_clock().now().nanoseconds - now) * 1e-9)

    def _publish_status(self):
        level = 'warn' if self.counts['joint_states_refused'] or self.counts['render_errors'] \
            else 'ok'
        self.status_pub.publish(diagnostics(self, 'stereo_camera_sim', level,
                                            self.last_error or 'ok',
                                            {**self.counts,
                                             **self.latency_s.values('publish_latency_ms')}))


def main(args=None):
    """Run the node."""
    run(StereoCameraSimNode, args)


if __name__ == '__main__':
    main()
