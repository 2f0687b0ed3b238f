"""
The demo of ``make demo``: the simulated UR5 servoed to the target through the real nodes.

Runs ``vcs_ibvs_sim`` (sim_arm, stereo_camera_sim, stereo_tracker, virtual_composite and
visual_servo_controller over their topics, on simulated time) for ``--seconds``, printing
a progress line a second (the controller's measured errors beside the true ones), records
the run into ``<out>/bag`` (MCAP) and then prints the summary table and writes
``summary.json`` (figures with units, the arguments, versions) and the PNG plots (linear and
log-scale errors, commands, Cartesian errors) to ``<out>``: by default a new
``runs/demo/<YYYYmmdd-HHMMSS>``, linked as ``runs/demo/latest``; an existing non-empty
``--out`` is refused unless ``--force``. See docs/demo.md. The paper's simulation has its
own target: ``make paper``.
"""

import os
import sys

from vcs_ibvs.cli import ArgumentParser, checked, number
from vcs_ibvs.core.visual_laws import LAWS
from vcs_ibvs.demos import run_report
from vcs_ibvs.nodes import processes, sim_bringup
from vcs_ibvs.nodes.stereo_camera_sim import target_motion

RUNS = os.path.join('runs', 'demo')


def main(argv=None):
    """Run the demo; return the exit code (2: an argument refused, before anything ran)."""
    parser = ArgumentParser(prog='vcs_ibvs_demo', description=__doc__.splitlines()[1])
    run_report.add_output_arguments(parser, RUNS)
    parser.add_argument('--mode', choices=('velocity', 'torque'), default='velocity',
                        help="how the arm's joint loop tracks the visual loop's joint "
                        'reference: velocity (its joint velocities) or torque (eq. 17, the '
                        'computed torque beside the arm; sim_arm joint_loop_mode)')
    parser.add_argument('--law', choices=tuple(LAWS), default='composite_sosm',
                        help="the visual loop's law (visual_servo_controller law)")
    parser.add_argument('--seconds', type=number(above=0.0), default=10.0,
                        help='simulated seconds to run')
    parser.add_argument('--target-motion', type=checked(target_motion), default='scene',
                        help='stereo_camera_sim '
                        "target_motion: 'scene', 'static', 'lissajous' or 'bag:<path>'")
    parser.add_argument('--ur-ros2-driver', action='store_true', help='command sim_arm through '
                        "the official UR ROS 2 driver's interface (short trajectories to "
                        '/scaled_joint_trajectory_controller/joint_trajectory) instead of '
                        '/vcs/joint_reference')
    parser.add_argument('--foxglove', nargs='?', const=8765, metavar='PORT',
                        type=number(low=0, high=65535, integer=True),
                        help='serve the run live to Foxglove (vcs_ibvs_foxglove) on PORT, '
                        '8765 if none is given')
    parser.add_argument('--record-images', action='store_true', help='also record the '
                        'stereo images and camera_info in the bag (large: ~1 MB a pair)')
    args = parser.parse_args(argv)
    try:
        out = run_report.output_folder(args.out, args.force, RUNS)
    except ValueError as exc:
        parser.error(str(exc))
    run_report.announce(out)
    bag = run_report.prepare(out)
    viewer = None if args.foxglove is None else processes.viewer_process(
        args.foxglove, '--nice', '10')  # the lockstep fills both cores: idle would show nothing
    try:
        code = sim_bringup.main(['--mode', args.mode, '--law', args.law, '--seconds',
                                 str(args.seconds), '--record', bag, '--target-motion',
                                 args.target_motion] + ['--record-images'] * args.record_images
                                + ['--ur-ros2-driver'] * args.ur_ros2_driver)
    finally:
        if viewer is not None:
            processes.stop(viewer)
    if code:
        return code
    run_report.finish(bag, out, run_report.run_arguments(parser.prog, argv, args, out=out))
    return 0


if __name__ == '__main__':
    sys.exit(main())
