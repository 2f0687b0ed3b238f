"""Pinhole camera with OpenCV lens distortion, loadable from CameraInfo or calibration YAML."""

import numbers

import numpy as np
from vcs_ibvs.core.validation import as_array, as_points, SingularConfigurationError
import yaml

MIN_DEPTH = 1e-9
DIST_LENGTHS = {'plumb_bob': (4, 5), 'rational_polynomial': (8,)}
CAMERA_INFO_FIELDS = ('width', 'height', 'k', 'd', 'distortion_model')
_FIXED_POINT_ITERS = 10
_NEWTON_ITERS = 20
_NEWTON_TOL = 1e-15


def camera_info_key(msg):
    """
    Return a hashable key of every CameraInfo field a :class:`PinholeCamera` is built from.

    A cache of cameras built from camera_info must key on all of them (model, D, K, size):
    an info that differs in any one must be rebuilt, or refused as a fresh one would be.
    """
    return tuple(v if isinstance(v, (str, int)) else tuple(v)
                 for v in (getattr(msg, name) for name in CAMERA_INFO_FIELDS))


def _positive_int(value, name):
    """Return ``value`` as a positive int, or raise ValueError naming it."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ValueError(f'{name} must be a positive integer, got {value!r}')
    if not np.isfinite(value) or int(value) != value or value <= 0:
        raise ValueError(f'{name} must be a positive integer, got {value!r}')
    return int(value)


def matrix_block(data, key, source, rows=None, cols=None):
    """Return the flat data of a ``{rows, cols, data}`` YAML block, checked against its size."""
    if key not in data:
        raise ValueError(f'{source}: missing key {key!r}')
    block = data[key]
    if not isinstance(block, dict):
        raise ValueError(f'{source}: {key!r} must be a mapping with rows, cols and data')
    for field in ('rows', 'cols', 'data'):
        if field not in block:
            raise ValueError(f'{source}: missing key {key}.{field}')
    n_rows, n_cols, values = block['rows'], block['cols'], block['data']
    for field, got, want in (('rows', n_rows, rows), ('cols', n_cols, cols)):
        if isinstance(got, bool) or not isinstance(got, numbers.Integral) or got < 0:
            raise ValueError(f'{source}: {key}.{field} must be a non-negative integer, '
                             f'got {got!r}')
        if want is not None and got != want:
            raise ValueError(f'{source}: {key}.{field} must be {want}, got {got}')
    if not isinstance(values, (list, tuple)):
        raise ValueError(f'{source}: {key}.data must be a list, got {values!r}')
    if len(values) != n_rows * n_cols:
        raise ValueError(f'{source}: {key}.data has {len(values)} values, expected '
                         f'rows*cols = {n_rows * n_cols}')
    return as_array(values, (n_rows * n_cols,), f'{source}: {key}.data')


class PinholeCamera:
    """Pinhole camera model with the OpenCV plumb_bob / rational_polynomial distortion."""

    def __init__(self, K, width, height, dist=None, distortion_model='plumb_bob'):
        """Validate and store intrinsics, image size and distortion coefficients."""
        K = as_array(K, (3, 3), 'K')
        if not np.array_equal(K[2], [0.0, 0.0, 1.0]):
            raise ValueError(f'K last row must be [0, 0, 1], got {K[2].tolist()}')
        if K[0, 0] <= 0 or K[1, 1] <= 0:
            raise ValueError(f'K focal lengths must be positive, got fx={K[0, 0]}, '
                             f'fy={K[1, 1]}')
        if distortion_model not in DIST_LENGTHS:
            raise ValueError(f'unsupported distortion model {distortion_model!r}; '
                             f'expected one of {sorted(DIST_LENGTHS)}')
        lengths = DIST_LENGTHS[distortion_model]
        if dist is None:
            dist = np.zeros(max(lengths))
        else:
            dist = np.asarray(dist, dtype=float) if not isinstance(dist, np.ndarray) else dist
            dist = as_array(np.ravel(dist), (None,), 'dist')
        if dist.size not in lengths:
            raise ValueError(f'{distortion_model} needs {" or ".join(map(str, lengths))} '
                             f'distortion coefficients, got {dist.size}')
        self.K = K.copy()
        self.K_inv = np.linalg.inv(self.K)
        self.width = _positive_int(width, 'width')
        self.height = _positive_int(height, 'height')
        self.dist = dist.copy()
        self.distortion_model = distortion_model
        coeffs = np.zeros(8)
        coeffs[:dist.size] = dist
        self._coeffs = coeffs
        self._distorted = bool(np.any(coeffs != 0.0))
        self._rational = bool(np.any(coeffs[5:] != 0.0))

    @property
    def fx(self):
        """Return the horizontal focal length in pixels."""
        return float(self.K[0, 0])

    @property
    def fy(self):
        """Return the vertical focal length in pixels."""
        return float(self.K[1, 1])

    @property
    def cx(self):
        """Return the principal point column."""
        return float(self.K[0, 2])

    @property
    def cy(self):
        """Return the principal point row."""
        return float(self.K[1, 2])

    def __repr__(self):
        """Return a short description."""
        return (f'PinholeCamera({self.width}x{self.height}, fx={self.fx:.2f}, '
                f'fy={self.fy:.2f}, cx={self.cx:.2f}, cy={self.cy:.2f}, '
                f'{self.distortion_model}, dist={np.round(self.dist, 6).tolist()})')

    # -- internal helpers on normalized (N, 2) coordinates -------------------------------

    def _to_pixels(self, xy):
        """Return K (x, y, 1) for normalized (N, 2) coordinates."""
        return xy @ self.K[:2, :2].T + self.K[:2, 2]

    def _to_normalized(self, uv):
        """Return K^-1 (u, v, 1) for (N, 2) pixels."""
        return uv @ self.K_inv[:2, :2].T + self.K_inv[:2, 2]

    def _distort(self, xy, jacobian=False):
        """Return distorted normalized coordinates and, if asked, the (N, 2, 2) Jacobian."""
        k1, k2, p1, p2, k3, k4, k5, k6 = self._coeffs
        x, y = xy[:, 0], xy[:, 1]
        r2 = x * x + y * y
        r4 = r2 * r2
        # the terms of zero coefficients add exact zeros: skipped, the same values (plumb_bob
        # has no rational part, den = 1)
        num = 1.0 + k1 * r2 + k2 * r4
        if self._rational:
            r6 = r4 * r2
            num = num + k3 * r6
            den = 1.0 + k4 * r2 + k5 * r4 + k6 * r6
            radial = num / den
        elif k3:
            num = num + k3 * (r4 * r2)
            radial = num
        else:
            radial = num
        out = np.empty_like(xy)
        out[:, 0] = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
        out[:, 1] = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
        if not jacobian:
            return out
        dnum = k1 + 2.0 * k2 * r2 + 3.0 * k3 * r4
        if self._rational:
            dden = k4 + 2.0 * k5 * r2 + 3.0 * k6 * r4
            dradial = (dnum * den - num * dden) / (den * den)
        else:
            dradial = dnum
        jac = np.empty((xy.shape[0], 2, 2))
        jac[:, 0, 0] = radial + 2.0 * x * x * dradial + 2.0 * p1 * y + 6.0 * p2 * x
        jac[:, 0, 1] = 2.0 * x * y * dradial + 2.0 * p1 * x + 2.0 * p2 * y
        jac[:, 1, 0] = 2.0 * x * y * dradial + 2.0 * p1 * x + 2.0 * p2 * y
        jac[:, 1, 1] = radial + 2.0 * y * y * dradial + 6.0 * p1 * y + 2.0 * p2 * x
        return out, jac

    def _undistort(self, xy_d, start=None):
        """
        Return undistorted normalized coordinates whose distortion is ``xy_d``.

        A guarded fixed-point iteration gives the start (or ``start``, e.g. OpenCV's), Newton's
        method with the analytic Jacobian the root to machine precision. Points that Newton
        does not settle from a given ``start`` are solved again from the fixed point; a
        ``start`` that already solves every point to Newton's tolerance is returned as it is.
        """
        xy = self._fixed_point(xy_d) if start is None else np.array(start, float)
        if start is not None and np.max(np.abs(self._distort(xy) - xy_d),
                                        initial=0.0) < _NEWTON_TOL:
            return xy
        for _ in range(_NEWTON_ITERS):
            dist, jac = self._distort(xy, jacobian=True)
            res = dist - xy_d
            if np.max(np.abs(res), initial=0.0) < _NEWTON_TOL:
                break
            a, b = jac[:, 0, 0], jac[:, 0, 1]
            c, d = jac[:, 1, 0], jac[:, 1, 1]
            det = a * d - b * c
            safe = np.abs(det) > 1e-12
            det = np.where(safe, det, 1.0)
            step = np.stack([(d * res[:, 0] - b * res[:, 1]) / det,
                             (a * res[:, 1] - c * res[:, 0]) / det], axis=1)
            xy = xy - np.where(safe[:, None], step, 0.0)
        if start is not None:
            res = np.abs(self._distort(xy) - xy_d).max(axis=1)
            unsettled = ~(res < 1e-12)  # also NaN
            if unsettled.any():
                xy[unsettled] = self._undistort(xy_d[unsettled])
        return xy

    def _fixed_point(self, xy_d):
        """Return the guarded fixed-point estimate of undistorted normalized coordinates."""
        k1, k2, p1, p2, k3, k4, k5, k6 = self._coeffs
        xy = xy_d.copy()
        for _ in range(_FIXED_POINT_ITERS):
            x, y = xy[:, 0], xy[:, 1]
            r2 = x * x + y * y
            r4 = r2 * r2
            r6 = r4 * r2
            num = 1.0 + k1 * r2 + k2 * r4 + k3 * r6
            den = 1.0 + k4 * r2 + k5 * r4 + k6 * r6
            with np.errstate(divide='ignore', invalid='ignore'):
                inv_radial = den / num
            dx = 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
            dy = p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
            candidate = np.stack([(xy_d[:, 0] - dx) * inv_radial,
                                  (xy_d[:, 1] - dy) * inv_radial], axis=1)
            ok = np.all(np.isfinite(candidate), axis=1) & (num > 0) & (den > 0)
            xy = np.where(ok[:, None], candidate, xy)
        return xy

    # -- public API ----------------------------------------------------------------------

    def project(self, points_cam, distort=True):
        """
        Project (3,) or (N, 3) optical-frame points to (2,) or (N, 2) pixels.

        With ``distort`` the OpenCV lens model is applied (as cv2.projectPoints), otherwise
        the ideal pinhole pixels K p / z are returned. Points with z <= 1e-9 raise
        SingularConfigurationError.
        """
        pts, single = as_points(points_cam, 3, 'points_cam')
        z = pts[:, 2]
        bad = np.flatnonzero(z <= MIN_DEPTH)
        if bad.size:
            i = int(bad[0])
            more = f' ({bad.size} points in total)' if bad.size > 1 else ''
            raise SingularConfigurationError(
                f'point {i} is behind the camera or on its optical plane '
                f'(z = {z[i]:.3g} <= {MIN_DEPTH:g}){more}')
        xy = pts[:, :2] / z[:, None]
        if distort and self._distorted:
            xy = self._distort(xy)
        uv = self._to_pixels(xy)
        return uv[0] if single else uv

    def normalize(self, uv):
        """Return normalized coordinates K^-1 (u, v, 1) of undistorted pixels."""
        pix, single = as_points(uv, 2, 'uv')
        xy = self._to_normalized(pix)
        return xy[0] if single else xy

    def distort_pixels(self, uv):
        """Return the distorted pixels of ideal (undistorted) pixels."""
        pix, single = as_points(uv, 2, 'uv')
        if self._distorted:
            pix = self._to_pixels(self._distort(self._to_normalized(pix)))
        else:
            pix = pix.copy()
        return pix[0] if single else pix

    def undistort_pixels(self, uv, start=None):
        """
        Return the undistorted pixels K (x_u, y_u, 1) of distorted pixels.

        Same result as cv2.undistortPoints(uv, K, dist, P=K), solved by fixed-point
        iteration and Newton refinement with the analytic Jacobian. Pixels outside the
        region where the distortion is invertible get the best estimate found. ``start``:
        estimates of the undistorted pixels (same shape) to begin Newton's method from
        instead of the fixed point, e.g. OpenCV's (in C, faster); same result.
        """
        pix, single = as_points(uv, 2, 'uv')
        if self._distorted:
            if start is not None:
                start = self._to_normalized(as_points(start, 2, 'start')[0])
            pix = self._to_pixels(self._undistort(self._to_normalized(pix), start))
        else:
            pix = pix.copy()
        return pix[0] if single else pix

    def in_image(self, uv, margin=0.0):
        """Return a mask of pixels inside [margin, width-1-margin] x [margin, height-1-margin]."""
        pix, single = as_points(uv, 2, 'uv')
        margin = float(margin)
        mask = ((pix[:, 0] >= margin) & (pix[:, 0] <= self.width - 1 - margin)
                & (pix[:, 1] >= margin) & (pix[:, 1] <= self.height - 1 - margin))
        return bool(mask[0]) if single else mask

    @classmethod
    def from_camera_info(cls, msg):
        """Build a camera from a sensor_msgs/CameraInfo message or a dict with its fields."""
        fields = {}
        for name in CAMERA_INFO_FIELDS:
            if isinstance(msg, dict):
                if name not in msg:
                    raise ValueError(f'CameraInfo is missing field {name!r}')
                fields[name] = msg[name]
            else:
                if not hasattr(msg, name):
                    raise ValueError(f'CameraInfo is missing field {name!r}')
                fields[name] = getattr(msg, name)
        k = as_array(np.ravel(np.asarray(fields['k'], dtype=float)), (9,), 'CameraInfo k')
        if k[0] == 0.0:
            raise ValueError('CameraInfo is uncalibrated (k[0] == 0)')
        d = np.ravel(np.asarray(fields['d'], dtype=float))
        model = fields['distortion_model'] or 'plumb_bob'
        return cls(k.reshape(3, 3), fields['width'], fields['height'],
                   dist=d if d.size else None, distortion_model=model)

    def to_camera_info_dict(self):
        """Return a dict with the sensor_msgs/CameraInfo fields of this camera."""
        p = np.hstack([self.K, np.zeros((3, 1))])
        return {
            'width': self.width,
            'height': self.height,
            'distortion_model': self.distortion_model,
            'd': self.dist.tolist(),
            'k': self.K.ravel().tolist(),
            'r': np.eye(3).ravel().tolist(),
            'p': p.ravel().tolist(),
        }

    def to_dict(self, camera_name='camera'):
        """Return the ROS camera_calibration YAML structure of this camera (see from_dict)."""
        def block(values, rows, cols):
            return {'rows': rows, 'cols': cols, 'data': [float(v) for v in np.ravel(values)]}
        return {
            'image_width': self.width,
            'image_height': self.height,
            'camera_name': str(camera_name),
            'camera_matrix': block(self.K, 3, 3),
            'distortion_model': self.distortion_model,
            'distortion_coefficients': block(self.dist, 1, self.dist.size),
            'rectification_matrix': block(np.eye(3), 3, 3),
            'projection_matrix': block(np.hstack([self.K, np.zeros((3, 1))]), 3, 4),
        }

    @classmethod
    def from_dict(cls, data, source='<dict>'):
        """Build a camera from a loaded ROS camera_calibration YAML structure."""
        if not isinstance(data, dict):
            raise ValueError(f'{source}: camera calibration must be a mapping, '
                             f'got {type(data).__name__}')
        for key in ('image_width', 'image_height'):
            if key not in data:
                raise ValueError(f'{source}: missing key {key!r}')
        try:
            width = _positive_int(data['image_width'], 'image_width')
            height = _positive_int(data['image_height'], 'image_height')
        except ValueError as exc:
            raise ValueError(f'{source}: {exc}') from None
        K = matrix_block(data, 'camera_matrix', source, rows=3, cols=3).reshape(3, 3)
        model = data.get('distortion_model', 'plumb_bob')
        if model not in DIST_LENGTHS:
            raise ValueError(f'{source}: unsupported distortion_model {model!r}; '
                             f'expected one of {sorted(DIST_LENGTHS)}')
        dist = matrix_block(data, 'distortion_coefficients', source)
        for key, rows, cols in (('rectification_matrix', 3, 3), ('projection_matrix', 3, 4)):
            if key in data:
                matrix_block(data, key, source, rows=rows, cols=cols)
        try:
            return cls(K, width, height, dist=dist if dist.size else None,
                       distortion_model=model)
        except ValueError as exc:
            raise ValueError(f'{source}: {exc}') from None

    @classmethod
    def from_yaml(cls, path):
        """Build a camera from a ROS camera_calibration YAML file."""
        path = str(path)
        with open(path, 'r', encoding='utf-8') as handle:
            try:
                data = yaml.safe_load(handle)
            except yaml.YAMLError as exc:
                raise ValueError(f'{path}: invalid YAML: {exc}') from None
        return cls.from_dict(data, source=path)
