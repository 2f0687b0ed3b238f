"""
ArUco marker detection for the stereo tracker: detection, role binding, undistortion, checks.

``cv2.aruco.ArucoDetector`` finds the candidates, cornerSubPix refines them; an optional edge
refinement (:mod:`vision.edges`) then fits a straight line to each of the four outer edges in
undistorted coordinates (where edges are straight) and intersects them, which is several
times more accurate than corner windows on small markers. Corners come out undistorted (same
K, :mod:`vision.undistortion`), in ArUco order, as the features message of
:mod:`vcs_ibvs.topics` wants.

Both refinements, and the decoding of the marker's cells, model the image as linear in the
light. With a camera response other than linear (:mod:`vision.response`: a gamma, a tabulated
curve) the detector searches the image mapped back to linear intensity (8 bits), and the
pixels around the accepted quads are mapped again in float for both refinements.
"""

from dataclasses import dataclass
import math

import cv2
import numpy as np
from vcs_ibvs.vision.boxes import merge_overlapping
from vcs_ibvs.vision.edges import concatenated, NEXT, refine_views, side_lengths, view_spans
from vcs_ibvs.vision.families import subpixel_window
from vcs_ibvs.vision.render import DICTIONARIES
from vcs_ibvs.vision.undistortion import undistort

WINDOW_BORDER_PX = 8      # a window's quad this near the window's edge may be cut by it
WINDOW_CONTOUR_SHARE = 0.35  # of a tracked perimeter: < 1/2 (size halved) x 1/sqrt(2) (points)
LINEAR_MARGIN_PX = 12     # linearized beyond a quad: corner windows, edge profiles, iterations
SUBPIX_CRITERIA = (cv2.TERM_CRITERIA_MAX_ITER | cv2.TERM_CRITERIA_EPS, 30, 0.1)


@dataclass(frozen=True)
class Detection:
    """One accepted marker: id, role, raw (distorted) and undistorted corners, (4, 2) each."""

    marker_id: int
    role: str
    corners_raw: np.ndarray
    corners: np.ndarray


@dataclass(frozen=True)
class Located:
    """
    One image's accepted markers before the edge refinement (:meth:`MarkerDetector.locate`).

    ``source``: the pixels the refinements read (the image, or the light around the quads
    of a camera with a response), whose first pixel is the image pixel ``origin``; ``ids``
    the markers' ids, ``roles`` their roles and ``quads`` (Q, 4, 2) their sub-pixel corners
    in raw image pixels.
    """

    source: np.ndarray
    origin: np.ndarray
    ids: list
    roles: list
    quads: np.ndarray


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
        self.dictionary = cv2.aruco.getPredefinedDictionary(DICTIONARIES[dictionary])
        # candidates only: the corners are refined below on the whole image, so a window
        # (whose crop shifts every coordinate) gives the same corners as the whole image
        params = cv2.aruco.DetectorParameters()
        params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_NONE
        self.detector = cv2.aruco.ArucoDetector(self.dictionary, params)
        self.border_px = params.minDistanceToBorder
        # a window's own edges are not the image's: the image-border rule is applied after
        # and its size rules are relative to the searched image's size: a window is given the
        # whole image's smallest contour in pixels (windows are a tenth of the image across, so
        # their own rate would let the background's tiny contours through as candidates)
        self.window_params = cv2.aruco.DetectorParameters()
        self.window_params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_NONE
        self.window_params.minDistanceToBorder = 0
        self.window_detector = cv2.aruco.ArucoDetector(self.dictionary, self.window_params)
        self.min_contour_rate = params.minMarkerPerimeterRate
        self.min_perimeter_px = float(min_perimeter_px)
        self.max_perimeter_px = float(max_perimeter_px)
        self.min_side_ratio = float(min_side_ratio)
        self.refine_edges = bool(refine_edges)
        self.rejected = {}  # reason -> count, for diagnostics

    def detect(self, image, camera, windows=None, response=None):
        """
        Return {role: Detection} for the markers of the configured ids seen in ``image``.

        ``image`` is a mono8 or bgr8 numpy array; ``camera`` its :class:`PinholeCamera`.
        ``windows``: (x0, y0, x1, y1) pixel boxes to search instead of the whole image (the
        tracker's windows around the last quads; overlapping boxes are merged). A marker well
        inside a window gets the same corners as from the whole image: thresholding, contours
        and corner refinement only look near the marker. Unknown ids are ignored; an id seen
        twice is rejected (ambiguous). ``response``: the camera's
        :class:`~vcs_ibvs.vision.response.CameraResponse` (None: linear); the corners are
        refined in linear intensity, the pixels near the role quads mapped by it.
        """
        return self.finish([self.locate(image, windows, response)], [camera])[0]

    def locate(self, image, windows=None, response=None, marker_perimeter_px=0.0):
        """
        Return the image's accepted markers before their edges are refined (:class:`Located`).

        As :meth:`detect` up to the sub-pixel corners and the plausibility checks: which
        roles an image has is known here, so a caller can search again (the tracker's whole
        image after a window missed) before :meth:`finish` refines every image in one pass.
        ``marker_perimeter_px``: the smallest perimeter of the markers the windows look for
        (the tracker's last quads); contours of fewer than ``WINDOW_CONTOUR_SHARE`` of it
        points are not candidates there (a marker whose size halved, along a diagonal, has
        more), which skips the background's and the cells' small contours.
        """
        gray = to_gray8(image)
        linear = response is not None and not response.is_linear
        seen = {}
        for quad, marker_id in self._candidates(gray, windows,
                                                response.linearize8 if linear else None,
                                                marker_perimeter_px):
            if marker_id in self.roles:
                seen.setdefault(marker_id, []).append(quad)
        single = {i: quads[0] for i, quads in seen.items() if len(quads) == 1}
        source, origin = gray, np.zeros(2)
        if linear and single:
            source, origin = linear_image(gray, response, single.values())
        for marker_id, quads in seen.items():
            if len(quads) > 1:
                self._reject('duplicate id')
        if not single:
            return Located(source, origin, [], [], np.empty((0, 4, 2)))
        candidates = self._subpixel(source, np.array(list(single.values())), origin)
        ids, quads = [], []
        for marker_id, quad, reason in zip(single, candidates, self.reasons(candidates)):
            if reason:
                self._reject(reason)
                continue
            ids.append(marker_id)
            quads.append(quad)
        return Located(source, origin, ids, [self.roles[i] for i in ids],
                       np.array(quads).reshape(-1, 4, 2))

    def finish(self, located, cameras):
        """
        Return [{role: Detection}] of :meth:`locate`'s images, each seen by its camera.

        The corners of every image are undistorted and their edges refined in one pass
        (:func:`vision.edges.refine_views`): the same corners as image by image, at the numpy
        calls of one.
        """
        seen = [(where, camera) for where, camera in zip(located, cameras) if where.ids]
        if not seen:
            return [{} for _ in located]
        views = [(where.source, where.origin, camera, len(where.ids)) for where, camera in seen]
        raw = np.concatenate([where.quads for where, _ in seen])
        if self.refine_edges:  # the corners undistorted with the edge points, in one call
            undistorted, refined, ok = refine_views(views, raw)
            for (start, stop), (_, _, camera, _) in zip(view_spans(views), views):
                mine = slice(start, stop) if ok[start:stop].all() \
                    else np.flatnonzero(ok[start:stop]) + start
                if ok[mine].any():
                    undistorted[mine] = refined[mine]
                    raw[mine] = camera.distort_pixels(
                        undistorted[mine].reshape(-1, 2)).reshape(-1, 4, 2)
        else:
            undistorted = concatenated(
                [undistort(camera, raw[start:stop].reshape(-1, 2)).reshape(-1, 4, 2)
                 for (start, stop), (_, _, camera, _) in zip(view_spans(views), views)])
        out, q = [], 0
        for where in located:
            found = {}
            for marker_id, role in zip(where.ids, where.roles):
                found[role] = Detection(marker_id, role, raw[q], undistorted[q])
                q += 1
            out.append(found)
        return out

    def _find(self, gray, windows):
        """Yield ((4, 2) sub-pixel quad in image pixels, id) of every marker the detector finds."""
        for quad, marker_id in self._candidates(gray, windows):
            yield self._subpixel(gray, quad[None])[0], marker_id

    def _candidates(self, gray, windows, mapping=None, marker_perimeter_px=0.0):
        """
        Yield ((4, 2) candidate quad in image pixels, id) of every marker the detector finds.

        ``mapping``: applied to each searched box (the whole image, or each window) before the
        detector sees it, e.g. a response's 8-bit linearization: only the searched pixels.
        ``marker_perimeter_px``: as :meth:`locate`'s, in the windows only.
        """
        height, width = gray.shape
        if windows is None:
            boxes, detector = [(0, 0, gray.shape[1], gray.shape[0])], self.detector
        else:
            boxes, detector = merge_boxes(windows, gray.shape), self.window_detector
        b = self.border_px
        min_contour = max(int(self.min_contour_rate * max(height, width)),  # ArUco's, points
                          int(WINDOW_CONTOUR_SHARE * marker_perimeter_px))
        for x0, y0, x1, y1 in boxes:
            crop = gray[y0:y1, x0:x1]
            if windows is not None:
                self.window_params.minMarkerPerimeterRate = (min_contour + 0.5) / max(crop.shape)
                detector.setDetectorParameters(self.window_params)
            corners, ids, _ = detector.detectMarkers(crop if mapping is None else mapping(crop))
            if ids is None:
                continue
            offset = np.float32((x0, y0))
            for quad, marker_id in zip(corners, ids.ravel().tolist()):
                quad = quad.reshape(4, 2) + offset
                xs, ys = zip(*quad.tolist())  # four corners: Python floats
                low_x, low_y, high_x, high_y = min(xs), min(ys), max(xs), max(ys)
                if windows is not None and (
                        min(low_x - x0, low_y - y0) < WINDOW_BORDER_PX
                        or high_x > x1 - 1 - WINDOW_BORDER_PX
                        or high_y > y1 - 1 - WINDOW_BORDER_PX):
                    continue  # cut by the window's edge: a false quad; the whole image decides
                if (min(low_x, low_y) < b or high_x > width - 1 - b
                        or high_y > height - 1 - b):
                    continue  # the detector's own rule, on the image (not the window) border
                yield quad, marker_id

    def _subpixel(self, gray, quads, origin=None):
        """
        Return candidates (Q, 4, 2) refined as ArUco's CORNER_REFINE_SUBPIX does, (Q, 4, 2).

        cornerSubPix on the whole image, so the result does not depend on where the candidate
        was found, with the window of a 4x4 marker of the same size in pixels (ArUco's half a
        module would give small AprilTags, 8 modules across, too small a window). Each corner
        is refined on its own, so the quads of one window size go in one call. ``origin``:
        the image pixel of ``gray``'s first pixel when it is a part of the image
        (:func:`linear_image`).
        """
        quads = np.asarray(quads, float)
        shifted = origin is not None and origin.any()
        start = np.ascontiguousarray(quads - origin if shifted else quads, np.float32)
        sizes = [subpixel_window(sum(side_lengths(quad)) / 4) for quad in quads.tolist()]
        if len(set(sizes)) == 1:  # one window size: one call, no indexing
            refined = cv2.cornerSubPix(gray, start.reshape(-1, 1, 2), (sizes[0], sizes[0]),
                                       (-1, -1), SUBPIX_CRITERIA).reshape(quads.shape)
            return refined + origin if shifted else refined.astype(float)
        refined = np.empty(quads.shape)
        for win in set(sizes):
            members = [q for q, size in enumerate(sizes) if size == win]
            corners = cv2.cornerSubPix(gray, start[members].reshape(-1, 1, 2), (win, win),
                                       (-1, -1), SUBPIX_CRITERIA)
            refined[members] = corners.reshape(-1, 4, 2)
        return refined + origin if shifted else refined

    def implausible(self, quad):
        """Return why a quad is rejected (size, shape), or '' when it is plausible."""
        return self.reasons(np.asarray(quad, float)[None])[0]

    def reasons(self, quads):
        """
        Return, for each of the (Q, 4, 2) quads, why it is rejected or '' (implausible).

        On Python floats: for a few quads of four corners, faster than numpy's calls.
        """
        out = []
        for quad in np.asarray(quads, float).tolist():
            edges = [(quad[k][0] - quad[NEXT[k]][0], quad[k][1] - quad[NEXT[k]][1])
                     for k in range(4)]
            sides = side_lengths(quad)
            perimeter = sum(sides)
            turns = [edges[k][0] * edges[NEXT[k]][1] - edges[k][1] * edges[NEXT[k]][0]
                     for k in range(4)]
            out.append('too small' if perimeter < self.min_perimeter_px
                       else 'too large' if perimeter > self.max_perimeter_px
                       else 'degenerate shape' if min(sides) < self.min_side_ratio * max(sides)
                       else '' if all(t > 0 for t in turns) or all(t < 0 for t in turns)
                       else 'not convex')
        return out

    def _reject(self, reason):
        self.rejected[reason] = self.rejected.get(reason, 0) + 1


def to_gray8(image):
    """Return a mono8 view of a mono8, mono16 or bgr8 image (the detector takes 8 bits)."""
    gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    if gray.dtype != np.uint8:
        gray = (gray.astype(np.float64) * (255.0 / np.iinfo(gray.dtype).max)).round()
        gray = gray.astype(np.uint8)
    return gray


def linear_image(gray, response, quads, margin=LINEAR_MARGIN_PX):
    """
    Return (the light of ``gray`` around ``quads``, float32, and its origin: image pixel (x, y)).

    Only the box around the (4, 2) quads (``margin`` px beyond them) is mapped by
    ``response.lut``, which is all the corner and edge refinements read: as the whole image
    mapped for them, at the cost of the markers' pixels, and independent of the search windows.
    """
    quads = np.asarray(list(quads), float).reshape(-1, 2)
    (x0, y0, x1, y1), = merge_boxes([(*(quads.min(axis=0) - margin),
                                      *(quads.max(axis=0) + margin + 1))], gray.shape)
    return response.linearize(gray[y0:y1, x0:x1]), np.array([x0, y0], float)


def merge_boxes(boxes, shape):
    """
    Return (x0, y0, x1, y1) integer boxes clipped to an image of ``shape``, overlaps merged.

    Overlapping windows become their bounding box, so no marker is found twice.
    """
    height, width = shape[:2]
    return merge_overlapping(
        (max(math.floor(b[0]), 0), max(math.floor(b[1]), 0),
         min(math.ceil(b[2]), width), min(math.ceil(b[3]), height)) for b in boxes)
