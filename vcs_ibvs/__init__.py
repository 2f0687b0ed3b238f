"""Stereo 6D image-based visual servoing with the virtual composite camera model."""

from vcs_ibvs import stopping

__version__ = '0.1.0'

stopping.install()  # the first instruction of every program: a Ctrl-C from here on is held
