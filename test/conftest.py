"""Shared fixtures: rig files, random marker poses in their workspace, UR stand-ins."""

import os

import numpy as np
import pytest
import rclpy
from standin import StandIn
from vcs_ibvs.core.composite import VirtualCompositeCamera
from vcs_ibvs.core.pbvs import square_marker_model
from vcs_ibvs.core.rotations import exp_so3

CONFIG = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), 'config')
RIG_NAMES = ('paper', 'parallel', 'verged')


def rig_path(name):
    """Return the path of a shipped rig file."""
    return os.path.join(CONFIG, f'stereo_{name}.yaml')


@pytest.fixture(params=RIG_NAMES)
def composite(request):
    """Yield the composite camera of each shipped rig, as configured."""
    return VirtualCompositeCamera.from_yaml(rig_path(request.param))


def marker_corners(R, t, side=0.1):
    """Return the 3-D corners (ArUco order) of a square marker with pose (R, t)."""
    return square_marker_model(side) @ R.T + t


def valid_poses(camera, rng, count, spread=0.25, tilt=0.8, min_depth=0.05):
    """
    Return ``count`` (R, t) marker poses in 0_w around the workspace center.

    Poses with a corner closer than ``min_depth`` to the left or the virtual camera's
    principal plane are redrawn, so every pose has a finite, well-defined visual pose.
    """
    center = camera.rig.workspace_center - camera.origin_in_left
    facing = np.diag([1.0, -1.0, -1.0])  # marker z towards the left camera
    poses = []
    while len(poses) < count:
        R = exp_so3(rng.normal(size=3) * tilt / np.sqrt(3)) @ facing
        t = center + rng.uniform(-spread, spread, 3)
        corners = marker_corners(R, t)
        p_left = corners + camera.origin_in_left
        q = (p_left - camera.center) @ camera.R_v.T
        if min(p_left[:, 2].min(), q[:, 2].min()) < min_depth:
            continue
        try:
            camera.visual_pose_of_corners(corners)
        except ValueError:
            continue
        poses.append((R, t))
    return poses


@pytest.fixture
def standin():
    """Start stand-ins on demand; terminate all of them at teardown."""
    started = []

    def start(host, *args, cls=StandIn):
        started.append(cls(host, *args))
        return started[-1]
    yield start
    for s in started:
        s.stop()


@pytest.fixture(scope='module')
def context():
    """Yield an initialised rclpy context for the module's nodes; shut it down after."""
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    yield ctx
    rclpy.try_shutdown(context=ctx)
