"""
The servoing methods compared in the paper reproduction and the Monte-Carlo study.

Each method builds a kinematic P-law (Sec. IV-A) for a rig; the composite methods use the
paper's 90 deg virtual camera, except ``composite_rig_rotation``, which uses the virtual rotation
chosen for the rig (its file's ``virtual_camera.rotation_deg``).
"""

from vcs_ibvs.core.composite import VirtualCompositeCamera
from vcs_ibvs.core.laws import ClassicalLaw, CompositeLaw, PBVSLaw

PAPER_VIRTUAL_ROTATION = 90.0

#: name -> (label, law class, keyword arguments); 'virtual' picks the composite camera
METHODS = {
    'classical_mean': (
        'classical stereo IBVS, mean interaction matrix (Sec. IV-A.1)',
        ClassicalLaw, {'inverse': 'mean_matrix'}),
    'classical_mean_pinv': (
        'classical stereo IBVS, mean of the two pseudo-inverses (the 6x16 notation)',
        ClassicalLaw, {'inverse': 'mean_pinv'}),
    'classical_no_lever_arm': (
        'ABLATION: classical mean matrix without the lever-arm term S(t)R',
        ClassicalLaw, {'inverse': 'mean_matrix', 'lever_arm': False}),
    'composite_paper': (
        'composite, eq. 12 angular Jacobian, ZYZ error (the paper)',
        CompositeLaw, {'angular_jacobian': 'paper', 'orientation_error': 'zyz'}),
    'composite_exact': (
        'composite, exact angular Jacobian, ZYZ error',
        CompositeLaw, {'angular_jacobian': 'exact', 'orientation_error': 'zyz'}),
    'composite_axis_angle': (
        'composite, exact angular Jacobian, axis-angle error',
        CompositeLaw, {'angular_jacobian': 'exact', 'orientation_error': 'axis_angle'}),
    'composite_rig_rotation': (
        'composite, exact Jacobian, axis-angle error, virtual rotation chosen for the rig',
        CompositeLaw, {'angular_jacobian': 'exact', 'orientation_error': 'axis_angle',
                       'virtual': 'rig'}),
    'pbvs': (
        'PBVS: triangulated corners, Kabsch pose, [p - p_d, log(R R_d^T)]',
        PBVSLaw, {}),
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
    _, cls, kwargs = METHODS[name]
    kwargs = dict(kwargs)
    paper, rig_cam = cameras_for(rig_camera)
    if cls is CompositeLaw:
        camera = rig_cam if kwargs.pop('virtual', 'paper') == 'rig' else paper
        return CompositeLaw(camera, gain, **kwargs)
    if cls is PBVSLaw:
        return PBVSLaw(rig_camera.rig, rig_camera.origin_in_left, model, gain)
    return cls(rig_camera.rig, rig_camera.origin_in_left, gain, **kwargs)
