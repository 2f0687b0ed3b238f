"""
ArUco marker detection for the stereo tracker: detection, role binding, undistortion, checks.

``cv2.aruco.ArucoDetector`` (sub-pixel corner refinement) finds the markers; an optional edge
refinement then fits a straight line to each of the four outer edges in undistorted
coordinates (where edges are straight) and intersects them, which is several times more
accurate than corner windows on small markers. Corners come out undistorted (same K), in
ArUco order, as DESIGN.md's feature message wants.
"""

from dataclasses import dataclass

import cv2
import numpy as np
from vcs_ibvs.vision.render import DICTIONARIES

MAX_EDGE_RESIDUAL = 0.2  # px, RMS distance of the edge points from their fitted line
MAX_SHIFT = 0.75         # px, largest move of a refined corner from the detector's corner


@dataclass(frozen=True)
class Detection:
    """One accepted marker: id, role, raw (distorted) and undistorted corners, (4, 2) each."""

    marker_id: int
    role: str
    corners_raw: np.ndarray
    corners: np.ndarray


class MarkerDetector:
    """
    Detect ArUco markers bound to roles, e.g. ``{'end_effector': 1, 'target': 2}``.

    ``min_perimeter_px`` / ``max_perimeter_px`` reject wrong-size quads; quads that are not
    convex, have a side shorter than ``min_side_ratio`` of the longest, or appear twice are
    rejected as implausible. ``refine_edges`` enables the edge-line refinement.
    """

    def __init__(self, roles, dictionary='DICT_4X4_50', min_perimeter_px=40.0,
                 max_perimeter_px=4000.0, min_side_ratio=0.2, refine_edges=True):
        if dictionary not in DICTIONARIES:
            raise ValueError(f'unknown ArUco dictionary {dictionary!r}')
        ids = list(roles.values())
        if len(set(ids)) != len(ids):
            raise ValueError(f'two roles share a marker id: {roles}')
        self.roles = {int(i): str(r) for r, i in roles.items()}
        params = cv2.aruco.DetectorParameters()
        params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
        params.cornerRefinementWinSize = 3
        params.relativeCornerRefinmentWinSize = 0.5
        self.detector = cv2.aruco.ArucoDetector(
            cv2.aruco.getPredefinedDictionary(DICTIONARIES[dictionary]), params)
        self.min_perimeter_px = float(min_perimeter_px)
        self.max_perimeter_px = float(max_perimeter_px)
        self.min_side_ratio = float(min_side_ratio)
        self.refine_edges = bool(refine_edges)
        self.rejected = {}  # reason -> count, for diagnostics

    def detect(self, image, camera):
        """
        Return {role: Detection} for the markers of the configured ids seen in ``image``.

        ``image`` is a mono8 or bgr8 numpy array; ``camera`` its :class:`PinholeCamera`.
        Unknown ids are ignored; an id seen twice is rejected (ambiguous).
        """
        gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        if gray.dtype != np.uint8:  # mono16: the detector takes 8-bit images
            gray = (gray.astype(np.float64) * (255.0 / np.iinfo(gray.dtype).max)).round()
            gray = gray.astype(np.uint8)
        corners, ids, _ = self.detector.detectMarkers(gray)
        found = {}
        if ids is None:
            return found
        seen = {}
        for quad, marker_id in zip(corners, ids.ravel()):
            seen.setdefault(int(marker_id), []).append(quad.reshape(4, 2).astype(float))
        for marker_id, quads in seen.items():
            role = self.roles.get(marker_id)
            if role is None:
                continue
            if len(quads) > 1:
                self._reject('duplicate id')
                continue
            quad = quads[0]
            reason = self.implausible(quad)
            if reason:
                self._reject(reason)
                continue
            undistorted = camera.undistort_pixels(quad)
            if self.refine_edges:
                refined = refine_corners(gray, camera, quad, undistorted)
                if refined is not None:
                    undistorted = refined
                    quad = camera.distort_pixels(refined)
            found[role] = Detection(marker_id, role, quad, undistorted)
        return found

    def implausible(self, quad):
        """Return why a quad is rejected (size, shape), or '' when it is plausible."""
        sides = np.linalg.norm(quad - np.roll(quad, -1, axis=0), axis=1)
        perimeter = sides.sum()
        if perimeter < self.min_perimeter_px:
            return 'too small'
        if perimeter > self.max_perimeter_px:
            return 'too large'
        if sides.min() < self.min_side_ratio * sides.max():
            return 'degenerate shape'
        e = np.roll(quad, -1, axis=0) - quad
        turn = e[:, 0] * np.roll(e, -1, axis=0)[:, 1] - e[:, 1] * np.roll(e, -1, axis=0)[:, 0]
        if not (np.all(turn > 0) or np.all(turn < 0)):
            return 'not convex'
        return ''

    def _reject(self, reason):
        self.rejected[reason] = self.rejected.get(reason, 0) + 1


def refine_corners(gray, camera, quad_raw, quad_undistorted, samples=24, step=0.25):
    """
    Return undistorted corners from lines fitted to the four outer edges, or None.

    Along each edge (away from the corners) the intensity profile across the edge is sampled
    in the raw image; the centroid of its gradient magnitude is the edge point. The points are
    undistorted and a total-least-squares line is fitted per edge; neighbouring lines meet at
    the corners. ``None`` (keep the detector's corners) when an edge has too little contrast,
    its points do not lie on a line, or the result strays from the detector's corners.
    """
    img = gray.astype(np.float64)
    side = np.linalg.norm(quad_undistorted - np.roll(quad_undistorted, -1, axis=0), axis=1)
    half = float(np.clip(0.07 * side.min(), 1.0, 3.0))  # stay inside the black border cell
    offsets = np.arange(-half, half + 1e-9, step)
    lines = []
    for k in range(4):
        a, b = quad_raw[k], quad_raw[(k + 1) % 4]
        direction = (b - a) / np.linalg.norm(b - a)
        normal = np.array([-direction[1], direction[0]])
        along = np.linspace(0.15, 0.85, samples)
        base = a + along[:, None] * (b - a)
        pts = base[:, None, :] + offsets[None, :, None] * normal
        profile = _sample(img, pts)
        # the centroid of |gradient|: with linear interpolation between pixels it moves
        # linearly with the edge's sub-pixel position (a squared weight would snap it to
        # pixel centres)
        weight = np.abs(np.diff(profile, axis=1))
        total = weight.sum(axis=1)
        contrast = np.abs(profile[:, -1] - profile[:, 0])
        good = (total > 0) & (contrast > 20.0)
        if good.sum() < samples // 2:
            return None
        mid = 0.5 * (offsets[1:] + offsets[:-1])
        shift = (weight[good] @ mid) / total[good]
        edge = base[good] + shift[:, None] * normal
        line, residual = _fit_line(camera.undistort_pixels(edge))
        if residual > MAX_EDGE_RESIDUAL:
            return None
        lines.append(line)
    corners = np.array([_intersect(lines[(k - 1) % 4], lines[k]) for k in range(4)])
    if not np.all(np.isfinite(corners)) or np.abs(corners - quad_undistorted).max() > MAX_SHIFT:
        return None
    return corners


def _sample(img, pts):
    """Bilinear samples of a float image at (..., 2) pixel positions (x, y), edge-clamped."""
    x = np.clip(pts[..., 0], 0, img.shape[1] - 1.001)
    y = np.clip(pts[..., 1], 0, img.shape[0] - 1.001)
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    fx, fy = x - x0, y - y0
    top = img[y0, x0] * (1 - fx) + img[y0, x0 + 1] * fx
    bottom = img[y0 + 1, x0] * (1 - fx) + img[y0 + 1, x0 + 1] * fx
    return top * (1 - fy) + bottom * fy


def _fit_line(points):
    """Return the total-least-squares line (a, b, c) of a x + b y + c = 0 and its RMS residual."""
    center = points.mean(axis=0)
    _, sv, vt = np.linalg.svd(points - center)
    normal = vt[-1]
    return np.array([normal[0], normal[1], -normal @ center]), sv[-1] / np.sqrt(len(points))


def _intersect(l1, l2):
    p = np.cross(l1, l2)
    return p[:2] / p[2] if abs(p[2]) > 1e-12 else np.array([np.nan, np.nan])
