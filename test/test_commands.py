"""
Every command the Makefile and the docs name still runs: its ``--help`` exits 0 with a usage.

The ``python -m`` modules of the Makefile's targets and of README.md, bags/README.md and docs/
run here; README's list of console scripts is setup.py's, whose ``--help`` test_console_scripts
runs.
"""

from concurrent.futures import ThreadPoolExecutor
import glob
import os
import re
import subprocess
import sys

import pytest

pytestmark = pytest.mark.process

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DOCS = [os.path.join(ROOT, 'README.md'), os.path.join(ROOT, 'bags', 'README.md')] + sorted(
    glob.glob(os.path.join(ROOT, 'docs', '*.md')))
MODULE = re.compile(r'-m (vcs_ibvs(?:\.\w+)+)')


def read(path):
    """Return a text file's content."""
    with open(path, encoding='utf-8') as f:
        return f.read()


def make_modules():
    """Return the modules the Makefile's targets run (``$(DEMO)``: both demos)."""
    text = read(os.path.join(ROOT, 'Makefile'))
    demos = re.search(r'DEMO := \$\(if \$\(filter ur,\$\(ROBOT\)\),(\w+),(\w+)\)', text).groups()
    names = set()
    for name in MODULE.findall(text.replace('$(DEMO)', 'DEMO')):
        names |= {name.replace('DEMO', d) for d in demos} if name.endswith('.DEMO') else {name}
    return names


def doc_modules():
    """Return the ``python -m`` modules the docs name."""
    return {m for path in DOCS for m in MODULE.findall(read(path))}


def scripts():
    """Return the console scripts of setup.py."""
    return set(re.findall(r"'(\w+) = [\w.]+:main'", read(os.path.join(ROOT, 'setup.py'))))


def test_the_readme_lists_every_console_script_and_no_other():
    listed = re.search(r'Console scripts \(each answers `--help`\): (.*?)\.\n\n',
                       read(os.path.join(ROOT, 'README.md')), re.S).group(1)
    assert set(re.findall(r'`(\w+)`', listed)) == scripts()


@pytest.fixture(scope='module')
def helps():
    """Run every module's ``--help`` at once, two at a time."""
    def run(module):
        try:
            return subprocess.run([sys.executable, '-m', module, '--help'], capture_output=True,
                                  text=True, timeout=120, cwd=ROOT)
        except subprocess.TimeoutExpired:  # started and ran instead of answering
            return subprocess.CompletedProcess(module, 'timed out after 120 s', '', '')
    modules = sorted(make_modules() | doc_modules())
    with ThreadPoolExecutor(2) as pool:
        return dict(zip(modules, pool.map(run, modules)))


def test_the_makefile_and_the_docs_name_modules():
    assert {'vcs_ibvs.demos.demo', 'vcs_ibvs.demos.ur_demo', 'vcs_ibvs.demos.paper_demo',
            'vcs_ibvs.studies.bench'} <= make_modules()
    assert len(doc_modules()) >= 10


def test_every_named_module_answers_help(helps):
    bad = [f'{m}: exit {r.returncode}, {(r.stderr or r.stdout).strip()[-300:]}'
           for m, r in helps.items() if r.returncode != 0 or 'usage' not in r.stdout.lower()]
    assert not bad, 'modules named in the Makefile or docs that do not answer --help:\n' \
        + '\n'.join(bad)
