"""
A trial's figures from its :class:`vcs_ibvs.sim.closed_loop.LoopLog`.

Success in visual space: inside 1 px and 0.5 deg at the end and from convergence on (the
summary's ``converged_s`` is finite). Success in Cartesian space: the tool marker within
:data:`CARTESIAN_MM` and :data:`CARTESIAN_DEG` of its true goal over the last second. The rest:
final errors, max joint speed, the share of visual ticks not servoing (waiting, holding), the
share of joint-loop steps with the reference at the velocity limit, the command's total
variation per second and the share and RMS of its power above 10 Hz over the last 3 s
(chattering; N m in torque mode, rad/s in velocity mode), the marker's path over its
straight line, its retreat from the cameras beyond the start and the goal, the share of frames
without the tool marker.
"""

import math

import numpy as np
from vcs_ibvs.sim.closed_loop import summary

CARTESIAN_MM = 3.0
CARTESIAN_DEG = 0.5
LAST_S = 1.0              # the Cartesian success window
CHATTER_S = 3.0           # the chattering window
CHATTER_HZ = 10.0
METRICS = ('success', 'success_cartesian', 'converged_s', 'final_px', 'final_deg',
           'final_mm', 'final_cartesian_deg', 'initial_px', 'initial_deg', 'initial_mm',
           'max_joint_speed', 'not_servoing_share', 'limit_share', 'command_tv',
           'chatter_share', 'chatter_rms', 'path_ratio', 'retreat_mm', 'fov_loss_share')


def high_frequency(values, rate_hz, cutoff_hz=CHATTER_HZ):
    """
    Return (share, rms) of the signals' power above ``cutoff_hz``, their means removed.

    ``share``: of the power of all frequencies but 0 (0 for constant signals); ``rms``: the
    RMS over time of the part above the cutoff, summed over the signals (Parseval).
    """
    x = np.asarray(values, float)
    if x.shape[0] < 8:
        return math.nan, math.nan
    n = x.shape[0]
    x = x - x.mean(axis=0)
    power = np.abs(np.fft.rfft(x, axis=0)) ** 2
    power[1:(n + 1) // 2] *= 2.0  # the one-sided spectrum's other half
    freq = np.fft.rfftfreq(n, 1.0 / rate_hz)
    total, high = power[1:].sum(), power[freq > cutoff_hz].sum()
    return (float(high / total) if total > 0 else 0.0), float(np.sqrt(high) / n)


def trial_metrics(log, max_velocity=1.0):
    """Return {metric: value} of a finished run (:data:`METRICS`, in that order)."""
    s = summary(log)
    cart = log.cartesian_error
    mm = np.linalg.norm(cart[:, :3], axis=1) * 1e3
    deg = np.degrees(np.linalg.norm(cart[:, 3:], axis=1))
    last = log.frame_t >= log.frame_t[-1] - LAST_S
    rate = 1.0 / np.median(np.diff(log.t))
    window = log.t >= log.t[-1] - CHATTER_S
    command = log.command
    seconds = log.t[-1] - log.t[0]
    path = np.linalg.norm(np.diff(cart[:, :3], axis=0), axis=1).sum()
    straight = np.linalg.norm(cart[0, :3] - cart[-1, :3])
    depth = cart[:, 2]  # the marker's depth less the goal's (left camera z)
    at_limit = np.abs(log.reference).max(axis=1) >= 0.99 * max_velocity
    chatter_share, chatter_rms = high_frequency(command[window], rate)
    values = {
        'success': bool(math.isfinite(s['converged_s'])),
        'success_cartesian': bool(np.all(mm[last] < CARTESIAN_MM)
                                  and np.all(deg[last] < CARTESIAN_DEG)),
        'converged_s': s['converged_s'],
        'final_px': s['final_position_px'], 'final_deg': s['final_orientation_deg'],
        'final_mm': float(mm[-1]), 'final_cartesian_deg': float(deg[-1]),
        'initial_px': s['initial_position_px'], 'initial_deg': s['initial_orientation_deg'],
        'initial_mm': float(mm[0]),
        'max_joint_speed': s['max_joint_speed'],
        'not_servoing_share': 1.0 - s['servoing_fraction'],
        'limit_share': float(at_limit.mean()),
        'command_tv': float(np.abs(np.diff(command, axis=0)).sum() / seconds),
        'chatter_share': chatter_share, 'chatter_rms': chatter_rms,
        'path_ratio': float(path / straight) if straight > 1e-4 else math.nan,
        'retreat_mm': float(max(0.0, depth.max() - max(depth[0], 0.0)) * 1e3),
        'fov_loss_share': float(1.0 - log.detected[:, 0].mean()),
    }
    return {k: values[k] for k in METRICS}
