"""
Write the shipped bag of a camera as cameras deliver their images: ``bags/camera_effects``.

Usage: ``python -m vcs_ibvs.generators.make_effects_bag [--out bags/camera_effects]
[--rig FILE] [--frames 12]``.

The first 12 frames (1.2 s at 10 Hz) of ``make_bags``' ``moving_target`` scene (the same
markers, motion, stamps, topics and ground truth, :mod:`vcs_ibvs.generators.make_bags`),
rendered by :class:`StereoRenderer`
with the effects of :data:`EFFECTS`: a display gamma of 2.2 applied after the sensor noise
(``code = 255 (light / 255) ** (1 / 2.2)``), a defocus disk of radius 1.1 px on top of a
0.6 px Gaussian blur, 35 % vignetting, a lighting gradient of +-15 % across the image, an
exposure at 0.85 of full scale and noise sigma 1; the images are JPEG (quality 90, the bag's
compression), zstd chunks. Its metadata's ``custom_data`` names the effects
(``vcs_ibvs.camera_effects``) and the true response (``vcs_ibvs.camera_response``,
``gamma:2.2``). The tracker needs the response to keep its corners sub-pixel here
(docs/perception.md, "Camera response"):

    bag_process bags/camera_effects runs/effects --camera-response gamma:2.2

Everything is seeded: a rerun writes the same images.
"""

import argparse
from dataclasses import replace
import os

from vcs_ibvs import atomic
from vcs_ibvs.core.composite import VirtualCompositeCamera
from vcs_ibvs.generators import make_bags as mb
from vcs_ibvs.io.bag import BagReader, BagWriter
from vcs_ibvs.resources import SOURCE_ROOT
from vcs_ibvs.vision.render import Effects

NAME = 'camera_effects'
FRAMES = 12
JPEG_QUALITY = 90
RESPONSE = 'gamma:2.2'
EFFECTS = Effects(blur_sigma=0.6, noise_sigma=1.0, gain=0.85, response=RESPONSE, defocus=1.1,
                  vignetting=0.35, lighting=(0.15, 30.0))
SCENE = 'moving_target'  # make_bags' scene whose markers and motion this bag has


def frames(camera, count=FRAMES):
    """Return the bag's :class:`make_bags.Frame` list: moving_target's, with :data:`EFFECTS`."""
    base = mb.base_markers(camera)
    return [replace(mb.scene_frame(SCENE, k, camera, base),
                    effects={side: EFFECTS for side in ('left', 'right')})
            for k in range(count)]


def write_effects_bag(path, rig=None, count=FRAMES):
    """Write the bag into the folder ``path`` (which must not exist); return its summary."""
    rig_file = rig or mb.default_rig()
    camera = VirtualCompositeCamera.from_yaml(rig_file)
    renderer = mb.renderer_for(camera)
    custom = {'vcs_ibvs.bag': NAME, 'vcs_ibvs.rig': os.path.basename(rig_file),
              'vcs_ibvs.camera_effects': f'{EFFECTS.describe()}, JPEG {JPEG_QUALITY}',
              'vcs_ibvs.camera_response': RESPONSE}
    with BagWriter(path, compression='zstd', custom_data=custom) as writer:
        for topic, msg_type in mb.TOPICS.items():
            writer.add_topic(topic, msg_type)
        for frame in frames(camera, count):
            left, right, truth = mb.render_frame(renderer, frame, NAME)
            for topic, msg in mb.frame_messages(camera, frame, left, right, truth,
                                                JPEG_QUALITY):
                writer.write(topic, msg, frame.stamp_ns)
    reader = BagReader(path)
    return {'path': os.fspath(path), 'frames': count, 'messages': reader.message_count,
            'bytes': reader.size}


def main(argv=None):
    """Regenerate the bag (replacing an existing one) and print its size."""
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument('--out', default=os.path.join(SOURCE_ROOT, 'bags', NAME),
                        help=f'bag folder to write (default: the source tree bags/{NAME})')
    parser.add_argument('--rig', help='rig YAML (default config/stereo_verged.yaml)')
    parser.add_argument('--frames', type=int, default=FRAMES, help=f'frames ({FRAMES})')
    args = parser.parse_args(argv)
    target = os.path.abspath(args.out)
    summary = atomic.replace_bag_folder(
        target, NAME, lambda path: write_effects_bag(path, args.rig, args.frames),
        '.make_effects_bag-')
    print(f'{target}: {summary["frames"]} stereo pairs, {summary["messages"]} messages, '
          f'{summary["bytes"] / 1024:.1f} KB')


if __name__ == '__main__':
    main()
