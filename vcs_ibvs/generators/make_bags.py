"""
Regenerate the shipped rosbag2 MCAP bags of rendered stereo scenes with ground truth.

Usage: ``python -m vcs_ibvs.generators.make_bags [--out bags] [--rig FILE] [--only NAME]``.

Each bag ``<out>/<name>/`` (``metadata.yaml`` and ``<name>_0.mcap``, zstd chunks) holds 30
stereo pairs at 10 Hz (3 s) rendered by :class:`StereoRenderer` from the rig file (default
``config/stereo_verged.yaml``), the end effector (ArUco id 1) and the target (id 2), 0.1 m
markers about the rig's ``workspace_center``, 0.2 m apart vertically, facing the midpoint
between the cameras with small random tilts:

- ``static``: both markers still; no image effects.
- ``moving_target``: the target moved by hand along a slow smooth loop (+-0.15 m in x,
  0.1 m in depth, +-0.03 m in y, one loop in 3 s) while its orientation swings by about
  +-20 deg (sinusoids); the end effector still.
- ``blur_noise_occlusion``: the same motion with motion blur along the target's image
  motion in each camera (25 ms exposure, 1-4.5 px), Gaussian blur sigma 0.7, sensor noise
  sigma 4, a lighting gain from 0.8 to 1.1 and back, and the target hidden in the right image
  in frames 17-19 (t = 1.7-1.9 s, 0.3 s) by a grey box.

Stamps are ``START_NS + k * 100 ms``; every message of frame k carries that stamp, and its
log (and publish) time equals it. Topics per frame:

- ``/stereo/{left,right}/image_raw/compressed`` (sensor_msgs/CompressedImage, mono8 JPEG,
  format ``mono8; jpeg compressed mono8`` as compressed_image_transport writes it) and
  ``/stereo/{left,right}/camera_info`` (sensor_msgs/CameraInfo);
- ``/vcs/ground_truth/<role>`` (geometry_msgs/PoseStamped, frame ``vcs_0w``): the marker
  center minus the model's ``origin_in_left`` (m) and the marker rotation (0_w has the left
  camera's axes), for both roles in every frame;
- ``/vcs/ground_truth/<role>/corners`` (geometry_msgs/PolygonStamped, the left image's
  frame): 4 left then 4 right corners in ArUco order, the renderer's exact corners
  undistorted (the layout of ``/vcs/features/<role>``), only in frames where the marker is
  fully inside both images and not occluded. So during the occlusion the target's pose is
  published but its corners are not; the occluded frames are also listed in the bag's
  metadata ``custom_data`` (``vcs_ibvs.occluded``, ``role:side:first_ns-last_ns``).

Everything is seeded, so a rerun writes the same images. JPEG quality is 90, 80 for the
noisy bag, and the renderer's background is smooth (no per-pixel texture noise) so that the
three bags stay near 3 MB in all.
"""

import argparse
from dataclasses import dataclass
import os
import shutil
import tempfile

import numpy as np
from vcs_ibvs import topics
from vcs_ibvs.core.composite import VirtualCompositeCamera
from vcs_ibvs.core.marker import Marker
from vcs_ibvs.core.rotations import exp_so3, rot_y
from vcs_ibvs.io.bag import BagReader, BagWriter
from vcs_ibvs.io.ros import array_to_compressed, camera_info_msg, features_msg, pose_msg
from vcs_ibvs.resources import config_path, SOURCE_ROOT
from vcs_ibvs.vision.render import Effects, StereoRenderer

BAGS = ('static', 'moving_target', 'blur_noise_occlusion')
ROLES = {'end_effector': 1, 'target': 2}
SIDE = 0.1
FRAMES = 30
RATE_HZ = 10
START_NS = 1_700_000_000 * 1_000_000_000
PERIOD_NS = 1_000_000_000 // RATE_HZ
FRAME_IDS = {'left': 'left_camera_optical_frame', 'right': 'right_camera_optical_frame'}
POSE_FRAME = 'vcs_0w'
JPEG_QUALITY = {'static': 90, 'moving_target': 90, 'blur_noise_occlusion': 80}
RENDERER = {'supersample': 3, 'background_seed': 11, 'background_range': (70.0, 180.0),
            'background_cell': 48, 'background_noise': 0.0}
SCENE_SEED = 7
NOISE_SEED = 2014
LOOP_S = 3.0          # one loop of the target per bag
EXPOSURE_S = 0.025    # motion blur length = image speed x exposure
OCCLUDED_FRAMES = range(17, 20)
OCCLUDER_MARGIN = 10  # px around the target's right-image corners


def image_topic(side):
    """Return the compressed image topic of a camera side."""
    return f'/stereo/{side}/image_raw/compressed'


def info_topic(side):
    """Return the camera_info topic of a camera side."""
    return f'/stereo/{side}/camera_info'


def pose_topic(role):
    """Return the ground-truth pose topic of a role."""
    return topics.ground_truth(role)


def corners_topic(role):
    """Return the ground-truth corners topic of a role."""
    return topics.ground_truth_corners(role)


TOPICS = {**{image_topic(s): 'sensor_msgs/msg/CompressedImage' for s in ('left', 'right')},
          **{info_topic(s): 'sensor_msgs/msg/CameraInfo' for s in ('left', 'right')},
          **{pose_topic(r): 'geometry_msgs/msg/PoseStamped' for r in ROLES},
          **{corners_topic(r): 'geometry_msgs/msg/PolygonStamped' for r in ROLES}}


@dataclass(frozen=True)
class Frame:
    """One stereo frame of a bag: its markers, per-camera image effects and occlusions."""

    index: int
    stamp_ns: int
    markers: dict      # role -> Marker (left camera frame)
    effects: dict      # side -> Effects
    occluded: dict     # role -> sides where it is hidden


def default_rig():
    """Return the path of the shipped verged rig file."""
    return config_path('stereo_verged.yaml')


def stamp_of(index):
    """Return the stamp (ns) of frame ``index``."""
    return START_NS + int(index) * PERIOD_NS


def renderer_for(camera):
    """Return the seeded renderer used for every bag."""
    return StereoRenderer(camera.rig, **RENDERER)


def base_markers(camera):
    """Return {role: Marker} of the still scene (seeded tilts about the workspace center)."""
    rng = np.random.default_rng(SCENE_SEED)
    facing = rot_y(np.radians(-22.5)) @ np.diag([1.0, -1.0, -1.0])  # between the cameras
    center = np.asarray(camera.rig.workspace_center, float)
    offsets = {'end_effector': [0.02, 0.1, 0.0], 'target': [-0.02, -0.1, 0.02]}
    return {role: Marker(marker_id, SIDE, exp_so3(rng.normal(size=3) * 0.05) @ facing,
                         center + offsets[role])
            for role, marker_id in ROLES.items()}


def target_motion(marker, t):
    """Return the target moved by hand at time ``t`` (s): a smooth loop with tilts."""
    a = 2 * np.pi * t / LOOP_S
    offset = np.array([0.15 * np.sin(a), 0.03 * np.sin(2 * a), -0.05 * (1 - np.cos(a))])
    tilt = np.radians(20.0) * np.array([np.sin(a), 0.7 * np.sin(2 * a), 0.3 * np.sin(a)])
    return Marker(marker.marker_id, marker.side, exp_so3(tilt) @ marker.R, marker.t + offset)


def _image_speed(camera, before, after, side, dt):
    """Return the image velocity (px/s) of a marker center in one camera."""
    cam = camera.rig.left if side == 'left' else camera.rig.right
    centers = []
    for marker in (before, after):
        p = marker.t if side == 'left' else camera.rig.to_right(marker.t)
        centers.append(cam.project(p, distort=True))
    return (centers[1] - centers[0]) / dt


def scene_frame(name, index, camera, base=None):
    """Return the :class:`Frame` ``index`` of bag ``name``."""
    if name not in BAGS:
        raise ValueError(f'unknown bag {name!r} (known: {", ".join(BAGS)})')
    base = base or base_markers(camera)
    t = index / RATE_HZ
    markers = dict(base)
    if name != 'static':
        markers['target'] = target_motion(base['target'], t)
    effects = {side: Effects() for side in ('left', 'right')}
    occluded = {}
    if name == 'blur_noise_occlusion':
        dt = 1e-3
        before = target_motion(base['target'], t - dt)
        after = target_motion(base['target'], t + dt)
        gain = 0.95 - 0.15 * np.cos(2 * np.pi * t / LOOP_S)
        boxes = ()
        if index in OCCLUDED_FRAMES:
            occluded['target'] = ('right',)
            cam = camera.rig.right
            uv = cam.project(camera.rig.to_right(markers['target'].corners()), distort=True)
            x0, y0 = np.maximum(np.floor(uv.min(axis=0)) - OCCLUDER_MARGIN, 0)
            x1, y1 = np.minimum(np.ceil(uv.max(axis=0)) + OCCLUDER_MARGIN + 1,
                                [cam.width, cam.height])
            boxes = (('right', x0, y0, x1, y1),)
        for side in ('left', 'right'):
            velocity = _image_speed(camera, before, after, side, 2 * dt)
            length = float(np.linalg.norm(velocity) * EXPOSURE_S)
            angle = float(np.degrees(np.arctan2(velocity[1], velocity[0])))
            effects[side] = Effects(blur_sigma=0.7, motion_blur=(length, angle),
                                    noise_sigma=4.0, gain=float(gain), occlusion=boxes)
    return Frame(int(index), stamp_of(index), markers, effects, occluded)


def render_frame(renderer, frame, name=''):
    """Return (left, right, {marker_id: (corners_left, corners_right)}) of a frame."""
    markers = list(frame.markers.values())
    seed = [NOISE_SEED, BAGS.index(name) if name in BAGS else len(BAGS), frame.index]
    if frame.effects['left'] == frame.effects['right']:
        return renderer.render(markers, frame.effects['left'], np.random.default_rng(seed))
    images, truth = {}, {}
    for i, side in enumerate(('left', 'right')):  # different effects: one pass per camera
        left, right, corners = renderer.render(markers, frame.effects[side],
                                               np.random.default_rng(seed + [i]))
        images[side] = left if side == 'left' else right
        truth[side] = corners
    corners = {k: (truth['left'][k][0], truth['right'][k][1])
               for k in truth['left'] if k in truth['right']}
    return images['left'], images['right'], corners


def ground_truth_corners(camera, frame, truth):
    """Return {role: (corners_left, corners_right)} undistorted, for roles seen by both."""
    out = {}
    for role, marker in frame.markers.items():
        if marker.marker_id not in truth or frame.occluded.get(role):
            continue
        left, right = truth[marker.marker_id]
        if camera.rig.left.in_image(left).all() and camera.rig.right.in_image(right).all():
            out[role] = (camera.rig.left.undistort_pixels(left),
                         camera.rig.right.undistort_pixels(right))
    return out


def frame_messages(camera, frame, left, right, truth, quality=90):
    """Return the [(topic, message)] of one frame, all stamped with the frame's stamp."""
    stamp = frame.stamp_ns
    msgs = []
    for side, image, cam in (('left', left, camera.rig.left), ('right', right, camera.rig.right)):
        msgs.append((info_topic(side), camera_info_msg(cam, stamp, FRAME_IDS[side])))
        msgs.append((image_topic(side), array_to_compressed(image, stamp, FRAME_IDS[side],
                                                            'jpeg', quality)))
    for role, marker in frame.markers.items():
        msgs.append((pose_topic(role), pose_msg(stamp, POSE_FRAME,
                                                marker.t - camera.origin_in_left, marker.R)))
    for role, (cl, cr) in ground_truth_corners(camera, frame, truth).items():
        msgs.append((corners_topic(role), features_msg(stamp, FRAME_IDS['left'], cl, cr)))
    return msgs


def _occlusion_note(frames):
    spans = {}
    for frame in frames:
        for role, sides in frame.occluded.items():
            for side in sides:
                first, last = spans.get((role, side), (frame.stamp_ns, frame.stamp_ns))
                spans[(role, side)] = (min(first, frame.stamp_ns), max(last, frame.stamp_ns))
    return ', '.join(f'{role}:{side}:{a}-{b}' for (role, side), (a, b) in sorted(spans.items()))


def write_bag(name, path, rig=None, frames=FRAMES, renderer=None):
    """
    Write bag ``name`` into the folder ``path`` (which must not exist) and return a summary.

    ``frames`` is a frame count (frames 0..n-1) or a sequence of frame indices; ``rig`` a
    rig file (default the verged rig). The summary dict has ``name``, ``path``, ``frames``,
    ``messages``, ``bytes`` and ``counts`` (per topic).
    """
    camera = VirtualCompositeCamera.from_yaml(rig or default_rig())
    renderer = renderer or renderer_for(camera)
    indices = list(range(frames)) if isinstance(frames, (int, np.integer)) else list(frames)
    base = base_markers(camera)
    scenes = [scene_frame(name, k, camera, base) for k in indices]
    note = _occlusion_note(scenes)
    custom = {'vcs_ibvs.bag': name, 'vcs_ibvs.rig': os.path.basename(rig or default_rig())}
    if note:
        custom['vcs_ibvs.occluded'] = note
    with BagWriter(path, compression='zstd', custom_data=custom) as writer:
        for topic, msg_type in TOPICS.items():
            writer.add_topic(topic, msg_type)
        for frame in scenes:
            left, right, truth = render_frame(renderer, frame, name)
            for topic, msg in frame_messages(camera, frame, left, right, truth,
                                             JPEG_QUALITY[name]):
                writer.write(topic, msg, frame.stamp_ns)
    reader = BagReader(path)
    return {'name': name, 'path': os.fspath(path), 'frames': len(scenes),
            'messages': reader.message_count, 'bytes': reader.size,
            'counts': reader.topic_counts()}


def make_bags(out=None, rig=None, only=None):
    """Regenerate the bags (all, or ``only`` one) under ``out``; return their summaries."""
    out = os.path.abspath(out or os.path.join(SOURCE_ROOT, 'bags'))
    names = BAGS if only is None else (only,)
    for name in names:
        if name not in BAGS:
            raise ValueError(f'unknown bag {name!r} (known: {", ".join(BAGS)})')
    os.makedirs(out, exist_ok=True)
    camera = VirtualCompositeCamera.from_yaml(rig or default_rig())
    renderer = renderer_for(camera)
    summaries = []
    for name in names:
        target = os.path.join(out, name)
        if os.path.exists(target) and not os.path.isfile(os.path.join(target, 'metadata.yaml')) \
                and os.listdir(target):
            raise FileExistsError(f'{target} exists and is not a bag folder; not replacing it')
        with tempfile.TemporaryDirectory(dir=out, prefix='.make_bags-') as tmp:
            summary = write_bag(name, os.path.join(tmp, name), rig, FRAMES, renderer)
            if os.path.exists(target):
                shutil.rmtree(target)
            os.replace(os.path.join(tmp, name), target)
        summary['path'] = target
        summaries.append(summary)
    return summaries


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--out', help='output folder (default: the source tree bags/)')
    parser.add_argument('--rig', help='rig YAML (default config/stereo_verged.yaml)')
    parser.add_argument('--only', choices=BAGS, help='regenerate only this bag')
    args = parser.parse_args(argv)
    summaries = make_bags(args.out, args.rig, args.only)
    for s in summaries:
        print(f'{s["name"]:22s} {s["frames"]:3d} frames {s["messages"]:5d} messages '
              f'{s["bytes"] / 1024:8.1f} KB  {s["path"]}')
    print(f'{"total":22s} {sum(s["messages"] for s in summaries):16d} messages '
          f'{sum(s["bytes"] for s in summaries) / 1024:8.1f} KB')


if __name__ == '__main__':
    main()
