"""OpenCV's worker threads for a block: set, then given back as they were."""

import contextlib

import cv2


@contextlib.contextmanager
def opencv_threads(n):
    """Run a block with OpenCV on ``n`` threads (1: its CPU time all in the caller's thread)."""
    before = cv2.getNumThreads()
    cv2.setNumThreads(n)
    try:
        yield
    finally:
        cv2.setNumThreads(before)
