"""
NidaqmxHardware against autospecs of the real installed nidaqmx package.

Every task, channel collection and channel, and the hardware watchdog task
(``nidaqmx.system.WatchdogTask``), is a ``create_autospec(..., spec_set=True)`` of the real
nidaqmx class, so a misspelt method, attribute or keyword argument fails the test (shown in
`test_autospec_rejects_wrong_names_and_keywords`). Expected values are the thesis rig's
(App. C), written out so that a wrong rig constant fails here too.
"""

import logging
import math
import threading
import types
from unittest import mock

from fivebar_daq.hardware import DaqConfig, HardwareError, NidaqmxHardware
from fivebar_daq.params import DAQ_NODE_SPEC
from fivebar_daq.rt_loop import LoopConfig, LoopCore
from fivebar_daq.shm import FIELD, LoopSeam
from fivebar_kinematics.params import RIG_SPEC
from fivebar_testing import harness as testing
import nidaqmx
from nidaqmx.constants import AngleUnits, EncoderType, Level, LineGrouping, WatchdogAOExpirState
import nidaqmx.errors
import nidaqmx.system
from nidaqmx.system import AOExpirationState, DOExpirationState
from nidaqmx.task.channels import CIChannel
from nidaqmx.task.collections import (
    AIChannelCollection, AOChannelCollection, CIChannelCollection, COChannelCollection,
    DIChannelCollection, DOChannelCollection)
import numpy as np
import pytest

TIMEOUT = DaqConfig().timeout


def _autospec(cls):
    return mock.create_autospec(cls, instance=True, spec_set=True)


class FakeDaq:
    """
    A stand-in ``nidaqmx`` module whose ``Task`` and ``system.WatchdogTask`` are autospecs.

    Every created task gets autospecs of the real channel collections, and the encoder
    collection returns an autospec of the real CIChannel. All tasks (and the watchdog task,
    as ``wdt``) are attached to one parent mock, so ``self.calls`` records the order of calls
    across tasks.
    """

    def __init__(self):
        """Create the stand-in module with autospecced Task and WatchdogTask classes."""
        self.parent = mock.Mock()
        self.tasks = []
        self.watchdogs = []
        self.fail_on_task = None  # index of the Task() call that raises, if any
        self.task_error = nidaqmx.errors.DaqNotFoundError('Could not find NI-DAQmx.')
        self.watchdog_error = None  # raised by WatchdogTask(), if set
        self.ao_expiration_error = None  # raised by cfg_watchdog_ao_expir_states, if set
        task_cls = mock.create_autospec(nidaqmx.Task, side_effect=self._new_task)
        watchdog_cls = mock.create_autospec(nidaqmx.system.WatchdogTask,
                                            side_effect=self._new_watchdog)
        system = types.SimpleNamespace(
            WatchdogTask=watchdog_cls, AOExpirationState=nidaqmx.system.AOExpirationState,
            DOExpirationState=nidaqmx.system.DOExpirationState)
        self.module = types.SimpleNamespace(
            Task=task_cls, constants=nidaqmx.constants, errors=nidaqmx.errors, system=system)

    def _new_watchdog(self, *args, **kwargs):
        if self.watchdog_error is not None:
            raise self.watchdog_error
        watchdog = _autospec(nidaqmx.system.WatchdogTask)
        watchdog.expired = False
        if self.ao_expiration_error is not None:
            watchdog.cfg_watchdog_ao_expir_states.side_effect = self.ao_expiration_error
        self.parent.attach_mock(watchdog, 'wdt')
        self.watchdogs.append(watchdog)
        return watchdog

    @property
    def wdt(self):
        """Return the (one) watchdog task."""
        (watchdog,) = self.watchdogs
        return watchdog

    def _new_task(self, *args, **kwargs):
        if self.fail_on_task == len(self.tasks):
            raise self.task_error
        task = _autospec(nidaqmx.Task)
        task.ai_channels = _autospec(AIChannelCollection)
        task.ao_channels = _autospec(AOChannelCollection)
        task.ci_channels = _autospec(CIChannelCollection)
        task.co_channels = _autospec(COChannelCollection)
        task.di_channels = _autospec(DIChannelCollection)
        task.do_channels = _autospec(DOChannelCollection)
        task.ci_channels.add_ci_ang_encoder_chan.return_value = _autospec(CIChannel)
        task.read.return_value = 90.0
        self.parent.attach_mock(task, f'task{len(self.tasks)}')
        self.tasks.append(task)
        return task

    def tasks_using(self, collection):
        """
        Return the tasks on which a channel was added to ``collection`` (e.g. 'ao_channels').

        The answer is remembered, so it survives ``self.parent.reset_mock()``.
        """
        cache = self.__dict__.setdefault('_roles', {})
        if not cache.get(collection):
            cache[collection] = [t for t in self.tasks if getattr(t, collection).method_calls]
        return cache[collection]

    @property
    def encoders(self):
        """Return the two encoder tasks, in creation (joint) order."""
        return self.tasks_using('ci_channels')

    @property
    def ao(self):
        """Return the analog output task."""
        (task,) = self.tasks_using('ao_channels')
        return task

    @property
    def do(self):
        """Return the digital output (enable) task."""
        (task,) = self.tasks_using('do_channels')
        return task

    def identify(self):
        """Find and remember which task is which (call before resetting the mocks)."""
        assert len(self.encoders) == 2 and self.ao and self.do

    def name(self, task):
        """Return the parent-mock attribute name of ``task``."""
        return f'task{self.tasks.index(task)}'

    def io_calls(self, watchdog=False):
        """
        Return (task role, method, args, kwargs) of every write/start/close, in order.

        ``watchdog``: also the watchdog task's calls (role ``'wdt'``: start, reset_timer,
        clear_expiration, close).
        """
        roles = {self.name(self.ao): 'ao', self.name(self.do): 'do', 'wdt': 'wdt'}
        for i, task in enumerate(self.encoders):
            roles[self.name(task)] = f'enc{i}'
        out = []
        for c in self.parent.mock_calls:
            task_name, _, method = c[0].partition('.')
            if task_name == 'wdt' and not watchdog:
                continue
            if method in ('write', 'start', 'close', 'stop', 'reset_timer', 'clear_expiration'):
                out.append((roles[task_name], method, c[1], c[2]))
        return out


@pytest.fixture
def daq():
    """Provide a fresh stand-in nidaqmx module."""
    return FakeDaq()


@pytest.fixture
def hw(daq):
    """Provide configured and started hardware on the stand-in, with the call log cleared."""
    hardware = NidaqmxHardware(DaqConfig(), nidaqmx_module=daq.module)
    hardware.watchdog_start_grace = 0.0  # exact call sequences: no helper-thread pets
    hardware.configure()
    hardware.start()
    daq.identify()
    daq.parent.reset_mock()
    yield hardware
    hardware.close()


def _last_ao_volts(daq):
    args, kwargs = daq.ao.write.call_args
    assert kwargs == {'auto_start': True, 'timeout': TIMEOUT}
    return np.asarray(args[0], dtype=float)


# ------------------------------------------------------------------ configuration

def test_configure_creates_the_full_thesis_channel_configuration(daq):
    """Configure creates every channel of the thesis rig with the right arguments."""
    hardware = NidaqmxHardware(nidaqmx_module=daq.module)
    hardware.configure()
    assert hardware.configured
    assert daq.module.Task.call_count == 4
    assert len(daq.encoders) == 2

    expected_encoders = [('Dev2/ctr0', '/Dev2/PFI0', '/Dev2/PFI1'),
                         ('Dev2/ctr1', '/Dev2/PFI2', '/Dev2/PFI3')]
    for task, (counter, term_a, term_b) in zip(daq.encoders, expected_encoders):
        assert task.ci_channels.method_calls == [mock.call.add_ci_ang_encoder_chan(
            counter=counter, decoding_type=EncoderType.X_4, units=AngleUnits.DEGREES,
            pulses_per_rev=9750, initial_angle=90.0)]
        channel = task.ci_channels.add_ci_ang_encoder_chan.return_value
        assert channel.ci_encoder_a_input_term == term_a
        assert channel.ci_encoder_b_input_term == term_b
    # encoder order is joint order: theta1 on ctr0, theta2 on ctr1
    assert daq.tasks.index(daq.encoders[0]) < daq.tasks.index(daq.encoders[1])

    assert daq.ao.ao_channels.method_calls == [
        mock.call.add_ao_voltage_chan(physical_channel='Dev1/ao0', min_val=-9.5, max_val=9.5),
        mock.call.add_ao_voltage_chan(physical_channel='Dev1/ao1', min_val=-9.5, max_val=9.5)]
    assert daq.do.do_channels.method_calls == [mock.call.add_do_chan(
        lines='Dev1/port0/line0', line_grouping=LineGrouping.CHAN_PER_LINE)]

    # each task holds exactly one kind of channel; no other collection is touched
    for task in daq.tasks:
        used = [name for name in ('ai_channels', 'ao_channels', 'ci_channels', 'co_channels',
                                  'di_channels', 'do_channels')
                if getattr(task, name).method_calls]
        assert len(used) == 1
    # nothing is started or written during configure
    assert daq.io_calls() == []
    assert not hardware.enabled
    hardware.close()


def test_custom_config_reaches_the_channels(daq):
    """Non-default DaqConfig values reach the channels and the clamp."""
    config = DaqConfig.from_dict({
        'ao_device': 'PXI1Slot2', 'ao_channels': ['ao2', 'ao3'], 'enable_line': 'port1/line3',
        'encoder_device': 'PXI1Slot3', 'encoder_counters': ['ctr2', 'ctr3'],
        'encoder_terminals': ['PFI4', 'PFI5', 'PFI6', 'PFI7'], 'pulses_per_rev': 1024,
        'initial_angle_deg': 45.0, 'voltage_limit': 5.0, 'volts_per_nm': 50.0})
    hardware = NidaqmxHardware(config, nidaqmx_module=daq.module)
    hardware.configure()
    enc0, enc1 = daq.encoders
    assert enc1.ci_channels.add_ci_ang_encoder_chan.call_args == mock.call(
        counter='PXI1Slot3/ctr3', decoding_type=EncoderType.X_4, units=AngleUnits.DEGREES,
        pulses_per_rev=1024, initial_angle=45.0)
    channel = enc0.ci_channels.add_ci_ang_encoder_chan.return_value
    assert (channel.ci_encoder_a_input_term, channel.ci_encoder_b_input_term) == (
        '/PXI1Slot3/PFI4', '/PXI1Slot3/PFI5')
    assert daq.ao.ao_channels.add_ao_voltage_chan.call_args_list == [
        mock.call(physical_channel='PXI1Slot2/ao2', min_val=-5.0, max_val=5.0),
        mock.call(physical_channel='PXI1Slot2/ao3', min_val=-5.0, max_val=5.0)]
    assert daq.do.do_channels.add_do_chan.call_args == mock.call(
        lines='PXI1Slot2/port1/line3', line_grouping=LineGrouping.CHAN_PER_LINE)
    hardware.start()
    applied = hardware.write_torques([0.05, 1.0])
    np.testing.assert_allclose(_last_ao_volts(daq), [2.5, 5.0])
    np.testing.assert_allclose(applied, [0.05, 0.1])
    hardware.close()


def test_autospec_rejects_wrong_names_and_keywords(daq):
    """The autospecs reject wrong names and keywords, so a wrong call fails a test."""
    task = daq.module.Task()
    with pytest.raises(TypeError):
        task.ao_channels.add_ao_voltage_chan(physical_channel='Dev1/ao0', minimum=-9.5)
    with pytest.raises(TypeError):
        task.ci_channels.add_ci_ang_encoder_chan(counter='Dev2/ctr0', pulse_per_rev=9750)
    with pytest.raises(TypeError):
        task.write([0.0, 0.0], autostart=True)
    with pytest.raises(TypeError):
        daq.module.Task(name='x')
    with pytest.raises(AttributeError):
        task.wrte([0.0, 0.0])
    channel = task.ci_channels.add_ci_ang_encoder_chan(counter='Dev2/ctr0')
    with pytest.raises(AttributeError):
        channel.ci_encoder_a_input_terminal = '/Dev2/PFI0'
    with pytest.raises(TypeError):
        daq.module.system.WatchdogTask(device='Dev1', timeout=0.1)
    watchdog = daq.module.system.WatchdogTask(device_name='Dev1', timeout=0.1)
    with pytest.raises(AttributeError):
        watchdog.reset()
    with pytest.raises(TypeError):
        watchdog.cfg_watchdog_do_expir_states(states=[])

    class Misspelt(NidaqmxHardware):
        def _write_volts(self, volts):
            self._ao_task.write(list(volts), autostart=True)

    broken = Misspelt(nidaqmx_module=FakeDaq().module)
    broken.configure()
    with pytest.raises(TypeError):  # a wrong keyword in the backend surfaces, not swallowed
        broken.start()


# ------------------------------------------------------------------ start / read / write

def test_start_starts_every_task_then_writes_zero_volts_and_enable_low(daq):
    """Start starts each task once, then writes 0 V and enable low."""
    hardware = NidaqmxHardware(nidaqmx_module=daq.module)
    hardware.configure()
    hardware.start()
    calls = daq.io_calls()
    starts = [c for c in calls if c[1] == 'start']
    assert sorted(role for role, *_ in starts) == ['ao', 'do', 'enc0', 'enc1']
    assert calls[4:] == [('ao', 'write', ([0.0, 0.0],), {'auto_start': True, 'timeout': TIMEOUT}),
                         ('do', 'write', (False,), {'auto_start': True, 'timeout': TIMEOUT})]
    assert hardware.started and not hardware.enabled
    np.testing.assert_array_equal(hardware.last_voltages, [0.0, 0.0])

    # a second start (after safe_stop, e.g. lifecycle re-activation) does not restart the
    # counters (which would reset them to the initial angle); it only rewrites 0 V
    hardware.set_enable(True)
    hardware.safe_stop()
    for task in daq.tasks:
        task.start.assert_called_once_with()
    daq.identify()
    daq.parent.reset_mock()
    hardware.start()
    assert [c[:2] for c in daq.io_calls()] == [('ao', 'write'), ('do', 'write')]
    assert not hardware.enabled
    hardware.close()


def test_read_positions_converts_degrees_to_radians(hw, daq):
    """Encoder degrees are returned in radians, joint order."""
    enc0, enc1 = daq.encoders
    enc0.read.return_value = 90.0
    enc1.read.return_value = 155.86
    positions = hw.read_positions()
    assert positions.shape == (2,)
    np.testing.assert_allclose(positions, [math.pi / 2, math.radians(155.86)])
    enc0.read.assert_called_once_with(timeout=TIMEOUT)
    enc1.read.assert_called_once_with(timeout=TIMEOUT)


def test_encoder_sign_reverses_about_the_initial_angle(daq):
    """A -1 encoder sign mirrors the reading about 90 degrees."""
    hardware = NidaqmxHardware(DaqConfig(encoder_signs=(1, -1)), nidaqmx_module=daq.module)
    hardware.configure()
    hardware.start()
    enc0, enc1 = daq.encoders
    enc0.read.return_value = 100.0
    enc1.read.return_value = 100.0
    np.testing.assert_allclose(hardware.read_positions(),
                               [math.radians(100.0), math.radians(80.0)])
    enc1.read.return_value = 90.0
    assert hardware.read_positions()[1] == pytest.approx(math.pi / 2)
    hardware.close()


def test_torque_to_volts_conversion_and_motor_mapping(daq):
    """0.05 N·m is 4.5675 V and motor 1 is the first AO channel (ao0)."""
    hw = NidaqmxHardware(nidaqmx_module=daq.module)
    hw.configure()
    hw.start()
    daq.ao.write.reset_mock()
    applied = hw.write_torques([0.05, -0.05])
    np.testing.assert_allclose(_last_ao_volts(daq), [4.5675, -4.5675], rtol=0, atol=1e-12)
    np.testing.assert_allclose(applied, [0.05, -0.05], rtol=1e-12)
    np.testing.assert_allclose(hw.last_voltages, [4.5675, -4.5675], atol=1e-12)

    # motor 1 (theta1) is the first channel added, Dev1/ao0
    hw.write_torques([0.01, 0.0])
    np.testing.assert_allclose(_last_ao_volts(daq), [0.9135, 0.0], atol=1e-12)
    first_channel = daq.ao.ao_channels.add_ao_voltage_chan.call_args_list[0]
    assert first_channel.kwargs['physical_channel'] == 'Dev1/ao0'
    # both outputs are written together, by one call with plain floats
    assert daq.ao.write.call_count == 2
    assert all(type(v) is float for v in daq.ao.write.call_args.args[0])
    hw.close()


def test_voltage_clamp_and_applied_torque(hw, daq):
    """Torque beyond the clamp writes ±9.5 V and returns 9.5/91.35 N·m applied."""
    applied = hw.write_torques([0.2, -0.3])
    np.testing.assert_array_equal(_last_ao_volts(daq), [9.5, -9.5])
    np.testing.assert_allclose(applied, [9.5 / 91.35, -9.5 / 91.35], rtol=1e-12)
    np.testing.assert_allclose(hw.last_torques, applied)
    assert hw.torque_limit == pytest.approx(9.5 / 91.35)


@pytest.mark.parametrize('bad', [[float('nan'), 0.01], [0.01, float('inf')],
                                 [-float('inf'), 0.0], [0.01], [0.01, 0.02, 0.03], 'ab'])
def test_bad_torque_raises_value_error_and_writes_zero(hw, daq, bad):
    """Bad torque raises ValueError and writes 0 V on both outputs."""
    hw.write_torques([0.05, 0.05])
    with pytest.raises(ValueError):
        hw.write_torques(bad)
    np.testing.assert_array_equal(_last_ao_volts(daq), [0.0, 0.0])
    np.testing.assert_array_equal(hw.last_voltages, [0.0, 0.0])


def test_set_enable_writes_the_line(hw, daq):
    """set_enable writes the DO line and updates enabled."""
    hw.set_enable(True)
    daq.do.write.assert_called_once_with(True, auto_start=True, timeout=TIMEOUT)
    assert hw.enabled
    hw.set_enable(False)
    assert daq.do.write.call_args == mock.call(False, auto_start=True, timeout=TIMEOUT)
    assert not hw.enabled


def test_operations_need_configure_and_start(daq):
    """I/O before configure/start raises HardwareError."""
    hardware = NidaqmxHardware(nidaqmx_module=daq.module)
    for operation in (hardware.read_positions, lambda: hardware.write_torques([0.0, 0.0]),
                      lambda: hardware.set_enable(True), hardware.start):
        with pytest.raises(HardwareError, match='not configured'):
            operation()
    hardware.configure()
    with pytest.raises(HardwareError, match='already configured'):
        hardware.configure()
    with pytest.raises(HardwareError, match='not started'):
        hardware.read_positions()
    with pytest.raises(HardwareError, match='not started'):
        hardware.write_torques([0.0, 0.0])
    hardware.close()


# ------------------------------------------------------------------ stop and close

def test_close_zeroes_then_disables_then_closes_every_task(hw, daq):
    """Close writes 0 V, then enable low, then closes each task."""
    hw.set_enable(True)
    hw.write_torques([0.05, -0.02])
    daq.parent.reset_mock()
    assert hw.close() is True
    calls = daq.io_calls()
    assert calls[:2] == [('ao', 'write', ([0.0, 0.0],), {'auto_start': True, 'timeout': TIMEOUT}),
                         ('do', 'write', (False,), {'auto_start': True, 'timeout': TIMEOUT})]
    assert sorted((role, method) for role, method, *_ in calls[2:]) == [
        ('ao', 'close'), ('do', 'close'), ('enc0', 'close'), ('enc1', 'close')]
    for task in daq.tasks:
        task.close.assert_called_once_with()
    assert not hw.enabled and not hw.configured and not hw.started
    np.testing.assert_array_equal(hw.last_voltages, [0.0, 0.0])


def test_close_is_idempotent(hw, daq):
    """A second close does nothing and does not raise."""
    hw.close()
    daq.parent.reset_mock()
    assert hw.close() is True
    assert hw.safe_stop() is True
    assert daq.parent.mock_calls == []
    with pytest.raises(HardwareError, match='not configured'):
        hw.write_torques([0.0, 0.0])


def test_close_still_zeroes_after_a_failed_write(hw, daq):
    """After a failed write, close still zeroes, disables and closes."""
    hw.set_enable(True)
    hw.write_torques([0.05, 0.05])
    daq.ao.write.side_effect = nidaqmx.errors.DaqWriteError(
        'Onboard device memory underflow.\n\nTask Name: _unnamedTask<2>', -200290, 0)
    with pytest.raises(HardwareError) as excinfo:
        hw.write_torques([0.06, 0.06])
    message = str(excinfo.value)
    assert '\n' not in message and 'underflow' in message and '-200290' in message
    daq.ao.write.side_effect = None
    daq.parent.reset_mock()
    assert hw.close() is True
    assert daq.io_calls()[:2] == [
        ('ao', 'write', ([0.0, 0.0],), {'auto_start': True, 'timeout': TIMEOUT}),
        ('do', 'write', (False,), {'auto_start': True, 'timeout': TIMEOUT})]
    for task in daq.tasks:
        task.close.assert_called_once_with()


def test_safe_stop_and_close_never_raise_and_attempt_every_step(hw, daq):
    """Failing writes and closes are logged, the other steps still run."""
    hw.set_enable(True)
    error = nidaqmx.errors.DaqError('The device was removed.', -88705)
    daq.ao.write.side_effect = error
    daq.ao.close.side_effect = error
    assert hw.safe_stop() is False  # zeroing failed ...
    assert daq.do.write.call_args == mock.call(False, auto_start=True, timeout=TIMEOUT)
    assert not hw.enabled  # ... but enable was still dropped
    daq.do.write.side_effect = error
    assert hw.close() is False
    for task in daq.tasks:  # every task closed although the first close failed
        task.close.assert_called_once_with()
    assert not hw.configured


def test_nidaqmx_errors_after_configure_become_hardware_errors(hw, daq):
    """Read and write errors become one-line HardwareErrors."""
    daq.encoders[1].read.side_effect = nidaqmx.errors.DaqReadError(
        'Some or all of the samples requested have not yet been acquired.', -200284, 0)
    with pytest.raises(HardwareError, match='reading the encoders failed'):
        hw.read_positions()
    daq.do.write.side_effect = nidaqmx.errors.DaqError('Device not found.', -200220)
    with pytest.raises(HardwareError, match='enable'):
        hw.set_enable(True)
    assert not hw.enabled


def test_start_error_becomes_hardware_error(daq):
    """A failing task start becomes a HardwareError; close still works."""
    hardware = NidaqmxHardware(nidaqmx_module=daq.module)
    hardware.configure()
    daq.tasks[0].start.side_effect = nidaqmx.errors.DaqError('Resource reserved.', -50103)
    with pytest.raises(HardwareError, match='starting the DAQ tasks failed'):
        hardware.start()
    assert hardware.close() is True
    for task in daq.tasks:
        task.close.assert_called_once_with()


# ------------------------------------------------------------------ hardware watchdog

def _ao_states():
    return [AOExpirationState(physical_channel='Dev1/ao0', expiration_state=0.0,
                              output_type=WatchdogAOExpirState.VOLTAGE),
            AOExpirationState(physical_channel='Dev1/ao1', expiration_state=0.0,
                              output_type=WatchdogAOExpirState.VOLTAGE)]


def test_configure_creates_the_watchdog_with_its_expiration_states(daq):
    """The AO device's watchdog: enable line low and both AO 0 V on expiry, not yet started."""
    hardware = NidaqmxHardware(nidaqmx_module=daq.module)
    hardware.configure()
    daq.module.system.WatchdogTask.assert_called_once_with(device_name='Dev1', timeout=0.1)
    wdt = daq.wdt
    wdt.cfg_watchdog_do_expir_states.assert_called_once_with([DOExpirationState(
        physical_channel='Dev1/port0/line0', expiration_state=Level.LOW)])
    wdt.cfg_watchdog_ao_expir_states.assert_called_once_with(_ao_states())
    wdt.start.assert_not_called()
    assert hardware.watchdog_protects_ao
    assert hardware.watchdog_status == ('armed on Dev1: 0.1 s without a pet -> enable line '
                                        'Dev1/port0/line0 low and Dev1/ao0 and Dev1/ao1 0 V')
    hardware.close()


def test_start_starts_the_watchdog_first_and_pets_it_after_the_safe_writes(daq):
    """Start: the watchdog task before every other task, then 0 V, enable low, one pet."""
    hardware = NidaqmxHardware(DaqConfig(hardware_watchdog_timeout=0.25),
                               nidaqmx_module=daq.module)
    hardware.watchdog_start_grace = 0.0
    hardware.configure()
    daq.module.system.WatchdogTask.assert_called_once_with(device_name='Dev1', timeout=0.25)
    hardware.start()
    calls = daq.io_calls(watchdog=True)
    assert calls[0] == ('wdt', 'start', (), {})
    assert sorted(role for role, method, *_ in calls[1:5]) == ['ao', 'do', 'enc0', 'enc1']
    assert [c[:2] for c in calls[5:]] == [('ao', 'write'), ('do', 'write'),
                                          ('wdt', 'reset_timer')]
    hardware.close()


def _core(hardware, seam, t):
    cfg = LoopConfig(rate_hz=200.0, realtime_priority=0, command_timeout=1.0)
    seam.control.write([0.0, 0.0, 0.0, cfg.torque_limit, 1.0, 0.0, 0.0, 0.0])
    seam.heartbeat.write((1.0, t[0]))
    core = LoopCore(cfg, hardware, seam, clock=lambda: t[0])
    core.open()
    return core


def _cycle(core, seam, t):
    t[0] += 0.005
    seam.heartbeat.write((1.0, t[0]))
    seam.command.write((0.01, 0.0, t[0], 1.0))
    return core.cycle(t[0])


def test_every_loop_cycle_pets_the_watchdog_right_before_the_write(daq):
    """LoopCore.cycle pets once per cycle, before the AO write (write_torques no longer pets)."""
    hardware = NidaqmxHardware(nidaqmx_module=daq.module)
    hardware.watchdog_start_grace = 0.0
    seam = LoopSeam.create(ring_capacity=64, law_slots=4)
    t = [100.0]
    try:
        core = _core(hardware, seam, t)
        daq.identify()
        daq.parent.reset_mock()
        for _ in range(5):
            assert _cycle(core, seam, t)
        calls = [c[:2] for c in daq.io_calls(watchdog=True)]
        pets = [i for i, c in enumerate(calls) if c == ('wdt', 'reset_timer')]
        assert len(pets) == 5  # one per cycle
        for i in pets:
            assert calls[i + 1] == ('ao', 'write')  # the pet comes right before the write
        records = seam.ring.drain().records
        assert records[-1, FIELD['tau0']] == pytest.approx(0.01)
        core.close()
    finally:
        seam.close()


def test_an_expired_watchdog_faults_the_loop_and_the_safe_stop_clears_it(daq):
    """Expired: the next pet raises (the loop's cycle raises: fault); close clears, zeroes."""
    hardware = NidaqmxHardware(nidaqmx_module=daq.module)
    hardware.watchdog_start_grace = 0.0
    seam = LoopSeam.create(ring_capacity=64, law_slots=4)
    t = [100.0]
    try:
        core = _core(hardware, seam, t)
        daq.identify()
        assert _cycle(core, seam, t)
        daq.wdt.expired = True  # the loop did not pet it in time (stopped, hung)
        daq.parent.reset_mock()
        with pytest.raises(HardwareError, match='hardware watchdog of Dev1 expired') as info:
            _cycle(core, seam, t)
        assert '0.1 s' in str(info.value) and 'enable low and 0 V' in str(info.value)
        assert daq.io_calls(watchdog=True) == []  # nothing written after the expiry
        with pytest.raises(HardwareError, match='expired'):
            hardware.pet_watchdog()

        def clear(action=None):
            daq.wdt.expired = False
        daq.wdt.clear_expiration.side_effect = clear
        assert core.close() is True  # what loop_main does after the fault
        calls = daq.io_calls(watchdog=True)
        assert calls[:3] == [
            ('wdt', 'clear_expiration', (), {}),
            ('ao', 'write', ([0.0, 0.0],), {'auto_start': True, 'timeout': TIMEOUT}),
            ('do', 'write', (False,), {'auto_start': True, 'timeout': TIMEOUT})]
        assert not hardware.configured and not hardware.enabled
    finally:
        seam.close()


def _grace_threads():
    return [t for t in threading.enumerate() if t.name == 'fivebar_watchdog_grace']


def test_a_helper_thread_pets_from_the_start_until_the_loop_pets(daq):
    """Start-up grace: pets every timeout / 4 until the first pet_watchdog, then none."""
    hardware = NidaqmxHardware(nidaqmx_module=daq.module)
    hardware.configure()
    hardware.start()
    pets = daq.wdt.reset_timer
    assert testing.wait_for(lambda: pets.call_count >= 4, 10.0)  # the thread's pets
    hardware.pet_watchdog()  # the loop's first cycle
    assert testing.wait_for(lambda: not _grace_threads(), 10.0)
    count = pets.call_count
    hardware.write_torques([0.01, 0.0])  # writes no longer pet either
    assert pets.call_count == count
    hardware.close()


def test_the_start_up_grace_ends_by_itself(daq):
    """A client that never pets (the in-thread loop, its writes pet) loses the thread."""
    hardware = NidaqmxHardware(nidaqmx_module=daq.module)
    hardware.watchdog_start_grace = 0.2
    hardware.configure()
    hardware.start()
    assert _grace_threads()
    assert testing.wait_for(lambda: not _grace_threads(), 10.0)
    hardware.close()


def test_close_clears_the_watchdog_task_after_the_safe_writes(hw, daq):
    """Close: 0 V, enable low, then the watchdog task is cleared first, then the others."""
    hw.set_enable(True)
    hw.write_torques([0.05, -0.02])
    daq.parent.reset_mock()
    assert hw.close() is True
    calls = daq.io_calls(watchdog=True)
    assert [c[:2] for c in calls[:3]] == [('ao', 'write'), ('do', 'write'), ('wdt', 'close')]
    daq.wdt.close.assert_called_once_with()
    daq.wdt.clear_expiration.assert_not_called()  # it had not expired
    assert sorted(c[:2] for c in calls[3:]) == [('ao', 'close'), ('do', 'close'),
                                                ('enc0', 'close'), ('enc1', 'close')]


def test_without_the_loop_every_write_pets(hw, daq):
    """A client that never pets (the in-thread I/O loop) keeps it alive by its writes."""
    daq.parent.reset_mock()
    for torque in (0.01, 0.02, 0.0):
        hw.write_torques([torque, 0.0])
    assert [c[:2] for c in daq.io_calls(watchdog=True)] == [
        ('ao', 'write'), ('wdt', 'reset_timer')] * 3
    hw.pet_watchdog()  # from the first explicit pet on, writes no longer pet
    daq.parent.reset_mock()
    hw.write_torques([0.01, 0.0])
    assert [c[:2] for c in daq.io_calls(watchdog=True)] == [('ao', 'write')]


def test_timeout_zero_runs_without_a_watchdog_and_warns(daq, caplog):
    """hardware_watchdog_timeout 0: no watchdog task, a warning in the log and the status."""
    hardware = NidaqmxHardware(DaqConfig(hardware_watchdog_timeout=0.0),
                               nidaqmx_module=daq.module)
    with caplog.at_level(logging.WARNING, logger='fivebar_daq.hardware'):
        hardware.configure()
    daq.module.system.WatchdogTask.assert_not_called()
    assert hardware.watchdog_status.startswith('OFF (hardware_watchdog_timeout 0)')
    assert 'leaves the last voltage' in hardware.watchdog_status
    assert any('hardware watchdog OFF' in r.getMessage() for r in caplog.records)
    hardware.start()
    hardware.pet_watchdog()  # a no-op
    hardware.close()


def test_a_device_without_ao_expiration_states_arms_the_enable_line_only(daq, caplog):
    """The capability check: the AO states refused -> enable line only, a clear warning."""
    daq.ao_expiration_error = nidaqmx.errors.DaqError(
        'Specified property is not supported by the device or is not applicable to the task.',
        -200452)
    hardware = NidaqmxHardware(nidaqmx_module=daq.module)
    with caplog.at_level(logging.WARNING, logger='fivebar_daq.hardware'):
        hardware.configure()
    assert hardware.configured and not hardware.watchdog_protects_ao
    daq.wdt.cfg_watchdog_do_expir_states.assert_called_once()
    status = hardware.watchdog_status
    assert status.startswith('armed on Dev1 for the enable line only')
    assert 'keep their last voltage' in status and '-200452' in status and '\n' not in status
    assert any('enable line only' in r.getMessage() for r in caplog.records)
    hardware.start()
    daq.wdt.start.assert_called_once_with()
    hardware.close()


def test_a_device_without_a_watchdog_fails_configure_with_the_way_out(daq):
    """No watchdog on the device: configure fails in one line naming the way out."""
    daq.watchdog_error = nidaqmx.errors.DaqError(
        'Watchdog timer is not supported by this device.', -200662)
    hardware = NidaqmxHardware(nidaqmx_module=daq.module)
    with pytest.raises(HardwareError) as info:
        hardware.configure()
    message = str(info.value)
    assert 'hardware watchdog of Dev1' in message and 'hardware_watchdog_timeout: 0' in message
    assert '-200662' in message and '\n' not in message
    assert not hardware.configured
    for task in daq.tasks:
        task.close.assert_called_once_with()


def test_the_enable_line_expiration_state_is_required(daq):
    """The DO expiration state refused: configure fails, the watchdog task is closed too."""
    original = daq._new_watchdog

    def new_watchdog(*args, **kwargs):
        watchdog = original(*args, **kwargs)
        watchdog.cfg_watchdog_do_expir_states.side_effect = nidaqmx.errors.DaqError(
            'Watchdog expiration states for lines in a port must be equal.', -200665)
        return watchdog
    daq.module.system.WatchdogTask.side_effect = new_watchdog
    hardware = NidaqmxHardware(nidaqmx_module=daq.module)
    with pytest.raises(HardwareError, match='cannot drive the enable line Dev1/port0/line0 low'):
        hardware.configure()
    daq.wdt.close.assert_called_once_with()
    for task in daq.tasks:
        task.close.assert_called_once_with()


def test_watchdog_timeout_is_checked_against_the_loop_rate():
    """0 (off) or at least two loop periods; the rule lives in the daq_node spec."""
    assert DAQ_NODE_SPEC.defaults()['hardware_watchdog_timeout'] == 0.1
    DAQ_NODE_SPEC.validate({'hardware_watchdog_timeout': 0.0})
    DAQ_NODE_SPEC.validate({'hardware_watchdog_timeout': 0.002, 'rate_hz': 1000.0})
    with pytest.raises(ValueError, match='two loop periods'):
        DAQ_NODE_SPEC.validate({'hardware_watchdog_timeout': 0.005})  # 200 Hz: 10 ms
    for bad in (-0.1, 0.0005, 10.5):
        with pytest.raises(ValueError, match='hardware_watchdog_timeout'):
            DAQ_NODE_SPEC.validate({'hardware_watchdog_timeout': bad})
        with pytest.raises(ValueError, match='DaqConfig.hardware_watchdog_timeout'):
            DaqConfig(hardware_watchdog_timeout=bad)
    assert DaqConfig.from_parameters((RIG_SPEC + DAQ_NODE_SPEC).validate(
        {'hardware_watchdog_timeout': 0.3})).hardware_watchdog_timeout == 0.3


# ------------------------------------------------------------------ missing driver / device

def _assert_driver_message(message):
    assert '\n' not in message
    assert 'fake_hardware_node' in message
    assert 'NI-DAQmx' in message


def test_driver_not_found_gives_one_line_hardware_error(daq):
    """A DaqNotFoundError becomes one line naming fake_hardware_node."""
    daq.fail_on_task = 0
    hardware = NidaqmxHardware(nidaqmx_module=daq.module)
    with pytest.raises(HardwareError) as excinfo:
        hardware.configure()
    _assert_driver_message(str(excinfo.value))
    assert isinstance(excinfo.value.__cause__, nidaqmx.errors.DaqNotFoundError)
    assert not hardware.configured
    assert hardware.close() is True


def test_partially_created_tasks_are_closed_on_configure_failure(daq):
    """Tasks created before the failing Task() are closed."""
    daq.fail_on_task = 2  # the AO task, after both encoder tasks
    daq.task_error = nidaqmx.errors.DaqError(
        'Device identifier is invalid.\n\nDevice Specified: Dev1', -200220)
    hardware = NidaqmxHardware(nidaqmx_module=daq.module)
    with pytest.raises(HardwareError) as excinfo:
        hardware.configure()
    _assert_driver_message(str(excinfo.value))
    assert 'Device identifier is invalid' in str(excinfo.value)
    assert len(daq.tasks) == 2
    for task in daq.tasks:
        task.close.assert_called_once_with()


def test_channel_error_closes_every_created_task(daq):
    """A channel error closes every created task; a later configure works."""
    original = daq._new_task

    def new_task(*args, **kwargs):
        task = original(*args, **kwargs)
        task.ao_channels.add_ao_voltage_chan.side_effect = nidaqmx.errors.DaqError(
            'Physical channel specified does not exist on this device.', -200170)
        return task

    daq.module.Task.side_effect = new_task
    hardware = NidaqmxHardware(nidaqmx_module=daq.module)
    with pytest.raises(HardwareError) as excinfo:
        hardware.configure()
    _assert_driver_message(str(excinfo.value))
    assert len(daq.tasks) == 3
    for task in daq.tasks:
        task.close.assert_called_once_with()
    # a later configure can succeed once the device is there
    daq.module.Task.side_effect = original
    daq.tasks.clear()
    daq.__dict__.pop('_roles', None)
    hardware.configure()
    assert hardware.configured and len(daq.tasks) == 4
    hardware.close()


def test_real_nidaqmx_without_driver_raises_hardware_error():
    """With the real nidaqmx and no driver, configure raises the one-line error."""
    hardware = NidaqmxHardware()  # the real, installed nidaqmx package; no driver here
    with pytest.raises(HardwareError) as excinfo:
        hardware.configure()
    _assert_driver_message(str(excinfo.value))
    assert isinstance(excinfo.value.__cause__, nidaqmx.errors.DaqNotFoundError)
    assert not hardware.configured
    assert hardware.close() is True
    with pytest.raises(HardwareError, match='not configured'):
        hardware.read_positions()


# ------------------------------------------------------------------ DaqConfig

def test_config_defaults_are_the_thesis_rig():
    """The DaqConfig defaults are the App. C wiring and survive to_dict/from_dict."""
    config = DaqConfig()
    assert config.ao_physical_channels == ('Dev1/ao0', 'Dev1/ao1')
    assert config.enable_physical_line == 'Dev1/port0/line0'
    assert config.encoder_physical_counters == ('Dev2/ctr0', 'Dev2/ctr1')
    assert config.encoder_terminal_names == (('/Dev2/PFI0', '/Dev2/PFI1'),
                                             ('/Dev2/PFI2', '/Dev2/PFI3'))
    assert (config.pulses_per_rev, config.initial_angle_deg) == (9750, 90.0)
    assert (config.volts_per_nm, config.voltage_limit) == (91.35, 9.5)
    assert config.encoder_signs == (1, 1)
    assert DaqConfig.from_dict(config.to_dict()) == config
    assert DaqConfig.from_dict({}) == config


@pytest.mark.parametrize('values, field', [
    ({'pulses_per_rev': 0}, 'pulses_per_rev'),
    ({'pulses_per_rev': 97.5}, 'pulses_per_rev'),
    ({'pulses_per_rev': True}, 'pulses_per_rev'),
    ({'voltage_limit': 10.5}, 'voltage_limit'),
    ({'voltage_limit': -1.0}, 'voltage_limit'),
    ({'volts_per_nm': float('nan')}, 'volts_per_nm'),
    ({'initial_angle_deg': float('inf')}, 'initial_angle_deg'),
    ({'initial_angle_deg': '90'}, 'initial_angle_deg'),
    ({'encoder_signs': [1, 0]}, 'encoder_signs'),
    ({'encoder_signs': [1]}, 'encoder_signs'),
    ({'ao_channels': ['ao0', 'ao0']}, 'ao_channels'),
    ({'ao_channels': 'ao0'}, 'ao_channels'),
    ({'ao_device': ''}, 'ao_device'),
    ({'ao_device': 'Dev1/'}, 'ao_device'),
    ({'enable_line': '/Dev1/port0/line0'}, 'enable_line'),
    ({'encoder_counters': ['ctr0', 'ctr0']}, 'encoder_counters'),
    ({'encoder_terminals': ['PFI0', 'PFI1', 'PFI2']}, 'encoder_terminals'),
    ({'encoder_terminals': ['PFI0', 'PFI1', 'PFI1', 'PFI3']}, 'encoder_terminals'),
    ({'timeout': 0.0}, 'timeout'),
])
def test_config_validation_names_the_field(values, field):
    """Every invalid value raises ValueError naming its field."""
    with pytest.raises(ValueError, match=f'DaqConfig.{field}'):
        DaqConfig.from_dict(values)


def test_config_from_dict_rejects_unknown_keys_and_accepts_nested_terminals():
    """Unknown keys fail; nested terminals and float integers are accepted."""
    with pytest.raises(ValueError, match='unknown parameter.*pulses_per_revolution'):
        DaqConfig.from_dict({'pulses_per_revolution': 9750})
    config = DaqConfig.from_dict({'encoder_terminals': [['PFI8', 'PFI9'], ['PFI10', 'PFI11']],
                                  'encoder_signs': [-1.0, 1.0], 'pulses_per_rev': 2048.0})
    assert config.encoder_terminals == (('PFI8', 'PFI9'), ('PFI10', 'PFI11'))
    assert config.encoder_signs == (-1, 1) and config.pulses_per_rev == 2048
    assert isinstance(config.pulses_per_rev, int)
    with pytest.raises(TypeError):
        NidaqmxHardware(config={'pulses_per_rev': 9750})
