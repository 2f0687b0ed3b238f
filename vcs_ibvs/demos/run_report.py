"""
Summarise a recorded closed-loop run (a ``vcs_ibvs_sim --record`` bag): table, JSON, plots.

The true errors come from the camera simulator's ground truth (``/vcs/ground_truth/*``):
the visual error dW of exact corners through the scene's composite camera, and the Cartesian
error of the tool marker against the pose whose visual pose is the goal (Fig. 4 and 6 of the
paper plot these). The measured errors are the controller's own, from the tracked images
(``position_error_px`` and ``orientation_error_deg`` of ``/vcs/controller/status``). Writes
summary.json (figures, units, the run's arguments, versions) and the plots of
:data:`PLOTS`, linear and log scale. Usage:
``python -m vcs_ibvs.demos.run_report BAG [--out DIR] [--scene FILE]``.
"""

import argparse
import importlib.metadata
import json
import math
import os
import platform
import shutil
import subprocess
import sys
import time

import numpy as np
from vcs_ibvs import topics
from vcs_ibvs.arm.scene import load_scene
from vcs_ibvs.arm.ur5 import JOINT_NAMES
from vcs_ibvs.core.composite import VirtualCompositeCamera
from vcs_ibvs.demos.package_latency import package_latencies_ms
from vcs_ibvs.io import ros
from vcs_ibvs.io.bag import BagReader
from vcs_ibvs.sim.closed_loop import (LoopLog, ORIENTATION_TOLERANCE_DEG, POSITION_TOLERANCE_PX,
                                      summary)
from vcs_ibvs.sim.true_errors import TrueErrors
from vcs_ibvs.viz import geometry

# the image's way to the controller, each from the image stamp (ms): (status, key, figure);
# the last stage, to the first joint reference, is the controller's visual_latency_ms
STAGES = ((topics.CAMERA_SIM_STATUS, 'publish_latency_ms', 'images_published'),
          (topics.TRACKER_STATUS, 'features_latency_ms', 'features_published'),
          (topics.COMPOSITE_STATUS, 'pose_latency_ms', 'pose_published'))


def _read(reader, topic):
    """Return [(log time s, message)] of one topic."""
    return [(t * 1e-9, reader.deserialize(msg_type, data))
            for _, msg_type, t, data in reader.messages(topic)]


def log_from_bag(path, scene=None):
    """
    Return (LoopLog, extras, measured) rebuilt from a recorded run.

    ``measured`` holds the controller's own error (its status, 10 Hz): arrays ``t`` (s from
    servoing start), ``position_px`` and ``orientation_deg``.
    """
    truths = TrueErrors(scene or load_scene())
    log = LoopLog()
    with BagReader(path) as reader:
        in_bag = reader.topics()
        # the joint reference, or the official driver's trajectories (their first point's
        # velocity is dq_r; a hold's is zero)
        commands = next((c for c in (_read(reader, topic) for topic in
                                     (topics.JOINT_REFERENCE, topics.SCALED_JOINT_TRAJECTORY)
                                     if topic in in_bag) if c), [])
        arm = [ros.diagnostic_values(m) for topic in topics.ARM_STATUS_TOPICS if topic in in_bag
               for _, m in _read(reader, topic)]
        joints = _read(reader, topics.JOINT_STATES)
        truth = {r: {ros.to_ns(m.header.stamp): ros.pose_from_msg(m)
                     for _, m in _read(reader, topics.ground_truth(r))}
                 for r in topics.ROLES}
        measured = {r: {ros.to_ns(m.header.stamp): ros.pose_from_msg(m)
                        for _, m in _read(reader, topics.visual_pose(r))}
                    for r in topics.ROLES}
        status_msgs = _read(reader, topics.CONTROLLER_STATUS)
        stages = {topic: [ros.diagnostic_values(m) for _, m in _read(reader, topic)]
                  for topic, _, _ in STAGES if topic in in_bag}
        status = [ros.diagnostic_values(m) for _, m in status_msgs]
        package = package_latencies_ms(reader)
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
    for stamp in sorted(set(truth['end_effector']) & set(truth['target'])):
        if stamp * 1e-9 < t0:  # before servoing: the nodes were still coming up
            continue
        poses = {r: truth[r][stamp] for r in truth}
        log.frame_t.append(stamp * 1e-9 - t0)
        log.visual_error.append(truths.visual(poses))
        log.cartesian_error.append(truths.cartesian(poses))
        log.detected.append([stamp in measured[r] for r in truths.sides])
    if not log.frame_t:
        raise ValueError(f'{path}: no ground truth recorded')
    errors = [(t - t0, v) for (t, _), v in zip(status_msgs, status)
              if t >= t0 and 'position_error_px' in v]
    own = {'t': np.array([t for t, _ in errors], float),
           'position_px': np.array([float(v['position_error_px']) for _, v in errors], float),
           'orientation_deg': np.array([float(v['orientation_error_deg']) for _, v in errors],
                                       float)}

    def last(records, key, kind=float):
        values = [r[key] for r in records if key in r]
        return kind(values[-1]) if values else (math.nan if kind is float else '?')
    extras = {'mode': last(arm, 'joint_loop_mode', str), 'law': last(status, 'law', str),
              'outside_linear_zone': last(status, 'outside_linear_zone', str),
              'final_measured_position_px': last(status, 'position_error_px'),
              'final_measured_orientation_deg': last(status, 'orientation_error_deg'),
              'tick_ms_median': last(status, 'tick_ms_median'),
              'tick_ms_p99': last(status, 'tick_ms_p99'),
              'visual_age_ms_median': last(status, 'visual_age_ms_median'),
              'visual_age_ms_p99': last(status, 'visual_age_ms_p99'),
              'visual_latency_ms_median': last(status, 'visual_latency_ms_median'),
              'visual_latency_ms_p99': last(status, 'visual_latency_ms_p99'),
              'joint_loop_rate_hz': last(arm, 'joint_loop_rate'),
              'joint_loop_period_ms_median': last(arm, 'joint_loop_period_ms_median'),
              'joint_loop_period_ms_p99': last(arm, 'joint_loop_period_ms_p99'),
              'joint_loop_period_ms_max': last(arm, 'joint_loop_period_ms_max'),
              'joint_loop_fallback': next((r['joint_loop_fallback'] for r in arm
                                           if r.get('joint_loop_fallback')), ''),
              'driver_fault': next((r.get('state_reason') or r['fault'] for r in arm
                                    if r.get('fault')), ''),
              'controller_end': (f"{status[-1].get('state', '?')}: "
                                 f"{status[-1].get('reason', '')}" if status else '')}
    for key in ('state_age_ms', 'reference_age_ms', 'torque_step_max', 'compute_ms',
                'compute_cpu_ms'):
        for end in ('p99', 'max'):
            extras[f'step_{key}_{end}'] = last(arm, f'step_{key}_{end}')
    for topic, key, figure in STAGES:
        for end in ('median', 'p99'):
            extras[f'latency_{figure}_ms_{end}'] = last(stages.get(topic, []), f'{key}_{end}')
    for end, q in (('median', 50), ('p99', 99)):
        extras[f'package_latency_ms_{end}'] = float(np.percentile(package, q)) \
            if package.size else math.nan
    return log.finish(), extras, own


UNITS = {'max_joint_speed': 'rad/s', 'rms_joint_surface': 'rad/s (RMS of |dq - dq_r|)',
         'servoing_fraction': '1 (fraction of the controller status messages saying servoing)',
         'detection_rate': '1 (fraction of frames with both markers measured)',
         'mode': 'none (the joint loop mode)',
         'law': "none (the visual loop's law, visual_servo_controller's law)",
         'outside_linear_zone': '1 per row (share of ticks with |S_sdelta| > epsilon)',
         'executor': "none (the nodes' rclpy executor)",
         'perception': 'none (composed: tracker and composite in one process; separate: two)',
         'fastdds_profile': "none (the cell's Fast DDS profile: shipped, config/"
                            "fastdds_images.xml; defaults, Fast DDS's; or a file's path)",
         'cpu_percent': "% of one core (the cell's processes while servoing)",
         'cpu_by_process': '% of one core per process of the cell (a child counts to its '
                           'parent), largest first',
         'load_average': "none (the machine's 1-minute load average before servoing)",
         'load_cpu_percent': '% of one core (the --load processes while servoing)',
         'reference_cpu_ms': "ms of CPU (machine_speed's fixed work once a second while "
                             "servoing, the median: the machine's speed, lower is faster)",
         'steal_percent': "% of the machine's CPU time its host took while servoing",
         'joint_loop_fallback': "none (why the driver left torque mode, '' if it did not)",
         'driver_fault': "none (the driver's first latched fault and why, '' if none)",
         'controller_end': "none (the controller's last state and why)",
         'step_torque_step_max_p99': 'N m (largest |tau - tau_prev| of a joint-loop step)',
         'step_torque_step_max_max': 'N m (largest |tau - tau_prev| of a joint-loop step)',
         'standin_torque_holds_over_4ms': '1 (torque commands the stand-in applied > 4 ms)',
         'standin_torque_commands': '1 (torque commands the stand-in applied)',
         'standin_late_ticks': "1 (the stand-in's 2 ms ticks run late, catching up)"}
SUFFIXES = (('_px', 'px'), ('_deg', 'deg'), ('_mm', 'mm'), ('_hz', 'Hz'), ('_s', 's'),
            ('_ms_median', 'ms'), ('_ms_p99', 'ms'), ('_ms_max', 'ms'))
LEGEND = ("true: the camera simulator's ground truth (exact marker corners through the "
          'composite camera);\n'
          "measured: the controller's own error from the tracked images (its last status). "
          'The loop drives\nthe measured error to 0; the true error left at the end is what '
          'the measurement misses.')


def units(figures):
    """Return {figure: unit} for every figure (KeyError names a figure without one)."""
    out = {}
    for key in figures:
        unit = UNITS.get(key) or next((u for end, u in SUFFIXES if key.endswith(end)), None)
        if unit is None:
            raise KeyError(f'no unit for the figure {key!r}: add it to UNITS or name it '
                           f'with a unit suffix')
        out[key] = unit
    return out


def table(figures):
    """Return the summary as aligned text rows, then the legend of true and measured."""
    def px(key, digits=3):
        return f'{figures[key]:.{digits}f} px'

    def deg(key, digits=3):
        return f'{figures[key]:.{digits}f} deg'
    rows = [('mode', figures['mode']), ('law', figures.get('law', '?')),
            ('visual position error |dX_s|, start (true)', px('initial_position_px', 1)),
            ('visual rotation error, start (true)', deg('initial_orientation_deg', 1)),
            ('visual position error, end (true)', px('final_position_px')),
            ('visual position error, end (measured)', px('final_measured_position_px')),
            ('visual rotation error, end (true)', deg('final_orientation_deg')),
            ('visual rotation error, end (measured)', deg('final_measured_orientation_deg')),
            ('converged (true < 1 px and < 0.5 deg from then on)',
             f"{figures['converged_s']:.2f} s" if math.isfinite(figures['converged_s'])
             else 'no'),
            ('RMS visual error, last 2 s (true)', f"{figures['rms_position_px']:.3f} px, "
                                                  f"{figures['rms_orientation_deg']:.3f} deg"),
            ('Cartesian error of the tool marker, end (true)',
             f"{figures['final_cartesian_mm']:.2f} mm, {figures['final_cartesian_deg']:.3f} deg"),
            ('max joint speed', f"{figures['max_joint_speed']:.3f} rad/s"),
            ('frames with both markers measured', f"{figures['detection_rate'] * 100:.1f} %"),
            ('visual loop tick median / p99', f"{figures['tick_ms_median']:.3f} / "
                                              f"{figures['tick_ms_p99']:.3f} ms"),
            ('image stamp to its first joint reference median / p99',
             f"{figures['visual_latency_ms_median']:.1f} / "
             f"{figures['visual_latency_ms_p99']:.1f} ms"),
            ('image stamp to: images, features, pose, reference (median / p99)',
             ', '.join(f"{figures[f'latency_{name}_ms_median']:.0f}/"
                       f"{figures[f'latency_{name}_ms_p99']:.0f}" for _, _, name in STAGES)
             + f", {figures['visual_latency_ms_median']:.0f}/"
               f"{figures['visual_latency_ms_p99']:.0f} ms"),
            ('image published to its first joint reference median / p99 (the package)',
             f"{figures['package_latency_ms_median']:.1f} / "
             f"{figures['package_latency_ms_p99']:.1f} ms"),
            ('age of the image every joint reference acts on median / p99',
             f"{figures['visual_age_ms_median']:.1f} / {figures['visual_age_ms_p99']:.1f} ms"),
            ('joint loop rate, period median / p99',
             f"{figures['joint_loop_rate_hz']:.1f} Hz, "
             f"{figures['joint_loop_period_ms_median']:.3f} / "
             f"{figures['joint_loop_period_ms_p99']:.3f} ms")]
    if 'cpu_percent' in figures:
        rows.append(("CPU of the cell's processes; load average before",
                     f"{figures['cpu_percent']:.0f} % of one core ({figures['executor']} "
                     f"executor); {figures['load_average']:.2f}"))
    if 'reference_cpu_ms' in figures:
        rows.append(("machine: fixed work's CPU (median, once a second); host's steal",
                     f"{figures['reference_cpu_ms']:.1f} ms; {figures['steal_percent']:.1f} %"))
    if 'cpu_by_process' in figures:
        rows.append(('CPU by process (% of one core)', figures['cpu_by_process']))
    width = max(len(k) for k, _ in rows)
    return '\n'.join(f'{k:<{width}}  {v}' for k, v in rows) + '\n\n' + LEGEND


PLOTS = (('visual_errors.png', 'the true visual error dW per component (linear)'),
         ('errors_log.png', 'the error norms on log axes (the sub-pixel end), true and '
                            'measured'),
         ('commands.png', 'the joint reference of the visual loop'),
         ('cartesian_errors.png', 'the true Cartesian error of the tool marker per axis'),
         ('feature_paths.png', "the markers' paths in both images: start, path, end, and the "
                               "end effector marker's goal"))
# the controller's status gives its errors with 3 decimals: a smaller one reads 0.000
MEASURED_FLOOR = 0.001
X_S = 'X_s - X_sd (px): u_l, v_l the left image, u_rv the virtual right camera'
R_S = 'log(R_s R_sd^T) (deg): rotation vector of the visual rotation error'
OUTPUTS = (('bag/', 'the recorded topics (MCAP)'),
           ('summary.json', 'the figures of the table with units, the arguments and versions'),
           *PLOTS)


def plot(log, directory, title, measured=None, paths=None, scene=None):
    """
    Write the PNG files of :data:`PLOTS` into ``directory``; return their paths.

    ``paths`` (:func:`feature_paths_from_bag`) and ``scene``: the features' plot, if given.
    """
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    os.makedirs(directory, exist_ok=True)
    e, c = log.visual_error, log.cartesian_error
    figures = [
        ('visual_errors.png', 'visual errors (ground truth)', log.frame_t, [
            (X_S.replace(': ', '\n'), [(n, e[:, i])
                                       for i, n in enumerate(('u_l', 'v_l', 'u_rv'))]),
            (R_S.replace(': ', '\n'), [(f'about {n}', np.degrees(e[:, 3 + i]))
                                       for i, n in enumerate('xyz')])]),
        ('commands.png', 'joint reference of the visual loop', log.t, [
            ('joint speed reference dq_r (rad/s)',
             [(name, log.command[:, i]) for i, name in enumerate(JOINT_NAMES)])]),
        ('cartesian_errors.png', 'Cartesian errors of the tool marker (left camera frame)',
         log.frame_t, [('position error p - p_goal (mm)',
                        [(n, c[:, i] * 1e3) for i, n in enumerate('xyz')]),
                       ('rotation error log(R R_goal^T) (deg)',
                        [(f'about {n}', np.degrees(c[:, 3 + i])) for i, n in enumerate('xyz')])])]
    written = []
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
        written.append(_save(fig, directory, name))
    written.insert(1, _plot_log(plt, log, directory, title, measured))
    if paths:
        written.append(plot_feature_paths(plt, paths, scene or load_scene(), directory, title))
    plt.close('all')
    return written


def feature_paths_from_bag(path):
    """Return {role: (t s, left (N, 4, 2), right (N, 4, 2))} of the recorded features."""
    out = {}
    with BagReader(path) as reader:
        in_bag = reader.topics()
        for role in topics.ROLES:
            if topics.features(role) not in in_bag:
                continue
            msgs = [m for _, m in _read(reader, topics.features(role))]
            if msgs:
                pairs = [ros.features_from_msg(m) for m in msgs]
                out[role] = (np.array([ros.to_ns(m.header.stamp) * 1e-9 for m in msgs]),
                             np.array([p[0] for p in pairs]), np.array([p[1] for p in pairs]))
    return out


def _goal_in_images(scene, paths):
    """Return (left, right) undistorted pixels (4, 2) of the goal, or None."""
    if 'target' not in paths or scene.desired_offset_px is None:
        return None
    view_camera = VirtualCompositeCamera.from_yaml(scene.rig_file)
    _, left, right = paths['target']
    target = geometry.measured_marker(view_camera.rig, left[-1], right[-1], scene.target_side)
    goals = geometry.GoalPoses(view_camera, np.asarray(scene.desired_offset_px, float))
    corners = geometry.goal_corners(view_camera, goals, target, scene.end_effector_side)
    return view_camera.rig.project(corners, distort=False)


def plot_feature_paths(plt, paths, scene, directory, title):
    """Write feature_paths.png: each marker's corners over the run in both images."""
    rig = VirtualCompositeCamera.from_yaml(scene.rig_file).rig
    goal = _goal_in_images(scene, paths)
    colors = {'end_effector': 'tab:orange', 'target': 'tab:blue'}
    fig, axes = plt.subplots(1, 2, figsize=(12, 5))
    for k, (ax, side, cam) in enumerate(zip(axes, topics.SIDES, (rig.left, rig.right))):
        for role, (_, *images) in paths.items():
            quads = images[k]
            color = colors.get(role, 'tab:gray')
            for corner in range(4):  # each corner's path, the first one solid
                ax.plot(quads[:, corner, 0], quads[:, corner, 1], color=color,
                        linewidth=1.2 if corner == 0 else 0.6, alpha=0.9 if corner == 0
                        else 0.5, label=f'{role}: path of its corners' if corner == 0 else None)
            for quad, style, what in ((quads[0], ':', 'start'), (quads[-1], '-', 'end')):
                loop = np.vstack([quad, quad[:1]])
                ax.plot(loop[:, 0], loop[:, 1], style, color=color, linewidth=1.5,
                        label=f'{role}: {what}')
            ax.plot(*quads[0, 0], 'o', color=color, markersize=4)
        if goal is not None:
            loop = np.vstack([goal[k], goal[k][:1]])
            ax.plot(loop[:, 0], loop[:, 1], '--', color='tab:green', linewidth=2,
                    label="goal of the end effector's marker")
        ax.set_xlim(0, cam.width)
        ax.set_ylim(cam.height, 0)  # image rows down
        ax.set_aspect('equal')
        ax.set_title(f'{side} image')
        ax.set_xlabel('u (px, undistorted)')
        ax.set_ylabel('v (px, undistorted)')
        ax.grid(True, alpha=0.3)
    axes[1].legend(loc='upper left', bbox_to_anchor=(1.02, 1.0), fontsize=8)
    fig.suptitle(f"{title}: the markers' corners in both images (dot: the first corner at "
                 'the start)')
    return _save(fig, directory, 'feature_paths.png')


def _plot_log(plt, log, directory, title, measured):
    """Write errors_log.png: the error norms on log axes, true beside measured."""
    e, c = log.visual_error, log.cartesian_error
    none = np.empty(0)
    m = measured or {'t': none, 'position_px': none, 'orientation_deg': none}
    measured_label = f"measured (the controller's status; below {MEASURED_FLOOR:g} on the floor)"
    panels = [
        ('|X_s - X_sd| (px)\nvisual position error', POSITION_TOLERANCE_PX, [
            ('true (ground truth)', log.frame_t, np.linalg.norm(e[:, :3], axis=1), False),
            (measured_label, m['t'], m['position_px'], True)]),
        ('|log(R_s R_sd^T)| (deg)\nvisual rotation error', ORIENTATION_TOLERANCE_DEG, [
            ('true (ground truth)', log.frame_t,
             np.degrees(np.linalg.norm(e[:, 3:], axis=1)), False),
            (measured_label, m['t'], m['orientation_deg'], True)]),
        ('tool marker position\nerror, true (mm)', None, [
            ('|p - p_goal|', log.frame_t, np.linalg.norm(c[:, :3], axis=1) * 1e3, False)]),
        ('tool marker rotation\nerror, true (deg)', None, [
            ('|log(R R_goal^T)|', log.frame_t, np.degrees(np.linalg.norm(c[:, 3:], axis=1)),
             False)])]
    fig, axes = plt.subplots(len(panels), 1, figsize=(8, 2.6 * len(panels) + 0.5),
                             sharex=True)
    for ax, (ylabel, tolerance, series) in zip(axes, panels):
        floored = False
        for label, t, values, has_floor in series:
            values = np.asarray(values, float)
            if has_floor:  # a measured 0.000 is "below the resolution", drawn on its floor
                floored = floored or bool(np.any(values < MEASURED_FLOOR))
                values = np.maximum(values, MEASURED_FLOOR)
            else:
                values = np.where(values > 0, values, np.nan)
            if np.isfinite(values).any():
                ax.semilogy(t, values, label=label)
        if floored:
            ax.axhline(MEASURED_FLOOR, color='black', linestyle=':', linewidth=1,
                       label=f'resolution of the measured value ({MEASURED_FLOOR:g})')
        if tolerance:
            ax.axhline(tolerance, color='gray', linestyle='--', linewidth=1,
                       label=f'convergence tolerance {tolerance:g}')
        ax.set_ylabel(ylabel)
        ax.grid(True, which='both', alpha=0.4)
        ax.legend(loc='upper right', fontsize=8)
    axes[0].set_title(f'{title}: error norms (log scale)')
    axes[-1].set_xlabel('t (s)')
    return _save(fig, directory, 'errors_log.png')


def _save(fig, directory, name):
    path = os.path.join(directory, name)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    return path


def versions():
    """Return the versions a run depends on: the package (and its git commit), Python, OpenCV."""
    import cv2
    out = {'vcs_ibvs': _package_version(), 'python': platform.python_version(),
           'opencv': cv2.__version__, 'numpy': np.__version__}
    try:  # a source checkout: the commit and whether files differ from it
        root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
        git = subprocess.run(['git', '-C', root, 'describe', '--always', '--dirty'],
                             capture_output=True, text=True, timeout=5.0)
        if git.returncode == 0:
            out['git'] = git.stdout.strip()
    except (OSError, subprocess.TimeoutExpired):
        pass
    out['rmw'] = os.environ.get('RMW_IMPLEMENTATION') or 'rmw_fastrtps_cpp (unset: the default)'
    return out


def _package_version():
    try:
        return importlib.metadata.version('vcs_ibvs')
    except importlib.metadata.PackageNotFoundError:
        return 'unknown (not installed)'


def run_arguments(prog, argv, args, **resolved):
    """
    Return the ``args`` record of summary.json: the command, its argv and parsed values.

    ``resolved``: what the arguments became (e.g. ``out``, the folder a default chose).
    """
    return {'command': prog, 'argv': list(sys.argv[1:] if argv is None else argv),
            'parsed': dict(vars(args)), 'resolved': resolved}


def report(bag, out=None, scene=None, arguments=None, run_figures=None):
    """
    Return (figures dict, table text); with ``out`` also write summary.json and plots there.

    summary.json holds the figures, ``units`` ({figure: unit}), ``versions``, ``outputs``
    and ``args`` (``arguments``, e.g. :func:`run_arguments`; null if not given).
    ``run_figures``: figures the run measured itself, not in the bag (e.g. ``cpu_percent``).
    """
    log, extras, measured = log_from_bag(bag, scene)
    figures = {**summary(log), **extras, **(run_figures or {})}
    figures.pop('real_time_factor', None)  # not recorded in the bag
    text = table(figures)
    if out:
        os.makedirs(out, exist_ok=True)
        record = {k: (v if not isinstance(v, float) or math.isfinite(v) else None)
                  for k, v in figures.items()}
        record.update(units=units(figures), args=arguments, versions=versions(),
                      outputs=dict(OUTPUTS))
        with open(os.path.join(out, 'summary.json'), 'w', encoding='utf-8') as f:
            json.dump(record, f, indent=2)
        plot(log, out, f"closed loop ({figures['mode']} mode)", measured,
             feature_paths_from_bag(bag), scene)
    return figures, text


def add_output_arguments(parser, parent):
    """Add ``--out`` and ``--force`` of a demo whose runs go to ``parent/<stamp>``."""
    parser.add_argument('--out', help=f'output folder (default: a new {parent}/'
                        f'<YYYYmmdd-HHMMSS>, linked as {parent}/latest); an existing '
                        'non-empty folder is refused unless --force')
    parser.add_argument('--force', action='store_true',
                        help='replace the contents of an existing --out folder')


def output_folder(out, force, parent, now=None):
    """
    Create and return the output folder of a run; ValueError if ``out`` may not be used.

    ``out`` None: a new ``parent/<YYYYmmdd-HHMMSS>`` (``-2``, ``-3``... if that exists) and
    ``parent/latest`` pointing at it. An existing non-empty ``out`` is refused unless
    ``force`` (then emptied, with a line saying so).
    """
    if out is None:
        os.makedirs(parent, exist_ok=True)
        stamp = time.strftime('%Y%m%d-%H%M%S', time.localtime(now))
        for n in range(1, 1000):
            path = os.path.join(parent, stamp if n == 1 else f'{stamp}-{n}')
            try:
                os.mkdir(path)  # atomic: two runs started in the same second get two folders
            except FileExistsError:
                continue
            _link_latest(parent, os.path.basename(path))
            return path
        raise ValueError(f'{parent}: 999 folders named {stamp}*')
    if os.path.exists(out) and not os.path.isdir(out):
        raise ValueError(f'argument --out: {out} is a file, not a folder')
    if os.path.isdir(out) and os.listdir(out):
        if not force:
            raise ValueError(f'argument --out: {out} exists and is not empty (give a new '
                             'folder, omit --out for a new one per run, or add --force '
                             'to replace its contents)')
        print(f'--force: replacing the contents of {out}', flush=True)
        shutil.rmtree(out)
    os.makedirs(out, exist_ok=True)
    return out


def _link_latest(parent, name):
    """Point ``parent/latest`` at ``name`` (replaced atomically; a real folder is left)."""
    link = os.path.join(parent, 'latest')
    if os.path.exists(link) and not os.path.islink(link):
        return
    tmp = f'{link}.{os.getpid()}'
    try:
        os.symlink(name, tmp)
        os.replace(tmp, link)
    except OSError:  # no symlinks here (the printed path still names the folder)
        if os.path.lexists(tmp):
            os.remove(tmp)


def prepare(out):
    """Create the output folder of a run (if missing); return the bag path inside it."""
    os.makedirs(out, exist_ok=True)
    return os.path.join(out, 'bag')


def where(out):
    """Return ``out`` and, if ``latest`` beside it points at it, that link too."""
    latest = os.path.join(os.path.dirname(out), 'latest')
    if os.path.islink(latest) and os.path.realpath(latest) == os.path.realpath(out):
        return f'{out} (also {latest})'
    return out


def announce(out):
    """Print where a run's outputs go (at its start)."""
    print(f'outputs go to {where(out)}', flush=True)


def finish(bag, out, arguments=None, run_figures=None):
    """Report a recorded run into ``out``, print the table and the outputs; return the figures."""
    figures, text = report(bag, out, arguments=arguments, run_figures=run_figures)
    print()
    print(text)
    print(f'\noutputs in {where(out)}:')
    width = max(len(name) for name, _ in OUTPUTS)
    for name, what in OUTPUTS:
        print(f'  {name:<{width}}  {what}')
    return figures


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('bag', help='bag folder of a recorded run')
    parser.add_argument('--out', help='write summary.json and the PNG plots here')
    parser.add_argument('--scene', help='scene file of the run (default: the shipped one)')
    args = parser.parse_args(argv)
    replaced = [n for n in ('summary.json', *dict(PLOTS)) if args.out and
                os.path.exists(os.path.join(args.out, n))]
    _, text = report(args.bag, args.out, load_scene(args.scene) if args.scene else None,
                     run_arguments('run_report', argv, args))
    print(text)
    if args.out:
        again = f" (replaced: {', '.join(replaced)})" if replaced else ''
        print(f'\nsummary.json and plots written to {args.out}/{again}')


if __name__ == '__main__':
    main()
