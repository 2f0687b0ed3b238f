"""The executor a node spins in: rclpy's EventsExecutor, except on simulated time."""

import time

import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock
from vcs_ibvs import topics
from vcs_ibvs.nodes.executors import make_executor

pytestmark = pytest.mark.ros

STEP_NS = 1_000_000  # /clock advances 1 ms per spin


def sim_timer_periods(executor, context, seconds=1.0):
    """Return the periods (ms of /clock) of a 100 ms timer on simulated time."""
    node = rclpy.create_node('sim_timer', context=context,
                             parameter_overrides=[Parameter('use_sim_time', value=True)])
    clock_node = rclpy.create_node('sim_clock', context=context)
    pub = clock_node.create_publisher(Clock, topics.CLOCK, 10)
    fired = []
    node.create_timer(0.1, lambda: fired.append(node.get_clock().now().nanoseconds))
    executor.add_node(node)
    executor.add_node(clock_node)
    try:
        t_ns, end = 0, time.monotonic() + seconds
        while time.monotonic() < end:
            t_ns += STEP_NS
            msg = Clock()
            msg.clock.sec, msg.clock.nanosec = divmod(t_ns, 1_000_000_000)
            pub.publish(msg)
            executor.spin_once(timeout_sec=0.002)
    finally:
        executor.shutdown()
        node.destroy_node()
        clock_node.destroy_node()
    return [(b - a) * 1e-6 for a, b in zip(fired, fired[1:])]


@pytest.mark.slow
def test_a_node_on_sim_time_spins_an_executor_whose_timers_follow_the_clock(context):
    executor = make_executor('events', context=context, sim_time=True)
    assert isinstance(executor, SingleThreadedExecutor)
    periods = sim_timer_periods(executor, context)
    assert len(periods) >= 2 and all(abs(p - 100.0) < 1e-6 for p in periods), periods


def test_the_events_executor_is_the_default_on_wall_time_and_runs_timers(context):
    executor = make_executor(context=context)
    assert type(executor).__name__ == 'EventsExecutor'
    node = rclpy.create_node('wall_timer', context=context)
    fired = []
    node.create_timer(0.02, lambda: fired.append(time.monotonic()))
    executor.add_node(node)
    try:
        end = time.monotonic() + 10.0
        while len(fired) < 6 and time.monotonic() < end:
            executor.spin_once(timeout_sec=0.05)
    finally:
        executor.shutdown()
        node.destroy_node()
    assert len(fired) >= 6
    assert isinstance(make_executor('single', context=context), SingleThreadedExecutor)
    with pytest.raises(ValueError, match='executor must be one of'):
        make_executor('multi', context=context)


@pytest.mark.process
def test_executor_cost_measures_both_executors_on_the_messages_they_received():
    from vcs_ibvs.studies import executor_cost
    figures = executor_cost.compare(rate=200.0, seconds=1.0, rounds=1)
    assert set(figures) == {'single', 'events'}
    for kind, f in figures.items():
        assert 100.0 < f['messages_per_s'] < 250.0, (kind, f)  # the publisher's 200 Hz
        assert f['cpu_us_per_message'] > 0.0 and 0.0 < f['cpu_percent'] < 100.0, (kind, f)
