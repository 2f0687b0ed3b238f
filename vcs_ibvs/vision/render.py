"""
A synthetic stereo camera: ArUco markers rendered as a real lens would image them.

Each marker (with a white quiet zone) is warped into an undistorted, supersampled canvas by
the homography of its plane, over a textured background; the canvas is then resampled
through the camera's lens distortion (every output pixel looks up where its ray lands in the
ideal image), area-averaged down to the sensor, blurred, lit and made noisy. The exact
corner pixels come from :meth:`PinholeCamera.project` with distortion, so the tracker's
undistortion is exercised for real. A :class:`TexturedPlane` (e.g. a ChArUco calibration
board) goes through the same pipeline with its own texture and its own truth points.
"""

from dataclasses import dataclass

import cv2
import numpy as np
from vcs_ibvs.core.marker import Marker  # noqa: F401 (render.Marker, as before)
from vcs_ibvs.vision.boxes import merge_overlapping

DICTIONARIES = {name: getattr(cv2.aruco, name) for name in dir(cv2.aruco)
                if name.startswith('DICT_')}


@dataclass(frozen=True)
class TexturedPlane:
    """
    A planar target with its own texture, e.g. a calibration board, in the left camera frame.

    The plane's frame has x along the texture's columns, y along its rows and z into the plane;
    ``texture`` (float32 grey levels) covers ``extent`` = (x0, y0, x1, y1) (m) of its x-y
    plane, its pixel edges on the extent's edges. ``points`` (N, 3) in the plane's frame are
    the points whose exact distorted pixels :meth:`StereoRenderer.render` returns under
    ``key`` (e.g. a board's chessboard corners). ``R``, ``t``: the plane's pose.
    """

    key: object
    texture: np.ndarray
    extent: tuple
    points: np.ndarray
    R: np.ndarray
    t: np.ndarray

    def _to_left(self, local):
        return np.asarray(local, float) @ np.asarray(self.R, float).T + np.asarray(self.t, float)

    def outline(self):
        """Return the texture's four corners in the left camera frame (its TL, TR, BR, BL)."""
        x0, y0, x1, y1 = self.extent
        return self._to_left([[x0, y0, 0.0], [x1, y0, 0.0], [x1, y1, 0.0], [x0, y1, 0.0]])

    def object_points(self):
        """Return ``points`` in the left camera frame, (N, 3)."""
        return self._to_left(self.points)


@dataclass(frozen=True)
class Effects:
    """
    Image effects, applied in the order a camera applies them (the images are uint8 codes).

    In the light (grey levels 0-255 of a linear sensor): ``lighting`` (strength s, angle deg),
    a gradient of the illumination across the image, 1 - s at one side and 1 + s at the other
    along the angle's direction; ``vignetting`` v, the share of the light lost at the image
    corners (1 - v r^2, r the distance from the principal point over the corner's); then the
    optics: ``defocus`` (radius of the blur disk, px), Gaussian ``blur_sigma`` (px) and
    ``motion_blur`` (length px, angle deg); the sensor's ``gain`` and ``noise_sigma`` (grey
    levels), ``occlusion`` boxes (side, x0, y0, x1, y1) in final pixels, side 'left'/'right';
    then the camera's ``response`` (a spec such as ``'gamma:2.2'`` or a
    :class:`~vcs_ibvs.vision.response.CameraResponse`; None: linear) maps the light (0 to 255
    full scale) to codes, rounded to 8 bits; last ``jpeg`` (quality 1-100, 0: none), a JPEG
    round trip as a compressed transport delivers the images.
    """

    blur_sigma: float = 0.0
    motion_blur: tuple = (0.0, 0.0)
    noise_sigma: float = 0.0
    gain: float = 1.0
    occlusion: tuple = ()  # (side, x0, y0, x1, y1) boxes in final pixels, side 'left'/'right'
    response: object = None
    defocus: float = 0.0
    vignetting: float = 0.0
    lighting: tuple = (0.0, 0.0)
    jpeg: int = 0

    def describe(self):
        """Return the effects in a few words, e.g. ``gamma 2.2, defocus 1.1 px, JPEG 90``."""
        from vcs_ibvs.vision.response import parse
        parts = []
        if self.response is not None and not parse(self.response).is_linear:
            parts.append(parse(self.response).describe())
        if self.defocus:
            parts.append(f'defocus {self.defocus:g} px')
        if self.blur_sigma:
            parts.append(f'blur {self.blur_sigma:g} px')
        if self.motion_blur[0] > 1:
            parts.append(f'motion blur {self.motion_blur[0]:.1f} px')
        if self.vignetting:
            parts.append(f'vignetting {self.vignetting * 100:g} %')
        if self.lighting[0]:
            parts.append(f'lighting +-{self.lighting[0] * 100:g} %')
        if self.gain != 1.0:
            parts.append(f'gain {self.gain:g}')
        if self.noise_sigma:
            parts.append(f'noise {self.noise_sigma:g}')
        if self.jpeg:
            parts.append(f'JPEG {self.jpeg}')
        return ', '.join(parts) or 'none'


class StereoRenderer:
    """
    Render both images of a :class:`StereoRig` viewing ArUco markers.

    ``supersample`` renders at that many times the resolution before area averaging, so
    marker edges are antialiased like a real sensor's. ``background_seed`` fixes the texture:
    a smooth random field of grey levels in ``background_range`` with one random value every
    ``background_cell`` sensor pixels, plus per-pixel noise of sigma ``background_noise``
    (grey levels, at the supersampled resolution). A smoother background compresses better.
    """

    def __init__(self, rig, dictionary='DICT_4X4_50', supersample=3, background_seed=0,
                 quiet_zone=0.25, texture_px=240, background_range=(60.0, 190.0),
                 background_cell=24, background_noise=12.0):
        if dictionary not in DICTIONARIES:
            raise ValueError(f'unknown ArUco dictionary {dictionary!r}')
        self.rig = rig
        self.dictionary = cv2.aruco.getPredefinedDictionary(DICTIONARIES[dictionary])
        self.supersample = int(supersample)
        self.quiet_zone = float(quiet_zone)
        self.texture_px = int(texture_px)
        self.background_range = tuple(float(v) for v in background_range)
        self.background_cell = int(background_cell)
        self.background_noise = float(background_noise)
        if len(self.background_range) != 2 or self.background_cell < 1 \
                or self.background_noise < 0:
            raise ValueError('background_range must be (low, high), background_cell >= 1 and '
                             'background_noise >= 0')
        self._textures = {}
        self._cameras = {}
        rng = np.random.default_rng(background_seed)
        for side, cam in (('left', rig.left), ('right', rig.right)):
            self._cameras[side] = self._camera_setup(cam, rng)

    def _camera_setup(self, cam, rng):
        """Precompute the distortion lookup maps and the background of one camera."""
        s = self.supersample
        w, h = cam.width * s, cam.height * s
        # undistort a coarse grid of sensor pixels (distortion is smooth), then interpolate it
        # to the supersampled pixel centres (in sensor pixel units)
        step = 4
        gu = np.arange(-step, cam.width + 2 * step, step, dtype=float)
        gv = np.arange(-step, cam.height + 2 * step, step, dtype=float)
        coarse = cam.undistort_pixels(np.stack(np.meshgrid(gu, gv), -1).reshape(-1, 2))
        coarse = coarse.reshape(len(gv), len(gu), 2)
        u = (np.arange(w) + 0.5) / s - 0.5
        v = (np.arange(h) + 0.5) / s - 0.5
        ideal = _bilinear(coarse, (v - gv[0]) / step, (u - gu[0]) / step)
        pad = np.ceil(np.maximum(0, np.max([-ideal.min(axis=(0, 1)),
                                            ideal.max(axis=(0, 1)) - [cam.width, cam.height]],
                                           axis=0)) + 2).astype(int)
        canvas = ((cam.width + 2 * pad[0]) * s, (cam.height + 2 * pad[1]) * s)
        maps = ((ideal + pad + 0.5) * s - 0.5).astype(np.float32)
        cell = self.background_cell * s
        low = rng.uniform(*self.background_range, (canvas[1] // cell + 2, canvas[0] // cell + 2))
        background = cv2.resize(low, canvas, interpolation=cv2.INTER_CUBIC)
        if self.background_noise > 0:
            background += rng.normal(0, self.background_noise, (canvas[1], canvas[0]))
        background = np.clip(background, 0, 255).astype(np.float32)
        # the background as the sensor sees it: markers only change a rectangle of it
        sensor = cv2.resize(cv2.remap(background, maps[..., 0], maps[..., 1], cv2.INTER_LINEAR,
                                      borderMode=cv2.BORDER_REPLICATE),
                            (cam.width, cam.height), interpolation=cv2.INTER_AREA)
        return {'camera': cam, 'pad': pad, 'canvas': canvas, 'map_x': maps[..., 0],
                'map_y': maps[..., 1], 'background': background, 'sensor_background': sensor,
                'sensor_background_8': _to_8_bits(sensor)}

    def texture(self, marker_id):
        """Return the marker image (float32) with its quiet zone, its size and border (px)."""
        if marker_id not in self._textures:
            inner = self.texture_px
            img = cv2.aruco.generateImageMarker(self.dictionary, int(marker_id), inner)
            m = int(round(self.quiet_zone * inner))
            img = cv2.copyMakeBorder(img, m, m, m, m, cv2.BORDER_CONSTANT, value=255)
            self._textures[marker_id] = (img.astype(np.float32), inner, m)
        return self._textures[marker_id]

    def render(self, markers, effects=Effects(), rng=None):
        """
        Return (left image, right image, {marker_id: (corners_left, corners_right)}).

        ``markers`` holds :class:`Marker` and :class:`TexturedPlane` items. Images are uint8
        mono8; corners are the exact distorted pixel positions of each marker's outer corners
        (ArUco order), or of a plane's ``points`` under its ``key`` (inside the images or
        not), for targets in front of both cameras.
        """
        rng = rng or np.random.default_rng()
        images, truth = {}, {}
        for side in ('left', 'right'):
            images[side] = self._render_side(side, markers, effects, rng, truth)
        truth = {k: (v['left'], v['right']) for k, v in truth.items()
                 if 'left' in v and 'right' in v}
        return images['left'], images['right'], truth

    def _render_side(self, side, markers, effects, rng, truth):
        """
        Render one camera: only the sensor rectangles around the markers are recomputed.

        The background's sensor image is fixed, so each marker's rectangle (markers whose
        rectangles overlap share one) is remapped and area-averaged from the part of the
        supersampled canvas its lookup maps read, with every marker warped into that part
        (same pixels as a full render, at a fraction of the cost). Without effects only those
        rectangles are converted to 8 bits.
        """
        setup = self._cameras[side]
        cam, pad, s = setup['camera'], setup['pad'], self.supersample
        placed, boxes, patches = [], [], []
        for key, tex, outer, pts in sorted((self._placement(m, side) for m in markers),
                                           key=lambda v: -v[2][:, 2].mean()):  # far ones first
            if np.any(outer[:, 2] <= 0.05):
                continue
            dst = ((cam.project(outer, distort=False) + pad + 0.5) * s - 0.5).astype(np.float32)
            placed.append((tex, dst))
            seen = cam.project(_edge_points(outer), distort=True)
            boxes.append(np.concatenate([
                np.clip(np.floor(seen.min(axis=0)).astype(int) - 3, 0, [cam.width, cam.height]),
                np.clip(np.ceil(seen.max(axis=0)).astype(int) + 4, 0, [cam.width, cam.height])]))
            truth.setdefault(key, {})[side] = cam.project(pts, distort=True)
        boxes = merge_overlapping(boxes)
        for bx0, by0, bx1, by1 in boxes:
            map_x = setup['map_x'][by0 * s:by1 * s, bx0 * s:bx1 * s]
            map_y = setup['map_y'][by0 * s:by1 * s, bx0 * s:bx1 * s]
            w, h = setup['canvas']
            cx0, cy0 = (max(0, int(np.floor(v.min())) - 2) for v in (map_x, map_y))
            cx1, cy1 = (min(n, int(np.ceil(v.max())) + 3) for v, n in ((map_x, w), (map_y, h)))
            canvas = setup['background'][cy0:cy1, cx0:cx1].copy()
            for tex, dst in placed:
                _paste(canvas, tex, dst - np.float32([cx0, cy0]))
            roi = cv2.remap(canvas, map_x - np.float32(cx0), map_y - np.float32(cy0),
                            cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
            patches.append((slice(by0, by1), slice(bx0, bx1), cv2.resize(
                roi, (int(bx1 - bx0), int(by1 - by0)), interpolation=cv2.INTER_AREA)))
        if effects == Effects():  # nothing to apply: only the changed rectangles to 8 bits
            out = setup['sensor_background_8'].copy()
            for rows, cols, patch in patches:
                out[rows, cols] = _to_8_bits(patch)
            return out
        image = setup['sensor_background'].copy()
        for rows, cols, patch in patches:
            image[rows, cols] = patch
        return self._effects(image, side, effects, rng, cam)

    def _placement(self, item, side):
        """Return (truth key, texture, textured quad, truth points) in one camera's frame."""
        frame = (lambda p: p) if side == 'left' else self.rig.to_right
        if isinstance(item, TexturedPlane):
            return (item.key, np.asarray(item.texture, np.float32), frame(item.outline()),
                    frame(item.object_points()))
        pts = frame(item.corners())
        tex, inner, m = self.texture(item.marker_id)
        scale = (inner + 2 * m) / inner  # the textured square includes the quiet zone
        center = pts.mean(axis=0)
        return item.marker_id, tex, center + (pts - center) * scale, pts

    @staticmethod
    def _effects(image, side, effects, rng, cam=None):
        shading = _shading(image.shape, effects, cam)
        if shading is not None:
            image = image * shading
        if effects.defocus > 0:
            image = cv2.filter2D(image, -1, _disk(effects.defocus),
                                 borderType=cv2.BORDER_REPLICATE)
        if effects.blur_sigma > 0:
            image = cv2.GaussianBlur(image, (0, 0), effects.blur_sigma)
        length, angle = effects.motion_blur
        if length > 1:
            k = int(np.ceil(length)) | 1
            kernel = np.zeros((k, k), np.float32)
            c = k // 2
            d = np.array([np.cos(np.radians(angle)), np.sin(np.radians(angle))]) * length / 2
            cv2.line(kernel, (int(round(c - d[0])), int(round(c - d[1]))),
                     (int(round(c + d[0])), int(round(c + d[1]))), 1.0, 1)
            image = cv2.filter2D(image, -1, kernel / kernel.sum())
        image = image * effects.gain
        if effects.noise_sigma > 0:
            image = image + rng.normal(0, effects.noise_sigma, image.shape)
        for box in effects.occlusion:
            if box[0] == side:
                x0, y0, x1, y1 = (int(v) for v in box[1:])
                image[y0:y1, x0:x1] = 90.0
        if effects.response is not None:
            from vcs_ibvs.vision.response import parse
            curve = parse(effects.response)
            if not curve.is_linear:
                image = curve.encode(image / 255.0)
        image = _to_8_bits(image)
        if effects.jpeg:
            ok, buf = cv2.imencode('.jpg', image, [cv2.IMWRITE_JPEG_QUALITY, int(effects.jpeg)])
            image = cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE)
        return image


def _shading(shape, effects, cam):
    """Return the lighting gradient times the vignetting over the image, or None (none)."""
    strength, angle = effects.lighting
    if not strength and not effects.vignetting:
        return None
    height, width = shape
    cx, cy = (cam.cx, cam.cy) if cam is not None else ((width - 1) / 2, (height - 1) / 2)
    x = np.arange(width, dtype=np.float32)[None, :] - np.float32(cx)
    y = np.arange(height, dtype=np.float32)[:, None] - np.float32(cy)
    out = np.ones(shape, np.float32)
    if strength:
        a = np.radians(angle)
        reach = 0.5 * (abs(np.cos(a)) * width + abs(np.sin(a)) * height)
        along = np.float32(np.cos(a)) * x + np.float32(np.sin(a)) * y
        out *= np.float32(1.0) + np.float32(strength / reach) * along
    if effects.vignetting:
        corner = max(np.hypot(cx, cy), np.hypot(width - 1 - cx, cy),
                     np.hypot(cx, height - 1 - cy), np.hypot(width - 1 - cx, height - 1 - cy))
        out *= np.float32(1.0) - np.float32(effects.vignetting / corner ** 2) * (x * x + y * y)
    return out


def _disk(radius, fine=8):
    """Return the normalized kernel of a uniform disk of ``radius`` px (area-sampled edges)."""
    half = int(np.ceil(radius))
    n = (2 * half + 1) * fine
    c = (np.arange(n) + 0.5) / fine - (half + 0.5)
    inside = (c[None, :] ** 2 + c[:, None] ** 2 <= radius ** 2).astype(np.float32)
    kernel = inside.reshape(2 * half + 1, fine, 2 * half + 1, fine).mean(axis=(1, 3))
    return kernel / kernel.sum()


def _to_8_bits(image):
    """Return an image rounded and clipped to uint8."""
    return np.clip(np.rint(image), 0, 255).astype(np.uint8)


def _edge_points(square, per_edge=16):
    """Return points along the four edges of a 3-D quad (distortion bends its image edges)."""
    a = np.linspace(0.0, 1.0, per_edge, endpoint=False)[:, None, None]
    return (square + a * (np.roll(square, -1, axis=0) - square)).reshape(-1, 3)


def _paste(canvas, tex, dst):
    """Warp ``tex`` onto ``canvas`` (in place) with its corners at ``dst``, inside their box."""
    rows, cols = tex.shape
    src = np.array([[-0.5, -0.5], [cols - 0.5, -0.5], [cols - 0.5, rows - 0.5],
                    [-0.5, rows - 0.5]], np.float32)
    h, w = canvas.shape
    x0, y0 = np.clip(np.floor(dst.min(axis=0)).astype(int) - 2, 0, [w, h])
    x1, y1 = np.clip(np.ceil(dst.max(axis=0)).astype(int) + 3, 0, [w, h])
    if x1 <= x0 or y1 <= y0:
        return
    H = cv2.getPerspectiveTransform(src, (dst - np.float32([x0, y0])).astype(np.float32))
    size = (int(x1 - x0), int(y1 - y0))
    warped = cv2.warpPerspective(tex, H, size, flags=cv2.INTER_LINEAR)
    mask = cv2.warpPerspective(np.ones_like(tex), H, size, flags=cv2.INTER_LINEAR)
    roi = canvas[y0:y1, x0:x1]
    roi *= 1 - mask
    roi += warped


def _bilinear(table, rows, cols):
    """Sample a (H, W, C) table at the outer product of fractional rows and cols (float64)."""
    r0 = np.clip(np.floor(rows).astype(int), 0, table.shape[0] - 2)
    c0 = np.clip(np.floor(cols).astype(int), 0, table.shape[1] - 2)
    fr = (rows - r0)[:, None, None]
    fc = (cols - c0)[None, :, None]
    top = table[r0][:, c0] * (1 - fc) + table[r0][:, c0 + 1] * fc
    bottom = table[r0 + 1][:, c0] * (1 - fc) + table[r0 + 1][:, c0 + 1] * fc
    return top * (1 - fr) + bottom * fr
