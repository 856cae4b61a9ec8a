"""Tests of the simulated rig: DAQ/amplifier model, encoders, lock-step timing, safety."""

import math

from fivebar_daq.hardware import HardwareError, HardwareInterface
from fivebar_daq.params import FAKE_HARDWARE_SPEC
from fivebar_daq.sim_hardware import SimulatedHardware, SimulatedHardwareConfig
from fivebar_dynamics.plant import PlantParams
from fivebar_kinematics import rig
from fivebar_kinematics.params import RIG_SPEC
import numpy as np
import pytest


def _started(**overrides):
    hw = SimulatedHardware(**overrides)
    hw.configure()
    hw.start()
    return hw


def test_is_a_hardware_interface():
    hw = SimulatedHardware()
    assert isinstance(hw, HardwareInterface)
    assert hw.period == pytest.approx(1.0 / rig.RATE_HZ)
    assert hw.torque_limit == pytest.approx(rig.VOLTAGE_LIMIT / rig.VOLTS_PER_NM)


def test_first_reading_is_the_initial_angle_wherever_the_mechanism_is():
    hw = _started(initial_angles=(1.7, 1.4))
    first = hw.read_positions()
    # the counter starts at 90° even though the mechanism really is at (1.7, 1.4) rad
    assert np.allclose(first, rig.HOME_ANGLES, atol=0.5 * rig.ENCODER_RESOLUTION)
    assert np.allclose(hw.true_state().q, (1.7, 1.4), atol=1e-9)
    hw.close()


def test_quantization_step_is_exactly_one_encoder_count():
    # frictionless, coasting slowly: less than one count per period, so the readings walk
    # through every count
    hw = _started(plant=PlantParams(viscous_friction=0.0, coulomb_friction=0.0,
                                    static_friction=0.0))
    hw.plant.reset(rig.HOME_ANGLES, (0.02, -0.013))
    readings = np.array([hw.read_positions() for _ in range(400)])
    hw.close()
    counts = (readings - rig.INITIAL_ANGLE) / rig.ENCODER_RESOLUTION
    assert np.allclose(counts, np.round(counts), atol=1e-6)
    assert rig.ENCODER_RESOLUTION == 2.0 * math.pi / 39000
    steps = np.abs(np.diff(readings, axis=0))
    nonzero = steps[steps > 0.0]
    assert nonzero.size > 100
    assert nonzero.min() == pytest.approx(rig.ENCODER_RESOLUTION, rel=1e-9)
    assert nonzero.max() == pytest.approx(rig.ENCODER_RESOLUTION, rel=1e-9)
    travel = np.abs(readings[-1] - readings[0]) / rig.ENCODER_RESOLUTION
    assert np.all(travel > 100)
    # the reading is the true angle rounded to the nearest count
    assert np.abs(readings[-1] - hw.true_state().q).max() <= 0.5 * rig.ENCODER_RESOLUTION


def test_unquantized_readings_follow_the_true_angle():
    hw = _started(quantize=False)
    hw.set_enable(True)
    hw.write_torques((0.02, 0.0))
    for _ in range(10):
        reading = hw.read_positions()
    assert np.allclose(reading, hw.true_state().q, atol=1e-12)
    hw.close()


def test_clamp_writing_one_newton_metre_applies_the_voltage_limit():
    hw = _started()
    hw.set_enable(True)
    applied = hw.write_torques((1.0, -1.0))
    limit = rig.VOLTAGE_LIMIT / rig.VOLTS_PER_NM
    assert applied == pytest.approx((limit, -limit), rel=1e-12)
    assert hw.last_voltages == pytest.approx((rig.VOLTAGE_LIMIT, -rig.VOLTAGE_LIMIT))
    hw.read_positions()
    assert hw.applied_torque == pytest.approx((limit, -limit), rel=1e-12)
    small = hw.write_torques((0.01, 0.02))
    assert small == pytest.approx((0.01, 0.02), rel=1e-12)
    hw.close()


def test_disabled_amplifier_gives_no_motion_whatever_the_voltage():
    hw = _started()
    assert not hw.enabled
    q0 = hw.true_state().q
    for _ in range(100):
        hw.write_torques((0.1, -0.1))
        hw.read_positions()
    assert hw.last_voltages == pytest.approx((0.1 * rig.VOLTS_PER_NM, -0.1 * rig.VOLTS_PER_NM))
    assert np.array_equal(hw.true_state().q, q0)
    assert np.array_equal(hw.applied_torque, np.zeros(2))
    hw.set_enable(True)
    hw.write_torques((0.1, -0.1))
    for _ in range(20):
        hw.read_positions()
    moved = hw.true_state().q - q0
    assert moved[0] > 1e-3 and moved[1] < -1e-3
    hw.close()


def test_lock_step_each_read_advances_one_period():
    hw = _started()
    for k in range(1, 11):
        hw.read_positions()
        assert hw.true_state().t == pytest.approx(k / rig.RATE_HZ, abs=1e-12)
    hw.period = 1e-3  # the node may run at 1 kHz
    hw.read_positions()
    assert hw.true_state().t == pytest.approx(10 / rig.RATE_HZ + 1e-3, abs=1e-12)
    assert hw.reads == 11
    with pytest.raises(ValueError):
        hw.period = 0.0
    with pytest.raises(ValueError):
        hw.period = math.nan
    hw.close()


def test_io_delay_applies_each_voltage_that_many_periods_later():
    hw = _started(io_delay=2)
    hw.set_enable(True)
    applied = []
    for k in range(6):
        hw.write_torques((0.001 * (k + 1), 0.0))
        hw.read_positions()
        applied.append(hw.applied_torque[0])
    assert applied == pytest.approx([0.0, 0.0, 0.001, 0.002, 0.003, 0.004], abs=1e-15)
    # dropping enable cuts the output at once and flushes the delay line
    hw.set_enable(False)
    hw.read_positions()
    assert hw.applied_torque[0] == 0.0
    hw.set_enable(True)
    hw.read_positions()
    assert hw.applied_torque[0] == 0.0
    hw.close()


def _record(seed, noise=2e-4):
    hw = _started(seed=seed, position_noise=noise,
                  plant=PlantParams(torque_noise=2e-3))
    hw.set_enable(True)
    out = []
    for k in range(60):
        hw.write_torques((0.02 * math.sin(0.1 * k), 0.01))
        out.append(hw.read_positions())
    out.append(hw.true_state().q)
    hw.close()
    return np.array(out)


def test_same_seed_gives_identical_runs_with_noise_on():
    a = _record(seed=7)
    b = _record(seed=7)
    c = _record(seed=8)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)
    # the noise is really there: readings are no longer whole counts
    counts = (a[:-1] - rig.INITIAL_ANGLE) / rig.ENCODER_RESOLUTION
    assert np.abs(counts - np.round(counts)).max() > 0.05


def test_external_force_pushes_the_end_effector():
    hw = _started()
    hw.set_enable(True)
    y0 = hw.plant.end_effector()[1]
    hw.set_external_force(0.0, -2.0)
    for _ in range(40):
        hw.write_torques((0.0, 0.0))
        hw.read_positions()
    assert hw.plant.end_effector()[1] < y0 - 1e-3
    with pytest.raises(ValueError):
        hw.set_external_force(math.nan, 0.0)
    hw.close()


def test_nan_torque_is_rejected_and_zeroes_the_outputs():
    hw = _started()
    hw.set_enable(True)
    hw.write_torques((0.05, 0.05))
    with pytest.raises(ValueError):
        hw.write_torques((math.nan, 0.0))
    assert np.array_equal(hw.last_voltages, np.zeros(2))
    with pytest.raises(ValueError):
        hw.write_torques((0.0, math.inf))
    with pytest.raises(ValueError):
        hw.write_torques((0.0, 0.0, 0.0))
    hw.read_positions()
    assert np.array_equal(hw.applied_torque, np.zeros(2))
    hw.close()


def test_safe_stop_and_close_leave_zero_volts_and_enable_low():
    hw = SimulatedHardware()
    assert hw.safe_stop() is True  # nothing to stop, never raises
    assert hw.close() is True
    hw.configure()
    hw.start()
    hw.set_enable(True)
    hw.write_torques((0.08, -0.08))
    hw.read_positions()
    assert hw.safe_stop() is True
    assert np.array_equal(hw.last_voltages, np.zeros(2))
    assert not hw.enabled
    hw.read_positions()
    assert np.array_equal(hw.applied_torque, np.zeros(2))
    hw.set_enable(True)
    hw.write_torques((0.08, -0.08))
    assert hw.close() is True
    assert hw.close() is True  # idempotent
    assert np.array_equal(hw.last_voltages, np.zeros(2))
    assert not hw.enabled
    with pytest.raises(HardwareError):
        hw.read_positions()
    with pytest.raises(HardwareError):
        hw.write_torques((0.0, 0.0))


def test_reconfigure_puts_the_device_back_at_home():
    hw = _started()
    hw.set_enable(True)
    hw.write_torques((0.05, 0.05))
    for _ in range(20):
        hw.read_positions()
    assert not np.allclose(hw.true_state().q, rig.HOME_ANGLES)
    hw.close()
    hw.configure()
    hw.start()
    assert np.allclose(hw.true_state().q, rig.HOME_ANGLES)
    assert hw.read_positions() == pytest.approx(rig.HOME_ANGLES)
    hw.close()


def test_context_manager_closes():
    with SimulatedHardware() as hw:
        hw.set_enable(True)
        hw.write_torques((0.01, 0.01))
        hw.read_positions()
    assert not hw.configured and not hw.enabled
    assert np.array_equal(hw.last_voltages, np.zeros(2))


@pytest.mark.parametrize('bad', [
    {'rate_hz': 0.0}, {'rate_hz': math.inf}, {'io_delay': -1}, {'io_delay': 1.5},
    {'position_noise': -1e-3}, {'initial_angles': (1.0,)}, {'initial_angles': (1.0, math.nan)},
    {'counts_per_rev': 0}, {'quantize': 1}, {'volts_per_nm': 0.0}, {'plant': {}},
])
def test_config_rejects_bad_values(bad):
    with pytest.raises(ValueError):
        SimulatedHardwareConfig(**bad)


def test_config_from_flat_mapping():
    cfg = SimulatedHardwareConfig.from_dict({'io_delay': 1, 'position_noise': 1e-4,
                                             'coulomb_friction': [1e-3, 2e-3],
                                             'static_friction': [1e-3, 2e-3],
                                             'initial_angles': [1.5, 1.6]})
    assert cfg.io_delay == 1 and cfg.initial_angles == (1.5, 1.6)
    assert cfg.plant.coulomb_friction == (1e-3, 2e-3)
    with pytest.raises(ValueError, match='unknown'):
        SimulatedHardwareConfig.from_dict({'io_dealy': 1})
    hw = SimulatedHardware(cfg, seed=3)
    assert hw.config.seed == 3 and hw.config.io_delay == 1


def test_realtime_clock_advances_by_elapsed_time():
    import time as _time
    hw = SimulatedHardware(clock='realtime', rate_hz=200.0, max_step=0.05)
    assert hw.period is None  # the I/O loop differentiates with its measured dt
    hw.configure()
    hw.start()
    try:
        hw.read_positions()
        t0 = hw.true_state().t
        _time.sleep(0.03)
        hw.read_positions()
        advanced = hw.true_state().t - t0
        assert 0.029 <= advanced <= 0.05 + 1e-9
        _time.sleep(0.12)  # a stall longer than max_step advances by max_step only
        t1 = hw.true_state().t
        hw.read_positions()
        assert hw.true_state().t - t1 == pytest.approx(0.05, abs=1e-3)
    finally:
        hw.close()


def test_clock_must_be_known():
    with pytest.raises(ValueError, match='clock'):
        SimulatedHardwareConfig(clock='wall')


def test_config_rules_and_defaults_are_the_node_spec():
    # one place per rule: the config refuses what fake_hardware_node's parameter refuses
    for bad, field in [({'position_noise': 1.0}, 'position_noise'),
                       ({'io_delay': 101}, 'io_delay'), ({'rate_hz': 6000.0}, 'rate_hz'),
                       ({'voltage_limit': 11.0}, 'voltage_limit'), ({'seed': -1}, 'seed'),
                       ({'clock': 'wall'}, 'clock')]:
        with pytest.raises(ValueError, match=f'SimulatedHardwareConfig.{field}'):
            SimulatedHardwareConfig(**bad)
    # and one place per default
    cfg = SimulatedHardwareConfig()
    defaults = FAKE_HARDWARE_SPEC.defaults()
    assert (cfg.rate_hz, cfg.io_delay, cfg.position_noise, cfg.seed, cfg.quantize) == (
        defaults['rate_hz'], defaults['io_delay'], defaults['noise'], defaults['seed'],
        defaults['quantize'])
    assert cfg.initial_angles == defaults['initial_angles'] == rig.HOME_ANGLES
    assert cfg.clock == 'lockstep' and defaults['sim_clock'] == 'realtime'  # library vs node


def test_config_from_the_node_parameters():
    values = (RIG_SPEC + FAKE_HARDWARE_SPEC).validate({
        'l2': 0.13, 'noise': 1e-4, 'io_delay': 1, 'pulses_per_rev': 1000,
        'sim_clock': 'lockstep', 'plant.coulomb_friction': [1e-3, 1e-3],
        'initial_angles': [1.5, 1.6]})
    cfg = SimulatedHardwareConfig.from_parameters(values)
    assert cfg.geometry.l2 == 0.13 and cfg.counts_per_rev == 4000
    assert (cfg.position_noise, cfg.io_delay, cfg.clock) == (1e-4, 1, 'lockstep')
    assert cfg.plant.coulomb_friction == (1e-3, 1e-3) and cfg.initial_angles == (1.5, 1.6)
    assert cfg.plant.gravity_direction is None  # [0, 0]: the rig lies flat
