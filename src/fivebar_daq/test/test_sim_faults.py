"""
The fake hardware's simulated wiring faults (``fault.*``): between the node's view and the plant.

Each fault is checked against the plant's true state: what the encoders report, and which
torque reaches which motor, for SimulatedHardware in lock-step, for the device process client
(``sim_device: process``) and through the node's parameters (``from_parameters``).
"""

import math

from fivebar_daq.params import FAKE_HARDWARE_SPEC, FAULT_SPEC
from fivebar_daq.sim_hardware import (faulted_travel, faulted_volts, SimulatedHardware,
                                      SimulatedHardwareConfig)
from fivebar_kinematics import rig
from fivebar_kinematics.params import RIG_SPEC
from fivebar_parameters.spec import ParameterError
import numpy as np
import pytest

HOME = math.radians(rig.INITIAL_ANGLE_DEG)


def drive(torque, periods=20, **faults):
    """Apply ``torque`` (node view) for ``periods``; return (reported travel, true travel)."""
    hw = SimulatedHardware(SimulatedHardwareConfig(**faults))
    hw.configure()
    hw.set_enable(True)
    hw.start()
    start = hw.true_state().q
    for _ in range(periods):
        hw.read_positions()
        hw.write_torques(torque)
    reported = hw.read_positions() - HOME
    true = hw.true_state().q - start
    hw.close()
    return reported, true


def test_no_fault_reports_the_truth_to_a_count():
    reported, true = drive((0.01, 0.0))
    assert true[0] > 0.02  # it moved
    assert np.allclose(reported, true, atol=rig.ENCODER_RESOLUTION)


@pytest.mark.parametrize('joint', [0, 1])
def test_encoder_sign_counts_backwards(joint):
    signs = [1, 1]
    signs[joint] = -1
    torque = (0.01, 0.0) if joint == 0 else (0.0, 0.01)
    reported, true = drive(torque, fault_encoder_sign=tuple(signs))
    assert true[joint] > 0.02
    assert reported[joint] == pytest.approx(-true[joint], abs=rig.ENCODER_RESOLUTION)
    other = 1 - joint
    assert reported[other] == pytest.approx(true[other], abs=rig.ENCODER_RESOLUTION)


def test_swap_outputs_drives_the_other_motor():
    reported, true = drive((0.01, 0.0), fault_swap_outputs=True)
    assert true[1] > 0.02 and abs(true[0]) < true[1] / 2  # motor 2 moved, motor 1 coupled
    assert np.allclose(reported, true, atol=rig.ENCODER_RESOLUTION)  # encoders are right


@pytest.mark.parametrize('joint', [0, 1])
def test_dead_encoder_counts_nothing(joint):
    torque = (0.01, 0.0) if joint == 0 else (0.0, 0.01)
    reported, true = drive(torque, fault_dead_encoder=joint)
    assert true[joint] > 0.02
    assert reported[joint] == 0.0
    assert abs(reported[1 - joint]) > 0.0  # the coupled joint still counts


@pytest.mark.parametrize('motor', [0, 1])
def test_dead_amplifier_gives_no_torque(motor):
    torque = (0.01, 0.0) if motor == 0 else (0.0, 0.01)
    reported, true = drive(torque, fault_dead_amplifier=motor)
    assert np.all(true == 0.0) and np.all(reported == 0.0)
    other = (0.0, 0.01) if motor == 0 else (0.01, 0.0)
    reported, true = drive(other, fault_dead_amplifier=motor)
    assert true[1 - motor] > 0.02  # the other amplifier works


@pytest.mark.parametrize('motor', [0, 1])
def test_motor_reversed_turns_the_other_way(motor):
    torque = [0.0, 0.0]
    torque[motor] = 0.01
    reversed_ = [False, False]
    reversed_[motor] = True
    reported, true = drive(tuple(torque), fault_motor_reversed=tuple(reversed_))
    assert true[motor] < -0.02
    assert np.allclose(reported, true, atol=rig.ENCODER_RESOLUTION)


def test_the_transforms():
    config = SimulatedHardwareConfig(fault_swap_outputs=True, fault_motor_reversed=(True, False))
    assert faulted_volts(config, (1.0, 2.0)) == (-2.0, 1.0)
    config = SimulatedHardwareConfig(fault_dead_amplifier=1)
    assert faulted_volts(config, (1.0, 2.0)) == (1.0, 0.0)
    config = SimulatedHardwareConfig(fault_encoder_sign=(1, -1), fault_dead_encoder=0)
    assert faulted_travel(config, 0, 0.3) == 0.0
    assert faulted_travel(config, 1, 0.3) == -0.3
    assert not SimulatedHardwareConfig().faulty
    assert config.faulty


def test_node_parameters_map_to_the_config_and_are_validated():
    values = dict(RIG_SPEC.defaults())
    values.update(FAKE_HARDWARE_SPEC.defaults())
    values.update({'fault.encoder_sign': (-1, 1), 'fault.swap_outputs': True,
                   'fault.dead_encoder': 1, 'fault.dead_amplifier': 0,
                   'fault.motor_reversed': (False, True)})
    config = SimulatedHardwareConfig.from_parameters(values)
    assert config.fault_encoder_sign == (-1, 1)
    assert config.fault_swap_outputs is True
    assert config.fault_dead_encoder == 1
    assert config.fault_dead_amplifier == 0
    assert config.fault_motor_reversed == (False, True)
    assert set(FAULT_SPEC.names) <= set(FAKE_HARDWARE_SPEC.names)
    with pytest.raises(ParameterError, match='sign'):
        FAKE_HARDWARE_SPEC.validate({**FAKE_HARDWARE_SPEC.defaults(),
                                     'fault.encoder_sign': (1, 0)})
    with pytest.raises(ValueError, match='fault_dead_encoder'):
        SimulatedHardwareConfig(fault_dead_encoder=2)


def test_the_device_process_client_applies_the_same_faults():
    config = SimulatedHardwareConfig(device='process', clock='realtime',
                                     device_name=f'fivebar_simdev_faults_{id(object())}',
                                     device_timeout=1.0, fault_encoder_sign=(-1, 1),
                                     fault_swap_outputs=True)
    hw = SimulatedHardware(config)
    hw.configure()
    try:
        hw.set_enable(True)
        hw.start()
        hw.write_torques((0.01, 0.0))  # swapped: drives motor 2
        import time
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline and hw.true_state().q[1] - HOME < 0.02:
            hw.pet_watchdog()
            hw.write_torques((0.01, 0.0))
            time.sleep(0.002)
        true = hw.true_state().q - HOME
        reported = hw.read_positions() - HOME
        assert true[1] > 0.02, true
        # theta1's encoder counts backwards (the device's reading may be a period newer)
        assert reported[0] == pytest.approx(-true[0], abs=0.01)
        assert reported[1] == pytest.approx(true[1], abs=0.05 * true[1] + 1e-3)
        assert np.sign(reported[0]) == -np.sign(true[0]) or abs(true[0]) < 1e-3
    finally:
        hw.close()
