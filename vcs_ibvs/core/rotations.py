"""
SO(3) helpers: skew/vee, exp/log, ZYZ Euler angles and their rate matrix.

ZYZ convention: ``angles = (phi, theta, psi)`` with ``R = Rz(phi) @ Ry(theta) @ Rz(psi)``,
``theta`` in [0, pi], ``phi`` and ``psi`` in (-pi, pi].  The spatial angular velocity
(``dR/dt = S(omega) R``) is ``omega = B(angles) @ d(angles)/dt`` with

    B = [[0, -sin(phi), cos(phi) sin(theta)],
         [0,  cos(phi), sin(phi) sin(theta)],
         [1,  0,        cos(theta)]],          det(B) = -sin(theta).

The paper (Dean-Leon & Cheng, Humanoids 2014) prints this matrix as eq. (14) with its
columns in the order (psi, theta, phi), i.e. ``B[:, ::-1]`` multiplying
``(dpsi, dtheta, dphi)``.  This was checked numerically against central finite
differences of ``R(angles(t))`` (agreement to ~1e-10 with step 1e-6; the printed
matrix applied to ``(dphi, dtheta, dpsi)`` is wrong by O(1)), see test/test_rotations.py.
"""

import math

import numpy as np

from vcs_ibvs.core.validation import as_array, as_rotation

_ZYZ_SINGULAR_TOL = 1e-9
_SERIES_TOL = 1e-4
_ORIENTATION_MODES = ('axis_angle', 'zyz')


def _as_angle(value, name):
    return float(as_array(value, (), name))


def wrap_angle(a):
    """Return ``a`` (radians, scalar or array) wrapped to (-pi, pi]."""
    arr = as_array(a, np.shape(a), 'a')
    w = math.pi - np.mod(math.pi - arr, 2.0 * math.pi)
    w = np.where(w <= -math.pi, w + 2.0 * math.pi, w)
    w = np.where((arr > -math.pi) & (arr <= math.pi), arr, w)  # in range: keep exactly
    return float(w) if w.ndim == 0 else w


def _wrap(a):
    if -math.pi < a <= math.pi:
        return a
    w = math.pi - math.fmod(math.pi - a, 2.0 * math.pi)
    if w > math.pi:
        w -= 2.0 * math.pi
    elif w <= -math.pi:
        w += 2.0 * math.pi
    return w


def skew(w):
    """Return the 3x3 skew matrix S(w) with S(w) @ v == cross(w, v)."""
    x, y, z = as_array(w, (3,), 'w')
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def vee(S):
    """Return the vector w of the skew-symmetric part of S, the inverse of ``skew``."""
    S = as_array(S, (3, 3), 'S')
    return 0.5 * np.array([S[2, 1] - S[1, 2], S[0, 2] - S[2, 0], S[1, 0] - S[0, 1]])


def rot_x(a):
    """Return the rotation by ``a`` radians about the x axis."""
    a = _as_angle(a, 'a')
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(a):
    """Return the rotation by ``a`` radians about the y axis."""
    a = _as_angle(a, 'a')
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(a):
    """Return the rotation by ``a`` radians about the z axis."""
    a = _as_angle(a, 'a')
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def matrix_from_zyz(angles):
    """Return ``Rz(phi) @ Ry(theta) @ Rz(psi)`` for ``angles = (phi, theta, psi)``."""
    phi, theta, psi = as_array(angles, (3,), 'angles')
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    cp, sp = math.cos(psi), math.sin(psi)
    return np.array([
        [cf * ct * cp - sf * sp, -cf * ct * sp - sf * cp, cf * st],
        [sf * ct * cp + cf * sp, -sf * ct * sp + cf * cp, sf * st],
        [-st * cp, st * sp, ct],
    ])


def zyz_from_matrix(R):
    """
    Return ZYZ angles ``(phi, theta, psi)`` of rotation ``R``.

    ``theta = atan2(hypot(R02, R12), R22)`` lies in [0, pi]; ``phi``, ``psi`` in (-pi, pi].
    ``phi + psi`` (``phi - psi``) is always taken from the well-conditioned upper-left
    block when theta <= pi/2 (> pi/2), so the round trip is accurate close to the
    singularity.  On the singular set (theta within 1e-9 of 0 or pi) only ``phi + psi``
    (theta ~ 0) or ``phi - psi`` (theta ~ pi) is defined: ``psi = 0`` is returned and
    everything is put in ``phi`` (reconstruction error there is O(sin(theta)) <= 1e-9).
    """
    R = as_rotation(R, 'R')
    r = R.tolist()
    st = math.hypot(r[0][2], r[1][2])
    theta = math.atan2(st, r[2][2])
    if theta <= math.pi / 2:
        total = math.atan2(r[1][0] - r[0][1], r[0][0] + r[1][1])  # phi + psi
    else:
        total = math.atan2(-(r[1][0] + r[0][1]), r[1][1] - r[0][0])  # phi - psi
    if theta < _ZYZ_SINGULAR_TOL or theta > math.pi - _ZYZ_SINGULAR_TOL:
        return np.array([_wrap(total), theta, 0.0])
    phi = math.atan2(r[1][2], r[0][2])
    psi = total - phi if theta <= math.pi / 2 else phi - total
    return np.array([_wrap(phi), theta, _wrap(psi)])


def zyz_rate_matrix(angles):
    """
    Return B(angles) with ``omega = B @ d(phi, theta, psi)/dt`` (spatial angular velocity).

    Same matrix as the paper's eq. (14) with columns reordered to (phi, theta, psi);
    det(B) = -sin(theta), singular at theta = 0 or pi.
    """
    phi, theta, _ = as_array(angles, (3,), 'angles')
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    return np.array([[0.0, -sf, cf * st], [0.0, cf, sf * st], [1.0, 0.0, ct]])


def paper_zyz_rate_matrix(angles):
    """
    Return the paper's eq. (14) layout of B, i.e. ``zyz_rate_matrix(angles)[:, ::-1]``.

    It multiplies ``(dpsi, dtheta, dphi)`` (reversed rates), not ``(dphi, dtheta, dpsi)``;
    ``angles`` is still ``(phi, theta, psi)``.
    """
    return np.ascontiguousarray(zyz_rate_matrix(angles)[:, ::-1])


def exp_so3(w):
    """Return the rotation ``exp(S(w))`` (Rodrigues), using a series for small ``|w|``."""
    w = as_array(w, (3,), 'w')
    x, y, z = w.tolist()
    t2 = x * x + y * y + z * z
    if t2 < _SERIES_TOL * _SERIES_TOL:
        a = 1.0 - t2 / 6.0 * (1.0 - t2 / 20.0)
        b = 0.5 - t2 / 24.0 * (1.0 - t2 / 30.0)
    else:
        t = math.sqrt(t2)
        a = math.sin(t) / t
        h = math.sin(0.5 * t)
        b = 2.0 * h * h / t2  # (1 - cos t) / t^2 without cancellation
    K = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    return np.eye(3) + a * K + b * (K @ K)


def _angle_and_sine_axis(R):
    r = R.tolist()
    s = [0.5 * (r[2][1] - r[1][2]), 0.5 * (r[0][2] - r[2][0]), 0.5 * (r[1][0] - r[0][1])]
    c = 0.5 * (r[0][0] + r[1][1] + r[2][2] - 1.0)
    sin_t = math.sqrt(s[0] * s[0] + s[1] * s[1] + s[2] * s[2])
    return math.atan2(sin_t, c), c, s, r


def rotation_angle(R):
    """Return the rotation angle of ``R`` in [0, pi] (atan2 form, accurate near 0 and pi)."""
    return _angle_and_sine_axis(as_rotation(R, 'R'))[0]


def log_so3(R):
    """
    Return the rotation vector w, ``|w|`` in [0, pi], with ``exp_so3(w) == R``.

    Near 0 a series is used; for angles above pi/2 the axis comes from the symmetric
    part ``R + R^T`` and its sign from the skew part, so it stays accurate up to pi.
    At exactly pi, w and -w are both valid; the one whose largest axis component is
    positive is returned.
    """
    R = as_rotation(R, 'R')
    t, c, s, r = _angle_and_sine_axis(R)
    if t < _SERIES_TOL:
        k = 1.0 + t * t / 6.0 * (1.0 + 7.0 * t * t / 60.0)  # t / sin(t)
        return k * np.array(s)
    if c >= 0.0:
        return (t / math.sin(t)) * np.array(s)
    # (R + R^T) / 2 - c I = (1 - c) n n^T; use the column with the largest diagonal.
    d = [r[i][i] - c for i in range(3)]
    k = max(range(3), key=d.__getitem__)
    col = [0.5 * (r[i][k] + r[k][i]) for i in range(3)]
    col[k] = d[k]
    norm = math.sqrt(col[0] * col[0] + col[1] * col[1] + col[2] * col[2])
    n = np.array(col) / norm
    if n[0] * s[0] + n[1] * s[1] + n[2] * s[2] < 0.0:
        n = -n
    return t * n


def orientation_error(R, R_d, mode='axis_angle'):
    """
    Return the orientation error of ``R`` with respect to the desired ``R_d``.

    ``'axis_angle'``: ``log_so3(R @ R_d.T)``, the spatial rotation vector e with
    ``R = exp_so3(e) @ R_d``.  ``'zyz'``: ``wrap_angle(zyz(R) - zyz(R_d))``, the paper's
    Euler-angle difference; it is meaningless near theta = 0 or pi (where phi and psi
    are not individually defined) and is not a metric on SO(3).
    """
    if mode not in _ORIENTATION_MODES:
        raise ValueError(f'unknown mode {mode!r}, valid modes: {", ".join(_ORIENTATION_MODES)}')
    R = as_rotation(R, 'R')
    R_d = as_rotation(R_d, 'R_d')
    if mode == 'axis_angle':
        return log_so3(R @ R_d.T)
    return wrap_angle(zyz_from_matrix(R) - zyz_from_matrix(R_d))
