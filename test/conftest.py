"""Shared fixtures: rig files, random marker poses in their workspace, UR stand-ins."""

import contextlib
import multiprocessing.process
import os
import subprocess

import numpy as np
import pytest
import rclpy
from standin import StandIn
from vcs_ibvs.core.composite import VirtualCompositeCamera
from vcs_ibvs.core.pbvs import square_marker_model
from vcs_ibvs.core.rotations import exp_so3
from vcs_ibvs.io import dds_profile

# Fast DDS reads its profile once per process, at the first participant: the tests' own
# participants use the package's, as the node processes they start do
dds_profile.use_shipped_profile()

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


# Every test is of one kind (setup.cfg registers the markers): `unit` (pure Python), `ros`
# (in-process rclpy nodes) or `process` (starts processes). A file declares its kind with
# `pytestmark`; a test of another kind than its file's carries its own marker, which wins (the
# closest marker is the kind). A unit or ros test of a second or more is also `slow`.
# `make test-fast` runs `-m "not process and not slow"`; `make test` runs everything.
KINDS = ('unit', 'ros', 'process')


def kind_of(item):
    """Return the kind of a test: its closest kind marker (the test's, else its file's)."""
    return next((m.name for m in item.iter_markers() if m.name in KINDS), None)


def pytest_collection_modifyitems(config, items):
    """Refuse a test run with a test of no kind: its file lacks ``pytestmark``."""
    unmarked = sorted({item.path.name for item in items if kind_of(item) is None})
    if unmarked:
        raise pytest.UsageError(
            'test files without a kind marker (pytestmark = pytest.mark.unit, ros or '
            'process): ' + ', '.join(unmarked))


class KindError(AssertionError):
    """A test did what its kind marker says it does not (an rclpy context, a process)."""


@pytest.hookimpl(wrapper=True)
def pytest_runtest_setup(item):
    """Hold a test to its kind while its fixtures are set up (see ``_held_to_kind``)."""
    with _held_to_kind(item):
        return (yield)


@pytest.hookimpl(wrapper=True)
def pytest_runtest_call(item):
    """Hold a test to its kind while it runs."""
    with _held_to_kind(item):
        return (yield)


@contextlib.contextmanager
def _held_to_kind(item):
    """
    Refuse a process to `unit` and `ros` tests, and an rclpy context to `unit` tests.

    The refusal raises where the test (or a thread of it) tried, and fails the test after it
    ran, also when a thread swallowed it.
    """
    kind, refused = kind_of(item), []

    def refuse(what):
        def refusal(*args, **kwargs):
            refused.append(what)
            raise KindError(f'a test marked {kind!r} {what}: mark it (or its file) heavier')
        return refusal
    with pytest.MonkeyPatch.context() as mp:
        if kind in ('unit', 'ros'):
            mp.setattr(subprocess.Popen, '__init__', refuse('started a process'))
            mp.setattr(multiprocessing.process.BaseProcess, 'start', refuse('started a process'))
        if kind == 'unit':
            mp.setattr(rclpy, 'init', refuse('initialised rclpy'))
        yield
    if refused:
        raise KindError(f'a test marked {kind!r} {refused[0]}: mark it (or its file) heavier')
