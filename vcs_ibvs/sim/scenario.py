"""The Sec. IV-A scenario file: the rig, where the paper's world frame W sits, start and goal."""

from dataclasses import dataclass
import os

import numpy as np
from vcs_ibvs.core.composite import VirtualCompositeCamera
from vcs_ibvs.core.pbvs import square_marker_model
from vcs_ibvs.core.rig import load_yaml, require
from vcs_ibvs.core.rotations import matrix_from_zyz
from vcs_ibvs.core.validation import as_array, as_rotation
from vcs_ibvs.resources import config_path


@dataclass(frozen=True)
class Scenario:
    """A start and a goal marker pose in 0_w, the composite camera and the marker model."""

    camera: VirtualCompositeCamera
    start: tuple
    goal: tuple
    model: np.ndarray


def _pose_in_0w(block, R_w, t_w, source):
    position = as_array(require(block, 'position', source), (3,), f'{source}.position')
    angles = np.radians(as_array(require(block, 'zyz_deg', source), (3,), f'{source}.zyz_deg'))
    return R_w @ matrix_from_zyz(angles), R_w @ position + t_w


def load_scenario(path=None, rig=None):
    """
    Load a scenario file (default: config/paper_scenario.yaml).

    ``rig`` overrides the file's rig path. Keys: ``rig``, ``world_in_0w`` (``R``, ``t``),
    ``start`` and ``goal`` (``position`` in W, ``zyz_deg``), ``square_side``.
    """
    path = path or config_path('paper_scenario.yaml')
    data = load_yaml(path)
    rig_file = rig or os.path.join(os.path.dirname(os.path.abspath(path)),
                                   require(data, 'rig', path))
    world = require(data, 'world_in_0w', path)
    R_w = as_rotation(require(world, 'R', f'{path} [world_in_0w]'), 'world_in_0w.R')
    t_w = as_array(require(world, 't', f'{path} [world_in_0w]'), (3,), 'world_in_0w.t')
    return Scenario(
        camera=VirtualCompositeCamera.from_yaml(rig_file),
        start=_pose_in_0w(require(data, 'start', path), R_w, t_w, f'{path} [start]'),
        goal=_pose_in_0w(require(data, 'goal', path), R_w, t_w, f'{path} [goal]'),
        model=square_marker_model(require(data, 'square_side', path)))
