"""Tests for vcs_ibvs.core.rotations."""

import math

import numpy as np
import pytest

from vcs_ibvs.core.rotations import (
    exp_so3, log_so3, matrix_from_zyz, orientation_error, paper_zyz_rate_matrix, rot_x,
    rot_y, rot_z, rotation_angle, skew, vee, wrap_angle, zyz_from_matrix, zyz_rate_matrix)


def random_rotations(n, seed=0):
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        w, x, y, z = q
        out.append(np.array([
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]]))
    return out


def random_axis(rng):
    n = rng.normal(size=3)
    return n / np.linalg.norm(n)


def test_skew_vee():
    rng = np.random.default_rng(1)
    for _ in range(20):
        w, v = rng.normal(size=3), rng.normal(size=3)
        S = skew(w)
        np.testing.assert_allclose(S @ v, np.cross(w, v), atol=1e-15)
        np.testing.assert_allclose(S, -S.T, atol=0)
        np.testing.assert_allclose(vee(S), w, atol=1e-15)
        # vee only sees the skew part
        np.testing.assert_allclose(vee(S + np.diag(v) + np.outer(v, v)), w, atol=1e-14)


def test_elementary_rotations_match_exp():
    for a in (-2.5, 0.0, 0.3, math.pi):
        np.testing.assert_allclose(rot_x(a), exp_so3([a, 0, 0]), atol=1e-15)
        np.testing.assert_allclose(rot_y(a), exp_so3([0, a, 0]), atol=1e-15)
        np.testing.assert_allclose(rot_z(a), exp_so3([0, 0, a]), atol=1e-15)


def test_matrix_from_zyz_is_product():
    rng = np.random.default_rng(2)
    for _ in range(20):
        a = rng.uniform(-4, 4, 3)
        np.testing.assert_allclose(
            matrix_from_zyz(a), rot_z(a[0]) @ rot_y(a[1]) @ rot_z(a[2]), atol=1e-15)


def test_zyz_matrix_round_trip_random():
    for R in random_rotations(200):
        a = zyz_from_matrix(R)
        assert 0.0 <= a[1] <= math.pi
        assert -math.pi < a[0] <= math.pi and -math.pi < a[2] <= math.pi
        assert np.abs(matrix_from_zyz(a) - R).max() < 1e-12


@pytest.mark.parametrize('theta', [0.0, 1e-8, 1e-6, math.pi - 1e-6, math.pi - 1e-8, math.pi])
def test_zyz_matrix_round_trip_near_singularity(theta):
    rng = np.random.default_rng(3)
    for _ in range(50):
        phi, psi = rng.uniform(-math.pi, math.pi, 2)
        R = matrix_from_zyz([phi, theta, psi])
        a = zyz_from_matrix(R)
        assert np.abs(matrix_from_zyz(a) - R).max() < 1e-12
        assert abs(a[1] - theta) < 1e-12
        if theta in (0.0, math.pi):
            assert a[2] == 0.0
            combo = phi + psi if theta == 0.0 else phi - psi
            assert abs(wrap_angle(a[0] - combo)) < 1e-12


@pytest.mark.parametrize('theta', [0.0, 1e-8, 1e-6, math.pi - 1e-6, math.pi - 1e-8, math.pi])
def test_zyz_matrix_round_trip_near_singularity_noisy(theta):
    # entries with absolute (not relative) rounding noise, as after long products:
    # a naive psi = atan2(R21, -R20) gives ~5e-8 reconstruction error at theta = 1e-8
    rng = np.random.default_rng(10)
    for _ in range(100):
        phi, psi = rng.uniform(-math.pi, math.pi, 2)
        U, _, Vt = np.linalg.svd(matrix_from_zyz([phi, theta, psi])
                                 + 1e-15 * rng.normal(size=(3, 3)))
        R = U @ Vt
        assert np.abs(matrix_from_zyz(zyz_from_matrix(R)) - R).max() < 1e-12


def test_zyz_angles_round_trip_non_singular():
    rng = np.random.default_rng(4)
    for _ in range(200):
        a = np.array([rng.uniform(-math.pi, math.pi), rng.uniform(1e-3, math.pi - 1e-3),
                      rng.uniform(-math.pi, math.pi)])
        b = zyz_from_matrix(matrix_from_zyz(a))
        np.testing.assert_allclose(wrap_angle(b - a), 0.0, atol=1e-10)


def test_zyz_rate_matrix_finite_differences():
    rng = np.random.default_rng(5)
    h = 1e-6
    for _ in range(100):
        a = np.array([rng.uniform(-math.pi, math.pi), rng.uniform(0.05, math.pi - 0.05),
                      rng.uniform(-math.pi, math.pi)])
        da = rng.normal(size=3)
        dR = (matrix_from_zyz(a + h * da) - matrix_from_zyz(a - h * da)) / (2 * h)
        omega = vee(dR @ matrix_from_zyz(a).T)
        B = zyz_rate_matrix(a)
        scale = np.linalg.norm(omega)
        assert np.linalg.norm(B @ da - omega) < 1e-6 * scale
        # the paper's eq. (14) layout multiplies the reversed rates (dpsi, dtheta, dphi)
        Bp = paper_zyz_rate_matrix(a)
        assert np.linalg.norm(Bp @ da[::-1] - omega) < 1e-6 * scale
        np.testing.assert_allclose(Bp, B[:, ::-1], atol=0)
        assert abs(np.linalg.det(B) + math.sin(a[1])) < 1e-12


def test_paper_eq14_printed_entries():
    phi, theta = 0.7, 1.1
    cf, sf, ct, st = math.cos(phi), math.sin(phi), math.cos(theta), math.sin(theta)
    expected = np.array([[cf * st, -sf, 0], [sf * st, cf, 0], [ct, 0, 1]])
    np.testing.assert_allclose(paper_zyz_rate_matrix([phi, theta, -0.4]), expected, atol=1e-15)


def test_exp_log_round_trip_random():
    rng = np.random.default_rng(6)
    for _ in range(200):
        w = random_axis(rng) * rng.uniform(0, math.pi - 1e-3)
        R = exp_so3(w)
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-14)
        assert np.linalg.det(R) > 0
        np.testing.assert_allclose(log_so3(R), w, atol=1e-12)
        assert abs(rotation_angle(R) - np.linalg.norm(w)) < 1e-12


@pytest.mark.parametrize('angle', [0.0, 1e-10, 1e-6, 1e-4, 1.0, math.pi - 1e-6,
                                   math.pi - 1e-9])
def test_exp_log_round_trip_edge(angle):
    rng = np.random.default_rng(7)
    for _ in range(20):
        w = random_axis(rng) * angle
        R = exp_so3(w)
        e = log_so3(R)
        np.testing.assert_allclose(e, w, atol=1e-12, rtol=1e-9)
        assert abs(rotation_angle(R) - angle) < 1e-12
        assert abs(np.linalg.norm(e) - angle) < 1e-12


def test_exp_small_angle_series():
    w = np.array([1e-10, -2e-10, 3e-10])
    R = exp_so3(w)
    off = ~np.eye(3, dtype=bool)
    K = skew(w)
    np.testing.assert_allclose((R - np.eye(3))[off], (K + 0.5 * K @ K)[off], rtol=1e-15, atol=0)
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-16)
    assert log_so3(np.eye(3)).tolist() == [0.0, 0.0, 0.0]


def test_log_exactly_pi():
    rng = np.random.default_rng(8)
    axes = [np.eye(3)[i] for i in range(3)] + [random_axis(rng) for _ in range(20)]
    for n in axes:
        w = math.pi * n
        R = 2.0 * np.outer(n, n) - np.eye(3)  # exactly symmetric rotation by pi
        e = log_so3(R)
        assert abs(np.linalg.norm(e) - math.pi) < 1e-12
        assert min(np.abs(e - w).max(), np.abs(e + w).max()) < 1e-12
        np.testing.assert_allclose(exp_so3(e), exp_so3(w), atol=1e-12)
        np.testing.assert_allclose(exp_so3(e), R, atol=1e-12)
        assert rotation_angle(R) == math.pi
        # and through exp_so3, where the skew part is rounding noise only
        R2 = exp_so3(w)
        np.testing.assert_allclose(exp_so3(log_so3(R2)), R2, atol=1e-12)


def test_log_sign_consistent_near_pi():
    n = np.array([0.6, -0.8, 0.0])
    for angle in (math.pi - 1e-3, math.pi - 1e-6, math.pi - 1e-9):
        for sign in (1.0, -1.0):
            w = sign * angle * n
            np.testing.assert_allclose(log_so3(exp_so3(w)), w, atol=1e-12)


def test_wrap_angle():
    assert wrap_angle(math.pi) == math.pi
    assert wrap_angle(-math.pi) == math.pi
    assert wrap_angle(3 * math.pi) == pytest.approx(math.pi)
    assert wrap_angle(-1e-20) == -1e-20
    assert isinstance(wrap_angle(0.5), float)
    a = np.linspace(-20, 20, 1001)
    w = wrap_angle(a)
    assert w.shape == a.shape
    assert np.all(w > -math.pi) and np.all(w <= math.pi)
    np.testing.assert_allclose(np.sin(w), np.sin(a), atol=1e-13)
    np.testing.assert_allclose(np.cos(w), np.cos(a), atol=1e-13)


def test_orientation_error_axis_angle():
    Rs = random_rotations(50, seed=9)
    for R, R_d in zip(Rs[::2], Rs[1::2]):
        e = orientation_error(R, R_d)
        assert np.linalg.norm(e) <= math.pi + 1e-15
        np.testing.assert_allclose(exp_so3(e) @ R_d, R, atol=1e-12)
    np.testing.assert_allclose(orientation_error(Rs[0], Rs[0]), 0.0, atol=1e-15)


def test_orientation_error_zyz_wraps():
    deg = math.pi / 180
    R = matrix_from_zyz([179 * deg, 30 * deg, -170 * deg])
    R_d = matrix_from_zyz([-179 * deg, 30 * deg, 175 * deg])
    e = orientation_error(R, R_d, mode='zyz')
    np.testing.assert_allclose(e, [-2 * deg, 0.0, 15 * deg], atol=1e-12)


def test_orientation_error_bad_mode():
    with pytest.raises(ValueError, match='axis_angle, zyz'):
        orientation_error(np.eye(3), np.eye(3), mode='quaternion')


@pytest.mark.parametrize('func', [zyz_from_matrix, log_so3, rotation_angle,
                                  lambda R: orientation_error(R, np.eye(3)),
                                  lambda R: orientation_error(np.eye(3), R, mode='zyz')])
def test_bad_rotation_inputs(func):
    with pytest.raises(ValueError, match='not orthonormal'):
        func(1.01 * rot_z(0.3))
    with pytest.raises(ValueError, match='reflection'):
        func(np.diag([1.0, 1.0, -1.0]))
    bad = np.eye(3)
    bad[1, 2] = np.nan
    with pytest.raises(ValueError, match='non-finite'):
        func(bad)
    with pytest.raises(ValueError, match=r'shape \(3x3\)'):
        func(np.eye(4))


def test_bad_vector_inputs():
    with pytest.raises(ValueError, match=r'w must have shape \(3\)'):
        skew([1.0, 2.0])
    with pytest.raises(ValueError, match=r'w must have shape \(3\)'):
        exp_so3(np.zeros((3, 1)))
    with pytest.raises(ValueError, match='non-finite'):
        exp_so3([0.0, np.inf, 0.0])
    with pytest.raises(ValueError, match=r'angles must have shape \(3\)'):
        matrix_from_zyz([0.1, 0.2])
    with pytest.raises(ValueError, match='non-finite'):
        zyz_rate_matrix([0.1, np.nan, 0.2])
    with pytest.raises(ValueError, match=r'S must have shape \(3x3\)'):
        vee(np.zeros(3))
    with pytest.raises(ValueError, match='non-finite'):
        rot_x(np.nan)
    with pytest.raises(ValueError, match='must have shape'):
        rot_y([0.1, 0.2])
    with pytest.raises(ValueError, match='non-finite'):
        wrap_angle([0.0, np.nan])
    with pytest.raises(ValueError, match='numeric'):
        rot_z('abc')
