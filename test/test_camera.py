"""Tests of the pinhole camera model against OpenCV and of its loaders."""

import types

import cv2
import numpy as np
import pytest
from vcs_ibvs.core.camera import PinholeCamera
from vcs_ibvs.core.rig import StereoRig
from vcs_ibvs.core.validation import SingularConfigurationError
from vcs_ibvs.resources import config_path
import yaml

pytestmark = pytest.mark.unit

K = np.array([[600.0, 0.0, 320.0], [0.0, 600.0, 240.0], [0.0, 0.0, 1.0]])
K_ASYM = np.array([[612.5, 0.0, 331.2], [0.0, 598.3, 236.7], [0.0, 0.0, 1.0]])
PLUMB_BOB = [-0.28, 0.07, 1e-3, -5e-4, 0.0]
PLUMB_BOB_K3 = [-0.35, 0.15, 8e-4, -1.2e-3, -0.03]
RATIONAL = [0.12, -0.05, 1e-3, 2e-3, 0.01, 0.05, -0.02, 0.01]
CASES = [
    (K, PLUMB_BOB, 'plumb_bob'),
    (K_ASYM, PLUMB_BOB_K3, 'plumb_bob'),
    (K_ASYM, PLUMB_BOB[:4], 'plumb_bob'),
    (K_ASYM, RATIONAL, 'rational_polynomial'),
]
# OpenCV stops after 5 iterations by default (~0.09 px error in the corners for PLUMB_BOB).
CV_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-14)


def image_grid(width=640, height=480, nu=65, nv=49):
    """Return an (N, 2) grid of pixels covering the whole image, borders included."""
    u, v = np.meshgrid(np.linspace(0.0, width - 1.0, nu), np.linspace(0.0, height - 1.0, nv))
    return np.stack([u.ravel(), v.ravel()], axis=1)


def random_points(n=300, seed=0):
    """Return (N, 3) points in front of the camera, inside a ~75 degree field of view."""
    rng = np.random.default_rng(seed)
    z = rng.uniform(0.3, 5.0, n)
    xy = rng.uniform(-0.6, 0.6, (n, 2)) * z[:, None]
    return np.column_stack([xy, z])


def calibration_yaml_dict():
    """Return a camera_calibration style structure."""
    return {
        'image_width': 640,
        'image_height': 480,
        'camera_name': 'left',
        'camera_matrix': {'rows': 3, 'cols': 3, 'data': K_ASYM.ravel().tolist()},
        'distortion_model': 'plumb_bob',
        'distortion_coefficients': {'rows': 1, 'cols': 5, 'data': list(PLUMB_BOB_K3)},
        'rectification_matrix': {'rows': 3, 'cols': 3, 'data': np.eye(3).ravel().tolist()},
        'projection_matrix': {
            'rows': 3, 'cols': 4,
            'data': np.hstack([K_ASYM, np.zeros((3, 1))]).ravel().tolist()},
    }


def camera_info_dict():
    """Return a dict with sensor_msgs/CameraInfo field names."""
    return {
        'width': 640,
        'height': 480,
        'k': K_ASYM.ravel().tolist(),
        'd': list(RATIONAL),
        'distortion_model': 'rational_polynomial',
    }


@pytest.mark.parametrize('K_mat, dist, model', CASES)
def test_project_matches_opencv(K_mat, dist, model):
    cam = PinholeCamera(K_mat, 640, 480, dist, model)
    pts = random_points()
    ref, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), K_mat, np.array(dist))
    uv = cam.project(pts)
    assert uv.shape == (len(pts), 2)
    assert np.abs(uv - ref.reshape(-1, 2)).max() < 1e-9


def test_project_without_distortion_is_pinhole():
    cam = PinholeCamera(K_ASYM, 640, 480, PLUMB_BOB)
    pts = random_points()
    ideal = (pts / pts[:, 2:]) @ K_ASYM.T
    assert np.abs(cam.project(pts, distort=False) - ideal[:, :2]).max() < 1e-9
    assert np.abs(cam.project(pts) - ideal[:, :2]).max() > 1.0


def test_project_single_point_shape():
    cam = PinholeCamera(K, 640, 480, PLUMB_BOB)
    uv = cam.project([0.0, 0.0, 2.0])
    assert uv.shape == (2,)
    np.testing.assert_allclose(uv, [320.0, 240.0], atol=1e-12)
    assert cam.project(random_points(7)).shape == (7, 2)
    assert cam.project(np.zeros((0, 3))).shape == (0, 2)


@pytest.mark.parametrize('K_mat, dist, model', CASES)
def test_undistort_matches_opencv_and_inverts_distortion(K_mat, dist, model):
    cam = PinholeCamera(K_mat, 640, 480, dist, model)
    uv = image_grid()
    und = cam.undistort_pixels(uv)
    ref = cv2.undistortPoints(uv.reshape(-1, 1, 2), K_mat, np.array(dist), P=K_mat,
                              criteria=CV_CRITERIA).reshape(-1, 2)
    assert np.abs(und - ref).max() < 1e-6
    assert np.abs(cam.distort_pixels(und) - uv).max() < 1e-9


def test_undistort_beats_opencv_default_iterations():
    cam = PinholeCamera(K, 640, 480, PLUMB_BOB)
    uv = image_grid()
    und = cam.undistort_pixels(uv)
    ref = cv2.undistortPoints(uv.reshape(-1, 1, 2), K, np.array(PLUMB_BOB), P=K)
    err_cv = np.abs(cam.distort_pixels(ref.reshape(-1, 2)) - uv).max()
    err_ours = np.abs(cam.distort_pixels(und) - uv).max()
    assert err_ours < 1e-9 < err_cv


def test_distort_pixels_matches_projection():
    cam = PinholeCamera(K_ASYM, 640, 480, RATIONAL, 'rational_polynomial')
    pts = random_points()
    ideal = cam.project(pts, distort=False)
    assert np.abs(cam.distort_pixels(ideal) - cam.project(pts)).max() < 1e-9


def test_skew_round_trip():
    K_skew = K_ASYM.copy()
    K_skew[0, 1] = 1.5
    cam = PinholeCamera(K_skew, 640, 480, PLUMB_BOB)
    uv = image_grid()
    assert np.abs(cam.distort_pixels(cam.undistort_pixels(uv)) - uv).max() < 1e-9
    pts = random_points()
    xy = cam.normalize(cam.project(pts, distort=False))
    assert np.abs(xy - pts[:, :2] / pts[:, 2:]).max() < 1e-12


def test_zero_distortion_is_identity():
    cam = PinholeCamera(K_ASYM, 640, 480)
    assert cam.dist.shape == (5,) and not cam.dist.any()
    uv = image_grid()
    out = cam.undistort_pixels(uv)
    assert out is not uv
    np.testing.assert_array_equal(out, uv)
    np.testing.assert_array_equal(cam.distort_pixels(uv), uv)
    out[0, 0] = -1.0
    assert uv[0, 0] == 0.0


def test_normalize_and_single_pixel_shapes():
    cam = PinholeCamera(K_ASYM, 640, 480, PLUMB_BOB)
    xy = cam.normalize([cam.cx + cam.fx, cam.cy - 2.0 * cam.fy])
    assert xy.shape == (2,)
    np.testing.assert_allclose(xy, [1.0, -2.0], atol=1e-12)
    assert cam.normalize(image_grid()).shape == (65 * 49, 2)
    assert cam.undistort_pixels([100.0, 50.0]).shape == (2,)
    assert cam.distort_pixels([100.0, 50.0]).shape == (2,)


def test_in_image():
    cam = PinholeCamera(K, 640, 480)
    uv = np.array([[0.0, 0.0], [639.0, 479.0], [639.5, 10.0], [-0.1, 10.0], [5.0, 5.0]])
    np.testing.assert_array_equal(cam.in_image(uv), [True, True, False, False, True])
    np.testing.assert_array_equal(cam.in_image(uv, margin=5.0),
                                  [False, False, False, False, True])
    assert cam.in_image([320.0, 240.0]) is True


def test_points_behind_camera_raise():
    cam = PinholeCamera(K, 640, 480, PLUMB_BOB)
    pts = random_points(5)
    pts[3, 2] = -1.0
    with pytest.raises(SingularConfigurationError, match=r'point 3 is behind the camera.*z = -1'):
        cam.project(pts)
    with pytest.raises(SingularConfigurationError, match='behind the camera'):
        cam.project([0.1, 0.2, 0.0], distort=False)


def test_bad_inputs_raise():
    cam = PinholeCamera(K, 640, 480, PLUMB_BOB)
    with pytest.raises(ValueError, match='points_cam contains non-finite'):
        cam.project([[0.0, 0.0, 1.0], [np.nan, 0.0, 1.0]])
    with pytest.raises(ValueError, match=r'points_cam must have shape \(Nx3\)'):
        cam.project(np.ones((4, 2)))
    with pytest.raises(ValueError, match=r'uv must have shape \(Nx2\)'):
        cam.undistort_pixels(np.ones((3, 3)))
    with pytest.raises(ValueError, match='uv contains non-finite'):
        cam.distort_pixels([np.inf, 1.0])


@pytest.mark.parametrize('kwargs, match', [
    ({'K': np.eye(2)}, r'K must have shape \(3x3\)'),
    ({'K': [[600, 0, 320], [0, 600, 240], [0, 0, 2]]}, 'last row must be'),
    ({'K': [[-600, 0, 320], [0, 600, 240], [0, 0, 1]]}, 'focal lengths must be positive'),
    ({'K': [[600, 0, np.nan], [0, 600, 240], [0, 0, 1]]}, 'K contains non-finite'),
    ({'width': 0}, 'width must be a positive integer'),
    ({'height': 10.5}, 'height must be a positive integer'),
    ({'dist': [0.1, 0.2, 0.0]}, 'plumb_bob needs 4 or 5'),
    ({'dist': [0.1] * 5, 'distortion_model': 'rational_polynomial'},
     'rational_polynomial needs 8'),
    ({'distortion_model': 'equidistant'}, "unsupported distortion model 'equidistant'"),
    ({'dist': [0.1, np.nan, 0, 0, 0]}, 'dist contains non-finite'),
])
def test_constructor_validation(kwargs, match):
    args = {'K': K, 'width': 640, 'height': 480}
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        PinholeCamera(**args)


def test_properties_and_repr():
    cam = PinholeCamera(K_ASYM, 640, 480, RATIONAL, 'rational_polynomial')
    assert (cam.fx, cam.fy, cam.cx, cam.cy) == (612.5, 598.3, 331.2, 236.7)
    assert cam.dist.shape == (8,)
    text = repr(cam)
    assert text.startswith('PinholeCamera(640x480') and 'rational_polynomial' in text


def test_from_camera_info_dict_and_object():
    info = camera_info_dict()
    for msg in (info, types.SimpleNamespace(**info)):
        cam = PinholeCamera.from_camera_info(msg)
        np.testing.assert_array_equal(cam.K, K_ASYM)
        np.testing.assert_array_equal(cam.dist, RATIONAL)
        assert (cam.width, cam.height) == (640, 480)
        assert cam.distortion_model == 'rational_polynomial'


def test_from_camera_info_numpy_fields_and_empty_d():
    msg = types.SimpleNamespace(width=320, height=240, k=K.ravel(), d=np.zeros(0),
                                distortion_model='')
    cam = PinholeCamera.from_camera_info(msg)
    assert cam.distortion_model == 'plumb_bob' and not cam.dist.any()
    uv = image_grid(320, 240, 9, 7)
    np.testing.assert_array_equal(cam.undistort_pixels(uv), uv)


def test_from_camera_info_errors():
    info = camera_info_dict()
    info['k'] = [0.0] * 9
    with pytest.raises(ValueError, match=r'uncalibrated \(k\[0\] == 0\)'):
        PinholeCamera.from_camera_info(info)
    for field in ('width', 'height', 'k', 'd', 'distortion_model'):
        info = camera_info_dict()
        del info[field]
        with pytest.raises(ValueError, match=f"missing field '{field}'"):
            PinholeCamera.from_camera_info(info)
        with pytest.raises(ValueError, match=f"missing field '{field}'"):
            PinholeCamera.from_camera_info(types.SimpleNamespace(**info))
    info = camera_info_dict()
    info['k'] = [1.0] * 8
    with pytest.raises(ValueError, match=r'CameraInfo k must have shape \(9\)'):
        PinholeCamera.from_camera_info(info)


def test_camera_info_round_trip():
    K_skew = K_ASYM.copy()
    K_skew[0, 1] = 0.7
    cam = PinholeCamera(K_skew, 1280, 720, PLUMB_BOB_K3)
    info = cam.to_camera_info_dict()
    assert info['r'] == np.eye(3).ravel().tolist()
    assert info['p'] == np.hstack([K_skew, np.zeros((3, 1))]).ravel().tolist()
    assert len(info['k']) == 9 and len(info['p']) == 12
    back = PinholeCamera.from_camera_info(info)
    np.testing.assert_array_equal(back.K, cam.K)
    np.testing.assert_array_equal(back.dist, cam.dist)
    assert (back.width, back.height, back.distortion_model) == (1280, 720, 'plumb_bob')


def test_from_yaml(tmp_path):
    path = tmp_path / 'left.yaml'
    path.write_text(yaml.safe_dump(calibration_yaml_dict()))
    cam = PinholeCamera.from_yaml(path)
    np.testing.assert_array_equal(cam.K, K_ASYM)
    np.testing.assert_array_equal(cam.dist, PLUMB_BOB_K3)
    assert (cam.width, cam.height, cam.distortion_model) == (640, 480, 'plumb_bob')


def test_from_yaml_optional_keys(tmp_path):
    data = calibration_yaml_dict()
    for key in ('camera_name', 'distortion_model', 'rectification_matrix', 'projection_matrix'):
        del data[key]
    path = tmp_path / 'minimal.yaml'
    path.write_text(yaml.safe_dump(data))
    assert PinholeCamera.from_yaml(str(path)).distortion_model == 'plumb_bob'


def test_from_yaml_missing_camera_matrix(tmp_path):
    data = calibration_yaml_dict()
    del data['camera_matrix']
    path = tmp_path / 'broken.yaml'
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(ValueError, match=r"broken\.yaml.*missing key 'camera_matrix'"):
        PinholeCamera.from_yaml(path)


@pytest.mark.parametrize('key, field, value, match', [
    ('camera_matrix', 'data', [600.0] * 8, r'camera_matrix\.data has 8 values.*= 9'),
    ('distortion_coefficients', 'data', [0.1] * 4, r'distortion_coefficients\.data has 4'),
    ('camera_matrix', 'rows', 2, r'camera_matrix\.rows must be 3'),
    ('projection_matrix', 'data', [0.0] * 9, r'projection_matrix\.data has 9'),
    ('camera_matrix', 'data', None, r'camera_matrix\.data'),
])
def test_from_yaml_ill_formed(tmp_path, key, field, value, match):
    data = calibration_yaml_dict()
    if value is None:
        del data[key][field]
    else:
        data[key][field] = value
    path = tmp_path / 'bad.yaml'
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(ValueError, match=r'bad\.yaml.*' + match):
        PinholeCamera.from_yaml(path)


def test_from_dict_errors_name_source():
    data = calibration_yaml_dict()
    del data['image_width']
    with pytest.raises(ValueError, match=r"rig\.yaml:cameras\[0\]: missing key 'image_width'"):
        PinholeCamera.from_dict(data, source='rig.yaml:cameras[0]')
    data = calibration_yaml_dict()
    data['distortion_model'] = 'fisheye'
    with pytest.raises(ValueError, match="<dict>: unsupported distortion_model 'fisheye'"):
        PinholeCamera.from_dict(data)
    with pytest.raises(ValueError, match='must be a mapping'):
        PinholeCamera.from_dict([1, 2, 3])


@pytest.mark.parametrize('K_mat,dist,model', CASES)
def test_undistortion_from_a_start_gives_the_same_pixels(K_mat, dist, model):
    from vcs_ibvs.vision.undistortion import undistort
    cam = PinholeCamera(K_mat, 640, 480, dist, model)
    uv = np.vstack([image_grid(), [[-400.0, -300.0], [1500.0, 1200.0]]])  # and far outside
    plain = cam.undistort_pixels(uv)
    assert np.abs(undistort(cam, uv) - plain).max() < 1e-9  # OpenCV's fixed point, then Newton
    bad_start = np.full_like(uv, 1e9)  # a start Newton cannot settle: solved from scratch
    assert np.abs(cam.undistort_pixels(uv, bad_start) - plain).max() < 1e-9


def test_opencv_fixed_point_is_taken_as_it_is_only_for_cameras_where_it_settles():
    from vcs_ibvs.vision.undistortion import opencv_settles
    rig = StereoRig.from_yaml(config_path('stereo_verged.yaml'))

    def settles(cam):
        return opencv_settles(cam.K.tobytes(), cam.dist.tobytes(), cam.distortion_model,
                              cam.width, cam.height)
    assert settles(rig.left) == settles(rig.right) == (-8, -8, 647, 487)
    K_mat, dist, model = CASES[0]
    assert settles(PinholeCamera(K_mat, 640, 480, dist, model)) is None  # each pixel checked
