"""Eq. (17)-(20) on the Pinocchio UR5: convergence, adaptation, damping, bad input."""

import numpy as np
import pytest
from vcs_ibvs.arm.ur5 import UR5Model
from vcs_ibvs.core.joint_loop import JointLoop
from vcs_ibvs.core.joint_loop_settings import JointLoopSettings
from vcs_ibvs.core.rotations import exp_so3, log_so3
from vcs_ibvs.core.sliding_mode import damped_solve, SlidingModeGains, SlidingModeLaw

pytestmark = pytest.mark.unit

Q0 = np.array([0.1, -1.4, 1.6, -1.7, -1.5, 0.2])


@pytest.fixture(scope='module')
def ur5():
    return UR5Model()


def servo(ur5, plant, theta0, gains, seconds=3.0, dt=0.001, K_d=None, gamma=0.0):
    """
    Servo the marker pose (a stand-in visual space: W = [p, rotation]) to a goal.

    Eq. (18)-(20) give dq_r and (its backward difference) ddq_r every step; the joint loop
    of eq. (17) turns them into the torque on the plant (no gravity added by the robot).
    """
    law = SlidingModeLaw(gains)
    settings = JointLoopSettings(robot_gravity_compensation=False, gamma=gamma,
                                 max_velocity=10.0, speed_envelope=10.0,
                                 divergence_bound=100.0,
                                 **({} if K_d is None else {'K_d': K_d}))
    joint = JointLoop(ur5, settings, theta0)
    q, dq = Q0.copy(), np.zeros(6)
    R0, p0 = ur5.marker_pose(q)
    R_d, p_d = exp_so3([0.1, -0.15, 0.2]) @ R0, p0 + [0.05, -0.04, 0.03]
    errors, dq_r_prev, ddq_r = [], None, np.zeros(6)
    for k in range(int(seconds / dt)):
        R, p = ur5.marker_pose(q)
        J = ur5.jacobian(q)
        e = np.concatenate([p - p_d, log_so3(R @ R_d.T)])
        dq_r, _, _, _ = law.reference(k * dt, J, e, J @ dq)
        if dq_r_prev is not None:
            ddq_r = 0.8 * ddq_r + 0.2 * (dq_r - dq_r_prev) / dt
        dq_r_prev = dq_r
        joint.set_reference(k * dt, dq_r, ddq_r)
        tau = joint.step(k * dt, q, dq).values
        ddq = plant.forward_dynamics(q, dq, tau)
        dq = dq + ddq * dt
        q = q + dq * dt
        errors.append(np.linalg.norm(e))
    return np.array(errors), joint


def heavier(ur5, payload_kg):
    """Return a plant whose last link carries an extra point mass near the flange."""
    return UR5Model(payload=(payload_kg, [0.0, 0.0, 0.05]))


@pytest.mark.slow
def test_converges_at_the_sliding_surface_rate_with_the_exact_model(ur5):
    gains = SlidingModeGains(K_p=2.0)
    errors, _ = servo(ur5, ur5, ur5.parameters, gains)
    assert np.all(np.isfinite(errors)) and errors[-1] < 0.02 * errors[0]
    # on S_s = de/dt + K_p e = 0 the error decays like exp(-K_p t)
    rate = np.log(errors[2000] / errors[2999]) / 0.999
    assert rate == pytest.approx(2.0, rel=0.2)


@pytest.mark.slow
def test_adaptation_reduces_the_error_of_a_wrong_model(ur5):
    plant = heavier(ur5, 1.5)
    theta0 = ur5.parameters * 0.8  # 20 % wrong masses and inertias, payload unknown
    gains = SlidingModeGains(K_1=0.0, K_2=0.0, kappa=4.0)
    soft = 20.0  # K_d: soft, so the model matters
    fixed, _ = servo(ur5, plant, theta0, gains, seconds=2.0, K_d=soft, gamma=0.0)
    adapted, joint = servo(ur5, plant, theta0, gains, seconds=2.0, K_d=soft, gamma=2.0)
    window = slice(-500, None)
    assert np.mean(adapted[window]) < 0.1 * np.mean(fixed[window])
    assert not np.allclose(joint.theta[:joint.inertial], theta0)


def test_damped_solve_bounds_a_singular_jacobian():
    J = np.diag([1.0, 1.0, 1.0, 1.0, 1.0, 1e-9])
    x, cond, damped = damped_solve(J, np.ones(6), 100.0)
    assert damped and cond > 1e8 and np.abs(x).max() < 200.0
    x, cond, damped = damped_solve(np.eye(6) * 2, np.ones(6), 100.0)
    assert not damped and np.allclose(x, 0.5) and cond == pytest.approx(1.0)


def test_smooth_sign_and_bad_input(ur5):
    law = SlidingModeLaw(SlidingModeGains(sign_epsilon=0.1))
    assert law._sign(np.array([0.05]))[0] == pytest.approx(np.tanh(0.5))
    dq_r, _, _, _ = law.reference(0.0, ur5.jacobian(Q0), np.ones(6) * 0.01, np.zeros(6))
    assert np.all(np.isfinite(dq_r))
    with pytest.raises(ValueError, match='backwards'):
        law.reference(-1.0, ur5.jacobian(Q0), np.zeros(6), np.zeros(6))
    with pytest.raises(ValueError, match='non-finite'):
        law.reference(1.0, ur5.jacobian(Q0), [np.nan] * 6, np.zeros(6))
    with pytest.raises(ValueError, match='K_p'):
        SlidingModeGains(K_p=-1.0)


def test_the_integrals_do_not_grow_while_slowed_down_or_damped():
    """Eq. 19's K_1, K_2 terms would undo a slowdown; a step that shrinks them is taken."""
    e, J = np.full(6, 0.1), np.eye(6)
    weak = np.eye(6)
    weak[5, 5] = 1e-3   # condition 1000 > damping_condition
    for kwargs, J_s, why in (({'scale': 0.5}, J, 'slowdown'), ({}, weak, 'damped'),
                             ({'integrate': False}, J, 'caller')):
        law = SlidingModeLaw(SlidingModeGains(kappa=1e3))
        law.reference(0.0, J_s, e, np.zeros(6), **kwargs)
        law.reference(0.1, J_s, e, np.zeros(6), **kwargs)   # S_delta = K_p e: would grow
        assert np.all(law.state.int_S == 0) and np.all(law.state.int_sign == 0)
        assert why in law.state.frozen
    law = SlidingModeLaw(SlidingModeGains(kappa=1e3))
    law.reference(0.0, J, e, np.zeros(6))
    law.reference(0.1, J, e, np.zeros(6))
    assert np.allclose(law.state.int_S, 0.1 * 2.0 * e) and law.state.frozen == ()
    grown = law.state.int_S.copy()   # frozen, a step back towards zero is still taken
    law.reference(0.2, J, -e, np.zeros(6), scale=0.5)
    assert np.all(np.abs(law.state.int_S) < np.abs(grown))


def test_the_sign_layer_is_per_row_so_the_rotation_rows_can_slide():
    """px/s and rad/s rows: with 0.01 on them a 0.05 rad/s surface saturates tanh."""
    eps = np.broadcast_to(SlidingModeGains().sign_epsilon, (6,))
    assert np.all(eps == 0.5)  # the default: robust to late images (see the README)
    gains = SlidingModeGains(sign_epsilon=[0.5, 0.5, 0.5, 0.01, 0.01, 0.01])
    law = SlidingModeLaw(gains)
    sign = law._sign(np.array([20.0, -20.0, 20.0, 0.05, -0.05, 0.05]))  # px/s, rad/s
    assert np.all(np.abs(sign) > 0.95)   # old (0.5 on every row): 0.1 on the rotation rows
    law = SlidingModeLaw(SlidingModeGains(sign_epsilon=[0.5, 0.5, 0.5, 0.0, 0.1, 0.1]))
    assert law._sign(np.array([0, 0, 0, 1e-9, 0.05, 0]))[3:5] == pytest.approx(
        [1.0, np.tanh(0.5)])
    with pytest.raises(ValueError, match='sign_epsilon'):
        SlidingModeGains(sign_epsilon=[0.5, 0.5, 0.5, -0.1, 0.1, 0.1])


def test_adaptive_K_p_is_vpAdaptiveGains_lambda():
    gains = SlidingModeGains(K_p_adaptive=(6.0, 2.0, 20.0))
    assert gains.proportional(0.0) == pytest.approx(np.full(6, 6.0))
    assert gains.proportional(1e3) == pytest.approx(np.full(6, 2.0))
    h = 1e-7
    assert (gains.proportional(h)[0] - 6.0) / h == pytest.approx(-20.0, rel=1e-4)
    assert np.all(SlidingModeGains().proportional(5.0) == 2.0)   # off: the constant K_p
    law = SlidingModeLaw(gains)
    e = np.array([0.0, 0.0, 0.0, 0.01, 0.0, 0.0])
    law.reference(0.0, np.eye(6), e, np.zeros(6))
    x = np.linalg.norm(e) / np.sqrt(3.0)   # the rotation block over its norm
    assert law.state.K_p == pytest.approx(gains.proportional(x))
    for bad in ((2.0, 6.0, 20.0), (6.0, 0.0, 20.0), (6.0, 2.0, 0.0), (6.0, 2.0)):
        with pytest.raises(ValueError, match='K_p_adaptive'):
            SlidingModeGains(K_p_adaptive=bad)
