"""Node parameters out of their bounds are refused at start, with one line naming them."""

import math
import os
import subprocess
import sys

import pytest
from rclpy.node import Node
from rclpy.parameter import Parameter
from vcs_ibvs import topics
from vcs_ibvs.nodes import common
from vcs_ibvs.nodes.parameters import declare, ParameterError
from vcs_ibvs.nodes.sim_arm import SimArmNode
from vcs_ibvs.nodes.stereo_camera_sim import StereoCameraSimNode
from vcs_ibvs.nodes.stereo_tracker import StereoTrackerNode
from vcs_ibvs.nodes.ur_driver import URDriverNode
from vcs_ibvs.nodes.virtual_composite import VirtualCompositeNode
from vcs_ibvs.nodes.visual_servo_controller import VisualServoControllerNode
from waiting import wait_until

pytestmark = pytest.mark.ros


@pytest.fixture
def bare(context):
    """Return a new plain node of the test context with these overrides."""
    made = []

    def make(**overrides):
        made.append(Node(f'bare{len(made)}', context=context, start_parameter_services=False,
                         parameter_overrides=[Parameter(k, value=v)
                                              for k, v in overrides.items()]))
        return made[-1]
    yield make
    for n in made:
        n.destroy_node()


def construct(cls, context, **overrides):
    node = cls(context=context, start_parameter_services=False, parameter_overrides=[
        Parameter(k, value=v) for k, v in overrides.items()])
    node.destroy_node()


BAD = [  # (node, parameter, refused value, other overrides)
    (StereoTrackerNode, 'image_transport', 'jpeg', {}),
    (StereoTrackerNode, 'image_qos_depth', -3, {}),
    (StereoTrackerNode, 'image_qos_depth', 0, {}),
    (StereoTrackerNode, 'queue_size', 0, {}),
    (StereoTrackerNode, 'sync_slop', -0.01, {}),
    (StereoTrackerNode, 'diagnostics_period', 0.0, {}),
    (StereoTrackerNode, 'diagnostics_period', 0.001, {}),
    (StereoTrackerNode, 'role_ids', [1, 2, 3], {}),
    (StereoTrackerNode, 'role_ids', [1, 50], {}),       # DICT_4X4_50 has ids 0-49
    (StereoTrackerNode, 'role_ids', [1, 1], {}),
    (StereoTrackerNode, 'role_names', ['end_effector', 'end_effector'], {}),
    (StereoTrackerNode, 'role_names', ['end effector', 'target'], {}),
    (StereoTrackerNode, 'dictionary', 'DICT_4X4_51', {}),
    (StereoTrackerNode, 'stereo_namespace', 'my stereo', {}),
    (StereoTrackerNode, 'refine_edges', 1, {}),
    (StereoTrackerNode, 'camera_response', 'gamma:x', {}),
    (StereoTrackerNode, 'camera_response', 'rig:/nonexistent.yaml', {}),
    (StereoTrackerNode, 'publish_debug_image', 'yes', {}),
    (VirtualCompositeNode, 'diagnostics_period', 0.0, {}),
    (VirtualCompositeNode, 'angular_jacobian', 'fast', {}),
    (VirtualCompositeNode, 'origin', '0.1,0.2', {}),
    (VirtualCompositeNode, 'origin', 'centre', {}),
    (VirtualCompositeNode, 'virtual_rotation_deg', 400.0, {}),
    (VirtualCompositeNode, 'virtual_rotation_deg', math.inf, {}),
    (VirtualCompositeNode, 'rig_config', '/nonexistent/rig.yaml', {}),
    (VirtualCompositeNode, 'frame_id', '', {}),
    (VirtualCompositeNode, 'stereo_namespace', '/stereo/', {}),
    (VisualServoControllerNode, 'scene_config', '/nonexistent/scene.yaml', {}),
    (VisualServoControllerNode, 'control_rate', 0.0, {}),
    (VisualServoControllerNode, 'control_rate', 1e5, {}),
    (VisualServoControllerNode, 'desired_offset_px', [118.0, 20.0], {}),
    (VisualServoControllerNode, 'desired_offset_px', [118.0, 20.0, math.nan], {}),
    (VisualServoControllerNode, 'stale_timeout', 0.0, {}),
    (VisualServoControllerNode, 'future_tolerance', -0.01, {}),
    (VisualServoControllerNode, 'future_tolerance', 0.2, {}),  # above stale_timeout
    (VisualServoControllerNode, 'max_joint_velocity', 1000.0, {}),
    (VisualServoControllerNode, 'max_joint_velocity', 0.0, {}),
    (VisualServoControllerNode, 'max_joint_acceleration', -4.0, {}),
    (VisualServoControllerNode, 'condition_slowdown', 0.5, {}),
    (VisualServoControllerNode, 'condition_stop', 50.0, {}),   # below condition_slowdown
    (VisualServoControllerNode, 'K_p', 0.0, {}),
    (VisualServoControllerNode, 'K_p', math.inf, {}),
    (VisualServoControllerNode, 'K_p', 'two', {}),
    (VisualServoControllerNode, 'K_1', -1.0, {}),
    (VisualServoControllerNode, 'K_2', -1.0, {}),
    (VisualServoControllerNode, 'kappa', -1.0, {}),
    (VisualServoControllerNode, 'sign_epsilon', -0.5, {}),
    (VisualServoControllerNode, 'sign_epsilon_rotation', -0.01, {}),
    (VisualServoControllerNode, 'K_p_adaptive', [2.0, 6.0, 20.0], {}),   # l0 < linf
    (VisualServoControllerNode, 'K_p_adaptive', [6.0, 2.0, 0.0], {}),
    (VisualServoControllerNode, 'K_p_adaptive', [6.0, 2.0], {}),
    (VisualServoControllerNode, 'windup_bound', 0.0, {}),
    (VisualServoControllerNode, 'predict_latency', 'true', {}),
    (StereoCameraSimNode, 'scene_config', '/nonexistent/scene.yaml', {}),
    (StereoCameraSimNode, 'rate', 0.0, {}),
    (StereoCameraSimNode, 'supersample', 0, {}),
    (StereoCameraSimNode, 'supersample', 2.5, {}),
    (StereoCameraSimNode, 'target_motion', 'spiral', {}),
    (StereoCameraSimNode, 'target_motion', 'bag:', {}),
    (StereoCameraSimNode, 'stereo_namespace', 'a b', {}),
    (StereoCameraSimNode, 'image_transport', 'theora', {}),
    (StereoCameraSimNode, 'jpeg_quality', 101, {'image_transport': 'compressed'}),
    (StereoCameraSimNode, 'noise_sigma', -1.0, {}),
    (StereoCameraSimNode, 'blur_sigma', -1.0, {}),
    (StereoCameraSimNode, 'joint_state_timeout', 0.0, {}),
    (StereoCameraSimNode, 'seed', -1, {}),
    (SimArmNode, 'sim_rate', 0.0, {}),
    (SimArmNode, 'publish_rate', 0.0, {}),
    (SimArmNode, 'publish_rate', 2000.0, {}),          # faster than the simulation
    (SimArmNode, 'payload_mass', -5.0, {}),
    (SimArmNode, 'payload_com', [0.0, 0.0], {}),
    (SimArmNode, 'friction_compensation', [0.9, 1.5], {}),
    (SimArmNode, 'initial_positions', [0.0, -1.4, 1.6, -1.7, -1.5], {}),
    (SimArmNode, 'initial_positions', [0.0, -1.4, 4.0, -1.7, -1.5, 0.0], {}),  # elbow > pi
    (SimArmNode, 'command_timeout', 0.0, {}),
    (SimArmNode, 'stop_deceleration', -1.0, {}),
    (SimArmNode, 'joint_loop_mode', 'position', {}),
    (SimArmNode, 'joint_loop_rate', 5000.0, {}),           # faster than the simulation
    (SimArmNode, 'max_joint_torque', [150.0, 150.0, 150.0, 28.0, 28.0, 29.0], {}),
    (SimArmNode, 'max_joint_torque', [150.0] * 5, {}),
    (SimArmNode, 'K_d', [30.0, 60.0, 30.0, 8.0, 8.0], {}),
    (SimArmNode, 'K_d', [30.0, 60.0, 30.0, 8.0, 8.0, 0.0], {}),
    (SimArmNode, 'gamma', -0.1, {}),
    (SimArmNode, 'theta_bound', [1.0], {}),
    (SimArmNode, 'theta_bound', [1.0, -2.0], {}),
    (SimArmNode, 'model_parameter_scale', -1.0, {}),
    (SimArmNode, 'reference_timeout', 0.0, {}),
    (SimArmNode, 'reference_extrapolation', 0.2, {}),      # beyond reference_timeout
    (SimArmNode, 'speed_envelope', 0.5, {}),               # below max_joint_velocity
    (SimArmNode, 'divergence_bound', 0.0, {}),
    (SimArmNode, 'divergence_time', -1.0, {}),
    (URDriverNode, 'robot_ip', 'not-an-ip', {}),
    (URDriverNode, 'robot_ip', '', {}),
    (URDriverNode, 'rtde_frequency', 1000.0, {'robot_ip': '127.0.0.58'}),
    (URDriverNode, 'command_timeout', 0.0, {'robot_ip': '127.0.0.58'}),
    (URDriverNode, 'watchdog_frequency', 0.5, {'robot_ip': '127.0.0.58'}),
    (URDriverNode, 'stop_deceleration', 100.0, {'robot_ip': '127.0.0.58'}),
    (URDriverNode, 'publish_rate', -1.0, {'robot_ip': '127.0.0.58'}),
    (URDriverNode, 'status_rate', 0.0, {'robot_ip': '127.0.0.58'}),
    (URDriverNode, 'joint_limit_margin', 1.0, {'robot_ip': '127.0.0.58'}),
    (URDriverNode, 'resume_after_reconnect', 'yes', {'robot_ip': '127.0.0.58'}),
    (URDriverNode, 'joint_loop_mode', 'effort', {'robot_ip': '127.0.0.58'}),
    (URDriverNode, 'K_d', [1.0] * 5, {'robot_ip': '127.0.0.58'}),
    (URDriverNode, 'max_joint_velocity', 4.0, {'robot_ip': '127.0.0.58'}),
]


@pytest.mark.parametrize('cls, name, value, others', BAD,
                         ids=[f'{c.__name__}-{n}={v!r}' for c, n, v, _ in BAD])
def test_a_bad_parameter_is_refused_with_one_line_naming_it(context, cls, name, value, others):
    with pytest.raises(ParameterError) as info:
        construct(cls, context, **{name: value}, **others)
    text = str(info.value)
    assert '\n' not in text
    assert info.value.name == name and text.startswith(f'{name}:=')
    assert 'must be' in text  # says what is allowed


def test_integers_are_taken_for_doubles(context):
    node = VisualServoControllerNode(context=context, start_parameter_services=False,
                                     parameter_overrides=[
                                         Parameter('K_p', value=2),
                                         Parameter('control_rate', value=250),
                                         Parameter('desired_offset_px', value=[118, 20, -100]),
                                         Parameter('max_joint_velocity', value=3.15)])
    try:
        value = node.get_parameter('K_p').value
        assert value == 2.0 and isinstance(value, float)
        assert node.get_parameter('control_rate').value == 250.0
        assert list(node.servo.settings.offset_px) == [118.0, 20.0, -100.0]
        assert node.get_parameter('max_joint_velocity').value == 3.15  # the UR5's limit: in
        descriptor = node.describe_parameter('K_p')
        assert descriptor.type == Parameter.Type.DOUBLE.value and descriptor.read_only
    finally:
        node.destroy_node()
    arm = SimArmNode(context=context, start_parameter_services=False, parameter_overrides=[
        Parameter('K_d', value=[30, 60, 30, 8, 8, 1])])
    try:
        assert list(arm.get_parameter('K_d').value) == [30.0, 60.0, 30.0, 8.0, 8.0, 1.0]
        assert list(arm.joint_loop.settings.K_d) == [30.0, 60.0, 30.0, 8.0, 8.0, 1.0]
    finally:
        arm.destroy_node()


def test_the_supervisor_parameters_reach_the_law(context):
    node = VisualServoControllerNode(context=context, start_parameter_services=False,
                                     parameter_overrides=[
                                         Parameter('control_rate', value=50.0),
                                         Parameter('sign_epsilon', value=0.4),
                                         Parameter('sign_epsilon_rotation', value=0.02),
                                         Parameter('K_p_adaptive', value=[6.0, 2.0, 20.0]),
                                         Parameter('windup_bound', value=0.3)])
    try:
        s = node.servo.settings
        assert list(s.gains.sign_epsilon) == [0.4] * 3 + [0.02] * 3
        assert s.gains.K_p_adaptive == (6.0, 2.0, 20.0)
        assert s.windup_bound == 0.3 and s.period_s == pytest.approx(0.02)
    finally:
        node.destroy_node()
    node = VisualServoControllerNode(context=context, start_parameter_services=False)
    try:
        assert node.servo.settings.gains.K_p_adaptive is None   # [0, 0, 0]: off
    finally:
        node.destroy_node()
    arm = SimArmNode(context=context, start_parameter_services=False, parameter_overrides=[
        Parameter('theta_bound', value=[0.5, 1.0])])
    try:
        assert arm.joint_loop.settings.theta_bound == (0.5, 1.0)
    finally:
        arm.destroy_node()


def test_the_descriptor_carries_the_range_for_ros2_param_describe(context):
    node = VisualServoControllerNode(context=context, start_parameter_services=False)
    try:
        rate = node.describe_parameter('control_rate')
        assert rate.read_only and not rate.dynamic_typing
        assert (rate.floating_point_range[0].from_value,
                rate.floating_point_range[0].to_value) == (1.0, 1000.0)
        assert rate.additional_constraints == 'a number in [1, 1000]'
        velocity = node.describe_parameter('max_joint_velocity')
        assert velocity.floating_point_range[0].from_value == math.nextafter(0.0, 1.0)
        assert velocity.floating_point_range[0].to_value == 3.15
    finally:
        node.destroy_node()
    arm = SimArmNode(context=context, start_parameter_services=False)
    try:
        mode = arm.describe_parameter('joint_loop_mode')
        assert mode.additional_constraints == "one of 'torque', 'velocity'"
    finally:
        arm.destroy_node()
    tracker = StereoTrackerNode(context=context, start_parameter_services=False)
    try:
        depth = tracker.describe_parameter('image_qos_depth')
        assert depth.integer_range[0].from_value == 1
    finally:
        tracker.destroy_node()


def test_declare_bounds_choices_lengths_and_checks(bare):
    node = bare(a=0.0, b=5, c=[1.0, -1.0], d='x', e=[1, 2], f=math.nan, g=7, h=[1.0, 9.0])
    with pytest.raises(ParameterError, match=r'^a:=0.0 refused: must be a number > 0$'):
        declare(node, 'a', 1.0, 'a', above=0.0)
    with pytest.raises(ParameterError, match=r'^b:=5 refused: must be an integer in \[0, 4\]$'):
        declare(node, 'b', 1, 'b', low=0, high=4)
    with pytest.raises(ParameterError, match=r'^c:=\[1.0, -1.0\] refused: must be 2 numbers, '
                       r'each >= 0$'):
        declare(node, 'c', [1.0, 2.0], 'c', low=0.0, length=2)
    with pytest.raises(ParameterError, match=r"^d:='x' refused: must be one of 'y', 'z'$"):
        declare(node, 'd', 'y', 'd', choices=('y', 'z'))
    assert declare(node, 'e', [0.0, 0.0], 'e', length=2) == [1.0, 2.0]
    assert math.isnan(declare(node, 'f', 0.0, 'f', low=-1.0, high=1.0, allow_nan=True))

    def odd(value):
        if value % 2 == 0:
            raise ValueError('odd')
    assert declare(node, 'g', 1, 'g', check=odd) == 7
    with pytest.raises(ParameterError, match=r'^h:=\[1.0, 9.0\] refused: must be 2 numbers in '
                       r'\[0, 2\], \[0, 5\]$'):
        declare(node, 'h', [1.0, 1.0], 'h', low=0.0, high=[2.0, 5.0], length=2)
    with pytest.raises(ParameterError, match='must be a finite number'):
        declare(bare(i=True), 'i', 1.0, 'i')  # a bool is no number


def test_opencv_threads_minus_one_is_opencvs_own_pool_and_zero_is_sequential(bare):
    # cv2.setNumThreads(0) runs sequentially (one thread), not OpenCV's default; -1 resets it
    import cv2
    from vcs_ibvs.nodes.parameters import declare_opencv_threads
    before = cv2.getNumThreads()
    try:
        cv2.setNumThreads(-1)
        pool = cv2.getNumThreads()
        assert declare_opencv_threads(bare(opencv_threads=-1)) == -1
        assert cv2.getNumThreads() == pool
        declare_opencv_threads(bare(opencv_threads=0))
        assert cv2.getNumThreads() == 1
        with pytest.raises(ParameterError, match=r'opencv_threads:=-2 refused'):
            declare_opencv_threads(bare(opencv_threads=-2))
    finally:
        cv2.setNumThreads(before)


def test_rclpy_alone_skips_arrays_and_raises_no_value_error(bare):
    """Why declare checks itself: rclpy checks no array, and refuses with its own exception."""
    node = bare(x=[-1.0], y=0.0)
    from rcl_interfaces.msg import FloatingPointRange, ParameterDescriptor
    from rclpy.exceptions import ParameterException
    fp = [FloatingPointRange(from_value=0.1, to_value=1.0)]
    assert list(node.declare_parameter('x', [0.5], ParameterDescriptor(
        floating_point_range=fp)).value) == [-1.0]
    with pytest.raises(ParameterException) as info:
        node.declare_parameter('y', 0.5, ParameterDescriptor(floating_point_range=fp))
    assert not isinstance(info.value, ValueError)  # a traceback from the old run()


class _BadSetting(Node):
    def __init__(self):
        super().__init__('bad_setting')
        raise ValueError('scene file broken:\n  line 3: no robot')


def test_run_prints_a_bad_setting_as_one_line_and_exits_2(capsys):
    with pytest.raises(SystemExit) as info:
        common.run(_BadSetting, [])
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert err.count('\n') == 1 and err.endswith('scene file broken: line 3: no robot\n')
    assert 'Traceback' not in err


@pytest.mark.process
def test_a_console_script_refuses_a_bad_parameter_with_exit_code_2():
    script = os.path.join(os.path.dirname(sys.executable), 'visual_servo_controller')
    out = subprocess.run([script, '--ros-args', '-p', 'control_rate:=0.0'],
                         capture_output=True, text=True, timeout=60, env=os.environ)
    assert out.returncode == 2, out.stderr
    assert 'Traceback' not in out.stderr
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1, out.stderr
    assert lines[0] == ('visual_servo_controller: control_rate:=0.0 refused: must be a number '
                        'in [1, 1000]')


@pytest.mark.process
def test_sigint_while_messages_flood_in_stops_the_node_cleanly():
    """SIGINT must not raise inside rclpy's C++ while a message is being taken (a traceback)."""
    import signal
    import time
    import rclpy as _rclpy
    from sensor_msgs.msg import JointState
    ctx = _rclpy.Context()
    _rclpy.init(context=ctx)
    probe = Node('flood', context=ctx)
    pub = probe.create_publisher(JointState, topics.JOINT_STATES, 10)
    msg = JointState(name=['shoulder_pan_joint'], position=[0.0], velocity=[0.0])
    try:
        for _ in range(3):
            proc = subprocess.Popen([sys.executable, '-m',
                                     'vcs_ibvs.nodes.visual_servo_controller'],
                                    stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            wait_until(lambda: pub.get_subscription_count() >= 1, 30.0,
                       'the controller to subscribe to the joint states', interval=0.02)
            end = time.monotonic() + 0.5
            while time.monotonic() < end:  # a flood of (refused) joint states
                pub.publish(msg)
            proc.send_signal(signal.SIGINT)
            for _ in range(2000):
                pub.publish(msg)
            _, err = proc.communicate(timeout=30)
            assert proc.returncode == 0 and 'Traceback' not in err, err
            wait_until(lambda: pub.get_subscription_count() == 0, 30.0,
                       "the ended controller's subscription to go", interval=0.02)
    finally:
        probe.destroy_node()
        _rclpy.shutdown(context=ctx)
