"""Tests for vcs_ibvs.core.rotations."""

import math

import numpy as np
import pytest

from vcs_ibvs.core.rotations import (
    exp_so3, log_so3, matrix_from_zyz, orientation_error, paper_zyz_rate_matrix, rot_x,
    rot_y, rot_z, rotation_angle, skew, vee, wrap_angle, zyz_from_matrix, zyz_rate_matrix)

pytestmark = pytest.mark.unit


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
    with pytest.raises(ValueError, match='non-finite'):
        rot_y([0.1, np.inf])  # a list of angles is a batch now, not a shape error
    with pytest.raises(ValueError, match='non-finite'):
        wrap_angle([0.0, np.nan])
    with pytest.raises(ValueError, match='numeric'):
        rot_z('abc')


# ---------------------------------------------------------------------------- batches
# A batch must give the stacked single-input results.  The single path uses the math
# module and the batch numpy's ufuncs, whose atan2 and hypot may differ in the last ulp,
# hence a tolerance of a few ulps instead of bitwise equality.
BATCH_ATOL = 4e-15


def edge_rotation_vectors(seed=20):
    rng = np.random.default_rng(seed)
    angles = [0.0, 1e-12, 1e-8, 1e-4 * (1 - 1e-12), 1e-4, 1e-4 * (1 + 1e-12), 0.3,
              math.pi / 2 - 1e-12, math.pi / 2, math.pi / 2 + 1e-12, 2.0, math.pi - 1e-6,
              math.pi - 1e-9, math.pi]
    ws = [random_axis(rng) * a for a in angles for _ in range(3)]
    ws += [math.pi * np.eye(3)[i] for i in range(3)] + [-math.pi * np.eye(3)[1]]
    ws += [random_axis(rng) * rng.uniform(0, math.pi) for _ in range(40)]
    return [ws[i] for i in rng.permutation(len(ws))]


def edge_rotations(seed=21):
    """Mix random rotations with angles near 0, pi/2 and pi, exactly pi, ZYZ singular ones."""
    rng = np.random.default_rng(seed)
    Rs = [exp_so3(w) for w in edge_rotation_vectors(seed)]
    ties = [[1.0, 1.0, 0.0], [1.0, 1.0, 1.0], [0.0, 1.0, -1.0], [-1.0, 0.0, 1.0]]  # diag ties
    axes = [np.eye(3)[i] for i in range(3)] + [random_axis(rng) for _ in range(4)]
    for n in axes + [np.array(v) / np.linalg.norm(v) for v in ties]:
        Rs.append(2.0 * np.outer(n, n) - np.eye(3))  # exactly symmetric rotation by pi
    for theta in (0.0, 1e-10, 1e-8, math.pi / 2, math.pi - 1e-8, math.pi - 1e-10, math.pi):
        for _ in range(2):
            phi, psi = rng.uniform(-math.pi, math.pi, 2)
            Rs.append(matrix_from_zyz([phi, theta, psi]))
    Rs += random_rotations(20, seed=seed)
    return [Rs[i] for i in rng.permutation(len(Rs))]


def edge_angle_triples(seed=22):
    rng = np.random.default_rng(seed)
    out = [[rng.uniform(-4, 4), theta, rng.uniform(-4, 4)]
           for theta in (0.0, 1e-9, math.pi / 2, math.pi - 1e-9, math.pi, -0.5, 4.0)]
    out += [[math.pi, 1.0, -math.pi], [-math.pi, math.pi, math.pi], [0.0, 0.0, 0.0]]
    return np.array(out + list(rng.uniform(-4, 4, (30, 3))))


def assert_batch_matches(func, items, wrap=False):
    """Check ``func`` on (N, ...) and (2, N / 2, ...) stacks against the single results."""
    items = np.array(items)[:len(items) // 2 * 2]
    single = [func(x) for x in items]
    expected = np.array(single)
    for batch in (items, items.reshape((2, -1) + items.shape[1:])):
        got = func(batch)
        assert isinstance(got, np.ndarray) and got.flags.c_contiguous
        assert got.shape == batch.shape[:batch.ndim - items.ndim + 1] + np.shape(single[0])
        diff = got.reshape(expected.shape) - expected
        assert np.abs(wrap_angle(diff) if wrap else diff).max() <= BATCH_ATOL


def test_batch_vector_functions_match_single():
    ws = np.array(edge_rotation_vectors())
    assert_batch_matches(skew, ws)
    assert_batch_matches(exp_so3, ws)
    assert_batch_matches(vee, [skew(w) + np.outer(w, w) for w in ws])
    assert_batch_matches(matrix_from_zyz, edge_angle_triples())
    assert_batch_matches(zyz_rate_matrix, edge_angle_triples())
    assert_batch_matches(paper_zyz_rate_matrix, edge_angle_triples())
    a = np.concatenate([[0.0, -0.0, math.pi, -math.pi, 1e-300], np.linspace(-9, 9, 41)])
    for func in (rot_x, rot_y, rot_z):
        assert_batch_matches(func, a)
        assert func(a).shape == a.shape + (3, 3)
        assert func(a.reshape(2, 1, 23)).shape == (2, 1, 23, 3, 3)


def test_batch_rotation_functions_match_single():
    Rs = edge_rotations()
    assert_batch_matches(log_so3, Rs)
    # phi and psi may land on either side of the (-pi, pi] cut only through an ulp of atan2
    assert_batch_matches(zyz_from_matrix, Rs, wrap=True)
    assert_batch_matches(rotation_angle, Rs)
    assert isinstance(rotation_angle(Rs[0]), float)
    assert rotation_angle(np.array(Rs[:1])).shape == (1,)


def test_batch_log_edge_cases():
    # exactly pi: the sign rule of the single path holds per element
    axes = [np.eye(3)[i] for i in range(3)] + [random_axis(np.random.default_rng(23))]
    R = np.array([2.0 * np.outer(n, n) - np.eye(3) for n in axes])
    e = log_so3(R)
    np.testing.assert_allclose(np.linalg.norm(e, axis=-1), math.pi, atol=1e-12)
    for e_k, n in zip(e, axes):
        assert e_k[np.argmax(np.abs(n))] > 0
    np.testing.assert_allclose(exp_so3(e), R, atol=1e-12)
    # the series branch, the c >= 0 branch and the symmetric-part branch in one batch
    w = np.array([[1e-10, -2e-10, 3e-10], [0.0, 0.0, 0.0], [0.5, -0.4, 0.2],
                  0.6 * (math.pi - 1e-9) * np.array([1.0, 0.0, 0.0]),
                  -(math.pi - 1e-6) * np.array([0.6, -0.8, 0.0])])
    np.testing.assert_allclose(log_so3(exp_so3(w)), w, atol=1e-12, rtol=1e-9)
    assert log_so3(np.eye(3)[None]).tolist() == [[0.0, 0.0, 0.0]]
    np.testing.assert_allclose(rotation_angle(exp_so3(w)), np.linalg.norm(w, axis=-1),
                               atol=1e-12)


def test_batch_zyz_round_trip():
    Rs = np.array(edge_rotations())
    a = zyz_from_matrix(Rs)
    assert np.all((a[:, 1] >= 0.0) & (a[:, 1] <= math.pi))
    assert np.all((a[:, [0, 2]] > -math.pi) & (a[:, [0, 2]] <= math.pi))
    assert np.abs(matrix_from_zyz(a) - Rs).max() < 1e-9  # O(sin(theta)) on the singular set
    singular = (a[:, 1] < 1e-9) | (a[:, 1] > math.pi - 1e-9)
    assert singular.sum() >= 6 and np.all(a[singular, 2] == 0.0)


@pytest.mark.parametrize('mode', ['axis_angle', 'zyz'])
def test_batch_orientation_error_broadcasts(mode):
    Rs = np.array(edge_rotations())[:40]
    R, R_d = Rs[:20], Rs[20:]

    def expected(A, B):
        A, B = np.broadcast_arrays(A, B)
        out = [orientation_error(a, b, mode) for a, b in zip(A.reshape(-1, 3, 3),
                                                             B.reshape(-1, 3, 3))]
        return np.array(out).reshape(A.shape[:-1])

    for A, B in [(R, R_d), (R, R_d[0]), (R[0], R_d), (R.reshape(2, 10, 3, 3), R_d[:10]),
                 (R[:4].reshape(4, 1, 3, 3), R_d[:5].reshape(1, 5, 3, 3))]:
        got = orientation_error(A, B, mode)
        want = expected(A, B)
        assert got.shape == want.shape
        diff = got - want
        assert np.abs(wrap_angle(diff) if mode == 'zyz' else diff).max() <= BATCH_ATOL
    if mode == 'axis_angle':
        e = orientation_error(R, R_d)
        np.testing.assert_allclose(exp_so3(e) @ R_d, R, atol=1e-12)
    with pytest.raises(ValueError, match='do not broadcast'):
        orientation_error(R[:3], R_d[:4], mode)


@pytest.mark.parametrize('func', [zyz_from_matrix, log_so3, rotation_angle,
                                  lambda R: orientation_error(R, np.eye(3)),
                                  lambda R: orientation_error(np.eye(3), R, mode='zyz')])
def test_batch_bad_rotation_element(func):
    good = np.array(random_rotations(6, seed=24))
    for bad, message in [(1.01 * rot_z(0.3), r'R(_d)?\[3\] is not orthonormal'),
                         (np.diag([1.0, 1.0, -1.0]), r'R(_d)?\[3\] is a reflection'),
                         (np.full((3, 3), np.nan), 'non-finite')]:
        batch = good.copy()
        batch[3] = bad
        with pytest.raises(ValueError, match=message):
            func(batch)
        with pytest.raises(ValueError, match=message.replace('3', '1, 0')):
            func(batch.reshape(2, 3, 3, 3))
    with pytest.raises(ValueError, match=r'shape \(3x3\) or \(\.\.\., 3x3\)'):
        func(np.zeros((2, 3, 4)))


def test_batch_bad_vector_inputs():
    w = np.zeros((4, 3))
    w[2, 1] = np.nan
    for func in (skew, exp_so3, matrix_from_zyz, zyz_rate_matrix, paper_zyz_rate_matrix):
        with pytest.raises(ValueError, match='non-finite'):
            func(w)
        with pytest.raises(ValueError, match=r'must have shape \(3\) or \(\.\.\., 3\)'):
            func(np.zeros((4, 2)))
    for func in (rot_x, rot_y, rot_z):
        with pytest.raises(ValueError, match='non-finite'):
            func([0.1, np.nan, 0.2])
    with pytest.raises(ValueError, match='non-finite'):
        vee(np.stack([np.eye(3), np.full((3, 3), np.inf)]))
    with pytest.raises(ValueError, match=r'S must have shape \(3x3\) or'):
        vee(np.zeros((2, 3, 2)))


def test_batch_empty_and_shapes():
    assert skew(np.zeros((0, 3))).shape == (0, 3, 3)
    assert exp_so3(np.zeros((2, 0, 3))).shape == (2, 0, 3, 3)
    assert log_so3(np.zeros((0, 3, 3))).shape == (0, 3)
    assert rotation_angle(np.zeros((0, 3, 3))).shape == (0,)
    assert zyz_from_matrix(np.zeros((0, 3, 3))).shape == (0, 3)
    assert orientation_error(np.zeros((0, 3, 3)), np.eye(3)).shape == (0, 3)
    assert rot_x(np.zeros(0)).shape == (0, 3, 3)
    assert rot_y([0.1, 0.2]).shape == (2, 3, 3)
    w = np.random.default_rng(25).normal(size=(3, 4, 3))
    assert exp_so3(w).shape == (3, 4, 3, 3) and log_so3(exp_so3(w)).shape == (3, 4, 3)
    assert skew(w.tolist()).shape == (3, 4, 3, 3)  # nested lists are batches too


def test_quaternion_round_trip_and_convention():
    from vcs_ibvs.core.rotations import matrix_from_quaternion, quaternion_from_matrix
    rng = np.random.default_rng(77)
    cases = [exp_so3(rng.normal(size=3)) for _ in range(50)]
    cases += [np.eye(3), rot_x(np.pi), rot_y(np.pi), rot_z(np.pi), rot_z(np.pi - 1e-9)]
    for R in cases:
        q = quaternion_from_matrix(R)
        assert abs(np.linalg.norm(q) - 1) < 1e-12 and q[3] >= 0
        assert np.allclose(matrix_from_quaternion(q), R, atol=1e-12)
    # (x, y, z, w): a quarter turn about z
    q = quaternion_from_matrix(rot_z(np.pi / 2))
    assert np.allclose(q, [0, 0, np.sqrt(0.5), np.sqrt(0.5)])
    with pytest.raises(ValueError, match='zero norm'):
        matrix_from_quaternion([0, 0, 0, 0])
