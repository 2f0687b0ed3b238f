"""
Classical stereo IBVS (Sec. II-A and IV-A.1): the point interaction matrix of eq. (1).

Eq. (1) as printed has three sign errors (row 1 last entry -x for -y, row 2 fourth entry
1+y^2 for -(1+y^2), row 2 last entry y for x) and mixes the camera-motion and object-motion
forms. Re-derived here for a moving object seen by a fixed camera, then mapped to frame 0_w
with the full twist transformation, lever-arm term included, for every camera.
"""

import numpy as np

from vcs_ibvs.core.rotations import skew
from vcs_ibvs.core.validation import as_array, as_batch, as_rotation

FEATURES_PER_POINT = 4  # u_l, v_l, u_r, v_r


def point_interaction_matrix(points_cam, K):
    """
    Return d(u, v)/d(twist) in pixels for object points seen by a fixed camera, (..., 2, 6).

    The twist [v, w] is the object's, in the camera frame, referenced at the camera center
    (dP = v + w x P). In normalized coordinates x = X/Z, y = Y/Z the rows are
    [1/Z, 0, -x/Z, -x y, 1 + x^2, -y] and [0, 1/Z, -y/Z, -(1 + y^2), x y, x].
    """
    pts = as_batch(points_cam, (3,), 'points_cam')
    Z = pts[..., 2]
    if np.any(Z <= 0):
        raise ValueError('eq. (1) needs points in front of the camera (Z > 0)')
    x, y = pts[..., 0] / Z, pts[..., 1] / Z
    zero = np.zeros_like(Z)
    L = np.stack([np.stack([1 / Z, zero, -x / Z, -x * y, 1 + x * x, -y], axis=-1),
                  np.stack([zero, 1 / Z, -y / Z, -(1 + y * y), x * y, x], axis=-1)], axis=-2)
    return as_array(K, (3, 3), 'K')[:2, :2] @ L


def twist_transform(R, t, lever_arm=True):
    """
    Return the 6x6 map of a twist referenced at frame A's origin to camera frame C.

    ``p_C = R p_A + t``; [v_C, w_C] = [[R, S(t) R], [0, R]] [v_A, w_A]. ``lever_arm=False``
    drops S(t) R: only right when A's origin is the camera center (an ablation).
    """
    R = as_rotation(R, 'R')
    V = np.zeros((6, 6))
    V[:3, :3] = V[3:, 3:] = R
    if lever_arm:
        V[:3, 3:] = skew(as_array(t, (3,), 't')) @ R
    return V


def camera_poses(rig, origin_in_left):
    """Return [(R, t)] of the left and right cameras with p_cam = R p_0w + t."""
    o = as_array(origin_in_left, (3,), 'origin_in_left')
    R_rl = rig.R_lr.T
    return [(np.eye(3), o), (R_rl, R_rl @ (o - rig.t_lr))]


def stereo_interaction_matrix(rig, origin_in_left, points_0w, lever_arm=True):
    """
    Return the stacked stereo interaction matrix, (..., 4N, 6), for points (..., N, 3) in 0_w.

    Rows per point are [u_l, v_l, u_r, v_r] (undistorted pixels); the twist is the object's
    in 0_w referenced at 0_w's origin. For 4 points this is the paper's 16x6 L_x.
    """
    pts = as_batch(points_0w, (3,), 'points_0w')
    if pts.ndim == 1:
        pts = pts[None]
    blocks = []
    for cam, (R, t) in zip((rig.left, rig.right), camera_poses(rig, origin_in_left)):
        L = point_interaction_matrix(pts @ R.T + t, cam.K)
        blocks.append(L @ twist_transform(R, t, lever_arm))
    L = np.concatenate(blocks, axis=-2)  # (..., N, 4, 6): u_l, v_l, u_r, v_r per point
    return L.reshape(pts.shape[:-2] + (FEATURES_PER_POINT * pts.shape[-2], 6))


def stereo_features(uv_left, uv_right):
    """Return s = [u_l1, v_l1, u_r1, v_r1, ...] from (..., N, 2) pixels per camera."""
    ul = as_batch(uv_left, (2,), 'uv_left')
    ur = as_batch(uv_right, (2,), 'uv_right')
    if ul.shape != ur.shape or ul.ndim < 2:
        raise ValueError(f'uv_left {ul.shape} and uv_right {ur.shape} differ in shape')
    return np.concatenate([ul, ur], axis=-1).reshape(ul.shape[:-2] + (-1,))


def mean_matrix_inverse(L, L_d):
    """Return pinv((L + L_d) / 2), the mean interaction matrix of Sec. IV-A.1."""
    return np.linalg.pinv(0.5 * (L + L_d))


def mean_pseudo_inverse(L, L_d):
    """Return (pinv(L) + pinv(L_d)) / 2: the paper's 6x16 notation for its L_e^+."""
    return 0.5 * (np.linalg.pinv(L) + np.linalg.pinv(L_d))


def twist_at_point(twist_origin, point):
    """Return the twist referenced at ``point`` from one referenced at the origin (same frame)."""
    u = as_batch(twist_origin, (6,), 'twist_origin')
    p = as_batch(point, (3,), 'point')
    return np.concatenate([u[..., :3] + np.cross(u[..., 3:], p), u[..., 3:]], axis=-1)
