"""The joint-loop host (the driver seam) on a fake robot: references, latch, hand-over, watch."""

import numpy as np
import pytest
from vcs_ibvs.arm.sim import ArmSim
from vcs_ibvs.arm.ur5 import UR5Model
from vcs_ibvs.core.joint_loop import JointLoop
from vcs_ibvs.core.joint_loop_host import JointLoopHost, Robot, RobotState, StepRecord
from vcs_ibvs.core.joint_loop_settings import JointLoopSettings

pytestmark = pytest.mark.unit

Q0 = np.array([0.0, -1.4, 1.6, -1.7, -1.5, 0.0])
MODEL = UR5Model()


class FakeRobot:
    """An ideal velocity-controlled arm on a clock the test advances; logs what it is sent."""

    def __init__(self):
        self.t, self.q, self.dq = 0.0, Q0.copy(), np.zeros(6)
        self.scaling = 1.0
        self.sent, self.stops = [], 0

    def read(self):
        return RobotState(self.t, self.q.copy(), self.dq.copy(), speed_scaling=self.scaling)

    def apply(self, mode, values):
        self.sent.append((mode, np.array(values)))
        if mode == 'velocity':
            self.dq = np.array(values)

    def stop(self):
        self.stops += 1
        self.dq = np.zeros(6)

    def advance(self, dt=0.002):
        self.t += dt
        self.q = self.q + self.dq * dt


def host_on(robot, mode='velocity', steps=None, **settings):
    reports = []
    loop = JointLoop(MODEL, JointLoopSettings(mode=mode, **settings))
    host = JointLoopHost(loop, robot, lambda kind, text: reports.append((kind, text)), steps)
    return host, reports


def run(host, robot, seconds):
    for _ in range(int(round(seconds / 0.002))):
        host.step()
        robot.advance()


def test_a_reference_is_tracked_scaled_then_a_stale_one_is_handed_to_the_robots_stop():
    robot = FakeRobot()
    host, reports = host_on(robot, reference_timeout=0.1, stop_deceleration=10.0)
    assert not host.step() and not robot.sent  # nothing to do before a reference
    robot.scaling = 0.5
    dq_r = [0.0, 0.0, 0.0, 0.0, 0.0, 0.4]
    assert host.set_reference(robot.t, dq_r, [0.0] * 6) and host.pending and host.active
    assert host.step() and host.tracking and not host.pending
    assert robot.sent[-1][0] == 'velocity'
    assert robot.sent[-1][1] == pytest.approx([0.0] * 5 + [0.2])  # the slider, at the take
    run(host, robot, 0.3)  # no new reference: ramped to zero after 0.1 s, then handed over
    assert not host.tracking and robot.stops == 1 and host.reference_timeouts == 1
    assert [kind for kind, _ in reports] == ['stale'] and 'stale' in reports[0][1]
    sent = len(robot.sent)
    run(host, robot, 0.05)
    assert len(robot.sent) == sent  # after the hand-over nothing is sent
    figures = host.figures()
    assert figures['reference_timeouts'] == 1 and not figures['tracking']
    assert figures['joint_loop_rate'] == pytest.approx(500.0, rel=0.01)


def test_a_fault_of_the_loop_latches_stops_the_robot_and_refuses_until_cleared():
    robot = FakeRobot()
    host, reports = host_on(robot, divergence_bound=0.1, divergence_time=0.05)
    robot.apply = lambda mode, values: robot.sent.append((mode, values))  # it never moves
    for _ in range(100):
        host.set_reference(robot.t, [0.5] + [0.0] * 5, [0.0] * 6)
        host.step()
        robot.advance()
        if host.fault:
            break
    assert host.fault and 'diverged' in host.fault and robot.stops == 1
    assert reports[-1] == ('fault', host.fault) and not host.tracking
    assert not host.set_reference(robot.t, [0.1] * 6, [0.0] * 6) and not host.active
    host.clear_fault()
    assert host.fault is None and host.loop.fault is None
    assert host.set_reference(robot.t, [0.1] * 6, [0.0] * 6)


def test_the_watch_latches_an_overspeed_whatever_commands_the_arm():
    robot = FakeRobot()
    host, reports = host_on(robot, speed_envelope=1.5)
    assert host.watch(np.full(6, 1.4)) == '' and host.fault is None
    robot.dq = np.array([0.0] * 5 + [2.0])  # a direct command, not the loop, drives it
    assert 'overspeed: joint 6' in host.watch(robot.dq, ahead=False)
    assert robot.stops == 1 and reports == [('fault', host.fault)]
    assert host.watch(robot.dq) == ''  # latched once


def test_a_direct_command_takes_over_and_drops_a_waiting_reference_unless_kept():
    robot = FakeRobot()
    host, _ = host_on(robot)
    host.set_reference(robot.t, [0.1] * 6, [0.0] * 6)
    host.release(keep_pending=True)
    assert host.pending
    host.release()
    assert not host.pending and not host.step() and not robot.sent
    host.set_reference(robot.t, [0.1] * 6, [0.0] * 6)
    host.step()
    host.release()
    assert not host.tracking and not host.step()


def test_bad_references_are_refused_with_a_value_error():
    host, _ = host_on(FakeRobot())
    with pytest.raises(ValueError):
        host.set_reference(0.0, [0.1] * 5, [0.0] * 6)
    with pytest.raises(ValueError):
        host.set_reference(0.0, [0.1] * 6, [float('nan')] * 6)
    assert not host.pending


def test_the_step_record_keeps_each_step_and_logs_it(tmp_path):
    robot = FakeRobot()
    path = tmp_path / 'steps.csv'
    host, _ = host_on(robot, 'torque', steps=StepRecord(str(path)))
    host.set_reference(robot.t, [0.0] * 6, [0.0] * 6)
    run(host, robot, 0.02)
    host.close()
    rows = path.read_text().splitlines()
    assert rows[0].split(',') == list(StepRecord.COLUMNS) and len(rows) == 11
    assert rows[-1].endswith(',torque,tracking')
    figures = host.figures()
    assert figures['step_state_age_ms_max'] == 0.0 and figures['step_compute_ms_max'] > 0


def test_the_simulated_arm_is_a_robot():
    from vcs_ibvs.arm.sim_robot import ArmSimRobot
    assert isinstance(FakeRobot(), Robot)
    sim = ArmSim(Q0)
    robot = ArmSimRobot(sim, 10.0)
    assert isinstance(robot, Robot)
    state = robot.read()
    assert state.t == sim.t and np.allclose(state.q, Q0) and state.age == 0.0
    robot.apply('velocity', [0.1] * 6)
    assert sim.mode == 'velocity' and np.allclose(sim.command, 0.1)
    robot.apply('torque', [0.2] * 6)
    assert sim.mode == 'torque' and np.allclose(sim.command, 0.2)
    robot.stop()
    assert sim.mode == 'stop' and sim.deceleration == 10.0
