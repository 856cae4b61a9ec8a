"""
Parameter specs of the DAQ nodes (hardware core, no rclpy).

The full spec of each node is :data:`fivebar_kinematics.params.RIG_SPEC` (the shared rig
values: geometry, ``volts_per_nm``, ``voltage_limit``, ``torque_limit``; set for every node by
``fivebar_kinematics/config/rig.yaml``) plus the node-specific spec here:

* ``daq_node``: :data:`DAQ_NODE_SPEC` = the I/O loop (:data:`LOOP_SPEC`) and the NI-DAQmx
  channels and encoders;
* ``fake_hardware_node``: :data:`FAKE_HARDWARE_SPEC` = the I/O loop, the encoder model
  (:data:`ENCODER_SPEC`), the simulated device (:data:`SIM_DEVICE_SPEC`) and the plant
  (``plant.*``, :data:`fivebar_dynamics.params.PLANT_SPEC`).

``config/daq.yaml`` and ``config/fake_hardware.yaml`` are ``<SPEC>.yaml(<HEADER>)`` of these.
The backends' configurations (:class:`~fivebar_daq.hardware.DaqConfig`,
:class:`~fivebar_daq.sim_hardware.SimulatedHardwareConfig`) validate their fields with the same
:class:`~fivebar_parameters.spec.Param` objects (:func:`validate_fields`), so a rule and a
default are written once. Everything but ``diagnostics_period`` and ``torque_limit`` is read on
configure (the node refuses a change while configured: deactivate and clean up first).
"""

from dataclasses import replace
import math
from typing import Any, Dict, Mapping

from fivebar_dynamics.params import PLANT_SPEC
from fivebar_kinematics import rig
from fivebar_parameters.spec import Param, ParameterError, Spec

#: Highest loop rate accepted (Hz).
MAX_RATE_HZ = 5000.0


def _read_on_configure(param: Param) -> Param:
    """Return ``param`` with '(read on configure)' at the end of its description."""
    return replace(param, description=param.description + ' (read on configure)')


def _on_configure(spec: Spec) -> Spec:
    """Return ``spec`` with '(read on configure)' in every description."""
    return Spec(tuple(_read_on_configure(p) for p in spec), spec.checks)


def _name(value: str) -> None:
    if not value.strip() or value != value.strip():
        raise ValueError(f'expected a non-empty name without surrounding spaces, got {value!r}')


def _device(value: str) -> None:
    _name(value)
    if '/' in value:
        raise ValueError(f"{value!r} must not contain '/' (the device name is added "
                         'separately)')


def _line(value: str) -> None:
    _name(value)
    if value.startswith('/'):
        raise ValueError(f"{value!r} must not start with '/' (the device name is added "
                         'separately)')


def _distinct_names(values) -> None:
    for v in values:
        _device(v)
    if len(set(values)) != len(values):
        raise ValueError(f'names must be distinct, got {list(values)}')


def _signs(values) -> None:
    if any(v not in (1, -1) for v in values):
        raise ValueError(f'each sign must be +1 or -1, got {list(values)}')


#: Wait strategies of the real-time loop process.
WAIT_STRATEGIES = ('sleep_spin', 'busy')

#: The real-time loop process (fivebar_daq.rt_loop), beyond the rate, timeout and priority.
RT_LOOP_SPEC = Spec((
    Param('heartbeat_timeout', 0.2, 'the loop process writes 0 V and drops enable when the '
          "node's heartbeat in shared memory is older than this (node dead or hung) (read on "
          'configure)', unit='s', min=0.005, max=2.0),
    Param('wait_strategy', 'sleep_spin', 'how the loop waits for its next deadline: '
          'sleep_spin (sleep until spin_us before it, then spin: the default; on a '
          'PREEMPT_RT kernel spin_us can be small) or busy (spin all the idle time: a whole '
          'core, SCHED_OTHER; the lowest jitter on a quiet machine, the worst under load) '
          '(read on configure)', choices=WAIT_STRATEGIES),
    Param('spin_us', 200.0, 'sleep_spin: spin this long before each deadline (read on '
          'configure)', unit='us', min=0.0, max=5000.0),
    Param('cpu', -1, 'pin the loop process to this CPU; -1: no pinning (read on configure)',
          min=-1, max=1023),
    Param('loop_report_file', '', 'the loop process writes a JSON report of how it ended '
          '(state, reason, outputs at exit, counters) to this path; empty: none (read on '
          'configure)'),
))

#: The I/O loop, common to both nodes.
LOOP_SPEC = Spec((
    Param('io_process', True, 'run the I/O cycle (read, limits, watchdog, write) in a '
          'real-time process of its own that owns the hardware and talks to the node through '
          'shared memory (fivebar_daq.rt_loop); false: an I/O thread in the node process '
          '(shares the GIL with the executor: for tests with an in-process backend)',
          read_only=True),
    _read_on_configure(Param('publish_rate_hz', 0.0, 'rate of /joint_states; 0: every loop '
                             'sample (the loop rate), else every n-th sample with n = '
                             'round(rate_hz / publish_rate_hz) (io_process only)', unit='Hz',
                             min=0.0, max=MAX_RATE_HZ)),
    Param('autostart', True, 'walk the node to active at start-up (configure, activate); '
          'the process exits 1 if that fails', read_only=True),
    Param('events_executor', False, "spin rclpy's experimental C++ EventsExecutor instead of "
          'the SingleThreadedExecutor (opt-in)', read_only=True),
    _read_on_configure(Param('rate_hz', float(rig.RATE_HZ), 'I/O loop rate', unit='Hz',
                             min=1.0, max=MAX_RATE_HZ)),
    _read_on_configure(Param('command_timeout', 0.05, 'watchdog: the output goes to 0 V when '
                             'no valid effort command arrived for this long', unit='s',
                             min=0.001, max=1.0)),
    _read_on_configure(Param('velocity_filter_cutoff_hz', 20.0, 'cutoff of the first-order '
                             'low-pass on the finite-difference velocity', unit='Hz',
                             min=0.1, max=1000.0)),
    Param('diagnostics_period', 1.0, 'period of /diagnostics (changeable at runtime)',
          unit='s', min=0.05, max=60.0),
    _read_on_configure(Param('realtime_priority', 50, 'SCHED_FIFO priority of the I/O loop '
                             '(as ros2_control; falls back with a warning without '
                             'CAP_SYS_NICE / rtprio); 0: normal scheduling', min=0, max=99)),
)) + RT_LOOP_SPEC


def _watchdog_timeout(value: float) -> None:
    if 0.0 < value < 0.001:
        raise ValueError(f'must be 0 (off) or at least 0.001 s, got {value:g}')


def _check_watchdog_rate(values: Mapping[str, Any]) -> None:
    """Refuse a hardware watchdog shorter than two loop periods (it would expire at once)."""
    timeout = values.get('hardware_watchdog_timeout')
    rate = values.get('rate_hz')
    if timeout is None or rate is None or timeout == 0.0:
        return
    if timeout < 2.0 / rate:
        raise ValueError(f'hardware_watchdog_timeout {timeout:g} s must be 0 (off) or at least '
                         f'two loop periods ({2.0 / rate:g} s at rate_hz {rate:g})')


#: The DAQ's hardware watchdog (NI-DAQmx WatchdogTask; emulated by the simulated device).
HARDWARE_WATCHDOG = _read_on_configure(Param(
    'hardware_watchdog_timeout', 0.1, "the DAQ device's hardware watchdog: the device drops "
    'the enable line, and sets the motor outputs to 0 V where it supports that, when the loop '
    'has not petted it for this long (the loop process killed or hung; the loop pets it every '
    'cycle and faults once it expired); 0: off, with a warning', unit='s', min=0.0, max=10.0,
    validator=_watchdog_timeout))

#: The cross check of the watchdog against the loop rate (both nodes).
WATCHDOG_CHECKS = Spec((), (_check_watchdog_rate,))

_PULSES_PER_REV = Param('pulses_per_rev', rig.PULSES_PER_REV, 'encoder pulses per revolution '
                        '(X4 decoding: 4 counts per pulse)', min=1, max=10_000_000)
_INITIAL_ANGLE_DEG = Param('initial_angle_deg', rig.INITIAL_ANGLE_DEG, 'what the encoder '
                           'counters read at start (the device is placed there by hand)',
                           unit='deg', min=-360.0, max=360.0)

#: The encoder model, common to both nodes (the simulated encoders count like the real ones).
ENCODER_SPEC = _on_configure(Spec((_PULSES_PER_REV, _INITIAL_ANGLE_DEG)))

#: daq_node: the loop and the NI-DAQmx wiring of the thesis rig (App. C).
DAQ_NODE_SPEC = LOOP_SPEC + _on_configure(Spec((
    Param('ao_device', rig.AO_DEVICE, 'DAQ device of the analog outputs and the enable line',
          validator=_device),
    Param('ao_channels', rig.AO_CHANNELS, 'analog outputs of motor 1 (theta1) and motor 2 '
          '(theta2), without the device', length=2, validator=_distinct_names),
    Param('enable_line', rig.ENABLE_LINE, 'digital line of the amplifier enable, without the '
          'device', validator=_line),
    Param('encoder_device', rig.ENCODER_DEVICE, 'DAQ device of the encoder counters',
          validator=_device),
    Param('encoder_counters', rig.ENCODER_COUNTERS, 'counters of theta1 and theta2, without '
          'the device', length=2, validator=_distinct_names),
    Param('encoder_terminals', tuple(t for pair in rig.ENCODER_TERMINALS for t in pair),
          'encoder inputs A1, B1, A2, B2, without the device', length=4,
          validator=_distinct_names),
    _PULSES_PER_REV,
    _INITIAL_ANGLE_DEG,
    Param('encoder_signs', (1, 1), 'counting direction per encoder: -1 reverses it about '
          'initial_angle_deg', min=-1, max=1, length=2, validator=_signs),
    Param('daq_timeout', 1.0, 'timeout of every DAQmx read and write (a hung call holds the '
          'last output at most this long before the fault stop)', unit='s', min=0.001,
          max=2.0),
))) + Spec((HARDWARE_WATCHDOG,)) + WATCHDOG_CHECKS

#: Where the simulated DAQ lives (sim_device).
SIM_DEVICES = ('inprocess', 'process')


def _device_name(value: str) -> None:
    if value and (len(value) > 200 or not all(c.isalnum() or c in '_.-' for c in value)):
        raise ValueError('expected empty or a name of letters, digits, _ . - (at most 200 '
                         f'characters), got {value!r}')


def _check_sim_clock(values: Mapping[str, Any]) -> None:
    if values.get('sim_device') == 'process' and values.get('sim_clock') == 'lockstep':
        raise ValueError('sim_device process runs the plant on its own real-time clock: '
                         'sim_clock must be realtime')


#: fake_hardware_node: the simulated device (SimulatedHardwareConfig's node-facing fields).
SIM_DEVICE_SPEC = Spec(_on_configure(Spec((
    Param('seed', 0, 'seeds the encoder noise and the plant torque noise: same seed, same run',
          min=0, max=1_000_000_000),
    Param('noise', 0.0, 'standard deviation of Gaussian noise on each encoder reading',
          unit='rad', min=0.0, max=0.1),
    Param('io_delay', 0, 'I/O periods from a voltage write to the amplifier output', min=0,
          max=100),
    Param('sim_clock', 'realtime', 'realtime: the plant advances by the elapsed wall time at '
          'each read, as the rig does when a cycle is late; lockstep: one period per read '
          '(deterministic, for studies)', choices=('realtime', 'lockstep')),
    Param('quantize', True, 'report whole encoder counts (2π / (4 pulses_per_rev) rad), like '
          'the rig'),
    Param('initial_angles', rig.HOME_ANGLES, 'where the mechanism really is at configure '
          '(theta1, theta2); the counters read initial_angle_deg there', unit='rad',
          min=-2.0 * math.pi, max=2.0 * math.pi, length=2),
    Param('sim_device', 'inprocess', 'where the simulated DAQ lives: inprocess (the plant in '
          'the loop process; it dies with it) or process (a device process of its own, '
          'fivebar_daq.sim_device, that holds the plant, the outputs, the enable line, the '
          'counters and the hardware watchdog, and outlives its client: a SIGKILLed loop then '
          'leaves the last voltage applied, as on the rig, unless hardware_watchdog_timeout '
          '> 0)', choices=SIM_DEVICES),
    Param('sim_device_name', '', 'process: shared-memory name of the device; empty: one '
          'device per node process (fivebar_simdev_<node pid>); a fixed name lets a restarted '
          'node reconnect to the same device', validator=_device_name),
    Param('sim_device_timeout', 5.0, 'process: the device exits when no client has been '
          'connected for this long', unit='s', min=0.5, max=3600.0),
    Param('sim_device_rate_hz', 1000.0, 'process: the device advances the plant and checks '
          'its watchdog at this rate (a reading is at most one device period old)', unit='Hz',
          min=50.0, max=MAX_RATE_HZ),
    replace(HARDWARE_WATCHDOG, description=(
        "sim_device process: the emulated device's hardware watchdog, as daq_node's: the "
        'device drops the enable line and sets both outputs to 0 V when the loop has not '
        'petted it for this long; 0: off')),
))).params, (_check_sim_clock,))

#: SimulatedHardwareConfig's fields that no node declares (studies and tests set them).
SIM_CONFIG_SPEC = Spec((
    Param('counts_per_rev', rig.COUNTS_PER_REV, 'encoder counts per revolution after X4 '
          'decoding', min=4, max=40_000_000),
    Param('reset_on_configure', True, 'put the plant back at initial_angles at rest on every '
          'configure'),
    Param('max_step', 0.1, 'realtime clock: largest advance of one read', unit='s', min=1e-4,
          max=1.0),
))

#: fake_hardware_node: wiring faults simulated between the node's view and the plant (what
#: ``ros2 run fivebar_bringup commission`` must diagnose; all off by default).
FAULT_SPEC = _on_configure(Spec((
    Param('fault.encoder_sign', (1, 1), 'simulated wiring fault: counting direction of each '
          'encoder as wired (-1: counts backwards, what daq_node encoder_signs undoes); '
          '[1, 1]: none', min=-1, max=1, length=2, validator=_signs),
    Param('fault.swap_outputs', False, 'simulated wiring fault: each analog output drives the '
          "other motor's amplifier (what the ao_channels order undoes)"),
    Param('fault.dead_encoder', -1, "simulated fault: this joint's encoder (0: theta1, 1: "
          'theta2) gives no counts; -1: none', min=-1, max=1),
    Param('fault.dead_amplifier', -1, "simulated fault: this motor's amplifier (0: motor 1, 1: "
          'motor 2) gives no torque; -1: none', min=-1, max=1),
    Param('fault.motor_reversed', (False, False), 'simulated wiring fault per motor: its leads '
          'are swapped, its torque acts the other way', length=2),
)))

#: fake_hardware_node: the loop, the encoder model, the simulated device and the plant.
FAKE_HARDWARE_SPEC = (LOOP_SPEC + ENCODER_SPEC + SIM_DEVICE_SPEC + FAULT_SPEC
                      + _on_configure(PLANT_SPEC.prefixed('plant')) + WATCHDOG_CHECKS)

_HEADER_TAIL = """\
The shared rig values (geometry, volts_per_nm, voltage_limit, torque_limit) are not here: they
come from fivebar_kinematics/config/rig.yaml, which every node loads first (pass it too).
Everything but diagnostics_period and torque_limit is read on configure (deactivate, clean up,
change, configure)."""

DAQ_YAML_HEADER = """\
Parameters of daq_node (the thesis rig through NI-DAQmx): the defaults, generated from
fivebar_daq.params.DAQ_NODE_SPEC (a test checks it). Edit a copy and pass it with
  ros2 run fivebar_daq daq_node --ros-args --params-file <rig.yaml> --params-file <copy>
""" + _HEADER_TAIL

FAKE_HARDWARE_YAML_HEADER = """\
Parameters of fake_hardware_node (the simulated rig): the defaults, generated from
fivebar_daq.params.FAKE_HARDWARE_SPEC (a test checks it). Edit a copy and pass it with
  ros2 run fivebar_daq fake_hardware_node --ros-args --params-file <rig.yaml> --params-file <copy>
plant.*: the plant model (fivebar_dynamics.params.PLANT_SPEC; the reasoning behind the
defaults is in the fivebar_daq README), e.g. plant.gravity_direction: [0.0, -1.0] stands the
rig up.
""" + _HEADER_TAIL


def validate_fields(owner: str, fields: Mapping[str, Param],
                    values: Mapping[str, Any]) -> Dict[str, Any]:
    """
    Return ``{field: normalised value}``, each value checked by its :class:`Param`.

    ``fields`` maps a field of a configuration class ``owner`` to the parameter that holds its
    rule (the ROS parameter name may differ: ``timeout`` is ``daq_timeout``). A refused value
    raises :class:`~fivebar_parameters.spec.ParameterError` (a ValueError) naming
    ``owner.field``.
    """
    out = {}
    for field, param in fields.items():
        try:
            out[field] = param.validate(values[field])
        except ParameterError as error:
            text = str(error)
            text = text[len(param.name):] if text.startswith(param.name) else ': ' + text
            raise ParameterError(f'{owner}.{field}{text}') from None
    return out
