"""
The ur_driver node in-process against the UR controller stand-in (a subprocess), real ur_rtde.

ur_rtde's constructors block in C++ holding the GIL, where pytest cannot interrupt them. The
driver calls them only after a Python probe with socket timeouts has found a streaming
controller (a dead loopback address is refused at once; ``test_ur_bridge`` checks both), and
every test is bounded by faulthandler's watchdog thread, which needs no GIL and ends the
process (``exit=True``). Stand-ins die with the test process (PR_SET_PDEATHSIG). Each serves
its own address in 127.0.0.40-49.
"""

import faulthandler
import os
import signal
import threading
import time

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
import numpy as np
import pytest
import rclpy
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory
from vcs_ibvs.arm.kinematic_error import KinematicError
from vcs_ibvs.arm.ur5 import BASE_IN_BASE_LINK, JOINT_NAMES, UR5Model
from vcs_ibvs.core.rotations import rotation_angle
from vcs_ibvs.io import ros
from vcs_ibvs.nodes.inprocess import Harness
from vcs_ibvs.nodes.ur_driver import URDriverNode
from vcs_ibvs.ur_driver import BridgeConfig, BridgeProcess
from waiting import wait_until

pytestmark = pytest.mark.process

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TEST_TIMEOUT = 60.0
VELOCITY = '/forward_velocity_controller/commands'
EFFORT = '/forward_effort_controller/commands'
Q0 = (0.3, -1.2, 1.4, -1.6, -1.4, 0.5)
# slower than the driver's default 10 Hz: a CI machine busy with other tests can starve the
# driver's thread for 0.1 s, and the (correct) watchdog stop would fail unrelated tests
WATCHDOG_HZ = 4.0


@pytest.fixture(autouse=True)
def hard_timeout():
    """End the whole process if a test outlives TEST_TIMEOUT, even inside C++ with the GIL."""
    faulthandler.dump_traceback_later(TEST_TIMEOUT, exit=True)
    yield
    faulthandler.cancel_dump_traceback_later()


class Driver:
    """The node on a Harness, with listeners on its topics and a recover client."""

    def __init__(self, host, **params):
        params = {'robot_ip': host, 'reconnect_min_delay': 0.2, 'reconnect_max_delay': 1.0,
                  'watchdog_frequency': WATCHDOG_HZ, 'commander': 'probe', **params}
        overrides = [Parameter(k, value=v) for k, v in params.items()]
        self.h = Harness(lambda ctx, _: URDriverNode(context=ctx, parameter_overrides=overrides))
        self.node = self.h.nodes[0]
        self.h.listen(JointState, '/joint_states')
        self.h.listen(DiagnosticArray, '/ur_driver/status')
        self.velocity = self.h.publisher(Float64MultiArray, VELOCITY)
        self.effort = self.h.publisher(Float64MultiArray, EFFORT)
        self.recover_client = self.h.probe.create_client(Trigger, '/ur_driver/recover')
        assert self.h.wait_for_subscribers(self.velocity)
        assert self.h.wait_for_subscribers(self.effort)

    @property
    def joint_states(self):
        return self.h.received['/joint_states']

    def status(self):
        """Return the values of the latest status message (strings)."""
        msgs = self.h.received['/ur_driver/status']
        if not msgs:
            return {}
        return ros.diagnostic_values(msgs[-1])

    def wait_state(self, state, timeout=5.0):
        ok = self.h.spin_until(lambda: self.node.bridge.state == state, timeout)
        self.h.spin_for(0.05)  # let the status message of the change arrive
        return ok

    def send(self, values, seconds, topic=None, every=0.01):
        """Publish ``values`` every ``every`` s for ``seconds`` while spinning."""
        pub = topic or self.velocity
        end, count = time.monotonic() + seconds, 0
        while time.monotonic() < end:
            pub.publish(Float64MultiArray(data=list(values)))
            count += 1
            self.h.spin_for(every)
        return count

    def send_until(self, values, predicate, what, timeout=10.0):
        """Publish ``values`` in 0.05 s bursts until ``predicate()``; fail past ``timeout``."""
        wait_until(lambda: self.send(values, 0.05) and predicate(), timeout, what, interval=0.0)

    def recover(self, timeout=10.0):
        assert self.recover_client.wait_for_service(timeout_sec=5.0)
        future = self.recover_client.call_async(Trigger.Request())
        assert self.h.spin_until(future.done, timeout)
        return future.result()

    def counts(self):
        return self.node.bridge.status()

    def close(self):
        if self.h is not None:
            self.h.close()
            self.h = None


@pytest.fixture
def driver():
    """Start driver nodes on demand; close them at teardown."""
    made = []

    def start(host, **params):
        made.append(Driver(host, **params))
        return made[-1]
    yield start
    for d in made:
        d.close()


def test_streams_joint_states_at_500_hz_sets_the_watchdog_and_reports(standin, driver):
    s = standin('127.0.0.40', '--q0', ','.join(map(str, Q0)))
    d = driver(s.host, tf_prefix='ur_')
    assert d.wait_state('running')
    d.h.spin_for(0.3)
    n0, t0 = len(d.joint_states), time.monotonic()
    d.h.spin_for(1.0)
    rate = (len(d.joint_states) - n0) / (time.monotonic() - t0)
    last = d.joint_states[-1]
    assert list(last.name) == ['ur_' + n for n in JOINT_NAMES]
    assert np.allclose(last.position, Q0, atol=1e-9) and np.allclose(last.velocity, 0.0)
    assert rate > 300, rate  # 500 Hz RTDE samples, one message per sample the client sees
    st = d.status()
    assert st['state'] == 'running' and st['controller_version'] == '5.11.1'
    # the loop follows the 500 Hz stream (a CB3's would be 125 Hz); its timing under load is
    # make bench's figure, not this test's (a loaded machine read 395.8 Hz)
    assert st['rtde_frequency'] == '500.0' and float(st['loop_rate']) > 250
    assert st['torque_mode'] == 'unavailable'
    assert d.h.spin_until(lambda: s.ctl('state')['script']['watchdog_hz'] == WATCHDOG_HZ, 2.0)
    assert 'speedj' not in s.ctl('state')['script']['commanded']


def test_tcp_pose_is_the_robots_own_flange_pose_stamped_as_the_joint_states(standin, driver):
    # a robot with its own kinematic calibration and a TCP offset set on its pendant: the
    # driver publishes the flange as the robot computes it, not the URDF's, in the UR base
    error = KinematicError(0.5, 0.05, 0.02, seed=3)
    s = standin('127.0.0.129', '--q0', ','.join(map(str, Q0)), '--kinematic-error',
                '0.5,0.05,0.02', '--kinematic-seed', '3', '--tcp-offset', '0,0.02,0.1,0,0,0.3')
    d = driver(s.host, tf_prefix='ur_')
    d.h.listen(PoseStamped, '/ur_driver/tcp_pose')
    assert d.wait_state('running')
    poses = d.h.received['/ur_driver/tcp_pose']
    assert d.h.spin_until(lambda: len(poses) > 20, 5.0)
    msg = poses[-1]
    assert msg.header.frame_id == 'ur_base'
    stamps = {ros.to_ns(m.header.stamp) for m in d.joint_states}
    assert ros.to_ns(msg.header.stamp) in stamps
    p, R = ros.pose_from_msg(msg)
    B = BASE_IN_BASE_LINK.T   # base_link -> base
    R_true, p_true = UR5Model(kinematic_error=error).marker_pose(Q0)
    assert np.linalg.norm(p - B @ p_true) < 1e-6
    assert rotation_angle(R @ (B @ R_true).T) < 1e-6
    R_nominal, p_nominal = UR5Model().marker_pose(Q0)
    assert np.linalg.norm(p - B @ p_nominal) > 1e-3   # the URDF's is millimetres off


def test_velocity_commands_move_the_arm_and_the_timeout_stops_it(standin, driver):
    s = standin('127.0.0.41')
    d = driver(s.host)
    assert d.wait_state('running')
    d.send([0.0, 0.0, 0.0, 0.0, 0.0, 0.3], 0.6)
    moving = s.ctl('state')
    stopped_at = time.monotonic()
    assert moving['dq'][5] == pytest.approx(0.3, abs=1e-3)
    assert moving['script']['commanded']['speedj'] == [0.0] * 5 + [0.3]
    assert d.joint_states[-1].velocity[5] == pytest.approx(0.3, abs=1e-3)
    while time.monotonic() - stopped_at < 1.0:  # no more commands: poll the robot
        st = s.ctl('state')
        if max(map(abs, st['dq'])) < 1e-3:
            break
    stop_time = time.monotonic() - stopped_at
    # 50 ms hold + 30 ms at 10 rad/s^2 + the arm's velocity loop
    assert stop_time < 0.25, stop_time
    d.h.spin_for(0.2)
    c = d.counts()
    assert c['timeouts'] == 1 and c['speed_stops'] == 1 and c['motion'] == 'idle'
    assert s.ctl('state')['motion'] == 'idle'  # speedStop done: the script is idle
    assert abs(d.joint_states[-1].velocity[5]) < 1e-3


def test_bad_commands_are_refused_clearly_and_nothing_is_sent(standin, driver):
    q0 = list(Q0)
    q0[2] = 3.12  # elbow 0.02 rad below its upper limit pi
    s = standin('127.0.0.42', '--q0', ','.join(map(str, q0)))
    d = driver(s.host)
    assert d.wait_state('running')
    nan, inf = float('nan'), float('inf')
    bad = [([0.1] * 5, 'length'), ([0.1] * 7, 'length'), ([0, 0, 0, nan, 0, 0], 'non_finite'),
           ([0, inf, 0, 0, 0, 0], 'non_finite'), ([0, 0, 0, 0, 0, 3.5], 'velocity_limit'),
           ([0, 0, 0.1, 0, 0, 0], 'joint_limit')]
    for values, _ in bad:
        d.velocity.publish(Float64MultiArray(data=values))
    d.effort.publish(Float64MultiArray(data=[0, 0, 0, 0, 200.0, 0]))
    # the joint-limit refusal comes from the RTDE client process, the status topic at 2 Hz
    assert d.h.spin_until(lambda: d.counts()['refused_total'] == 7
                          and d.status().get('refused_total') == '7', 5.0), d.counts()
    c = d.counts()
    expected = {'length': 2, 'non_finite': 2, 'velocity_limit': 1, 'joint_limit': 1,
                'effort_limit': 1}
    assert {k: c[f'refused_{k}'] for k in expected} == expected
    assert c['commands_sent'] == 0 and c['refused_total'] == 7
    assert d.status()['refused_total'] == '7'
    st = s.ctl('state')
    assert 'speedj' not in st['script']['commanded'] and 'torque' not in st['script']['commanded']
    assert np.allclose(st['q'], q0, atol=1e-9)
    assert 'within 0.05 rad of its upper limit' in c['last_refusal'] or \
        'exceeds the limit 28' in c['last_refusal']
    d.send([0, 0, -0.1, 0, 0, 0], 0.3)  # inward is allowed
    st = s.ctl('state')
    assert st['script']['commanded']['speedj'] == [0, 0, -0.1, 0, 0, 0]
    assert st['q'][2] < q0[2] - 0.01


def test_protective_stop_refuses_commands_until_the_recover_service(standin, driver):
    s = standin('127.0.0.43', '--unlock-delay', '1.0')
    d = driver(s.host)
    assert d.wait_state('running')
    d.send([0.2, 0, 0, 0, 0, 0], 0.3)
    assert s.ctl('protective_stop') == 'ok'
    stopped_at = time.monotonic()
    assert d.wait_state('protective_stop', 1.0)
    assert d.status()['state'] == 'protective_stop' and d.status()['fault'] == 'protective_stop'
    early = d.recover()  # the robot refuses an unlock in the first second
    assert not early.success and 'Cannot unlock protective stop' in early.message
    assert d.node.bridge.state == 'protective_stop'
    sent = d.counts()['commands_sent']
    count = d.send([0.2, 0, 0, 0, 0, 0], 0.3)
    d.h.spin_for(0.1)
    c = d.counts()
    assert c['commands_sent'] == sent and c['refused_protective_stop'] >= count  # none sent
    assert np.abs(s.ctl('state')['dq']).max() < 1e-3  # the robot stopped the arm
    d.h.spin_for(1.1 - (time.monotonic() - stopped_at))
    late = d.recover()
    deadline = time.monotonic() + 3.0  # a loaded stand-in takes the stop at a later tick
    while 'Cannot unlock' in late.message and time.monotonic() < deadline:
        d.h.spin_for(0.2)
        late = d.recover()
    assert late.success, late.message
    assert d.wait_state('running', 1.0)
    st = s.ctl('state')
    assert st['safety_status'] == 'NORMAL' and st['scripts_started'] == 2
    assert d.h.spin_until(lambda: s.ctl('state')['script']['watchdog_hz'] == WATCHDOG_HZ, 2.0)
    q_before = s.ctl('state')['q'][1]
    d.send([0, 0.1, 0, 0, 0, 0], 0.3)
    st = s.ctl('state')  # read after the last publish: the arm may already be stopping
    assert st['script']['commanded']['speedj'] == [0, 0.1, 0, 0, 0, 0]
    assert 0.015 < st['q'][1] - q_before < 0.035  # about 0.3 s at 0.1 rad/s


def test_a_stalled_driver_lets_the_watchdog_stop_the_arm_and_reports_it(standin, driver):
    s = standin('127.0.0.44')
    d = driver(s.host, watchdog_frequency=10.0)
    assert d.wait_state('running')
    d.send([0, 0, 0, 0, 0, 0.4], 0.4)
    # Freeze the RTDE client process for 0.3 s: the driver's RTDE loop stalls (the stimulus:
    # three watchdog periods without a kick).
    os.kill(d.node.bridge.pid, signal.SIGSTOP)
    time.sleep(0.3)
    os.kill(d.node.bridge.pid, signal.SIGCONT)
    wait_until(lambda: s.ctl('state')['program_state'] == 'STOPPED', 5.0,
               'the stand-in to stop the program', 0.02)
    st = s.ctl('state')
    assert st['last_stop_reason'] == 'watchdog' and st['program_state'] == 'STOPPED'
    assert d.wait_state('program_stopped', 5.0)
    assert 'watchdog' in d.status()['last_error']
    wait_until(lambda: np.abs(s.ctl('state')['dq']).max() < 1e-3, 5.0,
               'the controller to stop the arm', 0.02)
    sent = d.counts()['commands_sent']
    count = d.send([0, 0, 0, 0, 0, 0.4], 0.2)
    d.h.spin_for(0.1)
    c = d.counts()
    assert c['commands_sent'] == sent and c['refused_program_stopped'] >= count  # none sent
    assert d.recover().success and d.wait_state('running', 1.0)
    assert s.ctl('state')['scripts_started'] == 2
    # the driver re-arms the watchdog from its own thread right after the recovery
    assert d.h.spin_until(lambda: s.ctl('state')['script']['watchdog_hz'] == 10, 2.0)


def test_killed_stand_in_is_reported_then_reconnected_and_held_until_recover(standin, driver):
    s = standin('127.0.0.45')
    d = driver(s.host)
    assert d.wait_state('running')
    d.send([0.1, 0, 0, 0, 0, 0], 0.2)
    s.proc.kill()
    s.proc.wait(5)
    t0 = time.monotonic()
    assert d.wait_state('disconnected', 3.0)
    assert time.monotonic() - t0 < 1.5  # EOF is seen at once (no 3 s timeout), even loaded
    sent = d.counts()['commands_sent']
    count = d.send([0, 0, 0, 0, 0.2, 0], 0.8)  # refused: nothing queued for later either
    d.h.spin_for(0.1)
    c = d.counts()
    assert c['commands_sent'] == sent and c['refused_disconnected'] >= count  # none sent
    assert 'Connection refused' in c['last_error'] and c['connect_attempts'] >= 2
    assert d.status()['state'] == 'disconnected'
    s2 = standin(s.host)
    # the publisher goes on streaming: the reconnected driver holds, sends nothing
    end = time.monotonic() + 3.0
    while d.node.bridge.state != 'reconnected' and time.monotonic() < end:
        d.send([0, 0, 0, 0, 0.2, 0], 0.05)
    assert d.wait_state('reconnected', 0.1)
    assert 'until ~/recover' in d.status()['last_error']
    count = d.send([0, 0, 0, 0, 0.2, 0], 0.5)
    assert d.counts()['refused_reconnected'] >= count - 1
    assert d.h.spin_until(lambda: s2.ctl('state')['script']['watchdog_hz'] == WATCHDOG_HZ, 2.0)
    st = s2.ctl('state')
    assert 'speedj' not in st['script']['commanded'] and st['script_running']  # kicked
    assert np.abs(st['dq']).max() < 1e-3
    assert d.counts()['connects'] == 2 and d.counts()['commands_sent'] == sent
    assert d.recover().success and d.wait_state('running', 1.0)
    # read while the command is live (a read after the stream may see the timeout's ramp)
    d.send_until([0, 0, 0, 0, 0.2, 0], lambda: s2.ctl('state')['dq'][4] == pytest.approx(
        0.2, abs=1e-3), 'joint 4 at the commanded 0.2 rad/s')


def test_resume_after_reconnect_accepts_commands_at_once(standin, driver):
    s = standin('127.0.0.45')
    d = driver(s.host, resume_after_reconnect=True)
    assert d.wait_state('running')
    s.proc.kill()
    s.proc.wait(5)
    assert d.wait_state('disconnected', 3.0)
    s2 = standin(s.host)
    assert d.wait_state('running', 3.0)
    d.send([0, 0, 0, 0, 0.2, 0], 0.3)
    assert s2.ctl('state')['dq'][4] == pytest.approx(0.2, abs=1e-3)


def test_cb3_streams_at_125_hz_and_refuses_torque_mode(standin, driver):
    s = standin('127.0.0.46', '--version', '3.15.7')
    d = driver(s.host)
    assert d.wait_state('running')
    n0, t0 = len(d.joint_states), time.monotonic()
    d.h.spin_for(1.0)
    rate = (len(d.joint_states) - n0) / (time.monotonic() - t0)
    assert rate == pytest.approx(125, rel=0.1)
    count = d.send([0, 0, 0, 0, 0, 1.0], 0.2, topic=d.effort)
    d.h.spin_for(0.1)
    c = d.counts()
    assert c['refused_torque_unsupported'] == count and c['commands_sent'] == 0
    assert 'PolyScope >= 5.26' in c['last_refusal'] and '3.15.7 (CB3)' in c['last_refusal']
    assert d.status()['torque_mode'] == 'unavailable' and d.status()['rtde_frequency'] == '125.0'
    script = s.ctl('state')['script']
    assert '66' not in script['ignored'] and 'torque' not in script['commanded']


def test_torques_pass_through_unchanged_on_5_26_and_time_out(standin, driver):
    s = standin('127.0.0.47', '--version', '5.26.0', '--q0', ','.join(map(str, Q0)))
    d = driver(s.host, command_timeout=0.2)
    assert d.wait_state('running') and d.status()['torque_mode'] == 'available'
    tau = [0.0, 0.0, 0.0, 0.0, 0.0, 0.5]
    d.send(tau, 0.2, topic=d.effort)
    st = s.ctl('state')
    assert st['mode'] == 'torque' and st['script']['commanded']['torque'] == tau
    added = np.subtract(st['applied_torque'], tau)  # the robot's own gravity compensation
    assert np.allclose(added, UR5Model().gravity(st['applied_at_q']), atol=1e-9)
    d.h.spin_for(0.5)
    st = s.ctl('state')
    assert st['mode'] != 'torque' and np.abs(st['dq']).max() < 1e-3
    assert d.counts()['timeouts'] == 1 and d.counts()['speed_stops'] == 1


def test_unreachable_robot_ip_is_a_clear_error_and_nothing_blocks(driver):
    t0 = time.monotonic()
    d = driver('127.0.0.49', status_rate=20.0)
    assert time.monotonic() - t0 < 2.0
    assert d.wait_state('disconnected', 1.0)
    n0 = len(d.h.received['/ur_driver/status'])
    count = d.send([0.1] * 6, 1.0)
    d.h.spin_for(0.1)
    assert len(d.h.received['/ur_driver/status']) - n0 >= 10  # the executor kept spinning
    c = d.counts()
    assert 'cannot connect to the robot at 127.0.0.49' in c['last_error']
    assert '127.0.0.49:30004 (RTDE): Connection refused' in c['last_error']
    assert c['connect_attempts'] >= 2 and c['commands_sent'] == 0
    assert c['refused_disconnected'] == count and not d.joint_states
    msg = d.h.received['/ur_driver/status'][-1].status[0]
    assert msg.level == msg.ERROR and 'Connection refused' in msg.message


def test_missing_robot_ip_is_refused_at_construction():
    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        with pytest.raises(ValueError, match="robot_ip:='' refused"):
            URDriverNode(context=context)
    finally:
        rclpy.shutdown(context=context)


def test_shutdown_stops_the_arm_and_ends_the_script(standin, driver):
    s = standin('127.0.0.40')
    d = driver(s.host, command_timeout=1.0)
    assert d.wait_state('running')
    d.send([0, 0, 0, 0.3, 0, 0], 0.4)
    assert s.ctl('state')['dq'][3] == pytest.approx(0.3, abs=1e-3)
    d.close()  # the command is still held (1 s timeout)
    st = s.ctl('state')
    assert st['last_stop_reason'] == 'stopScript' and st['program_state'] == 'STOPPED'
    assert np.abs(st['dq']).max() < 1e-3
    assert d.node.bridge.state == 'stopped' and d.counts()['speed_stops'] == 1


def still_for(s, seconds, q_tol=1e-3):
    """Poll the stand-in for ``seconds``; return the largest joint speed and displacement."""
    q0, end, fastest = np.array(s.ctl('state')['q']), time.monotonic() + seconds, 0.0
    while time.monotonic() < end:
        st = s.ctl('state')
        fastest = max(fastest, float(np.abs(st['dq']).max()))
        time.sleep(0.02)  # polled through the window observed
    return fastest, float(np.abs(np.array(s.ctl('state')['q']) - q0).max())


def test_recovery_never_replays_the_command_the_fault_interrupted(standin, driver):
    """The control script restarts with the registers as the client left them (speedJ)."""
    s = standin('127.0.0.48', '--version', '5.11.1')
    d = driver(s.host)
    assert d.wait_state('running')
    d.send([0, 0, 0, 0, 0, 0.3], 0.5)
    assert s.ctl('watchdog_expire') == 'ok'
    d.send([0, 0, 0, 0, 0, 0.3], 0.3)  # the publisher goes on for a while, refused
    assert d.wait_state('program_stopped', 1.0)
    assert d.h.spin_until(lambda: np.abs(s.ctl('state')['dq']).max() < 1e-3, 2.0)
    d.h.spin_for(0.5)  # then nobody commands anything
    result = d.recover()
    assert result.success, result.message
    assert d.wait_state('running', 1.0)
    fastest, moved = still_for(s, 2.0)
    assert fastest < 1e-3 and moved < 1e-3, (fastest, moved)
    assert s.ctl('state')['motion'] in ('idle', 'stop')
    # a command newer than the recovery moves it (read while the command is live)
    d.send_until([0, 0, 0, 0, 0.2, 0], lambda: s.ctl('state')['dq'][4] == pytest.approx(
        0.2, abs=1e-3), 'joint 4 at the commanded 0.2 rad/s')


def test_a_crash_of_the_rtde_client_is_contained_and_the_driver_holds_after(standin, driver):
    """SIGSEGV inside ur_rtde (its reconnect races speedJ) ends only the client process."""
    s = standin('127.0.0.41')
    # 'disconnected' lasts until the new client starts, reconnect_min_delay after the death:
    # 0.2 s was shorter than a spin starved on a loaded machine (the state was missed)
    d = driver(s.host, reconnect_min_delay=1.0)
    assert d.wait_state('running')
    d.send([0, 0, 0, 0, 0, 0.3], 0.3)
    before = d.counts()
    assert before['connects'] == 1 and before['commands_sent'] > 0
    first = d.node.bridge.pid
    os.kill(first, signal.SIGSEGV)  # as ur_rtde crashes mid-speedJ
    assert d.wait_state('disconnected', 2.0)
    assert 'SIGSEGV' in d.status()['last_error']
    # the publisher goes on; the robot's watchdog stops the arm, the new client holds
    end = time.monotonic() + 6.0
    while d.node.bridge.state != 'reconnected' and time.monotonic() < end:
        d.send([0, 0, 0, 0, 0, 0.3], 0.05)
    assert d.node.bridge.state == 'reconnected' and d.node.bridge.pid != first
    # the watchdog, or the new client finding the arm moving, brings it to rest; then it stays
    assert d.h.spin_until(lambda: np.abs(s.ctl('state')['dq']).max() < 1e-3, 2.0)
    fastest, moved = still_for(s, 0.5)
    assert fastest < 1e-3 and moved < 1e-3
    c = d.counts()
    assert c['client_restarts'] == 1 and c['client_last_exit'] == 'signal SIGSEGV'
    # the counts are the driver's, over every client process: the dead one's are kept
    assert c['connects'] == 2 and c['disconnects'] >= 1
    for key in ('commands_sent', 'cycles', 'connect_attempts', 'refused_reconnected'):
        assert c[key] >= before[key], key
    assert d.recover().success and d.wait_state('running', 1.0)
    d.send_until([0, 0, 0, 0, 0.2, 0], lambda: s.ctl('state')['dq'][4] == pytest.approx(
        0.2, abs=1e-3), 'joint 4 at the commanded 0.2 rad/s')


def test_killing_the_controller_mid_speedj_20_times_never_ends_the_driver(standin, driver):
    """A cable pulled mid-motion, again and again: each time the driver reconnects and holds."""
    host = '127.0.0.42'
    d = driver(host)
    back = 0  # times the driver was running again on a new controller
    for i in range(20):
        s = standin(host)
        assert d.h.spin_until(lambda: d.node.bridge.state in ('running', 'reconnected'), 10.0)
        if d.node.bridge.state == 'reconnected':
            result = d.recover()
            assert result.success, (i, result.message)
        assert d.wait_state('running', 5.0), (i, d.counts()['last_error'])
        back += 1
        d.send([0, 0, 0, 0, 0, 0.1 if i % 2 else -0.1], 0.15, every=0.004)
        s.proc.kill()  # while speedJ streams
        s.proc.wait(5)
        assert d.h.spin_until(lambda: d.node.bridge.state == 'disconnected', 5.0), i
    c = d.counts()  # over every client process: a crashed one's connections count too
    assert back == 20 and d.node.bridge.state == 'disconnected' and c['connects'] == 20
    print(f'20 controller kills mid-speedJ: {c["client_restarts"]} client crashes contained')


def test_an_unstable_joint_loop_never_takes_a_joint_past_the_envelope(standin, driver):
    """
    Torque mode with K_d far too high for the light wrist at 500 Hz: it oscillates up.

    The wrist's torque is clipped to 6 N m: one 2 ms period of it adds 0.7 rad/s, a late one
    more (before the speed guard on the command, the wrist reached 2.3 rad/s or the robot's
    own limit, 3.14 rad/s, a protective stop). The guard scales each torque back so that
    three worst periods of it stay within the envelope (1.5 rad/s): the oscillation is
    either caught (the divergence watch, here 0.3 rad/s RMS over 0.1 s) or held within it,
    as the machine's load decides; no joint ever passes 1.6 rad/s (the stand-in's peak).
    The bounds that would keep it stable (damping_k_t, max_torque_rate) or fall back to
    speedJ (fallback_period) are off: the guard is what is tested.
    """
    s = standin('127.0.0.43', '--version', '5.26.0', '--q0', ','.join(map(str, Q0)))
    d = driver(s.host, joint_loop_mode='torque', K_d=[30.0, 60.0, 30.0, 8.0, 8.0, 40.0],
               max_joint_torque=[150.0, 150.0, 150.0, 28.0, 28.0, 6.0],
               divergence_bound=0.3, divergence_time=0.1, damping_k_t=0.0,
               max_torque_rate=[0.0] * 6, fallback_period=0.0, fallback_reference_age=0.0)
    assert d.wait_state('running')
    pub = d.h.publisher(JointTrajectory, '/vcs/joint_reference')
    assert d.h.wait_for_subscribers(pub)
    end = time.monotonic() + 4.0
    while d.node.bridge.state == 'running' and time.monotonic() < end:
        pub.publish(ros.joint_reference_msg(JOINT_NAMES, 0, [0.0] * 5 + [0.02], [0.0] * 6))
        d.h.spin_for(0.01)
    assert d.h.spin_until(lambda: np.abs(s.ctl('state')['dq']).max() < 1e-3, 3.0)
    st = s.ctl('state')
    print(f'{d.status()["state"]}: {d.status()["last_error"]}; fastest joint '
          f'{max(st["peak_dq"]):.3f} rad/s')
    assert max(st['peak_dq']) <= 1.5 + 0.1, st['peak_dq']
    assert st['safety_status'] == 'NORMAL' and st['safety_violations'] == 0
    if d.status()['state'] == 'runaway':
        assert 'overspeed' in d.status()['last_error'] or 'diverged' in d.status()['last_error']


def test_a_diverged_joint_loop_is_stopped_and_nothing_is_sent_after(standin, driver):
    """A wrist the loop cannot move (0.01 N m against its friction): |S_q| stays 0.5 rad/s."""
    s = standin('127.0.0.43', '--version', '5.26.0', '--q0', ','.join(map(str, Q0)))
    d = driver(s.host, joint_loop_mode='torque',
               max_joint_torque=[150.0, 150.0, 150.0, 28.0, 28.0, 0.01],
               divergence_bound=0.3, divergence_time=0.1)
    assert d.wait_state('running')
    pub = d.h.publisher(JointTrajectory, '/vcs/joint_reference')
    assert d.h.wait_for_subscribers(pub)
    end = time.monotonic() + 5.0
    while d.node.bridge.state == 'running' and time.monotonic() < end:
        pub.publish(ros.joint_reference_msg(JOINT_NAMES, 0, [0.0] * 5 + [0.5], [0.0] * 6))
        d.h.spin_for(0.01)
    assert d.wait_state('runaway', 1.0), d.status().get('last_error')
    assert 'diverged' in d.status()['last_error']
    assert d.h.spin_until(lambda: np.abs(s.ctl('state')['dq']).max() < 1e-3, 3.0)
    st = s.ctl('state')
    limits = UR5Model()
    assert np.all(np.array(st['q']) > limits.lower) and np.all(np.array(st['q']) < limits.upper)
    assert st['mode'] != 'torque' and st['safety_status'] == 'NORMAL'  # the driver stopped it
    sent, fastest = d.counts()['commands_sent'], 0.0
    for _ in range(30):  # the reference keeps coming: refused, nothing sent
        pub.publish(ros.joint_reference_msg(JOINT_NAMES, 0, [0.0] * 5 + [0.5], [0.0] * 6))
        fastest = max(fastest, float(np.abs(s.ctl('state')['dq']).max()))
        d.h.spin_for(0.01)
    assert d.counts()['commands_sent'] == sent and fastest < 1e-3
    assert d.counts()['refused_runaway'] > 0


def test_a_stalled_state_stream_makes_the_torque_loop_fall_back_to_speedj(standin, driver):
    """
    The stand-in stops streaming for 0.15 s (mute): the torque loop would damp on an old state.

    The driver falls back to velocity mode (speedJ of the reference), says so in its status,
    and goes on servoing there when the stream is back; the arm never runs away.
    """
    s = standin('127.0.0.44', '--version', '5.26.0', '--q0', ','.join(map(str, Q0)))
    d = driver(s.host, joint_loop_mode='torque')
    assert d.wait_state('running')
    pub = d.h.publisher(JointTrajectory, '/vcs/joint_reference')
    assert d.h.wait_for_subscribers(pub)
    fastest = 0.0

    def stream_until(condition, seconds):
        nonlocal fastest
        deadline = time.monotonic() + seconds
        while not condition() and time.monotonic() < deadline:
            pub.publish(ros.joint_reference_msg(JOINT_NAMES, 0, [0.0] * 5 + [0.2], [0.0] * 6))
            d.h.spin_for(0.01)
            fastest = max(fastest, float(np.abs(s.ctl('state')['dq']).max()))
        return condition()
    assert stream_until(lambda: s.ctl('state')['motion'] == 'torque', 5.0)
    if not d.node.bridge.status()['joint_loop_fallback']:  # a busy machine may fall back first
        assert s.ctl('mute') == 'ok'
        muted = time.monotonic()
        assert stream_until(lambda: time.monotonic() - muted > 0.15, 1.0)
        assert s.ctl('unmute') == 'ok'
    assert stream_until(lambda: d.status().get('joint_loop_fallback'), 3.0)
    assert stream_until(lambda: s.ctl('state')['motion'] == 'speed', 3.0)
    st = d.status()
    assert st['state'] == 'running' and st['joint_loop_mode'] == 'velocity'
    assert 'fell back to velocity mode' in st['joint_loop_fallback']
    assert stream_until(lambda: s.ctl('state')['dq'][5] == pytest.approx(0.2, abs=0.02), 3.0)
    assert fastest < 0.5 and s.ctl('state')['safety_status'] == 'NORMAL'


def test_a_joint_beyond_the_robots_speed_limit_gets_its_protective_stop(standin, driver):
    """The stand-in's limit lowered to 30 deg/s, the driver's envelope left at 1.5 rad/s."""
    s = standin('127.0.0.44', '--joint-speed-limit', '30')
    d = driver(s.host)
    assert d.wait_state('running')
    d.send([0.0] * 5 + [0.8], 1.0)
    assert d.wait_state('protective_stop', 2.0)
    violation = s.ctl('state')['last_safety_violation']
    assert violation['kind'] == 'joint_speed' and violation['joint'] == 5
    assert d.h.spin_until(lambda: np.abs(s.ctl('state')['dq']).max() < 1e-3, 2.0)
    assert 'protective stop' in d.status()['last_error']


def stream_until(d, s, pub, reference, speed, timeout=10.0):
    """Stream ``reference`` rad/s on the last joint until the stand-in's speed is ``speed``."""
    seen, deadline = [], time.monotonic() + timeout
    while time.monotonic() < deadline:
        pub.publish(ros.joint_reference_msg(JOINT_NAMES, 0, [0.0] * 5 + [reference],
                                            [0.0] * 6))
        d.h.spin_for(0.01)
        seen.append(s.ctl('state')['dq'][5])
        if abs(seen[-1] - speed) < 0.005:
            break
    return seen


def test_the_speed_slider_scales_the_joint_reference(standin, driver):
    s = standin('127.0.0.45', '--speed-slider', '0.5')
    d = driver(s.host)
    assert d.wait_state('running')
    pub = d.h.publisher(JointTrajectory, '/vcs/joint_reference')
    assert d.h.wait_for_subscribers(pub)
    # a deadline, not a fixed count: a starved stream is stopped as stale and ramps up again
    seen = stream_until(d, s, pub, 0.4, 0.2)
    assert seen[-1] == pytest.approx(0.2, abs=0.005)  # half of 0.4 rad/s
    assert max(seen) < 0.21  # never the unscaled 0.4
    assert float(d.status()['speed_scaling']) == pytest.approx(0.5)
    assert s.ctl('speed_slider 1.0') == 'ok'
    assert stream_until(d, s, pub, 0.4, 0.4)[-1] == pytest.approx(0.4, abs=0.005)


def _running(pid):
    """Return True while process ``pid`` runs (neither gone nor a zombie)."""
    try:
        with open(f'/proc/{pid}/stat', encoding='ascii') as f:
            return f.read().rsplit(')', 1)[1].split()[0] != 'Z'
    except FileNotFoundError:
        return False


def test_a_driver_closed_as_it_starts_leaves_no_rtde_client_behind():
    """close() right after start(): no client process is started after close() returned."""
    for _ in range(5):  # close() while the supervisor has yet to start its first child
        bridge = BridgeProcess(BridgeConfig('127.0.0.58'))  # nobody there: it would retry
        bridge.start()
        bridge.close()
        wait_until(lambda: not any(t.name == 'ur_client' and t.is_alive()
                                   for t in threading.enumerate()), 15.0,
                   'the supervisor thread to end after close()')
        assert bridge.pid is None or not _running(bridge.pid), bridge.pid
        assert bridge.state == 'stopped'
