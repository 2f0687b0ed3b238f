"""
Print a study's summary.csv as short tables, one per study table (its factors only).

Usage: ``python -m vcs_ibvs.studies.study.report DIR [--plots OUTDIR] [--verdicts FILE]``:
per cell the method, mode, n, the success rate with its Wilson 95 % interval, the Cartesian
success rate, and over the converged trials the median time to converge, final error (px,
mm), max joint speed and command total variation; then the pairs of methods whose McNemar p
is below 0.05 (DIR/pairs.csv); then the claims' verdicts (:mod:`.verdicts`). ``--plots``
writes, per table and factor (pooled over the others), success vs the factor with Wilson
bands, time to converge (median, p90) and chattering (median command TV) as PNGs;
``--verdicts`` writes the verdicts as a markdown block into FILE between its markers
(``--verdicts docs/study.md`` updates the page), or as the whole FILE if it has none.
"""

import os
import sys

from vcs_ibvs.atomic import write_text
from vcs_ibvs.cli import ArgumentParser
from vcs_ibvs.studies.study import plots, verdicts
from vcs_ibvs.studies.study.design import SHORT, TABLES
from vcs_ibvs.studies.study.summary import read_rows

VERDICTS_BEGIN = '<!-- verdicts: written by python -m vcs_ibvs.studies.study.report -->'
VERDICTS_END = '<!-- end of verdicts -->'

COLUMNS = (('median_converged_s', 't_conv s', '.2f'), ('median_final_px', 'px', '.3f'),
           ('median_final_mm', 'mm', '.2f'), ('median_max_joint_speed', 'v_max', '.2f'),
           ('median_command_tv', 'TV', '.1f'))


def _f(value, spec):
    try:
        return format(float(value), spec)
    except ValueError:
        return value


def lines(summary, pairs=()):
    """Return the report's lines of summary.csv rows (and pairs.csv rows)."""
    out = []
    for name, table in TABLES.items():
        rows = [r for r in summary if r['table'] == name]
        if not rows:
            continue
        factors = [k for k, _ in table.factors]
        out += ['', f'{name}: {table.title}']
        head = [SHORT[k] for k in factors] + ['method', 'mode', 'n', 'rate [95 % CI]', 'cart']
        body = [head + [c[1] for c in COLUMNS]]
        for r in rows:
            rate = f"{_f(r['rate'], '.2f')} [{_f(r['ci_low'], '.2f')}, {_f(r['ci_high'], '.2f')}]"
            cells = [r[k] for k in factors] + [r['method'], r['mode'], r['n'], rate,
                                               _f(r['rate_cartesian'], '.2f')]
            body.append(cells + [_f(r[c], spec) for c, _, spec in COLUMNS])
        widths = [max(len(row[i]) for row in body) for i in range(len(head) + len(COLUMNS))]
        out += ['  '.join(x.ljust(w) for x, w in zip(row, widths)).rstrip() for row in body]
        strong = [p for p in pairs if p['table'] == name and float(p['p_mcnemar']) < 0.05]
        for p in strong:
            levels = ' '.join(f'{SHORT[k]}={p[k]}' for k in factors)
            out.append(f"  McNemar {levels} {p['mode']}: {p['method_a']} only {p['a_only']}, "
                       f"{p['method_b']} only {p['b_only']} of {p['pairs']}, "
                       f"p = {float(p['p_mcnemar']):.3g}")
    return out


def verdict_block(summary, trials, source):
    """Return the markdown block of the verdicts (between the markers docs/study.md has)."""
    return '\n'.join([VERDICTS_BEGIN, '', f'Computed from {source}:', '',
                      *verdicts.lines(summary, trials), '', VERDICTS_END, ''])


def write_verdicts(path, block):
    """Write the block into ``path`` between its markers (if it has them), else as the file."""
    old = open(path, encoding='utf-8').read() if os.path.exists(path) else ''
    if VERDICTS_BEGIN in old and VERDICTS_END in old:
        head, rest = old.split(VERDICTS_BEGIN, 1)
        tail = rest.split(VERDICTS_END, 1)[1].lstrip('\n')
        block = head + block + ('\n' + tail if tail else '')
    write_text(path, block)


def main(argv=None):
    """Print the report of a study folder; optionally write its plots and verdicts."""
    parser = ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('dir', help='the study folder (its summary.csv, pairs.csv, trials.csv '
                        'or trials.csv.gz)')
    parser.add_argument('--plots', metavar='OUTDIR', help='write the PNG plots here')
    parser.add_argument('--verdicts', metavar='FILE',
                        help='write the verdicts as a markdown block to this file')
    args = parser.parse_args(argv)
    path = os.path.join(args.dir, 'summary.csv')
    if not os.path.exists(path):
        parser.error(f'{path}: no such file (run vcs_ibvs_study --out {args.dir} first)')
    pairs_path, trials_path = (os.path.join(args.dir, f) for f in ('pairs.csv', 'trials.csv'))
    if not os.path.exists(trials_path):  # the committed results hold it compressed
        trials_path += '.gz'
    pairs = read_rows(pairs_path) if os.path.exists(pairs_path) else []
    trials = read_rows(trials_path) if os.path.exists(trials_path) else []
    summary = read_rows(path)
    print('\n'.join(lines(summary, pairs)).lstrip('\n'))
    print('\nVerdicts:\n' + '\n'.join(verdicts.lines(summary, trials)))
    if args.plots:
        for written in plots.write_all(trials, args.plots):
            print(f'report: {written}')
    if args.verdicts:
        write_verdicts(args.verdicts, verdict_block(summary, trials, path))
        print(f'report: {args.verdicts}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
