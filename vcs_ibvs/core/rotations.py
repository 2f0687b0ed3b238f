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

Batches: every function also takes leading (batch) dimensions, numpy style: vectors
(..., 3), matrices (..., 3, 3) and angles (...).  A single input goes through the scalar
code and returns exactly what it always did; a batch is vectorised per element with the
same formulas, branches (chosen with ``np.where``) and checks (the first bad element is
named in the error, e.g. ``R[4] is not orthonormal``).
"""

import math

import numpy as np

from vcs_ibvs.core.validation import as_array, as_rotation

_ZYZ_SINGULAR_TOL = 1e-9
_SERIES_TOL = 1e-4
_ORIENTATION_MODES = ('axis_angle', 'zyz')
_TWO_PI = 2.0 * math.pi
# (i, j) of the six distinct entries of R^T R: 00 11 22 01 02 12
_GRAM_I = np.array([0, 1, 2, 0, 0, 1])
_GRAM_J = np.array([0, 1, 2, 1, 2, 2])


def _as_angle(value, name):
    return float(as_array(value, (), name))


def _float_array(value, name):
    try:
        return np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f'{name} must be numeric, got {value!r}') from exc


def _check_batch(arr, tail, name):
    if arr.shape[arr.ndim - len(tail):] != tail:
        want = 'x'.join(str(n) for n in tail)
        raise ValueError(f'{name} must have shape ({want}) or (..., {want}), got {arr.shape}')
    if not np.isfinite(arr).all():
        raise ValueError(f'{name} contains non-finite values')


def _at(name, mask, batch):
    """Name the first element of a batch flagged by the flat boolean ``mask``."""
    flat = int(np.flatnonzero(mask)[0])
    return f'{name}[{", ".join(str(int(i)) for i in np.unravel_index(flat, batch))}]'


def _as_angles(value, name):
    """Return ``(angle, None)`` for a scalar, else ``(array, batch shape)``."""
    arr = _float_array(value, name)
    if arr.ndim == 0:
        return _as_angle(arr, name), None
    _check_batch(arr, (), name)
    return arr, arr.shape


def _as_vectors(value, name):
    """Return ``(w, None)`` for one 3-vector, else ``(3xM components, batch shape)``."""
    arr = _float_array(value, name)
    if arr.ndim <= 1:
        return as_array(arr, (3,), name), None
    _check_batch(arr, (3,), name)
    return np.ascontiguousarray(arr.reshape(-1, 3).T), arr.shape[:-1]


def _as_matrices(value, name, rotation=True, tol=1e-6):
    """
    Return ``(R, None)`` for one 3x3 matrix, else ``(3x3xM components, batch shape)``.

    With ``rotation`` each element is checked like ``as_rotation`` does for one matrix.
    """
    arr = _float_array(value, name)
    if arr.ndim <= 2:
        return (as_rotation(arr, name, tol) if rotation else as_array(arr, (3, 3), name)), None
    _check_batch(arr, (3, 3), name)
    batch = arr.shape[:-2]
    A = np.ascontiguousarray(arr.reshape(-1, 9).T).reshape(3, 3, -1)
    if rotation and A.shape[2]:
        # the six distinct entries of R^T R - I: (R^T R)_ij = sum_k R_ki R_kj
        G = A[0][_GRAM_I] * A[0][_GRAM_J]
        G += A[1][_GRAM_I] * A[1][_GRAM_J]
        G += A[2][_GRAM_I] * A[2][_GRAM_J]
        G[:3] -= 1.0
        G = np.abs(G, out=G)
        if G.max() > tol:
            err = G.max(axis=0)
            bad = err > tol
            raise ValueError(f'{_at(name, bad, batch)} is not orthonormal '
                             f'(max |R^T R - I| = {err[bad][0]:.2e})')
        det = _det(A)
        if (det < 0).any():
            bad = det < 0
            raise ValueError(f'{_at(name, bad, batch)} is a reflection '
                             f'(det = {det[bad][0]:.3f}), not a rotation')
    return A, batch


def _det(A):
    return (A[0, 0] * (A[1, 1] * A[2, 2] - A[1, 2] * A[2, 1])
            - A[0, 1] * (A[1, 0] * A[2, 2] - A[1, 2] * A[2, 0])
            + A[0, 2] * (A[1, 0] * A[2, 1] - A[1, 1] * A[2, 0]))


def _matrices(entries, batch):
    """Stack nine row-major entries (arrays of M or scalars) into a (batch, 3, 3) array."""
    out = np.empty((9, math.prod(batch)))
    for k, v in enumerate(entries):
        out[k] = v
    return out.T.copy().reshape(batch + (3, 3))


def _vectors(comps, batch):
    """Stack three component arrays of M into a (batch, 3) array."""
    out = np.empty((math.prod(batch), 3))
    for k, v in enumerate(comps):
        out[:, k] = v
    return out.reshape(batch + (3,))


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


def _wrap_array(a):
    """Vectorised ``_wrap`` (same operations, so the same result per element)."""
    w = math.pi - np.fmod(math.pi - a, _TWO_PI)
    w = np.where(w > math.pi, w - _TWO_PI, w)
    w = np.where(w <= -math.pi, w + _TWO_PI, w)
    return np.where((a > -math.pi) & (a <= math.pi), a, w)


def skew(w):
    """Return the 3x3 skew matrix S(w) with S(w) @ v == cross(w, v); (..., 3) -> (..., 3, 3)."""
    w, batch = _as_vectors(w, 'w')
    if batch is None:
        x, y, z = w
        return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    x, y, z = w
    return _matrices((0.0, -z, y, z, 0.0, -x, -y, x, 0.0), batch)


def vee(S):
    """Return the vector w of the skew-symmetric part of S, the inverse of ``skew``."""
    S, batch = _as_matrices(S, 'S', rotation=False)
    if batch is None:
        return 0.5 * np.array([S[2, 1] - S[1, 2], S[0, 2] - S[2, 0], S[1, 0] - S[0, 1]])
    return _vectors((0.5 * (S[2, 1] - S[1, 2]), 0.5 * (S[0, 2] - S[2, 0]),
                     0.5 * (S[1, 0] - S[0, 1])), batch)


def rot_x(a):
    """Return the rotation by ``a`` radians about the x axis; angles (...) -> (..., 3, 3)."""
    a, batch = _as_angles(a, 'a')
    if batch is None:
        c, s = math.cos(a), math.sin(a)
        return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])
    c, s = np.cos(a).ravel(), np.sin(a).ravel()
    return _matrices((1.0, 0.0, 0.0, 0.0, c, -s, 0.0, s, c), batch)


def rot_y(a):
    """Return the rotation by ``a`` radians about the y axis; angles (...) -> (..., 3, 3)."""
    a, batch = _as_angles(a, 'a')
    if batch is None:
        c, s = math.cos(a), math.sin(a)
        return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
    c, s = np.cos(a).ravel(), np.sin(a).ravel()
    return _matrices((c, 0.0, s, 0.0, 1.0, 0.0, -s, 0.0, c), batch)


def rot_z(a):
    """Return the rotation by ``a`` radians about the z axis; angles (...) -> (..., 3, 3)."""
    a, batch = _as_angles(a, 'a')
    if batch is None:
        c, s = math.cos(a), math.sin(a)
        return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    c, s = np.cos(a).ravel(), np.sin(a).ravel()
    return _matrices((c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0), batch)


def matrix_from_zyz(angles):
    """Return ``Rz(phi) @ Ry(theta) @ Rz(psi)`` for ``angles = (phi, theta, psi)``, (..., 3)."""
    angles, batch = _as_vectors(angles, 'angles')
    if batch is not None:
        (cf, ct, cp), (sf, st, sp) = np.cos(angles), np.sin(angles)
        cfct, sfct = cf * ct, sf * ct
        return _matrices((cfct * cp - sf * sp, -cfct * sp - sf * cp, cf * st,
                          sfct * cp + cf * sp, -sfct * sp + cf * cp, sf * st,
                          -st * cp, st * sp, ct), batch)
    phi, theta, psi = angles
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
    A batch (..., 3, 3) gives (..., 3), the branches chosen per element.
    """
    R, batch = _as_matrices(R, 'R')
    if batch is not None:
        return _vectors(_zyz(R), batch)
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


def _zyz(A):
    """Batch ``zyz_from_matrix`` on 3x3xM components; return (phi, theta, psi) arrays."""
    st = np.hypot(A[0, 2], A[1, 2])
    theta = np.arctan2(st, A[2, 2])
    upper = theta <= math.pi / 2
    total = np.where(upper, np.arctan2(A[1, 0] - A[0, 1], A[0, 0] + A[1, 1]),
                     np.arctan2(-(A[1, 0] + A[0, 1]), A[1, 1] - A[0, 0]))
    singular = (theta < _ZYZ_SINGULAR_TOL) | (theta > math.pi - _ZYZ_SINGULAR_TOL)
    phi = np.arctan2(A[1, 2], A[0, 2])
    psi = np.where(upper, total - phi, phi - total)
    return (_wrap_array(np.where(singular, total, phi)), theta,
            np.where(singular, 0.0, _wrap_array(psi)))


def zyz_rate_matrix(angles):
    """
    Return B(angles) with ``omega = B @ d(phi, theta, psi)/dt`` (spatial angular velocity).

    Same matrix as the paper's eq. (14) with columns reordered to (phi, theta, psi);
    det(B) = -sin(theta), singular at theta = 0 or pi.  Angles (..., 3) -> (..., 3, 3).
    """
    angles, batch = _as_vectors(angles, 'angles')
    if batch is not None:
        (cf, ct), (sf, st) = np.cos(angles[:2]), np.sin(angles[:2])
        return _matrices((0.0, -sf, cf * st, 0.0, cf, sf * st, 1.0, 0.0, ct), batch)
    phi, theta, _ = angles
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    return np.array([[0.0, -sf, cf * st], [0.0, cf, sf * st], [1.0, 0.0, ct]])


def paper_zyz_rate_matrix(angles):
    """
    Return the paper's eq. (14) layout of B, i.e. ``zyz_rate_matrix(angles)[:, ::-1]``.

    It multiplies ``(dpsi, dtheta, dphi)`` (reversed rates), not ``(dphi, dtheta, dpsi)``;
    ``angles`` is still ``(phi, theta, psi)``.
    """
    return np.ascontiguousarray(zyz_rate_matrix(angles)[..., ::-1])


def exp_so3(w):
    """Return the rotation ``exp(S(w))`` (Rodrigues), a series for small ``|w|``; (..., 3)."""
    w, batch = _as_vectors(w, 'w')
    if batch is not None:
        return _exp_batch(w, batch)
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


def _exp_batch(w, batch):
    x, y, z = w
    xx, yy, zz = x * x, y * y, z * z
    t2 = xx + yy + zz
    small = t2 < _SERIES_TOL * _SERIES_TOL
    t2n = np.where(small, 1.0, t2)
    t = np.sqrt(t2n)
    h = np.sin(0.5 * t)
    a = np.where(small, 1.0 - t2 / 6.0 * (1.0 - t2 / 20.0), np.sin(t) / t)
    b = np.where(small, 0.5 - t2 / 24.0 * (1.0 - t2 / 30.0), 2.0 * h * h / t2n)
    ax, ay, az = a * x, a * y, a * z
    bxy, bxz, byz = b * (x * y), b * (x * z), b * (y * z)
    return _matrices((1.0 + b * (-zz - yy), -az + bxy, ay + bxz,
                      az + bxy, 1.0 + b * (-zz - xx), -ax + byz,
                      -ay + bxz, ax + byz, 1.0 + b * (-yy - xx)), batch)


def _angle_and_sine_axis(R):
    r = R.tolist()
    s = [0.5 * (r[2][1] - r[1][2]), 0.5 * (r[0][2] - r[2][0]), 0.5 * (r[1][0] - r[0][1])]
    c = 0.5 * (r[0][0] + r[1][1] + r[2][2] - 1.0)
    sin_t = math.sqrt(s[0] * s[0] + s[1] * s[1] + s[2] * s[2])
    return math.atan2(sin_t, c), c, s, r


def rotation_angle(R):
    """Return the rotation angle of ``R`` in [0, pi] (atan2, accurate near 0 and pi); (...)."""
    R, batch = _as_matrices(R, 'R')
    if batch is None:
        return _angle_and_sine_axis(R)[0]
    return _angle_and_sine_axis_batch(R)[0].reshape(batch)


def _angle_and_sine_axis_batch(A):
    s = 0.5 * np.array([A[2, 1] - A[1, 2], A[0, 2] - A[2, 0], A[1, 0] - A[0, 1]])
    c = 0.5 * (A[0, 0] + A[1, 1] + A[2, 2] - 1.0)
    sin_t = np.sqrt(s[0] * s[0] + s[1] * s[1] + s[2] * s[2])
    return np.arctan2(sin_t, c), c, s


def log_so3(R):
    """
    Return the rotation vector w, ``|w|`` in [0, pi], with ``exp_so3(w) == R``.

    Near 0 a series is used; for angles above pi/2 the axis comes from the symmetric
    part ``R + R^T`` and its sign from the skew part, so it stays accurate up to pi.
    At exactly pi, w and -w are both valid; the one whose largest axis component is
    positive is returned.  A batch (..., 3, 3) gives (..., 3), the branches per element.
    """
    R, batch = _as_matrices(R, 'R')
    if batch is not None:
        return _vectors(_log_batch(R), batch)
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


def left_jacobian_inverse(w):
    """
    Return J_l^-1(w) (3x3): d/dt log(R) = J_l^-1(log R) omega for dR/dt = S(omega) R.

    omega is the spatial (left) angular velocity, as ``exp_so3``/``log_so3`` and the visual
    Jacobian use it. J_l^-1 = I - S(w) / 2 + (1 / t^2 - (1 + cos t) / (2 t sin t)) S(w)^2,
    t = |w| < pi; a series near 0. Checked against finite differences of log in
    test/test_rotations.py.
    """
    w = as_array(w, (3,), 'w')
    t2 = float(w @ w)
    if t2 < _SERIES_TOL * _SERIES_TOL:
        c = 1.0 / 12.0 + t2 / 720.0
    else:
        t = math.sqrt(t2)
        c = 1.0 / t2 - (1.0 + math.cos(t)) / (2.0 * t * math.sin(t))
    K = skew(w)
    return np.eye(3) - 0.5 * K + c * (K @ K)


def _log_batch(A):
    """Batch ``log_so3`` on 3x3xM components; return the 3xM rotation vectors."""
    t, c, s = _angle_and_sine_axis_batch(A)
    series = t < _SERIES_TOL
    k = np.where(series, 1.0 + t * t / 6.0 * (1.0 + 7.0 * t * t / 60.0),
                 t / np.where(series, 1.0, np.sin(t)))
    w = k * s
    neg = np.flatnonzero((c < 0.0) & ~series)
    if neg.size:
        B, cn, sn, tn = A[:, :, neg], c[neg], s[:, neg], t[neg]
        d0, d1, d2 = B[0, 0] - cn, B[1, 1] - cn, B[2, 2] - cn
        # column k of the largest diagonal (the first one on ties, like max(range(3), ...))
        k1 = d1 > d0
        k2 = d2 > np.where(k1, d1, d0)
        k1 &= ~k2
        k0 = ~(k1 | k2)
        p01 = 0.5 * (B[0, 1] + B[1, 0])
        p02 = 0.5 * (B[0, 2] + B[2, 0])
        p12 = 0.5 * (B[1, 2] + B[2, 1])
        col = (np.where(k0, d0, np.where(k1, p01, p02)),
               np.where(k0, p01, np.where(k1, d1, p12)),
               np.where(k0, p02, np.where(k1, p12, d2)))
        norm = np.sqrt(col[0] * col[0] + col[1] * col[1] + col[2] * col[2])
        n = np.array(col) / norm
        flip = n[0] * sn[0] + n[1] * sn[1] + n[2] * sn[2] < 0.0
        w[:, neg] = tn * np.where(flip, -n, n)
    return w


def orientation_error(R, R_d, mode='axis_angle'):
    """
    Return the orientation error of ``R`` with respect to the desired ``R_d``.

    ``'axis_angle'``: ``log_so3(R @ R_d.T)``, the spatial rotation vector e with
    ``R = exp_so3(e) @ R_d``.  ``'zyz'``: ``wrap_angle(zyz(R) - zyz(R_d))``, the paper's
    Euler-angle difference; it is meaningless near theta = 0 or pi (where phi and psi
    are not individually defined) and is not a metric on SO(3).  Batches broadcast:
    R (..., 3, 3) with R_d (..., 3, 3) gives (..., 3).
    """
    if mode not in _ORIENTATION_MODES:
        raise ValueError(f'unknown mode {mode!r}, valid modes: {", ".join(_ORIENTATION_MODES)}')
    R, batch = _as_matrices(R, 'R')
    R_d, batch_d = _as_matrices(R_d, 'R_d')
    if batch is not None or batch_d is not None:
        return _orientation_error_batch(R, batch, R_d, batch_d, mode)
    if mode == 'axis_angle':
        return log_so3(R @ R_d.T)
    return wrap_angle(zyz_from_matrix(R) - zyz_from_matrix(R_d))


def _orientation_error_batch(R, batch, R_d, batch_d, mode):
    # a single matrix is a batch of shape (); then both batches broadcast numpy style
    b, b_d = (() if batch is None else batch), (() if batch_d is None else batch_d)
    try:
        shape = np.broadcast_shapes(b, b_d)
    except ValueError as exc:
        raise ValueError(f'R and R_d batch shapes {b} and {b_d} do not broadcast') from exc
    pad, pad_d = (1,) * (len(shape) - len(b)), (1,) * (len(shape) - len(b_d))
    if mode == 'axis_angle':
        # R @ R_d^T per element: P_ij = sum_k R_ik R_d_jk
        A, A_d = R.reshape((3, 3) + pad + b), R_d.reshape((3, 3) + pad_d + b_d)
        P = (A[:, 0, None] * A_d[None, :, 0] + A[:, 1, None] * A_d[None, :, 1]
             + A[:, 2, None] * A_d[None, :, 2])
        return _vectors(_log_batch(P.reshape(3, 3, -1)), shape)
    z = np.array(_zyz(R.reshape(3, 3, -1))).reshape((3,) + pad + b)
    z_d = np.array(_zyz(R_d.reshape(3, 3, -1))).reshape((3,) + pad_d + b_d)
    return _vectors(wrap_angle(z - z_d).reshape(3, -1), shape)


def quaternion_from_matrix(R):
    """Return the unit quaternion (x, y, z, w) of a rotation matrix, w >= 0 (ROS order)."""
    R = as_rotation(R, 'R').tolist()  # Python floats: a dozen entries read, no array arithmetic
    trace = R[0][0] + R[1][1] + R[2][2]
    candidates = [trace, R[0][0], R[1][1], R[2][2]]
    i = candidates.index(max(candidates))
    if i == 0:  # Shepperd: divide by the largest of the four candidates
        w = 0.5 * math.sqrt(1.0 + trace)
        q = [(R[2][1] - R[1][2]) / (4 * w), (R[0][2] - R[2][0]) / (4 * w),
             (R[1][0] - R[0][1]) / (4 * w), w]
    else:
        a = i - 1
        b, c = (a + 1) % 3, (a + 2) % 3
        r = math.sqrt(max(1.0 + R[a][a] - R[b][b] - R[c][c], 0.0))
        q = [0.0, 0.0, 0.0, (R[c][b] - R[b][c]) / (2 * r)]
        q[a] = 0.5 * r
        q[b] = (R[a][b] + R[b][a]) / (2 * r)
        q[c] = (R[a][c] + R[c][a]) / (2 * r)
    return np.array([-v for v in q] if q[3] < 0 else q)


def matrix_from_quaternion(q):
    """Return the rotation matrix of a quaternion (x, y, z, w); it is normalised first."""
    q = as_array(q, (4,), 'quaternion')
    n = np.linalg.norm(q)
    if n < 1e-9:
        raise ValueError('quaternion has zero norm')
    x, y, z, w = q / n
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
