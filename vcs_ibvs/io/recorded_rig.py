"""
The rig a bag was recorded with: written into the bag's ``custom_data``, read back, compared.

A bag's metadata (``custom_data``, rosbag2's string map, in ``metadata.yaml`` and the MCAP
file) holds ``vcs_ibvs.rig`` (the rig's name or file name) and ``vcs_ibvs.rig_yaml`` (the rig
file, camera blocks inline, so it is complete without the file). Bags that name a shipped rig
file only (``make_bags``'s before the text was recorded) resolve to that file. ``bag_play``
publishes the text on :data:`TOPIC`; ``virtual_composite`` refuses features when its own rig
differs from the one the images were recorded with: a wrong rig would give wrong poses that
look fine.
"""

import os

import numpy as np
from vcs_ibvs import topics
from vcs_ibvs.core.rig import load_yaml, StereoRig
from vcs_ibvs.core.rotations import rotation_angle
from vcs_ibvs.resources import config_path
import yaml

NAME_KEY = 'vcs_ibvs.rig'
YAML_KEY = 'vcs_ibvs.rig_yaml'
TOPIC = topics.RECORDED_RIG


def rig_text(path):
    """Return a rig file's YAML with camera blocks given as file paths inlined."""
    data = load_yaml(path)
    base = os.path.dirname(os.path.abspath(path))
    for side in ('left', 'right'):
        if isinstance(data.get(side), str):
            data[side] = load_yaml(os.path.join(base, data[side]))
    data.setdefault('name', os.path.splitext(os.path.basename(path))[0])
    return yaml.safe_dump(data, sort_keys=False)


def custom_data(path):
    """Return the ``custom_data`` entries that record the rig file at ``path``."""
    return {NAME_KEY: os.path.basename(path), YAML_KEY: rig_text(path)}


def from_custom_data(custom):
    """
    Return (name, YAML text) of the rig a bag's ``custom_data`` records, or None.

    A bag naming a shipped rig file without its text gets that file's text.
    """
    custom = custom or {}
    name, text = custom.get(NAME_KEY, ''), custom.get(YAML_KEY, '')
    if text:
        return name or 'unnamed rig', text
    if name:
        try:
            return name, rig_text(config_path(os.path.basename(name)))
        except FileNotFoundError:
            return None
    return None


def rig_of_text(text, source='recorded rig'):
    """Return the :class:`StereoRig` of a rig YAML text; ValueError names what is wrong."""
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ValueError(f'{source}: not YAML: {exc}') from None
    try:
        return StereoRig.from_dict(data, source=source)
    except TypeError as exc:
        raise ValueError(f'{source}: {exc}') from None


def differences(rig, other, atol=1e-9):
    """
    Return how two :class:`StereoRig` differ, e.g. ['R_lr by 45 deg'] ([] if alike).

    Compared: both cameras (image size, K, distortion) and the extrinsics, each to ``atol``
    (relative for K): what the recorded images depend on. 0_w and the virtual camera are the
    composite model's choices, not the recording's.
    """
    out = []
    for side in ('left', 'right'):
        a, b = getattr(rig, side), getattr(other, side)
        if (a.width, a.height) != (b.width, b.height):
            out.append(f'{side} image size {a.width}x{a.height} vs {b.width}x{b.height}')
        if not np.allclose(a.K, b.K, rtol=atol, atol=atol):
            out.append(f'{side} K (fx {a.fx:g} vs {b.fx:g}, cx {a.cx:g} vs {b.cx:g})')
        if a.dist.shape != b.dist.shape or not np.allclose(a.dist, b.dist, atol=atol):
            out.append(f'{side} distortion')
    angle = np.degrees(rotation_angle(rig.R_lr @ other.R_lr.T))
    if angle > atol:
        out.append(f'R_lr by {angle:.3g} deg')
    shift = np.linalg.norm(rig.t_lr - other.t_lr)
    if shift > atol:
        out.append(f't_lr by {shift * 1e3:.3g} mm')
    return out
