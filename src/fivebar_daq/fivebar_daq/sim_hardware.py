"""
Simulated rig: the `HardwareInterface` backend of the fake-hardware node.

`SimulatedHardware` wraps a `FiveBarPlant` and models what lies between the control software
and the mechanism on the thesis rig (App. C):

* the DAQ analog outputs and the torque-mode amplifiers: the base class clamps the voltage to
  ±9.5 V; the motor torque is volts / 91.35 (N·m) while the enable line is high and zero while
  it is low, whatever the voltage;
* optionally, an output delay of ``io_delay`` I/O periods between writing a voltage and the
  amplifier applying it (the enable line acts at once; dropping it also flushes the delay line,
  so a stop is never undone by a stale command);
* the angular encoders: X4 counters of ``counts_per_rev`` = 4 × 9750 counts per revolution
  that start at the initial angle (90°) when the I/O starts, wherever the mechanism really is,
  plus optional Gaussian noise (seeded).

Time, ``clock='lockstep'`` (the default, for offline studies and tests): every
`read_positions` first advances the plant by one I/O period ``period`` = 1 / ``rate_hz`` with
the torque of the zero-order hold, then samples the encoders. The simulation is deterministic
for a given seed and call sequence and never depends on the wall clock.

``clock='realtime'`` (what ``fake_hardware_node`` uses): every read advances the plant by the
monotonic time elapsed since the previous read (at most ``max_step`` s), like the real
mechanism, which keeps moving while a late I/O cycle is waited for. Overruns and jitter of the
loop then look to the controller exactly as on the rig, with the joint-state stamps (wall
clock) and the simulated motion in step; ``period`` is None, so the I/O loop differentiates
positions with its own measured dt.

Where the device lives, ``device`` (parameter ``sim_device``): ``'inprocess'`` (the default) is
this class, the plant inside the process that drives it, so it dies with it. ``'process'``:
``SimulatedHardware(config)`` returns a :class:`fivebar_daq.sim_device.SimDeviceHardware`
instead (the loop and the node keep naming one factory), the client of a device process of its
own that holds the plant, the held outputs, the enable line and the hardware watchdog
(``hardware_watchdog_timeout``), and outlives its client like the real DAQ.

Wiring faults (parameters ``fault.*``, fields ``fault_*``; all off by default), simulated
between the node's view and the plant so that commissioning can be tested: an encoder that
counts backwards (``fault_encoder_sign``), the two outputs reaching each other's amplifier
(``fault_swap_outputs``), a dead encoder (``fault_dead_encoder``: no counts), a dead amplifier
(``fault_dead_amplifier``: no torque) and a motor wired backwards (``fault_motor_reversed``).
The node still reports the torque it wrote (what it believes it applied), as on the rig.
:func:`faulted_volts` and :func:`faulted_travel` are the two transforms (the device process's
client applies the same ones).
"""

from collections import deque
from dataclasses import dataclass, field, fields
import math
import os
import random
import time
from typing import Any, Mapping, Optional, Tuple

from fivebar_dynamics.plant import FiveBarPlant, PlantParams, PlantState
from fivebar_dynamics.sensing import quantize
from fivebar_kinematics import rig
from fivebar_kinematics.geometry import FiveBarGeometry
from fivebar_kinematics.params import geometry_from, HARDWARE_SPEC
import numpy as np

from .hardware import HardwareError, HardwareInterface
from .params import (ENCODER_SPEC, FAULT_SPEC, LOOP_SPEC, SIM_CONFIG_SPEC, SIM_DEVICE_SPEC,
                     validate_fields)

#: The node process's default device name (sim_device_name empty): one device per node.
DEFAULT_DEVICE_PREFIX = 'fivebar_simdev_'


#: Accepted values of SimulatedHardwareConfig.clock.
CLOCKS = SIM_DEVICE_SPEC['sim_clock'].choices

#: SimulatedHardwareConfig field -> the parameter that holds its rule (and default, but for
#: ``clock``: the library steps in lock-step unless told otherwise, the node in real time).
_FIELDS = {
    'rate_hz': LOOP_SPEC['rate_hz'],
    'io_delay': SIM_DEVICE_SPEC['io_delay'],
    'position_noise': SIM_DEVICE_SPEC['noise'],
    'seed': SIM_DEVICE_SPEC['seed'],
    'initial_angles': SIM_DEVICE_SPEC['initial_angles'],
    'initial_angle_deg': ENCODER_SPEC['initial_angle_deg'],
    'counts_per_rev': SIM_CONFIG_SPEC['counts_per_rev'],
    'quantize': SIM_DEVICE_SPEC['quantize'],
    'volts_per_nm': HARDWARE_SPEC['volts_per_nm'],
    'voltage_limit': HARDWARE_SPEC['voltage_limit'],
    'reset_on_configure': SIM_CONFIG_SPEC['reset_on_configure'],
    'clock': SIM_DEVICE_SPEC['sim_clock'],
    'max_step': SIM_CONFIG_SPEC['max_step'],
    'device': SIM_DEVICE_SPEC['sim_device'],
    'device_name': SIM_DEVICE_SPEC['sim_device_name'],
    'device_timeout': SIM_DEVICE_SPEC['sim_device_timeout'],
    'device_rate_hz': SIM_DEVICE_SPEC['sim_device_rate_hz'],
    'hardware_watchdog_timeout': SIM_DEVICE_SPEC['hardware_watchdog_timeout'],
    'fault_encoder_sign': FAULT_SPEC['fault.encoder_sign'],
    'fault_swap_outputs': FAULT_SPEC['fault.swap_outputs'],
    'fault_dead_encoder': FAULT_SPEC['fault.dead_encoder'],
    'fault_dead_amplifier': FAULT_SPEC['fault.dead_amplifier'],
    'fault_motor_reversed': FAULT_SPEC['fault.motor_reversed'],
}
_D = {name: param.default for name, param in _FIELDS.items()}


@dataclass(frozen=True)
class SimulatedHardwareConfig:
    """
    Every knob of the simulated rig; invalid values raise ValueError naming the field.

    The rules and defaults are the parameters' of :mod:`fivebar_daq.params` (``clock``'s default
    excepted: 'lockstep' here, 'realtime' in fake_hardware_node).

    rate_hz (Hz): I/O rate; each `read_positions` advances the plant by 1 / rate_hz.
    io_delay (I/O periods, integer >= 0): delay from a voltage write to the amplifier output.
    position_noise (rad): standard deviation of Gaussian noise on each encoder reading.
    seed: seeds the encoder noise and the plant's torque noise.
    initial_angles (rad): where the mechanism really is when the I/O is configured.
    initial_angle_deg (deg): what the encoder counters read at start (the thesis' 90°).
    counts_per_rev: encoder counts per revolution after X4 decoding (4 × 9750).
    quantize: report whole encoder counts (True, like the rig) or the exact angle.
    volts_per_nm (V per N·m), voltage_limit (V): the amplifier gain and the output clamp.
    reset_on_configure: put the plant back at ``initial_angles`` at rest on every
    `configure` (the operator places the device by hand before each run).
    plant: `PlantParams`; geometry: `FiveBarGeometry` (joint limits are the hard stops).
    clock: 'lockstep' (advance one period per read) or 'realtime' (advance by the elapsed
    monotonic time, at most ``max_step`` s per read); see the module docstring.
    device: 'inprocess' (this class) or 'process' (a device process of its own,
    :mod:`fivebar_daq.sim_device`; needs clock 'realtime'); device_name: its shared-memory
    name ('' : one per process that builds the backend); device_timeout (s): the device exits
    when no client has been connected for this long; device_rate_hz: its step rate;
    hardware_watchdog_timeout (s, 0 off): the device's emulated hardware watchdog.
    fault_encoder_sign (±1 per joint), fault_swap_outputs, fault_dead_encoder (-1 none, or
    the joint), fault_dead_amplifier (-1 none, or the motor), fault_motor_reversed (per motor):
    simulated wiring faults (module text).
    """

    rate_hz: float = _D['rate_hz']
    io_delay: int = _D['io_delay']
    position_noise: float = _D['position_noise']
    seed: int = _D['seed']
    initial_angles: Tuple[float, float] = _D['initial_angles']
    initial_angle_deg: float = _D['initial_angle_deg']
    counts_per_rev: int = _D['counts_per_rev']
    quantize: bool = _D['quantize']
    volts_per_nm: float = _D['volts_per_nm']
    voltage_limit: float = _D['voltage_limit']
    reset_on_configure: bool = _D['reset_on_configure']
    clock: str = 'lockstep'
    max_step: float = _D['max_step']
    device: str = _D['device']
    device_name: str = _D['device_name']
    device_timeout: float = _D['device_timeout']
    device_rate_hz: float = _D['device_rate_hz']
    hardware_watchdog_timeout: float = _D['hardware_watchdog_timeout']
    fault_encoder_sign: Tuple[int, int] = _D['fault_encoder_sign']
    fault_swap_outputs: bool = _D['fault_swap_outputs']
    fault_dead_encoder: int = _D['fault_dead_encoder']
    fault_dead_amplifier: int = _D['fault_dead_amplifier']
    fault_motor_reversed: Tuple[bool, bool] = _D['fault_motor_reversed']
    plant: PlantParams = field(default_factory=PlantParams)
    geometry: FiveBarGeometry = field(default_factory=FiveBarGeometry)

    def __post_init__(self):
        """Validate and normalise every field from the spec; ValueError naming the bad one."""
        out = validate_fields('SimulatedHardwareConfig', _FIELDS,
                              {name: getattr(self, name) for name in _FIELDS})
        for name, value in out.items():
            object.__setattr__(self, name, value)
        if not isinstance(self.plant, PlantParams):
            raise ValueError('SimulatedHardwareConfig.plant: expected PlantParams, got '
                             f'{type(self.plant).__name__}')
        if not isinstance(self.geometry, FiveBarGeometry):
            raise ValueError('SimulatedHardwareConfig.geometry: expected FiveBarGeometry, got '
                             f'{type(self.geometry).__name__}')
        if self.device == 'process' and self.clock != 'realtime':
            raise ValueError("SimulatedHardwareConfig.clock must be 'realtime' with device "
                             "'process' (the device runs the plant on its own clock)")

    @property
    def faulty(self) -> bool:
        """Return True when any simulated wiring fault is on."""
        return (self.fault_encoder_sign != (1, 1) or self.fault_swap_outputs
                or self.fault_dead_encoder >= 0 or self.fault_dead_amplifier >= 0
                or any(self.fault_motor_reversed))

    @property
    def period(self) -> float:
        """Return the I/O period in seconds."""
        return 1.0 / self.rate_hz

    @property
    def resolution(self) -> float:
        """Return the encoder resolution in rad per count, 2π / counts_per_rev."""
        return 2.0 * math.pi / self.counts_per_rev

    @classmethod
    def own_field_names(cls) -> Tuple[str, ...]:
        """Return the names of the scalar fields (everything but ``plant`` and ``geometry``)."""
        return tuple(f.name for f in fields(cls) if f.name not in ('plant', 'geometry'))

    @classmethod
    def from_dict(cls, values: Mapping[str, Any],
                  geometry: Optional[FiveBarGeometry] = None) -> 'SimulatedHardwareConfig':
        """
        Build from one flat mapping of config and `PlantParams` keys (e.g. ROS parameters).

        Keys that are neither raise ValueError; missing keys keep their defaults.
        """
        own = set(cls.own_field_names())
        plant_keys = set(PlantParams.field_names())
        unknown = sorted(set(values) - own - plant_keys)
        if unknown:
            raise ValueError(f'SimulatedHardwareConfig: unknown parameter(s) {unknown}')
        kwargs = {k: v for k, v in values.items() if k in own}
        plant = PlantParams.from_dict({k: v for k, v in values.items() if k in plant_keys})
        return cls(plant=plant, geometry=geometry or FiveBarGeometry(), **kwargs)

    @classmethod
    def from_parameters(cls, values: Mapping[str, Any]) -> 'SimulatedHardwareConfig':
        """
        Build from fake_hardware_node's parameter values (its spec plus the rig spec).

        ``plant.*`` become the `PlantParams`, the rig's geometry the mechanism's, and the
        encoders count 4 × ``pulses_per_rev`` per revolution (X4), from ``initial_angle_deg``.
        An empty ``sim_device_name`` becomes ``fivebar_simdev_<pid>`` of the calling process
        (the node), so every loop process of one node reconnects to the same device.
        """
        plant = PlantParams.from_dict({name[len('plant.'):]: value
                                       for name, value in values.items()
                                       if name.startswith('plant.')})
        return cls(rate_hz=values['rate_hz'], io_delay=values['io_delay'],
                   position_noise=values['noise'], seed=values['seed'],
                   initial_angles=values['initial_angles'],
                   initial_angle_deg=values['initial_angle_deg'],
                   counts_per_rev=4 * values['pulses_per_rev'], quantize=values['quantize'],
                   volts_per_nm=values['volts_per_nm'], voltage_limit=values['voltage_limit'],
                   clock=values['sim_clock'], plant=plant,
                   geometry=geometry_from(values), device=values['sim_device'],
                   device_name=(values['sim_device_name']
                                or f'{DEFAULT_DEVICE_PREFIX}{os.getpid()}'),
                   device_timeout=values['sim_device_timeout'],
                   device_rate_hz=values['sim_device_rate_hz'],
                   hardware_watchdog_timeout=values['hardware_watchdog_timeout'],
                   **{name: values.get(param.name, param.default)
                      for name, param in _FIELDS.items() if name.startswith('fault_')})


def faulted_volts(config: SimulatedHardwareConfig, volts) -> Tuple[float, float]:
    """
    Return the voltages the two amplifiers get for the node's ``volts`` (channel 0, 1).

    With no fault that is ``volts``; ``fault_swap_outputs`` exchanges them, a dead amplifier
    gets 0 V and a motor wired backwards the opposite voltage (its torque acts the other way).
    """
    v0, v1 = float(volts[0]), float(volts[1])
    if config.fault_swap_outputs:
        v0, v1 = v1, v0
    out = [v0, v1]
    for k in range(2):
        if config.fault_dead_amplifier == k:
            out[k] = 0.0
        elif config.fault_motor_reversed[k]:
            out[k] = -out[k]
    return out[0], out[1]


def faulted_travel(config: SimulatedHardwareConfig, joint: int, travel: float) -> float:
    """
    Return what encoder ``joint`` counts (rad from its start) when the joint moved ``travel``.

    A dead encoder counts nothing; one that counts backwards gives ``-travel``.
    """
    if config.fault_dead_encoder == joint:
        return 0.0
    return travel * config.fault_encoder_sign[joint]


def _merged_config(config, overrides) -> 'SimulatedHardwareConfig':
    """Return ``config`` (default: the thesis rig) with ``overrides`` applied."""
    if config is None:
        return SimulatedHardwareConfig(**overrides)
    if overrides:
        if not isinstance(config, SimulatedHardwareConfig):
            raise TypeError(f'config must be a SimulatedHardwareConfig, got '
                            f'{type(config).__name__}')
        values = {f.name: getattr(config, f.name) for f in fields(config)}
        values.update(overrides)
        return SimulatedHardwareConfig(**values)
    return config


class SimulatedHardware(HardwareInterface):
    """
    The thesis rig in simulation, behind the same interface as `NidaqmxHardware`.

    With ``device='process'`` the constructor returns a
    :class:`fivebar_daq.sim_device.SimDeviceHardware` for the same config instead.
    """

    def __new__(cls, config: Optional[SimulatedHardwareConfig] = None, **overrides):
        """Return a SimDeviceHardware for ``device='process'``, else a new instance."""
        if cls is SimulatedHardware:
            merged = _merged_config(config, overrides)
            if isinstance(merged, SimulatedHardwareConfig) and merged.device == 'process':
                from .sim_device import SimDeviceHardware
                return SimDeviceHardware(merged)
        return super().__new__(cls)

    def __init__(self, config: Optional[SimulatedHardwareConfig] = None, **overrides):
        """
        Use ``config`` (default: the thesis rig) with any field replaced by ``overrides``.

        E.g. ``SimulatedHardware(io_delay=1, position_noise=1e-4, seed=3)``. Nothing runs
        before `configure`.
        """
        config = _merged_config(config, overrides)
        if not isinstance(config, SimulatedHardwareConfig):
            raise TypeError(f'config must be a SimulatedHardwareConfig, got '
                            f'{type(config).__name__}')
        super().__init__(config.volts_per_nm, config.voltage_limit)
        self.config = config
        self._period = config.period
        self._realtime = config.clock == 'realtime'
        self._last_read = None
        self._plant = FiveBarPlant(config.plant, config.geometry, seed=config.seed)
        self._plant.reset(config.initial_angles)
        self._noise_rng = random.Random(config.seed)
        self._volts = (0.0, 0.0)
        self._amp_enabled = False
        self._delay_line = deque()
        self._origin = np.array(config.initial_angles)
        self._reads = 0
        self._reset_delay_line()

    # ------------------------------------------------------------------ simulation access
    @property
    def plant(self) -> FiveBarPlant:
        """Return the wrapped `FiveBarPlant`; for tests and studies, mutate only while idle."""
        return self._plant

    @property
    def period(self) -> Optional[float]:
        """
        Return how far each `read_positions` advances the plant (s), the I/O period.

        None with ``clock='realtime'``: each read then advances by the elapsed time.
        """
        return None if self._realtime else self._period

    @period.setter
    def period(self, value: float) -> None:
        value = float(value)
        if not math.isfinite(value) or value <= 0.0:
            raise ValueError(f'period must be finite and > 0 s, got {value!r}')
        with self._lock:
            self._period = value

    @property
    def reads(self) -> int:
        """Return the number of `read_positions` calls (I/O periods simulated) since `start`."""
        return self._reads

    @property
    def applied_torque(self) -> np.ndarray:
        """Return the torque (2,) N·m driving the plant now (after the delay and the enable)."""
        return self._plant.torque

    def set_external_force(self, fx: float, fy: float) -> None:
        """Apply a force (N, base frame) at the end-effector from now on (a simulated hand)."""
        with self._lock:
            self._plant.set_external_force(fx, fy)

    def true_state(self) -> PlantState:
        """Return the exact plant state (q rad, qd rad/s, t s), unquantized and noise-free."""
        with self._lock:
            return self._plant.state

    # ------------------------------------------------------------------ backend hooks
    def _reset_delay_line(self):
        self._delay_line = deque([(0.0, 0.0)] * self.config.io_delay,
                                 maxlen=self.config.io_delay + 1)

    def _open_io(self) -> None:
        if self.config.reset_on_configure:
            self._plant.reset(self.config.initial_angles)
        self._volts = (0.0, 0.0)
        self._amp_enabled = False
        self._reset_delay_line()
        self._plant.set_torque((0.0, 0.0))

    def _start_io(self) -> None:
        # The counters start at the initial angle wherever the mechanism is.
        self._origin = self._plant.state.q
        self._reads = 0
        self._last_read = None

    def _read_positions(self):
        self._delay_line.append(self._volts)
        volts = self._delay_line[0]
        if self._amp_enabled:
            torque = rig.volts_to_torque(volts, self._volts_per_nm)
        else:
            torque = (0.0, 0.0)
        plant = self._plant
        plant.set_torque(torque)
        step = self._period
        if self._realtime:
            now = time.monotonic()
            if self._last_read is not None:
                step = min(now - self._last_read, self.config.max_step)
            self._last_read = now
        try:
            plant.advance(step)
        except Exception as exc:  # noqa: B902 - report any simulation failure as I/O failure
            raise HardwareError(f'the simulated plant failed: {exc}') from exc
        self._reads += 1
        q = plant.state.q
        cfg = self.config
        start = math.radians(cfg.initial_angle_deg)
        out = np.empty(2)
        res = cfg.resolution
        noise = cfg.position_noise
        faulty = cfg.faulty
        for j in range(2):
            travel = q[j] - self._origin[j]
            if faulty:
                travel = faulted_travel(cfg, j, travel)
            if cfg.quantize:
                travel = quantize(travel, res)
            out[j] = start + travel
            if noise:
                out[j] += self._noise_rng.gauss(0.0, noise)
        return out

    def _write_volts(self, volts: np.ndarray) -> None:
        if self.config.faulty:
            self._volts = faulted_volts(self.config, volts)
        else:
            self._volts = (float(volts[0]), float(volts[1]))

    def _write_enable(self, on: bool) -> None:
        self._amp_enabled = bool(on)
        if not on:
            # the amplifier output drops at once; a stale delayed command must not come back
            self._reset_delay_line()
            self._plant.set_torque((0.0, 0.0))

    def _close_io(self) -> bool:
        self._plant.set_torque((0.0, 0.0))
        return True
