"""The dashboard interpreter and the robot status it reports."""

import re

import pytest
from vcs_ibvs.ur_standin.dashboard import Dashboard, parse_version, RobotStatus

pytestmark = pytest.mark.unit


class Clock:
    """A settable clock."""

    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


def test_the_commands_ur_rtde_sends_on_construction():
    d = Dashboard(RobotStatus(), parse_version('5.11.1'))
    assert d.welcome.startswith('Connected: Universal Robots Dashboard Server')
    assert re.search(r'\d+.\d+.\d+.\d+', d.handle('PolyscopeVersion')).group() == '5.11.1.0'
    assert d.handle('get serial number').isdigit()
    assert d.handle('is in remote control') == 'true'
    assert d.handle('stop') == 'Stopped'  # also with nothing running, as ur_rtde expects


def test_cb3_lacks_the_polyscope_5_6_commands():
    d = Dashboard(RobotStatus(), parse_version('3.15.7.106331'))
    assert '3.15.7.106331' in d.handle('PolyscopeVersion')
    assert d.handle('get serial number').startswith('could not understand')


def test_program_state_follows_start_pause_stop_and_load():
    s = RobotStatus()
    d = Dashboard(s, (5, 11, 1, 0))
    assert d.handle('programState') == 'STOPPED <unnamed>'
    assert s.start_program('rtde_control') and s.runtime_state == 2
    assert d.handle('running') == 'Program running: true'
    assert d.handle('pause') == 'Pausing program' and s.runtime_state == 4
    assert d.handle('play') == 'Starting program' and s.program_state == 'PLAYING'
    assert d.handle('stop') == 'Stopped' and s.runtime_state == 1
    assert d.handle('play') == 'Failed to execute: play'
    assert d.handle('load /programs/a.urp') == 'Loading program: /programs/a.urp'
    assert d.handle('get loaded program') == 'Loaded program: /programs/a.urp'
    assert d.handle('play') == 'Starting program'
    assert d.handle('load nothing.txt') == 'File not found: nothing.txt'


def test_protective_stop_unlocks_only_after_the_delay():
    clock = Clock()
    s = RobotStatus(unlock_delay=5.0, clock=clock)
    d = Dashboard(s, (5, 11, 1, 0))
    s.start_program('rtde_control')
    s.protective_stop()
    assert d.handle('safetystatus') == 'Safetystatus: PROTECTIVE_STOP'
    assert s.program_state == 'STOPPED' and s.safety_status_bits & 4 and not s.can_move
    assert d.handle('unlock protective stop').startswith('Cannot unlock protective stop')
    clock.t += 5.0
    assert d.handle('unlock protective stop') == 'Protective stop releasing'
    assert d.handle('safetymode') == 'Safetymode: NORMAL' and s.safety_status_bits == 1


def test_protective_stop_can_pause_and_play_resumes():
    s = RobotStatus(protective_stop_pauses=True, unlock_delay=0.0)
    d = Dashboard(s, (5, 11, 1, 0))
    s.start_program('rtde_control')
    s.protective_stop()
    assert s.program_state == 'PAUSED'
    assert d.handle('play') == 'Failed to execute: play'  # still stopped by safety
    d.handle('unlock protective stop')
    assert d.handle('play') == 'Starting program' and s.program_state == 'PLAYING'


def test_emergency_stop_needs_release_popup_power_and_brakes():
    s = RobotStatus()
    d = Dashboard(s, (5, 11, 1, 0))
    s.emergency_stop()
    assert d.handle('safetystatus') == 'Safetystatus: ROBOT_EMERGENCY_STOP'
    assert s.safety_status_bits & (1 << 7) and d.handle('robotmode') == 'Robotmode: POWER_OFF'
    d.handle('close safety popup')
    assert s.safety == 'ROBOT_EMERGENCY_STOP'  # the button is still pressed
    assert d.handle('power on') == 'Failed to execute: power on'
    s.release_emergency_stop()
    assert d.handle('close safety popup') == 'closing safety popup' and s.safety == 'NORMAL'
    assert d.handle('power on') == 'Powering on' and s.robot_mode == 'IDLE'
    assert d.handle('brake release') == 'Brake releasing' and s.robot_mode == 'RUNNING'
    assert d.handle('power off') == 'Powering off' and s.robot_status_bits == 0


def test_unknown_commands_and_quit():
    d = Dashboard(RobotStatus(), (5, 11, 1, 0))
    assert d.handle('fly') == "could not understand: 'fly'"
    assert d.handle('quit') == 'Disconnected' and d.closed


@pytest.mark.parametrize('text, message', [('5.11', 'a.b.c'), ('five', 'a.b.c'),
                                           ('10.7.0', 'unsupported'), ('4.0.0', 'unsupported')])
def test_bad_versions_are_refused(text, message):
    with pytest.raises(ValueError, match=message):
        parse_version(text)
