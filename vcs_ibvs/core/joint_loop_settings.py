"""
The joint loop's settings, and when torque mode gives way to velocity mode.

Eq. 17's gains, the reference handling, the watch, the hold, the timing bounds; and the one
decision made on them alone (:func:`fallback_reason`). :mod:`vcs_ibvs.core.joint_loop` says
what each does.
"""

from dataclasses import dataclass

import numpy as np

MODES = ('torque', 'velocity')


def _vector6(value, name, positive=True):
    arr = np.broadcast_to(np.asarray(value, float), (6,)).copy()
    if not np.all(np.isfinite(arr)) or np.any(arr < 0) or (positive and np.any(arr == 0)):
        raise ValueError(f'{name} must be 6 finite {"positive" if positive else "non-negative"}'
                         f' values, got {value!r}')
    return arr


@dataclass
class JointLoopSettings:
    """Gains of eq. (17), reference handling and the watch on the motion."""

    mode: str = 'torque'
    # K_d / M_ii(q) of a UR5 at the demo's start: 10, 18, 36, 33, 32, 58 /s (wrist_3: M_66 =
    # 0.017 kg m^2; docs/closed_loop.md): stiff enough to beat the friction left over, soft
    # enough for a 500 Hz loop with a few ms of delay
    K_d: object = (30.0, 60.0, 30.0, 8.0, 8.0, 1.0)   # N m s / rad
    gamma: object = 0.0           # scalar or per-parameter adaptation gain (0: none)
    reference_timeout: float = 0.1    # s after its arrival a reference counts as stale
    extrapolation_s: float = 0.05     # longest dq_r is carried forward with ddq_r
    stop_deceleration: float = 4.0    # rad/s^2 of the ramp to zero on a stale reference
    max_velocity: object = 1.0        # rad/s
    max_torque: object = (150.0, 150.0, 150.0, 28.0, 28.0, 28.0)   # N m, the UR5's
    robot_gravity_compensation: bool = True
    friction_viscous: object = 0.0    # N m s / rad per joint, fed forward on dq_r
    friction_coulomb: object = 0.0    # N m per joint
    friction_speed: float = 0.003     # rad/s: the width of tanh() for the Coulomb term
    # rad/s: a joint's S_q enters the adaptation only while the joint and its reference move
    # faster (at rest Coulomb friction can be any torque within +- f_c: no regressor has it)
    adapt_min_speed: float = 0.02
    speed_envelope: object = 1.5      # rad/s per joint: faster latches 'overspeed'
    divergence_bound: float = 1.0     # rad/s: RMS of |S_q| ...
    divergence_time: float = 0.25     # ... over this window latches 'diverged'
    # Theta stays within theta0 +- (relative |theta0| + absolute): absolute in kg, kg m,
    # kg m^2 (Pinocchio's [m, m c, I] per link), a mass at up to 1 m; the defaults leave room
    # for more than the UR5's 5 kg payload
    theta_bound: tuple = (1.0, 2.0)
    # the position hold: three poles at this bandwidth (rad/s) on the nominal M_ii(q_h); at
    # 500 Hz w T = 0.1. A 1.5 kg payload the model lacks sags the UR5's tool < 1 mm
    hold_bandwidth: float = 50.0
    # N m per joint: the most the hold adds to the model's torque, about a 3 kg payload the
    # model lacks at the UR5's reach (5 kg: 29, 26, 7 N m on joints 2-4 at the demo's start)
    hold_max_torque: object = (20.0, 20.0, 15.0, 5.0, 5.0, 2.0)
    hold_drift_joint: float = 0.02    # rad at any joint from q_h ...
    hold_drift_tool: float = 0.005    # ... or m at tool0 latches 'hold_drift'
    # the hold's bandwidth times the loop's mean period, at most: 0.1 where a command acts at
    # the next step (sim_arm); through RTDE a command acts a period later, and on the UR
    # stand-in 50 rad/s at 500 Hz (0.1) oscillated up while 35 held: ur_driver uses 0.06
    hold_w_t: float = 0.1
    # degrading under CPU load, torque mode (the module docstring's "Jitter"): the torque moves at
    # most max_torque_rate times the measured mean period a step; K_d T / M_ii(q) is kept
    # within damping_k_t (T the measured worst delay); beyond fallback_period (a step's
    # period or the age of the joint state it acts on) or fallback_reference_age the loop
    # falls back to velocity mode. inf: off
    max_torque_rate: object = np.inf      # N m/s per joint
    damping_k_t: float = np.inf
    fallback_period: float = np.inf       # s
    fallback_reference_age: float = np.inf    # s
    # the speed guard on the command (torque mode): a torque that would take a joint past
    # speed_envelope within this many worst periods (a late step: the robot holds a torque
    # until the next) is scaled back; one that still would within one worst period latches
    # 'overspeed' before it is sent. 0: off
    speed_guard_holds: float = 0.0

    def __post_init__(self):
        if self.mode not in MODES:
            raise ValueError(f'mode must be one of {MODES}, got {self.mode!r}')
        self.K_d = _vector6(self.K_d, 'K_d')
        for name in ('max_velocity', 'max_torque', 'speed_envelope'):
            setattr(self, name, _vector6(getattr(self, name), name))
        for name in ('friction_viscous', 'friction_coulomb', 'hold_max_torque'):
            setattr(self, name, _vector6(getattr(self, name), name, positive=False))
        for name in ('reference_timeout', 'stop_deceleration', 'divergence_bound',
                     'divergence_time', 'friction_speed', 'adapt_min_speed', 'hold_bandwidth',
                     'hold_drift_joint', 'hold_drift_tool', 'hold_w_t'):
            if not np.isfinite(getattr(self, name)) or not getattr(self, name) > 0:
                raise ValueError(f'{name} must be positive, got {getattr(self, name)!r}')
        self.max_torque_rate = np.broadcast_to(np.asarray(self.max_torque_rate, float),
                                               (6,)).copy()
        for name, value in (('max_torque_rate', self.max_torque_rate),
                            ('damping_k_t', self.damping_k_t),
                            ('fallback_period', self.fallback_period),
                            ('fallback_reference_age', self.fallback_reference_age)):
            if np.any(np.isnan(value)) or not np.all(np.asarray(value) > 0):
                raise ValueError(f'{name} must be positive (inf: off), got {value!r}')
        if not (np.isfinite(self.speed_guard_holds) and self.speed_guard_holds >= 0):
            raise ValueError('speed_guard_holds must be finite and >= 0 (0: off), got '
                             f'{self.speed_guard_holds!r}')
        if not 0 <= self.extrapolation_s <= self.reference_timeout:
            raise ValueError('extrapolation_s must be in [0, reference_timeout]')
        if np.any(self.speed_envelope < self.max_velocity):
            raise ValueError('speed_envelope must be at least max_velocity')
        bound = np.asarray(self.theta_bound, float)
        if bound.shape != (2,) or np.any(np.isnan(bound)) or np.any(bound < 0):
            raise ValueError('theta_bound must be (relative, absolute), both >= 0, got '
                             f'{self.theta_bound!r}')
        self.theta_bound = (float(bound[0]), float(bound[1]))


def fallback_reason(settings, period, state_age, reference_age=float('nan')):
    """
    Return why torque mode must give way to velocity mode at this step ('' if it need not).

    ``period``: s since the last step; ``state_age``: s since the joint state the step acts on
    was read; ``reference_age``: s since the reference in force arrived (NaN: none). Bounds:
    ``fallback_period`` for the first two, ``fallback_reference_age`` for the last.
    """
    s = settings
    if period > s.fallback_period:
        return (f'joint loop period {period * 1e3:.1f} ms beyond {s.fallback_period * 1e3:g} ms')
    if state_age > s.fallback_period:
        return (f'joint state {state_age * 1e3:.1f} ms old, beyond {s.fallback_period * 1e3:g}'
                ' ms')
    if reference_age > s.fallback_reference_age:
        return (f'joint reference {reference_age * 1e3:.1f} ms old, beyond '
                f'{s.fallback_reference_age * 1e3:g} ms')
    return ''
