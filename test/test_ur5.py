"""The Pinocchio UR5: Jacobian against finite differences, regressor against RNEA."""

import numpy as np
import pytest
from vcs_ibvs.arm.ur5 import JOINT_NAMES, UR5Model
from vcs_ibvs.core.rotations import log_so3

pytestmark = pytest.mark.unit

MARKER = np.eye(4)
MARKER[:3, 3] = [0.0, 0.05, 0.08]


@pytest.fixture(scope='module')
def ur5():
    return UR5Model(MARKER)


def states(seed, n=10):
    rng = np.random.default_rng(seed)
    return [rng.uniform(-np.pi, np.pi, (4, 6)) * np.array([1, 1, 1, 2])[:, None]
            for _ in range(n)]


def test_joint_names_and_limits(ur5):
    assert tuple(ur5.model.names[1:]) == JOINT_NAMES
    assert np.all(ur5.velocity_limit > 0) and np.all(ur5.effort_limit > 0)


def test_marker_offset_is_applied(ur5):
    plain = UR5Model()
    q = np.array([0.3, -1.2, 1.4, -0.8, 1.1, 0.4])
    R0, p0 = plain.marker_pose(q)
    R, p = ur5.marker_pose(q)
    assert np.allclose(R, R0) and np.allclose(p, p0 + R0 @ MARKER[:3, 3])


def test_jacobian_matches_finite_differences(ur5):
    h = 1e-6
    for q, dq, _, _ in states(1):
        J = ur5.jacobian(q)
        Rp, pp = ur5.marker_pose(q + h * dq)
        Rm, pm = ur5.marker_pose(q - h * dq)
        twist = np.concatenate([(pp - pm) / (2 * h), log_so3(Rp @ Rm.T) / (2 * h)])
        assert np.allclose(J @ dq, twist, rtol=1e-6, atol=1e-7)


def test_regressor_reproduces_rnea_and_the_coriolis_matrix(ur5):
    theta = ur5.parameters
    assert theta.shape == (60,)
    for q, dq, dq_r, ddq_r in states(2):
        # with dq_r = dq it is inverse dynamics
        assert np.allclose(ur5.regressor(q, dq, dq, ddq_r) @ theta,
                           ur5.inverse_dynamics(q, dq, ddq_r), rtol=1e-9, atol=1e-9)
        expected = (ur5.mass_matrix(q) @ ddq_r + ur5.coriolis_matrix(q, dq) @ dq_r
                    + ur5.gravity(q))
        assert np.allclose(ur5.regressor(q, dq, dq_r, ddq_r) @ theta, expected,
                           rtol=1e-9, atol=1e-9)


def test_skew_symmetry_of_the_coriolis_matrix(ur5):
    h = 1e-6
    for q, dq, _, _ in states(3, 5):
        dM = (ur5.mass_matrix(q + h * dq) - ur5.mass_matrix(q - h * dq)) / (2 * h)
        N = dM - 2 * ur5.coriolis_matrix(q, dq)
        assert np.abs(N + N.T).max() < 1e-6


def test_forward_dynamics_inverts_inverse_dynamics(ur5):
    for q, dq, _, ddq in states(4, 5):
        tau = ur5.inverse_dynamics(q, dq, ddq)
        assert np.allclose(ur5.forward_dynamics(q, dq, tau), ddq, atol=1e-8)


def test_bad_input(ur5):
    with pytest.raises(ValueError, match='6 finite'):
        ur5.jacobian([0.0] * 5)
    with pytest.raises(ValueError, match='6 finite'):
        ur5.gravity([np.nan] * 6)
    with pytest.raises(ValueError, match='4x4'):
        UR5Model(np.eye(3))
