"""The emulated register protocol of ur_rtde's control script."""

import pytest
from vcs_ibvs.ur_standin.control_script import ControlScript, DONE, READY, script_program

pytestmark = pytest.mark.unit


def script(offset=0, torque=False, fixed=False):
    """Return a control script as ur_rtde uploads it (version lines kept or stripped)."""
    call = ('direct_torque(torque, viscous_scale=viscous_scale, coulomb_scale=couloumb_scale)'
            if fixed else
            'direct_torque(torque, viscous_scale=viscous_scaling, coulomb_scale=coulomb_scaling)')
    return (f'def rtde_control():\n    global reg_offset_int = {offset}\n'
            '        elif cmd == 26:\n             step_time = get_steptime()\n'
            '        elif cmd == 31:\n             protective_stop()\n'
            '        elif cmd == 66:\n              dummy_op = 1\n'
            + (f'              {call}\n' if torque else '') + 'end\n')


class Bus:
    """Input registers a client writes, with their arrival times."""

    def __init__(self, offset=0):
        self.inputs, self.updated_at, self.offset, self.t = {}, {}, offset, 0.0

    def send(self, cmd, *doubles, ints=()):
        values = {f'input_int_register_{self.offset}': cmd}
        values.update({f'input_int_register_{self.offset + 1 + i}': v for i, v in enumerate(ints)})
        values.update({f'input_double_register_{self.offset + i}': float(v)
                       for i, v in enumerate(doubles)})
        self.inputs.update(values)
        self.updated_at.update(dict.fromkeys(values, self.t))

    def tick(self, s, n=1, done=False):
        for _ in range(n):
            self.t += 0.002
            s.tick(self.t, self.inputs, self.updated_at, done)


def test_program_detection_needs_a_complete_column_0_program():
    assert script_program(script()) == 'rtde_control'
    assert script_program('def rtde_control():\n    x = 1\n    end\n') is None
    assert script_program('def other():\nend\n') == 'other'


def test_rt_commands_stay_ready_and_others_report_done_until_cleared():
    s, bus = ControlScript(script()), Bus()
    assert s.outputs['output_int_register_0'] == READY
    bus.send(9, 0.1, 0, 0, 0, 0, -0.2, 0.5, 0.0)  # speedJ
    bus.tick(s)
    assert s.motion.kind == 'speed' and s.motion.target[5] == -0.2
    assert s.motion.acceleration == 0.5 and s.outputs['output_int_register_0'] == READY
    bus.send(35, 10.0)  # setWatchdog, not real-time
    bus.tick(s, 3)
    assert s.outputs['output_int_register_0'] == DONE and s.watchdog[1] == 10.0
    bus.send(0)
    bus.tick(s)
    assert s.outputs['output_int_register_0'] == READY and not s.executing


def test_speedstop_blocks_until_the_arm_is_at_rest():
    s, bus = ControlScript(script()), Bus()
    bus.send(15, 4.0)
    bus.tick(s, 5)
    assert s.motion.kind == 'stop' and s.motion.acceleration == 4.0
    assert s.outputs['output_int_register_0'] == READY
    bus.tick(s, done=True)
    assert s.outputs['output_int_register_0'] == DONE and s.motion.kind == 'idle'


def test_servoj_and_movej_set_their_targets():
    s, bus = ControlScript(script()), Bus()
    bus.send(11, 1, 2, 3, 4, 5, 6, 0.5, 0.5, 0.008, 0.1, 300)
    bus.tick(s)
    m = s.motion
    assert (m.kind, m.target, m.time, m.lookahead, m.gain) == ('servo', (1, 2, 3, 4, 5, 6),
                                                               0.008, 0.1, 300)
    bus.send(0)
    bus.tick(s)
    bus.send(1, 0, 0, 0, 0, 0, 1, 1.05, 1.4, ints=(0,))  # synchronous moveJ
    bus.tick(s, 3)
    assert s.motion.kind == 'move' and s.blocked == 'move'
    bus.tick(s, done=True)
    assert s.outputs['output_int_register_0'] == DONE


def test_watchdog_stops_the_program_without_input_updates():
    s, bus = ControlScript(script()), Bus()
    bus.send(35, 5.0)
    bus.tick(s)
    for _ in range(20):  # refreshed every 20 ms: keeps running
        bus.send(0)
        bus.tick(s, 10)
    assert s.running
    bus.tick(s, 85)  # 0.19 s since the last update
    assert s.running
    bus.tick(s, 10)
    assert not s.running and s.stop_reason == 'watchdog' and s.watchdog is None


def test_stopscript_ends_the_program():
    s, bus = ControlScript(script()), Bus()
    bus.send(255)
    bus.tick(s)
    assert not s.running and s.stop_reason == 'stopScript'


def test_directtorque_needs_the_function_in_the_uploaded_script():
    s, bus = ControlScript(script(torque=False)), Bus()
    bus.send(66, *range(18))
    bus.tick(s, 3)
    assert s.motion.kind == 'idle' and s.ignored == {66: 3}
    assert s.outputs['output_int_register_0'] == READY


@pytest.mark.parametrize('fixed, mode, expected', [
    (False, 'script', (0.0,) * 6),      # ur_rtde 1.6.5: zero-filled scales reach the robot
    (False, 'sent', (6.0, 7, 8, 9, 10, 11)),
    (True, 'script', (6.0, 7, 8, 9, 10, 11)),  # a script that passes the registers
])
def test_directtorque_friction_scales(fixed, mode, expected):
    s, bus = ControlScript(script(torque=True, fixed=fixed), torque_scales=mode), Bus()
    bus.send(66, *range(18))
    bus.tick(s)
    assert s.motion.kind == 'torque' and s.motion.torque == (0, 1, 2, 3, 4, 5)
    assert s.motion.viscous == expected
    bus.send(0)  # direct_torque no longer called: back to position control
    bus.tick(s)
    assert s.motion.kind == 'idle'


def test_upper_range_offset_steptime_and_protective_stop():
    s, bus = ControlScript(script(offset=24), step_time=0.008), Bus(offset=24)
    assert s.outputs['output_int_register_24'] == READY
    assert s.outputs['output_int_register_26'] & 0xFFFF == 0  # async progress: finished
    bus.send(26)
    bus.tick(s)
    assert s.outputs['output_double_register_24'] == 0.008
    bus.send(31)
    bus.tick(s)
    assert s.requests == ['protective_stop']


def test_bad_torque_scales_mode_is_refused():
    with pytest.raises(ValueError, match='torque_scales'):
        ControlScript(script(), torque_scales='half')
