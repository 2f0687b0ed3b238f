"""The cell file's one schema (vcs_ibvs.arm.cell): written by hand-eye, read by the scene."""

import numpy as np
import pytest
from vcs_ibvs.arm.cell import Cell, cell_text, read_cell
from vcs_ibvs.arm.scene import load_scene, scene_data
from vcs_ibvs.arm.ur5 import BASE_IN_BASE_LINK
from vcs_ibvs.core.rotations import exp_so3
from vcs_ibvs.resources import config_path
import yaml

pytestmark = pytest.mark.unit


def random_cell(rng, frame):
    """Return a cell of random poses (not round numbers: the 12 written digits matter)."""
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = exp_so3(rng.normal(size=3)), rng.normal(scale=0.05, size=3)
    return Cell(rig='stereo_paper.yaml',
                frame=frame, base_R=exp_so3(rng.normal(size=3)),
                base_t=rng.normal(scale=1.0, size=3), marker_id=int(rng.integers(0, 50)),
                marker_side=float(rng.uniform(0.05, 0.2)), marker_in_tool0=T)


@pytest.mark.parametrize('frame', ['base_link', 'base'])
def test_a_written_cell_reads_back_as_the_same_cell(tmp_path, frame):
    cell = random_cell(np.random.default_rng(7), frame)
    text = cell_text(cell, ['a comment', 'another'])
    assert text.startswith('# a comment\n# another\n')
    back = read_cell(yaml.safe_load(text), 'cell.yaml')
    assert (back.rig, back.frame, back.marker_id) == (cell.rig, cell.frame, cell.marker_id)
    for got, want in ((back.base_R, cell.base_R), (back.base_t, cell.base_t),
                      (back.marker_in_tool0, cell.marker_in_tool0),
                      (back.marker_side, cell.marker_side)):
        assert np.allclose(got, want, rtol=1e-11, atol=1e-12)


@pytest.mark.parametrize('frame', ['base_link', 'base'])
def test_the_scene_loads_a_written_cell_in_base_link(tmp_path, frame):
    cell = random_cell(np.random.default_rng(8), frame)
    path = tmp_path / 'cell.yaml'
    path.write_text(cell_text(cell).replace(cell.rig, config_path('stereo_paper.yaml')))
    scene = load_scene(str(path), require_simulation=False)
    R = cell.base_R @ BASE_IN_BASE_LINK if frame == 'base' else cell.base_R
    assert np.allclose(scene.base_R, R, atol=1e-11) and np.allclose(scene.base_t, cell.base_t)
    assert np.allclose(scene.marker_in_tool0, cell.marker_in_tool0, atol=1e-11)
    assert (scene.end_effector_id, scene.rig_file) == (cell.marker_id,
                                                       config_path('stereo_paper.yaml'))


def test_the_shipped_cell_is_written_back_as_it_reads():
    data = scene_data(config_path('sim_cell.yaml'))
    cell = read_cell(data, 'sim_cell.yaml')
    again = yaml.safe_load(cell_text(cell))
    assert again == {k: data[k] for k in ('rig', 'robot_base_in_left', 'end_effector')}
