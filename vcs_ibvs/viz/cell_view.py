"""
What every viewer of the cell shows, from the pipeline's messages: the viewers only convert it.

:class:`CellView` keeps the state a viewer draws (each marker as measured and as it truly is,
the goal, the tracker's windows) and computes the time series; the Foxglove server
(``nodes/foxglove_view.py``) and the RViz markers (``nodes/rviz_scene.py``) turn it into their
messages, the doc's snapshot (``viz/snapshot.py``) into a PNG.
"""

from dataclasses import dataclass, field

import numpy as np
from vcs_ibvs import topics
from vcs_ibvs.arm.ur5 import JOINT_NAMES
from vcs_ibvs.core.camera import camera_info_key, PinholeCamera
from vcs_ibvs.core.composite import VirtualCompositeCamera
from vcs_ibvs.core.marker import Marker
from vcs_ibvs.core.rotations import log_so3
from vcs_ibvs.io import ros
from vcs_ibvs.viz import geometry

STAGES = (  # (status topic, figure): each stage's latency, image stamp to its output
    (topics.CAMERA_SIM_STATUS, 'publish_latency_ms'),
    (topics.TRACKER_STATUS, 'features_latency_ms'),
    (topics.COMPOSITE_STATUS, 'pose_latency_ms'),
    (topics.CONTROLLER_STATUS, 'visual_latency_ms'))
CONTROLLER_FIGURES = ('state', 'reason', 'enabled', 'condition', 'position_error_px',
                      'orientation_error_deg')
TEXT_FIGURES = ('state', 'reason', 'enabled')


@dataclass
class Overlay:
    """
    What is drawn on one camera's image, in its raw (distorted) pixels.

    ``corners``: {role: (4, 2)} as tracked, ArUco order; ``windows``: {role: (x0, y0, x1,
    y1)} the tracker's search box for the next image; ``goal``: (4, 2) of the end effector's
    marker at its goal, or None; ``labels``: {role: text}.
    """

    corners: dict = field(default_factory=dict)
    windows: dict = field(default_factory=dict)
    goal: np.ndarray = None
    labels: dict = field(default_factory=dict)


class FeaturePairs:
    """
    Group feature messages by stamp: one stereo pair's roles together, oldest pair first.

    A pair is complete when every role came, or when a newer pair began (a role not seen in
    that pair: not in both images).
    """

    def __init__(self, roles=topics.ROLES):
        self.roles = tuple(roles)
        self.pending = {}  # stamp ns: {role: message}

    def add(self, role, msg):
        """Take a feature message; return [(stamp ns, {role: message})] of completed pairs."""
        self.pending.setdefault(ros.to_ns(msg.header.stamp), {})[role] = msg
        done = []
        for stamp in sorted(self.pending):
            if len(self.pending[stamp]) < len(self.roles) and stamp == max(self.pending):
                break
            done.append((stamp, self.pending.pop(stamp)))
        return done


def _number(text):
    try:
        return float(text)
    except (TypeError, ValueError):
        return None


class CellView:
    """
    The viewer's state of the cell, from the pipeline's messages.

    ``scene`` gives the rig, the robot base in the left camera and the tool marker;
    ``offset_px`` the controller's desired offset (None: no goal is drawn, no visual error).
    """

    def __init__(self, scene, offset_px=None):
        self.scene = scene
        self.camera = VirtualCompositeCamera.from_yaml(scene.rig_file)
        self.rig = self.camera.rig
        self.offset_px = None if offset_px is None else np.asarray(offset_px, float)
        self.goals = None if offset_px is None else geometry.GoalPoses(self.camera,
                                                                       self.offset_px)
        self.sides = {'end_effector': scene.end_effector_side,
                      'target': scene.target_side or scene.end_effector_side}
        self.ids = {'end_effector': scene.end_effector_id, 'target': scene.target_id}
        self.model = scene.robot()
        self.links = geometry.RobotLinks(self.model)
        self.left_in_base = geometry.Pose(scene.base_R, scene.base_t).inverse()
        self.right_in_left = geometry.Pose(self.rig.R_lr, self.rig.t_lr)
        self.previous_raw = {side: {} for side in topics.SIDES}
        self.cameras = {}    # side: PinholeCamera of its camera_info (else the rig file's)
        self.camera_keys = {}
        self.measured = {}   # role: geometry.Pose (left frame) of its last features
        self.truth = {}      # role: geometry.Pose (left frame) from the ground truth
        self.goal = None     # (4, 3) left frame
        self.goal_px = None  # the goal in both images: (2, 4, 2) raw pixels

    def features(self, by_role, measure=True):
        """
        Return {side: Overlay} of one stereo pair's undistorted corners {role: (left, right)}.

        Also keeps each marker's measured pose and the goal (from the measured target);
        ``measure`` False keeps the last ones (a viewer measures at its scene's rate).
        """
        if measure:
            self._measure(by_role)
        goal_px = self.goal_px
        out = {}
        for k, side in enumerate(topics.SIDES):
            cam = self.cameras.get(side) or (self.rig.left if side == 'left' else self.rig.right)
            raw = {r: cam.distort_pixels(pair[k]) for r, pair in by_role.items()}
            windows = geometry.tracking_windows(self.previous_raw[side], raw)
            self.previous_raw[side] = raw
            out[side] = Overlay(raw, windows, None if goal_px is None else goal_px[k],
                                {r: f'{r} (id {self.ids[r]})' for r in raw})
        return out

    def _measure(self, by_role):
        """Keep each marker's pose triangulated from its corners, and the goal."""
        for role, (left, right) in by_role.items():
            try:
                self.measured[role] = geometry.measured_marker(self.rig, left, right,
                                                               self.sides[role])
            except ValueError:
                self.measured.pop(role, None)
        self.goal = None
        if self.goals is not None and 'target' in self.measured:
            try:
                self.goal = geometry.goal_corners(self.camera, self.goals,
                                                  self.measured['target'],
                                                  self.sides['end_effector'])
            except (ValueError, np.linalg.LinAlgError):
                self.goal = None
        self.goal_px = None if self.goal is None else geometry.image_points(self.rig, self.goal)

    def feature_messages(self, by_role, measure=True):
        """Return :meth:`features` of feature messages {role: PolygonStamped}."""
        return self.features({r: ros.features_from_msg(m) for r, m in by_role.items()},
                             measure)

    def camera_info(self, side, msg):
        """
        Take a camera's CameraInfo: the features are distorted with its K and distortion.

        The tracker undistorts with camera_info's own, so they are the ones that put the
        corners back on the raw image; ValueError if it is not a calibrated camera.
        """
        key = camera_info_key(msg)
        if self.camera_keys.get(side) != key:  # the same info every frame: built once
            self.cameras[side] = PinholeCamera.from_camera_info(msg)
            self.camera_keys[side] = key

    def ground_truth(self, role, msg):
        """Keep a marker's true pose (``/vcs/ground_truth/<role>``: from 0_w, left axes)."""
        t, R = ros.pose_from_msg(msg)
        self.truth[role] = geometry.Pose(R, t + self.camera.origin_in_left)

    def frames(self, q):
        """Return [(parent, child, Pose)]: the cameras, and the links at joint positions q."""
        out = [('base_link', 'left_camera_optical_frame', self.left_in_base),
               ('left_camera_optical_frame', 'right_camera_optical_frame', self.right_in_left)]
        if q is not None:
            out += [('base_link', name, p) for name, p in self.links.poses(q).items()
                    if name != 'base_link']
        return out

    def in_base(self, pose):
        """Return a left-frame :class:`geometry.Pose` in ``base_link``."""
        return self.left_in_base.compose(pose)

    def marker_corners(self, role, pose):
        """Return the (4, 3) corners of a role's marker at a pose (in the pose's frame)."""
        return Marker(0, self.sides[role], pose.R, pose.t).corners()

    def visual_error(self, ee, target):
        """Return the visual error series of two visual pose messages (None without offset)."""
        if self.offset_px is None:
            return None
        (X, R), (X_t, R_t) = ros.pose_from_msg(ee), ros.pose_from_msg(target)
        dX = X - X_t - self.offset_px
        w = np.degrees(log_so3(R @ R_t.T))
        return {'position_px': dict(zip(('u_l', 'v_l', 'u_rv'), map(float, dX))),
                'rotation_deg': dict(zip('xyz', map(float, w))),
                'position_norm_px': float(np.linalg.norm(dX)),
                'rotation_angle_deg': float(np.linalg.norm(w))}

    @staticmethod
    def joints(state, reference):
        """Return the joint series: speeds (joint states) and references, by UR joint name."""
        out = {}
        if state is not None:
            _, dq = ros.joint_state_arrays(state, JOINT_NAMES)
            out['velocity'] = dict(zip(JOINT_NAMES, map(float, dq)))
        if reference is not None:
            _, dq_r, _ = ros.joint_reference_from_msg(reference, JOINT_NAMES)
            out['reference'] = dict(zip(JOINT_NAMES, map(float, dq_r)))
            out['hold'] = ros.reference_is_hold(reference)
        return out

    @staticmethod
    def latency(statuses):
        """Return each stage's latency median and p99 (ms) from the last status of each."""
        out = {}
        for topic, figure in STAGES:
            if topic in statuses:
                v = ros.diagnostic_values(statuses[topic])
                values = {end: _number(v.get(f'{figure}_{end}')) for end in ('median', 'p99')}
                out[figure] = {k: x for k, x in values.items() if x is not None and
                               np.isfinite(x)}
        return out

    @staticmethod
    def controller(status):
        """Return the controller's state and figures of its status."""
        v = ros.diagnostic_values(status)
        return {k: (v.get(k, '') if k in TEXT_FIGURES else _number(v.get(k)))
                for k in CONTROLLER_FIGURES if k in v}
