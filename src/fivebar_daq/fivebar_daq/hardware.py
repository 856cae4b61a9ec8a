"""
Hardware interface of the five-bar rig and its NI-DAQmx implementation.

`HardwareInterface` is the small contract the DAQ lifecycle nodes drive: configure the I/O,
start it, read the two motor angles, write the two motor torques, switch the amplifier enable
line, and stop safely. Two backends implement it: `NidaqmxHardware` (the thesis rig, App. C)
and the simulated device of the fake-hardware node.

The base class owns everything both backends must do identically: the torque → volts
conversion with the symmetric voltage clamp (``fivebar_kinematics.rig.torque_to_volts``, the
one home of that formula; gain and clamp validated by the shared rig spec), the rejection of
NaN/inf commands (which zeroes the outputs), the state checks, the locking, and the safe-stop
sequence (0 V on both outputs, then enable low, every step attempted even if an earlier one
failed). A backend only implements the raw I/O hooks (`_open_io`, `_start_io`,
`_read_positions`, `_write_volts`, `_write_enable`, `_close_io`), and, if the device has a
hardware watchdog, `_pet_watchdog` and `_prepare_safe_stop`.

Hardware watchdog (``hardware_watchdog_timeout``, issue #12): an analog output holds its last
value when the process that wrote it dies, so a SIGKILLed or hung loop process would leave the
motors driven with the last torque and the enable line high. `NidaqmxHardware` therefore arms
the DAQ's hardware watchdog (``nidaqmx.system.WatchdogTask`` on the AO device, started before
the other tasks): when it is not reset for the timeout, the device itself drops the enable line
and, where the device supports AO expiration states (checked on configure), sets both motor
outputs to 0 V. The loop pets it every cycle (`pet_watchdog`; from the start until the loop's
first pet, at most WATCHDOG_START_GRACE, a helper thread does); a pet that finds it expired
raises HardwareError, so the loop faults and stops safely (the safe stop first clears the
expiration so that its 0 V and enable-low writes are accepted). `watchdog_status` is the
one-line description for logs and /diagnostics (what is armed, or the warning when it is off
or the device cannot zero the AO channels).

Motor order is joint order: index 0 is motor 1 (``theta1``), index 1 is motor 2 (``theta2``).
Angles in radians, torques in N·m at the motor shaft, voltages in volts. `DaqConfig` takes its
rules and defaults from the daq_node spec (:mod:`fivebar_daq.params`).
"""

import abc
import dataclasses
import logging
import math
import threading
import time
from typing import Any, Mapping, Optional, Sequence, Tuple

from fivebar_kinematics import rig
from fivebar_kinematics.checks import one_line
from fivebar_kinematics.params import HARDWARE_SPEC
import numpy as np

from .params import DAQ_NODE_SPEC, validate_fields

_LOG = logging.getLogger(__name__)

#: The node to run instead when the NI-DAQmx driver or the DAQ devices are missing.
FAKE_HARDWARE_HINT = ('run `ros2 run fivebar_daq fake_hardware_node` instead to use the '
                      'simulated rig')

#: From `HardwareInterface.start` until the first `pet_watchdog` (the loop's first cycle), at
#: most this long (s), a helper thread pets the hardware watchdog: the loop's own start-up
#: after the start (garbage collection, the first deadline), slow on a loaded machine without
#: SCHED_FIFO, must not trip it.
WATCHDOG_START_GRACE = 2.0
#: Stack of that thread (bytes).
GRACE_STACK_BYTES = 1 << 20


class HardwareError(RuntimeError):
    """A hardware I/O failure, with a one-line human-readable message."""

    def __init__(self, message: str):
        """Store ``message`` with every run of whitespace (newlines too) collapsed to a space."""
        super().__init__(' '.join(str(message).split()))


# --------------------------------------------------------------------------- pure conversions

def _as_pair(values, what: str) -> np.ndarray:
    """Return ``values`` as a float array of shape (2,), or raise ValueError."""
    try:
        array = np.asarray(values, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f'{what} must be two numbers, got {values!r}') from None
    if array.shape != (2,):
        raise ValueError(f'{what} must have shape (2,), got shape {array.shape}')
    return array


def _torque_pair(torque) -> np.ndarray:
    """Return ``torque`` as two finite numbers (N·m), or raise ValueError."""
    torque = _as_pair(torque, 'torque')
    if not np.all(np.isfinite(torque)):
        raise ValueError(f'torque must be finite, got {torque.tolist()}')
    return torque


def encoder_angle(raw_deg: float, sign: int = 1,
                  initial_angle_deg: float = rig.INITIAL_ANGLE_DEG) -> float:
    """
    Return the joint angle (rad) of an encoder reading ``raw_deg`` (degrees).

    The counter starts at ``initial_angle_deg``; ``sign = -1`` reverses the counting direction
    about that start, so the reading at start-up is the initial angle whatever the sign.
    """
    return math.radians(initial_angle_deg + sign * (float(raw_deg) - initial_angle_deg))


# --------------------------------------------------------------------------- interface

class HardwareInterface(abc.ABC):
    """
    Two motors with torque-mode amplifiers, two angular encoders, one enable line.

    Life cycle: ``configure()`` → ``start()`` → ``read_positions()`` / ``write_torques()`` /
    ``set_enable()`` … → ``safe_stop()`` (outputs 0 V, enable low; may be followed by
    ``start()`` again) → ``close()``. After ``close()``, ``configure()`` may be called again.
    All public methods are serialised by a lock, so the I/O thread and service callbacks may
    call them concurrently.
    """

    joint_names = rig.JOINT_NAMES
    #: the start-up grace of the hardware watchdog (s, 0: none): see WATCHDOG_START_GRACE
    watchdog_start_grace = WATCHDOG_START_GRACE

    def __init__(self, volts_per_nm: float = rig.VOLTS_PER_NM,
                 voltage_limit: float = rig.VOLTAGE_LIMIT):
        """Set the amplifier gain (V per N·m) and the symmetric voltage clamp (V), as the spec."""
        self._volts_per_nm = HARDWARE_SPEC['volts_per_nm'].validate(volts_per_nm)
        self._voltage_limit = HARDWARE_SPEC['voltage_limit'].validate(voltage_limit)
        self._lock = threading.RLock()
        self._configured = False
        self._started = False
        self._enabled = False
        self._last_voltages = np.zeros(2)
        self._explicit_pets = False
        self._grace_stop = None

    # ------------------------------------------------------------------ inspection
    @property
    def volts_per_nm(self) -> float:
        """Amplifier gain (V per N·m) used by `write_torques`."""
        return self._volts_per_nm

    @property
    def voltage_limit(self) -> float:
        """Symmetric output clamp (V) used by `write_torques`."""
        return self._voltage_limit

    @property
    def torque_limit(self) -> float:
        """Largest torque magnitude (N·m) the voltage clamp lets through."""
        return self._voltage_limit / self._volts_per_nm

    @property
    def configured(self) -> bool:
        """Whether `configure` succeeded and `close` has not been called since."""
        return self._configured

    @property
    def started(self) -> bool:
        """Whether `start` succeeded and `close` has not been called since."""
        return self._started

    @property
    def enabled(self) -> bool:
        """Enable state last written successfully (a failed write leaves it unchanged)."""
        return self._enabled

    @property
    def last_voltages(self) -> np.ndarray:
        """Copy of the voltages (2,) last written successfully (0 V after `configure`)."""
        return self._last_voltages.copy()

    @property
    def last_torques(self) -> np.ndarray:
        """Copy of the applied torques (2,) N·m corresponding to `last_voltages`."""
        return rig.volts_to_torque(self._last_voltages, self._volts_per_nm)

    @property
    def watchdog_status(self) -> str:
        """One line on the hardware watchdog (what it does on expiry, or why there is none)."""
        return ('none: this backend has no hardware watchdog (a killed loop process takes the '
                'outputs with it)')

    # ------------------------------------------------------------------ public API
    def configure(self) -> None:
        """Create and configure the I/O; raise HardwareError on failure (nothing left open)."""
        with self._lock:
            if self._configured:
                raise HardwareError('hardware is already configured; close() it first')
            self._open_io()
            self._configured = True
            self._started = False
            self._enabled = False
            self._last_voltages = np.zeros(2)
            self._explicit_pets = False

    def start(self) -> None:
        """
        Start the I/O (once), write 0 V to both outputs and drive enable to its current state.

        Calling it again after `safe_stop` only rewrites 0 V and the enable state: the encoder
        counters keep counting, they are not reset to the initial angle. The hardware watchdog
        (if any) is armed by the first start and petted at the end of every start; until the
        first `pet_watchdog` (at most `watchdog_start_grace` s) a helper thread pets it, so the
        loop's own start-up cannot trip it.
        """
        with self._lock:
            self._require('start', started=False)
            if not self._started:
                self._start_io()
                self._started = True
            self._apply_volts(np.zeros(2))
            self._apply_enable(self._enabled)
            self._pet_watchdog()
            if not self._explicit_pets and self._grace_stop is None:
                self._start_grace()

    def read_positions(self) -> np.ndarray:
        """Return the motor angles (2,) in rad; raise HardwareError if not started or failing."""
        with self._lock:
            self._require('read_positions', started=True)
            return _as_pair(self._read_positions(), 'positions read from the hardware')

    def write_torques(self, torque) -> np.ndarray:
        """
        Write motor torques (2,) N·m; return the torques (2,) actually applied after the clamp.

        volts = volts_per_nm · torque clipped to ±voltage_limit; applied = volts / volts_per_nm.
        Torque that is not two finite numbers: both outputs are set to 0 V (best effort) and
        ValueError is raised. Raises HardwareError if not started or if the write fails.
        """
        with self._lock:
            try:
                volts = rig.torque_to_volts(_torque_pair(torque), self._volts_per_nm,
                                            self._voltage_limit)
            except ValueError:
                if self._configured:
                    self._zero_outputs_best_effort()
                raise
            self._require('write_torques', started=True)
            self._apply_volts(volts)
            if not self._explicit_pets:
                self._pet_watchdog()
            return rig.volts_to_torque(volts, self._volts_per_nm)

    def pet_watchdog(self) -> None:
        """
        Reset the hardware watchdog timer; the loop calls it once every cycle.

        Raises HardwareError when the watchdog has expired (the device forced its expiration
        states: enable low, 0 V where supported): the loop then faults and stops safely. A
        no-op for a backend without one. Until the first call after `configure`, every
        `write_torques` pets instead, so a client that never calls it (the in-thread I/O
        loop, which writes once a cycle) keeps the watchdog from expiring while it cycles.
        """
        with self._lock:
            self._require('pet_watchdog', started=True)
            if not self._explicit_pets:
                self._explicit_pets = True
                self._end_grace()
            self._pet_watchdog()

    def set_enable(self, on: bool) -> None:
        """Drive the amplifier enable line; raise HardwareError if not configured or on failure."""
        with self._lock:
            self._require('set_enable', started=False)
            self._apply_enable(bool(on))

    def safe_stop(self) -> bool:
        """
        Write 0 V on both outputs, then drop enable; never raises.

        Both steps are attempted even if the first fails; failures are logged. Returns True if
        every step succeeded (or there was nothing to stop), False otherwise.
        """
        with self._lock:
            if not self._configured:
                return True
            try:
                self._prepare_safe_stop()
            except Exception as exc:  # noqa: B902 - safe stop must never raise
                _LOG.error('safe stop: %s', exc)
            ok = self._zero_outputs_best_effort()
            try:
                self._apply_enable(False)
            except Exception as exc:  # noqa: B902 - safe stop must never raise
                _LOG.error('safe stop: could not drop the enable line: %s', exc)
                ok = False
            return ok

    def close(self) -> bool:
        """
        Safe-stop, then release every I/O resource; idempotent, never raises.

        Returns True if every step succeeded (or it was already closed), False otherwise.
        """
        with self._lock:
            if not self._configured:
                return True
            self._end_grace()
            ok = self.safe_stop()
            try:
                ok = self._close_io() is not False and ok
            except Exception as exc:  # noqa: B902 - close must never raise
                _LOG.error('close: releasing the hardware failed: %s', exc)
                ok = False
            self._configured = False
            self._started = False  # enabled / last_voltages keep the last state written
            return ok

    def __enter__(self):
        """Configure and start; the context exit closes (0 V, enable low, tasks closed)."""
        self.configure()
        try:
            self.start()
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc_info):
        """Close the hardware (0 V, enable low); exceptions propagate."""
        self.close()
        return False

    # ------------------------------------------------------------------ helpers
    def _start_grace(self) -> None:
        """Pet from a helper thread until the first `pet_watchdog` (WATCHDOG_START_GRACE)."""
        period = self._watchdog_pet_period()
        if period is None or self.watchdog_start_grace <= 0.0:
            return
        stop = threading.Event()
        self._grace_stop = stop
        deadline = time.monotonic() + self.watchdog_start_grace

        def run():
            while not stop.wait(period) and time.monotonic() < deadline:
                with self._lock:
                    if stop.is_set() or not self._started:
                        return
                    try:
                        self._pet_watchdog()
                    except Exception:  # noqa: B902 - the client's own pet reports it
                        return
        # a small stack: with the loop's memory locked (mlockall) every page of a new thread's
        # stack is populated at its creation (8 MiB by default: tens of ms on a loaded machine)
        previous = threading.stack_size(GRACE_STACK_BYTES)
        try:
            threading.Thread(target=run, name='fivebar_watchdog_grace', daemon=True).start()
        finally:
            threading.stack_size(previous)

    def _end_grace(self) -> None:
        stop, self._grace_stop = self._grace_stop, None
        if stop is not None:
            stop.set()

    def _require(self, operation: str, started: bool) -> None:
        if not self._configured:
            raise HardwareError(f'{operation}: hardware is not configured')
        if started and not self._started:
            raise HardwareError(f'{operation}: hardware is not started')

    def _apply_volts(self, volts: np.ndarray) -> None:
        volts = np.asarray(volts, dtype=float)
        self._write_volts(volts)  # on failure the last written state is kept
        self._last_voltages = volts.copy()

    def _apply_enable(self, on: bool) -> None:
        self._write_enable(on)
        self._enabled = on

    def _zero_outputs_best_effort(self) -> bool:
        try:
            self._apply_volts(np.zeros(2))
            return True
        except Exception as exc:  # noqa: B902 - best effort by contract
            _LOG.error('could not write 0 V to the motor outputs: %s', exc)
            return False

    # ------------------------------------------------------------------ backend hooks
    @abc.abstractmethod
    def _open_io(self) -> None:
        """Create and configure the I/O; on failure release what exists, raise HardwareError."""

    @abc.abstractmethod
    def _start_io(self) -> None:
        """Start the I/O (called once per configure); raise HardwareError."""

    @abc.abstractmethod
    def _read_positions(self) -> Sequence[float]:
        """Return the two motor angles in rad; raise HardwareError."""

    @abc.abstractmethod
    def _write_volts(self, volts: np.ndarray) -> None:
        """Write the already clamped voltages (2,) to both outputs at once; raise HardwareError."""

    @abc.abstractmethod
    def _write_enable(self, on: bool) -> None:
        """Drive the enable line; raise HardwareError."""

    def _pet_watchdog(self) -> None:
        """Reset the hardware watchdog; raise HardwareError once it expired (default: none)."""

    def _watchdog_pet_period(self) -> Optional[float]:
        """Return how often the start-up grace thread pets (s); None: no watchdog armed."""
        return None

    def _prepare_safe_stop(self) -> None:
        """Make the outputs writable for the safe stop (e.g. clear an expired watchdog)."""

    @abc.abstractmethod
    def _close_io(self) -> Optional[bool]:
        """
        Release every I/O resource, attempting each even if one fails; return False on failure.

        Must not raise (the base class logs and continues if it does).
        """


# --------------------------------------------------------------------------- configuration

#: DaqConfig field -> the ROS parameter that holds its rule and default (DAQ_NODE_SPEC and the
#: shared HARDWARE_SPEC); ``timeout`` is the parameter ``daq_timeout``.
DAQ_CONFIG_PARAMETERS = {
    'ao_device': 'ao_device', 'ao_channels': 'ao_channels', 'enable_line': 'enable_line',
    'encoder_device': 'encoder_device', 'encoder_counters': 'encoder_counters',
    'encoder_terminals': 'encoder_terminals', 'pulses_per_rev': 'pulses_per_rev',
    'initial_angle_deg': 'initial_angle_deg', 'volts_per_nm': 'volts_per_nm',
    'voltage_limit': 'voltage_limit', 'encoder_signs': 'encoder_signs', 'timeout': 'daq_timeout',
    'hardware_watchdog_timeout': 'hardware_watchdog_timeout',
}
_DAQ_SPEC = DAQ_NODE_SPEC + HARDWARE_SPEC.select(('volts_per_nm', 'voltage_limit'))
_DAQ_FIELDS = {field: _DAQ_SPEC[name] for field, name in DAQ_CONFIG_PARAMETERS.items()}
_D = {field: param.default for field, param in _DAQ_FIELDS.items()}


@dataclasses.dataclass(frozen=True)
class DaqConfig:
    """
    Every channel parameter of the NI-DAQmx backend; defaults are the thesis rig (App. C).

    Channels are given without their device (``'ao0'``, ``'ctr0'``, ``'PFI0'``); the device
    name is prepended (terminals fully qualified as ``'/Dev2/PFI0'``). Index 0 of every pair is
    motor 1 / ``theta1``, index 1 motor 2 / ``theta2``. Invalid values raise ValueError naming
    the field.
    """

    ao_device: str = _D['ao_device']
    ao_channels: Tuple[str, str] = _D['ao_channels']
    enable_line: str = _D['enable_line']
    encoder_device: str = _D['encoder_device']
    encoder_counters: Tuple[str, str] = _D['encoder_counters']
    encoder_terminals: Tuple[Tuple[str, str], Tuple[str, str]] = rig.ENCODER_TERMINALS
    pulses_per_rev: int = _D['pulses_per_rev']
    initial_angle_deg: float = _D['initial_angle_deg']
    volts_per_nm: float = _D['volts_per_nm']
    voltage_limit: float = _D['voltage_limit']
    encoder_signs: Tuple[int, int] = _D['encoder_signs']
    timeout: float = _D['timeout']  # s, for every read and write call
    hardware_watchdog_timeout: float = _D['hardware_watchdog_timeout']  # s, 0: off

    def __post_init__(self):
        """Validate and normalise every field from the spec; ValueError naming the bad field."""
        values = {field: getattr(self, field) for field in _DAQ_FIELDS}
        values['encoder_terminals'] = _flat_terminals(values['encoder_terminals'])
        out = validate_fields('DaqConfig', _DAQ_FIELDS, values)
        a1, b1, a2, b2 = out['encoder_terminals']
        out['encoder_terminals'] = ((a1, b1), (a2, b2))
        for field, value in out.items():
            object.__setattr__(self, field, value)

    @classmethod
    def from_parameters(cls, values: Mapping[str, Any]) -> 'DaqConfig':
        """Build from the node's parameter values (``daq_timeout`` etc.; others ignored)."""
        return cls(**{field: values[name] for field, name in DAQ_CONFIG_PARAMETERS.items()})

    @classmethod
    def field_names(cls) -> Tuple[str, ...]:
        """Return the names of the configuration fields, in declaration order."""
        return tuple(f.name for f in dataclasses.fields(cls))

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> 'DaqConfig':
        """
        Build a config from a mapping (e.g. ROS parameters); missing keys keep the defaults.

        Sequences may be lists; ``encoder_terminals`` may also be flat
        ``[A1, B1, A2, B2]`` (ROS parameters cannot nest). Unknown keys raise ValueError.
        """
        if not isinstance(values, Mapping):
            raise ValueError(f'DaqConfig.from_dict: expected a mapping, got {values!r}')
        unknown = sorted(set(values) - set(cls.field_names()))
        if unknown:
            raise ValueError(f'DaqConfig: unknown parameter(s) {unknown}; '
                             f'known: {list(cls.field_names())}')
        return cls(**dict(values))

    def to_dict(self) -> dict:
        """Return the config as flat ROS-parameter-friendly values (lists, terminals flat)."""
        out = dataclasses.asdict(self)
        for key, value in out.items():
            if isinstance(value, tuple):
                out[key] = list(value)
        out['encoder_terminals'] = [t for pair in self.encoder_terminals for t in pair]
        return out

    # ------------------------------------------------------------------ physical names
    @property
    def ao_physical_channels(self) -> Tuple[str, str]:
        """Analog output channels, e.g. ``('Dev1/ao0', 'Dev1/ao1')``."""
        return tuple(f'{self.ao_device}/{c}' for c in self.ao_channels)

    @property
    def enable_physical_line(self) -> str:
        """Digital output line of the amplifier enable, e.g. ``'Dev1/port0/line0'``."""
        return f'{self.ao_device}/{self.enable_line}'

    @property
    def encoder_physical_counters(self) -> Tuple[str, str]:
        """Counters of the encoders, e.g. ``('Dev2/ctr0', 'Dev2/ctr1')``."""
        return tuple(f'{self.encoder_device}/{c}' for c in self.encoder_counters)

    @property
    def encoder_terminal_names(self) -> Tuple[Tuple[str, str], Tuple[str, str]]:
        """Fully qualified (A, B) terminals per encoder, e.g. ``('/Dev2/PFI0', '/Dev2/PFI1')``."""
        return tuple(tuple(f'/{self.encoder_device}/{t}' for t in pair)
                     for pair in self.encoder_terminals)


def _flat_terminals(value):
    """Return nested ``((A1, B1), (A2, B2))`` terminals as ``[A1, B1, A2, B2]`` (else as is)."""
    if (isinstance(value, (list, tuple)) and len(value) == 2
            and all(isinstance(p, (list, tuple)) and len(p) == 2 for p in value)):
        return [t for pair in value for t in pair]
    return value


# --------------------------------------------------------------------------- NI-DAQmx backend

class NidaqmxHardware(HardwareInterface):
    """
    The thesis rig through NI-DAQmx: two angular-encoder tasks, one AO task, one DO task.

    Plus, unless ``hardware_watchdog_timeout`` is 0, the AO device's hardware watchdog task
    (``nidaqmx.system.WatchdogTask``): expiration states enable line low (required: configure
    fails with the reason if the device refuses it) and both AO channels 0 V (where the device
    supports AO expiration states; otherwise a warning in the log and in `watchdog_status`).
    ``nidaqmx_module`` is the ``nidaqmx`` package (imported on `configure` when None); tests
    pass a stand-in whose ``Task`` and ``system.WatchdogTask`` are autospecs of the real ones.
    """

    def __init__(self, config: Optional[DaqConfig] = None, nidaqmx_module=None):
        """Keep the config (default: the thesis rig); nothing is opened before `configure`."""
        self.config = config if config is not None else DaqConfig()
        if not isinstance(self.config, DaqConfig):
            raise TypeError(f'config must be a DaqConfig, got {type(config).__name__}')
        super().__init__(self.config.volts_per_nm, self.config.voltage_limit)
        self._nidaqmx = nidaqmx_module
        self._encoder_tasks = []
        self._ao_task = None
        self._do_task = None
        self._watchdog = None
        self._watchdog_ao = False
        self._watchdog_expired = False
        self._watchdog_note = 'not configured'

    @property
    def watchdog_status(self) -> str:
        """One line on the hardware watchdog: what it forces on expiry, or the warning."""
        return self._watchdog_note

    @property
    def watchdog_protects_ao(self) -> bool:
        """Whether the armed watchdog also sets the AO channels to 0 V on expiry."""
        return self._watchdog is not None and self._watchdog_ao

    # ------------------------------------------------------------------ helpers
    def _module(self):
        if self._nidaqmx is None:
            try:
                import nidaqmx
                import nidaqmx.constants  # noqa: F401
                import nidaqmx.errors  # noqa: F401
                import nidaqmx.system  # noqa: F401
            except ImportError as exc:
                raise HardwareError(f'the nidaqmx Python package is not installed ({exc}); '
                                    f'{FAKE_HARDWARE_HINT}') from exc
            self._nidaqmx = nidaqmx
        return self._nidaqmx

    def _errors(self):
        return self._module().errors.Error

    def _all_tasks(self):
        return [t for t in [self._ao_task, self._do_task, *self._encoder_tasks] if t is not None]

    # ------------------------------------------------------------------ hooks
    def _open_io(self) -> None:
        nidaqmx = self._module()
        constants = nidaqmx.constants
        cfg = self.config
        try:
            for counter, (term_a, term_b) in zip(cfg.encoder_physical_counters,
                                                 cfg.encoder_terminal_names):
                task = nidaqmx.Task()
                self._encoder_tasks.append(task)
                channel = task.ci_channels.add_ci_ang_encoder_chan(
                    counter=counter,
                    decoding_type=constants.EncoderType.X_4,
                    units=constants.AngleUnits.DEGREES,
                    pulses_per_rev=cfg.pulses_per_rev,
                    initial_angle=cfg.initial_angle_deg)
                channel.ci_encoder_a_input_term = term_a
                channel.ci_encoder_b_input_term = term_b
            self._ao_task = nidaqmx.Task()
            for physical_channel in cfg.ao_physical_channels:
                self._ao_task.ao_channels.add_ao_voltage_chan(
                    physical_channel=physical_channel,
                    min_val=-cfg.voltage_limit,
                    max_val=cfg.voltage_limit)
            self._do_task = nidaqmx.Task()
            self._do_task.do_channels.add_do_chan(
                lines=cfg.enable_physical_line,
                line_grouping=constants.LineGrouping.CHAN_PER_LINE)
        except nidaqmx.errors.Error as exc:
            self._close_tasks()
            devices = ', '.join(sorted({cfg.ao_device, cfg.encoder_device}))
            raise HardwareError(
                f'NI-DAQmx driver or DAQ device not available: {FAKE_HARDWARE_HINT}, or check '
                f'the NI-DAQmx installation and devices {devices} ({one_line(exc)})') from exc
        except BaseException:
            self._close_tasks()
            raise
        try:
            self._open_watchdog()
        except BaseException:
            self._close_tasks()
            raise

    def _open_watchdog(self) -> None:
        """Create the watchdog task and its expiration states (not started); HardwareError."""
        nidaqmx = self._module()
        cfg = self.config
        timeout = cfg.hardware_watchdog_timeout
        self._watchdog_expired = False
        self._watchdog_ao = False
        device, line = cfg.ao_device, cfg.enable_physical_line
        outputs = ' and '.join(cfg.ao_physical_channels)
        if timeout == 0.0:
            self._watchdog_note = (
                'OFF (hardware_watchdog_timeout 0): a killed or hung loop process leaves the '
                f'last voltage on {outputs} and the enable line {line} high')
            _LOG.warning('hardware watchdog %s', self._watchdog_note)
            return
        system, constants = nidaqmx.system, nidaqmx.constants
        hint = ('set hardware_watchdog_timeout: 0 to run without it (a killed or hung loop '
                'process then leaves the last voltage and the enable line high)')
        try:
            self._watchdog = system.WatchdogTask(device_name=device, timeout=timeout)
        except nidaqmx.errors.Error as exc:
            raise HardwareError(f'the hardware watchdog of {device} could not be created '
                                f'({one_line(exc)}); {hint}') from exc
        try:
            self._watchdog.cfg_watchdog_do_expir_states([system.DOExpirationState(
                physical_channel=line, expiration_state=constants.Level.LOW)])
        except nidaqmx.errors.Error as exc:
            raise HardwareError(f'the hardware watchdog of {device} cannot drive the enable '
                                f'line {line} low on expiry ({one_line(exc)}); {hint}') from exc
        try:
            self._watchdog.cfg_watchdog_ao_expir_states([
                system.AOExpirationState(physical_channel=channel, expiration_state=0.0,
                                         output_type=constants.WatchdogAOExpirState.VOLTAGE)
                for channel in cfg.ao_physical_channels])
            self._watchdog_ao = True
            self._watchdog_note = (f'armed on {device}: {timeout:g} s without a pet -> enable '
                                   f'line {line} low and {outputs} 0 V')
        except nidaqmx.errors.Error as exc:
            self._watchdog_note = (
                f'armed on {device} for the enable line only: {timeout:g} s without a pet -> '
                f'{line} low (the amplifiers off), but {device} has no AO expiration states '
                f'({one_line(exc)}), so {outputs} keep their last voltage')
            _LOG.warning('hardware watchdog %s', self._watchdog_note)

    def _start_io(self) -> None:
        try:
            if self._watchdog is not None:  # first: a device refuses it once others reserved
                self._watchdog.start()
            for task in self._all_tasks():
                task.start()
        except self._errors() as exc:
            raise HardwareError(f'starting the DAQ tasks failed: {one_line(exc)}') from exc

    def _expired_message(self) -> str:
        cfg = self.config
        zeroed = ' and 0 V on the motor outputs' if self._watchdog_ao else ''
        return (f'the hardware watchdog of {cfg.ao_device} expired: the loop did not pet it '
                f'for {cfg.hardware_watchdog_timeout:g} s (stopped, hung or too slow); the '
                f'device forced enable low{zeroed}')

    def _watchdog_pet_period(self) -> Optional[float]:
        if self._watchdog is None:
            return None
        return self.config.hardware_watchdog_timeout / 4.0

    def _pet_watchdog(self) -> None:
        watchdog = self._watchdog
        if watchdog is None or not self._started:
            return
        try:
            if watchdog.expired:
                self._watchdog_expired = True
            else:
                watchdog.reset_timer()
        except self._errors() as exc:
            raise HardwareError(f'petting the hardware watchdog failed: {one_line(exc)}') from exc
        if self._watchdog_expired:
            raise HardwareError(self._expired_message())

    def _prepare_safe_stop(self) -> None:
        watchdog = self._watchdog
        if watchdog is None or not self._started:
            return
        try:
            expired = self._watchdog_expired or watchdog.expired
            if expired:
                watchdog.clear_expiration()  # the outputs stay safe until written (0 V, low)
                self._watchdog_expired = False
                _LOG.warning('cleared the expired hardware watchdog to write 0 V, enable low')
        except self._errors() as exc:
            raise HardwareError('could not clear the expired hardware watchdog: '
                                f'{one_line(exc)}') from exc

    def _read_positions(self) -> np.ndarray:
        cfg = self.config
        try:
            raw = [task.read(timeout=cfg.timeout) for task in self._encoder_tasks]
        except self._errors() as exc:
            raise HardwareError(f'reading the encoders failed: {one_line(exc)}') from exc
        return np.array([encoder_angle(deg, sign, cfg.initial_angle_deg)
                         for deg, sign in zip(raw, cfg.encoder_signs)])

    def _write_volts(self, volts: np.ndarray) -> None:
        try:
            self._ao_task.write([float(v) for v in volts], auto_start=True,
                                timeout=self.config.timeout)
        except self._errors() as exc:
            raise HardwareError(f'writing the motor voltages failed: {one_line(exc)}') from exc

    def _write_enable(self, on: bool) -> None:
        try:
            self._do_task.write(bool(on), auto_start=True, timeout=self.config.timeout)
        except self._errors() as exc:
            raise HardwareError(f'writing the enable line failed: {one_line(exc)}') from exc

    def _close_io(self) -> bool:
        return self._close_tasks()

    def _close_tasks(self) -> bool:
        """Close every task (watchdog, AO, DO, encoders), each attempted; True if all closed."""
        ok = True
        watchdog, self._watchdog = self._watchdog, None
        for task in [t for t in (watchdog,) if t is not None] + self._all_tasks():
            try:
                task.close()
            except Exception as exc:  # noqa: B902 - attempt every task
                _LOG.error('closing a DAQ task failed: %s', one_line(exc))
                ok = False
        self._encoder_tasks = []
        self._ao_task = None
        self._do_task = None
        return ok
