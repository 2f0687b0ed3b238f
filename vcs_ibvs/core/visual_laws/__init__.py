"""
The visual loop's laws behind one interface (:mod:`.base`), by name.

A new law is one module with a :class:`VisualLaw` subclass and one entry in ``LAWS`` (its
name, and how :func:`make_law` builds it from :class:`LawOptions`).
"""

from dataclasses import dataclass, field

from vcs_ibvs.core.sliding_mode import SlidingModeGains
from vcs_ibvs.core.visual_laws.base import FeatureSample, LawInput, Task, VisualLaw
from vcs_ibvs.core.visual_laws.composite import CompositeProportional, CompositeSlidingMode
from vcs_ibvs.core.visual_laws.stereo_points import ClassicalStereo, INTERACTIONS, \
    PositionBased

__all__ = ['FeatureSample', 'INTERACTIONS', 'LAWS', 'LawInput', 'LawOptions', 'make_law',
           'Task', 'VisualLaw']


@dataclass
class LawOptions:
    """What the laws are built from: the sliding mode's gains, lambda, the rig (corners)."""

    gains: SlidingModeGains = field(default_factory=SlidingModeGains)
    gain: float = 2.0              # lambda of the P-laws (1/s)
    interaction: str = 'current'   # classical: the interaction matrix's depths
    camera: object = None          # the VirtualCompositeCamera (the laws on corners)


LAWS = {
    'composite_sosm': lambda o: CompositeSlidingMode(o.gains),
    'composite_p': lambda o: CompositeProportional(o.gain, o.gains.damping_condition),
    'classical': lambda o: ClassicalStereo(_camera(o), o.gain, o.interaction,
                                           o.gains.damping_condition),
    'pbvs': lambda o: PositionBased(_camera(o), o.gain, o.gains.damping_condition),
}


def make_law(name, options=None):
    """Return the law ``name`` built from ``options``; ValueError for an unknown name."""
    if name not in LAWS:
        raise ValueError(f'law {name!r} is not one of {", ".join(LAWS)}')
    return LAWS[name](options or LawOptions())


def _camera(options):
    if options.camera is None:
        raise ValueError('a law on the corners needs the rig (a VirtualCompositeCamera)')
    return options.camera
