"""
Kinematic simulation of Sec. IV-A: free-flying markers driven by a law's twist, fixed step.

A marker pose (R, t) lives in 0_w, t its center; a law returns [v, w] (v of the center, w in
0_w) and the pose is integrated exactly over one step: t += v dt, R = exp(w dt) R. Many trials
run at once as a batch (one law call per step for all of them); a trial that ends drops out.

Outcome classes (per trial):
- ``converged``: position error < 1 mm and orientation error < 0.5 deg (defaults);
- ``stalled``: not converged, yet the twist has been near zero for ``stall_time``: both
  |v| / position error and |w| / orientation error below ``stall_rate`` (a local minimum);
- ``diverged``: the position error grew beyond twice the initial one plus 0.3 m;
- ``fov``: a corner left an image or passed behind a camera;
- ``singular``: the law refused the geometry (a principal plane of the virtual camera, a
  Jacobian above its condition-number limit, a degenerate marker image);
- ``timeout``: none of these within ``t_max`` (still moving: slow or wandering).
"""

from dataclasses import dataclass, field
import math

import numpy as np
from vcs_ibvs.core.laws import select, StereoObservation
from vcs_ibvs.core.rotations import exp_so3, log_so3, rotation_angle

OUTCOMES = ('converged', 'stalled', 'timeout', 'diverged', 'fov', 'singular')
POSITION_TOLERANCE = 1e-3  # metres
ROTATION_TOLERANCE = math.radians(0.5)


@dataclass
class Settings:
    """Step, horizon, success tolerances and the stall/divergence criteria."""

    dt: float = 0.02
    t_max: float = 10.0
    tolerance: tuple = (POSITION_TOLERANCE, ROTATION_TOLERANCE)
    stall_rate: float = 0.01  # 1/s: |v| / position error below this counts as no progress
    stall_time: float = 1.0   # s
    pixel_noise: float = 0.0  # px, Gaussian on every corner of the current images
    min_depth: float = 0.05   # m in front of each real camera
    stop_on_convergence: bool = True


@dataclass
class BatchResult:
    """Per-trial results of :func:`simulate`, arrays of length B."""

    outcome: np.ndarray
    t_end: np.ndarray
    t_converged: np.ndarray
    position_error: np.ndarray
    rotation_error: np.ndarray
    image_error: np.ndarray
    law_error: np.ndarray
    control_norm: np.ndarray
    reason: list
    history: dict = field(default_factory=dict)


def finite_or_none(x, digits=None):
    """Return float(x) (rounded to ``digits`` significant digits), or None if not finite."""
    if x is None or not np.isfinite(x):
        return None
    return float(f'{x:.{digits}g}') if digits else float(x)


def corners_of(model, R, t):
    """Return marker corners (..., 4, 3) in 0_w of poses R (..., 3, 3), t (..., 3)."""
    return np.einsum('...ij,kj->...ki', R, model) + t[..., None, :]


def observe(rig, origin_in_left, corners_0w):
    """Return the :class:`StereoObservation` (undistorted pixels) of 3-D corners in 0_w."""
    uv_l, uv_r = rig.project(corners_0w + origin_in_left, distort=False)
    return StereoObservation(uv_l, uv_r)


def visibility(rig, origin_in_left, corners_0w, min_depth, margin_px=0.0):
    """
    Return a mask (...) of markers whose corners are in front of both cameras and in view.

    ``margin_px`` keeps the corners that far inside both images.
    """
    p_left = corners_0w + origin_in_left
    p_right = rig.to_right(p_left)
    ok = (p_left[..., 2].min(axis=-1) > min_depth) & (p_right[..., 2].min(axis=-1) > min_depth)
    if ok.any():
        uv_l, uv_r = rig.project(p_left[ok])
        inside = np.zeros(ok.shape, bool)
        inside[ok] = np.logical_and(*(
            cam.in_image(uv.reshape(-1, 2), margin_px).reshape(uv.shape[:-1]).all(-1)
            for cam, uv in ((rig.left, uv_l), (rig.right, uv_r))))
        ok &= inside
    return ok


def batch_call(fn, n):
    """
    Return (result of fn on the entries that work, {failing entry: reason}) for n entries.

    ``fn(index)`` runs a law on the batch entries ``index``. The batch is tried whole; when
    the law refuses it, it is split in halves until each failing entry is found, so a rare
    singular trial costs O(log n) extra calls instead of n single ones.
    """
    failed = _failures(fn, np.arange(n))
    good = np.setdiff1d(np.arange(n), list(failed))
    return (fn(good) if len(good) else None), failed


def _failures(fn, index):
    try:
        fn(index)
        return {}
    except (ValueError, np.linalg.LinAlgError) as exc:
        if len(index) == 1:
            return {int(index[0]): str(exc)}
    half = len(index) // 2
    return {**_failures(fn, index[:half]), **_failures(fn, index[half:])}


def simulate(law, rig, origin_in_left, model, starts, goals, settings=Settings(), rng=None,
             record=False):
    """
    Servo B markers from ``starts`` to ``goals`` ((R (B, 3, 3), t (B, 3)) in 0_w) at once.

    The cameras are ``rig``; the law may hold another model of them (a miscalibrated copy,
    say). ``settings.pixel_noise`` adds Gaussian noise (``rng``) to the current images the
    law sees; the goal images stay clean (a desired view is typically averaged). ``record``
    keeps every step's errors and twists (for plots) in ``history``, for small batches.
    """
    rng = rng or np.random.default_rng(0)
    R = np.array(starts[0], float)
    t = np.array(starts[1], float)
    R_goal, t_goal = np.asarray(goals[0], float), np.asarray(goals[1], float)
    B = len(t)
    goal_obs = observe(rig, origin_in_left, corners_of(model, R_goal, t_goal))
    res = BatchResult(outcome=np.full(B, 'timeout', dtype=object), t_end=np.full(B, np.nan),
                      t_converged=np.full(B, np.nan),
                      position_error=np.linalg.norm(t - t_goal, axis=1),
                      rotation_error=rotation_angle(R @ np.swapaxes(R_goal, -1, -2)),
                      image_error=np.full(B, np.nan),
                      law_error=np.full(B, np.nan), control_norm=np.full(B, np.nan),
                      reason=[''] * B)
    desired_all, failed = batch_call(lambda i: law.measure(select(goal_obs, i)), B)
    for i, reason in failed.items():  # the law cannot measure these goals at all
        res.outcome[i], res.reason[i], res.t_end[i] = 'singular', 'goal: ' + reason, 0.0
    slot = np.full(B, -1)
    slot[np.setdiff1d(np.arange(B), list(failed))] = np.arange(B - len(failed))
    initial_error = res.position_error.copy()
    still = np.zeros(B)
    active = np.flatnonzero(slot >= 0)
    steps = int(round(settings.t_max / settings.dt))
    hist = {k: [] for k in ('t', 'cartesian_error', 'image_error', 'law_error',
                            'twist')} if record else None
    for k in range(steps + 1):
        now = k * settings.dt
        a = active
        pos_err = np.linalg.norm(t[a] - t_goal[a], axis=1)
        rot_err = rotation_angle(R[a] @ np.swapaxes(R_goal[a], -1, -2))
        res.position_error[a], res.rotation_error[a], res.t_end[a] = pos_err, rot_err, now
        corners = corners_of(model, R[a], t[a])
        done = np.zeros(len(a), bool)
        conv = (pos_err < settings.tolerance[0]) & (rot_err < settings.tolerance[1])
        first = conv & np.isnan(res.t_converged[a])
        res.t_converged[a[first]] = now
        if settings.stop_on_convergence:
            _end(res, a, conv & ~done, 'converged', done)
        _end(res, a, pos_err > 2 * initial_error[a] + 0.3, 'diverged', done)
        _end(res, a, ~visibility(rig, origin_in_left, corners, settings.min_depth) & ~done,
             'fov', done)
        keep = ~done
        a, corners = a[keep], corners[keep]
        if len(a):
            obs = observe(rig, origin_in_left, corners)
            res.image_error[a] = _image_error(obs, select(goal_obs, a))
            seen = _noisy(obs, settings.pixel_noise, rng)
            u, failed = batch_call(
                lambda i: law.command(select(seen, i), select(desired_all, slot[a[i]])), len(a))
            bad = np.zeros(len(a), bool)
            for i, reason in failed.items():
                bad[i] = True
                res.reason[a[i]] = reason
            res.outcome[a[bad]] = 'singular'
            a = a[~bad]
        if record and len(a):
            hist['t'].append(now)
            hist['cartesian_error'].append(np.concatenate(
                [t[a] - t_goal[a], log_so3(R[a] @ np.swapaxes(R_goal[a], -1, -2))], axis=-1))
            hist['image_error'].append(res.image_error[a].copy())
            hist['law_error'].append(np.array(law.last_error, float))
            hist['twist'].append(u.copy())
        if len(a):
            res.law_error[a] = np.linalg.norm(np.atleast_2d(law.last_error), axis=-1)
            res.control_norm[a] = np.linalg.norm(u, axis=1)
            scale_p = np.maximum(res.position_error[a], settings.tolerance[0])
            scale_r = np.maximum(res.rotation_error[a], settings.tolerance[1])
            slow = ((np.linalg.norm(u[:, :3], axis=1) < settings.stall_rate * scale_p)
                    & (np.linalg.norm(u[:, 3:], axis=1) < settings.stall_rate * scale_r)
                    & np.isnan(res.t_converged[a]))
            still[a] = np.where(slow, still[a] + settings.dt, 0.0)
            stalled = still[a] >= settings.stall_time
            res.outcome[a[stalled]] = 'stalled'
            move = ~stalled
            a, u = a[move], u[move]
            t[a] += u[:, :3] * settings.dt
            R[a] = exp_so3(u[:, 3:] * settings.dt) @ R[a]
        active = a
        if not len(active):
            break
    if record:
        res.history = {k: np.array(v) if k == 't' else v for k, v in hist.items()}
    return res


def _end(res, a, mask, outcome, done):
    """Mark the active trials ``a[mask]`` as ended with ``outcome``."""
    res.outcome[a[mask]] = outcome
    done |= mask


def _noisy(obs, sigma, rng):
    if not sigma:
        return obs
    return StereoObservation(obs.left + rng.normal(0.0, sigma, obs.left.shape),
                             obs.right + rng.normal(0.0, sigma, obs.right.shape))


def _image_error(obs, goal):
    """Return the RMS corner error in pixels over both images, (B,)."""
    d = np.concatenate([obs.left - goal.left, obs.right - goal.right], axis=-2)
    return np.sqrt(np.mean(np.sum(d * d, axis=-1), axis=-1))
