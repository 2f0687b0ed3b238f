"""
Hold and commander through the node processes (sim_arm, and ur_driver on the UR stand-in).

A hold holds an arm with a payload nobody told the controller of, and only the commander
moves the arm. The scenarios are those of ``python -m vcs_ibvs.studies.hold_figures``.
"""

import pytest
from vcs_ibvs.studies.hold_figures import second_commander, sim_arm_hold, ur_driver_hold

pytestmark = pytest.mark.process


@pytest.mark.parametrize('mode', ['torque', 'velocity'])
def test_sim_arm_holds_an_unknown_payload(tmp_path, mode):
    """Defect: in torque mode the held tool fell 198 mm in 3 s with 1.5 kg."""
    run = sim_arm_hold(str(tmp_path), mode, 1.5)
    assert run['state'] == 'position_hold' and run['drift_mm'] <= 1.0, run


def test_sim_arm_latches_a_load_the_hold_cannot_carry(tmp_path):
    run = sim_arm_hold(str(tmp_path), 'torque', 5.0, seconds=1.0)
    assert run['state'] == 'fault' and run['fault'].startswith('hold_drift'), run
    # stopped at the bound (5 mm) and kept there by the arm's own velocity loop
    assert run['drift_mm'] < 8.0, run


def test_ur_driver_holds_an_unknown_payload_in_torque_mode(tmp_path):
    run = ur_driver_hold(str(tmp_path), 1.5)
    assert run['state'] == 'running' and run['joint_state'] == 'position_hold', run
    assert run['drift_mm'] <= 2.0, run


@pytest.mark.parametrize('arm', ['sim_arm', 'ur_driver'])
def test_a_second_publisher_stops_the_arm_and_is_named(tmp_path, arm):
    """Defect: a second node's 0.3 rad/s moved wrist 3 by 0.695 rad, and nobody warned."""
    run = second_commander(str(tmp_path), arm)
    assert run['state'] == ('fault' if arm == 'sim_arm' else 'commander'), run  # ur_driver:
    # its status's 'commander' key holds the verdict, the state the fault
    assert run['fault'].startswith('commander: 2 publishers on /vcs/joint_reference'), run
    assert '/visual_servo_controller (gid ' in run['fault'] and '/stranger (gid ' in run['fault']
    assert run['moved_rad'] < 0.3 * 0.3, run  # stopped within 0.3 s of 0.3 rad/s, if it moved
    recovered, message = run['recover']
    assert not recovered and 'stranger' in message, run  # while it still publishes
    enabled, message = run['enable']
    assert not enabled and f'/{arm}/status' in message, run
