"""
The package's Fast DDS profile (``config/fastdds_images.xml``): room for raw images.

Fast DDS sends each participant's messages from a shared-memory segment of 512 KiB by
default. Two raw 640x480 images in flight do not fit: the second write fails, and a reliable
reader gets that image only after the repair, about 12 ms later (a best-effort reader never
does). The shipped profile keeps Fast DDS's default transports with a 4 MiB segment.
It must be in the environment before rclpy's first init in the process.
"""

import os

from vcs_ibvs.resources import config_path

PROFILE = 'fastdds_images.xml'
# Fast DDS 2.x reads the first, 3.x the second: a user's own file in either wins
PROFILE_VARIABLES = ('FASTRTPS_DEFAULT_PROFILES_FILE', 'FASTDDS_DEFAULT_PROFILES_FILE')
FAST_DDS_RMWS = ('rmw_fastrtps_cpp', 'rmw_fastrtps_dynamic_cpp')
OPT_OUT = 'VCS_IBVS_FASTDDS_PROFILE'  # '0': Fast DDS's own defaults


def use_shipped_profile(environ=None):
    """
    Point Fast DDS at the shipped profile unless the environment says otherwise.

    Returns the profile's path when it was set, else ``''``: the rmw is not Fast DDS
    (``RMW_IMPLEMENTATION``; unset is Fast DDS, Jazzy's default), a profiles file is
    already given (``FASTRTPS_DEFAULT_PROFILES_FILE`` or ``FASTDDS_DEFAULT_PROFILES_FILE``), or
    ``VCS_IBVS_FASTDDS_PROFILE=0``. Child processes inherit the choice.
    """
    environ = os.environ if environ is None else environ
    opt_out = environ.get(OPT_OUT, '1')
    if opt_out not in ('0', '1'):
        raise ValueError(f'{OPT_OUT}={opt_out!r}: 0 (Fast DDS defaults) or 1 (the shipped '
                         f'profile unless a profiles file is given)')
    rmw = environ.get('RMW_IMPLEMENTATION', '') or FAST_DDS_RMWS[0]
    given = any(v in environ for v in PROFILE_VARIABLES)
    if opt_out == '0' or rmw not in FAST_DDS_RMWS or given:
        return ''
    path = config_path(PROFILE)
    environ[PROFILE_VARIABLES[0]] = path
    return path


def in_use(environ=None):
    """
    Return what a program started from ``environ`` reads: 'shipped', 'defaults' or a file.

    The file is a user's own profiles file. A program decides with
    :func:`use_shipped_profile` when it starts, so a caller that has not made that call
    yet still learns what its children read.
    """
    chosen = dict(os.environ if environ is None else environ)
    use_shipped_profile(chosen)
    path = next((chosen[v] for v in PROFILE_VARIABLES if v in chosen), '')
    if not path:
        return 'defaults'
    return 'shipped' if path == config_path(PROFILE) else path


def select(choice, environ=None):
    """
    Set the environment that child processes start with: ``choice`` 'shipped' or 'defaults'.

    A user's own profiles file stays either way. Returns :func:`in_use`. The calling
    process keeps the profile it read at its first participant.
    """
    environ = os.environ if environ is None else environ
    if choice not in ('shipped', 'defaults'):
        raise ValueError(f"Fast DDS profile {choice!r}: 'shipped' or 'defaults'")
    if environ.get(PROFILE_VARIABLES[0]) == config_path(PROFILE):
        del environ[PROFILE_VARIABLES[0]]
    environ[OPT_OUT] = '1' if choice == 'shipped' else '0'
    use_shipped_profile(environ)
    return in_use(environ)
