"""
A SIGINT or SIGTERM at any moment of a console script's start-up ends it as a later one would.

Each script is started as ``NODE &`` starts it from a shell script (SIGINT inherited ignored:
before the fix every signal up to the program's own handler was lost and the node ran on) or
from a terminal (SIGINT as Python's KeyboardInterrupt, which an import could swallow), and
signalled at its first instruction, 0.3 s later (importing), or after its first output line
(a later Ctrl-C: the reference). It must exit within DEADLINE_S with the code of that later
one. The first instruction: the program writes a byte just before it imports its module (as
its console script does), then the test waits for vcs_ibvs/__init__.py to hold the signals
(SIGTERM caught in /proc/PID/status; the deadline HOLD_WAIT_S): a signal before the package's
first line is Python's to take, not the package's.
"""

from concurrent.futures import ThreadPoolExecutor
import os
import select
import signal
import subprocess
import sys
import time

import pytest
from test_console_scripts import ROOT, SCRIPTS
from waiting import wait_until

pytestmark = pytest.mark.process

BAG = os.path.join(ROOT, 'bags', 'moving_target')
RIG = os.path.join(ROOT, 'config', 'stereo_verged.yaml')
# script: (arguments ({tmp}: a fresh folder), exit code on SIGINT, on SIGTERM, prints a line
# while it runs). The loops stop on both (0: the clean stop; the calibration's poses: 1, the arm
# held and the run 'interrupted'); the TOOLS end on KeyboardInterrupt (-2, bag_process: 130),
# die of SIGTERM (-15) and leave a SIGINT ignored after '&' ignored, as Python does.
PROGRAMS = {
    'stereo_tracker': ([], 0, 0, True),
    'virtual_composite': ([], 0, 0, True),
    'vcs_ibvs_perception': ([], 0, 0, True),
    'sim_arm': ([], 0, 0, True),
    'stereo_camera_sim': ([], 0, 0, True),
    'visual_servo_controller': ([], 0, 0, True),
    'ur_driver': (['--ros-args', '-p', 'robot_ip:=127.0.0.151'], 0, 0, True),
    'ur_controller_sim': (['--host', '127.0.0.152'], 0, 0, True),
    'bag_play': ([BAG, '--wait-timeout', '60'], 0, 0, True),
    'bag_record': (['{tmp}/bag', '/x'], 0, 0, False),
    'bag_info': ([BAG], -2, -15, False),
    'bag_reindex': (['{tmp}/none'], -2, -15, False),
    'bag_process': ([BAG, '{tmp}/out', '--rig', RIG], 130, -15, False),
    'vcs_ibvs_demo': (['--out', '{tmp}/demo', '--seconds', '60'], 0, 0, True),
    'vcs_ibvs_sim': (['--seconds', '60'], 0, 0, True),
    'vcs_ibvs_calibrate': (['poses', '--bag', '{tmp}/poses', '--rig', RIG, '--marker-id', '1',
                            '--marker-size', '0.05'], 1, 1, False),
    'vcs_ibvs_monitor': ([], 0, 0, True),
    'vcs_ibvs_foxglove': (['--port', '0'], 0, 0, True),
    'rviz_scene': ([], 0, 0, True),
    'vcs_ibvs_study': (['--preset', 'smoke', '--out', '{tmp}/study', '--scheduler', 'inline'],
                       130, -15, False),
}
TOOLS = ('bag_info', 'bag_reindex', 'bag_process', 'vcs_ibvs_study')
# from the signal to the exit: 0.1-3 s on an idle machine (the demo writes its report: 6 s),
# 20 s for the demo at a load of 20 on two cores; a lost signal runs on (the simulations: 60 s
# simulated, minutes)
DEADLINE_S = 60.0
START_S = 60.0  # for the first instruction or the first line
# from the first instruction to the package holding the signals: < 5 ms idle; a deadline for a
# loaded machine (a signal sent before would test Python's start-up, not the package)
HOLD_WAIT_S = 20.0
SIGTERM_CAUGHT = 1 << (signal.SIGTERM - 1)  # in /proc/PID/status SigCgt: the handlers are in
# In the HELD programs: time.sleep(WAIT) waits for a KeyboardInterrupt (WAIT is its deadline: the
# interrupt ends the sleep); time.sleep(0.1) holds a signal a while (under GRACE_S: the stimulus)
WAIT_S = 20.0
# (signal, moment, SIGINT ignored as after '&'); a moment: seconds after the first
# instruction, or 'line': after the first output line. Once the handlers are in, how SIGINT
# was inherited only matters to the TOOLS, which give it back (only a terminal's is taken)
CASES = [(signal.SIGINT, 0.0, True), (signal.SIGINT, 0.3, True), (signal.SIGINT, 0.0, False),
         (signal.SIGINT, 'line', False), (signal.SIGTERM, 0.0, False)]


def caught(pid):
    """Return the signal mask the process catches (0 once it is gone)."""
    try:
        with open(f'/proc/{pid}/status', encoding='ascii') as f:
            return next(int(line.split()[1], 16) for line in f if line.startswith('SigCgt'))
    except (OSError, StopIteration):
        return 0


def stop_once(name, sig, moment, ignored, tmp):
    """Start ``name``, send ``sig`` at ``moment``; return (code, seconds to exit, what it said)."""
    started, began = os.pipe()
    # not ignored: SIGINT as from a terminal, even when this run's own launcher ignores it
    # (a test run started by a shell with '&' hands SIG_IGN down to every child)
    default = '' if ignored else \
        'import signal; signal.signal(signal.SIGINT, signal.default_int_handler); '
    code = (f'{default}import os, sys; os.write({began}, b"."); sys.argv[0] = {name!r}; '
            f'from {SCRIPTS[name]} import main; sys.exit(main())')
    cmd = [sys.executable, '-c', code] + [a.format(tmp=tmp) for a in PROGRAMS[name][0]]
    if ignored:  # as a shell starts 'NODE &': SIGINT ignored
        cmd = ['/bin/sh', '-c', 'trap "" INT; exec "$0" "$@"'] + cmd
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, cwd=ROOT,
                            pass_fds=[began], env=dict(os.environ, PYTHONPATH=ROOT,
                                                       PYTHONUNBUFFERED='1'))
    os.close(began)
    said = b''
    try:
        deadline = time.monotonic() + START_S
        if moment == 'line':
            while b'\n' not in said and proc.poll() is None and time.monotonic() < deadline:
                if select.select([proc.stdout], [], [], 0.5)[0]:
                    said += os.read(proc.stdout.fileno(), 4096)
            assert b'\n' in said, f'{name}: no line within {START_S} s: {said!r}'
        else:
            assert select.select([started], [], [], START_S)[0], f'{name} never started'
            wait_until(lambda: caught(proc.pid) & SIGTERM_CAUGHT or proc.poll() is not None,
                       HOLD_WAIT_S, f'{name} to hold the signals (SigCgt)', interval=0.001)
            time.sleep(moment)  # the stimulus: the signal at this moment of the start-up
            if select.select([proc.stdout], [], [], 0)[0]:
                said += os.read(proc.stdout.fileno(), 4096)
            assert moment or not said, f'{name} spoke before its first instruction?: {said!r}'
        assert proc.poll() is None, f'{name} ended before the signal: {said!r}'
        sent = time.monotonic()
        proc.send_signal(sig)
        try:
            proc.wait(timeout=DEADLINE_S)
            code = proc.returncode
        except subprocess.TimeoutExpired:
            proc.kill()
            code = None
        seconds = time.monotonic() - sent
        return code, seconds, (said + proc.communicate()[0]).decode(errors='replace')
    finally:
        os.close(started)
        if proc.poll() is None:
            proc.kill()
            proc.communicate()


def applies(name, i):
    """Return whether case ``i`` applies to ``name`` (a line to wait for, a SIGINT taken)."""
    sig, moment, ignored = CASES[i]
    if name in TOOLS:
        return not ignored
    return (moment != 'line' or PROGRAMS[name][3]) and (ignored or sig != signal.SIGINT or
                                                        moment == 'line')


# case by case: never two of one program at once (the stand-in's ports)
JOBS = [(name, i) for i in range(len(CASES)) for name in PROGRAMS if applies(name, i)]


def job_id(name, i):
    """Return e.g. 'sim_arm-SIGINT-0.3s-bg' (bg: SIGINT ignored as after '&')."""
    sig, moment, ignored = CASES[i]
    when = 'line' if moment == 'line' else f'{moment}s'
    return '-'.join((name, signal.Signals(sig).name, when, 'bg' if ignored else 'fg'))


@pytest.fixture(scope='module')
def outcomes(request, tmp_path_factory):
    """Run the selected jobs, three at a time: {job: (code, seconds, output) or error}."""
    params = [item.callspec.params for item in request.session.items
              if getattr(item, 'module', None) is request.module and hasattr(item, 'callspec')]
    jobs = [job for job in JOBS if any(p.get('job') == job for p in params)]
    tmp = {job: str(tmp_path_factory.mktemp(job_id(*job))) for job in jobs}

    def one(job):
        try:
            return stop_once(job[0], *CASES[job[1]], tmp[job])
        except AssertionError as exc:  # the job's own test fails with it
            return exc
    with ThreadPoolExecutor(3) as pool:
        return dict(zip(jobs, pool.map(one, jobs)))


def test_every_console_script_is_signalled():
    assert sorted(PROGRAMS) == sorted(SCRIPTS)


@pytest.mark.process
@pytest.mark.parametrize('job', JOBS, ids=[job_id(*job) for job in JOBS])
def test_a_signal_at_start_up_ends_the_program_as_a_later_one(outcomes, job):
    name, i = job
    if isinstance(outcomes[job], AssertionError):
        raise outcomes[job]
    code, seconds, said = outcomes[job]
    expected = PROGRAMS[name][1 if CASES[i][0] == signal.SIGINT else 2]
    assert code is not None, f'{name} still running {seconds:.1f} s after the signal:\n{said}'
    assert code == expected, \
        f'{name}: exit code {code}, not {expected}, {seconds:.2f} s after the signal:\n{said}'


HELD = {  # what a process that imported the package does with a signal; what it prints
    # (unclaimed: delivered GRACE_S later; during an import: after it)
    'unclaimed': ('t = time.monotonic(); os.kill(os.getpid(), signal.SIGINT)\n'
                  'try:\n    time.sleep(WAIT)\nexcept KeyboardInterrupt:\n'
                  '    print("KeyboardInterrupt", time.monotonic() - t >= stopping.GRACE_S)',
                  'KeyboardInterrupt True'),
    'import': ('sys.path.insert(0, sys.argv[1])\n'
               'try:\n    import slow\n    print("imported")\n    time.sleep(WAIT)\n'
               'except KeyboardInterrupt:\n    print("KeyboardInterrupt")',
               'imported\nKeyboardInterrupt'),
    'claimed': ('os.kill(os.getpid(), signal.SIGINT); time.sleep(0.1)\n'
                'with stopping.claimed() as stop:\n    print(stop.is_set())\n'
                'try:\n    os.kill(os.getpid(), signal.SIGINT); time.sleep(WAIT)\n'
                'except KeyboardInterrupt:\n    print("after: KeyboardInterrupt")',
                'True\nafter: KeyboardInterrupt'),
    'released': ('os.kill(os.getpid(), signal.SIGINT); time.sleep(0.1)\n'
                 'try:\n    stopping.release()\nexcept KeyboardInterrupt:\n'
                 '    print("KeyboardInterrupt at release")', 'KeyboardInterrupt at release'),
    'SIGTERM': ('os.kill(os.getpid(), signal.SIGTERM); time.sleep(0.1); print("held")\n'
                'stopping.release(); print("lost")', 'held'),
}


@pytest.mark.process
@pytest.mark.parametrize('case', sorted(HELD))
def test_a_held_signal_is_claimed_released_or_delivered_after_the_imports(tmp_path, case):
    # a signal while imported; the stimulus: an import longer than GRACE_S (0.5 s)
    with open(tmp_path / 'slow.py', 'w', encoding='utf-8') as f:
        f.write('import os, signal, time\nos.kill(os.getpid(), signal.SIGINT)\ntime.sleep(0.7)\n')
    code = (f'import os, signal, sys, time\nfrom vcs_ibvs import stopping\nWAIT = {WAIT_S}\n'
            + HELD[case][0])
    out = subprocess.run([sys.executable, '-c', code, str(tmp_path)], capture_output=True,
                         text=True, timeout=60, env=dict(os.environ, PYTHONPATH=ROOT))
    assert out.stdout.strip() == HELD[case][1], out.stderr
    assert out.returncode == (-signal.SIGTERM if case == 'SIGTERM' else 0), out.stderr
