"""
pid_controller_node: the thesis' joint-space PID (and the force mode) as a ROS 2 lifecycle node.

A thin shell around :class:`fivebar_controller.controller.FiveBarController`, managed like the
DAQ's hardware node and ros2_controllers' controllers:

* construction declares every parameter from its spec (:func:`fivebar_controller.params.
  node_spec`: the shared rig values of ``fivebar_kinematics/config/rig.yaml`` plus the
  controller's own, with their types, units and ranges in ``ros2 param describe``); a bad start
  value makes ``ros2 run`` exit 1 with one line. The node publishes the rig values it runs with
  on ``fivebar/rig_parameters`` and reports a peer that runs with others (RigConsensus);
* configure validates the values and builds the core: the kinematics of the geometry
  parameters, the controller, the haptic setup (a haptic effect outside the passivity bound
  fails the transition with the reason), the publishers and subscriptions;
* activate starts control from scratch (no target, zero force command, fresh PID history);
* deactivate publishes one zero effort command and stops control: no effort command, no
  controller state, targets ignored while inactive;
* cleanup drops the core; ``autostart`` (default true) walks to active at start;
* with ``require_commissioning`` (the rig's launch file) activate is refused unless
  ``commissioning_file`` holds a passing commissioning result
  (:func:`fivebar_controller.commissioning.check_commissioning`): the reason is logged and in
  /diagnostics (ERROR, key ``commissioning``), the node stays inactive and up (activate it
  through the lifecycle service after ``ros2 run fivebar_bringup commission``).

While active it:

* subscribes ``/joint_states`` (sensor_msgs/JointState, depth 1: when the node falls behind it
  answers the newest sample) and runs one control cycle per message (the DAQ sets the rate),
  ``dt`` from the message stamps;
* subscribes ``/fivebar/target`` (geometry_msgs/PointStamped, m, z ignored): the point is
  solved by the node's own inverse kinematics (the library's checked ``solve_inverse``, tens of
  µs, no service hop); an unreachable target is refused with the library's reason and the
  previous target stays. kinematics_node's service gives the same answers to other users. The
  point must be in the base frame: ``header.frame_id`` empty or ``fivebar_base``
  (``fivebar_description.urdf.BASE_FRAME``, a leading '/' tolerated); any other frame is
  refused with a warning naming it (the node does not transform) and the target stays;
* subscribes ``/fivebar/target_joints`` (sensor_msgs/JointState positions by name, rad);
* subscribes ``/fivebar/force_command`` (geometry_msgs/WrenchStamped, N, base frame: another
  frame_id is refused like a target's) for the force mode. A force command expires: it is
  rendered for ``force_command_timeout`` (default 0.5 s) of sample time, then zero until the
  next command (re-send it, e.g. at 10 Hz, to hold a force); a mode switch zeroes it, so a
  force sent in position mode is never rendered after a later switch to force mode;
* publishes ``/fivebar/effort_command`` (sensor_msgs/JointState: names + effort in N·m,
  stamped with the stamp of the joint state it answers) and ``/fivebar/controller_state``
  (fivebar_msgs/ControllerState; its voltage is the torque times ``volts_per_nm``, clamped at
  ``voltage_limit``, the rig parameters the DAQ applies).

Joint states older than ``max_state_age``, with NaN, or before any target → zero torque.

Integral windup across gaps (issue #12): the PID integrates only while its output is applied.
The effort of each joint state is the torque the DAQ applied (in-process: the sample's effort,
the torques of the previous cycle); when it is exactly zero on both
joints while the controller's last command was not (e-stop latched, the DAQ's watchdog, the
DAQ not active), the integral is held (the PID runs on with it frozen). A stale, NaN or
unassembled sample (zero torque) restarts the PID's time base, and a step longer than
``max_gap`` between stamps (a restarted hardware node, a stopped process, lost samples) is not
integrated: after an e-stop, a restart or a SIGSTOP the law resumes with the integral it had.
In the loop process (below) the node sees the loop's record flags instead: while the records
are not ``commanded`` (e-stop, watchdog, heartbeat, drive off) it writes ``hold`` into the law
mailbox, and it renews a lease every 10 ms while it drains records, so a stopped or hung node
(whose heartbeat the loop then misses) also holds the law's integral after ``max_gap``.

/diagnostics (diagnostic_msgs/DiagnosticArray, one status ``<node name>: control``, every
second and at once when it changes): OK ``controlling`` / ``not active``; WARN ``no joint
states for X s`` when no joint state (in-process: no sample, in the loop process: no record)
arrived for longer than ``max_state_age`` while active (the hardware node is gone, stopped or
not publishing: no effort command is sent, which the node also logs as a throttled warning);
WARN ``output not applied: integral held`` while the DAQ does not apply the output. Keys:
``lifecycle_state``, ``mode``, ``joint_state_age_s``, ``joint_state_rate_hz``,
``hardware_gone``, ``output_applied``, ``integral_held``, and the force mode's passivity layer
(``passivity.layer``, docs/stability.md): ``passivity_layer``, ``passivity_energy_j`` (the
observed energy), ``passivity_damping_ns_per_m`` (the damping of the last cycle) and
``passivity_activations_per_s`` (from the law's report in the loop process).
Target subscriptions are reliable/volatile, depth 10: they accept what ``ros2 topic pub``
sends (reliable, volatile or transient-local).

Parameters at runtime: a change is validated as a whole in the set-parameters callback (the
spec's types, ranges and cross checks, then the haptic passivity check) and refused with the
reason, changing nothing; an accepted change is applied in the post-set callback (under the
lock the in-process loop takes). Force mode (``mode: force``, the default of
``force_controller_node``): τ = Jᵀ (F_command + F_haptic) + feed-forward, with the haptic
effects ``spring.*``, ``wall.*``, ``boundary.*``, ``viscous.damping``, ``compensation.*``,
``singularity_policy``, ``control_rate_hz`` and ``passivity.*``
(:class:`~fivebar_controller.haptic_setup.HapticSetup`). ``ros2 param set`` sets one parameter
at a time, each checked on its own: to move a wall somewhere its stiffness no longer fits,
lower the stiffness first or set both atomically. The geometry, the amplifier values and the
device model (``plant.*``) are read-only. The node measures the joint-state rate from the
stamps and warns when it is below ``control_rate_hz`` (walls checked for a faster loop than
the real one may be unstable); once measured, a ``control_rate_hz`` above it (over 0.9) is
refused (the DAQ's rate from the median stamp step, robust to skipped samples), and every
change of ``control_rate_hz`` or another ``passivity.*`` value re-runs the
passivity check of the effects already accepted, so no parameter defeats that guard.

In-process (``PidControllerNode(..., inprocess=True)``, used by haptic_loop_node): no
``/joint_states`` subscription and no ``/fivebar/effort_command`` publisher; the DAQ's I/O
thread calls :meth:`PidControllerNode.control_sample` with each sample and writes the torque it
returns in the same cycle (while inactive it returns one zero torque, then nothing: the DAQ's
watchdog and command topic take over). A lock around the core serialises that thread with the
target, force, parameter and lifecycle callbacks of the executor thread.
``/fivebar/controller_state`` is published from the I/O thread every ``state_decimation``-th
cycle (default 1: every cycle).

Law in the loop process (:meth:`PidControllerNode.attach_loop`, haptic_loop_node with the
hardware node's ``io_process`` true): the control law runs in the DAQ's real-time loop process
as :class:`fivebar_controller.loop_law.ControllerLaw`, built there from
:meth:`~PidControllerNode.law_kwargs`. The node then computes nothing per sample: it keeps its
core for the inverse kinematics of targets, the validation of force commands and the haptic
passivity check, and encodes every change (configure, activate, deactivate, targets, force
command, accepted parameters) into the law mailbox (:func:`~fivebar_controller.loop_law.
encode_params`) that it writes with the hardware node's ``set_law_params``.
``/fivebar/controller_state`` is built from the loop's ring records (the joint-state sample
plus the law's report, :func:`~fivebar_controller.loop_law.decode_report`) in the hardware
node's drain thread (:meth:`~PidControllerNode.on_loop_samples`), every ``state_decimation``-th
record, only while the node is active. Not active (also before the first activation): the law
answers zero torque once, then no command, and the loop's watchdog holds 0 V.

Ctrl+C / SIGTERM: the node deactivates (one last zero effort command while the context is
valid; if it is not, the reason is logged and the DAQ's watchdog zeroes the output) and takes
the lifecycle shutdown transition.
"""

import array
import collections
import math
import threading
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from fivebar_description.urdf import BASE_FRAME
from fivebar_kinematics.checks import one_line, short_repr
from fivebar_kinematics.joint_state import check_joint_arrays, parse_joint_state
from fivebar_kinematics.params import RIG_SPEC
from fivebar_kinematics.rig import JOINT_NAMES
from fivebar_msgs.msg import ControllerState
from fivebar_parameters.ros import RigConsensus, SpecParameters, StopSignals
from geometry_msgs.msg import PointStamped, WrenchStamped
import numpy as np
import rclpy
from rclpy.duration import Duration
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.logging import get_logger
from rclpy.publisher import Publisher
from rclpy.qos import QoSDurabilityPolicy, QoSProfile, QoSReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from rclpy.time import Time
from sensor_msgs.msg import JointState

from .commissioning import check_commissioning
from .controller import FiveBarController
from .haptic_setup import apply_settings, HapticSetup
from . import loop_law
from .params import HAPTIC_SPEC, node_spec
from .pid import PidConfig

WARN_THROTTLE_S = 2.0

#: What ``ros2 topic pub`` offers by default in Jazzy, and what a volatile reader accepts from
#: both volatile and transient-local writers.
COMMAND_QOS = QoSProfile(depth=10, reliability=QoSReliabilityPolicy.RELIABLE,
                         durability=QoSDurabilityPolicy.VOLATILE)

#: How far below control_rate_hz the measured joint-state rate may fall before a warning.
RATE_WARN_FRACTION = 0.9

#: Period (s) of the hardware watch (no joint states for max_state_age) and of /diagnostics.
WATCH_PERIOD = 0.05
DIAGNOSTICS_PERIOD = 1.0

#: The frames a target or force command may be given in (the node does not transform).
ACCEPTED_FRAMES = ('', BASE_FRAME)


def frame_refused(frame_id):
    """Return why a message's ``frame_id`` is refused ('' when it is the base frame or empty)."""
    frame = frame_id[1:] if frame_id.startswith('/') else frame_id
    if frame in ACCEPTED_FRAMES:
        return ''
    return (f'frame_id {short_repr(frame_id)} is not {BASE_FRAME!r} (or empty): the controller '
            'does not transform, give it in the base frame')


def effort_of(names, efforts):
    """
    Return the applied torques (theta1, theta2) of a joint state's effort array, or None.

    None when the message carries no (or a malformed) effort array: the controller then
    cannot tell whether its output was applied and assumes it was. ``names`` were checked by
    ``parse_joint_state`` already.
    """
    try:
        check_joint_arrays(effort=efforts)
    except ValueError:
        return None
    names = list(names)
    if len(efforts) != len(names):
        return None
    try:
        values = [float(efforts[names.index(joint)]) for joint in JOINT_NAMES]
    except (ValueError, TypeError):
        return None
    return values if all(map(math.isfinite, values)) else None


_SUCCESS = TransitionCallbackReturn.SUCCESS
_FAILURE = TransitionCallbackReturn.FAILURE


class PidControllerNode(LifecycleNode):
    """Joint-space PID position control (and force mode) on every joint-state message."""

    def __init__(self, node_name='pid_controller_node', default_mode='position',
                 inprocess=False, **kwargs):
        """
        Declare the parameters from the spec; raise ParameterError (a ValueError) if unusable.

        ``inprocess``: no joint-state subscription and no effort publisher; the caller runs
        :meth:`control_sample` in its I/O loop (parameter ``state_decimation`` declared).
        The core is built on configure (:meth:`autostart` walks to active).
        """
        super().__init__(node_name, **kwargs)
        self.inprocess = bool(inprocess)
        self._lock = threading.RLock()
        self.core = None
        self.haptics = None
        self._active = False
        self._zero_pending = False
        self._cycles = 0
        self._checked = None  # (haptic changes, parsed settings) of the last validation
        self._entities = []
        self._state_pub = None
        self._effort_pub = None
        self.transition_error = ''
        self.commissioning_refused = ''  # why the gate refused the last activation
        try:
            self.parameters = SpecParameters(self, node_spec(default_mode, self.inprocess),
                                             validate=self._validate, apply=self._apply)
        except ValueError:
            self.destroy_node()
            raise
        values = self.parameters.values
        self._max_age = values['max_state_age']
        self._decimation = values.get('state_decimation', 1)
        self.rig = RigConsensus(self, self._rig_values(values))
        self._state_msg = ControllerState()
        self._state_msg.header.frame_id = 'fivebar_base'
        self._state_msg.joint_names = list(JOINT_NAMES)
        self._stamps = collections.deque(maxlen=201)
        self._rate = math.nan
        self._rate_warn_next = 0.0
        # law in the loop process (attach_loop)
        self._law_write = None
        self._law_fields = None
        self._law = loop_law.LawParams()
        self._law_blob = None
        self._law_targets = {0: None}  # target_seq -> Cartesian target (or None)
        self._law_lock = threading.Lock()  # serialises the mailbox writes
        self._lease_next = 0.0
        self._commanded = 0  # the record flag bit 'commanded' (attach_loop)
        # the hardware watch and /diagnostics
        self._last_sample = None  # time.monotonic() of the last joint state / sample / record
        self._gone = False
        self._held = False
        self._passivity_report = None  # (energy J, damping N·s/m, activations/s) of the law
        self._diag_next = 0.0
        self._diag_key = None
        self._diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self._watch_timer = self.create_timer(WATCH_PERIOD, self._watch)

    @staticmethod
    def _rig_values(values):
        return {name: values[name] for name in RIG_SPEC.names}

    @property
    def active(self):
        """Return whether the node is controlling (lifecycle state active)."""
        return self._active

    @property
    def state_label(self):
        """Return the current lifecycle state label ('unconfigured', 'active', ...)."""
        return self._state_machine.current_state[1]

    def _haptics_summary(self):
        s = self.haptics.settings
        on = [name for name in ('spring', 'wall', 'boundary') if s[f'{name}.enabled']]
        if s['viscous.damping'] > 0.0:
            on.append('viscous')
        return (f'{", ".join(on) or "no effects"} on, passivity checked at '
                f'{s["control_rate_hz"]:g} Hz, singularity policy {s["singularity_policy"]}')

    # -------------------------------------------------------------- lifecycle
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Validate the parameters and build the core, publishers and subscriptions."""
        try:
            values = self.parameters.values
            core = FiveBarController.from_values(values)
            haptics = HapticSetup.from_values(core.kinematics, values)
            haptics.apply(core, checked=haptics.settings)
        except Exception as exc:  # noqa: B902  (one line, the node stays unconfigured)
            return self._fail('configure', exc)
        for note in haptics.notes:
            self.get_logger().info(note)
        with self._lock:
            self.core, self.haptics = core, haptics
            self._max_age = values['max_state_age']
            self._decimation = values.get('state_decimation', 1)
        self._create_interfaces()
        self._send_law(settings=values, active=False)
        cfg = core.pid.config
        self.get_logger().info(
            f'controller configured: mode {core.mode}, Kp={cfg.kp} Ki={cfg.ki} Kd={cfg.kd}, '
            f'torque limit {core.torque_limit:.4g} N·m ({core.volts_per_nm:g} V/(N·m), '
            f'±{core.voltage_limit:g} V), approach {core.approach}; haptics: '
            f'{self._haptics_summary()}')
        return _SUCCESS

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Start control from scratch: no target, zero force command, fresh PID history."""
        values = self.parameters.values
        self.commissioning_refused = ''
        if values['require_commissioning']:
            ok, why = check_commissioning(values['commissioning_file'])
            if not ok:  # the gate (fivebar_controller.commissioning): stay inactive, say why
                self.commissioning_refused = self.transition_error = why
                self.get_logger().error(f'activation refused: {why}')
                return _FAILURE
            self.get_logger().info(why)
        with self._lock:
            self.core.reset()
            self._stamps.clear()
            self._rate = math.nan  # measured again (control_rate_hz is checked against it)
            self._zero_pending = False
            self._last_sample = time.monotonic()  # the hardware watch counts from here
            self._gone = self._held = False
            self._active = True
        self._send_law(epoch=self._law.epoch + 1, active=True, force=(0.0, 0.0),
                       target=(loop_law.TARGET_NONE, None, None), hold=False)
        # (no rate warning in the first 2 s: the first window includes the DAQ's start-up)
        self._rate_warn_next = time.monotonic() + 2.0
        self.get_logger().info(f'controller active: mode {self.core.mode}, no target yet')
        return _SUCCESS

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Publish one zero effort command and stop control."""
        self._stop_control('deactivated')
        return _SUCCESS

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Drop the core and its publishers and subscriptions."""
        self._drop_core()
        self.get_logger().info('controller cleaned up')
        return _SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Stop control (one zero command if active) and drop the core."""
        if self._active:
            self._stop_control('shutting down')
        self._drop_core()
        return _SUCCESS

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Error processing: stop control, drop the core; the node ends up unconfigured."""
        if self._active:
            self._stop_control('error processing')
        self._drop_core()
        return _SUCCESS

    def _fail(self, transition, exc):
        self.transition_error = one_line(exc)
        self.get_logger().error(f'{transition} failed: {self.transition_error}')
        return _FAILURE

    def autostart(self):
        """Walk to active (configure, activate); return whether the node is active."""
        if self.trigger_configure() != _SUCCESS:
            return False
        if self.trigger_activate() != _SUCCESS:
            return False
        return self.state_label == 'active'

    def stop(self):
        """
        Deactivate (one last zero command while the context is valid) and shut down.

        For the end of the process; never raises (it logs instead).
        """
        try:
            if self.state_label in ('unconfigured', 'inactive', 'active'):
                self.trigger_shutdown()
        except Exception as exc:  # noqa: B902  (the way out must not raise)
            get_logger(self.get_name()).error(f'shutdown transition failed: {one_line(exc)}')
            self._active = False

    def _create_interfaces(self):
        entities = [self.create_publisher(ControllerState, 'fivebar/controller_state', 10)]
        self._state_pub = entities[0]
        if not self.inprocess:
            self._effort_pub = self.create_publisher(JointState, 'fivebar/effort_command', 10)
            entities.append(self._effort_pub)
            # Depth 1: a control cycle answers the newest sample; when the node falls behind (a
            # 1 kHz loop on a busy machine) working through a backlog of older ones only adds
            # delay.
            entities.append(self.create_subscription(JointState, 'joint_states',
                                                     self._on_joint_state, 1))
        entities += [
            self.create_subscription(PointStamped, 'fivebar/target', self._on_target,
                                     COMMAND_QOS),
            self.create_subscription(JointState, 'fivebar/target_joints',
                                     self._on_target_joints, COMMAND_QOS),
            self.create_subscription(WrenchStamped, 'fivebar/force_command', self._on_force,
                                     COMMAND_QOS),
        ]
        self._entities = entities

    def _drop_core(self):
        with self._lock:
            self._active = False
            self.core = None
            self.haptics = None
            self._state_pub = None
            self._effort_pub = None
            entities, self._entities = self._entities, []
        for entity in entities:
            try:
                if isinstance(entity, Publisher):
                    self.destroy_publisher(entity)
                else:
                    self.destroy_subscription(entity)
            except Exception as exc:  # noqa: B902  (cleanup goes on)
                self.get_logger().warning(f'could not destroy {entity}: {one_line(exc)}')

    def _stop_control(self, why):
        """Stop control and publish one zero effort command (in-process: answer it once)."""
        with self._lock:
            self._active = False
            self._zero_pending = self.inprocess
        self._send_law(active=False)
        self.publish_zero(why)

    def publish_zero(self, reason='shutting down'):
        """
        Publish one zero effort command (and the controller state); never raises.

        Nothing to publish in-process (the next cycle answers zero) or when unconfigured. When
        the context is no longer valid the command cannot be sent: that is logged, and the
        DAQ's watchdog zeroes the output after its command timeout.
        """
        pub = self._effort_pub
        core = self.core
        if pub is None or core is None:
            return
        try:
            if not self.context.ok():
                get_logger(self.get_name()).warning(
                    f'{reason}: the ROS context is already shut down, no last zero command '
                    "(the DAQ's watchdog zeroes the output)")
                return
            self._publish(self.get_clock().now().to_msg(), core.zero(reason=reason))
            # bounded: e.g. on the way out the process must not end before it is delivered
            pub.wait_for_all_acked(Duration(seconds=0.5))
        except Exception as exc:  # noqa: B902  (the way out must not raise)
            get_logger(self.get_name()).warning(
                f'{reason}: could not publish the last zero command: {one_line(exc)}')

    # -------------------------------------------------------------- parameters
    def _validate(self, changes, values):
        """Refuse (ValueError with the reason) a change the spec alone cannot judge."""
        PidConfig.from_values(values, values['torque_limit']).validate(2)
        rate = self.sample_rate_hz() if 'control_rate_hz' in changes and self._active \
            else math.nan
        if math.isfinite(rate) and values['control_rate_hz'] > rate / RATE_WARN_FRACTION:
            raise ValueError(
                f'control_rate_hz = {values["control_rate_hz"]:g} Hz is above the measured '
                f'joint-state rate {rate:.1f} Hz (over {RATE_WARN_FRACTION:g}): the passivity '
                'check must not assume a faster loop than the real one')
        haptic = {k: v for k, v in changes.items() if k in HAPTIC_SPEC}
        self._checked = None
        if haptic and self.haptics is not None:
            parsed, why = self.haptics.check(haptic)
            if parsed is None:
                raise ValueError(why)
            self._checked = (haptic, parsed)
            for note in self.haptics.notes:
                self.get_logger().info(note)

    def _apply(self, changes, values):
        """Apply an accepted change (post-set, executor thread) under the core lock."""
        haptic = {k: v for k, v in changes.items() if k in HAPTIC_SPEC}
        checked, self._checked = self._checked, None
        parsed = checked[1] if checked is not None and checked[0] == haptic else None
        switched = False
        try:
            with self._lock:
                self._max_age = values['max_state_age']
                self._decimation = values.get('state_decimation', 1)
                core = self.core
                if core is not None:
                    switched = apply_settings(core, self.haptics, changes, values, parsed)
        except Exception as exc:  # noqa: B902  (validated before; never kill the executor)
            self.get_logger().error(f'applying {sorted(changes)} failed: {one_line(exc)}')
            return
        self._send_law(settings=values)
        if 'torque_limit' in changes:
            self.rig.publish(self._rig_values(values))
        if haptic:
            self.get_logger().info(
                'haptics changed: ' + ', '.join(f'{k}={v}' for k, v in haptic.items()))
        if switched:
            self._send_law(force=(0.0, 0.0))  # the switch zeroed the force command
            self.get_logger().info(f'mode switched to {values["mode"]}: force command zeroed')

    # -------------------------------------------------------------- targets
    def _inactive(self, what):
        if self._active:
            return False
        self.get_logger().warning(f'{what} ignored: the controller is {self.state_label}',
                                  throttle_duration_sec=WARN_THROTTLE_S)
        return True

    def _on_target(self, msg):
        """Solve a Cartesian target with the node's own inverse kinematics and use it."""
        x, y = msg.point.x, msg.point.y
        if not (math.isfinite(x) and math.isfinite(y)):
            self.get_logger().warning(f'target rejected: not finite ({x}, {y})')
            return
        why = frame_refused(msg.header.frame_id)
        if why:
            self.get_logger().warning(f'target rejected: {why}; keeping the previous target',
                                      throttle_duration_sec=WARN_THROTTLE_S)
            return
        if self._inactive('target'):
            return
        with self._lock:
            core = self.core
            ok, why = core.set_target_point((x, y))
            goal = core.target_joints
        if not ok:
            self.get_logger().warning(f'target ({x:.4f}, {y:.4f}) rejected: {why}; keeping '
                                      'the previous target')
            return
        self._send_law(target=(loop_law.TARGET_POINT, goal, core.target_point))
        q = np.degrees(goal)
        self.get_logger().info(f'new target ({x:.4f}, {y:.4f}) m -> motor angles '
                               f'({q[0]:.2f}, {q[1]:.2f}) deg')

    def _on_target_joints(self, msg):
        try:
            theta, _ = parse_joint_state(msg.name, msg.position, [])
        except ValueError as exc:
            self.get_logger().warning(f'joint target rejected: {exc}')
            return
        if self._inactive('joint target'):
            return
        with self._lock:
            ok, why = self.core.set_target_joints(theta)
            point = self.core.target_point
        if not ok:
            self.get_logger().warning(f'joint target rejected: {why}')
            return
        self._send_law(target=(loop_law.TARGET_JOINTS, theta, point))
        q = np.degrees(theta)
        self.get_logger().info(f'new joint target ({q[0]:.2f}, {q[1]:.2f}) deg')

    def _on_force(self, msg):
        why = frame_refused(msg.header.frame_id)
        if why:
            self.get_logger().warning(f'force command rejected: {why}; the force is unchanged',
                                      throttle_duration_sec=WARN_THROTTLE_S)
            return
        if self._inactive('force command'):
            return
        with self._lock:
            ok, why = self.core.set_force_command((msg.wrench.force.x, msg.wrench.force.y))
            force = self.core.force_command
        # force_seq: a repeated command renews the force in the law (its age restarts)
        self._send_law(force=(float(force[0]), float(force[1])),
                       force_seq=self._law.force_seq + 1)
        if not ok:
            self.get_logger().warning(f'force command rejected: {why}',
                                      throttle_duration_sec=WARN_THROTTLE_S)

    # -------------------------------------------------------------- control
    def _on_joint_state(self, msg):
        """Run one control cycle and publish the effort command and the controller state."""
        if not self._active:
            return
        self._last_sample = time.monotonic()
        self._measure_rate(msg.header.stamp)
        try:
            step = self._control(msg)
        except Exception as exc:  # noqa: B902  (a message must never bring the node down)
            self.get_logger().error(f'control cycle failed, zero torque: '
                                    f'{type(exc).__name__}: {exc}',
                                    throttle_duration_sec=WARN_THROTTLE_S)
            step = self.core.zero(reason=str(exc))
        self._publish(msg.header.stamp, step)

    def control_sample(self, sample):
        """
        Run one in-process control cycle on a DAQ sample; return the torques (N·m) or None.

        ``sample`` has ``stamp`` (builtin_interfaces/Time or None: now), ``position`` and
        ``velocity`` (joint order). Called from the DAQ's I/O thread; publishes the controller
        state every ``state_decimation``-th cycle. Never raises for a bad sample: zero torque.
        While inactive: one zero torque after the deactivation, then None (no command).
        """
        with self._lock:
            if not self._active:
                if self._zero_pending:
                    self._zero_pending = False
                    return np.zeros(len(JOINT_NAMES))
                return None
            stamp = sample.stamp if sample.stamp is not None else \
                self.get_clock().now().to_msg()
            self._last_sample = time.monotonic()
            self._measure_rate(stamp)
            try:
                # sample.effort: the torques the DAQ applied in the previous cycle
                step = self._control_arrays(stamp, sample.position, sample.velocity,
                                            getattr(sample, 'effort', None))
            except Exception as exc:  # noqa: B902  (a sample must never bring the loop down)
                self.get_logger().error(f'control cycle failed, zero torque: '
                                        f'{type(exc).__name__}: {exc}',
                                        throttle_duration_sec=WARN_THROTTLE_S)
                step = self.core.zero(reason=str(exc))
            torque = np.array(step.torque, dtype=float)
            self._held = step.held
            self._cycles += 1
            publish = self._cycles % self._decimation == 0
            state_pub = self._state_pub
        if publish and state_pub is not None:
            try:
                self._publish_state(stamp, step, state_pub)
            except Exception as exc:  # noqa: B902  (e.g. a publisher destroyed by a cleanup)
                self.get_logger().warning(f'controller_state not published: {one_line(exc)}',
                                          throttle_duration_sec=WARN_THROTTLE_S)
        return torque

    # -------------------------------------------------------------- law in the loop process
    def attach_loop(self, write, fields, flags):
        """
        Run the law in the DAQ's loop process: ``write(values)`` writes the law mailbox.

        ``write``: the hardware node's ``set_law_params``; ``fields`` / ``flags``: the ring
        record's field indices and flag bits (``fivebar_daq.shm.FIELD`` / ``FLAGS``). The
        current state (settings, lifecycle, target, force) is written at once. The hardware
        node runs :data:`~fivebar_controller.loop_law.LAW_NAME` with :meth:`law_kwargs` and
        :attr:`law_slots`, and calls :meth:`on_loop_samples` with the loop's records.
        """
        self._law_fields = (fields['stamp_sec'], fields['stamp_nsec'], fields['q0'],
                            fields['q1'], fields['v0'], fields['v1'], fields['flags'],
                            fields['law0'], int(flags['final']))
        self._commanded = int(flags['commanded'])
        self._law_write = write
        self._send_law()

    def law_kwargs(self):
        """Return the picklable kwargs of the in-loop law (the current parameter values)."""
        return loop_law.law_kwargs(self.parameters.values)

    @property
    def law_slots(self):
        """Return the number of law mailbox slots the settings need."""
        return loop_law.law_slots(self.parameters.values)

    def _send_law(self, settings=None, target=None, **changes):
        """Record a change of what the law must do and write the mailbox (if attached)."""
        with self._law_lock:
            if settings is not None:
                runtime = loop_law.runtime_settings(settings)
                self._law_blob = loop_law.encode_settings(runtime)
                changes.update(settings=runtime,
                               settings_version=self._law.settings_version + 1)
            if target is not None:
                kind, joints, point = target
                seq = self._law.target_seq + 1
                nan2 = (math.nan, math.nan)
                changes.update(
                    target_seq=seq, target_kind=kind,
                    target_joints=nan2 if joints is None else (float(joints[0]),
                                                               float(joints[1])),
                    target_point=nan2 if point is None else (float(point[0]),
                                                             float(point[1])))
                targets = self._law_targets
                targets[seq] = changes['target_point'] if point is not None else None
                for old in [k for k in targets if k < seq - 64]:
                    del targets[old]
            self._law = self._law.replace(**changes)
            write = self._law_write
            if write is None:
                return
            try:
                write(loop_law.encode_params(self._law, self._law_blob or [0.0]))
            except Exception as exc:  # noqa: B902  (never kill the executor; the log says it)
                self.get_logger().error(f'law parameters not written: {one_line(exc)}')

    def on_loop_samples(self, drained):
        """
        Publish /fivebar/controller_state from a batch of loop records (the drain thread).

        Every ``state_decimation``-th record while the node is active; records of cycles the
        law was off (the node not active yet or any more) and the loop's final record are
        skipped. Never raises.
        """
        if not self._active or self._law_fields is None:
            return
        publisher = self._state_pub
        core = self.core
        if publisher is None or core is None:
            return
        sec, nsec, _, _, _, _, flags, law0, final = self._law_fields
        decimation = self._decimation
        applied = None
        try:
            for row in drained.records.tolist():
                self._measure_rate_ns(int(row[sec]) * 1_000_000_000 + int(row[nsec]))
                self._cycles += 1
                bits = int(row[flags])
                if not bits & final and int(row[law0]) & 3 != loop_law.MODE_OFF:
                    applied = bool(bits & self._commanded)
                if self._cycles % decimation or bits & final:
                    continue
                self._publish_record(row, core, publisher)
        except Exception as exc:  # noqa: B902  (e.g. a publisher destroyed by a cleanup)
            self.get_logger().warning(f'controller_state not published: {one_line(exc)}',
                                      throttle_duration_sec=WARN_THROTTLE_S)
        self._last_sample = time.monotonic()
        self._renew_law(applied)

    def _renew_law(self, applied):
        """
        Tell the law whether the loop applied its output, and renew its lease (drain thread).

        ``applied``: the ``commanded`` flag of the newest record the law was on in (None: no
        such record in the batch). A change of ``hold`` is written at once; otherwise the
        mailbox is re-written every :data:`~fivebar_controller.loop_law.LEASE_PERIOD`.
        """
        hold = self._law.hold if applied is None else not applied
        now = time.monotonic()
        if hold == self._law.hold and now < self._lease_next:
            return
        self._lease_next = now + loop_law.LEASE_PERIOD
        self._held = hold
        self._send_law(hold=hold, lease=self._law.lease + 1)

    def _publish_record(self, row, core, publisher):
        """Fill the controller state of one loop record (sample + law report) and publish."""
        sec, nsec, iq0, iq1, iv0, iv1, _, law0, _ = self._law_fields
        status = int(row[law0])
        mode = status & 3
        if mode == loop_law.MODE_OFF:
            return
        mode_name, _, sat1, sat2, _, seq = loop_law.unpack_status(status)
        q0, q1, v0, v1 = row[iq0], row[iq1], row[iv0], row[iv1]
        tau0, tau1 = row[law0 + 1], row[law0 + 2]
        a, b, c, d, e = row[law0 + 3:law0 + 8]
        nan = math.nan
        if mode == loop_law.MODE_CODES['force']:
            desired, error, integral, derivative = (q0, q1), (0.0, 0.0), (0.0, 0.0), (0.0, 0.0)
            commanded, rendered = (a, b), loop_law.unpack_pair(c)
            depth, rate = loop_law.unpack_pair(e)
            self._passivity_report = loop_law.unpack_pair(d) + (rate,)
        else:
            desired = (a, b)
            error = (a - q0 if math.isfinite(a) else 0.0, b - q1 if math.isfinite(b) else 0.0)
            derivative = (c, d)
            integral = loop_law.unpack_pair(e)
            commanded = rendered = (0.0, 0.0)
            depth = 0.0
            self._passivity_report = (0.0, 0.0, 0.0)
        kin = core.kinematics.point(q0, q1) if math.isfinite(q0) and math.isfinite(q1) else None
        ee = (kin[0], kin[1]) if kin is not None and kin[2] is not None else (nan, nan)
        target = self._law_targets.get(seq) if mode == loop_law.MODE_CODES['position'] \
            else None
        target = target if target is not None else (nan, nan)
        vpn, vlim = core.volts_per_nm, core.voltage_limit
        state = self._state_msg
        state.header.stamp.sec = int(row[sec])
        state.header.stamp.nanosec = int(row[nsec])
        state.mode = mode_name
        state.desired = array.array('d', desired)
        state.measured = array.array('d', (q0, q1))
        state.error = array.array('d', error)
        state.velocity = array.array('d', (v0, v1))
        state.integral = array.array('d', integral)
        state.derivative = array.array('d', derivative)
        state.torque = array.array('d', (tau0, tau1))
        state.voltage = array.array('d', (_clip(tau0 * vpn, vlim), _clip(tau1 * vpn, vlim)))
        state.saturated = [sat1, sat2]
        state.target.x, state.target.y = target
        state.end_effector.x, state.end_effector.y = ee
        state.cartesian_error.x = target[0] - ee[0]
        state.cartesian_error.y = target[1] - ee[1]
        state.force_commanded.x, state.force_commanded.y = commanded
        state.force_rendered.x, state.force_rendered.y = rendered
        state.wall_penetration = depth
        (state.passivity_energy, state.passivity_damping,
         state.passivity_activations) = self._passivity_report
        publisher.publish(state)

    def _measure_rate(self, stamp):
        """Track the joint-state rate from the stamps; warn if below control_rate_hz."""
        self._measure_rate_ns(stamp.sec * 1_000_000_000 + stamp.nanosec)

    def _measure_rate_ns(self, now):
        """Track the joint-state rate from a stamp in ns; warn if below control_rate_hz."""
        stamps = self._stamps
        if stamps and not 0 < now - stamps[-1] < 1_000_000_000:
            stamps.clear()  # a gap or a clock jump: start over
        stamps.append(now)
        if len(stamps) < stamps.maxlen:
            return
        self._rate = (len(stamps) - 1) / ((stamps[-1] - stamps[0]) * 1e-9)
        haptics = self.haptics
        if haptics is None:
            return
        assumed = haptics.settings['control_rate_hz']
        # Throttled here: rclpy's own throttle runs after an expensive caller-frame lookup
        # (hundreds of µs), which at 1 kHz in the I/O thread would itself slow the loop.
        now_s = time.monotonic()
        if self._rate < RATE_WARN_FRACTION * assumed and now_s >= self._rate_warn_next:
            self._rate_warn_next = now_s + 10.0
            self.get_logger().warning(
                f'joint states arrive at {self._rate:.1f} Hz but the haptic effects were '
                f'checked for control_rate_hz = {assumed:g} Hz: set control_rate_hz to the '
                'real rate (walls rendered slower than checked may be unstable)',
                throttle_duration_sec=10.0)

    def sample_rate_hz(self):
        """
        Return the DAQ's sample rate from the recent stamps (Hz; NaN with fewer than 50).

        1 / the median stamp step: the rate the DAQ samples at even when this node skips some
        samples (depth 1 on a loaded machine); what ``control_rate_hz`` may not exceed.
        """
        for _ in range(3):  # the drain thread may append meanwhile (law in the loop)
            try:
                stamps = np.array(self._stamps, dtype=float)
                break
            except RuntimeError:
                continue
        else:
            return math.nan
        if stamps.size < 50:
            return math.nan
        steps = np.diff(stamps)
        steps = steps[steps > 0]
        return 1e9 / float(np.median(steps)) if steps.size else math.nan

    @property
    def measured_rate_hz(self):
        """Return the joint-state rate over the last 200 stamps (Hz), NaN before that."""
        return self._rate

    def _control(self, msg):
        try:
            theta, theta_dot = parse_joint_state(msg.name, msg.position, msg.velocity)
        except ValueError as exc:
            self.get_logger().warning(f'joint state rejected, zero torque: {exc}',
                                      throttle_duration_sec=WARN_THROTTLE_S)
            return self.core.zero(reason=str(exc))
        step = self._control_arrays(msg.header.stamp, theta, theta_dot,
                                    effort_of(msg.name, msg.effort))
        self._held = step.held
        return step

    def _control_arrays(self, stamp_msg, theta, theta_dot, effort=None):
        stamp = Time.from_msg(stamp_msg)
        age = (self.get_clock().now() - stamp).nanoseconds * 1e-9
        if age > self._max_age:
            self.get_logger().warning(f'joint state is {age:.3f} s old, zero torque',
                                      throttle_duration_sec=WARN_THROTTLE_S)
            return self.core.zero(theta, theta_dot if theta_dot is not None else (0.0, 0.0),
                                  reason=f'stale joint state ({age:.3f} s)')
        return self.core.update(stamp.nanoseconds * 1e-9, theta, theta_dot, effort)

    # -------------------------------------------------------------- hardware watch
    @property
    def hardware_gone(self):
        """Return whether no joint state arrived for longer than max_state_age while active."""
        return self._gone

    @property
    def integral_held(self):
        """Return whether the last cycle held the integral (the output was not applied)."""
        return self._held

    def joint_state_age(self):
        """Return the time since the last joint state (s; NaN before the first activation)."""
        last = self._last_sample
        return math.nan if last is None else time.monotonic() - last

    def _watch(self):
        """Timer: detect the hardware gone (warn, throttled) and publish /diagnostics."""
        try:
            age = self.joint_state_age()
            gone = self._active and age > self._max_age
            if gone:
                self.get_logger().warning(
                    f'no joint states for {age:.2f} s (max_state_age {self._max_age:g} s): the '
                    'hardware node is gone, stopped or not publishing; no effort command is '
                    'sent', throttle_duration_sec=WARN_THROTTLE_S)
            elif self._gone:
                self.get_logger().info('joint states are back')
            self._gone = gone
            status = self.diagnostic_status()
            key = (status.level, status.message.split(':')[0])
            now = time.monotonic()
            if key != self._diag_key or now >= self._diag_next:
                self._diag_key = key
                self._diag_next = now + DIAGNOSTICS_PERIOD
                array = DiagnosticArray()
                array.header.stamp = self.get_clock().now().to_msg()
                array.status = [status]
                self._diag_pub.publish(array)
        except Exception as exc:  # noqa: B902  (a timer must never kill the executor)
            self.get_logger().warning(f'hardware watch failed: {one_line(exc)}',
                                      throttle_duration_sec=WARN_THROTTLE_S)

    def diagnostic_status(self):
        """Return the controller's DiagnosticStatus (see the module docstring)."""
        status = DiagnosticStatus()
        status.name = f'{self.get_name()}: control'
        status.hardware_id = 'fivebar'
        age = self.joint_state_age()
        core = self.core
        label = self.state_label
        if not self._active and self.commissioning_refused:
            level, message = DiagnosticStatus.ERROR, (
                f'activation refused: {self.commissioning_refused}')
        elif not self._active:
            level, message = DiagnosticStatus.OK, f'not active ({label}): no effort command'
        elif self._gone:
            level, message = DiagnosticStatus.WARN, (
                f'no joint states for {age:.2f} s (max_state_age {self._max_age:g} s): '
                'hardware gone or stopped, no effort command')
        elif self._held:
            level, message = DiagnosticStatus.WARN, (
                'output not applied (e-stop, watchdog or DAQ inactive): integral held')
        else:
            level, message = DiagnosticStatus.OK, 'controlling'
        status.level, status.message = level, message
        values = {'lifecycle_state': label,
                  'mode': core.mode if core is not None else '',
                  'joint_state_age_s': f'{age:.3f}',
                  'joint_state_rate_hz': f'{self._rate:.1f}',
                  'hardware_gone': str(self._gone).lower(),
                  'output_applied': str(not self._held).lower(),
                  'integral_held': str(self._held).lower(),
                  'commissioning': self.commissioning_refused or 'not refused'}
        values.update(self._passivity_values(core))
        status.values = [KeyValue(key=k, value=v) for k, v in values.items()]
        return status

    def _passivity_values(self, core):
        """Return the passivity layer's /diagnostics values (the law's report in process)."""
        if core is None:
            return {}
        layer = core.passivity
        report = self._passivity_report if self._law_fields is not None else None
        energy, damping, rate = report if report is not None else (
            layer.energy, layer.damping, layer.activations_per_second)
        return {'passivity_layer': str(layer.enabled).lower(),
                'passivity_energy_j': f'{energy:.4g}',
                'passivity_damping_ns_per_m': f'{damping:.4g}',
                'passivity_activations_per_s': f'{rate:.1f}'}

    def _publish(self, stamp, step):
        if self._effort_pub is not None:
            effort = JointState()
            effort.header.stamp = stamp
            effort.name = list(JOINT_NAMES)
            effort.effort = [float(v) for v in step.torque]
            self._effort_pub.publish(effort)
        if self._state_pub is not None:
            self._publish_state(stamp, step, self._state_pub)

    def _publish_state(self, stamp, step, publisher):
        # One message object, refilled each cycle (building the nested message costs ~3x more;
        # at 1 kHz in the I/O thread that matters); publish() serialises it before returning.
        # Only one thread publishes at a time (the executor's, or in-process the I/O thread's).
        state = self._state_msg
        state.header.stamp = stamp
        state.mode = step.mode
        state.desired = _doubles(step.desired)
        state.measured = _doubles(step.measured)
        state.error = _doubles(step.error)
        state.velocity = _doubles(step.velocity)
        state.integral = _doubles(step.integral)
        state.derivative = _doubles(step.derivative)
        state.torque = _doubles(step.torque)
        state.voltage = _doubles(step.voltage)
        state.saturated = [bool(v) for v in step.saturated]
        state.target.x, state.target.y = (float(v) for v in step.target)
        state.end_effector.x, state.end_effector.y = (float(v) for v in step.end_effector)
        state.cartesian_error.x, state.cartesian_error.y = (float(v)
                                                            for v in step.cartesian_error)
        state.force_commanded.x, state.force_commanded.y = (float(v)
                                                            for v in step.force_commanded)
        state.force_rendered.x, state.force_rendered.y = (float(v) for v in step.force_rendered)
        state.wall_penetration = float(step.penetration)
        layer = self.core.passivity if step.mode == 'force' else None
        state.passivity_energy = float(layer.energy) if layer is not None else 0.0
        state.passivity_damping = float(layer.damping) if layer is not None else 0.0
        state.passivity_activations = (float(layer.activations_per_second)
                                       if layer is not None else 0.0)
        publisher.publish(state)


def _clip(value, limit):
    """Return ``value`` clipped to ±limit."""
    return -limit if value < -limit else (limit if value > limit else value)


def _doubles(values):
    """Return numbers as an array.array('d') (what a float64[] field stores; no re-check)."""
    return array.array('d', np.asarray(values, dtype=float).reshape(-1).tolist())


def run(node_name='pid_controller_node', default_mode='position', args=None):
    """
    Run the controller node until Ctrl+C/SIGTERM; return the process exit code.

    1 with one log line when a parameter is unusable (at declaration, or when autostart's
    configure refuses the values); 0 after a signal, which deactivates the node (a last zero
    effort command, sent while the context is valid) and shuts it down. Signals as in
    daq_node: rclpy's handlers off, ours only set a flag the spin loop checks. After a first
    signal later ones are ignored for the rest of the process, so a second one (``ros2
    launch`` passes a terminal's Ctrl+C on: SIGINT twice) cannot interrupt the way out.
    """
    with StopSignals() as stop:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
        node = None
        try:
            try:
                node = PidControllerNode(node_name, default_mode)
            except ValueError as exc:
                get_logger(node_name).fatal(f'refusing to start, invalid parameters: '
                                            f'{one_line(exc)}')
                return 1
            executor = SingleThreadedExecutor()
            executor.add_node(node)
            if node.parameters['autostart'] and not node.autostart() \
                    and not node.commissioning_refused:
                return 1  # the transition logged its one-line reason (the commissioning
                # gate's refusal keeps the node up, inactive, saying why in /diagnostics)
            try:
                while not stop.is_set() and rclpy.ok():
                    executor.spin_once(timeout_sec=0.05)
            except (KeyboardInterrupt, ExternalShutdownException):
                pass
            if stop.received:
                node.get_logger().info(f'{stop.name} received: shutting '
                                       'down')
        finally:
            if node is not None:
                node.stop()
                node.destroy_node()
            rclpy.try_shutdown()
    return 0


def main(args=None):
    """Entry point of ``ros2 run fivebar_controller pid_controller_node``."""
    raise SystemExit(run('pid_controller_node', 'position', args))


if __name__ == '__main__':
    main()
