"""
ArUco marker detection for the stereo tracker: detection, role binding, undistortion, checks.

``cv2.aruco.ArucoDetector`` finds the candidates, cornerSubPix refines them; an optional edge
refinement then fits a straight line to each of the four outer edges in undistorted
coordinates (where edges are straight) and intersects them, which is several times more
accurate than corner windows on small markers. Corners come out undistorted (same K), in
ArUco order, as the features message of :mod:`vcs_ibvs.topics` wants.

Both refinements, and the decoding of the marker's cells, model the image as linear in the
light. With a camera response other than linear (:mod:`vision.response`: a gamma, a tabulated
curve) the detector searches the image mapped back to linear intensity (8 bits), and the
pixels around the accepted quads are mapped again in float for both refinements.
"""

from dataclasses import dataclass
import functools
import math

import cv2
import numpy as np
from vcs_ibvs.core.camera import PinholeCamera
from vcs_ibvs.vision.boxes import merge_overlapping
from vcs_ibvs.vision.families import subpixel_window
from vcs_ibvs.vision.render import DICTIONARIES

MAX_EDGE_RESIDUAL = 0.2  # px, RMS distance of the edge points from their fitted line
MAX_SHIFT = 0.75         # px, largest move of a refined corner from the detector's corner
WINDOW_BORDER_PX = 8      # a window's quad this near the window's edge may be cut by it
LINEAR_MARGIN_PX = 12     # linearized beyond a quad: corner windows, edge profiles, iterations
SUBPIX_CRITERIA = (cv2.TERM_CRITERIA_MAX_ITER | cv2.TERM_CRITERIA_EPS, 30, 0.1)
UNDISTORT_ITERATIONS = 14  # OpenCV's fixed point, before the camera's check (undistort)
SETTLE_SPARE = 2           # iterations fewer that must already settle a camera's image grid
SETTLE_GRID_PX = 4         # the grid's spacing, and how far it reaches beyond the image
SETTLE_MARGIN_PX = 8
SETTLE_TOLERANCE_PX = 1e-10
NEXT = [1, 2, 3, 0]      # corner k's neighbours along the quad (cheaper than np.roll)
PREVIOUS = [3, 0, 1, 2]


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

    def locate(self, image, windows=None, response=None):
        """
        Return the image's accepted markers before their edges are refined (:class:`Located`).

        As :meth:`detect` up to the sub-pixel corners and the plausibility checks: which
        roles an image has is known here, so a caller can search again (the tracker's whole
        image after a window missed) before :meth:`finish` refines every image in one pass.
        """
        gray = to_gray8(image)
        linear = response is not None and not response.is_linear
        seen = {}
        for quad, marker_id in self._candidates(gray, windows,
                                                response.linearize8 if linear else None):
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
        (:func:`_refine`): the same corners as image by image, at the numpy calls of one.
        """
        seen = [(where, camera) for where, camera in zip(located, cameras) if where.ids]
        if not seen:
            return [{} for _ in located]
        views = [(where.source, where.origin, camera, len(where.ids)) for where, camera in seen]
        raw = np.concatenate([where.quads for where, _ in seen])
        if self.refine_edges:  # the corners undistorted with the edge points, in one call
            undistorted, refined, ok = _refine(views, raw)
            for (start, stop), (_, _, camera, _) in zip(_spans(views), views):
                mine = np.flatnonzero(ok[start:stop]) + start
                if len(mine):
                    undistorted[mine] = refined[mine]
                    raw[mine] = camera.distort_pixels(
                        undistorted[mine].reshape(-1, 2)).reshape(-1, 4, 2)
        else:
            undistorted = _stack(
                [undistort(camera, raw[start:stop].reshape(-1, 2)).reshape(-1, 4, 2)
                 for (start, stop), (_, _, camera, _) in zip(_spans(views), views)])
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

    def _candidates(self, gray, windows, mapping=None):
        """
        Yield ((4, 2) candidate quad in image pixels, id) of every marker the detector finds.

        ``mapping``: applied to each searched box (the whole image, or each window) before the
        detector sees it, e.g. a response's 8-bit linearization: only the searched pixels.
        """
        height, width = gray.shape
        if windows is None:
            boxes, detector = [(0, 0, gray.shape[1], gray.shape[0])], self.detector
        else:
            boxes, detector = merge_boxes(windows, gray.shape), self.window_detector
        b = self.border_px
        min_contour = int(self.min_contour_rate * max(height, width))  # ArUco's, in points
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
                (low_x, low_y), (high_x, high_y) = (quad.min(axis=0).tolist(),
                                                    quad.max(axis=0).tolist())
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
        sizes = [subpixel_window(sum(_sides(quad)) / 4) for quad in quads.tolist()]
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
            sides = _sides(quad)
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
        (max(int(np.floor(b[0])), 0), max(int(np.floor(b[1])), 0),
         min(int(np.ceil(b[2])), width), min(int(np.ceil(b[3])), height)) for b in boxes)


def undistort(camera, uv):
    """
    Return ``camera.undistort_pixels(uv)`` for (N, 2) pixels, started from OpenCV's fixed point.

    OpenCV's iteration runs in C; the camera's Newton steps then give the same pixels as its
    own fixed point would (the core stays free of OpenCV), in a fraction of the time. Where
    :func:`opencv_settles` has shown, once per camera, that OpenCV's iterations leave nothing
    for Newton (every pixel of the shipped rigs), OpenCV's pixels are the result; any other
    pixel goes through the camera's check and Newton's steps.
    """
    uv = np.ascontiguousarray(uv, float).reshape(-1, 2)
    start = _opencv_undistort(camera, uv, UNDISTORT_ITERATIONS)
    box = opencv_settles(camera.K.tobytes(), camera.dist.tobytes(), camera.distortion_model,
                         camera.width, camera.height)
    if box is None:
        return camera.undistort_pixels(uv, start)
    x, y = uv[:, 0], uv[:, 1]
    outside = (x < box[0]) | (x > box[2]) | (y < box[1]) | (y > box[3])
    if outside.any():
        start[outside] = camera.undistort_pixels(uv[outside], start[outside])
    return start


def _opencv_undistort(camera, uv, iterations):
    """Return OpenCV's fixed point after ``iterations``, as pixels of K, (N, 2)."""
    return cv2.undistortPoints(uv.reshape(-1, 1, 2), camera.K, camera.dist, None, camera.K,
                               None, (cv2.TERM_CRITERIA_COUNT, iterations, 0.0)).reshape(-1, 2)


@functools.lru_cache(maxsize=16)
def opencv_settles(K, dist, model, width, height):
    """
    Return the pixel box (x0, y0, x1, y1) where OpenCV's fixed point is the camera's, or None.

    The camera is given by its parameters (the bytes of K and of the distortion, as float64,
    model and size), so cameras built again from the same CameraInfo share the answer.

    Checked once per camera on a grid of every ``SETTLE_GRID_PX``-th pixel of the image and
    ``SETTLE_MARGIN_PX`` beyond it (edge samples of a quad at the image's border): with
    ``SETTLE_SPARE`` iterations fewer than :func:`undistort` runs, OpenCV's pixels must be
    within ``SETTLE_TOLERANCE_PX`` of the camera's own undistortion (its check and Newton).
    Each spare iteration shrinks the error by the distortion's contraction (well below 1 where
    the grid settles), so between the grid's points the error is far below the tolerance.
    None: the camera's distortion is too strong for that; every pixel is then checked.
    """
    camera = PinholeCamera(np.frombuffer(K).reshape(3, 3), width, height, np.frombuffer(dist),
                           model)
    m, step = SETTLE_MARGIN_PX, SETTLE_GRID_PX
    xs = np.arange(-m, camera.width - 1 + m + step, step, dtype=float)
    ys = np.arange(-m, camera.height - 1 + m + step, step, dtype=float)
    grid = np.stack(np.meshgrid(xs, ys), axis=-1).reshape(-1, 2)
    start = _opencv_undistort(camera, grid, UNDISTORT_ITERATIONS - SETTLE_SPARE)
    if not np.abs(camera.undistort_pixels(grid, start) - start).max() <= SETTLE_TOLERANCE_PX:
        return None
    return (-m, -m, camera.width - 1 + m, camera.height - 1 + m)


def refine_corners(gray, camera, quads_raw, quads_undistorted, samples=24, step=0.25,
                   origin=None):
    """
    Return undistorted corners from lines fitted to the outer edges of every quad, or None each.

    ``gray`` is the image in linear intensity (8-bit codes of a linear camera, or the float32
    light of :func:`linear_image`, whose first pixel is the image pixel ``origin``): the edge
    model is a blurred step in the light.
    ``quads_raw`` / ``quads_undistorted`` are (Q, 4, 2): all markers of one image at once.
    Along each edge (away from the corners) the intensity profile across the edge is sampled
    in the raw image; the centroid of its gradient magnitude is the edge point. All edge
    points of all quads are undistorted in one call and a total-least-squares line is fitted
    per edge; neighbouring lines meet at the corners. An entry is ``None`` (keep the
    detector's corners) when an edge has too little contrast, its points do not lie on a
    line, or the result strays from the detector's corners.
    """
    quads_raw = np.asarray(quads_raw, float).reshape(-1, 4, 2)
    if not len(quads_raw):
        return []
    origin = np.zeros(2) if origin is None else np.asarray(origin, float)
    _, corners, ok = _refine([(gray, origin, camera, len(quads_raw))], quads_raw,
                             np.asarray(quads_undistorted, float).reshape(-1, 4, 2), samples,
                             step)
    return [corners[q] if ok[q] else None for q in range(len(quads_raw))]


def _spans(views):
    """Return each view's (start, stop) among the quads of all views, in order."""
    spans, start = [], 0
    for view in views:
        spans.append((start, start + view[3]))
        start += view[3]
    return spans


def _refine(views, quads_raw, quads_undistorted=None, samples=24, step=0.25):
    """
    Return (undistorted quads, refined corners, which are refined) for (Q, 4, 2) ``quads_raw``.

    As :func:`refine_corners`, for the quads of several images at once: ``views`` are
    (pixels, their origin, camera, number of quads) per image, the quads of each in order;
    every step but the sampling of an image and the undistortion by its camera is one numpy
    pass over all of them, and no quad's result depends on another's. ``quads_undistorted``
    None: the quads are undistorted here in the edge points' call, and the sampling width
    taken from OpenCV's undistortion of them (within 1e-12 px of the camera's on the shipped
    rigs; the width is 7 % of a side).
    """
    count = len(quads_raw)
    spans = _spans(views)
    given = quads_undistorted is not None
    if not given:
        quads_undistorted = _stack([_opencv_undistort(
            camera, quads_raw[start:stop].reshape(-1, 2), UNDISTORT_ITERATIONS).reshape(-1, 4, 2)
            for (start, stop), (_, _, camera, _) in zip(spans, views)])
    half = [min(max(0.07 * min(_sides(quad)), 1.0), 3.0)  # stay inside the black border cell
            for quad in quads_undistorted.tolist()]
    points, good = _edge_points(views, spans, quads_raw, profile_offsets(half, step), samples)
    edge_ok = good.sum(axis=2) >= samples // 2
    if given:
        undistorted = _stack([undistort(camera, points[start:stop].reshape(-1, 2))
                              for (start, stop), (_, _, camera, _) in zip(spans, views)])
    else:
        both = [undistort(camera, np.concatenate([quads_raw[start:stop].reshape(-1, 2),
                                                  points[start:stop].reshape(-1, 2)]))
                for (start, stop), (_, _, camera, _) in zip(spans, views)]
        quads_undistorted = _stack([b[:4 * (stop - start)] for b, (start, stop)
                                    in zip(both, spans)]).reshape(-1, 4, 2)
        undistorted = _stack([b[4 * (stop - start):] for b, (start, stop) in zip(both, spans)])
    undistorted = undistorted.reshape(points.shape)
    lines, residual = _fit_lines(undistorted, good)
    corners = _intersect(lines[:, PREVIOUS], lines)
    shift = np.abs(corners - quads_undistorted).reshape(count, -1).max(axis=1)  # NaN: not <=
    ok = (edge_ok.all(axis=1) & (residual <= MAX_EDGE_RESIDUAL).all(axis=1)
          & (shift <= MAX_SHIFT))
    return quads_undistorted, corners, ok


def _stack(arrays):
    """Return the arrays concatenated along their first axis (one array: itself)."""
    return arrays[0] if len(arrays) == 1 else np.concatenate(arrays)


def profile_offsets(half, step):
    """
    Return (Q, M) sample offsets across the edges, ``-half .. half`` in ``step`` per quad.

    Quads with fewer offsets (a narrower ``half``) repeat their last one: a profile sampled
    twice at one point has a zero difference there, which adds nothing to its edge point, so
    every quad of an image is sampled in one pass.
    """
    rows = [_offsets(h, step) for h in np.asarray(half, float).tolist()]
    if len(rows) == 1 or all(row is rows[0] for row in rows):
        return np.broadcast_to(rows[0], (len(rows), len(rows[0])))
    out = np.empty((len(rows), max(len(r) for r in rows)))
    for q, row in enumerate(rows):
        out[q, :len(row)], out[q, len(row):] = row, row[-1]
    return out


@functools.lru_cache(maxsize=64)
def _offsets(half, step):
    """Return ``-half .. half`` in ``step`` (read only: shared by every call of one width)."""
    out = np.arange(-half, half + 1e-9, step)
    out.flags.writeable = False
    return out


def _sides(quad):
    """Return the four side lengths of a quad given as a list of (x, y), on Python floats."""
    (ax, ay), (bx, by), (cx, cy), (dx, dy) = quad
    return [math.sqrt((ax - bx) * (ax - bx) + (ay - by) * (ay - by)),
            math.sqrt((bx - cx) * (bx - cx) + (by - cy) * (by - cy)),
            math.sqrt((cx - dx) * (cx - dx) + (cy - dy) * (cy - dy)),
            math.sqrt((dx - ax) * (dx - ax) + (dy - ay) * (dy - ay))]


def _lengths(vectors):
    """Return the lengths of (..., 2) vectors (as np.linalg.norm on the last axis)."""
    return np.sqrt((vectors * vectors).sum(axis=-1))


@functools.lru_cache(maxsize=8)
def _along(samples):
    """Return where the ``samples`` profiles cross an edge: 15 % to 85 % of its length."""
    return np.linspace(0.15, 0.85, samples)


def _edge_points(views, spans, quads, offsets, samples):
    """
    Return the edge points (Q, 4, S, 2) in raw pixels and which are usable (Q, 4, S).

    Each edge is crossed by ``samples`` profiles at ``offsets`` (Q, M) along its normal; the
    centroid of the profile's |gradient| moves linearly with the edge's sub-pixel position
    under linear interpolation (a squared weight would snap it to pixel centres). x and y
    are kept apart: (Q, 4, S, M) arrays with contiguous rows, not a trailing axis of 2.
    ``views`` / ``spans``: each image's pixels and origin (:func:`_refine`), and its quads.
    """
    edge = quads[:, NEXT] - quads
    length = _lengths(edge)
    nx, ny = -edge[..., 1] / length, edge[..., 0] / length  # the normal, to the left
    along = _along(samples)
    bx = quads[..., 0, None] + along * edge[..., 0, None]   # (Q, 4, S)
    by = quads[..., 1, None] + along * edge[..., 1, None]
    sx, sy = bx, by
    if any(view[1].any() for view in views):  # in the pixels of each image's source
        origin = np.repeat([view[1] for view in views], [view[3] for view in views], axis=0)
        sx, sy = bx - origin[:, 0, None, None], by - origin[:, 1, None, None]
    across = offsets[:, None, None, :]
    x = sx[..., None] + across * nx[:, :, None, None]
    y = sy[..., None] + across * ny[:, :, None, None]
    profile = _stack([_bilinear(view[0], x[start:stop], y[start:stop])
                      for view, (start, stop) in zip(views, spans) if stop > start])
    weight = np.abs(profile[..., 1:] - profile[..., :-1])
    total = weight.sum(axis=-1)
    good = (total > 0) & (np.abs(profile[..., -1] - profile[..., 0]) > 20.0)
    mid = 0.5 * (offsets[:, 1:] + offsets[:, :-1])
    shift = np.where(good, (weight @ mid[:, None, :, None])[..., 0]
                     / np.where(good, total, 1.0), 0.0)
    return np.stack([bx + shift * nx[..., None], by + shift * ny[..., None]], axis=-1), good


def _sample(img, pts):
    """Bilinear samples of an image at (..., 2) pixel positions (x, y), edge-clamped, float."""
    return _bilinear(img, pts[..., 0], pts[..., 1])


def _bilinear(img, x, y):
    """Bilinear samples of an image at pixel positions ``x``, ``y`` (same shape), edge-clamped."""
    height, width = img.shape
    x = np.minimum(np.maximum(x, 0.0), width - 1.001)
    y = np.minimum(np.maximum(y, 0.0), height - 1.001)
    x0, y0 = x.astype(np.intp), y.astype(np.intp)  # floor: both are >= 0
    fx, fy = x - x0, y - y0
    gx = 1 - fx
    flat = img.ravel()
    at = y0 * width + x0
    top = flat.take(at) * gx + flat.take(at + 1) * fx
    at += width
    bottom = flat.take(at) * gx + flat.take(at + 1) * fx
    return top * (1 - fy) + bottom * fy


def _fit_lines(points, mask):
    """
    Return total-least-squares lines (..., 3), a x + b y + c = 0, and their RMS residuals.

    ``points`` (..., N, 2) with ``mask`` (..., N) choosing the points of each line: the normal
    is the scatter matrix's eigenvector of the smallest eigenvalue, whose square root over
    sqrt(N) is the RMS distance of the points from the line; both in closed form for the 2x2
    matrix (the line's direction at half the angle of (sxx - syy, 2 sxy)).
    """
    w = mask.astype(float)
    n = np.maximum(w.sum(axis=-1), 1.0)
    x, y = points[..., 0], points[..., 1]
    cx, cy = (x * w).sum(axis=-1) / n, (y * w).sum(axis=-1) / n
    dx, dy = (x - cx[..., None]) * w, (y - cy[..., None]) * w
    sxx, syy, sxy = (dx * dx).sum(axis=-1), (dy * dy).sum(axis=-1), (dx * dy).sum(axis=-1)
    half_gap = np.hypot(0.5 * (sxx - syy), sxy)
    smallest = 0.5 * (sxx + syy) - half_gap
    angle = 0.5 * np.arctan2(2.0 * sxy, sxx - syy)
    a, b = -np.sin(angle), np.cos(angle)
    residual = np.sqrt(np.maximum(smallest, 0.0) / n)
    return np.stack([a, b, -(a * cx + b * cy)], axis=-1), residual


def _intersect(l1, l2):
    """Return the intersection points (..., 2) of lines (..., 3); NaN for parallel lines."""
    a1, b1, c1 = l1[..., 0], l1[..., 1], l1[..., 2]
    a2, b2, c2 = l2[..., 0], l2[..., 1], l2[..., 2]
    w = a1 * b2 - b1 * a2
    meet = np.abs(w) > 1e-12
    w = np.where(meet, w, np.nan)
    return np.stack([(b1 * c2 - c1 * b2) / w, (c1 * a2 - a1 * c2) / w], axis=-1)
