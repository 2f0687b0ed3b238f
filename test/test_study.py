"""The closed-loop study (vcs_ibvs.studies.study): statistics, design, start poses, the runner."""

import csv
import gzip
import io
import math
import os

import numpy as np
import pytest
from vcs_ibvs.core.rotations import log_so3
from vcs_ibvs.core.servo import ServoSettings
from vcs_ibvs.sim.closed_loop import ClosedLoop, LoopConfig, LoopLog
from vcs_ibvs.studies.study import design, plots, report, runner, verdicts
from vcs_ibvs.studies.study.harness import calibration_of, loop_config, rig_of, run_trial, \
    stale_timeout
from vcs_ibvs.studies.study.metrics import before, corner_metrics, high_frequency, METRICS, \
    occlusion_metrics
from vcs_ibvs.studies.study.start_poses import START_SETS, StartPoses
from vcs_ibvs.studies.study.stats import mcnemar_exact, quantile, wilson, \
    wilson_half_width
from vcs_ibvs.studies.study.summary import pair_rows, SUMMARY_METRICS, summary_rows, text

pytestmark = pytest.mark.unit

TINY = ['Atiny-startS1-r000-composite_sosm-velocity', 'Atiny-startS3-r000-pbvs-velocity']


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
    trials = [t for t in design.trials('smoke', ('D',))
              if t.knob('base_deg') == 2.0 and t.knob('base_mm') == 10.0]
    poses = StartPoses()
    believed = [calibration_of(poses.scene, t) for t in trials]
    assert len(believed) == 4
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


def test_a_trials_csv_of_another_design_is_refused_not_appended_to(tmp_path, capsys):
    out = tmp_path / 'old'
    out.mkdir()
    old = [c for c in runner.COLUMNS if c not in ('rig_deg', 'rig_mm')]
    (out / 'trials.csv').write_text(','.join(old) + '\n', encoding='utf-8')
    before = (out / 'trials.csv').read_text(encoding='utf-8')
    assert runner.main(['--out', str(out), '--scheduler', 'inline', '--only', TINY[0]]) == 2
    assert 'without rig_deg, rig_mm' in capsys.readouterr().err
    assert (out / 'trials.csv').read_text(encoding='utf-8') == before


def test_the_command_line_refuses_unknown_trials_and_tables():
    with pytest.raises(SystemExit):
        runner.parse(['--only', 'A-nothing'])
    with pytest.raises(SystemExit):
        runner.parse(['--tables', 'A,Q'])
    assert len(runner.parse(['--preset', 'tiny', '--tables', 'A,B']).trials) == 4
    assert len(runner.parse(['--preset', 'tiny', '--tables', 'D,E,G']).trials) == 6


def test_the_estimate_sums_the_trials_cost_and_fits_the_full_preset_in_two_hours(capsys):
    assert runner.main(['--preset', 'full', '--estimate']) == 0
    last = capsys.readouterr().out.strip().splitlines()[-1]
    full = design.trials('full')
    cost = design.cpu_estimate(full)
    assert f'{len(full)} trials, about {cost:.0f} CPU s' in last
    assert cost / 2 <= 2 * 3600
    rendered = [t for t in full if t.knob('corners') == 'rendered']
    assert len(rendered) >= 100
    assert design.cpu_estimate(rendered[:1]) == pytest.approx(
        rendered[0].seconds * design.CPU_PER_SIM_S[rendered[0].mode] * design.RENDER_COST)


def test_table_d_runs_one_calibration_error_at_a_time():
    cells = {(t.knob('rig_deg'), t.knob('rig_mm'), t.knob('base_deg'), t.knob('base_mm'))
             for t in design.trials('full', ('D',))}
    rig = {(d, m) for d, m, b, s in cells if (d, m) != (0.0, 0.0)}
    assert rig == set(design.RIG_ERRORS[1:])
    assert all((d, m) == (0.0, 0.0) or (b, s) == (0.0, 0.0) for d, m, b, s in cells)
    assert len(cells) == 3 + 6  # three rig errors, the six base cells (none included)


def _angle_deg(R):
    return np.degrees(np.linalg.norm(log_so3(R)))


def test_the_rig_error_is_of_its_size_and_the_same_for_every_method():
    trials = [t for t in design.trials('smoke', ('D',)) if t.knob('rig_deg') == 1.0]
    poses = StartPoses()
    true = rig_of(poses.scene, replace_knobs(trials[0], rig_deg=0.0, rig_mm=0.0))
    assert true is None
    believed = [rig_of(poses.scene, t) for t in trials]
    assert len(believed) == 4
    for b in believed[1:]:
        assert np.array_equal(b.R_lr, believed[0].R_lr)
        assert np.array_equal(b.t_lr, believed[0].t_lr)
    from vcs_ibvs.core.rig import StereoRig
    rig = StereoRig.from_yaml(poses.scene.rig_file)
    assert _angle_deg(believed[0].R_lr @ rig.R_lr.T) == pytest.approx(1.0)
    assert np.linalg.norm(believed[0].t_lr - rig.t_lr) == pytest.approx(0.005)


def replace_knobs(trial, **values):
    from dataclasses import replace
    return replace(trial, knobs=tuple((k, values.get(k, v)) for k, v in trial.knobs))


def test_a_believed_rig_moves_the_visual_error_but_not_the_true_goal():
    (trial,) = [t for t in design.trials('smoke', ('D',))
                if t.knob('rig_deg') == 1.0 and t.method == 'classical']
    poses = StartPoses()
    logs = []
    for rig in (None, rig_of(poses.scene, trial)):
        loop = ClosedLoop(LoopConfig(render=False), poses.scene, rig=rig)
        loop._frame(0.0)
        logs.append(loop.log.finish())
        assert (loop.camera is loop.true_camera) == (rig is None)
    exact, off = logs
    # the Cartesian error is against the true rig's goal: the same; the visual error is the
    # believed rig's reading of the same pixels: not the same
    assert np.array_equal(exact.cartesian_error, off.cartesian_error)
    assert np.linalg.norm(exact.visual_error[0, :3] - off.visual_error[0, :3]) > 0.5
    assert np.allclose(exact.corner_error, 0.0)


def test_the_occlusion_hides_the_tool_marker_only_while_it_lasts():
    loop = ClosedLoop(LoopConfig(render=False, occlusion=(0.1, 0.2)), StartPoses().scene)
    for t in (0.0, 0.1, 0.29, 0.35):
        loop._frame(t)
    log = loop.log.finish()
    assert log.detected.tolist() == [[1, 1], [0, 1], [0, 1], [1, 1]]
    assert log.corner_error.shape == (2, 16)


def _log(frame_t, position_m, px):
    n = len(frame_t)
    visual = np.zeros((n, 6))
    visual[:, 0] = px
    cart = np.zeros((n, 6))
    cart[:, :3] = position_m
    t = np.arange(0.0, frame_t[-1] + 1e-9, 0.01)
    zeros = np.zeros((len(t), 6))
    return LoopLog(t=t, command=zeros, reference=zeros, q=zeros, dq=zeros,
                   state=['servoing'] * len(t), condition=np.ones(len(t)),
                   frame_t=np.asarray(frame_t, float), visual_error=visual,
                   cartesian_error=cart, detected=np.ones((n, 2)),
                   corner_error=np.zeros((0, 16)))


def test_the_sag_is_the_largest_move_while_hidden_and_its_log_is_cut_before():
    frame_t = np.arange(0.0, 3.0, 0.1)
    drop = np.where((frame_t >= 1.0) & (frame_t < 2.0), (frame_t - 1.0) * 0.01, 0.0)
    position = np.stack([np.zeros_like(frame_t), drop, np.zeros_like(frame_t)], axis=1)
    log = _log(frame_t, position, np.where(frame_t < 2.5, 0.3, 0.7))
    got = occlusion_metrics(log, (1.0, 1.0))
    assert got['sag_mm'] == pytest.approx(9.0)   # 0.9 s x 10 mm/s, the frame at 1.9 s
    assert got['occlusion_final_px'] == pytest.approx(0.7)
    assert all(math.isnan(v) for v in occlusion_metrics(log, None).values())
    cut = before(log, 1.0, 100.0)
    assert cut.frame_t[-1] < 1.0 and cut.t[-1] < 1.0 and len(cut.state) == 100


def test_the_corner_error_is_rms_and_p95_of_every_coordinate():
    log = _log([0.0], np.zeros((1, 3)), [0.0])
    assert all(math.isnan(v) for v in corner_metrics(log).values())
    log.corner_error = np.random.default_rng(3).normal(0.0, 0.2, (4000, 16))
    got = corner_metrics(log)
    assert got['corner_rms_px'] == pytest.approx(0.2, rel=0.02)
    assert got['corner_p95_px'] == pytest.approx(1.96 * 0.2, rel=0.03)


def test_success_needs_the_whole_window_inside_the_tolerance():
    from vcs_ibvs.studies.study import metrics

    class Loop:
        def __init__(self, log):
            self.log, self.config = log, LoopConfig()
            self.servo = type('S', (), {'settings': ServoSettings(),
                                        'law': type('L', (), {})()})()
            self.joint_loop = type('J', (), {'inertial': 1, 'theta': np.ones(1),
                                             'theta0': np.ones(1)})()
    frame_t = np.arange(0.0, 8.0, 0.1)
    inside_late = np.where(frame_t < 7.5, 2.0, 0.5)   # inside for the last 0.5 s only
    inside_early = np.where(frame_t < 5.0, 2.0, 0.5)
    zero = np.zeros((len(frame_t), 3))
    original = metrics.gravity_error
    metrics.gravity_error = lambda loop: np.zeros(6)
    try:
        late = metrics.trial_metrics(Loop(_log(frame_t, zero, inside_late)))
        early = metrics.trial_metrics(Loop(_log(frame_t, zero, inside_early)))
    finally:
        metrics.gravity_error = original
    assert late['converged_s'] == pytest.approx(7.5) and not late['success']
    assert early['success'] and early['success_cartesian']
    assert math.isnan(early['tanh_share']) and early['theta_drift'] == 0.0


@pytest.mark.slow
def test_tiny_trials_of_d_e_g_give_their_metrics():
    rows = {t.trial_id: run_trial(t) for t in design.trials('tiny', ('D', 'E', 'G'))}
    sosm = rows['Etiny-kg5-theta0.8-gamma2-r000-composite_sosm-torque']
    pbvs = rows['Etiny-kg5-theta0.8-gamma2-r000-pbvs-torque']
    assert 0.0 < sosm['tanh_share'] <= 1.0 and math.isnan(pbvs['tanh_share'])
    assert sosm['theta_drift'] > 0.0 and sosm['gravity_error_nm'] > 0.0  # gamma 2, 5 kg
    assert sosm['sag_mm'] >= 0.0 and math.isfinite(sosm['occlusion_final_px'])
    rendered = rows['Gtiny-cornersrendered-r000-composite_sosm-torque']
    gaussian = rows['Gtiny-cornersgaussian-r000-pbvs-torque']
    assert 0.0 < rendered['corner_rms_px'] < 0.2
    assert gaussian['corner_rms_px'] == pytest.approx(design.G_PIXEL_NOISE, rel=0.1)
    assert loop_config(design.trials('tiny', ('G',))[0]).render
    for row in rows.values():
        assert list(row)[-len(METRICS):] == list(METRICS)


def _summary_of(trial_rows):
    return [{k: text(v) for k, v in c.items()} for c in summary_rows(trial_rows)]


def _trial_row(table, method, rep, ok, **knobs):
    r = dict.fromkeys(runner.COLUMNS, '0')
    r.update({k: text(v) for k, v in design.KNOBS.items()})
    r.update({'table': table, 'method': method, 'mode': 'torque', 'rep': str(rep),
              'success': str(int(ok)), 'success_cartesian': str(int(ok)),
              'converged_s': '2.0', 'command_tv': '10', 'corner_rms_px': '0.012'})
    r.update({k: text(v) for k, v in knobs.items()})
    return r


def test_verdicts_are_computed_from_the_rates():
    rows = ([_trial_row('A', 'composite_sosm', i, True, start_set='S1') for i in range(40)]
            + [_trial_row('A', 'composite_sosm', i, i < 20, start_set='S2') for i in range(40)]
            + [_trial_row('G', m, i, True, corners=c, pixel_noise=design.G_PIXEL_NOISE)
               for m in ('classical',)
               for c in ('rendered', 'gaussian') for i in range(10)])
    lines = verdicts.lines(_summary_of(rows), [{k: text(v) for k, v in r.items()}
                                               for r in rows])
    (a,) = [x for x in lines if x.startswith('- **A')]
    assert 'holds only at start_set=S1 mode=torque' in a and '20/40 = 0.50' in a
    assert 'undecided' not in a
    few = verdicts.lines(_summary_of(rows[:3]))[0]   # 3 of 3: the interval straddles 0.9
    assert ': undecided (too few trials' in few and '3/3 = 1.00' in few
    (b,) = [x for x in lines if x.startswith('- **B')]
    assert 'not measured' in b
    (g,) = [x for x in lines if x.startswith('- **G')]
    # 10 pairs decide nothing about the outcomes (MIN_PAIRS); the corner error holds
    assert ': holds; undecided at outcomes (' in g and 'McNemar p = 1' in g
    rows = [r for r in rows if r['table'] == 'G']
    rows += [dict(r, rep=str(int(r['rep']) + 10)) for r in rows]   # 20 pairs
    for r in rows:
        r['success'] = str(int(r['corners'] == 'rendered' or int(r['rep']) < 2))
    (g,) = [x for x in verdicts.lines(_summary_of(rows), rows) if x.startswith('- **G')]
    assert ': holds only at corner error (' in g
    assert 'rendered only 18, Gaussian only 0' in g and 'McNemar p = 7.63e-06' in g


def test_the_report_writes_plots_and_the_verdict_block(tmp_path):
    pytest.importorskip('matplotlib')
    rows = [_trial_row('B', m, i, i % 3 > 0, pixel_noise=n) for m in ('composite_sosm',
            'classical') for n in (0.0, 0.2) for i in range(6)]
    folder = tmp_path / 'study'
    folder.mkdir()
    runner_columns = runner.COLUMNS
    from vcs_ibvs.studies.study.summary import write_csv, write_summaries
    write_csv(folder / 'trials.csv', rows, runner_columns)
    write_summaries(folder / 'trials.csv', folder / 'summary.csv', folder / 'pairs.csv')
    page = tmp_path / 'page.md'
    page.write_text(f'before\n{report.VERDICTS_BEGIN}\nold\n{report.VERDICTS_END}\nafter\n')
    assert report.main([str(folder), '--plots', str(tmp_path / 'plots'),
                        '--verdicts', str(page)]) == 0
    assert sorted(os.listdir(tmp_path / 'plots')) == ['B_chatter.png', 'B_converge.png',
                                                      'B_success.png']
    written = page.read_text()
    assert written.startswith('before\n') and written.endswith(f'{report.VERDICTS_END}\n\nafter\n')
    assert 'old' not in written and '- **B, chattering-free' in written
    points = plots.series(rows, 'pixel_noise', 'success')[('classical', 'torque')]
    assert [p[0] for p in points] == ['0', '0.2']
    assert points[0][1] == pytest.approx(4 / 6) and points[0][2:] == wilson(4, 6)


def test_the_report_reads_the_committed_trials_csv_gz_as_the_plain_file(tmp_path, capsys):
    rows = [_trial_row('B', m, i, i % 3 > 0, pixel_noise=n) for m in ('composite_sosm',
            'classical') for n in (0.0, 0.2) for i in range(6)]
    from vcs_ibvs.studies.study.summary import read_rows, write_csv, write_summaries
    plain, packed = tmp_path / 'plain', tmp_path / 'packed'
    for folder in (plain, packed):
        folder.mkdir()
        write_csv(folder / 'trials.csv', rows, runner.COLUMNS)
        write_summaries(folder / 'trials.csv', folder / 'summary.csv', folder / 'pairs.csv')
    with open(packed / 'trials.csv', 'rb') as f, gzip.open(packed / 'trials.csv.gz', 'wb') as z:
        z.write(f.read())
    os.remove(packed / 'trials.csv')
    assert read_rows(str(packed / 'trials.csv.gz')) == read_rows(str(plain / 'trials.csv'))
    printed = []
    for folder in (plain, packed):
        assert report.main([str(folder)]) == 0
        printed.append(capsys.readouterr().out)
    assert printed[0] == printed[1] and '- **B, chattering-free' in printed[1]
