"""
ROS 2 shell around :class:`~fivebar_kinematics.kinematics.FiveBarKinematics`.

``ros2 run fivebar_kinematics kinematics_node``

Parameters (all runtime-changeable; a change is validated as a whole new geometry and refused
with its reason if the mechanism it describes is unusable, keeping the old one):

* ``l0`` .. ``l4`` (m), ``theta1_min``/``theta1_max``/``theta2_min``/``theta2_max`` (rad),
  ``fk_mode``/``elbow1``/``elbow2`` (+1/-1), ``singularity_threshold`` — the fields of
  :class:`~fivebar_kinematics.geometry.FiveBarGeometry`, with its defaults;
* ``frame_id`` (default ``fivebar_base``): the frame of the published end-effector topics.

Services ``/fivebar/inverse_kinematics`` and ``/fivebar/forward_kinematics``
(``fivebar_msgs/srv``): a request that is NaN/inf, unreachable or past a joint limit is answered
with ``success: false`` and the reason; no request can bring the node down.

Topics: subscribes ``/joint_states`` (``theta1``, ``theta2`` found by name, any order), publishes
``/fivebar/end_effector`` (PointStamped) and, when the joint state carries velocities,
``/fivebar/end_effector_velocity`` (TwistStamped, linear x/y = J·θ̇), both stamped with the
joint state's stamp. Malformed joint states are dropped with a throttled warning.
"""

import math
import sys

from fivebar_kinematics.geometry import FiveBarGeometry, GeometryError
from fivebar_kinematics.joint_state import parse_joint_state
from fivebar_kinematics.kinematics import FiveBarKinematics
from fivebar_kinematics.rig import JOINT_NAMES
from fivebar_msgs.srv import ForwardKinematics, InverseKinematics
from geometry_msgs.msg import PointStamped, TwistStamped
import numpy as np
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.logging import get_logger
from rclpy.node import Node
from sensor_msgs.msg import JointState

GEOMETRY_PARAMETERS = tuple(FiveBarGeometry().as_dict())
MODE_PARAMETERS = ('fk_mode', 'elbow1', 'elbow2')
DEFAULT_FRAME_ID = 'fivebar_base'
WARN_THROTTLE_S = 5.0
#: Below this |sin| of the angle between the distal links J does not exist (exact singularity).
SINGULAR_EPS = 1e-9

_DESCRIPTIONS = {
    'l0': 'base link O-C (m)',
    'l1': 'proximal link of motor 1, O-A (m)',
    'l2': 'distal link A-E (m)',
    'l3': 'distal link B-E (m)',
    'l4': 'proximal link of motor 2, C-B (m)',
    'fk_mode': 'forward kinematics assembly: +1 E left of A->B (thesis, y > 0), -1 the other',
    'elbow1': 'inverse kinematics branch of chain 1 (+1 thesis elbows out)',
    'elbow2': 'inverse kinematics branch of chain 2 (-1 thesis elbows out)',
    'theta1_min': 'lower joint limit of theta1 (rad)',
    'theta1_max': 'upper joint limit of theta1 (rad)',
    'theta2_min': 'lower joint limit of theta2 (rad)',
    'theta2_max': 'upper joint limit of theta2 (rad)',
    'singularity_threshold': 'flag a configuration near-singular below this sine, in [0, 1)',
    'frame_id': 'frame of the published end-effector point and velocity',
}


class ParameterError(ValueError):
    """The node's parameters do not describe a usable configuration."""


# ---------------------------------------------------------------------- pure helpers
def geometry_from_values(values):
    """
    Build a validated :class:`FiveBarGeometry` from parameter values.

    ``values`` maps parameter names to plain Python values (as ROS delivers them). Integers are
    accepted for lengths and limits; the modes must be ±1. Raises :class:`GeometryError` with a
    one-line reason for anything unusable, including a value of the wrong type.
    """
    kwargs = {}
    for name in GEOMETRY_PARAMETERS:
        if name not in values:
            continue
        value = values[name]
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise GeometryError(f'parameter {name} must be a number, got {value!r}')
        if name in MODE_PARAMETERS:
            if not (math.isfinite(value) and float(value).is_integer()):
                raise GeometryError(f'{name} must be +1 or -1, got {value!r}')
            value = int(value)
        else:
            value = float(value)
        kwargs[name] = value
    return FiveBarGeometry(**kwargs)


def check_frame_id(value):
    """Return ``value`` if it is a usable frame id, else raise :class:`ValueError`."""
    if not isinstance(value, str) or not value.strip():
        raise ValueError(f'frame_id must be a non-empty string, got {value!r}')
    return value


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
        """Declare parameters and validate them; raise :class:`ParameterError` if unusable."""
        super().__init__('kinematics_node', **kwargs)
        defaults = FiveBarGeometry().as_dict()
        for name in GEOMETRY_PARAMETERS:
            self.declare_parameter(name, defaults[name], ParameterDescriptor(
                description=_DESCRIPTIONS[name], dynamic_typing=True))
        self.declare_parameter('frame_id', DEFAULT_FRAME_ID, ParameterDescriptor(
            description=_DESCRIPTIONS['frame_id'], dynamic_typing=True))
        try:
            values = {name: self.get_parameter(name).value for name in GEOMETRY_PARAMETERS}
            geometry = geometry_from_values(values)
            self._frame_id = check_frame_id(self.get_parameter('frame_id').value)
        except (GeometryError, ValueError) as exc:
            self.destroy_node()
            raise ParameterError(str(exc)) from None
        self.kinematics = FiveBarKinematics(geometry)
        self.add_on_set_parameters_callback(self._on_set_parameters)

        self._ik_srv = self.create_service(
            InverseKinematics, 'fivebar/inverse_kinematics', self._on_inverse)
        self._fk_srv = self.create_service(
            ForwardKinematics, 'fivebar/forward_kinematics', self._on_forward)
        self._point_pub = self.create_publisher(PointStamped, 'fivebar/end_effector', 10)
        self._twist_pub = self.create_publisher(
            TwistStamped, 'fivebar/end_effector_velocity', 10)
        self._joint_sub = self.create_subscription(
            JointState, 'joint_states', self._on_joint_state, 10)
        g = geometry
        self.get_logger().info(
            f'kinematics ready: l0..l4 = {g.l0}, {g.l1}, {g.l2}, {g.l3}, {g.l4} m, '
            f'frame {self._frame_id}')

    @property
    def frame_id(self):
        """Return the frame of the published end-effector topics."""
        return self._frame_id

    # -------------------------------------------------------------- parameters
    def _on_set_parameters(self, parameters):
        """Validate a parameter change as a whole new geometry; apply it or refuse it."""
        try:
            values = self.kinematics.geometry.as_dict()
            frame_id = self._frame_id
            geometry_changed = False
            for param in parameters:
                if param.name in GEOMETRY_PARAMETERS:
                    values[param.name] = param.value
                    geometry_changed = True
                elif param.name == 'frame_id':
                    frame_id = check_frame_id(param.value)
            kinematics = (FiveBarKinematics(geometry_from_values(values))
                          if geometry_changed else self.kinematics)
        except (GeometryError, ValueError) as exc:
            self.get_logger().warning(f'parameter change refused: {exc}')
            return SetParametersResult(successful=False, reason=str(exc))
        self.kinematics = kinematics
        self._frame_id = frame_id
        return SetParametersResult(successful=True)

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
        """Publish the end-effector position (and velocity) for one joint state."""
        try:
            theta, theta_dot = parse_joint_state(msg.name, msg.position, msg.velocity)
            position = end_effector_position(self.kinematics, theta)
        except ValueError as exc:
            self._warn_ignored(exc)
            return
        except Exception as exc:  # noqa: B902  (a message must never bring the node down)
            self._warn_ignored(f'{type(exc).__name__}: {exc}')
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

    def _warn_ignored(self, reason):
        """Log why a joint state (or its velocity) was dropped, at most once per period."""
        self.get_logger().warning(f'joint state ignored: {reason}',
                                  throttle_duration_sec=WARN_THROTTLE_S)


def main(args=None):
    """Run the node; exit non-zero with a one-line reason if the parameters are unusable."""
    rclpy.init(args=args)
    try:
        try:
            node = KinematicsNode()
        except ParameterError as exc:
            get_logger('kinematics_node').fatal(
                f'refusing to start, invalid parameters: {exc}')
            return 1
        try:
            rclpy.spin(node)
        except (KeyboardInterrupt, ExternalShutdownException):
            pass
        finally:
            node.destroy_node()
    finally:
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
