"""Stereo 6D image-based visual servoing with the virtual composite camera model."""

__version__ = '0.1.0'
