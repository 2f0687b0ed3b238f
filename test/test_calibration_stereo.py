"""Stereo calibration from rendered ChArUco views: accuracy per shipped rig, refusals, CLI."""

import numpy as np
import pytest
from vcs_ibvs.core.rig import StereoRig
from vcs_ibvs.experiments import calibration_accuracy as ca
from vcs_ibvs.vision.charuco import CharucoBoardSpec
from vcs_ibvs.vision.render import Marker, StereoRenderer
import yaml


@pytest.fixture(scope='module')
def verged():
    return StereoRig.from_yaml(ca.rig_path('verged'))


def test_board_renders_where_its_corners_project(verged):
    renderer = StereoRenderer(verged, **ca.RENDERER)
    (R, t), = ca.board_poses(verged, 1, seed=4)
    marker = Marker(3, 0.05, R, R @ [0.0, 0.0, -0.01] + t)  # markers and boards together
    left, right, truth = renderer.render([ca.BOARD.plane(R, t), marker], ca.EFFECTS,
                                         np.random.default_rng(0))
    assert set(truth) == {'board', 3}
    for k, image in enumerate((left, right)):
        ids, corners, markers = ca.BOARD.detect(image)
        assert markers >= 20 and len(ids) >= 28  # the marker hides a few
        error = np.linalg.norm(corners - truth['board'][k][ids], axis=1)
        assert np.sqrt(np.mean(error ** 2)) < 0.1 and error.max() < 0.5


def test_board_spec_refuses_bad_geometry():
    with pytest.raises(ValueError, match='marker side'):
        CharucoBoardSpec(9, 6, 0.05, 0.06)
    with pytest.raises(ValueError, match='squares_x must be an integer >= 3'):
        CharucoBoardSpec(2, 6, 0.05, 0.03)
    with pytest.raises(ValueError, match='needs 60 markers but DICT_4X4_50 has 50'):
        CharucoBoardSpec(12, 10, 0.05, 0.03, 'DICT_4X4_50')
    with pytest.raises(ValueError, match='unknown ArUco dictionary'):
        CharucoBoardSpec(9, 6, 0.05, 0.03, 'DICT_NOPE')


@pytest.mark.parametrize('name', ca.RIGS)
def test_rig_to_dict_loads_back(tmp_path, name):
    rig = StereoRig.from_yaml(ca.rig_path(name))
    path = tmp_path / 'rig.yaml'
    path.write_text(yaml.safe_dump(rig.to_dict()))
    back = StereoRig.from_yaml(path)
    assert back.name == rig.name and np.array_equal(back.workspace_center, rig.workspace_center)
    assert np.array_equal(back.R_lr, rig.R_lr) and np.array_equal(back.t_lr, rig.t_lr)
    for side in ('left', 'right'):
        a, b = getattr(rig, side), getattr(back, side)
        assert np.array_equal(a.K, b.K) and np.array_equal(a.dist, b.dist)
        assert (a.width, a.height, a.distortion_model) == (b.width, b.height, b.distortion_model)
