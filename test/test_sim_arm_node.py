"""The sim_arm node: joint states by name, commands move it, bad or stale commands stop it."""

import ast

import numpy as np
import pytest
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from vcs_ibvs import topics
from vcs_ibvs.arm.ur5 import JOINT_NAMES
from vcs_ibvs.nodes.inprocess import Harness
from vcs_ibvs.nodes.sim_arm import SimArmNode

pytestmark = pytest.mark.ros

Q0 = [0.1, -1.4, 1.6, -1.7, -1.5, 0.2]
TOPICS = {'velocity': topics.VELOCITY_COMMANDS,
          'torque': topics.EFFORT_COMMANDS}


def sim_arm(*overrides):
    h = Harness(lambda ctx, _: SimArmNode(context=ctx, parameter_overrides=[
        Parameter('initial_positions', value=Q0), Parameter('commander', value='probe'),
        *overrides]))
    h.listen(JointState, topics.JOINT_STATES)
    return h


@pytest.mark.slow
def test_sim_arm_follows_velocity_commands_and_drops_bad_ones():
    h = sim_arm()
    pub = h.publisher(Float64MultiArray, TOPICS['velocity'])
    try:
        assert h.wait_for_subscribers(pub)
        assert h.spin_until(lambda: h.received[topics.JOINT_STATES], 5.0)
        first = h.received[topics.JOINT_STATES][-1]
        assert tuple(first.name) == JOINT_NAMES
        pub.publish(Float64MultiArray(data=[1.0] * 5))            # wrong length: dropped
        pub.publish(Float64MultiArray(data=[float('nan')] * 6))   # non-finite: dropped
        h.spin_for(0.1)
        assert np.abs(np.array(h.received[topics.JOINT_STATES][-1].velocity)).max() < 1e-9
        for _ in range(50):  # a controller streaming at 50 Hz for 1 s
            pub.publish(Float64MultiArray(data=[0.0, 0.0, 0.0, 0.0, 0.0, 0.5]))
            h.spin_for(0.02)
        last = h.received[topics.JOINT_STATES][-1]
        moved = np.array(last.position) - np.array(first.position)
        assert 0.3 < moved[5] < 0.6 and np.abs(moved[:5]).max() < 1e-6
        assert abs(last.velocity[5] - 0.5) < 1e-3
        rate = len(h.received[topics.JOINT_STATES]) / 1.1
        assert rate > 100  # about 500 Hz when the machine is idle
    finally:
        h.close()


@pytest.mark.slow
@pytest.mark.parametrize('mode, command', [('velocity', [0.0, 0.0, 0.0, 0.0, 0.0, 0.5]),
                                           ('torque', [0.0, 0.0, 0.0, 0.0, 0.0, 0.3])])
def test_a_command_that_is_not_renewed_stops_the_arm(mode, command):
    """The controller died (kill -9): its last command must not drive the joints into limits."""
    h = sim_arm(Parameter('command_timeout', value=0.1),
                Parameter('stop_deceleration', value=10.0))
    pub = h.publisher(Float64MultiArray, TOPICS[mode])
    states = h.received[topics.JOINT_STATES]
    try:
        assert h.wait_for_subscribers(pub)
        assert h.spin_until(lambda: states, 5.0)
        pub.publish(Float64MultiArray(data=command))
        assert h.spin_until(lambda: abs(states[-1].velocity[5]) > 0.2, 2.0)
        # stopped within the timeout plus the ramp (a wrist at <= 1 rad/s, 10 rad/s^2)
        assert h.spin_until(lambda: np.abs(states[-1].velocity).max() < 1e-3, 3.0)
        stopped = np.array(states[-1].position)
        h.spin_for(1.0)
        assert np.abs(np.array(states[-1].position) - stopped).max() < 1e-3
        assert np.abs(np.array(states[-1].velocity)).max() < 1e-3
        node = h.nodes[0]
        model = node.sim.arm  # stopped well inside the joint limits
        assert np.all(stopped > model.lower + 0.5) and np.all(stopped < model.upper - 0.5)
        assert node.timeouts == 1
        # a new command moves it again
        for _ in range(10):
            pub.publish(Float64MultiArray(data=command))
            h.spin_for(0.02)
        assert abs(states[-1].velocity[5]) > 0.05
    finally:
        h.close()


def reference(dq_r, names=JOINT_NAMES):
    from vcs_ibvs.io import ros
    return ros.joint_reference_msg(names, 0, dq_r, [0.0] * 6)


@pytest.mark.slow
@pytest.mark.parametrize('mode', ['velocity', 'torque'])
def test_the_joint_reference_is_tracked_then_a_stale_one_stops_the_arm(mode):
    from trajectory_msgs.msg import JointTrajectory
    from diagnostic_msgs.msg import DiagnosticArray
    from vcs_ibvs.io import ros
    h = sim_arm(Parameter('joint_loop_mode', value=mode))
    h.listen(DiagnosticArray, topics.SIM_ARM_STATUS)
    pub = h.publisher(JointTrajectory, topics.JOINT_REFERENCE)
    states = h.received[topics.JOINT_STATES]
    try:
        assert h.wait_for_subscribers(pub)
        assert h.spin_until(lambda: states, 5.0)
        for _ in range(60):  # a visual loop at 50 Hz for 1.2 s, shoulder pan at 0.3 rad/s
            pub.publish(reference([0.3, 0.0, 0.0, 0.0, 0.0, 0.0]))
            h.spin_for(0.02)
        assert states[-1].velocity[0] == pytest.approx(0.3, abs=0.01)  # eq. 17 tracks it
        status = ros.diagnostic_values(h.received[topics.SIM_ARM_STATUS][-1])
        assert status['state'] == 'tracking' and status['joint_loop_mode'] == mode
        assert float(status['joint_loop_rate']) == pytest.approx(500, rel=0.05)
        # the friction fed forward: what the arm leaves of its own (viscous 0.5, Coulomb 0.8)
        f_v, f_c = (ast.literal_eval(status[k])
                    for k in ('friction_viscous', 'friction_coulomb'))
        assert len(f_v) == len(f_c) == 6 and f_c[5] == pytest.approx(0.8 * 0.2, abs=0.01)
        # no more references: ramped to rest after reference_timeout
        assert h.spin_until(lambda: np.abs(np.array(states[-1].velocity)).max() < 1e-3, 3.0)
        assert h.nodes[0].timeouts == 1 and not h.nodes[0].tracking
    finally:
        h.close()


@pytest.mark.slow
def test_overspeed_latches_a_fault_until_recover():
    from std_srvs.srv import Trigger
    h = sim_arm(Parameter('speed_envelope', value=1.5))
    pub = h.publisher(Float64MultiArray, TOPICS['velocity'])
    states = h.received[topics.JOINT_STATES]
    recover = h.probe.create_client(Trigger, '/sim_arm/recover')
    try:
        assert h.wait_for_subscribers(pub) and h.spin_until(lambda: states, 5.0)
        for _ in range(30):
            pub.publish(Float64MultiArray(data=[0.0] * 5 + [2.0]))
            h.spin_for(0.02)
        node = h.nodes[0]
        assert node.fault and 'overspeed: joint 6' in node.fault
        assert h.spin_until(lambda: np.abs(np.array(states[-1].velocity)).max() < 1e-3, 3.0)
        for _ in range(10):  # refused while latched
            pub.publish(Float64MultiArray(data=[0.0] * 5 + [0.2]))
            h.spin_for(0.02)
        assert np.abs(np.array(states[-1].velocity)).max() < 1e-3
        assert recover.wait_for_service(timeout_sec=5.0)
        future = recover.call_async(Trigger.Request())
        assert h.spin_until(future.done, 5.0) and future.result().success
        for _ in range(20):
            pub.publish(Float64MultiArray(data=[0.0] * 5 + [0.2]))
            h.spin_for(0.02)
        assert states[-1].velocity[5] == pytest.approx(0.2, abs=0.01)
    finally:
        h.close()


@pytest.mark.slow
def test_the_joint_loop_does_not_adapt_on_the_visual_loops_hold():
    from trajectory_msgs.msg import JointTrajectory
    from vcs_ibvs.io import ros
    h = sim_arm(Parameter('joint_loop_mode', value='torque'), Parameter('gamma', value=5.0),
                Parameter('payload_mass', value=1.0))
    pub = h.publisher(JointTrajectory, topics.JOINT_REFERENCE)
    states = h.received[topics.JOINT_STATES]
    try:
        assert h.wait_for_subscribers(pub) and h.spin_until(lambda: states, 5.0)
        loop = h.nodes[0].joint_loop
        for _ in range(25):  # holds (a payload the model does not know: S_q != 0)
            pub.publish(ros.joint_reference_msg(JOINT_NAMES, 0, [0.0] * 6, [0.0] * 6,
                                                hold=True))
            h.spin_for(0.02)
        assert h.nodes[0].tracking and np.array_equal(loop.theta, loop.theta0)
        for _ in range(25):  # servoing references: it adapts
            pub.publish(reference([0.2, 0.0, 0.0, 0.0, 0.0, 0.0]))
            h.spin_for(0.02)
        assert not np.array_equal(loop.theta, loop.theta0)
    finally:
        h.close()
