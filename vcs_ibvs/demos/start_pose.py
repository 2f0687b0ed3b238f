"""
Print the visual pose and 6x6 visual Jacobian of the Sec. IV-A start pose (``make demo``).

Usage: ``python -m vcs_ibvs.demos.start_pose [--scenario FILE] [--rig FILE]``.
"""

import argparse

import numpy as np
from vcs_ibvs.core.laws import condition_number
from vcs_ibvs.sim.kinematic_sim import observe
from vcs_ibvs.sim.scenario import load_scenario


def report(scenario):
    """Return the report text for the scenario's start and goal poses."""
    camera = scenario.camera
    lines = [f'{camera}', f'z_l = {camera.z_l:.4f} m, z_r = {camera.z_r:.4f} m', '']
    for label, (R, t) in (('start', scenario.start), ('goal', scenario.goal)):
        obs = observe(camera.rig, camera.origin_in_left, scenario.model @ R.T + t)
        pose = camera.visual_pose(obs.left, obs.right)
        lines += [f'{label}: marker center in 0_w {np.round(t, 4).tolist()} m',
                  f'  X_s = {np.round(pose.position, 3).tolist()} px',
                  f'  visual ZYZ = {np.round(np.degrees(pose.zyz), 3).tolist()} deg',
                  '  R_s =', _indent(np.array2string(pose.rotation, precision=5))]
        for mode in ('paper', 'exact'):
            J = camera.jacobian(pose, mode)
            blocks = (f'linear block {condition_number(J[:3, :3]):.4g}, angular block '
                      f'{condition_number(J[3:, 3:]):.4g}')
            lines += [f'  J_img ({mode}), condition number {condition_number(J):.4g} '
                      f'({blocks}):',
                      _indent(np.array2string(J, precision=4, suppress_small=True,
                                              max_line_width=120))]
        lines.append('')
    return '\n'.join(lines)


def _indent(text):
    return '\n'.join('    ' + line for line in text.splitlines())


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--scenario', help='scenario YAML (default config/paper_scenario.yaml)')
    parser.add_argument('--rig', help='rig YAML overriding the one of the scenario')
    args = parser.parse_args(argv)
    print(report(load_scenario(args.scenario, args.rig)))


if __name__ == '__main__':
    main()
