"""The paper reproduction and the Monte-Carlo study: pinned outcome classes and the CLI."""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from vcs_ibvs.sim.kinematic_sim import Settings
from vcs_ibvs.sim.scenario import load_scenario
from vcs_ibvs.studies import monte_carlo, paper_sim
from waiting import wait_until

pytestmark = pytest.mark.unit

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def chunk(set_name, rig, method, size=20, seed=1):
    task = (set_name, rig, method, 0, size, seed, None)
    return monte_carlo.run_task(task)[1]


@pytest.mark.slow
def test_paper_scenario_outcomes(tmp_path):
    scenario = load_scenario()
    methods = ('classical_mean', 'classical_no_lever_arm', 'composite_paper',
               'composite_axis_angle', 'pbvs')
    results = paper_sim.run_methods(scenario, methods, settings=Settings(dt=0.02, t_max=15.0))
    rows = paper_sim.summary(results)
    for name in ('classical_mean', 'composite_paper', 'composite_axis_angle', 'pbvs'):
        assert rows[name]['outcome'] == 'converged', name
        assert rows[name]['position_error_mm'] < 1.0
    # the ablation without the lever arm leaves the field of view at once
    assert rows['classical_no_lever_arm']['outcome'] == 'fov'
    assert rows['classical_no_lever_arm']['t_end_s'] < 1.0
    # eq. 12 is slower than the exact Jacobian but gets there on the paper rig
    assert rows['composite_paper']['t_converged_s'] > rows['composite_axis_angle']['t_converged_s']
    paths = paper_sim.plot({k: results[k] for k in ('pbvs', 'classical_no_lever_arm')}, tmp_path)
    assert all(os.path.getsize(p) > 10000 for p in paths) and len(paths) == 3
    assert '| composite_paper | converged |' in paper_sim.format_table(rows)


@pytest.mark.slow
def test_exact_composite_converges_on_the_verged_rig_and_eq12_wanders():
    exact = chunk('nominal', 'verged', 'composite_axis_angle')
    assert exact['outcome'] == ['converged'] * 20
    paper = chunk('nominal', 'verged', 'composite_paper')
    assert paper['outcome'].count('timeout') >= 5
    slow = [o for o, e in zip(paper['outcome'], paper['orientation_error_deg'])
            if o == 'timeout' and e > 0.5]
    assert slow  # orientation error left at the end of the horizon


@pytest.mark.slow
def test_mean_of_pseudo_inverses_stalls_on_the_parallel_rig():
    r = chunk('nominal', 'parallel', 'classical_mean_pinv', size=40)
    stalled = [i for i, o in enumerate(r['outcome']) if o == 'stalled']
    assert stalled
    for i in stalled:  # a local minimum: no motion, error left
        assert r['position_error_mm'][i] > 1.0 or r['orientation_error_deg'][i] > 0.5
        assert r['control_norm'][i] < 0.01 * max(r['position_error_mm'][i] / 1e3,
                                                 np.radians(r['orientation_error_deg'][i]))


def test_the_90_deg_virtual_camera_fails_on_the_parallel_rig_but_the_rig_rotation_does_not():
    r90 = chunk('nominal', 'parallel', 'composite_axis_angle')
    assert r90['outcome'].count('singular') >= 10
    r0 = chunk('nominal', 'parallel', 'composite_rig_rotation')
    assert r0['outcome'] == ['converged'] * 20


def test_sampled_trials_are_paired_and_in_view():
    camera = monte_carlo.load_camera('verged', None)
    model = monte_carlo.square_marker_model(monte_carlo.MARKER_SIDE)
    a = monte_carlo.sample_poses(camera, np.random.default_rng(3), 50, 90.0, model)
    b = monte_carlo.sample_poses(camera, np.random.default_rng(3), 50, 90.0, model)
    assert np.array_equal(a[1], b[1])
    center = camera.rig.workspace_center - camera.origin_in_left
    assert np.abs(a[1] - center).max() <= monte_carlo.CUBE / 2
    facing = monte_carlo.facing_rotation(camera, a[1])
    angles = np.degrees(np.arccos(np.clip(
        (np.trace(np.swapaxes(a[0], 1, 2) @ facing, axis1=1, axis2=2) - 1) / 2, -1, 1)))
    assert angles.max() <= 90.0 + 1e-6


def test_wilson_interval():
    lo, hi = monte_carlo.wilson_interval(995, 1000)
    assert lo == pytest.approx(0.98838, abs=1e-4) and hi == pytest.approx(0.99786, abs=1e-4)
    assert monte_carlo.wilson_interval(0, 10)[0] == 0.0


@pytest.mark.process
def test_cli_writes_summary_json(tmp_path, capsys):
    out = tmp_path / 'mc.json'
    rc = monte_carlo.main(['--trials', '4', '--chunk', '2', '--sets', 'nominal,calibration',
                           '--rigs', 'paper', '--methods', 'pbvs,composite_axis_angle',
                           '--workers', '1', '--json', str(out), '--plots', str(tmp_path)])
    assert rc == 0
    report = json.loads(out.read_text())
    assert report['partial'] is False
    s = report['summary']['nominal']['paper']['composite_axis_angle']
    assert s['trials'] == 4 and sum(s['outcomes'].values()) == 4
    assert report['summary']['calibration']['paper']['pbvs']['trials'] == 4
    assert (tmp_path / 'monte_carlo_nominal.png').stat().st_size > 10000
    assert 'converged %' in capsys.readouterr().out


def test_cli_rejects_unknown_names():
    with pytest.raises(SystemExit):
        monte_carlo.main(['--methods', 'magic'])


@pytest.mark.process
def test_ctrl_c_keeps_the_trials_done(tmp_path):
    out = tmp_path / 'mc.json'
    proc = subprocess.Popen(
        [sys.executable, '-m', 'vcs_ibvs.studies.monte_carlo', '--trials', '400',
         '--chunk', '5', '--sets', 'nominal', '--rigs', 'paper', '--methods', 'classical_mean',
         '--workers', '1', '--json', str(out)], cwd=ROOT, stdout=subprocess.PIPE,
        stderr=subprocess.PIPE, text=True)
    wait_until(out.exists, 60.0, 'a partial JSON written while running', interval=0.2)
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 130, stderr
    report = json.loads(out.read_text())
    assert report['partial'] is True
    done = report['summary']['nominal']['paper']['classical_mean']['trials']
    assert 0 < done < 400 and '(partial)' in stdout and 'trials/s' in stderr


@pytest.mark.process
def test_the_demo_load_uses_its_share_of_a_core_and_ends_with_stop_load():
    from vcs_ibvs.demos.cpu_load import busy, start_load, stop_load
    from vcs_ibvs.demos.ur_demo import cpu_seconds
    cpu, t0 = time.thread_time(), time.monotonic()
    busy(0.3, seconds=0.2)
    used, elapsed = time.thread_time() - cpu, time.monotonic() - t0
    assert used <= 0.3 * elapsed + 0.01  # never more than its share (less on a busy machine)
    procs = start_load(1.5)  # above one core: two processes of 0.75
    try:
        assert len(procs) == 2
        named = {f'load {k}': p.pid for k, p in enumerate(procs)}
        wait_until(lambda: sum(cpu_seconds(named).values()) >= 0.05, 10.0,
                   'the load processes to spin (0.05 s of CPU)', interval=0.01)
    finally:
        stop_load(procs)
    assert all(p.poll() is not None for p in procs)
    assert start_load(0) == []
