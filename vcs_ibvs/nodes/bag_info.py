"""Console script ``bag_info BAG``: print a rosbag2 MCAP bag's summary like ``ros2 bag info``."""

import argparse
import sys

from vcs_ibvs.io.bag import info


def main(argv=None):
    """Print the summary; return 1 with a clear message when the bag cannot be read."""
    parser = argparse.ArgumentParser(prog='bag_info', description=__doc__.splitlines()[0])
    parser.add_argument('bag', help='bag folder (with metadata.yaml) or .mcap file')
    opts = parser.parse_args(argv)
    try:
        print(info(opts.bag))
    except (ValueError, FileNotFoundError) as exc:
        print(f'bag_info: {exc}', file=sys.stderr)
        return 1
    return 0


if __name__ == '__main__':
    sys.exit(main())
