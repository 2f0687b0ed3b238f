"""
What a connected Foxglove viewer costs the loop: the demos' figures with and without one.

Usage: ``python -m vcs_ibvs.demos.viewer_cost [--demo ur|sim] [--runs 3] [--seconds 15]
[--out DIR] [--port 8765] [--host 127.0.0.124]``. Runs the UR demo (``demos/ur_demo.py``:
seven processes in real time, the stand-in, ur_driver, camera, tracker, composite,
controller, and this recorder) ``2 x runs`` times, alternating: without a viewer, then with
``vcs_ibvs_foxglove`` serving and a client of Foxglove's WebSocket protocol
(``viz/foxglove_client.py``) connected and subscribed to every channel for the whole run: a
process of its own at idle priority (``--client-nice``), as Foxglove's app is a process of
its own (on a robot's two-core PC, best on another machine).
Prints, per run and as the median of each condition, the latency figures of the run report
(image stamp to features, to the visual pose, to the first joint reference; the age of the
image each reference acts on), the cell's CPU, the machine's load before the run and the
messages the client received; writes ``viewer_cost.json``. With ``--demo sim`` the same for
``vcs_ibvs_demo`` (``make demo``), which runs on simulated time in lockstep: a viewer can
change its wall time (``wall (s)``), not its figures.
"""

import argparse
import json
import os
import sys
import time

import numpy as np
from vcs_ibvs.cli import niceness
from vcs_ibvs.demos import demo, run_report, ur_demo, viewer_client
from vcs_ibvs.nodes.processes import stop
from vcs_ibvs.viz.foxglove_client import FoxgloveClient

FIGURES = (('latency_features_published_ms_median', 'features median (ms)'),
           ('latency_pose_published_ms_median', 'pose median (ms)'),
           ('visual_latency_ms_median', 'reference median (ms)'),
           ('visual_latency_ms_p99', 'reference p99 (ms)'),
           ('visual_age_ms_median', 'image age median (ms)'),
           ('visual_age_ms_p99', 'image age p99 (ms)'),
           ('cpu_percent', 'CPU (% of a core)'),
           ('load_average', 'load before'),
           ('wall_s', 'wall (s)'),
           ('viewer_messages', 'viewer messages'))


def run_once(seconds, out, port=None, host='127.0.0.124', nice=None, client_nice='idle'):
    """
    Run the UR demo once into ``out``, with a viewer connected if ``port``; return figures.

    The client stands for Foxglove's app: a process of its own at ``client_nice``, or, with
    ``client_nice`` None, a thread of this one (the recorder's process).
    """
    args = ur_demo.build_parser().parse_args(['--seconds', str(seconds), '--out', out,
                                              '--host', host] +
                                             ([] if nice is None else ['--foxglove-nice',
                                                                       str(nice)]))
    args.law = args.law[0]
    args.foxglove = port
    url, counts = f'ws://127.0.0.1:{port}', os.path.join(out, 'viewer_counts.json')
    client = proc = None
    if port is not None and client_nice is None:
        client = FoxgloveClient(url).start()
    elif port is not None:
        os.makedirs(out, exist_ok=True)
        proc = viewer_client.start(url, counts, client_nice)
    try:
        measured = ur_demo.run(args, out)
    finally:
        if client is not None:
            client.close()
        if proc is not None:
            stop(proc, timeout=15.0)
    figures, _ = run_report.report(os.path.join(out, 'bag'), out, run_figures=measured)
    received = client.counts() if client else _read_counts(counts) if proc else {}
    figures['viewer_messages'] = sum(received.values())
    return figures


def _read_counts(path):
    try:
        with open(path, encoding='utf-8') as f:
            return json.load(f)
    except (OSError, ValueError):  # the client was killed before it wrote them
        return {}


def run_sim_once(seconds, out, port=None):
    """Run ``vcs_ibvs_demo`` (lockstep, simulated time) once, a viewer connected if ``port``."""
    client = None if port is None else FoxgloveClient(f'ws://127.0.0.1:{port}').start()
    start = time.monotonic()
    try:
        code = demo.main(['--seconds', str(seconds), '--out', out] +
                         ([] if port is None else ['--foxglove', str(port)]))
    finally:
        if client is not None:
            client.close()
    if code:
        raise RuntimeError(f'vcs_ibvs_demo exited {code}')
    with open(os.path.join(out, 'summary.json'), encoding='utf-8') as f:
        figures = json.load(f)
    figures['wall_s'] = time.monotonic() - start
    figures['viewer_messages'] = sum(client.counts().values()) if client else 0
    return figures


def _median(values):
    values = [v for v in values if isinstance(v, (int, float)) and np.isfinite(v)]
    return float(np.median(values)) if values else float('nan')


def table(results):
    """Return the Markdown table of the runs and of each condition's median."""
    head = '| run | viewer | ' + ' | '.join(h for _, h in FIGURES) + ' |'
    lines = [head, '|---' * (len(FIGURES) + 2) + '|']
    for i, (viewer, r) in enumerate(results):
        lines.append(f"| {i + 1} | {'yes' if viewer else 'no'} | " + ' | '.join(
            f'{r.get(k, float("nan")):.1f}' for k, _ in FIGURES) + ' |')
    for viewer in (False, True):
        rows = [r for v, r in results if v == viewer]
        lines.append(f"| median | {'yes' if viewer else 'no'} | " + ' | '.join(
            f'{_median([r.get(k, np.nan) for r in rows]):.1f}' for k, _ in FIGURES)
            + ' |')
    return '\n'.join(lines)


def main(argv=None):
    """Run the comparison; print the table; return the results."""
    parser = argparse.ArgumentParser(prog='python -m vcs_ibvs.demos.viewer_cost',
                                     description=__doc__.strip().splitlines()[0])
    parser.add_argument('--demo', choices=('ur', 'sim'), default='ur', help='ur: the UR demo '
                        '(real time); sim: vcs_ibvs_demo (lockstep on simulated time)')
    parser.add_argument('--runs', type=int, default=3, help='runs of each condition')
    parser.add_argument('--seconds', type=float, default=15.0, help='servoing seconds a run')
    parser.add_argument('--port', type=int, default=8765, help="the viewer's port")
    parser.add_argument('--host', default='127.0.0.124', help="the stand-in's loopback address "
                        "(not the UR demo's 127.0.0.2: another run may use it)")
    parser.add_argument('--viewer-nice', type=niceness, metavar='N|idle',
                        help="the viewer's --nice in the UR demo (default: its own)")
    parser.add_argument('--client-nice', default='idle', metavar='N|idle|here',
                        type=lambda text: None if text == 'here' else niceness(text),
                        help="the client's priority, in a process of its own as Foxglove's "
                        "app is (idle: SCHED_IDLE); here: a thread of the recorder's process")
    parser.add_argument('--out', default=os.path.join(
        'runs', 'viewer_cost', time.strftime('%Y%m%d-%H%M%S')), help='output folder')
    args = parser.parse_args(argv)
    os.environ.setdefault('AMENT_PREFIX_PATH', sys.prefix)
    results = []
    for i in range(2 * args.runs):
        viewer = i % 2 == 1
        out = os.path.join(args.out, f"run_{i + 1}_{'viewer' if viewer else 'alone'}")
        port = args.port if viewer else None
        load = os.getloadavg()[0]
        figures = run_once(args.seconds, out, port, args.host, args.viewer_nice,
                           args.client_nice) \
            if args.demo == 'ur' else \
            run_sim_once(args.seconds, out, port)
        figures.setdefault('load_average', load)
        results.append((viewer, figures))
        print(f'run {i + 1} done (viewer: {viewer})', flush=True)
    text = table(results)
    nice = 'its default' if args.viewer_nice is None else args.viewer_nice
    client = 'a thread here' if args.client_nice is None else \
        f'a process at --nice {args.client_nice}'
    print(f'\n{args.demo} demo, {args.runs} runs each, {args.seconds:g} s of servoing, '
          f'alternating, viewer --nice {nice}, client {client}\n{text}')
    with open(os.path.join(args.out, 'viewer_cost.json'), 'w', encoding='utf-8') as f:
        json.dump([{'viewer': v, **r} for v, r in results], f, indent=2,
                  default=lambda v: None)
    return results


if __name__ == '__main__':
    main()
