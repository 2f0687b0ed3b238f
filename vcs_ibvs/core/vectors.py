"""
Small-vector arithmetic for batches of 3-vectors, without numpy's per-call overhead.

``np.cross`` and ``np.linalg.norm`` check axes and move them on every call (tens of
microseconds for one 3-vector). (The composite model no longer uses them: it is written in
component form, :mod:`vcs_ibvs.core.components`.)
"""

import numpy as np


# S(a) = [[0, -a_z, a_y], [a_z, 0, -a_x], [-a_y, a_x, 0]] as a gather of a's components and signs
_SKEW_INDEX = np.array([[0, 2, 1], [2, 0, 0], [1, 0, 0]])
_SKEW_SIGN = np.array([[0.0, -1.0, 1.0], [1.0, 0.0, -1.0], [-1.0, 1.0, 0.0]])


def cross(a, b):
    """
    Return a x b for finite 3-vectors in the last axis (shapes broadcast).

    As S(a) b: one gather, one product and one matrix product, the same products and sums as
    the component formulas (a third of their numpy calls).
    """
    a, b = np.asarray(a, float), np.asarray(b, float)
    return ((a[..., _SKEW_INDEX] * _SKEW_SIGN) @ b[..., None])[..., 0]


def norm(v, keepdims=False):
    """Return the Euclidean norm over the last axis."""
    v = np.asarray(v, float)
    return np.sqrt((v * v).sum(axis=-1, keepdims=keepdims))
