"""The arm simulator: torque and velocity modes, friction, limits, an unknown payload."""

import numpy as np
import pytest
from vcs_ibvs.arm.sim import ArmSim, ArmSimConfig
from vcs_ibvs.arm.ur5 import UR5Model

pytestmark = pytest.mark.unit

Q0 = np.array([0.1, -1.4, 1.6, -1.7, -1.5, 0.2])


def test_gravity_compensation_holds_the_arm_and_zero_torque_drops_it():
    sim = ArmSim(Q0, ArmSimConfig(coulomb=0.0))
    for _ in range(1000):
        sim.set_torque(sim.arm.gravity(sim.q))
        sim.step()
    assert np.abs(sim.q - Q0).max() < 1e-6 and sim.t == pytest.approx(1.0)
    sim = ArmSim(Q0, ArmSimConfig(coulomb=0.0))
    sim.set_torque(np.zeros(6))
    sim.advance(0.2)
    assert np.abs(sim.q - Q0).max() > 0.01


def test_friction_brakes_a_moving_joint():
    sim = ArmSim(Q0)
    sim.dq = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 1.0])
    for _ in range(500):
        sim.set_torque(sim.arm.gravity(sim.q))
        sim.step()
    assert abs(sim.dq[5]) < 0.05


def test_velocity_mode_tracks_with_limited_acceleration():
    config = ArmSimConfig()
    sim = ArmSim(Q0, config)
    sim.set_velocity([0.2, 0.0, 0.0, 0.0, 0.0, -0.3])
    sim.advance(0.02)  # acceleration-limited at first: 8 rad/s^2 for 20 ms
    assert sim.dq[5] == pytest.approx(-0.16, abs=0.01)
    sim.advance(0.5)
    assert np.allclose(sim.dq, [0.2, 0, 0, 0, 0, -0.3], atol=1e-4)


def test_joint_limits_stop_the_arm():
    sim = ArmSim(Q0)
    top = sim.arm.upper[5]
    sim.q[5] = top - 0.01
    sim.set_velocity([0, 0, 0, 0, 0, 1.0])
    sim.advance(0.5)
    assert sim.q[5] == pytest.approx(top) and sim.dq[5] <= 0.0


def test_payload_changes_the_gravity_torque_the_controller_does_not_know():
    nominal = UR5Model()
    sim = ArmSim(Q0, ArmSimConfig(payload=(1.5, [0.0, 0.0, 0.05])))
    diff = sim.arm.gravity(Q0) - nominal.gravity(Q0)
    assert np.abs(diff).max() > 1.0  # N m: 1.5 kg at up to ~0.8 m from the shoulder


def test_bad_commands_are_refused():
    sim = ArmSim(Q0)
    with pytest.raises(ValueError, match='6 finite'):
        sim.set_torque([np.inf] * 6)
    with pytest.raises(ValueError, match='6 finite'):
        sim.set_velocity([0.0] * 5)
    with pytest.raises(ValueError, match='joint limits'):
        ArmSim(Q0 + [0, 0, 10.0, 0, 0, 0])
    sim.set_torque([1e6] * 6)
    sim.step()
    assert np.all(sim.tau <= sim.arm.effort_limit)


def test_gravity_compensating_robot_holds_itself_but_not_an_unknown_payload():
    sim = ArmSim(Q0, ArmSimConfig(coulomb=0.0, gravity_compensation=True))
    sim.set_torque(np.zeros(6))
    sim.advance(0.5)
    assert np.abs(sim.q - Q0).max() < 1e-9
    sim = ArmSim(Q0, ArmSimConfig(coulomb=0.0, gravity_compensation=True,
                                  payload=(1.5, [0.0, 0.0, 0.05])))
    sim.set_torque(np.zeros(6))
    sim.advance(0.5)
    assert np.abs(sim.q - Q0).max() > 1e-3


def test_coulomb_friction_acts_through_the_whole_inertia():
    """
    Coulomb friction through M(q): each joint's impulse within +- f_c dt, found together.

    At the bound opposing a joint that slides, inside it on a joint that sticks (speed 0),
    found through M(q), not M_ii alone.

    The per-joint step f_c dt / M_ii it replaces applied M diag(M)^-1 f_c to the arm: the
    shoulder, elbow and wrist 1 met each other's friction (the adaptation learnt it as gravity).
    """
    sim = ArmSim(np.zeros(6), ArmSimConfig())
    bound = sim.residual[1] * sim.dt
    rng = np.random.default_rng(1)
    mixed = 0
    for _ in range(500):
        sim.q = rng.uniform(-3.0, 3.0, 6)
        dq = rng.normal(0.0, 0.002, 6) * rng.integers(0, 2, 6) + rng.normal(0.0, 3e-4, 6)
        after = sim._coulomb(dq.copy())
        impulse = sim.arm.mass_matrix(sim.q) @ (dq - after)   # the friction's, per joint
        stuck = np.abs(after) < 1e-12
        assert np.all(np.abs(impulse) <= bound + 1e-12)
        assert np.allclose(np.abs(impulse[~stuck]), bound[~stuck], atol=1e-12)
        assert np.all(after[~stuck] * impulse[~stuck] > 0)   # it opposes the motion it leaves
        mixed += 0 < stuck.sum() < 6
    assert mixed > 50   # the cases that need the joints together were met
