"""
The demo of ``make demo``: the simulated UR5 servoed to the target through the real nodes.

Runs ``vcs_ibvs_sim`` (sim_arm, stereo_camera_sim, stereo_tracker, virtual_composite and
visual_servo_controller over their topics, on simulated time) for ``--seconds``, printing
progress, records the run into ``<out>/bag`` (MCAP) and then prints the summary table and
writes ``summary.json`` and the PNG plots (visual errors, commands, Cartesian errors) to
``<out>`` (default ``runs/demo``, replaced). The paper's simulation has its own target:
``make paper``.
"""

import argparse
import os

from vcs_ibvs.experiments import run_report
from vcs_ibvs.nodes import sim_bringup


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--out', default=os.path.join('runs', 'demo'), help='output folder')
    parser.add_argument('--mode', choices=('velocity', 'torque'), default='velocity')
    parser.add_argument('--seconds', type=float, default=10.0, help='simulated seconds')
    parser.add_argument('--target-motion', default='scene', help='stereo_camera_sim '
                        "target_motion: 'scene', 'static', 'lissajous' or 'bag:<path>'")
    args = parser.parse_args(argv)
    bag = run_report.prepare(args.out)
    sim_bringup.main(['--mode', args.mode, '--seconds', str(args.seconds), '--record', bag,
                      '--target-motion', args.target_motion])
    run_report.finish(bag, args.out)


if __name__ == '__main__':
    main()
