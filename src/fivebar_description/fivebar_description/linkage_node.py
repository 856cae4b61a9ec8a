"""
linkage_node: the five-bar for RViz (node layer).

``ros2 run fivebar_description linkage_node --ros-args --params-file <rig.yaml>``

* subscribes ``joint_states`` (``theta1``, ``theta2`` found by name, checked; a malformed
  message or a posture that does not assemble is dropped with a throttled warning) and
  publishes ``fivebar/linkage_joint_states`` (sensor_msgs/JointState, all four joints
  ``theta1`` .. ``theta4``, same stamp; :func:`~fivebar_description.urdf.linkage_angles`) for
  robot_state_publisher, remapped to it so ``/joint_states`` stays the DAQ's;
* publishes the URDF of its geometry (:func:`~fivebar_description.urdf.urdf_from_geometry`)
  on ``robot_description`` (std_msgs/String, reliable, transient local: latched, as
  robot_state_publisher does);
* publishes ``fivebar/markers`` (visualization_msgs/MarkerArray, frame ``fivebar_base``,
  :mod:`fivebar_description.markers`): the controller's target, the end-effector point, its
  trail and the rendered force (from ``fivebar/controller_state``), the workspace outline, and
  the haptic scene (wall, spring anchor) read from the parameters ``wall.*`` / ``spring.*``
  of the node named by ``controller_node`` (its ``get_parameters`` service when it appears,
  then its ``/parameter_events``). Markers go out at ``marker_rate_hz`` when something
  changed, and all of them (the workspace too) every second, for a viewer that joins late.

The two subscriptions are best effort (they accept reliable and best-effort publishers: a
viewer on a Wi-Fi link must not slow the rig down). Parameters: :data:`NODE_SPEC` (the shared
geometry, read-only, plus :data:`~fivebar_description.params.LINKAGE_NODE_SPEC`); a bad start
value stops the node with one line and exit code 1. The geometry it runs with is published on
``fivebar/rig_parameters`` (RigConsensus). SIGINT and SIGTERM end it with exit code 0.
"""

import sys
import time

from fivebar_description import markers as mk
from fivebar_description.params import NODE_SPEC
from fivebar_description.urdf import BASE_FRAME, JOINT_NAMES, linkage_angles, \
    urdf_from_geometry
from fivebar_kinematics.checks import one_line
from fivebar_kinematics.joint_state import parse_joint_state
from fivebar_kinematics.kinematics import FiveBarKinematics
from fivebar_kinematics.params import GEOMETRY_NAMES, geometry_from
from fivebar_msgs.msg import ControllerState
from fivebar_parameters.ros import RigConsensus, SpecParameters, StopSignals
from fivebar_parameters.spec import ParameterError
from geometry_msgs.msg import Point
from rcl_interfaces.msg import ParameterEvent
from rcl_interfaces.srv import GetParameters
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.logging import get_logger
from rclpy.node import Node
from rclpy.parameter import parameter_value_to_python
from rclpy.qos import (DurabilityPolicy, qos_profile_parameter_events, QoSProfile,
                       ReliabilityPolicy)
from rclpy.signals import SignalHandlerOptions
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from visualization_msgs.msg import Marker, MarkerArray

WARN_THROTTLE_S = 5.0
#: Every marker (the workspace too) is sent again this often (s).
FULL_PERIOD_S = 1.0
#: How often the controller's parameter service is looked for (s), and how long an answer
#: may take before the request is dropped and made again (s).
SCENE_POLL_S = 0.5
SCENE_TIMEOUT_S = 5.0

LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
BEST_EFFORT = QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT)

_TYPES = {'sphere': Marker.SPHERE, 'arrow': Marker.ARROW, 'line_strip': Marker.LINE_STRIP,
          'line_list': Marker.LINE_LIST, 'triangle_list': Marker.TRIANGLE_LIST}


def resolve_node_name(name, namespace):
    """Return the fully qualified name of node ``name`` seen from ``namespace``."""
    if name.startswith('/'):
        return name
    return namespace.rstrip('/') + '/' + name


def to_marker(spec, frame_id=BASE_FRAME):
    """Return the visualization_msgs/Marker of a marker dict of :mod:`markers`."""
    msg = Marker()
    msg.header.frame_id = frame_id  # stamp 0: RViz uses the latest transform
    msg.ns = spec['ns']
    msg.id = spec['id']
    if spec['action'] == 'delete':
        msg.action = Marker.DELETE
        return msg
    msg.action = Marker.ADD
    msg.type = _TYPES[spec['type']]
    msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = spec['position']
    msg.pose.orientation.w = 1.0
    msg.scale.x, msg.scale.y, msg.scale.z = spec['scale']
    msg.color.r, msg.color.g, msg.color.b, msg.color.a = spec['color']
    msg.points = [Point(x=x, y=y, z=z) for x, y, z in spec['points']]
    return msg


class LinkageNode(Node):
    """The four joint angles, the robot description and the RViz markers of the five-bar."""

    def __init__(self, **kwargs):
        """Declare and validate the parameters; raise :class:`ParameterError` if unusable."""
        super().__init__('linkage_node', **kwargs)
        try:
            self.parameters = SpecParameters(self, NODE_SPEC, apply=self._apply)
        except ParameterError:
            self.destroy_node()
            raise
        values = self.parameters.values
        geometry = geometry_from(values)
        self.kinematics = FiveBarKinematics(geometry)
        self.urdf = urdf_from_geometry(geometry)
        self.rig = RigConsensus(self, {name: values[name] for name in GEOMETRY_NAMES})
        self._bounds = mk.reach_bounds(geometry)
        self._workspace = to_marker(mk.workspace_marker(
            mk.workspace_outline(self.kinematics, values['workspace_resolution'])))

        self._description_pub = self.create_publisher(String, 'robot_description', LATCHED)
        self._description_pub.publish(String(data=self.urdf))
        self._joint_pub = self.create_publisher(JointState, 'fivebar/linkage_joint_states', 10)
        self._marker_pub = self.create_publisher(MarkerArray, 'fivebar/markers', 10)
        self._joint_sub = self.create_subscription(JointState, 'joint_states',
                                                   self._on_joint_state, BEST_EFFORT)
        self._state_sub = self.create_subscription(ControllerState, 'fivebar/controller_state',
                                                   self._on_controller_state, BEST_EFFORT)
        self._event_sub = self.create_subscription(ParameterEvent, '/parameter_events',
                                                   self._on_parameter_event,
                                                   qos_profile_parameter_events)

        self._view = None
        self.trail = mk.Trail(values['trail_length'], values['trail_min_step'])
        self._force_scale = values['force_scale']
        self.scene = mk.Scene()
        self._scene_values = {}
        self._scene_problems = []
        self._dirty = True
        self._last_full = -float('inf')
        self._target = None
        self._client = None
        self._pending = None
        self._retarget(values['controller_node'])
        self._scene_timer = self.create_timer(SCENE_POLL_S, self._poll_scene)
        self._marker_timer = self.create_timer(1.0 / values['marker_rate_hz'], self._tick)
        self._poll_scene()
        g = geometry
        self.get_logger().info(
            f'linkage view ready: l0..l4 = {g.l0}, {g.l1}, {g.l2}, {g.l3}, {g.l4} m; '
            f'{self.resolve_topic_name("joint_states")} -> '
            f'{self.resolve_topic_name("fivebar/linkage_joint_states")}; markers on '
            f'{self.resolve_topic_name("fivebar/markers")} (frame {BASE_FRAME}); haptic scene '
            f'of {self._target}')

    # -------------------------------------------------------------- parameters
    def _apply(self, changes, values):
        """Use an accepted change (the geometry and the grid step are read-only)."""
        if 'marker_rate_hz' in changes:
            self.destroy_timer(self._marker_timer)
            self._marker_timer = self.create_timer(1.0 / values['marker_rate_hz'], self._tick)
        if 'trail_length' in changes or 'trail_min_step' in changes:
            self.trail.resize(values['trail_length'], values['trail_min_step'])
        self._force_scale = values['force_scale']
        if 'controller_node' in changes:
            self._retarget(values['controller_node'])
            self._poll_scene()
        self._dirty = True

    # -------------------------------------------------------------- joint angles
    def _on_joint_state(self, msg):
        """Publish the four joint angles of one joint state."""
        try:
            theta, _ = parse_joint_state(msg.name, msg.position, msg.velocity)
            angles = linkage_angles(self.kinematics, theta[0], theta[1])
        except ValueError as exc:
            self._warn(f'joint state ignored: {exc}')
            return
        except Exception as exc:  # noqa: B902  (a message must never bring the node down)
            self._warn(f'joint state ignored: {type(exc).__name__}: {exc}')
            return
        out = JointState()
        out.header.stamp = msg.header.stamp
        out.header.frame_id = msg.header.frame_id
        out.name = list(JOINT_NAMES)
        out.position = list(angles)
        self._joint_pub.publish(out)

    def _warn(self, text):
        self.get_logger().warning(text, throttle_duration_sec=WARN_THROTTLE_S)

    # -------------------------------------------------------------- controller state
    def _on_controller_state(self, msg):
        """Keep the latest controller state and extend the trail."""
        try:
            view = mk.ControllerView(
                mode=str(msg.mode), target=(msg.target.x, msg.target.y),
                end_effector=(msg.end_effector.x, msg.end_effector.y),
                force=(msg.force_rendered.x, msg.force_rendered.y),
                wall_penetration=float(msg.wall_penetration))
        except Exception as exc:  # noqa: B902  (a message must never bring the node down)
            self._warn(f'controller state ignored: {type(exc).__name__}: {exc}')
            return
        self._view = view
        self.trail.add(view.end_effector)
        self._dirty = True

    # -------------------------------------------------------------- haptic scene
    def _retarget(self, name):
        """Follow the parameters of node ``name`` (relative to this node's namespace)."""
        if self._client is not None:
            if self._pending is not None:
                self._client.remove_pending_request(self._pending[0])
            self.destroy_client(self._client)
        self._target = resolve_node_name(name, self.get_namespace())
        self._client = self.create_client(GetParameters, f'{self._target}/get_parameters')
        self._pending = None
        self._fetched = False
        self._was_ready = False
        self._from_events = set()
        self._scene_values = {}
        self._set_scene()

    def _poll_scene(self):
        """Ask the controller for its scene when its parameter service (re)appears."""
        now = time.monotonic()
        if self._pending is not None:
            future, since = self._pending
            if now - since < SCENE_TIMEOUT_S:
                return
            self._client.remove_pending_request(future)
            self._pending = None
        ready = self._client.service_is_ready()
        if ready and (not self._fetched or not self._was_ready):
            self._from_events = set()
            request = GetParameters.Request(names=list(mk.SCENE_PARAMETERS))
            future = self._client.call_async(request)
            client = self._client
            future.add_done_callback(lambda f: self._on_scene_answer(client, f))
            self._pending = (future, now)
        self._was_ready = ready

    def _on_scene_answer(self, client, future):
        """Take the controller's answer (names set by a newer event since stay as they are)."""
        if client is not self._client:
            return
        self._pending = None
        try:
            values = list(future.result().values)
        except Exception as exc:  # noqa: B902  (a failed call is retried)
            self._warn(f'haptic scene of {self._target} not read: {exc}')
            return
        self._fetched = True
        for name, value in zip(mk.SCENE_PARAMETERS, values):
            if name not in self._from_events:
                self._store(name, parameter_value_to_python(value))
        self._set_scene()

    def _on_parameter_event(self, event):
        """Follow the controller's scene parameters as they change."""
        if event.node != self._target:
            return
        seen = False
        for p in list(event.new_parameters) + list(event.changed_parameters):
            if p.name in mk.SCENE_PARAMETERS:
                self._store(p.name, parameter_value_to_python(p.value))
                self._from_events.add(p.name)
                seen = True
        for p in event.deleted_parameters:
            if p.name in mk.SCENE_PARAMETERS:
                self._store(p.name, None)
                self._from_events.add(p.name)
                seen = True
        if seen:
            self._set_scene()

    def _store(self, name, value):
        if value is None:
            self._scene_values.pop(name, None)
        else:
            self._scene_values[name] = list(value) if hasattr(value, 'tolist') else value

    def _set_scene(self):
        scene, problems = mk.scene_from_parameters(self._scene_values)
        if problems and problems != self._scene_problems:
            self.get_logger().warning(f'haptic scene of {self._target}: '
                                      + '; '.join(problems))
        self._scene_problems = problems
        if scene != self.scene:
            wall = ('none' if scene.wall is None else
                    f'n = ({scene.wall[0][0]:.3g}, {scene.wall[0][1]:.3g}), '
                    f'offset {scene.wall[1]:.4g} m')
            spring = ('none' if scene.spring_anchor is None else
                      f'anchor ({scene.spring_anchor[0]:.4g}, {scene.spring_anchor[1]:.4g}) m')
            self.get_logger().info(f'haptic scene of {self._target}: wall {wall}; '
                                   f'spring {spring}')
            self.scene = scene
        self._dirty = True
        self._last_full = -float('inf')

    # -------------------------------------------------------------- markers
    def marker_dicts(self):
        """Return the marker dicts of the current state (all but the workspace)."""
        view = self._view
        in_contact = view is not None and view.wall_penetration > 0.0
        end_effector = None if view is None else view.end_effector
        return (mk.state_markers(view, self.trail.points, self._force_scale)
                + mk.wall_markers(self.scene, self._bounds, in_contact)
                + mk.spring_markers(self.scene, end_effector))

    def _tick(self):
        now = time.monotonic()
        full = now - self._last_full >= FULL_PERIOD_S
        if not (self._dirty or full):
            return
        array = MarkerArray()
        array.markers = [to_marker(m) for m in self.marker_dicts()]
        if full:
            array.markers.append(self._workspace)
            self._last_full = now
        self._dirty = False
        self._marker_pub.publish(array)


def main(args=None):
    """Run the node until SIGINT/SIGTERM (exit 0); exit 1 with one line for a bad parameter."""
    status = 0
    with StopSignals() as stop:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
        node = None
        try:
            node = LinkageNode()
            executor = SingleThreadedExecutor()
            executor.add_node(node)
            while not stop.is_set() and rclpy.ok():
                executor.spin_once(timeout_sec=0.05)
        except ParameterError as exc:
            get_logger('linkage_node').fatal(f'refusing to start, invalid parameters: '
                                             f'{one_line(exc)}')
            status = 1
        except KeyboardInterrupt:
            pass
        finally:
            if node is not None:
                node.destroy_node()
            rclpy.try_shutdown()
    return status


if __name__ == '__main__':
    sys.exit(main())
