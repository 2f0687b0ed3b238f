"""The visual loop's laws behind one interface: the registry, the tasks, each law converging."""

import numpy as np
import pytest
from vcs_ibvs.arm.scene import load_scene
from vcs_ibvs.core.composite import VirtualCompositeCamera
from vcs_ibvs.core.rotations import exp_so3, log_so3
from vcs_ibvs.core.servo import VisualServo
from vcs_ibvs.core.sliding_mode import SlidingModeLaw
from vcs_ibvs.core.visual_laws import LawOptions, LAWS, make_law
from vcs_ibvs.core.visual_laws.base import goal_corners
from vcs_ibvs.core.visual_laws.composite import CompositeSlidingMode
from vcs_ibvs.sim.closed_loop import ClosedLoop, LoopConfig, summary

pytestmark = pytest.mark.unit


@pytest.fixture(scope='module')
def camera():
    return VirtualCompositeCamera.from_yaml(load_scene().rig_file)


def square(camera, R, t, side=0.1):
    h = side / 2
    corners = np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])
    return corners @ R.T + t - camera.origin_in_left


def test_the_registry_builds_each_law_by_its_name(camera):
    assert list(LAWS) == ['composite_sosm', 'composite_p', 'classical', 'pbvs']
    for name in LAWS:
        law = make_law(name, LawOptions(camera=camera))
        assert law.name == name and law.needs_features == (name in ('classical', 'pbvs'))
    with pytest.raises(ValueError, match='not one of'):
        make_law('ibvs')
    with pytest.raises(ValueError, match='rig'):
        make_law('classical')   # the corners need the rig
    with pytest.raises(ValueError, match='interaction'):
        make_law('classical', LawOptions(camera=camera, interaction='median'))


def test_the_default_law_is_eq_18_to_20(camera):
    servo = VisualServo(load_scene().robot(), np.eye(3))
    assert isinstance(servo.law, CompositeSlidingMode)
    assert isinstance(servo.law.sliding, SlidingModeLaw)


def test_the_goal_corners_have_the_goal_visual_pose(camera):
    """Newton places the marker at the target's visual pose plus the offset, shape kept."""
    P = square(camera, exp_so3([0.3, 2.8, 0.1]), np.array([0.1, 0.05, 1.3]))
    target = camera.visual_pose_of_corners(square(camera, exp_so3([0.2, 2.9, 0.0]),
                                                  np.array([-0.1, 0.0, 1.4])))
    X_d = target.position + [118.0, 20.0, -100.0]
    P_d = goal_corners(camera, P, X_d, target.rotation)
    pose = camera.visual_pose_of_corners(P_d)
    assert np.allclose(pose.position, X_d, atol=1e-6)
    assert np.linalg.norm(log_so3(pose.rotation @ target.rotation.T)) < 1e-8
    distances = lambda Q: np.linalg.norm(Q[:, None] - Q[None], axis=-1)  # noqa: E731
    assert np.allclose(distances(P_d), distances(P))
    again = goal_corners(camera, P + [0.01, 0.0, 0.0], X_d, target.rotation, start=P_d)
    assert np.allclose(again, P_d, atol=1e-9)   # warm-started: the same goal


def test_a_law_on_the_corners_waits_for_them():
    loop = ClosedLoop(LoopConfig(seconds=0.5, render=False, law='pbvs'))
    loop.servo.observe_features = lambda *a: None   # the corners never arrive
    loop.run()
    assert set(loop.log.state) == {'waiting'}


@pytest.mark.parametrize('law', list(LAWS))
def test_each_law_servos_the_arm_to_the_goal(law):
    """The lockstep loop, exact corners: every law within 1 px and 0.5 deg in 5 s."""
    loop = ClosedLoop(LoopConfig(seconds=5.0, render=False, law=law))
    figures = summary(loop.run())
    assert figures['initial_position_px'] > 100 and figures['initial_orientation_deg'] > 20
    assert figures['final_position_px'] < 1.0 and figures['final_orientation_deg'] < 0.5
    assert figures['converged_s'] < 4.0 and figures['servoing_fraction'] > 0.95


def test_the_classical_interaction_matrix_is_a_parameter(camera):
    """Current, desired and mean depths give the same error and different Jacobians."""
    loop = ClosedLoop(LoopConfig(seconds=0.3, render=False, law='classical'))
    loop.run()
    servo, q, dq = loop.servo, loop.sim.q, loop.sim.dq
    servo.settings.predict = False   # the error carried forward over its age goes with J
    J_robot = servo.R6 @ loop.robot.jacobian(q)
    tasks = {}
    for interaction in ('current', 'desired', 'mean'):
        servo.law = make_law('classical', LawOptions(camera=loop.camera,
                                                     interaction=interaction))
        tasks[interaction] = servo._task(loop.sim.t, J_robot, dq, servo.end_effector,
                                         servo.target)
    errors = [t.error for t in tasks.values()]
    assert all(np.allclose(e, errors[0]) for e in errors) and errors[0].shape == (16,)
    J = {k: t.jacobian for k, t in tasks.items()}
    assert not np.allclose(J['current'], J['desired'])
    assert np.allclose(J['mean'], 0.5 * (J['current'] + J['desired']))


def test_the_sliding_mode_reports_its_share_outside_the_linear_zone():
    loop = ClosedLoop(LoopConfig(seconds=3.0, render=False))
    loop.run()
    share = loop.servo.law.linear_zone_share()
    assert share.shape == (6,) and np.all((share >= 0) & (share <= 1))
    assert share[:3].max() > 0        # the position rows switch at the start
    status = loop.servo.law.status()['outside_linear_zone'].split()
    assert np.allclose([float(v) for v in status], share, atol=1e-3)


def test_stale_corners_hold_a_law_that_needs_them():
    """The features are supervised like the poses: old corners hold, and say so."""
    loop = ClosedLoop(LoopConfig(seconds=1.0, render=False, law='classical'))
    observe = loop.servo.observe_features
    loop.servo.observe_features = lambda role, stamp, *c: observe(role, min(stamp, 0.5), *c)
    loop.run()
    servo = loop.servo
    cmd = servo.tick(loop.sim.t, loop.sim.q, loop.sim.dq)
    assert cmd.state == 'hold' and 'end_effector features is stale' in cmd.reason
    assert 'servoing' in loop.log.state
