"""RTDE framing, recipes and data packages as ur_rtde 1.6.5 uses them."""

import struct

import pytest
from vcs_ibvs.ur_standin import rtde_wire as wire

pytestmark = pytest.mark.unit

# ur_rtde 1.6.5's receive recipe at PolyScope 5.11 (rtde_receive_interface.cpp:123-217)
RECEIVE_511 = (
    'timestamp,target_q,target_qd,target_qdd,target_current,target_moment,actual_q,actual_qd,'
    'actual_current,joint_control_output,actual_TCP_pose,actual_TCP_speed,actual_TCP_force,'
    'target_TCP_pose,target_TCP_speed,actual_digital_input_bits,joint_temperatures,'
    'actual_execution_time,robot_mode,joint_mode,safety_mode,actual_tool_accelerometer,'
    'speed_scaling,target_speed_fraction,actual_momentum,actual_main_voltage,'
    'actual_robot_voltage,actual_robot_current,actual_joint_voltage,'
    'actual_digital_output_bits,runtime_state,standard_analog_input0,standard_analog_input1,'
    'standard_analog_output0,standard_analog_output1,robot_status_bits,safety_status_bits,'
    'ft_raw_wrench,payload,payload_cog,payload_inertia,output_int_register_2,'
    + ','.join(f'output_int_register_{i}' for i in range(12, 20)) + ','
    + ','.join(f'output_double_register_{i}' for i in range(12, 20)) + ',').split(',')[:-1]
CONTROL = ['timestamp', 'robot_status_bits', 'safety_status_bits', 'runtime_state',
           'output_int_register_0', 'output_int_register_1', 'output_int_register_2'] + \
    [f'output_double_register_{i}' for i in range(6)]


def test_frames_reassemble_across_reads_and_count_the_header():
    data = wire.pack(wire.START) + wire.pack(wire.DATA_PACKAGE, b'\x01abc')
    assert data[:3] == struct.pack('>HB', 3, 83)
    reader = wire.FrameReader()
    assert reader.feed(data[:5]) == [(wire.START, b'')]
    assert reader.feed(data[5:]) == [(wire.DATA_PACKAGE, b'\x01abc')]
    with pytest.raises(ValueError, match='less than the header'):
        wire.FrameReader().feed(b'\x00\x01U')


def test_setup_outputs_parses_frequency_and_trailing_comma():
    payload = struct.pack('>d', 500.0) + b'timestamp,actual_q,'
    assert wire.parse_setup_outputs(payload) == (500.0, ['timestamp', 'actual_q'])
    assert wire.parse_setup_inputs(b'input_int_register_0,input_double_register_3,') == \
        ['input_int_register_0', 'input_double_register_3']


def test_recipe_sizes_match_what_ur_rtde_decodes():
    version = (5, 11, 1, 0)
    receive = wire.Recipe(1, RECEIVE_511, [wire.output_type(n, version) for n in RECEIVE_511])
    assert len(RECEIVE_511) == 58 and receive.valid and receive.size == 1177  # verified figure
    control = wire.Recipe(1, CONTROL, [wire.output_type(n, version) for n in CONTROL])
    assert control.size == 81 and control.setup_reply().startswith(
        b'\x01DOUBLE,UINT32,UINT32,UINT32,INT32,INT32,INT32,DOUBLE')


def test_data_packages_round_trip():
    names = ['input_int_register_0', 'input_double_register_0', 'external_force_torque']
    recipe = wire.Recipe(23, names, [wire.input_type(n) for n in names])
    values = {'input_int_register_0': 66, 'input_double_register_0': 1.5,
              'external_force_torque': (1.0, 2.0, 3.0, 4.0, 5.0, 6.0)}
    payload = recipe.pack(values)
    assert payload[0] == 23 and len(payload) == 1 + 4 + 8 + 48
    assert recipe.unpack(payload) == values
    with pytest.raises(ValueError, match='expects'):
        recipe.unpack(payload[:-1])
    with pytest.raises(ValueError, match='needs 6'):
        recipe.pack({**values, 'external_force_torque': (1.0,)})


def test_unknown_and_version_gated_names_are_not_found():
    assert wire.output_type('elbow_position', (5, 11)) == wire.NOT_FOUND  # not in ur_rtde
    assert wire.output_type('actual_current_as_torque', (5, 11)) == wire.NOT_FOUND
    assert wire.output_type('actual_current_as_torque', (5, 23)) == 'VECTOR6D'
    assert wire.output_type('ft_raw_wrench', (3, 15)) == wire.NOT_FOUND
    assert wire.output_type('payload_inertia', (3, 15)) == 'VECTOR6D'
    assert wire.output_type('output_double_register_47', (5, 11)) == 'DOUBLE'
    assert wire.output_type('output_double_register_48', (5, 11)) == wire.NOT_FOUND
    assert wire.input_type('output_int_register_0') == wire.NOT_FOUND
    bad = wire.Recipe(4, ['timestamp', 'x'], ['DOUBLE', wire.NOT_FOUND])
    assert not bad.valid and bad.setup_reply() == b'\x00DOUBLE,NOT_FOUND'


def test_handshake_replies_and_text_messages():
    assert wire.parse_protocol_version(struct.pack('>H', 2)) == 2
    assert wire.protocol_version_reply(True) == b'\x01'
    version = (5, 11, 1, 108318)
    assert wire.controller_version_reply(version) == struct.pack('>IIII', *version)
    assert wire.start_reply(False) == b'\x00'
    message = wire.text_message('Program started', 'Controller', 3)
    assert wire.parse_text_message(message) == ('Program started', 'Controller', 3)
    with pytest.raises(ValueError, match='exceeds'):
        wire.pack(wire.TEXT_MESSAGE, bytes(70000))
