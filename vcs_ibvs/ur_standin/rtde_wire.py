"""
The RTDE wire format (port 30004) as a UR controller speaks it to ur_rtde 1.6.5; no sockets.

A message is ``>HB`` (size counting the 3 header bytes, package type) and a payload. Recipes
map variable names to RTDE type names; a data package is the recipe id then the fields packed
big-endian in recipe order. The output type table holds the names ur_rtde's own decoder
knows (``robot_state.cpp``); a name outside it is answered NOT_FOUND, as a controller does for
a name it does not offer, because ur_rtde would mis-decode every later field.
"""

import re
import struct

HEADER = struct.Struct('>HB')
MAX_SIZE = 0xFFFF

REQUEST_PROTOCOL_VERSION = 86   # 'V'
GET_URCONTROL_VERSION = 118     # 'v'
TEXT_MESSAGE = 77               # 'M'
DATA_PACKAGE = 85               # 'U'
SETUP_OUTPUTS = 79              # 'O'
SETUP_INPUTS = 73               # 'I'
START = 83                      # 'S'
PAUSE = 80                      # 'P'
PACKAGE_TYPES = (REQUEST_PROTOCOL_VERSION, GET_URCONTROL_VERSION, TEXT_MESSAGE, DATA_PACKAGE,
                 SETUP_OUTPUTS, SETUP_INPUTS, START, PAUSE)

TYPE_FORMATS = {
    'BOOL': '?', 'UINT8': 'B', 'UINT32': 'I', 'UINT64': 'Q', 'INT32': 'i', 'DOUBLE': 'd',
    'VECTOR3D': '3d', 'VECTOR6D': '6d', 'VECTOR6INT32': '6i', 'VECTOR6UINT32': '6I',
}
NOT_FOUND = 'NOT_FOUND'
IN_USE = 'IN_USE'

_VECTOR6D = ('target_q', 'target_qd', 'target_qdd', 'target_current', 'target_moment',
             'actual_q', 'actual_qd', 'actual_qdd', 'actual_current', 'actual_current_as_torque',
             'actual_moment', 'joint_control_output', 'actual_TCP_pose', 'actual_TCP_speed',
             'actual_TCP_force', 'target_TCP_pose', 'target_TCP_speed', 'joint_temperatures',
             'actual_joint_voltage', 'ft_raw_wrench', 'payload_inertia')
_DOUBLE = ('timestamp', 'actual_execution_time', 'speed_scaling', 'target_speed_fraction',
           'actual_momentum', 'actual_main_voltage', 'actual_robot_voltage',
           'actual_robot_current', 'standard_analog_input0', 'standard_analog_input1',
           'standard_analog_output0', 'standard_analog_output1', 'payload')
_OTHER = {
    'actual_tool_accelerometer': 'VECTOR3D', 'payload_cog': 'VECTOR3D',
    'actual_digital_input_bits': 'UINT64', 'actual_digital_output_bits': 'UINT64',
    'runtime_state': 'UINT32', 'robot_status_bits': 'UINT32', 'safety_status_bits': 'UINT32',
    'output_bit_registers0_to_31': 'UINT32', 'output_bit_registers32_to_63': 'UINT32',
    'robot_mode': 'INT32', 'safety_mode': 'INT32', 'joint_mode': 'VECTOR6INT32',
}
OUTPUT_TYPES = {**dict.fromkeys(_VECTOR6D, 'VECTOR6D'), **dict.fromkeys(_DOUBLE, 'DOUBLE'),
                **_OTHER}
# the I/O inputs ur_rtde's RTDEIOInterface sets up (types as the RTDE guide lists them)
_UINT8_INPUTS = ('standard_digital_output_mask', 'standard_digital_output',
                 'configurable_digital_output_mask', 'configurable_digital_output',
                 'tool_digital_output_mask', 'tool_digital_output',
                 'standard_analog_output_mask', 'standard_analog_output_type')
INPUT_TYPES = {'external_force_torque': 'VECTOR6D', 'speed_slider_mask': 'UINT32',
               'speed_slider_fraction': 'DOUBLE', 'input_bit_registers0_to_31': 'UINT32',
               'input_bit_registers32_to_63': 'UINT32', 'standard_analog_output_0': 'DOUBLE',
               'standard_analog_output_1': 'DOUBLE', **dict.fromkeys(_UINT8_INPUTS, 'UINT8')}
_REGISTER = re.compile(r'^(input|output)_(int|double)_register_(\d+)$')
REGISTERS = 48  # 0-23 general purpose, 24-47 upper range

# Outputs a controller offers only from some version on: (CB3 minimum, e-Series minimum);
# None means not on that generation. ur_rtde asks for them by the same rules.
_SINCE = {
    'actual_current_as_torque': (None, (5, 23)),
    'ft_raw_wrench': (None, (5, 9)),
    'payload': ((3, 11), (5, 5)),
    'payload_cog': ((3, 11), (5, 5)),
    'payload_inertia': ((3, 15), (5, 11)),
}


def register_type(name, direction):
    """Return the RTDE type of register ``name`` for 'input' or 'output', else None."""
    m = _REGISTER.match(name)
    if not m or m.group(1) != direction or int(m.group(3)) >= REGISTERS:
        return None
    return 'INT32' if m.group(2) == 'int' else 'DOUBLE'


def output_registers():
    """Return every output int/double register at its power-on value (0)."""
    names = {f'output_int_register_{i}': 0 for i in range(REGISTERS)}
    names.update({f'output_double_register_{i}': 0.0 for i in range(REGISTERS)})
    return names


def offered(name, version):
    """Return whether a controller at ``version`` (major, minor, ...) offers output ``name``."""
    since = _SINCE.get(name)
    if since is None:
        return True
    minimum = since[0] if version[0] < 5 else since[1]
    return minimum is not None and tuple(version[:2]) >= minimum


def output_type(name, version):
    """Return the RTDE type name of output ``name`` at ``version``, or NOT_FOUND."""
    kind = OUTPUT_TYPES.get(name) or register_type(name, 'output')
    return kind if kind and offered(name, version) else NOT_FOUND


def input_type(name):
    """Return the RTDE type name of input ``name``, or NOT_FOUND."""
    return INPUT_TYPES.get(name) or register_type(name, 'input') or NOT_FOUND


def pack(ptype, payload=b''):
    """Return one framed message of package type ``ptype``."""
    size = HEADER.size + len(payload)
    if size > MAX_SIZE:
        raise ValueError(f'RTDE message of {size} bytes exceeds {MAX_SIZE}')
    return HEADER.pack(size, ptype) + payload


class FrameReader:
    """Reassemble messages from a byte stream: ``feed(data)`` returns [(type, payload), ...]."""

    def __init__(self):
        self._buffer = bytearray()

    def feed(self, data):
        """Append ``data`` and return the complete messages now available."""
        self._buffer += data
        messages = []
        while len(self._buffer) >= HEADER.size:
            size, ptype = HEADER.unpack_from(self._buffer)
            if size < HEADER.size:
                raise ValueError(f'RTDE header announces {size} bytes, less than the header')
            if len(self._buffer) < size:
                break
            messages.append((ptype, bytes(self._buffer[HEADER.size:size])))
            del self._buffer[:size]
        return messages


def split_names(text):
    """Return the variable names of a comma-separated list (ur_rtde adds a trailing comma)."""
    return [n.strip() for n in text.split(',') if n.strip()]


def parse_setup_outputs(payload):
    """Return (frequency Hz, names) of a SETUP_OUTPUTS payload (protocol version 2)."""
    if len(payload) < 8:
        raise ValueError('SETUP_OUTPUTS payload shorter than its frequency')
    (frequency,) = struct.unpack_from('>d', payload)
    return frequency, split_names(payload[8:].decode('ascii'))


def parse_setup_inputs(payload):
    """Return the names of a SETUP_INPUTS payload."""
    return split_names(payload.decode('ascii'))


class Recipe:
    """A recipe: ``names`` and their RTDE ``types``; packs and unpacks data package bodies."""

    def __init__(self, recipe_id, names, types):
        if len(names) != len(types):
            raise ValueError('a recipe needs one type per name')
        self.id, self.names, self.types = recipe_id, list(names), list(types)
        self.valid = all(t in TYPE_FORMATS for t in self.types)
        fmt = ''.join(TYPE_FORMATS.get(t, '') for t in self.types)
        self._struct = struct.Struct('>B' + fmt)
        self._widths = [int(TYPE_FORMATS[t][0]) if TYPE_FORMATS.get(t, 'x')[0].isdigit() else 0
                        for t in self.types]

    @property
    def size(self):
        """Return the payload size of a data package of this recipe, id byte included."""
        return self._struct.size

    def setup_reply(self):
        """Return the payload of the reply to the setup request: id then the type names."""
        return struct.pack('>B', self.id if self.valid else 0) + ','.join(self.types).encode()

    def pack(self, values):
        """Return a DATA_PACKAGE payload with ``values[name]`` for each name in order."""
        flat = []
        for name, width in zip(self.names, self._widths):
            value = values[name]
            if width:
                if len(value) != width:
                    raise ValueError(f'{name} needs {width} values, got {len(value)}')
                flat.extend(value)
            else:
                flat.append(value)
        return self._struct.pack(self.id, *flat)

    def unpack(self, payload):
        """Return {name: value} of a DATA_PACKAGE payload of this recipe."""
        if len(payload) != self._struct.size:
            raise ValueError(f'recipe {self.id} expects {self._struct.size} bytes, '
                             f'got {len(payload)}')
        flat = self._struct.unpack(payload)
        if flat[0] != self.id:
            raise ValueError(f'data package for recipe {flat[0]} parsed as recipe {self.id}')
        values, i = {}, 1
        for name, width in zip(self.names, self._widths):
            if width:
                values[name] = tuple(flat[i:i + width])
                i += width
            else:
                values[name] = flat[i]
                i += 1
        return values


def protocol_version_reply(accepted=True):
    """Return the REQUEST_PROTOCOL_VERSION reply payload."""
    return struct.pack('>B', 1 if accepted else 0)


def parse_protocol_version(payload):
    """Return the protocol version a client requests."""
    return struct.unpack('>H', payload[:2])[0]


def controller_version_reply(version):
    """Return the GET_URCONTROL_VERSION reply payload for (major, minor, bugfix, build)."""
    return struct.pack('>IIII', *version)


def start_reply(success=True):
    """Return the START (or PAUSE) reply payload."""
    return struct.pack('>B', 1 if success else 0)


def text_message(message, source='vcs_ibvs', level=3):
    """Return a protocol-2 TEXT_MESSAGE payload (levels 0 exception .. 3 info)."""
    msg, src = message.encode()[:255], source.encode()[:255]
    return struct.pack('>B', len(msg)) + msg + struct.pack('>B', len(src)) + src + \
        struct.pack('>B', level)


def parse_text_message(payload):
    """Return (message, source, level) of a protocol-2 TEXT_MESSAGE payload."""
    n = payload[0]
    msg = payload[1:1 + n].decode()
    m = payload[1 + n]
    src = payload[2 + n:2 + n + m].decode()
    return msg, src, payload[2 + n + m]
