"""
Print a study's summary.csv as short tables, one per study table (its factors only).

Usage: ``python -m vcs_ibvs.studies.study.report DIR``: per cell the method, mode, n, the
success rate with its Wilson 95 % interval, the Cartesian success rate, and over the converged
trials the median time to converge, final error (px, mm), max joint speed and command total
variation; then the pairs of methods whose McNemar p is below 0.05 (DIR/pairs.csv).
"""

import os
import sys

from vcs_ibvs.cli import ArgumentParser
from vcs_ibvs.studies.study.design import SHORT, TABLES
from vcs_ibvs.studies.study.summary import read_rows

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


def main(argv=None):
    """Print the report of a study folder."""
    parser = ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('dir', help='the study folder (its summary.csv and pairs.csv)')
    args = parser.parse_args(argv)
    path = os.path.join(args.dir, 'summary.csv')
    if not os.path.exists(path):
        parser.error(f'{path}: no such file (run vcs_ibvs_study --out {args.dir} first)')
    pairs_path = os.path.join(args.dir, 'pairs.csv')
    pairs = read_rows(pairs_path) if os.path.exists(pairs_path) else []
    print('\n'.join(lines(read_rows(path), pairs)).lstrip('\n'))
    return 0


if __name__ == '__main__':
    sys.exit(main())
