"""AprilTag 36h11 beside 4x4 ArUco: rendered, detected, edge-refined, ids above 50, in the sim."""

import json

import cv2
import numpy as np
import pytest
from rclpy.parameter import Parameter
from vcs_ibvs.arm.scene import scene_data
from vcs_ibvs.core.composite import VirtualCompositeCamera
from vcs_ibvs.core.marker import Marker
from vcs_ibvs.core.rotations import exp_so3
from vcs_ibvs.nodes.stereo_camera_sim import StereoCameraSimNode
from vcs_ibvs.resources import config_path
from vcs_ibvs.studies import marker_families as mf
from vcs_ibvs.vision import families
from vcs_ibvs.vision.markers import MarkerDetector
from vcs_ibvs.vision.render import Effects
from vcs_ibvs.vision.tracker import StereoTracker
import yaml

pytestmark = pytest.mark.unit

APRILTAG = 'DICT_APRILTAG_36h11'
ARUCO = 'DICT_4X4_50'
RIG = VirtualCompositeCamera.from_yaml(config_path('stereo_verged.yaml')).rig
SCENES = mf.scene_poses(RIG, 4, seed=3)  # 4 stereo pairs of 2 markers: 16 markers a family


@pytest.fixture(scope='module')
def drawn():
    """Return {dictionary: StereoRenderer}: same background, same poses, same noise."""
    return mf.renderers(RIG)


@pytest.fixture(scope='module')
def figures(drawn):
    """Return {(dictionary, side, condition): figures} of the shipped MarkerDetector."""
    return {(name, side, condition): mf.measure(RIG, drawn[name], name, mf.FAMILIES[name],
                                                SCENES, side, condition)
            for name in (ARUCO, APRILTAG) for side in (0.1,) for condition in mf.CONDITIONS}


def test_family_facts():
    assert (families.cells(ARUCO), families.cells(APRILTAG)) == (6, 8)
    assert (families.id_count(ARUCO), families.id_count(APRILTAG)) == (50, 587)
    assert (families.min_distance(ARUCO), families.min_distance(APRILTAG)) == (4, 11)
    # OpenCV's half-cell window: 22 px 4x4 and AprilTag markers get 2 and 1 px; at 4x4's
    # cell count both get 2, and big markers 3 px
    assert [families.subpixel_window(22, families.cells(n)) for n in (ARUCO, APRILTAG)] == [2, 1]
    assert [families.subpixel_window(s) for s in (10, 22, 45, 300)] == [1, 2, 3, 3]
    families.check_ids(APRILTAG, [0, 77, 586])
    with pytest.raises(ValueError, match='marker id 587 is not in DICT_APRILTAG_36h11 '
                                         r'\(ids 0 to 586\)'):
        families.check_ids(APRILTAG, [1, 587])
    with pytest.raises(ValueError, match="unknown ArUco dictionary 'DICT_APRILTAG_36h12'"):
        families.id_count('DICT_APRILTAG_36h12')


@pytest.mark.slow
def test_apriltag_texture_is_one_black_border_cell_inside_a_white_quiet_zone(drawn):
    # `side` is the outer black border: the 6x6 data bits sit inside one black cell each
    # side (OpenCV's layout; the AprilTag library's own white outer ring is the quiet zone)
    tex, inner, margin = drawn[APRILTAG].texture(586)
    cell = inner // 8
    assert inner % 8 == 0 and margin > 0
    assert np.all(np.delete(tex, np.s_[margin:margin + inner], axis=0) == 255)
    assert np.all(np.delete(tex, np.s_[margin:margin + inner], axis=1) == 255)
    square = tex[margin:margin + inner, margin:margin + inner]
    ring = np.ones_like(square, bool)
    ring[cell:-cell, cell:-cell] = False
    assert np.all(square[ring] == 0)
    assert 0 < np.mean(square[~ring] == 255) < 1  # data bits, both colours
    corners, ids, _ = cv2.aruco.ArucoDetector(families.dictionary(APRILTAG)).detectMarkers(
        tex.astype(np.uint8))
    assert ids.ravel().tolist() == [586]
    outer = np.array([[0, 0], [inner, 0], [inner, inner], [0, inner]]) + margin - 0.5
    assert np.abs(corners[0].reshape(4, 2) - outer).max() < 1.0


@pytest.mark.slow
@pytest.mark.parametrize('condition', list(mf.CONDITIONS))
def test_apriltag_corners_are_as_accurate_as_4x4_markers(figures, condition):
    # same poses, background and noise; 10 cm markers (45 px) as in the shipped bags. The
    # bound: the renderer's own truth is good to ~0.1 px per corner at supersample 3 (nearly
    # axis-aligned edges; < 0.02 px at 6), so 0.05 px RMS is the level 4x4 reaches here
    # (0.02 clean, 0.04 blurred and noisy) and AprilTag must reach it too.
    april, aruco = figures[(APRILTAG, 0.1, condition)], figures[(ARUCO, 0.1, condition)]
    for f in (april, aruco):
        assert f['detected'] == f['visible'] == 16
        assert f['corner_rms_px'] <= 0.05
        assert abs(f['radial_bias_px']) <= 0.03
    assert april['corner_rms_px'] <= 1.2 * aruco['corner_rms_px'] + 0.005


@pytest.mark.slow
def test_edge_refinement_is_applied_to_apriltags(figures):
    for condition in mf.CONDITIONS:
        f = figures[(APRILTAG, 0.1, condition)]
        assert f['refined'].all()  # every detection's corners moved from OpenCV's
        assert f['corner_rms_px'] < 0.25 * f['subpix_rms_px']  # and towards the truth
        per_marker = np.sqrt(np.mean(np.sum(f['errors'] ** 2, axis=2), axis=1))
        raw = np.sqrt(np.mean(np.sum(f['raw_errors'] ** 2, axis=2), axis=1))
        assert np.all(per_marker < raw)


@pytest.fixture(scope='module')
def small(drawn):
    """Return figures(dictionary) of 5 cm markers (22 px: an AprilTag cell is 2.75 px)."""
    def figures(name):
        return mf.measure(RIG, drawn[name], name, mf.FAMILIES[name], SCENES, 0.05, 'clean')
    return figures


def test_small_apriltags_are_as_accurate_as_4x4(small):
    # the sub-pixel window of a 4x4 marker of the same size in pixels (2 px at 22 px), not
    # half an AprilTag cell (1 px): then every corner is edge-refined
    aruco, april = small(ARUCO), small(APRILTAG)
    assert april['window_cells'] == aruco['window_cells'] == 12  # the window is side / 12
    assert april['detected'] == april['visible'] == aruco['detected'] == 16
    assert april['refined'].all()
    assert april['corner_rms_px'] <= 1.5 * aruco['corner_rms_px'] + 0.02


def test_ids_above_50_bind_to_their_roles_and_families_do_not_mix(drawn):
    R, t = SCENES[0][0]
    markers = [Marker(586, 0.1, R, t), Marker(51, 0.1, *SCENES[0][1]),
               Marker(300, 0.1, R, t + [0.2, 0.0, 0.0])]  # 300: bound to no role
    left, right, truth = drawn[APRILTAG].render(markers, Effects(blur_sigma=0.7,
                                                                 noise_sigma=4.0),
                                                np.random.default_rng(0))
    detector = MarkerDetector({'end_effector': 586, 'target': 51}, APRILTAG)
    for s, (image, cam) in enumerate(((left, RIG.left), (right, RIG.right))):
        found = detector.detect(image, cam)
        assert sorted(found) == ['end_effector', 'target'] and 300 in ids_seen(detector, image)
        for role, marker_id in (('end_effector', 586), ('target', 51)):
            assert found[role].marker_id == marker_id
            exact = cam.undistort_pixels(truth[marker_id][s])
            assert np.abs(found[role].corners - exact).max() < 0.15
        # a 4x4 detector sees no AprilTag (and the other way round): no false ids
        assert not ids_seen(MarkerDetector({'a': 1}, ARUCO), image)
    assert not ids_seen(detector, drawn[ARUCO].render([Marker(1, 0.1, R, t)])[0])


def ids_seen(detector, image):
    """Return every id the detector's OpenCV detector finds in ``image``, bound or not."""
    ids = detector.detector.detectMarkers(image)[1]
    return [] if ids is None else ids.ravel().tolist()


def test_apriltags_tracked_in_windows_get_the_corners_of_a_whole_image_search(drawn):
    # the tracker's windows (margins sized for 4x4's quiet zone) hold AprilTags just as well
    roles = dict(zip(mf.ROLES, mf.FAMILIES[APRILTAG]))
    windowed, whole = StereoTracker(roles, APRILTAG), StereoTracker(roles, APRILTAG,
                                                                    full_frame_every=1)
    (R0, t0), (R1, t1) = SCENES[1]
    for k in range(6):  # the pair moves 4 mm and turns a little per frame
        step = exp_so3([0.0, 0.01 * k, 0.0])
        markers = [Marker(roles['end_effector'], 0.1, step @ R0, t0 + [0.004 * k, 0.0, 0.0]),
                   Marker(roles['target'], 0.1, R1, t1 - [0.0, 0.002 * k, 0.0])]
        left, right, _ = drawn[APRILTAG].render(markers, Effects(blur_sigma=0.7,
                                                                 noise_sigma=4.0),
                                                np.random.default_rng(k))
        a, _ = windowed.process(left, right, RIG.left, RIG.right)
        b, _ = whole.process(left, right, RIG.left, RIG.right)
        assert sorted(a) == sorted(b) == sorted(roles)
        for role in roles:
            for ca, cb in zip(a[role], b[role]):
                assert np.abs(ca - cb).max() < 1e-9
    assert windowed.stats.searches.get('window', 0) >= 8  # 2 cameras x 5 frames after the first
    assert 'window' not in whole.stats.searches


@pytest.mark.slow
def test_figure_command_prints_the_families_side_by_side(tmp_path, capsys):
    out = tmp_path / 'families.json'
    mf.main(['--scenes', '1', '--supersample', '1', '--repeat', '1', '--json', str(out)])
    lines = capsys.readouterr().out.splitlines()
    rows = [line for line in lines if line.startswith('| 4X4') or line.startswith('| APRIL')]
    assert len(rows) == len(mf.SIDES) * len(mf.CONDITIONS) * len(mf.VARIANTS)
    assert rows[0].startswith('| 4X4_50 (1, 2) | side/12 | 10 cm | clean | 4 / 4 |')
    assert rows[1].startswith('| APRILTAG_36h11 (61, 586) | side/12 | 10 cm | clean | 4 / 4 |')
    figures = json.loads(out.read_text())
    assert figures[1]['dictionary'] == APRILTAG and figures[1]['ids'] == [61, 586]
    assert all(f['detect_ms'] > 0 and f['bare_detect_markers_ms'] > 0 for f in figures)


@pytest.mark.ros
def test_camera_sim_renders_the_scene_in_its_dictionary(context, tmp_path):
    node = StereoCameraSimNode(context=context, start_parameter_services=False,
                               parameter_overrides=[Parameter('supersample', value=1),
                                                    Parameter('dictionary', value=APRILTAG)])
    try:
        scene = node.scene
        left, right, truth = node.renderer.render([scene.target_marker(0.0)])
        rig = node.camera.rig
    finally:
        node.destroy_node()
    roles = {'target': scene.target_id}
    for image, cam in ((left, rig.left), (right, rig.right)):
        assert MarkerDetector(roles, APRILTAG).detect(image, cam)['target'].marker_id == 2
        assert MarkerDetector(roles, ARUCO).detect(image, cam) == {}
    # a scene id the dictionary lacks is refused at start, naming the id and the dictionary
    text = scene_data(config_path('sim_scene.yaml'))
    text['target']['marker_id'] = 77
    bad = tmp_path / 'scene.yaml'
    bad.write_text(yaml.safe_dump(text))
    with pytest.raises(ValueError, match=f'scene {bad}: marker id 77 is not in DICT_4X4_50'):
        StereoCameraSimNode(context=context, start_parameter_services=False,
                            parameter_overrides=[Parameter('scene_config', value=str(bad))])
    with pytest.raises(ValueError, match='dictionary'):
        StereoCameraSimNode(context=context, start_parameter_services=False,
                            parameter_overrides=[Parameter('dictionary', value='APRILTAG')])
