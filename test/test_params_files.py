"""A ``--params-file`` must have a block for the node; a misspelt node key is warned of."""

import os
import subprocess
import sys

import pytest
from rclpy.node import Node
from vcs_ibvs.nodes import common, introspection, params_files

pytestmark = pytest.mark.unit

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
MISSPELT = 'visual_servo_controler:\n  ros__parameters:\n    start_enabled: true\n'


def refusal(path, fqn):
    """Return the refusal of a file with only the misspelt block, for node ``fqn``."""
    return (f'params file {path} has no block for {fqn} (node keys: '
            "'visual_servo_controler' (did you mean visual_servo_controller?)): every "
            'parameter would keep its default')


def write(tmp_path, name, text):
    path = tmp_path / name
    path.write_text(text)
    return str(path)


@pytest.mark.unit
@pytest.mark.parametrize('key, fqn, applies', [  # as rcl applies them (measured on Jazzy)
    ('/**', '/n1', True), ('/**', '/a/ns/n1', True), ('**', '/ns/n1', True),
    ('/*', '/n1', True), ('/*', '/ns/n1', False), ('*', '/n1', True),
    ('n1', '/n1', True), ('/n1', '/n1', True), ('n1', '/ns/n1', False),
    ('/ns/n1', '/ns/n1', True), ('ns/n1', '/ns/n1', True), ('/ns/n1', '/n1', False),
    ('/**/n1', '/n1', True), ('/**/n1', '/a/ns/n1', True), ('/*/n1', '/ns/n1', True),
    ('/*/n1', '/a/ns/n1', False), ('/*/n1', '/n1', False), ('/ns/*', '/ns/n1', True),
    ('/ns/**', '/ns/n1', True), ('/ns/**', '/a/ns/n1', False)])
def test_a_node_key_matches_as_rcl_matches_it(key, fqn, applies):
    assert params_files.key_matches(key, fqn) is applies


@pytest.mark.unit
def test_node_keys_nested_namespaces_and_the_remapped_name():
    data = {'/**': {'ros__parameters': {'a': 1}}, 'ns': {'n1': {'ros__parameters': {}}},
            '/robot/arm': {'ur_driver': {'ros__parameters': {}}}}
    assert params_files.node_keys(data) == ['/**', '/ns/n1', '/robot/arm/ur_driver']
    args = params_files.parse(['--ros-args', '-p', 'x:=1', '--params-file', 'a.yaml',
                               '-r', '__ns:=/cell', '--remap', 'stereo_tracker:__node:=left',
                               '-r', '__node:=ignored', '--', '--params-file', 'not.yaml',
                               '--ros-args', '--params-file', 'b.yaml'])
    assert args.files == ['a.yaml', 'b.yaml']
    assert params_files.node_name('stereo_tracker', args.remaps) == '/cell/left'
    assert params_files.node_name('sim_arm', args.remaps) == '/cell/ignored'
    assert params_files.node_name('sim_arm', []) == '/sim_arm'


@pytest.mark.slow
@pytest.mark.unit
def test_the_package_nodes_are_those_run_starts():
    from vcs_ibvs.nodes.sim_arm import SimArmNode
    from vcs_ibvs.nodes.stereo_camera_sim import StereoCameraSimNode
    from vcs_ibvs.nodes.stereo_tracker import StereoTrackerNode
    from vcs_ibvs.nodes.ur_driver import URDriverNode
    from vcs_ibvs.nodes.virtual_composite import VirtualCompositeNode
    from vcs_ibvs.nodes.visual_servo_controller import VisualServoControllerNode
    names = {introspection.declarations(cls)[0] for cls in (
        SimArmNode, StereoCameraSimNode, StereoTrackerNode, URDriverNode,
        VirtualCompositeNode, VisualServoControllerNode)}
    assert set(params_files.PACKAGE_NODES) == names


@pytest.mark.unit
def test_a_file_without_a_block_for_the_node_is_refused_naming_the_closest_key(tmp_path):
    path = write(tmp_path, 'p.yaml', MISSPELT)
    with pytest.raises(params_files.ParamsFileRefused) as info:
        params_files.check('visual_servo_controller', ['--ros-args', '--params-file', path])
    assert info.value.node == 'visual_servo_controller'
    assert str(info.value) == refusal(path, '/visual_servo_controller')
    # wildcards, namespaces and the remapped name count; so does a second file
    good = write(tmp_path, 'good.yaml', '/**/left:\n  ros__parameters: {}\n')
    assert params_files.check('stereo_tracker', ['--ros-args', '--params-file', good,
                                                 '-r', '__node:=left', '-r', '__ns:=/a']) == []
    with pytest.raises(params_files.ParamsFileRefused, match='no block for /left'):
        params_files.check('stereo_tracker', ['--ros-args', '--params-file', good, '-r',
                                              '__node:=left', '--params-file', path])
    empty = write(tmp_path, 'empty.yaml', '# nothing\n')
    with pytest.raises(params_files.ParamsFileRefused, match=r'\(no node keys\)'):
        params_files.check('sim_arm', ['--ros-args', '--params-file', empty])


@pytest.mark.unit
def test_a_key_that_names_no_node_of_the_package_is_warned_of(tmp_path):
    path = write(tmp_path, 'cell.yaml', 'ur_driver:\n  ros__parameters: {}\n'
                 '/cell/stereo_tracker:\n  ros__parameters: {}\n'
                 '/**:\n  ros__parameters: {}\n' + MISSPELT + 'my_camera:\n'
                 '  ros__parameters: {}\n')
    warnings = params_files.check('ur_driver', ['--ros-args', '--params-file', path])
    assert warnings == [
        f"params file {path}: node key 'visual_servo_controler' names no node of vcs_ibvs "
        '(did you mean visual_servo_controller?): no vcs_ibvs node takes its parameters',
        f"params file {path}: node key 'my_camera' names no node of vcs_ibvs: no vcs_ibvs "
        'node takes its parameters']


class _Refusing(Node):
    """A node that refuses at once if it is ever built (so that a test cannot hang)."""

    def __init__(self, **kwargs):
        super().__init__('visual_servo_controller', **kwargs)
        raise ValueError('was built')


@pytest.mark.ros
def test_run_refuses_a_file_without_the_nodes_block_before_building_it(tmp_path, capfd):
    path = write(tmp_path, 'p.yaml', MISSPELT)
    with pytest.raises(SystemExit) as info:
        common.run(_Refusing, ['--ros-args', '--params-file', path])
    assert info.value.code == common.EXIT_REFUSED
    err = capfd.readouterr().err
    assert err == f"visual_servo_controller: {refusal(path, '/visual_servo_controller')}\n"


@pytest.mark.ros
def test_run_warns_of_a_misspelt_key_beside_the_nodes_block(tmp_path, capfd):
    path = write(tmp_path, 'p.yaml', '/**:\n  ros__parameters: {}\n' + MISSPELT)
    with pytest.raises(SystemExit):  # built (the file has a block for it), then refused
        common.run(_Refusing, ['--ros-args', '--params-file', path])
    err = capfd.readouterr().err
    assert (f'[visual_servo_controller]: params file {path}: node key '
            "'visual_servo_controler' names no node of vcs_ibvs (did you mean "
            'visual_servo_controller?)') in err, err
    assert err.endswith(': was built\n'), err


@pytest.mark.process
def test_the_controller_refuses_a_misspelt_node_key_with_exit_code_2(tmp_path):
    path = write(tmp_path, 'p.yaml', MISSPELT)
    proc = subprocess.Popen([sys.executable, '-m', 'vcs_ibvs.nodes.visual_servo_controller',
                             '--ros-args', '--params-file', path, '-r', '__ns:=/cell'],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    try:
        _, err = proc.communicate(timeout=60)  # it refuses at once; today it ran on
    finally:
        proc.kill()
    assert proc.returncode == common.EXIT_REFUSED, err
    assert err.splitlines() == [
        f"visual_servo_controller: {refusal(path, '/cell/visual_servo_controller')}"]
