"""Tracking in windows and the vectorised edge refinement give the whole image's results."""

import os

import cv2
import numpy as np
import pytest
from vcs_ibvs.core.marker import Marker
from vcs_ibvs.core.rig import StereoRig
from vcs_ibvs.resources import config_path
from vcs_ibvs.vision import edges
from vcs_ibvs.vision.bag_images import stereo_pairs
from vcs_ibvs.vision.markers import MarkerDetector, merge_boxes
from vcs_ibvs.vision.render import StereoRenderer
from vcs_ibvs.vision.tracker import StereoTracker

pytestmark = pytest.mark.unit

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
ROLES = {'end_effector': 1, 'target': 2}


@pytest.fixture(scope='module')
def bag_pairs():
    """Return {bag name: [(left, right, camera_left, camera_right)]} of the shipped bags."""
    out = {name: [p[1:] for p in stereo_pairs(os.path.join(ROOT, 'bags', name))]
           for name in ('blur_noise_occlusion', 'moving_target', 'static')}
    assert all(len(pairs) == 30 for pairs in out.values())
    return out


def reference_refinement(gray, camera, quad_raw, quad_undistorted, samples=24, step=0.25):
    """Refine one edge at a time, as the refinement was first written: the oracle."""
    img = gray.astype(np.float64)
    side = np.linalg.norm(quad_undistorted - np.roll(quad_undistorted, -1, axis=0), axis=1)
    half = float(np.clip(0.07 * side.min(), 1.0, 3.0))
    offsets = np.arange(-half, half + 1e-9, step)
    lines = []
    for k in range(4):
        a, b = quad_raw[k], quad_raw[(k + 1) % 4]
        direction = (b - a) / np.linalg.norm(b - a)
        normal = np.array([-direction[1], direction[0]])
        base = a + np.linspace(0.15, 0.85, samples)[:, None] * (b - a)
        profile = edges._sample(img, base[:, None, :] + offsets[None, :, None] * normal)
        weight = np.abs(np.diff(profile, axis=1))
        total = weight.sum(axis=1)
        good = (total > 0) & (np.abs(profile[:, -1] - profile[:, 0]) > 20.0)
        if good.sum() < samples // 2:
            return None
        shift = (weight[good] @ (0.5 * (offsets[1:] + offsets[:-1]))) / total[good]
        points = camera.undistort_pixels(base[good] + shift[:, None] * normal)
        center = points.mean(axis=0)
        _, sv, vt = np.linalg.svd(points - center)
        if sv[-1] / np.sqrt(len(points)) > edges.MAX_EDGE_RESIDUAL:
            return None
        lines.append(np.array([vt[-1][0], vt[-1][1], -vt[-1] @ center]))
    corners = []
    for k in range(4):
        p = np.cross(lines[(k - 1) % 4], lines[k])
        corners.append(p[:2] / p[2])
    corners = np.array(corners)
    if np.abs(corners - quad_undistorted).max() > edges.MAX_SHIFT:
        return None
    return corners


@pytest.mark.slow
def test_vectorised_refinement_matches_the_edge_by_edge_reference(bag_pairs):
    detector = MarkerDetector(ROLES)
    compared = refined = 0
    for pairs in bag_pairs.values():
        for left, right, camera_left, camera_right in pairs:
            for image, camera in ((left, camera_left), (right, camera_right)):
                quads = {marker_id: quad for quad, marker_id in detector._find(image, None)}
                for detection in detector.detect(image, camera).values():
                    raw = quads[detection.marker_id]
                    expected = reference_refinement(image, camera, raw,
                                                    camera.undistort_pixels(raw))
                    if expected is None:
                        expected = camera.undistort_pixels(raw)
                    else:
                        refined += 1
                    assert np.abs(detection.corners - expected).max() < 1e-9
                    compared += 1
    assert compared > 300 and refined > 0.9 * compared  # both markers, nearly all refined


@pytest.mark.slow
def test_windows_never_change_a_result_on_any_frame_of_the_shipped_bags(bag_pairs):
    whole = MarkerDetector(ROLES)
    images = 0
    for name, pairs in bag_pairs.items():
        tracker = StereoTracker(ROLES, full_frame_every=1000)  # windows whenever they can be
        for left, right, camera_left, camera_right in pairs:
            _, views = tracker.process(left, right, camera_left, camera_right)
            for found, image, camera in ((views[0], left, camera_left),
                                         (views[1], right, camera_right)):
                expected = whole.detect(image, camera)
                assert sorted(found) == sorted(expected), name
                for role, detection in found.items():
                    assert np.abs(detection.corners - expected[role].corners).max() < 1e-9
                    assert np.abs(detection.corners_raw - expected[role].corners_raw).max() < 1e-9
                images += 1
        searches = tracker.stats.searches
        # the windows did the work: the whole image only for the first image of each camera
        # and while a role was hidden (the occlusion bag)
        assert searches['window'] > 0.75 * 2 * len(pairs), (name, searches)
    assert images == 2 * sum(len(p) for p in bag_pairs.values())


def test_one_pass_over_both_images_gives_each_images_own_corners(bag_pairs):
    """finish() refines the quads of both images at once: as each image's detect() alone."""
    detector = MarkerDetector(ROLES)
    blank = np.full_like(bag_pairs['static'][0][0], 128)
    compared = 0
    for left, right, camera_left, camera_right in bag_pairs['blur_noise_occlusion'][::3] + [
            (blank, bag_pairs['static'][0][1], *bag_pairs['static'][0][2:])]:
        together = detector.finish([detector.locate(left), detector.locate(right)],
                                   [camera_left, camera_right])
        for found, image, camera in zip(together, (left, right), (camera_left, camera_right)):
            alone = detector.detect(image, camera)
            assert sorted(found) == sorted(alone)
            for role, detection in found.items():
                assert np.abs(detection.corners - alone[role].corners).max() < 1e-12
                assert np.abs(detection.corners_raw - alone[role].corners_raw).max() < 1e-12
                compared += 1
    assert compared >= 30 and detector.finish([detector.locate(blank)] * 2, [None] * 2) == [{}, {}]


@pytest.mark.slow
def test_windows_on_a_textured_background_give_the_whole_images_corners(rig):
    """The bench's textured render (many small contours): windows skip them, same corners."""
    from vcs_ibvs.studies.camera_response import scene_pairs
    from vcs_ibvs.vision.render import Effects
    whole = MarkerDetector(ROLES)
    tracker = StereoTracker(ROLES, full_frame_every=1000)
    for left, right, _ in scene_pairs(rig, Effects(blur_sigma=0.6, noise_sigma=2.0), 24,
                                      supersample=2):
        _, views = tracker.process(left, right, rig.left, rig.right)
        for found, image, camera in ((views[0], left, rig.left), (views[1], right, rig.right)):
            expected = whole.detect(image, camera)
            assert sorted(found) == sorted(expected) == sorted(ROLES)
            for role, detection in found.items():
                assert np.abs(detection.corners - expected[role].corners).max() < 1e-9
    assert tracker.stats.searches['window'] > 40  # of 48 images


def test_a_whole_image_search_every_n_images(bag_pairs):
    left, right, camera_left, camera_right = bag_pairs['static'][0]
    tracker = StereoTracker(ROLES, full_frame_every=4)
    whole = []  # the whole-image searches of each pair
    for _ in range(12):
        before = tracker.stats.searches.get('full', 0)
        tracker.process(left, right, camera_left, camera_right)
        whole.append(tracker.stats.searches['full'] - before)
    # the left camera at 0, 4, 8; the right at 0, then half a period apart from the left's:
    # 2, 6, 10; after the first pair no pair pays for two
    assert whole == [2, 0, 1, 0, 1, 0, 1, 0, 1, 0, 1, 0]
    assert tracker.stats.searches == {'full': 7, 'window': 17}
    with pytest.raises(ValueError, match='full_frame_every'):
        StereoTracker(ROLES, full_frame_every=0)


@pytest.fixture(scope='module')
def rig():
    return StereoRig.from_yaml(config_path('stereo_verged.yaml'))


def render(rig, positions):
    """Render the end-effector (id 1) and, if given, the target (id 2) at left-frame points."""
    facing = np.diag([1.0, -1.0, -1.0])
    marks = [Marker(i + 1, 0.1, facing, np.asarray(p, float))
             for i, p in enumerate(positions) if p is not None]
    left, right, _ = StereoRenderer(rig, supersample=2).render(marks,
                                                               rng=np.random.default_rng(1))
    return left, right


@pytest.mark.slow
def test_a_jumping_marker_and_a_new_one_are_found_in_the_image_they_appear(rig):
    center = np.asarray(rig.workspace_center, float)
    tracker = StereoTracker(ROLES, full_frame_every=1000)
    first = render(rig, [center + [0.0, 0.1, 0.0], center + [0.0, -0.1, 0.0]])
    for _ in range(3):
        found, _ = tracker.process(*first, rig.left, rig.right)
    assert sorted(found) == ['end_effector', 'target']
    assert tracker.stats.searches['window'] == 4  # both cameras, images 2 and 3
    jumped = render(rig, [center + [0.12, 0.1, 0.05], center + [0.0, -0.1, 0.0]])
    found, _ = tracker.process(*jumped, rig.left, rig.right)
    assert sorted(found) == ['end_effector', 'target']
    assert tracker.stats.searches['window_missed'] == 2
    alone = render(rig, [center + [0.12, 0.1, 0.05], None])
    found, _ = tracker.process(*alone, rig.left, rig.right)
    assert sorted(found) == ['end_effector']
    back = render(rig, [center + [0.12, 0.1, 0.05], center + [-0.05, -0.1, 0.0]])
    full_before = tracker.stats.searches['full']
    found, _ = tracker.process(*back, rig.left, rig.right)
    assert sorted(found) == ['end_effector', 'target']  # untracked role: the whole image
    assert tracker.stats.searches['full'] == full_before + 2


def test_merged_windows_are_clipped_and_do_not_overlap():
    boxes = merge_boxes([(-5.2, 10.0, 50.5, 60.0), (40.0, 55.0, 90.0, 99.0),
                         (200.0, 200.0, 700.0, 300.0), (10.0, 700.0, 20.0, 800.0)], (480, 640))
    assert sorted(boxes) == [(0, 10, 90, 99), (200, 200, 640, 300)]


@pytest.mark.slow
def test_a_marker_cut_by_its_old_window_is_not_taken_from_the_window():
    """Jumps of 5-90 px between images of the simulated cell: the whole image's corners."""
    from vcs_ibvs.arm.scene import load_scene
    scene = load_scene()
    cell = StereoRig.from_yaml(scene.rig_file)
    robot = scene.robot()
    renderer = StereoRenderer(cell, supersample=2, background_noise=0.0)
    whole = MarkerDetector({'end_effector': 1})
    rng = np.random.default_rng(0)
    windowed = 0
    for _ in range(30):
        tracker = StereoTracker({'end_effector': 1}, full_frame_every=1000)
        for q in scene.initial_positions + rng.uniform(-0.15, 0.15, (2, 6)):
            left, right, _ = renderer.render([scene.end_effector_marker(robot, q)])
            _, views = tracker.process(left, right, cell.left, cell.right)
        windowed += tracker.stats.searches.get('window', 0)
        for found, image, camera in ((views[0], left, cell.left), (views[1], right, cell.right)):
            expected = whole.detect(image, camera)
            assert sorted(found) == sorted(expected)
            for role, detection in found.items():  # old: 5.7-11.6 px off in 3 of 40 jumps
                assert np.abs(detection.corners - expected[role].corners).max() < 1e-9
    assert windowed > 10  # most second images were searched in their window


def test_a_window_keeps_the_whole_images_smallest_contour(rig):
    """The size rule of ArUco is relative to the searched image: a window gets the image's."""
    center = np.asarray(rig.workspace_center, float)
    left, _ = render(rig, [center, None])
    detector = MarkerDetector(ROLES)
    quad = detector.detect(left, rig.left)['end_effector'].corners_raw
    (x0, y0), (x1, y1) = quad.min(axis=0) - 20, quad.max(axis=0) + 20
    found = detector.detect(left, rig.left, [(x0, y0, x1, y1)])
    assert np.abs(found['end_effector'].corners_raw - quad).max() < 1e-9
    rate = detector.window_detector.getDetectorParameters().minMarkerPerimeterRate
    whole = cv2.aruco.DetectorParameters().minMarkerPerimeterRate * max(left.shape)
    window = max(int(np.ceil(y1)) - int(np.floor(y0)), int(np.ceil(x1)) - int(np.floor(x0)))
    assert int(rate * window) == int(whole)  # contours of fewer points are not candidates
