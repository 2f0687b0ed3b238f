"""
Per-dictionary facts and detector settings: 4x4 ArUco, AprilTag 36h11 and the other families.

OpenCV draws every dictionary's marker as its data bits inside one black border cell
(``generateImageMarker``), so a marker is ``cells`` = bits + 2 cells across its outer black
border: 6 for 4x4, 8 for AprilTag 36h11. A corner window given in cells (OpenCV's
``relativeCornerRefinmentWinSize``, half a cell in :class:`MarkerDetector`) therefore shrinks
with the cell count at the same marker size in pixels: :func:`subpixel_window` with
``REFERENCE_CELLS`` gives every family the window of a 4x4 marker of the same size.
"""

import cv2
import numpy as np
from vcs_ibvs.vision.render import DICTIONARIES

REFERENCE_CELLS = 6  # DICT_4X4_*: 4 bits + the border, where the shipped settings were tuned


def dictionary(name):
    """Return OpenCV's predefined dictionary ``name`` (a ``cv2.aruco.DICT_*`` name)."""
    if name not in DICTIONARIES:
        raise ValueError(f'unknown ArUco dictionary {name!r}')
    return cv2.aruco.getPredefinedDictionary(DICTIONARIES[name])


def id_count(name):
    """Return how many markers dictionary ``name`` holds (ids 0 to count - 1)."""
    return int(dictionary(name).bytesList.shape[0])


def cells(name):
    """Return the cells across a marker of dictionary ``name``: its bits and the border."""
    return int(dictionary(name).markerSize) + 2


def min_distance(name):
    """
    Return the fewest bits by which two codes of ``name`` differ, rotations included.

    Every code against every other in each of its four rotations, and against its own three
    other rotations (a code that looks alike turned would give an ambiguous orientation).
    """
    d = dictionary(name)
    n = int(d.markerSize)
    bits = np.array([cv2.aruco.Dictionary.getBitsFromByteList(d.bytesList[i:i + 1], n)
                     for i in range(id_count(name))]).astype(bool)
    weights = np.left_shift(np.uint64(1), np.arange(n * n, dtype=np.uint64))
    codes = np.stack([(np.rot90(bits, k, axes=(1, 2)).reshape(len(bits), -1) * weights)
                      .sum(axis=1, dtype=np.uint64) for k in range(4)])  # (rotation, id)
    apart = np.bitwise_count(codes[0][None, :, None] ^ codes[:, None, :])  # (rotation, i, j)
    apart[0][np.diag_indices(len(bits))] = n * n + 1  # a code unturned is itself
    return int(apart.min())


def check_ids(name, ids, source=''):
    """Raise ValueError naming the first id of ``ids`` that dictionary ``name`` lacks."""
    count = id_count(name)
    for i in ids:
        if not 0 <= int(i) < count:
            raise ValueError(f'{source}{": " if source else ""}marker id {i} is not in {name} '
                             f'(ids 0 to {count - 1})')


def subpixel_window(side_px, cells_across=REFERENCE_CELLS):
    """
    Return the sub-pixel corner window's half-size (px) for a marker of side ``side_px``.

    Half a cell of a marker ``cells_across`` cells wide, 1 to 3 px, as OpenCV's
    ``CORNER_REFINE_SUBPIX`` sizes it. With the family's own :func:`cells` (what
    :class:`MarkerDetector` does) a 22 px AprilTag gets 1 px; with ``REFERENCE_CELLS`` it gets
    the 2 px of a 22 px 4x4 marker, and its corners start near enough for the edge
    refinement to take every one (docs/perception.md, "Marker families").
    """
    return int(min(3, max(1, round(0.5 * float(side_px) / cells_across))))
