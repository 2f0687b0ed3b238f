"""The perception nodes replaying the shipped bags, against the bags' ground truth."""

import os

from conftest import rig_path
import numpy as np
import pytest
from vcs_ibvs.resources import SOURCE_ROOT
from vcs_ibvs.studies.bag_accuracy import evaluate

pytestmark = pytest.mark.ros

#: corner RMS limits (px) of the issue: clean bags and the noisy one
LIMITS = {'static': 0.3, 'moving_target': 0.3, 'blur_noise_occlusion': 0.8}


@pytest.mark.slow
@pytest.mark.parametrize('name', sorted(LIMITS))
def test_replayed_bag_matches_ground_truth(name):
    # at half speed: the assertions are about accuracy, and a loaded CI machine drops frames
    figures, stats = evaluate(os.path.join(SOURCE_ROOT, 'bags', name), rig_path('verged'),
                              rate=0.5)
    for role, f in figures.items():
        assert f['features'] >= 0.8 * f['frames_with_truth'], role
        assert f['features_without_truth'] == 0, 'a feature from a frame without both views'
        assert f['corner_rms_px'] < LIMITS[name], role
        # clean bags: every frame within 0.5 px and 0.3 deg of the model on the true pose;
        # the noisy bag: its typical frame (blurred, noisy frames stray further, see README)
        summary = np.max if LIMITS[name] < 0.5 else np.median
        assert summary(f['position_errors_px']) < 0.5, role
        assert summary(f['rotation_errors_deg']) < 0.3, role
    assert stats.pairs >= 25
    if name == 'blur_noise_occlusion':  # the target hidden in the right image for 0.3 s
        assert stats.one_camera.get('target', 0) >= 1


@pytest.mark.parametrize('name', sorted(LIMITS))
def test_shipped_bag_opens_with_independent_readers(name):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import get_typestore, Stores
    from vcs_ibvs.io.bag import BagReader
    bag = os.path.join(SOURCE_ROOT, 'bags', name)
    ours = BagReader(bag)
    typestore = get_typestore(Stores.ROS2_JAZZY)
    with Reader(bag) as reader:
        assert reader.message_count == ours.message_count
        decoded = [typestore.deserialize_cdr(raw, c.msgtype)
                   for c, _, raw in reader.messages()]
    assert len(decoded) == ours.message_count
    mcap_file = os.path.join(bag, f'{name}_0.mcap')
    with open(mcap_file, 'rb') as f:  # decoded with the bag's own ros2msg schemas
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        topics = [channel.topic for _, channel, _, _ in reader.iter_decoded_messages()]
    assert len(topics) == ours.message_count and set(topics) == set(ours.topics())
