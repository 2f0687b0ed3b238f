"""Writing rig files (the format config/stereo_*.yaml and StereoRig.from_yaml share)."""

import json

from vcs_ibvs import atomic
from vcs_ibvs.core.composite import VirtualCompositeCamera
from vcs_ibvs.core.rig import StereoRig
from vcs_ibvs.vision.response import from_rig
import yaml

CONVENTION = ('Extrinsics: p_left = R_lr p_right + t_lr (t_lr = right camera center in the left '
              'frame, m).')


class _Flow(dict):
    """A mapping written on one line, as the shipped rig files write matrix blocks."""


class _Dumper(yaml.SafeDumper):
    """SafeDumper that writes :class:`_Flow` mappings in flow style."""


_Dumper.add_representer(_Flow, lambda dumper, value: dumper.represent_mapping(
    'tag:yaml.org,2002:map', value, flow_style=True))


def rig_text(rig, virtual_camera, comments=(), camera_response=None):
    """
    Return the YAML text of a rig file: ``comments`` as header lines, then the rig.

    ``camera_response``: {side: CameraResponse} written as the ``camera_response`` block the
    tracker reads (``camera_response:=rig:FILE``, vision/response.py); None: no block.
    """
    data = rig.to_dict()
    for side in ('left', 'right'):
        data[side] = {k: _Flow(v) if isinstance(v, dict) else v for k, v in data[side].items()}
    data['virtual_camera'] = dict(virtual_camera)
    if camera_response:
        data['camera_response'] = {
            side: _Flow(r.to_rig()) if isinstance(r.to_rig(), dict) else r.to_rig()
            for side, r in camera_response.items()}
    header = ''.join(f'# {line}\n' for line in list(comments) + [CONVENTION])
    return header + yaml.dump(data, Dumper=_Dumper, sort_keys=False, default_flow_style=None,
                              width=99)


def report_text(report):
    """Return a report dict as indented JSON text."""
    return json.dumps(report, indent=2) + '\n'


def write_files(files):
    """
    Write ``{path: text}`` all or nothing; a rig file must load as a rig and composite camera.

    Each text goes to a temporary file beside its path (:func:`vcs_ibvs.atomic.write_files`);
    only when all are written (and every ``.yaml`` among them loads with StereoRig.from_yaml
    and VirtualCompositeCamera.from_yaml) are they renamed into place. Raises OSError or
    ValueError otherwise, leaving no file.
    """
    def loads(path, tmp):
        if path.endswith(('.yaml', '.yml')):
            StereoRig.from_yaml(tmp)
            VirtualCompositeCamera.from_yaml(tmp)
            from_rig(tmp)
    atomic.write_files(files, check=loads)
