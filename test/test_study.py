"""The closed-loop study (vcs_ibvs.studies.study): statistics, design, start poses, the runner."""

import csv
import io
import math
import os

import numpy as np
import pytest
from vcs_ibvs.studies.study import design, report, runner
from vcs_ibvs.studies.study.harness import calibration_of, stale_timeout
from vcs_ibvs.studies.study.metrics import high_frequency, METRICS
from vcs_ibvs.studies.study.start_poses import START_SETS, StartPoses
from vcs_ibvs.studies.study.stats import mcnemar_exact, quantile, wilson, \
    wilson_half_width
from vcs_ibvs.studies.study.summary import pair_rows, SUMMARY_METRICS, summary_rows, text

pytestmark = pytest.mark.unit

TINY = ['Atiny-startS1-r000-composite_sosm-velocity', 'Atiny-startS1-r000-composite_p-velocity']


@pytest.mark.parametrize('k, n, low, high', [
    (8, 10, 0.4901625, 0.9433178), (0, 10, 0.0, 0.2775328), (10, 10, 0.7224672, 1.0),
    (5, 10, 0.2365931, 0.7634069), (45, 50, 0.7864, 0.9565)])
def test_wilson_interval_matches_known_values(k, n, low, high):
    got = wilson(k, n)
    assert got == pytest.approx((low, high), abs=1e-4)


def test_wilson_of_no_trials_is_nan_and_of_impossible_counts_an_error():
    assert all(math.isnan(x) for x in wilson(0, 0))
    with pytest.raises(ValueError):
        wilson(11, 10)
    assert wilson_half_width(100, 0.5) == pytest.approx(0.0962, abs=1e-3)


@pytest.mark.parametrize('b, c, p', [
    (1, 9, 22 / 1024), (9, 1, 22 / 1024), (0, 0, 1.0), (5, 5, 1.0), (0, 6, 2 / 64),
    (2, 8, 2 * 56 / 1024), (3, 4, 1.0)])
def test_mcnemar_exact_matches_the_binomial_tail(b, c, p):
    assert mcnemar_exact(b, c) == pytest.approx(p, rel=1e-12)


def test_quantile_skips_nan_and_interpolates():
    assert quantile([3.0, math.nan, 1.0, 2.0], 0.5) == 2.0
    assert quantile([0.0, 10.0], 0.9) == pytest.approx(9.0)
    assert math.isnan(quantile([math.nan], 0.5))


def test_high_frequency_share_and_rms_of_a_pure_tone():
    t = np.arange(1000) / 500.0
    share, rms = high_frequency(np.sin(2 * np.pi * 50 * t)[:, None], 500.0)
    assert share == pytest.approx(1.0) and rms == pytest.approx(np.sqrt(0.5))
    share, _ = high_frequency(np.sin(2 * np.pi * 2 * t)[:, None], 500.0)
    assert share < 1e-9


def test_trial_ids_are_unique_and_every_smoke_trial_is_the_full_ones():
    every = design.every_trial()
    full = {t.trial_id: t for t in design.trials('full')}
    smoke = design.trials('smoke')
    assert len({t.trial_id for t in design.trials('full')}) == len(full)
    assert all(full[t.trial_id] == t for t in smoke)
    assert set(every) >= set(full) | {t.trial_id for t in design.trials('tiny')}


def test_trials_are_paired_within_a_replicate():
    by_rep = {}
    for t in design.trials('medium', ('B',)):
        by_rep.setdefault(t.rep, set()).add(t.seed)
    assert all(len(seeds) == 1 for seeds in by_rep.values())
    assert len({s for seeds in by_rep.values() for s in seeds}) == len(by_rep)
    cells = {(t.knob('pixel_noise'), t.rep) for t in design.trials('medium', ('B',))}
    assert len(cells) * 8 == len(design.trials('medium', ('B',)))  # 4 methods x 2 modes


def test_a_table_fixes_what_it_does_not_vary():
    for t in design.trials('smoke', ('C',)):
        assert t.knob('pixel_noise') == 0.2 and t.mode == 'torque'
        assert t.knob('start_set') == 'S1'


def test_stale_timeout_leaves_two_camera_periods_and_the_latency():
    assert stale_timeout(30.0, 0.03) == pytest.approx(0.1)
    assert stale_timeout(10.0, 0.1) == pytest.approx(0.3)


def test_the_calibration_error_is_of_its_size_and_the_same_for_every_method():
    trials = [t for t in design.trials('smoke', ('D',)) if t.rep == 0]
    poses = StartPoses()
    believed = [calibration_of(poses.scene, t) for t in trials]
    for b in believed[1:]:
        assert np.array_equal(b.base_R, believed[0].base_R)
    shift = np.linalg.norm(believed[0].base_t - poses.scene.base_t)
    assert shift == pytest.approx(0.010)
    angle = np.degrees(np.arccos((np.trace(believed[0].base_R @ poses.scene.base_R.T) - 1) / 2))
    assert angle == pytest.approx(2.0)


@pytest.mark.slow
def test_start_poses_are_deterministic_feasible_and_in_their_band():
    poses = StartPoses()
    R_g, t_g = poses.goal
    for name, band in START_SETS.items():
        q = poses.start(name, 12345)
        assert np.array_equal(q, poses.start(name, 12345))
        assert poses.feasible(q)
        marker = poses.scene.end_effector_marker(poses.robot, q)
        distance = np.linalg.norm(marker.t - t_g)
        assert band.translation[0] - 1e-3 <= distance <= band.translation[1] + 1e-3


def test_summary_and_pairs_from_rows():
    def row(method, rep, ok):
        r = dict.fromkeys(runner.COLUMNS, '0')
        r.update({'table': 'B', 'method': method, 'mode': 'torque', 'rep': str(rep),
                  'success': str(int(ok)), 'converged_s': str(1.0 + rep)})
        return r
    rows = ([row('composite_sosm', i, True) for i in range(10)]
            + [row('classical', i, i == 0) for i in range(10)])
    cells = summary_rows(rows)
    assert [(c['method'], c['n'], c['successes']) for c in cells] == [
        ('composite_sosm', 10, 10), ('classical', 10, 1)]
    assert cells[0]['ci_low'] == pytest.approx(wilson(10, 10)[0])
    assert cells[0]['median_converged_s'] == pytest.approx(5.5)
    assert cells[1]['median_converged_s'] == pytest.approx(1.0)
    (pair,) = pair_rows(rows)
    assert (pair['method_a'], pair['method_b'], pair['pairs'], pair['a_only'],
            pair['b_only']) == ('composite_sosm', 'classical', 10, 9, 0)
    assert pair['p_mcnemar'] == pytest.approx(mcnemar_exact(9, 0))
    assert set(SUMMARY_METRICS) <= set(METRICS)
    printed = report.lines([{k: text(v) for k, v in c.items()} for c in cells],
                           [{k: text(v) for k, v in pair.items()}])
    assert printed[1].startswith('B: ') and printed[2].split()[:3] == ['noise', 'method', 'mode']
    assert printed[3].split()[:5] == ['0', 'composite_sosm', 'torque', '10', '1.00']
    assert printed[-1].startswith('  McNemar noise=0 torque: composite_sosm only 9, classical')


def read(path):
    with open(path, newline='', encoding='utf-8') as f:
        return list(csv.DictReader(f))


def run(out, *extra):
    stream = io.StringIO()
    args = runner.parse(['--out', str(out), '--scheduler', 'inline', *extra])
    done, failed, _ = runner.run(args, stream)
    return done, failed, stream.getvalue()


@pytest.mark.slow
def test_the_runner_writes_resumes_and_reproduces_a_trial(tmp_path):
    out = tmp_path / 'study'
    done, failed, text = run(out, '--only', *TINY)
    assert (done, failed) == (2, 0)
    assert 'study: 2/2 trials (2 ok, 0 failed' in text
    rows = read(out / 'trials.csv')
    assert list(rows[0]) == runner.COLUMNS and [r['trial_id'] for r in rows] == TINY
    for column in ('trial_id', 'table', 'method', 'mode', 'start_set', 'pixel_noise', 'seed',
                   'success', 'converged_s', 'final_px', 'final_mm', 'max_joint_speed'):
        assert column in rows[0]
    summary = read(out / 'summary.csv')
    assert len(summary) == 2 and summary[0]['n'] == '1'
    for column in ('table', 'start_set', 'method', 'mode', 'n', 'successes', 'rate', 'ci_low',
                   'ci_high', 'median_converged_s', 'p90_final_px'):
        assert column in summary[0]
    assert os.path.exists(out / 'pairs.csv') and read(out / 'failed.csv') == []
    # resumable: nothing runs again
    assert run(out, '--only', *TINY)[:2] == (0, 0)
    assert len(read(out / 'trials.csv')) == 2
    # a torn last line (a crash while writing) is cut and that trial runs again
    with open(out / 'trials.csv', 'rb+') as f:
        f.truncate(os.path.getsize(out / 'trials.csv') - 40)
    assert run(out, '--only', *TINY)[:2] == (1, 0)
    assert read(out / 'trials.csv') == rows
    # the same id in a fresh folder gives the same row
    again = tmp_path / 'again'
    assert run(again, '--only', TINY[1])[:2] == (1, 0)
    assert read(again / 'trials.csv') == [rows[1]]


def test_the_command_line_refuses_unknown_trials_and_tables():
    with pytest.raises(SystemExit):
        runner.parse(['--only', 'A-nothing'])
    with pytest.raises(SystemExit):
        runner.parse(['--tables', 'A,Q'])
    assert len(runner.parse(['--preset', 'tiny', '--tables', 'A,B']).trials) == 4
