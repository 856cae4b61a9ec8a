"""
The DAQ lifecycle node of the rig, with an NI-DAQmx or a simulated backend.

``ros2 run fivebar_daq daq_node`` drives the thesis rig through NI-DAQmx;
``ros2 run fivebar_daq fake_hardware_node`` is the same node on the simulated five-bar
(`SimulatedHardware`). Topics, services, parameters, lifecycle, watchdog and safety are the same,
so a controller cannot tell them apart.

The I/O cycle (``io_process: true``, the default) runs in a real-time process of its own
(:mod:`fivebar_daq.rt_loop`, started with ``spawn``, no rclpy in it) that owns the backend:
read the encoders -> velocity -> the latest command (or an in-loop law) -> watchdog, heartbeat,
e-stop, drive -> torque limit -> write, on absolute deadlines with the ``wait_strategy``
(``sleep_spin`` with ``spin_us``, or ``busy``), SCHED_FIFO ``realtime_priority`` where granted,
optionally pinned to ``cpu``. The node talks to it only through shared memory
(:class:`~fivebar_daq.loop_client.LoopClient`): a ring of samples that a drain thread of the
node publishes as /joint_states as soon as each is written (every sample, or every n-th with
``publish_rate_hz``; none is lost at 1 kHz), latest-value mailboxes for commands, e-stop,
drive, the torque limit, the simulated hand's force and an in-loop law's parameters, and a
heartbeat the executor pets: if the node dies or hangs for ``heartbeat_timeout`` the loop
writes 0 V and drops enable by itself. If the loop process dies, the node logs it, reports it
in /diagnostics (ERROR) and goes through error processing to unconfigured (on the rig a
SIGKILLed loop leaves the DAQ holding its last voltage: the hardware watchdog is issue #12's).
``io_process: false`` keeps the older I/O thread in the node process (`IoCore` on an
`IoThread`; shares the GIL with the executor), for tests with an in-process backend and
``set_controller``.

Lifecycle (like a ros2_control hardware component):

- configure: take the (already validated) parameters, create the backend, ``configure()`` it
  (create the tasks; in process mode: start the loop process, which does so, writes 0 V and
  holds enable low). A failure (e.g. no NI-DAQmx driver) logs ONE line and fails.
- activate: 0 V on both outputs, enable high (unless e-stopped), start driving (the I/O thread;
  in process mode the loop's drive flag, confirmed by a sample).
- deactivate: 0 V, enable low (thread: stop the I/O thread and publish a last /joint_states
  with the applied, zero, effort; process: the loop keeps reading and publishing, as an
  inactive ros2_control component, every effort 0).
- cleanup / shutdown: as deactivate, then close every task (process: stop the loop process,
  which safe-stops, and publish its last sample).
- error processing (after any exception in a transition, a callback or the I/O loop): 0 V,
  enable low, close; the node ends up unconfigured.

Executor: rclpy's SingleThreadedExecutor by default. ``events_executor: true`` selects the
experimental C++ EventsExecutor, cheaper at 1 kHz of commands (figures in the package README's
benchmark table) but experimental in Jazzy and seen elsewhere to spin a core and to ignore
SIGTERM, so it is opt-in. Faults flagged by the I/O thread are picked up by a 50 Hz timer in the
executor thread, which takes the lifecycle error transition (the outputs are already at 0 V by
then).

Parameters: the shared rig spec (``fivebar_kinematics.params.RIG_SPEC``: geometry,
``volts_per_nm``, ``voltage_limit``, ``torque_limit``; ``fivebar_kinematics/config/rig.yaml``)
plus the node's own (``fivebar_daq.params``: DAQ_NODE_SPEC or FAKE_HARDWARE_SPEC), declared
statically typed with their ranges (``ros2 param describe`` shows them). A bad start value
ends the process with one line and status 1. At runtime a change is validated as a whole and
refused with the reason; everything but ``diagnostics_period`` and ``torque_limit`` is read on
configure, so it is refused while the node is configured. The node publishes its rig values on
``fivebar/rig_parameters`` and reports a node that runs with others (error log, /diagnostics).

``autostart`` (default true) walks the node to active at start-up. If that fails the process
exits with status 1 after the one-line error: ``daq_node`` on a machine without the driver says
so and names fake_hardware_node.

/joint_states: stamp = the system time taken right before the encoder read, position,
filtered finite-difference velocity, effort = the torque actually applied. The I/O cycle
never waits on ROS callbacks.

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
import sys
import time
import traceback
from typing import Callable, Optional

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from fivebar_daq.command import CommandError, parse_effort_command, sanity_bound
from fivebar_daq.hardware import DaqConfig, HardwareError, NidaqmxHardware
from fivebar_daq.io_loop import IoCore, IoThread, Sample
from fivebar_daq.loop_client import flag_set, LoopClient
from fivebar_daq.rt_loop import LoopConfig, LoopStartError
from fivebar_daq.shm import FIELD
from fivebar_daq.params import DAQ_NODE_SPEC, FAKE_HARDWARE_SPEC
from fivebar_kinematics import rig
from fivebar_kinematics.checks import one_line
from fivebar_kinematics.joint_state import check_serialized_size
from fivebar_kinematics.params import RIG_SPEC
from fivebar_parameters.ros import RigConsensus, SpecParameters, StopSignals
from fivebar_parameters.spec import ParameterError, Spec
from geometry_msgs.msg import WrenchStamped
import rclpy
from rclpy.duration import Duration
from rclpy.executors import SingleThreadedExecutor
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from rclpy.signals import SignalHandlerOptions
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

#: The line logged when both outputs are at 0 V and enable is low (tests look for it).
OUTPUTS_SAFE = 'outputs safe: 0 V, enable low'

#: How often the executor thread looks for a fault flagged by the I/O thread (s).
FAULT_POLL_PERIOD = 0.02

#: Parameters the node applies at runtime; every other one is read on configure (or at start).
RUNTIME_PARAMETERS = ('diagnostics_period', 'torque_limit')

#: How long a transition waits for the loop process to confirm what the outputs do (s).
CONFIRM_TIMEOUT = 2.0

_SEC, _NSEC = FIELD['stamp_sec'], FIELD['stamp_nsec']
_Q0, _Q1, _V0, _V1 = FIELD['q0'], FIELD['q1'], FIELD['v0'], FIELD['v1']
_TAU0, _TAU1 = FIELD['tau0'], FIELD['tau1']


#: Errors whose message says everything (no type name in front of it in a log line).
_PLAIN = (HardwareError, ValueError)

#: Longest reason in a warning about a refused message (a log line stays one line).
MAX_REASON_CHARS = 240


# --------------------------------------------------------------------------- backends

class Backend:
    """
    What distinguishes daq_node from fake_hardware_node: the node's own spec and the device.

    ``spec`` is the node-specific parameter spec (the node declares ``RIG_SPEC + spec``);
    ``create(values)`` builds an unconfigured `HardwareInterface` from the validated values of
    every declared parameter (raise ValueError or HardwareError on failure). ``simulated``
    backends also get /fivebar/external_force.
    """

    def __init__(self, kind: str, node_name: str, spec: Spec,
                 create: Callable[[dict], object], simulated: bool,
                 loop_target: Optional[Callable[[dict], tuple]] = None):
        """Describe a backend."""
        self.kind = kind
        self.node_name = node_name
        self.spec = spec
        self.create = create
        self.simulated = simulated
        #: ``loop_target(values) -> ('package.module:factory', kwargs)``: how the loop process
        #: builds the same backend (picklable kwargs); None: no loop process (io_process false)
        self.loop_target = loop_target


def _create_nidaqmx(values: dict):
    return NidaqmxHardware(DaqConfig.from_parameters(values))


def _nidaqmx_target(values: dict) -> tuple:
    return 'fivebar_daq.hardware:NidaqmxHardware', {'config': DaqConfig.from_parameters(values)}


def nidaqmx_backend() -> Backend:
    """Return the backend of ``daq_node``: the thesis rig through NI-DAQmx."""
    return Backend('nidaqmx', 'daq_node', DAQ_NODE_SPEC, _create_nidaqmx, simulated=False,
                   loop_target=_nidaqmx_target)


def _create_simulated(values: dict):
    from fivebar_daq.sim_hardware import SimulatedHardware, SimulatedHardwareConfig
    return SimulatedHardware(SimulatedHardwareConfig.from_parameters(values))


def _simulated_target(values: dict) -> tuple:
    from fivebar_daq.sim_hardware import SimulatedHardwareConfig
    return ('fivebar_daq.sim_hardware:SimulatedHardware',
            {'config': SimulatedHardwareConfig.from_parameters(values)})


def simulated_backend() -> Backend:
    """Return the backend of ``fake_hardware_node``: the simulated five-bar."""
    return Backend('simulated', 'fake_hardware_node', FAKE_HARDWARE_SPEC, _create_simulated,
                   simulated=True, loop_target=_simulated_target)


# --------------------------------------------------------------------------- the node

class HardwareNode(LifecycleNode):
    """The lifecycle DAQ node; the backend decides whether it drives the rig or the simulator."""

    def __init__(self, backend: Backend, node_name: Optional[str] = None, **kwargs):
        """
        Declare parameters, topics and services; the hardware is created on configure.

        A bad start value raises ParameterError with the reason (the node is destroyed).
        """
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
        self._client: Optional[LoopClient] = None
        self._client_for_diag: Optional[LoopClient] = None
        self._law = None  # (dotted factory, kwargs, slots) of the in-loop law
        self._law_params = None
        self._law_listener = None
        self._was_watchdog = False
        spec = RIG_SPEC + backend.spec
        self._configure_time = frozenset(
            p.name for p in spec if not p.read_only and p.name not in RUNTIME_PARAMETERS)
        try:
            #: the node's parameters (``.values``: validated and normalised; ``[name]``)
            self.parameters = SpecParameters(self, spec, validate=self._check_change,
                                             apply=self._apply_change)
        except ParameterError:
            self.destroy_node()
            raise
        self._rig = RigConsensus(self, self._rig_values())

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
        self._diag_timer = self.create_timer(self.parameters['diagnostics_period'],
                                             self._guard(self._publish_diagnostics))
        #: the I/O cycle runs in a process of its own (fivebar_daq.rt_loop), else a thread
        self.io_process = bool(self.parameters['io_process'])
        # The loop process zeroes the outputs when this heartbeat stops: it is petted from the
        # executor, so a hung executor is noticed, not only a dead process.
        self._hb_timer = self.create_timer(self._heartbeat_period(),
                                           self._guard(self._beat))
        self.get_logger().info(
            f'{self.get_name()} ({backend.kind} backend) created; '
            f'autostart={self.parameters["autostart"]}')

    # ------------------------------------------------------------------ parameters
    def _heartbeat_period(self) -> float:
        return min(0.05, self.parameters['heartbeat_timeout'] / 4.0)

    def _beat(self) -> None:
        client = self._client
        if client is not None:
            client.heartbeat()

    def _rig_values(self) -> dict:
        return {name: self.parameters[name] for name in RIG_SPEC.names}

    def _check_change(self, changes: dict, values: dict) -> None:
        """Refuse a change of a parameter read on configure while the node is configured."""
        if self._core is None and self._client is None:
            return
        fixed = sorted(name for name in changes if name in self._configure_time)
        if fixed:
            raise ValueError(f'{fixed} are read on configure: deactivate and clean up first')

    def _apply_change(self, changes: dict, values: dict) -> None:
        """Apply the runtime parameters (the others are read on the next configure)."""
        if 'diagnostics_period' in changes:
            self._diag_timer.timer_period_ns = int(round(values['diagnostics_period'] * 1e9))
        if 'torque_limit' in changes:
            core = self._core
            if core is not None:
                core.torque_limit = values['torque_limit']
            client = self._client
            if client is not None:
                client.set_torque_limit(values['torque_limit'])
            self.get_logger().info(f'torque limit now {values["torque_limit"]:.4g} N·m')
            self._rig.publish(self._rig_values())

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
                    args[1].message = f'internal error: {one_line(exc, _PLAIN)}'
                    return args[1]
                return None
        return guarded

    def _report_fault(self, where: str, exc: BaseException) -> None:
        """Safe-stop now (any thread) and let the executor thread take the error transition."""
        message = f'{where}: {one_line(exc, _PLAIN)}'
        self.get_logger().error(f'{message}; stopping outputs')
        self.get_logger().debug(''.join(traceback.format_exception(exc)))
        core = self._core
        if core is not None:
            core.fault(exc)
        elif self._hw is not None:
            self._hw.safe_stop()
        client = self._client
        if client is not None:
            client.set_drive(False)  # 0 V, enable low from the loop's next cycle
        self._fault = message
        self._fault_pending = True

    def _on_io_fault(self, exc: BaseException) -> None:
        """Call from the I/O thread after it safe-stopped: schedule the error transition."""
        self._fault = f'I/O loop: {one_line(exc, _PLAIN)}'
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

    def set_loop_law(self, law: Optional[str], law_kwargs: Optional[dict] = None,
                     law_slots: int = 32, listener=None) -> None:
        """
        Run a control law in the loop process from the next configure (io_process only).

        ``law``: ``'package.module:factory'`` built in the loop process with ``**law_kwargs``
        (picklable); None removes it. ``listener(drained)`` is called from the drain thread
        with every batch of loop records (`fivebar_daq.shm.Drained`).
        """
        if law is not None and not self.io_process:
            raise ValueError('set_loop_law needs io_process: true (the law runs in the loop '
                             'process)')
        self._law = None if law is None else (law, dict(law_kwargs or {}), int(law_slots))
        self._law_listener = listener if law is not None else None

    def set_law_params(self, values) -> None:
        """Write the in-loop law's parameters (kept for the next loop process too)."""
        self._law_params = tuple(float(v) for v in values)
        client = self._client
        if client is not None:
            client.set_law_params(self._law_params)

    @property
    def loop(self) -> Optional[LoopClient]:
        """Return the loop process client (io_process; None when unconfigured)."""
        return self._client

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
        if self.io_process:
            return self._configure_process()
        hw = None
        values = self.parameters.values
        try:
            hw = self.backend.create(values)
            core = IoCore(hw, rate_hz=values['rate_hz'], torque_limit=values['torque_limit'],
                          command_timeout=values['command_timeout'],
                          velocity_cutoff_hz=values['velocity_filter_cutoff_hz'],
                          stamp=lambda: self.get_clock().now().to_msg(),
                          estop_latched=self._estop)
            self._priority = values['realtime_priority']
            core.set_controller(self._controller)
            hw.configure()
        except Exception as exc:  # noqa: B902 - report in one line, never leave tasks open
            if hw is not None:
                hw.close()
            self.get_logger().error(f'configure failed: {one_line(exc, _PLAIN)}')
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
        if self.io_process:
            return self._activate_process()
        try:
            self._core.activate()
            self._thread = IoThread(self._core, self._publish_sample, self._on_io_fault,
                                    realtime_priority=self._priority)
            self._thread.start()
        except Exception as exc:  # noqa: B902 - activation failure: stay inactive, outputs safe
            self._stop_thread()
            self._core.deactivate()
            self.get_logger().error(f'activate failed: {one_line(exc, _PLAIN)}; {OUTPUTS_SAFE}')
            return TransitionCallbackReturn.FAILURE
        self.get_logger().info(
            'active: enable ' + (f'LOW (e-stop latched: call '
                                 f'{self.resolve_service_name("fivebar/reset")})'
                                 if self._estop else 'high') + f', publishing /joint_states at '
            f'{self._core.rate_hz:g} Hz, I/O thread {self._thread.scheduling}')
        if 'refused' in self._thread.scheduling:
            self.get_logger().warning(
                'the I/O thread runs without real-time priority: expect more jitter under load '
                '(grant CAP_SYS_NICE / an rtprio limit, or set realtime_priority: 0)')
        return TransitionCallbackReturn.SUCCESS

    # ------------------------------------------------------------------ loop process
    def _loop_config(self, values: dict) -> LoopConfig:
        if self.backend.loop_target is None:
            raise ValueError(f'the {self.backend.kind} backend cannot run in a loop process: '
                             'set io_process: false')
        target, kwargs = self.backend.loop_target(values)
        law, law_kwargs, law_slots = self._law if self._law is not None else ('', {}, 32)
        return LoopConfig(
            rate_hz=values['rate_hz'], torque_limit=values['torque_limit'],
            command_timeout=values['command_timeout'],
            heartbeat_timeout=values['heartbeat_timeout'],
            velocity_filter_cutoff_hz=values['velocity_filter_cutoff_hz'],
            wait_strategy=values['wait_strategy'], spin_us=values['spin_us'],
            realtime_priority=values['realtime_priority'], cpu=values['cpu'],
            backend=target, backend_kwargs=kwargs, law=law, law_kwargs=law_kwargs,
            law_slots=law_slots, estop_latched=self._estop, drive=False,
            exit_file=values['loop_report_file'])

    def _configure_process(self) -> TransitionCallbackReturn:
        values = self.parameters.values
        client = None
        try:
            config = self._loop_config(values)
            every = 1
            if values['publish_rate_hz'] > 0.0:
                every = max(1, int(round(config.rate_hz / values['publish_rate_hz'])))
            client = LoopClient(config, self._publish_row, self._on_loop_failure, every,
                                law_params=self._law_params)
            if self._law_listener is not None:
                client.add_listener(self._law_listener)
            if self.backend.simulated:
                client.set_external_force(*self._external_force)
            self._hb_timer.timer_period_ns = int(round(self._heartbeat_period() * 1e9))
            self._was_watchdog = False
            client.start()
        except (LoopStartError, ValueError, HardwareError) as exc:
            text = one_line(exc, _PLAIN + (LoopStartError,))
            self.get_logger().error(f'configure failed: {text}')
            return TransitionCallbackReturn.FAILURE
        self._client = client
        self._client_for_diag = client
        self._fault = None
        self.get_logger().info(
            f'configured: {self.backend.kind} backend in loop process {client.loop.pid} '
            f'({client.loop.scheduling}; {config.wait_strategy}'
            + (f' {config.spin_us:g} us' if config.wait_strategy == 'sleep_spin' else '')
            + f'), {config.rate_hz:g} Hz, /joint_states every {every} sample(s), torque limit '
            f'{config.torque_limit:.4g} N·m, command timeout {config.command_timeout:g} s, '
            f'heartbeat timeout {config.heartbeat_timeout:g} s'
            + (f', law {config.law}' if config.law else ''))
        if 'refused' in client.loop.scheduling:
            self.get_logger().warning(
                f'the loop process runs without real-time priority ({client.loop.scheduling}): '
                'expect more jitter under load (grant CAP_SYS_NICE / an rtprio limit, or set '
                'realtime_priority: 0)')
        return TransitionCallbackReturn.SUCCESS

    def _activate_process(self) -> TransitionCallbackReturn:
        client = self._client
        client.set_drive(True)
        if not client.wait_for(lambda row: flag_set(row, 'drive'), CONFIRM_TIMEOUT):
            client.set_drive(False)
            self.get_logger().error(
                f'activate failed: the loop process did not take the drive request within '
                f'{CONFIRM_TIMEOUT:g} s ({client.failure or "no answer"}); {OUTPUTS_SAFE}')
            return TransitionCallbackReturn.FAILURE
        self.get_logger().info(
            'active: enable ' + (f'LOW (e-stop latched: call '
                                 f'{self.resolve_service_name("fivebar/reset")})'
                                 if self._estop else 'high') + f', publishing /joint_states '
            f'from loop process {client.loop.pid} at {client.config.rate_hz:g} Hz'
            + (f' / {client.publish_every}' if client.publish_every > 1 else ''))
        return TransitionCallbackReturn.SUCCESS

    @staticmethod
    def _row_safe(row) -> bool:
        return (not flag_set(row, 'enabled') and row[_TAU0] == 0.0 and row[_TAU1] == 0.0)

    def _stop_drive(self) -> bool:
        """Drive off (0 V, enable low) and wait for a loop record that shows it."""
        client = self._client
        client.set_drive(False)
        return client.wait_for(lambda row: not flag_set(row, 'drive') and self._row_safe(row),
                               CONFIRM_TIMEOUT)

    def _stop_client(self) -> bool:
        """Stop the loop process (it safe-stops), publish its last records; True if safe."""
        client, self._client = self._client, None
        if client is None:
            return True
        failed = client.failure
        exit_ = client.stop()
        last = client.last
        ok = (exit_.forced != 'SIGKILL' and exit_.state in ('stopped', 'fault')
              and last is not None and flag_set(last, 'final') and self._row_safe(last))
        if failed is not None:  # killed or crashed: nothing was confirmed
            ok = False
        return ok

    def _on_loop_failure(self, text: str) -> None:
        """Drain thread: the loop process ended by itself: report, fault, let it stop."""
        self._fault = f'I/O loop process: {text}'
        self.get_logger().error(f'{self._fault}; the node goes to error processing')
        self._fault_pending = True

    def _publish_row(self, row) -> None:
        """Drain thread: publish one loop record as /joint_states."""
        msg = JointState()
        msg.header.stamp.sec = int(row[_SEC])
        msg.header.stamp.nanosec = int(row[_NSEC])
        msg.name = list(rig.JOINT_NAMES)
        msg.position = [float(row[_Q0]), float(row[_Q1])]
        msg.velocity = [float(row[_V0]), float(row[_V1])]
        msg.effort = [float(row[_TAU0]), float(row[_TAU1])]
        self._joint_pub.publish(msg)
        tripped = flag_set(row, 'watchdog')
        if tripped and not self._was_watchdog:
            client = self._client
            timeout = client.config.command_timeout if client is not None else 0.0
            self.get_logger().warning(
                f'watchdog: no valid effort command for {timeout:g} s, output set to 0 V; '
                'resumes on the next valid command', throttle_duration_sec=1.0)
        self._was_watchdog = tripped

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
        if self._hw is None and self._client is None:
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
                self.get_logger().error(f'shutdown transition failed: {one_line(exc, _PLAIN)}')
        return self.emergency_close()

    def emergency_close(self) -> bool:
        """Stop the thread and close the backend if still open (never raises)."""
        if self._hw is None and self._thread is None and self._client is None:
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
        if self._client is not None:
            return self._stop_drive()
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
        if self._client is not None:
            return self._stop_client()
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
        """
        Validate one effort command and hand it to the loop (or the I/O thread).

        Refused by its length before any element is converted (more than
        ``MAX_JOINT_MESSAGE_LENGTH`` names or efforts; given the serialized bytes of a
        ``raw=True`` subscription, by their size before rclpy converts anything:
        ``MAX_JOINT_MESSAGE_BYTES``), and rejected like NaN beyond the sanity
        bound (100 x the torque the voltage clamp lets through): output 0, counted, a
        throttled warning of one bounded line. An effort between the torque limit and that
        bound is a valid command: the loop clamps it and counts a saturation.
        """
        bound = sanity_bound(self.parameters['voltage_limit'], self.parameters['volts_per_nm'])
        client = self._client
        core = self._core
        try:
            if isinstance(msg, bytes):  # a raw subscription: refused by its size first
                try:
                    check_serialized_size(msg, 'effort command')
                except ValueError as exc:
                    raise CommandError(str(exc)) from None
                msg = deserialize_message(msg, JointState)
            torque = parse_effort_command(msg.name, msg.effort, max_abs=bound)
        except CommandError as exc:
            if client is not None:
                client.reject_command()
            elif core is not None:
                core.slot.reject()
            self.get_logger().warning(
                'effort command rejected, output set to 0: '
                f'{one_line(exc, _PLAIN, limit=MAX_REASON_CHARS)}', throttle_duration_sec=1.0)
            return
        if client is not None:
            client.send_command(float(torque[0]), float(torque[1]))
            return
        if core is None:
            self.get_logger().warning('effort command ignored: hardware not configured',
                                      throttle_duration_sec=2.0)
            return
        try:
            core.submit(list(rig.JOINT_NAMES), [float(torque[0]), float(torque[1])])
        except CommandError as exc:
            self.get_logger().warning(
                'effort command rejected, output set to 0: '
                f'{one_line(exc, _PLAIN, limit=MAX_REASON_CHARS)}', throttle_duration_sec=1.0)

    def _on_external_force(self, msg: WrenchStamped) -> None:
        """
        Take the simulated hand's force, or ignore the message with a throttled warning.

        Ignored (the previous force stays): non-finite, or larger than
        ``plant.max_external_force`` (a hand pushes with tens of newtons; the plant would
        saturate it anyway).
        """
        fx, fy = float(msg.wrench.force.x), float(msg.wrench.force.y)
        if not (math.isfinite(fx) and math.isfinite(fy)):
            self.get_logger().warning(f'external force ignored: not finite ({fx}, {fy})',
                                      throttle_duration_sec=1.0)
            return
        most = self.parameters['plant.max_external_force']
        size = math.hypot(fx, fy)
        if size > most:
            self.get_logger().warning(
                f'external force ignored: |F| = {size:.6g} N is beyond plant.max_external_force'
                f' = {most:g} N (the simulated hand; raise the parameter for a stronger one)',
                throttle_duration_sec=1.0)
            return
        self._external_force = (fx, fy)
        if self._client is not None:
            self._client.set_external_force(fx, fy)
        hw = self._hw
        if hw is not None:
            hw.set_external_force(fx, fy)

    def _on_estop(self, request, response):
        self._estop = True
        core = self._core
        ok = core.estop() if core is not None else True
        client = self._client
        if client is not None:
            client.estop()
            ok = client.wait_for(lambda row: flag_set(row, 'estop') and self._row_safe(row),
                                 CONFIRM_TIMEOUT)
        response.success = ok
        reset = self.resolve_service_name('fivebar/reset')  # e.g. /rig1/fivebar/reset
        response.message = (f'e-stop latched: 0 V, enable low until {reset}' if ok else
                            'e-stop latched but a 0 V or enable write failed: check the rig')
        self.get_logger().warning(response.message)
        return response

    def _on_reset(self, request, response):
        was = self._estop
        self._estop = False
        core = self._core
        client = self._client
        if core is not None:
            response.message = core.reset()
        elif client is not None:
            client.reset()
            response.message = (('e-stop released' if was else 'e-stop was not latched')
                                + '; output 0 until the next valid command')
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
        mismatches = dict(self._rig.mismatches)
        values['rig_mismatch'] = '; '.join(f'{peer}: {why}'
                                           for peer, why in sorted(mismatches.items()))
        level, message = DiagnosticStatus.OK, 'running'
        client = self._client or self._client_for_diag
        scheduling_refused = False
        if self._core is None and client is not None:
            values.update(self._loop_diagnostics(client))
            scheduling_refused = 'refused' in values['scheduling']
        elif core is not None:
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
        elif mismatches:
            level = DiagnosticStatus.ERROR
            message = (f'rig parameters differ from {", ".join(sorted(mismatches))}: load the '
                       'same rig.yaml in every node')
        elif state != 'active':
            level, message = DiagnosticStatus.WARN, f'not active ({state}): outputs 0 V'
        elif self._estop:
            level, message = DiagnosticStatus.WARN, 'e-stop latched: outputs 0 V, enable low'
        elif core is not None and core.watchdog.tripped:
            level, message = DiagnosticStatus.WARN, 'watchdog tripped: no command, outputs 0 V'
        elif values.get('watchdog_tripped') == 'true':
            level, message = DiagnosticStatus.WARN, 'watchdog tripped: no command, outputs 0 V'
        elif values.get('heartbeat_expired') == 'true':
            level, message = DiagnosticStatus.WARN, ('loop heartbeat expired: the node did not '
                                                     'pet the loop in time, outputs 0 V')
        elif values.get('hardware_watchdog', '').startswith('OFF') or \
                'enable line only' in values.get('hardware_watchdog', ''):
            level, message = DiagnosticStatus.WARN, (f'hardware watchdog: '
                                                     f'{values["hardware_watchdog"]}')
        elif scheduling_refused:
            level, message = DiagnosticStatus.WARN, (f'running without real-time priority: '
                                                     f'{values["scheduling"]}')
        status.level = level
        status.message = message
        status.values = [KeyValue(key=k, value=v) for k, v in values.items()]
        array = DiagnosticArray()
        array.header.stamp = self.get_clock().now().to_msg()
        array.status = [status]
        self._diag_pub.publish(array)

    def _loop_diagnostics(self, client: LoopClient) -> dict:
        c = client.counters()
        s = client.statistics()
        cfg = client.config
        last = client.last
        us = 1e6
        out = {
            'io': 'process',
            'loop_pid': str(client.loop.pid or ''),
            'loop_state': str(c['state']),
            'scheduling': str(c['scheduling']),
            'hardware_watchdog': str(c.get('hardware_watchdog', '')),
            'wait_strategy': cfg.wait_strategy,
            'spin_us': f'{cfg.spin_us:g}',
            'cpu': str(cfg.cpu),
            'rate_hz_target': f'{cfg.rate_hz:g}',
            'rate_hz_achieved': f'{s.get("rate_hz", 0.0):.2f}',
            'period_jitter_p50_us': f'{s.get("jitter_p50", 0.0) * us:.1f}',
            'period_jitter_p99_us': f'{s.get("jitter_p99", 0.0) * us:.1f}',
            'period_jitter_max_us': f'{s.get("jitter_max", 0.0) * us:.1f}',
            'missing_periods_window': str(s.get('missing', 0)),
            'stats_window_samples': str(s.get('samples', 0)),
            'cycle_time_p99_us': f'{s.get("cycle_p99", 0.0) * us:.1f}',
            'cycle_time_max_us': f'{float(c["cycle_time_max"]) * us:.1f}',
            'cycles': str(c['cycles']),
            'overruns': str(c['overruns']),
            'late_cycles': str(c['late_cycles']),
            'watchdog_trips': str(c['watchdog_trips']),
            'watchdog_tripped': str(last is not None and flag_set(last, 'watchdog')).lower(),
            'heartbeat_expiries': str(c['heartbeat_expiries']),
            'heartbeat_expired': str(last is not None
                                     and flag_set(last, 'heartbeat')).lower(),
            'saturations': str(c['saturations']),
            'commands_accepted': str(c['commands']),
            'commands_rejected': str(c['rejected']),
            'records_lost': str(client.lost),
            'published': str(client.published),
            'publish_errors': str(client.publish_errors),
            'torque_limit_nm': f'{self.parameters["torque_limit"]:.6g}',
            'enabled': str(last is not None and flag_set(last, 'enabled')).lower(),
        }
        if last is not None:
            volts = [float(rig.torque_to_volts(float(last[i]), self.parameters['volts_per_nm'],
                                               self.parameters['voltage_limit']))
                     for i in (_TAU0, _TAU1)]
            out['output_volts'] = ', '.join(f'{v:.4f}' for v in volts)
        if cfg.law:
            out.update({
                'law': cfg.law,
                'law_compute_p50_us': f'{s.get("law_p50", 0.0) * us:.1f}',
                'law_compute_p99_us': f'{s.get("law_p99", 0.0) * us:.1f}',
                'law_compute_max_us': f'{float(c["law_time_max"]) * us:.1f}',
                'law_errors': str(c['law_errors']),
                'law_last_error': str(c['law_error']),
            })
        return out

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

    0 after a signal; 1 if a start value of a parameter is refused, autostart failed (e.g. no
    NI-DAQmx driver), a companion refused to start, or on an unexpected error (one log line
    each but the last, which adds the traceback). Whatever happens, the backend is safe-stopped
    and closed before returning.

    ``companions(hw)`` (optional) builds further nodes of the same process, e.g. the in-process
    controller of ``haptic_loop_node``; they are spun by the same executor and destroyed after
    the hardware's safe shutdown. It raises :class:`StartupRefused` to refuse with a reason.
    """
    with StopSignals() as stop:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
        sys.setswitchinterval(0.0001)  # the I/O thread gets the GIL back quickly
        node = None
        others = []
        status = 0
        try:
            node = HardwareNode(backend)
            executor = make_executor(node.parameters['events_executor'])
            executor.add_node(node)
            if companions is not None:
                others = list(companions(node))
                for other in others:
                    executor.add_node(other)
            if node.parameters['autostart'] and not node.autostart():
                status = 1
            else:
                while not stop.is_set() and rclpy.ok():
                    executor.spin_once(timeout_sec=0.05)
                if stop.received:
                    node.get_logger().info(
                        f'{stop.name} received: shutting down')
        except KeyboardInterrupt:
            pass
        except StartupRefused as exc:
            status = 1
            node.get_logger().fatal(f'refusing to start: {exc}')
        except ParameterError as exc:  # a bad start value: the node was not created
            status = 1
            rclpy.logging.get_logger(backend.node_name).fatal(
                f'refusing to start: invalid parameter: {one_line(exc, _PLAIN)}')
        except BaseException as exc:  # noqa: B902 - any error still ends in a safe stop
            status = 1
            message = f'unexpected error: {one_line(exc, _PLAIN)}'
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
    return status


def main_daq(args=None):
    """Entry point of ``daq_node`` (NI-DAQmx backend)."""
    sys.exit(run(nidaqmx_backend(), args))


def main_fake(args=None):
    """Entry point of ``fake_hardware_node`` (simulated backend)."""
    sys.exit(run(simulated_backend(), args))


if __name__ == '__main__':
    main_fake()
