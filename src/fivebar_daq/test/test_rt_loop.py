"""
The real-time loop process: its cycle in-process (LoopCore), then the spawned process itself.

The process tests use the simulated backend and observe what it applied through the samples
in shared memory (applied torques, the enable flag) and the exit report the loop writes. They
wait for conditions by polling; every tolerance comes from the loop's timeouts.
"""

import json
import math
import os
import pickle
import signal
import sys
import time

from fivebar_daq.hardware import HardwareInterface
from fivebar_daq.rt_loop import (LoopConfig, LoopCore, LoopProcess, LoopStartError,
                                 make_waiter, RT_LOOP_SPEC)
from fivebar_daq.shm import CONTROL_SLOTS, FIELD, FLAGS, LoopSeam
from fivebar_daq.sim_hardware import SimulatedHardware
from fivebar_dynamics.sensing import VelocityFilter
from fivebar_testing import harness as testing
import numpy as np
import pytest
import rt_loop_helpers

HELPERS = os.path.abspath(rt_loop_helpers.__file__)
CTL = {name: i for i, name in enumerate(CONTROL_SLOTS)}


class FakeClock:
    """A manually advanced monotonic clock."""

    def __init__(self, t=1000.0):
        self.t = t

    def __call__(self):
        return self.t


class ScriptedHardware(HardwareInterface):
    """A backend whose encoders read a scripted sequence and that records every write."""

    def __init__(self, positions):
        super().__init__()
        self.positions = [np.array(p, dtype=float) for p in positions]
        self.index = 0
        self.volts = []
        self.enables = []

    def _open_io(self):
        pass

    def _start_io(self):
        pass

    def _read_positions(self):
        p = self.positions[min(self.index, len(self.positions) - 1)]
        self.index += 1
        return p

    def _write_volts(self, volts):
        self.volts.append(np.array(volts, dtype=float))

    def _write_enable(self, on):
        self.enables.append(bool(on))

    def _close_io(self):
        return True


@pytest.fixture
def seam():
    block = LoopSeam.create(ring_capacity=256, law_slots=8)
    yield block
    block.close()


def _core(seam, hw, clock, law=None, **config):
    config.setdefault('rate_hz', 200.0)
    config.setdefault('realtime_priority', 0)
    cfg = LoopConfig(**config)
    seam.control.write([0.0, 0.0, 0.0, cfg.torque_limit, 1.0, 0.0, 0.0, 0.0])
    seam.heartbeat.write((1.0, clock.t))
    core = LoopCore(cfg, hw, seam, law, clock=clock)
    core.open()
    return core


def _step(core, clock, dt=0.005, beat=True):
    """Advance the clock, pet the heartbeat (unless told not to), run one cycle."""
    clock.t += dt
    if beat:
        core.seam.heartbeat.write((1.0, clock.t))
    running = core.cycle(clock.t)
    return running, core.seam.ring.drain().records[-1]


def _flags(record):
    return int(record[FIELD['flags']])


def _applied(record):
    return (record[FIELD['tau0']], record[FIELD['tau1']])


def _near(value, expected):
    """Return True if an applied torque is ``expected`` (volts and back: a rounding apart)."""
    return abs(value - expected) <= 1e-12


# --------------------------------------------------------------------------- config

def test_config_defaults_validation_and_pickling():
    cfg = LoopConfig()
    assert cfg.wait_strategy in ('sleep_spin', 'busy') and cfg.heartbeat_timeout > 0
    assert RT_LOOP_SPEC['wait_strategy'].default == cfg.wait_strategy
    assert pickle.loads(pickle.dumps(cfg)) == cfg
    sim = LoopConfig(backend_kwargs={'clock': 'realtime'}, law='rt_loop_helpers:ConstantLaw',
                     law_kwargs={'torque': (0.01, 0.0)})
    assert pickle.loads(pickle.dumps(sim)) == sim
    for bad, match in ((dict(rate_hz=0.0), 'rate_hz'), (dict(rate_hz=1e6), 'rate_hz'),
                       (dict(wait_strategy='yield'), 'wait_strategy'),
                       (dict(spin_us=-1.0), 'spin_us'),
                       (dict(heartbeat_timeout=0.005, rate_hz=200.0), 'heartbeat_timeout'),
                       (dict(realtime_priority=100), 'realtime_priority'),
                       (dict(cpu=-2), 'cpu'),
                       (dict(torque_limit=5.0), 'torque_limit'),
                       (dict(backend='fivebar_daq.sim_hardware'), 'backend'),
                       (dict(law='nocolon'), 'law'),
                       (dict(backend_kwargs=[1]), 'backend_kwargs'),
                       (dict(ring_capacity=10), 'ring_capacity'),
                       (dict(drive=1), 'drive')):
        with pytest.raises(ValueError, match=match):
            LoopConfig(**bad)


def test_waiters_reach_the_deadline():
    for strategy in ('sleep_spin', 'busy'):
        wait = make_waiter(strategy, 100.0)
        deadline = time.monotonic() + 0.002
        wait(deadline)
        assert time.monotonic() >= deadline
    with pytest.raises(ValueError, match='wait_strategy'):
        make_waiter('nap', 0.0)


# --------------------------------------------------------------------------- the cycle

def test_velocity_is_the_sensing_filter_in_floats(seam):
    rng = np.random.default_rng(3)
    positions = np.cumsum(rng.normal(0.0, 1e-3, size=(40, 2)), axis=0) + 1.0
    hw = ScriptedHardware(positions)
    clock = FakeClock()
    core = _core(seam, hw, clock, velocity_filter_cutoff_hz=15.0)
    reference = VelocityFilter(15.0)
    t_prev = None
    for k, q in enumerate(positions):
        dt = 0.005 + 0.0005 * (k % 3)  # measured dt: the backend has no fixed period
        _, record = _step(core, clock, dt)
        t = record[FIELD['t']]
        v = reference.update(q, t - t_prev if t_prev is not None else 0.0)
        t_prev = t
        assert record[FIELD['q0']] == q[0] and record[FIELD['q1']] == q[1]
        assert record[FIELD['v0']] == pytest.approx(v[0], rel=1e-12, abs=1e-15)
        assert record[FIELD['v1']] == pytest.approx(v[1], rel=1e-12, abs=1e-15)
    core.close()


def test_stamp_and_record_fields(seam):
    hw = SimulatedHardware()
    clock = FakeClock()
    core = _core(seam, hw, clock)
    before = time.time_ns()
    _, record = _step(core, clock)
    after = time.time_ns()
    stamp = int(record[FIELD['stamp_sec']]) * 1_000_000_000 + int(record[FIELD['stamp_nsec']])
    assert before <= stamp <= after
    assert record[FIELD['t']] == clock.t and 0 <= record[FIELD['stamp_nsec']] < 1e9
    assert record[FIELD['cycle_time']] >= 0.0 and record[FIELD['law_time']] == 0.0
    assert _flags(record) & FLAGS['enabled'] and _flags(record) & FLAGS['drive']
    core.close()


def test_command_limit_watchdog_and_rejection(seam):
    hw = SimulatedHardware()
    clock = FakeClock()
    core = _core(seam, hw, clock, torque_limit=0.05, command_timeout=0.02)
    _, record = _step(core, clock)
    assert _applied(record) == (0.0, 0.0)  # no command yet
    seam.command.write((0.01, -0.02, clock.t, 1.0))
    _, record = _step(core, clock)
    assert _applied(record) == pytest.approx((0.01, -0.02))
    assert _flags(record) & FLAGS['commanded'] and not _flags(record) & FLAGS['saturated']
    seam.command.write((0.5, -0.5, clock.t, 1.0))
    _, record = _step(core, clock)
    assert _applied(record) == pytest.approx((0.05, -0.05))  # clamped to torque_limit
    assert _flags(record) & FLAGS['saturated'] and core.saturations == 1
    # the same command ages: within command_timeout it stays, past it the output is zero
    _, record = _step(core, clock, 0.01)
    assert _applied(record) == pytest.approx((0.05, -0.05))
    _, record = _step(core, clock, 0.02)
    assert _applied(record) == (0.0, 0.0) and _flags(record) & FLAGS['watchdog']
    assert core.watchdog.trips == 1 and seam.counters.get('watchdog_trips') == 1
    assert hw.enabled  # the command watchdog zeroes; the enable stays high
    seam.command.write((0.01, 0.0, clock.t, 1.0))
    _, record = _step(core, clock)
    assert _applied(record) == pytest.approx((0.01, 0.0))
    seam.command.write((0.0, 0.0, clock.t, 0.0))  # a rejected command
    _, record = _step(core, clock)
    assert _applied(record) == (0.0, 0.0) and core.rejected == 1
    seam.command.write((math.nan, 0.0, clock.t, 1.0))  # never applied, whatever the node says
    _, record = _step(core, clock)
    assert _applied(record) == (0.0, 0.0) and core.rejected == 2
    # a lower torque limit from the node applies; one above the clamp is ignored
    seam.control.write([0.02], start=CTL['torque_limit'])
    seam.command.write((0.04, 0.0, clock.t, 1.0))
    _, record = _step(core, clock)
    assert _applied(record) == pytest.approx((0.02, 0.0))
    seam.control.write([1.0], start=CTL['torque_limit'])
    _, record = _step(core, clock)
    assert _applied(record) == pytest.approx((0.02, 0.0))
    core.close()


def test_heartbeat_expiry_zeroes_drops_enable_then_recovers(seam):
    hw = SimulatedHardware()
    clock = FakeClock()
    core = _core(seam, hw, clock, heartbeat_timeout=0.05, command_timeout=1.0)
    seam.command.write((0.02, 0.0, clock.t, 1.0))
    _, record = _step(core, clock)
    assert _applied(record) == pytest.approx((0.02, 0.0)) and hw.enabled
    last_beat = clock.t
    while clock.t - last_beat <= 0.05:  # heartbeat age up to the timeout: still driving
        _, record = _step(core, clock, 0.005, beat=False)
        if clock.t - last_beat <= 0.05:
            assert _applied(record) == pytest.approx((0.02, 0.0))
    # first cycle past the timeout: 0 V and enable low
    assert _applied(record) == (0.0, 0.0)
    assert not _flags(record) & FLAGS['enabled'] and _flags(record) & FLAGS['heartbeat']
    assert not hw.enabled and list(hw.last_voltages) == [0.0, 0.0]
    assert tuple(hw.applied_torque) == (0.0, 0.0)
    assert core.heartbeat_expiries == 1 and seam.counters.get('heartbeat_expiries') == 1
    assert seam.counters.get('t_safe') == clock.t
    for _ in range(3):  # stays safe, counted once
        running, record = _step(core, clock, 0.005, beat=False)
        assert running and _applied(record) == (0.0, 0.0) and not hw.enabled
    assert core.heartbeat_expiries == 1
    # the heartbeat returns: enable high, output 0 until a command newer than the recovery
    _, record = _step(core, clock)
    assert hw.enabled and _flags(record) & FLAGS['enabled'] and _applied(record) == (0.0, 0.0)
    _, record = _step(core, clock)
    assert _applied(record) == (0.0, 0.0)
    seam.command.write((0.03, 0.0, clock.t, 1.0))
    _, record = _step(core, clock)
    assert _applied(record) == pytest.approx((0.03, 0.0))
    core.close()


def test_estop_latch_reset_and_drive(seam):
    hw = SimulatedHardware()
    clock = FakeClock()
    core = _core(seam, hw, clock, command_timeout=1.0)
    seam.command.write((0.02, 0.0, clock.t, 1.0))
    _, record = _step(core, clock)
    assert _applied(record) == pytest.approx((0.02, 0.0))
    seam.control.write([1.0], start=CTL['estop'])
    _, record = _step(core, clock)
    assert _applied(record) == (0.0, 0.0) and not hw.enabled
    assert _flags(record) & FLAGS['estop'] and core.estops == 1
    seam.command.write((0.02, 0.0, clock.t, 1.0))  # commands do not undo the latch
    _, record = _step(core, clock)
    assert _applied(record) == (0.0, 0.0) and not hw.enabled
    seam.control.write([1.0], start=CTL['reset'])
    _, record = _step(core, clock)
    assert hw.enabled and _applied(record) == (0.0, 0.0)  # 0 until a new command
    seam.command.write((0.01, 0.0, clock.t, 1.0))
    _, record = _step(core, clock)
    assert _applied(record) == pytest.approx((0.01, 0.0))
    seam.control.write([0.0], start=CTL['drive'])  # the node deactivates
    _, record = _step(core, clock)
    assert not hw.enabled and _applied(record) == (0.0, 0.0)
    assert not _flags(record) & FLAGS['drive']
    seam.control.write([1.0], start=CTL['drive'])
    _, record = _step(core, clock)
    assert hw.enabled and _applied(record) == (0.0, 0.0)
    seam.control.write([1.0], start=CTL['stop'])
    running, record = _step(core, clock)
    assert not running and core.stop_reason == 'stop requested by the node'
    assert core.close()
    final = seam.ring.drain().records[-1]
    assert _flags(final) & FLAGS['final'] and _applied(final) == (0.0, 0.0)
    assert not _flags(final) & FLAGS['enabled'] and not hw.configured


def test_estop_latched_at_start(seam):
    hw = SimulatedHardware()
    clock = FakeClock()
    core = _core(seam, hw, clock, estop_latched=True)
    seam.command.write((0.02, 0.0, clock.t, 1.0))
    _, record = _step(core, clock)
    assert not hw.enabled and _applied(record) == (0.0, 0.0) and core.estop_latched
    core.close()


def test_in_loop_law(seam):
    hw = SimulatedHardware()
    clock = FakeClock()
    law = rt_loop_helpers.ConstantLaw((0.02, -0.01))
    core = _core(seam, hw, clock, law=law)
    assert law.resets == 1
    _, record = _step(core, clock)
    assert _applied(record) == pytest.approx((0.02, -0.01))
    assert record[FIELD['law_time']] > 0.0 and law.calls == 1
    seam.law.write((1.0, -0.03, 0.04))
    _, record = _step(core, clock)
    assert _applied(record) == pytest.approx((-0.03, 0.04))
    core.close()


@pytest.mark.parametrize('result', [None, (math.nan, 0.0), (0.01,), 'xy'])
def test_a_failing_law_is_a_rejected_command(seam, result):
    hw = SimulatedHardware()
    clock = FakeClock()
    law = rt_loop_helpers.FailingLaw((0.02, 0.0), fail_at=2, result=result)
    core = _core(seam, hw, clock, law=law, command_timeout=1.0)
    _, record = _step(core, clock)
    assert _applied(record) == pytest.approx((0.02, 0.0))
    running, record = _step(core, clock)
    assert running and _applied(record) == (0.0, 0.0)
    assert _flags(record) & FLAGS['law_error'] and core.law_errors == 1
    assert seam.counters.text('law_error')
    core.close()


def test_parent_death_stops_at_once(seam):
    hw = SimulatedHardware()
    clock = FakeClock()
    core = LoopCore(LoopConfig(rate_hz=200.0), hw, seam, clock=clock,
                    parent_pid=os.getpid())  # not our parent: as if the parent had died
    seam.heartbeat.write((1.0, clock.t))
    seam.command.write((0.02, 0.0, clock.t, 1.0))
    core.open()
    running, record = _step(core, clock)
    assert not running and 'parent process' in core.stop_reason
    assert _applied(record) == (0.0, 0.0) and not hw.enabled
    assert _flags(record) & FLAGS['heartbeat']
    core.close()


def test_torque_limit_above_the_clamp_is_refused(seam):
    hw = SimulatedHardware(voltage_limit=4.0)  # clamp 4 / 91.35 = 0.044 N·m
    with pytest.raises(ValueError, match='exceeds'):
        _core(seam, hw, FakeClock(), torque_limit=0.1)
    assert not hw.configured


def test_rolling_statistics_keep_the_last_values_in_order_across_the_ring():
    """The drain's rolling window (a ring) holds exactly the last ``size`` rows, oldest first."""
    from fivebar_daq.loop_client import _Rolling
    size = 7
    rolling = _Rolling(size)
    rng = np.random.default_rng(3)
    kept = []  # the reference: every non-final row so far
    seq = 0
    for batch in (1, 3, 5, 2, 7, 0, 9, 4, 6, 13, 1, 1):
        rows = np.zeros((batch, len(FIELD)))
        for row in rows:
            seq += 1
            row[FIELD['t']] = 0.005 * seq + rng.uniform(0.0, 1e-4)
            row[FIELD['cycle_time']] = rng.uniform(0.0, 1e-3)
            row[FIELD['law_time']] = rng.uniform(0.0, 1e-4)
        if batch > 2:
            rows[1, FIELD['flags']] = FLAGS['final']  # never counted
        rolling.add(rows)
        kept += [r for r in rows if not int(r[FIELD['flags']]) & FLAGS['final']]
        last = np.array(kept[-size:]).reshape(-1, len(FIELD))
        assert rolling.n == len(last)
        with rolling.lock:
            for array, name in ((rolling.t, 't'), (rolling.cycle, 'cycle_time'),
                                (rolling.law, 'law_time')):
                np.testing.assert_array_equal(rolling._ordered(array), last[:, FIELD[name]])
        summary = rolling.summary(0.005)
        assert summary['samples'] == len(last)
        if len(last) >= 3:
            span = last[-1, FIELD['t']] - last[0, FIELD['t']]
            assert summary['rate_hz'] == pytest.approx((len(last) - 1) / span)
            assert summary['law_max'] == last[:, FIELD['law_time']].max()


# --------------------------------------------------------------------------- the process

def _config(**kw):
    kw.setdefault('rate_hz', 200.0)
    kw.setdefault('realtime_priority', 50)  # falls back where not granted
    kw.setdefault('spin_us', 100.0)
    return LoopConfig(**kw)


def _collect(loop, records, until, timeout):
    """Drain into ``records`` until ``until(all records)`` holds or ``timeout`` s pass."""
    deadline = time.monotonic() + timeout
    while True:
        drained = loop.drain()
        if drained.records.size:
            records.append(drained.records)
        merged = np.concatenate(records) if records else np.empty((0, 16))
        if until(merged):
            return merged
        if time.monotonic() > deadline:
            return merged
        time.sleep(0.01)


def test_loop_process_moves_the_plant_with_a_constant_command():
    with LoopProcess(_config(command_timeout=0.5)) as loop:
        loop.start()
        assert loop.state == 'running' and loop.alive
        assert 'SCHED' in loop.scheduling
        loop.start_heartbeat(0.02)
        loop.send_command(0.02, 0.0)
        records = []

        def moved(r):
            loop.send_command(0.02, 0.0)
            return r.size and abs(r[-1, FIELD['q0']] - r[0, FIELD['q0']]) > 0.2
        merged = _collect(loop, records, moved, 30.0)
        assert moved(merged), merged[-1]
        commanded = merged[(merged[:, FIELD['flags']].astype(int) & FLAGS['commanded']) != 0]
        assert commanded.size and np.allclose(commanded[:, FIELD['tau0']], 0.02)
        assert np.all(np.diff(merged[:, 0]) == 1)  # drained in batches, none lost
        result = loop.stop()
        assert result.exitcode == 0 and result.state == 'stopped' and not result.forced
        assert result.reason == 'stop requested by the node'
        final = loop.drain().records[-1]
        assert _flags(final) & FLAGS['final'] and _applied(final) == (0.0, 0.0)
        assert loop.counters()['cycles'] >= merged.shape[0]
    assert not os.path.exists(f'/dev/shm/{loop.name}')


def test_loop_process_heartbeat_expiry_zeroes_and_drops_enable():
    # 0.5 s: the test's own 10 ms heartbeat thread may starve for a while on a loaded machine;
    # the expiry that counts is the first one after the heartbeat was stopped on purpose
    timeout = 0.5
    with LoopProcess(_config(heartbeat_timeout=timeout, command_timeout=1.0)) as loop:
        loop.start()
        loop.start_heartbeat(0.01)
        records = []
        loop.send_command(0.02, 0.0)
        _collect(loop, records, lambda r: r.size and _near(r[-1, FIELD['tau0']], 0.02)
                 and not _flags(r[-1]) & FLAGS['heartbeat'], 10.0)
        loop.stop_heartbeat()
        loop.send_command(0.02, 0.0)  # fresh: the command watchdog (1 s) stays quiet
        last_beat = loop.seam.heartbeat.read()[1][1]
        before = loop.counters()['heartbeat_expiries']

        def expired(r):
            return r.size and _flags(r[-1]) & FLAGS['heartbeat']
        merged = _collect(loop, records, expired, 10.0 + 10 * timeout)
        assert expired(merged), 'no heartbeat expiry seen'
        merged = merged[merged[:, FIELD['t']] >= last_beat]
        flags = merged[:, FIELD['flags']].astype(int)
        first = np.argmax((flags & FLAGS['heartbeat']) != 0)
        t_zero = merged[first, FIELD['t']]
        assert t_zero - last_beat > timeout  # never before the timeout ...
        assert t_zero - last_beat <= 2 * timeout  # ... and within it (+ one timeout of slack)
        after = merged[first:]
        assert np.all(after[:, FIELD['tau0']] == 0.0) and np.all(after[:, FIELD['tau1']] == 0.0)
        assert np.all((after[:, FIELD['flags']].astype(int) & FLAGS['enabled']) == 0)
        assert first > 0 and _near(merged[first - 1, FIELD['tau0']], 0.02)  # drove until then
        assert loop.alive and loop.counters()['heartbeat_expiries'] == before + 1
        # the node is back: enable high, output 0 until a new command
        loop.start_heartbeat(0.01)
        merged = _collect(loop, records,
                          lambda r: _flags(r[-1]) & FLAGS['enabled'] != 0, 10.0)
        assert _flags(merged[-1]) & FLAGS['enabled'] and _applied(merged[-1]) == (0.0, 0.0)
        loop.send_command(0.01, 0.0)
        merged = _collect(loop, records, lambda r: _near(r[-1, FIELD['tau0']], 0.01), 10.0)
        assert _near(merged[-1, FIELD['tau0']], 0.01)
        assert loop.stop().exitcode == 0


@pytest.mark.parametrize('sig', [signal.SIGTERM, signal.SIGINT])
def test_loop_process_sigterm_zeroes_and_exits_cleanly(tmp_path, sig):
    exit_file = str(tmp_path / 'exit.json')
    name = signal.Signals(sig).name
    with LoopProcess(_config(command_timeout=1.0, exit_file=exit_file)) as loop:
        loop.start()
        loop.start_heartbeat(0.01)
        loop.send_command(0.02, 0.01)
        records = []
        _collect(loop, records, lambda r: r.size and _near(r[-1, FIELD['tau0']], 0.02), 10.0)
        assert loop.failure is None
        os.kill(loop.pid, sig)
        assert testing.wait_for(lambda: not loop.alive, 10.0)
        assert loop.exitcode == 0
        assert loop.state == 'stopped' and loop.reason == f'{name} received'
        assert loop.failure == f'the loop process stopped: {name} received'
        final = loop.drain().records[-1]
        assert _flags(final) & FLAGS['final'] and _applied(final) == (0.0, 0.0)
        assert not _flags(final) & FLAGS['enabled']
        with open(exit_file, encoding='utf-8') as stream:
            report = json.load(stream)
        assert report['state'] == 'stopped' and report['reason'] == f'{name} received'
        assert report['outputs_safe'] and not report['enabled']
        assert report['output_volts'] == [0.0, 0.0]
        assert loop.stop().forced == ''


def test_loop_process_with_the_law_inside():
    cfg = _config(law='rt_loop_helpers:ConstantLaw', law_kwargs={'torque': (0.015, 0.0)},
                  law_slots=4)
    with LoopProcess(cfg) as loop:
        loop.start()
        loop.start_heartbeat(0.01)
        records = []
        merged = _collect(loop, records, lambda r: r.size and _near(r[-1, FIELD['tau0']], 0.015),
                          10.0)
        assert merged[-1, FIELD['law_time']] > 0.0
        loop.set_law_params((1.0, -0.01, 0.02, 0.0))
        merged = _collect(loop, records, lambda r: _near(r[-1, FIELD['tau0']], -0.01), 10.0)
        assert _applied(merged[-1]) == pytest.approx((-0.01, 0.02))
        assert loop.counters()['law_errors'] == 0
        assert loop.stop().exitcode == 0


def test_loop_process_start_failures():
    with LoopProcess(_config(backend='fivebar_daq.no_such_module:Thing')) as loop:
        with pytest.raises(LoopStartError, match='no_such_module'):
            loop.start()
        assert loop.state == 'fault' and loop.exitcode == 1
    cfg = _config(backend_kwargs={'voltage_limit': 4.0}, torque_limit=0.1)
    with LoopProcess(cfg) as loop:
        with pytest.raises(LoopStartError, match='exceeds'):
            loop.start()


def test_loop_process_killed_is_reported():
    with LoopProcess(_config()) as loop:
        loop.start()
        loop.start_heartbeat(0.01)
        os.kill(loop.pid, signal.SIGKILL)
        assert testing.wait_for(lambda: not loop.alive, 10.0)
        assert loop.exitcode == -signal.SIGKILL and loop.state == 'running'
        assert 'killed by SIGKILL' in loop.failure and 'without a safe stop' in loop.failure
        result = loop.stop()
        assert result.exitcode == -signal.SIGKILL and loop.failure is None


def _gone(pid):
    """Return True once ``pid`` has exited (or is a zombie nobody reaped yet)."""
    try:
        with open(f'/proc/{pid}/stat', encoding='ascii') as stream:
            return stream.read().rsplit(')', 1)[1].split()[0] in ('Z', 'X')
    except FileNotFoundError:
        return True


def test_sigkill_of_the_parent_zeroes_within_the_heartbeat_timeout(tmp_path):
    """The node process dies without a word: the loop zeroes, drops enable and exits."""
    timeout = 0.2
    exit_file = str(tmp_path / 'exit.json')
    fields = {'rate_hz': 200.0, 'realtime_priority': 50, 'heartbeat_timeout': timeout,
              'command_timeout': 1.0, 'exit_file': exit_file}
    with testing.NodeProcess('rt_loop_parent') as parent:
        parent.start_command([sys.executable, HELPERS, 'parent', json.dumps(fields), '0.02',
                              '0.0'])
        assert parent.wait_for_log('loop_pid', 60.0), parent.log()
        info = json.loads([line for line in parent.log().splitlines() if 'loop_pid' in line][0])
        seam = LoopSeam.attach(info['seam'])
        try:
            ring = seam.ring
            records = []

            def driving():
                drained = ring.drain()
                if drained.records.size:
                    records.append(drained.records)
                return bool(records) and _near(records[-1][-1, FIELD['tau0']], 0.02)
            assert testing.wait_for(driving, 30.0), parent.log()
            t_kill = time.monotonic()
            os.kill(parent.pid, signal.SIGKILL)
            assert testing.wait_for(lambda: seam.counters.state in ('stopped', 'fault'),
                                    10.0 + timeout), seam.counters.snapshot()
            assert testing.wait_for(lambda: _gone(info['loop_pid']), 10.0)
            drained = ring.drain()
            records.append(drained.records)
            merged = np.concatenate(records)
            assert seam.counters.state == 'stopped', seam.counters.snapshot()
            assert 'parent process' in seam.counters.text('reason')
            after = merged[merged[:, FIELD['t']] >= t_kill]
            flags = after[:, FIELD['flags']].astype(int)
            safe = (after[:, FIELD['tau0']] == 0.0) & ((flags & FLAGS['enabled']) == 0)
            assert safe.any()
            first = np.argmax(safe)
            assert after[first, FIELD['t']] - t_kill <= timeout  # zeroed within the timeout
            assert np.all(safe[first:])  # and stayed safe until the exit
            assert _flags(merged[-1]) & FLAGS['final']
            with open(exit_file, encoding='utf-8') as stream:
                report = json.load(stream)
            assert report['outputs_safe'] and not report['enabled']
            assert report['output_volts'] == [0.0, 0.0]
        finally:
            seam.close()
