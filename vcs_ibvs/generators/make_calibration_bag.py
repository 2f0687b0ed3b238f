"""
Write the shipped stereo calibration bag: rendered ChArUco board pairs for ``--bag``.

Usage: ``python -m vcs_ibvs.generators.make_calibration_bag [--out bags/calibration]
[--rig FILE] [--views 12]``.

The bag (``metadata.yaml`` and ``calibration_0.mcap``, zstd chunks) holds ``--views`` stereo
pairs, one per second, of the board of :mod:`vcs_ibvs.studies.calibration_accuracy`
(9x6 squares of 80 mm, markers 56 mm, DICT_5X5_100) at the first poses of its protocol
(seed 1) in front of the rig (default ``config/stereo_verged.yaml``), with its blur and noise,
on ``/stereo/{left,right}/image_raw/compressed`` (mono8 JPEG, quality 70)
and nothing else: ``vcs_ibvs_calibrate stereo --bag bags/calibration --board 9 6 0.08 0.056
--out rig.yaml`` calibrates from it. The renderer's background is smooth (no texture noise)
so that the bag stays under 1 MB. Everything is seeded: a rerun writes the same images.
"""

import argparse
import os

from vcs_ibvs import atomic
from vcs_ibvs.core.rig import StereoRig
from vcs_ibvs.generators.make_bags import default_rig, FRAME_IDS, image_topic, START_NS
from vcs_ibvs.io.bag import BagReader, BagWriter
from vcs_ibvs.io.ros import array_to_compressed
from vcs_ibvs.resources import SOURCE_ROOT
from vcs_ibvs.studies import calibration_accuracy as accuracy
from vcs_ibvs.vision.render import StereoRenderer

NAME = 'calibration'
VIEWS = 12
SEED = 1
PERIOD_NS = 1_000_000_000
JPEG_QUALITY = 70
RENDERER = {'supersample': 3, 'background_seed': 11, 'background_range': (70.0, 180.0),
            'background_cell': 48, 'background_noise': 0.0}
TOPICS = {image_topic(side): 'sensor_msgs/msg/CompressedImage' for side in ('left', 'right')}


def board_argument():
    """Return the ``--board`` arguments of the bag's board, e.g. ``9 6 0.08 0.056``."""
    b = accuracy.BOARD
    return f'{b.squares_x} {b.squares_y} {b.square:g} {b.marker:g}'


def write_calibration_bag(path, rig=None, views=VIEWS):
    """Write the bag into the folder ``path`` (which must not exist); return its summary."""
    rig_file = rig or default_rig()
    truth = StereoRig.from_yaml(rig_file)
    poses = accuracy.board_poses(truth, views, SEED)
    renderer = StereoRenderer(truth, **RENDERER)
    custom = {'vcs_ibvs.bag': NAME, 'vcs_ibvs.rig': os.path.basename(rig_file),
              'vcs_ibvs.board': f'{board_argument()} {accuracy.BOARD.dictionary}'}
    with BagWriter(path, compression='zstd', custom_data=custom) as writer:
        for topic, msg_type in TOPICS.items():
            writer.add_topic(topic, msg_type)
        for k, (_, left, right) in enumerate(accuracy.render_views(truth, poses, SEED,
                                                                   renderer=renderer)):
            stamp = START_NS + k * PERIOD_NS
            for side, image in (('left', left), ('right', right)):
                writer.write(image_topic(side),
                             array_to_compressed(image, stamp, FRAME_IDS[side], 'jpeg',
                                                 JPEG_QUALITY), stamp)
    reader = BagReader(path)
    return {'path': os.fspath(path), 'pairs': views, 'messages': reader.message_count,
            'bytes': reader.size}


def main(argv=None):
    """Regenerate the calibration bag (replacing an existing one) and print its size."""
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument('--out', default=os.path.join(SOURCE_ROOT, 'bags', NAME),
                        help='bag folder to write (default: the source tree bags/calibration)')
    parser.add_argument('--rig', help='rig YAML (default config/stereo_verged.yaml)')
    parser.add_argument('--views', type=int, default=VIEWS, help=f'board poses ({VIEWS})')
    args = parser.parse_args(argv)
    target = os.path.abspath(args.out)
    summary = atomic.replace_bag_folder(
        target, NAME, lambda path: write_calibration_bag(path, args.rig, args.views),
        '.make_calibration_bag-')
    print(f'{target}: {summary["pairs"]} stereo pairs, {summary["messages"]} messages, '
          f'{summary["bytes"] / 1024:.1f} KB')


if __name__ == '__main__':
    main()
