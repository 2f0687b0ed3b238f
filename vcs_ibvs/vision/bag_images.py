"""A recorded bag's stereo pairs, decoded, with the cameras they were taken with."""

from typing import NamedTuple

import numpy as np
from vcs_ibvs import topics
from vcs_ibvs.core.camera import PinholeCamera
from vcs_ibvs.io import ros
from vcs_ibvs.io.bag import BagReader
from vcs_ibvs.vision.sync import stamp_of, StereoSynchronizer

SUFFIXES = {'image_raw': ros.image_to_array, 'image_raw/compressed': ros.compressed_to_array}


class BagPair(NamedTuple):
    """One stereo pair of a bag: the left stamp (ns), both images and both cameras."""

    stamp: int
    left: np.ndarray
    right: np.ndarray
    camera_left: PinholeCamera
    camera_right: PinholeCamera


def stereo_pairs(bag, namespace=topics.STEREO_NAMESPACE, transport=None):
    """
    Return the bag's stereo pairs [BagPair] in recorded order, paired by exact stamp.

    ``transport`` 'image_raw' or 'image_raw/compressed'; by default the one the bag has.
    A pair gets the latest camera_info of each camera recorded before it was complete; a
    pair complete before both infos waits for them (as the tracker node keeps it).
    """
    reader = BagReader(bag)
    topics = reader.topics()
    if transport is None:
        transport = next((s for s in SUFFIXES if f'{namespace}/left/{s}' in topics), None)
    if transport not in SUFFIXES:
        raise ValueError(f'{bag}: no {namespace}/left/image_raw[/compressed] topic '
                         f'(topics: {", ".join(sorted(topics))})')
    decode = SUFFIXES[transport]
    sync = StereoSynchronizer(0, 100)
    cameras, waiting, out = {}, [], []
    for topic, msg_type, _, data in reader.messages():
        for side in ('left', 'right'):
            if topic == f'{namespace}/{side}/camera_info':
                cameras[side] = PinholeCamera.from_camera_info(reader.deserialize(msg_type, data))
            elif topic == f'{namespace}/{side}/{transport}':
                msg = reader.deserialize(msg_type, data)
                waiting += sync.add(side, stamp_of(msg), msg)
        while waiting and 'left' in cameras and 'right' in cameras:
            pair = waiting.pop(0)
            out.append(BagPair(pair.stamp_left, decode(pair.left), decode(pair.right),
                               cameras['left'], cameras['right']))
    return out
