"""
The stereo tracker's work, without ROS: a stereo pair of images in, role features out.

A marker's features are published only when both cameras see it (the features convention of
:mod:`vcs_ibvs.topics`); every frame's outcome is counted so the node can report detection
rates and drops.

Tracking, not only detection: once every role has been found in a camera, the next image of
that camera is searched only in a window around each role's last quad, moved by its last
image motion and grown by it. The whole image is searched when a role is not tracked, when a
window misses its marker, and every ``full_frame_every`` images, so a new or jumping marker
is found; the two cameras' periodic whole searches fall half a period apart, so no pair of
tracked markers costs two of them. A marker found in a window has the same corners as from the
whole image (see :meth:`MarkerDetector.detect`), so windows change the cost, never the result.
"""

from dataclasses import dataclass, field
import time

import numpy as np
from vcs_ibvs.core.camera import camera_info_key, PinholeCamera
from vcs_ibvs.vision import response
from vcs_ibvs.vision.edges import side_lengths
from vcs_ibvs.vision.markers import MarkerDetector

WINDOW_MARGIN_PX = 16.0   # beyond the quad: the quiet zone and the thresholding neighbourhood
WINDOW_GROWTH = 0.25      # of the quad's size, for scale change and perspective
MOTION_GAIN = 2.0         # the window is grown by this many last image motions


@dataclass
class TrackerStats:
    """Counters for diagnostics."""

    pairs: int = 0
    detections: dict = field(default_factory=dict)   # role -> pairs with both views
    one_camera: dict = field(default_factory=dict)   # role -> pairs with one view only
    rejected: dict = field(default_factory=dict)     # reason -> count
    processing_s: list = field(default_factory=list)
    searches: dict = field(default_factory=dict)     # 'window' / 'full' / 'window_missed' -> n

    def processing_ms(self):
        """Return (median, max) processing time per pair in milliseconds."""
        if not self.processing_s:
            return (0.0, 0.0)
        t = np.array(self.processing_s[-500:]) * 1e3
        return float(np.median(t)), float(t.max())

    def count(self, key):
        """Add one to a search counter."""
        self.searches[key] = self.searches.get(key, 0) + 1


@dataclass
class Track:
    """One camera's last quad (raw pixels) per role, its last motion, images since full search."""

    quads: dict = field(default_factory=dict)
    motion: dict = field(default_factory=dict)
    since_full: int = 0

    def windows(self, roles):
        """Return a search box per role around its predicted quad, or None if one is untracked."""
        if any(role not in self.quads for role in roles):
            return None
        boxes = []
        for role in roles:  # on Python floats: four corners, cheaper than numpy's calls
            mx, my = self.motion.get(role, (0.0, 0.0))
            xs, ys = self.quads[role].T.tolist()
            x0, x1 = min(xs) + mx, max(xs) + mx
            y0, y1 = min(ys) + my, max(ys) + my
            grow = (WINDOW_MARGIN_PX + WINDOW_GROWTH * max(x1 - x0, y1 - y0)
                    + MOTION_GAIN * max(abs(mx), abs(my)))
            boxes.append((x0 - grow, y0 - grow, x1 + grow, y1 + grow))
        return boxes

    def smallest_perimeter(self):
        """Return the smallest perimeter in pixels of the tracked quads (0 when none is)."""
        return min((sum(side_lengths(quad.tolist())) for quad in self.quads.values()), default=0.0)

    def update(self, found):
        """Keep the quads of this image; a role not found is no longer tracked."""
        for role in list(self.quads):
            if role not in found:
                del self.quads[role]
                self.motion.pop(role, None)
        for role, detection in found.items():
            quad = detection.corners_raw
            if role in self.quads:  # the mean move of the corners, on Python floats
                moves = (quad - self.quads[role]).tolist()
                self.motion[role] = (sum(m[0] for m in moves) / len(moves),
                                     sum(m[1] for m in moves) / len(moves))
            self.quads[role] = quad


class StereoTracker:
    """
    Detect the role markers in a stereo pair and return their undistorted corners.

    ``full_frame_every``: search the whole of each image at least this often (1 = every image,
    no windows). ``camera_response``: each camera's response, a spec or
    :class:`CameraResponse` for both or ``{'left': ..., 'right': ...}``
    (:func:`vision.response.responses`; None: linear); the corners are refined in linear
    intensity.
    """

    def __init__(self, roles, dictionary='DICT_4X4_50', refine_edges=True, full_frame_every=10,
                 camera_response=None):
        if int(full_frame_every) < 1:
            raise ValueError(f'full_frame_every must be >= 1, not {full_frame_every}')
        self.responses = response.responses(camera_response)
        self._response = {side: None if r.is_linear else r for side, r in self.responses.items()}
        self.detector = MarkerDetector(roles, dictionary, refine_edges=refine_edges)
        self.roles = list(roles)
        self.full_frame_every = int(full_frame_every)
        self.tracks = {'left': Track(), 'right': Track()}
        self.stats = TrackerStats()
        self._cameras = {}  # side -> (camera_info key, PinholeCamera)

    def camera(self, side, info):
        """
        Return the :class:`PinholeCamera` of ``side``'s CameraInfo (a message or its fields).

        Rebuilt when any field a camera is built from changes; the tracks are then dropped,
        as their windows were in the old camera's pixels.
        """
        key = camera_info_key(info)
        if self._cameras.get(side, (None,))[0] != key:
            if side in self._cameras:
                self.reset()
            self._cameras[side] = (key, PinholeCamera.from_camera_info(info))
        return self._cameras[side][1]

    def process(self, image_left, image_right, camera_left, camera_right):
        """
        Return {role: (corners_left, corners_right)} for markers seen by both cameras.

        Images must match their camera's size; a mismatch raises ValueError (nothing from a
        half-checked pair is returned).
        """
        for name, img, cam in (('left', image_left, camera_left),
                               ('right', image_right, camera_right)):
            if img.shape[:2] != (cam.height, cam.width):
                raise ValueError(f'{name} image is {img.shape[1]}x{img.shape[0]} but its '
                                 f'camera_info says {cam.width}x{cam.height}')
        t0 = time.perf_counter()
        left, right = self.detector.finish([self._locate('left', image_left),
                                            self._locate('right', image_right)],
                                           [camera_left, camera_right])
        tracks = self.tracks
        tracks['left'].update(left)
        tracks['right'].update(right)
        if tracks['left'].since_full == tracks['right'].since_full == 0 and \
                self.full_frame_every > 2:
            # both images searched whole: the right camera's next whole search comes half a
            # period early, and from then on half a period from the left's, so that no pair
            # costs two whole-image searches (the pairs' latency tail) while both are tracked
            tracks['right'].since_full = self.full_frame_every // 2
        out = {}
        for role in self.roles:
            if role in left and role in right:
                out[role] = (left[role].corners, right[role].corners)
                self.stats.detections[role] = self.stats.detections.get(role, 0) + 1
            elif role in left or role in right:
                self.stats.one_camera[role] = self.stats.one_camera.get(role, 0) + 1
        self.stats.pairs += 1
        self.stats.rejected = dict(self.detector.rejected)
        self.stats.processing_s.append(time.perf_counter() - t0)
        del self.stats.processing_s[:-1000]
        return out, (left, right)

    def _locate(self, side, image):
        """Search one camera's image: in the windows when they can be used, else all of it."""
        track = self.tracks[side]
        windows = track.windows(self.roles) if track.since_full < self.full_frame_every - 1 \
            else None
        if windows is not None:
            found = self.detector.locate(image, windows, self._response[side],
                                         track.smallest_perimeter())
            if all(role in found.roles for role in self.roles):
                self.stats.count('window')
                track.since_full += 1
                return found
            self.stats.count('window_missed')  # lost in its window: it may have jumped
        self.stats.count('full')
        track.since_full = 0
        return self.detector.locate(image, response=self._response[side])

    def reset(self):
        """Forget the tracks: the next pair is searched in full (e.g. after a camera change)."""
        self.tracks = {'left': Track(), 'right': Track()}
