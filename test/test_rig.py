"""Rig files: loading, validation with named errors, and stereo triangulation."""

from conftest import RIG_NAMES, rig_path
import numpy as np
import pytest
from vcs_ibvs.core.composite import VirtualCompositeCamera
from vcs_ibvs.core.rig import StereoRig
import yaml

pytestmark = pytest.mark.unit


@pytest.mark.parametrize('name', RIG_NAMES)
def test_shipped_rigs_load(name):
    rig = StereoRig.from_yaml(rig_path(name))
    assert rig.name == name
    assert rig.left.K.shape == (3, 3) and rig.left.width == 640 and rig.right.height == 480
    assert np.allclose(rig.R_lr @ rig.R_lr.T, np.eye(3), atol=1e-12)
    # the workspace center is in front of both cameras and inside both images
    center = rig.workspace_center
    for cam, p in ((rig.left, center), (rig.right, rig.to_right(center))):
        assert p[2] > 0.5 and cam.in_image(cam.project(p))


def test_rig_geometry_as_documented():
    paper = VirtualCompositeCamera.from_yaml(rig_path('paper'))
    assert np.allclose(paper.origin_in_left, [0, 0, 1.25])  # the paper's placement
    assert np.isclose(paper.z_r, 1.2)
    parallel = StereoRig.from_yaml(rig_path('parallel'))
    assert np.isclose(parallel.baseline, 0.12) and np.allclose(parallel.R_lr, np.eye(3))
    verged = StereoRig.from_yaml(rig_path('verged'))
    axis_r = verged.R_lr[:, 2]
    cos_angle = axis_r @ [0.0, 0.0, 1.0]
    assert np.isclose(np.degrees(np.arccos(cos_angle)), 45.0)


@pytest.mark.parametrize('name', RIG_NAMES)
def test_triangulation_is_exact_on_noise_free_pixels(name):
    rig = StereoRig.from_yaml(rig_path(name))
    rng = np.random.default_rng(30)
    P = rig.workspace_center + rng.uniform(-0.3, 0.3, (50, 3))
    uv_l, uv_r = rig.project(P)
    assert np.abs(rig.triangulate(uv_l, uv_r) - P).max() < 1e-9
    assert rig.triangulate(uv_l[0], uv_r[0]).shape == (3,)


def write_rig(tmp_path, mutate):
    with open(rig_path('paper')) as f:
        data = yaml.safe_load(f)
    mutate(data)
    path = tmp_path / 'rig.yaml'
    path.write_text(yaml.safe_dump(data))
    return str(path)


def test_missing_keys_are_named(tmp_path):
    path = write_rig(tmp_path, lambda d: d.pop('extrinsics'))
    with pytest.raises(ValueError, match="rig.yaml: missing key 'extrinsics'"):
        StereoRig.from_yaml(path)
    path = write_rig(tmp_path, lambda d: d['extrinsics'].pop('t_lr'))
    with pytest.raises(ValueError, match="missing key 't_lr'"):
        StereoRig.from_yaml(path)
    path = write_rig(tmp_path, lambda d: d['right'].pop('camera_matrix'))
    with pytest.raises(ValueError, match='camera_matrix'):
        StereoRig.from_yaml(path)


def test_non_rotation_is_refused(tmp_path):
    def scale(d):
        d['extrinsics']['R_lr'] = (1.01 * np.array(d['extrinsics']['R_lr'])).tolist()
    with pytest.raises(ValueError, match='R_lr is not orthonormal'):
        StereoRig.from_yaml(write_rig(tmp_path, scale))

    def mirror(d):
        d['extrinsics']['R_lr'] = (-np.array(d['extrinsics']['R_lr'])).tolist()
    with pytest.raises(ValueError, match='reflection'):
        StereoRig.from_yaml(write_rig(tmp_path, mirror))


def test_camera_block_may_be_a_relative_path(tmp_path):
    with open(rig_path('paper')) as f:
        data = yaml.safe_load(f)
    (tmp_path / 'left.yaml').write_text(yaml.safe_dump(data['left']))
    data['left'] = 'left.yaml'
    (tmp_path / 'rig.yaml').write_text(yaml.safe_dump(data))
    rig = StereoRig.from_yaml(str(tmp_path / 'rig.yaml'))
    assert np.isclose(rig.left.fx, 602.5)


def test_unreadable_files(tmp_path):
    with pytest.raises(ValueError, match='cannot read'):
        StereoRig.from_yaml(str(tmp_path / 'absent.yaml'))
    bad = tmp_path / 'bad.yaml'
    bad.write_text('left: [unclosed')
    with pytest.raises(ValueError, match='not valid YAML'):
        StereoRig.from_yaml(str(bad))
    with pytest.raises(ValueError, match='workspace_center'):
        VirtualCompositeCamera.from_yaml(
            write_rig(tmp_path, lambda d: d.update(workspace_center=None,
                                                   virtual_camera={'origin': 'workspace_center'})))


def test_triangulation_refuses_points_behind_the_cameras():
    rig = StereoRig.from_yaml(rig_path('parallel'))
    uv_l = rig.left.project([0.0, 0.0, 1.0], distort=False)
    uv_r = uv_l + [40.0, 0.0]  # negative disparity: the rays meet behind the pair
    with pytest.raises(ValueError, match='behind'):
        rig.triangulate(uv_l, uv_r)


def test_zero_baseline_refused():
    rig = StereoRig.from_yaml(rig_path('paper'))
    with pytest.raises(ValueError, match='no baseline'):
        StereoRig(rig.left, rig.right, np.eye(3), np.zeros(3))
