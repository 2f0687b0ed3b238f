"""Position-based visual servoing baseline: stereo triangulation of the corners and a pose fit."""

import numpy as np

from vcs_ibvs.core.validation import as_batch


def fit_pose(model_points, measured_points):
    """
    Return (R, t) minimising sum |R m_i + t - p_i|^2 (Kabsch, proper rotation).

    ``model_points`` (N, 3) are in the object frame, ``measured_points`` (..., N, 3) in the
    target frame, N >= 3 not collinear; a batch of point sets gives batches of (R, t).
    """
    m = as_batch(model_points, (3,), 'model_points')
    p = as_batch(measured_points, (3,), 'measured_points')
    if m.ndim != 2 or p.shape[-2] != len(m) or len(m) < 3:
        raise ValueError(f'need (N>=3, 3) model and (..., N, 3) points, got {m.shape} and '
                         f'{p.shape}')
    mc, pc = m.mean(axis=0), p.mean(axis=-2)
    U, sv, Vt = np.linalg.svd(np.swapaxes(p - pc[..., None, :], -1, -2) @ (m - mc))
    if np.any(sv[..., 1] <= 1e-12 * sv[..., 0]):
        raise ValueError('pose fit is undefined: points are collinear')
    D = np.ones(sv.shape)
    D[..., 2] = np.sign(np.linalg.det(U @ Vt))
    R = (U * D[..., None, :]) @ Vt
    return R, pc - (R @ mc[:, None])[..., 0]


def square_marker_model(side):
    """Return a square marker's corners in its own frame, ArUco order (x right, y up, z out)."""
    h = 0.5 * float(side)
    if not h > 0:
        raise ValueError(f'marker side must be positive, got {side!r}')
    return np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])
