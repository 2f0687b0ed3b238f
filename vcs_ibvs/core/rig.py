"""A calibrated stereo pair: two pinhole cameras and the right camera's pose in the left frame."""

import os

import numpy as np
from vcs_ibvs.core.camera import PinholeCamera
from vcs_ibvs.core.validation import (as_array, as_points, as_rotation,
                                      SingularConfigurationError)
import yaml


def load_yaml(path):
    """Return the mapping stored in the YAML file ``path``, or raise ValueError naming it."""
    try:
        with open(path, encoding='utf-8') as stream:
            data = yaml.safe_load(stream)
    except OSError as exc:
        raise ValueError(f'cannot read {path}: {exc.strerror}') from exc
    except yaml.YAMLError as exc:
        raise ValueError(f'{path} is not valid YAML: {exc}') from exc
    if not isinstance(data, dict):
        raise ValueError(f'{path} must hold a YAML mapping at the top level')
    return data


def require(data, key, source):
    """Return ``data[key]``, or raise ValueError naming the missing key and its source."""
    if not isinstance(data, dict) or key not in data:
        raise ValueError(f'{source}: missing key {key!r}')
    return data[key]


class StereoRig:
    """
    Two cameras with the right camera's pose in the left camera frame.

    ``p_left = R_lr @ p_right + t_lr``: ``t_lr`` is the right camera's center in the left
    frame. Both cameras use the optical convention (x right, y down, z forward).
    ``workspace_center`` (left frame, metres) is optional; rig files use it as the place of
    frame 0_w when the paper's placement is not usable.
    """

    def __init__(self, left, right, R_lr, t_lr, workspace_center=None, name='stereo'):
        if not isinstance(left, PinholeCamera) or not isinstance(right, PinholeCamera):
            raise ValueError('left and right must be PinholeCamera instances')
        self.left = left
        self.right = right
        self.R_lr = as_rotation(R_lr, 'R_lr')
        self.t_lr = as_array(t_lr, (3,), 't_lr')
        if np.linalg.norm(self.t_lr) < 1e-6:
            raise ValueError('t_lr is zero: the two camera centers coincide (no baseline)')
        self.workspace_center = (None if workspace_center is None
                                 else as_array(workspace_center, (3,), 'workspace_center'))
        self.name = name

    @property
    def baseline(self):
        """Return the distance between the camera centers in metres."""
        return float(np.linalg.norm(self.t_lr))

    def to_right(self, points_left):
        """Return points given in the left camera frame in the right camera frame."""
        pts, single = as_points(points_left, 3, 'points_left')
        out = (pts - self.t_lr) @ self.R_lr
        return out[0] if single else out

    def project(self, points_left, distort=False):
        """Return (uv_left, uv_right) pixels of points given in the left camera frame."""
        return (self.left.project(points_left, distort=distort),
                self.right.project(self.to_right(points_left), distort=distort))

    def triangulate(self, uv_left, uv_right):
        """
        Return left-frame 3-D points from undistorted pixel pairs (linear least squares, DLT).

        Accepts (2,) or (N, 2) each; the smallest right singular vector of the stacked
        projection constraints of both cameras gives each point.
        """
        ul, single = as_points(uv_left, 2, 'uv_left')
        ur, _ = as_points(uv_right, 2, 'uv_right')
        if ul.shape != ur.shape:
            raise ValueError(f'uv_left {ul.shape} and uv_right {ur.shape} differ in shape')
        P_l = self.left.K @ np.hstack([np.eye(3), np.zeros((3, 1))])
        R_rl = self.R_lr.T
        P_r = self.right.K @ np.hstack([R_rl, (-R_rl @ self.t_lr)[:, None]])
        A = np.stack([
            ul[:, 0, None] * P_l[2] - P_l[0], ul[:, 1, None] * P_l[2] - P_l[1],
            ur[:, 0, None] * P_r[2] - P_r[0], ur[:, 1, None] * P_r[2] - P_r[1]], axis=1)
        A /= np.linalg.norm(A, axis=2, keepdims=True)
        X = np.linalg.svd(A)[2][:, -1, :]
        if np.any(np.abs(X[:, 3]) < 1e-12):
            raise ValueError('triangulation failed: rays are parallel (point at infinity)')
        pts = X[:, :3] / X[:, 3:]
        depth = np.minimum(pts[:, 2], self.to_right(pts)[:, 2])
        bad = np.flatnonzero(depth <= 0)
        if bad.size:
            raise SingularConfigurationError(
                f'triangulated point {bad[0]} lies behind a camera (rays do not meet in front)')
        return pts[0] if single else pts

    @classmethod
    def from_yaml(cls, path):
        """
        Load a rig file: ``left``/``right`` camera blocks and ``extrinsics``.

        A camera block is either inline in the ROS camera_calibration format or the path of
        such a file, relative to the rig file. ``extrinsics`` holds ``R_lr`` (3x3 nested
        list) and ``t_lr`` (3). Optional: ``workspace_center``, ``name``.
        """
        data = load_yaml(path)
        base = os.path.dirname(os.path.abspath(path))
        cams = []
        for side in ('left', 'right'):
            block = require(data, side, path)
            if isinstance(block, str):
                cams.append(PinholeCamera.from_yaml(os.path.join(base, block)))
            else:
                cams.append(PinholeCamera.from_dict(block, source=f'{path} [{side}]'))
        ext = require(data, 'extrinsics', path)
        try:
            R_lr = as_rotation(require(ext, 'R_lr', f'{path} [extrinsics]'), 'extrinsics.R_lr')
            t_lr = as_array(require(ext, 't_lr', f'{path} [extrinsics]'), (3,), 'extrinsics.t_lr')
        except ValueError as exc:
            raise ValueError(f'{path}: {exc}') from exc
        return cls(cams[0], cams[1], R_lr, t_lr,
                   workspace_center=data.get('workspace_center'),
                   name=data.get('name', os.path.splitext(os.path.basename(path))[0]))

    def __repr__(self):
        return (f'StereoRig({self.name!r}, baseline={self.baseline:.3f} m, '
                f't_lr={np.round(self.t_lr, 4).tolist()})')
