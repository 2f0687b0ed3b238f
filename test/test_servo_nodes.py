"""The closed-loop nodes over real DDS topics: camera simulator, controller, the bringup."""

import os
import subprocess
import sys

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
import numpy as np
import pytest
import rclpy
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import CameraInfo, Image, JointState
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import SetBool
from trajectory_msgs.msg import JointTrajectory
from vcs_ibvs import topics
from vcs_ibvs.arm.scene import load_scene
from vcs_ibvs.arm.ur5 import JOINT_NAMES
from vcs_ibvs.core.composite import VirtualCompositeCamera
from vcs_ibvs.core.rotations import quaternion_from_matrix
from vcs_ibvs.demos import run_report
from vcs_ibvs.io import ros
from vcs_ibvs.io.bag import BagReader
from vcs_ibvs.nodes.sim_bringup import build, load_parameters, Lockstep
from vcs_ibvs.nodes.stereo_camera_sim import StereoCameraSimNode
from vcs_ibvs.nodes.visual_servo_controller import VisualServoControllerNode
from vcs_ibvs.resources import config_path

pytestmark = pytest.mark.ros

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SCENE = load_scene()
CAMERA = VirtualCompositeCamera.from_yaml(SCENE.rig_file)


class Probe(Node):
    """Publish inputs and keep every message of the topics it listens to."""

    def __init__(self, context):
        super().__init__('probe', context=context)
        self.got = {}

    def listen(self, msg_type, topic):
        self.got[topic] = []
        self.create_subscription(msg_type, topic, self.got[topic].append, 100)


@pytest.fixture
def context():
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    yield ctx
    rclpy.try_shutdown(context=ctx)


def true_error(msgs):
    """Return the true |dX_s| (px) from the last ground-truth poses of both markers."""
    poses = {}
    for role in ('end_effector', 'target'):
        t, R = ros.pose_from_msg(msgs[topics.ground_truth(role)][-1])
        side = SCENE.end_effector_side if role == 'end_effector' else SCENE.target_side
        h = side / 2
        corners = np.array([[-h, h, 0], [h, h, 0], [h, -h, 0], [-h, -h, 0]]) @ R.T + t
        poses[role] = CAMERA.visual_pose_of_corners(corners).position
    return np.linalg.norm(poses['end_effector'] - poses['target'] - SCENE.desired_offset_px)


@pytest.mark.slow
def test_end_to_end_over_dds_moves_the_arm_to_the_target(context):
    """All five nodes in one process on real topics, 3 s of simulated time."""
    nodes, _, progress = build(load_parameters(config_path('sim_bringup.yaml')), context)
    probe = Probe(context)
    for topic in (topics.ground_truth('end_effector'), topics.ground_truth('target')):
        probe.listen(PoseStamped, topic)
    probe.listen(JointTrajectory, topics.JOINT_REFERENCE)
    probe.listen(DiagnosticArray, topics.CONTROLLER_STATUS)
    loop = Lockstep(nodes + [progress, probe], context)
    try:
        loop.run_for(0.4)
        start = true_error(probe.got)
        loop.run_for(2.6)
        end = true_error(probe.got)
        commands = np.array([m.points[0].velocities for m in probe.got[topics.JOINT_REFERENCE]])
        states = [ros.diagnostic_values(m)['state'] for m in probe.got[topics.CONTROLLER_STATUS]]
    finally:
        for node in nodes + [progress, probe]:
            node.destroy_node()
    assert start > 100 and end < 0.2 * start
    assert 'servoing' in states
    assert np.all(np.isfinite(commands)) and np.abs(commands).max() <= 1.0 + 1e-9
    assert len(commands) > 250  # 100 Hz over 3 s, a few ticks lost to discovery


@pytest.mark.slow
def test_simulated_time_waits_for_the_tracker_however_slow_its_thread(context):
    """The tracker works in its own thread; in lockstep no simulated time passes meanwhile."""
    import time
    nodes, _, _ = build(load_parameters(config_path('sim_bringup.yaml')), context)
    tracker = next(n for n in nodes if n.get_name() == 'stereo_tracker')
    process = tracker.tracker.process

    def slow(*args):  # 40 ms of wall time per pair: 20 lockstep steps' worth of wall time
        time.sleep(0.04)
        return process(*args)
    tracker.tracker.process = slow
    loop = Lockstep(nodes, context)
    try:
        loop.run_for(1.0)
        latency = tracker.latency_s.values('features_latency_ms')
    finally:
        loop.close()
    assert len(tracker.latency_s) >= 20  # 30 Hz images, features for most pairs
    # image stamp to features in simulated time: the steps the messages take, not the wall
    assert float(latency['features_latency_ms_p99']) <= 10.0, latency


class ControllerRig:
    """The controller alone, fed by a probe with exact visual data of the scene."""

    def __init__(self, context, **params):
        params.setdefault('start_enabled', True)  # the node's default is to wait for ~/enable
        overrides = [Parameter(k, value=v) for k, v in params.items()]
        self.node = VisualServoControllerNode(context=context, parameter_overrides=overrides)
        self.probe = Probe(context)
        self.probe.listen(JointTrajectory, topics.JOINT_REFERENCE)
        self.probe.listen(DiagnosticArray, topics.CONTROLLER_STATUS)
        self.pubs = {name: self.probe.create_publisher(t, name, 10) for name, t in (
            (topics.visual_pose('end_effector'), PoseStamped),
            (topics.jacobian('end_effector'), Float64MultiArray),
            (topics.visual_pose('target'), PoseStamped), (topics.JOINT_STATES, JointState))}
        self.loop = Lockstep([self.node, self.probe], context)
        self.robot = SCENE.robot()
        self.q = SCENE.initial_positions.copy()

    def now_ns(self):
        return self.loop.t_ns

    def joints(self, names=JOINT_NAMES, q=None):
        q = self.q if q is None else q
        order = [JOINT_NAMES.index(n) if n in JOINT_NAMES else 0 for n in names]
        msg = JointState(name=list(names), position=[float(q[i]) for i in order],
                         velocity=[0.0] * len(names))
        msg.header.stamp = ros.from_ns(self.now_ns())
        self.pubs[topics.JOINT_STATES].publish(msg)

    def visual(self, end_effector=True, target=True, position=None, jacobian=None):
        origin, stamp = CAMERA.origin_in_left, self.now_ns()
        if end_effector:
            marker = SCENE.end_effector_marker(self.robot, self.q)
            pose = CAMERA.visual_pose_of_corners(marker.corners() - origin)
            J = CAMERA.jacobian(pose) if jacobian is None else jacobian
            p = pose.position if position is None else position
            self.pubs[topics.visual_pose('end_effector')].publish(
                _pose_msg(stamp, p, pose.rotation))
            self.pubs[topics.jacobian('end_effector')].publish(
                J if isinstance(J, Float64MultiArray) else ros.matrix_msg(J))
        if target:
            tpose = CAMERA.visual_pose_of_corners(SCENE.target_marker(0.0).corners() - origin)
            self.pubs[topics.visual_pose('target')].publish(
                ros.pose_msg(stamp, 'v', tpose.position, tpose.rotation))

    def run(self, seconds, feed=True, **visual):
        """Step ``seconds``, sending joint states every tick and visual data at 30 Hz."""
        steps = int(round(seconds / 0.002))
        for k in range(steps):
            self.joints()
            if feed and k % 17 == 0:
                self.visual(**visual)
            self.loop.step()

    def last_status(self):
        return ros.diagnostic_values(self.probe.got[topics.CONTROLLER_STATUS][-1])

    def all_commands(self):
        """Return the dq_r of every joint reference received (rows)."""
        return np.array([m.points[0].velocities for m in self.probe.got[topics.JOINT_REFERENCE]])

    def close(self):
        for node in (self.node, self.probe):
            node.destroy_node()


@pytest.fixture
def controller(context):
    """Make ControllerRigs (mode, parameters) in the test's context; close them at teardown."""
    rigs = []

    def make(**params):
        rigs.append(ControllerRig(context, **params))
        return rigs[-1]
    yield make
    for rig in rigs:
        rig.close()


def _pose_msg(stamp, position, rotation):
    """Return a PoseStamped that may carry NaN (ros.pose_msg refuses non-finite values)."""
    msg = PoseStamped()
    msg.header.stamp = ros.from_ns(stamp)
    msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = (float(v) for v in position)
    q = quaternion_from_matrix(rotation)
    o = msg.pose.orientation
    o.x, o.y, o.z, o.w = (float(v) for v in q)
    return msg


def test_controller_servoes_then_holds_when_the_camera_is_unplugged(controller):
    rig = controller()
    rig.run(0.5)
    status = rig.last_status()
    assert status['state'] == 'servoing'
    assert 0 <= float(status['visual_age_ms_median']) < 40  # 30 Hz poses, 100 Hz ticks
    last = rig.probe.got[topics.JOINT_REFERENCE][-1]
    assert list(last.joint_names) == list(JOINT_NAMES) and len(last.points) == 1
    assert len(last.points[0].accelerations) == 6
    moving = rig.all_commands()[-1]
    rig.run(0.5, feed=False)  # features stop arriving
    status = rig.last_status()
    cmds = rig.all_commands()
    assert status['state'] == 'hold' and 'visual pose is stale' in status['reason']
    assert np.all(np.isfinite(cmds))
    assert np.abs(moving).max() > 0.01 and np.all(cmds[-1] == 0)
    assert np.abs(cmds).max() <= 1.0 + 1e-9


def test_target_leaving_the_view_holds(controller):
    rig = controller()
    rig.run(0.3)
    rig.run(0.3, target=False)
    status = rig.last_status()
    assert status['state'] == 'hold' and 'target visual pose is stale' in status['reason']


def test_nan_pose_and_bad_joint_states_are_refused(controller):
    rig = controller()
    rig.run(0.2)
    rig.run(0.2, position=[np.nan, 1.0, 2.0])
    status = rig.last_status()
    assert int(status['refused/visual_pose']) > 0 and 'non-finite' in status['last_refusal']
    for _ in range(60):  # joint_states without wrist_3
        rig.joints(names=JOINT_NAMES[:5])
        rig.loop.step()
    status = rig.last_status()
    cmds = rig.all_commands()
    assert int(status['refused/joint_states']) > 0 and 'wrist_3_joint' in status['last_refusal']
    assert status['state'] == 'hold' and 'stale' in status['reason']
    assert np.all(np.isfinite(cmds)) and np.abs(cmds).max() <= 1.0 + 1e-9


def test_reordered_joint_states_are_mapped_by_name(controller):
    rig = controller(start_enabled=False)
    names = list(reversed(JOINT_NAMES)) + ['gripper_joint']
    rig.joints(names=names)
    rig.loop.step()
    rig.loop.step()
    q, _ = rig.node.joints
    assert np.allclose(q, rig.q)


def test_near_singular_jacobian_holds(controller):
    rig = controller()
    J = CAMERA.jacobian(CAMERA.visual_pose_of_corners(
        SCENE.end_effector_marker(rig.robot, rig.q).corners() - CAMERA.origin_in_left))
    J[5] = J[4] * (1 + 1e-9)
    rig.run(0.3, jacobian=J)
    status = rig.last_status()
    assert status['state'] == 'hold' and 'near singular' in status['reason']


def test_enable_service_and_zero_on_shutdown(controller):
    rig = controller()
    client = rig.probe.create_client(SetBool, '/visual_servo_controller/enable')
    rig.run(0.3)
    future = client.call_async(SetBool.Request(data=False))
    for _ in range(200):
        rig.loop.step()
        if future.done():
            break
    assert future.result().success
    rig.run(0.5)
    assert rig.last_status()['state'] == 'disabled'
    assert np.all(rig.all_commands()[-1] == 0)
    rig.node.stop()
    rig.loop.run_for(0.02)
    assert np.all(rig.all_commands()[-1] == 0)


def test_camera_sim_renders_by_joint_state_and_publishes_ground_truth(context):
    node = StereoCameraSimNode(context=context, parameter_overrides=[
        Parameter('supersample', value=1)])
    probe = Probe(context)
    for side in ('left', 'right'):
        probe.listen(Image, f'/stereo/{side}/image_raw')
        probe.listen(CameraInfo, f'/stereo/{side}/camera_info')
    probe.listen(PoseStamped, topics.ground_truth('end_effector'))
    probe.listen(PoseStamped, topics.ground_truth('target'))
    pub = probe.create_publisher(JointState, topics.JOINT_STATES, 10)
    loop = Lockstep([node, probe], context)
    try:
        loop.run_for(0.2)  # no joint states yet: target only
        assert probe.got[topics.ground_truth('target')] and \
            not probe.got[topics.ground_truth('end_effector')]
        q = SCENE.initial_positions
        names = list(reversed(JOINT_NAMES))
        msg = JointState(name=names, position=[float(q[JOINT_NAMES.index(n)]) for n in names])
        for _ in range(100):
            pub.publish(msg)
            loop.step()
        truth = probe.got[topics.ground_truth('end_effector')][-1]
        image = probe.got[topics.image('left')][-1]
        info = probe.got[topics.camera_info('left')][-1]
        pub.publish(JointState(name=names[:3], position=[0.0] * 3))
        loop.run_for(0.05)
        refused = node.counts['joint_states_refused']
    finally:
        node.destroy_node()
        probe.destroy_node()
    t, R = ros.pose_from_msg(truth)
    marker = SCENE.end_effector_marker(SCENE.robot(), q)
    assert np.allclose(t, marker.t - CAMERA.origin_in_left) and np.allclose(R, marker.R)
    assert truth.header.stamp == image.header.stamp == info.header.stamp
    assert (image.width, image.height, image.encoding) == (640, 480, 'mono8')
    assert np.allclose(info.k, CAMERA.rig.left.K.ravel())
    rate = len(probe.got[topics.image('left')]) / 0.45
    assert 25 < rate < 35
    assert refused == 1


def test_bringup_file_matches_the_scene_and_refuses_unknown_nodes(tmp_path):
    params = load_parameters(config_path('sim_bringup.yaml'))
    q0 = [p.value for p in params['sim_arm'] if p.name == 'initial_positions'][0]
    assert np.allclose(q0, SCENE.initial_positions)
    ids = [p.value for p in params['stereo_tracker'] if p.name == 'role_ids'][0]
    assert list(ids) == [SCENE.end_effector_id, SCENE.target_id]
    bad = tmp_path / 'bad.yaml'
    bad.write_text('sim_arms:\n  ros__parameters: {sim_rate: 1000.0}\n')
    with pytest.raises(ValueError, match='unknown node'):
        load_parameters(str(bad))


@pytest.mark.process
def test_vcs_ibvs_sim_command_line_records_a_bag(tmp_path):
    bag = tmp_path / 'run'
    out = subprocess.run([sys.executable, '-m', 'vcs_ibvs.nodes.sim_bringup', '--seconds',
                          '1.5', '--record', str(bag)], capture_output=True, text=True,
                         timeout=120, env=os.environ)
    assert out.returncode == 0, out.stderr
    assert 'real-time factor' in out.stdout and 'recorded' in out.stdout
    with BagReader(str(bag)) as reader:
        counts = reader.topic_counts()
        last = None
        for _, msg_type, _, data in reader.messages(topics.JOINT_REFERENCE):
            last = reader.deserialize(msg_type, data)
    assert counts[topics.JOINT_REFERENCE] > 100
    assert counts[topics.visual_pose('end_effector')] > 20
    assert counts[topics.SIM_ARM_STATUS] >= 2
    assert list(last.points[0].velocities) == [0.0] * 6  # the zero reference at shutdown
    figures, text = run_report.report(str(bag), str(tmp_path / 'report'))
    assert figures['mode'] == 'velocity' and 'visual position error, end' in text
    assert figures['joint_loop_rate_hz'] > 400 and 'joint loop rate' in text
    assert figures['initial_position_px'] > 100
    assert figures['final_position_px'] < figures['initial_position_px']
    assert 0 < figures['package_latency_ms_median'] <= figures['package_latency_ms_p99'] < 5e3
    assert sorted(os.listdir(tmp_path / 'report')) == [
        'cartesian_errors.png', 'commands.png', 'errors_log.png', 'feature_paths.png',
        'summary.json', 'visual_errors.png']


def test_camera_sim_replays_a_bags_target_motion_about_the_scene_target(context):
    bag = os.path.join(ROOT, 'bags', 'moving_target')
    node = StereoCameraSimNode(context=context, parameter_overrides=[
        Parameter('supersample', value=1), Parameter('target_motion', value=f'bag:{bag}')])
    probe = Probe(context)
    probe.listen(PoseStamped, topics.ground_truth('target'))
    loop = Lockstep([node, probe], context)
    try:
        loop.run_for(1.0)
    finally:
        node.destroy_node()
        probe.destroy_node()
    poses = [ros.pose_from_msg(m) for m in probe.got[topics.ground_truth('target')]]
    origin = CAMERA.origin_in_left
    assert np.allclose(poses[0][0], SCENE.target_t - origin)  # the recording's first pose
    moved = max(np.linalg.norm(t - poses[0][0]) for t, _ in poses)
    assert 0.02 < moved < 0.3  # the hand-moved loop of the bag (+-0.15 m over 3 s)
    with pytest.raises(ValueError, match='target_motion'):
        StereoCameraSimNode(context=context, parameter_overrides=[
            Parameter('target_motion', value='spiral')])


def test_bad_jacobian_is_refused_under_its_own_key_and_named(controller):
    rig = controller()
    rig.run(0.2)
    assert int(rig.last_status()['refused/jacobian']) == 0
    J = CAMERA.jacobian(CAMERA.visual_pose_of_corners(
        SCENE.end_effector_marker(rig.robot, rig.q).corners() - CAMERA.origin_in_left))
    shifted = ros.matrix_msg(J)
    shifted.layout.data_offset = 3  # 36 values, but the layout says they start at 3
    rig.run(0.2, jacobian=shifted)
    status = rig.last_status()
    assert int(status['refused/jacobian']) > 0 and int(status['refused/visual_pose']) == 0
    assert ('36 values from data_offset 3' in status['last_refusal']
            and '33' in status['last_refusal']), status['last_refusal']
    assert status['state'] == 'hold' and 'stale' in status['reason']


@pytest.mark.parametrize('on_pose', [True, False])
def test_a_new_visual_pose_is_acted_on_at_once(controller, on_pose):
    rig = controller(control_rate=2.0, tick_on_visual_pose=on_pose)  # a tick every 0.5 s
    rig.run(0.45)  # visual poses every 34 ms from t = 0
    refs = [m for m in rig.probe.got[topics.JOINT_REFERENCE] if m.header.frame_id != 'hold']
    status = rig.last_status()
    if on_pose:  # one reference per pose, each the instant its pose (and Jacobian) came
        assert len(refs) >= 12 and status['state'] == 'servoing'
        assert float(status['visual_latency_ms_p99']) <= 4.0  # lockstep: within 2 steps
        stamps = [ros.to_ns(m.header.stamp) for m in refs]
        assert len(set(stamps)) == len(stamps)  # each image once
    else:  # the timer's first tick only (at t = 0, before any pose): nothing servoed yet
        assert len(refs) <= 1


@pytest.mark.slow
@pytest.mark.ros
def test_a_steady_clock_skew_is_reported_and_warned_of(controller):
    """Poses stamped 15 ms ahead (within the 20 ms tolerance): used, measured, warned once."""
    rig = controller()
    rig.run(1.0)   # no skew first: poses arrive after their stamp
    assert float(rig.last_status()['stamp_lead_ms_max']) <= 0.0 and not rig.node.skew_warned
    rig.now_ns = lambda: rig.loop.t_ns + 15_000_000
    rig.run(4.0)   # the 200 poses of the window all skewed
    status = rig.last_status()
    assert 11.0 < float(status['stamp_lead_ms_median']) <= 15.0
    assert float(status['stamp_lead_ms_max']) <= 15.0
    assert rig.node.skew_warned and status['state'] == 'servoing'
