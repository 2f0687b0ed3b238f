"""The ament_python package is well formed and the core stays free of ROS."""

import ast
import configparser
import importlib
import os
import re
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
    assert {'stereo_paper.yaml', 'stereo_parallel.yaml', 'stereo_verged.yaml',
            'fastdds_images.xml'} <= shipped  # the nodes' Fast DDS profile (dds_profile)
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


def requirement_lines(name):
    """Return the requirements of a requirements file (relative to ROOT), its -r files' too."""
    lines = []
    with open(os.path.join(ROOT, name), encoding='utf-8') as f:
        for line in f:
            line = line.split('#')[0].strip()
            if line.startswith('-r '):
                lines += requirement_lines(os.path.join(os.path.dirname(name), line[3:].strip()))
            elif line:
                lines.append(line)
    return lines


def names(reqs):
    return {re.split(r'[=<>\[]', r)[0].lower() for r in reqs}


def test_requirements_are_pinned():
    reqs = requirement_lines('requirements.txt')
    assert reqs and all('==' in r for r in reqs)
    assert len(names(reqs)) == len(reqs)  # each once, in one of the split files
    assert {'ros-jazzy-rclpy', 'ros-jazzy-common-interfaces', 'numpy', 'pin', 'ur-rtde',
            'example-robot-data', 'mcap', 'pytest', 'opencv-contrib-python-headless'} <= \
        names(reqs)
    # what a ROS install has (the venv path only), what it lacks (both paths), the tests'
    assert names(requirement_lines('config/requirements/ros.txt')) == {
        'ros-jazzy-rclpy', 'ros-jazzy-common-interfaces', 'pyyaml'}
    pip = names(requirement_lines('config/requirements/pip.txt'))
    assert not any(n.startswith('ros-jazzy') for n in pip)
    assert {'numpy', 'opencv-contrib-python-headless', 'pin'} <= pip  # numpy 2's, not apt's


# import name: rosdep key (ros/rosdistro rosdep/base.yaml, rosdep/python.yaml and
# jazzy/distribution.yaml, read at commit 8468e88); a ROS package's key is its name
ROSDEP_KEYS = {
    'cv2': 'python3-opencv', 'numpy': 'python3-numpy', 'yaml': 'python3-yaml',
    'matplotlib': 'python3-matplotlib', 'pytest': 'python3-pytest',
    'mcap': 'mcap-ros2-support', 'mcap_ros2': 'mcap-ros2-support',  # a pip key, mcap with it
    'zstandard': 'mcap-ros2-support',  # mcap's own dependency (zstd chunks)
    'rosbags': 'python3-rosbags-pip',  # a pip key
}
ROS_PACKAGES = {'rclpy', 'launch', 'launch_ros', 'ament_index_python', 'ament_flake8',
                'ament_pep257', 'builtin_interfaces', 'rcl_interfaces'}
# import name: its PyPI package in config/requirements/pip.txt, for those without a rosdep
# key (and pinocchio, whose key's apt build for numpy 1.x would come before the venv's:
# package.xml)
PIP_ONLY = {'rtde_control': 'ur-rtde', 'rtde_receive': 'ur-rtde',
            'dashboard_client': 'ur-rtde', 'dask': 'dask', 'pinocchio': 'pin',
            'foxglove': 'foxglove-sdk', 'websockets': 'websockets'}
BUILD_TOOL = {'setuptools'}  # ament_python's, which colcon brings
# a pip key's PyPI package: rosdep would pip it system-wide, the venv takes
# config/requirements/pip.txt
PIP_KEYS = {'mcap-ros2-support': 'mcap-ros2-support', 'python3-rosbags-pip': 'rosbags'}


def third_party_imports(*folders):
    """Return the top-level modules imported under folders: no stdlib, vcs_ibvs or test/."""
    local = {f[:-3] for f in os.listdir(os.path.join(ROOT, 'test')) if f.endswith('.py')}
    found = set()
    for folder in folders:
        for dirpath, _, files in os.walk(os.path.join(ROOT, folder)):
            for name in (f for f in files if f.endswith('.py')):
                with open(os.path.join(dirpath, name), encoding='utf-8') as f:
                    tree = ast.parse(f.read())
                for node in ast.walk(tree):
                    if isinstance(node, ast.Import):
                        found.update(a.name.split('.')[0] for a in node.names)
                    elif isinstance(node, ast.ImportFrom) and node.level == 0:
                        found.add(node.module.split('.')[0])
    return found - set(sys.stdlib_module_names) - local - {'vcs_ibvs'}


def rosdep_key(module):
    """Return the rosdep key of an imported module, None for a pip-only one or a build tool."""
    if module in ROSDEP_KEYS:
        return ROSDEP_KEYS[module]
    if module in ROS_PACKAGES or re.fullmatch(r'\w+_(msgs|srvs)', module):
        return module
    assert module in PIP_ONLY or module in BUILD_TOOL, (
        f'{module}: add its rosdep key to package.xml and ROSDEP_KEYS, or its PyPI package '
        'to config/requirements/pip.txt and PIP_ONLY')
    return None


def test_package_xml_depends_on_what_the_code_imports_and_on_nothing_else():
    root = ET.parse(os.path.join(ROOT, 'package.xml')).getroot()
    exec_keys = [e.text for e in root.findall('exec_depend')]
    test_keys = [e.text for e in root.findall('test_depend')]
    code = third_party_imports('vcs_ibvs', 'launch')
    assert {'rclpy', 'cv2', 'numpy', 'launch', 'launch_ros', 'rtde_control'} <= code
    needed = {rosdep_key(m) for m in code} - {None}
    assert sorted(needed) == sorted(exec_keys)  # each import's key, each key used, once
    tests = {rosdep_key(m) for m in third_party_imports('test')} - {None}
    assert sorted(tests - needed) == sorted(test_keys)
    pip = names(requirement_lines('config/requirements/pip.txt'))
    assert {PIP_ONLY[m] for m in code if m in PIP_ONLY} <= pip
    assert {PIP_KEYS[k] for k in exec_keys if k in PIP_KEYS} <= pip


def test_package_xml_states_the_opencv_the_code_needs():
    root = ET.parse(os.path.join(ROOT, 'package.xml')).getroot()
    opencv = next(e for e in root.findall('exec_depend') if e.text == 'python3-opencv')
    assert opencv.get('version_gte') == '5.0'  # cv2.undistortPoints(..., criteria)
