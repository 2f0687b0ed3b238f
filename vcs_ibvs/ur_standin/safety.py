"""
The stand-in's safety limits: joint and tool speeds, their accuracy, the trajectory limiter.

Their sources, and which of UR's two layers the stand-in models: the docstring of
:mod:`vcs_ibvs.ur_standin.ur_controller_sim`.
"""

from dataclasses import dataclass
import math

import numpy as np

# Safety limits (sources in ur_controller_sim's docstring): UR5 and UR5e joints 180 deg/s;
# tool speed 1.5 m/s; the accuracies of the joint and tool speed limits; the tool speed the
# trajectory limiter keeps below the limit (UR's "general speed tolerance").
JOINT_SPEED_LIMIT = math.radians(180.0)
TCP_SPEED_LIMIT = 1.5
JOINT_SPEED_TOLERANCE = math.radians(1.15)
TCP_SPEED_TOLERANCE = 0.05
TCP_SPEED_MARGIN = 0.15
# the motions the trajectory limiter (speed slider, slowing to the limits) acts on
LIMITED_MOTIONS = {'movej': ('move',), 'all': ('move', 'speed', 'servo')}


@dataclass(frozen=True)
class SafetyLimits:
    """
    Joint speed limits (rad/s, six) and the tool speed limit (m/s, at the flange).

    A speed trips the limit once it exceeds it by more than the tolerance; the trajectory
    limiter keeps its motions ``tolerance`` (joints) or ``tcp_margin`` (tool) below it.
    """

    joint_speed: tuple = (JOINT_SPEED_LIMIT,) * 6
    tcp_speed: float = TCP_SPEED_LIMIT
    joint_tolerance: float = JOINT_SPEED_TOLERANCE
    tcp_tolerance: float = TCP_SPEED_TOLERANCE
    tcp_margin: float = TCP_SPEED_MARGIN

    def __post_init__(self):
        joint = tuple(float(v) for v in self.joint_speed)
        if len(joint) != 6:
            raise ValueError(f'joint speed limits need 6 values, got {self.joint_speed!r}')
        for v in joint:  # a UR accepts no limit below the tolerance (and none off)
            if not (math.isfinite(v) and v > self.joint_tolerance):
                raise ValueError(f'joint speed limit {math.degrees(v):g} deg/s is not above the '
                                 f'tolerance {math.degrees(self.joint_tolerance):g} deg/s')
        floor = max(self.tcp_tolerance, self.tcp_margin)
        if not (math.isfinite(self.tcp_speed) and self.tcp_speed > floor):
            raise ValueError(f'tool speed limit {self.tcp_speed:g} m/s is not above the '
                             f'tolerance {floor:g} m/s')
        object.__setattr__(self, 'joint_speed', joint)

    def violation(self, dq, tcp_speed):
        """Return the first limit that ``dq`` (rad/s) or ``tcp_speed`` (m/s) trips, or None."""
        excess = np.abs(dq) - np.asarray(self.joint_speed) - self.joint_tolerance
        if excess.max() > 0:
            j = int(np.argmax(excess))
            return {'kind': 'joint_speed', 'joint': j, 'value': float(abs(dq[j])),
                    'limit': self.joint_speed[j], 'tolerance': self.joint_tolerance}
        if tcp_speed > self.tcp_speed + self.tcp_tolerance:
            return {'kind': 'tcp_speed', 'joint': None, 'value': float(tcp_speed),
                    'limit': self.tcp_speed, 'tolerance': self.tcp_tolerance}
        return None

    def speed_factor(self, dq, tool_velocity):
        """Return the factor (<= 1) that keeps joint speeds ``dq`` and the tool's within."""
        caps = np.asarray(self.joint_speed) - self.joint_tolerance
        speeds = np.abs(dq)
        factor = float(np.min(caps / np.maximum(speeds, 1e-12), initial=1.0))
        tool = float(np.linalg.norm(tool_velocity))
        if tool > self.tcp_speed - self.tcp_margin:
            factor = min(factor, (self.tcp_speed - self.tcp_margin) / tool)
        return min(factor, 1.0)
