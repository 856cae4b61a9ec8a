"""
Process tests of linkage_node (installed executable, through fivebar_testing.harness).

The node runs in a subprocess, as ``ros2 run`` would start it, with the shared rig file and
its package defaults. This process holds a client node and a stand-in for the controller: a
plain rclpy node named ``pid_controller_node`` that declares the haptic-scene parameters
(wall.*, spring.*), so the scene markers are tested without the real controller.
"""

import itertools
import math
import os
import signal
import time

from fivebar_description.urdf import JOINT_NAMES, linkage_angles, urdf_from_geometry
from fivebar_kinematics.kinematics import FiveBarKinematics
from fivebar_msgs.msg import ControllerState
from fivebar_testing import harness as testing
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from visualization_msgs.msg import Marker, MarkerArray

DEG = math.radians
KIN = FiveBarKinematics()
READY = 'linkage view ready'
NODE_TIMEOUT = 30.0
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
RUNS = itertools.count()
SCENE = {'wall.enabled': True, 'wall.normal': [0.0, 1.0], 'wall.offset': 0.17,
         'wall.stiffness': 8.0, 'spring.enabled': True, 'spring.anchor': [0.04, 0.16]}


class Probe:
    """The client node, the stand-in controller, one executor, and what was received."""

    def __init__(self):
        """Create both nodes, the publishers and the subscriptions."""
        self.node = rclpy.create_node('test_linkage_node_client')
        self.controller = rclpy.create_node('pid_controller_node')
        for name, value in SCENE.items():
            self.controller.declare_parameter(name, value)
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        self.executor.add_node(self.controller)
        self.joint_states = []
        self.latest = {}  # (ns, id) -> the last Marker received
        self.arrays = 0
        self.joint_pub = self.node.create_publisher(JointState, '/joint_states', 10)
        self.state_pub = self.node.create_publisher(ControllerState,
                                                    '/fivebar/controller_state', 10)
        self.node.create_subscription(JointState, '/fivebar/linkage_joint_states',
                                      self.joint_states.append, 10)
        self.node.create_subscription(MarkerArray, '/fivebar/markers', self._on_markers, 10)

    def _on_markers(self, array):
        self.arrays += 1
        for m in array.markers:
            self.latest[(m.ns, m.id)] = m

    def spin_until(self, predicate, timeout=NODE_TIMEOUT):
        """Spin both nodes until ``predicate()``; return it."""
        return testing.spin_until(self.node, predicate, timeout, executor=self.executor)

    def publish_until(self, publisher, msg, predicate, timeout=NODE_TIMEOUT):
        """Publish ``msg`` every 0.1 s until ``predicate()``; return whether it held."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            publisher.publish(msg)
            if self.spin_until(predicate, 0.1):
                return True
        return False

    def shown(self, ns, marker_id=0):
        """Return the last marker (ns, id) if it was added (not deleted), else None."""
        m = self.latest.get((ns, marker_id))
        return m if m is not None and m.action == Marker.ADD else None

    def close(self):
        """Destroy both nodes."""
        self.executor.shutdown()
        self.controller.destroy_node()
        self.node.destroy_node()


@pytest.fixture(scope='module')
def probe():
    """Return a :class:`Probe` in this test process's own ROS domain."""
    testing.setup_test_domain()
    rclpy.init()
    p = Probe()
    try:
        yield p
    finally:
        p.close()
        rclpy.try_shutdown()


def config_args(*extra):
    """Return the parameter-file arguments the launch file gives (rig file, defaults)."""
    from ament_index_python.packages import get_package_share_directory
    files = [os.path.join(get_package_share_directory('fivebar_description'), 'config',
                          'linkage_node.yaml')]
    rig = os.path.join(get_package_share_directory('fivebar_kinematics'), 'config',
                       'rig.yaml')
    if os.path.isfile(rig):
        files.insert(0, rig)
    args = ['--ros-args']
    for path in files:
        args += ['--params-file', path]
    return args + list(extra)


def start_node(proc, **kwargs):
    """Start linkage_node in ``proc`` and wait for its ready line; return ``proc``."""
    proc.start('fivebar_description', 'linkage_node', **kwargs)
    assert proc.wait_for_log(READY, NODE_TIMEOUT), proc.log()
    return proc


@pytest.fixture(scope='module')
def node_proc(probe):
    """Return a running linkage_node (the stand-in controller exists before it starts)."""
    with testing.NodeProcess('linkage_node') as proc:
        start_node(proc, args=config_args())
        yield proc
        assert proc.alive(), proc.log()
        assert proc.stop() == 0, proc.log()
        assert 'Traceback' not in proc.log(), proc.log()


def joint_state(sec, names, positions):
    """Return a JointState stamped ``sec`` s + 250 ns."""
    msg = JointState()
    msg.header.stamp.sec = sec
    msg.header.stamp.nanosec = 250
    msg.name = list(names)
    msg.position = [float(v) for v in positions]
    return msg


def angles_for(probe, sec):
    """Return the received linkage joint state stamped ``sec``, or None."""
    return next((m for m in probe.joint_states if m.header.stamp.sec == sec), None)


# ---------------------------------------------------------------------- angles, description
def test_robot_description_is_latched(probe, node_proc):
    received = []
    sub = probe.node.create_subscription(String, '/robot_description', received.append,
                                         LATCHED)
    try:
        assert probe.spin_until(lambda: received), node_proc.log()
        assert received[0].data == urdf_from_geometry()
    finally:
        probe.node.destroy_subscription(sub)


@pytest.mark.parametrize('sec, theta', [(1001, (DEG(90), DEG(90))),
                                        (1002, (DEG(135), DEG(45))),
                                        (1003, (DEG(120), DEG(20)))])
def test_four_joint_angles(probe, node_proc, sec, theta):
    # the motors in another order, with a joint the view does not know
    msg = joint_state(sec, ['theta2', 'extra', 'theta1'], [theta[1], 7.0, theta[0]])
    assert probe.publish_until(probe.joint_pub, msg, lambda: angles_for(probe, sec)), \
        node_proc.log()
    out = angles_for(probe, sec)
    assert (out.header.stamp.sec, out.header.stamp.nanosec) == (sec, 250)
    assert list(out.name) == list(JOINT_NAMES) == ['theta1', 'theta2', 'theta3', 'theta4']
    expected = linkage_angles(KIN, *theta)
    assert list(out.position) == pytest.approx(list(expected), abs=1e-12)
    assert list(out.position[2:]) == pytest.approx(list(KIN.passive_angles(theta)), abs=1e-12)


def test_bad_joint_states_are_dropped_with_one_warning(probe, node_proc):
    good = joint_state(2000, ['theta1', 'theta2'], [DEG(90), DEG(90)])
    assert probe.publish_until(probe.joint_pub, good, lambda: angles_for(probe, 2000))
    bad = [
        joint_state(2001, ['theta1'], [DEG(90)]),
        joint_state(2002, ['theta1', 'theta2'], [DEG(90), math.nan]),
        joint_state(2003, ['theta1', 'theta2'], [DEG(90)]),
        joint_state(2004, ['theta1', 'theta1', 'theta2'], [1.0, 1.0, 1.0]),
        joint_state(2005, ['theta1', 'theta2'], [math.inf, DEG(90)]),
    ]
    before = node_proc.log().count('joint state ignored')
    for msg in bad:
        probe.joint_pub.publish(msg)
    after = joint_state(2010, ['theta1', 'theta2'], [DEG(90), DEG(90)])
    assert probe.publish_until(probe.joint_pub, after, lambda: angles_for(probe, 2010)), \
        node_proc.log()
    assert node_proc.alive(), node_proc.log()
    assert all(angles_for(probe, sec) is None for sec in range(2001, 2006))
    assert node_proc.wait_for_log('joint state ignored', 5.0), node_proc.log()
    # five bad messages in well under the throttle period: one warning line (none if one
    # went out less than the period ago)
    assert node_proc.log().count('joint state ignored') <= before + 1, node_proc.log()


# ---------------------------------------------------------------------- markers
def controller_state(ee, target=(0.04, 0.0731), force=(0.5, -1.0), mode='position'):
    """Return a ControllerState with the fields the markers use."""
    msg = ControllerState()
    msg.mode = mode
    msg.target.x, msg.target.y = target
    msg.end_effector.x, msg.end_effector.y = ee
    msg.force_rendered.x, msg.force_rendered.y = force
    return msg


def _xy(point):
    return (point.x, point.y)


def test_markers_appear(probe, node_proc):
    x = 0.04 + 0.003 * next(RUNS)  # a path of its own each time (the trail keeps the last)
    path = [(x, 0.1931 - 0.002 * k) for k in range(5)]
    for ee in path:
        msg = controller_state(ee)

        def shown(ee=ee):
            m = probe.shown('end_effector')
            return m is not None and _xy(m.pose.position) == pytest.approx(ee, abs=1e-12)
        assert probe.publish_until(probe.state_pub, msg, shown), node_proc.log()

    def complete():
        trail = probe.shown('trail')
        return (all(probe.shown(ns) for ns in ('target', 'force', 'workspace'))
                and trail is not None and len(trail.points) >= len(path)
                and _xy(trail.points[-1]) == pytest.approx(path[-1], abs=1e-12))
    assert probe.spin_until(complete), (sorted(probe.latest), node_proc.log())
    target = probe.shown('target')
    assert target.header.frame_id == 'fivebar_base' and target.type == Marker.SPHERE
    assert _xy(target.pose.position) == pytest.approx((0.04, 0.0731))
    trail = probe.shown('trail')
    assert trail.type == Marker.LINE_STRIP
    assert [c for p in trail.points[-len(path):] for c in _xy(p)] == \
        pytest.approx([c for p in path for c in p], abs=1e-12)
    force = probe.shown('force')
    assert force.type == Marker.ARROW
    start, end = force.points
    assert _xy(start) == pytest.approx(path[-1])
    assert (end.x - start.x, end.y - start.y) == (pytest.approx(0.5 * 0.05),
                                                  pytest.approx(-1.0 * 0.05))
    workspace = probe.shown('workspace')
    assert workspace.type == Marker.LINE_LIST and len(workspace.points) > 200
    assert all(m.header.frame_id == 'fivebar_base' for m in probe.latest.values())
    # idle: the target goes, a zero force draws no arrow
    idle = controller_state(path[-1], force=(0.0, 0.0), mode='idle')
    assert probe.publish_until(probe.state_pub, idle,
                               lambda: probe.shown('target') is None
                               and probe.shown('force') is None), node_proc.log()


def _wall_at(probe, normal, offset):
    m = probe.shown('wall')
    if m is None or len(m.points) != 2:
        return False
    return all(abs(normal[0] * p.x + normal[1] * p.y - offset) < 1e-9 for p in m.points)


def set_controller(probe, **values):
    """Set parameters of the stand-in controller (its parameter events go out)."""
    results = probe.controller.set_parameters(
        [Parameter(name.replace('_', '.', 1), value=v) for name, v in values.items()])
    assert all(r.successful for r in results)


def test_wall_marker_follows_the_scene_parameters(probe, node_proc):
    # read from the controller when the view started (its get_parameters service)
    assert probe.spin_until(lambda: _wall_at(probe, (0.0, 1.0), 0.17)), \
        (probe.latest.get(('wall', 0)), node_proc.log())
    assert probe.shown('wall', 1).type == Marker.TRIANGLE_LIST
    assert probe.shown('wall', 2).type == Marker.ARROW
    try:
        set_controller(probe, wall_offset=0.15)
        assert probe.spin_until(lambda: _wall_at(probe, (0.0, 1.0), 0.15)), node_proc.log()
        set_controller(probe, wall_normal=[1.0, 0.0], wall_offset=0.05)
        assert probe.spin_until(lambda: _wall_at(probe, (1.0, 0.0), 0.05)), node_proc.log()
        set_controller(probe, wall_normal=[-3.0, 4.0], wall_offset=0.1)  # normalised as the
        assert probe.spin_until(lambda: _wall_at(probe, (-0.6, 0.8), 0.1)), node_proc.log()
        set_controller(probe, wall_enabled=False)
        assert probe.spin_until(lambda: all(probe.shown('wall', i) is None for i in range(3))
                                and ('wall', 0) in probe.latest), node_proc.log()
        # the spring anchor follows too
        anchor = probe.shown('spring')
        assert anchor is not None and _xy(anchor.pose.position) == pytest.approx((0.04, 0.16))
        set_controller(probe, spring_anchor=[0.03, 0.15])
        assert probe.spin_until(lambda: probe.shown('spring') is not None and _xy(
            probe.shown('spring').pose.position) == pytest.approx((0.03, 0.15))), \
            node_proc.log()
        set_controller(probe, spring_enabled=False)
        assert probe.spin_until(lambda: probe.shown('spring') is None), node_proc.log()
        assert 'haptic scene of /pid_controller_node' in node_proc.log()
    finally:
        set_controller(probe, **{k.replace('.', '_', 1): v for k, v in SCENE.items()})
    assert probe.spin_until(lambda: _wall_at(probe, (0.0, 1.0), 0.17)), node_proc.log()


def set_view_parameters(probe, params, target='/linkage_node'):
    """Set parameters of the view node through its service; return the results."""
    from rcl_interfaces.srv import SetParameters
    client = probe.node.create_client(SetParameters, f'{target}/set_parameters')
    try:
        request = SetParameters.Request(parameters=[
            Parameter(k, value=v).to_parameter_msg() for k, v in params.items()])
        assert client.wait_for_service(timeout_sec=NODE_TIMEOUT)
        future = client.call_async(request)
        assert probe.spin_until(future.done)
        return list(future.result().results)
    finally:
        probe.node.destroy_client(client)


def test_controller_node_can_change_at_runtime(probe, node_proc):
    assert probe.spin_until(lambda: _wall_at(probe, (0.0, 1.0), 0.17)), node_proc.log()
    (result,) = set_view_parameters(probe, {'controller_node': 'force_controller_node'})
    assert result.successful, result.reason
    # nothing answers as force_controller_node: no scene
    assert probe.spin_until(lambda: probe.shown('wall') is None
                            and probe.shown('spring') is None), node_proc.log()
    (result,) = set_view_parameters(probe, {'controller_node': 'a b'})
    assert not result.successful and 'controller_node' in result.reason
    (result,) = set_view_parameters(probe, {'l1': 0.09})
    assert not result.successful and 'read-only' in result.reason
    (result,) = set_view_parameters(probe, {'controller_node': '/pid_controller_node'})
    assert result.successful, result.reason
    assert probe.spin_until(lambda: _wall_at(probe, (0.0, 1.0), 0.17)), node_proc.log()


# ---------------------------------------------------------------------- start and stop
@pytest.mark.parametrize('params, fragment', [
    ({'marker_rate_hz': 1000.0}, 'marker_rate_hz'),
    ({'controller_node': 'a b'}, 'controller_node'),
    ({'l0': 1.0}, 'cannot be assembled'),
])
def test_bad_parameter_refuses_to_start_with_one_line(probe, params, fragment):
    with testing.NodeProcess('linkage_node_bad') as proc:
        proc.start('fivebar_description', 'linkage_node', params=params)
        assert testing.wait_for(lambda: not proc.alive(), NODE_TIMEOUT), proc.log()
        assert proc.returncode == 1, proc.log()
        lines = [line for line in proc.log().splitlines() if line.strip()]
        assert len(lines) == 1, proc.log()
        assert 'refusing to start' in lines[0] and fragment in lines[0], lines[0]


def test_sigterm_ends_the_node_cleanly(probe):
    with testing.NodeProcess('linkage_node_term') as proc:
        start_node(proc, args=['--ros-args', '-r', '__node:=linkage_node_term'])
        assert proc.stop(signal.SIGTERM) == 0, proc.log()
        assert 'Traceback' not in proc.log(), proc.log()
