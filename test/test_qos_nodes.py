"""The nodes' QoS: subscriptions that adapt to their publishers, ROS 2's overrides, bag_play's."""

from geometry_msgs.msg import PolygonStamped
import pytest
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import CameraInfo, Image
from std_msgs.msg import String
from vcs_ibvs.core.composite import VirtualCompositeCamera
from vcs_ibvs.io import ros
from vcs_ibvs.io.bag import BagWriter
from vcs_ibvs.nodes.bag_play import BagPlayer
from vcs_ibvs.nodes.inprocess import Harness
from vcs_ibvs.nodes.stereo_tracker import StereoTrackerNode
from vcs_ibvs.nodes.virtual_composite import VirtualCompositeNode
from vcs_ibvs.resources import config_path

pytestmark = pytest.mark.ros

BEST_EFFORT = QoSProfile(depth=5, reliability=ReliabilityPolicy.BEST_EFFORT)
LATCHED = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
LEFT = '/stereo/left/image_raw'


def node(cls, **params):
    return lambda ctx, _: cls(context=ctx, parameter_overrides=[
        Parameter(k, value=v) for k, v in params.items()])


def subscribed(h, topic, name='stereo_tracker'):
    """Return (reliability, durability) names of ``name``'s subscription of ``topic``."""
    found = [i.qos_profile for i in h.probe.get_subscriptions_info_by_topic(topic)
             if i.node_name == name]
    return tuple(p.name.lower() for p in (found[0].reliability, found[0].durability)) \
        if len(found) == 1 else found


@pytest.fixture
def harness(request):
    made = []

    def make(*factories):
        made.append(Harness(*factories))
        return made[-1]
    yield make
    for h in made:
        h.close()


def test_the_tracker_subscribes_as_its_publishers_offer(harness):
    h = harness(node(StereoTrackerNode))
    assert subscribed(h, LEFT) == ('reliable', 'volatile')      # before any publisher
    pub = h.publisher(Image, LEFT, BEST_EFFORT)
    assert h.spin_until(lambda: subscribed(h, LEFT) == ('best_effort', 'volatile'))
    assert h.wait_for_subscribers(pub)                          # it now matches
    reliable = h.publisher(Image, LEFT, 10)
    h.spin_for(0.6)                                             # any best effort: best effort
    assert subscribed(h, LEFT) == ('best_effort', 'volatile')
    h.probe.destroy_publisher(pub)
    assert h.spin_until(lambda: subscribed(h, LEFT) == ('reliable', 'volatile'))
    assert h.wait_for_subscribers(reliable)


def test_a_latched_camera_info_is_heard(harness):
    h = harness(node(StereoTrackerNode))
    tracker = h.nodes[0]
    rig = VirtualCompositeCamera.from_yaml(config_path('stereo_verged.yaml')).rig
    for side, cam in (('left', rig.left), ('right', rig.right)):
        pub = h.publisher(CameraInfo, f'/stereo/{side}/camera_info', LATCHED)
        pub.publish(ros.camera_info_msg(cam, 1, f'{side}_optical'))     # once, as latched
    topic = '/stereo/right/camera_info'
    assert h.spin_until(lambda: subscribed(h, topic) == ('reliable', 'transient_local'))
    assert h.spin_until(tracker.infos.ready)


def test_the_composite_features_subscription_adapts(harness):
    h = harness(node(VirtualCompositeNode))
    topic = '/vcs/features/target'
    assert subscribed(h, topic, 'virtual_composite') == ('reliable', 'volatile')
    h.publisher(PolygonStamped, topic, BEST_EFFORT)
    assert h.spin_until(lambda: subscribed(h, topic, 'virtual_composite') ==
                        ('best_effort', 'volatile'))


def test_an_override_beats_the_adaptation_and_outlives_a_resubscription(harness):
    name = f'qos_overrides.{LEFT}.subscription.reliability'
    h = harness(node(StereoTrackerNode, **{name: 'best_effort'}))
    tracker = h.nodes[0]
    assert subscribed(h, LEFT) == ('best_effort', 'volatile')
    h.publisher(Image, LEFT, LATCHED)             # reliable and latched: durability follows
    assert h.spin_until(lambda: subscribed(h, LEFT) == ('best_effort', 'transient_local'))
    assert tracker.describe_parameter(name).read_only
    assert not tracker.set_parameters([Parameter(name, value='reliable')])[0].successful
    assert tracker.get_parameter(name).value == 'best_effort'


def test_publisher_overrides_and_only_given_ones_are_declared(harness):
    prefix = 'qos_overrides./vcs/features/target.publisher.'
    h = harness(node(StereoTrackerNode, **{prefix + 'reliability': 'best_effort',
                                           prefix + 'depth': 3,
                                           prefix + 'history': 'keep_last'}))
    tracker = h.nodes[0]
    qos = tracker.pubs['target'].qos_profile
    assert (qos.reliability, qos.depth, qos.history) == \
        (ReliabilityPolicy.BEST_EFFORT, 3, HistoryPolicy.KEEP_LAST)
    assert tracker.pubs['end_effector'].qos_profile.reliability == ReliabilityPolicy.RELIABLE
    assert sorted(p for p in tracker._parameters if p.startswith('qos_overrides.')) == \
        sorted(prefix + p for p in ('reliability', 'depth', 'history'))


@pytest.mark.parametrize('policy, value', [('reliability', 'sometimes'), ('depth', -1),
                                           ('durability', 3)])
def test_a_bad_override_is_refused_naming_it(context, policy, value):
    name = f'qos_overrides.{LEFT}.subscription.{policy}'
    with pytest.raises(ValueError, match=name.replace('.', r'\.')):
        StereoTrackerNode(context=context, parameter_overrides=[Parameter(name, value=value)])


def test_bag_play_publishes_with_the_recorded_qos(tmp_path, context):
    path = tmp_path / 'bag'
    with BagWriter(path) as writer:
        writer.add_topic('/sensor', 'std_msgs/msg/String',
                         {'reliability': 'best_effort', 'depth': 3})
        writer.add_topic('/latched', 'std_msgs/msg/String', {'durability': 'transient_local'})
        writer.add_topic('/none', 'std_msgs/msg/String', [])     # no offer recorded
        for topic in ('/sensor', '/latched', '/none'):
            writer.write(topic, String(data='x'), 1)
    player = BagPlayer(path, wait_for=[], context=context, parameter_overrides=[
        Parameter('qos_overrides./none.publisher.durability', value='transient_local')])
    try:
        got = {t: (p.qos_profile.reliability, p.qos_profile.durability, p.qos_profile.depth)
               for t, p in player.pubs.items()}
    finally:
        player.destroy_node()
    assert got == {
        '/sensor': (ReliabilityPolicy.BEST_EFFORT, DurabilityPolicy.VOLATILE, 3),
        '/latched': (ReliabilityPolicy.RELIABLE, DurabilityPolicy.TRANSIENT_LOCAL, 10),
        '/none': (ReliabilityPolicy.RELIABLE, DurabilityPolicy.TRANSIENT_LOCAL, 10)}
