"""The sim_arm node: joint states by name, velocity commands move it, bad commands dropped."""

import numpy as np
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from vcs_ibvs.nodes.inprocess import Harness
from vcs_ibvs.nodes.sim_arm import SimArmNode
from vcs_ibvs.robot.ur5 import JOINT_NAMES


def test_sim_arm_follows_velocity_commands_and_drops_bad_ones():
    h = Harness(lambda ctx, _: SimArmNode(context=ctx, parameter_overrides=[
        Parameter('initial_positions', value=[0.1, -1.4, 1.6, -1.7, -1.5, 0.2])]))
    h.listen(JointState, '/joint_states')
    pub = h.publisher(Float64MultiArray, '/forward_velocity_controller/commands')
    try:
        assert h.wait_for_subscribers(pub)
        assert h.spin_until(lambda: h.received['/joint_states'], 5.0)
        first = h.received['/joint_states'][-1]
        assert tuple(first.name) == JOINT_NAMES
        pub.publish(Float64MultiArray(data=[0.0, 0.0, 0.0, 0.0, 0.0, 0.5]))
        pub.publish(Float64MultiArray(data=[1.0] * 5))            # wrong length: dropped
        pub.publish(Float64MultiArray(data=[float('nan')] * 6))   # non-finite: dropped
        h.spin_for(1.0)
        last = h.received['/joint_states'][-1]
        moved = np.array(last.position) - np.array(first.position)
        assert 0.3 < moved[5] < 0.6 and np.abs(moved[:5]).max() < 1e-6
        assert abs(last.velocity[5] - 0.5) < 1e-3
        rate = len(h.received['/joint_states']) / 1.0
        assert rate > 100  # about 500 Hz when the machine is idle
    finally:
        h.close()
