"""The stand-in's line ports: dashboard (29999), script (30003) and control (30200)."""

import json
import socket
import threading

from vcs_ibvs.ur_standin.control_script import script_program
from vcs_ibvs.ur_standin.controller import close_socket, FAULT_KINDS
from vcs_ibvs.ur_standin.dashboard import Dashboard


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
