"""The demo's output: progress and summary in measured and true terms, one folder per run."""

import json
import os
import re
import signal
import subprocess
import sys

import numpy as np
import pytest
from vcs_ibvs.demos import demo, package_latency, run_report

pytestmark = pytest.mark.unit

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def run_demo(cwd, *args):
    """Run ``python -m vcs_ibvs.demos.demo`` in ``cwd``; return the finished process."""
    out = subprocess.run([sys.executable, '-m', 'vcs_ibvs.demos.demo', *args], cwd=cwd,
                         capture_output=True, text=True, timeout=180,
                         env=dict(os.environ, PYTHONPATH=ROOT))
    assert out.returncode == 0, out.stderr
    return out


@pytest.mark.process
def test_two_runs_keep_two_folders_with_measured_and_true_errors(tmp_path):
    first = run_demo(tmp_path, '--seconds', '1.2')
    second = run_demo(tmp_path, '--seconds', '0.4')
    runs = tmp_path / 'runs' / 'demo'
    folders = sorted(p.name for p in runs.iterdir() if not p.is_symlink())
    assert len(folders) == 2, folders  # the second run did not replace the first
    assert os.readlink(runs / 'latest') == folders[1]
    for out, folder in ((first, folders[0]), (second, folders[1])):
        where = os.path.join('runs', 'demo', folder)
        assert f'outputs go to {where}' in out.stdout.splitlines()[0]
        assert f'outputs in {where} (also runs/demo/latest):' in out.stdout
    lines = [line for line in first.stdout.splitlines() if re.match(r' *[0-9.]+ s  \w', line)]
    assert lines, first.stdout
    for line in lines:  # the controller's error beside the ground truth, state once
        assert ' measured ' in line and ' true ' in line and line.count('servoing') == 1, line
        assert ' true       - px' not in line  # the ground truth was there
    assert 'visual position error, end (true)' in first.stdout
    assert 'visual position error, end (measured)' in first.stdout
    # a clean run warns of nothing (the first pairs came before their camera_info)
    assert '[WARN]' not in first.stdout + first.stderr, first.stderr
    assert 'errors_log.png' in first.stdout
    summary = json.loads((runs / folders[0] / 'summary.json').read_text())
    assert summary['args']['argv'] == ['--seconds', '1.2']
    assert summary['args']['parsed']['seconds'] == 1.2
    assert summary['args']['resolved']['out'] == os.path.join('runs', 'demo', folders[0])
    assert set(summary['versions']) >= {'vcs_ibvs', 'python', 'opencv'}
    meta = {'args', 'versions', 'units', 'outputs'}
    assert set(summary['units']) == set(summary) - meta
    assert summary['units']['max_joint_speed'] == 'rad/s'
    assert summary['final_measured_position_px'] >= 0.0
    assert 'errors_log.png' in summary['outputs']
    for name in ('errors_log.png', 'visual_errors.png', 'commands.png', 'cartesian_errors.png',
                 'feature_paths.png'):
        assert (runs / folders[0] / name).stat().st_size > 10000, name


def test_an_existing_out_folder_is_refused_in_one_line_unless_force(tmp_path, capsys):
    out = tmp_path / 'mine'
    out.mkdir()
    (out / 'notes.txt').write_text('keep me')
    with pytest.raises(SystemExit) as exc:
        demo.main(['--out', str(out), '--seconds', '1'])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(out) in err[0] and '--force' in err[0], err
    assert (out / 'notes.txt').read_text() == 'keep me'
    assert run_report.output_folder(str(out), True, str(tmp_path)) == str(out)
    assert os.listdir(out) == [] and 'replacing' in capsys.readouterr().out
    assert run_report.output_folder(str(tmp_path / 'new'), False, str(tmp_path)) == \
        str(tmp_path / 'new')


def test_default_folders_of_the_same_second_differ_and_latest_names_the_last(tmp_path):
    parent = str(tmp_path / 'runs')
    a = run_report.output_folder(None, False, parent, now=0.0)
    b = run_report.output_folder(None, False, parent, now=0.0)
    assert a != b and b == a + '-2'
    assert os.path.realpath(os.path.join(parent, 'latest')) == os.path.realpath(b)


def test_every_figure_has_a_unit():
    with pytest.raises(KeyError, match='speed_of_light'):
        run_report.units({'speed_of_light': 1.0})
    assert run_report.units({'a_px': 1, 'b_ms_p99': 2, 'detection_rate': 0.5}) == {
        'a_px': 'px', 'b_ms_p99': 'ms', 'detection_rate': run_report.UNITS['detection_rate']}


@pytest.mark.process
def test_the_ur_demo_counts_the_cpu_of_its_processes_and_their_children():
    from vcs_ibvs.demos.ur_demo import cpu_seconds
    # a parent that starts a child burning 0.5 s of CPU, as ur_driver starts its RTDE client
    burn = ('import sys, time\nt = time.process_time()\nwhile time.process_time() - t < 0.5:\n'
            '    pass\nprint("burnt", flush=True)\ntime.sleep(60)')
    parent = subprocess.Popen([sys.executable, '-c', 'import subprocess, sys; subprocess.run('
                               f'[sys.executable, "-c", {burn!r}])'], stdout=subprocess.PIPE,
                              text=True, start_new_session=True)
    try:
        # the parent is this process's child: named, it counts to itself, not to this one
        named = {'parent': parent.pid, 'this': os.getpid()}
        before = cpu_seconds(named)
        assert parent.stdout.readline().strip() == 'burnt'
        after = cpu_seconds(named)
        spent = after['parent'] - before['parent']
        assert 0.4 <= spent < 5.0, spent  # the child's 0.5 s (start-up before `before` aside)
        assert after['this'] - before['this'] < 0.3, (before, after)
        assert cpu_seconds({}) == {}
    finally:
        os.killpg(parent.pid, signal.SIGKILL)  # the child too
        parent.wait()


@pytest.mark.process
def test_the_ur_demo_spawns_every_runs_nodes_at_the_niceness_of_the_first():
    """The recording nices the demo after start-up; the next run's nodes inherited it (10, 19)."""
    snippet = ('import os, subprocess, sys\n'
               'from vcs_ibvs.demos.ur_demo import restore_niceness\n'
               'base = os.getpriority(os.PRIO_PROCESS, 0)\n'
               'os.nice(10)\n'
               'restored = restore_niceness(base)\n'
               'child = subprocess.run([sys.executable, "-c", "import os; print(os.getpriority('
               'os.PRIO_PROCESS, 0))"], capture_output=True, text=True).stdout\n'
               'print(base, restored, int(child))\n')
    done = subprocess.run([sys.executable, '-c', snippet], capture_output=True, text=True,
                          timeout=60, cwd=os.path.dirname(os.path.dirname(__file__)))
    base, restored, child = done.stdout.split()
    if restored == 'True':  # CAP_SYS_NICE (root, as here and in CI)
        assert int(child) == int(base)
    else:  # without it the next runs are niced, and the demo says so
        assert 'cannot return to niceness' in done.stderr and int(child) == int(base) + 10


@pytest.mark.process
def test_renice_sets_every_thread_of_a_process_not_only_its_main_one():
    """The camera simulator and the stand-in are reniced after their threads have started."""
    from vcs_ibvs.nodes.processes import renice
    code = ('import threading, time\n'
            'for _ in range(3):\n'
            '    threading.Thread(target=time.sleep, args=(60,), daemon=True).start()\n'
            'print("up", flush=True)\ntime.sleep(60)')
    proc = subprocess.Popen([sys.executable, '-c', code], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == 'up'
        base = os.getpriority(os.PRIO_PROCESS, proc.pid)
        renice(proc.pid, base + 3)
        tids = [int(t) for t in os.listdir(f'/proc/{proc.pid}/task')]
        assert len(tids) >= 4
        assert [os.getpriority(os.PRIO_PROCESS, t) for t in tids] == [base + 3] * len(tids)
    finally:
        proc.kill()
        proc.wait()
    renice(proc.pid, 5)  # a process gone: nothing to do, no error


def test_the_ur_demo_runs_the_perception_composed_or_separate():
    from vcs_ibvs.demos.ur_demo import cell_processes
    overrides = {'stereo_tracker': ['image_transport:=compressed'],
                 'stereo_camera_sim': ['jpeg_quality:=90']}
    composed = cell_processes('composed', overrides)
    assert [name for name, _ in composed] == ['stereo_camera_sim', 'perception',
                                              'visual_servo_controller']
    # each override to its node of the one process
    assert dict(composed)['perception'] == ['stereo_tracker:image_transport:=compressed']
    separate = dict(cell_processes('separate', overrides))
    assert list(separate) == ['stereo_camera_sim', 'stereo_tracker', 'virtual_composite',
                              'visual_servo_controller']
    assert separate['stereo_tracker'] == ['image_transport:=compressed']
    assert separate['virtual_composite'] == []


def test_the_package_latency_runs_from_the_images_sent_to_the_first_reference_from_them(
        tmp_path):
    from vcs_ibvs import topics
    from vcs_ibvs.io import ros
    from vcs_ibvs.io.bag import BagReader, BagWriter
    ms, t0 = 1_000_000, 1_700_000_000_000_000_000
    path = str(tmp_path / 'bag')
    with BagWriter(path) as writer:
        for k, stamp in enumerate((t0, t0 + 33 * ms, t0 + 66 * ms)):
            for role, after in (('target', 1), ('end_effector', 2)):  # the later one counts
                writer.write(topics.ground_truth(role), ros.pose_msg(
                    stamp, 'x', [0, 0, 0], np.eye(3)), stamp + 9 * ms, stamp + after * ms)
            for n, hold in enumerate((True, False, False)):  # controller: float seconds
                writer.write(topics.JOINT_REFERENCE, ros.joint_reference_msg(  # as the
                    list('abcdef'), int(stamp * 1e-9 * 1e9), [0] * 6, [0] * 6, hold=hold),
                    stamp + 20 * ms, stamp + (10 + k + n) * ms)
    with BagReader(path) as reader:
        got = package_latency.package_latencies_ms(reader)
    # published 2 ms after the stamp; the first servoing reference 11, 12, 13 ms after it
    assert np.allclose(got, [9.0, 10.0, 11.0])
    unsent = str(tmp_path / 'unsent')  # a recorder without send times: no figure, not a guess
    with BagWriter(unsent) as writer:
        writer.write(topics.ground_truth('target'), ros.pose_msg(t0, 'x', [0, 0, 0], np.eye(3)),
                     t0 + 9 * ms)
        writer.write(topics.JOINT_REFERENCE, ros.joint_reference_msg(
            list('abcdef'), t0, [0] * 6, [0] * 6), t0 + 5 * ms)
    with BagReader(unsent) as reader:
        assert package_latency.package_latencies_ms(reader).size == 0
