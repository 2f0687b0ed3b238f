"""
The servoing methods compared in the paper reproduction and the Monte-Carlo study.

Each method builds a kinematic P-law (Sec. IV-A) for a rig; the composite methods use the
paper's 90 deg virtual camera, except ``composite_rig_rotation``, which uses the virtual rotation
chosen for the rig (its file's ``virtual_camera.rotation_deg``).
"""

from vcs_ibvs.core.composite import VirtualCompositeCamera
from vcs_ibvs.core.laws import ClassicalLaw, CompositeLaw, PBVSLaw

PAPER_VIRTUAL_ROTATION = 90.0

#: name -> (label, builder(camera, rig_rotation_camera, model, gain))
METHODS = {
    'classical_mean': (
        'classical stereo IBVS, mean interaction matrix (Sec. IV-A.1)',
        lambda cam, _, model, gain: ClassicalLaw(cam.rig, cam.origin_in_left, gain,
                                                 'mean_matrix')),
    'classical_mean_pinv': (
        'classical stereo IBVS, mean of the two pseudo-inverses (the 6x16 notation)',
        lambda cam, _, model, gain: ClassicalLaw(cam.rig, cam.origin_in_left, gain,
                                                 'mean_pinv')),
    'classical_no_lever_arm': (
        'ABLATION: classical mean matrix without the lever-arm term S(t)R',
        lambda cam, _, model, gain: ClassicalLaw(cam.rig, cam.origin_in_left, gain,
                                                 'mean_matrix', lever_arm=False)),
    'composite_paper': (
        'composite, eq. 12 angular Jacobian, ZYZ error (the paper)',
        lambda cam, _, model, gain: CompositeLaw(cam, gain, 'paper', 'zyz')),
    'composite_exact': (
        'composite, exact angular Jacobian, ZYZ error',
        lambda cam, _, model, gain: CompositeLaw(cam, gain, 'exact', 'zyz')),
    'composite_axis_angle': (
        'composite, exact angular Jacobian, axis-angle error',
        lambda cam, _, model, gain: CompositeLaw(cam, gain, 'exact', 'axis_angle')),
    'composite_rig_rotation': (
        'composite, exact Jacobian, axis-angle error, virtual rotation chosen for the rig',
        lambda _, rig_cam, model, gain: CompositeLaw(rig_cam, gain, 'exact', 'axis_angle')),
    'pbvs': (
        'PBVS: triangulated corners, Kabsch pose, [p - p_d, log(R R_d^T)]',
        lambda cam, _, model, gain: PBVSLaw(cam.rig, cam.origin_in_left, model, gain)),
}


def cameras_for(rig_camera):
    """
    Return (paper camera, rig camera) for a rig's configured composite camera.

    The paper camera has the same rig and 0_w but the paper's 90 deg virtual rotation.
    """
    paper = VirtualCompositeCamera(rig_camera.rig, rig_camera.origin_in_left,
                                   PAPER_VIRTUAL_ROTATION)
    return paper, rig_camera


def build_law(name, rig_camera, model, gain=1.0):
    """Return the law of method ``name`` for the rig of ``rig_camera``."""
    if name not in METHODS:
        raise ValueError(f'unknown method {name!r}; known: {", ".join(METHODS)}')
    paper, rig_cam = cameras_for(rig_camera)
    return METHODS[name][1](paper, rig_cam, model, gain)
