"""Pure tests of the I/O loop logic: commands, watchdog, limit, e-stop, filter, faults."""

import math
import threading
import time

from fivebar_daq.command import CommandError, CommandSlot, parse_effort_command
from fivebar_daq.hardware import HardwareError, HardwareInterface
from fivebar_daq.io_loop import (DEFAULT_COMMAND_TIMEOUT, DEFAULT_TORQUE_LIMIT,
                                 DEFAULT_VELOCITY_CUTOFF_HZ, IoCore, IoThread, PeriodStats,
                                 VelocityFilter)
from fivebar_daq.params import LOOP_SPEC
from fivebar_daq.watchdog import Watchdog
from fivebar_kinematics import rig
from fivebar_kinematics.params import RIG_SPEC
import numpy as np
import pytest


class RecordingHardware(HardwareInterface):
    """A backend that records every raw write and can be told to fail."""

    def __init__(self, positions=(1.0, 2.0)):
        super().__init__()
        self.positions = np.array(positions, dtype=float)
        self.volt_writes = []
        self.enable_writes = []
        self.fail_read = False
        self.fail_write = False
        self.reads = 0

    def _open_io(self):
        pass

    def _start_io(self):
        pass

    def _read_positions(self):
        self.reads += 1
        if self.fail_read:
            raise HardwareError('encoder read failed (injected)')
        return self.positions.copy()

    def _write_volts(self, volts):
        if self.fail_write and np.any(volts != 0):
            raise HardwareError('analog write failed (injected)')
        self.volt_writes.append(np.array(volts, dtype=float))

    def _write_enable(self, on):
        self.enable_writes.append(bool(on))

    def _close_io(self):
        return True


class FakeClock:
    """A manually advanced clock."""

    def __init__(self, t=100.0):
        self.t = t

    def __call__(self):
        return self.t


def make_core(**kwargs):
    hw = RecordingHardware()
    hw.configure()
    clock = FakeClock()
    core = IoCore(hw, clock=clock, **kwargs)
    return hw, clock, core


def active_core(**kwargs):
    hw, clock, core = make_core(**kwargs)
    core.activate()
    return hw, clock, core


def assert_effort(sample, expected):
    np.testing.assert_allclose(sample.effort, expected, rtol=0, atol=1e-12)


def volts(torque):
    return np.asarray(rig.torque_to_volts(np.asarray(torque, dtype=float)))


# ------------------------------------------------------------------ command validation

def test_parse_any_order():
    assert parse_effort_command(['theta2', 'theta1'], [0.02, -0.01]).tolist() == [-0.01, 0.02]
    assert parse_effort_command(['theta1', 'theta2'], [0.01, 0.02]).tolist() == [0.01, 0.02]


@pytest.mark.parametrize('names, efforts, fragment', [
    (['theta1'], [0.1], 'missing'),
    (['theta1', 'theta3'], [0.1, 0.2], 'unknown'),
    (['theta1', 'theta2'], [0.1], 'len(name)'),
    (['theta1', 'theta2'], [0.1, 0.2, 0.3], 'len(name)'),
    (['theta1', 'theta1'], [0.1, 0.2], 'duplicate'),
    (['theta1', 'theta2'], [float('nan'), 0.0], 'non-finite'),
    (['theta1', 'theta2'], [0.0, float('inf')], 'non-finite'),
    ([], [], 'missing'),
])
def test_parse_rejects(names, efforts, fragment):
    with pytest.raises(CommandError, match=fragment.replace('(', r'\(').replace(')', r'\)')):
        parse_effort_command(names, efforts)


def test_slot_reject_keeps_time_clear_forgets():
    slot = CommandSlot()
    assert slot.get().torque is None and slot.get().received is None
    slot.put([0.1, 0.2], 5.0)
    assert slot.get().torque.tolist() == [0.1, 0.2] and slot.get().received == 5.0
    slot.reject()
    assert slot.get().torque is None and slot.get().received == 5.0
    slot.put([0.1, 0.2], 6.0)
    slot.clear()
    assert slot.get() == (None, None)
    assert slot.accepted == 2 and slot.rejected == 1


# ------------------------------------------------------------------ cycle behaviour

def test_valid_command_is_written_and_published_as_applied():
    hw, clock, core = active_core()
    core.submit(['theta2', 'theta1'], [0.02, -0.03])
    clock.t += 0.001
    sample = core.cycle()
    np.testing.assert_allclose(sample.effort, [-0.03, 0.02])
    np.testing.assert_allclose(hw.volt_writes[-1], volts([-0.03, 0.02]))
    np.testing.assert_allclose(sample.position, [1.0, 2.0])
    assert hw.enabled


def test_no_command_means_zero_output():
    hw, clock, core = active_core()
    sample = core.cycle()
    assert_effort(sample, [0.0, 0.0])
    assert hw.volt_writes[-1].tolist() == [0.0, 0.0]
    assert core.watchdog.trips == 0


def test_invalid_command_zeroes_output_and_next_valid_resumes():
    hw, clock, core = active_core()
    core.submit(['theta1', 'theta2'], [0.05, 0.05])
    assert_effort(core.cycle(), [0.05, 0.05])
    for names, efforts in [(['theta1', 'theta2'], [float('nan'), 0.0]),
                           (['theta1', 'bogus'], [0.01, 0.01]),
                           (['theta1'], [0.01])]:
        with pytest.raises(CommandError):
            core.submit(names, efforts)
        sample = core.cycle()
        assert_effort(sample, [0.0, 0.0])
        assert hw.volt_writes[-1].tolist() == [0.0, 0.0]
        core.submit(['theta1', 'theta2'], [0.05, 0.05])
        assert_effort(core.cycle(), [0.05, 0.05])
    assert core.slot.rejected == 3


def test_torque_limit_clips_and_counts_saturation():
    hw, clock, core = active_core(torque_limit=0.05)
    core.submit(['theta1', 'theta2'], [0.2, -0.01])
    sample = core.cycle()
    np.testing.assert_allclose(sample.effort, [0.05, -0.01])
    assert core.saturations == 1
    core.submit(['theta1', 'theta2'], [0.01, -1.0])
    np.testing.assert_allclose(core.cycle().effort, [0.01, -0.05])
    assert core.saturations == 2
    core.submit(['theta1', 'theta2'], [0.01, 0.01])
    core.cycle()
    assert core.saturations == 2


def test_default_torque_limit_below_clamp_and_excess_rejected():
    assert DEFAULT_TORQUE_LIMIT == rig.TORQUE_LIMIT < rig.MAX_TORQUE
    hw = RecordingHardware()
    with pytest.raises(ValueError, match='torque_limit'):
        IoCore(hw, torque_limit=rig.MAX_TORQUE * 1.01)
    with pytest.raises(ValueError, match='torque_limit'):
        IoCore(hw, torque_limit=float('nan'))
    with pytest.raises(ValueError, match='rate_hz'):
        IoCore(hw, rate_hz=0.0)
    with pytest.raises(ValueError, match='command_timeout'):
        IoCore(hw, command_timeout=-1.0)
    with pytest.raises(ValueError, match='velocity_filter_cutoff_hz'):
        IoCore(hw, velocity_cutoff_hz=0.0)
    hw, clock, core = active_core()
    core.submit(['theta1', 'theta2'], [10.0, -10.0])
    sample = core.cycle()
    np.testing.assert_allclose(sample.effort, [DEFAULT_TORQUE_LIMIT, -DEFAULT_TORQUE_LIMIT])
    assert np.all(np.abs(hw.volt_writes[-1]) < rig.VOLTAGE_LIMIT)


def test_core_defaults_and_rate_bound_are_the_node_spec():
    """The core's defaults are the nodes' (one place); it accepts every rate the node does."""
    spec = RIG_SPEC + LOOP_SPEC
    assert (DEFAULT_TORQUE_LIMIT, DEFAULT_COMMAND_TIMEOUT, DEFAULT_VELOCITY_CUTOFF_HZ) == (
        spec['torque_limit'].default, spec['command_timeout'].default,
        spec['velocity_filter_cutoff_hz'].default)
    rate = spec['rate_hz']
    for hz in (rate.min, rate.default, rate.max):
        assert IoCore(RecordingHardware(), rate_hz=hz).rate_hz == hz
    with pytest.raises(ValueError, match='rate_hz'):
        IoCore(RecordingHardware(), rate_hz=rate.max * 1.01)


# ------------------------------------------------------------------ watchdog

def test_watchdog_unit():
    wd = Watchdog(0.05)
    assert not wd.check(None, 0.0) and wd.trips == 0
    assert wd.check(0.0, 0.05)
    assert not wd.check(0.0, 0.051) and wd.just_tripped and wd.trips == 1
    assert not wd.check(0.0, 0.2) and not wd.just_tripped and wd.trips == 1
    assert wd.check(0.3, 0.31) and not wd.tripped
    assert not wd.check(0.3, 0.4) and wd.trips == 2
    with pytest.raises(ValueError):
        Watchdog(0.0)


def test_watchdog_zeroes_after_timeout_and_resumes():
    hw, clock, core = active_core(command_timeout=0.05)
    core.submit(['theta1', 'theta2'], [0.03, -0.03])
    clock.t += 0.049
    assert_effort(core.cycle(), [0.03, -0.03])
    clock.t += 0.002
    sample = core.cycle()
    assert_effort(sample, [0.0, 0.0])
    assert hw.volt_writes[-1].tolist() == [0.0, 0.0]
    assert core.watchdog.trips == 1 and core.watchdog.tripped
    clock.t += 1.0
    core.cycle()
    assert core.watchdog.trips == 1  # counted once per trip
    core.submit(['theta1', 'theta2'], [0.01, 0.02])
    assert_effort(core.cycle(), [0.01, 0.02])
    assert not core.watchdog.tripped


def test_rejected_command_does_not_feed_watchdog():
    hw, clock, core = active_core(command_timeout=0.05)
    core.submit(['theta1', 'theta2'], [0.03, -0.03])
    core.cycle()
    clock.t += 0.04
    with pytest.raises(CommandError):
        core.submit(['theta1', 'theta2'], [float('nan'), 0.0])
    clock.t += 0.02
    core.cycle()
    assert core.watchdog.trips == 1


# ------------------------------------------------------------------ e-stop

def test_estop_latches_until_reset_and_reset_waits_for_fresh_command():
    hw, clock, core = active_core()
    core.submit(['theta1', 'theta2'], [0.03, 0.03])
    assert_effort(core.cycle(), [0.03, 0.03])
    assert core.estop()
    assert hw.last_voltages.tolist() == [0.0, 0.0] and not hw.enabled
    core.submit(['theta1', 'theta2'], [0.03, 0.03])
    for _ in range(3):
        assert_effort(core.cycle(), [0.0, 0.0])
        assert not hw.enabled
    message = core.reset()
    assert 'released' in message
    assert hw.enabled
    assert_effort(core.cycle(), [0.0, 0.0])  # the pre-reset command is not reused
    core.submit(['theta1', 'theta2'], [0.02, 0.01])
    assert_effort(core.cycle(), [0.02, 0.01])


def test_estop_survives_reactivation():
    hw, clock, core = active_core()
    core.estop()
    core.deactivate()
    core.activate()
    assert not hw.enabled and core.estop_latched
    core.submit(['theta1', 'theta2'], [0.02, 0.01])
    assert_effort(core.cycle(), [0.0, 0.0])
    hw2 = RecordingHardware()
    hw2.configure()
    core2 = IoCore(hw2, estop_latched=True)
    core2.activate()
    assert not hw2.enabled


def test_activate_deactivate_sequence():
    hw, clock, core = make_core()
    core.activate()
    assert hw.enable_writes[-1] is True and hw.volt_writes[-1].tolist() == [0.0, 0.0]
    core.submit(['theta1', 'theta2'], [0.02, 0.01])
    core.cycle()
    assert core.deactivate()
    assert hw.last_voltages.tolist() == [0.0, 0.0] and not hw.enabled
    assert_effort(core.cycle(), [0.0, 0.0])  # inactive core never drives
    core.activate()
    assert_effort(core.cycle(), [0.0, 0.0])  # old command forgotten


# ------------------------------------------------------------------ velocity filter

def test_velocity_filter_step_response_and_ramp():
    vf = VelocityFilter(10.0)
    assert vf.update([0.0, 0.0], 0.01).tolist() == [0.0, 0.0]
    v = vf.update([0.01, -0.02], 0.01)  # raw velocity (1, -2) rad/s
    alpha = 1 - math.exp(-2 * math.pi * 10.0 * 0.01)
    np.testing.assert_allclose(v, [alpha, -2 * alpha])
    for k in range(2, 200):
        v = vf.update([0.01 * k, -0.02 * k], 0.01)
    np.testing.assert_allclose(v, [1.0, -2.0], rtol=1e-9)
    vf.reset()
    assert vf.update([5.0, 5.0], 0.01).tolist() == [0.0, 0.0]


def test_velocity_filter_attenuates_noise():
    rng = np.random.default_rng(0)
    vf = VelocityFilter(5.0, size=1)
    dt = 0.005
    out = []
    for k in range(2000):
        q = 0.5 * k * dt + rng.normal(0, rig.ENCODER_RESOLUTION, 1)
        out.append(vf.update(q, dt)[0])
    out = np.array(out[400:])
    raw_std = math.sqrt(2) * rig.ENCODER_RESOLUTION / dt
    assert abs(out.mean() - 0.5) < 0.02
    assert out.std() < 0.3 * raw_std


def test_core_velocity_uses_measured_dt():
    hw, clock, core = active_core(velocity_cutoff_hz=1e6)
    core.cycle()
    hw.positions = hw.positions + [0.01, -0.01]
    clock.t += 0.002
    np.testing.assert_allclose(core.cycle().velocity, [5.0, -5.0], rtol=1e-6)


def test_core_velocity_uses_fixed_sample_period_of_lockstep_backend():
    hw = RecordingHardware()
    hw.period = 0.005
    hw.configure()
    clock = FakeClock()
    core = IoCore(hw, clock=clock, velocity_cutoff_hz=1e6)
    core.activate()
    core.cycle()
    hw.positions = hw.positions + [0.01, -0.01]
    clock.t += 0.123
    np.testing.assert_allclose(core.cycle().velocity, [2.0, -2.0], rtol=1e-6)


# ------------------------------------------------------------------ statistics

def test_period_stats():
    stats = PeriodStats(0.005)
    assert stats.summary(0.0)['rate_hz'] == 0.0
    t = 10.0
    for k in range(201):
        stats.record(t + 0.005 * k + (0.001 if k == 100 else 0.0))
    s = stats.summary(t + 1.0)
    assert s['rate_hz'] == pytest.approx(200.0, rel=1e-6)
    assert s['jitter_max'] == pytest.approx(0.001, abs=1e-9)
    assert s['jitter_p50'] == pytest.approx(0.0, abs=1e-9)
    assert stats.summary(t + 5.0)['samples'] == 0


# ------------------------------------------------------------------ faults and the thread

def test_read_failure_in_thread_safe_stops_and_reports():
    hw, clock, core = make_core()
    core = IoCore(hw, rate_hz=500.0)
    core.activate()
    faults = []
    published = []
    done = threading.Event()
    thread = IoThread(core, published.append,
                      on_fault=lambda exc: (faults.append(exc), done.set()))
    core.submit(['theta1', 'theta2'], [0.03, 0.03])
    thread.start()
    deadline = time.monotonic() + 5.0
    while not published and time.monotonic() < deadline:
        core.submit(['theta1', 'theta2'], [0.03, 0.03])
        time.sleep(0.002)
    assert published
    hw.fail_read = True
    assert done.wait(5.0)
    assert thread.stop(2.0)
    assert isinstance(faults[0], HardwareError)
    assert 'injected' in core.fault_message
    assert hw.last_voltages.tolist() == [0.0, 0.0] and not hw.enabled
    assert hw.volt_writes[-1].tolist() == [0.0, 0.0] and hw.enable_writes[-1] is False
    assert not core.active and core.daq_errors == 1
    hw.fail_read = False
    core.submit(['theta1', 'theta2'], [0.03, 0.03])
    assert_effort(core.cycle(), [0.0, 0.0])  # a faulted core never drives again


def test_write_failure_and_publish_failure_safe_stop():
    for which in ('write', 'publish'):
        hw = RecordingHardware()
        hw.configure()
        core = IoCore(hw, rate_hz=500.0)
        core.activate()
        core.submit(['theta1', 'theta2'], [0.03, 0.03])
        done = threading.Event()

        def publish(sample):
            if which == 'publish':
                raise RuntimeError('publisher gone (injected)')

        hw.fail_write = which == 'write'
        thread = IoThread(core, publish, on_fault=lambda exc: done.set())
        thread.start()
        assert done.wait(5.0)
        assert thread.stop(2.0)
        assert hw.last_voltages.tolist() == [0.0, 0.0] and not hw.enabled
        assert 'injected' in core.fault_message


def test_thread_rate_and_stop():
    hw = RecordingHardware()
    hw.configure()
    core = IoCore(hw, rate_hz=200.0)
    core.activate()
    samples = []
    thread = IoThread(core, samples.append)
    thread.start()
    time.sleep(0.5)
    assert thread.stop(2.0) and not thread.running
    # a loose sanity bound only (timing is measured by bench/, not asserted here)
    assert 50 <= len(samples) <= 110
    assert core.cycles == len(samples)


def test_overrun_counted_without_burst():
    hw = RecordingHardware()
    hw.configure()
    core = IoCore(hw, rate_hz=100.0)
    core.activate()
    times = []

    def slow_publish(sample):
        times.append(time.monotonic())
        if len(times) == 3:
            time.sleep(0.055)  # five and a half periods

    thread = IoThread(core, slow_publish)
    thread.start()
    time.sleep(0.2)
    thread.stop(2.0)
    assert core.overruns == 1
    gaps = np.diff(times)
    # after the long cycle the loop resumes on its grid instead of bursting missed cycles
    assert gaps[3] > 0.002


def test_realtime_priority_applied_or_reported():
    hw = RecordingHardware()
    hw.configure()
    core = IoCore(hw, rate_hz=200.0)
    with pytest.raises(ValueError, match='realtime_priority'):
        IoThread(core, lambda s: None, realtime_priority=100)
    core.activate()
    thread = IoThread(core, lambda s: None, realtime_priority=5)
    thread.start()
    try:
        assert thread.scheduling == 'SCHED_FIFO 5' or 'refused' in thread.scheduling
    finally:
        assert thread.stop(2.0)
    normal = IoThread(core, lambda s: None)
    normal.start()
    assert normal.scheduling == 'SCHED_OTHER'
    assert normal.stop(2.0)
