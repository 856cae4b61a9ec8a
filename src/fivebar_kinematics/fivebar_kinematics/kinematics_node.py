"""
ROS 2 shell around :class:`~fivebar_kinematics.kinematics.FiveBarKinematics`.

``ros2 run fivebar_kinematics kinematics_node [--ros-args --params-file <rig.yaml> ...]``

Parameters: :data:`NODE_SPEC`, the geometry (``GEOMETRY_SPEC`` of
:mod:`fivebar_kinematics.params`: ``l0`` .. ``l4``, assembly modes, joint limits,
``singularity_threshold``; the shared rig file's values, read-only, so a runtime change is
refused) and ``KINEMATICS_NODE_SPEC`` (``frame_id``, default ``fivebar_base``, runtime-
changeable; ``config/kinematics.yaml``). Declared with their types and ranges (``ros2 param
describe``); a bad start value stops the node with one line and exit code 1. The geometry
the node runs with is published on ``fivebar/rig_parameters``
(:class:`~fivebar_parameters.ros.RigConsensus`), and a peer that runs with another geometry
is reported.

Services ``/fivebar/inverse_kinematics`` and ``/fivebar/forward_kinematics``
(``fivebar_msgs/srv``): a request that is NaN/inf, unreachable or past a joint limit is answered
with ``success: false`` and the reason; no request can bring the node down.

Topics: subscribes ``/joint_states`` (``theta1``, ``theta2`` found by name, any order), publishes
``/fivebar/end_effector`` (PointStamped) and, when the joint state carries velocities,
``/fivebar/end_effector_velocity`` (TwistStamped, linear x/y = J·θ̇), both stamped with the
joint state's stamp. Malformed joint states are dropped with a throttled warning of one bounded
line. The subscription takes serialized messages: one larger than ``MAX_JOINT_MESSAGE_BYTES``
(64 KiB) is refused by its size before rclpy converts any element, one with an array longer
than ``MAX_JOINT_MESSAGE_LENGTH`` (16) by that length (:mod:`fivebar_kinematics.joint_state`).
"""

import sys

from fivebar_kinematics.checks import one_line
from fivebar_kinematics.joint_state import check_serialized_size, parse_joint_state
from fivebar_kinematics.kinematics import FiveBarKinematics
from fivebar_kinematics.params import (GEOMETRY_NAMES, GEOMETRY_SPEC, geometry_from,
                                       KINEMATICS_NODE_SPEC)
from fivebar_msgs.srv import ForwardKinematics, InverseKinematics
from fivebar_parameters.ros import RigConsensus, SpecParameters, StopSignals
from fivebar_parameters.spec import ParameterError
from geometry_msgs.msg import PointStamped, TwistStamped
import numpy as np
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.logging import get_logger
from rclpy.node import Node
from rclpy.serialization import deserialize_message
from rclpy.signals import SignalHandlerOptions
from sensor_msgs.msg import JointState

#: Everything the node declares: the rig's geometry and its own parameters.
NODE_SPEC = GEOMETRY_SPEC + KINEMATICS_NODE_SPEC
WARN_THROTTLE_S = 5.0
#: Longest reason in a warning about a dropped joint state (the log line stays one line).
MAX_REASON_CHARS = 240
#: Below this |sin| of the angle between the distal links J does not exist (exact singularity).
SINGULAR_EPS = 1e-9


# ---------------------------------------------------------------------- pure helpers
def end_effector_position(kin, theta):
    """
    Return the end-effector position (m) for one measured configuration ``theta`` (rad).

    Uses the array layer: a measured posture is reported even if it lies past a soft joint
    limit. Raises :class:`ValueError` when the posture cannot be assembled.
    """
    position = kin.forward(theta)
    if not np.all(np.isfinite(position)):
        raise ValueError('the distal links cannot meet at motor angles '
                         f'{np.degrees(theta).round(3).tolist()} deg')
    return position


def end_effector_velocity(kin, theta, theta_dot):
    """
    Return the end-effector velocity ``J·θ̇`` (m/s) for one measured configuration.

    Raises :class:`ValueError` where J does not exist: the distal links collinear to within
    rounding (|sin| < ``SINGULAR_EPS``), where the velocity is undefined.
    """
    if kin.singularity_measures(theta)[2] < SINGULAR_EPS:
        raise ValueError('no end-effector velocity at motor angles '
                         f'{np.degrees(theta).round(3).tolist()} deg: the distal links are '
                         'collinear (singular Jacobian)')
    velocity = kin.cartesian_velocity(theta, theta_dot)
    if not np.all(np.isfinite(velocity)):
        raise ValueError('no end-effector velocity at motor angles '
                         f'{np.degrees(theta).round(3).tolist()} deg (Jacobian not finite)')
    return velocity


# ---------------------------------------------------------------------- node
class KinematicsNode(Node):
    """Forward/inverse kinematics services and end-effector state publisher."""

    def __init__(self, **kwargs):
        """Declare and validate the parameters; raise :class:`ParameterError` if unusable."""
        super().__init__('kinematics_node', **kwargs)
        try:
            self.parameters = SpecParameters(self, NODE_SPEC, apply=self._apply)
        except ParameterError:
            self.destroy_node()
            raise
        values = self.parameters.values
        self.kinematics = FiveBarKinematics(geometry_from(values))
        self._frame_id = values['frame_id']
        self.rig = RigConsensus(self, {name: values[name] for name in GEOMETRY_NAMES})

        self._ik_srv = self.create_service(
            InverseKinematics, 'fivebar/inverse_kinematics', self._on_inverse)
        self._fk_srv = self.create_service(
            ForwardKinematics, 'fivebar/forward_kinematics', self._on_forward)
        self._point_pub = self.create_publisher(PointStamped, 'fivebar/end_effector', 10)
        self._twist_pub = self.create_publisher(
            TwistStamped, 'fivebar/end_effector_velocity', 10)
        # serialized: an oversized message is refused by its size before rclpy converts it
        self._joint_sub = self.create_subscription(
            JointState, 'joint_states', self._on_joint_state, 10, raw=True)
        g = self.kinematics.geometry
        self.get_logger().info(
            f'kinematics ready: l0..l4 = {g.l0}, {g.l1}, {g.l2}, {g.l3}, {g.l4} m, '
            f'frame {self._frame_id}')

    @property
    def frame_id(self):
        """Return the frame of the published end-effector topics."""
        return self._frame_id

    def _apply(self, changes, values):
        """Use an accepted change (only ``frame_id`` can change: the geometry is read-only)."""
        self._frame_id = values['frame_id']

    # -------------------------------------------------------------- services
    def _on_inverse(self, request, response):
        """Answer one inverse kinematics request; never raises."""
        try:
            target = (request.target.x, request.target.y)
            result = self.kinematics.solve_inverse(target)
            response.success = bool(result.ok)
            response.message = result.reason
            response.motor_angles = [float(v) for v in result.motor_angles]
            response.passive_angles = [float(v) for v in result.passive_angles]
            response.condition_number = float(result.condition_number)
            response.singularity = result.singularity
        except Exception as exc:  # noqa: B902  (a request must never bring the node down)
            response = InverseKinematics.Response()
            response.success = False
            response.message = f'internal error: {type(exc).__name__}: {exc}'
        return response

    def _on_forward(self, request, response):
        """Answer one forward kinematics request; never raises."""
        try:
            result = self.kinematics.solve_forward(np.asarray(request.motor_angles, float))
            response.success = bool(result.ok)
            response.message = result.reason
            response.end_effector.x = float(result.position[0])
            response.end_effector.y = float(result.position[1])
            response.end_effector.z = 0.0
            response.passive_angles = [float(v) for v in result.passive_angles]
            response.jacobian = [float(v) for v in np.asarray(result.jacobian).reshape(4)]
            response.singularity = result.singularity
        except Exception as exc:  # noqa: B902  (a request must never bring the node down)
            response = ForwardKinematics.Response()
            response.success = False
            response.message = f'internal error: {type(exc).__name__}: {exc}'
        return response

    # -------------------------------------------------------------- topics
    def _on_joint_state(self, msg):
        """
        Publish the end-effector position (and velocity) for one joint state.

        ``msg``: the serialized message (the subscription is ``raw=True``) or a JointState.
        """
        try:
            if isinstance(msg, bytes):  # refused by its size before rclpy converts anything
                check_serialized_size(msg, 'joint state')
                msg = deserialize_message(msg, JointState)
            # refused by its length first (MAX_JOINT_MESSAGE_LENGTH), before any conversion
            theta, theta_dot = parse_joint_state(msg.name, msg.position, msg.velocity)
            position = end_effector_position(self.kinematics, theta)
        except Exception as exc:  # noqa: B902  (a message must never bring the node down)
            self._warn_ignored(exc)
            return
        point = PointStamped()
        point.header.stamp = msg.header.stamp
        point.header.frame_id = self._frame_id
        point.point.x = float(position[0])
        point.point.y = float(position[1])
        self._point_pub.publish(point)
        if theta_dot is None:
            return
        try:
            velocity = end_effector_velocity(self.kinematics, theta, theta_dot)
        except Exception as exc:  # noqa: B902  (a message must never bring the node down)
            self._warn_ignored(exc)
            return
        twist = TwistStamped()
        twist.header.stamp = msg.header.stamp
        twist.header.frame_id = self._frame_id
        twist.twist.linear.x = float(velocity[0])
        twist.twist.linear.y = float(velocity[1])
        self._twist_pub.publish(twist)

    def _warn_ignored(self, exc):
        """Log why a joint state (or its velocity) was dropped: one bounded line per period."""
        self.get_logger().warning(f'joint state ignored: {one_line(exc, limit=MAX_REASON_CHARS)}',
                                  throttle_duration_sec=WARN_THROTTLE_S)


def main(args=None):
    """
    Run the node until SIGINT/SIGTERM; return the process exit status.

    0 after a signal; 1 with one log line if the parameters are unusable. Signals as in
    daq_node: rclpy's own handlers off, ours only set a flag the spin loop checks, so no
    KeyboardInterrupt ever reaches rclpy's cleanup (``ros2 launch`` passes a terminal's Ctrl+C
    on, so a node there gets SIGINT twice). After a first signal, later ones are ignored for
    the rest of the process: nothing can interrupt the way out.
    """
    with StopSignals() as stop:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
        node = None
        try:
            try:
                node = KinematicsNode()
            except ParameterError as exc:
                get_logger('kinematics_node').fatal(
                    f'refusing to start, invalid parameters: {one_line(exc)}')
                return 1
            executor = SingleThreadedExecutor()
            executor.add_node(node)
            while not stop.is_set() and rclpy.ok():
                executor.spin_once(timeout_sec=0.05)
            if stop.received:
                node.get_logger().info(f'{stop.name} received: shutting '
                                       'down')
        finally:
            if node is not None:
                node.destroy_node()
            rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
