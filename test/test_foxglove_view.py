"""
vcs_ibvs_foxglove: what it draws is where the pipeline says, and a viewer receives every channel.

The viewer is ``vcs_ibvs.viz.foxglove_client`` (Foxglove's WebSocket protocol on the
``websockets`` library; the SDK has no client): it connects as Foxglove's app does, subscribes
to every advertised channel and counts the message data frames.
"""

import json
import os
import socket
import subprocess
import sys
import threading
import time

import foxglove
import numpy as np
import pytest
import rclpy
from sensor_msgs.msg import JointState
from vcs_ibvs import topics
from vcs_ibvs.arm.scene import load_scene
from vcs_ibvs.demos import viewer_client
from vcs_ibvs.io import ros
from vcs_ibvs.io.bag import BagReader
from vcs_ibvs.nodes import foxglove_view as fv
from vcs_ibvs.nodes.processes import stop
from vcs_ibvs.resources import config_path
from vcs_ibvs.viz import foxglove_channels as fc
from vcs_ibvs.viz import geometry
from vcs_ibvs.viz.cell_view import CellView
from vcs_ibvs.viz.foxglove_client import FoxgloveClient, wait_for
from vcs_ibvs.viz.snapshot import bgr, snapshot

pytestmark = pytest.mark.unit

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _free_port():
    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        return s.getsockname()[1]


def _scene_markers(scene):
    robot = scene.robot()
    return {'end_effector': scene.end_effector_marker(robot, scene.initial_positions),
            'target': scene.target_marker(0.0)}


def _view_of_the_scene():
    """Return (a CellView of the shipped scene, its markers, their undistorted corners)."""
    scene = load_scene()
    view = CellView(scene, scene.desired_offset_px)
    truth = _scene_markers(scene)
    return view, truth, {r: view.rig.project(m.corners(), distort=False)
                         for r, m in truth.items()}


@pytest.mark.unit
def test_the_shipped_layout_is_the_generated_one_and_names_only_served_channels():
    with open(config_path(fc.LAYOUT), encoding='utf-8') as f:
        text = f.read()
    assert text == fc.layout_text(), 'regenerate: vcs_ibvs_foxglove --write-layout FILE'
    named = fc.layout_topics(text)
    assert named <= set(fv.CHANNELS), named - set(fv.CHANNELS)
    # the images with their annotations, the scene and every time series are in it
    assert {fv.image_channel('left'), fv.annotations_channel('right'), fv.SCENE,
            *fc.SERIES} <= named


@pytest.mark.unit
def test_measured_marker_and_goal_are_where_the_model_puts_them():
    scene = load_scene()
    drawing = fv.Drawing(scene, scene.desired_offset_px)
    rig = drawing.rig
    for role, marker in _scene_markers(scene).items():
        left, right = rig.project(marker.corners())
        pose = geometry.measured_marker(rig, left, right, marker.side)
        np.testing.assert_allclose(pose.R, marker.R, atol=1e-9)
        np.testing.assert_allclose(pose.t, marker.t, atol=1e-9)
    target = geometry.Pose(scene.target_R, scene.target_t)
    goal = geometry.goal_corners(drawing.camera, drawing.goals, target,
                                 scene.end_effector_side)
    origin = drawing.camera.origin_in_left
    at_goal = drawing.camera.visual_pose_of_corners(goal - origin)
    of_target = drawing.camera.visual_pose_of_corners(
        scene.target_marker(0.0).corners() - origin)
    np.testing.assert_allclose(at_goal.position, of_target.position + scene.desired_offset_px,
                               atol=1e-6)


@pytest.mark.unit
def test_tracking_windows_hold_the_next_quad_and_frusta_reach_the_image_corners():
    quad = np.array([[100.0, 100.0], [140.0, 100.0], [140.0, 140.0], [100.0, 140.0]])
    moved = quad + [6.0, -2.0]
    box = geometry.tracking_windows({'target': quad}, {'target': moved})['target']
    ahead = moved + [6.0, -2.0]  # where the same motion puts it next
    assert box[0] < ahead[:, 0].min() and box[2] > ahead[:, 0].max()
    assert box[1] < ahead[:, 1].min() and box[3] > ahead[:, 1].max()
    camera = fv.Drawing(load_scene()).rig.left
    segments = geometry.frustum(camera, 0.3)
    far = segments[:4, 1]
    np.testing.assert_allclose(far[:, 2], 0.3)
    uv = camera.project(far, distort=False)
    np.testing.assert_allclose(uv, [[0, 0], [camera.width, 0], [camera.width, camera.height],
                                    [0, camera.height]], atol=1e-9)


@pytest.mark.unit
def test_visual_error_and_joint_series_by_name():
    scene = load_scene()
    drawing = fv.Drawing(scene, scene.desired_offset_px)
    R = np.eye(3)
    ee = ros.pose_msg(10, 'vcs_visual_space', [200.0, 50.0, 30.0], R)
    target = ros.pose_msg(10, 'vcs_visual_space', [80.0, 40.0, 120.0], R)
    error = drawing.visual_error(ee, target)
    expected = np.array([200.0 - 80.0, 50.0 - 40.0, 30.0 - 120.0]) - scene.desired_offset_px
    assert [error['position_px'][k] for k in ('u_l', 'v_l', 'u_rv')] == pytest.approx(expected)
    assert error['rotation_angle_deg'] == pytest.approx(0.0)
    names = list(reversed(fv.JOINT_NAMES))  # mapped by name, not by index
    state = JointState(name=names, position=[0.0] * 6, velocity=[float(i) for i in range(6)])
    reference = ros.joint_reference_msg(fv.JOINT_NAMES, 10, np.arange(6) * 0.1, np.zeros(6))
    series = drawing.joints(state, reference)
    assert series['velocity']['wrist_3_joint'] == 0.0
    assert series['velocity']['shoulder_pan_joint'] == 5.0
    assert series['reference']['elbow_joint'] == pytest.approx(0.2)


@pytest.mark.unit
def test_the_inbox_keeps_bytes_and_deserializes_only_what_is_read_once():
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import CameraInfo
    info, states = topics.camera_info('left'), topics.JOINT_STATES
    inbox = fv.Inbox({info: CameraInfo, states: JointState})
    calibrated = CameraInfo(width=640, height=480, k=[600.0, 0, 320, 0, 600, 240, 0, 0, 1])
    for _ in range(3):  # a camera publishes the same info with every image
        inbox.put(info, serialize_message(calibrated))
    seen = {}
    first = inbox.changed(info, seen)
    assert first.width == 640 and list(first.k) == list(calibrated.k)
    inbox.put(info, serialize_message(calibrated))
    assert inbox.changed(info, seen) is None  # the same bytes: not read again
    calibrated.width = 1280
    inbox.put(info, serialize_message(calibrated))
    assert inbox.changed(info, seen).width == 1280
    for v in range(500):  # 500 Hz joint states, drawn at 30 Hz: only the newest is read
        inbox.put(states, serialize_message(JointState(velocity=[float(v)] * 6)))
    newest = inbox.newest(states)
    assert newest.velocity[0] == 499.0 and inbox.newest(states) is newest  # decoded once
    assert inbox.new(states, seen) is newest and inbox.new(states, seen) is None
    assert inbox.feature() is None


@pytest.mark.unit
def test_overlays_without_measuring_keep_the_last_goal_and_follow_the_corners():
    view, _, corners = _view_of_the_scene()
    goal = view.features(corners)['left'].goal
    measured = dict(view.measured)
    moved = {r: (left + 5.0, right + 5.0) for r, (left, right) in corners.items()}
    overlay = view.features(moved, measure=False)['left']
    np.testing.assert_array_equal(overlay.goal, goal)  # the goal of the last measurement
    assert all(view.measured[r] is measured[r] for r in measured)
    raw = view.rig.left.distort_pixels(moved['target'][0])
    np.testing.assert_allclose(overlay.corners['target'], raw)  # the corners of this pair
    assert not np.allclose(view.features(moved)['left'].goal, goal)  # measured again: moved


@pytest.mark.ros
def test_no_client_no_subscription():
    """Without a viewer the pipeline has no extra subscriber: nothing of it is slowed."""
    context = rclpy.Context()
    rclpy.init(context=context)
    fox = foxglove.Context()
    node = fv.FoxgloveView(fv.Drawing(load_scene()), fv.Channels(fox), context=context)
    try:
        node.reconcile()
        assert node.subscriptions_made == {}
        assert node.count_publishers(topics.JOINT_STATES) == 0
        assert not any(name.startswith('/stereo') or name.startswith('/vcs')
                       for name, _ in node.get_topic_names_and_types()
                       if node.get_subscriptions_info_by_topic(name))
    finally:
        node.stop()
        node.destroy_node()
        rclpy.try_shutdown(context=context)


@pytest.mark.process
@pytest.mark.slow
def test_a_viewer_receives_every_channel_during_the_demo_and_its_bag_has_the_images(tmp_path):
    port = _free_port()
    demo = subprocess.Popen([sys.executable, '-m', 'vcs_ibvs.demos.demo', '--foxglove',
                             str(port), '--seconds', '6', '--out', str(tmp_path / 'demo'),
                             '--record-images'],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)
    client = FoxgloveClient(f'ws://127.0.0.1:{port}').start()
    try:
        advertised = wait_for(client, lambda c: set(fv.CHANNELS) <= set(c.channels), 120.0)
        assert advertised, f'advertised: {sorted(client.channels)}'
        with open(config_path(fc.LAYOUT), encoding='utf-8') as f:
            assert fc.layout_topics(f.read()) <= set(client.channels)
        everything = wait_for(client, lambda c: set(fv.CHANNELS) <= set(c.counts()), 240.0)
        assert everything, (f'nothing on {sorted(set(fv.CHANNELS) - set(client.counts()))}; '
                            f'received {client.counts()}')
        assert client.channels[fv.image_channel('left')]['schemaName'] == \
            'foxglove.CompressedImage'
        assert client.channels[fv.annotations_channel('left')]['schemaName'] == \
            'foxglove.ImageAnnotations'
        assert client.channels[fv.SCENE]['schemaName'] == 'foxglove.SceneUpdate'
        assert b'\xff\xd8\xff' in client.last[fv.image_channel('right')]  # a JPEG inside
        joints = client.json_message(fv.JOINTS)
        assert set(joints['velocity']) == set(fv.JOINT_NAMES)
        # its first status may say 'waiting' (no visual pose yet), and may be all there is
        # when the last of the other channels arrives: its state is waited for
        assert wait_for(client, lambda c: c.json_message(fv.CONTROLLER)['state'] in
                        ('servoing', 'converged', 'holding'), 120.0), \
            client.json_message(fv.CONTROLLER)
        stages = {figure for _, figure in fc.STAGES}
        assert wait_for(client, lambda c: stages <= set(c.json_message(fv.LATENCY)), 120.0), \
            client.json_message(fv.LATENCY)
        assert client.json_message(fv.LATENCY)['pose_latency_ms']['median'] > 0
    finally:
        client.close()
        out, _ = demo.communicate(timeout=300)
    assert demo.returncode == 0, out[-3000:]
    assert 'feature_paths.png' in out, out[-2000:]
    with BagReader(str(tmp_path / 'demo' / 'bag')) as reader:  # --record-images: a replay
        recorded = reader.topics()                             # has the images to show
    assert {topics.image('left'), topics.image('right'), topics.camera_info('left')} <= \
        set(recorded)


@pytest.mark.slow
def test_overlay_corners_are_drawn_where_the_raw_image_has_them():
    # the features are undistorted pixels: drawn on the raw image they must be distorted back
    view, truth, undistorted = _view_of_the_scene()
    overlays = view.features(undistorted)
    for k, side in enumerate(topics.SIDES):
        for role, marker in truth.items():
            raw = view.rig.project(marker.corners(), distort=True)[k]
            np.testing.assert_allclose(overlays[side].corners[role], raw, atol=1e-3)
        assert overlays[side].goal is not None and overlays[side].goal.shape == (4, 2)
    picture = snapshot(view.scene)
    assert picture.shape == (480, 1280, 3)
    green = np.array(bgr('goal'))
    assert np.any(np.all(picture == green, axis=-1)), 'the goal is drawn'


@pytest.mark.process
def test_a_replayed_bag_is_served_with_its_own_compressed_images(tmp_path):
    port = _free_port()
    bag = os.path.join(ROOT, 'bags', 'static')
    viewer = subprocess.Popen([sys.executable, '-m', 'vcs_ibvs.nodes.foxglove_view', '--port',
                               str(port), '--transport', 'compressed', '--scene',
                               os.path.join(ROOT, 'config', 'sim_scene.yaml')], cwd=ROOT)
    client = FoxgloveClient(f'ws://127.0.0.1:{port}').start()
    player = None
    try:
        assert wait_for(client, lambda c: set(fv.CHANNELS) <= set(c.channels), 60.0)
        # the viewer subscribes once a client wants the images: bag_play waits for it
        player = subprocess.Popen([sys.executable, '-m', 'vcs_ibvs.nodes.bag_play', bag,
                                   '--loop', '--wait-timeout', '60'], cwd=ROOT)
        wanted = {fv.image_channel('left'), fv.image_channel('right'), fv.TF, fv.SCENE}
        assert wait_for(client, lambda c: wanted <= set(c.counts()), 120.0), client.counts()
        payload = client.last[fv.image_channel('left')]
        assert b'\xff\xd8\xff' in payload  # the bag's JPEG, passed on unchanged
    finally:
        client.close()
        for proc in (player, viewer):
            if proc is not None:
                stop(proc)
    assert viewer.returncode == 0


def test_the_robot_meshes_are_served_and_nothing_outside_their_package():
    scene = load_scene()
    drawing = fv.Drawing(scene)
    port = _free_port()
    mesh = drawing.meshes[0][1]
    escape = 'package://example-robot-data/../../../../etc/passwd'
    server = foxglove.start_server(port=port, context=foxglove.Context(),
                                   asset_handler=drawing.asset)
    client = FoxgloveClient(f'ws://127.0.0.1:{port}', assets=(mesh, escape)).start()
    try:
        assert wait_for(client, lambda c: all(v is not None for v in c.assets.values()), 20.0)
    finally:
        client.close()
        server.stop()
    ok, data = client.assets[mesh]
    root = geometry.package_root(fv.ur5_urdf())
    with open(os.path.join(root, mesh[len('package://'):]), 'rb') as f:
        assert ok and data == f.read()
    assert client.assets[escape][0] is False
    assert {link for link, *_ in drawing.meshes} == set(geometry.LINKS) - {'tool0'}


@pytest.mark.process
def test_the_viewer_runs_niced_or_at_idle_priority_and_refuses_a_bad_nice():
    assert fv.build_parser().parse_args([]).nice == 'idle'
    assert fv.build_parser().parse_args(['--nice', 'idle']).nice == 'idle'
    assert fv.build_parser().parse_args(['--nice', '7']).nice == 7
    code = ('import os; from vcs_ibvs.nodes.processes import lower_priority;'
            'lower_priority("idle"); import threading; out = [];'
            't = threading.Thread(target=lambda: out.append(os.sched_getscheduler(0))); t.start();'
            't.join(); print(os.sched_getscheduler(0) == os.SCHED_IDLE, out[0] == os.SCHED_IDLE)')
    done = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                          timeout=60, cwd=ROOT)
    assert done.stdout.split() == ['True', 'True'], done.stderr  # its threads inherit it
    bad = subprocess.run([sys.executable, '-m', 'vcs_ibvs.nodes.foxglove_view', '--nice', '20'],
                         capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert bad.returncode == 2
    assert "argument --nice: must be 'idle' or an integer 0-19, got '20'" in bad.stderr


@pytest.mark.process
def test_the_client_process_counts_what_it_received_and_writes_it_when_stopped(tmp_path):
    # viewer_cost's stand-in for Foxglove's app, in a process of its own
    subscribed = threading.Event()

    class Listener(foxglove.websocket.ServerListener):
        def on_subscribe(self, client, channel):
            subscribed.set()

    context = foxglove.Context()
    server = foxglove.start_server(port=_free_port(), server_listener=Listener(),
                                   context=context)
    channel = foxglove.Channel('/probe', message_encoding='json', context=context)
    counts = tmp_path / 'counts.json'
    proc = viewer_client.start(f'ws://127.0.0.1:{server.port}', str(counts), 10)
    try:
        assert subscribed.wait(60.0), 'the client did not subscribe'
        for k in range(20):
            channel.log({'k': k})
            time.sleep(0.05)
    finally:
        stop(proc, timeout=15.0)
        server.stop()
    assert proc.returncode == 0
    with open(counts, encoding='utf-8') as f:
        received = json.load(f)
    assert set(received) == {'/probe'} and 1 <= received['/probe'] <= 20, received
