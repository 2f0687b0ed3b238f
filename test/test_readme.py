"""The README documents what the package offers: core API names, console scripts, commands."""

import os
import re

import vcs_ibvs.core

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def readme():
    with open(os.path.join(ROOT, 'README.md'), encoding='utf-8') as f:
        return f.read()


def test_core_api_is_documented():
    text = readme()
    missing = [name for name in vcs_ibvs.core.__all__ if f'`{name}' not in text]
    assert not missing, f'core names missing from README: {missing}'


def test_console_scripts_are_documented():
    with open(os.path.join(ROOT, 'setup.py'), encoding='utf-8') as f:
        scripts = re.findall(r"'(\w+) = vcs_ibvs\.", f.read())
    text = readme()
    assert scripts and all(name in text for name in scripts)


def test_two_command_setup_is_documented():
    text = readme()
    assert 'make demo' in text and 'make test' in text and 'colcon build' in text
