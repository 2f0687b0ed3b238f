"""
The scene file's robot base frame: the URDF's ``base_link`` or the UR controller's ``base``.

Both name one cell: ``base`` is ``base_link`` turned by Rz(pi) about the same origin (URDF joint
``base_link-base_fixed_joint``), and RTDE's TCP poses (``getActualTCPPose``) are in ``base``.
"""

import os

import numpy as np
import pinocchio as pin
import pytest
from vcs_ibvs.arm.scene import load_scene, scene_data
from vcs_ibvs.core.rig import load_yaml, StereoRig
from vcs_ibvs.resources import config_path
import yaml

pytestmark = pytest.mark.unit

RZ_PI = np.diag([-1.0, -1.0, 1.0])
Q = np.array([[0.9077, -0.8465, 1.0484, -3.3055, -1.8368, 3.6499],
              [0.6855, -0.8985, 1.7549, -3.998, -1.4709, 3.1416],
              [0.1, -1.2, 1.4, -2.0, -1.3, 0.4]])


def shipped():
    """Return the shipped scene's data, its cell merged in, with the rig path made absolute."""
    return scene_data(config_path('sim_scene.yaml'))


def write(tmp_path, data, name='scene.yaml'):
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data))
    return str(path)


def with_base(tmp_path, block, name='scene.yaml'):
    data = shipped()
    data['robot_base_in_left'] = block
    return write(tmp_path, data, name)


def base_link_block():
    block = shipped()['robot_base_in_left']
    return {'frame': 'base_link', 'R': block['R'], 't': block['t']}


def ur_dh_tool0(q):
    """Return tool0 in the controller's ``base`` (UR5 DH parameters, as the controller has it)."""
    d = [0.089159, 0.0, 0.0, 0.10915, 0.09465, 0.0823]
    a = [0.0, -0.425, -0.39225, 0.0, 0.0, 0.0]
    alpha = [np.pi / 2, 0.0, 0.0, np.pi / 2, -np.pi / 2, 0.0]
    T = np.eye(4)
    for qi, di, ai, al in zip(q, d, a, alpha):
        ct, st, ca, sa = np.cos(qi), np.sin(qi), np.cos(al), np.sin(al)
        T = T @ np.array([[ct, -st * ca, st * sa, ai * ct], [st, ct * ca, -ct * sa, ai * st],
                          [0.0, sa, ca, di], [0.0, 0.0, 0.0, 1.0]])
    return T


def test_the_same_cell_in_both_frames_loads_the_same(tmp_path):
    block = base_link_block()
    R = np.array(block['R'])
    as_base = {'frame': 'base', 'R': (R @ RZ_PI).tolist(), 't': block['t']}
    a = load_scene(with_base(tmp_path, block, 'a.yaml'))
    b = load_scene(with_base(tmp_path, as_base, 'b.yaml'))
    np.testing.assert_allclose(b.base_R, a.base_R, rtol=0, atol=1e-12)
    np.testing.assert_allclose(b.base_t, a.base_t, rtol=0, atol=1e-12)
    rig = StereoRig.from_yaml(a.rig_file)
    robot = a.robot()
    for q in Q:
        ma, mb = a.end_effector_marker(robot, q), b.end_effector_marker(robot, q)
        np.testing.assert_allclose(mb.R, ma.R, rtol=0, atol=1e-12)
        np.testing.assert_allclose(mb.t, ma.t, rtol=0, atol=1e-12)
        for uv_a, uv_b in zip(rig.project(ma.corners(), distort=True),
                              rig.project(mb.corners(), distort=True)):
            np.testing.assert_allclose(uv_b, uv_a, rtol=0, atol=1e-9)


def test_every_shipped_scene_names_its_base_frame():
    config = os.path.dirname(config_path('sim_scene.yaml'))
    scenes = [name for name in sorted(os.listdir(config)) if name.endswith('.yaml')
              and 'robot_base_in_left' in scene_data(os.path.join(config, name))]
    assert 'sim_scene.yaml' in scenes and 'sim_cell.yaml' in scenes
    for name in scenes:
        data = scene_data(os.path.join(config, name))
        assert data['robot_base_in_left'].get('frame') == 'base_link', name
        load_scene(os.path.join(config, name), require_simulation=name != 'sim_cell.yaml')


def test_the_shipped_scene_is_its_cell_calibration_plus_the_simulation(tmp_path):
    cell = load_scene(config_path('sim_cell.yaml'), require_simulation=False)
    scene = load_scene()
    assert cell.rig_file == scene.rig_file and cell.end_effector_id == scene.end_effector_id
    np.testing.assert_array_equal(cell.base_R, scene.base_R)
    np.testing.assert_array_equal(cell.marker_in_tool0, scene.marker_in_tool0)
    assert cell.target_id is None and scene.target_id == 2
    # the cell's keys belong in the cell file: repeated in the scene, they are refused
    data = load_yaml(config_path('sim_scene.yaml'))
    data['cell'] = config_path('sim_cell.yaml')
    data['end_effector'] = shipped()['end_effector']
    with pytest.raises(ValueError, match='end_effector given here and in its cell'):
        load_scene(write(tmp_path, data))


@pytest.mark.parametrize('frame', [None, 'world', 'Base', 'base_link ', 'tool0', 3.14])
def test_a_missing_or_unknown_base_frame_is_refused(tmp_path, frame):
    block = base_link_block()
    if frame is None:
        del block['frame']
    else:
        block['frame'] = frame
    with pytest.raises(ValueError) as error:
        load_scene(with_base(tmp_path, block))
    text = str(error.value)
    assert 'robot_base_in_left.frame' in text and "'base_link'" in text and "'base'" in text
    if frame is not None:
        assert repr(frame) in text


def test_a_base_pose_from_rtde_data_round_trips(tmp_path):
    # The premise, in the URDF the model loads: 'base' is Rz(pi) from base_link, same origin,
    # and tool0 in 'base' is the controller's own (DH) forward kinematics.
    robot = load_scene().robot()
    model, data = robot.model, robot.data
    pin.framesForwardKinematics(model, data, Q[0])
    base_link = data.oMf[model.getFrameId('base_link')]
    base = base_link.inverse() * data.oMf[model.getFrameId('base')]
    np.testing.assert_allclose(base_link.homogeneous, np.eye(4), rtol=0, atol=1e-12)
    np.testing.assert_allclose(base.rotation, RZ_PI, rtol=0, atol=1e-12)
    np.testing.assert_allclose(base.translation, 0.0, rtol=0, atol=1e-12)
    # A calibration from RTDE: the marker seen in the left camera at a pose q, tool0 in 'base'
    # as getActualTCPPose gives it (zero TCP offset) and the marker's mounting on tool0.
    truth = load_scene()
    marker = truth.end_effector_marker(robot, Q[0])
    T_left_marker = np.eye(4)
    T_left_marker[:3, :3], T_left_marker[:3, 3] = marker.R, marker.t
    T_left_base = T_left_marker @ np.linalg.inv(ur_dh_tool0(Q[0]) @ truth.marker_in_tool0)
    path = with_base(tmp_path, {'frame': 'base', 'R': T_left_base[:3, :3].tolist(),
                                't': T_left_base[:3, 3].tolist()})
    scene = load_scene(path)
    np.testing.assert_allclose(scene.base_R, truth.base_R, rtol=0, atol=1e-9)
    np.testing.assert_allclose(scene.base_t, truth.base_t, rtol=0, atol=1e-9)
    for q in Q:
        expected = T_left_base @ ur_dh_tool0(q) @ truth.marker_in_tool0
        got = scene.end_effector_marker(scene.robot(), q)
        np.testing.assert_allclose(got.R, expected[:3, :3], rtol=0, atol=1e-9)
        np.testing.assert_allclose(got.t, expected[:3, 3], rtol=0, atol=1e-9)
