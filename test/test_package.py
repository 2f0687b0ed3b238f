"""The ament_python package is well formed and the core stays free of ROS."""

import ast
import configparser
import importlib
import os
import subprocess
import sys
import xml.etree.ElementTree as ET

import pytest
import setuptools

pytestmark = pytest.mark.unit

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.fixture(scope='module')
def setup_kwargs():
    """Return the keyword arguments that setup.py passes to setuptools.setup()."""
    captured = {}
    original, cwd = setuptools.setup, os.getcwd()
    setuptools.setup = captured.update
    try:
        os.chdir(ROOT)
        with open('setup.py', encoding='utf-8') as f:
            exec(compile(f.read(), 'setup.py', 'exec'), {'__name__': '__main__'})
    finally:
        setuptools.setup = original
        os.chdir(cwd)
    return captured


@pytest.mark.process
def test_core_imports_no_ros():
    code = ('import sys, vcs_ibvs.core, vcs_ibvs.core.laws; '
            'print(sorted(m for m in sys.modules if m.split(".")[0] in '
            '("rclpy", "rosidl_runtime_py", "cv2", "ament_index_python")))')
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         check=True, cwd=ROOT)
    assert out.stdout.strip() == '[]'


def test_no_module_under_core_imports_ros_or_opencv():
    core = os.path.join(ROOT, 'vcs_ibvs', 'core')
    for name in os.listdir(core):
        if name.endswith('.py'):
            with open(os.path.join(core, name), encoding='utf-8') as f:
                tree = ast.parse(f.read())
            for node in ast.walk(tree):
                if isinstance(node, (ast.Import, ast.ImportFrom)):
                    mods = ([a.name for a in node.names] if isinstance(node, ast.Import)
                            else [node.module or ''])
                    for mod in mods:
                        assert mod.split('.')[0] not in ('rclpy', 'cv2', 'rosidl_runtime_py'), (
                            f'{name} imports {mod}')


def test_package_xml_is_format3_ament_python():
    root = ET.parse(os.path.join(ROOT, 'package.xml')).getroot()
    assert root.get('format') == '3'
    assert root.findtext('name') == 'vcs_ibvs'
    assert root.find('export/build_type').text == 'ament_python'
    deps = {e.text for e in root.findall('exec_depend')}
    assert {'rclpy', 'std_msgs', 'sensor_msgs', 'geometry_msgs'} <= deps
    assert root.find('buildtool_depend') is None  # ament_python is no rosdep key


def test_setup_cfg_puts_scripts_where_ros2_run_looks():
    cfg = configparser.ConfigParser()
    cfg.read(os.path.join(ROOT, 'setup.cfg'))
    assert cfg['develop']['script_dir'] == '$base/lib/vcs_ibvs'
    assert cfg['install']['install_scripts'] == '$base/lib/vcs_ibvs'


def test_setup_installs_the_ament_resources(setup_kwargs):
    files = dict(setup_kwargs['data_files'])
    assert files['share/ament_index/resource_index/packages'] == ['resource/vcs_ibvs']
    assert os.path.isfile(os.path.join(ROOT, 'resource', 'vcs_ibvs'))
    assert 'package.xml' in files['share/vcs_ibvs']
    shipped = {os.path.basename(p) for p in files['share/vcs_ibvs/config']}
    assert {'stereo_paper.yaml', 'stereo_parallel.yaml', 'stereo_verged.yaml'} <= shipped
    assert sorted(os.path.basename(p) for p in files['share/vcs_ibvs/config/sros2']) == [
        'governance.xml', 'permissions.xml', 'policy.xml']  # docs/running_on_your_cell.md
    assert 'vcs_ibvs.core' in setup_kwargs['packages']


def test_console_scripts_resolve(setup_kwargs):
    scripts = setup_kwargs['entry_points']['console_scripts']
    assert scripts
    for entry in scripts:
        name, target = (s.strip() for s in entry.split('='))
        module, func = target.split(':')
        assert callable(getattr(importlib.import_module(module), func)), name


def test_requirements_are_pinned():
    with open(os.path.join(ROOT, 'requirements.txt'), encoding='utf-8') as f:
        reqs = [line.split('#')[0].strip() for line in f]
    reqs = [r for r in reqs if r]
    assert reqs and all('==' in r for r in reqs)
    names = {r.split('==')[0].split('[')[0].lower() for r in reqs}
    assert {'ros-jazzy-rclpy', 'ros-jazzy-common-interfaces', 'numpy', 'pin', 'ur-rtde',
            'example-robot-data', 'mcap', 'pytest', 'opencv-contrib-python-headless'} <= names
