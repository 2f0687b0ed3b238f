"""
Undistortion of image pixels: OpenCV's fixed point in C, the camera's model as the reference.

:func:`undistort` gives ``PinholeCamera.undistort_pixels`` (the core's fixed point and Newton
steps, free of OpenCV) at the cost of OpenCV's iteration: where a camera has been shown once
to be settled by OpenCV's iterations (:func:`opencv_settles`), OpenCV's pixels are taken.
"""

import functools

import cv2
import numpy as np
from vcs_ibvs.core.camera import PinholeCamera

UNDISTORT_ITERATIONS = 14  # OpenCV's fixed point, before the camera's check (undistort)
SETTLE_SPARE = 2           # iterations fewer that must already settle a camera's image grid
SETTLE_GRID_PX = 4         # the grid's spacing, and how far it reaches beyond the image
SETTLE_MARGIN_PX = 8
SETTLE_TOLERANCE_PX = 1e-10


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
    start = opencv_undistort(camera, uv, UNDISTORT_ITERATIONS)
    box = opencv_settles(camera.K.tobytes(), camera.dist.tobytes(), camera.distortion_model,
                         camera.width, camera.height)
    if box is None:
        return camera.undistort_pixels(uv, start)
    if uv.min() < min(box[0], box[1]) or uv.max() > min(box[2], box[3]):  # then per axis
        x, y = uv[:, 0], uv[:, 1]
        outside = (x < box[0]) | (x > box[2]) | (y < box[1]) | (y > box[3])
        start[outside] = camera.undistort_pixels(uv[outside], start[outside])
    return start


def opencv_undistort(camera, uv, iterations):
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
    None: the camera's distortion is too strong for that; every pixel is then checked. The
    check costs 10-20 ms, once per camera (in the tracker: at its first pair).
    """
    camera = PinholeCamera(np.frombuffer(K).reshape(3, 3), width, height, np.frombuffer(dist),
                           model)
    m, step = SETTLE_MARGIN_PX, SETTLE_GRID_PX
    xs = np.arange(-m, camera.width - 1 + m + step, step, dtype=float)
    ys = np.arange(-m, camera.height - 1 + m + step, step, dtype=float)
    grid = np.stack(np.meshgrid(xs, ys), axis=-1).reshape(-1, 2)
    start = opencv_undistort(camera, grid, UNDISTORT_ITERATIONS - SETTLE_SPARE)
    if not np.abs(camera.undistort_pixels(grid, start) - start).max() <= SETTLE_TOLERANCE_PX:
        return None
    return (-m, -m, camera.width - 1 + m, camera.height - 1 + m)
