"""Position-based visual servoing baseline: stereo triangulation of the corners and a pose fit."""

import numpy as np

from vcs_ibvs.core.validation import as_points


def fit_pose(model_points, measured_points):
    """
    Return (R, t) minimising sum |R m_i + t - p_i|^2 (Kabsch, proper rotation).

    ``model_points`` are in the object frame, ``measured_points`` in the target frame, both
    (N, 3) with N >= 3 not collinear.
    """
    m, _ = as_points(model_points, 3, 'model_points')
    p, _ = as_points(measured_points, 3, 'measured_points')
    if m.shape != p.shape or len(m) < 3:
        raise ValueError(f'need matching (N>=3, 3) point sets, got {m.shape} and {p.shape}')
    mc, pc = m.mean(axis=0), p.mean(axis=0)
    U, sv, Vt = np.linalg.svd((p - pc).T @ (m - mc))
    if sv[1] < 1e-12 * max(sv[0], 1e-300):
        raise ValueError('pose fit is undefined: points are collinear')
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    R = U @ D @ Vt
    return R, pc - R @ mc


def square_marker_model(side):
    """Return a square marker's corners in its own frame, ArUco order (x right, y up, z out)."""
    h = 0.5 * float(side)
    if not h > 0:
        raise ValueError(f'marker side must be positive, got {side!r}')
    return np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])
