"""A bag records the rig of its images; a replay through another rig is refused, loudly."""

import os

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
import pytest
from rclpy.parameter import Parameter
from vcs_ibvs import topics
from vcs_ibvs.core.rig import StereoRig
from vcs_ibvs.io import recorded_rig
from vcs_ibvs.io.bag import BagReader, BagWriter
from vcs_ibvs.nodes import bag_info
from vcs_ibvs.nodes.bag_play import BagPlayer
from vcs_ibvs.nodes.inprocess import Harness
from vcs_ibvs.nodes.stereo_tracker import StereoTrackerNode
from vcs_ibvs.nodes.virtual_composite import VirtualCompositeNode
from vcs_ibvs.resources import config_path

pytestmark = pytest.mark.ros

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
BAG = os.path.join(ROOT, 'bags', 'moving_target')  # recorded on the verged rig


def test_the_recorded_rig_text_is_complete_and_compared_by_what_the_images_depend_on(tmp_path):
    text = recorded_rig.rig_text(config_path('stereo_verged.yaml'))
    rig = recorded_rig.rig_of_text(text)
    assert rig.name == 'verged'
    verged = StereoRig.from_yaml(config_path('stereo_verged.yaml'))
    paper = StereoRig.from_yaml(config_path('stereo_paper.yaml'))
    assert recorded_rig.differences(rig, verged) == []
    differ = recorded_rig.differences(paper, rig)  # same intrinsics: only the extrinsics
    assert [d.split(' by ')[0] for d in differ] == ['R_lr', 't_lr']
    # a bag written with the rig's custom data gives it back, with or without its text
    with BagWriter(str(tmp_path / 'b'), custom_data=recorded_rig.custom_data(
            config_path('stereo_verged.yaml'))):
        pass
    custom = BagReader(str(tmp_path / 'b')).metadata['custom_data']
    assert recorded_rig.from_custom_data(custom) == ('stereo_verged.yaml', text)
    assert recorded_rig.from_custom_data({'vcs_ibvs.rig': 'stereo_verged.yaml'})[1] == text
    assert recorded_rig.from_custom_data({}) is None


def test_bag_info_names_the_rig(capsys):
    assert bag_info.main([BAG]) == 0
    assert 'Rig:               stereo_verged.yaml' in capsys.readouterr().out


def replay(rig_file, **params):
    h = Harness(
        lambda ctx, _: BagPlayer(BAG, 1.0, context=ctx),
        lambda ctx, _: StereoTrackerNode(context=ctx, parameter_overrides=[
            Parameter('image_transport', value='compressed')]),
        lambda ctx, _: VirtualCompositeNode(context=ctx, parameter_overrides=[
            Parameter('rig_config', value=rig_file), Parameter('diagnostics_period', value=0.2),
            *[Parameter(k, value=v) for k, v in params.items()]]))
    h.listen(PoseStamped, topics.visual_pose('target'))
    h.listen(DiagnosticArray, topics.COMPOSITE_STATUS)
    try:
        assert h.spin_until(lambda: h.nodes[0].done, 60.0)
        h.spin_for(0.5)
        return h.received, h.nodes[2]
    finally:
        h.close()


@pytest.mark.slow
@pytest.mark.parametrize('policy', ['refuse', 'warn'])
def test_a_replay_through_another_rig_is_refused_naming_both(policy):
    received, composite = replay(config_path('stereo_paper.yaml'), rig_mismatch=policy)
    status = received[topics.COMPOSITE_STATUS][-1].status[0]
    assert "recorded with rig 'verged'" in status.message
    assert "this node uses rig 'paper'" in status.message and 'R_lr by' in status.message
    assert status.level == status.ERROR
    poses = received[topics.visual_pose('target')]
    assert (poses == []) if policy == 'refuse' else len(poses) >= 25


@pytest.mark.slow
def test_a_replay_through_the_recorded_rig_is_quiet():
    received, composite = replay(config_path('stereo_verged.yaml'))
    assert composite.rig_mismatch == ''
    assert len(received[topics.visual_pose('target')]) >= 25
    status = received[topics.COMPOSITE_STATUS][-1].status[0]
    assert status.level == status.OK and status.message == 'ok'
