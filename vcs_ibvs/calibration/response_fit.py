"""
A camera's response from ChArUco board views, and the check of a calibration's response.

**The estimate.** The chessboard corners are found where the board's squares meet; a corner
is a point of symmetry of the image whatever the camera's response (the two black and the two
white squares around it turn alike), so the corners, and the edges between neighbouring
corners, are where they are on a linear camera. Across each such edge the image is a blurred
step from a black to a white square: in *linear* intensity, the value on the edge is halfway
between the two squares' levels, and the profile is antisymmetric about it (a symmetric blur
of a step). A camera response bends the step (a gamma lifts the middle towards the white), so
the response is the curve that makes every edge's profile a step again:

- along each edge between two detected corners (a polynomial through the corners of its row
  or column, which follows the lens distortion), profiles are sampled across the edge at
  offsets 0, +-0.5, +-1 px and at +-``plateau`` px (halfway to the marker in the white square,
  the same distance into the black one), averaged along the middle of the edge;
- a curve ``g`` (the light of each code) is fitted so that ``g(edge) = (g(black) + g(white)) /
  2`` and ``g(+d) + g(-d) = g(black) + g(white)``, each residual over the edge's contrast: a
  ``gamma:G`` (one number, searched) and a tabulated curve (17 knots, linear least squares
  with a smoothness penalty);
- the board's lighting, the vignetting and the board's tilt give edges of many contrasts and
  levels, which is what determines a curve rather than one number. ``gamma`` is kept unless
  the table fits clearly better; ``linear`` when the gamma is within its uncertainty (a
  jackknife over the views) of 1.

**The check.** With a wrong response the edge refinement pulls the corners of every black
square inward (a gamma read as linear) or outward, by up to half a pixel; the chessboard
corners are not moved. :func:`marker_bias` refines the board's own ArUco markers' outer edges
as the tracker does (with the response the calibration used), poses the board from its
chessboard corners with the calibrated camera and measures the markers' corners along their
centre-to-corner directions: a radial bias is the trace of a wrong response.
"""

import cv2
import numpy as np
from vcs_ibvs.vision.edges import NEXT, refine_corners
from vcs_ibvs.vision.families import subpixel_window
from vcs_ibvs.vision.markers import linear_image
from vcs_ibvs.vision.response import CameraResponse, CODES
from vcs_ibvs.vision.undistortion import undistort

OFFSETS = (0.5, 1.0)      # px, the antisymmetry pairs across an edge
ALONG = np.linspace(0.3, 0.7, 9)  # the middle of each edge, in corner steps
MIN_EDGE_PX = 18.0        # shorter edges (far or oblique boards) are not sampled
MIN_PLATEAU_PX = 2.0      # the white plateau's least distance from the edge (and the marker)
PLATEAU_SIGMAS = 2.5      # and in blur sigmas: edges blurred more than that are left out
MIN_CONTRAST = 0.15       # of full scale, in the light: lower edges are too weak to weigh
KNOTS = np.r_[np.arange(0, 256, 16), 255].astype(float)  # the tabulated curve's knots
SMOOTH = 0.3              # the table's second-difference penalty
TABLE_GAIN = 0.8          # the table is kept below this times gamma's mean squared residual
LINEAR_TOLERANCE = 0.04   # |gamma - 1| within which (or within 2 sigma) the camera is linear
BIAS_LIMIT_PX = 0.08      # |radial bias| of the board's marker corners that flags the response
MIN_MARKER_PX = 24.0      # smaller markers carry a bias of their own (docs/perception.md)
CRITERIA = (cv2.TERM_CRITERIA_MAX_ITER | cv2.TERM_CRITERIA_EPS, 40, 0.001)


def grid_of(board):
    """Return the inner corners per row of a board (ids run row by row)."""
    return int(board.squares_x) - 1, int(board.squares_y) - 1


def _lines(board, ids, corners):
    """
    Yield (positions (n, 2) along the edge's middle, unit normals (n, 2), square width px).

    Every edge between two detected neighbouring corners, along rows and columns; the edge
    follows a polynomial (up to cubic) through the detected corners of its row or column. The
    width is the squares' extent across the edge: the shortest of the detected edges that
    leave its two corners across it (an edge with none is skipped).
    """
    nx, ny = grid_of(board)
    where = dict(zip((int(i) for i in ids), np.asarray(corners, float)))

    def across(cells_ab, step):
        lengths = []
        for r, c in cells_ab:
            for dr, dc in ((step[0], step[1]), (-step[0], -step[1])):
                i, j = r + dr, c + dc
                if 0 <= i < ny and 0 <= j < nx and i * nx + j in where:
                    lengths.append(np.linalg.norm(where[i * nx + j] - where[r * nx + c]))
        return min(lengths) if lengths else 0.0
    lines = [([(r, c) for c in range(nx)], (1, 0)) for r in range(ny)]
    lines += [([(r, c) for r in range(ny)], (0, 1)) for c in range(nx)]
    for cells, step in lines:
        steps = [k for k, (r, c) in enumerate(cells) if r * nx + c in where]
        if len(steps) < 2:
            continue
        pts = np.array([where[cells[k][0] * nx + cells[k][1]] for k in steps])
        degree = min(3, len(steps) - 1)
        fx = np.polyfit(steps, pts[:, 0], degree)
        fy = np.polyfit(steps, pts[:, 1], degree)
        dx, dy = np.polyder(fx), np.polyder(fy)
        for a, b in zip(steps[:-1], steps[1:]):
            if b != a + 1:
                continue
            length = float(np.linalg.norm(where[cells[b][0] * nx + cells[b][1]]
                                          - where[cells[a][0] * nx + cells[a][1]]))
            width = across((cells[a], cells[b]), step)
            if min(length, width) < MIN_EDGE_PX:
                continue
            s = a + ALONG
            pos = np.stack([np.polyval(fx, s), np.polyval(fy, s)], axis=1)
            tangent = np.stack([np.polyval(dx, s), np.polyval(dy, s)], axis=1)
            tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
            yield pos, np.stack([-tangent[:, 1], tangent[:, 0]], axis=1), width


def _taps(image, pts):
    """Return the 4 bilinear neighbours' codes (..., 4) and weights (..., 4) of points."""
    h, w = image.shape
    x = np.clip(pts[..., 0], 0, w - 1.001)
    y = np.clip(pts[..., 1], 0, h - 1.001)
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    fx, fy = x - x0, y - y0
    codes = np.stack([image[y0, x0], image[y0, x0 + 1], image[y0 + 1, x0],
                      image[y0 + 1, x0 + 1]], axis=-1)
    weights = np.stack([(1 - fx) * (1 - fy), fx * (1 - fy), (1 - fx) * fy, fx * fy], axis=-1)
    return codes, weights


def edge_histograms(board, obs, image):
    """
    Return the board edges' profiles of one image, and their white plateaus' distances.

    The profiles are code histograms (E, 2k + 3, 256), the distances (E,) px.
    Row e, column j holds the weights of the codes whose light, summed, is the mean light of
    edge e at offset j: -plateau, -d..., 0, +d..., +plateau (px across the edge, from its dark
    to its bright side). E may be 0.
    """
    image = np.asarray(image)
    if image.ndim != 2 or image.dtype != np.uint8 or obs is None or len(obs.ids) < 2:
        return np.zeros((0, 2 * len(OFFSETS) + 3, 256)), np.zeros(0)
    margin = (board.square - board.marker) / (2 * board.square)  # white band around a marker
    out, reach = [], []
    for pos, normal, width in _lines(board, obs.ids, obs.corners):
        white = 0.5 * margin * width           # halfway between the edge and the marker
        dark = max(white, min(0.25 * width, 6.0))  # a black square has no marker
        if white < MIN_PLATEAU_PX:
            continue
        for sign in (1.0, -1.0):  # which side is dark is read from the image
            offsets = sign * np.r_[-dark, -np.array(OFFSETS[::-1]), 0.0, OFFSETS, white]
            pts = pos[None] + offsets[:, None, None] * normal[None]  # (offsets, along, 2)
            codes, weights = _taps(image, pts)
            if codes[0].mean() < codes[-1].mean():
                break
        else:
            continue  # no step from dark to bright across this edge
        hist = np.zeros((len(offsets), 256))
        for j in range(len(offsets)):
            hist[j] = np.bincount(codes[j].ravel(), weights[j].ravel(), 256) / len(ALONG)
        out.append(hist)
        reach.append(white)
    if not out:
        return np.zeros((0, 2 * len(OFFSETS) + 3, 256)), np.zeros(0)
    return np.array(out), np.array(reach)


def _residuals(hist, curve):
    """Return each edge's step residuals (E, 1 + k) over its contrast, and the contrasts."""
    v = hist @ curve                           # (E, offsets): the light along each profile
    dark, bright, k = v[:, 0], v[:, -1], len(OFFSETS)
    contrast = bright - dark
    mid = v[:, k + 1]
    res = [(mid - 0.5 * (dark + bright))]
    for j in range(k):
        res.append(0.5 * (v[:, k - j] + v[:, k + 2 + j] - dark - bright))
    with np.errstate(invalid='ignore', divide='ignore'):
        return np.stack(res, axis=1) / contrast[:, None], contrast


def gamma_curve(gamma):
    """Return the light of each code of a ``gamma:G`` response, (256,)."""
    return (CODES / 255.0) ** float(gamma)


def _gamma_cost(hist, gamma):
    res, contrast = _residuals(hist, gamma_curve(gamma))
    keep = contrast > MIN_CONTRAST
    return float(np.mean(res[keep] ** 2)) if keep.any() else np.inf


def fit_gamma(hist, low=0.3, high=4.0):
    """Return the gamma (log-grid search, then golden section) whose steps fit best."""
    grid = np.exp(np.linspace(np.log(low), np.log(high), 49))
    costs = [_gamma_cost(hist, g) for g in grid]
    k = int(np.argmin(costs))
    a, b = np.log(grid[max(k - 1, 0)]), np.log(grid[min(k + 1, len(grid) - 1)])
    ratio = (np.sqrt(5) - 1) / 2
    c, d = b - ratio * (b - a), a + ratio * (b - a)
    fc, fd = _gamma_cost(hist, np.exp(c)), _gamma_cost(hist, np.exp(d))
    for _ in range(40):
        if fc < fd:
            b, d, fd = d, c, fc
            c = b - ratio * (b - a)
            fc = _gamma_cost(hist, np.exp(c))
        else:
            a, c, fc = c, d, fd
            d = a + ratio * (b - a)
            fd = _gamma_cost(hist, np.exp(d))
    return float(np.exp(0.5 * (a + b)))


def _hat_basis():
    """Return the (256, K) piecewise-linear basis of the table's knots."""
    basis = np.zeros((256, len(KNOTS)))
    for j in range(len(KNOTS)):
        unit = np.zeros(len(KNOTS))
        unit[j] = 1.0
        basis[:, j] = np.interp(CODES, KNOTS, unit)
    return basis


def fit_table(hist, guess):
    """
    Return a tabulated curve (256,) fitted to the steps, from 0 at code 0 to 1 at 255.

    Linear least squares in the knot values: each residual of :func:`_residuals` is linear in
    the curve; each edge is weighted by its contrast under ``guess``; a second-difference
    penalty keeps the curve smooth where no edge reaches, and the result is made monotone.
    """
    basis = _hat_basis()
    _, contrast = _residuals(hist, guess)
    keep = contrast > MIN_CONTRAST
    h = hist[keep] / contrast[keep, None, None]
    k = len(OFFSETS)
    rows = [h[:, k + 1] - 0.5 * (h[:, 0] + h[:, -1])]
    for j in range(k):
        rows.append(0.5 * (h[:, k - j] + h[:, k + 2 + j] - h[:, 0] - h[:, -1]))
    A = np.concatenate(rows) @ basis            # (rows, K), A theta = 0
    n = len(KNOTS)
    D = np.diff(np.eye(n), 2, axis=0) * np.sqrt(SMOOTH * len(A) / n)
    M = np.vstack([A, D])
    # theta_0 = 0, theta_last = 1: solve for the inner knots
    rhs = -M[:, -1]
    inner = np.linalg.lstsq(M[:, 1:-1], rhs, rcond=None)[0]
    theta = np.r_[0.0, inner, 1.0]
    theta = np.maximum.accumulate(np.clip(theta, 0.0, 1.0))
    curve = basis @ theta
    return curve + np.arange(256) * 1e-9  # strictly rising


def blur_sigmas(hist, curve):
    """Return each edge's blur sigma (px) from its light at +-1 px, under ``curve``."""
    from statistics import NormalDist
    v = hist @ curve
    k = len(OFFSETS)
    with np.errstate(invalid='ignore', divide='ignore'):
        share = (v[:, 2 * k + 1] - v[:, 1]) / (v[:, -1] - v[:, 0])  # +1 px minus -1 px
    share = np.clip(np.nan_to_num(share, nan=1e-6), 1e-6, 1 - 1e-9)
    quantile = np.array([NormalDist().inv_cdf(0.5 * (1 + a)) for a in share])
    return OFFSETS[-1] / quantile


def estimate(samples):
    """
    Return (CameraResponse, figures) of one camera's board edges.

    ``samples``: per view, :func:`edge_histograms`' (histograms, plateau reach). Edges whose
    white plateau lies within ``PLATEAU_SIGMAS`` blur sigmas of the edge are left out (their
    plateau is not one), then the gamma and the table are fitted. figures: the chosen model,
    the gamma and its jackknife sigma over the views, the RMS step residual (share of the
    contrast) of linear, gamma and table, the edges used, their median blur sigma and the
    codes they span.
    """
    samples = [(h, r) for h, r in samples if len(h)]
    if not samples:
        return CameraResponse.linear(), {'model': 'linear', 'spec': 'linear', 'edges': 0,
                                         'note': 'no board edge long enough to estimate from'}
    gamma = fit_gamma(np.concatenate([h for h, _ in samples]))
    hists, sigmas = [], []
    for h, reach in samples:  # keep the edges whose plateaus are plateaus
        sigma = blur_sigmas(h, gamma_curve(gamma))
        keep = reach >= PLATEAU_SIGMAS * sigma
        if keep.any():
            hists.append(h[keep])
            sigmas.append(sigma[keep])
    if not hists:
        return CameraResponse.linear(), {'model': 'linear', 'spec': 'linear', 'edges': 0,
                                         'note': 'every board edge too blurred for its plateau'}
    allh = np.concatenate(hists)
    gamma = fit_gamma(allh)
    sigma = float('nan')
    if len(hists) >= 3:
        leave = [fit_gamma(np.concatenate(hists[:i] + hists[i + 1:])) for i in range(len(hists))]
        n = len(leave)
        sigma = float(np.sqrt((n - 1) / n * np.sum((np.array(leave) - np.mean(leave)) ** 2)))
    table = fit_table(allh, gamma_curve(gamma))
    cost = {'linear': _gamma_cost(allh, 1.0), 'gamma': _gamma_cost(allh, gamma)}
    res, contrast = _residuals(allh, table)
    keep = contrast > MIN_CONTRAST
    cost['table'] = float(np.mean(res[keep] ** 2)) if keep.any() else np.inf
    spread = allh[keep].sum(axis=(0, 1))
    codes = np.flatnonzero(spread > 1e-3 * spread.sum() / 256) if spread.sum() else [0, 255]
    linear_ok = abs(gamma - 1.0) <= max(LINEAR_TOLERANCE, 2 * (0 if np.isnan(sigma) else sigma))
    if cost['table'] < TABLE_GAIN * cost['gamma'] and not linear_ok:
        response, model = CameraResponse(table, 'table'), 'table'
    elif linear_ok:
        response, model = CameraResponse.linear(), 'linear'
    else:
        response, model = CameraResponse.of_gamma(round(gamma, 3)), 'gamma'
    figures = {'model': model, 'spec': response.spec,
               'gamma': gamma, 'gamma_sigma': sigma,
               'step_residual_rms': {k: float(np.sqrt(v)) for k, v in cost.items()},
               'edges': int(keep.sum()), 'views': len(hists),
               'blur_sigma_px': float(np.median(np.concatenate(sigmas))),
               'codes': [int(codes[0]), int(codes[-1])]}
    return response, figures


def refine_chessboard(image, response, corners, window):
    """
    Return chessboard corners re-refined by cornerSubPix in linear intensity, (N, 2).

    ``image`` the 8-bit image, ``corners`` (N, 2) the detector's, ``window`` the half-size (px).
    """
    corners = np.asarray(corners, np.float32).reshape(-1, 1, 2)
    if not len(corners):
        return corners.reshape(-1, 2).astype(float)
    light = response.linearize(image)
    out = cv2.cornerSubPix(light, corners.copy(), (int(window), int(window)), (-1, -1),
                           CRITERIA)
    return out.reshape(-1, 2).astype(float)


def corner_window(board, obs):
    """Return a cornerSubPix half-size for a view: a fifth of its median square, 2 to 5 px."""
    nx, _ = grid_of(board)
    where = dict(zip((int(i) for i in obs.ids), obs.corners))
    steps = [np.linalg.norm(where[i + 1] - where[i]) for i in where
             if (i + 1) in where and (i + 1) % nx]
    side = float(np.median(steps)) if steps else 20.0
    return int(np.clip(round(0.2 * side), 2, 5))


def subpixel(image, quad):
    """Return a marker quad's corners refined as the tracker's detector refines them, (4, 2)."""
    win = subpixel_window(np.linalg.norm(quad - quad[NEXT], axis=1).mean())
    out = cv2.cornerSubPix(image, np.ascontiguousarray(quad, np.float32).reshape(-1, 1, 2),
                           (win, win), (-1, -1),
                           (cv2.TERM_CRITERIA_MAX_ITER | cv2.TERM_CRITERIA_EPS, 30, 0.1))
    return out.reshape(4, 2).astype(float)


def marker_bias(board, observations, camera, response):
    """
    Return the radial bias figures of the board's ArUco marker corners in one camera.

    ``observations``: (obs, image) pairs, ``obs`` with ``marker_ids`` / ``marker_corners``
    (the board detector's quads, raw pixels). Each view is posed from its chessboard corners
    (solvePnP with ``camera``); the markers' outer edges are refined as the tracker refines
    them, in linear intensity by ``response``; each refined corner's error along the unit
    vector from its marker's centre to it, against the corner the pose projects. Markers with
    a side under ``MIN_MARKER_PX`` are left out (small markers have a bias of their own, that
    of the tracker's on markers that small: docs/perception.md, "Marker families"). Returns
    {'radial_bias_px', 'standard_error_px', 'corner_rms_px', 'markers'} (nan without any).
    """
    nan = float('nan')
    object_of = {int(i): np.asarray(p, float) for i, p in
                 zip(np.ravel(board.board.getIds()), board.board.getObjPoints())}
    radial, errors = [], []
    for obs, image in observations:
        if obs is None or image is None or getattr(obs, 'marker_ids', None) is None \
                or len(obs.ids) < 6 or not len(obs.marker_ids):
            continue
        ok, rvec, tvec = cv2.solvePnP(board.corners[obs.ids].astype(np.float64),
                                      np.asarray(obs.corners, np.float64), camera.K, camera.dist)
        if not ok:
            continue
        R = cv2.Rodrigues(rvec)[0]
        quads = np.asarray(obs.marker_corners, float).reshape(-1, 4, 2)
        source, origin = (image, np.zeros(2)) if response.is_linear else \
            linear_image(image, response, quads)
        quads = np.array([subpixel(source, q - origin) + origin for q in quads])  # as tracked
        undistorted = undistort(camera, quads.reshape(-1, 2)).reshape(quads.shape)
        refined = refine_corners(source, camera, quads, undistorted, origin=origin)
        for marker_id, corners in zip(obs.marker_ids, refined):
            if corners is None or int(marker_id) not in object_of \
                    or np.linalg.norm(corners - corners[NEXT], axis=1).min() < MIN_MARKER_PX:
                continue
            pts = object_of[int(marker_id)] @ R.T + np.ravel(tvec)
            exact = camera.project(pts, distort=False)
            outward = exact - exact.mean(axis=0)
            outward /= np.linalg.norm(outward, axis=1, keepdims=True)
            err = corners - exact
            errors.append(err)
            radial.append(np.sum(err * outward, axis=1))
    if not radial:
        return {'radial_bias_px': nan, 'standard_error_px': nan, 'corner_rms_px': nan,
                'markers': 0}
    per_marker = np.array([r.mean() for r in radial])
    err = np.concatenate(errors)
    return {'radial_bias_px': float(per_marker.mean()),
            'standard_error_px': float(per_marker.std(ddof=1) / np.sqrt(len(per_marker)))
            if len(per_marker) > 1 else nan,
            'corner_rms_px': float(np.sqrt(np.mean(np.sum(err ** 2, axis=1)))),
            'markers': len(per_marker)}


def verdict(bias, response):
    """
    Return '' when the board's marker corners show no radial bias, else the warning line.

    ``bias``: {side: :func:`marker_bias` figures}; ``response``: {side: the response used}.
    """
    flagged = []
    for side, f in bias.items():
        b, se = f.get('radial_bias_px', np.nan), f.get('standard_error_px', np.nan)
        if np.isfinite(b) and abs(b) > BIAS_LIMIT_PX \
                and not (np.isfinite(se) and abs(b) < 3 * se):
            flagged.append(f'{side} {b:+.2f} px ({response[side].describe()})')
    if not flagged:
        return ''
    return ("the board's marker corners sit off the calibrated board along their radial "
            f'directions: {", ".join(flagged)}; < 0: the black squares look smaller, the trace '
            'of a camera response read as more linear than it is (> 0: less). The tracker '
            'would carry the same bias: estimate the response (--camera-response estimate), '
            'give the right one, or set the camera to linear (gamma 1) and calibrate again')


def estimate_views(views, board):
    """Return ({side: response}, {side: figures}) estimated from detected ``views``."""
    responses, figures = {}, {}
    for side in ('left', 'right'):
        samples = [edge_histograms(board, v.side(side), v.side(side).image) for v in views
                   if v.side(side) is not None and v.side(side).image is not None]
        responses[side], figures[side] = estimate(samples)
    return responses, figures


def detect_with_response(pairs, board, spec='estimate'):
    """
    Detect the board in ``pairs`` with each camera's response; return what it takes.

    ``spec`` 'estimate' (from the board views themselves), or a response spec for both
    cameras (:func:`vision.response.responses`). Returns (views, sizes, notes, responses,
    figures): the views detected (images kept) with the responses, and the estimate's figures
    per side ({} when given). Estimating: the board is found in the images as they are, the
    responses estimated from its edges; when one is not linear the board is found again in
    the linearized images (more of it is decoded there), the responses estimated again from
    the corners found so, and the views detected with those.
    """
    from vcs_ibvs.calibration.stereo import detect_views
    from vcs_ibvs.vision import response as camera_response
    pairs = list(pairs)
    if spec != 'estimate':
        responses = camera_response.responses(spec)
        views, sizes, notes = detect_views(pairs, board, responses, keep_images=True)
        return views, sizes, notes, responses, {}
    views, sizes, notes = detect_views(pairs, board, keep_images=True)
    responses, figures = estimate_views(views, board)
    if all(r.is_linear for r in responses.values()):
        return views, sizes, notes, responses, figures
    views, sizes, notes = detect_views(pairs, board, responses, keep_images=True)
    final, figures = estimate_views(views, board)
    if final != responses:
        views, sizes, notes = detect_views(pairs, board, final, keep_images=True)
    return views, sizes, notes, final, figures


def check(result, views, board, responses):
    """
    Return ({side: marker_bias figures}, verdict) of a calibration's images and responses.

    The images kept in ``views`` are released afterwards.
    """
    bias = {}
    used = {v.name for v in views}
    for side in ('left', 'right'):
        obs = [(v.side(side), v.side(side).image) for v in views
               if v.name in used and v.side(side) is not None]
        bias[side] = marker_bias(board, obs, getattr(result.rig, side), responses[side])
    for v in views:
        for side in ('left', 'right'):
            if v.side(side) is not None:
                v.side(side).image = None
    return bias, verdict(bias, responses)
