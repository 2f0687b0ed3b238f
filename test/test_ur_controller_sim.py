"""
The UR controller stand-in driven by the real ur_rtde 1.6.5 client, each in its own process.

ur_rtde's constructors block in C++ holding the GIL, so every client runs as a subprocess with
an external timeout and prints one JSON line (``StandIn.run``). Each stand-in serves its own
127.0.0.2x address.
"""

import json
import socket
import subprocess
import sys

import numpy as np
import pytest
from standin import PRELUDE, ROOT, StandIn
from vcs_ibvs.arm.sim import ArmSim, ArmSimConfig
from vcs_ibvs.arm.ur5 import UR5Model
from vcs_ibvs.ur_standin import ur_controller_sim as ucs
from vcs_ibvs.ur_standin.control_script import Motion
from vcs_ibvs.ur_standin.controller import Controller
from vcs_ibvs.ur_standin.motion import ArmDriver
from waiting import wait_until

pytestmark = pytest.mark.process

Q0 = (0.3, -1.2, 1.4, -1.6, -1.4, 0.5)


@pytest.fixture(scope='module')
def eseries():
    """Share one PolyScope 5.11.1 stand-in among the tests that leave it running."""
    s = StandIn('127.0.0.20', '--version', '5.11.1', '--q0', ','.join(map(str, Q0)))
    yield s
    s.stop()


def test_clients_construct_and_stream_the_simulated_state(eseries):
    got = eseries.run("""
r = rtde_receive.RTDEReceiveInterface(HOST)
c = rtde_control.RTDEControlInterface(HOST)


def streaming():
    st = ctl('state')
    return len(st['streams']) >= 2 and all(s['sent'] for s in st['streams']) and any(
        r.getActualQ()) and st


st = until(streaming, 5.0, 'both recipes streaming, a first sample received')
out(q=r.getActualQ(), state=st, running=c.isProgramRunning(), connected=[r.isConnected(),
    c.isConnected()], mode=r.getRobotMode(), safety=r.getSafetyMode())
""")
    assert got['connected'] == [True, True] and got['running']
    assert np.allclose(got['q'], Q0, atol=1e-9) and np.allclose(got['q'], got['state']['q'])
    assert got['mode'] == 7 and got['safety'] == 1  # RUNNING, NORMAL
    streams = sorted((s['outputs'], s['frequency'], s['input_recipes'])
                     for s in got['state']['streams'])
    # the control recipe (13 outputs, 23 input recipes), the receive recipe (58 at 5.11)
    assert streams == [(13, 500.0, 23), (58, 500.0, 0)]
    assert got['state']['program_state'] == 'PLAYING'


def test_speedj_moves_at_the_commanded_rate_and_speedstop_stops(eseries):
    got = eseries.run("""
r = rtde_receive.RTDEReceiveInterface(HOST)
c = rtde_control.RTDEControlInterface(HOST)
qd = [0.2, 0.0, 0.0, 0.0, 0.0, -0.3]
t_cmd = time.perf_counter()
ok = c.speedJ(qd, 4.0, 0.0)
wait(lambda: r.getActualQd()[0] != 0.0, 1.0)
latency = time.perf_counter() - t_cmd
until(lambda: max(abs(a - b) for a, b in zip(r.getActualQd(), qd)) < 1e-4, 2.0,
      'the commanded speed')
t0, q0 = r.getTimestamp(), r.getActualQ()
time.sleep(1.0)  # the window the rate is measured over (in controller time)
t1, q1 = r.getTimestamp(), r.getActualQ()
st = ctl('state')
stopped = c.speedStop(5.0)
# speedStop returns as the arm comes to rest; the receive client's sample may be one behind
wait(lambda: max(map(abs, r.getActualQd())) < 1e-3, 3.0)
out(ok=ok, latency=latency, rate=[(b - a) / (t1 - t0) for a, b in zip(q0, q1)], state=st,
    stopped=stopped, qd_after=r.getActualQd(), after=ctl('state'))
""")
    assert got['ok'] and got['stopped']
    rate = np.array(got['rate'])
    expected = np.array([0.2, 0, 0, 0, 0, -0.3])
    assert np.abs(rate - expected).max() < 0.05 * 0.2, rate
    assert got['state']['script']['commanded']['speedj'] == expected.tolist()
    assert np.abs(got['qd_after']).max() < 1e-3 and got['after']['motion'] == 'idle'
    assert got['latency'] < 0.05
    error, latency = np.abs(rate - expected).max(), got['latency'] * 1e3
    print(f'speedJ rate error {error:.2e} rad/s, command-to-state latency {latency:.1f} ms')


def test_servoj_reaches_its_target(eseries):
    got = eseries.run("""
r = rtde_receive.RTDEReceiveInterface(HOST)
c = rtde_control.RTDEControlInterface(HOST)
q = r.getActualQ()
target = [q[0] - 0.1, q[1] + 0.05, q[2], q[3], q[4], q[5] + 0.2]
end = time.perf_counter() + 10.0
while True:  # servoJ at 125 Hz until the arm rests at the target (about 1.2 s)
    ok = c.servoJ(target, 0.5, 0.5, 0.008, 0.1, 300)
    time.sleep(0.008)  # the stream's period
    if max(abs(a - b) for a, b in zip(r.getActualQ(), target)) < 1e-3 and \
            max(map(abs, r.getActualQd())) < 1e-2 or time.perf_counter() > end:
        break
st = ctl('state')
stop = c.servoStop(5.0)
out(ok=ok, target=target, q=r.getActualQ(), state=st, stop=stop)
""")
    assert got['ok'] and got['stop']
    assert np.abs(np.subtract(got['q'], got['target'])).max() < 2e-3
    assert np.allclose(got['state']['script']['commanded']['servoj'], got['target'])


def _stream_rate(standin_, expected):
    """Return (packets/s sent to a receive client, timestamp span / wall time, seen share)."""
    got = standin_.run("""
r = rtde_receive.RTDEReceiveInterface(HOST)
mine = lambda: max(ctl('state')['streams'], key=lambda s: s['id'])
seen, last = [], None
w0, s0 = time.perf_counter(), mine()
while time.perf_counter() - w0 < 1.0:
    t = r.getTimestamp()
    if t != last:
        seen.append(t)
        last = t
    time.sleep(0.0002)  # polling through the window measured (1 s of wall time)
s1 = mine()
out(seen=seen, wall=time.perf_counter() - w0, sent=s1['sent'] - s0['sent'],
    frequency=s1['frequency'])
""")
    seen = np.array(got['seen'])
    assert got['frequency'] == expected  # ur_rtde's default for the advertised version
    # the samples are stamped on the controller's period: every step between two seen is a
    # whole number of periods, one period the shortest (a poller starved under load sees
    # every other sample: its median step was 2 periods)
    steps = np.diff(seen) * expected
    assert np.allclose(steps, np.round(steps), atol=1e-6) and np.round(steps).min() == 1
    packets = got['sent'] / got['wall']
    assert packets == pytest.approx(expected, rel=0.05), packets
    pace = (seen[-1] - seen[0]) / got['wall']
    assert pace == pytest.approx(1.0, rel=0.05), pace  # controller time keeps real time
    return packets, pace, len(seen) * (1.0 / expected) / (seen[-1] - seen[0])


def test_eseries_streams_at_500_hz(eseries):
    packets, pace, share = _stream_rate(eseries, 500.0)
    print(f'500 Hz stream: {packets:.1f} packets/s, timestamps {pace:.3f} x real time, '
          f'{share:.0%} of them seen by polling the client')


def test_directtorque_is_a_no_op_below_polyscope_5_26(eseries):
    got = eseries.run("""
r = rtde_receive.RTDEReceiveInterface(HOST)
c = rtde_control.RTDEControlInterface(HOST)
q0 = r.getActualQ()
# the stimulus: 0.2 s of torque commands at 500 Hz (the sleep paces them)
oks = [c.directTorque([0, 0, 0, 0, 0, 1.5]) for _ in range(100) if time.sleep(0.002) is None]
until(lambda: ctl('state')['script']['ignored'].get('66', 0), 5.0,
      'the script to count a directTorque ignored', 0.02)
st = ctl('state')
out(oks=oks, q0=q0, q=r.getActualQ(), state=st)
""")
    assert all(got['oks'])  # an RT command: the client does not wait for the script
    assert np.abs(np.subtract(got['q'], got['q0'])).max() < 1e-6
    st = got['state']
    assert st['mode'] == 'velocity' and st['applied_torque'] is None
    assert st['script']['ignored'].get('66', 0) > 0 and 'torque' not in st['script']['commanded']


def test_a_second_control_client_is_refused_its_registers(eseries):
    got = eseries.run("""
c1 = rtde_control.RTDEControlInterface(HOST)
try:
    rtde_control.RTDEControlInterface(HOST)
    error = None
except RuntimeError as e:
    error = str(e)
out(error=error, running=c1.isProgramRunning())
""")
    assert got['error'] and 'already in use' in got['error']


def test_cb3_streams_at_125_hz_and_ignores_directtorque(standin):
    s = standin('127.0.0.22', '--version', '3.15.7')
    packets, pace, share = _stream_rate(s, 125.0)
    print(f'125 Hz stream: {packets:.1f} packets/s, timestamps {pace:.3f} x real time, '
          f'{share:.0%} of them seen by polling the client')
    got = s.run("""
r = rtde_receive.RTDEReceiveInterface(HOST)
c = rtde_control.RTDEControlInterface(HOST)
q0 = r.getActualQ()
# the stimulus: 0.2 s of torque commands at 250 Hz (the sleep paces them)
ok = all(c.directTorque([0, 0, 0, 0, 0, 1.5]) for _ in range(50) if time.sleep(0.004) is None)
until(lambda: ctl('state')['script']['ignored'].get('66', 0), 5.0,
      'the script to count a directTorque ignored', 0.02)
q1 = r.getActualQ()
sj = c.speedJ([0, 0, 0, 0, 0, 0.2], 2.0, 0.0)
wait(lambda: abs(r.getActualQd()[5] - 0.2) < 1e-4, 3.0)
out(ok=ok, moved=max(abs(a - b) for a, b in zip(q0, q1)), sj=sj, qd=r.getActualQd(),
    state=ctl('state'))
""")
    assert got['ok'] and got['moved'] < 1e-6 and got['sj']
    assert got['qd'][5] == pytest.approx(0.2, abs=1e-3)
    assert got['state']['script']['ignored'].get('66', 0) > 0


@pytest.mark.parametrize('host, mode, scale, torque, terminal', [
    # ur_rtde 1.6.5's script passes zero scales: the arm's viscous 0.5 N m s and Coulomb
    # 0.8 N m act in full on wrist 3: (1.5 - 0.8) / 0.5
    ('127.0.0.23', 'script', 0.5, 1.5, 1.4),
    # the sent scales 0.5 halve both: (1.0 - 0.4) / 0.25, within the joint speed limit
    ('127.0.0.31', 'sent', 0.5, 1.0, 2.4),
])
def test_directtorque_on_5_26_adds_gravity_of_the_nominal_model(
        standin, host, mode, scale, torque, terminal):
    s = standin(host, '--version', '5.26.0', '--q0', ','.join(map(str, Q0)),
                '--torque-scales', mode)
    got = s.run("""
r = rtde_receive.RTDEReceiveInterface(HOST)
c = rtde_control.RTDEControlInterface(HOST)
q0 = r.getActualQ()
scales = [%r] * 6
for _ in range(200):  # the stimulus: 0.4 s of torque commands at 500 Hz (the sleep paces them)
    ok = c.directTorque([0, 0, 0, 0, 0, %r], scales, scales)
    time.sleep(0.002)
# the script holds the last torque: wait for the terminal speed
wait(lambda: abs(r.getActualQd()[5] - %r) < 0.02 * %r, 3.0)
st = ctl('state')
stop = c.speedStop(10.0)
out(ok=ok, q0=q0, state=st, stop=stop, after=ctl('state'))
""" % (scale, torque, terminal, terminal))
    st, q0 = got['state'], np.array(got['q0'])
    assert got['ok'] and st['mode'] == 'torque'
    assert st['script']['commanded']['torque'][5] == torque
    added = np.array(st['applied_torque']) - [0, 0, 0, 0, 0, torque]
    assert np.allclose(added, UR5Model().gravity(st['applied_at_q']), atol=1e-9)
    assert st['dq'][5] == pytest.approx(terminal, rel=0.05)
    assert np.abs(np.subtract(st['q'], q0)[:5]).max() < 0.05
    assert got['stop'] and np.abs(got['after']['dq']).max() < 1e-3


def test_arm_driver_torque_mode_knows_no_payload():
    sims = [ArmSim(Q0, ArmSimConfig(rate_hz=1000, payload=p)) for p in (None, (2.0, (0, 0, .05)))]
    moved = []
    for sim in sims:
        driver = ArmDriver(sim, UR5Model())
        motion = Motion('torque', torque=(0.0,) * 6, viscous=(1.0,) * 6, coulomb=(1.0,) * 6)
        for _ in range(200):
            driver.apply(motion, 0.002)
            sim.step()
            sim.step()
        moved.append(np.abs(sim.q - Q0).max())
    assert moved[0] < 1e-6 < 0.01 < moved[1]  # the unknown payload sags


def test_watchdog_expiry_stops_the_program_and_reupload_recovers(standin):
    s = standin('127.0.0.24')
    got = s.run("""
r = rtde_receive.RTDEReceiveInterface(HOST)
c = rtde_control.RTDEControlInterface(HOST)
armed = c.setWatchdog(5.0)
for _ in range(25):  # the stimulus: 0.5 s kicked at 50 Hz (the sleep paces the kicks)
    c.kickWatchdog()
    time.sleep(0.02)
alive = c.isProgramRunning()
t0 = time.perf_counter()
wait(lambda: not c.isProgramRunning(), 2.0)
expired_after = time.perf_counter() - t0
st = ctl('state')
sj = c.speedJ([0.1] * 6, 1.0, 0.0)
up = c.reuploadScript()
again = wait(c.isProgramRunning, 3.0)
sj2 = c.speedJ([0.1, 0, 0, 0, 0, 0], 1.0, 0.0)
wait(lambda: abs(r.getActualQd()[0] - 0.1) < 1e-4, 3.0)
qd = r.getActualQd()
ctl('watchdog_expire')
fired = wait(lambda: not c.isProgramRunning(), 1.0)
out(armed=armed, alive=alive, expired_after=expired_after, state=st, sj=sj, up=up, again=again,
    sj2=sj2, qd=qd, fired=fired, after=ctl('state'))
""")
    assert got['armed'] and got['alive']
    assert 0.15 < got['expired_after'] < 0.6  # 1/f = 0.2 s after the last kick
    assert got['state']['last_stop_reason'] == 'watchdog'
    assert got['state']['program_state'] == 'STOPPED' and got['state']['runtime_state'] == 1
    assert not got['sj'] and got['up'] and got['again'] and got['sj2']
    assert got['qd'][0] == pytest.approx(0.1, abs=1e-3)
    assert got['fired'] and got['after']['last_stop_reason'] == 'watchdog'
    wait_until(lambda: np.abs(s.ctl('state')['dq']).max() < 1e-3, 5.0,
               'the arm to decelerate to rest', 0.02)


def test_protective_stop_blocks_commands_until_unlock_and_reupload(standin):
    s = standin('127.0.0.25', '--unlock-delay', '0.5')
    got = s.run("""
r = rtde_receive.RTDEReceiveInterface(HOST)
c = rtde_control.RTDEControlInterface(HOST)
c.speedJ([0.3, 0, 0, 0, 0, 0], 2.0, 0.0)
until(lambda: abs(r.getActualQd()[0] - 0.3) < 1e-4, 3.0, 'joint 0 at 0.3 rad/s')
ctl('protective_stop')
wait(lambda: r.isProtectiveStopped() and not c.isProgramRunning() and
     max(map(abs, r.getActualQd())) < 1e-3, 3.0)
stopped = [r.isProtectiveStopped(), r.getSafetyMode(), c.isProgramRunning(), r.getActualQd()]
fails = [c.speedJ([0.1] * 6, 1.0, 0.0), c.speedStop(5.0), c.servoJ(r.getActualQ(), 0.5, 0.5,
         0.008, 0.1, 300)]
d = dashboard_client.DashboardClient(HOST)
d.connect()
status = d.safetystatus()
try:
    d.unlockProtectiveStop()
    early = 'unlocked'
except Exception as e:
    early = str(e)

unlock(d)
up = c.reuploadScript()
running = wait(c.isProgramRunning, 3.0)
clear = wait(lambda: not r.isProtectiveStopped(), 2.0)  # the next samples carry the bits
sj = c.speedJ([0.0, 0.1, 0, 0, 0, 0], 2.0, 0.0)
wait(lambda: abs(r.getActualQd()[1] - 0.1) < 1e-4, 3.0)
qd = r.getActualQd()
c.speedStop(10.0)
trig = c.triggerProtectiveStop()
out(stopped=stopped, fails=fails, status=status, early=early, up=up, running=running,
    clear=clear, sj=sj, qd=qd, trig=trig, trig_stopped=wait(r.isProtectiveStopped, 3.0))
""")
    ps, mode, running, qd = got['stopped']
    assert ps and mode == 3 and not running and np.abs(qd).max() < 1e-3
    assert got['fails'] == [False, False, False]
    assert got['status'] == 'Safetystatus: PROTECTIVE_STOP'
    assert 'Cannot unlock protective stop' in got['early']
    assert got['up'] and got['running'] and got['clear'] and got['sj']
    assert got['qd'][1] == pytest.approx(0.1, abs=1e-3)
    assert got['trig'] and got['trig_stopped']


def test_protective_stop_can_pause_instead(standin):
    s = standin('127.0.0.28', '--protective-stop-pauses', '--unlock-delay', '0')
    with socket.create_connection((s.host, 30003)) as script:
        script.sendall(b'def rtde_control():\n  global reg_offset_int = 0\nend\n')
        wait_until(lambda: s.ctl('state')['program_state'] == 'PLAYING', 5.0,
                   'the script sent to port 30003 to play', 0.02)
        assert s.ctl('protective_stop') == 'ok'
        st = s.ctl('state')
        assert st['program_state'] == 'PAUSED' and st['runtime_state'] == 4
        with socket.create_connection((s.host, 29999)) as dash:
            f = dash.makefile('rw')
            f.readline()
            for command, reply in (('programState', 'PAUSED rtde_control'),
                                   ('unlock protective stop', 'Protective stop releasing'),
                                   ('play', 'Starting program')):
                f.write(command + '\n')
                f.flush()
                assert f.readline() == reply + '\n'
        assert s.ctl('state')['program_state'] == 'PLAYING'


def test_mute_and_close_disconnect_the_receive_client(standin):
    s = standin('127.0.0.26')
    got = s.run("""
r = rtde_receive.RTDEReceiveInterface(HOST)
ctl('mute')
t0 = time.perf_counter()
wait(lambda: not r.isConnected(), 5.0)
muted_after = time.perf_counter() - t0
ctl('unmute')
r2 = rtde_receive.RTDEReceiveInterface(HOST)
before = r2.isConnected()
ctl('close')
t0 = time.perf_counter()
gone = wait(lambda: not r2.isConnected(), 2.0)
out(muted_after=muted_after, before=before, gone=gone, closed_after=time.perf_counter() - t0)
""")
    assert 2.3 < got['muted_after'] < 3.5  # ur_rtde's 2.5 s read deadline
    assert got['before'] and got['gone'] and got['closed_after'] < 0.5


def test_killing_the_stand_in_disconnects_both_clients(standin):
    s = standin('127.0.0.27')
    client = subprocess.Popen([sys.executable, '-c', PRELUDE + """
r = rtde_receive.RTDEReceiveInterface(HOST)
c = rtde_control.RTDEControlInterface(HOST)
print('constructed', flush=True)
sys.stdin.readline()
t0 = time.perf_counter()
gone = wait(lambda: not r.isConnected() and not c.isConnected(), 5.0)
out(gone=gone, after=time.perf_counter() - t0, running=c.isProgramRunning())
""", s.host], cwd=ROOT, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert client.stdout.readline().strip() == 'constructed'
        s.proc.kill()
        s.proc.wait(5)
        client.stdin.write('\n')
        client.stdin.flush()
        out, _ = client.communicate(timeout=20)
    finally:
        client.kill()
    got = json.loads(out.strip().splitlines()[-1])
    assert got['gone'] and got['after'] < 3.0


def test_sigterm_exits_cleanly(standin):
    s = standin('127.0.0.29')
    assert s.stop() == 0


@pytest.mark.parametrize('args, message', [
    (['--host', '10.0.0.1'], 'loopback'),
    (['--host', 'robot'], 'IPv4'),
    (['--q0', '1,2,3'], 'needs 6'),
    (['--q0', '9,0,0,0,0,0'], 'joint limits'),
    (['--version', '4.1.0'], 'unsupported'),
    (['--version', '5.x'], 'a.b.c'),
    (['--fault', 'explode@1'], 'unknown fault kind'),
    (['--fault', 'mute'], 'KIND@SECONDS'),
])
def test_bad_arguments_are_refused_clearly(args, message, capsys):
    with pytest.raises(SystemExit) as exit_:
        ucs.main(['--host', '127.0.0.39'] + args)
    assert exit_.value.code == 2 and message in capsys.readouterr().err


def test_scheduled_faults_fire(standin):
    # 2 s after the stand-in started: a loaded machine may take a second to the first ctl
    s = standin('127.0.0.30', '--fault', 'protective_stop@2.0')
    assert s.ctl('state')['safety_status'] == 'NORMAL'
    wait_until(lambda: s.ctl('state')['safety_status'] == 'PROTECTIVE_STOP', 10.0,
               'the protective stop scheduled at 2 s', 0.02)
    assert s.ctl('explode').startswith('error: unknown command')


def test_tcp_poses_are_in_the_controllers_base_frame(standin):
    """A UR reports TCP poses in its Base frame: Rz(pi) from the URDF's base_link."""
    from vcs_ibvs.arm.ur5 import BASE_IN_BASE_LINK, UR5Model
    from vcs_ibvs.core.rotations import exp_so3
    q0 = [0.3, -1.2, 1.4, -1.6, -1.4, 0.5]
    s = standin('127.0.0.29', '--q0', ','.join(map(str, q0)))
    got = s.run("""
r = rtde_receive.RTDEReceiveInterface(HOST)
out(pose=r.getActualTCPPose())
""")
    R, p = UR5Model().marker_pose(np.array(q0))  # tool0 in base_link
    pose = np.array(got['pose'])
    assert np.allclose(pose[:3], BASE_IN_BASE_LINK.T @ p, atol=1e-9)
    assert np.allclose(exp_so3(pose[3:]), BASE_IN_BASE_LINK.T @ R, atol=1e-9)
    assert not np.allclose(pose[:3], p, atol=1e-3)  # the frames really differ here


def test_the_torque_hold_counts_the_ticks_one_torque_stays_applied():
    controller = Controller((5, 26, 0, 0))
    controller.motion = Motion('torque', torque=(0.0,) * 6)
    for ticks in (1, 1, 5, 2):  # a new torque command, then held for this many ticks
        controller.inputs_received += 1
        for _ in range(ticks):
            controller._count_torque_hold()
    hold = controller.state()['torque_hold']
    assert hold['commands'] == 4 and hold['max_ticks'] == 5 and hold['over_2_ticks'] == 1
    assert controller.state()['late_ticks'] == 0
