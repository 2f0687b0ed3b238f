"""
Start poses of the study: a perturbed goal pose of the tool marker, reached by damped IK.

The goal is the tool marker's pose whose visual pose is the target's plus the scene's offset
(:func:`vcs_ibvs.sim.closed_loop.goal_pose`), and ``q_goal`` its joint angles on the branch of
the scene's start (damped least squares from ``initial_positions``). A start set draws a
translation (a random direction, a length in its band) and a rotation (a random axis, or the
marker's normal, an angle in its band) of that pose in the left camera frame; damped least
squares from ``q_goal`` turns it into joint angles. A draw is kept when the IK converged within
the joint limits, both markers lie inside both images with a margin, the tool marker faces both
cameras and the two markers' boxes do not overlap in either image; else the next draw of the
same generator is tried. Deterministic from (set, seed).
"""

from dataclasses import dataclass, replace
from functools import lru_cache

import numpy as np
from vcs_ibvs.arm.scene import load_scene
from vcs_ibvs.core.composite import VirtualCompositeCamera
from vcs_ibvs.core.rotations import exp_so3, log_so3
from vcs_ibvs.sim.closed_loop import goal_pose


@dataclass(frozen=True)
class StartSet:
    """Bands of a start set: translation (m) and rotation (deg); ``normal``: about z."""

    translation: tuple
    rotation_deg: tuple
    normal: bool = False


START_SETS = {
    'S1': StartSet((0.05, 0.3), (5.0, 45.0)),            # up to 0.3 m / 45 deg
    'S2': StartSet((0.3, 0.5), (45.0, 90.0)),            # up to 0.5 m / 90 deg
    'S3': StartSet((0.0, 0.1), (120.0, 170.0), True),    # >= 120 deg about the marker normal
}
MARGIN_PX = 20.0          # corners at least this far inside both images
FACING_DEG = 70.0         # the tool marker's normal within this of both lines of sight
JOINT_MARGIN = 0.1        # rad inside the position limits
DRAWS = 200


def solve_ik(robot, q0, R, p, iterations=300, damping=0.05, step=0.2):
    """
    Return (q, converged): damped least squares from ``q0`` to the marker pose (R, p) (base).

    dq = J^T (J J^T + damping^2 I)^-1 e, e = [p - p(q), log(R R(q)^T)], each step at most
    ``step`` (rad) at any joint; converged within 0.1 mm and 0.01 deg.
    """
    q = np.array(q0, float)
    for _ in range(iterations):
        R_q, p_q = robot.marker_pose(q)
        e = np.concatenate([p - p_q, log_so3(R @ R_q.T)])
        if np.linalg.norm(e[:3]) < 1e-4 and np.linalg.norm(e[3:]) < np.radians(0.01):
            return q, True
        J = robot.jacobian(q)
        dq = J.T @ np.linalg.solve(J @ J.T + damping ** 2 * np.eye(6), e)
        biggest = np.abs(dq).max()
        q = q + (dq * step / biggest if biggest > step else dq)
    return q, False


class StartPoses:
    """The start poses of one scene: ``q_goal`` once, then one start per (set, seed)."""

    def __init__(self, scene=None):
        self.scene = scene or load_scene()
        self.camera = VirtualCompositeCamera.from_yaml(self.scene.rig_file)
        self.robot = self.scene.robot()
        self.goal = goal_pose(self.camera, self.scene.target_marker(0.0),
                              self.scene.desired_offset_px)
        q, ok = solve_ik(self.robot, self.scene.initial_positions, *self._in_base(*self.goal))
        if not ok:
            raise RuntimeError('no IK solution for the goal pose')
        self.q_goal = q

    def _in_base(self, R, t):
        s = self.scene
        return s.base_R.T @ R, s.base_R.T @ (t - s.base_t)

    def draw(self, rng, start_set):
        """Return the marker pose (R, t; left frame) of one draw from a start set."""
        R_g, t_g = self.goal
        direction = rng.normal(size=3)
        d = direction / np.linalg.norm(direction) * rng.uniform(*start_set.translation)
        angle = np.radians(rng.uniform(*start_set.rotation_deg))
        if start_set.normal:
            R = R_g @ exp_so3(np.array([0.0, 0.0, angle * rng.choice((-1.0, 1.0))]))
        else:
            axis = rng.normal(size=3)
            R = exp_so3(axis / np.linalg.norm(axis) * angle) @ R_g
        return R, t_g + d

    def feasible(self, q):
        """Return whether joint angles ``q`` make a usable start (limits, images, facing)."""
        robot, scene, rig = self.robot, self.scene, self.camera.rig
        if np.any(q < robot.lower + JOINT_MARGIN) or np.any(q > robot.upper - JOINT_MARGIN):
            return False
        tool = scene.end_effector_marker(robot, q)
        boxes = []
        for marker in (tool, scene.target_marker(0.0)):
            pts = marker.corners()
            uv = (rig.left.project(pts), rig.right.project(rig.to_right(pts)))
            for cam, x in zip((rig.left, rig.right), uv):
                if not cam.in_image(x, MARGIN_PX).all():
                    return False
            boxes.append([(x.min(axis=0), x.max(axis=0)) for x in uv])
        for (lo_a, hi_a), (lo_b, hi_b) in zip(*boxes):
            if np.all(lo_a <= hi_b) and np.all(lo_b <= hi_a):
                return False
        normal = tool.R[:, 2]
        for centre in (np.zeros(3), rig.t_lr):
            sight = centre - tool.t
            if normal @ sight < np.cos(np.radians(FACING_DEG)) * np.linalg.norm(sight):
                return False
        return True

    def start(self, set_name, seed):
        """Return the start joint angles of a set's draw for ``seed`` (deterministic)."""
        start_set = START_SETS[set_name]
        rng = np.random.default_rng([seed, list(START_SETS).index(set_name)])
        for _ in range(DRAWS):
            R, t = self.draw(rng, start_set)
            q, ok = solve_ik(self.robot, self.q_goal, *self._in_base(R, t))
            if ok and self.feasible(q):
                return q
        raise RuntimeError(f'no feasible start in {DRAWS} draws of {set_name} (seed {seed})')


@lru_cache(maxsize=1)
def _poses():
    return StartPoses()


@lru_cache(maxsize=256)
def start_positions(set_name, seed):
    """Return the start joint angles of the shipped scene (cached per process)."""
    return tuple(_poses().start(set_name, seed))


def scene_from(set_name, seed):
    """Return the shipped scene starting at a set's draw for ``seed``."""
    scene = _poses().scene
    return replace(scene, initial_positions=np.array(start_positions(set_name, seed)))
