"""The settings of a ``URBridge``: the ``ur_driver`` parameters of the same names."""

from dataclasses import dataclass
import math

from vcs_ibvs.core.joint_loop_settings import JointLoopSettings
from vcs_ibvs.ur_driver.controller import resolve_host


@dataclass
class BridgeConfig:
    """Settings of a ``URBridge`` (the ``ur_driver`` parameters of the same names)."""

    robot_ip: str
    rtde_frequency: float = 0.0
    command_timeout: float = 0.05
    # above the visual loop's reference acceleration (4 rad/s^2): with 2 the arm lagged a
    # starting reference by |S_q| > 1 rad/s and the divergence watch stopped it
    speedj_acceleration: float = 10.0
    stop_deceleration: float = 10.0
    watchdog_frequency: float = 10.0
    reconnect_min_delay: float = 0.5
    reconnect_max_delay: float = 8.0
    connect_timeout: float = 1.0
    joint_limit_margin: float = 0.05
    resume_after_reconnect: bool = False
    rt_priority: int = 0           # SCHED_FIFO priority of the RTDE client process (0: normal)
    lock_memory: bool = False      # mlockall in the RTDE client process
    cpu_core: int = -1             # the one core of the RTDE client process (-1: any)
    step_log: str = ''             # a CSV file of every joint-loop step (core StepRecord)
    joint_loop: object = None      # JointLoopSettings (or its dict): track joint references
    theta0: object = None          # the joint loop's initial dynamic parameters

    def __post_init__(self):
        if isinstance(self.joint_loop, dict):
            self.joint_loop = JointLoopSettings(**self.joint_loop)

    def validate(self):
        """Raise ValueError naming the first setting out of range."""
        if not isinstance(self.robot_ip, str) or not self.robot_ip.strip():
            raise ValueError('robot_ip is not set: give the address of the robot, e.g. '
                             '-p robot_ip:=192.168.56.101')
        resolve_host(self.robot_ip)
        checks = [
            ('rtde_frequency', self.rtde_frequency, 0.0 <= self.rtde_frequency <= 500.0,
             '0 (from the controller version) or up to 500 Hz'),
            ('command_timeout', self.command_timeout, 0.0 < self.command_timeout <= 1.0,
             'in (0, 1] s'),
            ('speedj_acceleration', self.speedj_acceleration,
             0.0 < self.speedj_acceleration <= 40.0, 'in (0, 40] rad/s^2'),
            ('stop_deceleration', self.stop_deceleration,
             0.0 < self.stop_deceleration <= 40.0, 'in (0, 40] rad/s^2'),
            ('watchdog_frequency', self.watchdog_frequency,
             self.watchdog_frequency == 0.0 or 1.0 <= self.watchdog_frequency <= 500.0,
             '0 (off) or in [1, 500] Hz'),
            ('reconnect_min_delay', self.reconnect_min_delay,
             0.0 < self.reconnect_min_delay <= 60.0, 'in (0, 60] s'),
            ('reconnect_max_delay', self.reconnect_max_delay,
             self.reconnect_min_delay <= self.reconnect_max_delay <= 600.0,
             'in [reconnect_min_delay, 600] s'),
            ('connect_timeout', self.connect_timeout, 0.0 < self.connect_timeout <= 30.0,
             'in (0, 30] s'),
            ('joint_limit_margin', self.joint_limit_margin,
             0.0 <= self.joint_limit_margin <= 0.5, 'in [0, 0.5] rad'),
            ('rt_priority', self.rt_priority, 0 <= self.rt_priority <= 99, '0 to 99'),
            ('cpu_core', self.cpu_core, -1 <= self.cpu_core <= 1023, '-1 (any) or a core'),
        ]
        for name, value, ok, allowed in checks:
            if not (isinstance(value, (int, float)) and math.isfinite(value) and ok):
                raise ValueError(f'{name} = {value!r} is out of range: {allowed}')
        if self.command_timeout and self.watchdog_frequency and \
                1.0 / self.watchdog_frequency < 0.01:
            raise ValueError(f'watchdog_frequency = {self.watchdog_frequency} Hz leaves less '
                             'than 10 ms between kicks: use at most 100 Hz')
