"""A square fiducial marker posed in the left camera frame: what scenes hold and cameras see."""

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Marker:
    """An ArUco marker: id, side (m, outer black border) and pose in the left camera frame."""

    marker_id: int
    side: float
    R: np.ndarray
    t: np.ndarray

    def corners(self):
        """Return the four corner points in the left camera frame in ArUco order, (4, 3)."""
        h = 0.5 * self.side
        local = np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])
        return local @ np.asarray(self.R, float).T + np.asarray(self.t, float)
