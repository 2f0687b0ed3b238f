"""
Pure-numpy core of vcs_ibvs: cameras, rig, the virtual composite model, baselines, laws.

Nothing below this package imports ROS, so the same math runs in simulations and nodes.
"""

from vcs_ibvs.core.camera import PinholeCamera
from vcs_ibvs.core.composite import paper_points, VirtualCompositeCamera, VisualPose
from vcs_ibvs.core.laws import (ClassicalLaw, CompositeLaw, PBVSLaw, StereoObservation)
from vcs_ibvs.core.rig import StereoRig
from vcs_ibvs.core.validation import SingularConfigurationError

__all__ = [
    'ClassicalLaw', 'CompositeLaw', 'PBVSLaw', 'PinholeCamera', 'SingularConfigurationError',
    'StereoObservation', 'StereoRig', 'VirtualCompositeCamera', 'VisualPose', 'paper_points',
]
