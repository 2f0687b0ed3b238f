"""
The ur_rtde client in a supervised child process: a crash in ur_rtde cannot end ur_driver.

The child's side: ``python -m vcs_ibvs.ur_driver.client --fd N``, started by ``BridgeProcess``
(supervisor.py, which says why), runs one ``URBridge`` and serves the parent over the
inherited socket (pickled tuples) until the parent says close or goes away.
"""

import argparse
import ctypes
from multiprocessing.connection import Connection
import os
import signal
import sys
import threading

from vcs_ibvs.ur_driver.bridge import URBridge
from vcs_ibvs.ur_driver.commands import CommandRefused, Limits
from vcs_ibvs.ur_driver.config import BridgeConfig


MCL_CURRENT, MCL_FUTURE = 1, 2


def real_time(config):
    """
    Give this process what ``config`` asks where the host permits it; return the warnings.

    ``rt_priority``: SCHED_FIFO at that priority (the threads started later, the RTDE loop
    and ur_rtde's, inherit it); ``lock_memory``: mlockall (no page fault in the loop);
    ``cpu_core`` >= 0: run on that core only.
    """
    warnings = []
    if config.cpu_core >= 0:
        try:
            os.sched_setaffinity(0, {config.cpu_core})
        except (OSError, ValueError) as error:
            warnings.append(f'cpu_core {config.cpu_core} not applied ({error})')
    if config.lock_memory:
        libc = ctypes.CDLL('libc.so.6', use_errno=True)
        if libc.mlockall(MCL_CURRENT | MCL_FUTURE) != 0:
            warnings.append(f'lock_memory not applied ({os.strerror(ctypes.get_errno())}): '
                            'the RTDE loop may page-fault')
    if config.rt_priority:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(config.rt_priority))
        except OSError as error:
            warnings.append(f'rt_priority {config.rt_priority} not applied ({error}): the '
                            'RTDE loop runs at normal priority')
    return warnings


def serve(conn):
    """Run one URBridge for the parent on ``conn`` until it says close or goes away."""
    send_lock, stop = threading.Lock(), threading.Event()

    def send(message):
        with send_lock:
            try:
                conn.send(message)
            except (OSError, ValueError):
                stop.set()

    _, config, limits, reconnected = conn.recv()
    config = BridgeConfig(**config)
    for warning in real_time(config):
        send(('log', 'warn', warning))
    bridge = URBridge(config, Limits(**limits),
                      on_state=lambda sample: send(('state', sample)),
                      on_event=lambda status: send(('event', status)),
                      log=lambda level, message: send(('log', level, message)),
                      reconnected=reconnected)

    def answer(kind, key):
        call = {'recover': bridge.recover, 'reconnect': bridge.reconnect_now,
                'status': bridge.status}[kind]
        send(('reply', key, call()))

    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    bridge.start()
    while not stop.is_set():
        try:
            if not conn.poll(0.1):
                continue
            message = conn.recv()
        except (EOFError, OSError):
            break
        if message[0] in ('submit', 'reference'):
            try:
                if message[0] == 'submit':
                    bridge.submit(message[1], message[2])
                else:
                    bridge.submit_reference(*message[1:])
            except CommandRefused as refusal:
                send(('refused', refusal.reason, str(refusal)))
        elif message[0] == 'halt':
            bridge.halt(message[1])
        elif message[0] == 'status':
            answer('status', message[1])
        elif message[0] in ('recover', 'reconnect'):  # may block for seconds: not here
            threading.Thread(target=answer, args=message, daemon=True).start()
        elif message[0] == 'close':
            break
    bridge.close()
    send(('closed', bridge.status()))


def main(argv=None):
    """Serve the parent on the inherited socket ``--fd``."""
    parser = argparse.ArgumentParser(prog='ur_client', description=__doc__.splitlines()[1])
    parser.add_argument('--fd', type=int, required=True, help='inherited socket (from '
                        'BridgeProcess)')
    args = parser.parse_args(argv)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C reaches the parent, which says close
    serve(Connection(args.fd))
    return 0


if __name__ == '__main__':
    sys.exit(main())
