"""
One commander: a robot driver takes its command topics from one publisher, the configured one.

DDS lets any participant of the domain publish on any topic, and rclpy tells a subscriber
nothing of a message's sender (its MessageInfo holds no publisher GID, and taking it breaks
the EventsExecutor). So the guard watches the ROS graph instead: the publishers of the
driver's command topics (the joint reference and the forward-controller topics), on every
publisher match of their subscriptions and on a timer. More than one publisher of a topic,
more than one node across them, or a node that is not ``commander`` is a violation: the
driver stops the arm, latches a fault that names every publisher (node and GID), and refuses
until ``~/recover``, which itself refuses while the violation lasts. With a single publisher
every message that arrives is that publisher's. A publisher's endpoint may be discovered
before its node's name (the graph then says ``_NODE_NAME_UNKNOWN_``): a count is acted on at
once, and the fault's text is refined when the names arrive; a single publisher with no
name is given ``NAME_GRACE_S`` to be named (a DDS participant that is no ROS node never is).
SROS2 (docs/running_on_your_cell.md) keeps
other hosts from publishing at all; this guard works without it.
"""

import time

from rclpy.event_handler import SubscriptionEventCallbacks

UNKNOWN = '_NODE_NAME_UNKNOWN_'  # rmw's name of a node not (yet) known to the graph
NAME_GRACE_S = 1.0


def full_name(namespace, name):
    """Return a node's fully qualified name, ``/ns/name``."""
    return f"{namespace.rstrip('/')}/{name}"


def publishers(node, topics):
    """Return (topic, namespace, name, GID as hex) of every publisher of ``topics``."""
    return [(topic, info.node_namespace, info.node_name, bytes(info.endpoint_gid).hex())
            for topic in topics for info in node.get_publishers_info_by_topic(topic)]


def is_commander(commander, namespace, name):
    """Return True if ``commander`` (a node name, or a fully qualified one) names this node."""
    return commander in (name, full_name(namespace, name), '/' + name)


def violation(endpoints, commander):
    """
    Return why the publishers ``endpoints`` break the one-commander rule, or ''.

    ``endpoints``: (topic, node namespace, node name, GID as hex) of every publisher of the
    command topics; ``commander``: the node allowed to command ('' accepts any one node).
    """
    def named(rows):
        return ', '.join(f'{full_name(ns, name)} (gid {gid})' for _, ns, name, gid in rows)

    topics = {}
    for row in endpoints:
        topics.setdefault(row[0], []).append(row)
    for topic, rows in sorted(topics.items()):
        if len(rows) > 1:
            return f'{len(rows)} publishers on {topic}: {named(rows)}'
    nodes = {full_name(ns, name) for _, ns, name, _ in endpoints}
    if len(nodes) > 1:
        return f'{len(nodes)} nodes command the arm: {named(endpoints)}'
    if endpoints and commander:
        _, ns, name, _ = endpoints[0]
        if name != UNKNOWN and not is_commander(commander, ns, name):
            return (f'{named(endpoints)} publishes {endpoints[0][0]}, but the commander is '
                    f'{commander!r} (parameter commander)')
    return ''


class CommanderGuard:
    """
    Watch the publishers of ``topics`` on ``node``'s graph; call ``on_violation(text)`` once.

    Pass :meth:`events` as the ``event_callbacks`` of the command subscriptions. ``text``
    is 'commander: ' and what :func:`violation` found; it stays in :attr:`fault` until
    :meth:`recover` finds the graph clean again.
    """

    def __init__(self, node, topics, commander, on_violation, period=0.05):
        self.node, self.topics, self.commander = node, tuple(topics), commander
        self.on_violation = on_violation
        self.fault = ''
        self._unnamed_since = None  # monotonic time a lone unnamed publisher was first seen
        node.create_timer(period, self.check)

    def events(self):
        """Return the subscription event callbacks that check the graph on every match."""
        return SubscriptionEventCallbacks(matched=lambda _info: self.check())

    def check(self):
        """Check the graph now; latch and report a violation, or refine its names."""
        endpoints = publishers(self.node, self.topics)
        found = violation(endpoints, self.commander) or self._unnamed(endpoints)
        if self.fault:
            # names that were unknown when it latched: say it again with them
            if found and UNKNOWN in self.fault and UNKNOWN not in found:
                self.fault = f'commander: {found}'
                self.on_violation(self.fault)
        elif found:
            self.fault = f'commander: {found}'
            self.on_violation(self.fault)

    def _unnamed(self, endpoints):
        """Return a violation for a lone publisher still unnamed after NAME_GRACE_S, or ''."""
        if not (endpoints and self.commander and endpoints[0][2] == UNKNOWN):
            self._unnamed_since = None
            return ''
        now = time.monotonic()
        self._unnamed_since = self._unnamed_since or now
        if now - self._unnamed_since < NAME_GRACE_S:
            return ''
        return (f'a publisher of {endpoints[0][0]} (gid {endpoints[0][3]}) names no ROS node '
                f'after {NAME_GRACE_S:g} s (a DDS participant that is not a ROS node?), but the '
                f'commander is {self.commander!r}')

    def recover(self):
        """Clear the latch if the graph is clean; return ('' , or why it stays)."""
        endpoints = publishers(self.node, self.topics)
        found = violation(endpoints, self.commander) or self._unnamed(endpoints)
        if found:
            return f'commander: {found}'
        self.fault = ''
        return ''
