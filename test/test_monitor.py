"""vcs_ibvs_monitor: the screen names what it heard; --echo prints a message's fields as YAML."""

from fnmatch import fnmatch
import os
import subprocess
import sys
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped
import numpy as np
import pytest
from sensor_msgs.msg import CameraInfo, Image
from vcs_ibvs import topics
from vcs_ibvs.io import ros
from vcs_ibvs.nodes.inprocess import Harness
from vcs_ibvs.nodes.monitor import Monitor, to_yaml
from vcs_ibvs.nodes.status import diagnostics
import yaml

pytestmark = pytest.mark.process

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
ROTATION = np.eye(3)


@pytest.fixture
def harness():
    h = Harness(lambda ctx, _: Monitor(context=ctx))
    yield h
    h.close()


class Publishers:
    """Statuses as the nodes send them, and a pose topic at the rate of ``tick`` calls."""

    def __init__(self, harness):
        self.h = harness
        self.pubs = {t: harness.publisher(DiagnosticArray, t) for t in (
            topics.TRACKER_STATUS, topics.CONTROLLER_STATUS, '/my_node/status')}
        self.pose = harness.publisher(PoseStamped, topics.visual_pose('target'))
        self.n = 0

    def tick(self):
        """Publish one round: counters grow by 30 per round of the stamps' 1 s."""
        probe, self.n = self.h.probe, self.n + 1
        stamp = int(1e9 * (1000 + self.n))
        msgs = {
            topics.TRACKER_STATUS: diagnostics(probe, 'stereo_tracker', 'ok', 'ok', {
                'pairs_processed': 30 * self.n, 'detection_rate/target': '0.950',
                'processing_ms_median': '3.10', 'sync_dropped': 7}),
            topics.CONTROLLER_STATUS: diagnostics(probe, 'visual_servo_controller', 'warn',
                                                  'joint_states are stale (200 ms)', {
                                                      'state': 'hold',
                                                      'reason': 'joint_states are stale',
                                                      'visual_age_ms_p99': '80.1'}),
            '/my_node/status': diagnostics(probe, 'my_node', 'error', 'it broke', {'x': 1})}
        for topic, msg in msgs.items():
            msg.header.stamp = ros.from_ns(stamp)
            self.pubs[topic].publish(msg)
        self.pose.publish(ros.pose_msg(stamp, 'vcs_visual_space', [1.5, 2.0, 3.0], ROTATION))


def test_the_screen_names_each_status_and_the_rates(harness):
    monitor = harness.nodes[0]
    pubs = Publishers(harness)

    def heard():
        monitor.discover()  # the screen loop does it every 0.5 s
        pubs.tick()
        return all(len(monitor.statuses.get(t, [])) >= 3 for t in pubs.pubs) and \
            monitor.rates.get(topics.visual_pose('target'), 0) >= 3
    assert harness.spin_until(heard, timeout=20.0)
    text = monitor.screen(width=100)
    lines = text.splitlines()
    tracker = next(i for i, line in enumerate(lines) if line.startswith('stereo_tracker'))
    assert lines[tracker].split()[1] == 'OK'
    figures = ' '.join(lines[tracker + 1:tracker + 3])
    assert 'pairs_processed' in figures and '(30.0/s)' in figures  # 30 per second of stamps
    assert 'detection_rate/target 0.950' in figures and 'processing_ms_median 3.10' in figures
    assert 'sync_dropped' not in figures  # not one of the tracker's main figures
    controller = next(line for line in lines if line.startswith('visual_servo_controller'))
    assert 'WARN' in controller and 'joint_states are stale (200 ms)' in controller
    assert 'visual_age_ms_p99 80.1' in text and 'state hold' in text
    mine = next(line for line in lines if line.startswith('my_node'))  # found in the graph
    assert 'ERROR' in mine and 'it broke' in mine and 'x 1' in text  # unknown: every figure
    silent = next(line for line in lines if line.startswith('not heard:'))
    assert topics.SIM_ARM_STATUS in silent and topics.UR_DRIVER_STATUS in silent
    assert topics.TRACKER_STATUS not in silent
    pose = next(line for line in lines if line.startswith(topics.visual_pose('target')))
    assert float(pose.split()[1]) > 0
    monitor.show_all = True
    assert 'sync_dropped 7' in monitor.screen(width=100)


def test_yaml_of_any_message_keeps_field_order_and_summarises_long_sequences():
    info = CameraInfo(width=640, height=480, d=[0.1, -0.2, 0.0, 0.0, 0.0])
    info.header.frame_id = 'left'
    data = yaml.safe_load(to_yaml(info))
    assert list(data) == list(CameraInfo.get_fields_and_field_types())
    assert data['header']['frame_id'] == 'left' and data['d'] == [0.1, -0.2, 0.0, 0.0, 0.0]
    assert data['k'] == [0.0] * 9 and data['roi']['do_rectify'] is False
    image = yaml.safe_load(to_yaml(Image(height=2, width=3, data=bytes(600))))
    assert image['data'] == '<600 values>'
    assert yaml.safe_load(to_yaml(Image(data=bytes(600)), longest=None))['data'] == [0] * 600
    status = DiagnosticArray(status=[DiagnosticStatus(level=DiagnosticStatus.WARN, name='n',
                                                      values=[KeyValue(key='a', value='1')])])
    assert yaml.safe_load(to_yaml(status))['status'] == [
        {'level': 1, 'name': 'n', 'message': '', 'hardware_id': '',
         'values': [{'key': 'a', 'value': '1'}]}]


def run_script(harness, args, publish):
    """Run the console script while this process publishes; return (code, stdout, stderr)."""
    code = ('import sys; sys.argv[0] = "vcs_ibvs_monitor"; '
            'from vcs_ibvs.nodes.monitor import main; sys.exit(main())')
    proc = subprocess.Popen([sys.executable, '-c', code, *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, cwd=ROOT,
                            env=dict(os.environ, PYTHONPATH=ROOT))
    try:
        deadline = time.monotonic() + 60.0
        while proc.poll() is None and time.monotonic() < deadline:
            publish()
            harness.spin_for(0.05)
    finally:
        if proc.poll() is None:
            proc.kill()
        out, err = proc.communicate(timeout=30)
    return proc.returncode, out, err


def test_once_prints_one_screen_of_what_is_published(harness):
    pubs = Publishers(harness)
    code, out, err = run_script(harness, ['--once', '--wait', '6'], pubs.tick)
    assert code == 0, err
    assert out.startswith('vcs_ibvs_monitor') and out.count('STATUS') == 1
    assert 'stereo_tracker' in out and 'visual_servo_controller' in out and 'my_node' in out
    assert topics.visual_pose('target') in out


def test_echo_prints_a_published_message_as_yaml(harness):
    pubs = Publishers(harness)
    code, out, err = run_script(harness, ['--echo', topics.visual_pose('target'), '--once'],
                                pubs.tick)
    assert code == 0, err
    doc = out.split('---')[0]
    msg = yaml.safe_load(doc)
    assert msg['header']['frame_id'] == 'vcs_visual_space'
    assert msg['pose']['position'] == {'x': 1.5, 'y': 2.0, 'z': 3.0}
    assert msg['pose']['orientation']['w'] == pytest.approx(1.0)


def test_echo_of_a_topic_not_in_the_graph_is_one_line_and_exit_1(harness):
    code, out, err = run_script(harness, ['--echo', '/nothing/here', '--wait', '0.5'],
                                lambda: None)
    assert code == 1 and out == ''
    assert err.count('\n') == 1 and err.startswith('vcs_ibvs_monitor: no topic /nothing/here')


CONDITIONAL = {'position_error_px', 'orientation_error_deg', 'S_q', 'reference_age_ms'}


def test_the_real_nodes_statuses_carry_the_figures_the_screen_shows():
    """A renamed status key would silently drop off the screen."""
    from rclpy.parameter import Parameter
    from vcs_ibvs.nodes.monitor import SHOWN
    from vcs_ibvs.nodes.sim_arm import SimArmNode
    from vcs_ibvs.nodes.stereo_camera_sim import StereoCameraSimNode
    from vcs_ibvs.nodes.stereo_tracker import StereoTrackerNode
    from vcs_ibvs.nodes.ur_driver import URDriverNode
    from vcs_ibvs.nodes.virtual_composite import VirtualCompositeNode
    from vcs_ibvs.nodes.visual_servo_controller import VisualServoControllerNode
    h = Harness(
        lambda ctx, _: Monitor(context=ctx),
        lambda ctx, _: StereoCameraSimNode(context=ctx, parameter_overrides=[
            Parameter('rate', value=2.0), Parameter('supersample', value=1)]),
        lambda ctx, _: StereoTrackerNode(context=ctx),
        lambda ctx, _: VirtualCompositeNode(context=ctx),
        lambda ctx, _: VisualServoControllerNode(context=ctx),
        lambda ctx, _: SimArmNode(context=ctx),
        lambda ctx, _: URDriverNode(context=ctx, parameter_overrides=[  # nothing listens there
            Parameter('robot_ip', value='127.0.0.58')]))
    monitor = h.nodes[0]
    try:
        def heard():
            return all(monitor.statuses[t] for t in monitor.statuses)
        assert h.spin_until(heard, timeout=30.0), [t for t, v in monitor.statuses.items()
                                                   if not v]
        text = monitor.screen(width=100)
    finally:
        h.close()
    for name, wanted in SHOWN.items():
        assert any(line.startswith(name) for line in text.splitlines()), (name, text)
    for history in monitor.statuses.values():
        status = history[-1][2].status[0]
        keys = [kv.key for kv in status.values]
        missing = [w for w in SHOWN[status.name] if w not in CONDITIONAL and
                   not any(fnmatch(k, w) for k in keys)]
        assert not missing, (status.name, missing, keys)


def test_echo_receives_a_latched_message_published_before_it_started(harness):
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from std_msgs.msg import String
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
    harness.publisher(String, '/latched/text', latched).publish(String(data='rig: verged'))
    code, out, err = run_script(harness, ['--echo', '/latched/text', '--once'], lambda: None)
    assert code == 0, err
    assert yaml.safe_load(out.split('---')[0]) == {'data': 'rig: verged'}
