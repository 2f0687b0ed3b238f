"""
Arithmetic written once for one item and for a batch: the component form.

A vector is a sequence of its components and a matrix a sequence of rows. A component is a
Python float for one item (no numpy call: tens of nanoseconds an operation instead of the
1-5 us numpy spends on a tiny array) or a numpy array of the batch shape for a batch
(vectorised). The same expressions run on both: ``+ - * / ** abs`` and comparisons; masks
combine with ``|`` and are read with :func:`first_bad`. No ``math`` or ``np`` function may
appear in such an expression (``x ** 0.5`` is the square root of both).
"""

import numpy as np

from vcs_ibvs.core.validation import first_index


def split(arr, tail):
    """
    Return (components, batch) of a checked array with trailing dimensions ``tail``.

    Components are nested lists of the tail's shape: of Python floats for one item
    (``arr.ndim == len(tail)``, batch None), else of contiguous arrays of the batch shape.
    """
    n = len(tail)
    if arr.ndim == n:
        return arr.tolist(), None
    batch = arr.shape[:arr.ndim - n]
    moved = np.moveaxis(arr, tuple(range(len(batch), arr.ndim)), tuple(range(n)))
    return _nest(np.ascontiguousarray(moved), n), batch


def _nest(arr, depth):
    """Return the first ``depth`` dimensions of an array as nested lists of its sub-arrays."""
    return list(arr) if depth == 1 else [_nest(a, depth - 1) for a in arr]


def batch_of(*batches):
    """Return the broadcast batch shape of :func:`split` batches (None if all are items)."""
    shapes = [b for b in batches if b is not None]
    return np.broadcast_shapes(*shapes) if shapes else None


def join(nested, batch):
    """
    Return nested sequences of components as an array of shape ``batch + their shape``.

    The inverse of :func:`split`; constant (float) components are broadcast over a batch.
    """
    if batch is None:
        return np.array(nested, dtype=float)
    if not isinstance(nested, (list, tuple)):  # one component
        return np.array(np.broadcast_to(nested, batch), dtype=float)
    shape, item = [], nested
    while isinstance(item, (list, tuple)):
        shape.append(len(item))
        item = item[0]
    out = np.empty(tuple(batch) + tuple(shape))
    _fill(out, nested, ())
    return out


def _fill(out, nested, index):
    for i, item in enumerate(nested):
        if isinstance(item, (list, tuple)):
            _fill(out, item, index + (i,))
        else:
            out[(Ellipsis,) + index + (i,)] = item


def first_bad(mask, batch):
    """
    Return None where no element of a mask is true, else where the first one is.

    The place is 0 for one item (a bool mask), an int or a tuple in a batch (for messages).
    """
    if batch is None:
        return 0 if mask else None
    mask = np.broadcast_to(mask, batch)
    return first_index(mask) if mask.any() else None


def dot(a, b):
    """Return a . b of two 3-vectors."""
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def cross(a, b):
    """Return a x b of two 3-vectors."""
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def norm(a):
    """Return |a| of a 3-vector."""
    return (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]) ** 0.5


def sub(a, b):
    """Return a - b of two 3-vectors."""
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


def scale(s, a):
    """Return s a of a scalar and a 3-vector."""
    return (s * a[0], s * a[1], s * a[2])


def tmatvec(M, v):
    """Return M^T v of a 3x3 matrix (rows) and a 3-vector."""
    r, s, t = M
    return (r[0] * v[0] + s[0] * v[1] + t[0] * v[2], r[1] * v[0] + s[1] * v[1] + t[1] * v[2],
            r[2] * v[0] + s[2] * v[1] + t[2] * v[2])


def affine3(M, v):
    """Return M (v, 1) of a matrix with four columns (rows) and a 3-vector."""
    return [r[0] * v[0] + r[1] * v[1] + r[2] * v[2] + r[3] for r in M]


def affine(M, u, v):
    """Return M (u, v, 1) of a 3x3 matrix (rows): a homogeneous pixel's image."""
    r, s, t = M
    return (r[0] * u + r[1] * v + r[2], s[0] * u + s[1] * v + s[2], t[0] * u + t[1] * v + t[2])
