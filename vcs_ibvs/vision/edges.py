"""
Edge-line refinement of marker corners: straight edges fitted where edges are straight.

Along each outer edge of a quad the intensity profile across the edge is sampled in the raw
image; the centroid of its gradient magnitude is the edge point. The edge points are
undistorted, a total-least-squares line is fitted per edge and neighbouring lines meet at
the corners: several times more accurate than corner windows on small markers. The quads
of several images are refined in one numpy pass (:func:`refine_views`).
"""

import functools
import math

import numpy as np
from vcs_ibvs.vision.undistortion import opencv_undistort, undistort, UNDISTORT_ITERATIONS

MAX_EDGE_RESIDUAL = 0.2  # px, RMS distance of the edge points from their fitted line
MAX_SHIFT = 0.75         # px, largest move of a refined corner from the detector's corner
NEXT = [1, 2, 3, 0]      # corner k's neighbours along the quad (cheaper than np.roll)
PREVIOUS = [3, 0, 1, 2]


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
    _, corners, ok = refine_views([(gray, origin, camera, len(quads_raw))], quads_raw,
                                  np.asarray(quads_undistorted, float).reshape(-1, 4, 2),
                                  samples, step)
    return [corners[q] if ok[q] else None for q in range(len(quads_raw))]


def view_spans(views):
    """Return each view's (start, stop) among the quads of all views, in order."""
    spans, start = [], 0
    for view in views:
        spans.append((start, start + view[3]))
        start += view[3]
    return spans


def refine_views(views, quads_raw, quads_undistorted=None, samples=24, step=0.25):
    """
    Return (undistorted quads, refined corners, which are refined) for (Q, 4, 2) ``quads_raw``.

    As :func:`refine_corners`, for the quads of several images at once: ``views`` are
    (pixels, their origin, camera, number of quads, at least one) per image, in the order of
    their quads; every step but the sampling of an image and the undistortion by its camera
    is one numpy pass over all of them, and no quad's result depends on another's.
    ``quads_undistorted`` None: the quads are undistorted here in the edge points' call, and
    the sampling width taken from OpenCV's undistortion of them (within 1e-12 px of the
    camera's on the shipped rigs; the width is 7 % of a side).
    """
    count = len(quads_raw)
    spans = view_spans(views)
    given = quads_undistorted is not None
    if not given:
        quads_undistorted = concatenated([opencv_undistort(
            camera, quads_raw[start:stop].reshape(-1, 2), UNDISTORT_ITERATIONS).reshape(-1, 4, 2)
            for (start, stop), (_, _, camera, _) in zip(spans, views)])
    half = [min(max(0.07 * min(side_lengths(quad)), 1.0), 3.0)  # stay inside the black border cell
            for quad in quads_undistorted.tolist()]
    points, good = _edge_points(views, spans, quads_raw, profile_offsets(half, step), samples)
    edge_ok = good.sum(axis=2) >= samples // 2
    if given:
        undistorted = concatenated([undistort(camera, points[start:stop].reshape(-1, 2))
                                    for (start, stop), (_, _, camera, _) in zip(spans, views)])
    else:
        both = [undistort(camera, np.concatenate([quads_raw[start:stop].reshape(-1, 2),
                                                  points[start:stop].reshape(-1, 2)]))
                for (start, stop), (_, _, camera, _) in zip(spans, views)]
        quads_undistorted = concatenated([b[:4 * (stop - start)] for b, (start, stop)
                                          in zip(both, spans)]).reshape(-1, 4, 2)
        undistorted = concatenated([b[4 * (stop - start):]
                                    for b, (start, stop) in zip(both, spans)])
    undistorted = undistorted.reshape(points.shape)
    lines, residual = _fit_lines(undistorted, good)
    corners = _intersect([part[:, PREVIOUS] for part in lines], lines)
    shift = np.abs(corners - quads_undistorted).reshape(count, -1).max(axis=1)  # NaN: not <=
    ok = (edge_ok.all(axis=1) & (residual <= MAX_EDGE_RESIDUAL).all(axis=1)
          & (shift <= MAX_SHIFT))
    return quads_undistorted, corners, ok


def concatenated(arrays):
    """Return the arrays concatenated along their first axis (one array: itself)."""
    return arrays[0] if len(arrays) == 1 else np.concatenate(arrays)


def profile_offsets(half, step):
    """
    Return (Q, M) sample offsets across the edges, ``-half .. half`` in ``step`` per quad.

    Quads with fewer offsets (a narrower ``half``) repeat their last one: a profile sampled
    twice at one point has a zero difference there, which adds nothing to its edge point, so
    every quad of an image is sampled in one pass. Quads of one width share one row, (1, M).
    """
    rows = [_offsets(h, step) for h in np.asarray(half, float).tolist()]
    if all(row is rows[0] for row in rows):
        return rows[0][None]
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


def side_lengths(quad):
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
def _ones(count):
    """Return ``count`` ones (read only): a sum over the last axis as one matrix product."""
    out = np.ones(count)
    out.flags.writeable = False
    return out


@functools.lru_cache(maxsize=8)
def _along(samples):
    """Return where the ``samples`` profiles cross an edge: 15 % to 85 % of its length."""
    return np.linspace(0.15, 0.85, samples)


def _edge_points(views, spans, quads, offsets, samples):
    """
    Return the edge points (Q, 4, S, 2) in raw pixels and which are usable (Q, 4, S).

    Each edge is crossed by ``samples`` profiles at ``offsets`` (Q or 1, M) along its normal; the
    centroid of the profile's |gradient| moves linearly with the edge's sub-pixel position
    under linear interpolation (a squared weight would snap it to pixel centres). x and y
    are kept apart: (Q, 4, S, M) arrays with contiguous rows, not a trailing axis of 2.
    ``views`` / ``spans``: each image's pixels and origin (:func:`refine_views`), and its quads.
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
    profile = concatenated([_bilinear(view[0], x[start:stop], y[start:stop])
                            for view, (start, stop) in zip(views, spans)])
    weight = profile[..., 1:] - profile[..., :-1]
    np.abs(weight, out=weight)
    total = weight @ _ones(weight.shape[-1])
    good = (total > 0) & (np.abs(profile[..., -1] - profile[..., 0]) > 20.0)
    mid = 0.5 * (offsets[:, 1:] + offsets[:, :-1])
    moment = weight @ mid[0] if len(mid) == 1 \
        else (weight @ mid[:, None, :, None])[..., 0]  # one row for all quads, or a row each
    shift = np.where(good, moment / np.where(good, total, 1.0), 0.0)
    points = np.empty(bx.shape + (2,))
    np.multiply(shift, nx[..., None], out=points[..., 0])
    np.multiply(shift, ny[..., None], out=points[..., 1])
    points[..., 0] += bx
    points[..., 1] += by
    return points, good


def _sample(img, pts):
    """Bilinear samples of an image at (..., 2) pixel positions (x, y), edge-clamped, float."""
    return _bilinear(img, pts[..., 0], pts[..., 1])


def _bilinear(img, x, y):
    """Bilinear samples of an image at pixel positions ``x``, ``y`` (same shape), edge-clamped."""
    height, width = img.shape
    fx = np.clip(x, 0.0, width - 1.001)
    fy = np.clip(y, 0.0, height - 1.001)
    x0, y0 = fx.astype(np.intp), fy.astype(np.intp)  # floor: both are >= 0
    fx -= x0
    fy -= y0
    gx = 1 - fx
    flat = img.ravel()
    at = y0 * width
    at += x0
    top = flat.take(at) * gx  # in place from here: the same values, fewer temporaries
    at += 1
    top += flat.take(at) * fx
    at += width
    bottom = flat.take(at) * fx
    at -= 1
    bottom += flat.take(at) * gx
    bottom *= fy
    fy -= 1
    top *= fy
    bottom -= top
    return bottom


def _fit_lines(points, mask):
    """
    Return total-least-squares lines a x + b y + c = 0 as (a, b, c), and their RMS residuals.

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
    return (a, b, -(a * cx + b * cy)), residual


def _intersect(first, second):
    """Return the intersection points (..., 2) of lines given as (a, b, c); NaN if parallel."""
    (a1, b1, c1), (a2, b2, c2) = first, second
    w = a1 * b2 - b1 * a2
    w[np.abs(w) <= 1e-12] = np.nan
    out = np.empty(w.shape + (2,))
    out[..., 0] = (b1 * c2 - c1 * b2) / w
    out[..., 1] = (c1 * a2 - a1 * c2) / w
    return out
