"""
ChArUco calibration boards: the board, its image for the renderer, and its detection.

A board of ``squares_x`` x ``squares_y`` chessboard squares of side ``square`` (m) with ArUco
markers of side ``marker`` in the white squares, as ``cv2.aruco.CharucoBoard`` lays it out
(OpenCV >= 4.6 pattern; ``legacy`` for boards printed by older OpenCV or calib.io with an even
number of rows). Board frame: origin at the outer corner of the top-left square, x along the
rows of squares, y down the columns, z into the board. The calibration points are the inner
chessboard corners, ids 0..(squares_x-1)(squares_y-1)-1 row by row.
"""

from dataclasses import dataclass
from functools import cached_property

import cv2
import numpy as np
from vcs_ibvs.vision.render import DICTIONARIES, TexturedPlane


@dataclass(frozen=True)
class CharucoBoardSpec:
    """The geometry and dictionary of a ChArUco board; validated on construction."""

    squares_x: int
    squares_y: int
    square: float
    marker: float
    dictionary: str = 'DICT_5X5_100'
    legacy: bool = False

    def __post_init__(self):
        for name in ('squares_x', 'squares_y'):
            value = getattr(self, name)
            if isinstance(value, bool) or int(value) != value or value < 3:
                raise ValueError(f'board {name} must be an integer >= 3, got {value!r}')
        if not 0 < self.marker < self.square:
            raise ValueError(f'board marker side {self.marker!r} m must be positive and smaller '
                             f'than the square side {self.square!r} m')
        if self.dictionary not in DICTIONARIES:
            raise ValueError(f'unknown ArUco dictionary {self.dictionary!r}')
        size = cv2.aruco.getPredefinedDictionary(DICTIONARIES[self.dictionary]) \
            .bytesList.shape[0]
        needed = (int(self.squares_x) * int(self.squares_y)) // 2
        if needed > size:
            raise ValueError(f'a {self.squares_x}x{self.squares_y} board needs {needed} markers '
                             f'but {self.dictionary} has {size}')

    @cached_property
    def board(self):
        """Return the ``cv2.aruco.CharucoBoard``."""
        board = cv2.aruco.CharucoBoard(
            (int(self.squares_x), int(self.squares_y)), float(self.square), float(self.marker),
            cv2.aruco.getPredefinedDictionary(DICTIONARIES[self.dictionary]))
        board.setLegacyPattern(bool(self.legacy))
        return board

    @cached_property
    def corners(self):
        """Return the inner chessboard corners in the board frame, (N, 3), by id."""
        return np.asarray(self.board.getChessboardCorners(), float).reshape(-1, 3)

    @property
    def size(self):
        """Return the board's width and height in metres (squares only)."""
        return self.squares_x * self.square, self.squares_y * self.square

    def describe(self):
        """Return a one-line description, e.g. ``8x6 squares of 60 mm, markers 45 mm``."""
        legacy = ', legacy pattern' if self.legacy else ''
        return (f'{self.squares_x}x{self.squares_y} squares of {self.square * 1e3:g} mm, '
                f'markers {self.marker * 1e3:g} mm, {self.dictionary}{legacy}')

    def image(self, px_per_square=80, margin=0.5):
        """Return the board picture (uint8) with a white ``margin`` (in squares) around it."""
        p, m = int(px_per_square), int(round(margin * px_per_square))
        size = (self.squares_x * p + 2 * m, self.squares_y * p + 2 * m)
        return self.board.generateImage(size, marginSize=m, borderBits=1)

    def plane(self, R, t, px_per_square=80, margin=0.5, key='board'):
        """Return the board posed at (R, t) in the left camera frame, for the renderer."""
        m = round(margin * px_per_square) / px_per_square * self.square
        w, h = self.size
        return TexturedPlane(key, self.image(px_per_square, margin).astype(np.float32),
                             (-m, -m, w + m, h + m), self.corners, np.asarray(R, float),
                             np.asarray(t, float))

    @cached_property
    def detector(self):
        """Return the ``cv2.aruco.CharucoDetector`` of this board."""
        return cv2.aruco.CharucoDetector(self.board)

    def detect(self, image, quads=False):
        """
        Return (ids (N,), corners (N, 2) distorted pixels, markers found) in a grey image.

        ``ids`` index :attr:`corners`; N = 0 when no chessboard corner was interpolated
        (``markers found`` > 0 then hints at a wrong board size or pattern). With ``quads``
        a fourth item: (marker ids (M,), their quads (M, 4, 2)), the board's ArUco markers.
        """
        gray = to_gray8(image)
        corners, ids, marker_corners, marker_ids = self.detector.detectBoard(gray)
        markers = 0 if marker_ids is None else len(marker_ids)
        found = (np.zeros(0, int), np.zeros((0, 4, 2))) if not markers else (
            np.asarray(marker_ids, int).ravel(),
            np.asarray(marker_corners, float).reshape(-1, 4, 2))
        if ids is None or corners is None or len(ids) == 0:
            out = np.zeros(0, int), np.zeros((0, 2)), markers
        else:
            out = (np.asarray(ids, int).ravel(), np.asarray(corners, float).reshape(-1, 2),
                   markers)
        return out + (found,) if quads else out


def to_gray8(image):
    """Return a mono8 image of a mono8, mono16 or bgr8 one (the detector takes 8 bits)."""
    gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    if gray.dtype != np.uint8:  # mono16: the detector takes 8-bit images
        gray = np.round(gray.astype(np.float64) * (255.0 / np.iinfo(gray.dtype).max))
        gray = gray.astype(np.uint8)
    return gray
