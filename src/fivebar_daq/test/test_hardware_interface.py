"""
The shared conversions and the HardwareInterface contract, independent of any DAQ backend.

The torque ↔ volts conversion has one home, ``fivebar_kinematics.rig`` (the interface and the
controller both use it); its properties are checked here, where the clamp protects the rig.
"""

import logging
import math

from fivebar_daq.hardware import encoder_angle, HardwareError, HardwareInterface
from fivebar_kinematics import rig
from fivebar_kinematics.rig import torque_to_volts, volts_to_torque
from hypothesis import given, strategies as st
import numpy as np
import pytest

LIMIT = 9.5
GAIN = 91.35
finite = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False, allow_infinity=False)
torque_pairs = st.tuples(finite, finite)
gains = st.floats(min_value=1e-2, max_value=1e3)
limits = st.floats(min_value=1e-3, max_value=10.0)


# ------------------------------------------------------------------ pure conversions

def test_thesis_values():
    """The thesis numbers: 0.05 N·m gives 4.5675 V, 0.2 N·m saturates at 9.5 V."""
    np.testing.assert_allclose(torque_to_volts([0.05, -0.05]), [4.5675, -4.5675], atol=1e-12)
    np.testing.assert_array_equal(torque_to_volts([0.2, -0.2]), [LIMIT, -LIMIT])
    np.testing.assert_allclose(volts_to_torque([LIMIT, 0.0]), [LIMIT / GAIN, 0.0])
    assert (rig.VOLTS_PER_NM, rig.VOLTAGE_LIMIT) == (GAIN, LIMIT)


@given(torque_pairs, gains, limits)
def test_clamp_is_symmetric(torque, gain, limit):
    """Negating the torque negates the voltage, clamp included."""
    volts = torque_to_volts(torque, gain, limit)
    np.testing.assert_array_equal(torque_to_volts(np.negative(torque), gain, limit), -volts)


@given(torque_pairs, gains, limits)
def test_volts_stay_within_limit_and_follow_the_gain_inside(torque, gain, limit):
    """Voltage is gain times torque inside the clamp and exactly ±limit outside."""
    volts = torque_to_volts(torque, gain, limit)
    assert volts.shape == (2,)
    assert np.all(np.abs(volts) <= limit)
    for tau, v in zip(torque, volts):
        if abs(gain * tau) <= limit:
            assert v == pytest.approx(gain * tau, rel=1e-12, abs=1e-300)
        else:
            assert v == math.copysign(limit, tau)


@given(st.tuples(*[st.floats(min_value=LIMIT / GAIN, max_value=1e6)] * 2),
       st.tuples(*[st.sampled_from([1.0, -1.0])] * 2))
def test_saturation_gives_exactly_plus_minus_limit(magnitude, sign):
    """Torques at or beyond the clamp give exactly ±9.5 V and ±9.5/91.35 N·m applied."""
    torque = np.multiply(magnitude, sign)
    np.testing.assert_array_equal(torque_to_volts(torque), np.multiply(sign, LIMIT))
    np.testing.assert_array_equal(volts_to_torque(torque_to_volts(torque)),
                                  np.multiply(sign, LIMIT) / GAIN)


@given(st.tuples(*[st.floats(min_value=-LIMIT / GAIN, max_value=LIMIT / GAIN)] * 2))
def test_round_trip_below_the_clamp(torque):
    """Below the clamp, volts_to_torque inverts torque_to_volts."""
    applied = volts_to_torque(torque_to_volts(torque))
    np.testing.assert_allclose(applied, torque, rtol=1e-12, atol=1e-15)


@given(torque_pairs)
def test_applied_torque_never_exceeds_the_request_or_the_limit(torque):
    """The applied torque keeps the sign and never exceeds the request or the limit."""
    applied = volts_to_torque(torque_to_volts(torque))
    assert np.all(np.abs(applied) <= np.abs(torque) * (1 + 1e-12))
    assert np.all(np.abs(applied) <= LIMIT / GAIN * (1 + 1e-12))
    assert np.all(np.sign(applied) == np.sign(torque))


@given(st.floats(min_value=-1e5, max_value=1e5), st.sampled_from([1, -1]),
       st.floats(min_value=-360.0, max_value=360.0))
def test_encoder_angle(raw_deg, sign, initial):
    """Degrees become radians; the sign mirrors the reading about the initial angle."""
    angle = encoder_angle(raw_deg, sign, initial)
    assert angle == pytest.approx(math.radians(initial + sign * (raw_deg - initial)))
    assert encoder_angle(initial, sign, initial) == pytest.approx(math.radians(initial))
    # reversing the sign mirrors the reading about the initial angle
    mirrored = encoder_angle(raw_deg, -sign, initial)
    assert (angle + mirrored) / 2 == pytest.approx(math.radians(initial), abs=1e-9)


def test_hardware_error_is_one_line():
    """A HardwareError collapses a multi-line message to one line."""
    error = HardwareError('first line\n\nStatus Code: -200220\n')
    assert str(error) == 'first line Status Code: -200220'
    assert isinstance(error, RuntimeError)


# ------------------------------------------------------------------ base-class contract

class RecordingBackend(HardwareInterface):
    """A minimal backend that records every hook call; ``fail`` names hooks that raise."""

    def __init__(self, **kwargs):
        """Start with no recorded calls and fixed positions."""
        super().__init__(**kwargs)
        self.calls = []
        self.fail = set()
        self.positions = [1.0, 2.0]

    def _hook(self, name, *args):
        self.calls.append((name, *args))
        if name in self.fail:
            raise HardwareError(f'{name} failed')

    def _open_io(self):
        self._hook('open')

    def _start_io(self):
        self._hook('start')

    def _read_positions(self):
        self._hook('read')
        return self.positions

    def _write_volts(self, volts):
        self._hook('volts', tuple(float(v) for v in volts))

    def _write_enable(self, on):
        self._hook('enable', on)

    def _close_io(self):
        self._hook('close')


def test_abstract_interface_cannot_be_instantiated():
    """The ABC needs every hook implemented."""
    with pytest.raises(TypeError):
        HardwareInterface()
    assert HardwareInterface.joint_names == ('theta1', 'theta2')


def test_lifecycle_sequence():
    """Configure, start, enable, write, read and close call the hooks in order."""
    hw = RecordingBackend()
    hw.configure()
    hw.start()
    hw.set_enable(True)
    np.testing.assert_allclose(hw.write_torques([0.05, 0.2]), [0.05, LIMIT / GAIN])
    np.testing.assert_array_equal(hw.read_positions(), [1.0, 2.0])
    assert hw.close() is True
    assert hw.calls == [('open',), ('start',), ('volts', (0.0, 0.0)), ('enable', False),
                        ('enable', True), ('volts', (pytest.approx(4.5675), LIMIT)),
                        ('read',), ('volts', (0.0, 0.0)), ('enable', False), ('close',)]
    assert not hw.enabled and not hw.configured


def test_custom_gain_and_limit():
    """The gain and clamp come from the constructor; bad values are rejected."""
    hw = RecordingBackend(volts_per_nm=10.0, voltage_limit=2.0)
    hw.configure()
    hw.start()
    np.testing.assert_allclose(hw.write_torques([0.1, -1.0]), [0.1, -0.2])
    assert hw.calls[-1] == ('volts', (1.0, -2.0))
    assert hw.torque_limit == pytest.approx(0.2)
    with pytest.raises(ValueError):
        RecordingBackend(volts_per_nm=0.0)
    with pytest.raises(ValueError):
        RecordingBackend(voltage_limit=math.nan)


@pytest.mark.parametrize('bad', [[math.nan, 0.0], [0.0, math.inf], [-math.inf, 1.0],
                                 [0.0], [0.0, 0.0, 0.0], [[0.0, 0.0]], 'xy', None])
def test_bad_torque_is_rejected(bad):
    """NaN, inf and wrong shapes raise ValueError (write_torques checks, rig converts)."""
    hw = RecordingBackend()
    hw.configure()
    hw.start()
    with pytest.raises(ValueError):
        hw.write_torques(bad)
    assert hw.calls[-1] == ('volts', (0.0, 0.0))


def test_nan_torque_zeroes_outputs():
    """A NaN torque writes 0 V before raising ValueError."""
    hw = RecordingBackend()
    hw.configure()
    hw.start()
    hw.write_torques([0.05, 0.05])
    with pytest.raises(ValueError):
        hw.write_torques([math.nan, 0.0])
    assert hw.calls[-1] == ('volts', (0.0, 0.0))
    np.testing.assert_array_equal(hw.last_voltages, [0.0, 0.0])


def test_wrong_position_shape_from_backend_is_an_error():
    """A backend returning the wrong number of angles is caught."""
    hw = RecordingBackend()
    hw.configure()
    hw.start()
    hw.positions = [1.0]
    with pytest.raises(ValueError):
        hw.read_positions()


def test_safe_stop_attempts_every_step_and_never_raises(caplog):
    """Every safe-stop step runs and is logged even when all of them fail."""
    hw = RecordingBackend()
    hw.configure()
    hw.start()
    hw.set_enable(True)
    hw.write_torques([0.05, 0.05])
    hw.fail = {'volts', 'enable', 'close'}
    hw.calls.clear()
    with caplog.at_level(logging.ERROR):
        assert hw.safe_stop() is False
        assert hw.enabled  # the failed write leaves the last known state visible
        assert hw.close() is False
    assert hw.calls == [('volts', (0.0, 0.0)), ('enable', False),
                        ('volts', (0.0, 0.0)), ('enable', False), ('close',)]
    assert 'enable' in caplog.text and '0 V' in caplog.text
    assert hw.enabled
    np.testing.assert_allclose(hw.last_voltages, [4.5675, 4.5675])
    assert not hw.configured
    assert hw.close() is True  # idempotent


def test_context_manager_closes_on_exception():
    """Leaving the with-block by an exception zeroes, disables and closes."""
    with pytest.raises(KeyError):
        with RecordingBackend() as hw:
            hw.set_enable(True)
            hw.write_torques([0.01, 0.01])
            raise KeyError('boom')
    assert hw.calls[-3:] == [('volts', (0.0, 0.0)), ('enable', False), ('close',)]
