"""The machine's speed beside a run's figures: a fixed work's CPU time and the host's steal."""

import math
import threading
import time

import cv2
import pytest
from vcs_ibvs.demos import machine_speed

pytestmark = pytest.mark.unit


def write_stat(path, user, nice, system, idle, iowait, irq, softirq, steal):
    """Write a /proc/stat whose first line has these ticks (and two cores' lines after)."""
    ticks = f'{user} {nice} {system} {idle} {iowait} {irq} {softirq} {steal} 0 0'
    path.write_text(f'cpu  {ticks}\ncpu0 {ticks}\ncpu1 {ticks}\n')
    return str(path)


def test_the_steal_share_is_the_hosts_share_of_the_cpu_time_between_two_readings(tmp_path):
    before = machine_speed.cpu_times(write_stat(tmp_path / 'a', 100, 5, 50, 800, 10, 1, 4, 30))
    after = machine_speed.cpu_times(write_stat(tmp_path / 'b', 160, 5, 70, 900, 10, 1, 4, 50))
    assert before == (1000, 30) and after == (1200, 50)
    assert machine_speed.steal_share(before, after) == pytest.approx(20 / 200)
    assert math.isnan(machine_speed.steal_share(after, before))  # no time between them
    assert math.isnan(machine_speed.steal_share(None, after))
    assert machine_speed.cpu_times(str(tmp_path / 'none')) is None  # not Linux


def test_the_fixed_work_counts_this_threads_cpu_not_the_wait_for_another_thread():
    stop = threading.Event()

    def spin():  # another thread holding the GIL in turns: the work waits for it
        while not stop.is_set():
            sum(range(1000))
    other = threading.Thread(target=spin)
    other.start()
    try:
        start = time.perf_counter()
        cpu = machine_speed.reference_cpu_ms(repeats=3)
        wall = (time.perf_counter() - start) * 1e3 / 3
    finally:
        stop.set()
        other.join()
    # each OpenCV call takes the GIL back after the other thread's switch interval (5 ms):
    # 3-13x the CPU time in wall time here; the CPU time does not count the wait
    assert 0 < cpu and 2 * cpu < wall


def test_the_fixed_work_leaves_opencvs_thread_count_as_it_was():
    before = cv2.getNumThreads()
    cv2.setNumThreads(2)
    try:
        machine_speed.reference_cpu_ms(repeats=1)
        assert cv2.getNumThreads() == 2
    finally:
        cv2.setNumThreads(before)
