"""The launch files: valid Python, only our console scripts, parameters for every node."""

import ast
import glob
import os
import re

from vcs_ibvs.nodes.sim_bringup import load_parameters, NODES
from vcs_ibvs.resources import config_path

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def executables(path):
    """Return the node names a launch file starts (literal or from its name tuples)."""
    with open(path, encoding='utf-8') as f:
        tree = ast.parse(f.read(), path)
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.keyword) and node.arg == 'executable' and \
                isinstance(node.value, ast.Constant):
            names.add(node.value.value)
        if isinstance(node, ast.Assign) and isinstance(node.value, ast.Tuple):
            names.update(e.value for e in node.value.elts if isinstance(e, ast.Constant))
    return names


def console_scripts():
    with open(os.path.join(ROOT, 'setup.py'), encoding='utf-8') as f:
        return set(re.findall(r"'(\w+) = vcs_ibvs\.", f.read()))


def test_launch_files_start_our_nodes_with_parameters():
    files = sorted(glob.glob(os.path.join(ROOT, 'launch', '*.launch.py')))
    assert [os.path.basename(f) for f in files] == ['sim.launch.py', 'ur.launch.py']
    scripts = console_scripts()
    params = load_parameters(config_path('sim_bringup.yaml'))
    for path in files:
        names = executables(path)
        assert names and names <= scripts, (path, names - scripts)
        for name in names - {'ur_driver'}:
            assert name in NODES and params[name], (path, name)
    assert executables(files[0]) == set(NODES)
    assert {'ur_driver', 'visual_servo_controller'} <= executables(files[1])
