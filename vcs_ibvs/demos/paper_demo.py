"""
The Sec. IV-A reproduction of ``make paper``: start pose report, then the paper simulation.

Prints the start and goal visual poses with their 6x6 Jacobians, then runs every method of
the paper simulation and writes its summary and plots to ``runs/paper`` (``--out`` DIR).
"""

import argparse
import os

from vcs_ibvs.demos import start_pose
from vcs_ibvs.sim.scenario import load_scenario
from vcs_ibvs.studies import paper_sim


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--out', default=os.path.join('runs', 'paper'),
                        help='directory for the JSON summary and the PNG plots')
    args = parser.parse_args(argv)
    print(start_pose.report(load_scenario()))
    paper_sim.main(['--json', os.path.join(args.out, 'paper_sim.json'), '--plots', args.out])


if __name__ == '__main__':
    main()
