"""The stereo_tracker and virtual_composite nodes in-process on rendered stereo images."""

from conftest import rig_path
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import PolygonStamped, PoseStamped
import numpy as np
import pytest
from rclpy.parameter import Parameter
from sensor_msgs.msg import CameraInfo, Image
from std_msgs.msg import Float64MultiArray
from vcs_ibvs import topics
from vcs_ibvs.core.composite import VirtualCompositeCamera
from vcs_ibvs.core.marker import Marker
from vcs_ibvs.core.rotations import exp_so3, rot_y, rotation_angle
from vcs_ibvs.io import ros
from vcs_ibvs.nodes.inprocess import Harness
from vcs_ibvs.nodes.stereo_tracker import StereoTrackerNode
from vcs_ibvs.nodes.virtual_composite import VirtualCompositeNode
from vcs_ibvs.vision.render import Effects, StereoRenderer

pytestmark = pytest.mark.ros

FACING = rot_y(np.radians(-22.5)) @ np.diag([1.0, -1.0, -1.0])  # between the cameras
RIG = rig_path('verged')


def node(cls, **params):
    return lambda ctx, _: cls(context=ctx, parameter_overrides=[
        Parameter(k, value=v) for k, v in params.items()])


@pytest.fixture(scope='module')
def model():
    return VirtualCompositeCamera.from_yaml(RIG)


@pytest.fixture(scope='module')
def renderer(model):
    return StereoRenderer(model.rig, supersample=3)


def scene(model, seed=0):
    rng = np.random.default_rng(seed)
    c = model.rig.workspace_center
    return [Marker(1, 0.1, exp_so3(rng.normal(size=3) * 0.3) @ FACING, c + [0.02, 0.12, -0.1]),
            Marker(2, 0.1, exp_so3(rng.normal(size=3) * 0.3) @ FACING, c + [-0.02, -0.12, 0.1])]


@pytest.fixture
def harness():
    h = Harness(node(StereoTrackerNode), node(VirtualCompositeNode, rig_config=RIG))
    for role in ('end_effector', 'target'):
        h.listen(PolygonStamped, topics.features(role))
        h.listen(PoseStamped, topics.visual_pose(role))
        h.listen(Float64MultiArray, topics.jacobian(role))
    add_stereo_publishers(h)
    yield h
    h.close()


def add_stereo_publishers(h, kinds=('image_raw', 'camera_info')):
    """Give the harness publishers of both cameras' images and infos, once subscribed."""
    types = {'image_raw': Image, 'camera_info': CameraInfo}
    h.pubs = {f'{side}/{kind}': h.publisher(types[kind], f'/stereo/{side}/{kind}')
              for side in ('left', 'right') for kind in kinds}
    for p in h.pubs.values():
        h.wait_for_subscribers(p)


def send(h, model, left, right, stamp_ns, infos=None, encoding=None):
    cams = {'left': model.rig.left, 'right': model.rig.right}
    infos = infos or {s: ros.camera_info_msg(c, stamp_ns, f'{s}_optical') for s, c in cams.items()}
    for side, img in (('left', left), ('right', right)):
        if infos.get(side) is not None:
            h.pubs[f'{side}/camera_info'].publish(infos[side])
    h.spin_for(0.05)
    for side, img in (('left', left), ('right', right)):
        msg = ros.array_to_image(img, stamp_ns, f'{side}_optical')
        if side == 'right' and encoding:
            msg.encoding = encoding
        h.pubs[f'{side}/image_raw'].publish(msg)


@pytest.mark.slow
def test_features_pose_and_jacobian_from_rendered_images(harness, model, renderer):
    markers = scene(model)
    left, right, truth = renderer.render(markers, rng=np.random.default_rng(1))
    send(harness, model, left, right, 1_000_000_123)
    names = [f(r) for f in (topics.features, topics.visual_pose, topics.jacobian)
             for r in topics.ROLES]
    assert harness.spin_until(lambda: all(harness.received[t] for t in names), 10.0)
    for marker, role in zip(markers, ('end_effector', 'target')):
        feat = harness.received[topics.features(role)][0]
        assert ros.to_ns(feat.header.stamp) == 1_000_000_123
        cl, cr = ros.features_from_msg(feat)
        gl = model.rig.left.undistort_pixels(truth[marker.marker_id][0])
        gr = model.rig.right.undistort_pixels(truth[marker.marker_id][1])
        rms = np.sqrt(np.mean(np.sum(np.vstack([cl - gl, cr - gr]) ** 2, axis=1)))
        assert rms < 0.3
        position, rotation = ros.pose_from_msg(harness.received[topics.visual_pose(role)][0])
        true_pose = model.visual_pose_of_corners(marker.corners() - model.origin_in_left)
        assert np.abs(position - true_pose.position).max() < 0.5
        assert np.degrees(rotation_angle(rotation @ true_pose.rotation.T)) < 0.3
        J = ros.matrix_from_msg(harness.received[topics.jacobian(role)][0], (6, 6))
        assert np.allclose(J, model.jacobian(true_pose, 'exact'), rtol=0.05, atol=0.05)


def test_marker_seen_by_one_camera_is_not_published(harness, model, renderer):
    markers = scene(model, 2)
    uv = model.rig.right.project(model.rig.to_right(markers[1].corners()), distort=True)
    x0, y0 = uv.min(axis=0) - 15
    x1, y1 = uv.max(axis=0) + 15
    left, right, _ = renderer.render(markers, Effects(occlusion=(('right', x0, y0, x1, y1),)))
    send(harness, model, left, right, 2_000_000_000)
    assert harness.spin_until(lambda: harness.received[topics.features('end_effector')], 10.0)
    harness.spin_for(0.3)
    assert harness.received[topics.features('target')] == []


@pytest.mark.slow
@pytest.mark.parametrize('fault', ['encoding', 'size', 'uncalibrated', 'empty'])
def test_bad_input_publishes_nothing(harness, model, renderer, fault):
    left, right, _ = renderer.render(scene(model))
    infos = {s: ros.camera_info_msg(c, 5, s) for s, c in
             (('left', model.rig.left), ('right', model.rig.right))}
    if fault == 'uncalibrated':
        infos['right'].k = [0.0] * 9
    if fault == 'size':
        right = right[:-8]
    send(harness, model, left, right, 3_000_000_000, infos,
         encoding={'encoding': 'yuv422', 'empty': 'bgr8'}.get(fault))
    tracker = harness.nodes[0]
    assert harness.spin_until(lambda: tracker.errors, 5.0)
    harness.spin_for(0.2)
    assert harness.received[topics.features('end_effector')] == []
    text = ' '.join(tracker.errors)
    expected = {'encoding': 'encoding', 'size': 'camera_info says', 'uncalibrated': 'uncalibrated',
                'empty': 'too short'}[fault]
    assert expected in text


def test_a_pair_that_comes_before_its_camera_info_waits_for_it(harness, model, renderer):
    left, right, _ = renderer.render(scene(model))
    infos = {'left': ros.camera_info_msg(model.rig.left, 5, 'left'), 'right': None}
    send(harness, model, left, right, 3_500_000_000, infos)
    tracker = harness.nodes[0]
    assert harness.spin_until(lambda: tracker.waited_for_camera_info == 1, 5.0)
    harness.spin_for(0.2)
    assert harness.received[topics.features('end_effector')] == []
    harness.pubs['right/camera_info'].publish(ros.camera_info_msg(model.rig.right, 6, 'right'))
    assert harness.spin_until(lambda: harness.received[topics.features('end_effector')], 10.0)
    msg = harness.received[topics.features('end_effector')][0]
    assert ros.to_ns(msg.header.stamp) == 3_500_000_000  # the first pair itself, not dropped
    assert not tracker.errors


def test_unknown_ids_are_ignored(harness, model, renderer):
    markers = scene(model, 3)
    stranger = Marker(7, 0.1, markers[1].R, markers[1].t)  # an id no role is bound to
    left, right, _ = renderer.render([markers[0], stranger])
    send(harness, model, left, right, 4_000_000_000)
    assert harness.spin_until(lambda: harness.received[topics.features('end_effector')], 10.0)
    harness.spin_for(0.3)
    assert harness.received[topics.features('target')] == []
    assert not harness.nodes[0].errors


def test_debug_image_and_status(model, renderer):
    from diagnostic_msgs.msg import DiagnosticArray
    h = Harness(node(StereoTrackerNode, publish_debug_image=True, diagnostics_period=0.2))
    h.listen(Image, topics.DEBUG_IMAGE)
    h.listen(DiagnosticArray, topics.TRACKER_STATUS)
    add_stereo_publishers(h)
    try:
        left, right, _ = renderer.render(scene(model))
        send(h, model, left, right, 5_000_000_000)
        assert h.spin_until(lambda: h.received[topics.DEBUG_IMAGE], 10.0)
        debug = ros.image_to_array(h.received[topics.DEBUG_IMAGE][0])
        assert debug.shape == (480, 640, 3) and ros.to_ns(
            h.received[topics.DEBUG_IMAGE][0].header.stamp) == 5_000_000_000
        green = (debug[..., 1] == 255) & (debug[..., 0] == 0) & (debug[..., 2] == 0)
        assert green.sum() > 50  # the quads are drawn in pure green
        assert h.spin_until(lambda: any(
            kv.key == 'detection_rate/end_effector' and kv.value == '1.000'
            for m in h.received[topics.TRACKER_STATUS] for kv in m.status[0].values), 5.0)
    finally:
        h.close()


def test_mono16_images_are_tracked(harness, model, renderer):
    from sensor_msgs.msg import Image as ImageMsg
    left, right, _ = renderer.render(scene(model))
    infos = {s: ros.camera_info_msg(c, 6, s) for s, c in
             (('left', model.rig.left), ('right', model.rig.right))}
    for side, info in infos.items():
        harness.pubs[f'{side}/camera_info'].publish(info)
    harness.spin_for(0.05)
    for side, img in (('left', left), ('right', right)):
        wide = img.astype('>u2') * 257  # big-endian mono16, as some drivers send it
        harness.pubs[f'{side}/image_raw'].publish(ImageMsg(
            header=ros.array_to_image(img, 6_000_000_000, side).header, height=480, width=640,
            encoding='mono16', is_bigendian=1, step=1280, data=wide.tobytes()))
    assert harness.spin_until(lambda: harness.received[topics.features('target')], 10.0)
    assert not harness.nodes[0].errors


@pytest.mark.slow
@pytest.mark.ros
@pytest.mark.parametrize('policy', ['refuse', 'warn'])
def test_composite_refuses_camera_info_whose_K_differs_from_the_rig_file(model, policy):
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
    from vcs_ibvs.nodes.virtual_composite import K_TOLERANCE_PX
    h = Harness(node(VirtualCompositeNode, rig_config=RIG, diagnostics_period=0.1,
                     rig_mismatch=policy))
    h.listen(DiagnosticArray, topics.COMPOSITE_STATUS)
    h.listen(PoseStamped, topics.visual_pose('target'))
    add_stereo_publishers(h, ('camera_info',))  # the composite takes no images
    features = h.publisher(PolygonStamped, topics.features('target'))
    h.wait_for_subscribers(features)
    statuses, poses = h.received[topics.COMPOSITE_STATUS], h.received[topics.visual_pose('target')]
    corners = scene(model)[1].corners()
    msg = ros.features_msg(1, 'left', *model.rig.project(corners))

    def after(infos):
        """Publish the infos, then features; return the status and the poses that follow."""
        for side, info in infos.items():
            h.pubs[f'{side}/camera_info'].publish(info)
        count, seen = len(statuses), len(poses)
        assert h.spin_until(lambda: len(statuses) > count + 1, 5.0)  # the infos are in
        features.publish(msg)
        h.spin_until(lambda: len(poses) > seen, 1.0)
        h.spin_until(lambda: len(statuses) > count + 3, 5.0)
        return statuses[-1], len(poses) - seen
    try:
        info = {s: ros.camera_info_msg(c, 0, s) for s, c in
                (('left', model.rig.left), ('right', model.rig.right))}
        near = ros.camera_info_msg(model.rig.left, 0, 'left')
        near.k[2] += 0.2 * K_TOLERANCE_PX  # the driver's rounding: within the bound
        last, published = after({'left': near, 'right': info['right']})
        status = last.status[0]
        assert status.level == DiagnosticStatus.OK and published == 1, status.message
        wrong = ros.camera_info_msg(model.rig.left, 0, 'left')
        wrong.k[0] *= 1.01  # a recalibrated focal length the rig file does not have
        last, published = after({'left': wrong})
        status, values = last.status[0], ros.diagnostic_values(last)
        assert values['intrinsics_mismatch'] == 'left'
        assert 'left camera_info K differs from the rig file' in status.message
        assert f'fx {wrong.k[0]:.6g} (rig file {model.rig.left.K[0, 0]:.6g})' in status.message
        assert f'beyond {K_TOLERANCE_PX:g} px' in status.message
        if policy == 'refuse':
            assert status.level == DiagnosticStatus.ERROR and published == 0
            assert 'features refused' in status.message
        else:
            assert status.level == DiagnosticStatus.WARN and published == 1
        last, published = after({'left': info['left']})
        status = last.status[0]
        assert ros.diagnostic_values(last)['intrinsics_mismatch'] == ''
        assert status.level in (DiagnosticStatus.OK, DiagnosticStatus.WARN) and published == 1
    finally:
        h.close()


@pytest.fixture
def status_harness():
    """Yield the tracker alone, its status at 10 Hz (a recent window of 1 s), publishers."""
    from diagnostic_msgs.msg import DiagnosticArray
    h = Harness(node(StereoTrackerNode, diagnostics_period=0.1))
    h.listen(PolygonStamped, topics.features('end_effector'))
    h.listen(DiagnosticArray, topics.TRACKER_STATUS)
    add_stereo_publishers(h)
    yield h
    h.close()


def statuses_since(h, count):
    """Return (level, values) of the tracker statuses received after the first ``count``."""
    return [(m.status[0].level, ros.diagnostic_values(m))
            for m in h.received[topics.TRACKER_STATUS][count:]]


def wait_status(h, predicate, timeout=5.0):
    """Spin until a status received from now on satisfies ``predicate(level, values)``."""
    start = len(h.received[topics.TRACKER_STATUS])
    found = []
    h.spin_until(lambda: found.extend(s for s in statuses_since(h, start) if predicate(*s))
                 or found, timeout)
    return found[0] if found else (None, {})


def test_unknown_distortion_model_after_a_good_camera_info_is_refused(harness, model, renderer):
    from vcs_ibvs.core.camera import PinholeCamera
    left, right, _ = renderer.render(scene(model))
    send(harness, model, left, right, 7_000_000_000)
    assert harness.spin_until(lambda: harness.received[topics.features('end_effector')], 10.0)
    infos = {s: ros.camera_info_msg(c, 7, s) for s, c in
             (('left', model.rig.left), ('right', model.rig.right))}
    infos['right'].distortion_model = 'equidistant'  # same K and D, a model we cannot undo
    with pytest.raises(ValueError) as fresh:  # what a tracker that never saw a good info says
        PinholeCamera.from_camera_info(infos['right'])
    send(harness, model, left, right, 7_100_000_000, infos)
    tracker = harness.nodes[0]
    assert harness.spin_until(lambda: str(fresh.value) in ' '.join(tracker.errors), 5.0)
    harness.spin_for(0.3)
    stamps = [ros.to_ns(m.header.stamp) for m in harness.received[topics.features('end_effector')]]
    assert 7_100_000_000 not in stamps


def test_composite_refuses_an_unknown_distortion_model_after_a_good_one(model):
    from diagnostic_msgs.msg import DiagnosticArray
    h = Harness(node(VirtualCompositeNode, rig_config=RIG, intrinsics_from_camera_info=True,
                     diagnostics_period=0.1))
    h.listen(DiagnosticArray, topics.COMPOSITE_STATUS)
    add_stereo_publishers(h, ('camera_info',))  # the composite takes no images
    try:
        info = ros.camera_info_msg(model.rig.left, 0, 'left')
        h.pubs['left/camera_info'].publish(info)
        assert h.spin_until(lambda: h.nodes[0].infos.get('left'), 5.0)
        info.distortion_model = 'equidistant'
        h.pubs['left/camera_info'].publish(info)
        assert h.spin_until(lambda: h.received[topics.COMPOSITE_STATUS] and ros.diagnostic_values(
            h.received[topics.COMPOSITE_STATUS][-1]).get('refused/camera_info') == '1', 5.0)
        values = ros.diagnostic_values(h.received[topics.COMPOSITE_STATUS][-1])
        assert 'unsupported distortion model' in values['last_error']
        assert values['refused/features'] == '0'
    finally:
        h.close()


@pytest.mark.slow
def test_tracker_status_returns_to_ok_after_a_bad_frame_totals_kept(status_harness, model,
                                                                    renderer):
    from diagnostic_msgs.msg import DiagnosticStatus
    h = status_harness
    left, right, _ = renderer.render(scene(model))
    send(h, model, left, right, 8_000_000_000, encoding='yuv422')
    level, values = wait_status(h, lambda lv, v: lv == DiagnosticStatus.WARN)
    assert level == DiagnosticStatus.WARN
    ok, stamp = (None, {}), 8_000_000_000
    seen = len(h.received[topics.TRACKER_STATUS])
    for _ in range(40):  # good frames at ~5 Hz until the bad one has left the 1 s window
        stamp += 100_000_000
        send(h, model, left, right, stamp)
        ok = wait_status(h, lambda lv, v: lv == DiagnosticStatus.OK, 0.15)
        if ok[0] is not None:
            break
    level, values = ok
    assert level == DiagnosticStatus.OK, statuses_since(h, seen)[-1]
    assert values['errors'] == '1' and values['errors_recent'] == '0'
    assert values['recent_window_s'] == '1'
    assert any(k.startswith('error/unsupported image encoding') for k in values)
    assert int(values['pairs_processed']) >= 5  # the good frames were tracked meanwhile
    assert h.received[topics.features('end_effector')]


def test_error_keys_keep_digits(status_harness, model, renderer):
    left, right, _ = renderer.render(scene(model))
    send(status_harness, model, left, right, 9_000_000_000, encoding='32FC1')
    _, values = wait_status(status_harness, lambda lv, v: any('error/' in k for k in v))
    keys = [k for k in values if k.startswith('error/')]
    assert keys == ["error/unsupported image encoding '32FC1' (supported: mono8, bgr8, rgb8, "
                    'mono16)'], keys


def test_sync_pairs_and_processed_pairs_are_reported_apart(status_harness, model, renderer):
    left, right, _ = renderer.render(scene(model))
    for k, encoding in enumerate((None, '32FC1', None)):  # the second pair cannot be decoded
        send(status_harness, model, left, right, 10_000_000_000 + k * 100_000_000,
             encoding=encoding)
        status_harness.spin_for(0.1)
    _, values = wait_status(status_harness, lambda lv, v: v.get('sync_pairs') == '3')
    assert values['sync_pairs'] == '3' and values['pairs_processed'] == '2'
    assert 'pairs' not in values
    assert values['detection_rate/end_effector'] == '1.000'  # of the pairs processed


@pytest.mark.slow
def test_composite_status_returns_to_ok_after_a_refused_feature():
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
    h = Harness(node(VirtualCompositeNode, rig_config=RIG, diagnostics_period=0.1))
    h.listen(DiagnosticArray, topics.COMPOSITE_STATUS)
    pub = h.publisher(PolygonStamped, topics.features('target'))
    h.wait_for_subscribers(pub)
    statuses = h.received[topics.COMPOSITE_STATUS]

    def last():
        return statuses[-1].status[0].level, ros.diagnostic_values(statuses[-1])
    try:
        bad = ros.features_msg(1, 'left', np.zeros((4, 2)), np.zeros((4, 2)))
        bad.polygon.points = bad.polygon.points[:7]
        pub.publish(bad)
        assert h.spin_until(lambda: statuses and last()[0] == DiagnosticStatus.WARN, 5.0)
        assert last()[1]['refused_recent'] == '1' and '8 points' in statuses[-1].status[0].message
        assert h.spin_until(lambda: last()[0] == DiagnosticStatus.OK, 5.0)  # 1 s window
        level, values = last()
        assert values['refused/features'] == '1' and values['refused_recent'] == '0'
        assert statuses[-1].status[0].message == 'ok' and '8 points' in values['last_error']
    finally:
        h.close()


def test_no_images_are_reported_naming_the_other_transport(model):
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import CompressedImage
    h = Harness(node(StereoTrackerNode, no_image_warning=0.3, diagnostics_period=0.1))
    try:
        h.listen(DiagnosticArray, topics.TRACKER_STATUS)
        # the wrong transport
        pub = h.publisher(CompressedImage, topics.image('left', transport='compressed'))

        def status():
            msgs = h.received[topics.TRACKER_STATUS]
            return msgs[-1].status[0] if msgs else None
        assert h.spin_until(lambda: status() is not None and 'no image' in status().message, 10.0)
        text = status().message
        assert status().level == DiagnosticStatus.WARN
        assert '/stereo/left/image_raw or /stereo/right/image_raw' in text
        assert topics.image('left', transport='compressed') in text
        assert 'image_transport:=compressed' in text
        del pub
    finally:
        h.close()


@pytest.mark.slow
@pytest.mark.parametrize('queue,tracked,live', [(2, 3, True), (1, 2, True), (1, 3, False)])
def test_pairs_that_come_while_the_tracker_is_busy_are_queued_up_to_pair_queue(
        model, renderer, queue, tracked, live):
    # live stamps: pair_queue; a replay's (stamps far from the clock): replay_pair_queue
    import threading
    import time
    h = Harness(node(StereoTrackerNode, pair_queue=queue))
    try:
        h.listen(PolygonStamped, topics.features('end_effector'))
        add_stereo_publishers(h)
        tracker = h.nodes[0]
        busy, real = threading.Event(), tracker.tracker.process

        def slow(*args):  # the first pair holds the tracker until the others have come
            busy.wait(10.0)
            return real(*args)
        tracker.tracker.process = slow
        left, right, _ = renderer.render(scene(model))
        start = time.time_ns() if live else 5_000_000_000
        for k in range(3):
            send(h, model, left, right, start + k * 33_000_000)
        assert h.spin_until(lambda: tracker.sync.pairs == 3, 10.0)
        busy.set()
        assert h.spin_until(
            lambda: len(h.received[topics.features('end_effector')]) == tracked, 10.0)
        h.spin_for(0.3)
        stamps = [ros.to_ns(m.header.stamp) for m in h.received[topics.features('end_effector')]]
        assert len(stamps) == tracked and stamps == sorted(stamps)  # in order
        assert tracker.skipped == 3 - tracked
        assert stamps[-1] == start + 66_000_000  # the newest is never the one skipped
    finally:
        h.close()


def latency_status(model, renderer, exposed_before_ns):
    """
    Send one stereo pair stamped ``exposed_before_ns`` before it is sent; return the figures.

    Returns (tracker status, composite status, the largest true latency in ms); asserts the
    figures read nan before the pair.
    """
    import time
    from diagnostic_msgs.msg import DiagnosticArray
    h = Harness(node(StereoTrackerNode, diagnostics_period=0.1),
                node(VirtualCompositeNode, rig_config=RIG, diagnostics_period=0.1))
    for name in ('tracker', 'composite'):
        h.listen(DiagnosticArray, f'/vcs/{name}/status')
    roles = ('end_effector', 'target')
    for role in roles:
        h.listen(PoseStamped, topics.visual_pose(role))
    add_stereo_publishers(h)

    def last(name, predicate=lambda v: True):
        found = [ros.diagnostic_values(m) for m in h.received[f'/vcs/{name}/status']]
        found = [v for v in found if predicate(v)]
        return found[-1] if found else None
    try:
        assert h.spin_until(lambda: last('tracker') and last('composite'), 5.0)
        assert last('tracker')['features_latency_ms_p99'] == 'nan'
        assert last('composite')['pose_latency_ms_median'] == 'nan'
        left, right, _ = renderer.render(scene(model))
        sent = time.time_ns()  # the nodes' clock is the system's
        send(h, model, left, right, sent - exposed_before_ns)
        # both roles' poses: the composite's median is over both (the CI run that waited on
        # the end effector's alone read a median above its bound, the target's pose later)
        assert h.spin_until(lambda: all(h.received[topics.visual_pose(r)] for r in roles), 10.0)
        arrived = time.time_ns()
        measured = lambda v: v['pose_latency_ms_median' if 'poses' in v else  # noqa: E731
                               'features_latency_ms_median'] != 'nan'
        assert h.spin_until(lambda: last('tracker', measured) and last('composite', measured),
                            5.0)
        return (last('tracker', measured), last('composite', measured),
                (arrived - sent) * 1e-6 + exposed_before_ns * 1e-6)
    finally:
        h.close()


@pytest.mark.slow
def test_status_latencies_count_from_the_image_stamp_stage_by_stage(model, renderer):
    """The tracker's and composite's latency figures: nan before an image, then from its stamp."""
    tracker, composite, upper = latency_status(model, renderer, 300_000_000)  # 300 ms ago
    figures = [float(tracker['pair_arrival_ms_median']),
               float(tracker['features_latency_ms_median']),
               float(composite['pose_latency_ms_median'])]
    assert 300.0 <= figures[0] <= figures[1] <= figures[2] <= upper, (figures, upper)
    assert float(tracker['features_latency_ms_p99']) == figures[1]  # one image: p99 = median
    assert tracker['features_latency_ms_clock'] == composite['pose_latency_ms_clock'] == 'live'


@pytest.mark.slow
def test_a_replayed_images_latency_is_the_nodes_delay_not_the_recordings_age(model, renderer):
    """An image recorded three years ago: before, the status read 9.5e10 ms (issue 22)."""
    years = 3 * 365 * 86400 * 10 ** 9
    tracker, composite, upper = latency_status(model, renderer, years)
    assert tracker['features_latency_ms_clock'] == composite['pose_latency_ms_clock'] == 'replay'
    for figure in (tracker['pair_arrival_ms_p99'], tracker['features_latency_ms_p99'],
                   composite['pose_latency_ms_p99']):
        assert 0.0 <= float(figure) <= upper - years * 1e-6, (figure, upper)
