"""
Offline closed-loop simulation: the simulated rig and the controller core, no ROS.

:func:`simulate_step` runs one step response of the five-bar under
:class:`~fivebar_controller.controller.FiveBarController` (the class ``pid_controller_node``
wraps) on ``fivebar_daq``'s :class:`~fivebar_daq.sim_hardware.SimulatedHardware` (the plant
behind ``fake_hardware_node``: encoder quantisation, ±9.5 V clamp, amplifier enable), driven
by ``fivebar_daq``'s :class:`~fivebar_daq.io_loop.IoCore` (the cycle of the DAQ node: encoder
read, velocity filter, watchdog, torque limit, write). Everything runs lock-step on simulated
time, so a run is deterministic and much faster than real time.

Timing (``command_delay``):

* ``1`` (default): what the ROS graph does. The DAQ reads the encoders and publishes the joint
  state; the controller answers it; the DAQ writes that answer in its *next* cycle, so the
  torque computed from the sample at ``t_k`` drives the plant over ``[t_(k+1), t_(k+2)]``.
  This is the same timing as ``fake_hardware_node`` + ``pid_controller_node`` whenever the
  controller answers within one period, which is why the ROS-transport run
  (``bench/bench_ros_transport.py``) agrees with this simulation.
* ``0``: the thesis' own script (App. C), which reads, computes and writes in one loop pass:
  the torque computed from ``t_k`` drives the plant over ``[t_k, t_(k+1)]``.

The joint velocity given to the controller is the DAQ's (``IoCore``'s first-order filtered
finite difference, cutoff ``velocity_cutoff_hz``); the thesis' law (derivative of the error)
does not use it, it is recorded as the thesis' velocity plots are.

Time base of a :class:`Run`: ``t = 0`` is the first sample the controller answered with the
target set (the plant at rest at the home posture until then), as in the ROS-transport run
where ``t = 0`` is the first ``controller_state`` showing the target.
"""

from dataclasses import dataclass, field
import math
import time

from fivebar_daq.io_loop import DEFAULT_VELOCITY_CUTOFF_HZ, IoCore
from fivebar_dynamics.plant import PlantParams
from fivebar_daq.sim_hardware import SimulatedHardware, SimulatedHardwareConfig
from fivebar_kinematics import rig
from fivebar_kinematics.geometry import FiveBarGeometry
from fivebar_kinematics.kinematics import FiveBarKinematics
import numpy as np

from . import metrics
from fivebar_controller.controller import FiveBarController
from fivebar_controller.pid import PidConfig

#: Series of a :class:`Run`, each (N, 2) except ``t`` (N,): name -> unit.
SERIES = {
    't': 's',
    'q': 'rad',               # measured motor angles (encoders, quantised)
    'qd': 'rad/s',            # the DAQ's filtered velocity (what /joint_states carries)
    'q_true': 'rad',          # the plant's exact angles (simulation only)
    'qd_true': 'rad/s',       # the plant's exact velocities (simulation only)
    'desired': 'rad',
    'error': 'rad',           # desired - measured
    'torque': 'N·m',          # commanded by the controller (after its clamp)
    'voltage': 'V',           # the command voltage of that torque (91.35 V/N·m, ±9.5 V)
    'applied': 'N·m',         # written by the DAQ in this cycle (command_delay 1: the answer to
                              # the previous sample, the effort of the joint state)
    'saturated': 'bool',      # the controller's output was clamped
    'end_effector': 'm',      # forward kinematics of q
    'cartesian_error': 'm',   # target - end_effector
}


@dataclass
class Run:
    """One simulated (or recorded) step response: time series and what produced them."""

    label: str
    config: PidConfig
    target: tuple
    start_angles: tuple
    desired_angles: tuple
    rate_hz: float
    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    desired: np.ndarray
    error: np.ndarray
    torque: np.ndarray
    voltage: np.ndarray
    saturated: np.ndarray
    end_effector: np.ndarray
    cartesian_error: np.ndarray
    applied: np.ndarray = None
    q_true: np.ndarray = None
    qd_true: np.ndarray = None
    wall_time: float = math.nan
    source: str = 'offline'
    notes: dict = field(default_factory=dict)
    geometry: FiveBarGeometry = None   #: None: the thesis device

    @property
    def duration(self):
        """Return the simulated span (s) from the first to the last sample."""
        return float(self.t[-1] - self.t[0]) if self.t.size else 0.0

    @property
    def start_point(self):
        """Return the end-effector position (m) at the start angles."""
        kin = FiveBarKinematics(self.geometry)
        return tuple(float(v) for v in kin.forward(np.array(self.start_angles)))

    def summary(self, settle_band=metrics.SETTLE_BAND, ss_fraction=metrics.SS_FRACTION):
        """
        Return the step metrics as a flat dict (see :func:`step_summary`).

        The label, the gains and the source are included.
        """
        out = step_summary(self, settle_band=settle_band, ss_fraction=ss_fraction)
        cfg = self.config
        out = {'label': self.label, 'source': self.source, 'kp': _gain(cfg.kp),
               'ki': _gain(cfg.ki), 'kd': _gain(cfg.kd), **out}
        return out


def _gain(value):
    """Return a gain as a float, or as a tuple of floats when it is per joint."""
    a = np.asarray(value, dtype=float)
    return float(a) if a.ndim == 0 else tuple(float(v) for v in a)


def step_summary(run, settle_band=metrics.SETTLE_BAND, ss_fraction=metrics.SS_FRACTION):
    """
    Return :func:`fivebar_analysis.metrics.step_response_summary` of a run, plus one key.

    The summary is taken on the end effector (rise time, 2 % settling time, overshoot,
    steady-state error in mm) and the joints (steady-state error in degrees), with the peak
    |velocity| of the measured (filtered) motor velocity, the peak |voltage| of the controller's
    command and the time during which the controller's output was clamped.

    Added: ``settling_final_s``, the time after which the end effector stays within
    ``settle_band``·|step| of its own resting position (the mean of the steady-state tail),
    i.e. the 2 % settling time with respect to the final value instead of the target (the
    convention of MATLAB's ``stepinfo``). Without an integral term, Coulomb friction leaves a
    residual error larger than the 2 % band (2.4 mm for the thesis step), so the settling time
    to the target is NaN; this one still says when the motion has stopped.
    """
    ee0 = run.start_point
    out = metrics.step_response_summary(
        run.t, run.q, run.start_angles, run.desired_angles, ee=run.end_effector, ee0=ee0,
        ee_target=run.target, velocity=run.qd, voltage=run.voltage, saturated=run.saturated,
        nominal_rate=run.rate_hz, ss_fraction=ss_fraction, settle_band=settle_band)
    ee = np.asarray(run.end_effector, dtype=float)
    t = np.asarray(run.t, dtype=float)
    keep = np.all(np.isfinite(ee), axis=1) & np.isfinite(t)
    step = math.hypot(run.target[0] - ee0[0], run.target[1] - ee0[1])
    if keep.sum() >= 2 and step > 0.0:
        t, ee = t[keep], ee[keep]
        tail = t >= t[-1] - ss_fraction * (t[-1] - t[0])
        rest = ee[tail].mean(axis=0)
        dist = np.hypot(ee[:, 0] - rest[0], ee[:, 1] - rest[1])
        out['settling_final_s'] = metrics.settling_time_of(t, dist, settle_band * step)
    else:
        out['settling_final_s'] = math.nan
    return out


def _fields(values):
    return {name: np.asarray(v) for name, v in values.items()}


def simulate_step(pid_config, target=rig.THESIS_STEP_TARGET, duration=rig.RUN_DURATION,
                  rate_hz=rig.RATE_HZ, plant_params=None, seed=0, *, label='',
                  command_delay=1, torque_limit=rig.TORQUE_LIMIT,
                  daq_torque_limit=rig.TORQUE_LIMIT,
                  velocity_cutoff_hz=DEFAULT_VELOCITY_CUTOFF_HZ, io_delay=0,
                  position_noise=0.0, quantize=True, geometry=None,
                  start_angles=rig.HOME_ANGLES, controller_options=None):
    """
    Simulate a step to ``target`` (m) from ``start_angles`` (rad) and return a :class:`Run`.

    ``pid_config`` (:class:`PidConfig`, e.g. ``PidConfig.thesis().replace(kp=0.1)``) is the
    controller's law; ``duration`` (s) the span recorded after the step, ``rate_hz`` the loop
    rate (the DAQ's); ``plant_params`` (:class:`~fivebar_dynamics.plant.PlantParams`, default the
    plant's defaults) the simulated mechanism; ``seed`` seeds the plant and encoder noise (both
    off by default: the run is deterministic anyway).

    ``torque_limit`` (N·m) is the controller's output limit and ``daq_torque_limit`` the DAQ
    loop's; both default to the thesis' single clamp ±9.5 V / 91.35 = 0.104 N·m (the
    ``fake_hardware_node`` default of 0.1 N·m is a margin the thesis did not have; the gain
    study's ROS-transport bench sets the node to the same value). ``command_delay`` is 1 (the ROS
    graph) or 0 (the thesis' script), see the module docstring. ``io_delay`` (periods),
    ``position_noise`` (rad) and ``quantize`` are passed to the simulated hardware.
    ``controller_options``: further keyword arguments of :class:`FiveBarController` (e.g.
    ``{'approach': 'min_jerk', 'approach_speed': 0.3}``), default none.

    Raises ValueError for an unreachable target or bad settings (nothing is simulated then).
    """
    if command_delay not in (0, 1):
        raise ValueError(f'command_delay must be 0 (thesis script) or 1 (ROS graph), '
                         f'got {command_delay!r}')
    duration = float(duration)
    rate_hz = float(rate_hz)
    if not (math.isfinite(duration) and duration > 0.0):
        raise ValueError(f'duration must be a positive number of seconds, got {duration!r}')
    if not (math.isfinite(rate_hz) and rate_hz > 0.0):
        raise ValueError(f'rate_hz must be a positive number, got {rate_hz!r}')
    geometry = geometry if geometry is not None else FiveBarGeometry()
    kinematics = FiveBarKinematics(geometry)
    config = pid_config if pid_config is not None else PidConfig.thesis()
    config.validate(2)
    controller = FiveBarController(kinematics, config, torque_limit=torque_limit,
                                   **(controller_options or {}))
    ok, why = controller.set_target_point(tuple(target))
    if not ok:
        raise ValueError(f'target {tuple(target)} rejected: {why}')
    desired_angles = tuple(float(v) for v in controller.target_joints)
    hw = SimulatedHardware(SimulatedHardwareConfig(
        rate_hz=rate_hz, io_delay=int(io_delay), position_noise=float(position_noise),
        seed=int(seed), initial_angles=tuple(start_angles), quantize=bool(quantize),
        plant=plant_params if plant_params is not None else PlantParams(),
        geometry=geometry))
    clock = [0.0]
    core = IoCore(hw, rate_hz=rate_hz, torque_limit=daq_torque_limit,
                  velocity_cutoff_hz=velocity_cutoff_hz, clock=lambda: clock[0],
                  stamp=lambda: clock[0], joint_names=rig.JOINT_NAMES)
    n = int(round(duration * rate_hz)) + 1
    period = 1.0 / rate_hz
    rec = {name: np.zeros((n, 2)) for name in SERIES if name != 't'}
    rec['saturated'] = np.zeros((n, 2), dtype=bool)
    times = np.arange(n) * period
    limit = core.torque_limit
    names = rig.JOINT_NAMES
    wall0 = time.perf_counter()
    hw.configure()
    try:
        core.activate()
        for k in range(n):
            clock[0] = times[k]
            sample = core.cycle()
            step = controller.update(times[k], sample.position, sample.velocity)
            core.submit(names, step.torque)
            applied = sample.effort
            if command_delay == 0:
                # the thesis' loop writes the answer before the next read
                applied = hw.write_torques(np.clip(step.torque, -limit, limit))
            truth = hw.true_state()
            rec['q'][k] = sample.position
            rec['qd'][k] = sample.velocity
            rec['q_true'][k] = truth.q
            rec['qd_true'][k] = truth.qd
            rec['desired'][k] = step.desired
            rec['error'][k] = step.error
            rec['torque'][k] = step.torque
            rec['voltage'][k] = step.voltage
            rec['applied'][k] = applied
            rec['saturated'][k] = step.saturated
            rec['end_effector'][k] = step.end_effector
            rec['cartesian_error'][k] = step.cartesian_error
    finally:
        core.deactivate()
        hw.close()
    wall = time.perf_counter() - wall0
    return Run(label=label, config=config, target=(float(target[0]), float(target[1])),
               start_angles=tuple(float(a) for a in start_angles),
               desired_angles=desired_angles, rate_hz=rate_hz, t=times,
               wall_time=wall, source='offline', geometry=geometry,
               notes={'command_delay': command_delay, 'daq_torque_limit': limit,
                      'plant': 'defaults' if plant_params is None else 'override'},
               **_fields(rec))
