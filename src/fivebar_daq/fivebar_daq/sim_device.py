"""
The simulated DAQ as a device process of its own, and the backend that talks to it (no ROS).

Why: in `fivebar_daq.sim_hardware.SimulatedHardware` the plant lives in the process that drives
it, so it dies with it, and the rig's worst fault cannot be shown: on the NI hardware an
analog output keeps its last value when the process that wrote it dies, the enable line stays
high, and the motors keep the last torque. Here the device is a separate process
(:class:`SimDevice`, started with ``subprocess`` in a session of its own, no rclpy loaded)
that holds the plant (``fivebar_dynamics.plant.FiveBarPlant``) and emulates what lies between
the software and the mechanism:

* the AO channels hold the last voltage written (clamped to the AO range), the torque-mode
  amplifiers apply volts / ``volts_per_nm`` while the enable line is high, nothing while low,
  optionally ``io_delay`` I/O periods later (as the in-process model);
* the encoder counters: the device publishes the mechanism's angles; the client counts from
  where the mechanism was when its I/O started (X4 counts, ``initial_angle_deg`` there, optional
  noise), as a new NI counter task does;
* the hardware watchdog, with the semantics of `fivebar_daq.hardware.NidaqmxHardware`'s
  NI-DAQmx WatchdogTask: armed by the client's start with ``hardware_watchdog_timeout`` (0: no
  watchdog), reset by every pet; ``timeout`` after the last pet the device forces its
  expiration states (enable low, both AO 0 V), refuses output writes and pets (the client's
  calls raise HardwareError, as DAQmx's do) until the expiration is cleared, and then keeps 0 V
  and enable low until the client writes again. A client that claims the device afresh (a new
  process) finds the previous client's expiration cleared (its task died with it) and the
  outputs as they were left;
* its own clock: the plant advances in real time on absolute deadlines at
  ``device_rate_hz`` (1 kHz default, each step by the elapsed monotonic time, at most
  ``max_step``), whatever the client does; a reading is at most one device period old.

The device lives on after its client dies (SIGKILL, crash) or hangs (SIGSTOP), and exits when
no client has been connected for ``device_timeout`` seconds (a client is connected from its
claim until it releases the device or its process is gone), on SIGTERM / SIGINT, or when asked
by a client that needs another configuration.

The seam, one block of ``multiprocessing.shared_memory`` that the device creates (and alone
unlinks; its resource tracker unlinks it if the device is killed): a header (magic, version,
size, configuration fingerprint), `fivebar_daq.shm.Counters` (the device's state, pid, exit
reason) and latest-value `fivebar_daq.shm.Mailbox` es: ``outputs`` (volts, enable), ``force``
(the simulated hand), ``watchdog`` (timeout, armed, pets, time of the last pet, clears) and
``claim`` (client pid, session, quit), written by the client; ``status`` (:data:`STATUS_SLOTS`),
written by the device every step.

:class:`SimDeviceHardware` is the client, a `HardwareInterface`: configure connects to the
device of ``device_name`` (starting it if there is none, or replacing an idle one of another
configuration) and claims it; close releases it (the device stays for the next client). The
loop process builds it from picklable kwargs like any backend; ``SimulatedHardware(config)``
with ``config.device == 'process'`` returns one, so fake_hardware_node's factory is unchanged.
:class:`DeviceMonitor` attaches to a device to watch it (tests, tools).
"""

from collections import deque
import dataclasses
import math
import os
import pickle
import random
import signal
import struct
import subprocess
import sys
import time
from typing import Dict, Optional, Tuple
import zlib

from fivebar_dynamics.plant import FiveBarPlant, PlantState
from fivebar_dynamics.sensing import quantize
from fivebar_kinematics.checks import one_line
import numpy as np

from .hardware import HardwareError, HardwareInterface
from .shm import Counters, Mailbox, release_block
from .sim_hardware import (DEFAULT_DEVICE_PREFIX, faulted_travel, faulted_volts,
                           SimulatedHardwareConfig)

#: Slots of the client's mailboxes.
OUTPUT_SLOTS = ('volts0', 'volts1', 'enable')
FORCE_SLOTS = ('force_x', 'force_y')
WATCHDOG_SLOTS = ('timeout', 'armed', 'pets', 't_pet', 'clears')
CLAIM_SLOTS = ('pid', 'session', 'quit')
#: Slots of the device's status mailbox (times: CLOCK_MONOTONIC s, system-wide).
STATUS_SLOTS = (
    't',                 # the device step that wrote this status
    'q0', 'q1',          # the mechanism's joint angles (rad)
    'v0', 'v1',          # ... and velocities (rad/s)
    'tau0', 'tau1',      # the torque the amplifiers apply now (N·m)
    'volts0', 'volts1',  # the AO channels' held voltages (V)
    'enable',            # the enable line (1 high)
    'expired',           # the hardware watchdog expired (outputs forced safe, writes refused)
    't_pet',             # time of the last pet seen
    't_expired',         # time the watchdog last expired (0: never)
    'client_pid',        # the connected client (0: none)
    'clears',            # watchdog clears handled
    'expiries',          # watchdog expiries so far
    'late_max',          # the latest a device step started after its deadline (s)
    'plant_t',           # simulated time since the device started (s)
    'steps',             # device steps so far
    'armed',             # the watchdog is armed
)
ST = {name: i for i, name in enumerate(STATUS_SLOTS)}

#: How long a client waits for a device to start (imports on a loaded machine).
START_TIMEOUT = 30.0
#: A status older than this means the device is gone or stuck: the client's I/O fails.
STALE_TIMEOUT = 1.0
#: How often the device looks whether its client process still exists (s).
CLIENT_CHECK_PERIOD = 0.02

_MAGIC = struct.unpack('=q', b'FIVEBSD1')[0]
_VERSION = 1
_HEADER = struct.Struct('=qqqq')  # magic, version, size, fingerprint
_ALIGN = 64


def _aligned(n: int) -> int:
    return (n + _ALIGN - 1) // _ALIGN * _ALIGN


def _layout() -> Dict[str, int]:
    out = {}
    off = _ALIGN
    for name, size in (('counters', Counters.nbytes()),
                       ('outputs', Mailbox.nbytes(len(OUTPUT_SLOTS))),
                       ('force', Mailbox.nbytes(len(FORCE_SLOTS))),
                       ('watchdog', Mailbox.nbytes(len(WATCHDOG_SLOTS))),
                       ('claim', Mailbox.nbytes(len(CLAIM_SLOTS))),
                       ('status', Mailbox.nbytes(len(STATUS_SLOTS)))):
        out[name] = off
        off += _aligned(size)
    out['size'] = off
    return out


def fingerprint(config: SimulatedHardwareConfig) -> int:
    """Return a number that differs when the device side of ``config`` differs."""
    device_side = (config.plant, config.geometry, config.initial_angles, config.seed,
                   config.volts_per_nm, config.voltage_limit, config.io_delay, config.rate_hz,
                   config.max_step, config.device_rate_hz, config.device_timeout)
    return zlib.crc32(repr(device_side).encode('utf-8'))


def _exists(name: str) -> bool:
    return os.path.exists(f'/dev/shm/{name}')


def process_alive(pid: int) -> bool:
    """Return True while process ``pid`` exists and is not a zombie."""
    if pid <= 0:
        return False
    try:
        with open(f'/proc/{pid}/stat', encoding='ascii') as stream:
            return stream.read().rsplit(')', 1)[1].split()[0] not in ('Z', 'X')
    except FileNotFoundError:
        return False
    except (OSError, IndexError):
        try:
            os.kill(pid, 0)
            return True
        except ProcessLookupError:
            return False
        except PermissionError:
            return True


# --------------------------------------------------------------------------- the seam

class DeviceNotReady(Exception):
    """The device's block exists but its creator has not written it yet (retry)."""


class DeviceSeam:
    """The shared-memory block of one simulated device (see the module text)."""

    def __init__(self, shm, owner: bool, init: bool, fingerprint_value: int = 0):
        """Map the parts (use `create` / `attach`)."""
        self.shm = shm
        self.name = shm.name
        self.owner = owner
        layout = _layout()
        buf = shm.buf
        if init:
            _HEADER.pack_into(buf, 0, _MAGIC, _VERSION, layout['size'], int(fingerprint_value))
        self.counters = Counters(buf, layout['counters'], init=init)
        self.outputs = Mailbox(buf, layout['outputs'], len(OUTPUT_SLOTS), init=init)
        self.force = Mailbox(buf, layout['force'], len(FORCE_SLOTS), init=init)
        self.watchdog = Mailbox(buf, layout['watchdog'], len(WATCHDOG_SLOTS), init=init)
        self.claim = Mailbox(buf, layout['claim'], len(CLAIM_SLOTS), init=init)
        self.status = Mailbox(buf, layout['status'], len(STATUS_SLOTS), init=init)
        self.fingerprint = _HEADER.unpack_from(buf, 0)[3]
        self._closed = False

    @classmethod
    def create(cls, name: str, fingerprint_value: int) -> 'DeviceSeam':
        """Create the block (FileExistsError if the name is taken); this object owns it."""
        from multiprocessing import shared_memory
        shm = shared_memory.SharedMemory(name=name, create=True, size=_layout()['size'])
        try:
            return cls(shm, owner=True, init=True, fingerprint_value=fingerprint_value)
        except BaseException:
            shm.close()
            shm.unlink()
            raise

    @classmethod
    def attach(cls, name: str) -> 'DeviceSeam':
        """Map an existing device block (FileNotFoundError if none; ValueError if not one)."""
        from multiprocessing import resource_tracker, shared_memory
        try:
            try:
                shm = shared_memory.SharedMemory(name=name, create=False, track=False)
            except TypeError:  # Python < 3.13 registers every attach: undo it (device owns it)
                shm = shared_memory.SharedMemory(name=name, create=False)
                resource_tracker.unregister(shm._name, 'shared_memory')
        except ValueError as exc:  # 'cannot mmap an empty file': created, not yet sized
            raise DeviceNotReady(f'simulated device {name!r} is being created') from exc
        try:
            size = _layout()['size']
            if len(shm.buf) < size:
                raise ValueError(f'shared memory {name!r} is not a simulated device')
            magic, version, block_size, _ = _HEADER.unpack_from(shm.buf, 0)
            if magic == 0:
                raise DeviceNotReady(f'simulated device {name!r} is being created')
            if magic != _MAGIC or version != _VERSION or block_size != size:
                raise ValueError(f'shared memory {name!r} is not a version-{_VERSION} '
                                 'simulated device')
            return cls(shm, owner=False, init=False)
        except BaseException:
            shm.close()
            raise

    def status_dict(self) -> Dict[str, float]:
        """Return the latest status as ``{slot: value}``."""
        return dict(zip(STATUS_SLOTS, self.status.read()[1]))

    def unlink(self) -> None:
        """Remove the name (a stale block of a dead device); the mapping stays valid."""
        try:
            self.shm.unlink()
        except FileNotFoundError:
            pass

    def close(self) -> None:
        """Unmap the block; the owner also unlinks it (idempotent, never raises)."""
        if self._closed:
            return
        self._closed = True
        release_block(self.shm, (self.counters, self.outputs, self.force, self.watchdog,
                                 self.claim, self.status), self.owner)


class DeviceMonitor:
    """Watch a running device by name (tests, tools): its status, state, pid and reason."""

    def __init__(self, name: str):
        """Attach to the device ``name`` (FileNotFoundError if there is none)."""
        self.seam = DeviceSeam.attach(name)
        self.name = name

    def status(self) -> Dict[str, float]:
        """Return the latest values of the device's :data:`STATUS_SLOTS`."""
        return self.seam.status_dict()

    @property
    def pid(self) -> int:
        """Return the device process id."""
        return int(self.seam.counters.get('pid'))

    @property
    def state(self) -> str:
        """Return what the device does: 'starting', 'running', 'stopped' or 'fault'."""
        return self.seam.counters.state

    @property
    def reason(self) -> str:
        """Return why the device stopped ('' while it runs)."""
        return self.seam.counters.text('reason')

    @property
    def t_exit(self) -> float:
        """Return the monotonic time the device stopped stepping (0 while it runs)."""
        return float(self.seam.counters.get('t_last'))

    def close(self) -> None:
        """Detach (the device keeps running)."""
        self.seam.close()

    def __enter__(self):
        """Return self."""
        return self

    def __exit__(self, *exc_info):
        """Detach."""
        self.close()
        return False


# --------------------------------------------------------------------------- the device

class SimDevice:
    """
    The device side: the plant, the held outputs, the enable line and the hardware watchdog.

    Built in the device process by `main` (or directly, e.g. in a thread of a test); `run`
    steps it until it must exit and returns the exit status (0 stopped, 1 fault).
    """

    def __init__(self, config: SimulatedHardwareConfig, name: str,
                 clock=time.monotonic):
        """Create the seam ``name`` (FileExistsError if taken) and the plant at rest."""
        self.config = config
        self.name = name
        self._clock = clock
        self.seam = DeviceSeam.create(name, fingerprint(config))
        counters = self.seam.counters
        counters.set('pid', os.getpid())
        counters.set('t_start', clock())
        counters.set_state('starting')
        self.plant = FiveBarPlant(config.plant, config.geometry, seed=config.seed)
        self.plant.reset(config.initial_angles)
        self.stop_reason: Optional[str] = None
        self.period = 1.0 / config.device_rate_hz
        self._kv = config.volts_per_nm
        self._vmax = config.voltage_limit
        self._delay = config.io_delay / config.rate_hz
        self._line = deque()
        self._line_last = (0.0, 0.0)
        self._applied = (0.0, 0.0)
        self.volts = (0.0, 0.0)
        self.enable = False
        self.expired = False
        self.armed = False
        self.expiries = 0
        self.t_expired = 0.0
        self.t_pet = 0.0
        self._hold_seq = -1  # outputs written before (or at) this sequence are not applied
        self._wd_ignore_seq = -1  # the watchdog mailbox of a previous client
        self._clears = 0.0
        self._force = (0.0, 0.0)
        self.client_pid = 0
        self._claim_seq = 0
        now = clock()
        self._t_alone = now  # since when no client is connected (None: one is)
        self._t_check = now
        self._t_last = None
        self.late_max = 0.0
        self.steps = 0

    def request_stop(self, reason: str) -> None:
        """Ask the device to exit after the current step."""
        if self.stop_reason is None:
            self.stop_reason = reason

    # ------------------------------------------------------------------ one step
    def step(self, now: float) -> None:
        """Read the client's mailboxes, apply outputs and watchdog, advance, publish."""
        seam = self.seam
        self._claims(now)
        self._watchdog(now)
        seq, out = seam.outputs.read()
        if not self.expired and seq != self._hold_seq:
            self._hold_seq = -1
            self.volts = tuple(min(self._vmax, max(-self._vmax, v)) if math.isfinite(v)
                               else 0.0 for v in out[:2])
            self.enable = out[2] > 0.5
            if not self.enable:
                self._flush_line()
        _, force = seam.force.read()
        if force != self._force and all(math.isfinite(f) for f in force):
            self._force = force
            self.plant.set_external_force(force[0], force[1])
        applied = self.volts
        if self._delay > 0.0:  # the amplifier applies what was written io_delay periods ago
            line = self._line
            if self.volts != self._line_last:
                line.append((now + self._delay, self.volts))
                self._line_last = self.volts
            while line and line[0][0] <= now:
                self._applied = line.popleft()[1]
            applied = self._applied
        if self.enable and not self.expired:
            tau = (applied[0] / self._kv, applied[1] / self._kv)
        else:
            tau = (0.0, 0.0)
        plant = self.plant
        plant.set_torque(tau)
        if self._t_last is not None:
            plant.advance(min(now - self._t_last, self.config.max_step))
        self._t_last = now
        self.steps += 1
        state = plant.state
        seam.status.write((now, state.q[0], state.q[1], state.qd[0], state.qd[1], tau[0],
                           tau[1], self.volts[0], self.volts[1], 1.0 if self.enable else 0.0,
                           1.0 if self.expired else 0.0, self.t_pet, self.t_expired,
                           float(self.client_pid), self._clears, float(self.expiries),
                           self.late_max, state.t, float(self.steps),
                           1.0 if self.armed else 0.0))

    def _flush_line(self) -> None:
        """Drop the delayed commands: a stop is never undone by a stale one."""
        self._line.clear()
        self._line_last = self._applied = (0.0, 0.0)

    def _claims(self, now: float) -> None:
        seam = self.seam
        seq, claim = seam.claim.read()
        if seq != self._claim_seq:
            self._claim_seq = seq
            pid = int(claim[0])
            if claim[2] > 0.5:
                self.request_stop(f'asked to exit by client {pid} (another configuration)')
            else:
                if pid and pid != self.client_pid:
                    # a new client: the previous one's watchdog task died with it
                    self._wd_ignore_seq = seam.watchdog.seq
                    self.armed = False
                    if self.expired:
                        self.expired = False
                        self._hold_seq = seam.outputs.seq  # outputs stay safe until written
                self.client_pid = pid
                self._t_alone = None if pid else now
        if self.client_pid and now - self._t_check >= CLIENT_CHECK_PERIOD:
            self._t_check = now
            if not process_alive(self.client_pid):
                self.client_pid = 0
                self._t_alone = now
        if self._t_alone is not None and now - self._t_alone > self.config.device_timeout:
            self.request_stop(f'no client for {self.config.device_timeout:g} s')

    def _watchdog(self, now: float) -> None:
        seam = self.seam
        seq, wd = seam.watchdog.read()
        if seq == self._wd_ignore_seq:
            return
        self._wd_ignore_seq = -1
        timeout, armed, _, t_pet, clears = wd
        if clears != self._clears:
            self._clears = clears
            if self.expired:
                self.expired = False
                self._hold_seq = seam.outputs.seq  # 0 V and enable low until the next write
        self.armed = armed > 0.5 and timeout > 0.0
        self.t_pet = t_pet
        if self.armed and not self.expired and now - t_pet > timeout:
            self.expired = True
            self.expiries += 1
            self.t_expired = now
            self.volts = (0.0, 0.0)  # the expiration states
            self.enable = False
            self._flush_line()
            self._hold_seq = seam.outputs.seq
            counters = seam.counters
            counters.set('watchdog_trips', self.expiries)
            counters.set('t_safe', now)

    # ------------------------------------------------------------------ run
    def run(self) -> int:
        """Step on absolute deadlines until asked to stop; return 0 (stopped) or 1 (fault)."""
        counters = self.seam.counters
        clock = self._clock
        fault = False
        period = self.period
        try:
            counters.set('t_running', clock())
            counters.set_state('running')
            deadline = clock()
            while self.stop_reason is None:
                now = clock()
                late = now - deadline
                if late > self.late_max:
                    self.late_max = late
                self.step(now)
                deadline += period
                end = clock()
                if end > deadline:  # missed deadlines are skipped, no catch-up burst
                    deadline += math.floor((end - deadline) / period + 1.0) * period
                remaining = deadline - clock()
                if remaining > 0.0:
                    time.sleep(remaining)
            reason = self.stop_reason
        except Exception as exc:  # noqa: B902 - the device reports every failure
            fault = True
            reason = f'the simulated plant failed: {one_line(exc, plain_types=())}'
        counters.set('t_last', clock())  # the exit time
        counters.set_text('reason', reason)
        counters.set('exit_code', 1 if fault else 0)
        counters.set_state('fault' if fault else 'stopped')
        return 1 if fault else 0

    def close(self) -> None:
        """Unmap and unlink the seam."""
        self.seam.close()


def main() -> None:
    """Device process entry: read ``(name, config)`` pickled from stdin, run, exit."""
    name, config = pickle.load(sys.stdin.buffer)
    try:  # a pinned client's affinity is inherited: the device may run on any CPU
        os.sched_setaffinity(0, os.sched_getaffinity(1) or range(os.cpu_count() or 1))
    except (AttributeError, OSError, ValueError):
        pass
    try:
        device = SimDevice(config, name)
    except FileExistsError:  # another client started the same device first
        sys.exit(0)

    def on_signal(signum, frame):
        device.request_stop(f'{signal.Signals(signum).name} received')

    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, on_signal)
    try:
        code = device.run()
    finally:
        device.close()
    sys.exit(code)


#: Device processes this process started (reaped when they exit).
_SPAWNED = []


def spawn_device(name: str, config: SimulatedHardwareConfig) -> subprocess.Popen:
    """Start the device process ``name`` for ``config`` (a session of its own); return it."""
    for proc in list(_SPAWNED):
        if proc.poll() is not None:
            _SPAWNED.remove(proc)
    env = dict(os.environ)
    env['PYTHONPATH'] = os.pathsep.join([p for p in sys.path if p]
                                        + [env.get('PYTHONPATH', '')]).strip(os.pathsep)
    proc = subprocess.Popen(
        [sys.executable, '-c', 'from fivebar_daq.sim_device import main; main()'],
        stdin=subprocess.PIPE, env=env, start_new_session=True, close_fds=True)
    try:
        proc.stdin.write(pickle.dumps((name, config)))
        proc.stdin.close()
    except OSError:
        pass
    _SPAWNED.append(proc)
    return proc


# --------------------------------------------------------------------------- the client

class SimDeviceHardware(HardwareInterface):
    """
    The `HardwareInterface` of a simulated device process (see the module text).

    ``config`` is a `SimulatedHardwareConfig` (device ``'process'`` implied; its clock is the
    device's); ``overrides`` replace fields, e.g. ``SimDeviceHardware(device_name='dev1')``.
    """

    def __init__(self, config: Optional[SimulatedHardwareConfig] = None, **overrides):
        """Keep the config; nothing connects before `configure`."""
        if config is None:
            config = SimulatedHardwareConfig(device='process', clock='realtime', **overrides)
        else:
            if not isinstance(config, SimulatedHardwareConfig):
                raise TypeError(f'config must be a SimulatedHardwareConfig, got '
                                f'{type(config).__name__}')
            changes = dict(overrides)
            changes.setdefault('device', 'process')
            changes.setdefault('clock', 'realtime')
            config = dataclasses.replace(config, **changes)
        super().__init__(config.volts_per_nm, config.voltage_limit)
        self.config = config
        self.name = config.device_name or f'{DEFAULT_DEVICE_PREFIX}{os.getpid()}'
        self._seam: Optional[DeviceSeam] = None
        self._force = (0.0, 0.0)
        self._noise_rng = random.Random(config.seed)
        self._origin = (0.0, 0.0)
        self._start = math.radians(config.initial_angle_deg)
        self._pets = 0
        self._clears = 0.0
        self._session = 0
        self._armed = False
        self._grace_until = 0.0
        self._device_pid = 0
        self._pid = os.getpid()

    # ------------------------------------------------------------------ inspection
    @property
    def period(self) -> None:
        """Return None: the device runs on its own clock (the loop measures its dt)."""
        return None

    @property
    def device_pid(self) -> int:
        """Return the pid of the device process (0 before the first `configure`)."""
        return self._device_pid

    @property
    def watchdog_status(self) -> str:
        """One line on the emulated hardware watchdog."""
        timeout = self.config.hardware_watchdog_timeout
        if timeout == 0.0:
            return ('OFF (hardware_watchdog_timeout 0): a killed or hung loop process leaves '
                    'the last voltage and the enable line high on the simulated device')
        return (f'emulated on the simulated device {self.name}: {timeout:g} s without a pet '
                '-> enable low and both outputs 0 V')

    def status(self) -> Dict[str, float]:
        """Return the latest values of :data:`STATUS_SLOTS`; HardwareError if not connected."""
        seam = self._seam
        if seam is None:
            raise HardwareError('the simulated device is not connected')
        return seam.status_dict()

    @property
    def applied_torque(self) -> np.ndarray:
        """Return the torque (2,) N·m the device's amplifiers apply now."""
        st = self._status()
        return np.array((st[ST['tau0']], st[ST['tau1']]))

    def true_state(self) -> PlantState:
        """Return the device's exact plant state (device time base), noise-free."""
        st = self._status()
        return PlantState(np.array((st[ST['q0']], st[ST['q1']])),
                          np.array((st[ST['v0']], st[ST['v1']])), st[ST['plant_t']])

    def set_external_force(self, fx: float, fy: float) -> None:
        """Apply a force (N, base frame) at the end effector from now on (a simulated hand)."""
        with self._lock:
            self._force = (float(fx), float(fy))
            if self._seam is not None:
                self._seam.force.write(self._force)

    # ------------------------------------------------------------------ connection
    def _connect(self) -> DeviceSeam:
        """Attach to the device of this config, starting or replacing it; HardwareError."""
        name = self.name
        wanted = fingerprint(self.config)
        deadline = time.monotonic() + START_TIMEOUT
        proc = None
        asked = False
        while True:
            try:
                seam = DeviceSeam.attach(name)
            except (FileNotFoundError, DeviceNotReady):
                seam = None
                if proc is None and _exists(name):
                    proc = False  # being created by someone else: wait for it
            except ValueError as exc:
                raise HardwareError(f'simulated device: {exc}') from exc
            if seam is not None:
                state = seam.counters.state
                device_pid = int(seam.counters.get('pid'))
                if state == 'running' and seam.fingerprint == wanted:
                    return seam
                if device_pid > 0 and not process_alive(device_pid):
                    seam.unlink()  # the device died before it (or its tracker) unlinked it
                elif state == 'running' and not asked:
                    other = int(seam.status_dict()['client_pid'])
                    if other and other != self._pid and process_alive(other):
                        seam.close()
                        raise HardwareError(f'the simulated device {name} runs another '
                                            f'configuration for client {other}')
                    seam.claim.write((float(self._pid), 0.0, 1.0))  # please exit
                    asked = True
                seam.close()
                if proc is None:
                    proc = False  # a device starting or exiting: wait for it, start none
            elif proc is None:
                proc = spawn_device(name, self.config)
            elif proc is False:
                proc = None if not _exists(name) else False
            elif proc.poll() is not None and proc.returncode != 0:
                raise HardwareError(f'the simulated device process exited with status '
                                    f'{proc.returncode} before it ran (see its stderr)')
            elif proc.poll() is not None:
                proc = None  # lost a start race; attach to the winner or start again
            if time.monotonic() > deadline:
                raise HardwareError(f'the simulated device {name} was not running '
                                    f'{START_TIMEOUT:g} s after it was started')
            time.sleep(0.005)

    def _status(self) -> Tuple[float, ...]:
        seam = self._seam
        if seam is None:
            raise HardwareError('the simulated device is not connected')
        st = seam.status.read()[1]
        age = time.monotonic() - st[ST['t']]
        if age > STALE_TIMEOUT:
            state = seam.counters.state
            reason = seam.counters.text('reason')
            if state in ('stopped', 'fault') or not process_alive(self._device_pid):
                raise HardwareError(f'the simulated device process {self._device_pid} is '
                                    f'gone ({state}: {reason or "killed"})')
            raise HardwareError(f'the simulated device {self.name} did not update for '
                                f'{age:.3g} s')
        return st

    def _write_watchdog(self, armed: bool, clear: bool = False) -> None:
        if clear:
            self._clears += 1.0
        now = time.monotonic()
        timeout = self.config.hardware_watchdog_timeout
        if not self._explicit_pets and now < self._grace_until:
            # start-up grace: until the loop's first pet (at most watchdog_start_grace s)
            # the device waits that long, so the loop's own start-up cannot trip it
            timeout = max(timeout, self.watchdog_start_grace)
        self._seam.watchdog.write((timeout, 1.0 if armed else 0.0, float(self._pets), now,
                                   self._clears))

    def _wait_status(self, done, what: str, timeout: float = 5.0) -> Tuple[float, ...]:
        deadline = time.monotonic() + timeout
        while True:
            st = self._seam.status.read()[1]
            if done(st):
                return st
            if time.monotonic() > deadline:
                raise HardwareError(f'the simulated device {self.name} did not {what} within '
                                    f'{timeout:g} s')
            time.sleep(0.001)

    def _expired_message(self) -> str:
        return (f'the hardware watchdog of the simulated device expired: the loop did not pet '
                f'it for {self.config.hardware_watchdog_timeout:g} s (stopped, hung or too '
                'slow); the device forced enable low and 0 V on the motor outputs')

    # ------------------------------------------------------------------ hooks
    def _open_io(self) -> None:
        seam = self._connect()
        try:
            self._device_pid = int(seam.counters.get('pid'))
            other = int(seam.status_dict()['client_pid'])
            if other and other != self._pid and process_alive(other):
                raise HardwareError(f'the simulated device {self.name} is in use by process '
                                    f'{other}')
            self._seam = seam
            self._armed = False
            self._clears = float(seam.status_dict()['clears'])
            self._write_watchdog(armed=False)  # before the claim: no stale pet time counts
            self._session += 1
            session = float(self._session * 1000003 + self._pid % 1000003)
            seam.claim.write((float(self._pid), session, 0.0))
            self._wait_status(lambda st: int(st[ST['client_pid']]) == self._pid
                              and not st[ST['expired']], 'accept the claim')
            seam.force.write(self._force)
        except BaseException:
            self._seam = None
            seam.close()
            raise

    def _start_io(self) -> None:
        st = self._status()
        self._origin = (st[ST['q0']], st[ST['q1']])  # the counters start here
        if self.config.hardware_watchdog_timeout > 0.0:
            self._armed = True
            self._grace_until = time.monotonic() + self.watchdog_start_grace
            self._write_watchdog(armed=True)

    def _read_positions(self):
        st = self._status()
        cfg = self.config
        res = cfg.resolution
        noise = cfg.position_noise
        out = np.empty(2)
        for j, (q, origin) in enumerate(((st[ST['q0']], self._origin[0]),
                                         (st[ST['q1']], self._origin[1]))):
            travel = q - origin
            if cfg.faulty:
                travel = faulted_travel(cfg, j, travel)  # the wiring faults (sim_hardware)
            if cfg.quantize:
                travel = quantize(travel, res)
            out[j] = self._start + travel
            if noise:
                out[j] += self._noise_rng.gauss(0.0, noise)
        return out

    def _check_writable(self, what: str) -> None:
        if self._status()[ST['expired']]:
            raise HardwareError(f'{what} refused: {self._expired_message()}')

    def _write_volts(self, volts: np.ndarray) -> None:
        self._check_writable('writing the motor voltages')
        if self.config.faulty:
            volts = faulted_volts(self.config, volts)  # the wiring faults (sim_hardware)
        self._seam.outputs.write((float(volts[0]), float(volts[1])), start=0)

    def _write_enable(self, on: bool) -> None:
        self._check_writable('writing the enable line')
        self._seam.outputs.write((1.0 if on else 0.0,), start=2)

    def _watchdog_pet_period(self) -> Optional[float]:
        return None  # no grace thread: the device itself waits longer until the first pet

    def _pet_watchdog(self) -> None:
        if not self._armed or self._seam is None:
            return
        if self._status()[ST['expired']]:
            raise HardwareError(self._expired_message())
        self._pets += 1
        self._write_watchdog(armed=True)

    def _prepare_safe_stop(self) -> None:
        seam = self._seam
        if seam is None or not seam.status.read()[1][ST['expired']]:
            return
        seam.outputs.write((0.0, 0.0, 0.0))  # what the outputs show once cleared
        self._write_watchdog(armed=self._armed, clear=True)
        clears = self._clears
        self._wait_status(lambda st: st[ST['clears']] == clears and not st[ST['expired']],
                          'clear the watchdog expiration', timeout=2.0)

    def _close_io(self) -> bool:
        seam, self._seam = self._seam, None
        if seam is None:
            return True
        ok = True
        try:
            self._armed = False
            seam.watchdog.write((self.config.hardware_watchdog_timeout, 0.0, float(self._pets),
                                 time.monotonic(), self._clears))
            seam.claim.write((0.0, float(self._session), 0.0))  # released: the device lingers
        except Exception:  # noqa: B902 - close never raises
            ok = False
        seam.close()
        return ok


__all__ = ['CLAIM_SLOTS', 'DeviceMonitor', 'DeviceSeam', 'FORCE_SLOTS', 'OUTPUT_SLOTS',
           'STATUS_SLOTS', 'SimDevice', 'SimDeviceHardware', 'WATCHDOG_SLOTS', 'fingerprint',
           'main', 'process_alive', 'spawn_device']
