"""Input checks shared by the core: shapes, finiteness and geometric validity."""

import math

import numpy as np

# up to this many elements the finiteness check reads Python floats (no numpy reduction: a
# 3x3's check costs 1 us instead of 3)
_SMALL = 64


class SingularConfigurationError(ValueError):
    """A configuration where a projection or a Jacobian is undefined or not invertible."""


def as_array(value, shape, name):
    """
    Return ``value`` as a finite float array of ``shape``, or raise ValueError naming it.

    ``shape`` may contain ``None`` for a free dimension.
    """
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f'{name} must be numeric, got {value!r}') from exc
    if arr.shape != shape and (arr.ndim != len(shape) or any(
            want is not None and got != want for got, want in zip(arr.shape, shape))):
        want = 'x'.join('N' if s is None else str(s) for s in shape)
        raise ValueError(f'{name} must have shape ({want}), got {arr.shape}')
    if not all_finite(arr):
        raise ValueError(f'{name} contains non-finite values')
    return arr


def all_finite(arr):
    """Return whether every element of a float array is finite."""
    if arr.size <= _SMALL:
        values = arr.ravel().tolist()
        # a finite sum has finite terms (inf and nan carry through a sum); one that overflows
        # is looked at term by term
        return math.isfinite(sum(values)) or all(map(math.isfinite, values))
    return bool(np.isfinite(arr).all())


def as_points(value, dim, name):
    """
    Return ``(points, single)``: a finite (N, dim) array and whether a single (dim,) was given.

    Lets every vectorised function accept one point or N points.
    """
    arr = np.asarray(value, dtype=float) if not isinstance(value, np.ndarray) else value
    single = arr.ndim == 1
    pts = as_array(arr[None, :] if single else arr, (None, dim), name)
    return pts, single


def as_rotation(value, name, tol=1e-6):
    """Return ``value`` as a 3x3 rotation matrix, or raise ValueError if it is not one."""
    R = as_array(value, (3, 3), name)
    # R^T R - I and det on floats (numpy costs microseconds an operation on a 3x3)
    (a, b, c), (d, e, f), (g, h, i) = R.tolist()
    err = max(abs(a * a + d * d + g * g - 1.0), abs(b * b + e * e + h * h - 1.0),
              abs(c * c + f * f + i * i - 1.0), abs(a * b + d * e + g * h),
              abs(a * c + d * f + g * i), abs(b * c + e * f + h * i))
    if err > tol:
        raise ValueError(f'{name} is not orthonormal (max |R^T R - I| = {err:.2e})')
    det = a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g)
    if det < 0:
        raise ValueError(f'{name} is a reflection (det = {det:.3f}), not a rotation')
    return R


def as_batch(value, tail, name):
    """
    Return ``value`` as a finite float array whose trailing dimensions are ``tail``.

    Leading dimensions are a batch: (3,) and (N, 3) and (B, 4, 3) all pass ``tail=(3,)``.
    """
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f'{name} must be numeric, got {value!r}') from exc
    n = len(tail)
    if arr.ndim < n or arr.shape[arr.ndim - n:] != tuple(tail):
        want = 'x'.join(str(s) for s in tail)
        raise ValueError(f'{name} must have shape (..., {want}), got {arr.shape}')
    if not all_finite(arr):
        raise ValueError(f'{name} contains non-finite values')
    return arr


def first_index(mask):
    """Return the first True index of a boolean array as an int or a tuple, for messages."""
    idx = tuple(int(i) for i in np.argwhere(mask)[0])
    return idx[0] if len(idx) == 1 else idx
