"""The RTDE side of the stand-in: one connection per client, its recipes and its stream."""

from collections import deque
import sys
import threading

from vcs_ibvs.ur_standin import rtde_wire as wire
from vcs_ibvs.ur_standin.controller import close_socket, TICK_HZ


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

    def due(self):
        """Advance one tick; return True if the stream takes this tick's state (its rate)."""
        if not self.started:
            return False
        self.phase += self.frequency / TICK_HZ
        if self.phase >= 1.0 - 1e-9:
            self.phase -= 1.0
            return True
        return False

    def offer(self, snapshot):
        """Queue a state that :meth:`due` asked for, for the streamer."""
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


def serve_rtde(controller, sock):
    """Serve one RTDE client."""
    with controller.lock:
        controller.rtde_count += 1
        connection = RtdeConnection(controller, sock, controller.rtde_count)
        controller.connections.add(connection)
    connection.run()
