"""
The ``ur_driver`` node's RTDE side, no ROS: ``URBridge`` and its supervised child process.

``URBridge`` owns one ``RTDEReceiveInterface`` and one ``RTDEControlInterface`` (ur_rtde 1.6.5)
and runs all RTDE I/O in its own thread, a loop at the RTDE rate (500 Hz e-Series, 125 Hz
CB3) in step with the stream: each cycle starts when a new sample has arrived, or 1.5 periods
after the last one if none has. Callers hand it the latest command (``submit``) and get the
state through ``on_state`` (each new RTDE sample) and ``on_event`` (state changes), both
called from that thread.

What ur_rtde 1.6.5 does that shapes the loop (see the project's ur-rtde-protocol notes):

- Its Python constructors hold the GIL and block in C++ (the RTDE connect has no timeout; the
  control constructor waits for the first data package without checking the connection). So
  every connection attempt starts with ``probe_controller``, a Python handshake with socket
  timeouts (RTDE 30004 up to the first data package, the dashboard's welcome line on 29999,
  a connect to 30003) that also reads the controller version. The constructors run only
  after it passed, each at most once per bridge; later attempts use ``reconnect()``, which
  releases the GIL, so a dead robot never stalls the caller's threads.
- Real-time commands (speedJ, directTorque, kickWatchdog) return True when disconnected, and
  non-real-time ones (speedStop, stopScript, setWatchdog, reuploadScript) can block for 300 s on
  a dead connection. So every cycle checks ``isConnected()`` of both interfaces, the safety
  status bits and ``isProgramRunning()`` before anything is sent; return values are not
  trusted. Non-real-time calls are made only on a healthy connection, each in a helper thread
  with a deadline: a call that overruns it marks the connection lost.
- A held command expires ``command_timeout`` after it arrived. The arm is then ramped down with
  ``speedJ(0, stop_deceleration)`` (real-time, keeps the watchdog fed) and, once at rest,
  ``speedStop`` ends the script's speed thread (speedStop blocks until the arm is still and
  sends no watchdog kicks meanwhile, so it is issued only at rest).
- ``setWatchdog(watchdog_frequency)`` after every connect and recovery; every cycle sends a
  command or ``kickWatchdog()``. If the loop stalls longer than 1/f the controller stops the
  program, and the bridge reports ``program_stopped``.
- A protective or emergency stop, and a program that stopped for any other reason (watchdog,
  pendant), latch a fault: the held command is dropped, commands are refused, nothing is sent.
  Only ``recover()`` clears it: dashboard ``unlock protective stop`` (needed for a protective
  stop), ``reuploadScript()``, the watchdog again. A protective or emergency stop stays
  latched across reconnects; ``program_stopped`` clears when a reconnect restarts the script.
- directTorque acts only from PolyScope 5.26 in ur_rtde 1.6.5's script (below, the branch is
  empty and the robot ignores the command): torque commands are refused elsewhere with an
  error naming the controller version. Torques go to directTorque unchanged (the robot adds
  its own gravity compensation).
- The controller keeps its RTDE input registers across a program stop and start (UR documents
  no reset; ur_rtde's constructor and ``reconnect()`` write the no-op command 0 before they
  upload the script, ``reuploadScript()`` does not). A script restarted after a fault would
  otherwise find the interrupted speedJ in its command register and run it again, with no
  command being sent. So before every ``reuploadScript()`` the bridge writes command 0
  (``kickWatchdog()``: ur_rtde sends its clear command while the program is stopped), and
  an arm found moving after a restart is ramped to rest. The arm moves again only on a
  command that arrived after the recovery.
- Connection loss: the state becomes ``disconnected``, the held command is dropped, and
  reconnection is retried with exponential back-off between ``reconnect_min_delay`` and
  ``reconnect_max_delay``. After a reconnect the bridge holds (state ``reconnected``: no
  command is sent, the watchdog is kicked) until ``recover()``, unless
  ``resume_after_reconnect``: a publisher that kept streaming must not move the arm without
  an operator. ``close()`` stops the arm (speedStop) and ends the script (stopScript) if the
  connection is healthy.

One concern a module, the public names importable from this package: ``controller`` (ports,
``probe_controller``, what a controller version offers), ``config`` (``BridgeConfig``),
``commands`` (``Limits``, ``CommandRefused``, the checks and the intake), ``connection``
(ur_rtde's interfaces: connect, reconnect, lose, close), ``health`` (states, latched faults,
recovery), ``rtde_robot`` (the UR as the joint-loop host's robot: speedJ, directTorque),
``loop`` (the RTDE loop, which steps the joint-loop host), ``state`` (what the parts share:
the state machine, the command path, the callbacks, the requests), ``bridge`` (``URBridge``,
which composes them), ``interface`` (``Bridge``, the protocol ``URBridge`` and
``BridgeProcess`` implement), ``supervisor`` (``BridgeProcess``: the bridge in a child
process) and ``client`` (that child's side). The parts are objects handed what they work on;
none calls another's private method.
"""

from vcs_ibvs.ur_driver.bridge import URBridge
from vcs_ibvs.ur_driver.commands import Command, CommandRefused, Limits, REFUSAL_REASONS, \
    refuse_unless_running, validate_command
from vcs_ibvs.ur_driver.config import BridgeConfig
from vcs_ibvs.ur_driver.connection import BLOCKING_TIMEOUT, RECEIVE_VARIABLES, \
    RECONNECT_TIMEOUT, RtdeFactory
from vcs_ibvs.ur_driver.controller import DASHBOARD_PORT, default_frequency, format_version, \
    generation, probe_controller, resolve_host, RTDE_PORT, SCRIPT_PORT, TORQUE_MIN_VERSION, \
    torque_refusal
from vcs_ibvs.ur_driver.health import AT_REST, FAULTS, HOLDS, Sample, STATES
from vcs_ibvs.ur_driver.interface import Bridge
from vcs_ibvs.ur_driver.supervisor import BridgeProcess

__all__ = [
    'AT_REST', 'BLOCKING_TIMEOUT', 'Bridge', 'BridgeConfig', 'BridgeProcess', 'Command',
    'CommandRefused',
    'DASHBOARD_PORT', 'FAULTS', 'HOLDS', 'Limits', 'RECEIVE_VARIABLES', 'RECONNECT_TIMEOUT',
    'REFUSAL_REASONS', 'RTDE_PORT', 'RtdeFactory', 'SCRIPT_PORT', 'STATES', 'Sample',
    'TORQUE_MIN_VERSION', 'URBridge', 'default_frequency', 'format_version', 'generation',
    'probe_controller', 'refuse_unless_running', 'resolve_host', 'torque_refusal',
    'validate_command',
]
