"""The closed loop in lockstep (no DDS): arm simulator + renderer + tracker + composite + law."""

import numpy as np
import pytest
from vcs_ibvs.arm.scene import load_scene
from vcs_ibvs.core.joint_loop_settings import JointLoopSettings
from vcs_ibvs.sim.closed_loop import (ClosedLoop, goal_pose, GoalPoses, LoopConfig, moving_path,
                                      summary)
from vcs_ibvs.studies.closed_loop import gravity_error
from vcs_ibvs.studies.supervisor_figures import hold_adaptation

pytestmark = pytest.mark.unit


@pytest.fixture(scope='module')
def scene():
    return load_scene()


def check_commands(log, loop, mode):
    """Every command finite and within the limits (velocity or torque)."""
    assert np.all(np.isfinite(log.command))
    servo, joint = loop.servo.settings, loop.joint_loop.settings
    if mode == 'velocity':
        assert np.all(np.abs(log.command) <= servo.max_velocity + 1e-9)
        # the visual loop's steps at 100 Hz, extrapolated at 500 Hz in between
        step = np.abs(np.diff(log.command, axis=0)).max(axis=0)
        assert np.all(step <= servo.max_acceleration * 0.01 + 1e-9)
    else:
        assert np.all(np.abs(log.command) <= joint.max_torque + 1e-9)


@pytest.mark.slow
@pytest.mark.parametrize('mode', ['velocity', 'torque'])
def test_rendered_closed_loop_reaches_the_target_with_the_offset(scene, mode):
    config = LoopConfig(mode=mode, seconds=10.0, render=True)
    loop = ClosedLoop(config, scene)
    log = loop.run()
    s = summary(log)
    assert s['initial_position_px'] > 100 and s['initial_orientation_deg'] > 20
    assert s['final_position_px'] < 1.0 and s['final_orientation_deg'] < 0.5
    assert s['converged_s'] < 10.0
    assert s['final_cartesian_mm'] < 2.0 and s['final_cartesian_deg'] < 0.5
    assert s['detection_rate'] > 0.95
    check_commands(log, loop, mode)


def test_the_goal_pose_has_the_desired_visual_pose(scene):
    loop = ClosedLoop(LoopConfig(render=False), scene)
    cam, target = loop.camera, scene.target_marker(0.0)
    R, t = goal_pose(cam, target, scene.desired_offset_px)
    goal = cam.visual_pose_of_corners(type(target)(1, target.side, R, t).corners()
                                      - cam.origin_in_left)
    want = cam.visual_pose_of_corners(target.corners() - cam.origin_in_left)
    assert np.allclose(goal.position, want.position + scene.desired_offset_px, atol=1e-6)
    assert np.allclose(goal.rotation, want.rotation, atol=1e-8)
    assert not np.allclose(R, target.R, atol=1e-3)  # R_s depends on the position too
    goals = GoalPoses(cam, scene.desired_offset_px)
    first = goals(target)
    assert goals(target) is first and np.allclose(first[1], t)
    moved = type(target)(target.marker_id, target.side, target.R, target.t + [0.01, 0, 0])
    assert not np.allclose(goals(moved)[1], t)


def adapted_run(scene, gamma):
    config = LoopConfig(mode='torque', seconds=6.0, render=False, payload=(1.5, [0, 0, 0.05]),
                        theta_scale=0.8, joint=JointLoopSettings(gamma=gamma))
    loop = ClosedLoop(config, scene)
    log = loop.run()
    joint = np.linalg.norm(log.dq - log.reference, axis=1)[log.t > 1.0]
    visual = np.linalg.norm(log.visual_error[:, :3], axis=1)[log.frame_t > 2.0]
    return (np.sqrt(np.mean(joint ** 2)), np.sqrt(np.mean(visual ** 2)), loop.joint_loop.theta,
            log)


@pytest.mark.slow
def test_adaptation_beats_fixed_wrong_parameters(scene):
    """1.5 kg payload and 20 % wrong link parameters: Gamma > 0 tracks better than Gamma = 0."""
    fixed_joint, fixed_visual, theta_fixed, _ = adapted_run(scene, 0.0)
    joint, visual, theta, log = adapted_run(scene, 2.0)
    assert joint < 0.2 * fixed_joint          # S_q = dq - dq_r, RMS after 1 s
    assert visual < 0.7 * fixed_visual        # visual position error, RMS after 2 s
    assert not np.allclose(theta, theta_fixed)
    assert summary(log)['final_position_px'] < 1.0


@pytest.mark.slow
def test_moving_target_is_tracked(scene):
    """Fig. 6 style: the target moves on a lissajous path from t = 8 s; RMS error bounded."""
    config = LoopConfig(mode='velocity', seconds=20.0, render=True)
    log = ClosedLoop(config, moving_path(scene)).run()
    s = summary(log, settle_from=9.0)
    assert np.ptp(log.visual_error[log.frame_t > 9.0, 0]) < 5  # it follows the moving goal
    assert s['rms_position_px'] < 1.5 and s['rms_orientation_deg'] < 0.5
    assert s['detection_rate'] > 0.95


@pytest.mark.parametrize('mode', ['velocity', 'torque'])
def test_camera_unplugged_holds_and_stops_the_arm(scene, mode):
    config = LoopConfig(mode=mode, seconds=1.5, render=False)
    loop = ClosedLoop(config, scene)
    loop.run()
    assert np.abs(loop.sim.dq).max() > 0.05  # moving
    servo, joint, sim = loop.servo, loop.joint_loop, loop.sim
    apply = sim.set_velocity if mode == 'velocity' else sim.set_torque
    t = sim.t
    for k in range(1000):  # 2 s at 500 Hz with no visual data
        if k % 5 == 0:
            ref = servo.tick(t, sim.q, sim.dq)
            joint.set_reference(t, ref.values, ref.ddq_r, ref.stamp)
        apply(joint.step(t, sim.q, sim.dq).values)
        sim.step()
        sim.step()
        t += 0.002
    assert ref.state == 'hold' and 'stale' in ref.reason
    assert np.all(ref.values == 0) and np.abs(sim.dq).max() < 1e-3


@pytest.mark.parametrize('mode', ['velocity', 'torque'])
def test_the_visual_loop_dies_and_the_joint_loop_stops_the_arm(scene, mode):
    """No reference at all after 1.5 s (the controller process killed): a ramp, then rest."""
    config = LoopConfig(mode=mode, seconds=1.5, render=False)
    loop = ClosedLoop(config, scene)
    loop.run()
    assert np.abs(loop.sim.dq).max() > 0.05  # moving
    joint, sim = loop.joint_loop, loop.sim
    apply = sim.set_velocity if mode == 'velocity' else sim.set_torque
    t, states = sim.t, []
    for _ in range(1000):
        cmd = joint.step(t, sim.q, sim.dq)
        apply(cmd.values)
        states.append(cmd.state)
        sim.step()
        sim.step()
        t += 0.002
    assert 'stopping' in states and states[-1] == 'holding'
    assert np.all(cmd.dq_r == 0) and np.abs(sim.dq).max() < 1e-3


@pytest.mark.slow
def test_theta_does_not_adapt_on_the_visual_loops_hold(scene):
    """
    Camera unplugged at 1.5 s: Theta does not adapt on the visual loop's hold.

    The hold is a ramp to zero, which the joint loop tracks; it is no servoing reference to
    learn from.
    """
    assert hold_adaptation(True, scene) == 0.0
    assert hold_adaptation(False, scene) > 1e-3   # the old joint loop, every reference alike


@pytest.mark.slow
def test_the_friction_the_arm_leaves_is_fed_forward(scene):
    """Wrist 3 (K_d = 1) against its 0.16 N m: fed forward, it stalls far less at the goal."""
    runs = {}
    for fed in (False, True):
        loop = ClosedLoop(LoopConfig(mode='torque', seconds=6.0, render=False,
                                     friction_feedforward=fed), scene)
        log = loop.run()
        runs[fed] = abs(log.dq[-1, 5] - log.reference[-1, 5])
        assert summary(log)['final_position_px'] < 1.0
    assert runs[False] > 0.1     # stuck, the reference carries |S_q| = Coulomb / K_d
    assert runs[True] < 0.3 * runs[False]


@pytest.mark.slow
def test_adaptation_keeps_the_gravity_estimate_without_a_payload(scene):
    """
    Gamma = 2, no payload, 8 s of torque: the gravity estimate stays within 0.02 N m.

    Exact Theta_0: Theta's inertial part stays inside its box and the gravity estimate at the
    goal within 0.02 N m of the truth on every joint.

    It drifted 0.10-0.16 N m (shoulder lift, wrist 1, wrist 3) while the arm's Coulomb
    friction met the shoulder, elbow and wrist 1 through M_ii alone and joints held by their
    static friction at the goal kept adapting.
    """
    loop = ClosedLoop(LoopConfig(mode='torque', seconds=8.0, render=False,
                                 joint=JointLoopSettings(gamma=2.0)), scene)
    log = loop.run()
    joint = loop.joint_loop
    inside = (joint.theta > joint.theta_low) & (joint.theta < joint.theta_high)
    assert summary(log)['final_position_px'] < 1.0
    assert inside[:joint.inertial].all()
    assert np.abs(gravity_error(loop)).max() < 0.02
    assert np.abs(joint.theta - joint.theta0).max() > 1e-4   # it did adapt


@pytest.mark.slow
def test_a_light_joint_against_the_stand_ins_friction_comes_to_rest_on_its_reference(scene):
    """
    Wrist 3 against the stand-in's friction comes to rest: |S_q| at the goal < 0.01 rad/s.

    Wrist 3 (K_d = 1) against the UR stand-in's whole 0.8 N m of Coulomb friction (ur_rtde's
    directTorque cancels none), fed forward: |S_q| at the goal < 0.01 rad/s (0.044 at the arm's
    0.16 N m with the feed-forward's old tanh width, 0.05 rad/s).
    """
    loop = ClosedLoop(LoopConfig(mode='torque', seconds=6.0, render=False,
                                 friction_compensation=(0.0, 0.0)), scene)
    log = loop.run()
    assert summary(log)['final_position_px'] < 1.0
    assert abs(log.dq[-1, 5] - log.reference[-1, 5]) < 0.01
