"""
The UR controller before ur_rtde connects: its ports, a handshake with timeouts, its version.

``probe_controller`` does in Python, with socket timeouts, what ur_rtde's constructors do
without one (see the package docstring); the version tells the RTDE rate and whether
directTorque acts.
"""

import socket
import struct
import time

RTDE_PORT, DASHBOARD_PORT, SCRIPT_PORT = 30004, 29999, 30003
TORQUE_MIN_VERSION = (5, 26)


def resolve_host(host):
    """Return the IP address of ``host`` (an address or a name); ValueError if there is none."""
    try:
        return socket.getaddrinfo(host, RTDE_PORT, type=socket.SOCK_STREAM)[0][4][0]
    except (socket.gaierror, UnicodeError, ValueError) as error:
        cause = error.strerror if isinstance(error, socket.gaierror) else str(error)
        raise ValueError(f'robot_ip = {host!r} is neither an IP address nor a host name this '
                         f'machine resolves ({cause})') from None


def format_version(version):
    """Return 'major.minor.bugfix' (and '.build' when non-zero) of a version tuple."""
    if version is None:
        return 'unknown'
    parts = list(version[:3]) + ([version[3]] if len(version) > 3 and version[3] else [])
    return '.'.join(str(v) for v in parts)


def generation(version):
    """Return 'CB3' or 'e-Series' (or 'PolyScope X') of a controller version."""
    if version is None:
        return 'unknown'
    return 'CB3' if version[0] < 5 else 'e-Series' if version[0] < 10 else 'PolyScope X'


def default_frequency(version):
    """Return ur_rtde's default RTDE rate for ``version``: 125 Hz on CB3, 500 Hz otherwise."""
    return 125.0 if version[0] <= 3 else 500.0


def torque_refusal(version):
    """Return None if directTorque acts on ``version``, else the error message."""
    if version[0] == 5 and tuple(version[1:2]) >= TORQUE_MIN_VERSION[1:]:
        return None
    return (f'torque mode refused: directTorque needs PolyScope >= 5.26 (the control '
            f'script of ur_rtde 1.6.5 calls direct_torque only from 5.26 and ignores the command '
            f'below); this controller runs {format_version(version)} ({generation(version)})')


def _recv_frame(sock, deadline):
    """Read one RTDE message; return (type, payload)."""
    header = _recv_exact(sock, 3, deadline)
    size, ptype = struct.unpack('>HB', header)
    if size < 3:
        raise ConnectionError(f'RTDE header announces {size} bytes')
    return ptype, _recv_exact(sock, size - 3, deadline)


def _recv_exact(sock, n, deadline):
    data = b''
    while len(data) < n:
        left = deadline - time.monotonic()
        if left <= 0:
            raise TimeoutError('timed out')
        sock.settimeout(left)
        chunk = sock.recv(n - len(data))
        if not chunk:
            raise ConnectionError('closed the connection')
        data += chunk
    return data


def _request(sock, ptype, payload, deadline, accept=()):
    sock.sendall(struct.pack('>HB', 3 + len(payload), ptype) + payload)
    while True:
        got, reply = _recv_frame(sock, deadline)
        if got == ptype:
            return reply
        if got not in accept:  # text messages may precede a reply
            raise ConnectionError(f'answered RTDE request {ptype} with type {got}')


def probe_controller(host, timeout=1.0):
    """
    Check that ``host`` serves a UR controller and return its version (4 ints).

    Does in Python, with ``timeout`` s per port, what ur_rtde's constructors do without one:
    RTDE (30004) protocol version 2, controller version, a one-variable output recipe, START and
    the first data package; the dashboard's (29999) welcome line; a connect to the script port
    (30003). Raises OSError with the port and the cause.
    """
    def step(port, what, action):
        deadline = time.monotonic() + timeout
        try:
            with socket.create_connection((host, port), timeout=timeout) as sock:
                sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                return action(sock, deadline)
        except (OSError, ConnectionError, struct.error) as error:
            cause = error.strerror if isinstance(error, OSError) and error.strerror else \
                str(error) or type(error).__name__
            raise OSError(f'{host}:{port} ({what}): {cause}') from None

    def rtde(sock, deadline):
        if _request(sock, 86, struct.pack('>H', 2), deadline)[:1] != b'\x01':
            raise ConnectionError('refused RTDE protocol version 2')
        version = struct.unpack('>4I', _request(sock, 118, b'', deadline, (77,))[:16])
        reply = _request(sock, 79, struct.pack('>d', 10.0) + b'timestamp', deadline, (77,))
        if b'NOT_FOUND' in reply:
            raise ConnectionError('does not offer the RTDE output "timestamp"')
        if _request(sock, 83, b'', deadline, (77,))[:1] != b'\x01':
            raise ConnectionError('refused to start RTDE synchronisation')
        while _recv_frame(sock, deadline)[0] != 85:
            pass
        return version

    def dashboard(sock, deadline):
        line = b''
        while not line.endswith(b'\n'):
            line += _recv_exact(sock, 1, deadline)
        return line

    def script(sock, deadline):
        return True

    version = step(RTDE_PORT, 'RTDE', rtde)
    step(DASHBOARD_PORT, 'dashboard', dashboard)
    step(SCRIPT_PORT, 'script port', script)
    return version
