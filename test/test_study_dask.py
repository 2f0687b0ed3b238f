"""The study's runner on a Dask LocalCluster of worker processes gives the rows it gives inline."""

import csv
import subprocess
import sys

import pytest

pytestmark = pytest.mark.process

TINY = ['Atiny-startS1-r000-composite_sosm-velocity', 'Btiny-noise0-r000-composite_sosm-torque']


def read(path):
    with open(path, newline='', encoding='utf-8') as f:
        return list(csv.DictReader(f))


def study(*args):
    return subprocess.run([sys.executable, '-m', 'vcs_ibvs.studies.study', *args],
                          capture_output=True, text=True, timeout=300)


def test_a_local_cluster_runs_the_trials_as_inline_does(tmp_path):
    cluster = study('--only', *TINY, '--workers', '1', '--out', str(tmp_path / 'dask'))
    assert cluster.returncode == 0, cluster.stderr[-2000:]
    assert 'study: 2/2 trials (2 ok, 0 failed' in cluster.stderr
    inline = study('--only', *TINY, '--scheduler', 'inline', '--out', str(tmp_path / 'inline'))
    assert inline.returncode == 0, inline.stderr[-2000:]
    by_id = {r['trial_id']: r for r in read(tmp_path / 'inline' / 'trials.csv')}
    rows = read(tmp_path / 'dask' / 'trials.csv')
    assert sorted(r['trial_id'] for r in rows) == sorted(TINY)
    assert all(r == by_id[r['trial_id']] for r in rows)
    # --only prints the rows: the header and one line per trial
    assert len(cluster.stdout.strip().splitlines()) == 3
    again = study('--only', *TINY, '--workers', '1', '--out', str(tmp_path / 'dask'))
    assert again.returncode == 0 and 'study: 0/0 trials' in again.stderr
