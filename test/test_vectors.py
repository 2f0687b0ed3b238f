"""core/vectors: the batch cross product and norm agree with numpy's."""

import numpy as np
import pytest
from vcs_ibvs.core.vectors import cross, norm

pytestmark = pytest.mark.unit


def test_cross_and_norm_agree_with_numpy_on_broadcast_batches():
    rng = np.random.default_rng(1)
    a, b = rng.normal(size=(5, 4, 3)), rng.normal(size=(4, 3))
    assert np.allclose(cross(a, b), np.cross(a, b))
    assert np.allclose(cross(a[0, 0], b[0]), np.cross(a[0, 0], b[0]))
    assert np.allclose(norm(a), np.linalg.norm(a, axis=-1))
    assert norm(a, keepdims=True).shape == (5, 4, 1)
    assert cross([1, 0, 0], [0, 1, 0]).tolist() == [0.0, 0.0, 1.0]
