"""
The stereo tracker's work, without ROS: a stereo pair of images in, role features out.

A marker's features are published only when both cameras see it (DESIGN.md section 3);
every frame's outcome is counted so the node can report detection rates and drops.
"""

from dataclasses import dataclass, field
import time

import numpy as np
from vcs_ibvs.vision.markers import MarkerDetector


@dataclass
class TrackerStats:
    """Counters for diagnostics."""

    pairs: int = 0
    detections: dict = field(default_factory=dict)   # role -> pairs with both views
    one_camera: dict = field(default_factory=dict)   # role -> pairs with one view only
    rejected: dict = field(default_factory=dict)     # reason -> count
    processing_s: list = field(default_factory=list)

    def processing_ms(self):
        """Return (median, max) processing time per pair in milliseconds."""
        if not self.processing_s:
            return (0.0, 0.0)
        t = np.array(self.processing_s[-500:]) * 1e3
        return float(np.median(t)), float(t.max())


class StereoTracker:
    """Detect the role markers in a stereo pair and return their undistorted corners."""

    def __init__(self, roles, dictionary='DICT_4X4_50', refine_edges=True):
        self.detector = MarkerDetector(roles, dictionary, refine_edges=refine_edges)
        self.roles = list(roles)
        self.stats = TrackerStats()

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
        left = self.detector.detect(image_left, camera_left)
        right = self.detector.detect(image_right, camera_right)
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
