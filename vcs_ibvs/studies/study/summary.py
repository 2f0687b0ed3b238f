"""
summary.csv and pairs.csv, computed from trials.csv (never by hand).

summary.csv: one row per cell (table, the knobs, method, mode): ``n``, ``successes``, ``rate``
and its Wilson 95 % interval ``ci_low``/``ci_high``, the same for Cartesian success
(``successes_cartesian``, ``rate_cartesian``), and over the trials that succeeded the median
and the 90th percentile of each of :data:`SUMMARY_METRICS` (``median_X``, ``p90_X``), over
every trial of the cell those of :data:`EVERY_TRIAL_METRICS` (the corner error, the sliding
mode's tanh share, the adaptation's drift and gravity error, the sag while hidden).
pairs.csv: per cell without the method, per pair of methods, the replicates both ran, how many
only the first or only the second succeeded, and McNemar's exact p on those discordant pairs.
"""

import csv
import gzip
import io
import itertools
import math

from vcs_ibvs.atomic import write_text
from vcs_ibvs.studies.study.design import cell_columns, KNOBS, METHODS, MODES
from vcs_ibvs.studies.study.stats import mcnemar_exact, quantile, wilson

SUMMARY_METRICS = ('converged_s', 'final_px', 'final_deg', 'final_mm', 'max_joint_speed',
                   'not_servoing_share', 'limit_share', 'command_tv', 'chatter_share',
                   'chatter_rms', 'path_ratio', 'retreat_mm', 'fov_loss_share')
EVERY_TRIAL_METRICS = ('tanh_share', 'theta_drift', 'gravity_error_nm', 'sag_mm',
                       'occlusion_final_px', 'corner_rms_px', 'corner_p95_px')
SUCCESS = ('success', 'success_cartesian')


def text(value):
    """Return a CSV field: floats with 12 significant digits, booleans as 1/0."""
    if isinstance(value, bool):
        return str(int(value))
    if isinstance(value, float):
        return f'{value:.12g}'
    return str(value)


def read_rows(path):
    """
    Return the rows of a trials.csv as dicts of strings (a torn last line left out).

    A ``.gz`` path is read through gzip (the committed docs/study/trials.csv.gz).
    """
    opener = gzip.open if str(path).endswith('.gz') else open
    with opener(path, 'rt', newline='', encoding='utf-8') as f:
        reader = csv.DictReader(f)
        return [r for r in reader if None not in r and None not in r.values()]


def _number(value):
    try:
        return float(value)
    except ValueError:
        return math.nan


def _order(keys, cell):
    """Return a sort key of a cell: table, knobs (numbers as numbers), method, mode."""
    key = []
    for name, value in zip(keys, cell):
        if name == 'method':
            key.append((METHODS.index(value) if value in METHODS else len(METHODS), value))
        elif name == 'mode':
            key.append((MODES.index(value) if value in MODES else len(MODES), value))
        else:
            number = _number(value)
            key.append((0, number, '') if math.isfinite(number) else (1, 0.0, value))
    return key


def summary_rows(rows):
    """Return the summary.csv rows of trials.csv's rows, cells in the design's order."""
    keys = cell_columns()
    cells = {}
    for r in rows:
        cells.setdefault(tuple(r[k] for k in keys), []).append(r)
    out = []
    for cell, members in sorted(cells.items(), key=lambda item: _order(keys, item[0])):
        n = len(members)
        row = dict(zip(keys, cell))
        row['n'] = n
        for name, suffix in zip(SUCCESS, ('', '_cartesian')):
            k = sum(int(m[name]) for m in members)
            low, high = wilson(k, n)
            row.update({f'successes{suffix}': k, f'rate{suffix}': k / n,
                        f'ci_low{suffix}': low, f'ci_high{suffix}': high})
        converged = [m for m in members if int(m['success'])]
        for metric in SUMMARY_METRICS + EVERY_TRIAL_METRICS:
            values = [_number(m[metric])
                      for m in (converged if metric in SUMMARY_METRICS else members)]
            row[f'median_{metric}'] = quantile(values, 0.5)
            row[f'p90_{metric}'] = quantile(values, 0.9)
        out.append(row)
    return out


def pair_rows(rows):
    """Return the pairs.csv rows: McNemar between every two methods of a cell, paired by rep."""
    keys = ['table', *KNOBS, 'mode']
    groups = {}
    for r in rows:
        groups.setdefault(tuple(r[k] for k in keys), {}).setdefault(
            r['method'], {})[r['rep']] = int(r['success'])
    out = []
    for group, by_method in groups.items():
        methods = [m for m in METHODS if m in by_method]
        for a, b in itertools.combinations(methods, 2):
            reps = sorted(set(by_method[a]) & set(by_method[b]))
            a_only = sum(1 for r in reps if by_method[a][r] and not by_method[b][r])
            b_only = sum(1 for r in reps if by_method[b][r] and not by_method[a][r])
            out.append({**dict(zip(keys, group)), 'method_a': a, 'method_b': b,
                        'pairs': len(reps), 'a_only': a_only, 'b_only': b_only,
                        'p_mcnemar': mcnemar_exact(a_only, b_only)})
    return out


def write_csv(path, rows, columns):
    """Write rows (dicts) with the given columns, atomically (a reader sees old or new)."""
    buffer = io.StringIO(newline='')
    writer = csv.writer(buffer)
    writer.writerow(columns)
    for r in rows:
        writer.writerow([text(r[c]) for c in columns])
    write_text(path, buffer.getvalue())


def write_summaries(trials_path, summary_path, pairs_path):
    """Compute summary.csv and pairs.csv from trials.csv; return (cells, pairs) counts."""
    rows = read_rows(trials_path)
    cells, pairs = summary_rows(rows), pair_rows(rows)
    columns = cell_columns() + ['n']
    for suffix in ('', '_cartesian'):
        columns += [f'successes{suffix}', f'rate{suffix}', f'ci_low{suffix}',
                    f'ci_high{suffix}']
    columns += [f'{q}_{m}' for m in SUMMARY_METRICS + EVERY_TRIAL_METRICS
                for q in ('median', 'p90')]
    write_csv(summary_path, cells, columns)
    write_csv(pairs_path, pairs, ['table', *KNOBS, 'mode', 'method_a', 'method_b', 'pairs',
                                  'a_only', 'b_only', 'p_mcnemar'])
    return len(cells), len(pairs)
