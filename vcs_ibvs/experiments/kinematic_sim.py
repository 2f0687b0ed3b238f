"""
Kinematic simulation of Sec. IV-A: a free-flying marker driven by a law's twist, fixed step.

The marker pose (R, t) lives in 0_w, t its center; a law returns [v, w] (v of the center,
w in 0_w) and the pose is integrated exactly for one step: t += v dt, R = exp(w dt) R.
"""

from dataclasses import dataclass, field
import math

import numpy as np
from vcs_ibvs.core.laws import StereoObservation
from vcs_ibvs.core.rotations import exp_so3, rotation_angle


def observe(rig, origin_in_left, corners_0w):
    """Return the :class:`StereoObservation` (undistorted pixels) of 3-D corners in 0_w."""
    uv_l, uv_r = rig.project(corners_0w + origin_in_left, distort=False)
    return StereoObservation(uv_l, uv_r)


def in_view(rig, observation):
    """Return True when all corners lie inside both images."""
    return bool(rig.left.in_image(observation.left).all()
                and rig.right.in_image(observation.right).all())


@dataclass
class Run:
    """The samples of one simulated servo run."""

    t: list = field(default_factory=list)
    twist: list = field(default_factory=list)
    position_error: list = field(default_factory=list)
    rotation_error: list = field(default_factory=list)
    feature_error: list = field(default_factory=list)
    outcome: str = 'running'
    reason: str = ''


POSITION_TOLERANCE = 1e-3  # metres
ROTATION_TOLERANCE = math.radians(0.5)


def run_servo(law, rig, origin_in_left, model, start, goal, dt=0.01, t_max=10.0,
              tolerance=(POSITION_TOLERANCE, ROTATION_TOLERANCE)):
    """
    Servo the marker from ``start`` to ``goal`` ((R, t) in 0_w) with ``law``; return a Run.

    The law's desired observation is the goal's images. The run ends 'converged' once the
    Cartesian errors are within ``tolerance`` (metres, radians; None runs to ``t_max``),
    'fov' when a corner leaves an image, 'singular' when the geometry or the law's
    Jacobian turns singular, and 'timeout' at ``t_max``.
    """
    R, t = np.array(start[0], float), np.array(start[1], float)
    R_goal, t_goal = goal
    law.set_desired(observe(rig, origin_in_left, model @ R_goal.T + t_goal))
    run = Run()
    for k in range(int(round(t_max / dt)) + 1):
        obs = observe(rig, origin_in_left, model @ R.T + t)
        run.t.append(k * dt)
        run.position_error.append(float(np.linalg.norm(t - t_goal)))
        run.rotation_error.append(float(rotation_angle(R @ R_goal.T)))
        if tolerance and (run.position_error[-1] < tolerance[0]
                          and run.rotation_error[-1] < tolerance[1]):
            run.outcome = 'converged'
            break
        if not in_view(rig, obs):
            run.outcome, run.reason = 'fov', 'a corner left an image'
            break
        try:
            u = law.command(obs)
        except (ValueError, np.linalg.LinAlgError) as exc:
            run.outcome, run.reason = 'singular', str(exc)
            break
        run.twist.append(u)
        run.feature_error.append(float(np.linalg.norm(law.last_error)))
        t = t + u[:3] * dt
        R = exp_so3(u[3:] * dt) @ R
    else:
        run.outcome = 'timeout'
    return run
