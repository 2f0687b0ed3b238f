"""
The QoS of the nodes' endpoints: ROS 2's standard overrides, and subscriptions that adapt.

``publisher`` and ``subscription`` make an endpoint with the overrides given to the node,
``qos_overrides.<topic>.<publisher|subscription>.<policy>`` for ``history``, ``depth``,
``reliability`` and ``durability`` (the parameters of rclpy's QoSOverridingOptions).
``adaptive`` makes a subscription whose reliability and durability follow the publishers
found (:func:`vcs_ibvs.io.qos_match.requested`, as rosbag2 records), checked every CHECK_S;
an override given beats the adaptation. Only the override parameters given are declared
(read only), once per endpoint: rclpy's QoSOverridingOptions declares them each time an
endpoint is made, which a re-made subscription would repeat.
"""

from rcl_interfaces.msg import ParameterDescriptor
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from vcs_ibvs.io.qos_match import requested

POLICIES = ('history', 'depth', 'reliability', 'durability')
_ENUMS = {'history': HistoryPolicy, 'reliability': ReliabilityPolicy,
          'durability': DurabilityPolicy}
_SLOTS = ('history', 'depth', 'reliability', 'durability', 'deadline', 'lifespan', 'liveliness',
          'liveliness_lease_duration', 'avoid_ros_namespace_conventions')
#: seconds between two looks at the publishers of the adaptive subscriptions
CHECK_S = 0.25


def _policy(name, policy, value):
    """Return an override's value as a QoSProfile takes it; ValueError naming the parameter."""
    if policy == 'depth':
        if isinstance(value, bool) or not isinstance(value, int) or value < 0:
            raise ValueError(f'{name} must be a non-negative integer, got {value!r}')
        return value
    enum = _ENUMS[policy]
    names = [m.name.lower() for m in enum if m.name not in ('UNKNOWN',)]
    if not isinstance(value, str) or value.lower() not in names:
        raise ValueError(f'{name} must be one of {", ".join(names)}, got {value!r}')
    return enum[value.upper()]


def overrides(node, topic, entity):
    """Return {policy: value} given to ``node`` for one endpoint (declared once, read only)."""
    name = node.resolve_topic_name(topic)
    cache = node.__dict__.setdefault('_qos_given', {})
    if (name, entity) not in cache:
        given = getattr(node, '_parameter_overrides', {})
        found = {}
        for policy in POLICIES:
            param = f'qos_overrides.{name}.{entity}.{policy}'
            if param in given:
                value = node.declare_parameter(param, given[param].value, ParameterDescriptor(
                    description=f'{policy} of the {entity} of {name}', read_only=True)).value
                found[policy] = _policy(param, policy, value)
        cache[(name, entity)] = found
    return cache[(name, entity)]


def from_names(policies, qos=10):
    """Return ``qos`` (a QoSProfile or a depth) with policies given by name (qos_match's)."""
    return profile(qos, **{k: v if k == 'depth' else _ENUMS[k][v.upper()]
                           for k, v in policies.items()})


def profile(qos, **policies):
    """Return a copy of ``qos`` (a QoSProfile or a depth) with some policies replaced."""
    base = QoSProfile(depth=qos) if isinstance(qos, int) else qos
    values = {slot: getattr(base, slot) for slot in _SLOTS}
    values.update(policies)
    return QoSProfile(**values)


def publisher(node, msg_type, topic, qos, **kwargs):
    """Return ``node.create_publisher`` with the QoS overrides given applied."""
    return node.create_publisher(msg_type, topic,
                                 profile(qos, **overrides(node, topic, 'publisher')), **kwargs)


def subscription(node, msg_type, topic, callback, qos, **kwargs):
    """Return ``node.create_subscription`` with the QoS overrides given applied."""
    return node.create_subscription(msg_type, topic, callback,
                                    profile(qos, **overrides(node, topic, 'subscription')),
                                    **kwargs)


def offers(node, topic):
    """Return the QoS offers of the publishers of ``topic`` as qos_match and bags take them."""
    return [{'reliability': i.qos_profile.reliability.name.lower(),
             'durability': i.qos_profile.durability.name.lower(),
             'history': i.qos_profile.history.name.lower(), 'depth': i.qos_profile.depth}
            for i in node.get_publishers_info_by_topic(node.resolve_topic_name(topic))]


class AdaptiveSubscription:
    """A subscription re-made when its publishers' QoS asks for another one (see module)."""

    def __init__(self, node, msg_type, topic, callback, depth, **kwargs):
        self.node, self.topic = node, topic
        self._make = lambda qos: node.create_subscription(msg_type, topic, callback, qos,
                                                          **kwargs)
        self.given = overrides(node, topic, 'subscription')
        self.base = profile(depth, history=HistoryPolicy.KEEP_LAST)
        self.qos = self._wanted()
        self.subscription = self._make(self.qos)

    def _wanted(self):
        return profile(from_names(requested(offers(self.node, self.topic)), self.base),
                       **self.given)

    def check(self):
        """Re-make the subscription if the publishers now ask for another QoS; return whether."""
        wanted = self._wanted()
        if (wanted.reliability, wanted.durability) == (self.qos.reliability, self.qos.durability):
            return False
        self.node.destroy_subscription(self.subscription)
        self.qos, self.subscription = wanted, self._make(wanted)
        self.node.get_logger().info(
            f'{self.subscription.topic_name}: subscribing {wanted.reliability.name.lower()} '
            f'{wanted.durability.name.lower()}, as its publishers offer')
        return True


def adaptive(node, msg_type, topic, callback, depth, **kwargs):
    """Return an :class:`AdaptiveSubscription`, checked with the node's others every CHECK_S."""
    sub = AdaptiveSubscription(node, msg_type, topic, callback, depth, **kwargs)
    subs = node.__dict__.setdefault('_qos_adaptive', [])
    if not subs:
        node.create_timer(CHECK_S, lambda: [s.check() for s in subs])
    subs.append(sub)
    return sub
