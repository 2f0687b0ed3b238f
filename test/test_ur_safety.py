"""
The stand-in's safety limits and speed slider, driven by the real ur_rtde 1.6.5 client.

Joint speed and tool speed beyond their limits (plus the safety functions' accuracy) end in a
protective stop, as an injected one; moveJ is slowed to stay within them and by the slider;
speedJ is not (unless ``--trajectory-limiter all``). Stand-ins serve 127.0.0.60-69.
"""

import math

import numpy as np
import pytest
from vcs_ibvs.ur_standin import ur_controller_sim as ucs
from vcs_ibvs.ur_standin.controller import Controller
from vcs_ibvs.ur_standin.dashboard import parse_version
from vcs_ibvs.ur_standin.safety import SafetyLimits

pytestmark = pytest.mark.process

JOINT_TOL = math.radians(1.15)  # accuracy of the joint speed limit (UR manuals)
TCP_TOL = 0.05                  # accuracy of the tool speed limit, m/s
STRETCHED = '0,-0.2,0.2,-1.5,-1.5,0'  # tool0 0.905 m from the base axis


def _moved(state):
    """Return whether the arm is still (every joint below 1 mrad/s)."""
    return np.abs(state['dq']).max() < 1e-3


def test_speedj_beyond_the_joint_speed_limit_is_a_protective_stop(standin):
    s = standin('127.0.0.60', '--joint-speed-limit', '90', '--unlock-delay', '0.5')
    got = s.run("""
r = rtde_receive.RTDEReceiveInterface(HOST)
c = rtde_control.RTDEControlInterface(HOST)
ok = c.speedJ([0, 0, 0, 0, 0, 2.0], 4.0, 0.0)
stopped = wait(r.isProtectiveStopped, 3.0)
wait(lambda: max(map(abs, r.getActualQd())) < 1e-3, 2.0)
after = [r.getSafetyStatusBits(), r.getSafetyMode(), c.isProgramRunning(), r.getActualQd()]
fails = [c.speedJ([0, 0, 0, 0, 0, 0.1], 1.0, 0.0), c.speedStop(5.0)]
st = ctl('state')
d = dashboard_client.DashboardClient(HOST)
d.connect()
unlock(d)
up = c.reuploadScript()
running = wait(c.isProgramRunning, 3.0)
sj = c.speedJ([0, 0, 0, 0, 0, 1.5], 4.0, 0.0)  # below 90 deg/s: runs
wait(lambda: abs(r.getActualQd()[5] - 1.5) < 1e-4, 3.0)
qd = r.getActualQd()
c.speedStop(10.0)
out(ok=ok, stopped=stopped, after=after, fails=fails, state=st, up=up, running=running, sj=sj,
    qd=qd, final=ctl('state'), clear=not r.isProtectiveStopped())
""")
    assert got['ok'] and got['stopped']
    bits, mode, running, qd = got['after']
    assert bits & (1 << 2) and mode == 3 and not running and np.abs(qd).max() < 1e-3
    assert got['fails'] == [False, False]
    st = got['state']
    v = st['last_safety_violation']
    assert v['kind'] == 'joint_speed' and v['joint'] == 5
    assert v['limit'] == pytest.approx(math.pi / 2) and v['tolerance'] == pytest.approx(JOINT_TOL)
    assert v['limit'] + v['tolerance'] < v['value'] < v['limit'] + v['tolerance'] + 0.02
    assert st['safety_status'] == 'PROTECTIVE_STOP' and st['program_state'] == 'STOPPED'
    assert st['safety_violations'] == 1  # the arm's own braking did not trip it again
    assert got['up'] and got['running'] and got['sj'] and got['clear']
    assert got['qd'][5] == pytest.approx(1.5, abs=1e-3)
    assert got['final']['safety_violations'] == 1


def test_tool_speed_beyond_the_tcp_limit_is_a_protective_stop(standin):
    s = standin('127.0.0.61', '--q0', STRETCHED)  # the factory 1.5 m/s limit
    got = s.run("""
r = rtde_receive.RTDEReceiveInterface(HOST)
c = rtde_control.RTDEControlInterface(HOST)
c.speedJ([1.0, 0, 0, 0, 0, 0], 2.0, 0.0)  # 0.9 m/s at the flange
wait(lambda: abs(r.getActualQd()[0] - 1.0) < 1e-4, 3.0)
below = ctl('state')
tcp = r.getActualTCPSpeed()
c.speedJ([2.0, 0, 0, 0, 0, 0], 2.0, 0.0)  # 1.8 m/s
stopped = wait(r.isProtectiveStopped, 3.0)
wait(lambda: max(map(abs, r.getActualQd())) < 1e-3, 2.0)
out(below=below, tcp=tcp, stopped=stopped, state=ctl('state'), running=c.isProgramRunning())
""")
    below = got['below']
    assert below['last_safety_violation'] is None and below['safety_status'] == 'NORMAL'
    assert below['tcp_speed'] == pytest.approx(0.905, abs=0.01)
    assert np.linalg.norm(got['tcp'][:3]) == pytest.approx(0.905, abs=0.01)
    assert got['stopped'] and not got['running']
    v = got['state']['last_safety_violation']
    assert v['kind'] == 'tcp_speed' and v['joint'] is None
    assert v['limit'] == 1.5 and v['tolerance'] == TCP_TOL
    assert 1.55 < v['value'] < 1.57 and got['state']['safety_violations'] == 1
    assert _moved(got['state'])


def test_speed_slider_sets_target_speed_fraction_and_slows_movej_not_speedj(standin):
    s = standin('127.0.0.62', '--speed-slider', '0.5')
    got = s.run("""
r = rtde_receive.RTDEReceiveInterface(HOST)
c = rtde_control.RTDEControlInterface(HOST)
first = [r.getTargetSpeedFraction(), r.getSpeedScaling(), r.getSpeedScalingCombined()]


def move(delta):
    q = r.getActualQ()
    target = [q[0] + delta] + q[1:]
    t0, peak, arrived = time.perf_counter(), 0.0, None
    c.moveJ(target, 1.0, 4.0, True)
    while max(abs(a - b) for a, b in zip(r.getActualQ(), target)) > 1e-4 or \\
            max(map(abs, r.getActualQd())) > 1e-3:
        peak = max(peak, abs(r.getActualQd()[0]))
        if arrived is None and abs(r.getActualQ()[0] - target[0]) < 1e-3:
            arrived = time.perf_counter() - t0
        time.sleep(0.002)  # sampled until at rest at the target (5 s deadline)
        if time.perf_counter() - t0 > 5:
            break
    return arrived, peak


slow = move(0.5)
reply = ctl('speed_slider 1.0')
fast = move(-0.5)
ctl('speed_slider 0.5')
c.speedJ([0, 0, 0, 0, 0, 0.4], 4.0, 0.0)
wait(lambda: abs(r.getActualQd()[5] - 0.4) < 1e-4, 3.0)
sj = [r.getActualQd()[5], r.getTargetSpeedFraction()]
c.speedStop(10.0)
io = rtde_io.RTDEIOInterface(HOST)
io_ok = io.setSpeedSlider(0.25)
wait(lambda: r.getTargetSpeedFraction() == 0.25, 1.0)
out(first=first, slow=slow, reply=reply, fast=fast, sj=sj, io_ok=io_ok,
    io=[r.getTargetSpeedFraction(), r.getSpeedScalingCombined()], bad=ctl('speed_slider 1.5'),
    state=ctl('state'))
""")
    # the slider is target_speed_fraction (as URCL's fake RTDE server and the RTDE guide have
    # it); speed_scaling is the trajectory limiter's own factor; the product is what moves
    assert got['first'] == [0.5, 1.0, 0.5]
    # a trapezoid at v = 1.0 s, a = 4.0 s^2 over 0.5 rad arrives after 0.75 s, at s = 0.5 1.5 s
    slow, slow_peak = got['slow']
    fast, fast_peak = got['fast']
    assert slow_peak == pytest.approx(0.5, abs=0.01) and fast_peak == pytest.approx(1.0, abs=0.01)
    assert slow == pytest.approx(1.5, abs=0.15) and fast == pytest.approx(0.75, abs=0.1)
    assert got['reply'] == 'ok'
    assert got['sj'] == [pytest.approx(0.4, abs=1e-3), 0.5]  # speedJ is not scaled
    assert got['io_ok'] and got['io'] == [0.25, 0.25]  # RTDEIOInterface.setSpeedSlider
    assert got['bad'].startswith('error:') and '1.5' in got['bad']
    st = got['state']
    assert st['speed_slider'] == 0.25 and st['safety_violations'] == 0


def test_movej_is_slowed_to_the_joint_and_tool_speed_limits(standin):
    s = standin('127.0.0.63', '--q0', STRETCHED, '--joint-speed-limit', '180,180,180,180,180,45')
    got = s.run("""
r = rtde_receive.RTDEReceiveInterface(HOST)
c = rtde_control.RTDEControlInterface(HOST)


def move(joint, delta, speed, acceleration):
    q = r.getActualQ()
    target = list(q)
    target[joint] += delta
    peak, tcp, scaling = 0.0, 0.0, 1.0
    c.moveJ(target, speed, acceleration, True)
    t0 = time.perf_counter()
    while max(abs(a - b) for a, b in zip(r.getActualQ(), target)) > 1e-4 or \\
            max(map(abs, r.getActualQd())) > 1e-3:
        peak = max(peak, abs(r.getActualQd()[joint]))
        tcp = max(tcp, sum(v * v for v in r.getActualTCPSpeed()[:3]) ** 0.5)
        scaling = min(scaling, r.getSpeedScaling())
        time.sleep(0.002)  # sampled until at rest at the target (5 s deadline)
        if time.perf_counter() - t0 > 5:
            break
    return peak, tcp, scaling


wrist = move(5, 0.8, 1.5, 4.0)
base = move(0, 1.0, 3.0, 10.0)
out(wrist=wrist, base=base, after=r.getSpeedScaling(), state=ctl('state'))
""")
    peak, _, scaling = got['wrist']
    cap = math.radians(45) - JOINT_TOL
    assert peak == pytest.approx(cap, abs=0.01) and scaling == pytest.approx(cap / 1.5, abs=0.02)
    peak, tcp, scaling = got['base']
    assert tcp == pytest.approx(1.5 - 0.15, abs=0.02)  # the tool speed limit less 150 mm/s
    assert peak == pytest.approx(1.35 / 0.905, abs=0.03) and scaling < 0.5
    assert got['after'] == 1.0
    st = got['state']
    assert st['safety_violations'] == 0 and st['safety_status'] == 'NORMAL'


def test_trajectory_limiter_all_scales_speedj_instead_of_stopping(standin):
    s = standin('127.0.0.64', '--trajectory-limiter', 'all', '--joint-speed-limit', '90',
                '--speed-slider', '0.5')
    got = s.run("""
r = rtde_receive.RTDEReceiveInterface(HOST)
c = rtde_control.RTDEControlInterface(HOST)
c.speedJ([0, 0, 0, 0, 0, 1.0], 4.0, 0.0)
wait(lambda: abs(r.getActualQd()[5] - 0.5) < 1e-4, 3.0)  # the slider's half
half = [r.getActualQd()[5], r.getSpeedScaling()]
ctl('speed_slider 1')
c.speedJ([0, 0, 0, 0, 0, 3.0], 4.0, 0.0)
wait(lambda: abs(r.getActualQd()[5] - %r) < 5e-4, 3.0)  # the joint speed limit's cap
capped = [r.getActualQd()[5], r.getSpeedScaling()]
c.speedStop(10.0)
out(half=half, capped=capped, state=ctl('state'))
""" % (math.pi / 2 - JOINT_TOL,))
    assert got['half'] == [pytest.approx(0.5, abs=1e-3), 1.0]
    cap = math.pi / 2 - JOINT_TOL
    assert got['capped'][0] == pytest.approx(cap, abs=1e-3)
    assert got['capped'][1] == pytest.approx(cap / 3.0, abs=1e-3)
    assert got['state']['safety_violations'] == 0


def test_directtorque_running_away_is_a_protective_stop(standin):
    s = standin('127.0.0.65', '--version', '5.26.0', '--joint-speed-limit', '60')
    got = s.run("""
r = rtde_receive.RTDEReceiveInterface(HOST)
c = rtde_control.RTDEControlInterface(HOST)
oks = []
t0 = time.perf_counter()
while not r.isProtectiveStopped() and time.perf_counter() - t0 < 3.0:
    oks.append(c.directTorque([0, 0, 0, 0, 0, 1.5]))  # wrist 3 runs up to 1.4 rad/s
    time.sleep(0.002)  # commands at 500 Hz until the stop (3 s deadline)
stopped = r.isProtectiveStopped()
wait(lambda: max(map(abs, r.getActualQd())) < 1e-3, 2.0)
out(stopped=stopped, later=c.directTorque([0, 0, 0, 0, 0, 1.5]), state=ctl('state'))
""")
    assert got['stopped'] and not got['later']
    st = got['state']
    v = st['last_safety_violation']
    assert v['kind'] == 'joint_speed' and v['joint'] == 5
    assert math.radians(60) + JOINT_TOL < v['value'] < math.radians(60) + JOINT_TOL + 0.02
    assert _moved(st) and st['mode'] != 'torque' and st['safety_violations'] == 1


def test_controller_trips_once_and_brakes_without_tripping_again():
    c = Controller(parse_version('5.11.1'), limits=SafetyLimits(joint_speed=(math.pi / 2,) * 6))
    c.sim.dq[5] = c.driver.ref[5] = 1.6  # above 90 deg/s + 1.15 deg/s
    c.tick()
    v = c.state()['last_safety_violation']
    assert v['kind'] == 'joint_speed' and v['joint'] == 5 and v['value'] > 1.59
    for _ in range(200):
        c.tick()
    st = c.state()
    assert st['safety_violations'] == 1 and st['safety_status'] == 'PROTECTIVE_STOP'
    assert _moved(st)


@pytest.mark.parametrize('args, message', [
    (['--joint-speed-limit', '90,90'], '1 or 6'),
    (['--joint-speed-limit', 'fast'], 'numbers'),
    (['--joint-speed-limit', '1'], 'tolerance'),
    (['--tcp-speed-limit', '0'], 'tolerance'),
    (['--tcp-speed-limit', 'nan'], 'tolerance'),
    (['--speed-slider', '1.5'], '[0, 1]'),
    (['--trajectory-limiter', 'some'], 'invalid choice'),
])
def test_bad_safety_arguments_are_refused_clearly(args, message, capsys):
    with pytest.raises(SystemExit) as exit_:
        ucs.main(['--host', '127.0.0.69'] + args)
    assert exit_.value.code == 2 and message in capsys.readouterr().err
