"""
Node ``stereo_tracker``: stereo ArUco tracking to role features.

Subscribes the two image topics (raw or compressed) and camera_info, pairs the images by
stamp and publishes ``/vcs/features/<role>`` (PolygonStamped: 4 left then 4 right undistorted
corners, the pair's stamp) for markers both cameras see, an optional annotated
``/vcs/debug/image`` and diagnostics on ``/vcs/tracker/status``.
"""

import threading

import cv2
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PolygonStamped
import numpy as np
from rclpy.node import Node
from sensor_msgs.msg import CameraInfo, CompressedImage, Image
from vcs_ibvs import topics
from vcs_ibvs.io import qos, ros
from vcs_ibvs.nodes.common import run
from vcs_ibvs.nodes.parameters import declare, declare_opencv_threads, distinct, topic_names, \
    topic_prefix
from vcs_ibvs.nodes.stamp_latency import StampLatencies
from vcs_ibvs.nodes.status import diagnostics, RecentCounts
from vcs_ibvs.vision.render import DICTIONARIES
from vcs_ibvs.vision.response import check_spec, describe, responses
from vcs_ibvs.vision.sync import CameraInfoCache, stamp_of, StereoSynchronizer
from vcs_ibvs.vision.tracker import StereoTracker


class StereoTrackerNode(Node):
    """Pair stereo images, detect the role markers, publish their corner features."""

    def __init__(self, **kwargs):
        super().__init__('stereo_tracker', **kwargs)
        transport = declare(self, 'image_transport', 'raw',
                            "'raw' (sensor_msgs/Image) or 'compressed' (CompressedImage)", True,
                            choices=('raw', 'compressed'))
        ns = declare(self, 'stereo_namespace', topics.STEREO_NAMESPACE,
                     'prefix of left/ and right/ topics', True, check=topic_prefix)
        names = declare(self, 'role_names', ['end_effector', 'target'], 'marker roles', True,
                        check=topic_names)
        dictionary = declare(self, 'dictionary', 'DICT_4X4_50', 'OpenCV ArUco dictionary', True,
                             choices=sorted(DICTIONARIES))
        size = cv2.aruco.getPredefinedDictionary(DICTIONARIES[dictionary]).bytesList.shape[0]
        ids = declare(self, 'role_ids', [1, 2], 'ArUco id of each role, same order', True,
                      low=0, high=size - 1, length=len(names), check=distinct)
        refine = declare(self, 'refine_edges', True, 'edge-line corner refinement', True)
        response_spec = declare(self, 'camera_response', 'linear', "each camera's response, "
                                "undone before the corner refinement: 'linear', 'gamma:G', "
                                "'table:FILE' (both cameras) or 'rig:FILE' (each camera's from "
                                "a rig file's camera_response block)", True, check=check_spec)
        slop = declare(self, 'sync_slop', 0.0, 'stereo pairing tolerance in s (0 = exact)', True,
                       low=0.0, high=1.0)
        queue = declare(self, 'queue_size', 10, 'images kept per camera while pairing', True,
                        low=1, high=100)
        depth = declare(self, 'image_qos_depth', 10, 'images each subscription keeps until the '
                        'node takes them (the tracker works in its own thread)', True, low=1,
                        high=100)
        self.pair_queue = declare(self, 'pair_queue', 2, 'complete pairs kept for the tracker, '
                                  'tracked in order; beyond it the oldest is skipped (1: always '
                                  'the newest, lowest latency; 2 rides out a stall of one pair)',
                                  True, low=1, high=100)
        self.replay_pair_queue = declare(
            self, 'replay_pair_queue', 100, 'complete pairs kept instead while the stamps are a '
            "replay's (pair_arrival_ms_clock replay: a bag played): every pair of a bag is "
            'tracked, late rather than skipped, when the machine is slower than the bag', True,
            low=1, high=10000)
        self.debug = declare(self, 'publish_debug_image', False, 'annotated /vcs/debug/image',
                             True)
        every = declare(self, 'full_frame_every', 10, 'search the whole image at least every N '
                        'images (between them, windows around the last quads; 1: always the '
                        'whole image)', True, low=1, high=10000)
        declare_opencv_threads(self)
        period = declare(self, 'diagnostics_period', 1.0, 'status publishing period in s', True,
                         low=0.05, high=60.0)
        self.silence_s = declare(self, 'no_image_warning', 3.0, 'warn when no image has come '
                                 'for this long (s), naming the topics and any publisher on '
                                 "the other transport's topics", True, low=0.1, high=3600.0)
        self.tracker = StereoTracker(dict(zip(names, ids)), dictionary, refine, every,
                                     responses(response_spec))
        # pairs are taken from add()'s return, not a callback: a pair that raises must not
        # stop the ones completed with it from being processed
        self.sync = StereoSynchronizer(int(round(slop * 1e9)), queue)
        self.infos = CameraInfoCache()
        # the level follows the last 10 status periods, so it returns to OK after a fault
        self.errors = RecentCounts(10 * period)
        self.last_error = ''
        self.published = 0
        # the executor's thread pairs the images; a worker tracks the pairs in order, at most
        # pair_queue of them: when more wait, the oldest are skipped (and counted)
        self._lock = threading.Condition()
        self._queue = []
        self._waiting = []  # pairs that arrived before both camera_infos, in order
        self.skipped = 0
        self.waited_for_camera_info = 0
        # image stamp to the pair's completion here, and to its features' publishing
        self.arrival_s, self.latency_s = StampLatencies(), StampLatencies()
        self._stopping = False
        self._busy = False  # the worker is tracking a pair
        self.pubs = {r: qos.publisher(self, PolygonStamped, topics.features(r), 10)
                     for r in names}
        # called with (role, message) in the worker thread after each features message is
        # published: the composed perception process hands them on without a topic
        self.feature_listeners = []
        self.debug_pub = qos.publisher(self, Image, topics.DEBUG_IMAGE, 2)
        self.status_pub = qos.publisher(self, DiagnosticArray, topics.TRACKER_STATUS, 10)
        msg_type = Image if transport == 'raw' else CompressedImage
        suffix = 'image_raw' if transport == 'raw' else 'image_raw/compressed'
        self.decode = ros.image_to_array if transport == 'raw' else ros.compressed_to_array
        self.image_topics = [f'{ns}/{side}/{suffix}' for side in ('left', 'right')]
        other = 'image_raw/compressed' if transport == 'raw' else 'image_raw'
        self.other_topics = [f'{ns}/{side}/{other}' for side in ('left', 'right')]
        self.transport = transport
        self.last_image = self._now()  # the silence is counted from the start
        self.silence = ''
        # reliability and durability follow the publishers found (qos.adaptive)
        for side, topic in zip(('left', 'right'), self.image_topics):
            qos.adaptive(self, msg_type, topic, lambda m, s=side: self._on_image(s, m), depth)
            qos.adaptive(self, CameraInfo, f'{ns}/{side}/camera_info',
                         lambda m, s=side: self._on_camera_info(s, m), 5)
        self.create_timer(period, self._publish_status)
        self._worker = threading.Thread(target=self._work, name='stereo_tracker', daemon=True)
        self._worker.start()
        self.get_logger().info(
            f'tracking {", ".join(f"{r}={i}" for r, i in zip(names, ids))} ({dictionary}) in '
            f'{" and ".join(self.image_topics)} ({transport}) with {ns}/*/camera_info; '
            f'publishing /vcs/features/<role>, status on /vcs/tracker/status; camera '
            f'response {describe(self.tracker.responses)}')

    def destroy_node(self):
        """Stop the worker (after the pair it is tracking), then the node."""
        with self._lock:
            self._stopping = True
            self._lock.notify_all()
        self._worker.join(timeout=5.0)
        super().destroy_node()

    def _on_camera_info(self, side, msg):
        with self._lock:
            self.infos.update_msg(side, msg)
            self._lock.notify_all()

    def _on_image(self, side, msg):
        self.last_image = self._now()
        try:
            pairs = self.sync.add(side, stamp_of(msg), msg)
        except (TypeError, ValueError) as exc:  # a malformed stamp
            self._error(str(exc))
            return
        for pair in pairs:  # completed by this image, now
            self.arrival_s.add_stamp(self.last_image, pair[2] * 1e-9)
        if not pairs:
            return
        with self._lock:
            if not self.infos.ready():  # kept, so the first pairs of a bag are used
                self._waiting.extend(pairs)
                self.waited_for_camera_info += len(pairs)
                overflow = len(self._waiting) - self.sync.queue_size
                if overflow > 0:  # camera_info is long overdue: keep the newest
                    self.skipped += overflow
                    del self._waiting[:overflow]
            else:
                self._queue.extend(pairs)
                replay = self.arrival_s.clock == 'replay'
                overflow = len(self._queue) - (self.replay_pair_queue if replay else
                                               self.pair_queue)
                if overflow > 0:
                    self.skipped += overflow
                    del self._queue[:overflow]
            self._lock.notify_all()

    def _trackable(self):
        """Return whether a pair can be tracked now (call with the lock held)."""
        return bool(self.infos.ready() and (self._waiting or self._queue))

    def _work(self):
        """Track pairs in order until the node stops: those that waited for camera_info first."""
        while True:
            with self._lock:
                self._lock.wait_for(lambda: self._stopping or self._trackable())
                if self._stopping:
                    return
                pair = (self._waiting or self._queue).pop(0)
                self._busy = True
            try:
                self._on_pair(*pair)
            except (ValueError, cv2.error) as exc:  # an unusable pair is dropped, never half-used
                self._error(str(exc))
            finally:
                with self._lock:
                    self._busy = False
                    self._lock.notify_all()

    def wait_until_idle(self, timeout_s):
        """
        Wait until the worker has tracked every pair it can; return False after ``timeout_s``.

        For a lockstep simulation (``sim_bringup.Lockstep``): no simulated time passes while
        the worker tracks, as if tracking took no time, whatever the machine's speed.
        """
        with self._lock:
            return self._lock.wait_for(
                lambda: self._stopping or not (self._busy or self._trackable()), timeout_s)

    def _camera(self, side):
        with self._lock:
            info = self.infos.get(side)
        return self.tracker.camera(side, info)  # any change is rebuilt, or refused

    def _on_pair(self, left, right, stamp_left, stamp_right):
        cams = (self._camera('left'), self._camera('right'))
        images = (self.decode(left), self.decode(right))
        found, views = self.tracker.process(images[0], images[1], *cams)
        msgs = {role: ros.features_msg(stamp_left, left.header.frame_id, corners_l, corners_r)
                for role, (corners_l, corners_r) in found.items()}
        for role, msg in msgs.items():
            self.pubs[role].publish(msg)
            self.published += 1
        if found:
            self.latency_s.add_stamp(self._now(), stamp_left * 1e-9)
        for role, msg in msgs.items():  # after the features' latency: not the listeners' work
            for listener in self.feature_listeners:
                listener(role, msg)
        if self.debug:
            self.debug_pub.publish(ros.array_to_image(annotate(images[0], views[0]), stamp_left,
                                                      left.header.frame_id))

    def _silence(self):
        """Return why no image comes (logged when it changes), or '' while images come."""
        quiet = self._now() - self.last_image
        if quiet < self.silence_s:
            self.silence = ''
            return ''
        why = f'on {" or ".join(self.image_topics)}'
        publishing = [topic for topic in self.other_topics if self.count_publishers(topic)]
        if publishing:
            other = 'compressed' if self.transport == 'raw' else 'raw'
            why += (f', but {" and ".join(publishing)} have publishers: set '
                    f'image_transport:={other}')
        if why != self.silence:
            self.get_logger().warn(f'no image for {quiet:.0f} s {why}')
        self.silence = why
        return f'no image for {quiet:.0f} s {why}'

    def _now(self):
        return self.get_clock().now().nanoseconds * 1e-9

    def _error(self, text):
        # the text names the bad value (digits kept); RecentCounts bounds the set of keys
        with self._lock:  # from the worker and the executor's thread
            self.last_error = text.splitlines()[0] if text else 'error'
            self.errors.add(self.last_error[:120], self._now())
        self.get_logger().warn(text, throttle_duration_sec=5.0)

    def _publish_status(self):
        s = self.tracker.stats
        median, worst = s.processing_ms()
        recent = sum(self.errors.recent(self._now()).values())
        total = sum(self.errors.values())
        # the tracker's pairs and the synchroniser's are different counts: a pair the
        # synchroniser made may be refused before tracking (bad image, no camera_info)
        values = {'pairs_processed': s.pairs, 'features_published': self.published,
                  'pairs_skipped': self.skipped,
                  'pairs_waited_for_camera_info': self.waited_for_camera_info,
                  **{f'searches/{k}': n for k, n in sorted(s.searches.items())},
                  'processing_ms_median': f'{median:.2f}', 'processing_ms_max': f'{worst:.2f}',
                  **self.arrival_s.values('pair_arrival_ms'),
                  **self.latency_s.values('features_latency_ms'),
                  **{f'detection_rate/{r}': f'{s.detections.get(r, 0) / max(s.pairs, 1):.3f}'
                     for r in self.tracker.roles},
                  **{f'one_camera_only/{r}': n for r, n in s.one_camera.items()},
                  **{f'rejected/{k}': n for k, n in s.rejected.items()},
                  **{f'sync_{k}': n for k, n in self.sync.stats().items()},
                  'errors': total, 'errors_recent': recent,
                  'recent_window_s': f'{self.errors.window_s:g}', 'last_error': self.last_error,
                  **{f'error/{k}': n for k, n in self.errors.items()}}
        window = f'the last {self.errors.window_s:g} s'
        message = (f'{recent} errors in {window}, last: {self.last_error}' if recent else
                   f'ok, no error in {window} ({total} before)' if total else 'ok')
        with self._lock:
            missing = [side for side in ('left', 'right') if self.infos.get(side) is None]
            waiting = len(self._waiting)
        silence = self._silence()
        if silence:
            message = f'{silence}; {message}'
        if waiting:
            message = (f'{waiting} pairs kept until camera_info arrives for the '
                       f'{" and ".join(missing)} camera; ' + message)
        self.status_pub.publish(diagnostics(self, 'stereo_tracker',
                                            'warn' if recent or waiting or silence else 'ok',
                                            message, values))


def annotate(image, detections):
    """Return a BGR copy of ``image`` with the detected quads and roles drawn."""
    out = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR) if image.ndim == 2 else image.copy()
    for role, d in detections.items():
        quad = np.round(d.corners_raw).astype(np.int32)
        cv2.polylines(out, [quad], True, (0, 255, 0), 1)
        cv2.putText(out, role, tuple(int(v) for v in quad[0]), cv2.FONT_HERSHEY_SIMPLEX, 0.4,
                    (0, 0, 255), 1)
    return out


def main(args=None):
    """Run the node."""
    run(StereoTrackerNode, args)


if __name__ == '__main__':
    main()
