"""
A Foxglove viewer in a process of its own, as Foxglove's app is: ``viewer_cost``'s client.

``python -m vcs_ibvs.demos.viewer_client ws://HOST:PORT [--nice N|idle] [--counts FILE]``:
connects with :class:`vcs_ibvs.viz.foxglove_client.FoxgloveClient`, subscribes to every
channel until SIGINT or SIGTERM, then writes {topic: messages received} to FILE as JSON.
"""

import json
import signal
import subprocess
import sys
import threading

from vcs_ibvs.cli import ArgumentParser, niceness
from vcs_ibvs.nodes.processes import lower_priority
from vcs_ibvs.viz.foxglove_client import FoxgloveClient


def start(url, counts, nice='idle'):
    """Start this module as a process: a client of ``url`` writing its counts to ``counts``."""
    return subprocess.Popen([sys.executable, '-m', 'vcs_ibvs.demos.viewer_client', url,
                             '--nice', str(nice), '--counts', counts])


def main(argv=None):
    """Connect, subscribe to every channel until SIGINT or SIGTERM; then write the counts."""
    parser = ArgumentParser(prog='python -m vcs_ibvs.demos.viewer_client',
                            description=main.__doc__.strip().splitlines()[0])
    parser.add_argument('url', help='the server, ws://HOST:PORT')
    parser.add_argument('--nice', type=niceness, metavar='N|idle',
                        help='CPU priority: idle (SCHED_IDLE) or a niceness 0-19')
    parser.add_argument('--counts', metavar='FILE', help='write the counts here (JSON)')
    args = parser.parse_args(argv)
    if args.nice is not None:
        lower_priority(args.nice)  # before the client's thread: it inherits it
    done = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: done.set())
    client = FoxgloveClient(args.url).start()
    while not done.wait(0.2):
        pass
    client.close()
    if args.counts:
        with open(args.counts, 'w', encoding='utf-8') as f:
            json.dump(client.counts(), f)


if __name__ == '__main__':
    main()
