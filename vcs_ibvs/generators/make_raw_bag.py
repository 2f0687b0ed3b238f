"""
A raw stereo bag as camera drivers record them: uncompressed mono8 images at camera rate.

Usage: ``python -m vcs_ibvs.generators.make_raw_bag OUT [--pairs 90] [--fps 30] [--rig FILE]``.
Not shipped (55 MB for 90 pairs): the raw-image tests and ``vcs_ibvs.studies.raw_replay``
write it where they need it. The scene is the shipped ``moving_target`` bag's (its markers
and the target's loop, one loop in 3 s), rendered on the renderer's textured background
(per-pixel texture noise, as a real scene has) at ``--fps``; per pair
``/stereo/{left,right}/camera_info`` then ``/stereo/{left,right}/image_raw``
(sensor_msgs/Image, mono8), all stamped and logged at the pair's time, with rosbag2's default
offered QoS recorded (reliable, volatile, keep_last 10).
"""

import argparse
import os

import numpy as np
from vcs_ibvs.core.composite import VirtualCompositeCamera
from vcs_ibvs.generators.make_bags import base_markers, default_rig, FRAME_IDS, info_topic, \
    START_NS, target_motion
from vcs_ibvs.io.bag import BagWriter
from vcs_ibvs.io.ros import array_to_image, camera_info_msg
from vcs_ibvs.vision.render import Effects, StereoRenderer

SIDES = ('left', 'right')
#: the renderer's textured background (its default texture noise), seeded
RENDERER = {'supersample': 2, 'background_seed': 5}


def raw_topic(side):
    """Return the raw image topic of one camera."""
    return f'/stereo/{side}/image_raw'


def write_raw_bag(path, pairs=90, fps=30.0, rig=None):
    """Write the raw bag into the folder ``path`` (which must not exist); return its stamps."""
    camera = VirtualCompositeCamera.from_yaml(rig or default_rig())
    renderer = StereoRenderer(camera.rig, **RENDERER)
    base = base_markers(camera)
    rng = np.random.default_rng(2014)
    period_ns = round(1e9 / fps)
    stamps = []
    custom = {'vcs_ibvs.bag': 'raw', 'vcs_ibvs.rig': os.path.basename(rig or default_rig())}
    with BagWriter(path, compression='none', custom_data=custom) as writer:
        for side in SIDES:
            writer.add_topic(info_topic(side), 'sensor_msgs/msg/CameraInfo')
            writer.add_topic(raw_topic(side), 'sensor_msgs/msg/Image')
        for k in range(pairs):
            stamp = START_NS + k * period_ns
            markers = dict(base, target=target_motion(base['target'], k / fps))
            images = renderer.render(list(markers.values()), Effects(), rng)[:2]
            for side, image, cam in zip(SIDES, images, (camera.rig.left, camera.rig.right)):
                writer.write(info_topic(side), camera_info_msg(cam, stamp, FRAME_IDS[side]),
                             stamp)
                writer.write(raw_topic(side), array_to_image(image, stamp, FRAME_IDS[side]),
                             stamp)
            stamps.append(stamp)
    return stamps


def main(argv=None):
    """Write the bag; print its folder and pair count."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('out', help='bag folder to create (must not exist)')
    parser.add_argument('--pairs', type=int, default=90)
    parser.add_argument('--fps', type=float, default=30.0)
    parser.add_argument('--rig', default=None, help='rig file (default: the verged rig)')
    args = parser.parse_args(argv)
    stamps = write_raw_bag(args.out, args.pairs, args.fps, args.rig)
    print(f'{args.out}: {len(stamps)} raw stereo pairs at {args.fps:g} fps')


if __name__ == '__main__':
    main()
