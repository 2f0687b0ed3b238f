"""Where the package's data lives: the ament share directory, or the source tree."""

import os
import sys
import sysconfig

PACKAGE = 'vcs_ibvs'
SOURCE_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def share_directory():
    """
    Return the package's share directory.

    On a colcon install ament_index finds it; in a venv AMENT_PREFIX_PATH is often unset
    and an editable install has no share/ files, so fall back to the venv prefix and then
    to the source tree.
    """
    os.environ.setdefault('AMENT_PREFIX_PATH', sys.prefix)
    candidates = []
    try:
        from ament_index_python.packages import get_package_share_directory
        candidates.append(get_package_share_directory(PACKAGE))
    except (ImportError, LookupError, ValueError):
        pass
    candidates += [os.path.join(sysconfig.get_path('data'), 'share', PACKAGE), SOURCE_ROOT]
    for path in candidates:
        if os.path.isdir(os.path.join(path, 'config')):
            return path
    raise FileNotFoundError(f'no share directory with config/ for {PACKAGE}: {candidates}')


def config_path(name):
    """Return the path of a shipped config file, raising FileNotFoundError if absent."""
    path = os.path.join(share_directory(), 'config', name)
    if not os.path.isfile(path):
        raise FileNotFoundError(f'config file {name!r} not found in {os.path.dirname(path)}')
    return path
