"""The simulated controller: status, script, registers, arm, faults and the state it reports."""

from dataclasses import asdict
import socket
import sys
import threading
import time

import numpy as np
from vcs_ibvs.arm.sim import ArmSim, ArmSimConfig
from vcs_ibvs.arm.ur5 import BASE_IN_BASE_LINK, UR5Model
from vcs_ibvs.core.rotations import exp_so3, log_so3
from vcs_ibvs.ur_standin import rtde_wire as wire
from vcs_ibvs.ur_standin.control_script import ControlScript, Motion, PROGRAM_NAME, script_program
from vcs_ibvs.ur_standin.dashboard import ROBOT_MODES, RobotStatus, SAFETY_MODES
from vcs_ibvs.ur_standin.motion import ArmDriver, ESTOP_DECEL, PROTECTIVE_STOP_DECEL, ZERO6
from vcs_ibvs.ur_standin.safety import LIMITED_MOTIONS, SafetyLimits

TICK_HZ = 500.0
FAULT_KINDS = ('mute', 'unmute', 'close', 'protective_stop', 'emergency_stop',
               'release_emergency_stop', 'watchdog_expire')
DEFAULT_Q0 = (0.0, -1.4, 1.6, -1.7, -1.5, 0.0)


def pose_transform(pose):
    """Return the 4x4 transform of a UR pose [x, y, z, rx, ry, rz] (rotation vector)."""
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = exp_so3(np.asarray(pose[3:], float)), pose[:3]
    return T


class Controller:
    """The simulated controller: status, script, registers, arm, faults; one lock."""

    def __init__(self, version, q0=DEFAULT_Q0, payload_mass=0.0, payload_cog=(0.0, 0.0, 0.05),
                 protective_stop_pauses=False, unlock_delay=5.0, torque_scales='script',
                 faults=(), limits=None, trajectory_limiter='movej', speed_slider=1.0,
                 kinematic_error=None, tcp_offset=ZERO6):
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
        # the robot's own kinematic calibration, with which the controller computes the TCP
        # pose (the arm's joint readings are the same as the URDF's), and the active TCP
        self.tcp_offset = tuple(float(v) for v in tcp_offset)
        if len(self.tcp_offset) != 6 or not np.all(np.isfinite(self.tcp_offset)):
            raise ValueError(f'tcp_offset must be 6 finite values, got {tcp_offset!r}')
        self.calibrated = UR5Model(pose_transform(self.tcp_offset),
                                   kinematic_error=kinematic_error)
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
            previous = (self.sim.dq.copy(), self.driver.ref.copy())  # for the derivatives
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
            # the state is built only on ticks a stream takes (a CB3 stream: one in four)
            due = [connection for connection in self.connections if connection.due()]
            snapshot = self._values(dt, twist, previous) if due else None
        for connection in due:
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

    def _values(self, dt, twist, previous):
        """Return the RTDE outputs of this tick; ``previous``: (dq, ref) one tick before."""
        sim, status, driver = self.sim, self.status, self.driver
        q, dq, ref = sim.q, sim.dq, driver.ref
        R, p = self.calibrated.marker_pose(q)
        B = BASE_IN_BASE_LINK.T  # base_link -> the controller's Base frame
        pose = list(B @ p) + list(log_so3(B @ R))
        twist = np.concatenate([B @ twist[:3], B @ twist[3:]]).tolist()
        prev_dq, prev_ref = previous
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
            self.script = ControlScript(text, self.step_time, self.torque_scales,
                                        self.tcp_offset)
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
