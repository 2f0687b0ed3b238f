"""
Summarise a recorded closed-loop run (a ``vcs_ibvs_sim --record`` bag): table, JSON, plots.

The true errors come from the camera simulator's ground truth (``/vcs/ground_truth/*``):
the visual error dW of exact corners through the scene's composite camera, and the Cartesian
error of the tool marker against the pose whose visual pose is the goal (Fig. 4 and 6 of the
paper plot these). The measured errors are those the controller saw
(``/vcs/visual_pose/*``). Usage: ``python -m vcs_ibvs.experiments.run_report BAG [--out DIR]
[--scene FILE]``.
"""

import argparse
import json
import math
import os
import shutil

import numpy as np
from vcs_ibvs.core.composite import VirtualCompositeCamera
from vcs_ibvs.core.rotations import log_so3
from vcs_ibvs.experiments.closed_loop import GoalPoses, LoopLog, summary
from vcs_ibvs.io import ros
from vcs_ibvs.io.bag import BagReader
from vcs_ibvs.robot.scene import load_scene
from vcs_ibvs.vision.render import Marker

REFERENCE_TOPIC = '/vcs/joint_reference'
ARM_STATUS = ('/sim_arm/status', '/ur_driver/status')   # whichever ran the joint loop


def _read(reader, topic):
    """Return [(log time s, message)] of one topic."""
    return [(t * 1e-9, reader.deserialize(msg_type, data))
            for _, msg_type, t, data in reader.messages(topic)]


def log_from_bag(path, scene=None):
    """Return (LoopLog, extras) rebuilt from a recorded run."""
    scene = scene or load_scene()
    camera = VirtualCompositeCamera.from_yaml(scene.rig_file)
    origin = camera.origin_in_left
    log = LoopLog()
    with BagReader(path) as reader:
        topics = reader.topics()
        commands = _read(reader, REFERENCE_TOPIC) if REFERENCE_TOPIC in topics else []
        arm = [ros.diagnostic_values(m) for topic in ARM_STATUS if topic in topics
               for _, m in _read(reader, topic)]
        joints = _read(reader, '/joint_states')
        truth = {r: {ros.to_ns(m.header.stamp): ros.pose_from_msg(m)
                     for _, m in _read(reader, f'/vcs/ground_truth/{r}')}
                 for r in ('end_effector', 'target')}
        measured = {r: {ros.to_ns(m.header.stamp): ros.pose_from_msg(m)
                        for _, m in _read(reader, f'/vcs/visual_pose/{r}')}
                    for r in ('end_effector', 'target')}
        status_msgs = _read(reader, '/vcs/controller/status')
        status = [ros.diagnostic_values(m) for _, m in status_msgs]
    if not commands or not joints:
        raise ValueError(f'{path}: no joint references or joint states recorded')
    # time 0: servoing starts (the demos enable it after every node is up)
    servoing = [t for (t, _), v in zip(status_msgs, status) if v.get('state') == 'servoing']
    t0 = servoing[0] if servoing else commands[0][0]
    joint_t = np.array([t for t, _ in joints])
    for t, msg in commands:
        k = max(0, int(np.searchsorted(joint_t, t, side='right')) - 1)
        log.t.append(t - t0)
        log.command.append(list(msg.points[0].velocities))
        log.reference.append(list(msg.points[0].velocities))
        log.q.append(list(joints[k][1].position))
        log.dq.append(list(joints[k][1].velocity))
    log.state = [s.get('state', '?') for s in status] or ['?']
    log.condition = [float(s.get('condition', 'nan')) for s in status]
    sides = {'end_effector': scene.end_effector_side, 'target': scene.target_side}
    goals = GoalPoses(camera, scene.desired_offset_px)
    for stamp in sorted(set(truth['end_effector']) & set(truth['target'])):
        if stamp * 1e-9 < t0:  # before servoing: the nodes were still coming up
            continue
        markers = {r: Marker(0, sides[r], truth[r][stamp][1], truth[r][stamp][0] + origin)
                   for r in sides}
        poses = {r: camera.visual_pose_of_corners(m.corners() - origin)
                 for r, m in markers.items()}
        R_g, t_g = goals(markers['target'])
        ee = markers['end_effector']
        log.frame_t.append(stamp * 1e-9 - t0)
        log.visual_error.append(np.concatenate([
            poses['end_effector'].position - poses['target'].position - scene.desired_offset_px,
            log_so3(poses['end_effector'].rotation @ poses['target'].rotation.T)]))
        log.cartesian_error.append(np.concatenate([ee.t - t_g, log_so3(ee.R @ R_g.T)]))
        log.detected.append([stamp in measured[r] for r in sides])
    if not log.frame_t:
        raise ValueError(f'{path}: no ground truth recorded')

    def last(records, key, kind=float):
        values = [r[key] for r in records if key in r]
        return kind(values[-1]) if values else (math.nan if kind is float else '?')
    extras = {'mode': last(arm, 'joint_loop_mode', str),
              'tick_ms_median': last(status, 'tick_ms_median'),
              'tick_ms_p99': last(status, 'tick_ms_p99'),
              'visual_age_ms_median': last(status, 'visual_age_ms_median'),
              'visual_age_ms_p99': last(status, 'visual_age_ms_p99'),
              'visual_latency_ms_median': last(status, 'visual_latency_ms_median'),
              'visual_latency_ms_p99': last(status, 'visual_latency_ms_p99'),
              'joint_loop_rate_hz': last(arm, 'joint_loop_rate'),
              'joint_loop_period_ms_median': last(arm, 'joint_loop_period_ms_median'),
              'joint_loop_period_ms_p99': last(arm, 'joint_loop_period_ms_p99')}
    return log.finish(), extras


def table(figures):
    """Return the summary as aligned text rows."""
    rows = [('mode', figures['mode']),
            ('visual position error, start', f"{figures['initial_position_px']:.1f} px"),
            ('visual rotation error, start', f"{figures['initial_orientation_deg']:.1f} deg"),
            ('visual position error, end', f"{figures['final_position_px']:.3f} px"),
            ('visual rotation error, end', f"{figures['final_orientation_deg']:.3f} deg"),
            ('converged (< 1 px and < 0.5 deg from then on)',
             f"{figures['converged_s']:.2f} s" if math.isfinite(figures['converged_s'])
             else 'no'),
            ('RMS visual error, last 2 s', f"{figures['rms_position_px']:.3f} px, "
                                           f"{figures['rms_orientation_deg']:.3f} deg"),
            ('Cartesian error, end', f"{figures['final_cartesian_mm']:.2f} mm, "
                                     f"{figures['final_cartesian_deg']:.3f} deg"),
            ('max joint speed', f"{figures['max_joint_speed']:.3f} rad/s"),
            ('frames with both markers measured', f"{figures['detection_rate'] * 100:.1f} %"),
            ('visual loop tick median / p99', f"{figures['tick_ms_median']:.3f} / "
                                              f"{figures['tick_ms_p99']:.3f} ms"),
            ('image stamp to its first joint reference median / p99',
             f"{figures['visual_latency_ms_median']:.1f} / "
             f"{figures['visual_latency_ms_p99']:.1f} ms"),
            ('age of the image every joint reference acts on median / p99',
             f"{figures['visual_age_ms_median']:.1f} / {figures['visual_age_ms_p99']:.1f} ms"),
            ('joint loop rate, period median / p99',
             f"{figures['joint_loop_rate_hz']:.1f} Hz, "
             f"{figures['joint_loop_period_ms_median']:.3f} / "
             f"{figures['joint_loop_period_ms_p99']:.3f} ms")]
    width = max(len(k) for k, _ in rows)
    return '\n'.join(f'{k:<{width}}  {v}' for k, v in rows)


def plot(log, directory, title):
    """Write visual_errors.png, commands.png and cartesian_errors.png into ``directory``."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    os.makedirs(directory, exist_ok=True)
    e, c = log.visual_error, log.cartesian_error
    figures = [
        ('visual_errors.png', 'visual errors (ground truth)', log.frame_t, [
            ('X_s - X_sd (px)', [(n, e[:, i]) for i, n in enumerate(('u_l', 'v_l', 'u_rv'))]),
            ('log(R_s R_sd^T) (deg)', [(f'w_s {n}', np.degrees(e[:, 3 + i]))
                                       for i, n in enumerate('xyz')])]),
        ('commands.png', 'joint reference of the visual loop', log.t, [
            ('dq_r (rad/s)', [(f'joint {i + 1}', log.command[:, i]) for i in range(6)])]),
        ('cartesian_errors.png', 'Cartesian errors of the tool marker (left camera frame)',
         log.frame_t, [('position error (mm)', [(n, c[:, i] * 1e3) for i, n in enumerate('xyz')]),
                       ('rotation error (deg)', [(n, np.degrees(c[:, 3 + i]))
                                                 for i, n in enumerate('xyz')])])]
    paths = []
    for name, what, t, panels in figures:
        fig, axes = plt.subplots(len(panels), 1, figsize=(8, 3 * len(panels) + 0.5),
                                 sharex=True, squeeze=False)
        for ax, (ylabel, series) in zip(axes[:, 0], panels):
            for label, values in series:
                ax.plot(t, values, label=label)
            ax.set_ylabel(ylabel)
            ax.grid(True)
            ax.legend(loc='upper right', fontsize=8)
        axes[0, 0].set_title(f'{title}: {what}')
        axes[-1, 0].set_xlabel('t (s)')
        paths.append(_save(fig, directory, name))
    plt.close('all')
    return paths


def _save(fig, directory, name):
    path = os.path.join(directory, name)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    return path


def report(bag, out=None, scene=None):
    """Return (figures dict, table text); with ``out`` also write JSON and plots there."""
    log, extras = log_from_bag(bag, scene)
    figures = {**summary(log), **extras}
    figures.pop('real_time_factor', None)  # not recorded in the bag
    text = table(figures)
    if out:
        os.makedirs(out, exist_ok=True)
        with open(os.path.join(out, 'summary.json'), 'w', encoding='utf-8') as f:
            json.dump({k: (v if not isinstance(v, float) or math.isfinite(v) else None)
                       for k, v in figures.items()}, f, indent=2)
        plot(log, out, f"closed loop ({figures['mode']} mode)")
    return figures, text


def prepare(out):
    """Empty (or create) the output folder of a run; return the bag path inside it."""
    if os.path.isdir(out):
        shutil.rmtree(out)
    os.makedirs(out)
    return os.path.join(out, 'bag')


def finish(bag, out):
    """Report a recorded run into ``out``, print the table; return the figures."""
    figures, text = report(bag, out)
    print()
    print(text)
    print(f'\nbag, summary.json and plots in {out}/')
    return figures


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('bag', help='bag folder of a recorded run')
    parser.add_argument('--out', help='write summary.json and the PNG plots here')
    parser.add_argument('--scene', help='scene file of the run (default: the shipped one)')
    args = parser.parse_args(argv)
    _, text = report(args.bag, args.out, load_scene(args.scene) if args.scene else None)
    print(text)


if __name__ == '__main__':
    main()
