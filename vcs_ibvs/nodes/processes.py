"""Node processes for the demos and studies: start one, wait on a condition, stop it."""

import os
import signal
import subprocess
import sys
import time


def node_process(name, params_file, executor, *overrides):
    """Start ``python -m vcs_ibvs.nodes.<name>`` with its executor, parameter file, overrides."""
    args = [sys.executable, '-m', f'vcs_ibvs.nodes.{name}', '--executor', executor,
            '--ros-args'] + (['--params-file', params_file] if params_file else [])
    for override in overrides:
        args += ['-p', override]
    return subprocess.Popen(args)


def viewer_process(port, *args):
    """Start ``vcs_ibvs_foxglove --port PORT ARGS`` (the live Foxglove view) as a process."""
    return subprocess.Popen([sys.executable, '-m', 'vcs_ibvs.nodes.foxglove_view', '--port',
                             str(port), *args])


def renice(pid, niceness):
    """
    Set the niceness of every thread of process ``pid`` (Linux: niceness is per thread).

    ``setpriority(PRIO_PROCESS, pid)`` alone sets only the main thread's; the threads started
    before it (DDS's, a render thread) would keep theirs. Threads started later inherit it
    from their creator. A thread that ended meanwhile is skipped.
    """
    try:
        tids = [int(t) for t in os.listdir(f'/proc/{pid}/task')]
    except OSError:
        tids = [pid]
    for tid in tids:
        try:
            os.setpriority(os.PRIO_PROCESS, tid, niceness)
        except ProcessLookupError:
            pass


def lower_priority(nice):
    """
    Give this process (and the threads it starts later) a low CPU priority: a viewer's.

    ``idle``: Linux's SCHED_IDLE, below every niceness: the viewer runs only on a core that
    nothing else wants (a lockstep ``vcs_ibvs_demo`` fills both cores here, and a viewer at
    idle then sends nothing); where the system has no SCHED_IDLE, niceness 19.
    """
    if nice == 'idle':
        try:
            os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
            return
        except (AttributeError, OSError):
            nice = 19
    os.nice(nice)


def stop(proc, timeout=5.0):
    """SIGINT a process, then SIGKILL it if it has not exited within ``timeout``."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout)
    return proc.returncode


def wait_for(executor, condition, seconds, what, procs):
    """Spin until ``condition()``; RuntimeError after ``seconds`` or if a node exited."""
    deadline = time.monotonic() + seconds
    while not condition():
        executor.spin_once(timeout_sec=0.02)
        dead = [n for n, p in procs.items() if p.poll() is not None]
        if dead:
            raise RuntimeError(f'{", ".join(dead)} exited early')
        if time.monotonic() > deadline:
            raise RuntimeError(f'{what} within {seconds:g} s')
