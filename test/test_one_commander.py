"""
Hold and commander through the node processes (sim_arm, and ur_driver on the UR stand-in).

A hold holds an arm with a payload nobody told the controller of, and only the commander
moves the arm.
"""

import os
import subprocess
import sys
import time

from diagnostic_msgs.msg import DiagnosticArray
import numpy as np
import pytest
import rclpy
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_srvs.srv import SetBool, Trigger
from vcs_ibvs.arm.ur5 import JOINT_NAMES, UR5Model

pytestmark = pytest.mark.process

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
START = [0.9077, -0.8465, 1.0484, -3.3055, -1.8368, 3.6499]   # the demo's start pose
START_ARG = '[' + ','.join(map(str, START)) + ']'
STANDIN_START = ','.join(map(str, START))
WRIST_3 = 5


def stranger(seconds='20'):
    """Publish 0.3 rad/s on wrist 3 to the joint reference from a second node (a process)."""
    from trajectory_msgs.msg import JointTrajectory
    from vcs_ibvs.io import ros
    rclpy.init()
    node = Node('stranger')
    pub = node.create_publisher(JointTrajectory, '/vcs/joint_reference', 10)
    end = time.monotonic() + float(seconds)
    while time.monotonic() < end:  # a 100 Hz stream, as a controller sends
        pub.publish(ros.joint_reference_msg(JOINT_NAMES, node.get_clock().now().nanoseconds,
                                            [0.0] * 5 + [0.3], [0.0] * 6))
        time.sleep(0.01)


class Cell:
    """Node processes, and a probe in this process that records what they publish."""

    def __init__(self, status_topic):
        self.procs, self.logs = [], []
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.probe = Node('probe', context=self.context)
        self.executor = rclpy.executors.SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.probe)
        self.states, self.status = [], []
        self.probe.create_subscription(JointState, '/joint_states', self._joints, 100)
        self.probe.create_subscription(DiagnosticArray, status_topic, self._status, 10)
        self.model = UR5Model()

    def _joints(self, msg):
        q = dict(zip(msg.name, msg.position))
        self.states.append((time.monotonic(), np.array([q[n] for n in JOINT_NAMES])))

    def _status(self, msg):
        self.status.append({kv.key: kv.value for kv in msg.status[0].values})

    def start(self, *args):
        log = open(os.path.join(self.tmp, f'{len(self.procs)}.log'), 'w+')
        self.logs.append(log)
        self.procs.append(subprocess.Popen([sys.executable, *args], cwd=HERE, env=os.environ,
                                           stdout=log, stderr=subprocess.STDOUT))
        return self.procs[-1]

    def node(self, module, *params):
        ros_args = [a for p in params for a in ('-p', p)]
        return self.start('-m', f'vcs_ibvs.{module}', '--ros-args', *ros_args)

    def spin_until(self, predicate, timeout, what):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.02)
            if predicate():
                return
            for proc, log in zip(self.procs, self.logs):
                assert proc.poll() is None, f'{proc.args} exited: {self.output(log)}'
        raise AssertionError(f'timed out after {timeout} s waiting for {what}: '
                             f'{self.status[-1:] or "no status"}')

    def spin_for(self, seconds):
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.02)

    def call(self, srv_type, name, request, timeout=10.0):
        client = self.probe.create_client(srv_type, name)
        self.spin_until(client.service_is_ready, timeout, f'service {name}')
        future = client.call_async(request)
        self.spin_until(future.done, timeout, f'the answer of {name}')
        return future.result()

    def state(self):
        return self.status[-1].get('state') if self.status else None

    def tool_drift(self, since):
        """Return the largest tool0 displacement (m) over joint states after ``since``."""
        kept = [q for t, q in self.states if t >= since]
        p0 = self.model.tool_position(kept[0])
        return max(np.linalg.norm(self.model.tool_position(q) - p0) for q in kept)

    @staticmethod
    def output(log):
        log.flush()
        log.seek(0)
        return log.read()

    def close(self):
        for proc in self.procs:
            if proc.poll() is None:
                proc.terminate()
        for proc in self.procs:
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(5)
        self.executor.remove_node(self.probe)
        self.probe.destroy_node()
        rclpy.try_shutdown(context=self.context)


@pytest.fixture
def cell(tmp_path):
    made = []

    def make(status_topic):
        made.append(Cell(status_topic))
        made[-1].tmp = str(tmp_path)
        return made[-1]
    yield make
    for c in made:
        c.close()


def holding_controller(c):
    """Start the controller disabled: it publishes hold references at its rate."""
    return c.node('nodes.visual_servo_controller', 'start_enabled:=false')


def sim_arm(c, *params):
    c.node('nodes.sim_arm', f'initial_positions:={START_ARG}', *params)


def ur_driver(c, standin, payload, *params):
    s = standin('127.0.0.61', '--version', '5.26.0', '--q0', STANDIN_START,
                '--payload-mass', str(payload))
    c.node('nodes.ur_driver', f'robot_ip:={s.host}', *params)
    return s


def hold_drift(c, hold_state, seconds=3.0):
    """Wait for the driver to hold, then return the tool0 drift over ``seconds`` (m)."""
    c.spin_until(lambda: c.state() == hold_state, 30.0, f'state {hold_state}')
    since = c.states[0][0]  # from the first joint state: before the hold, the arm was still
    c.spin_for(seconds)
    assert c.state() == hold_state, c.status[-1]
    return c.tool_drift(since)


@pytest.mark.parametrize('mode', ['torque', 'velocity'])
def test_sim_arm_holds_an_unknown_payload(cell, mode):
    """Defect: in torque mode the held tool fell 198 mm in 3 s with 1.5 kg."""
    c = cell('/sim_arm/status')
    sim_arm(c, f'joint_loop_mode:={mode}', 'payload_mass:=1.5')
    holding_controller(c)
    drift = hold_drift(c, 'position_hold')
    assert drift <= 1e-3, f'{drift * 1e3:.2f} mm'


def test_sim_arm_latches_a_load_the_hold_cannot_carry(cell):
    c = cell('/sim_arm/status')
    sim_arm(c, 'joint_loop_mode:=torque', 'payload_mass:=5.0')
    holding_controller(c)
    c.spin_until(lambda: c.state() == 'fault', 30.0, 'the fault')
    assert c.status[-1]['fault'].startswith('hold_drift')
    since = c.states[0][0]
    c.spin_for(1.0)
    # stopped at the bound (5 mm) and kept there by the arm's own velocity loop
    assert c.tool_drift(since) < 8e-3


def test_ur_driver_holds_an_unknown_payload_in_torque_mode(cell, standin):
    c = cell('/ur_driver/status')
    ur_driver(c, standin, 1.5, 'joint_loop_mode:=torque')
    holding_controller(c)
    c.spin_until(lambda: c.state() == 'running' and c.status[-1].get('joint_state') ==
                 'position_hold', 30.0, 'the position hold')
    since = c.states[0][0]
    c.spin_for(3.0)
    assert c.status[-1]['state'] == 'running'
    drift = c.tool_drift(since)
    assert drift <= 2e-3, f'{drift * 1e3:.2f} mm'


def second_commander(c, hold, status_key):
    """Start a stranger beside the holding controller; return wrist 3's motion after it."""
    c.spin_until(hold, 30.0, 'the hold')
    q0 = c.states[-1][1][WRIST_3]
    c.start('-c', 'from test_one_commander import stranger; stranger()')
    c.spin_until(lambda: 'stranger' in c.status[-1].get(status_key, ''), 15.0,
                 'the fault naming the stranger')
    c.spin_for(1.0)
    return max(abs(q[WRIST_3] - q0) for _, q in c.states)


def test_a_second_publisher_stops_sim_arm_and_is_named(cell):
    """Defect: a second node's 0.3 rad/s moved wrist 3 by 0.695 rad, and nobody warned."""
    c = cell('/sim_arm/status')
    sim_arm(c)
    holding_controller(c)
    moved = second_commander(c, lambda: c.state() == 'position_hold', 'fault')
    fault = c.status[-1]['fault']
    assert fault.startswith('commander: 2 publishers on /vcs/joint_reference')
    assert '/visual_servo_controller (gid ' in fault and '/stranger (gid ' in fault
    assert moved < 0.3 * 0.3  # stopped within 0.3 s of 0.3 rad/s, if it moved at all
    answer = c.call(Trigger, '/sim_arm/recover', Trigger.Request())
    assert not answer.success and 'stranger' in answer.message  # while it still publishes
    answer = c.call(SetBool, '/visual_servo_controller/enable', SetBool.Request(data=True))
    assert not answer.success and '/sim_arm/status' in answer.message


def test_a_second_publisher_stops_ur_driver_and_is_named(cell, standin):
    c = cell('/ur_driver/status')
    ur_driver(c, standin, 0.0)
    holding_controller(c)
    moved = second_commander(c, lambda: c.state() == 'running' and
                             c.status[-1].get('joint_state') == 'position_hold', 'state_reason')
    assert c.state() == 'commander'
    assert '/stranger (gid ' in c.status[-1]['state_reason']
    assert moved < 0.3 * 0.3
    answer = c.call(Trigger, '/ur_driver/recover', Trigger.Request())
    assert not answer.success and 'stranger' in answer.message
