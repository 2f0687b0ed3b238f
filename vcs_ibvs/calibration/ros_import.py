"""
``vcs_ibvs_calibrate from-ros LEFT.yaml RIGHT.yaml --out RIG.yaml``: import camera_calibration.

ROS's ``camera_calibration`` in stereo mode writes one YAML file per camera: its intrinsics
(``camera_matrix``, ``distortion_coefficients``), the rectification rotation R (rectified frame
from camera frame, as ``cv2.stereoRectify``'s R1, R2) and the projection matrix P of the
rectified camera, ``P = K' [I | -c]`` with c the camera center in the rectified frame (the
right one: ``Tx = -fx' * baseline``). Hence ``R_lr = R1^T R2`` and
``t_lr = R1^T (c2 - c1)``, ``c = -K'^-1 P[:, 3]``.
"""

import os
import sys

import numpy as np
from vcs_ibvs.calibration import rig_file
from vcs_ibvs.calibration.stereo import axes_meeting, CalibrationError, virtual_camera_for
from vcs_ibvs.cli import number
from vcs_ibvs.core.camera import matrix_block, PinholeCamera
from vcs_ibvs.core.rig import load_yaml, StereoRig
from vcs_ibvs.core.validation import as_rotation

PROG = 'vcs_ibvs_calibrate from-ros'
ROTATION_TOL = 1e-6  # camera_calibration writes R with 8 decimals


def configure(parser):
    """Add the from-ros subcommand's arguments."""
    parser.add_argument('left', metavar='LEFT.yaml', help="the left camera's file")
    parser.add_argument('right', metavar='RIGHT.yaml', help="the right camera's file")
    parser.add_argument('--out', required=True, metavar='RIG.yaml', help='rig file to write')
    parser.add_argument('--name', help='rig name in the file (default: from --out)')
    parser.add_argument('--workspace-center', nargs=3, type=number(), metavar=('X', 'Y', 'Z'),
                        help='workspace center in the left camera frame, m (default: where '
                        'the optical axes meet, else --workspace-depth in front of the '
                        'baseline)')
    parser.add_argument('--workspace-depth', type=number(above=0.0), default=1.0, metavar='M',
                        help='depth of the workspace center of a parallel rig, m (1.0)')


def read_camera(path):
    """Return (camera, R, P) of one camera_calibration file, or raise CalibrationError."""
    try:
        data = load_yaml(path)
        camera = PinholeCamera.from_dict(data, source=path)
        for key in ('rectification_matrix', 'projection_matrix'):
            if key not in data:
                raise ValueError(f'{path}: no {key}: not the output of camera_calibration '
                                 'in stereo mode')
        R = matrix_block(data, 'rectification_matrix', path, 3, 3).reshape(3, 3)
        P = matrix_block(data, 'projection_matrix', path, 3, 4).reshape(3, 4)
        R = as_rotation(R, f'{path}: rectification_matrix', tol=ROTATION_TOL)
    except (ValueError, OSError) as exc:
        raise CalibrationError(str(exc)) from None
    if abs(np.linalg.det(P[:, :3])) < 1e-9:
        raise CalibrationError(f'{path}: projection_matrix has a singular left 3x3 block')
    return camera, R, P


def nearest_rotation(M):
    """Return the rotation closest to ``M`` (SVD), removing the files' rounding."""
    U, _, Vt = np.linalg.svd(M)
    return U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt


def extrinsics(R1, P1, R2, P2, names=('LEFT.yaml', 'RIGHT.yaml')):
    """Return (R_lr, t_lr) from both rectifications; raise CalibrationError if not a pair."""
    c1, c2 = (-np.linalg.solve(P[:, :3], P[:, 3]) for P in (P1, P2))
    if np.linalg.norm(c2 - c1) < 1e-6:
        raise CalibrationError(f'{names[1]}: projection_matrix has no baseline (Tx = Ty = 0): '
                               'monocular calibrations, not camera_calibration in stereo mode')
    scale = np.abs(P1[:, :3]).max()
    if np.abs(P1[:, :3] - P2[:, :3]).max() > 1e-3 * scale:
        raise CalibrationError(f'{names[0]} and {names[1]}: the projection matrices have '
                               'different intrinsics (not one stereo rectification)')
    if np.linalg.norm(c1) > 1e-9 and np.linalg.norm(c2) < 1e-9:
        raise CalibrationError(f'{names[0]} has the baseline term (Tx = {P1[0, 3]:g}) and '
                               f"{names[1]} none: pass the left camera's file first")
    return nearest_rotation(R1.T @ R2), R1.T @ (c2 - c1)


def import_rig(left_path, right_path, name='imported', center=None, depth=1.0):
    """Return (rig, virtual camera block, workspace rule) of a camera_calibration pair."""
    (left, R1, P1), (right, R2, P2) = read_camera(left_path), read_camera(right_path)
    R_lr, t_lr = extrinsics(R1, P1, R2, P2, (left_path, right_path))
    if center is None:
        center, rule = axes_meeting(R_lr, t_lr)
        if center is None:
            center = 0.5 * t_lr + [0.0, 0.0, depth]
            rule = f'{depth:g} m in front of the middle of the baseline ({rule})'
    else:
        rule = 'given (--workspace-center)'
    rig = StereoRig(left, right, R_lr, t_lr, workspace_center=center, name=name)
    return rig, virtual_camera_for(R_lr), rule


def run(opts):
    """Import the pair, write the rig file; return 0, or 1 with a message (nothing written)."""
    name = opts.name or os.path.splitext(os.path.basename(opts.out))[0]
    try:
        rig, virtual, rule = import_rig(opts.left, opts.right, name, opts.workspace_center,
                                        opts.workspace_depth)
        comments = [f'Imported by vcs_ibvs_calibrate from-ros from {opts.left} and '
                    f'{opts.right} (camera_calibration stereo output).',
                    f'workspace_center: {rule}.',
                    "virtual_camera: the right camera's heading about the left y axis (H close "
                    'to I) at the workspace center, as docs/calibration.md says.']
        rig_file.write_files({opts.out: rig_file.rig_text(rig, virtual, comments)})
    except (CalibrationError, OSError, ValueError) as exc:
        print(f'{PROG}: {" ".join(str(exc).split())}', file=sys.stderr)
        return 1
    t, c = rig.t_lr, rig.workspace_center
    print(f't_lr = [{t[0]:.6f}, {t[1]:.6f}, {t[2]:.6f}] m, baseline {rig.baseline:.6f} m')
    print(f'workspace_center [{c[0]:.3f}, {c[1]:.3f}, {c[2]:.3f}] m: {rule}')
    print(f'virtual camera: origin {virtual["origin"]}, rotation {virtual["rotation_deg"]} deg')
    print(f'wrote {opts.out}')
    return 0
