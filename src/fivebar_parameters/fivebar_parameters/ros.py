"""
The rclpy binding of a :class:`~fivebar_parameters.spec.Spec` (node layer).

:class:`SpecParameters` declares every parameter of a node's spec with a statically typed
``ParameterDescriptor`` (type, description with unit and range, read-only, and a
FloatingPointRange / IntegerRange for scalars, so ``ros2 param describe`` shows the
constraints and rclpy itself refuses a value of another type, out of range, or an attempt to
undeclare it), validates the values given at start (a bad one raises
:class:`~fivebar_parameters.spec.ParameterError`: the node exits with one line), and keeps the
values valid at runtime:

* the set-parameters callback validates a change as a whole (the spec's rules and cross checks,
  then the node's own ``validate`` hook) and refuses it with the reason, changing nothing;
* the post-set callback hands the validated values to the node's ``apply`` hook.

:class:`RigConsensus` publishes the shared rig values a node runs with (latched) and reports a
node whose values differ (``fivebar/rig_parameters``), so two nodes can never silently run
with different geometry, amplifier gain or limits.

:class:`StopSignals` is the one signal handling of every fivebar process: the first
SIGINT/SIGTERM only sets a flag the spin loop checks (rclpy's own handlers are off, so no
KeyboardInterrupt ever reaches rclpy's cleanup), later ones are ignored to the end.
"""

import signal
import threading
from typing import Any, Callable, Dict, Mapping, Optional

from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                ParameterType, SetParametersResult)
from rclpy.parameter import Parameter

from .spec import ParameterError, plain, short, Spec  # noqa: F401  (plain re-exported)

_TYPES = {
    'bool': ParameterType.PARAMETER_BOOL,
    'int': ParameterType.PARAMETER_INTEGER,
    'float': ParameterType.PARAMETER_DOUBLE,
    'str': ParameterType.PARAMETER_STRING,
    'bool[]': ParameterType.PARAMETER_BOOL_ARRAY,
    'int[]': ParameterType.PARAMETER_INTEGER_ARRAY,
    'float[]': ParameterType.PARAMETER_DOUBLE_ARRAY,
    'str[]': ParameterType.PARAMETER_STRING_ARRAY,
}

#: Longest reason written to the log for a refused change (a log line stays a line).
MAX_LOG_CHARS = 300
#: Longest reason returned to the caller (the reply carries the whole reason, still bounded).
MAX_REPLY_CHARS = 2000


def short_text(text: str, limit: int) -> str:
    """Return ``text`` cut to ``limit`` characters (with '...')."""
    return text if len(text) <= limit else text[:limit - 3] + '...'


def descriptor(param) -> ParameterDescriptor:
    """Return the ROS descriptor of one :class:`~fivebar_parameters.spec.Param`."""
    d = ParameterDescriptor(name=param.name, type=_TYPES[param.type],
                            description=param.describe(), read_only=param.read_only)
    if param.type == 'float':
        d.floating_point_range = [FloatingPointRange(from_value=float(param.min),
                                                     to_value=float(param.max), step=0.0)]
    elif param.type == 'int' and param.choices is None:
        d.integer_range = [IntegerRange(from_value=int(param.min), to_value=int(param.max),
                                        step=0)]
    constraints = []
    if param.choices is not None:
        constraints.append('one of ' + ', '.join(str(c) for c in param.choices))
    if param.is_array:
        if param.length is not None:
            constraints.append(f'{param.length} elements')
        if param.numeric:
            constraints.append(f'each in [{param.min:g}, {param.max:g}]')
    if param.unit:
        constraints.append(f'unit {param.unit}')
    d.additional_constraints = '; '.join(constraints)
    return d


def _ros_default(param, override) -> Any:
    """Return the value to declare: the override coerced to the spec's type where lossless."""
    if override is None:
        value = param.default
    else:
        value = plain(override.value)
        if param.type == 'float' and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)  # `kp: 1` in a YAML file means 1.0
        elif param.type == 'float[]' and isinstance(value, list) \
                and all(isinstance(v, int) and not isinstance(v, bool) for v in value):
            value = [float(v) for v in value]
    return list(value) if isinstance(value, tuple) else value


class SpecParameters:
    """
    A node's parameters declared from its spec, validated at start and on every change.

    ``validate(changes, values)``: the node's own check of a change (``changes``: the names
    being set, normalised; ``values``: the full set after the change); raise ValueError with
    the reason to refuse. ``apply(changes, values)``: called after a change was accepted (in
    the executor thread, after rclpy stored the values). Both are optional.
    """

    def __init__(self, node, spec: Spec,
                 validate: Optional[Callable[[Dict[str, Any], Dict[str, Any]], None]] = None,
                 apply: Optional[Callable[[Dict[str, Any], Dict[str, Any]], None]] = None):
        """Declare and validate; raise ParameterError with the reason for a bad start value."""
        self._node = node
        self.spec = spec
        self._validate = validate
        self._apply = apply
        self._lock = threading.Lock()
        self._pending = None
        overrides = getattr(node, '_parameter_overrides', {}) or {}
        for param in spec:
            value = _ros_default(param, overrides.get(param.name))
            if overrides.get(param.name) is not None:
                # the override (already coerced) is what we declare; drop rclpy's raw one so a
                # YAML integer for a float parameter is not re-applied with its integer type
                overrides[param.name] = Parameter(param.name, value=value)
            try:
                node.declare_parameter(param.name, value, descriptor(param))
            except Exception as error:  # noqa: B902  (rclpy's type/range exceptions)
                raise ParameterError(f'{param.name}: {error}') from None
        raw = {p.name: plain(node.get_parameter(p.name).value) for p in spec}
        self.values = spec.validate(raw)
        node.add_on_set_parameters_callback(self._on_set)
        node.add_post_set_parameters_callback(self._on_post_set)

    def __getitem__(self, name: str) -> Any:
        """Return the current normalised value of ``name``."""
        return self.values[name]

    def check(self, changes: Mapping[str, Any]) -> Dict[str, Any]:
        """Return the full values after ``changes`` or raise ParameterError/ValueError."""
        values = self.spec.validate(changes, base=self.values)
        normalised = {name: values[name] for name in changes}
        if self._validate is not None:
            self._validate(normalised, values)
        return values

    def _on_set(self, parameters) -> SetParametersResult:
        mine = [p for p in parameters if p.name in self.spec]
        if not mine:
            return SetParametersResult(successful=True)
        for p in mine:
            if p.type_ == Parameter.Type.NOT_SET:
                return self._refuse(f'{p.name} cannot be undeclared')
        changes = {p.name: plain(p.value) for p in mine}
        try:
            values = self.check(changes)
        except (ValueError, TypeError) as error:
            return self._refuse(str(error))
        with self._lock:
            self._pending = ({name: values[name] for name in changes}, values)
        return SetParametersResult(successful=True)

    def _refuse(self, reason: str) -> SetParametersResult:
        self._node.get_logger().warning(
            f'parameter change refused: {short_text(reason, MAX_LOG_CHARS)}')
        return SetParametersResult(successful=False, reason=short_text(reason, MAX_REPLY_CHARS))

    def _on_post_set(self, parameters) -> None:
        with self._lock:
            pending, self._pending = self._pending, None
        if pending is None:
            return
        changes, values = pending
        self.values = values
        if self._apply is not None:
            self._apply(changes, values)


class RigConsensus:
    """
    Publish this node's shared rig values (latched) and report nodes whose values differ.

    ``values``: {name: number} of the shared rig spec (geometry, volts_per_nm, limits) as this
    node uses them. Every node of a session publishes on ``fivebar/rig_parameters``
    (fivebar_msgs/RigParameters, reliable, transient local), so a node started later still
    sees the others. A difference is logged as an error once per peer and kept in
    :attr:`mismatches` ({peer: reason}) for diagnostics.
    """

    TOPIC = 'fivebar/rig_parameters'
    TOLERANCE = 1e-12
    READER_DEPTH = 100

    def __init__(self, node, values: Mapping[str, float]):
        """Create the publisher and subscription and publish ``values``."""
        from fivebar_msgs.msg import RigParameters
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
        self._node = node
        self._msg_type = RigParameters
        self.mismatches: Dict[str, str] = {}
        latched = dict(reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self._name = node.get_fully_qualified_name()
        # each writer keeps its last sample; the reader keeps many: the latched samples of every
        # node of the session arrive at once when a node joins, and a depth-1 reader queue
        # would keep only one of them
        self._pub = node.create_publisher(RigParameters, self.TOPIC,
                                          QoSProfile(depth=1, **latched))
        self._sub = node.create_subscription(RigParameters, self.TOPIC, self._on_peer,
                                             QoSProfile(depth=self.READER_DEPTH, **latched))
        self.publish(values)

    def publish(self, values: Mapping[str, float]) -> None:
        """Publish (again, e.g. after a reconfigure) the values this node runs with."""
        self.values = {name: float(v) for name, v in values.items()}
        msg = self._msg_type()
        msg.node = self._name
        msg.names = list(self.values)
        msg.values = list(self.values.values())
        self._pub.publish(msg)

    def compare(self, names, values) -> str:
        """Return '' if a peer's values agree with ours, else the differences (one line)."""
        theirs = dict(zip(names, values))
        diffs = []
        for name, mine in self.values.items():
            tolerance = self.TOLERANCE * max(1.0, abs(mine))
            if name in theirs and abs(theirs[name] - mine) > tolerance:
                diffs.append(f'{name} {theirs[name]!r} there vs {mine!r} here')
        return ', '.join(diffs)

    def _on_peer(self, msg) -> None:
        if msg.node == self._name:
            return
        why = self.compare(msg.names, msg.values)
        if not why:
            self.mismatches.pop(msg.node, None)
            return
        if self.mismatches.get(msg.node) != why:
            self._node.get_logger().error(
                f'rig parameters differ from {msg.node}: {short(why, 400)}; load the same '
                'shared rig file (fivebar_kinematics/config/rig.yaml) in every node')
        self.mismatches[msg.node] = why


class StopSignals:
    """
    The signals that stop a node's spin loop, handled the same in every fivebar process.

    Use as ``with StopSignals() as stop:`` around ``rclpy.init(...,
    signal_handler_options=SignalHandlerOptions.NO)`` and the spin loop ``while not
    stop.is_set()``. The first signal sets the flag and from then on every handled signal is
    ignored for the rest of the process: ``ros2 launch`` passes a terminal's Ctrl+C on (a
    launched node gets SIGINT twice), and a Python handler left in place would be reset to the
    default by the interpreter at exit, where a late SIGINT kills the process (exit -2) or
    raises KeyboardInterrupt in an atexit callback. SIG_IGN survives to the very end. On
    leaving the block without a signal (an error, a --duration) the previous handlers return.
    """

    def __init__(self, signals=(signal.SIGINT, signal.SIGTERM)):
        """Handle ``signals`` (default SIGINT and SIGTERM) from ``__enter__`` on."""
        self.signals = tuple(signals)
        self._event = threading.Event()
        self.received = []
        self._previous = {}

    def __enter__(self) -> 'StopSignals':
        """Install the handlers."""
        self._previous = {sig: signal.signal(sig, self._on_signal) for sig in self.signals}
        return self

    def _on_signal(self, signum, frame) -> None:
        self.received.append(signum)
        self._event.set()
        for sig in self.signals:
            signal.signal(sig, signal.SIG_IGN)

    def is_set(self) -> bool:
        """Return True once a signal was received."""
        return self._event.is_set()

    @property
    def name(self) -> str:
        """Return the name of the first signal received ('' if none)."""
        return signal.Signals(self.received[0]).name if self.received else ''

    def __exit__(self, *exc_info) -> bool:
        """Put the previous handlers back unless a signal was received (then: ignored)."""
        if not self.received:
            for sig, handler in self._previous.items():
                signal.signal(sig, handler)
        return False
