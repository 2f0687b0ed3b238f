"""The virtual composite model against finite differences, the paper's closed forms, and OpenCV."""

from conftest import marker_corners, rig_path, valid_poses
import cv2
import numpy as np
import pytest
from vcs_ibvs.core.camera import PinholeCamera
from vcs_ibvs.core.composite import (diagonal_intersection, paper_points,
                                     VirtualCompositeCamera)
from vcs_ibvs.core.rig import StereoRig
from vcs_ibvs.core.rotations import exp_so3, log_so3, rot_y
from vcs_ibvs.core.validation import SingularConfigurationError

pytestmark = pytest.mark.unit

STEP = 1e-6


def rel_err(a, b):
    return np.abs(a - b).max() / np.abs(b).max()


def block_rel_err(a, b):
    """Return the worst relative error over the 3x3 blocks (their units differ)."""
    return max(rel_err(a[i:i + 3, j:j + 3], b[i:i + 3, j:j + 3])
               for i in (0, 3) for j in (0, 3) if np.abs(b[i:i + 3, j:j + 3]).max() > 1e-6)


def numeric_linear_jacobian(camera, p):
    cols = [(camera.visual_position(p + STEP * e) - camera.visual_position(p - STEP * e))
            / (2 * STEP) for e in np.eye(3)]
    return np.column_stack(cols)


def numeric_pose_jacobian(camera, R, t):
    """Central differences of [X_s, w_s] under the twist [v of the center, w] in 0_w."""
    J = np.zeros((6, 6))
    for i in range(6):
        d = np.zeros(6)
        d[i] = STEP
        plus = camera.visual_pose_of_corners(marker_corners(exp_so3(d[3:]) @ R, t + d[:3]))
        minus = camera.visual_pose_of_corners(marker_corners(exp_so3(-d[3:]) @ R, t - d[:3]))
        J[:3, i] = (plus.position - minus.position) / (2 * STEP)
        J[3:, i] = log_so3(plus.rotation @ minus.rotation.T) / (2 * STEP)
    return J


@pytest.mark.parametrize('angle', [90.0, 45.0, 0.0])
def test_linear_jacobian_matches_finite_differences(composite, angle):
    camera = VirtualCompositeCamera(composite.rig, composite.origin_in_left, angle)
    rng = np.random.default_rng(1)
    for R, t in valid_poses(camera, rng, 20):
        for p in marker_corners(R, t):
            assert rel_err(camera.linear_jacobian(p), numeric_linear_jacobian(camera, p)) < 1e-6


def test_linear_jacobian_is_vectorised(composite):
    rng = np.random.default_rng(2)
    pts = np.vstack([marker_corners(R, t) for R, t in valid_poses(composite, rng, 5)])
    J = composite.linear_jacobian(pts)
    assert J.shape == (len(pts), 3, 3)
    assert np.allclose(J[7], composite.linear_jacobian(pts[7]), rtol=0, atol=1e-12)


@pytest.mark.parametrize('angle', [90.0, 30.0, 0.0])
def test_exact_jacobian_matches_finite_differences(composite, angle):
    camera = VirtualCompositeCamera(composite.rig, composite.origin_in_left, angle)
    rng = np.random.default_rng(3)
    for R, t in valid_poses(camera, rng, 15):
        pose = camera.visual_pose_of_corners(marker_corners(R, t))
        J = camera.jacobian(pose, 'exact')
        numeric = numeric_pose_jacobian(camera, R, t)
        assert block_rel_err(J, numeric) < 1e-6
        assert np.abs(numeric[:3, 3:]).max() < 1e-6  # rotating about p4 keeps X_s4
        assert np.allclose(camera.angular_jacobian(pose.points, 'exact'), J[3:, 3:])


def test_a_measured_pose_gives_the_jacobian_of_its_points(composite):
    """The Jacobian reuses a VisualPose's own X_s and R_s: the same as from its points."""
    rng = np.random.default_rng(4)
    for R, t in valid_poses(composite, rng, 10):
        uv_l, uv_r = composite.rig.project(marker_corners(R, t) + composite.origin_in_left)
        pose = composite.visual_pose(uv_l, uv_r)
        assert np.allclose(composite.jacobian(pose), composite.jacobian(pose.points),
                           rtol=1e-9, atol=1e-9)


def test_paper_jacobian_keeps_the_linear_block_and_eq12(composite):
    rng = np.random.default_rng(4)
    R, t = valid_poses(composite, rng, 1)[0]
    pose = composite.visual_pose_of_corners(marker_corners(R, t))
    J = composite.jacobian(pose, 'paper')
    assert np.allclose(J[:3, :3], composite.linear_jacobian(pose.points[3]))
    assert np.array_equal(J[3:, 3:], composite.paper_angular_jacobian())
    assert not J[:3, 3:].any() and not J[3:, :3].any()


def test_eq12_as_printed_with_the_missing_entry(composite):
    fxl, fyl, fxr = np.diag(composite.F)
    zl, zr = composite.z_l, composite.z_r
    F0 = np.diag([fxr / zr, fxl / zl, fyl / zl])
    Fs = np.diag([fyl / (zl + 1), fxl / (zr + 1), fxl / zl])
    assert np.allclose(composite.paper_angular_jacobian(), np.linalg.inv(Fs) @ F0, rtol=1e-14)


def test_homography_path_equals_direct_virtual_projection(composite):
    rng = np.random.default_rng(5)
    pts = np.vstack([marker_corners(R, t) for R, t in valid_poses(composite, rng, 30)])
    uv_l, uv_r = composite.rig.project(pts + composite.origin_in_left)
    measured = composite.visual_position_from_pixels(uv_l, uv_r)
    assert np.abs(measured - composite.visual_position(pts)).max() < 1e-9
    # the virtual pixel's v too: H maps the right image exactly onto the virtual camera
    q = (pts + composite.origin_in_left - composite.center) @ composite.R_v.T
    direct = q @ composite.rig.right.K.T
    assert np.abs(composite.to_virtual(uv_r) - direct[:, :2] / direct[:, 2:]).max() < 1e-9


def test_homography_is_opencv_perspective_transform(composite):
    uv = np.array([[10.0, 20.0], [200.0, 240.0], [250.0, 470.0], [600.0, 100.0]])
    in_front = (np.hstack([uv, np.ones((4, 1))]) @ composite.H.T)[:, 2] > 0
    assert in_front.sum() >= 3
    ref = cv2.perspectiveTransform(uv[None], composite.H)[0]
    assert np.allclose(composite.to_virtual(uv[in_front]), ref[in_front], rtol=1e-9)
    if not in_front.all():
        with pytest.raises(SingularConfigurationError, match='behind'):
            composite.to_virtual(uv[~in_front])


def test_points_from_visual_inverts_the_model(composite):
    rng = np.random.default_rng(6)
    pts = np.vstack([marker_corners(R, t) for R, t in valid_poses(composite, rng, 20)])
    back = composite.points_from_visual(composite.visual_position(pts))
    assert np.abs(back - pts).max() < 1e-9


def paper_rig(z_l, z_r, f=(610.0, 590.0, 605.0), c=(321.0, 243.0, 317.0)):
    """Return a rig meeting the paper's assumptions: right center at (z_r, 0, z_l)."""
    Kl = np.array([[f[0], 0, c[0]], [0, f[1], c[1]], [0, 0, 1]])
    Kr = np.array([[f[2], 0, c[2]], [0, 600.0, 250.0], [0, 0, 1]])
    R_lr = rot_y(np.radians(-75.0))
    return StereoRig(PinholeCamera(Kl, 640, 480), PinholeCamera(Kr, 640, 480), R_lr,
                     [z_r, 0.0, z_l])


def test_general_model_reduces_to_the_paper_closed_forms():
    z_l, z_r = 1.3, 0.9
    camera = VirtualCompositeCamera(paper_rig(z_l, z_r))
    assert np.allclose(camera.origin_in_left, [0, 0, z_l])
    assert np.isclose(camera.z_l, z_l) and np.isclose(camera.z_r, z_r)
    F, C = camera.F, camera.C
    rng = np.random.default_rng(7)
    for x0, y0, z0 in rng.uniform(-0.3, 0.3, (50, 3)):
        # eq. (4) with y0 in v_l (printed x0), eq. (5)-(7)
        Xn = np.array([x0 / (z0 + z_l), y0 / (z0 + z_l), z0 / (-x0 + z_r)])
        assert np.allclose(camera.visual_position([x0, y0, z0]), F @ Xn + C, rtol=1e-13)
        # eq. (9)
        Jv = np.array([
            [1 / (z0 + z_l), 0, -x0 / (z0 + z_l) ** 2],
            [0, 1 / (z0 + z_l), -y0 / (z0 + z_l) ** 2],
            [z0 / (x0 - z_r) ** 2, 0, -1 / (x0 - z_r)]])
        assert np.allclose(camera.linear_jacobian([x0, y0, z0]), F @ Jv, rtol=1e-12)


def test_singular_set_of_Jv_is_the_corrected_condition_iii():
    z_l, z_r = 1.3, 0.9
    camera = VirtualCompositeCamera(paper_rig(z_l, z_r))
    rng = np.random.default_rng(8)
    # the singular plane holds both camera centers; it is seen between them (z0 < 0)
    for y0, z0 in rng.uniform([-0.3, -0.6], [0.3, -0.05], (20, 2)):
        x0 = z_r * (z0 + z_l) / z_l  # x0 z_l = z_r (z0 + z_l)
        J = camera.linear_jacobian([x0, y0, z0]) / camera.F.diagonal()[:, None]
        assert abs(np.linalg.det(J)) < 1e-12
        assert np.linalg.cond(camera.linear_jacobian([x0 - 0.1, y0, z0])) < 1e3
        with pytest.raises(SingularConfigurationError, match='singular set'):
            camera.points_from_visual(camera.visual_position([x0, y0, z0]))
    # the printed condition iii (x0 = z0 + z_l) is not singular when z_l != z_r
    J = camera.linear_jacobian([-0.5 + z_l, 0.0, -0.5]) / camera.F.diagonal()[:, None]
    assert abs(np.linalg.det(J)) > 1e-3


def test_points_on_a_principal_plane_raise():
    camera = VirtualCompositeCamera(paper_rig(1.3, 0.9))
    with pytest.raises(SingularConfigurationError, match='virtual camera'):
        camera.visual_position([0.9, 0.0, 0.1])  # x0 = z_r: the virtual principal plane
    with pytest.raises(SingularConfigurationError, match='left camera'):
        camera.linear_jacobian([0.0, 0.0, -1.3])  # z0 = -z_l: the left camera's center plane
    with pytest.raises(SingularConfigurationError, match='behind'):
        camera.visual_position([[0.0, 0.0, 0.0], [0.0, 0.0, -2.0]])


def test_paper_placement_refused_where_singular():
    rig = StereoRig.from_yaml(rig_path('parallel'))
    with pytest.raises(ValueError, match='origin='):
        VirtualCompositeCamera(rig)
    with pytest.raises(ValueError, match='origin='):
        VirtualCompositeCamera(paper_rig(1.3, 0.9), virtual_rotation_deg=0.0)
    camera = VirtualCompositeCamera(rig, origin=rig.workspace_center)
    assert np.array_equal(camera.origin_in_left, rig.workspace_center)


def test_paper_placement_general_angle():
    camera = VirtualCompositeCamera(paper_rig(1.3, 0.9), virtual_rotation_deg=60.0)
    axis = camera.R_v[2]  # the virtual optical axis meets the left one at 0_w
    offset = camera.origin_in_left - camera.center
    assert np.allclose(np.cross(offset, axis), 0, atol=1e-12) and offset @ axis > 0


def test_center_is_the_diagonal_intersection(composite):
    rng = np.random.default_rng(9)
    for R, t in valid_poses(composite, rng, 10):
        corners = marker_corners(R, t) + composite.origin_in_left
        uv = composite.rig.left.project(corners, distort=False)
        center = composite.rig.left.project(corners.mean(axis=0), distort=False)
        assert np.abs(diagonal_intersection(uv) - center).max() < 1e-9
        assert np.abs(paper_points(uv)[3] - center).max() < 1e-9
    skewed = np.array([[0, 0], [4, 0], [3, 1], [0, 3.0]])
    assert not np.allclose(diagonal_intersection(skewed), skewed.mean(axis=0))


def test_visual_pose_from_pixels_equals_the_model(composite):
    rng = np.random.default_rng(10)
    for R, t in valid_poses(composite, rng, 10):
        corners = marker_corners(R, t)
        uv_l, uv_r = composite.rig.project(corners + composite.origin_in_left)
        measured = composite.visual_pose(uv_l, uv_r)
        model = composite.visual_pose_of_corners(corners)
        assert np.abs(measured.position - model.position).max() < 1e-9
        assert np.abs(measured.rotation - model.rotation).max() < 1e-9
        assert np.abs(measured.points - model.points).max() < 1e-9


def test_visual_rotation_is_orthonormalised_gram_schmidt(composite):
    rng = np.random.default_rng(11)
    for R, t in valid_poses(composite, rng, 20):
        pose = composite.visual_pose_of_corners(marker_corners(R, t))
        Rs = pose.rotation
        assert np.allclose(Rs.T @ Rs, np.eye(3), atol=1e-12) and np.linalg.det(Rs) > 0
        a = pose.points_visual[0] - pose.points_visual[1]
        assert np.allclose(Rs[:, 0], a / np.linalg.norm(a))  # first column as printed


def test_visual_rotation_is_the_marker_rotation_under_a_scaling(composite):
    rng = np.random.default_rng(12)
    for R, t in valid_poses(composite, rng, 5):
        Xs = 537.0 * paper_points(marker_corners(R, t)) + 100.0
        assert np.allclose(composite.visual_rotation(*Xs[:3]), R, atol=1e-12)


def test_bad_input_is_named(composite):
    with pytest.raises(ValueError, match='non-finite'):
        composite.visual_position([np.nan, 0, 1])
    with pytest.raises(ValueError, match='shape'):
        composite.visual_position([0.0, 1.0])
    with pytest.raises(ValueError, match='mode'):
        composite.jacobian(np.zeros((4, 3)), mode='magic')
    with pytest.raises(ValueError, match='corners_left'):
        composite.visual_pose(np.zeros((3, 2)), np.zeros((4, 2)))
    with pytest.raises(SingularConfigurationError, match='parallel'):
        composite.visual_rotation([1, 0, 0], [0, 0, 0], [-2, 0, 0])
    collinear = np.array([[0.0, 0.0], [1.0, 1.0], [2.0, 2.0], [3.0, 3.0]])
    with pytest.raises(SingularConfigurationError, match='degenerate'):
        diagonal_intersection(collinear)
    with pytest.raises(SingularConfigurationError, match='degenerate'):
        diagonal_intersection(np.zeros((4, 2)))
    with pytest.raises(ValueError, match='StereoRig'):
        VirtualCompositeCamera('rig')


def general_rig(seed):
    """Return a rig whose right camera is rotated about all three axes and offset in y."""
    rng = np.random.default_rng(seed)
    base = StereoRig.from_yaml(rig_path('verged'))
    R_lr = base.R_lr @ exp_so3(rng.normal(size=3) * 0.05)
    t_lr = base.t_lr + [0.0, 0.03, 0.0]
    return StereoRig(base.left, base.right, R_lr, t_lr, base.workspace_center, 'general')


@pytest.mark.parametrize('angle', [90.0, 45.0])
def test_jacobians_on_a_general_rig(angle):
    rig = general_rig(13)
    camera = VirtualCompositeCamera(rig, rig.workspace_center, angle)
    rng = np.random.default_rng(14)
    for R, t in valid_poses(camera, rng, 10):
        for p in marker_corners(R, t):
            assert rel_err(camera.linear_jacobian(p), numeric_linear_jacobian(camera, p)) < 1e-6
        pose = camera.visual_pose_of_corners(marker_corners(R, t))
        assert block_rel_err(camera.jacobian(pose, 'exact'),
                             numeric_pose_jacobian(camera, R, t)) < 1e-6
        uv_l, uv_r = rig.project(marker_corners(R, t) + camera.origin_in_left)
        measured = camera.visual_pose(uv_l, uv_r)
        assert np.abs(measured.position - pose.position).max() < 1e-9
    with pytest.raises(ValueError, match='origin='):
        VirtualCompositeCamera(rig)  # the right center is off the left x-z plane
