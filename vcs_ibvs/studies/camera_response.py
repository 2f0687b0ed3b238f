"""
Corners on images as cameras deliver them: the camera's response, defocus, vignetting, JPEG.

Usage: ``python -m vcs_ibvs.studies.camera_response [--pairs 90] [--views 24]
[--supersample 3] [--keep DIR] [--json FILE]``.

The scene of ``make bench``'s textured render (:func:`scene_pairs`: two 4x4 markers of 0.1 m
over the renderer's textured background in front of the verged rig, 30 fps, the end effector
moving 0.1 m/s along a circle and turning, the target still; exact truth), rendered by
:class:`StereoRenderer` under each condition of :data:`CONDITIONS` and written to a bag (raw
images, or JPEG 90 when the condition has JPEG). Each bag goes through ``bag_process`` (the
tracker and the composite model, no DDS) with the verged rig and each camera response:

- ``linear``: what the tracker did before it knew of responses;
- the response the images were rendered with (``--camera-response gamma:2.2``);
- for the gamma rows, the response ``vcs_ibvs_calibrate stereo`` estimated from ``--views``
  ChArUco board views rendered the same way (JPEG files through ``--images``): the rig file
  it wrote, ``--camera-response rig:calibrated.yaml``.

Printed per condition: the tracker's corner RMS (px per coordinate, as ``make bench``
prints it) and radial bias (mean error along the centre-to-corner direction, < 0: the
markers come out too small) of the features ``bag_process`` wrote, against the exact
corners, and OpenCV's ``ArucoDetector`` with ``CORNER_REFINE_SUBPIX`` (default parameters
otherwise) on the same decoded images, its corners undistorted with the same camera;
``found``: the markers with features / the markers OpenCV found, of those in both images.
The commands are printed; ``--keep DIR`` keeps the bags, board images and rig files there.

:func:`bench_figures` is ``make bench``'s row: the tracker's cost per pair on the same scene
with the response (gamma render, ``gamma:2.2``) and linear (linear render), in alternating
rounds of the same run.
"""

import contextlib
import io
import json
import os
import tempfile
import time

import cv2
import numpy as np
from vcs_ibvs.cli import ArgumentParser
from vcs_ibvs.core.composite import VirtualCompositeCamera
from vcs_ibvs.core.rotations import exp_so3, rot_y
from vcs_ibvs.io import ros
from vcs_ibvs.io.bag import BagReader, BagWriter
from vcs_ibvs.resources import config_path
from vcs_ibvs.vision.opencv_threads import opencv_threads
from vcs_ibvs.vision.render import Effects, Marker, StereoRenderer
from vcs_ibvs.vision.undistortion import undistort

ROLES = {'end_effector': 1, 'target': 2}
RIG = 'stereo_verged.yaml'
START_NS = 1_700_000_000 * 1_000_000_000
PERIOD_NS = 33_333_333  # 30 fps
BASE = {'blur_sigma': 0.6, 'noise_sigma': 2.0}
DEFOCUS = {'defocus': 1.1, 'vignetting': 0.35}
GAMMA = 'gamma:2.2'
# (row of the table, effects, JPEG quality of the bag, the true response)
CONDITIONS = (
    ('linear, blur 0.6 px, noise 2', Effects(**BASE), 0, 'linear'),
    ('display gamma 2.2 after the sensor noise, blur 0.6 px', Effects(**BASE, response=GAMMA),
     0, GAMMA),
    ('linear, defocus 1.1 px, vignetting 35 %, JPEG 90', Effects(**BASE, **DEFOCUS), 90,
     'linear'),
    ('all of these together', Effects(**BASE, **DEFOCUS, response=GAMMA), 90, GAMMA),
    ('all of these, a lighting gradient +-20 % and exposure 0.85',
     Effects(**BASE, **DEFOCUS, response=GAMMA, lighting=(0.2, 30.0), gain=0.85), 90, GAMMA),
)
BOARD_ARGS = ('9', '6', '0.08', '0.056')  # calibration_accuracy.BOARD


def scene_pairs(rig, effects, count=90, supersample=3, seed=0):
    """
    Return ``count`` rendered pairs [(left, right, {role: (exact left, exact right)})].

    The scene of ``bench.textured_sequence`` (same poses and noise seed), with ``effects``;
    the exact corners are undistorted pixels.
    """
    renderer = StereoRenderer(rig, supersample=supersample)
    facing = rot_y(np.radians(-22.5)) @ np.diag([1.0, -1.0, -1.0])  # between the cameras
    center = np.asarray(rig.workspace_center, float)
    rng = np.random.default_rng(seed)
    pairs = []
    for k in range(count):
        phase = 2.0 * np.pi * k / count
        moving = Marker(1, 0.1, exp_so3([0.0, 0.0, 0.3 * np.sin(phase)]) @ facing,
                        center + [0.05 * np.cos(phase), 0.12 + 0.05 * np.sin(phase), 0.0])
        still = Marker(2, 0.1, facing, center + [0.0, -0.12, 0.0])
        left, right, truth = renderer.render([moving, still], effects, rng=rng)
        exact = {role: (rig.left.undistort_pixels(truth[i][0]),
                        rig.right.undistort_pixels(truth[i][1]))
                 for role, i in ROLES.items() if i in truth and rig.left.in_image(
                     truth[i][0]).all() and rig.right.in_image(truth[i][1]).all()}
        pairs.append((left, right, exact))
    return pairs


def write_bag(path, rig, pairs, quality=0):
    """Write the pairs as a bag (raw images, or JPEG at ``quality``); return {stamp: exact}."""
    kind = 'sensor_msgs/msg/CompressedImage' if quality else 'sensor_msgs/msg/Image'
    suffix = 'image_raw/compressed' if quality else 'image_raw'
    truth = {}
    with BagWriter(path, compression='zstd',
                   custom_data={'vcs_ibvs.rig': RIG, 'vcs_ibvs.bag': 'camera_response'}) as w:
        for side in ('left', 'right'):
            w.add_topic(f'/stereo/{side}/{suffix}', kind)
            w.add_topic(f'/stereo/{side}/camera_info', 'sensor_msgs/msg/CameraInfo')
        for k, (left, right, exact) in enumerate(pairs):
            stamp = START_NS + k * PERIOD_NS
            for side, image, cam in (('left', left, rig.left), ('right', right, rig.right)):
                frame = f'{side}_camera_optical_frame'
                w.write(f'/stereo/{side}/camera_info', ros.camera_info_msg(cam, stamp, frame),
                        stamp)
                msg = (ros.array_to_compressed(image, stamp, frame, 'jpeg', quality) if quality
                       else ros.array_to_image(image, stamp, frame))
                w.write(f'/stereo/{side}/{suffix}', msg, stamp)
            truth[stamp] = exact
    return truth


def bag_process_command(bag, out, response):
    """Return the ``bag_process`` command line (a list) of one run."""
    return [bag, out, '--force', '--rig', config_path(RIG), '--camera-response', response,
            '--opencv-threads', '1']


def run_bag_process(bag, out, response):
    """Run ``bag_process`` on a bag; return {stamp: {role: (left (4, 2), right (4, 2))}}."""
    from vcs_ibvs.nodes import bag_process
    opts = bag_process.parse(bag_process_command(bag, out, response))
    bag_process.process_bag(opts, io.StringIO())
    reader = BagReader(out)
    found = {}
    for topic, msg_type, _, data in reader.messages():
        if topic.startswith('/vcs/features/'):
            msg = reader.deserialize(msg_type, data)
            found.setdefault(ros.to_ns(msg.header.stamp), {})[topic.rsplit('/', 1)[1]] = \
                ros.features_from_msg(msg)
    return found


def opencv_corners(bag, rig):
    """Return {stamp: {role: (left, right)}} of OpenCV's SUBPIX detector on a bag's images."""
    from vcs_ibvs.vision.bag_images import stereo_pairs
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    detector = cv2.aruco.ArucoDetector(
        cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50), params)
    out = {}
    for pair in stereo_pairs(bag):
        sides = []
        for image, cam in ((pair.left, rig.left), (pair.right, rig.right)):
            corners, ids, _ = detector.detectMarkers(image)
            sides.append({} if ids is None else {
                int(i): undistort(cam, c.reshape(4, 2)) for c, i in zip(corners, ids.ravel())})
        out[pair.stamp] = {role: (sides[0][i], sides[1][i]) for role, i in ROLES.items()
                           if i in sides[0] and i in sides[1]}
    return out


def errors(found, truth):
    """
    Return the accuracy of corners against the truth (both {stamp: {role: (left, right)}}).

    {'rms_px': per coordinate, 'rms_2d_px': per corner, 'radial_bias_px', 'max_px',
    'found', 'truth'}: over every marker in both images that both hold.
    """
    err, radial, expected = [], [], 0
    for stamp, roles in truth.items():
        for role, exact in roles.items():
            expected += 1
            got = found.get(stamp, {}).get(role)
            if got is None:
                continue
            for corners, ex in zip(got, exact):
                e = np.asarray(corners, float) - ex
                out = ex - ex.mean(axis=0)
                out /= np.linalg.norm(out, axis=1, keepdims=True)
                err.append(e)
                radial.append(np.sum(e * out, axis=1))
    nan = float('nan')
    if not err:
        return {'rms_px': nan, 'rms_2d_px': nan, 'radial_bias_px': nan, 'max_px': nan,
                'found': 0, 'truth': expected}
    e, r = np.concatenate(err), np.concatenate(radial)
    return {'rms_px': float(np.sqrt(np.mean(e ** 2))),
            'rms_2d_px': float(np.sqrt(np.mean(np.sum(e ** 2, axis=1)))),
            'radial_bias_px': float(r.mean()), 'max_px': float(np.abs(e).max()),
            'found': len(err) // 2, 'truth': expected}


def board_images(folder, rig, effects, quality, views=24, seed=1):
    """Write ``views`` ChArUco board pairs rendered with ``effects`` as JPEG (or PNG) files."""
    from vcs_ibvs.studies import calibration_accuracy as accuracy
    poses = accuracy.board_poses(rig, views, seed)
    renderer = StereoRenderer(rig, **accuracy.RENDERER)
    for side in ('left', 'right'):
        os.makedirs(os.path.join(folder, side), exist_ok=True)
    ext = '.jpg' if quality else '.png'
    flags = [cv2.IMWRITE_JPEG_QUALITY, int(quality)] if quality else []
    for name, left, right in accuracy.render_views(rig, poses, seed, effects=effects,
                                                   renderer=renderer):
        for side, image in (('left', left), ('right', right)):
            cv2.imwrite(os.path.join(folder, side, name + ext), image, flags)


def calibrate_command(folder, out):
    """Return the ``vcs_ibvs_calibrate`` command line (a list) of the board images."""
    return ['stereo', '--images', folder, '--board', *BOARD_ARGS, '--out', out,
            '--report', os.path.splitext(out)[0] + '.json']


def estimate_response(folder, rig_out):
    """Calibrate from the board images in ``folder``; return (exit code, printed lines)."""
    from vcs_ibvs.calibration.cli import main as calibrate_main
    text = io.StringIO()
    with contextlib.redirect_stdout(text), contextlib.redirect_stderr(text):
        code = calibrate_main(calibrate_command(folder, rig_out))
    return code, text.getvalue().splitlines()


def measure(pairs=90, views=24, supersample=3, keep=None, conditions=CONDITIONS, log=print):
    """Return [row dict] of every condition (module docstring); ``log`` gets progress lines."""
    camera = VirtualCompositeCamera.from_yaml(config_path(RIG))
    rig = camera.rig
    rows = []
    with tempfile.TemporaryDirectory(prefix='camera_response-') as tmp:
        work = keep or tmp
        os.makedirs(work, exist_ok=True)
        for k, (label, effects, quality, truth_response) in enumerate(conditions):
            t0 = time.perf_counter()
            bag = os.path.join(work, f'condition{k}')
            if os.path.exists(bag):
                import shutil
                shutil.rmtree(bag)
            truth = write_bag(bag, rig, scene_pairs(rig, effects, pairs, supersample), quality)
            row = {'images': label, 'effects': effects.describe(), 'jpeg': quality,
                   'true_response': truth_response, 'bag': bag, 'runs': {}}
            responses = {'linear': 'linear'}
            if truth_response != 'linear':
                responses['given'] = truth_response
                folder = os.path.join(work, f'boards{k}')
                board_images(folder, rig, effects, quality, views)
                rig_out = os.path.join(work, f'calibrated{k}.yaml')
                code, lines = estimate_response(folder, rig_out)
                row['calibration'] = {'command': ['vcs_ibvs_calibrate']
                                      + calibrate_command(folder, rig_out),
                                      'exit_code': code, 'lines': lines}
                if code == 0:
                    responses['estimated'] = f'rig:{rig_out}'
                    with open(os.path.splitext(rig_out)[0] + '.json', encoding='utf-8') as f:
                        report = json.load(f)
                    row['estimated_response'] = {s: report['camera_response'][s]['response']
                                                 for s in ('left', 'right')}
                    row['response_check'] = report['response_check']
            for name, spec in responses.items():
                out = os.path.join(work, f'condition{k}_{name}')
                found = run_bag_process(bag, out, spec)
                row['runs'][name] = {'command': ['bag_process']
                                     + bag_process_command(bag, out, spec),
                                     **errors(found, truth)}
            row['opencv_subpix'] = errors(opencv_corners(bag, rig), truth)
            row['seconds'] = time.perf_counter() - t0
            rows.append(row)
            log(f'{label}: {row["seconds"]:.0f} s')
    return rows


def _cell(run, key='rms_px', sign=False):
    if run is None or not np.isfinite(run[key]):
        return '-'
    return f'{run[key]:+.3f}' if sign else f'{run[key]:.3f}'


def table(rows):
    """Return the markdown table of :func:`measure`'s rows."""
    lines = ['| images | vcs_ibvs RMS, linear response | radial bias | RMS, response given | '
             'radial bias | RMS, response estimated | radial bias | OpenCV SUBPIX RMS | '
             'OpenCV radial bias | found (vcs_ibvs given / OpenCV) |', '|' + '---|' * 10]
    for row in rows:
        runs = row['runs']
        given = runs.get('given', runs['linear'])
        est = runs.get('estimated')
        cv = row['opencv_subpix']
        lines.append(
            f'| {row["images"]} | {_cell(runs["linear"])} | '
            f'{_cell(runs["linear"], "radial_bias_px", True)} | '
            f'{_cell(given)} | {_cell(given, "radial_bias_px", True)} | {_cell(est)} | '
            f'{_cell(est, "radial_bias_px", True)} | {_cell(cv)} | '
            f'{_cell(cv, "radial_bias_px", True)} | {given["found"]} / {cv["found"]} of '
            f'{cv["truth"]} |')
    return '\n'.join(lines)


def bench_figures(rig, pairs=90, rounds=7, supersample=2, threads=1):
    """
    Return the tracker's ms per pair with the response and linear, alternating in one run.

    The same scene rendered twice: linear (the bench's textured render, tracked with the
    linear response) and with gamma 2.2 (tracked with ``gamma:2.2``); each round tracks both
    with fresh trackers, taking turns pair by pair (so that the machine's load falls on both
    alike), and the round of the median ratio is reported. A third sequence, the linear
    images tracked with ``gamma:2.2``, is the mapping's own cost on identical images.
    """
    from vcs_ibvs.vision.tracker import StereoTracker
    linear_pairs = scene_pairs(rig, Effects(**BASE), pairs, supersample)
    sequences = {'linear': (linear_pairs, 'linear'),
                 GAMMA: (scene_pairs(rig, Effects(**BASE, response=GAMMA), pairs, supersample),
                         GAMMA),
                 'mapping': (linear_pairs, GAMMA)}
    names = list(sequences)
    times = {name: [] for name in names}
    found = {}
    with opencv_threads(threads):
        for _ in range(rounds):
            trackers = {name: StereoTracker(ROLES, camera_response=sequences[name][1])
                        for name in names}
            spent = dict.fromkeys(names, 0.0)
            found = dict.fromkeys(names, 0)
            for k in range(pairs):  # pair by pair, the order turning: load falls on all alike
                for j in range(len(names)):
                    name = names[(k + j) % len(names)]
                    left, right, _ = sequences[name][0][k]
                    t0 = time.perf_counter()
                    out = trackers[name].process(left, right, rig.left, rig.right)[0]
                    spent[name] += time.perf_counter() - t0
                    found[name] += len(out)
            for name in names:
                times[name].append(spent[name] / pairs)
    base = np.array(times['linear'])
    ratios = {name: np.array(times[name]) / base for name in (GAMMA, 'mapping')}
    median = {name: int(np.argsort(r)[len(r) // 2]) for name, r in ratios.items()}
    return {'pairs': pairs, 'rounds': rounds,
            'linear_ms_per_pair': float(base[median[GAMMA]] * 1e3),
            'response_ms_per_pair': float(times[GAMMA][median[GAMMA]] * 1e3),
            'ratio': float(ratios[GAMMA][median[GAMMA]]),
            'same_images_linear_ms_per_pair': float(base[median['mapping']] * 1e3),
            'same_images_with_response_ms_per_pair': float(
                times['mapping'][median['mapping']] * 1e3),
            'same_images_ratio': float(ratios['mapping'][median['mapping']]),
            'rounds_ms_per_pair': {k: [float(v * 1e3) for v in t] for k, t in times.items()},
            'features': found, 'opencv_threads': threads}


def print_bench(figures):
    """Print :func:`bench_figures` as ``make bench`` shows it."""
    f = figures
    print(f'camera response cost ({f["pairs"]} pairs, the textured render, {f["rounds"]} rounds '
          'taking turns pair by pair; the round of the median ratio): linear '
          f'{f["linear_ms_per_pair"]:.2f} ms per pair, the gamma 2.2 render with camera_response '
          f'gamma:2.2 {f["response_ms_per_pair"]:.2f} ms ({(f["ratio"] - 1) * 100:+.1f} %); the '
          f'linear images with gamma:2.2 {f["same_images_with_response_ms_per_pair"]:.2f} ms '
          f'against {f["same_images_linear_ms_per_pair"]:.2f} '
          f'({(f["same_images_ratio"] - 1) * 100:+.1f} %, the mapping alone)')


def main(argv=None):
    parser = ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument('--pairs', type=int, default=90, help='stereo pairs per condition')
    parser.add_argument('--views', type=int, default=24,
                        help='board views for the response estimate (<= 24)')
    parser.add_argument('--supersample', type=int, default=3, help='renderer supersampling')
    parser.add_argument('--keep', metavar='DIR', help='keep the bags and files in DIR')
    parser.add_argument('--json', help='write the figures to this JSON file')
    args = parser.parse_args(argv)
    cv2.setNumThreads(1)
    rows = measure(args.pairs, args.views, args.supersample, args.keep,
                   log=lambda line: print(line, flush=True))
    print(f'\n{args.pairs} pairs per condition (the verged rig, supersample {args.supersample}), '
          f'{args.views} board views for the estimate; RMS per coordinate (px), OpenCV '
          f'{cv2.__version__}')
    print(table(rows))
    for row in rows:
        if 'estimated_response' in row:
            est = row['estimated_response']
            check = row['response_check']
            print(f'{row["images"]}: estimated {est["left"]} / {est["right"]} (true '
                  f'{row["true_response"]}); board marker corners radial bias '
                  f'{check["left"]["radial_bias_px"]:+.3f} / '
                  f'{check["right"]["radial_bias_px"]:+.3f} px')
    print("\ncommands (the last row's):")
    last = rows[-1]
    if 'calibration' in last:
        print('  ' + ' '.join(last['calibration']['command']))
    for run in last['runs'].values():
        print('  ' + ' '.join(run['command']))
    if args.json:
        os.makedirs(os.path.dirname(os.path.abspath(args.json)), exist_ok=True)
        with open(args.json, 'w', encoding='utf-8') as f:
            json.dump(rows, f, indent=2)
        print(f'wrote {args.json}')


if __name__ == '__main__':
    main()
