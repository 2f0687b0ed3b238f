"""
Timing benchmarks, each stage beside its reference in the same run (``make bench``).

Usage: ``python -m vcs_ibvs.studies.bench [--repeat N] [--parts PART ...] [--json FILE]``.
Prints a table of median and p90 times per call and writes them as JSON. ``--parts`` runs
only some of: ``stages`` (the core math and the composite node's work per message),
``tracker``, ``response``, ``loop``, ``executors`` (default: all).
"""

import json
import os
import platform
import time

import numpy as np
from vcs_ibvs.cli import ArgumentParser
from vcs_ibvs.core import classical
from vcs_ibvs.core.composite import paper_points, VirtualCompositeCamera
from vcs_ibvs.core.laws import CompositeLaw, StereoObservation
from vcs_ibvs.resources import config_path, SOURCE_ROOT
from vcs_ibvs.sim.kinematic_sim import observe
from vcs_ibvs.sim.scenario import load_scenario
from vcs_ibvs.studies import executor_cost


BATCH = 1000
PARTS = ('stages', 'tracker', 'response', 'loop', 'executors')
# what a stage may cost (issue 22): the composite node's work per features message
BUDGETS_US = {'composite node work per features msg': 200.0}


def time_call(fn, repeat, inner=20, budget_s=2.0):
    """
    Return per-call times (seconds) of up to ``repeat`` batches of ``inner`` calls each.

    Slow stages get fewer batches so that each stage takes about ``budget_s``.
    """
    t0 = time.perf_counter()
    fn()
    first = time.perf_counter() - t0
    repeat = int(max(5, min(repeat, budget_s / max(first * inner, 1e-9))))
    out = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(inner):
            fn()
        out.append((time.perf_counter() - t0) / inner)
    return np.array(out)


def core_stages(scenario):
    """Return {stage: (callable, reference stage or None)} for the core math."""
    camera = scenario.camera
    R, t = scenario.start
    obs = observe(camera.rig, camera.origin_in_left, scenario.model @ R.T + t)
    pts = paper_points(scenario.model @ R.T + t)

    def composite(mode):
        def run():
            camera.jacobian(camera.visual_pose(obs.left, obs.right), mode)
        return run

    def classical_matrix():
        classical.stereo_interaction_matrix(camera.rig, camera.origin_in_left, pts)

    law = CompositeLaw(camera, 1.0, 'exact', 'axis_angle')
    R_g, t_g = scenario.goal
    goal = observe(camera.rig, camera.origin_in_left, scenario.model @ R_g.T + t_g)
    law.set_desired(goal)
    batch = StereoObservation(np.repeat(obs.left[None], BATCH, 0),
                              np.repeat(obs.right[None], BATCH, 0))
    desired = law.measure(StereoObservation(np.repeat(goal.left[None], BATCH, 0),
                                            np.repeat(goal.right[None], BATCH, 0)))

    def law_single():
        law.command(obs)

    def law_batch():  # reported per trial
        law.command(batch, desired)

    return {
        'classical stacked L (16x6)': (classical_matrix, None),
        'composite pose + J_img (paper)': (composite('paper'), 'classical stacked L (16x6)'),
        'composite pose + J_img (exact)': (composite('exact'), 'classical stacked L (16x6)'),
        'composite law step, one trial': (law_single, None),
        f'composite law step, per trial of {BATCH}': (law_batch, 'composite law step, one trial'),
    }


def perception_stages(camera):
    """Return the composite node's work per features message (the tracker: tracker_figures)."""
    from vcs_ibvs.io import ros
    from vcs_ibvs.nodes.virtual_composite import Composite
    first = textured_sequence(camera.rig, 1)[0][4]['end_effector']  # exact corners of a pair
    feature = ros.features_msg(0, 'left', *first)
    node_work = Composite(camera, 'exact')  # the node's own: message in, pose and J out

    def composite_node_work():
        node_work.messages(feature)

    return {'composite node work per features msg': (composite_node_work, None)}


_SEQUENCES = {}


def textured_sequence(rig, count=90):
    """
    Return ``count`` rendered pairs [(left, right, camera_left, camera_right, exact corners)].

    The issue's test scene: two 4x4 markers over the renderer's textured background, 30 fps,
    Gaussian noise sigma 2 and blur 0.6 px; the end effector moves 0.1 m/s (3 mm per frame)
    along a circle and turns, the target is still. Rendered once per process.
    """
    from vcs_ibvs.studies.camera_response import scene_pairs
    from vcs_ibvs.vision.render import Effects
    key = (id(rig), count)
    if key not in _SEQUENCES:
        pairs = [(left, right, rig.left, rig.right, exact) for left, right, exact in
                 scene_pairs(rig, Effects(blur_sigma=0.6, noise_sigma=2.0), count,
                             supersample=2, seed=0)]
        _SEQUENCES[key] = pairs
    return _SEQUENCES[key]


def bag_sequence(bag):
    """Return a shipped bag's stereo pairs [(left, right, camera_left, camera_right, {})]."""
    from vcs_ibvs.vision.bag_images import stereo_pairs
    return [(p.left, p.right, p.camera_left, p.camera_right, {}) for p in stereo_pairs(bag)]


def tracker_figures(sequences, rounds=15, threads=1):
    """
    Return, per image sequence, the tracker's time per pair beside two bare detectMarkers.

    Each round runs a fresh :class:`StereoTracker` (as the node: windows, a whole-image
    search every 10 images, refinement) over every pair, and two bare full-frame
    ``detectMarkers`` (OpenCV's default parameters) on the same images, each in its own
    loop (a loop interleaving them pair by pair gives each the other's cache misses), the
    tracker first in even rounds and second in odd ones (a drift of the machine's speed
    within a round then weighs on both alike); a round's ratio is its tracker time over its
    bare time, a fraction of a second apart, and the medians over the rounds are reported (a
    shared machine's speed drifts between rounds: with 7 rounds one run's ratio moved by
    +-5 %), with OpenCV at ``threads`` threads as in the nodes. Corner RMS is against the
    exact corners where the sequence has them.
    """
    import cv2
    from vcs_ibvs.vision.opencv_threads import opencv_threads
    from vcs_ibvs.vision.tracker import StereoTracker
    roles = {'end_effector': 1, 'target': 2}
    out = {}
    with opencv_threads(threads):
        for name, pairs in sequences.items():
            bare = cv2.aruco.ArucoDetector(
                cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50),
                cv2.aruco.DetectorParameters())
            tracked, reference = [], []
            for k in range(rounds):
                if k % 2:
                    reference.append(_bare_per_pair(bare, pairs))
                tracker = StereoTracker(roles)
                errors = []
                t0 = time.perf_counter()
                for left, right, cam_l, cam_r, exact in pairs:
                    found, _ = tracker.process(left, right, cam_l, cam_r)
                    errors += [np.vstack(found[r]) - np.vstack(exact[r])
                               for r in exact if r in found]
                tracked.append((time.perf_counter() - t0) / len(pairs))
                if not k % 2:
                    reference.append(_bare_per_pair(bare, pairs))
            tracker_ms, bare_ms = np.median(tracked) * 1e3, np.median(reference) * 1e3
            out[name] = {'pairs': len(pairs), 'tracker_ms_per_pair': float(tracker_ms),
                         'two_bare_detect_markers_ms': float(bare_ms),
                         'ratio': float(np.median(np.divide(tracked, reference))),
                         'searches': dict(tracker.stats.searches),
                         'corner_rms_px': float(np.sqrt(np.mean(np.square(errors))))
                         if errors else None, 'opencv_threads': threads}
    return out


def _bare_per_pair(detector, pairs):
    """Return the seconds per pair of two bare ``detectMarkers`` over ``pairs``."""
    t0 = time.perf_counter()
    for left, right, *_ in pairs:
        detector.detectMarkers(left)
        detector.detectMarkers(right)
    return (time.perf_counter() - t0) / len(pairs)


def print_tracker_figures(figures):
    """Print the tracker table."""
    print(f'{"images (640x480 pairs)":34s} {"pairs":>5s} {"tracker ms":>10s} '
          f'{"2x bare ms":>10s} {"ratio":>6s} {"corner RMS px":>13s}  searches')
    for name, r in figures.items():
        rms = f'{r["corner_rms_px"]:.4f}' if r['corner_rms_px'] is not None else '-'
        print(f'{name:34s} {r["pairs"]:5d} {r["tracker_ms_per_pair"]:10.2f} '
              f'{r["two_bare_detect_markers_ms"]:10.2f} {r["ratio"]:6.2f} {rms:>13s}  '
              + ', '.join(f'{k} {v}' for k, v in sorted(r['searches'].items())))


def _timed(obj, name, times):
    """Wrap ``obj.name`` so that each call's duration is appended to ``times``."""
    fn = getattr(obj, name)

    def timed(*args):
        t0 = time.perf_counter()
        out = fn(*args)
        times.append(time.perf_counter() - t0)
        return out
    setattr(obj, name, timed)


def closed_loop_figures(seconds=3.0):
    """
    Return the cascade's step times per mode and the lockstep loop's real-time factors.

    Timed inside a lockstep run (exact corners, so the loops see the states of a real
    approach): the visual loop's tick against its 10 ms period (100 Hz), the joint loop's
    step against the 2 ms period of a 500 Hz e-Series RTDE loop.
    """
    from vcs_ibvs.sim.closed_loop import ClosedLoop, LoopConfig
    out = {}
    for mode in ('velocity', 'torque'):
        loop = ClosedLoop(LoopConfig(mode=mode, seconds=seconds, render=False))
        ticks, steps = [], []
        _timed(loop.servo, 'tick', ticks)
        _timed(loop.joint_loop, 'step', steps)
        log = loop.run()
        for name, times, period in ((f'visual loop tick ({mode} run)', ticks, 10.0),
                                    (f'joint loop step, {mode} mode', steps, 2.0)):
            ms = np.array(times) * 1e3
            out[name] = {'median_ms': float(np.median(ms)),
                         'p99_ms': float(np.percentile(ms, 99)),
                         f'share_of_{period:g}ms_period_p99': float(np.percentile(ms, 99)
                                                                    / period)}
        if mode == 'velocity':
            out['lockstep loop without rendering'] = {
                'real_time_factor': float(log.t[-1] / log.wall_s)}
    log = ClosedLoop(LoopConfig(seconds=seconds, render=True)).run()
    out['lockstep loop with rendering and tracking (30 Hz)'] = {
        'real_time_factor': float(log.t[-1] / log.wall_s)}
    return out


def main(argv=None):
    parser = ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--repeat', type=int, default=200, help='batches per stage')
    parser.add_argument('--parts', nargs='+', choices=PARTS, default=list(PARTS),
                        help='what to time (default: all)')
    parser.add_argument('--json', help='write the figures to this JSON file')
    args = parser.parse_args(argv)
    results = {}
    scenario = load_scenario()
    camera = VirtualCompositeCamera.from_yaml(config_path('stereo_verged.yaml'))
    stages = {**core_stages(scenario), **perception_stages(camera)} \
        if 'stages' in args.parts else {}
    for name, (fn, ref) in stages.items():
        per_trial = BATCH if 'per trial' in name else 1
        times = time_call(fn, args.repeat, inner=1 if per_trial > 1 else 20) / per_trial
        results[name] = {'median_us': float(np.median(times) * 1e6),
                         'p90_us': float(np.percentile(times, 90) * 1e6), 'reference': ref}
    if results:
        print(f'{"stage":38s} {"median us":>10s} {"p90 us":>10s} {"x reference":>12s} '
              f'{"budget us":>10s}')
    for name, r in results.items():
        ratio = (f'{r["median_us"] / results[r["reference"]]["median_us"]:.2f}'
                 if r['reference'] else '-')
        budget = f'{BUDGETS_US[name]:.0f}' if name in BUDGETS_US else '-'
        print(f'{name:38s} {r["median_us"]:10.2f} {r["p90_us"]:10.2f} {ratio:>12s} '
              f'{budget:>10s}')
    print()
    tracking = response = executors = None
    loop = {}
    if 'tracker' in args.parts:
        sequences = {'textured render, moving marker': textured_sequence(camera.rig)}
        sequences.update({f'bag {name}': bag_sequence(os.path.join(SOURCE_ROOT, 'bags', name))
                          for name in ('static', 'moving_target', 'blur_noise_occlusion')})
        tracking = tracker_figures(sequences)
        print_tracker_figures(tracking)
    if 'response' in args.parts:
        from vcs_ibvs.studies import camera_response
        response = camera_response.bench_figures(camera.rig)
        camera_response.print_bench(response)
    if 'loop' in args.parts:
        loop = closed_loop_figures()
        print()
    if 'executors' in args.parts:
        executors = executor_cost.compare()
        executor_cost.print_figures(executors)
        print()
    for name, r in loop.items():
        if 'median_ms' in r:
            print(f'{name:38s} median {r["median_ms"]:.3f} ms, p99 {r["p99_ms"]:.3f} ms '
                  + ''.join(f'({v * 100:.0f} % of a {k[9:-13]}ms period)'
                            for k, v in r.items() if k.startswith('share_of_')))
        else:
            print(f'{name:52s} real-time factor {r["real_time_factor"]:.2f}')
    if args.json:
        os.makedirs(os.path.dirname(os.path.abspath(args.json)), exist_ok=True)
        with open(args.json, 'w', encoding='utf-8') as f:
            json.dump({'machine': platform.platform(), 'cpus': os.cpu_count(),
                       'stages': results, 'tracker': tracking, 'camera_response': response,
                       'closed_loop': loop,
                       'executors': executors}, f, indent=2)
        print(f'wrote {args.json}')


if __name__ == '__main__':
    main()
