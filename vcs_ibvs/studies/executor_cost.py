"""
CPU per message of rclpy's two executors, measured side by side.

Usage: ``python -m vcs_ibvs.studies.executor_cost [--rate HZ] [--seconds S] [--rounds N]``.
A publisher process sends JointState messages at ``--rate`` Hz (the UR driver's
/joint_states at an e-Series rate); a subscriber process spins one node with a 100 Hz timer
(as the nodes have) in the executor under test and measures its own CPU time per message
received over ``--seconds``. The executors alternate, ``--rounds`` times each, in the same
run. Prints median CPU per message and CPU share; this is why :func:`make_executor` defaults
to ``events``.
"""

import multiprocessing
import os
import sys
import time

from vcs_ibvs.cli import ArgumentParser, number

WARM_UP_S = 1.5


def _publish(rate, seconds, ready):
    import rclpy
    from sensor_msgs.msg import JointState
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node('executor_cost_publisher', context=context)
    pub = node.create_publisher(JointState, '/executor_cost/joint_states', 10)
    msg = JointState(name=[f'joint_{i}' for i in range(6)], position=[0.0] * 6,
                     velocity=[0.0] * 6, effort=[0.0] * 6)
    deadline = time.monotonic() + 30.0
    while not pub.get_subscription_count() and time.monotonic() < deadline:
        time.sleep(0.01)
    ready.set()
    end = time.monotonic() + seconds
    next_t = time.monotonic()
    while time.monotonic() < end:
        pub.publish(msg)
        next_t += 1.0 / rate
        time.sleep(max(0.0, next_t - time.monotonic()))
    node.destroy_node()
    rclpy.shutdown(context=context)


def _subscribe(kind, seconds, ready, out):
    import rclpy
    from sensor_msgs.msg import JointState
    from vcs_ibvs.nodes.executors import make_executor
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node('executor_cost_subscriber', context=context)
    count = [0]
    node.create_subscription(JointState, '/executor_cost/joint_states',
                             lambda _: count.__setitem__(0, count[0] + 1), 10)
    node.create_timer(0.01, lambda: None)
    executor = make_executor(kind, context=context)
    executor.add_node(node)
    ready.wait(30.0)
    end = time.monotonic() + WARM_UP_S
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=0.05)
    count[0] = 0
    cpu0, t0 = time.process_time(), time.monotonic()
    while time.monotonic() - t0 < seconds:
        executor.spin_once(timeout_sec=0.05)
    out.put((count[0], time.process_time() - cpu0, time.monotonic() - t0))
    executor.shutdown()
    node.destroy_node()
    rclpy.shutdown(context=context)


def measure(kind, rate, seconds):
    """Return (messages, CPU s, wall s) of the subscriber spinning executor ``kind``."""
    ctx = multiprocessing.get_context('spawn')  # rclpy must not be forked
    ready, out = ctx.Event(), ctx.Queue()
    sub = ctx.Process(target=_subscribe, args=(kind, seconds, ready, out))
    pub = ctx.Process(target=_publish, args=(rate, seconds + WARM_UP_S + 0.5, ready))
    sub.start()
    pub.start()
    try:
        result = out.get(timeout=seconds + 60.0)
    finally:
        for proc in (pub, sub):
            proc.join(10.0)
            if proc.is_alive():
                proc.kill()
    return result


def compare(rate=500.0, seconds=4.0, rounds=2):
    """
    Measure both executors alternately ``rounds`` times each; return their medians.

    {kind: {'messages_per_s', 'cpu_us_per_message', 'cpu_percent'}}, medians over the rounds.
    """
    runs = {'single': [], 'events': []}
    for _ in range(rounds):
        for kind in runs:
            runs[kind].append(measure(kind, rate, seconds))

    def median(values):
        return float(sorted(values)[len(values) // 2])
    return {kind: {'messages_per_s': median([n / wall for n, _, wall in r]),
                   'cpu_us_per_message': median([cpu / max(n, 1) * 1e6 for n, cpu, _ in r]),
                   'cpu_percent': median([cpu / wall * 100.0 for _, cpu, wall in r])}
            for kind, r in runs.items()}


def print_figures(figures):
    """Print the figures of :func:`compare` as a table."""
    print(f'{"executor":10s} {"messages/s":>11s} {"CPU per message (us)":>21s} {"CPU (%)":>8s}')
    for kind, f in figures.items():
        print(f'{kind:10s} {f["messages_per_s"]:11.0f} {f["cpu_us_per_message"]:21.0f} '
              f'{f["cpu_percent"]:8.1f}')


def main(argv=None):
    """Measure both executors alternately and print the table; return the figures."""
    parser = ArgumentParser(prog='executor_cost', description=__doc__.splitlines()[1])
    parser.add_argument('--rate', type=number(above=0.0), default=500.0,
                        help='messages per second')
    parser.add_argument('--seconds', type=number(above=0.0), default=4.0,
                        help='measured seconds per round')
    parser.add_argument('--rounds', type=number(low=1, integer=True), default=2,
                        help='rounds per executor, alternating')
    args = parser.parse_args(argv)
    os.environ.setdefault('AMENT_PREFIX_PATH', sys.prefix)
    figures = compare(args.rate, args.seconds, args.rounds)
    print_figures(figures)
    return figures


if __name__ == '__main__':
    main()
