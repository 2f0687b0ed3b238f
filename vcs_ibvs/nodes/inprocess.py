"""
Run several nodes in one process on one executor, with a probe node to publish and listen.

Used by the tests, the bag-accuracy experiment and (later) the single-process bringup.
"""

import time

import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from vcs_ibvs.io import dds_profile


class Harness:
    """Own an rclpy context, an executor, the nodes under test and a probe node."""

    def __init__(self, *node_factories, parameters=None):
        dds_profile.use_shipped_profile()  # as the node processes (read at the first init)
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.nodes = []
        for factory in node_factories:
            node = factory(self.context, parameters or {})
            self.nodes.append(node)
            self.executor.add_node(node)
        self.probe = Node('probe', context=self.context)
        self.executor.add_node(self.probe)
        self.received = {}

    def listen(self, msg_type, topic, qos=10):
        self.received[topic] = []
        self.probe.create_subscription(msg_type, topic, self.received[topic].append, qos)

    def publisher(self, msg_type, topic, qos=10):
        return self.probe.create_publisher(msg_type, topic, qos)

    def spin_until(self, predicate, timeout=5.0):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.02)
            if predicate():
                return True
        return False

    def spin_for(self, seconds):
        self.spin_until(lambda: False, seconds)

    def wait_for_subscribers(self, publisher, count=1, timeout=5.0):
        return self.spin_until(lambda: publisher.get_subscription_count() >= count, timeout)

    def close(self):
        for node in self.nodes + [self.probe]:
            self.executor.remove_node(node)
            node.destroy_node()
        self.executor.shutdown()
        rclpy.shutdown(context=self.context)
