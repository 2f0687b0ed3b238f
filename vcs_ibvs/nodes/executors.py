"""The executor a node spins in: rclpy's EventsExecutor, or the SingleThreadedExecutor."""

from rclpy.executors import SingleThreadedExecutor
try:  # rclpy >= 7.1 (Jazzy's wheels have it)
    from rclpy.experimental import EventsExecutor
except ImportError:  # pragma: no cover - an older rclpy
    EventsExecutor = None

EXECUTORS = ('events', 'single')


def make_executor(kind='events', context=None, sim_time=False):
    """
    Return the executor a node spins in: ``events`` (rclpy's EventsExecutor) or ``single``.

    The EventsExecutor dispatches in C++: 160-210 us of CPU per JointState message against
    470-490 us for the SingleThreadedExecutor (``python -m vcs_ibvs.studies.executor_cost``),
    which in the UR demo's seven processes on two cores is the difference between a saturated and a
    loaded machine. ``single`` is used instead when the node runs on ``/clock``
    (``sim_time``): rclpy 7.1's EventsExecutor fired a 100 ms timer every 2 ms of simulated
    time there (test_executors), and when rclpy has no EventsExecutor (before 7.1).
    """
    if kind not in EXECUTORS:
        raise ValueError(f'executor must be one of {EXECUTORS}, not {kind!r}')
    if kind == 'events' and EventsExecutor is not None and not sim_time:
        return EventsExecutor(context=context)
    return SingleThreadedExecutor(context=context)
