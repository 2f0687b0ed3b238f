"""
A UR controller stand-in that ur_rtde 1.6.5 talks to over loopback; run it as its own process.

``python -m vcs_ibvs.ur_standin.ur_controller_sim --host 127.0.0.2 --version 5.11.1`` serves, on
that address, RTDE (30004), the dashboard (29999), the script port (30003) and a line-based
control interface (``--control-port``, 30200) for tests and fault injection, then prints
``ready <host>``. ur_rtde's Python constructors hold the GIL while they block on a socket, so
the stand-in cannot share an interpreter with its client.

A 500 Hz tick, paced to real time, runs the emulated control script (every step on e-Series,
every fourth on CB3) and steps an ``ArmSim`` (1 kHz, two sub-steps):

- speedJ: velocity mode, the reference ramped to the target at the commanded acceleration
  (leading axis; the others scaled to arrive together); the arm's velocity loop follows it.
- servoJ: velocity mode with the reference ``(q_target - q) / lookahead_time`` clipped to the
  joint velocity limits: a first-order tracker of time constant lookahead_time in series
  with the velocity loop (gain and time are recorded, not modelled).
- moveJ: leading-axis trapezoid at the given speed and acceleration, in velocity mode.
- speedStop / servoStop / program end: the reference decelerates to zero at the given rate
  (10 rad/s^2 when the program ends, 20 on a protective stop; the emergency stop brakes at
  the arm's limit); servoStop's tool-space deceleration is applied per joint.
- directTorque, only where the uploaded script calls direct_torque (PolyScope >= 5.26):
  torque mode with applied torque ``tau + g0(q) + f_v * v(dq) + f_c * c(dq)``, where ``g0``
  is the gravity of the controller's own UR5 model without the payload it was not told about
  (``--payload-mass`` is in the simulated arm only), ``v(dq) = viscous * dq`` and
  ``c(dq) = coulomb * tanh(dq / coulomb_speed)`` are the viscous and Coulomb parts of
  ``ArmSim.friction`` (with the sign that cancels them) and ``f_v``, ``f_c`` the per-joint
  scales. Where ArmSim models the controller's compensation itself (its ``residual``), the
  scales set that and the friction terms are left to it (the same torques, integrated
  without the stiff explicit Coulomb step); ``applied_torque`` in ``state`` is then
  ``tau + g0(q)``. ur_rtde 1.6.5's script passes zero-filled scale vectors instead of the
  sent ones, so by default (``--torque-scales script``) only gravity is added;
  ``--torque-scales sent`` uses the scales the client sent. Once the register no longer
  holds directTorque the arm returns to position control and stops.

The stream carries the simulated state (actual_q/qd/qdd, target_q (integrated reference),
target_qd, joint torques in target_moment and actual_current_as_torque, TCP pose and speed of
tool0 in the controller's Base frame (as a UR reports them: Rz(pi) from the URDF's base_link),
modes, status bits, registers); currents, voltages, I/O,
temperatures and force-torque are constants. Control interface commands, one reply line each:
``state`` (JSON), ``speed_slider FRACTION``, ``mute``, ``unmute``, ``close``,
``protective_stop``, ``emergency_stop``, ``release_emergency_stop``, ``watchdog_expire``;
``--fault KIND@SECONDS`` schedules one.

Safety limits, checked every tick on the arm's actual joint speeds and the linear speed of
tool0 (the flange; the stand-in has no TCP offset): ``--joint-speed-limit`` (deg/s, one value
or six; default 180, the top speed of every UR5 / UR5e joint in UR's technical
specifications) and ``--tcp-speed-limit`` (m/s, default 1.5, the Normal-mode tool speed of
PolyScope's default safety settings as far as the manuals' stopping-time tables show; the
preset table itself was not available to check). A speed beyond its limit by more than the
limit's accuracy (1.15 deg/s for joint speed, 50 mm/s for tool speed: UR5/CB3 user manual,
"Limiting Safety-related Functions"; the e-Series manuals list the same) is a protective
stop, taken as an injected one (safety bits, safety mode 3, the program stopped or paused,
unlock on the dashboard after ``--unlock-delay``); ``state`` records it in
``last_safety_violation`` (kind joint_speed or tcp_speed, joint, value, limit, tolerance, t)
and counts ``safety_violations``. It trips once: the checks rest until safety is NORMAL again,
so the arm's braking cannot trip it twice. A limit cannot be turned off or set below its
accuracy (as on PolyScope). UR's manuals describe two layers: the controller slows programmed
motion to stay below the limits less a tolerance and stops it when it comes too close
("A Protective Stop is a stop initiated by the robot controller due to the robot state's
proximity to a limit", UR's stop-recovery guide); the safety system itself answers a real
violation with a stop category 0 (power off; CB3 manual 3.4.5 Joint Limits, e-Series
"Limit Violation: Stop Category 0"). The stand-in models the first layer only.

The trajectory limiter and the speed slider act on moveJ, and with ``--trajectory-limiter
all`` also on speedJ and servoJ; never on directTorque. The slider (``--speed-slider``, the
``speed_slider`` command, or RTDE's ``speed_slider_mask``/``speed_slider_fraction`` inputs,
e.g. ur_rtde's ``RTDEIOInterface.setSpeedSlider``) is reported as ``target_speed_fraction``,
as UR's fake RTDE server in Universal_Robots_Client_Library (tests/fake_rtde_server.cpp) and
the RTDE guide's field descriptions have it; it scales speeds by the fraction and
accelerations by its square (a slower clock). ``speed_scaling`` ("speed scaling of the
trajectory limiter") is the factor by which the limiter slows a motion to keep every joint
1.15 deg/s and the tool 150 mm/s (UR's "general speed tolerance", CB3 manual 3.4.5 10.4)
below their limits; 1 when it does not act. Clients use the product, as ur_rtde's
``getSpeedScalingCombined`` and the ROS 2 driver's speed_scaling_factor do.
"""

import argparse
from collections import deque
from dataclasses import asdict, dataclass
import ipaddress
import json
import math
import select
import socket
import subprocess
import sys
import threading
import time

import numpy as np
from vcs_ibvs import stopping
from vcs_ibvs.arm.sim import ArmSim, ArmSimConfig
from vcs_ibvs.arm.ur5 import BASE_IN_BASE_LINK, UR5Model
from vcs_ibvs.cli import ArgumentParser
from vcs_ibvs.core.rotations import log_so3
from vcs_ibvs.lifetime import die_with_parent
from vcs_ibvs.ur_standin import rtde_wire as wire
from vcs_ibvs.ur_standin.control_script import ControlScript, Motion, PROGRAM_NAME, script_program
from vcs_ibvs.ur_standin.dashboard import Dashboard, parse_version, ROBOT_MODES, RobotStatus, \
    SAFETY_MODES

RTDE_PORT, DASHBOARD_PORT, SCRIPT_PORT = 30004, 29999, 30003
TICK_HZ = 500.0
PROGRAM_STOP_DECEL, PROTECTIVE_STOP_DECEL, ESTOP_DECEL = 10.0, 20.0, 40.0
FAULT_KINDS = ('mute', 'unmute', 'close', 'protective_stop', 'emergency_stop',
               'release_emergency_stop', 'watchdog_expire')
DEFAULT_Q0 = (0.0, -1.4, 1.6, -1.7, -1.5, 0.0)
ZERO6 = (0.0,) * 6
# Safety limits (sources in the module docstring): UR5 and UR5e joints 180 deg/s; tool speed
# 1.5 m/s; the accuracies of the joint and tool speed limits; the tool speed the trajectory
# limiter keeps below the limit (UR's "general speed tolerance").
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


class ArmDriver:
    """
    Realise a script ``Motion`` on an ``ArmSim`` each tick (see the module docstring).

    The motions named by ``limited`` go through the trajectory limiter: scaled by ``slider``
    (speeds by it, accelerations by its square, as a slower clock would) and then by the
    factor that keeps them within ``limits``; ``scaling`` is that factor (RTDE
    speed_scaling).
    """

    def __init__(self, sim, nominal, limits=None, limited=LIMITED_MOTIONS['movej']):
        self.sim, self.nominal = sim, nominal
        self.limits = limits or SafetyLimits()
        self.limited = tuple(limited)
        self.slider, self.scaling = 1.0, 1.0
        self.ref = np.zeros(6)
        self.target_q = sim.q.copy()
        self.applied_torque = self.applied_q = None
        self.limit = np.minimum(nominal.velocity_limit, 3.14)

    def _ramp(self, target, acceleration, dt):
        delta = np.asarray(target, float) - self.ref
        lead = np.abs(delta).max()
        step = max(acceleration, 0.0) * dt
        self.ref = self.ref + (delta if lead <= step else delta * (step / lead))

    def _factor(self, velocity):
        """Return the trajectory limiter's factor for joint ``velocity`` here (1 if none)."""
        if not np.any(velocity):
            return 1.0
        tool = self.nominal.jacobian(self.sim.q)[:3] @ velocity
        return self.limits.speed_factor(velocity, tool)

    def apply(self, motion, dt):
        """Set the arm's command for one tick of ``dt`` seconds."""
        sim, kind = self.sim, motion.kind
        self.applied_torque = self.applied_q = None
        self.scaling = 1.0
        if kind == 'torque':
            self._torque(motion)
            return
        s = self.slider if kind in self.limited else 1.0
        if kind == 'speed':
            target = np.asarray(motion.target, float) * s
            if kind in self.limited:
                self.scaling = self._factor(target)
            self._ramp(target * self.scaling, motion.acceleration * s * s, dt)
        elif kind == 'servo':
            ref = (np.asarray(motion.target) - sim.q) / max(motion.lookahead, dt) * s
            ref = np.clip(ref, -self.limit, self.limit)
            if kind in self.limited:
                self.scaling = self._factor(ref)
            self.ref = ref * self.scaling
        elif kind == 'move':
            self._move(motion, dt, s)
        else:  # idle or stop
            decel = motion.acceleration if kind == 'stop' and motion.acceleration > 0 else \
                PROGRAM_STOP_DECEL
            self._ramp(ZERO6, decel, dt)
        self.ref = np.clip(self.ref, -self.limit, self.limit)
        sim.set_velocity(self.ref)
        self.target_q = self.target_q + self.ref * dt

    def _torque(self, motion):
        sim = self.sim
        sv, sc = np.asarray(motion.viscous, float), np.asarray(motion.coulomb, float)
        tau = np.asarray(motion.torque, float) + self.nominal.gravity(sim.q)
        if hasattr(sim, 'residual'):
            # ArmSim models the controller's friction compensation itself: set its scales
            sim.residual = (sim.viscous * (1.0 - sv), sim.coulomb * (1.0 - sc))
        else:
            viscous = sim.viscous * sim.dq
            tau = tau + sv * viscous + sc * (-sim.friction(sim.dq) - viscous)
        sim.set_torque(tau)
        self.applied_torque, self.applied_q = tau, sim.q.copy()
        self.ref = sim.dq.copy()
        self.target_q = sim.q.copy()

    def _move(self, motion, dt, slider=1.0):
        error = np.asarray(motion.target) - self.sim.q
        lead = np.abs(error).max()
        if lead < 1e-6:
            self.ref = np.zeros(6)
            return
        direction = error / lead
        a = max(motion.acceleration * slider * slider, 1e-3)
        requested = max(motion.speed, 0.0) * slider
        planned = min(requested, np.sqrt(2.0 * a * lead), lead / dt)  # the trapezoid's speed
        cap = requested * self._factor(direction * requested)
        if planned > cap:  # the limiter binds (not while braking into the target)
            self.scaling = cap / planned
        speed = min(planned, cap, np.abs(self.ref).max() + a * dt)
        self.ref = direction * speed

    def done(self, motion):
        """Return whether a 'stop' or 'move' has finished (arm at rest, at the target)."""
        still = np.abs(self.sim.dq).max() < 1e-3
        if motion.kind == 'move':
            return still and np.abs(np.asarray(motion.target) - self.sim.q).max() < 1e-4
        return still and np.abs(self.ref).max() < 1e-9


class Controller:
    """The simulated controller: status, script, registers, arm, faults; one lock."""

    def __init__(self, version, q0=DEFAULT_Q0, payload_mass=0.0, payload_cog=(0.0, 0.0, 0.05),
                 protective_stop_pauses=False, unlock_delay=5.0, torque_scales='script',
                 faults=(), limits=None, trajectory_limiter='movej', speed_slider=1.0):
        if trajectory_limiter not in LIMITED_MOTIONS:
            raise ValueError(f'trajectory_limiter must be one of {tuple(LIMITED_MOTIONS)}, '
                             f'got {trajectory_limiter!r}')
        self.version = tuple(version)
        self.cb3 = self.version[0] < 5
        self.max_rate = 125.0 if self.cb3 else 500.0
        self.step_time = 1.0 / self.max_rate
        self.script_decimation = int(round(TICK_HZ / self.max_rate))
        self.torque_scales = torque_scales
        payload = (payload_mass, payload_cog) if payload_mass > 0 else None
        self.sim = ArmSim(q0, ArmSimConfig(rate_hz=2 * TICK_HZ, acceleration_limit=40.0,
                                           payload=payload))
        self.nominal = UR5Model()  # the controller's model: it knows no payload
        self.limits = limits or SafetyLimits()
        self.trajectory_limiter = trajectory_limiter
        self.driver = ArmDriver(self.sim, self.nominal, self.limits,
                                LIMITED_MOTIONS[trajectory_limiter])
        self.set_speed_slider(speed_slider)
        self.tcp_speed = 0.0
        self.last_safety_violation, self.safety_violations = None, 0
        self.status = RobotStatus(protective_stop_pauses, unlock_delay)
        self.lock = threading.RLock()
        self.script = None
        self.scripts_started = 0
        self.last_stop_reason = None
        self.last_script = {}
        self.inputs, self.updated_at, self.claims = {}, {}, {}
        self.inputs_received = 0
        self.outputs = wire.output_registers()
        self.connections, self.client_sockets = set(), set()
        self.rtde_count = 0
        self.muted = False
        self.faults = sorted(faults)
        self.ticks = 0
        self.started = time.monotonic()
        self.snapshot = None
        self._prev = (self.sim.dq.copy(), self.driver.ref.copy())
        self._exec_time = 0.0
        self.motion = Motion()
        # how long one torque command stays applied, in controller time (ticks), and the
        # ticks run late (the tick loop catching up on a busy machine)
        self.torque_hold = {'ticks': 0, 'max_ticks': 0, 'over_2_ticks': 0, 'commands': 0}
        self._torque_inputs = -1
        self.late_ticks = 0
        self.peak_dq = np.zeros(6)   # rad/s: the largest |dq| per joint since the start

    @property
    def now(self):
        """Return the controller time (s since start, advancing 2 ms a tick)."""
        return self.ticks / TICK_HZ

    def tick(self):
        """Advance one 2 ms step and offer the new state to the streams."""
        start = time.perf_counter()
        with self.lock:
            elapsed = time.monotonic() - self.started
            while self.faults and self.faults[0][0] <= elapsed:
                self.apply_fault(self.faults.pop(0)[1])
            self._run_script()
            self.motion = self._motion()
            dt = 1.0 / TICK_HZ
            self.driver.apply(self.motion, dt)
            self._count_torque_hold()
            self.sim.step()
            self.sim.step()
            self.ticks += 1
            twist = self.nominal.jacobian(self.sim.q) @ self.sim.dq
            self._check_limits(twist)
            self.snapshot = self._values(dt, twist)
            snapshot, connections = self.snapshot, list(self.connections)
        for connection in connections:
            connection.offer(snapshot)
        self._exec_time = time.perf_counter() - start

    def _count_torque_hold(self):
        """Count the ticks the current torque command has been applied (a new input: 1)."""
        hold = self.torque_hold
        if self.motion.kind != 'torque':
            self._torque_inputs = -1
            return
        if self.inputs_received != self._torque_inputs:
            if hold['ticks'] > 2:
                hold['over_2_ticks'] += 1
            self._torque_inputs, hold['ticks'] = self.inputs_received, 0
            hold['commands'] += 1
        hold['ticks'] += 1
        hold['max_ticks'] = max(hold['max_ticks'], hold['ticks'])

    def _check_limits(self, twist):
        """Protective-stop on a joint or tool speed beyond its limit (once: braking is below)."""
        self.tcp_speed = float(np.linalg.norm(twist[:3]))
        self.peak_dq = np.maximum(self.peak_dq, np.abs(self.sim.dq))
        if self.status.safety != 'NORMAL':
            return
        violation = self.limits.violation(self.sim.dq, self.tcp_speed)
        if violation is None:
            return
        violation['t'] = self.now
        self.last_safety_violation = violation
        self.safety_violations += 1
        what = 'tool' if violation['joint'] is None else f"joint {violation['joint']}"
        unit = 'm/s' if violation['joint'] is None else 'rad/s'
        print(f"ur_controller_sim: protective stop: {what} speed {violation['value']:.4f} "
              f"{unit} beyond the limit {violation['limit']:.4f} + {violation['tolerance']:.4f}",
              file=sys.stderr, flush=True)
        self.status.protective_stop()  # the path of an injected protective stop

    def set_speed_slider(self, fraction):
        """Set the speed slider (0..1): target_speed_fraction; ValueError if out of range."""
        fraction = float(fraction)
        if not 0.0 <= fraction <= 1.0:
            raise ValueError(f'speed slider fraction must be in [0, 1], got {fraction:g}')
        self.driver.slider = fraction

    def _run_script(self):
        s, status = self.script, self.status
        if s is None:
            return
        if status.program_state == 'STOPPED':
            s.stop('program stopped')
        elif status.program_state == 'PLAYING' and self.ticks % self.script_decimation == 0:
            s.tick(self.now, self.inputs, self.updated_at, self.driver.done(s.motion))
            self.outputs.update(s.outputs)
            if 'protective_stop' in s.requests:
                status.protective_stop()
            s.requests.clear()
        if not s.running:
            self.last_stop_reason = s.stop_reason
            self.last_script = self._script_state(s)
            status.stop_program()
            self.script = None

    def _motion(self):
        status = self.status
        if status.safety == 'ROBOT_EMERGENCY_STOP' or status.robot_mode != 'RUNNING':
            return Motion('stop', acceleration=ESTOP_DECEL)
        if status.safety != 'NORMAL':
            return Motion('stop', acceleration=PROTECTIVE_STOP_DECEL)
        if self.script is not None and status.program_state == 'PLAYING':
            return self.script.motion
        return Motion('idle')

    def _values(self, dt, twist):
        sim, status, driver = self.sim, self.status, self.driver
        q, dq, ref = sim.q, sim.dq, driver.ref
        R, p = self.nominal.marker_pose(q)
        B = BASE_IN_BASE_LINK.T  # base_link -> the controller's Base frame
        pose = list(B @ p) + list(log_so3(B @ R))
        twist = np.concatenate([B @ twist[:3], B @ twist[3:]]).tolist()
        prev_dq, prev_ref = self._prev
        self._prev = (dq.copy(), ref.copy())
        tau = sim.tau.tolist()
        running = status.robot_mode == 'RUNNING'
        values = {
            'timestamp': self.now, 'target_q': driver.target_q.tolist(), 'target_qd': ref.tolist(),
            'target_qdd': ((ref - prev_ref) / dt).tolist(), 'target_current': ZERO6,
            'target_moment': tau, 'actual_q': q.tolist(), 'actual_qd': dq.tolist(),
            'actual_qdd': ((dq - prev_dq) / dt).tolist(), 'actual_current': ZERO6,
            'actual_current_as_torque': tau, 'actual_moment': tau,
            'joint_control_output': ZERO6, 'actual_TCP_pose': pose, 'actual_TCP_speed': twist,
            'actual_TCP_force': ZERO6, 'target_TCP_pose': pose, 'target_TCP_speed': twist,
            'actual_digital_input_bits': 0, 'actual_digital_output_bits': 0,
            'joint_temperatures': (35.0,) * 6, 'actual_execution_time': self._exec_time * 1e3,
            'robot_mode': ROBOT_MODES[status.robot_mode],
            'joint_mode': (253 if running else 239,) * 6,
            'safety_mode': SAFETY_MODES[status.safety], 'actual_tool_accelerometer': (0, 0, 9.81),
            'speed_scaling': driver.scaling, 'target_speed_fraction': driver.slider,
            'actual_momentum': 0.0,
            'actual_main_voltage': 48.0, 'actual_robot_voltage': 48.0 if running else 0.0,
            'actual_robot_current': 0.5 if running else 0.0,
            'actual_joint_voltage': (48.0 if running else 0.0,) * 6,
            'runtime_state': status.runtime_state, 'robot_status_bits': status.robot_status_bits,
            'safety_status_bits': status.safety_status_bits,
            'standard_analog_input0': 0.0, 'standard_analog_input1': 0.0,
            'standard_analog_output0': 0.0, 'standard_analog_output1': 0.0,
            'ft_raw_wrench': ZERO6, 'payload': 0.0, 'payload_cog': (0.0, 0.0, 0.0),
            'payload_inertia': ZERO6, 'output_bit_registers0_to_31': 0,
            'output_bit_registers32_to_63': 0,
        }
        values.update(self.outputs)
        return values

    def receive_inputs(self, values):
        """Store an input package from a client (its arrival refreshes a watchdog)."""
        with self.lock:
            self.inputs.update(values)
            if int(values.get('speed_slider_mask', 0)) & 1:  # RTDE's way to move the slider
                try:
                    self.set_speed_slider(values.get('speed_slider_fraction', 1.0))
                except ValueError as error:
                    print(f'ur_controller_sim: {error}; slider unchanged', file=sys.stderr,
                          flush=True)
            now = self.now
            for name in values:
                self.updated_at[name] = now
            self.inputs_received += 1

    def start_script(self, text):
        """Run an uploaded program: the ur_rtde control script replaces any running one."""
        name = script_program(text)
        with self.lock:
            if name != PROGRAM_NAME:
                print(f'ur_controller_sim: program {name!r} is not emulated; ignored',
                      file=sys.stderr, flush=True)
                return False
            if self.script is not None:
                self.script.stop('replaced')
                self._run_script()
            if not self.status.start_program(PROGRAM_NAME):
                print('ur_controller_sim: cannot start the program: robot '
                      f'{self.status.robot_mode}, safety {self.status.safety}',
                      file=sys.stderr, flush=True)
                return False
            self.script = ControlScript(text, self.step_time, self.torque_scales)
            self.outputs.update(self.script.outputs)
            self.scripts_started += 1
            return True

    def apply_fault(self, kind):
        """Inject fault ``kind`` (one of FAULT_KINDS)."""
        with self.lock:
            if kind == 'mute':
                self.muted = True
            elif kind == 'unmute':
                self.muted = False
            elif kind == 'close':
                for sock in list(self.client_sockets):
                    close_socket(sock)
            elif kind == 'protective_stop':
                self.status.protective_stop()
            elif kind == 'emergency_stop':
                self.status.emergency_stop()
            elif kind == 'release_emergency_stop':
                self.status.release_emergency_stop()
            elif kind == 'watchdog_expire':
                if self.script is not None:
                    self.script.stop('watchdog')
                    self._run_script()
            else:
                raise ValueError(f'unknown fault {kind!r}; expected one of {FAULT_KINDS}')

    @staticmethod
    def _script_state(s):
        return {'commanded': {k: list(v) if isinstance(v, tuple) else v
                              for k, v in s.commanded.items()},
                'watchdog_hz': s.watchdog[1] if s.watchdog else None,
                'last_cmd': s.last_cmd, 'ignored': {str(k): n for k, n in s.ignored.items()},
                'torque_applied_by_script': s.features.direct_torque}

    def state(self):
        """Return a JSON-able summary for tests and fault injection."""
        with self.lock:
            s, st = self.script, self.status
            script = self._script_state(s) if s is not None else dict(self.last_script)
            if s is not None and s.watchdog:
                name, _ = s.watchdog
                script['watchdog_age'] = self.now - self.updated_at.get(name, s.watchdog_armed)
            applied = self.driver.applied_torque
            return {
                't': self.now, 'q': self.sim.q.tolist(), 'dq': self.sim.dq.tolist(),
                'mode': self.sim.mode, 'motion': self.motion.kind,
                'applied_torque': None if applied is None else applied.tolist(),
                'applied_at_q': None if applied is None else self.driver.applied_q.tolist(),
                'script_running': s is not None, 'script': script,
                'scripts_started': self.scripts_started, 'last_stop_reason': self.last_stop_reason,
                'program_state': st.program_state, 'runtime_state': st.runtime_state,
                'safety_status': st.safety, 'robot_mode': st.robot_mode, 'muted': self.muted,
                'version': '.'.join(map(str, self.version)),
                'inputs_received': self.inputs_received,
                'streams': [c.summary() for c in self.connections],
                'tcp_speed': self.tcp_speed, 'speed_slider': self.driver.slider,
                'speed_scaling': self.driver.scaling, 'target_speed_fraction': self.driver.slider,
                'last_safety_violation': self.last_safety_violation,
                'safety_violations': self.safety_violations,
                'torque_hold': dict(self.torque_hold, tick_ms=1e3 / TICK_HZ),
                'late_ticks': self.late_ticks, 'peak_dq': self.peak_dq.tolist(),
                'safety_limits': dict(asdict(self.limits),
                                      trajectory_limiter=self.trajectory_limiter),
            }


def close_socket(sock):
    """Shut down and close ``sock``, ignoring errors of an already closed one."""
    try:
        sock.shutdown(socket.SHUT_RDWR)
    except OSError:
        pass
    sock.close()


class RtdeConnection:
    """One RTDE client: handshake replies, input recipes, and a streaming thread after START."""

    def __init__(self, controller, sock, cid):
        self.controller, self.sock, self.id = controller, sock, cid
        self.output, self.inputs = None, {}
        self.frequency, self.phase = 0.0, 0.0
        self.started, self.closed = False, False
        self.sent = 0
        self.send_lock = threading.Lock()
        self.wake = threading.Event()
        self.pending = deque(maxlen=250)  # 0.5 s at 500 Hz; older states are dropped
        self.streamer = None

    def summary(self):
        """Return this connection's stream figures."""
        return {'id': self.id, 'frequency': self.frequency, 'sent': self.sent,
                'started': self.started, 'outputs': len(self.output.names) if self.output else 0,
                'input_recipes': len(self.inputs)}

    def send(self, ptype, payload=b''):
        """Send one message."""
        with self.send_lock:
            self.sock.sendall(wire.pack(ptype, payload))

    def run(self):
        """Read and answer messages until the client goes away."""
        reader = wire.FrameReader()
        try:
            while True:
                data = self.sock.recv(65536)
                if not data:
                    break
                for ptype, payload in reader.feed(data):
                    self.handle(ptype, payload)
        except (OSError, ValueError) as error:
            if not self.closed:
                print(f'ur_controller_sim: RTDE connection {self.id}: {error}',
                      file=sys.stderr, flush=True)
        finally:
            self.close()

    def handle(self, ptype, payload):
        """Answer one client message."""
        c = self.controller
        if ptype == wire.REQUEST_PROTOCOL_VERSION:
            accepted = wire.parse_protocol_version(payload) == 2
            self.send(ptype, wire.protocol_version_reply(accepted))
        elif ptype == wire.GET_URCONTROL_VERSION:
            self.send(ptype, wire.controller_version_reply(c.version))
        elif ptype == wire.SETUP_OUTPUTS:
            frequency, names = wire.parse_setup_outputs(payload)
            types = [wire.output_type(n, c.version) for n in names]
            recipe = wire.Recipe(1, names, types)
            if recipe.valid and 0 < frequency:
                self.output, self.frequency = recipe, min(frequency, c.max_rate)
            self.send(ptype, recipe.setup_reply())
        elif ptype == wire.SETUP_INPUTS:
            self.send(ptype, self._setup_inputs(wire.parse_setup_inputs(payload)))
        elif ptype == wire.START:
            ok = self.output is not None
            with self.send_lock:  # the reply goes out before the first data package
                self.sock.sendall(wire.pack(ptype, wire.start_reply(ok)))
                self.started = ok
            if ok and self.streamer is None:
                self.streamer = threading.Thread(target=self.stream, daemon=True)
                self.streamer.start()
        elif ptype == wire.PAUSE:
            self.started = False
            self.send(ptype, wire.start_reply(True))
        elif ptype == wire.DATA_PACKAGE:
            recipe = self.inputs.get(payload[0]) if payload else None
            if recipe is None:
                raise ValueError(f'data package for unknown input recipe {payload[:1]!r}')
            c.receive_inputs(recipe.unpack(payload))

    def _setup_inputs(self, names):
        c = self.controller
        with c.lock:
            types = []
            for name in names:
                kind = wire.input_type(name)
                if kind != wire.NOT_FOUND and c.claims.get(name, self.id) != self.id:
                    kind = wire.IN_USE
                types.append(kind)
            recipe = wire.Recipe(len(self.inputs) + 1, names, types)
            if recipe.valid:
                self.inputs[recipe.id] = recipe
                for name in names:
                    c.claims[name] = self.id
        return recipe.setup_reply()

    def offer(self, snapshot):
        """Queue the tick's state for the streamer at the recipe's rate."""
        if not self.started:
            return
        self.phase += self.frequency / TICK_HZ
        if self.phase >= 1.0 - 1e-9:
            self.phase -= 1.0
            self.pending.append(snapshot)
            self.wake.set()

    def stream(self):
        """Send every offered state while connected (none while muted), oldest first."""
        while not self.closed:
            if not self.wake.wait(0.5):
                continue
            self.wake.clear()
            states = []
            while self.pending:
                states.append(self.pending.popleft())
            if not self.started or self.controller.muted or not states:
                continue
            data = b''.join(wire.pack(wire.DATA_PACKAGE, self.output.pack(s)) for s in states)
            try:
                with self.send_lock:
                    self.sock.sendall(data)
            except OSError:
                break
            self.sent += len(states)

    def close(self):
        """Release the input registers this client claimed and close the socket."""
        c = self.controller
        with c.lock:
            self.closed = True
            c.connections.discard(self)
            c.client_sockets.discard(self.sock)
            for name in [n for n, owner in c.claims.items() if owner == self.id]:
                del c.claims[name]
        self.wake.set()
        close_socket(self.sock)


def _lines(sock):
    """Yield the lines a client sends, without line ends."""
    buffer = b''
    while True:
        data = sock.recv(4096)
        if not data:
            return
        buffer += data
        while b'\n' in buffer:
            line, buffer = buffer.split(b'\n', 1)
            yield line.decode('utf-8', 'replace').rstrip('\r')


def serve_dashboard(controller, sock):
    """Answer dashboard commands on one connection."""
    dashboard = Dashboard(controller.status, controller.version)
    try:
        sock.sendall((dashboard.welcome + '\n').encode())
        for line in _lines(sock):
            with controller.lock:
                reply = dashboard.handle(line)
            sock.sendall((reply + '\n').encode())
            if dashboard.closed:
                break
    except OSError:
        pass
    finally:
        controller.client_sockets.discard(sock)
        close_socket(sock)


def serve_script(controller, sock):
    """Drain uploaded scripts on one connection and run each complete program."""
    buffer = ''
    try:
        while True:
            data = sock.recv(65536)
            if not data:
                break
            buffer += data.decode('utf-8', 'replace')
            while script_program(buffer):
                end = _program_end(buffer)
                controller.start_script(buffer[:end])
                buffer = buffer[end:]
            buffer = buffer[-(1 << 20):]
    except OSError:
        pass
    finally:
        controller.client_sockets.discard(sock)
        close_socket(sock)


def _program_end(text):
    """Return the index just after the column-0 ``end`` line closing the first program."""
    start = text.index('def ')
    pos = text.find('\nend', start)
    while pos >= 0:
        tail = text.find('\n', pos + 1)
        line = text[pos + 1:tail if tail >= 0 else len(text)]
        if line.strip() == 'end':
            return tail + 1 if tail >= 0 else len(text)
        pos = text.find('\nend', pos + 1)
    return len(text)


def serve_control(controller, sock):
    """Answer control-interface commands (state and faults) on one connection."""
    try:
        for line in _lines(sock):
            command = line.strip()
            if command == 'state':
                reply = json.dumps(controller.state())
            elif command in FAULT_KINDS:
                controller.apply_fault(command)
                reply = 'ok'
            elif command.split()[:1] == ['speed_slider']:
                reply = _speed_slider(controller, command.split()[1:])
            else:
                reply = f'error: unknown command {command!r}; expected state, speed_slider ' \
                    'FRACTION or one of ' + ', '.join(FAULT_KINDS)
            sock.sendall((reply + '\n').encode())
    except OSError:
        pass
    finally:
        close_socket(sock)


def _speed_slider(controller, args):
    """Set the slider from the control interface's ``speed_slider FRACTION``; return the reply."""
    try:
        if len(args) != 1:
            raise ValueError(f'speed_slider takes one FRACTION in [0, 1], got {args!r}')
        with controller.lock:
            controller.set_speed_slider(args[0])
    except ValueError as error:
        return f'error: {error}'
    return 'ok'


def tick_loop(controller, stop):
    """Run the controller tick at 500 Hz paced to real time until ``stop`` is set."""
    period = 1.0 / TICK_HZ
    deadline = time.monotonic()
    while not stop.is_set():
        controller.tick()
        deadline += period
        delay = deadline - time.monotonic()
        if delay > 0:
            time.sleep(delay)
            continue
        if delay < -period:
            controller.late_ticks += 1  # the next tick runs at once, late: catching up
        if delay < -0.05:
            deadline = time.monotonic()  # far behind (machine busy): drop ticks, keep pace


def accept_loop(server, handler, controller, stop, track=True):
    """Accept connections on ``server`` and serve each in its own thread."""
    while not stop.is_set():
        try:
            sock, _ = server.accept()
        except OSError:
            return
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        if track:
            with controller.lock:
                controller.client_sockets.add(sock)
        threading.Thread(target=handler, args=(controller, sock), daemon=True).start()


def serve_rtde(controller, sock):
    """Serve one RTDE client."""
    with controller.lock:
        controller.rtde_count += 1
        connection = RtdeConnection(controller, sock, controller.rtde_count)
        controller.connections.add(connection)
    connection.run()


def _host(text):
    try:
        address = ipaddress.IPv4Address(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'not an IPv4 address: {text!r}') from None
    if not address.is_loopback:
        raise argparse.ArgumentTypeError(f'{text} is not a loopback address (127.0.0.0/8)')
    return text


def _floats(count, what):
    def parse(text):
        try:
            values = tuple(float(v) for v in text.replace(',', ' ').split())
        except ValueError:
            raise argparse.ArgumentTypeError(f'{what} must be numbers, got {text!r}') from None
        if len(values) != count or not all(np.isfinite(values)):
            raise argparse.ArgumentTypeError(f'{what} needs {count} finite numbers, got {text!r}')
        return values
    return parse


def _joint_speeds(text):
    """Parse --joint-speed-limit: one value for every joint or six, deg/s; return rad/s."""
    try:
        values = tuple(float(v) for v in text.replace(',', ' ').split())
    except ValueError:
        raise argparse.ArgumentTypeError(f'--joint-speed-limit must be numbers (deg/s), got '
                                         f'{text!r}') from None
    if len(values) not in (1, 6):
        raise argparse.ArgumentTypeError(f'--joint-speed-limit needs 1 or 6 values (deg/s), '
                                         f'got {text!r}')
    return tuple(math.radians(v) for v in values * (6 // len(values)))


def _version(text):
    try:
        return parse_version(text)
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error)) from None


def _fault(text):
    kind, _, seconds = text.partition('@')
    if kind not in FAULT_KINDS:
        raise argparse.ArgumentTypeError(f'unknown fault kind {kind!r}; expected one of '
                                         + ', '.join(FAULT_KINDS))
    try:
        at = float(seconds)
    except ValueError:
        raise argparse.ArgumentTypeError(f'fault {text!r}: give KIND@SECONDS') from None
    if not at >= 0:
        raise argparse.ArgumentTypeError(f'fault {text!r}: SECONDS must be >= 0')
    return at, kind


def control(host, command, port=30200, timeout=5.0):
    """Send one control-interface command to a stand-in; return its reply (JSON for 'state')."""
    with socket.create_connection((host, port), timeout=timeout) as sock:
        sock.sendall((command + '\n').encode())
        line = sock.makefile().readline()
    return json.loads(line) if command == 'state' else line.strip()


def spawn(host, *args, stderr=None, timeout=30.0):
    """
    Start a stand-in on ``host`` in its own process; return it once it prints ``ready``.

    The process gets SIGKILL when its parent dies, so a crashed test or demo leaves no
    stand-in behind holding the address. Raises RuntimeError if it does not come up.
    """
    proc = subprocess.Popen([sys.executable, '-m', 'vcs_ibvs.ur_standin.ur_controller_sim',
                             '--host', host, *args], stdout=subprocess.PIPE, stderr=stderr,
                            text=True, preexec_fn=die_with_parent)
    ready, _, _ = select.select([proc.stdout], [], [], timeout)
    line = proc.stdout.readline().strip() if ready else ''
    if line != f'ready {host}':
        proc.kill()
        proc.wait(5)
        raise RuntimeError(f'stand-in on {host} did not start: {line!r}')
    return proc


def build_parser():
    """Return the command-line parser."""
    p = ArgumentParser(prog='ur_controller_sim', description=__doc__.split('\n')[1])
    p.add_argument('--host', type=_host, default='127.0.0.2',
                   help='loopback address to serve on (one per stand-in)')
    p.add_argument('--version', type=_version, default=parse_version('5.11.1'),
                   help='PolyScope version to advertise: 3.x is CB3 (125 Hz), 5.x e-Series '
                   '(500 Hz); directTorque acts from 5.26')
    p.add_argument('--q0', type=_floats(6, '--q0'), default=DEFAULT_Q0,
                   help='six initial joint positions, rad, comma separated')
    p.add_argument('--payload-mass', type=float, default=0.0,
                   help='kg on the flange that the controller does not know')
    p.add_argument('--payload-cog', type=_floats(3, '--payload-cog'), default=(0.0, 0.0, 0.05),
                   help='its centre of mass in the wrist_3 frame, m')
    p.add_argument('--control-port', type=int, default=30200,
                   help='port of the line-based control interface')
    p.add_argument('--fault', type=_fault, action='append', default=[],
                   help='KIND@SECONDS after start; kinds: ' + ', '.join(FAULT_KINDS))
    p.add_argument('--protective-stop-pauses', action='store_true',
                   help='a protective stop pauses the program (default: stops it)')
    p.add_argument('--unlock-delay', type=float, default=5.0,
                   help='s after a protective stop before it can be unlocked')
    p.add_argument('--torque-scales', choices=('script', 'sent'), default='script',
                   help="friction scales of directTorque: those ur_rtde's script passes "
                   '(zeros) or those the client sent')
    p.add_argument('--joint-speed-limit', type=_joint_speeds, metavar='DEG_PER_S',
                   default=(JOINT_SPEED_LIMIT,) * 6,
                   help='safety limit of every joint speed, or six comma separated (default '
                   '180, the top speed of a UR5 joint); beyond it by more than '
                   f'{math.degrees(JOINT_SPEED_TOLERANCE):g} deg/s: protective stop')
    p.add_argument('--tcp-speed-limit', type=float, metavar='M_PER_S', default=TCP_SPEED_LIMIT,
                   help='safety limit of the tool flange speed (default %(default)g); beyond it '
                   f'by more than {TCP_SPEED_TOLERANCE:g} m/s: protective stop')
    p.add_argument('--speed-slider', type=float, metavar='FRACTION', default=1.0,
                   help='speed slider, 0..1 (RTDE target_speed_fraction; also the control '
                   "command 'speed_slider FRACTION' and RTDE speed_slider_fraction)")
    p.add_argument('--trajectory-limiter', choices=tuple(LIMITED_MOTIONS), default='movej',
                   help='motions the speed slider scales and the controller slows to stay '
                   'within the limits (speed_scaling): moveJ only, or also speedJ and servoJ; '
                   'never directTorque')
    return p


@stopping.claimed()
def main(argv=None):
    """Run the stand-in until SIGTERM or SIGINT (one while it starts too)."""
    args = build_parser().parse_args(argv)
    if not 0 < args.control_port < 65536 or args.control_port in (RTDE_PORT, DASHBOARD_PORT,
                                                                  SCRIPT_PORT):
        build_parser().error(f'--control-port {args.control_port} is not a free port number')
    if not args.payload_mass >= 0:
        build_parser().error('--payload-mass must be >= 0')
    try:
        limits = SafetyLimits(joint_speed=args.joint_speed_limit,
                              tcp_speed=args.tcp_speed_limit)
        controller = Controller(args.version, args.q0, args.payload_mass, args.payload_cog,
                                args.protective_stop_pauses, args.unlock_delay,
                                args.torque_scales, args.fault, limits=limits,
                                trajectory_limiter=args.trajectory_limiter,
                                speed_slider=args.speed_slider)
    except ValueError as error:
        build_parser().error(str(error))
    stop = stopping.requested
    servers = []
    try:
        for port in (RTDE_PORT, DASHBOARD_PORT, SCRIPT_PORT, args.control_port):
            servers.append(socket.create_server((args.host, port), backlog=16))
    except OSError as error:
        print(f'ur_controller_sim: cannot listen on {args.host}: {error}', file=sys.stderr)
        return 1
    controller.started = time.monotonic()
    threads = [threading.Thread(target=tick_loop, args=(controller, stop), daemon=True)]
    for server, handler, track in zip(servers, (serve_rtde, serve_dashboard, serve_script,
                                                serve_control), (True, True, True, False)):
        threads.append(threading.Thread(target=accept_loop, daemon=True,
                                        args=(server, handler, controller, stop, track)))
    for thread in threads:
        thread.start()
    print(f'ready {args.host}', flush=True)
    while not stop.wait(0.2):
        pass
    for server in servers:
        close_socket(server)
    with controller.lock:
        for sock in list(controller.client_sockets):
            close_socket(sock)
    threads[0].join(1.0)
    return 0


if __name__ == '__main__':
    sys.exit(main())
