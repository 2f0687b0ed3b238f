"""
Small-vector arithmetic for batches of 3-vectors, without numpy's per-call overhead.

``np.cross`` and ``np.linalg.norm`` check axes and move them on every call (tens of
microseconds for one 3-vector); the composite model calls them a dozen times a message.
"""

import numpy as np


def cross(a, b):
    """Return a x b for 3-vectors in the last axis (shapes broadcast)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    out = np.empty(np.broadcast(a, b).shape)
    out[..., 0] = a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1]
    out[..., 1] = a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2]
    out[..., 2] = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    return out


def norm(v, keepdims=False):
    """Return the Euclidean norm over the last axis."""
    v = np.asarray(v, float)
    return np.sqrt((v * v).sum(axis=-1, keepdims=keepdims))
