"""
Run the closed loop in lockstep without ROS (:mod:`vcs_ibvs.sim.closed_loop`), print its summary.

Usage: ``python -m vcs_ibvs.studies.closed_loop [--mode torque] [--seconds 10]``
``[--no-render] [--moving] [--payload 1.5] [--theta-scale 0.8] [--gamma 2]``
``[--command-delay 0.004] [--settle-from S]``.
"""

import argparse

from vcs_ibvs.arm.scene import load_scene
from vcs_ibvs.core.joint_loop import JointLoopSettings
from vcs_ibvs.sim.closed_loop import ClosedLoop, LoopConfig, moving_path, summary


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--mode', choices=('velocity', 'torque'), default='velocity')
    parser.add_argument('--seconds', type=float, default=10.0)
    parser.add_argument('--no-render', action='store_true')
    parser.add_argument('--moving', action='store_true', help='target on its scene path')
    parser.add_argument('--payload', type=float, default=0.0, help='unknown payload (kg)')
    parser.add_argument('--theta-scale', type=float, default=1.0)
    parser.add_argument('--gamma', type=float, default=0.0, help='adaptation gain')
    parser.add_argument('--command-delay', type=float, default=0.004, help='s')
    parser.add_argument('--settle-from', type=float, help='start of the RMS windows (s)')
    args = parser.parse_args(argv)
    scene = load_scene()
    if args.moving:
        scene = moving_path(scene)
    config = LoopConfig(mode=args.mode, seconds=args.seconds, render=not args.no_render,
                        payload=(args.payload, [0.0, 0.0, 0.05]) if args.payload else None,
                        theta_scale=args.theta_scale, joint=JointLoopSettings(gamma=args.gamma),
                        command_delay_s=args.command_delay)
    log = ClosedLoop(config, scene).run()
    for key, value in summary(log, args.settle_from).items():
        print(f'{key:24s} {value:.4g}' if isinstance(value, float) else f'{key:24s} {value}')


if __name__ == '__main__':
    main()
