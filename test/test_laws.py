"""Kinematic P-laws of Sec. IV-A on small motions: each converges at the rate it promises."""

from conftest import marker_corners, rig_path, valid_poses
import numpy as np
import pytest
from vcs_ibvs.core.composite import VirtualCompositeCamera
from vcs_ibvs.core.laws import (ClassicalLaw, CompositeLaw, condition_number, PBVSLaw,
                                StereoObservation)
from vcs_ibvs.core.pbvs import fit_pose, square_marker_model
from vcs_ibvs.core.rotations import exp_so3
from vcs_ibvs.core.validation import SingularConfigurationError
from vcs_ibvs.sim.kinematic_sim import observe, Settings, simulate

pytestmark = pytest.mark.unit

MODEL = square_marker_model(0.1)


def run_servo(law, camera, start, goal, dt, t_max, tolerance=(1e-3, np.radians(0.5))):
    """Servo one marker; return the batch result of a batch of one, with its history."""
    settings = Settings(dt=dt, t_max=t_max, tolerance=tolerance or (0.0, 0.0),
                        stop_on_convergence=tolerance is not None, stall_time=np.inf)
    batch = (lambda pose: (pose[0][None], np.asarray(pose[1])[None]))
    return simulate(law, camera.rig, camera.origin_in_left, MODEL, batch(start), batch(goal),
                    settings, record=True)


def laws_for(camera):
    rig, o = camera.rig, camera.origin_in_left
    return {
        'composite_exact_axis_angle': CompositeLaw(camera, 1.0, 'exact', 'axis_angle'),
        'composite_exact_zyz': CompositeLaw(camera, 1.0, 'exact', 'zyz'),
        'classical_mean_matrix': ClassicalLaw(rig, o, 1.0, 'mean_matrix'),
        'classical_mean_pinv': ClassicalLaw(rig, o, 1.0, 'mean_pinv'),
        'pbvs': PBVSLaw(rig, o, MODEL, 1.0),
    }


def small_motion(camera, seed):
    rng = np.random.default_rng(seed)
    R, t = valid_poses(camera, rng, 1, spread=0.15, tilt=0.4)[0]
    goal = (exp_so3(rng.normal(size=3) * 0.1) @ R, t + rng.normal(size=3) * 0.02)
    return (R, t), goal


@pytest.mark.slow
@pytest.mark.parametrize('name', ['paper', 'verged'])
def test_every_law_converges_on_a_small_motion(name):
    camera = VirtualCompositeCamera.from_yaml(rig_path(name))
    start, goal = small_motion(camera, 40)
    for label, law in laws_for(camera).items():
        run = run_servo(law, camera, start, goal, dt=0.02, t_max=8.0, tolerance=(1e-4, 1e-3))
        assert run.outcome[0] == 'converged', (label, run.reason)
        assert run.t_converged[0] < 8.0, label


@pytest.mark.slow
@pytest.mark.parametrize('name', ['paper', 'verged'])
def test_paper_eq12_converges_slower_than_the_exact_jacobian(name):
    camera = VirtualCompositeCamera.from_yaml(rig_path(name))
    start, goal = small_motion(camera, 40)
    final = {}
    for mode in ('paper', 'exact'):
        law = CompositeLaw(camera, 1.0, mode, 'axis_angle')
        run = run_servo(law, camera, start, goal, dt=0.02, t_max=8.0, tolerance=None)
        rot = np.linalg.norm(np.concatenate(run.history['cartesian_error'])[:, 3:], axis=1)
        assert run.outcome[0] == 'timeout' and rot[-1] < 0.2 * rot[0], mode
        final[mode] = rot[-1]
    # eq. (12) is a constant diagonal guess of dw_s/dw: the true map is far from it
    assert final['paper'] > 10 * final['exact']


@pytest.mark.slow
def test_exact_composite_error_decays_exponentially(composite):
    start, goal = small_motion(composite, 41)
    law = CompositeLaw(composite, gain=2.0, angular_jacobian='exact',
                       orientation_error='axis_angle')
    run = run_servo(law, composite, start, goal, dt=0.001, t_max=0.5, tolerance=None)
    e = np.linalg.norm(np.concatenate(run.history['law_error']), axis=1)
    # de/dt = -lambda e in visual space: after 0.5 s the error is exp(-1) of the start
    assert e[-1] / e[0] == pytest.approx(np.exp(-1.0), rel=2e-3)


def test_pbvs_moves_the_center_on_a_straight_line():
    camera = VirtualCompositeCamera.from_yaml(rig_path('paper'))
    start, goal = small_motion(camera, 42)
    law = PBVSLaw(camera.rig, camera.origin_in_left, MODEL, gain=1.0)
    law.set_desired(observe(camera.rig, camera.origin_in_left, marker_corners(*goal)))
    u = law.command(observe(camera.rig, camera.origin_in_left, marker_corners(*start)))
    direction = goal[1] - start[1]
    assert np.allclose(u[:3], direction, atol=1e-9)


def test_fit_pose_recovers_a_pose():
    rng = np.random.default_rng(43)
    R, t = exp_so3(rng.normal(size=3)), rng.normal(size=3)
    R_fit, t_fit = fit_pose(MODEL, MODEL @ R.T + t)
    assert np.allclose(R_fit, R, atol=1e-12) and np.allclose(t_fit, t, atol=1e-12)
    with pytest.raises(ValueError, match='collinear'):
        fit_pose(np.eye(3) * [1, 0, 0], np.eye(3) * [1, 0, 0])


def test_laws_refuse_bad_use():
    camera = VirtualCompositeCamera.from_yaml(rig_path('paper'))
    law = CompositeLaw(camera)
    obs = StereoObservation(np.zeros((4, 2)), np.zeros((4, 2)))
    with pytest.raises(RuntimeError, match='set_desired'):
        law.command(obs)
    with pytest.raises(ValueError, match='angular_jacobian'):
        CompositeLaw(camera, angular_jacobian='printed')
    with pytest.raises(ValueError, match='orientation_error'):
        CompositeLaw(camera, orientation_error='quaternion')
    with pytest.raises(ValueError, match='gain'):
        CompositeLaw(camera, gain=-1.0)
    with pytest.raises(ValueError, match='inverse'):
        ClassicalLaw(camera.rig, camera.origin_in_left, inverse='transpose')
    with pytest.raises(ValueError, match='observation.left'):
        StereoObservation(np.zeros((4, 3)), np.zeros((4, 2)))


def test_servo_reports_a_field_of_view_loss():
    camera = VirtualCompositeCamera.from_yaml(rig_path('paper'))
    start, _ = small_motion(camera, 44)
    goal = (start[0], start[1] + [0.6, 0.0, 0.0])  # far outside the left image
    law = PBVSLaw(camera.rig, camera.origin_in_left, MODEL)
    run = run_servo(law, camera, start, goal, dt=0.05, t_max=5.0)
    pos = np.linalg.norm(np.concatenate(run.history['cartesian_error'])[:, :3], axis=1)
    assert run.outcome[0] == 'fov' and pos[-1] < pos[0]


def test_mean_pinv_refuses_a_near_singular_matrix():
    camera = VirtualCompositeCamera.from_yaml(rig_path('paper'))
    start, goal = small_motion(camera, 45)
    law = ClassicalLaw(camera.rig, camera.origin_in_left, inverse='mean_pinv',
                       max_condition=1.0)
    law.set_desired(observe(camera.rig, camera.origin_in_left, marker_corners(*goal)))
    with pytest.raises(SingularConfigurationError, match='condition number'):
        law.command(observe(camera.rig, camera.origin_in_left, marker_corners(*start)))


def test_near_singular_jacobian_is_refused():
    camera = VirtualCompositeCamera.from_yaml(rig_path('paper'))
    law = CompositeLaw(camera, max_condition=10.0)
    with pytest.raises(SingularConfigurationError, match='condition number'):
        law.checked_solve(np.diag([1.0, 1.0, 1e-3]), np.ones(3))
    assert condition_number(np.diag([2.0, 1.0, 0.0])) == float('inf')
