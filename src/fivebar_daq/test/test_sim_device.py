"""
The simulated DAQ as a device process of its own (fivebar_daq.sim_device), no ROS.

The device holds the plant, the AO outputs (hold last value), the enable line, the counters and
the hardware watchdog, and outlives its client. The loop tests drive a real `LoopProcess` whose
backend is the device's client (built from picklable kwargs as fake_hardware_node does:
``SimulatedHardware`` with ``device='process'``), SIGKILL or SIGSTOP it during motion and watch
the device through a `DeviceMonitor`:

* without the watchdog the device keeps the last torque and the enable line high after its
  client died (the rig's hazard, shown: the mechanism keeps accelerating under it);
* with it, the device forces enable low and 0 V within the timeout of the last pet (the bound
  is the timeout plus one device period plus the device's own worst step lateness, which it
  measures), and the mechanism comes to rest under its friction;
* the device process exits when no client reconnects within its timeout, and stays (same
  process, same plant) for one that does.

The commanded torque 0.002 N·m lies just above the plant's static friction (0.0017 N·m), so
the mechanism is still in slow motion, far from its stops, for the whole test. Every wait is a
poll for a condition; every process started is stopped at the end.
"""

import math
import os
import secrets
import signal
import threading
import time

from fivebar_daq.hardware import HardwareError
from fivebar_daq.params import FAKE_HARDWARE_SPEC
from fivebar_daq.rt_loop import LoopConfig, LoopProcess
from fivebar_daq.shm import FIELD, FLAGS
from fivebar_daq.sim_device import DeviceMonitor, process_alive, SimDeviceHardware
from fivebar_daq.sim_hardware import SimulatedHardware, SimulatedHardwareConfig
from fivebar_dynamics.plant import PlantParams
from fivebar_kinematics import rig
from fivebar_kinematics.params import RIG_SPEC
from fivebar_testing import harness as testing
import pytest

TAU = 0.002  # N·m: above the static friction, the mechanism moves slowly
WATCHDOG = 0.1  # s, the default hardware_watchdog_timeout
START = 60.0  # s: a loop process and a device process start (imports) on a loaded machine
FRICTION = PlantParams().coulomb_friction[0]
STICK = PlantParams().stick_velocity  # rad/s: below it the plant's joint sticks


def _applied(volts):
    """Return the torque the amplifier applies for a held voltage (N·m)."""
    return volts / rig.VOLTS_PER_NM


def _same_torque(value, expected):
    """Torque through volts and back: equal within rounding."""
    return abs(value - expected) <= 1e-12


@pytest.fixture
def device_name():
    """Provide a fresh device name; stop whatever device runs under it at the end."""
    name = f'fivebar_simdev_test_{os.getpid()}_{secrets.token_hex(3)}'
    yield name
    try:
        monitor = DeviceMonitor(name)
    except FileNotFoundError:
        return
    pid = monitor.pid
    monitor.close()
    if process_alive(pid):
        os.kill(pid, signal.SIGTERM)
        if not testing.wait_for(lambda: not process_alive(pid), 10.0):
            os.kill(pid, signal.SIGKILL)
            testing.wait_for(lambda: not process_alive(pid), 10.0)


def _device_config(name, watchdog, **kw):
    kw.setdefault('device_timeout', 5.0)
    return SimulatedHardwareConfig(device='process', clock='realtime', rate_hz=200.0,
                                   device_name=name, hardware_watchdog_timeout=watchdog, **kw)


def _loop_config(device_config):
    # the backend exactly as fake_hardware_node names it: SimulatedHardware(config) returns
    # the device's client for device='process'
    return LoopConfig(rate_hz=200.0, realtime_priority=0, command_timeout=0.5,
                      heartbeat_timeout=0.5, backend='fivebar_daq.sim_hardware:SimulatedHardware',
                      backend_kwargs={'config': device_config})


class Commander:
    """Send the torque command every 10 ms from a thread (the node's role), until `stop`."""

    def __init__(self, loop, tau0, tau1=0.0):
        """Start sending."""
        self._stop = threading.Event()
        self._loop = loop

        def run():
            while not self._stop.is_set():
                loop.send_command(tau0, tau1)
                self._stop.wait(0.01)
        self._thread = threading.Thread(target=run, daemon=True)
        self._thread.start()

    def stop(self):
        """Stop sending."""
        self._stop.set()
        self._thread.join(2.0)


def _status(monitor):
    return monitor.status()


def _moving_under(monitor, tau, loop=None):
    """Wait until the device applies ``tau`` with enable high and the mechanism moves."""
    def ok():
        st = monitor.status()
        return (st['enable'] == 1.0 and _same_torque(st['tau0'], tau) and st['v0'] > 0.02)
    assert testing.wait_for(ok, 30.0, interval=0.005), (
        f'{monitor.status()}; loop: {loop.counters() if loop is not None else ""}')
    return monitor.status()


def _start_driving(device_config):
    loop = LoopProcess(_loop_config(device_config))
    loop.start(timeout=START)
    loop.start_heartbeat(0.01)
    return loop


def _expiry_bound(st, device_config):
    """Return the latest a correct device notices: timeout + one step + its worst lateness."""
    return (device_config.hardware_watchdog_timeout + 1.0 / device_config.device_rate_hz
            + st['late_max'])


# --------------------------------------------------------------------------- SIGKILL

@pytest.mark.parametrize('watchdog', [0.0, WATCHDOG])
def test_sigkill_of_the_loop_during_motion(device_name, watchdog):
    """Killed loop: the last torque stays (no watchdog) or goes within the timeout (watchdog)."""
    linger = 2.0
    cfg = _device_config(device_name, watchdog, device_timeout=linger)
    loop = _start_driving(cfg)
    commander = Commander(loop, TAU)
    try:
        monitor = DeviceMonitor(device_name)
        before = _moving_under(monitor, TAU, loop)
        assert before['armed'] == (1.0 if watchdog else 0.0)
        t_kill = time.monotonic()
        os.kill(loop.pid, signal.SIGKILL)
        commander.stop()
        assert testing.wait_for(lambda: not loop.alive, 10.0)
        assert loop.exitcode == -signal.SIGKILL
        assert testing.wait_for(lambda: monitor.status()['client_pid'] == 0.0, 10.0)
        if not watchdog:
            # the hazard: 5 watchdog timeouts later the device still drives the last torque
            assert testing.wait_for(lambda: monitor.status()['t'] > t_kill + 5 * WATCHDOG,
                                    10.0)
            st = monitor.status()
            assert st['enable'] == 1.0 and st['expired'] == 0.0 and st['expiries'] == 0.0
            assert _same_torque(st['tau0'], TAU) and _same_torque(_applied(st['volts0']), TAU)
            # ... and the mechanism keeps accelerating under it (TAU > its Coulomb friction)
            assert TAU > FRICTION and st['v0'] > before['v0']
            assert st['q0'] > before['q0']
        else:
            assert testing.wait_for(lambda: monitor.status()['expired'] == 1.0, 10.0), \
                monitor.status()
            st = monitor.status()
            assert st['t_pet'] <= t_kill + 0.001  # the last pet: the loop's, before it died
            latency = st['t_expired'] - st['t_pet']
            assert WATCHDOG <= latency <= _expiry_bound(st, cfg), st
            assert st['t_expired'] - t_kill <= _expiry_bound(st, cfg)
            assert st['enable'] == 0.0 and st['tau0'] == 0.0 and st['tau1'] == 0.0
            assert st['volts0'] == 0.0 and st['volts1'] == 0.0
            # with no torque the mechanism comes to rest under its friction (v0 / decel <
            # 1 s at this speed), and stays there
            assert testing.wait_for(lambda: abs(monitor.status()['v0']) < STICK, 10.0), \
                monitor.status()
            assert monitor.status()['enable'] == 0.0
        pid = monitor.pid
        assert process_alive(pid)  # the device outlives its client ...
        # ... until no client came back for its timeout
        assert testing.wait_for(lambda: not process_alive(pid), linger + 20.0)
        assert monitor.state == 'stopped' and monitor.reason == f'no client for {linger:g} s'
        assert monitor.t_exit - t_kill >= linger
        monitor.close()
    finally:
        commander.stop()
        loop.close()


# --------------------------------------------------------------------------- SIGSTOP

@pytest.mark.parametrize('watchdog', [0.0, WATCHDOG])
def test_sigstop_of_the_loop_for_half_a_second(device_name, watchdog):
    """Stopped loop: the torque stays (no watchdog) or goes within the timeout, then a fault."""
    cfg = _device_config(device_name, watchdog)
    loop = _start_driving(cfg)
    commander = Commander(loop, TAU)
    try:
        monitor = DeviceMonitor(device_name)
        _moving_under(monitor, TAU, loop)
        t_stop = time.monotonic()
        os.kill(loop.pid, signal.SIGSTOP)
        try:
            assert testing.wait_for(lambda: monitor.status()['t'] >= t_stop + 0.5, 10.0,
                                    interval=0.005)
            during = monitor.status()
        finally:
            os.kill(loop.pid, signal.SIGCONT)
        assert during['client_pid'] == float(loop.pid)  # stopped, not gone
        if not watchdog:
            assert during['enable'] == 1.0 and _same_torque(during['tau0'], TAU)
            assert during['expiries'] == 0.0
            # the loop resumes and drives on
            records = []

            def resumed():
                drained = loop.drain()
                if drained.records.size:
                    records.append(drained.records[-1])
                return bool(records) and records[-1][FIELD['t']] > t_stop + 0.5
            assert testing.wait_for(resumed, 10.0)
            assert loop.alive and loop.state == 'running'
            assert _same_torque(records[-1][FIELD['tau0']], TAU)
        else:
            assert during['expired'] == 1.0 and during['enable'] == 0.0
            assert during['tau0'] == 0.0 and during['volts0'] == 0.0
            assert during['t_expired'] < t_stop + 0.5  # during the stop
            assert during['t_expired'] - during['t_pet'] <= _expiry_bound(during, cfg)
            assert during['t_expired'] - t_stop <= _expiry_bound(during, cfg)
            # the next cycle finds the watchdog expired: the loop faults and stops safely
            assert testing.wait_for(lambda: not loop.alive, 10.0), loop.counters()
            assert loop.exitcode == 1 and loop.state == 'fault'
            assert 'hardware watchdog of the simulated device expired' in loop.reason
            assert 'NOT confirmed safe' not in loop.reason
            final = loop.drain().records[-1]
            flags = int(final[FIELD['flags']])
            assert flags & FLAGS['final'] and flags & FLAGS['fault']
            assert not flags & FLAGS['enabled'] and final[FIELD['tau0']] == 0.0
            st = monitor.status()
            assert st['enable'] == 0.0 and st['tau0'] == 0.0 and st['expired'] == 0.0
            assert st['client_pid'] == 0.0  # the loop released the device on its way out
        monitor.close()
    finally:
        commander.stop()
        loop.close()


# --------------------------------------------------------------------------- lifetime

def test_the_device_stays_for_a_reconnecting_client_and_exits_without_one(device_name):
    """A client back within the timeout finds the same device; exit a timeout after the last."""
    timeout = 2.0
    cfg = _device_config(device_name, WATCHDOG, device_timeout=timeout)
    loop = _start_driving(cfg)
    commander = Commander(loop, TAU)
    hw = None
    try:
        monitor = DeviceMonitor(device_name)
        pid = monitor.pid
        _moving_under(monitor, TAU, loop)
        os.kill(loop.pid, signal.SIGKILL)
        commander.stop()
        assert testing.wait_for(lambda: not loop.alive, 10.0)
        assert testing.wait_for(lambda: monitor.status()['expired'] == 1.0, 10.0)
        assert testing.wait_for(lambda: monitor.status()['client_pid'] == 0.0, 10.0)
        before = monitor.status()
        hw = SimDeviceHardware(cfg)  # a new client (a restarted loop) within the timeout
        hw.configure()
        assert hw.device_pid == pid and monitor.pid == pid and process_alive(pid)
        st = monitor.status()
        assert st['client_pid'] == float(os.getpid())
        assert st['plant_t'] > before['plant_t']  # the same plant went on, not reset
        # the dead client's expiration is gone with its task; the outputs stay safe
        assert st['expired'] == 0.0 and st['enable'] == 0.0 and st['tau0'] == 0.0
        assert hw.close() is True
        t_release = time.monotonic()
        assert testing.wait_for(lambda: not process_alive(pid), timeout + 20.0)
        assert monitor.state == 'stopped' and monitor.reason == f'no client for {timeout:g} s'
        assert monitor.t_exit - t_release >= timeout  # not before the timeout
        assert not os.path.exists(f'/dev/shm/{device_name}')
        monitor.close()
    finally:
        commander.stop()
        if hw is not None:
            hw.close()
        loop.close()


# --------------------------------------------------------------------------- the DAQ model

def test_the_device_emulates_the_daq_and_its_watchdog(device_name):
    """A tiny client: counters, held outputs, expiry refuses writes, clear, reconnect."""
    cfg = _device_config(device_name, WATCHDOG, initial_angles=(1.7, 1.4))
    hw = SimulatedHardware(cfg)
    assert isinstance(hw, SimDeviceHardware) and hw.period is None
    assert 'emulated' in hw.watchdog_status
    hw.configure()
    try:
        monitor = DeviceMonitor(device_name)
        assert monitor.pid == hw.device_pid != os.getpid()
        hw.start()
        # the counters start at the initial angle wherever the mechanism is (1.7, 1.4)
        assert tuple(hw.read_positions()) == pytest.approx(rig.HOME_ANGLES,
                                                           abs=0.5 * rig.ENCODER_RESOLUTION)
        assert tuple(hw.true_state().q) == pytest.approx((1.7, 1.4), abs=1e-9)
        hw.set_enable(True)
        hw.write_torques((TAU, -TAU))
        hw.pet_watchdog()  # from now on only explicit pets count
        assert testing.wait_for(lambda: _same_torque(monitor.status()['tau1'], -TAU), 5.0)
        # stop petting: the device expires on its own clock, and refuses what comes next
        assert testing.wait_for(lambda: monitor.status()['expired'] == 1.0, 10.0)
        st = monitor.status()
        assert WATCHDOG <= st['t_expired'] - st['t_pet'] <= _expiry_bound(st, cfg)
        assert st['enable'] == 0.0 and st['tau0'] == 0.0 and st['volts1'] == 0.0
        with pytest.raises(HardwareError, match='expired'):
            hw.pet_watchdog()
        with pytest.raises(HardwareError, match='writing the motor voltages refused'):
            hw.write_torques((TAU, 0.0))
        assert hw.read_positions().shape == (2,)  # the encoders still count
        # the safe stop clears the expiration and writes 0 V, enable low
        assert hw.safe_stop() is True
        st = monitor.status()
        assert st['expired'] == 0.0 and st['enable'] == 0.0 and st['volts0'] == 0.0
        assert hw.close() is True
        assert testing.wait_for(lambda: monitor.status()['client_pid'] == 0.0, 5.0)
        # a new configure reconnects to the same device; the outputs stay as left
        hw.configure()
        assert hw.device_pid == monitor.pid
        hw.start()
        hw.set_enable(True)
        hw.write_torques((TAU, 0.0))
        assert testing.wait_for(lambda: _same_torque(monitor.status()['tau0'], TAU), 5.0)
        hw.set_external_force(0.5, 0.0)
        assert testing.wait_for(lambda: monitor.status()['steps'] > st['steps'] + 10, 5.0)
        monitor.close()
    finally:
        hw.close()


def test_a_changed_configuration_replaces_an_idle_device(device_name):
    """Another plant for the same name: the idle old device exits, a new one runs."""
    hw = SimDeviceHardware(_device_config(device_name, WATCHDOG))
    hw.configure()
    first = hw.device_pid
    hw.close()
    other = SimDeviceHardware(_device_config(
        device_name, WATCHDOG, plant=PlantParams(viscous_friction=(9e-4, 9e-4))))
    other.configure()
    try:
        assert other.device_pid != first
        assert testing.wait_for(lambda: not process_alive(first), 10.0)
    finally:
        other.close()


def test_node_parameters_reach_the_device_config():
    """fake_hardware_node's sim_device* parameters; an empty name is per node process."""
    values = (RIG_SPEC + FAKE_HARDWARE_SPEC).validate({
        'sim_device': 'process', 'sim_device_timeout': 2.5, 'sim_device_rate_hz': 500.0,
        'hardware_watchdog_timeout': 0.2})
    cfg = SimulatedHardwareConfig.from_parameters(values)
    assert (cfg.device, cfg.device_timeout, cfg.device_rate_hz) == ('process', 2.5, 500.0)
    assert cfg.hardware_watchdog_timeout == 0.2
    assert cfg.device_name == f'fivebar_simdev_{os.getpid()}'
    named = SimulatedHardwareConfig.from_parameters(
        (RIG_SPEC + FAKE_HARDWARE_SPEC).validate({'sim_device_name': 'rig_b'}))
    assert named.device_name == 'rig_b' and named.device == 'inprocess'
    assert type(SimulatedHardware(named)) is SimulatedHardware  # the default: in process
    with pytest.raises(ValueError, match='sim_clock must be realtime'):
        FAKE_HARDWARE_SPEC.validate({'sim_device': 'process', 'sim_clock': 'lockstep'})
    with pytest.raises(ValueError, match='sim_device_name'):
        FAKE_HARDWARE_SPEC.validate({'sim_device_name': '../x'})
    with pytest.raises(ValueError, match='clock'):
        SimulatedHardwareConfig(device='process', clock='lockstep')
    assert math.isclose(FAKE_HARDWARE_SPEC.defaults()['hardware_watchdog_timeout'], WATCHDOG)
