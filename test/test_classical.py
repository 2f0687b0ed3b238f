"""Eq. (1) re-derived for a moving object and fixed cameras, checked by finite differences."""

from conftest import marker_corners, valid_poses
import numpy as np
import pytest
from vcs_ibvs.core import classical
from vcs_ibvs.core.composite import paper_points
from vcs_ibvs.core.rotations import exp_so3

pytestmark = pytest.mark.unit

STEP = 1e-6


def moved(points, twist, h):
    """Return points moved by the twist [v, w] (referenced at 0_w's origin) for time h."""
    return points @ exp_so3(h * twist[3:]).T + h * twist[:3]


def stereo_features(camera, points):
    uv_l, uv_r = camera.rig.project(points + camera.origin_in_left)
    return classical.stereo_features(uv_l, uv_r)


def numeric_stereo_jacobian(camera, points):
    cols = []
    for e in np.eye(6):
        cols.append((stereo_features(camera, moved(points, e, STEP))
                     - stereo_features(camera, moved(points, e, -STEP))) / (2 * STEP))
    return np.column_stack(cols)


def printed_eq1(x, y, Z):
    """Eq. (1) exactly as printed in the paper (normalized coordinates)."""
    return np.array([[1 / Z, 0, -x / Z, -x * y, 1 + x * x, -x],
                     [0, 1 / Z, -y / Z, 1 + y * y, x * y, y]])


def test_stereo_interaction_matrix_matches_finite_differences(composite):
    rng = np.random.default_rng(20)
    for R, t in valid_poses(composite, rng, 10):
        P = paper_points(marker_corners(R, t))
        L = classical.stereo_interaction_matrix(composite.rig, composite.origin_in_left, P)
        assert L.shape == (16, 6)
        num = numeric_stereo_jacobian(composite, P)
        assert np.abs(L - num).max() / np.abs(num).max() < 1e-6


def test_dropping_the_lever_arm_is_wrong_for_both_cameras(composite):
    rng = np.random.default_rng(21)
    R, t = valid_poses(composite, rng, 1)[0]
    P = paper_points(marker_corners(R, t))
    L = classical.stereo_interaction_matrix(composite.rig, composite.origin_in_left, P,
                                            lever_arm=False)
    num = numeric_stereo_jacobian(composite, P)
    err = np.abs(L - num).reshape(4, 4, 6)
    assert err[:, :2].max() > 1.0  # left rows: 0_w is not the left camera's center
    assert err[:, 2:].max() > 1.0


def test_printed_eq1_has_sign_errors():
    rng = np.random.default_rng(22)
    P = rng.uniform([-0.3, -0.3, 0.8], [0.3, 0.3, 1.5], (5, 3))
    K = np.eye(3)
    ours = classical.point_interaction_matrix(P, K)
    for p, L in zip(P, ours):
        x, y, Z = p[0] / p[2], p[1] / p[2], p[2]
        diff = np.abs(L - printed_eq1(x, y, Z)) > 1e-12
        # exactly the three entries named in the module docstring differ
        assert diff.tolist() == [[False] * 5 + [True], [False] * 3 + [True, False, True]]


def test_printed_eq1_is_the_object_motion_form_not_the_camera_motion_one():
    """7 of its 10 non-zero entries are the object-motion form's, 1 the camera-motion one's."""
    rng = np.random.default_rng(24)
    P = rng.uniform([-0.3, -0.3, 0.8], [0.3, 0.3, 1.5], (5, 3))
    for p, L in zip(P, classical.point_interaction_matrix(P, np.eye(3))):
        x, y, Z = p[0] / p[2], p[1] / p[2], p[2]
        printed = printed_eq1(x, y, Z)
        nonzero = np.abs(printed) > 1e-12
        assert nonzero.sum() == 10
        # a camera moving past a fixed point sees the opposite of the point moving
        assert np.sum(np.isclose(printed, L) & nonzero) == 7
        assert np.sum(np.isclose(printed, -L) & nonzero) == 1


def test_point_interaction_matrix_in_the_camera_frame():
    rng = np.random.default_rng(23)
    K = np.array([[600.0, 0.0, 320.0], [0.0, 590.0, 240.0], [0.0, 0.0, 1.0]])
    P = rng.uniform([-0.3, -0.3, 0.8], [0.3, 0.3, 1.5], (6, 3))
    L = classical.point_interaction_matrix(P, K)

    def pix(points):
        h = points @ K.T
        return h[:, :2] / h[:, 2:]
    for i, e in enumerate(np.eye(6)):
        num = (pix(moved(P, e, STEP)) - pix(moved(P, e, -STEP))) / (2 * STEP)
        assert np.allclose(L[:, :, i], num, rtol=1e-6, atol=1e-6)


def test_twist_transform_maps_point_velocities():
    rng = np.random.default_rng(24)
    R, t = exp_so3(rng.normal(size=3)), rng.normal(size=3)
    twist, p = rng.normal(size=6), rng.normal(size=3)
    v_c = classical.twist_transform(R, t) @ twist
    p_c = R @ p + t
    velocity_in_c = R @ (twist[:3] + np.cross(twist[3:], p))
    assert np.allclose(v_c[:3] + np.cross(v_c[3:], p_c), velocity_in_c)


def test_twist_at_point_keeps_the_velocity_field():
    rng = np.random.default_rng(25)
    u, c, p = rng.normal(size=6), rng.normal(size=3), rng.normal(size=3)
    w = classical.twist_at_point(u, c)
    assert np.allclose(u[:3] + np.cross(u[3:], p), w[:3] + np.cross(w[3:], p - c))


def test_mean_forms():
    rng = np.random.default_rng(26)
    L, L_d = rng.normal(size=(16, 6)), rng.normal(size=(16, 6))
    assert np.allclose(classical.mean_matrix_inverse(L, L_d) @ (L + L_d) / 2, np.eye(6))
    mp = classical.mean_pseudo_inverse(L, L_d)
    assert mp.shape == (6, 16)
    assert np.allclose(mp, (np.linalg.pinv(L) + np.linalg.pinv(L_d)) / 2)


def test_bad_input():
    with pytest.raises(ValueError, match='in front'):
        classical.point_interaction_matrix([[0.0, 0.0, -1.0]], np.eye(3))
    with pytest.raises(ValueError, match='differ in shape'):
        classical.stereo_features(np.zeros((4, 2)), np.zeros((3, 2)))
    with pytest.raises(ValueError, match='not orthonormal'):
        classical.twist_transform(2 * np.eye(3), np.zeros(3))
