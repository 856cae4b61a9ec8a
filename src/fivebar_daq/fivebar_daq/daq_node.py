"""
The DAQ lifecycle node of the rig, with an NI-DAQmx or a simulated backend.

``ros2 run fivebar_daq daq_node`` drives the thesis rig through NI-DAQmx;
``ros2 run fivebar_daq fake_hardware_node`` is the same node on the simulated five-bar
(`SimulatedHardware`). Topics, services, parameters, lifecycle, watchdog and safety are the same,
so a controller cannot tell them apart.

Lifecycle (like a ros2_control hardware component):

- configure: read the parameters, create the backend, ``configure()`` it (create the tasks). A
  `HardwareError` (e.g. no NI-DAQmx driver) or a bad parameter logs ONE line and fails.
- activate: ``start()``, 0 V on both outputs, enable high (unless e-stopped), start the I/O thread.
- deactivate: stop the I/O thread, 0 V, enable low; publish a last /joint_states with the applied
  (zero) effort.
- cleanup / shutdown: as deactivate, then close every task.
- error processing (after any exception in a transition, a callback or the I/O thread): 0 V,
  enable low, close; the node ends up unconfigured.

Executor: rclpy's SingleThreadedExecutor by default. ``events_executor: true`` selects the
experimental C++ EventsExecutor, which measured cheaper at 1 kHz of commands in our bench (43 %
vs 96 % of a core) but is experimental in Jazzy and was seen elsewhere on this machine to spin
a core and to ignore SIGTERM, so it is opt-in. Faults
flagged by the I/O thread are picked up by a 50 Hz timer in the executor thread, which takes the
lifecycle error transition (the outputs are already at 0 V by then).

``autostart`` (default true) walks the node to active at start-up. If that fails the process
exits with status 1 after the one-line error: ``daq_node`` on a machine without the driver says
so and names fake_hardware_node.

I/O: a `threading.Thread` runs `IoCore` on absolute monotonic deadlines at ``rate_hz``; each
cycle reads the encoders (the /joint_states stamp is the ROS time taken right before the read),
filters the finite-difference velocity, takes the latest valid command from a lock-protected
slot, applies ``torque_limit``, writes the torques and publishes /joint_states (effort = torque
actually applied). It never waits on ROS callbacks.

Commands (/fivebar/effort_command, sensor_msgs/JointState, ``name`` + ``effort`` in N·m): names
in any order; unknown or missing names, len(name) != len(effort), NaN/inf are rejected with a
throttled warning and the output goes to zero until the next valid command. The subscription is
best effort (depth 10): a best-effort subscription matches both reliable publishers (``ros2
topic pub``, rclpy defaults) and best-effort (sensor-data QoS) publishers; a reliable one would
silently not match the latter. For a latest-value command stream guarded by a watchdog, a lost
sample costs nothing. /joint_states is published reliable (depth 10), which both reliable and
best-effort subscribers match.

Safety: the watchdog zeroes the output when no valid command arrived for ``command_timeout``; the
e-stop service latches 0 V and enable low until the reset service; SIGINT and SIGTERM run the
lifecycle shutdown (0 V, enable low, close) before the process exits, and a ``finally`` in
`main` safe-stops whatever is still open. The last log line is "outputs safe: 0 V, enable low".

In-process control (``fivebar_controller``'s haptic_loop_node): `HardwareNode.set_controller`
installs a function the I/O thread calls in every cycle between the read and the write
(`IoCore.set_controller`); it is kept across configure/cleanup and handed to each new `IoCore`.
/diagnostics then also reports its compute time per cycle and its errors.
"""

import functools
import math
import signal
import sys
import threading
import time
import traceback
from typing import Callable, Optional

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from fivebar_daq.command import CommandError
from fivebar_daq.hardware import DaqConfig, HardwareError, NidaqmxHardware
from fivebar_daq.io_loop import (DEFAULT_COMMAND_TIMEOUT, DEFAULT_TORQUE_LIMIT,
                                 DEFAULT_VELOCITY_CUTOFF_HZ, IoCore, IoThread, Sample)
from fivebar_kinematics import rig
from geometry_msgs.msg import WrenchStamped
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
import rclpy
from rclpy.duration import Duration
from rclpy.executors import SingleThreadedExecutor
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

#: The line logged when both outputs are at 0 V and enable is low (tests look for it).
OUTPUTS_SAFE = 'outputs safe: 0 V, enable low'

#: How often the executor thread looks for a fault flagged by the I/O thread (s).
FAULT_POLL_PERIOD = 0.02

#: Parameters of the loop, common to both backends: name -> (default, description).
LOOP_PARAMETERS = {
    'rate_hz': (float(rig.RATE_HZ), 'I/O loop rate (Hz)'),
    'command_timeout': (DEFAULT_COMMAND_TIMEOUT,
                        'watchdog: largest age of the last valid command (s)'),
    'torque_limit': (DEFAULT_TORQUE_LIMIT,
                     'largest |torque| applied (N·m); must be <= voltage_limit / volts_per_nm'),
    'velocity_filter_cutoff_hz': (DEFAULT_VELOCITY_CUTOFF_HZ,
                                  'cutoff of the low-pass on the finite-difference velocity (Hz)'),
    'diagnostics_period': (1.0, 'period of /diagnostics (s)'),
    'realtime_priority': (50, 'SCHED_FIFO priority 1..99 of the I/O thread (as ros2_control); '
                              '0: normal scheduling'),
}

#: DaqConfig fields as ROS parameters (both backends declare them: the simulated device uses the
#: amplifier gain, clamp, encoder resolution and initial angle). ``daq_timeout`` is
#: DaqConfig.timeout.
DAQ_PARAMETER_NAMES = {name: name for name in DaqConfig.field_names() if name != 'timeout'}
DAQ_PARAMETER_NAMES['daq_timeout'] = 'timeout'

_NUMBER = (int, float)


# --------------------------------------------------------------------------- backends

class Backend:
    """
    What distinguishes daq_node from fake_hardware_node: extra parameters and the device.

    ``parameters`` maps a ROS parameter name to its default; ``create(values, rate_hz)`` builds
    an unconfigured `HardwareInterface` from the values of every declared parameter (raise
    ValueError on a bad value). ``simulated`` backends also get /fivebar/external_force.
    """

    def __init__(self, kind: str, node_name: str, parameters: dict,
                 create: Callable[[dict, float], object], simulated: bool):
        """Describe a backend."""
        self.kind = kind
        self.node_name = node_name
        self.parameters = parameters
        self.create = create
        self.simulated = simulated


def _daq_config(values: dict) -> DaqConfig:
    """Build the DaqConfig from the ROS parameter values."""
    return DaqConfig.from_dict({field: values[name]
                                for name, field in DAQ_PARAMETER_NAMES.items()})


def _create_nidaqmx(values: dict, rate_hz: float):
    return NidaqmxHardware(_daq_config(values))


def nidaqmx_backend() -> Backend:
    """Return the backend of ``daq_node``: the thesis rig through NI-DAQmx."""
    return Backend('nidaqmx', 'daq_node', {}, _create_nidaqmx, simulated=False)


#: Parameters of the simulated device only (SimulatedHardwareConfig), beside the plant.* ones.
_SIM_PARAMETERS = {
    'seed': 0,                           # seeds the encoder noise and the plant torque noise
    'noise': 0.0,                        # rad, std of Gaussian noise on each encoder reading
    'io_delay': 0,                       # I/O periods from a voltage write to the amplifier
    'quantize': True,                    # report whole encoder counts, like the rig
    'initial_angles': list(rig.HOME_ANGLES),  # rad, where the mechanism really starts
    'sim_clock': 'realtime',             # realtime: the plant moves with the wall clock, as
                                         # the rig does when a cycle is late; lockstep: one
                                         # period per read (deterministic, for studies)
}


def _plant_parameter_defaults() -> dict:
    from fivebar_dynamics.plant import PlantParams
    return {f'plant.{name}': value for name, value in PlantParams().to_dict().items()}


def _create_simulated(values: dict, rate_hz: float):
    from fivebar_daq.sim_hardware import SimulatedHardware, SimulatedHardwareConfig
    config = _daq_config(values)
    flat = {name[len('plant.'):]: value for name, value in values.items()
            if name.startswith('plant.')}
    flat.update(rate_hz=rate_hz, io_delay=values['io_delay'], position_noise=values['noise'],
                seed=values['seed'], quantize=values['quantize'],
                initial_angles=values['initial_angles'], clock=values['sim_clock'],
                initial_angle_deg=config.initial_angle_deg,
                counts_per_rev=config.pulses_per_rev * rig.COUNTS_PER_REV // rig.PULSES_PER_REV,
                volts_per_nm=config.volts_per_nm, voltage_limit=config.voltage_limit)
    return SimulatedHardware(SimulatedHardwareConfig.from_dict(flat))


def simulated_backend() -> Backend:
    """Return the backend of ``fake_hardware_node``: the simulated five-bar."""
    parameters = dict(_SIM_PARAMETERS)
    parameters.update(_plant_parameter_defaults())
    return Backend('simulated', 'fake_hardware_node', parameters, _create_simulated,
                   simulated=True)


# --------------------------------------------------------------------------- the node

def _one_line(exc: BaseException) -> str:
    text = ' '.join(str(exc).split())
    if isinstance(exc, (HardwareError, ValueError)) and text:
        return text
    return f'{type(exc).__name__}: {text}' if text else type(exc).__name__


class HardwareNode(LifecycleNode):
    """The lifecycle DAQ node; the backend decides whether it drives the rig or the simulator."""

    def __init__(self, backend: Backend, node_name: Optional[str] = None, **kwargs):
        """Declare parameters, topics and services; the hardware is created on configure."""
        super().__init__(node_name or backend.node_name, **kwargs)
        self.backend = backend
        self._hw = None
        self._core: Optional[IoCore] = None
        self._thread: Optional[IoThread] = None
        self._estop = False
        self._fault: Optional[str] = None
        self._fault_pending = False
        self._external_force = (0.0, 0.0)
        self._core_for_diag: Optional[IoCore] = None
        self._priority = 0
        self._controller = None
        self._declare_parameters()
        self.add_on_set_parameters_callback(self._on_set_parameters)

        self._joint_pub = self.create_publisher(JointState, 'joint_states', 10)
        self._diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        command_qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT)
        self.create_subscription(JointState, 'fivebar/effort_command',
                                 self._guard(self._on_effort_command), command_qos)
        if backend.simulated:
            self.create_subscription(WrenchStamped, 'fivebar/external_force',
                                     self._guard(self._on_external_force), 10)
        self.create_service(Trigger, 'fivebar/estop', self._guard(self._on_estop))
        self.create_service(Trigger, 'fivebar/reset', self._guard(self._on_reset))
        # The error transition runs in the executor thread; a cheap poll (the EventsExecutor has
        # no guard conditions). The outputs are already safe when a fault is flagged.
        self._fault_timer = self.create_timer(FAULT_POLL_PERIOD,
                                              self._guard(self._on_fault_signal))
        period = self._number('diagnostics_period', positive=True)
        self._diag_timer = self.create_timer(period, self._guard(self._publish_diagnostics))
        self.get_logger().info(
            f'{self.get_name()} ({backend.kind} backend) created; '
            f'autostart={self.get_parameter("autostart").value}')

    # ------------------------------------------------------------------ parameters
    def _declare_parameters(self) -> None:
        self.declare_parameter('autostart', True)
        self.declare_parameter('events_executor', False)
        for name, (default, description) in LOOP_PARAMETERS.items():
            self.declare_parameter(name, default,
                                   ParameterDescriptor(description=description,
                                                       dynamic_typing=True))
        daq_defaults = DaqConfig().to_dict()
        declared = {name: daq_defaults[field] for name, field in DAQ_PARAMETER_NAMES.items()}
        declared.update(self.backend.parameters)
        for name, value in declared.items():
            # numbers may be written as 200 or 200.0 (validated on configure)
            numeric = isinstance(value, float) or (
                isinstance(value, list) and any(isinstance(v, float) for v in value))
            self.declare_parameter(name, value, ParameterDescriptor(dynamic_typing=numeric))

    def _configure_time_parameters(self):
        names = list(LOOP_PARAMETERS) + list(DAQ_PARAMETER_NAMES) + list(self.backend.parameters)
        return set(names + ['events_executor']) - {'diagnostics_period'}

    def _on_set_parameters(self, params) -> SetParametersResult:
        if self._core is None:
            return SetParametersResult(successful=True)
        fixed = self._configure_time_parameters()
        changed = [p.name for p in params if p.name in fixed]
        if changed:
            return SetParametersResult(
                successful=False,
                reason=f'{changed} are read on configure: deactivate and clean up first')
        return SetParametersResult(successful=True)

    def _number(self, name: str, positive: bool = False) -> float:
        value = self.get_parameter(name).value
        if isinstance(value, bool) or not isinstance(value, _NUMBER):
            raise ValueError(f'parameter {name}: expected a number, got {value!r}')
        value = float(value)
        if not math.isfinite(value) or (positive and value <= 0):
            raise ValueError(f'parameter {name}: expected a finite positive number, got {value!r}')
        return value

    def _values(self) -> dict:
        names = list(DAQ_PARAMETER_NAMES) + list(self.backend.parameters)
        values = {}
        for name in names:
            value = self.get_parameter(name).value
            values[name] = list(value) if isinstance(value, (list, tuple)) or (
                hasattr(value, 'tolist') and not isinstance(value, str)) else value
        return values

    # ------------------------------------------------------------------ guards
    def _guard(self, callback):
        """Wrap a ROS callback: an unexpected exception safe-stops instead of killing the node."""
        @functools.wraps(callback)
        def guarded(*args, **kwargs):
            try:
                return callback(*args, **kwargs)
            except Exception as exc:  # noqa: B902 - a node never dies on a callback
                self._report_fault(f'exception in {callback.__name__}', exc)
                if len(args) == 2 and hasattr(args[1], 'success'):  # service response
                    args[1].success = False
                    args[1].message = f'internal error: {_one_line(exc)}'
                    return args[1]
                return None
        return guarded

    def _report_fault(self, where: str, exc: BaseException) -> None:
        """Safe-stop now (any thread) and let the executor thread take the error transition."""
        message = f'{where}: {_one_line(exc)}'
        self.get_logger().error(f'{message}; stopping outputs')
        self.get_logger().debug(''.join(traceback.format_exception(exc)))
        core = self._core
        if core is not None:
            core.fault(exc)
        elif self._hw is not None:
            self._hw.safe_stop()
        self._fault = message
        self._fault_pending = True

    def _on_io_fault(self, exc: BaseException) -> None:
        """Call from the I/O thread after it safe-stopped: schedule the error transition."""
        self._fault = f'I/O loop: {_one_line(exc)}'
        self.get_logger().error(f'{self._fault}; outputs stopped (0 V, enable low)')
        self._fault_pending = True

    def _on_fault_signal(self) -> None:
        """Executor thread: move a faulted node to unconfigured through error processing."""
        if not self._fault_pending:
            return
        state = self.state_label
        if state == 'active':
            self.trigger_deactivate()  # on_deactivate returns ERROR -> on_error -> unconfigured
        elif state == 'inactive':
            self.trigger_cleanup()
        self._fault_pending = False

    @property
    def state_label(self) -> str:
        """Return the current lifecycle state label ('unconfigured', 'active', ...)."""
        return self._state_machine.current_state[1]

    @property
    def hardware(self):
        """Return the backend instance (None when unconfigured)."""
        return self._hw

    def set_controller(self, fn) -> None:
        """Install (None: remove) the in-process controller, now and on every configure."""
        self._controller = fn
        core = self._core
        if core is not None:
            core.set_controller(fn)

    @property
    def core(self) -> Optional[IoCore]:
        """Return the I/O loop core, None when unconfigured."""
        return self._core

    # ------------------------------------------------------------------ lifecycle
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Create the backend from the parameters and configure it (one error line on failure)."""
        hw = None
        try:
            rate = self._number('rate_hz', positive=True)
            hw = self.backend.create(self._values(), rate)
            core = IoCore(hw, rate_hz=rate,
                          torque_limit=self._number('torque_limit', positive=True),
                          command_timeout=self._number('command_timeout', positive=True),
                          velocity_cutoff_hz=self._number('velocity_filter_cutoff_hz',
                                                          positive=True),
                          stamp=lambda: self.get_clock().now().to_msg(),
                          estop_latched=self._estop)
            priority = self.get_parameter('realtime_priority').value
            if isinstance(priority, bool) or not isinstance(priority, int) \
                    or not 0 <= priority <= 99:
                raise ValueError(f'parameter realtime_priority: expected an integer in 0..99, '
                                 f'got {priority!r}')
            self._priority = priority
            core.set_controller(self._controller)
            hw.configure()
        except (HardwareError, ValueError, TypeError, ImportError) as exc:
            if hw is not None:
                hw.close()
            self.get_logger().error(f'configure failed: {_one_line(exc)}')
            return TransitionCallbackReturn.FAILURE
        except Exception as exc:  # noqa: B902 - report in one line, never leave tasks open
            if hw is not None:
                hw.close()
            self.get_logger().error(f'configure failed: {_one_line(exc)}')
            return TransitionCallbackReturn.FAILURE
        self._hw = hw
        self._core = core
        self._fault = None
        if self.backend.simulated and hasattr(hw, 'set_external_force'):
            hw.set_external_force(*self._external_force)
        self.get_logger().info(
            f'configured: {self.backend.kind} backend, {core.rate_hz:g} Hz, torque limit '
            f'{core.torque_limit:.4g} N·m, command timeout {core.watchdog.timeout:g} s')
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Start the I/O, write 0 V, raise enable and start the I/O thread."""
        try:
            self._core.activate()
            self._thread = IoThread(self._core, self._publish_sample, self._on_io_fault,
                                    realtime_priority=self._priority)
            self._thread.start()
        except Exception as exc:  # noqa: B902 - activation failure: stay inactive, outputs safe
            self._stop_thread()
            self._core.deactivate()
            self.get_logger().error(f'activate failed: {_one_line(exc)}; {OUTPUTS_SAFE}')
            return TransitionCallbackReturn.FAILURE
        self.get_logger().info(
            'active: enable ' + ('LOW (e-stop latched: call /fivebar/reset)' if self._estop
                                 else 'high') + f', publishing /joint_states at '
            f'{self._core.rate_hz:g} Hz, I/O thread {self._thread.scheduling}')
        if 'refused' in self._thread.scheduling:
            self.get_logger().warning(
                'the I/O thread runs without real-time priority: expect more jitter under load '
                '(grant CAP_SYS_NICE / an rtprio limit, or set realtime_priority: 0)')
        return TransitionCallbackReturn.SUCCESS

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Stop the I/O thread, write 0 V and drop enable; ERROR after a fault."""
        ok = self._stop_outputs()
        self._log_safe(ok, 'deactivated')
        if self._fault_pending or self._fault is not None:
            return TransitionCallbackReturn.ERROR
        return TransitionCallbackReturn.SUCCESS if ok else TransitionCallbackReturn.ERROR

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Close every task; the node is unconfigured afterwards."""
        ok = self._close_hardware()
        self._log_safe(ok, 'cleaned up')
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Stop the outputs and close everything (from any primary state)."""
        if self._hw is None:
            self.get_logger().info('shut down; no hardware was open')
            return TransitionCallbackReturn.SUCCESS
        ok = self._close_hardware()
        self._log_safe(ok, 'shut down')
        return TransitionCallbackReturn.SUCCESS

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Error processing: 0 V, enable low, close; go to unconfigured."""
        ok = self._close_hardware()
        self._log_safe(ok, f'error processing ({self._fault or "transition failed"}); '
                           'node is unconfigured, configure to retry')
        return TransitionCallbackReturn.SUCCESS

    def autostart(self) -> bool:
        """Walk to active (configure, activate); return whether the node is active."""
        if self.trigger_configure() != TransitionCallbackReturn.SUCCESS:
            return False
        if self.trigger_activate() != TransitionCallbackReturn.SUCCESS:
            return False
        return self.state_label == 'active'

    def safe_shutdown(self) -> bool:
        """Take the lifecycle shutdown transition if possible, then make sure outputs are safe."""
        if self.state_label in ('unconfigured', 'inactive', 'active'):
            try:
                self.trigger_shutdown()
            except Exception as exc:  # noqa: B902 - fall back to closing directly
                self.get_logger().error(f'shutdown transition failed: {_one_line(exc)}')
        return self.emergency_close()

    def emergency_close(self) -> bool:
        """Stop the thread and close the backend if still open (never raises)."""
        if self._hw is None and self._thread is None:
            return True
        try:
            ok = self._close_hardware()
        except Exception:  # noqa: B902 - last resort
            ok = False
        self._log_safe(ok, 'closed')
        return ok

    # ------------------------------------------------------------------ helpers
    def _stop_thread(self) -> bool:
        thread, self._thread = self._thread, None
        if thread is None:
            return False
        if not thread.stop(timeout=2.0):
            self.get_logger().error('I/O thread did not stop within 2 s')
        return True

    def _stop_outputs(self) -> bool:
        """Stop the loop, 0 V + enable low, publish the final (zero-effort) sample."""
        was_running = self._stop_thread()
        if self._core is None:
            return True
        ok = self._core.deactivate()
        if was_running:
            try:
                self._publish_sample(self._core.final_sample())
            except Exception as exc:  # noqa: B902 - publishing must not hide a safe stop
                self.get_logger().warning(f'could not publish the final joint state: {exc}')
        return ok

    def _close_hardware(self) -> bool:
        ok = self._stop_outputs()
        hw, self._hw = self._hw, None
        self._core_for_diag = self._core
        self._core = None
        if hw is not None:
            ok = hw.close() and ok
        return ok

    def _log_safe(self, ok: bool, what: str) -> None:
        if ok:
            self.get_logger().info(f'{what}; {OUTPUTS_SAFE}')
        else:
            self.get_logger().error(f'{what}; outputs NOT confirmed safe (a 0 V or enable write '
                                    'failed): check the amplifiers')

    # ------------------------------------------------------------------ I/O thread side
    def _publish_sample(self, sample: Sample) -> None:
        msg = JointState()
        if sample.stamp is not None:
            msg.header.stamp = sample.stamp
        msg.name = list(rig.JOINT_NAMES)
        msg.position = [float(v) for v in sample.position]
        msg.velocity = [float(v) for v in sample.velocity]
        msg.effort = [float(v) for v in sample.effort]
        self._joint_pub.publish(msg)
        core = self._core
        if core is not None and core.watchdog.just_tripped:
            self.get_logger().warning(
                f'watchdog: no valid effort command for {core.watchdog.timeout:g} s, output '
                f'set to 0 V (trip {core.watchdog.trips}); resumes on the next valid command')

    # ------------------------------------------------------------------ ROS callbacks
    def _on_effort_command(self, msg: JointState) -> None:
        core = self._core
        if core is None:
            self.get_logger().warning('effort command ignored: hardware not configured',
                                      throttle_duration_sec=2.0)
            return
        try:
            core.submit(msg.name, msg.effort)
        except CommandError as exc:
            self.get_logger().warning(f'effort command rejected, output set to 0: {exc}',
                                      throttle_duration_sec=1.0)

    def _on_external_force(self, msg: WrenchStamped) -> None:
        fx, fy = float(msg.wrench.force.x), float(msg.wrench.force.y)
        if not (math.isfinite(fx) and math.isfinite(fy)):
            self.get_logger().warning(f'external force ignored: not finite ({fx}, {fy})',
                                      throttle_duration_sec=1.0)
            return
        self._external_force = (fx, fy)
        hw = self._hw
        if hw is not None:
            hw.set_external_force(fx, fy)

    def _on_estop(self, request, response):
        self._estop = True
        core = self._core
        ok = core.estop() if core is not None else True
        response.success = ok
        response.message = ('e-stop latched: 0 V, enable low until /fivebar/reset' if ok else
                            'e-stop latched but a 0 V or enable write failed: check the rig')
        self.get_logger().warning(response.message)
        return response

    def _on_reset(self, request, response):
        was = self._estop
        self._estop = False
        core = self._core
        if core is not None:
            response.message = core.reset()
        else:
            response.message = ('e-stop released' if was else 'e-stop was not latched') + \
                '; hardware not configured'
        response.success = True
        self.get_logger().info(response.message)
        return response

    # ------------------------------------------------------------------ diagnostics
    def _publish_diagnostics(self) -> None:
        core = self._core or self._core_for_diag
        status = DiagnosticStatus()
        status.name = f'{self.get_name()}: I/O loop'
        status.hardware_id = f'fivebar {self.backend.kind}'
        state = self.state_label
        values = {'lifecycle_state': state, 'backend': self.backend.kind,
                  'estop_latched': str(self._estop).lower(),
                  'fault': self._fault or ''}
        level, message = DiagnosticStatus.OK, 'running'
        if core is not None:
            s = core.stats.summary(time.monotonic())
            values.update({
                'rate_hz_target': f'{core.rate_hz:g}',
                'rate_hz_achieved': f'{s["rate_hz"]:.2f}',
                'period_jitter_p50_us': f'{s["jitter_p50"] * 1e6:.1f}',
                'period_jitter_p99_us': f'{s["jitter_p99"] * 1e6:.1f}',
                'period_jitter_max_us': f'{s["jitter_max"] * 1e6:.1f}',
                'cycles': str(core.cycles),
                'overruns': str(core.overruns),
                'watchdog_trips': str(core.watchdog.trips),
                'watchdog_tripped': str(core.watchdog.tripped).lower(),
                'saturations': str(core.saturations),
                'daq_errors': str(core.daq_errors),
                'commands_accepted': str(core.slot.accepted),
                'commands_rejected': str(core.slot.rejected),
                'torque_limit_nm': f'{core.torque_limit:.6g}',
                'enabled': str(bool(core.hardware.enabled)).lower(),
                'output_volts': ', '.join(f'{v:.4f}' for v in core.hardware.last_voltages),
            })
            if core.controller is not None:
                c = core.compute.summary()
                values.update({
                    'controller': 'in-process',
                    'controller_compute_p50_us': f'{c["p50"] * 1e6:.1f}',
                    'controller_compute_p99_us': f'{c["p99"] * 1e6:.1f}',
                    'controller_compute_max_us': f'{c["max"] * 1e6:.1f}',
                    'controller_answers': str(core.controller_answers),
                    'controller_errors': str(core.controller_errors),
                    'controller_last_error': core.controller_error or '',
                })
        if self._fault:
            level, message = DiagnosticStatus.ERROR, f'fault: {self._fault}'
        elif state != 'active':
            level, message = DiagnosticStatus.WARN, f'not active ({state}): outputs 0 V'
        elif self._estop:
            level, message = DiagnosticStatus.WARN, 'e-stop latched: outputs 0 V, enable low'
        elif core is not None and core.watchdog.tripped:
            level, message = DiagnosticStatus.WARN, 'watchdog tripped: no command, outputs 0 V'
        status.level = level
        status.message = message
        status.values = [KeyValue(key=k, value=v) for k, v in values.items()]
        array = DiagnosticArray()
        array.header.stamp = self.get_clock().now().to_msg()
        array.status = [status]
        self._diag_pub.publish(array)

    def flush(self, timeout: float = 0.5) -> None:
        """Wait (bounded) until reliable subscribers acknowledged what was published."""
        try:
            self._joint_pub.wait_for_all_acked(Duration(seconds=timeout))
        except Exception:  # noqa: B902 - best effort at exit
            pass


# --------------------------------------------------------------------------- main

def make_executor(events: bool = False):
    """
    Return the executor of the node process.

    The SingleThreadedExecutor by default. With ``events`` (parameter ``events_executor``,
    default false), rclpy's experimental EventsExecutor (C++) when this rclpy has it: cheaper
    at 1 kHz of effort commands (the Python executor rebuilds its wait set for every event),
    but experimental, so opt-in.
    """
    if not events:
        return SingleThreadedExecutor()
    try:
        from rclpy.experimental import EventsExecutor
    except ImportError:
        return SingleThreadedExecutor()
    return EventsExecutor()


class StartupRefused(Exception):
    """A node of the process refuses to start; its one-line reason is logged, exit status 1."""


def run(backend: Backend, args=None, companions=None) -> int:
    """
    Run a HardwareNode until SIGINT/SIGTERM; return the process exit status.

    0 after a signal; 1 if autostart failed (e.g. no NI-DAQmx driver), a companion refused to
    start, or on an unexpected error. Whatever happens, the backend is safe-stopped and closed
    before returning.

    ``companions(hw)`` (optional) builds further nodes of the same process, e.g. the in-process
    controller of ``haptic_loop_node``; they are spun by the same executor and destroyed after
    the hardware's safe shutdown. It raises :class:`StartupRefused` to refuse with a reason.
    """
    stop = threading.Event()
    received = []

    def on_signal(signum, frame):
        received.append(signum)
        stop.set()

    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    previous = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    sys.setswitchinterval(0.0001)  # the I/O thread gets the GIL back quickly
    node = None
    others = []
    status = 0
    try:
        node = HardwareNode(backend)
        executor = make_executor(bool(node.get_parameter('events_executor').value))
        executor.add_node(node)
        if companions is not None:
            others = list(companions(node))
            for other in others:
                executor.add_node(other)
        if node.get_parameter('autostart').value and not node.autostart():
            status = 1
        else:
            while not stop.is_set() and rclpy.ok():
                executor.spin_once(timeout_sec=0.05)
            if received:
                node.get_logger().info(
                    f'{signal.Signals(received[0]).name} received: shutting down')
    except KeyboardInterrupt:
        pass
    except StartupRefused as exc:
        status = 1
        node.get_logger().fatal(f'refusing to start: {exc}')
    except BaseException as exc:  # noqa: B902 - any error still ends in a safe stop
        status = 1
        message = f'unexpected error: {_one_line(exc)}'
        if node is not None:
            node.get_logger().error(message + '\n' + traceback.format_exc())
        else:
            print(message, file=sys.stderr)
            traceback.print_exc()
    finally:
        if node is not None:
            node.safe_shutdown()  # stops the I/O thread (and an in-process controller) first
            node.flush()
        for other in others:
            other.destroy_node()
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return status


def main_daq(args=None):
    """Entry point of ``daq_node`` (NI-DAQmx backend)."""
    sys.exit(run(nidaqmx_backend(), args))


def main_fake(args=None):
    """Entry point of ``fake_hardware_node`` (simulated backend)."""
    sys.exit(run(simulated_backend(), args))


if __name__ == '__main__':
    main_fake()
