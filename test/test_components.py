"""The component form: one item runs on Python floats, a batch on arrays, through one code."""

import numpy as np
import pytest
from vcs_ibvs.core import components as C
from vcs_ibvs.core.validation import all_finite, as_array, as_batch, as_rotation

pytestmark = pytest.mark.unit


def test_split_gives_floats_for_one_item_and_arrays_for_a_batch():
    one = np.arange(8.0).reshape(4, 2)
    comps, batch = C.split(one, (4, 2))
    assert batch is None
    assert comps == one.tolist() and all(type(v) is float for row in comps for v in row)
    many = np.arange(48.0).reshape(2, 3, 4, 2)
    comps, batch = C.split(many, (4, 2))
    assert batch == (2, 3)
    assert len(comps) == 4 and all(len(row) == 2 for row in comps)
    for i in range(4):
        for j in range(2):
            assert comps[i][j].shape == (2, 3) and comps[i][j].flags.c_contiguous
            assert np.array_equal(comps[i][j], many[..., i, j])


def test_join_inverts_split_and_broadcasts_constants():
    many = np.random.default_rng(0).normal(size=(5, 3, 3))
    assert np.array_equal(C.join(C.split(many, (3, 3))[0], (5,)), many)
    comps, batch = C.split(many[0], (3, 3))
    assert np.array_equal(C.join(comps, batch), many[0])
    x = np.arange(5.0)
    out = C.join([(x, 0.0), (1.0, -x)], (5,))  # floats in a batch: broadcast
    assert out.shape == (5, 2, 2)
    assert np.array_equal(out[:, 0, 1], np.zeros(5)) and np.array_equal(out[:, 1, 1], -x)


def test_first_bad_names_the_first_true_place():
    assert C.first_bad(False, None) is None and C.first_bad(True, None) == 0
    mask = np.zeros((2, 3), bool)
    assert C.first_bad(mask, (2, 3)) is None
    mask[1, 2] = True
    assert C.first_bad(mask, (2, 3)) == (1, 2)
    assert C.first_bad(np.array([False, True]), (2,)) == 1


def test_vector_helpers_match_numpy_on_floats_and_arrays():
    rng = np.random.default_rng(1)
    a, b = rng.normal(size=(2, 7, 3))
    M = rng.normal(size=(3, 3))
    M4 = rng.normal(size=(5, 4))
    checks = [(C.cross, np.cross(a, b), (a, b)), (C.dot, np.sum(a * b, -1), (a, b)),
              (C.norm, np.linalg.norm(a, axis=-1), (a,)), (C.sub, a - b, (a, b)),
              (lambda u: C.tmatvec(M.tolist(), u), a @ M, (a,)),
              (lambda u: C.affine3(M4.tolist(), u), a @ M4[:, :3].T + M4[:, 3], (a,)),
              (lambda u: C.affine(M.tolist(), u[0], u[1]), a[:, :2] @ M[:, :2].T + M[:, 2],
               (a,))]
    for fn, want, args in checks:
        batch = C.join(fn(*(C.split(v, (3,))[0] for v in args)), (7,))
        assert np.allclose(batch, want, rtol=1e-13, atol=1e-13)
        for i in range(7):
            single = fn(*(v[i].tolist() for v in args))
            assert np.allclose(C.join(single, None), want[i], rtol=1e-13, atol=1e-13)


def test_input_checks_refuse_what_they_always_refused():
    """The checks on Python floats (small arrays) refuse what numpy's refused, and only that."""
    assert all_finite(np.array([1e308, 1e308]))  # the sum overflows, every term is finite
    for bad in (np.inf, -np.inf, np.nan):
        for n in (2, 100):  # the float path and numpy's
            values = np.ones(n)
            values[n // 2] = bad
            assert not all_finite(values)
            with pytest.raises(ValueError, match='non-finite'):
                as_array(values, (n,), 'v')
            with pytest.raises(ValueError, match='non-finite'):
                as_batch(values, (n,), 'v')
    assert not all_finite(np.array([np.inf, -np.inf]))  # the sum is nan
    with pytest.raises(ValueError, match=r'shape \(3x3\)'):
        as_rotation(np.eye(4), 'R')
    with pytest.raises(ValueError, match='not orthonormal'):
        as_rotation(np.eye(3) * 1.001, 'R')
    skewed = np.eye(3)
    skewed[0, 1] = 1e-3
    with pytest.raises(ValueError, match='not orthonormal'):
        as_rotation(skewed, 'R')
    with pytest.raises(ValueError, match='reflection'):
        as_rotation(np.diag([1.0, 1.0, -1.0]), 'R')
    R = as_rotation(np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]), 'R')
    assert R.shape == (3, 3)
