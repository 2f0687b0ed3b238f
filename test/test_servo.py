"""The visual servo (the outer loop): task error, limits, holds with reasons, no bad reference."""

import re

import numpy as np
import pytest
import rclpy
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from vcs_ibvs.arm.scene import load_scene
from vcs_ibvs.arm.ur5 import JOINT_NAMES
from vcs_ibvs.core.composite import VirtualCompositeCamera
from vcs_ibvs.core.rotations import exp_so3
from vcs_ibvs.core.servo import braking_speed, ServoSettings, VisualServo
from vcs_ibvs.core.sliding_mode import condition, equilibrate, SlidingModeGains
from vcs_ibvs.io import ros
from vcs_ibvs.nodes.sim_bringup import Lockstep
from vcs_ibvs.nodes.visual_servo_controller import VisualServoControllerNode
from vcs_ibvs.sim.closed_loop import ClosedLoop, LoopConfig, summary
from vcs_ibvs.studies.supervisor_figures import (braked, integral_size, joint_limit, recorded,
                                                 rotation_rate_error, slowdown_run, weak_arm)

pytestmark = pytest.mark.unit


@pytest.fixture(scope='module')
def scene():
    return load_scene()


def make(scene, mode='velocity', gravity_compensation=True, theta_scale=1.0, **settings):
    loop = ClosedLoop(LoopConfig(mode=mode, render=False, theta_scale=theta_scale,
                                 gravity_compensation=gravity_compensation,
                                 settings=ServoSettings(**settings)), scene)
    return loop


def feed(loop, t, q=None):
    """Give the servo exact visual poses of the arm at ``q`` and the target, stamped ``t``."""
    cam = loop.camera
    q = loop.sim.q if q is None else q
    ee = scene_marker = loop.scene.end_effector_marker(loop.robot, q)
    target = loop.scene.target_marker(t)
    origin = cam.origin_in_left
    pose = cam.visual_pose_of_corners(ee.corners() - origin)
    loop.servo.observe_end_effector(t, pose.position, pose.rotation, cam.jacobian(pose))
    tpose = cam.visual_pose_of_corners(target.corners() - origin)
    loop.servo.observe_target(t, tpose.position, tpose.rotation)
    return scene_marker


def test_the_first_command_points_down_the_error(scene):
    loop = make(scene, gains={'K_1': 0.0, 'K_2': 0.0, 'kappa': 1e3}, max_acceleration=1e6)
    feed(loop, 0.0)
    q = loop.sim.q
    loop.servo.tick(0.0, q, np.zeros(6))
    cmd = loop.servo.tick(0.002, q, np.zeros(6))
    assert cmd.state == 'servoing' and cmd.reason == 'servoing'
    J_s = loop.servo.end_effector.jacobian @ loop.servo.R6 @ loop.robot.jacobian(q)
    # P-law direction once S_sd has decayed: J_s dq_r = -K_p dW (before limits)
    expected = -2.0 * cmd.error
    got = J_s @ cmd.values
    if 'velocity' in cmd.limited:
        got = got * np.max(np.abs(np.linalg.solve(J_s, expected)) / 1.0)
    assert np.allclose(got / np.linalg.norm(got), expected / np.linalg.norm(expected),
                       atol=1e-3)
    assert cmd.error[:3] == pytest.approx(
        loop.servo.end_effector.position - loop.servo.target.position
        - scene.desired_offset_px)


def test_holds_with_a_reason(scene):
    loop = make(scene)
    servo, q = loop.servo, loop.sim.q
    cmd = servo.tick(0.0, q, np.zeros(6))
    assert cmd.state == 'waiting' and 'end_effector and target' in cmd.reason
    feed(loop, 0.0)
    assert servo.tick(0.05, q, np.zeros(6)).state == 'servoing'
    cmd = servo.tick(0.2, q, np.zeros(6))  # 200 ms after the last images
    assert cmd.state == 'hold' and 'end_effector visual pose is stale (200 ms' in cmd.reason
    feed(loop, 0.2)
    servo.set_enabled(False)
    assert servo.tick(0.21, q, np.zeros(6)).reason == 'disabled by the enable service'
    servo.set_enabled(True)
    for bad_q in (np.full(6, np.nan), np.zeros(5)):
        cmd = servo.tick(0.22, bad_q, np.zeros(6))
        assert cmd.state == 'hold' and 'joint state invalid' in cmd.reason
        assert np.all(np.isfinite(cmd.values)) and np.all(np.isfinite(cmd.ddq_r))


def test_a_hold_ramps_the_reference_to_zero_with_its_rate(scene):
    loop = make(scene, gains={'K_1': 0.0, 'K_2': 0.0, 'kappa': 1e3})
    servo, q = loop.servo, loop.sim.q
    for k in range(20):  # servo for 40 ms: a reference builds up
        feed(loop, 0.002 * k)
        cmd = servo.tick(0.002 * k, q, np.zeros(6))
    assert cmd.state == 'servoing' and np.abs(cmd.values).max() > 0.05
    assert cmd.stamp == pytest.approx(0.038)
    moving = cmd.values
    cmd = servo.tick(0.2, q, np.zeros(6))  # stale: hold, ramped at 4 rad/s^2
    assert cmd.state == 'hold' and cmd.dq_r is None
    # one nominal period's step after the 162 ms gap: no jerk however late the tick
    assert np.allclose(np.abs(cmd.values), np.maximum(np.abs(moving) - 4.0 * 0.01, 0))
    assert np.all(np.sign(cmd.ddq_r[cmd.values != 0]) == -np.sign(moving[cmd.values != 0]))


def test_bad_visual_data_is_refused(scene):
    loop = make(scene)
    servo = loop.servo
    with pytest.raises(ValueError, match='non-finite'):
        servo.observe_end_effector(0.0, [np.nan, 0, 0], np.eye(3), np.eye(6))
    with pytest.raises(ValueError, match='non-finite'):
        servo.observe_end_effector(0.0, [0, 0, 0], np.eye(3), np.full((6, 6), np.inf))
    with pytest.raises(ValueError):
        servo.observe_target(0.0, [0, 0, 0], np.ones((3, 3)))
    assert servo.end_effector is None and servo.target is None


def test_singular_jacobian_slows_down_then_stops(scene):
    loop = make(scene, condition_slowdown=10.0, condition_stop=100.0,
                max_acceleration=1e6)
    servo, q = loop.servo, loop.sim.q
    feed(loop, 0.0)
    J = servo.end_effector.jacobian.copy()
    full = servo.tick(0.0, q, np.zeros(6))
    for k, (blend, state) in enumerate(((0.0, 'servoing'), (1 - 1e-7, 'hold'))):
        J_bad = J.copy()
        J_bad[5] = (1 - blend) * J[5] + blend * J[4]  # two rows made nearly equal
        servo.observe_end_effector(0.001, servo.end_effector.position,
                                   servo.end_effector.rotation, J_bad)
        cmd = servo.tick(0.002 * (k + 1), q, np.zeros(6))
        assert cmd.state == state
    assert 'near singular' in cmd.reason and cmd.condition > 100
    assert np.all(cmd.values == 0)  # ramped to zero (at this huge acceleration limit)
    assert full.scale == 1.0


def test_slowdown_scale_is_linear_in_the_condition_number(scene):
    loop = make(scene)
    servo, q = loop.servo, loop.sim.q
    feed(loop, 0.0)
    J_s = servo.end_effector.jacobian @ servo.R6 @ loop.robot.jacobian(q)
    cond = condition(J_s)
    s = servo.settings
    servo.settings.condition_slowdown, servo.settings.condition_stop = cond / 2, cond * 1.5
    cmd = servo.tick(0.0, q, np.zeros(6))
    assert cmd.scale == pytest.approx((s.condition_stop - cond)
                                      / (s.condition_stop - s.condition_slowdown))
    assert 'slowing down' in cmd.reason


def test_condition_number_ignores_units_but_not_a_weak_row():
    J = exp_so3([0.1, 0.2, 0.3])
    J6 = np.block([[600 * J, np.zeros((3, 3))], [np.zeros((3, 3)), J]])
    assert condition(J6) == pytest.approx(1.0) and np.linalg.cond(J6) > 500
    J6[5] *= 1e-6
    assert condition(J6) > 1e5
    D, _ = equilibrate(np.zeros((6, 6)))
    assert np.all(D == 0)


def test_velocity_limit_keeps_the_direction(scene):
    loop = make(scene, max_velocity=0.05, max_acceleration=1e6,
                gains={'K_1': 0.0, 'K_2': 0.0, 'kappa': 1e3})
    feed(loop, 0.0)
    q = loop.sim.q
    loop.servo.tick(0.0, q, np.zeros(6))
    cmd = loop.servo.tick(0.002, q, np.zeros(6))
    assert 'velocity' in cmd.limited and np.abs(cmd.values).max() == pytest.approx(0.05)


def test_a_joint_at_its_limit_stops_and_the_others_go_on(scene):
    """The braking bound, not a hold: the joint that would cross stops, the state stays."""
    loop = make(scene)
    feed(loop, 0.0)
    q = loop.sim.q.copy()
    loop.servo.tick(0.0, q, np.zeros(6))
    cmd = loop.servo.tick(0.01, q, np.zeros(6))
    j = int(np.argmax(np.abs(cmd.dq_r)))
    m = loop.servo.settings.joint_limit_margin
    if cmd.dq_r[j] > 0:  # the limit moved to where the joint is, less the margin
        loop.robot.upper[j] = q[j] + m
    else:
        loop.robot.lower[j] = q[j] - m
    cmd = loop.servo.tick(0.02, q, np.zeros(6))
    assert cmd.state == 'servoing' and 'position' in cmd.limited
    assert f'joint {j + 1} at its position limit' in cmd.reason
    assert cmd.values[j] == 0.0 and np.count_nonzero(cmd.values) == 5


def test_the_braking_speed_stops_within_the_distance_left():
    a, T = 4.0, 0.01
    d = np.array([0.0, 0.001, 0.02, 0.125, 1.0, -0.1])
    v = braking_speed(d, a, T)
    assert v[0] == 0.0 and v[-1] == 0.0
    assert np.allclose(v ** 2 / (2 * a) + v * T, np.maximum(d, 0))
    assert np.all(v < np.sqrt(2 * a * np.maximum(d, 0)) + 1e-12)  # the continuous bound


@pytest.mark.slow
@pytest.mark.parametrize('mode', ['velocity', 'torque'])
def test_a_joint_driven_into_its_limit_at_full_speed_stops_before_it(scene, mode):
    """Elbow limit put where the elbow passes at ~0.95 rad/s: stop before, never beyond it."""
    f = joint_limit(mode, scene)
    assert f['speed'] > 0.9                 # full speed on the way there
    assert -0.03 < f['beyond'] < 0.0        # old: 0.10 rad beyond it
    assert f['changes'] <= 1                # waiting -> servoing, no flip-flop (old: 49, 138)
    # at it, or (torque: held by its static friction 0.02 rad short, the braking reference
    # 0.002 rad/s) still braking for it
    assert re.search('joint 3 (at|braking for) its position limit', f['reason']), f['reason']


def test_after_a_gap_the_reference_steps_by_one_period_at_most(scene):
    """A 90 ms gap between ticks: the rate limit does not allow a 0.36 rad/s step."""
    loop = make(scene)
    servo, q = loop.servo, loop.sim.q
    feed(loop, 0.0)
    first = servo.tick(0.0, q, np.zeros(6))
    feed(loop, 0.09)
    cmd = servo.tick(0.09, q, np.zeros(6))
    assert cmd.state == 'servoing' and 'acceleration' in cmd.limited
    step = np.abs(cmd.values - first.values).max()
    assert step == pytest.approx(4.0 * 0.01)   # the nominal period, 100 Hz


def test_time_going_backwards_resets_and_holds(scene):
    """A restarted simulator under use_sim_time: fresh data on the new time line, no raise."""
    loop = make(scene)
    servo, q = loop.servo, loop.sim.q
    for t in (10.0, 10.01, 10.02):
        feed(loop, t)
        cmd = servo.tick(t, q, np.zeros(6))
    assert cmd.state == 'servoing'
    feed(loop, 1.0)
    cmd = servo.tick(1.0, q, np.zeros(6))
    assert cmd.state == 'hold' and 'time went backwards by 9.02 s' in cmd.reason
    assert np.all(np.isfinite(cmd.values)) and np.all(np.isfinite(cmd.ddq_r))
    feed(loop, 1.01)
    assert servo.tick(1.01, q, np.zeros(6)).state == 'servoing'
    # stale data of the old time line are dropped, not taken as fresh
    feed(loop, 20.0)
    cmd = servo.tick(2.0, q, np.zeros(6))
    assert cmd.state == 'hold' and 'in the future' in cmd.reason


@pytest.mark.ros
def test_the_controller_node_survives_time_going_backwards(scene):
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = VisualServoControllerNode(  # the test ticks itself, after all the inputs
        context=ctx, start_parameter_services=False,
        parameter_overrides=[Parameter('tick_on_visual_pose', value=False),
                             Parameter('start_enabled', value=True)])
    clock = Lockstep([node], ctx, start_ns=100_000_000_000)
    try:
        def tick():
            stamp = clock.t_ns
            js = JointState(name=list(JOINT_NAMES), position=list(scene.initial_positions),
                            velocity=[0.0] * 6)
            js.header.stamp = ros.from_ns(stamp)
            node._on_joints(js)
            cam = VirtualCompositeCamera.from_yaml(scene.rig_file)
            origin = cam.origin_in_left
            ee = scene.end_effector_marker(node.servo.model, scene.initial_positions)
            pose = cam.visual_pose_of_corners(ee.corners() - origin)
            node._on_end_effector(ros.pose_msg(stamp, 'v', pose.position, pose.rotation))
            node._on_jacobian(ros.matrix_msg(cam.jacobian(pose)))
            tpose = cam.visual_pose_of_corners(scene.target_marker(0.0).corners() - origin)
            node._on_target(ros.pose_msg(stamp, 'v', tpose.position, tpose.rotation))
            node._tick()
            clock.step()
            return node.last
        assert [tick().state for _ in range(3)][-1] == 'servoing'
        clock.t_ns = 1_000_000_000
        clock.step()
        cmd = tick()  # old: ValueError out of the timer callback, the spin died
        assert cmd.state == 'hold' and 'time went backwards' in cmd.reason
        assert tick().state == 'servoing'
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)


@pytest.mark.slow
def test_the_integrals_do_not_undo_the_slowdown_near_a_singularity():
    """
    Condition 250 (scale 0.83, damped): K_1 and K_2 must not speed the motion up again.

    A linear stand-in arm (J_s constant, one weak position row) that follows dq_r exactly:
    the time to 10 % of the error along the weak row is the same with and without K_1, K_2
    (old: 2.1 times faster with them, and a 19 % overshoot).
    """
    assert condition(weak_arm().A) == pytest.approx(250.0)
    (plain, _, _), (fast, errors, cmd) = slowdown_run(0.0), slowdown_run(1.0)
    assert errors.min() > 0                 # no overshoot
    assert fast == pytest.approx(plain, rel=0.02)
    assert cmd.scale < 1 and 'slowdown' in cmd.frozen and 'damped' in cmd.frozen


def test_the_rotation_error_rate_is_the_derivative_of_its_log():
    """d/dt log(R_s R_t^T) by central differences, at a 33 deg error, both markers turning."""
    approximate, servo = rotation_rate_error()
    assert servo < 1e-7 and approximate > 0.1   # old: the servo used w_s - w_t


@pytest.mark.slow
def test_the_integrals_do_not_wind_up_against_a_stopped_arm(scene):
    """
    Torque mode, the arm braked for 1 s while the images go on (old: |int S| 1.8 -> 38).

    The visual loop cannot tell why the arm does not follow, only that it does not: past
    ``windup_bound`` (0.5 rad/s). Braked at 1 s, the arm without the friction fed forward runs
    at 0.51 rad/s and freezes at once (|int S| 3.9); with it, its path is slower, the reference
    0.35 rad/s, which stays under the bound for 0.37 s (|int S| 20): the freeze sees a lag,
    not a stopped arm below it.
    """
    loop = ClosedLoop(LoopConfig(mode='torque', seconds=6.0, render=False,
                                 friction_feedforward=False), scene)
    braked(loop, 1.0, 2.0)
    sizes = recorded(loop, lambda cmd: (integral_size(loop)(cmd),
                                        'lag' in getattr(cmd, 'frozen', ())))
    s = summary(loop.run())
    size, lag = np.array(sizes).T
    assert size.max() < 10.0 and lag.any()
    assert s['converged_s'] < 4.5 and s['final_position_px'] < 0.1


@pytest.mark.slow
def test_adaptive_K_p_converges_faster_than_the_constant_gain(scene):
    """lambda(|e|) with lambda(0) = 6, lambda(inf) = 2 (the constant K_p), slope 20."""
    times = []
    for adaptive in (None, (6.0, 2.0, 20.0)):
        config = LoopConfig(seconds=4.0, render=False, settings=ServoSettings(
            gains=SlidingModeGains(K_p_adaptive=adaptive)))
        times.append(summary(ClosedLoop(config, scene).run())['converged_s'])
    assert times[1] < 0.7 * times[0]


def test_settings_are_validated():
    with pytest.raises(ValueError, match='max_velocity'):
        ServoSettings(max_velocity=[1.0, 1.0, 0.0, 1.0, 1.0, 1.0])
    with pytest.raises(ValueError, match='condition'):
        ServoSettings(condition_slowdown=10.0, condition_stop=5.0)
    with pytest.raises(ValueError, match='orthonormal'):
        VisualServo(load_scene().robot(), np.ones((3, 3)))


def test_visual_poses_from_the_future_are_refused(scene):
    """Clock skew: a pose stamped ahead of the controller's clock never counts as fresh."""
    loop = make(scene)
    servo, q = loop.servo, loop.sim.q
    feed(loop, 2.0)  # stamped 2 s ahead of the ticks below, then no more poses
    cmd = servo.tick(0.0, q, np.zeros(6))
    assert cmd.state == 'hold' and 'in the future' in cmd.reason
    # dropped, not kept: once the clock passes its stamp it is never servoed on (defect:
    # 2.2 s after such poses stopped arriving, the controller servoed 110 ms on them)
    states = [servo.tick(t, q, np.zeros(6)) for t in np.arange(0.01, 4.0, 0.01)]
    assert {c.state for c in states} == {'waiting'}
    assert all(np.all(c.values == 0.0) for c in states)
    # within the tolerance (a few ms of skew) a pose is used, and its age counts as zero
    stamp = 4.0 + 0.5 * servo.settings.future_tolerance_s
    feed(loop, stamp)
    assert servo.tick(4.0, q, np.zeros(6)).state == 'servoing'
    cmd = servo.tick(stamp + servo.settings.stale_s + 0.01, q, np.zeros(6))
    assert cmd.state == 'hold' and 'stale' in cmd.reason


@pytest.mark.unit
def test_a_hold_leaves_no_integral_wound_for_the_resume(scene):
    """Servo, hold (disabled), resume: eq. 19's integrals start again from zero."""
    loop = make(scene)
    servo, q = loop.servo, loop.sim.q
    for t in np.arange(0.0, 0.5, 0.01):
        feed(loop, t)
        assert servo.tick(t, q, np.zeros(6)).state == 'servoing'
    assert np.linalg.norm(servo.law.state.int_S) > 0   # the arm never moved: it grew
    servo.set_enabled(False)
    for t in np.arange(0.5, 1.0, 0.01):
        feed(loop, t)
        assert servo.tick(t, q, np.zeros(6)).state == 'disabled'
    servo.set_enabled(True)
    feed(loop, 1.0)
    first = servo.tick(1.0, q, np.zeros(6))
    assert first.state == 'servoing'
    assert np.linalg.norm(servo.law.state.int_S) < 0.02 * 1.0   # one tick's worth at most
    assert np.all(np.abs(first.values) <= servo.settings.max_acceleration * 0.01 + 1e-12)
