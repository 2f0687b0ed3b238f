"""Batches in leading dimensions give what the single calls give, entry by entry."""

from conftest import marker_corners, rig_path, valid_poses
import numpy as np
import pytest
from vcs_ibvs.core import classical
from vcs_ibvs.core.composite import (diagonal_intersection, paper_points, VirtualCompositeCamera,
                                     visual_rotation_frame)
from vcs_ibvs.core.laws import (ClassicalLaw, CompositeLaw, condition_number, least_squares,
                                PBVSLaw, select, StereoObservation)
from vcs_ibvs.core.pbvs import fit_pose, square_marker_model
from vcs_ibvs.core.validation import SingularConfigurationError
from vcs_ibvs.sim.kinematic_sim import observe

pytestmark = pytest.mark.unit

MODEL = square_marker_model(0.1)


def batch_of(camera, seed, n=6):
    rng = np.random.default_rng(seed)
    poses = valid_poses(camera, rng, 2 * n, spread=0.15, tilt=0.5)
    corners = np.stack([marker_corners(R, t) for R, t in poses])
    return corners[:n], corners[n:]


def test_composite_methods_batch(composite):
    corners, _ = batch_of(composite, 50)
    obs = observe(composite.rig, composite.origin_in_left, corners)
    batch = composite.visual_pose(obs.left, obs.right)
    for mode in ('paper', 'exact'):
        J = composite.jacobian(batch, mode)
        assert J.shape == (len(corners), 6, 6)
        for i in range(len(corners)):
            single = composite.visual_pose(obs.left[i], obs.right[i])
            assert np.allclose(batch.rotation[i], single.rotation, atol=1e-12)
            assert np.allclose(batch.position[i], single.position, atol=1e-9)
            assert np.allclose(J[i], composite.jacobian(single, mode), atol=1e-9)
    two_d = corners.reshape(2, 3, 4, 3)
    assert composite.visual_pose_of_corners(two_d).rotation.shape == (2, 3, 3, 3)


def test_one_marker_is_a_batch_of_one_to_1e12(composite):
    """The node's one-message path and a batch share one implementation: equal to 1e-12."""
    corners, _ = batch_of(composite, 51, n=8)
    obs = observe(composite.rig, composite.origin_in_left, corners)
    batch = composite.visual_pose(obs.left, obs.right)
    jacobians = {mode: composite.jacobian(batch, mode) for mode in ('paper', 'exact')}
    fields = ('position', 'rotation', 'zyz', 'points_visual', 'points')
    for i in range(len(corners)):
        single = composite.visual_pose(obs.left[i], obs.right[i])
        for name in fields:
            want = getattr(batch, name)[i]
            got = getattr(single, name)
            assert got.shape == want.shape
            assert np.abs(got - want).max() <= 1e-12 * max(np.abs(want).max(), 1.0), name
        for mode, J in jacobians.items():
            got = composite.jacobian(single, mode)
            assert got.shape == (6, 6)
            assert np.abs(got - J[i]).max() <= 1e-12 * np.abs(J[i]).max(), mode
        assert np.abs(composite.rotation_jacobian(single.points)
                      - composite.rotation_jacobian(batch.points)[i]).max() <= 1e-12


def test_classical_matrix_batch(composite):
    corners, _ = batch_of(composite, 51)
    L = classical.stereo_interaction_matrix(composite.rig, composite.origin_in_left, corners)
    assert L.shape == (len(corners), 16, 6)
    for i, c in enumerate(corners):
        single = classical.stereo_interaction_matrix(composite.rig, composite.origin_in_left, c)
        assert np.allclose(L[i], single, rtol=1e-13)


def test_triangulation_and_pose_fit_batch():
    camera = VirtualCompositeCamera.from_yaml(rig_path('verged'))
    corners, _ = batch_of(camera, 52)
    p_left = corners + camera.origin_in_left
    uv_l, uv_r = camera.rig.project(p_left)
    assert np.abs(camera.rig.triangulate(uv_l, uv_r) - p_left).max() < 1e-9
    R, t = fit_pose(MODEL, corners)
    for i, c in enumerate(corners):
        R_i, t_i = fit_pose(MODEL, c)
        assert np.allclose(R[i], R_i, atol=1e-12) and np.allclose(t[i], t_i, atol=1e-12)


@pytest.mark.parametrize('name', ['paper', 'verged'])
def test_laws_batch_equals_single(name):
    camera = VirtualCompositeCamera.from_yaml(rig_path(name))
    rig, o = camera.rig, camera.origin_in_left
    current, goal = batch_of(camera, 53)
    obs, obs_d = observe(rig, o, current), observe(rig, o, goal)
    laws = [CompositeLaw(camera, 1.0, 'exact', 'zyz'), CompositeLaw(camera, 1.0, 'paper'),
            ClassicalLaw(rig, o, inverse='mean_matrix'), ClassicalLaw(rig, o, inverse='mean_pinv'),
            PBVSLaw(rig, o, MODEL)]
    for law in laws:
        law.set_desired(obs_d)
        u = law.command(obs)
        for i in range(len(current)):
            single = law.command(StereoObservation(obs.left[i], obs.right[i]),
                                 select(law.desired, i))
            assert np.allclose(u[i], single, rtol=1e-9, atol=1e-12), type(law).__name__


def test_fast_linear_algebra_matches_the_reference():
    rng = np.random.default_rng(54)
    L, L_d, e = rng.normal(size=(5, 16, 6)), rng.normal(size=(5, 16, 6)), rng.normal(size=(5, 16))
    ref = np.einsum('nij,nj->ni', classical.mean_pseudo_inverse(L, L_d), e)
    assert np.allclose(0.5 * (least_squares(L, e) + least_squares(L_d, e)), ref, rtol=1e-10)
    sv = np.linalg.svd(L, compute_uv=False)
    assert np.allclose(condition_number(L), sv[:, 0] / sv[:, -1], rtol=1e-8)
    assert condition_number(np.diag([1.0, 0.0])) == float('inf')


def test_one_item_runs_on_floats_as_a_batch_runs_on_arrays(composite):
    """Every composite method: one item (Python floats) is the batch's entry, to 1e-13."""
    corners, _ = batch_of(composite, 54, n=5)
    obs = observe(composite.rig, composite.origin_in_left, corners)
    P = paper_points(corners)
    Xs = composite.visual_position(P)
    calls = {
        'depths': (composite.depths, (P,)),
        'visual_position': (composite.visual_position, (P,)),
        'to_virtual': (composite.to_virtual, (obs.right,)),
        'visual_position_from_pixels': (composite.visual_position_from_pixels,
                                        (obs.left, obs.right)),
        'points_from_visual': (composite.points_from_visual, (Xs,)),
        'linear_jacobian': (composite.linear_jacobian, (P,)),
        'visual_rotation': (composite.visual_rotation, (Xs[:, 0], Xs[:, 1], Xs[:, 2])),
        'rotation_jacobian': (composite.rotation_jacobian, (P,)),
        'angular_jacobian': (composite.angular_jacobian, (P,)),
        'jacobian': (composite.jacobian, (P,)),
        'paper jacobian': (lambda p: composite.jacobian(p, 'paper'), (P,)),
        'diagonal_intersection': (diagonal_intersection, (obs.left,)),
        'paper_points 2-D': (paper_points, (obs.right,)),
        'paper_points 3-D': (paper_points, (corners,)),
        'pose_of_corners': (lambda c: composite.visual_pose_of_corners(c).rotation, (corners,)),
    }
    for name, (fn, args) in calls.items():
        batch = fn(*args)
        assert batch.shape[0] == len(corners), name
        for i in range(len(corners)):
            single = fn(*(a[i] for a in args))
            assert single.shape == batch.shape[1:], name
            assert np.abs(single - batch[i]).max() <= 1e-13 * max(np.abs(batch[i]).max(), 1.0), \
                name
    R, a, b = visual_rotation_frame(Xs[:, 0], Xs[1, 1], Xs[:, 2])  # a batch and one X_s2
    assert R.shape == a.shape[:1] + (3, 3) and np.allclose(b, Xs[1, 1] - Xs[:, 2])


def test_one_item_and_a_batch_refuse_alike(composite):
    """A singular input raises the same error on floats (one item) and in a batch (its index)."""
    corners, _ = batch_of(composite, 55, n=3)
    obs = observe(composite.rig, composite.origin_in_left, corners)
    left = obs.left.copy()
    left[2] = left[2, [0, 1, 0, 3]]  # marker 2's left quad: corner 2 on corner 0
    with pytest.raises(SingularConfigurationError, match=r'left quad 0: .*degenerate'):
        composite.visual_pose(left[2], obs.right[2])
    with pytest.raises(SingularConfigurationError, match=r'left quad 2: .*degenerate'):
        composite.visual_pose(left, obs.right)
    P = paper_points(corners)
    P[1, 3, 2] = -composite.origin_in_left[2] - 1.0  # marker 1's p4 behind the left camera
    with pytest.raises(SingularConfigurationError, match=r'point 3 is behind .* left camera'):
        composite.jacobian(P[1])
    with pytest.raises(SingularConfigurationError, match=r'point \(1, 3\) is behind .* left'):
        composite.jacobian(P)
