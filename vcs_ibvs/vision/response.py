"""
A camera's response: how its 8-bit codes relate to the light that reached the sensor.

The edge refinement (:func:`vision.edges.refine_corners`) models a marker's edge as a
blurred step in *linear* intensity; a camera that encodes its images with a gamma (most USB
and many GigE cameras, every sRGB JPEG) bends that step so that the black squares look smaller
by up to a pixel. A :class:`CameraResponse` maps each code back to linear intensity,
so that the refinement works where its model holds. Three kinds, each named by a spec string:

- ``linear``: the codes are proportional to the light (a machine-vision camera with gamma 1,
  a raw sensor): nothing is done, at no cost;
- ``gamma:G``: ``code / 255 = E ** (1 / G)``, i.e. the light is ``(code / 255) ** G``
  (``gamma:2.2`` is a display gamma; ``gamma:1`` is linear);
- ``table:FILE``: a tabulated curve, a text file with either 256 numbers (the light of codes
  0 to 255) or rows ``code value`` (increasing codes from 0 to 255, linearly interpolated);
  ``#`` starts a comment, numbers are separated by spaces or commas. Only the curve's shape
  matters: it is scaled to 0 at code 0 and 1 at code 255.

A rig file holds each camera's response in its ``camera_response`` block (``left`` and
``right``: a spec string, or ``{table: [256 numbers]}``), as ``vcs_ibvs_calibrate stereo``
writes it; the spec ``rig:FILE`` takes both cameras' responses from there.
"""

import os

import cv2
import numpy as np

CODES = np.arange(256, dtype=float)
GAMMA_RANGE = (0.2, 5.0)
RIG_KEY = 'camera_response'
ALLOWED = 'linear, gamma:G, table:FILE or rig:FILE'


class CameraResponse:
    """
    The light (0 to 1) of each 8-bit code, ``curve`` (256,), non-decreasing from 0 to 1.

    ``kind`` is 'linear', 'gamma' or 'table'; ``gamma`` the exponent of a gamma response;
    ``source`` the file a table came from (or '' for one given inline).
    """

    def __init__(self, curve, kind='table', gamma=None, source=''):
        curve = np.asarray(curve, float).reshape(-1)
        if curve.size != 256 or not np.all(np.isfinite(curve)):
            raise ValueError('a response curve has 256 finite values (codes 0 to 255)')
        if np.any(np.diff(curve) < 0) or curve[-1] <= curve[0]:
            raise ValueError('a response curve must not decrease and must rise from code 0 '
                             'to 255')
        self.curve = (curve - curve[0]) / (curve[-1] - curve[0])
        self.kind, self.gamma, self.source = kind, gamma, source
        # the light of each code on the codes' own scale (0 to 255), for the refinement
        self.lut = (self.curve * 255.0).astype(np.float32)
        self.lut8 = np.clip(np.rint(self.lut), 0, 255).astype(np.uint8)
        self._strict = self.curve + np.arange(256) * 1e-12  # for the inverse

    @classmethod
    def linear(cls):
        """Return the linear response (codes proportional to the light)."""
        return cls(CODES / 255.0, 'linear')

    @classmethod
    def of_gamma(cls, gamma):
        """Return the response ``code / 255 = E ** (1 / gamma)``."""
        gamma = float(gamma)
        low, high = GAMMA_RANGE
        if not np.isfinite(gamma) or not low <= gamma <= high:
            raise ValueError(f'a gamma from {low:g} to {high:g}, got {gamma:g}')
        if gamma == 1.0:
            return cls.linear()
        return cls((CODES / 255.0) ** gamma, 'gamma', gamma)

    @property
    def is_linear(self):
        """Whether the codes are proportional to the light (nothing to undo)."""
        return self.kind == 'linear'

    @property
    def spec(self):
        """Return the spec string of this response (``table`` for an inline table)."""
        if self.kind == 'linear':
            return 'linear'
        if self.kind == 'gamma':
            return f'gamma:{self.gamma:g}'
        return f'table:{self.source}' if self.source else 'table'

    def describe(self):
        """Return a short description, e.g. ``gamma 2.2`` or ``table from resp.csv``."""
        if self.kind == 'gamma':
            return f'gamma {self.gamma:g}'
        if self.kind == 'table':
            mid = float(np.interp(0.5, self.curve, CODES))
            return (f'table{" from " + self.source if self.source else ""} (half the light '
                    f'at code {mid:.0f})')
        return 'linear'

    def to_rig(self):
        """Return the rig file's value of this response: its spec, or an inline table."""
        if self.kind == 'table':
            return {'table': [round(float(v), 6) for v in self.curve]}
        return self.spec

    def linearize(self, gray):
        """Return an 8-bit image's light on the codes' scale (0 to 255), float32."""
        return cv2.LUT(np.ascontiguousarray(gray, np.uint8), self.lut)

    def linearize8(self, gray):
        """Return an 8-bit image's light rounded to 8 bits (for the marker detector)."""
        return cv2.LUT(np.ascontiguousarray(gray, np.uint8), self.lut8)

    def encode(self, light):
        """Return the (real-valued) codes a camera of this response gives for ``light`` (0-1)."""
        light = np.clip(np.asarray(light, float), 0.0, 1.0)
        if self.kind == 'linear':
            return light * 255.0
        if self.kind == 'gamma':
            return 255.0 * light ** (1.0 / self.gamma)
        return np.interp(light, self._strict, CODES)

    def __eq__(self, other):
        return isinstance(other, CameraResponse) and np.array_equal(self.curve, other.curve)

    def __hash__(self):
        return hash(self.curve.tobytes())

    def __repr__(self):
        return f'CameraResponse({self.describe()})'


def read_table(path):
    """Return the 256 values of a response table file (see the module docstring)."""
    try:
        with open(path, encoding='utf-8') as stream:
            rows = []
            for line in stream:
                line = line.split('#', 1)[0].replace(',', ' ').split()
                if line:
                    rows.append([float(v) for v in line])
    except OSError as exc:
        raise ValueError(f'cannot read the response table {path}: {exc.strerror}') from None
    except ValueError:
        raise ValueError(f'{path}: a response table holds numbers only') from None
    if len(rows) >= 2 and all(len(r) == 2 for r in rows):
        codes, values = np.array(rows, float).T
        if codes[0] != 0 or codes[-1] != 255 or np.any(np.diff(codes) <= 0):
            raise ValueError(f'{path}: the codes of a two-column response table rise from 0 '
                             'to 255')
        return np.interp(CODES, codes, values)
    flat = [v for r in rows for v in r]
    if len(flat) == 256:
        return np.array(flat)
    raise ValueError(f'{path}: a response table holds 256 values (codes 0 to 255) or rows of '
                     f'"code value" from code 0 to 255 ({len(flat)} numbers)')


def parse(spec, base='.'):
    """
    Return the :class:`CameraResponse` of a spec string (``linear``, ``gamma:G``, ``table:FILE``).

    A table's path is relative to ``base``. Raises ValueError naming what is allowed.
    """
    if isinstance(spec, CameraResponse):
        return spec
    if isinstance(spec, dict) and set(spec) == {'table'}:
        return CameraResponse(spec['table'], 'table')
    text = str(spec).strip()
    kind, _, value = text.partition(':')
    kind = kind.strip().lower()
    if kind == 'linear' and not value:
        return CameraResponse.linear()
    if kind == 'gamma' and value:
        try:
            gamma = float(value)
        except ValueError:
            raise ValueError(f'camera response {text!r}: gamma:G with a number G') from None
        try:
            return CameraResponse.of_gamma(gamma)
        except ValueError as exc:
            raise ValueError(f'camera response {text!r}: {exc}') from None
    if kind == 'table' and value:
        path = os.path.join(base, os.path.expanduser(value.strip()))
        try:
            return CameraResponse(read_table(path), 'table', source=value.strip())
        except ValueError as exc:
            raise ValueError(f'camera response {text!r}: {exc}') from None
    raise ValueError(f'camera response {text!r} is not {ALLOWED}')


def check_spec(spec):
    """Parameter check: raise ValueError('<what is allowed>') for a spec that cannot be read."""
    try:
        responses(spec)
    except ValueError as exc:
        detail = '' if str(exc).endswith(ALLOWED) else f' ({exc})'
        raise ValueError(ALLOWED + detail) from None


def from_rig_data(data, base='.', source='<rig>'):
    """
    Return ({'left': response, 'right': response}, found) of a loaded rig file's block.

    ``found`` is False (both linear) when the rig file has no ``camera_response`` block.
    """
    block = (data or {}).get(RIG_KEY) if isinstance(data, dict) else None
    if block is None:
        return {side: CameraResponse.linear() for side in ('left', 'right')}, False
    if not isinstance(block, dict) or not {'left', 'right'} <= set(block):
        raise ValueError(f'{source}: {RIG_KEY} must hold left and right (each linear, gamma:G, '
                         'table:FILE or {table: [256 values]})')
    out = {}
    for side in ('left', 'right'):
        try:
            out[side] = parse(block[side], base)
        except (ValueError, TypeError) as exc:
            raise ValueError(f'{source} [{RIG_KEY}.{side}]: {exc}') from None
    return out, True


def from_rig(path):
    """Return ({'left', 'right': response}, found) of a rig file (see :func:`from_rig_data`)."""
    from vcs_ibvs.core.rig import load_yaml
    return from_rig_data(load_yaml(path), os.path.dirname(os.path.abspath(path)), path)


def responses(spec, rig=None):
    """
    Return {'left': response, 'right': response} of a spec (one response for both cameras).

    ``rig:FILE`` reads a rig file's block (both linear when it has none); ``rig`` alone the
    rig file ``rig`` (bag_process: the ``--rig`` in use).
    """
    if isinstance(spec, dict) and set(spec) == {'left', 'right'}:
        return {side: parse(spec[side]) for side in ('left', 'right')}
    if spec is None:
        spec = 'linear'
    if isinstance(spec, CameraResponse):
        return {'left': spec, 'right': spec}
    text = str(spec).strip()
    if text == 'rig' or text.startswith('rig:'):
        path = text[4:].strip() if text.startswith('rig:') else rig
        if not path:
            raise ValueError(f'camera response {text!r}: rig:FILE names the rig file')
        return from_rig(os.path.expanduser(path))[0]
    one = parse(text)
    return {'left': one, 'right': one}


def describe(pair):
    """Return one line for both cameras' responses: ``gamma 2.2``, or ``left ..., right ...``."""
    left, right = pair['left'], pair['right']
    if left == right:
        return left.describe()
    return f'left {left.describe()}, right {right.describe()}'
