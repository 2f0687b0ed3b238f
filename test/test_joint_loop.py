"""The joint loop (eq. 17 beside the robot): extrapolation, stale references, limits, faults."""

import numpy as np
import pytest
from vcs_ibvs.arm.ur5 import UR5Model
from vcs_ibvs.core.joint_loop import JointLoop
from vcs_ibvs.core.joint_loop_settings import fallback_reason, JointLoopSettings
from vcs_ibvs.core.loop_timing import LoopTiming
from vcs_ibvs.studies.hold_figures import hold_on_arm, START
from vcs_ibvs.studies.supervisor_figures import theta_drift

pytestmark = pytest.mark.unit

Q0 = np.array([0.1, -1.4, 1.6, -1.7, -1.5, 0.2])
ZERO = np.zeros(6)


@pytest.fixture(scope='module')
def ur5():
    return UR5Model()


def loop(ur5, theta_scale=1.0, **settings):
    return JointLoop(ur5, JointLoopSettings(**settings), ur5.parameters * theta_scale)


def test_velocity_mode_carries_the_reference_forward_then_holds_it(ur5):
    j = loop(ur5, mode='velocity', extrapolation_s=0.02)
    dq_r, ddq_r = np.array([0.1, 0, 0, 0, 0, -0.2]), np.array([1.0, 0, 0, 0, 0, 0])
    j.set_reference(1.0, dq_r, ddq_r, stamp=0.97)
    cmd = j.step(1.01, Q0, ZERO)
    assert cmd.state == 'tracking' and cmd.stamp == 0.97
    assert cmd.reference_age == pytest.approx(0.01)
    assert np.allclose(cmd.values, dq_r + ddq_r * 0.01)
    cmd = j.step(1.05, Q0, ZERO)  # past the horizon: held where the extrapolation ended
    assert np.allclose(cmd.values, dq_r + ddq_r * 0.02)


def test_a_braking_reference_is_not_carried_past_zero(ur5):
    j = loop(ur5, mode='velocity')
    j.set_reference(0.0, [0.02, 0, 0, 0, 0, -0.02], [-4.0, 0, 0, 0, 0, 4.0])
    cmd = j.step(0.04, Q0, ZERO)
    assert np.all(cmd.values == 0.0)


@pytest.mark.parametrize('mode', ['velocity', 'torque'])
def test_a_stale_reference_ramps_to_zero_then_holds(ur5, mode):
    j = loop(ur5, mode=mode, reference_timeout=0.1, stop_deceleration=4.0)
    j.set_reference(0.0, [0, 0, 0, 0, 0, 0.4], ZERO)
    for k in range(50):
        cmd = j.step(0.002 * k, Q0, ZERO)
    assert cmd.state == 'tracking' and cmd.dq_r[5] == pytest.approx(0.4)
    states, speeds = [], []
    for k in range(50, 200):
        cmd = j.step(0.002 * k, Q0, cmd.dq_r)  # an arm that follows exactly
        states.append(cmd.state)
        speeds.append(cmd.dq_r[5])
    assert states[0] == 'tracking' and 'stopping' in states and states[-1] == 'holding'
    steps = -np.diff(speeds)
    assert np.all(steps <= 4.0 * 0.002 + 1e-12) and speeds[-1] == 0.0
    assert 'stale' in cmd.reason


@pytest.mark.parametrize('mode', ['velocity', 'torque'])
def test_a_stop_keeps_the_direction_of_motion(ur5, mode):
    """One factor for every joint: the arm stops along its path, all joints at once."""
    j = loop(ur5, mode=mode, reference_timeout=0.1, stop_deceleration=4.0)
    dq_r = np.array([0.4, -0.1, 0.05, 0.0, 0.2, -0.3])
    j.set_reference(0.0, dq_r, ZERO)
    seen = []
    for k in range(200):
        cmd = j.step(0.002 * k, Q0, ZERO)
        if cmd.state in ('stopping', 'holding'):
            seen.append(cmd.dq_r)
    seen = np.array(seen)
    assert len(seen) > 10 and np.all(seen[-1] == 0.0)
    moving = seen[np.any(seen != 0, axis=1)]
    assert np.allclose(moving / np.linalg.norm(moving, axis=1)[:, None],
                       dq_r / np.linalg.norm(dq_r))
    assert np.max(-np.diff(np.abs(seen[:, 0]))) == pytest.approx(4.0 * 0.002)


def test_a_braking_reference_stopped_at_zero_has_no_rate(ur5):
    """Clamped to zero, the reference's ddq_r is zero too (no M ddq_r on a stopped joint)."""
    braking = loop(ur5, robot_gravity_compensation=False)
    braking.set_reference(0.0, [0.02, 0, 0, 0, 0, -0.02], [-4.0, 0, 0, 0, 0, 4.0])
    still = loop(ur5, robot_gravity_compensation=False)
    still.set_reference(0.0, ZERO, ZERO)
    cmd = braking.step(0.04, Q0, ZERO)
    assert np.all(cmd.dq_r == 0.0)
    assert np.allclose(cmd.values, still.step(0.04, Q0, ZERO).values)


def test_torque_is_eq_17_less_the_robots_own_gravity(ur5):
    j = loop(ur5, theta_scale=0.8)   # the law believes 80 % of the masses
    cmd = j.step(0.0, Q0, ZERO)  # no reference: hold dq_r = 0
    assert cmd.state == 'idle'
    assert np.allclose(cmd.values, -0.2 * ur5.gravity(Q0))  # its estimate - the robot's
    dq = np.array([0.1, -0.2, 0.0, 0.3, 0.0, 0.1])
    dq_r, ddq_r = np.array([0.2, 0.1, 0.0, 0.0, 0.1, 0.0]), np.array([1.0, 0, 0, 0, 0, 0])
    j = loop(ur5, robot_gravity_compensation=False)
    j.set_reference(0.0, dq_r, ddq_r)
    cmd = j.step(0.0, Q0, dq)
    expected = -j.settings.K_d * (dq - dq_r) + ur5.regressor(Q0, dq, dq_r, ddq_r) @ \
        j.theta[:j.inertial]
    assert np.allclose(cmd.values, expected) and np.allclose(cmd.S_q, dq - dq_r)


def test_the_regressor_has_friction_columns_fed_forward_from_theta(ur5):
    """Y_r = [the model's, Y_f]: Theta's friction part is the feed-forward, adapted apart."""
    viscous, coulomb = [0.1, 0.2, 0.3, 0.4, 0.5, 0.6], [0.8, 0.7, 0.6, 0.5, 0.4, 0.3]
    j = loop(ur5, robot_gravity_compensation=False, friction_viscous=viscous,
             friction_coulomb=coulomb, gamma=5.0)
    dq_r = np.array([0.2, -0.1, 0.0, 0.03, 0.1, -0.3])
    Y = j.regressor(Q0, ZERO, dq_r, ZERO)
    assert Y.shape == (6, j.inertial + 12) and len(j.theta) == j.inertial + 12
    friction = np.multiply(viscous, dq_r) + \
        np.multiply(coulomb, np.tanh(dq_r / j.settings.friction_speed))
    assert np.allclose(Y[:, j.inertial:] @ j.theta[j.inertial:], friction)
    j.set_reference(0.0, dq_r, ZERO)
    cmd = j.step(0.0, Q0, dq_r)   # S_q = 0: the torque is the model's and the friction
    assert np.allclose(cmd.values, ur5.regressor(Q0, dq_r, dq_r, ZERO) @ j.theta[:j.inertial]
                       + friction)
    j.step(0.002, Q0, 0.8 * dq_r)  # the arm lags: more friction than believed, either way
    moving = np.abs(0.8 * dq_r) > j.settings.adapt_min_speed
    for estimate, start in zip(j.friction, (viscous, coulomb)):
        assert np.all(estimate[moving] > np.array(start)[moving])
        assert np.all(estimate[~moving] == np.array(start)[~moving])


def test_saturation_is_judged_on_the_torque_the_actuator_sees(ur5):
    """The robot adds its gravity share: tau - g within the limit, tau beyond it, saturates."""
    g = ur5.gravity(Q0)
    assert abs(g[1]) > 20   # the shoulder-lift joint carries the arm
    limit = [150.0, abs(g[1]) + 10.0, 150.0, 28.0, 28.0, 28.0]
    j = loop(ur5, max_torque=limit, gamma=5.0, K_d=[30.0, 1000.0, 30.0, 8.0, 8.0, 1.0])
    push = np.sign(g[1]) * 0.015   # tau - g = 15 N m along gravity: |tau| = |g| + 15
    j.set_reference(0.0, [0, push, 0, 0, 0, 0], ZERO)
    theta = j.theta.copy()
    j.step(0.0, Q0, ZERO)
    cmd = j.step(0.002, Q0, ZERO)
    assert abs(cmd.values[1]) < limit[1]   # what is sent, less than the limit ...
    assert 'torque' in cmd.limited         # ... is a saturated torque at the actuator
    assert cmd.values[1] + g[1] == pytest.approx(np.sign(g[1]) * limit[1])
    assert np.array_equal(j.theta, theta)  # and does not adapt


def test_saturated_torque_is_clipped_and_freezes_the_adaptation(ur5):
    j = loop(ur5, robot_gravity_compensation=False, max_torque=1.0, gamma=5.0)
    j.set_reference(0.0, [0.5, 0, 0, 0, 0, 0], ZERO)
    theta = j.theta.copy()
    j.step(0.0, Q0, ZERO)
    cmd = j.step(0.002, Q0, ZERO)
    assert 'torque' in cmd.limited and np.abs(cmd.values).max() == pytest.approx(1.0)
    assert np.array_equal(j.theta, theta)
    j = loop(ur5, gamma=5.0)  # not saturated: it adapts
    j.set_reference(0.0, [0.05, 0, 0, 0, 0, 0], ZERO)
    lagging = np.array([0.03, 0, 0, 0, 0, 0])
    j.step(0.0, Q0, lagging)
    j.step(0.002, Q0, lagging)
    assert not np.array_equal(j.theta, theta)


def test_a_hold_reference_is_tracked_without_adapting(ur5):
    """The visual loop ramping to zero (a hold) marks its references: Theta stays."""
    j = loop(ur5, gamma=5.0)
    j.set_reference(0.0, [0.05, 0, 0, 0, 0, 0], ZERO, adapt=False)
    theta = j.theta.copy()
    for k in range(5):
        cmd = j.step(0.002 * k, Q0, ZERO)
    assert cmd.state == 'tracking' and np.array_equal(j.theta, theta)


def test_theta_stays_in_its_box_under_a_persistent_disturbance(ur5):
    """An arm that never catches up (a modelling error): the gradient law alone drifts."""
    assert JointLoopSettings().theta_bound == (1.0, 2.0)
    ratio, j = theta_drift((1.0, 2.0))
    assert ratio <= 1.0 + 1e-12               # old: 120 times the box after 5 s
    assert ratio == pytest.approx(1.0)        # it was pushed against it
    assert np.all(j.theta >= j.theta_low) and np.all(j.theta <= j.theta_high)
    free = loop(ur5, gamma=20.0, theta_bound=(np.inf, np.inf))
    for k in range(10):
        free.set_reference(0.002 * k, np.full(6, 0.2), ZERO)
        free.step(0.002 * k, Q0, np.full(6, 0.1))
    assert np.all(np.isfinite(free.theta)) and not np.array_equal(free.theta, free.theta0)
    with pytest.raises(ValueError, match='theta_bound'):
        JointLoopSettings(theta_bound=(1.0, -1.0))


@pytest.mark.parametrize('mode', ['velocity', 'torque'])
def test_time_going_backwards_drops_the_reference(ur5, mode):
    """A restarted simulator's clock: the old reference would never go stale (age < 0)."""
    j = loop(ur5, mode=mode, stop_deceleration=4.0)
    for k in range(10):
        j.set_reference(100.0 + 0.002 * k, [0.4, 0, 0, 0, 0, 0], ZERO)
        cmd = j.step(100.0 + 0.002 * k, Q0, [0.4, 0, 0, 0, 0, 0])
    assert cmd.state == 'tracking'
    cmd = j.step(1.0, Q0, [0.4, 0, 0, 0, 0, 0])
    assert cmd.state == 'stopping' and 'time went backwards' in cmd.reason
    speeds = []
    for k in range(1, 80):
        cmd = j.step(1.0 + 0.002 * k, Q0, cmd.dq_r)
        speeds.append(cmd.dq_r[0])
    assert speeds[0] < 0.4 and speeds[-1] == 0.0 and j.fault is None
    assert np.all(-np.diff(speeds) <= 4.0 * 0.002 + 1e-12)   # ramped, not stepped
    j.set_reference(1.2, [0.1, 0, 0, 0, 0, 0], ZERO)   # the new time line's references
    assert j.step(1.2, Q0, ZERO).state == 'tracking'


def test_the_reference_is_limited_in_speed_with_its_direction(ur5):
    j = loop(ur5, mode='velocity', max_velocity=0.5)
    j.set_reference(0.0, [1.0, -0.5, 0, 0, 0, 0], ZERO)
    cmd = j.step(0.0, Q0, ZERO)
    assert np.allclose(cmd.values, [0.5, -0.25, 0, 0, 0, 0]) and cmd.limited == ('velocity',)


@pytest.mark.parametrize('mode', ['velocity', 'torque'])
def test_overspeed_and_divergence_latch_a_fault_until_cleared(ur5, mode):
    j = loop(ur5, mode=mode, speed_envelope=1.5)
    j.set_reference(0.0, [0.1] * 6, ZERO)
    cmd = j.step(0.0, Q0, [0, 0, 0, 0, 0, 1.6])
    assert cmd.state == 'fault' and 'overspeed: joint 6' in cmd.reason
    j.set_reference(0.01, [0.1] * 6, ZERO)  # ignored while faulted
    assert j.step(0.01, Q0, ZERO).state == 'fault'
    j.clear_fault()
    assert j.step(0.02, Q0, ZERO).state == 'idle'
    j = loop(ur5, mode=mode, divergence_bound=0.5, divergence_time=0.2)
    j.set_reference(0.0, ZERO, ZERO)
    t = 0.0
    while t < 0.3:  # the arm runs away from a still reference at 0.6 rad/s
        cmd = j.step(t, Q0, [0.6, 0, 0, 0, 0, 0])
        t += 0.002
        if cmd.state == 'fault':
            break
    assert cmd.state == 'fault' and 'diverged' in cmd.reason
    assert t == pytest.approx(0.2, abs=0.005)


def test_an_invalid_joint_state_latches_and_commands_nothing_unsafe(ur5):
    j = loop(ur5, mode='velocity')
    j.set_reference(0.0, [0.1] * 6, ZERO)
    cmd = j.step(0.0, [np.nan] * 6, ZERO)
    assert cmd.state == 'fault' and np.all(cmd.values == 0) and 'invalid' in j.fault
    with pytest.raises(ValueError):
        j.set_reference(0.0, [np.inf] * 6, ZERO)


def test_settings_are_validated():
    with pytest.raises(ValueError, match='mode'):
        JointLoopSettings(mode='position')
    with pytest.raises(ValueError, match='K_d'):
        JointLoopSettings(K_d=[1.0, 1.0, 1.0, 1.0, 1.0, 0.0])
    with pytest.raises(ValueError, match='extrapolation'):
        JointLoopSettings(extrapolation_s=0.2, reference_timeout=0.1)
    with pytest.raises(ValueError, match='speed_envelope'):
        JointLoopSettings(max_velocity=2.0, speed_envelope=1.5)


def test_loop_timing_reports_rate_and_jitter():
    timing = LoopTiming()
    assert np.isnan(timing.figures()['rate_hz'])
    for k in range(101):
        timing.mark(0.002 * k + (0.001 if k in (30, 50, 70) else 0.0))
    f = timing.figures()
    assert f['rate_hz'] == pytest.approx(500.0) and f['period_ms_median'] == pytest.approx(2.0)
    assert f['period_ms_p99'] > 2.5


@pytest.mark.parametrize('mode', ['torque', 'velocity'])
def test_a_hold_holds_an_arm_with_a_payload_the_model_does_not_know(ur5, mode):
    """Defect: a zero reference in torque mode was a damper, and a 1.5 kg payload fell."""
    j, tools, commands, _ = hold_on_arm(mode, 1.5, model=ur5)
    drift = np.linalg.norm(tools - tools[0], axis=1)
    assert {c.state for c in commands} == {'position_hold'} and j.fault is None
    assert drift.max() < 1e-3                  # before: 198 mm in 3 s (sim_arm node)
    assert drift[-1] < 1e-5                    # no steady sag: the integral carries it
    if mode == 'torque':
        assert abs(j.load[1]) > 5.0            # it found the payload on the shoulder
    else:
        assert all(not np.any(c.values) for c in commands)


def test_a_load_the_hold_cannot_carry_latches_a_fault_fast(ur5):
    j, tools, commands, times = hold_on_arm('torque', 5.0, model=ur5)
    assert commands[-1].state == 'fault' and j.fault.startswith('hold_drift: tool0')
    assert times[-1] < 0.5
    assert 'hold' in commands[-2].limited      # the bound, hold_max_torque, was reached
    # the fault stays latched, the hold does not come back by itself
    j.set_reference(1.0, ZERO, ZERO, adapt=False)
    assert j.step(1.0, START, ZERO).state == 'fault'


def test_a_hold_drift_at_a_joint_latches(ur5):
    j = loop(ur5, mode='velocity', hold_drift_joint=0.01)
    j.set_reference(0.0, ZERO, ZERO, adapt=False)
    assert j.step(0.0, START, ZERO).state == 'position_hold'
    q = START.copy()
    q[5] += 0.011  # wrist 3 turns the tool about its axis: tool0 does not move
    j.set_reference(0.002, ZERO, ZERO, adapt=False)
    cmd = j.step(0.002, q, ZERO)
    assert cmd.state == 'fault' and j.fault.startswith('hold_drift: joint 6')


def test_servoing_resumes_from_the_hold_without_a_jump(ur5):
    """The hold's load estimate is fed forward on the live reference that follows it."""
    j, tools, commands, times = hold_on_arm('torque', 1.5, seconds=1.0, model=ur5)
    load = j.load.copy()
    last = commands[-1].values
    j.set_reference(1.0, [0, 0, 0, 1e-4, 0, 0], ZERO)
    cmd = j.step(1.002, START, ZERO)
    assert cmd.state == 'tracking'
    assert np.abs(cmd.values - last).max() < 0.5  # N m; without the load: 10 N m
    assert np.array_equal(j.load, load)
    j.set_reference(1.004, ZERO, ZERO, adapt=False)  # the next hold starts from it
    assert j.step(1.004, START, ZERO).state == 'position_hold'
    assert np.abs(j.load - load).max() < 1e-9
    j.clear_fault()
    assert not np.any(j.load)


def test_the_hold_takes_the_load_over_from_the_arms_own_hold(ur5):
    """Bumpless: the torque the arm applied holding itself starts the load estimate."""
    j, tools, commands, times = hold_on_arm('torque', 1.5, model=ur5, handover=True)
    drift = np.linalg.norm(tools - tools[0], axis=1)
    assert j.fault is None and drift.max() < 0.05e-3   # without it: 0.62 mm
    payload = UR5Model(payload=(1.5, (0.0, 0.0, 0.05))).gravity(START) - ur5.gravity(START)
    assert np.abs(j.load - payload).max() < 1.0        # N m: it is the payload's gravity
    j, tools, commands, times = hold_on_arm('torque', 5.0, model=ur5, handover=True)
    assert j.fault.startswith('hold_drift') and times[-1] < 0.5   # beyond hold_max_torque
    silent = loop(ur5)   # a robot that reports no torque: nothing is taken over
    silent.set_reference(0.0, ZERO, ZERO, adapt=False)
    silent.step(0.0, START, ZERO, effort=ZERO)
    assert not np.any(silent.load)


# -- under CPU load (issue 27): the rate limit, the damping, the predictive guard, the fallback


def test_one_late_period_cannot_kick_the_torque(ur5):
    def torque_step(**settings):
        j = loop(ur5, mode='torque', **settings)
        j.set_reference(0.0, ZERO, ZERO)
        t, dq = 0.0, ZERO
        for _ in range(50):  # a steady loop at 500 Hz on a still arm
            before = j.step(t, Q0, dq).values
            t += 0.002
        dq = np.array([0, 0, 0.5, 0, 0, 0])  # 30 ms late: the arm moved meanwhile
        cmd = j.step(t + 0.03, Q0, dq)
        return np.abs(cmd.values - before).max(), j, cmd
    free, _, cmd = torque_step()
    assert free > 10.0 and not cmd.limited  # K_d 30 x 0.5 rad/s at once
    limited, j, cmd = torque_step(max_torque_rate=1000.0)
    assert limited <= 1000.0 * j.period + 1e-9 and limited < 3.0
    assert 'torque' in cmd.limited  # reported as a limited command (and Theta not adapted)


def test_the_damping_is_bounded_by_the_measured_worst_period(ur5):
    def damping(period, **settings):
        j = loop(ur5, mode='torque', robot_gravity_compensation=False, **settings)
        j.set_reference(0.0, ZERO, ZERO)
        for k in range(20):
            j.step(k * period, Q0, ZERO)
        still = j.step(20 * period, Q0, ZERO).values
        j.set_reference(20 * period, ZERO, ZERO)
        return (still - j.step(21 * period, Q0, [0, 0, 0, 0, 0, 0.1]).values)[5] / 0.1
    assert damping(0.002, damping_k_t=0.3) == pytest.approx(1.0)  # K_d as set at 500 Hz
    M66 = np.diag(ur5.mass_matrix(Q0))[5]
    assert damping(0.02, damping_k_t=0.3) == pytest.approx(0.3 * M66 / 0.02, rel=1e-6)
    assert damping(0.02) == pytest.approx(1.0)  # off by default


def test_overspeed_is_caught_on_the_speed_the_next_period_will_reach(ur5):
    j = loop(ur5, mode='torque', speed_envelope=1.5, max_velocity=1.5)
    j.set_reference(0.0, [0, 0, 1.4, 0, 0, 0], ZERO)
    t, speed = 0.0, 1.3
    cmd = j.step(t, Q0, [0, 0, speed, 0, 0, 0])
    while cmd.state != 'fault' and speed < 2.0:  # 20 ms periods, accelerating at 3.5 rad/s^2
        t, speed = t + 0.02, speed + 0.07
        cmd = j.step(t, Q0, [0, 0, speed, 0, 0, 0])
    assert cmd.state == 'fault' and 'would reach' in cmd.reason
    assert speed < 1.5  # latched before the envelope was passed
    j = loop(ur5, mode='velocity', speed_envelope=1.5, max_velocity=1.5)
    j.step(0.0, Q0, [0, 0, 1.3, 0, 0, 0])
    cmd = j.step(0.02, Q0, [0, 0, 1.44, 0, 0, 0])  # the robot holds speedJ's speed itself
    assert cmd.state != 'fault'
    j = loop(ur5, speed_envelope=1.5)
    j.step(0.0, Q0, ZERO)
    j.step(0.02, Q0, ZERO)
    assert j.overspeed([0, 0, 1.45, 0, 0, 0], [0, 0, 5.0, 0, 0, 0]) != ''
    assert j.overspeed([0, 0, 1.45, 0, 0, 0], [0, 0, -5.0, 0, 0, 0]) == ''  # slowing down
    assert j.overspeed([0, 0, 1.45, 0, 0, 0]) == ''  # without acceleration: as before


def wrist_oscillation(ur5, hold_ticks=1, **settings):
    """
    K_d 40 on the light wrist at 500 Hz (K_d T / M_66 = 4.7): an oscillation that grows.

    The arm is the model itself (M(q) ddq = tau: gravity compensated, no friction), each
    torque held ``hold_ticks`` steps of 2 ms (a late driver). Return (the loop's last
    command, the fastest wrist speed the arm reached).
    """
    j = loop(ur5, mode='torque', K_d=[30, 60, 30, 8, 8, 40],
             max_torque=[150, 150, 150, 28, 28, 6], divergence_bound=5.0, **settings)
    q, dq, fastest = Q0.copy(), ZERO.copy(), 0.0
    for k in range(400):
        t = 0.002 * k
        j.set_reference(t, [0, 0, 0, 0, 0, 0.02], ZERO)
        cmd = j.step(t, q, dq)
        if cmd.state == 'fault':
            break
        for _ in range(hold_ticks if k % 50 == 49 else 1):  # now and then a late step
            dq = dq + np.linalg.solve(ur5.mass_matrix(q), cmd.values) * 0.002
            q = q + dq * 0.002
            fastest = max(fastest, abs(dq[5]))
    return cmd, fastest


def test_a_late_step_cannot_take_an_oscillating_wrist_past_the_envelope(ur5):
    """
    Scale back a torque that a late step would hold too long: no speed past the envelope.

    The measured ddq of a torque flipping each period points the wrong way; the command's
    own acceleration does not (without the guard the wrist reaches the robot's limit).
    """
    cmd, fastest = wrist_oscillation(ur5, hold_ticks=5)
    assert fastest > 3.0 and 'commanded' not in cmd.reason  # no guard on the command: the
    # measured speed latches once the wrist is past the robot's limit (3.14 rad/s)
    cmd, fastest = wrist_oscillation(ur5, hold_ticks=5, speed_guard_holds=3.0)
    assert fastest < 1.5 and 'speed' in cmd.limited  # scaled back: never past the envelope


def test_a_joint_the_torque_took_past_the_envelope_latches_before_the_next_is_sent(ur5):
    """A joint state read long ago under a torque that accelerates: the speed now is beyond."""
    j = loop(ur5, mode='torque', K_d=[30, 60, 30, 8, 8, 40], speed_guard_holds=3.0)
    dq = np.array([0, 0, 0, 0, 0, 1.2])
    for k in range(600):  # 1.2 s at 2 ms: the worst period is 2 ms
        j.set_reference(0.002 * k, dq, ZERO)
        j.step(0.002 * k, Q0, dq)
    j.set_reference(1.2, [0, 0, 0, 0, 0, 1.5], ZERO)
    cmd = j.step(1.2, Q0, dq)  # accelerates: at most to 1.5 in 3 periods
    assert cmd.state == 'tracking' and 'speed' in cmd.limited
    cmd = j.step(1.21, Q0, dq, state_age=0.01)  # 10 ms of that torque since: 1.2 -> 1.7
    assert cmd.state == 'fault' and 'under the torque commanded' in j.fault
    assert np.all(cmd.values == 0)


def test_a_torque_held_for_a_late_step_stays_within_the_envelope(ur5):
    """
    Scale back a command near the envelope: three worst periods of it reach 1.5, no more.

    Reported as limited by 'speed'.
    """
    j = loop(ur5, mode='torque', speed_envelope=1.5, max_velocity=1.5, speed_guard_holds=3.0)
    dq = np.array([0, 0, 0, 0, 0, 1.45])
    for k in range(600):  # 1.2 s of steps at 2 ms: the worst period is known
        j.set_reference(0.002 * k, dq, ZERO)
        cmd = j.step(0.002 * k, Q0, dq)
    assert cmd.state == 'tracking' and not cmd.limited
    j.set_reference(1.2, [0, 0, 0, 0, 0, 1.5], [0, 0, 0, 0, 0, 20.0])  # pushes to 1.5
    cmd = j.step(1.2, Q0, dq)
    accel = np.linalg.solve(ur5.mass_matrix(Q0), cmd.values)
    assert cmd.state == 'tracking' and 'speed' in cmd.limited
    assert dq[5] + accel[5] * 3 * 0.002 == pytest.approx(1.5)  # three periods of it: 1.5


def test_fallback_reason_names_the_bound_passed():
    s = JointLoopSettings(fallback_period=0.025, fallback_reference_age=0.08)
    assert fallback_reason(s, 0.004, 0.002, 0.03) == ''
    assert 'period 30.0 ms beyond 25 ms' in fallback_reason(s, 0.03, 0.0)
    assert 'joint state 40.0 ms old' in fallback_reason(s, 0.002, 0.04)
    assert 'reference 90.0 ms old' in fallback_reason(s, 0.002, 0.0, 0.09)
    assert fallback_reason(JointLoopSettings(), 1.0, 1.0, 1.0) == ''  # off by default


def test_torque_mode_falls_back_to_velocity_mode_for_good(ur5):
    j = loop(ur5, mode='torque', fallback_period=0.025, max_velocity=1.0)
    dq_r = np.array([0, 0, 0.3, 0, 0, 0])
    t = 0.0
    for _ in range(10):
        j.set_reference(t, dq_r, ZERO)
        cmd = j.step(t, Q0, dq_r)
        t += 0.002
    assert cmd.mode == 'torque' and not j.fallback
    j.set_reference(t, dq_r, ZERO)
    cmd = j.step(t, Q0, dq_r, state_age=0.03)  # a joint state 30 ms old
    assert j.fallback.startswith('joint state 30.0 ms old') and j.mode == 'velocity'
    assert cmd.mode == 'velocity' and np.allclose(cmd.values, dq_r)  # speedJ of the reference
    for _ in range(10):  # for good: fresh states do not bring torque mode back
        t += 0.002
        j.set_reference(t, dq_r, ZERO)
        assert j.step(t, Q0, dq_r).mode == 'velocity'
    j = loop(ur5, mode='velocity', fallback_period=0.025)
    j.step(0.0, Q0, ZERO)
    j.step(1.0, Q0, ZERO)
    assert not j.fallback  # velocity mode has nothing to fall back from
