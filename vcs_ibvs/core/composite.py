"""
The virtual composite camera model (Dean-Leon & Cheng 2014, Sec. III).

The left camera and a virtual camera at the right camera's center, rotated about the left y
axis, form the composite camera: X_s = [u_l, v_l, u_rv] (eq. 6). Right-image points reach the
virtual camera through the pure-rotation homography H = K_r R_v R_lr K_r^-1 (Sec. III-A.1.a).
Frame 0_w has the left camera's orientation; ``origin_in_left`` places it. The model is the
general form: both cameras' full translations in 0_w, 0_w anywhere. Eq. (4)-(9) are the
special case origin = (0, 0, z_l) on the left axis and the right center on 0_w's x axis.

Every method takes one point, marker or pose, or a batch of them in leading dimensions
(e.g. (B, 4, 3) corners of B markers), so Monte-Carlo studies run vectorised. The math is
written once in component form (:mod:`vcs_ibvs.core.components`): one marker runs on Python
floats (the node's message, no numpy call on a tiny array), a batch on arrays of its shape.
"""

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from vcs_ibvs.core.components import (affine, affine3, batch_of, cross, dot, first_bad, join,
                                      norm, scale, split, sub, tmatvec)
from vcs_ibvs.core.rig import load_yaml, StereoRig
from vcs_ibvs.core.rotations import rot_y, zyz_from_matrix
from vcs_ibvs.core.validation import as_batch, SingularConfigurationError

#: ArUco corner indices (0 TL, 1 TR, 2 BR, 3 BL) used as the paper's p1, p2, p3. With them
#: p1 - p2 runs along the marker's +x and p2 - p3 along its +y, so R_s (eq. 15) matches the
#: marker frame (x right, y up, z out of the marker) when the visual map is a scaling.
PAPER_CORNERS = (1, 0, 3)

ANGULAR_MODES = ('paper', 'exact')
MIN_DEPTH = 1e-6  # metres; a point this close to a principal plane has no projection


def _refuse(mask, batch, message, item=None, value=None):
    """
    Raise SingularConfigurationError if a mask is true anywhere, naming the first place.

    ``message`` is formatted with ``place``, the batch index followed by ``item`` (e.g. the
    point of a marker) where one is given, and ``value``, the value of ``value`` there.
    Callers test ``bad is not False`` first: one item's mask is a bool, and a false one then
    costs no call (a marker's pose and Jacobian check about twenty).
    """
    if batch is None and not mask:
        return
    at = first_bad(mask, batch)
    if at is None:
        return
    if item is None:
        place = at
    elif batch is None:
        place = item
    else:
        place = (at if isinstance(at, tuple) else (at,)) + (item,)
    if value is not None and batch is not None:
        value = np.broadcast_to(value, batch)[at]
    raise SingularConfigurationError(message.format(place=place, value=value))


def diagonal_intersection(corners):
    """
    Return the intersection of a quad's diagonals (0-2 and 1-3): (..., 4, 2) -> (..., 2).

    The image of a planar square's center is this point, not the mean of the corner images.
    """
    c, batch = split(as_batch(corners, (4, 2), 'corners'), (4, 2))
    return join(_diagonal_intersection(c, batch), batch)


def _line(p, q):
    """Return the homogeneous line through two pixels: (p, 1) x (q, 1)."""
    return (p[1] - q[1], q[0] - p[0], p[0] * q[1] - p[1] * q[0])


def _diagonal_intersection(c, batch, quad='quad'):
    """Return :func:`diagonal_intersection` of corner components, [u, v]."""
    d1, d2 = _line(c[0], c[2]), _line(c[1], c[3])
    x = cross(d1, d2)
    bad = abs(x[2]) <= 1e-12 * norm(d1) * norm(d2)
    if bad is not False:
        _refuse(bad, batch, quad + ' {place}: diagonals are parallel or coincide, corners are '
                'degenerate')
    return [x[0] / x[2], x[1] / x[2]]


def _corner_mean(c, batch):
    """Return the mean of four corner components (the center of a planar square)."""
    return [(c[0][j] + c[1][j] + c[2][j] + c[3][j]) / 4.0 for j in range(len(c[0]))]


def paper_points(corners):
    """
    Return the paper's four points [p1, p2, p3, p4] from four ArUco-ordered corners.

    2-D corners (pixels) give p4 as the diagonal intersection; 3-D corners of a planar
    square give p4 as their mean (the same point). Shape (..., 4, 2) or (..., 4, 3).
    """
    c = np.asarray(corners, dtype=float)
    tail, center = ((4, 2), _diagonal_intersection) if c.shape[-1:] == (2,) else \
        ((4, 3), _corner_mean)
    comps, batch = split(as_batch(c, tail, 'corners'), tail)
    return join(_paper_points(comps, batch, center), batch)


def _paper_points(c, batch, center, *args):
    """Return [p1, p2, p3, p4] of corner components, p4 = ``center(c, batch, *args)``."""
    return [c[k] for k in PAPER_CORNERS] + [center(c, batch, *args)]


@dataclass(frozen=True)
class VisualPose:
    """
    A 6-D visual pose (eq. 13-16), or a batch of them in leading dimensions.

    ``position`` is X_s of p4 (pixels), ``rotation`` the orthonormalised R_s, ``zyz`` its
    ZYZ Euler angles (rad, computed when first read), ``points_visual`` X_s of p1..p4 and
    ``points`` p1..p4 in 0_w (metres, reconstructed from the pixels), which the Jacobians need.
    """

    position: np.ndarray
    rotation: np.ndarray
    points_visual: np.ndarray
    points: np.ndarray

    @cached_property
    def zyz(self):
        """Return the ZYZ Euler angles of ``rotation`` (rad), (..., 3)."""
        return zyz_from_matrix(self.rotation)


def visual_rotation_frame(Xs1, Xs2, Xs3):
    """
    Return (R_s, a, b) for eq. (15)-(16), orthonormalised by Gram-Schmidt.

    a = X_s1 - X_s2 and b = -(X_s3 - X_s2) = X_s2 - X_s3. The paper's columns
    [a/|a|, b/|b|, a/|a| x b/|b|] are not orthogonal in the anisotropic visual space; here
    x = a/|a| is kept as printed, y is b made orthogonal to x, z = x cross y.
    """
    (X1, b1), (X2, b2), (X3, b3) = (split(as_batch(X, (3,), name), (3,)) for X, name in
                                    ((Xs1, 'Xs1'), (Xs2, 'Xs2'), (Xs3, 'Xs3')))
    batch = batch_of(b1, b2, b3)
    a, b = sub(X1, X2), sub(X2, X3)
    return join(_visual_rotation_frame(a, b, batch), batch), join(a, batch), join(b, batch)


def _visual_rotation_frame(a, b, batch):
    """Return R_s of :func:`visual_rotation_frame` (rows of components) from its edges a, b."""
    na = norm(a)
    bad = na < 1e-12
    if bad is not False:
        _refuse(bad, batch, 'visual rotation undefined: X_s1 equals X_s2')
    x = (a[0] / na, a[1] / na, a[2] / na)
    b_perp = sub(b, scale(dot(x, b), x))
    nb = norm(b_perp)
    bad = nb <= 1e-9 * norm(b)  # nb = 0 too
    if bad is not False:
        _refuse(bad, batch, 'visual rotation undefined: edge vectors are parallel')
    y = (b_perp[0] / nb, b_perp[1] / nb, b_perp[2] / nb)
    z = cross(x, y)
    return ((x[0], y[0], z[0]), (x[1], y[1], z[1]), (x[2], y[2], z[2]))


class VirtualCompositeCamera:
    """
    The composite camera of eq. (4)-(13) for a :class:`StereoRig`.

    ``origin``: 0_w in the left camera frame (metres); ``None`` takes the paper's placement,
    the intersection of the left optical axis with the virtual camera's axis, where the rig
    allows it. ``virtual_rotation_deg``: rotation of the virtual camera about the left y axis;
    a point p (left axes) has virtual coordinates q = R_y(angle) (p - c), c the right center.
    With 90 deg q = (p_z - c_z, p_y - c_y, c_x - p_x): the virtual camera looks along -x.
    """

    def __init__(self, rig, origin=None, virtual_rotation_deg=90.0):
        if not isinstance(rig, StereoRig):
            raise ValueError('rig must be a StereoRig')
        angle = float(virtual_rotation_deg)
        if not np.isfinite(angle):
            raise ValueError('virtual_rotation_deg must be finite')
        self.rig = rig
        self.virtual_rotation_deg = angle
        self.R_v = rot_y(np.radians(angle))
        self.center = rig.t_lr.copy()
        if origin is None:
            self.origin_in_left = self._paper_origin()
        else:
            self.origin_in_left = as_batch(origin, (3,), 'origin')
            if self.origin_in_left.shape != (3,):
                raise ValueError(f'origin must have shape (3,), got {self.origin_in_left.shape}')
        Kl, Kr = rig.left.K, rig.right.K
        self.H = Kr @ self.R_v @ rig.R_lr @ np.linalg.inv(Kr)
        self.F = np.diag([Kl[0, 0], Kl[1, 1], Kr[0, 0]])
        self.C = np.array([Kl[0, 2], Kl[1, 2], Kr[0, 2]])
        self.z_l = float(self.origin_in_left[2])
        self.z_r = float((self.R_v @ (self.origin_in_left - self.center))[2])
        # the constants of the component form, as Python floats (see vcs_ibvs.core.components)
        self._H = self.H.tolist()
        Kl_inv, o, c = np.linalg.inv(Kl), self.origin_in_left, self.center
        self._Kl_inv = Kl_inv.tolist()
        self._ray_in_virtual = (self.R_v @ Kl_inv).tolist()  # pixel -> virtual ray direction
        self._Rv = self.R_v.tolist()
        self._o = o.tolist()
        self._g = (self.R_v @ c).tolist()
        self._Kr0 = Kr[0].tolist()
        # X_s = [u_l, v_l, u_rv] of a point p in 0_w is (rows . p + offsets) / depths, rows the
        # left K's first two rows and K_r's first in left axes, and the depths (left, virtual)
        # are affine in p too: 3x4 and 2x4 maps [rows | offsets]
        rows = np.array([Kl[0], Kl[1], Kr[0] @ self.R_v, [0.0, 0.0, 1.0], self.R_v[2]])
        offsets = rows @ o - np.array([0.0, 0.0, rows[2] @ c, 0.0, self.R_v[2] @ c])
        self._rows = rows[:3].tolist()
        maps = np.column_stack([rows, offsets]).tolist()
        self._numerator_map, self._depth_map = maps[:3], maps[3:]

    def _paper_origin(self):
        """Place 0_w where the left optical axis meets the virtual camera's optical axis."""
        c = self.center
        sin_a = np.sin(np.radians(self.virtual_rotation_deg))
        axis = self.R_v[2]  # virtual optical axis in left coordinates
        if abs(c[1]) > 0.01 * np.linalg.norm(c) or abs(sin_a) < 1e-6:
            raise ValueError(
                'the paper placement of 0_w needs the virtual optical axis to meet the left '
                'optical axis (right center on the left x-z plane, virtual rotation not 0 or '
                '180 deg); pass origin= (e.g. the workspace_center of the rig)')
        t = -c[0] / axis[0]
        origin = np.array([0.0, 0.0, c[2] + t * axis[2]])
        if origin[2] < 0.01 or t < 0.01:
            raise ValueError(
                f'the paper placement of 0_w lies {origin[2]:.3f} m in front of the left camera '
                f'and {t:.3f} m in front of the virtual camera (z_l = 0 is singular); pass '
                'origin= (e.g. the workspace_center of the rig)')
        return origin

    @classmethod
    def from_yaml(cls, path, origin='config', virtual_rotation_deg=None):
        """
        Build the model from a rig file with an optional ``virtual_camera`` block.

        The block holds ``origin`` (``paper``, ``workspace_center`` or [x, y, z] in the
        left frame) and ``rotation_deg``; arguments other than the defaults override it.
        """
        rig = StereoRig.from_yaml(path)
        block = load_yaml(path).get('virtual_camera') or {}
        if not isinstance(block, dict):
            raise ValueError(f'{path}: virtual_camera must be a mapping')
        choice = block.get('origin', 'paper') if origin == 'config' else origin
        if isinstance(choice, str):
            if choice == 'paper':
                choice = None
            elif choice == 'workspace_center':
                if rig.workspace_center is None:
                    raise ValueError(f'{path}: origin workspace_center but no workspace_center')
                choice = rig.workspace_center
            else:
                raise ValueError(f'{path}: virtual_camera.origin {choice!r} is not paper, '
                                 'workspace_center or a 3-vector')
        angle = (block.get('rotation_deg', 90.0) if virtual_rotation_deg is None
                 else virtual_rotation_deg)
        return cls(rig, origin=choice, virtual_rotation_deg=angle)

    # -- projections ------------------------------------------------------------------------

    def depths(self, p0):
        """Return the depths of points in 0_w in the left and the virtual camera, (..., 2)."""
        p, batch = split(as_batch(p0, (3,), 'p0'), (3,))
        return join(affine3(self._depth_map, p), batch)

    def visual_position(self, p0):
        """Return X_s = [u_l, v_l, u_rv] (eq. 6-7, general form) of (..., 3) points."""
        p, batch = split(as_batch(p0, (3,), 'p0'), (3,))
        return join(self._projection(p, batch)[0], batch)

    def _projection(self, p, batch, item=None):
        """Return X_s and the depths (left, virtual) of a point's components in 0_w."""
        z_l, z_v = self._depths(p, batch, item)
        n0, n1, n2 = affine3(self._numerator_map, p)
        return (n0 / z_l, n1 / z_l, n2 / z_v), (z_l, z_v)

    def _depths(self, p, batch, item=None):
        """Return the depths (left, virtual) of a point's components; refuse one behind."""
        z_l, z_v = affine3(self._depth_map, p)
        bad = z_l < MIN_DEPTH
        if bad is not False:
            _refuse(bad, batch, 'point {place} is behind or on the principal plane of the left '
                    'camera (depth {value:.3g} m)', item, z_l)
        bad = z_v < MIN_DEPTH
        if bad is not False:
            _refuse(bad, batch, 'point {place} is behind or on the principal plane of the '
                    'virtual camera (depth {value:.3g} m)', item, z_v)
        return z_l, z_v

    def to_virtual(self, uv_right):
        """Map undistorted right-image pixels (..., 2) into the virtual camera through H."""
        uv, batch = split(as_batch(uv_right, (2,), 'uv_right'), (2,))
        return join(self._to_virtual(uv, batch), batch)

    def _to_virtual(self, uv, batch, item=None):
        """Return :meth:`to_virtual` of a pixel's components, [u, v]."""
        h = affine(self._H, uv[0], uv[1])
        # h_z <= 1e-9 max |h_i|: h_z <= 0, or positive and small beside h_x or h_y
        bad = (h[2] <= 0.0) | (h[2] <= 1e-9 * abs(h[0])) | (h[2] <= 1e-9 * abs(h[1]))
        if bad is not False:
            _refuse(bad, batch, 'right pixel {place} maps behind or onto the principal plane of '
                    'the virtual camera', item)
        return (h[0] / h[2], h[1] / h[2])

    def visual_position_from_pixels(self, uv_left, uv_right):
        """Return X_s from undistorted left and right pixels (the measured path of eq. 6)."""
        ul = as_batch(uv_left, (2,), 'uv_left')
        ur = as_batch(uv_right, (2,), 'uv_right')
        if ul.shape != ur.shape:
            raise ValueError(f'uv_left {ul.shape} and uv_right {ur.shape} differ in shape')
        return np.concatenate([ul, self.to_virtual(ur)[..., :1]], axis=-1)

    def points_from_visual(self, Xs):
        """
        Return the 0_w points whose visual position is X_s (the inverse of eq. 6).

        (u_l, v_l) fix the left ray p = lambda d; u_rv fixes lambda, linearly.
        """
        X, batch = split(as_batch(Xs, (3,), 'Xs'), (3,))
        return join(self._points_from_visual(X, batch), batch)

    def _points_from_visual(self, X, batch, item=None):
        """Return :meth:`points_from_visual` of X_s's components."""
        d = affine(self._Kl_inv, X[0], X[1])
        e = affine(self._ray_in_virtual, X[0], X[1])  # R_v d
        Kr0 = self._Kr0
        row = (Kr0[0], Kr0[1], Kr0[2] - X[2])  # (K_r row 0 - u_rv e_z) . q = 0
        den = dot(row, e)
        bad = abs(den) < 1e-10 * norm(row) * norm(e)
        if bad is not False:
            _refuse(bad, batch, 'visual point {place} lies on the singular set of J_v (depth '
                    'unobservable)', item)
        return sub(scale(dot(row, self._g) / den, d), self._o)

    # -- Jacobians --------------------------------------------------------------------------

    def linear_jacobian(self, p0):
        """
        Return J_img_v = F J_v (eq. 8-9, general form): dX_s/dp0, (3, 3) or (N, 3, 3).

        det(J_v) = 0 off the principal planes exactly where p_x c_z = p_z c_x (left frame):
        the left ray, seen from above, passes through the right center (the paper's
        condition iii, x0 = z0 + z_l, is this set only when z_l = z_r).
        """
        p, batch = split(as_batch(p0, (3,), 'p0'), (3,))
        return join(self._linear_jacobian(p, batch), batch)

    def _linear_jacobian(self, p, batch, item=None, Xs=None):
        """
        Return :meth:`linear_jacobian` of a point's components (rows).

        ``Xs``: the point's X_s where it is known (a :class:`VisualPose`'s), else projected.
        """
        # d(k . p / z)/dp = (k - (k . p / z) dz/dp) / z for an image row k of a pinhole camera;
        # dz/dp is e_z in the left camera, the virtual camera's optical axis (R_v row 2) in it
        if Xs is None:
            (X0, X1, X2), (z_l, z_v) = self._projection(p, batch, item)
        else:
            (X0, X1, X2), (z_l, z_v) = Xs, self._depths(p, batch, item)
        (k0, k1, k2), e = self._rows, self._Rv[2]
        return ((k0[0] / z_l, k0[1] / z_l, (k0[2] - X0) / z_l),
                (k1[0] / z_l, k1[1] / z_l, (k1[2] - X1) / z_l),
                ((k2[0] - X2 * e[0]) / z_v, (k2[1] - X2 * e[1]) / z_v, (k2[2] - X2 * e[2]) / z_v))

    def visual_rotation(self, Xs1, Xs2, Xs3):
        """Return the orthonormalised visual rotation R_s of eq. (15)-(16), (..., 3, 3)."""
        return visual_rotation_frame(Xs1, Xs2, Xs3)[0]

    def paper_angular_jacobian(self):
        """
        Return eq. (12) as printed with the obvious fix: J_img_w = F_s^-1 F_0, constant.

        F_s = diag(f_yl/(z_l+1), f_xl/(z_r+1), f_xl/z_l); F_0 is printed with two entries,
        diag(f_xr/z_r, f_xl/z_l); its missing third entry is taken as f_yl/z_l, which makes
        the third scale f_yl/f_xl, the exact value at 0_w's origin (a rotation about the left
        optical axis is seen in the left image only). z_l and z_r are 0_w's depths in the
        left and virtual cameras (metres: the +1 is in metres).
        """
        if self.z_l <= 0 or self.z_r <= 0:
            raise SingularConfigurationError(
                f'eq. (12) needs 0_w in front of both cameras (z_l = {self.z_l:.3f}, '
                f'z_r = {self.z_r:.3f})')
        fxl, fyl, fxr = np.diag(self.F)
        F0 = np.array([fxr / self.z_r, fxl / self.z_l, fyl / self.z_l])
        Fs = np.array([fyl / (self.z_l + 1.0), fxl / (self.z_r + 1.0), fxl / self.z_l])
        return np.diag(F0 / Fs)

    def rotation_jacobian(self, points):
        """
        Return the exact 3x6 derivative of the visual angular velocity w_s (dR_s = S(w_s) R_s).

        The twist is [v, w]: v the velocity of p4, w the angular velocity, both in 0_w.
        Corner velocities dp_k = v + w x (p_k - p4) pass through J_img_v (eq. 8) and the
        derivative of the Gram-Schmidt frame of :func:`visual_rotation_frame`.
        """
        P, batch = _paper_point_components(points)
        J = [self._linear_jacobian(P[k], batch, k) for k in range(3)]
        return join(self._rotation_jacobian(P, points, J, batch), batch)

    def _rotation_jacobian(self, P, points, J, batch):
        """
        Return :meth:`rotation_jacobian` (rows) from p1..p4 and J_img_v at p1..p3.

        A :class:`VisualPose` brings its own X_s and R_s (no second eq. 6 and frame).
        """
        if isinstance(points, VisualPose):
            Xs = split(points.points_visual, (4, 3))[0]
            R = split(points.rotation, (3, 3))[0]
        else:
            Xs = [self._projection(P[k], batch, k)[0] for k in range(3)]
            R = None
        a, b = sub(Xs[0], Xs[1]), sub(Xs[1], Xs[2])
        if R is None:
            R = _visual_rotation_frame(a, b, batch)
        # R = [x, y, z] with x = a / |a|, y = (b - (x.b) x) / nb: |a| = x.a, nb = y.b
        x, y, z = zip(*R)
        na, xb, nb = dot(x, a), dot(x, b), dot(y, b)
        # w_s = M_a da + M_b db, the derivative of the Gram-Schmidt frame, in R's axes: w_s = R C,
        # C's rows (z.db - (x.b) z.da / |a|) / nb, -z.da / |a| and y.da / |a|, with
        # da = dp_1 - dp_2 and db = dp_2 - dp_3 of the twist [v, w]
        p4 = P[3]
        z1, z2, z3 = (_along(z, J_k, sub(P_k, p4)) for J_k, P_k in zip(J, P))
        y1, y2 = (_along(y, J_k, sub(P_k, p4)) for J_k, P_k in zip(J[:2], P))
        s = xb / na
        (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = R
        w0, w1, w2 = [], [], []  # the rows of R C, column by column of the twist
        for z1_c, z2_c, z3_c, y1_c, y2_c in zip(z1, z2, z3, y1, y2):
            c0 = (z2_c - z3_c - s * (z1_c - z2_c)) / nb
            c1 = (z2_c - z1_c) / na
            c2 = (y1_c - y2_c) / na
            w0.append(r00 * c0 + r01 * c1 + r02 * c2)
            w1.append(r10 * c0 + r11 * c1 + r12 * c2)
            w2.append(r20 * c0 + r21 * c1 + r22 * c2)
        return [w0, w1, w2]

    def angular_jacobian(self, points=None, mode='exact'):
        """Return J_img_w (3x3): eq. (12) (``paper``) or the exact dw_s/dw (``exact``)."""
        if mode == 'paper':
            return self.paper_angular_jacobian()
        if mode == 'exact':
            if points is None:
                raise ValueError('the exact angular Jacobian needs the points p1..p4')
            return self.rotation_jacobian(points)[..., 3:]
        raise ValueError(f'angular Jacobian mode {mode!r} is not one of {ANGULAR_MODES}')

    def jacobian(self, points, mode='exact'):
        """
        Return the 6x6 visual Jacobian J_img of eq. (13) at p1..p4 (4x3 array or VisualPose).

        ``paper``: blockdiag(J_img_v(p4), eq. 12). ``exact``: the true derivative of
        [X_s, w_s], block lower-triangular: the visual rotation also moves when p4 translates.
        A VisualPose's own X_s and R_s are used (its points are not projected again).
        """
        if mode not in ANGULAR_MODES:
            raise ValueError(f'angular Jacobian mode {mode!r} is not one of {ANGULAR_MODES}')
        P, batch = _paper_point_components(points)
        Xs = split(points.points_visual, (4, 3))[0] if isinstance(points, VisualPose) else \
            (None,) * 4
        zeros = (0.0, 0.0, 0.0)
        if mode == 'paper':
            J = self._linear_jacobian(P[3], batch, 3, Xs[3])
            angular = [zeros + tuple(w) for w in self.paper_angular_jacobian().tolist()]
        else:
            J = [self._linear_jacobian(P_k, batch, k, X_k) for k, (P_k, X_k) in
                 enumerate(zip(P, Xs))]
            angular = self._rotation_jacobian(P, points, J[:3], batch)
            J = J[3]
        return join([J_i + zeros for J_i in J] + angular, batch)

    # -- visual pose ------------------------------------------------------------------------

    def visual_pose(self, corners_left, corners_right):
        """
        Return the :class:`VisualPose` of a marker from its undistorted corner pixels.

        Corners are (..., 4, 2) each in ArUco order; p4 is the diagonal intersection in each
        image.
        """
        cl = as_batch(corners_left, (4, 2), 'corners_left')
        cr = as_batch(corners_right, (4, 2), 'corners_right')
        if cl.shape != cr.shape:
            raise ValueError(f'corners_left {cl.shape} and corners_right {cr.shape} differ in '
                             'shape')
        (left, batch), (right, _) = split(cl, (4, 2)), split(cr, (4, 2))
        left = _paper_points(left, batch, _diagonal_intersection, 'left quad')
        right = _paper_points(right, batch, _diagonal_intersection, 'right quad')
        # X_s = [u_l, v_l, u_rv] (eq. 6)
        Xs = [[uv[0], uv[1], self._to_virtual(uv_r, batch, k)[0]]
              for k, (uv, uv_r) in enumerate(zip(left, right))]
        return self._pose(Xs, [self._points_from_visual(X, batch, k) for k, X in enumerate(Xs)],
                          batch)

    def visual_pose_of_corners(self, corners_0w):
        """Return the :class:`VisualPose` of square markers from 3-D corners (..., 4, 3)."""
        c, batch = split(as_batch(corners_0w, (4, 3), 'corners_0w'), (4, 3))
        P = _paper_points(c, batch, _corner_mean)
        return self._pose([self._projection(P_k, batch, k)[0] for k, P_k in enumerate(P)], P,
                          batch)

    def _pose(self, Xs, points, batch):
        """Return the :class:`VisualPose` of X_s and 0_w components of p1..p4."""
        R_s = _visual_rotation_frame(sub(Xs[0], Xs[1]), sub(Xs[1], Xs[2]), batch)
        return VisualPose(position=join(Xs[3], batch), rotation=join(R_s, batch),
                          points_visual=join(Xs, batch), points=join(points, batch))

    def __repr__(self):
        return (f'VirtualCompositeCamera({self.rig.name!r}, virtual_rotation_deg='
                f'{self.virtual_rotation_deg:g}, origin_in_left='
                f'{np.round(self.origin_in_left, 4).tolist()})')


def _along(u, J, d):
    """
    Return u . dp/d[v, w] (6 components) of a point p at d from p4, J = J_img_v at p.

    dp = J (v + w x d): the rows of the derivative are [J_i, d x J_i], and u's combination
    of them is [J^T u, d x J^T u].
    """
    Ju = tmatvec(J, u)
    return Ju + cross(d, Ju)


def _paper_point_components(points):
    """Return (components, batch) of p1..p4 (..., 4, 3) from an array or a VisualPose."""
    P = points.points if isinstance(points, VisualPose) else as_batch(points, (4, 3), 'points')
    return split(P, (4, 3))
