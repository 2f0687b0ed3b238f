"""
The cell file: the robot base in the left camera frame and the tool marker's mounting.

What ``vcs_ibvs_calibrate hand-eye`` writes for a real cell (:func:`cell_text`) and what a
scene file holds or names with ``cell:`` (read by :func:`read_cell`, through
:func:`vcs_ibvs.arm.scene.load_scene`)::

    rig: RIG.yaml                    # relative to the cell file
    robot_base_in_left:              # p_left = R p_base + t (m)
      frame: base_link | base        # the URDF's, or the UR controller's (Rz(pi) from it)
      R: [[...], [...], [...]]
      t: [x, y, z]
    end_effector:
      marker_id: ID
      side: S                        # outer black border, m
      in_tool0: {R: ..., t: ...}     # the marker's pose in tool0
"""

from dataclasses import dataclass

import numpy as np
from vcs_ibvs.arm.ur5 import BASE_IN_BASE_LINK
from vcs_ibvs.core.rig import require
from vcs_ibvs.core.validation import as_array, as_rotation
import yaml

CELL_KEYS = ('rig', 'robot_base_in_left', 'end_effector')
BASE_FRAMES = ('base_link', 'base')
DIGITS = 12  # significant digits of the written numbers (sub-micrometre, sub-microradian)


@dataclass(frozen=True)
class Cell:
    """A cell calibration: rig file, robot base pose (in ``frame``), tool marker and mounting."""

    rig: str                 # the rig file, as the cell file names it
    frame: str               # the base frame the pose is of: 'base_link' or 'base'
    base_R: np.ndarray       # that frame's orientation in the left camera frame
    base_t: np.ndarray       # its origin in the left camera frame (m)
    marker_id: int
    marker_side: float
    marker_in_tool0: np.ndarray  # 4x4

    def base_link_in_left(self):
        """Return (R, t) of the URDF's base_link in the left camera frame."""
        R = self.base_R @ BASE_IN_BASE_LINK if self.frame == 'base' else self.base_R
        return np.asarray(R, float), np.asarray(self.base_t, float)


class _Flow(list):
    """A sequence written on one line, as the shipped cell files write R and t."""


class _Dumper(yaml.SafeDumper):
    """SafeDumper that writes :class:`_Flow` sequences in flow style."""


_Dumper.add_representer(_Flow, lambda dumper, value: dumper.represent_sequence(
    'tag:yaml.org,2002:seq', value, flow_style=True))


def _numbers(values):
    return _Flow(float(f'{float(v):.{DIGITS}g}') for v in values)


def _pose(R, t):
    return {'R': _Flow(_numbers(row) for row in np.asarray(R, float)), 't': _numbers(t)}


def cell_data(cell):
    """Return the mapping of a cell file."""
    T = np.asarray(cell.marker_in_tool0, float)
    return {'rig': cell.rig,
            'robot_base_in_left': {'frame': cell.frame, **_pose(cell.base_R, cell.base_t)},
            'end_effector': {'marker_id': int(cell.marker_id),
                             'side': float(f'{float(cell.marker_side):.{DIGITS}g}'),
                             'in_tool0': _pose(T[:3, :3], T[:3, 3])}}


def cell_text(cell, comments=()):
    """Return the YAML text of a cell file: ``comments`` as header lines, then the cell."""
    header = ''.join(f'# {line}\n' for line in comments)
    return header + yaml.dump(cell_data(cell), Dumper=_Dumper, sort_keys=False, width=99)


def read_cell(data, source):
    """
    Return the :class:`Cell` of a cell file's (or scene's) mapping; errors name the key.

    ``rig`` is taken as it stands (a scene makes it absolute before).
    """
    block = require(data, 'robot_base_in_left', source)
    frame, (base_R, base_t) = _base_frame(block, f'{source} [robot_base_in_left]')
    ee = require(data, 'end_effector', source)
    marker_id, side = read_marker(ee, f'{source} [end_effector]')
    R_m, t_m = read_pose(require(ee, 'in_tool0', f'{source} [end_effector]'),
                         f'{source} [end_effector.in_tool0]')
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R_m, t_m
    return Cell(rig=require(data, 'rig', source), frame=frame, base_R=base_R, base_t=base_t,
                marker_id=marker_id, marker_side=side, marker_in_tool0=T)


def _base_frame(block, source):
    """
    Return (frame, (R, t)) of a block naming the base ``frame`` its pose is of.

    :meth:`Cell.base_link_in_left` turns a pose of the controller's ``base`` into
    ``base_link``'s: R_left_base_link = R_left_base Rz(pi) (Rz(pi) is its own inverse), same
    origin. There is no default: a pose read in the wrong one of the two frames would put the
    arm 180 deg off without an error.
    """
    if not isinstance(block, dict):
        raise ValueError(f'{source}: must be a mapping with frame, R and t, got {block!r}')
    frame = block.get('frame')
    if frame not in BASE_FRAMES:
        got = 'missing' if frame is None else f'got {frame!r}'
        raise ValueError(f"{source}: robot_base_in_left.frame must be 'base_link' (the URDF's) "
                         "or 'base' (the UR controller's, as RTDE and the teach pendant give "
                         f'poses; Rz(pi) from base_link), {got}')
    return frame, read_pose(block, source)


def read_marker(block, source):
    """Return (marker_id, side) of a marker block (a cell's end_effector, a scene's target)."""
    marker_id = int(require(block, 'marker_id', source))
    side = float(require(block, 'side', source))
    if marker_id < 0 or not side > 0:
        raise ValueError(f'{source}: marker_id must be >= 0 and side > 0')
    return marker_id, side


def read_pose(block, source):
    """Return (R, t) of a block with a rotation ``R`` and a translation ``t``."""
    R = as_rotation(require(block, 'R', source), f'{source}.R')
    t = as_array(require(block, 't', source), (3,), f'{source}.t')
    return R, t
