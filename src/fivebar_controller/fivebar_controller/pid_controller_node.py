"""
pid_controller_node: the thesis' joint-space PID (and the force mode) as a ROS 2 node.

A thin shell around :class:`fivebar_controller.controller.FiveBarController`:

* subscribes ``/joint_states`` (sensor_msgs/JointState, depth 1: when the node falls behind it
  answers the newest sample) and runs one control cycle per message (the DAQ sets the rate),
  ``dt`` from the message stamps;
* subscribes ``/fivebar/target`` (geometry_msgs/PointStamped, m, z ignored): the point goes to
  ``/fivebar/inverse_kinematics`` asynchronously (the control callback never waits); an
  unreachable target is rejected with the service's reason and the previous target stays;
* subscribes ``/fivebar/target_joints`` (sensor_msgs/JointState positions by name, rad);
* subscribes ``/fivebar/force_command`` (geometry_msgs/WrenchStamped, N, base frame) for the
  force mode;
* publishes ``/fivebar/effort_command`` (sensor_msgs/JointState: names + effort in N·m,
  stamped with the stamp of the joint state it answers) and ``/fivebar/controller_state``
  (fivebar_msgs/ControllerState).

Joint states older than ``max_state_age``, with NaN, or before any target → zero torque.
Target subscriptions are reliable/volatile, depth 10: they accept what ``ros2 topic pub``
sends (reliable, volatile or transient-local).

Force mode (``mode: force``, the default of ``force_controller_node``): τ = Jᵀ (F_command +
F_haptic) + feed-forward. The haptic effects are parameters (``spring.*``, ``wall.*``,
``boundary.*``, ``viscous.damping``, ``compensation.*``, ``singularity_policy``,
``control_rate_hz``, ``passivity.*``; :data:`fivebar_controller.controller.HAPTIC_PARAMETERS`),
changeable at runtime. A change is refused with the reason (in the SetParametersResult and the
log; nothing changes) when malformed or when a stiffness/damping pair lies outside the
sampled-data passivity bound for ``control_rate_hz`` (:class:`~fivebar_controller.controller.
HapticSetup`). ``ros2 param set`` sets one parameter at a time, each checked on its own: to move
a wall somewhere its stiffness no longer fits, lower the stiffness first or set both atomically.
The device model (``plant.*``, the names and defaults of fake_hardware_node's) is read at start
only. The node measures the joint-state rate from the stamps and warns when it is below
``control_rate_hz`` (walls checked for a faster loop than the real one may be unstable).

In-process (``PidControllerNode(..., inprocess=True)``, used by haptic_loop_node): no
``/joint_states`` subscription and no ``/fivebar/effort_command`` publisher; the DAQ's I/O
thread calls :meth:`PidControllerNode.control_sample` with each sample and writes the torque it
returns in the same cycle. A lock around the core serialises that thread with the target,
force and parameter callbacks of the executor thread. ``/fivebar/controller_state`` is
published from the I/O thread every ``state_decimation``-th cycle (default 1: every cycle,
also at 1 kHz; see haptic_loop_node for the cost).
"""

import array
import collections
import math
import signal
import threading
import time

from fivebar_kinematics.geometry import GeometryError
from fivebar_kinematics.kinematics import FiveBarKinematics
from fivebar_kinematics.joint_state import parse_joint_state
from fivebar_kinematics.kinematics_node import GEOMETRY_PARAMETERS, geometry_from_values
from fivebar_kinematics.rig import JOINT_NAMES, TORQUE_LIMIT
from fivebar_msgs.msg import ControllerState
from fivebar_msgs.srv import InverseKinematics
from geometry_msgs.msg import PointStamped, WrenchStamped
import numpy as np
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.logging import get_logger
from rclpy.node import Node
from rclpy.qos import QoSDurabilityPolicy, QoSProfile, QoSReliabilityPolicy
from rclpy.time import Time
from sensor_msgs.msg import JointState

from fivebar_dynamics.plant import PlantParams

from .controller import APPROACHES, FiveBarController, HAPTIC_PARAMETERS, HapticSetup, MODES
from .pid import ANTI_WINDUP_MODES, DERIVATIVE_MODES, PidConfig

WARN_THROTTLE_S = 2.0

#: What ``ros2 topic pub`` offers by default in Jazzy, and what a volatile reader accepts from
#: both volatile and transient-local writers.
COMMAND_QOS = QoSProfile(depth=10, reliability=QoSReliabilityPolicy.RELIABLE,
                         durability=QoSDurabilityPolicy.VOLATILE)

#: PID parameters: name → (default, description). Defaults: the thesis gains with the
#: improvements switched on (derivative on measurement, conditional anti-windup); the file
#: config/thesis.yaml selects the thesis' exact law.
PID_PARAMETERS = {
    'kp': (PidConfig.kp, 'proportional gain (N·m/rad)'),
    'ki': (PidConfig.ki, 'integral gain (N·m/(rad·s))'),
    'kd': (PidConfig.kd, 'derivative gain (N·m·s/rad)'),
    'derivative_on': ('measurement', f'derivative source: one of {DERIVATIVE_MODES}'),
    'derivative_filter_tau': (0.0, 'first-order derivative filter time constant (s); 0 = off'),
    'anti_windup': ('conditional', f'anti-windup: one of {ANTI_WINDUP_MODES}'),
    'kaw': (PidConfig.kaw, 'back-calculation tracking gain (1/s)'),
    'integral_limit': (math.inf, 'bound on |integral of error| (rad·s)'),
}

OTHER_PARAMETERS = {
    'torque_limit': (TORQUE_LIMIT, 'output torque limit (N·m), at most 9.5 V / 91.35'),
    'mode': ('position', f'control mode: one of {MODES}'),
    'switch_time': (0.1, 'cross-fade time when switching mode (s)'),
    'approach': ('step', f'how a Cartesian target is reached: one of {APPROACHES}'),
    'approach_speed': (0.05, 'peak end-effector speed of the min_jerk approach (m/s)'),
    'max_state_age': (0.1, 'joint states older than this get zero torque (s)'),
    'ik_service': ('fivebar/inverse_kinematics', 'inverse kinematics service name'),
    'ik_timeout': (2.0, 'give up on an inverse kinematics call after this (s)'),
}

#: Device model for the feed-forward and the passivity check: fake_hardware_node's names.
PLANT_PARAMETERS = {f'plant.{name}': value for name, value in PlantParams().to_dict().items()}

#: How far below control_rate_hz the measured joint-state rate may fall before a warning.
RATE_WARN_FRACTION = 0.9


def pid_config_from(values, base=None):
    """Build a validated :class:`PidConfig` from parameter values; ValueError if invalid."""
    base = base if base is not None else PidConfig()
    changes = {}
    for name in PID_PARAMETERS:
        if name not in values:
            continue
        value = values[name]
        if name in ('derivative_on', 'anti_windup'):
            if not isinstance(value, str):
                raise ValueError(f'{name} must be a string, got {value!r}')
        elif isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f'{name} must be a number, got {value!r}')
        else:
            value = float(value)
        changes[name] = value
    config = base.replace(**changes)
    config.validate(2)
    return config


class PidControllerNode(Node):
    """Joint-space PID position control (and force mode) on every joint-state message."""

    def __init__(self, node_name='pid_controller_node', default_mode='position',
                 inprocess=False, **kwargs):
        """
        Declare and validate parameters; raise ValueError with a reason if unusable.

        ``inprocess``: no joint-state subscription and no effort publisher; the caller runs
        :meth:`control_sample` in its I/O loop (parameter ``state_decimation`` declared).
        """
        super().__init__(node_name, **kwargs)
        self.inprocess = bool(inprocess)
        self._lock = threading.RLock()
        self._cycles = 0
        self._decimation = 1
        if self.inprocess:
            self.declare_parameter('state_decimation', 1, ParameterDescriptor(
                description='in-process: publish controller_state every N-th cycle (>= 1)'))
            self._decimation = self._decimation_from(
                self.get_parameter('state_decimation').value)
        defaults = dict(OTHER_PARAMETERS)
        defaults['mode'] = (default_mode, defaults['mode'][1])
        for name, (default, text) in {**PID_PARAMETERS, **defaults,
                                      **HAPTIC_PARAMETERS}.items():
            self.declare_parameter(name, default, ParameterDescriptor(description=text,
                                                                      dynamic_typing=True))
        for name, default in PLANT_PARAMETERS.items():
            self.declare_parameter(name, default, ParameterDescriptor(
                description='device model (see fake_hardware_node), read at start',
                dynamic_typing=True))
        geometry_defaults = FiveBarKinematics().geometry.as_dict()
        for name in GEOMETRY_PARAMETERS:
            self.declare_parameter(name, geometry_defaults[name], ParameterDescriptor(
                description='geometry (see kinematics_node)', dynamic_typing=True))
        values = {name: self.get_parameter(name).value
                  for name in list(PID_PARAMETERS) + list(OTHER_PARAMETERS)
                  + list(GEOMETRY_PARAMETERS) + list(HAPTIC_PARAMETERS)
                  + list(PLANT_PARAMETERS)}
        try:
            geometry = geometry_from_values(values)
            self.core = FiveBarController(
                FiveBarKinematics(geometry), pid_config_from(values),
                torque_limit=float(values['torque_limit']), approach=values['approach'],
                approach_speed=float(values['approach_speed']),
                switch_time=float(values['switch_time']), mode=values['mode'])
            self._max_age = self._positive(values['max_state_age'], 'max_state_age')
            self._ik_timeout = self._positive(values['ik_timeout'], 'ik_timeout')
            plant = PlantParams.from_dict({name[len('plant.'):]: values[name]
                                           for name in PLANT_PARAMETERS})
            self.haptics = HapticSetup(self.core.kinematics, plant)
            self.haptics.apply(self.core, {name: _plain(values[name])
                                           for name in HAPTIC_PARAMETERS})
        except (GeometryError, ValueError, TypeError) as exc:
            self.destroy_node()
            raise ValueError(str(exc)) from None
        self.add_on_set_parameters_callback(self._on_set_parameters)

        self._ik = self.create_client(InverseKinematics, values['ik_service'])
        self._pending = {}  # future -> (point, time sent)
        self._state_pub = self.create_publisher(ControllerState, 'fivebar/controller_state',
                                                10)
        self._state_msg = ControllerState()
        self._state_msg.header.frame_id = 'fivebar_base'
        self._state_msg.joint_names = list(JOINT_NAMES)
        self._effort_pub = None
        if not self.inprocess:
            self._effort_pub = self.create_publisher(JointState, 'fivebar/effort_command', 10)
            # Depth 1: a control cycle answers the newest sample; when the node falls behind (a
            # 1 kHz loop on a busy machine) working through a backlog of older ones only adds
            # delay.
            self.create_subscription(JointState, 'joint_states', self._on_joint_state, 1)
        self.create_subscription(PointStamped, 'fivebar/target', self._on_target,
                                 COMMAND_QOS)
        self.create_subscription(JointState, 'fivebar/target_joints', self._on_target_joints,
                                 COMMAND_QOS)
        self.create_subscription(WrenchStamped, 'fivebar/force_command', self._on_force,
                                 COMMAND_QOS)
        self.create_timer(0.5, self._expire_ik_calls)
        self._stamps = collections.deque(maxlen=201)
        self._rate = math.nan
        # (not in the first 2 s: the first window includes the DAQ's start-up)
        self._rate_warn_next = time.monotonic() + 2.0
        cfg = self.core.pid.config
        self.get_logger().info(
            f'controller ready: mode {self.core.mode}, Kp={cfg.kp} Ki={cfg.ki} Kd={cfg.kd}, '
            f'torque limit {self.core.torque_limit:.4f} N·m, approach {self.core.approach}; '
            f'haptics: {self._haptics_summary()}')

    def _haptics_summary(self):
        s = self.haptics.settings
        on = [name for name in ('spring', 'wall', 'boundary') if s[f'{name}.enabled']]
        if s['viscous.damping'] > 0.0:
            on.append('viscous')
        return (f'{", ".join(on) or "no effects"} on, passivity checked at '
                f'{s["control_rate_hz"]:g} Hz, singularity policy {s["singularity_policy"]}')

    @staticmethod
    def _decimation_from(value):
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ValueError(f'state_decimation must be an integer >= 1, got {value!r}')
        return value

    @staticmethod
    def _positive(value, name):
        if isinstance(value, bool) or not isinstance(value, (int, float)) \
                or not math.isfinite(value) or value <= 0:
            raise ValueError(f'{name} must be a positive finite number, got {value!r}')
        return float(value)

    # -------------------------------------------------------------- parameters
    def _on_set_parameters(self, parameters):
        """Validate a runtime change as a whole; apply it or refuse it with the reason."""
        values = {p.name: _plain(p.value) for p in parameters}
        try:
            decimation = self._decimation
            if 'state_decimation' in values:
                decimation = self._decimation_from(values['state_decimation'])
            if set(values) & set(GEOMETRY_PARAMETERS):
                raise ValueError('geometry parameters are read at start only; restart the node')
            if set(values) & set(PLANT_PARAMETERS):
                raise ValueError('plant.* (the device model) is read at start only; restart '
                                 'the node')
            haptic_changes = {k: v for k, v in values.items() if k in HAPTIC_PARAMETERS}
            if haptic_changes:
                parsed, why = self.haptics.check(haptic_changes)
                if parsed is None:
                    raise ValueError(why)
            pid = None
            if set(values) & set(PID_PARAMETERS):
                pid = pid_config_from(values, self.core.pid.config)
                if 'torque_limit' not in values:
                    pid = pid.replace(torque_limit=self.core.torque_limit)
            approach = values.get('approach', self.core.approach)
            speed = values.get('approach_speed', self.core.approach_speed)
            if approach not in APPROACHES:
                raise ValueError(f'approach must be one of {APPROACHES}, got {approach!r}')
            if isinstance(speed, bool) or not isinstance(speed, (int, float)) \
                    or not math.isfinite(speed) or speed <= 0:
                raise ValueError(f'approach_speed must be a positive number, got {speed!r}')
            mode = values.get('mode', self.core.mode)
            if mode not in MODES:
                raise ValueError(f'mode must be one of {MODES}, got {mode!r}')
            limit = values.get('torque_limit', self.core.torque_limit)
            FiveBarController._check_limit(limit)
            max_age = self._positive(values.get('max_state_age', self._max_age),
                                     'max_state_age')
            ik_timeout = self._positive(values.get('ik_timeout', self._ik_timeout),
                                        'ik_timeout')
            switch_time = FiveBarController._non_negative(
                values.get('switch_time', self.core.switch_time), 'switch_time')
            if 'ik_service' in values:
                raise ValueError('ik_service is read at start only')
        except (ValueError, TypeError) as exc:
            self.get_logger().warning(f'parameter change refused: {exc}')
            return SetParametersResult(successful=False, reason=str(exc))
        # Everything validated: apply (none of these can fail now), under the lock the
        # in-process control cycle takes (validation, e.g. the passivity check, runs outside
        # it; HapticSetup.apply re-checks, ~15 ms during which an in-process loop waits).
        with self._lock:
            if haptic_changes:
                self.haptics.apply(self.core, haptic_changes, checked=parsed)
            if 'torque_limit' in values:
                self.core.set_torque_limit(float(limit))
            if pid is not None:
                self.core.set_pid_config(pid.replace(torque_limit=self.core.torque_limit))
            self.core.set_approach(approach, float(speed))
            self.core.switch_time = switch_time
            self._max_age, self._ik_timeout = max_age, ik_timeout
            self._decimation = decimation
            switched = mode != self.core.mode
            if switched:
                self.core.set_mode(mode)
        if haptic_changes:
            self.get_logger().info(
                'haptics changed: ' + ', '.join(f'{k}={v}' for k, v in haptic_changes.items()))
        if switched:
            self.get_logger().info(f'mode switched to {mode}')
        return SetParametersResult(successful=True)

    # -------------------------------------------------------------- targets
    def _on_target(self, msg):
        """Send a Cartesian target to inverse kinematics without waiting for the answer."""
        x, y = msg.point.x, msg.point.y
        if not (math.isfinite(x) and math.isfinite(y)):
            self.get_logger().warning(f'target rejected: not finite ({x}, {y})')
            return
        if not self._ik.service_is_ready():
            self.get_logger().warning(
                f'target ({x:.4f}, {y:.4f}) rejected: {self._ik.srv_name} is not available '
                '(is kinematics_node running?)')
            return
        request = InverseKinematics.Request()
        request.target.x, request.target.y = float(x), float(y)
        future = self._ik.call_async(request)
        self._pending[future] = ((float(x), float(y)), self.get_clock().now())
        future.add_done_callback(self._on_ik_answer)

    def _on_ik_answer(self, future):
        point, _ = self._pending.pop(future, (None, None))
        if point is None:
            return  # expired
        try:
            response = future.result()
        except Exception as exc:  # noqa: B902  (a failed call must not kill the node)
            self.get_logger().warning(f'target {point} rejected: IK call failed: {exc}')
            return
        if not response.success:
            self.get_logger().warning(
                f'target ({point[0]:.4f}, {point[1]:.4f}) rejected: {response.message}; '
                'keeping the previous target')
            return
        with self._lock:
            ok, why = self.core.set_target_point(point, tuple(response.motor_angles))
        if not ok:
            self.get_logger().warning(f'target {point} rejected: {why}')
            return
        q = np.degrees(response.motor_angles)
        self.get_logger().info(f'new target ({point[0]:.4f}, {point[1]:.4f}) m -> motor '
                               f'angles ({q[0]:.2f}, {q[1]:.2f}) deg')

    def _expire_ik_calls(self):
        now = self.get_clock().now()
        for future, (point, sent) in list(self._pending.items()):
            if (now - sent).nanoseconds * 1e-9 > self._ik_timeout:
                self._pending.pop(future, None)
                self._ik.remove_pending_request(future)
                self.get_logger().warning(f'target {point} rejected: IK call timed out')

    def _on_target_joints(self, msg):
        try:
            theta, _ = parse_joint_state(msg.name, msg.position, [])
        except ValueError as exc:
            self.get_logger().warning(f'joint target rejected: {exc}')
            return
        with self._lock:
            ok, why = self.core.set_target_joints(theta)
        if not ok:
            self.get_logger().warning(f'joint target rejected: {why}')
            return
        q = np.degrees(theta)
        self.get_logger().info(f'new joint target ({q[0]:.2f}, {q[1]:.2f}) deg')

    def _on_force(self, msg):
        with self._lock:
            ok, why = self.core.set_force_command((msg.wrench.force.x, msg.wrench.force.y))
        if not ok:
            self.get_logger().warning(f'force command rejected: {why}',
                                      throttle_duration_sec=WARN_THROTTLE_S)

    # -------------------------------------------------------------- control
    def _on_joint_state(self, msg):
        """Run one control cycle and publish the effort command and the controller state."""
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
        Run one in-process control cycle on a DAQ sample; return the torques (N·m).

        ``sample`` has ``stamp`` (builtin_interfaces/Time or None: now), ``position`` and
        ``velocity`` (joint order). Called from the DAQ's I/O thread; publishes the controller
        state every ``state_decimation``-th cycle. Never raises for a bad sample: zero torque.
        """
        stamp = sample.stamp if sample.stamp is not None else self.get_clock().now().to_msg()
        with self._lock:
            self._measure_rate(stamp)
            try:
                step = self._control_arrays(stamp, sample.position, sample.velocity)
            except Exception as exc:  # noqa: B902  (a sample must never bring the loop down)
                self.get_logger().error(f'control cycle failed, zero torque: '
                                        f'{type(exc).__name__}: {exc}',
                                        throttle_duration_sec=WARN_THROTTLE_S)
                step = self.core.zero(reason=str(exc))
            torque = np.array(step.torque, dtype=float)
            self._cycles += 1
            publish = self._cycles % self._decimation == 0
        if publish:
            self._publish_state(stamp, step)
        return torque

    def _measure_rate(self, stamp):
        """Track the joint-state rate from the stamps; warn if below control_rate_hz."""
        now = stamp.sec * 1_000_000_000 + stamp.nanosec
        stamps = self._stamps
        if stamps and not 0 < now - stamps[-1] < 1_000_000_000:
            stamps.clear()  # a gap or a clock jump: start over
        stamps.append(now)
        if len(stamps) < stamps.maxlen:
            return
        self._rate = (len(stamps) - 1) / ((stamps[-1] - stamps[0]) * 1e-9)
        assumed = self.haptics.settings['control_rate_hz']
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
        return self._control_arrays(msg.header.stamp, theta, theta_dot)

    def _control_arrays(self, stamp_msg, theta, theta_dot):
        stamp = Time.from_msg(stamp_msg)
        age = (self.get_clock().now() - stamp).nanoseconds * 1e-9
        if age > self._max_age:
            self.get_logger().warning(f'joint state is {age:.3f} s old, zero torque',
                                      throttle_duration_sec=WARN_THROTTLE_S)
            return self.core.zero(theta, theta_dot if theta_dot is not None else (0.0, 0.0),
                                  reason=f'stale joint state ({age:.3f} s)')
        return self.core.update(stamp.nanoseconds * 1e-9, theta, theta_dot)

    def _publish(self, stamp, step):
        if self._effort_pub is not None:
            effort = JointState()
            effort.header.stamp = stamp
            effort.name = list(JOINT_NAMES)
            effort.effort = [float(v) for v in step.torque]
            self._effort_pub.publish(effort)
        self._publish_state(stamp, step)

    def _publish_state(self, stamp, step):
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
        self._state_pub.publish(state)

    def publish_zero(self):
        """Publish one zero effort command (on the way out; the DAQ watchdog does the rest)."""
        self._publish(self.get_clock().now().to_msg(), self.core.zero(reason='shutting down'))


def _doubles(values):
    """Return numbers as an array.array('d') (what a float64[] field stores; no re-check)."""
    return array.array('d', np.asarray(values, dtype=float).reshape(-1).tolist())


def _plain(value):
    """Return a parameter value as plain Python (array.array and numpy arrays → list)."""
    if hasattr(value, 'tolist'):
        return value.tolist()
    if isinstance(value, tuple):
        return list(value)
    return value


def run(node_name='pid_controller_node', default_mode='position', args=None):
    """Run the controller node until Ctrl+C/SIGTERM; return the process exit code."""
    rclpy.init(args=args)
    signal.signal(signal.SIGTERM, lambda *_: rclpy.try_shutdown())
    logger = get_logger(node_name)
    try:
        try:
            node = PidControllerNode(node_name, default_mode)
        except ValueError as exc:
            logger.fatal(f'refusing to start, invalid parameters: {exc}')
            return 1
        try:
            rclpy.spin(node)
        except (KeyboardInterrupt, ExternalShutdownException):
            pass
        finally:
            if rclpy.ok():
                node.publish_zero()
            node.destroy_node()
    finally:
        rclpy.try_shutdown()
    return 0


def main(args=None):
    """Entry point of ``ros2 run fivebar_controller pid_controller_node``."""
    raise SystemExit(run('pid_controller_node', 'position', args))


if __name__ == '__main__':
    main()
