"""
The UR over RTDE as the joint-loop host's robot (``vcs_ibvs.core.joint_loop_host.Robot``).

``read`` is the newest RTDE sample (its age since the bridge read it, the controller's time
stamp, the speed slider), ``apply`` is speedJ or directTorque through the bridge's
connection, ``stop`` starts the ramp to rest that the RTDE loop sends (speedJ(0), then
speedStop at rest). Direct commands are sent the same way (:meth:`RtdeRobot.send`).
"""

import time

from vcs_ibvs.core.joint_loop_host import RobotState


class RtdeRobot:
    """Read ``shared.sample``; send through ``link.cx``; ``drive`` keeps what the arm does."""

    def __init__(self, config, link, shared, drive):
        self.config, self.link, self.shared, self.drive = config, link, shared, drive

    def read(self):
        """Return the newest RTDE sample as the joint state, on the monotonic clock."""
        sample, now = self.shared.sample, time.monotonic()
        return RobotState(now, sample.q, sample.qd, sample.effort, now - sample.received,
                          sample.timestamp, sample.speed_scaling)

    def apply(self, mode, values):
        """Send the joint loop's torque (directTorque) or speed (speedJ)."""
        self.send(mode, values)

    def send(self, kind, values):
        """Send a 'velocity' (speedJ) or 'torque' (directTorque) command; count it."""
        cx = self.link.cx
        if kind == 'velocity':
            cx.speedJ(values.tolist(), self.config.speedj_acceleration, 1.0 / self.link.frequency)
        else:
            cx.directTorque(values.tolist())
        self.drive.motion, self.drive.stop_started = kind, None
        self.shared.count('commands_sent')

    def stop(self):
        """Ramp the arm to rest from this cycle on (the RTDE loop sends the ramp)."""
        self.drive.stop()
