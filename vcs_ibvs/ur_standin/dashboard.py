"""
The UR dashboard server (port 29999) as a line interpreter, and the robot status it reports.

``RobotStatus`` is the controller-level state shared with the RTDE stream: robot mode, safety
status, program state. ``Dashboard.handle(line)`` answers one command line with one reply line
(without the line end; the server ends lines with LF alone, since ur_rtde compares some replies
exactly).
Replies follow a PolyScope 5 controller where ur_rtde 1.6.5 checks them: ``PolyscopeVersion``
carries ``a.b.c.d``, ``get serial number`` digits only, ``is in remote control`` 'true',
``stop`` 'Stopped', ``play`` 'Starting program', ``pause`` 'Pausing program', ``load``
'Loading program: ...', ``unlock protective stop`` 'Protective stop releasing'. CB3 (3.x)
lacks the 5.6+ commands and answers them as unknown. The caller serialises access.
"""

import time

# RTDE robot_mode and safety_mode numbers of the names the dashboard reports.
ROBOT_MODES = {'NO_CONTROLLER': -1, 'DISCONNECTED': 0, 'CONFIRM_SAFETY': 1, 'BOOTING': 2,
               'POWER_OFF': 3, 'POWER_ON': 4, 'IDLE': 5, 'BACKDRIVE': 6, 'RUNNING': 7}
SAFETY_MODES = {'NORMAL': 1, 'REDUCED': 2, 'PROTECTIVE_STOP': 3, 'RECOVERY': 4,
                'SAFEGUARD_STOP': 5, 'SYSTEM_EMERGENCY_STOP': 6, 'ROBOT_EMERGENCY_STOP': 7,
                'VIOLATION': 8, 'FAULT': 9}
# safety_status_bits: 0 normal, 2 protective stopped, 6 robot e-stopped, 7 e-stopped,
# 10 stopped due to safety (what ur_rtde's isProtectiveStopped/isEmergencyStopped test).
SAFETY_BITS = {'NORMAL': 1 << 0, 'PROTECTIVE_STOP': (1 << 2) | (1 << 10),
               'ROBOT_EMERGENCY_STOP': (1 << 6) | (1 << 7) | (1 << 10)}
RUNTIME_STATES = {'STOPPED': 1, 'PLAYING': 2, 'PAUSED': 4}
PROGRAM_STATES = tuple(RUNTIME_STATES)


class RobotStatus:
    """
    Robot mode, safety status and program state of the simulated controller.

    ``protective_stop_pauses`` chooses what a protective stop does to a running program:
    PAUSED (True) or STOPPED (False, the default). ``unlock_delay`` is the time (s) after a
    protective stop before ``unlock protective stop`` is accepted (5 s on PolyScope 5).
    """

    def __init__(self, protective_stop_pauses=False, unlock_delay=5.0, clock=time.monotonic):
        self.robot_mode = 'RUNNING'
        self.safety = 'NORMAL'
        self.program_state = 'STOPPED'
        self.program_name = '<unnamed>'
        self.loaded_program = None
        self.protective_stop_pauses = protective_stop_pauses
        self.unlock_delay = float(unlock_delay)
        self.clock = clock
        self.stopped_at = None
        self.estop_pressed = False

    @property
    def runtime_state(self):
        """Return the RTDE runtime_state number."""
        return RUNTIME_STATES[self.program_state]

    @property
    def robot_status_bits(self):
        """Return the RTDE robot_status_bits: bit 0 power on, bit 1 program running."""
        powered = self.robot_mode in ('POWER_ON', 'IDLE', 'BACKDRIVE', 'RUNNING')
        return int(powered) | (int(self.program_state == 'PLAYING') << 1)

    @property
    def safety_status_bits(self):
        """Return the RTDE safety_status_bits."""
        return SAFETY_BITS[self.safety]

    @property
    def can_move(self):
        """Return whether the arm may follow commands (running, no stop active)."""
        return self.robot_mode == 'RUNNING' and self.safety == 'NORMAL'

    def start_program(self, name):
        """Start program ``name`` (PLAYING); return False when the robot cannot run it."""
        if not self.can_move:
            return False
        self.program_state, self.program_name = 'PLAYING', name
        return True

    def stop_program(self):
        """Stop the program; return whether one was running or paused."""
        was = self.program_state != 'STOPPED'
        self.program_state = 'STOPPED'
        return was

    def protective_stop(self):
        """Enter a protective stop: safety PROTECTIVE_STOP, the program paused or stopped."""
        if self.safety == 'NORMAL':
            self.safety = 'PROTECTIVE_STOP'
            self.stopped_at = self.clock()
        if self.program_state == 'PLAYING':
            self.program_state = 'PAUSED' if self.protective_stop_pauses else 'STOPPED'

    def emergency_stop(self):
        """Press the robot's emergency stop: program stopped, arm powered off."""
        self.safety, self.estop_pressed = 'ROBOT_EMERGENCY_STOP', True
        self.program_state, self.robot_mode = 'STOPPED', 'POWER_OFF'

    def release_emergency_stop(self):
        """Release the emergency-stop button; the arm stays off until powered on."""
        self.estop_pressed = False

    def unlock_protective_stop(self):
        """Return the dashboard reply to an unlock request, clearing the stop if allowed."""
        if self.safety == 'PROTECTIVE_STOP':
            if self.clock() - self.stopped_at < self.unlock_delay:
                return (f'Cannot unlock protective stop until {self.unlock_delay:g}s after '
                        'occurrence. Always inspect cause of protective stop before unlocking')
            self.safety = 'NORMAL'  # a paused program stays paused: 'play' resumes it
        return 'Protective stop releasing'

    def close_safety_popup(self):
        """Close the safety popup; a released emergency stop then returns to NORMAL."""
        if self.safety == 'ROBOT_EMERGENCY_STOP' and not self.estop_pressed:
            self.safety = 'NORMAL'

    def power_on(self):
        """Power the arm on (IDLE, brakes engaged); refused during an emergency stop."""
        if self.safety == 'ROBOT_EMERGENCY_STOP' or self.robot_mode not in ('POWER_OFF',):
            return self.robot_mode in ('IDLE', 'RUNNING')
        self.robot_mode = 'IDLE'
        return True

    def power_off(self):
        """Power the arm off; the program stops."""
        self.robot_mode, self.program_state = 'POWER_OFF', 'STOPPED'

    def brake_release(self):
        """Release the brakes of a powered arm (RUNNING)."""
        if self.robot_mode == 'IDLE':
            self.robot_mode = 'RUNNING'


def parse_version(text):
    """Return (major, minor, bugfix, build) of 'a.b.c' or 'a.b.c.d'; ValueError otherwise."""
    parts = text.strip().split('.')
    if len(parts) not in (3, 4) or not all(p.isdigit() for p in parts):
        raise ValueError(f'PolyScope version must be a.b.c or a.b.c.d, got {text!r}')
    version = tuple(int(p) for p in parts) + ((0,) if len(parts) == 3 else ())
    if version[0] not in (3, 5):
        raise ValueError(f'unsupported PolyScope version {text!r}: use 3.x (CB3) or 5.x '
                         '(e-Series); ur_rtde dereferences a null dashboard client on 10.x')
    return version


class Dashboard:
    """Interpret dashboard command lines for ``status`` at PolyScope ``version``."""

    def __init__(self, status, version, serial='20185500001', model='UR5'):
        self.status, self.version = status, tuple(version)
        self.serial, self.model = serial, model
        self.log = []
        self.closed = False

    @property
    def welcome(self):
        """Return the line a dashboard server sends when a client connects."""
        return 'Connected: Universal Robots Dashboard Server'

    def _polyscope_version(self):
        v = self.version
        return f'URSoftware {v[0]}.{v[1]}.{v[2]}.{v[3]} (Jan 01 2024)'

    def _program_state(self):
        name = self.status.loaded_program or self.status.program_name
        return f'{self.status.program_state} {name}'

    def handle(self, line):
        """Return the reply (no newline) to one command ``line``."""
        command = line.strip()
        self.log.append(command)
        lower = command.lower()
        s = self.status
        simple = {
            'polyscopeversion': self._polyscope_version,
            'robotmode': lambda: f'Robotmode: {s.robot_mode}',
            'safetystatus': lambda: f'Safetystatus: {s.safety}',
            'safetymode': lambda: f'Safetymode: {s.safety}',
            'programstate': self._program_state,
            'running': lambda: f'Program running: {str(s.program_state == "PLAYING").lower()}',
            'get robot model': lambda: self.model,
            'get loaded program': lambda: (f'Loaded program: {s.loaded_program}'
                                           if s.loaded_program else 'No program loaded'),
            'isprogramsaved': lambda: f'True {s.loaded_program or s.program_name}',
            'power on': lambda: 'Powering on' if s.power_on() else 'Failed to execute: power on',
            'power off': lambda: s.power_off() or 'Powering off',
            'brake release': lambda: s.brake_release() or 'Brake releasing',
            'unlock protective stop': s.unlock_protective_stop,
            'close safety popup': lambda: s.close_safety_popup() or 'closing safety popup',
            'close popup': lambda: 'closing popup',
            'restart safety': lambda: 'Restarting safety',
            'play': self._play,
            'stop': self._stop,
            'pause': self._pause,
            'quit': self._quit,
            'shutdown': lambda: 'Shutting down',
        }
        if self.version[:2] >= (5, 6):
            simple['get serial number'] = lambda: self.serial
            simple['is in remote control'] = lambda: 'true'
        if lower in simple:
            return simple[lower]()
        for prefix, reply in (('load ', self._load), ('popup ', lambda _: 'showing popup'),
                              ('addtolog ', lambda _: 'Added log message'),
                              ('setuserrole ', lambda r: f'Setting user role: {r}')):
            if lower.startswith(prefix):
                return reply(command[len(prefix):].strip())
        return f"could not understand: '{command}'"

    def _play(self):
        s = self.status
        if s.program_state == 'PAUSED' and s.can_move:
            s.program_state = 'PLAYING'
            return 'Starting program'
        if s.loaded_program and s.start_program(s.loaded_program):
            return 'Starting program'
        return 'Failed to execute: play'

    def _stop(self):
        # 'Stopped' also when nothing runs: ur_rtde sends stop right after its stopScript
        # has ended the program, and requires exactly this reply.
        self.status.stop_program()
        return 'Stopped'

    def _pause(self):
        if self.status.program_state != 'PLAYING':
            return 'Failed to execute: pause'
        self.status.program_state = 'PAUSED'
        return 'Pausing program'

    def _quit(self):
        self.closed = True
        return 'Disconnected'

    def _load(self, name):
        if not name.endswith('.urp'):
            return f'File not found: {name}'
        self.status.stop_program()
        self.status.loaded_program = name
        return f'Loading program: {name}'
