"""
Tests of kinematics_node: its pure helpers, then the installed node in a subprocess.

The process tests start ``kinematics_node`` from its installed executable (as ``ros2 run``
would) through the harness ``fivebar_testing.harness`` (own ROS_DOMAIN_ID, localhost
discovery, readiness polling, cleanup), and talk to it from a client node in this process.
"""

import math
import os
import time

from fivebar_kinematics.geometry import FiveBarGeometry
from fivebar_kinematics.kinematics import FiveBarKinematics
from fivebar_kinematics.kinematics_node import (
    end_effector_position, end_effector_velocity, NODE_SPEC, parse_joint_state)
from fivebar_kinematics.params import (GEOMETRY_NAMES, geometry_from, KINEMATICS_NODE_SPEC,
                                       KINEMATICS_YAML_HEADER, RIG_SPEC, RIG_YAML_HEADER)
from fivebar_msgs.msg import RigParameters
from fivebar_msgs.srv import ForwardKinematics, InverseKinematics
from fivebar_parameters.spec import ParameterError
from fivebar_testing import harness as testing
from geometry_msgs.msg import PointStamped, TwistStamped
import numpy as np
import pytest
import rclpy
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
import yaml

DEG = math.radians
KIN = FiveBarKinematics()
HERE = os.path.dirname(os.path.abspath(__file__))
CONFIG_DIR = os.path.join(HERE, '..', 'config')


# ---------------------------------------------------------------------- the spec, pure
def test_node_spec_is_the_geometry_and_the_frame():
    assert set(NODE_SPEC.names) == set(FiveBarGeometry().as_dict()) | {'frame_id'}
    assert all(NODE_SPEC[name].read_only for name in GEOMETRY_NAMES)
    assert not NODE_SPEC['frame_id'].read_only
    assert geometry_from(NODE_SPEC.defaults()) == FiveBarGeometry()
    assert NODE_SPEC.defaults()['frame_id'] == 'fivebar_base'


def test_node_spec_accepts_integers_and_converts_them():
    values = NODE_SPEC.validate({'l2': 1, 'l3': 1, 'fk_mode': -1, 'elbow1': -1.0})
    g = geometry_from(values)
    assert isinstance(g.l2, float) and g.l2 == 1.0
    assert g.fk_mode == -1 and isinstance(g.elbow1, int) and g.elbow1 == -1


@pytest.mark.parametrize('values, fragment', [
    ({'l1': -0.05}, 'l1'),
    ({'l0': 0.0}, 'l0'),
    ({'l2': math.nan}, 'l2'),
    ({'l3': math.inf}, 'l3'),
    ({'l2': 'abc'}, 'l2 must be a number'),
    ({'l4': True}, 'l4 must be a number'),
    ({'fk_mode': 2}, 'fk_mode'),
    ({'elbow2': 0.5}, 'elbow2'),
    ({'elbow1': math.nan}, 'elbow1'),
    ({'l0': 1.0}, 'cannot be assembled'),
    ({'theta1_min': 3.0, 'theta1_max': 2.0}, 'theta1'),
    ({'singularity_threshold': 1.5}, 'singularity_threshold'),
    ({'frame_id': ''}, 'frame_id'),
    ({'frame_id': '   '}, 'frame_id'),
    ({'frame_id': 3}, 'frame_id'),
])
def test_node_spec_rejects_with_reason(values, fragment):
    with pytest.raises(ParameterError, match=fragment):
        NODE_SPEC.validate(values)


def test_frame_id_accepts_a_name():
    assert KINEMATICS_NODE_SPEC.validate({'frame_id': 'world'})['frame_id'] == 'world'


def test_parse_joint_state_any_order_and_extra_joints():
    theta, theta_dot = parse_joint_state(['other', 'theta2', 'theta1'], [9.0, 0.2, 0.1],
                                         [8.0, -2.0, 1.0])
    assert theta.tolist() == [0.1, 0.2]
    assert theta_dot.tolist() == [1.0, -2.0]


def test_parse_joint_state_without_velocities():
    theta, theta_dot = parse_joint_state(['theta1', 'theta2'], [0.1, 0.2], [])
    assert theta.tolist() == [0.1, 0.2] and theta_dot is None


@pytest.mark.parametrize('names, positions, velocities, fragment', [
    (['theta1'], [0.1], [], 'theta2'),
    (['theta1', 'theta3'], [0.1, 0.2], [], 'theta2'),
    (['theta1', 'theta1', 'theta2'], [0.1, 0.1, 0.2], [], 'theta1 exactly once'),
    (['theta1', 'theta2'], [0.1], [], 'positions'),
    (['theta1', 'theta2'], [0.1, 0.2, 0.3], [], 'positions'),
    (['theta1', 'theta2'], [0.1, math.nan], [], 'finite'),
    (['theta1', 'theta2'], [math.inf, 0.2], [], 'finite'),
    (['theta1', 'theta2'], [0.1, 0.2], [1.0], 'velocities'),
    (['theta1', 'theta2'], [0.1, 0.2], [1.0, math.nan], 'finite'),
])
def test_parse_joint_state_rejects_with_reason(names, positions, velocities, fragment):
    with pytest.raises(ValueError, match=fragment):
        parse_joint_state(names, positions, velocities)


def test_end_effector_velocity_test_1():
    theta = np.array([DEG(90), DEG(90)])
    assert end_effector_position(KIN, theta) == pytest.approx([0.0400, 0.1931], abs=5e-5)
    velocity = end_effector_velocity(KIN, theta, np.array([DEG(10), DEG(-10)]))
    assert abs(velocity[0]) < 1e-9
    assert velocity[1] == pytest.approx(-0.0049365, abs=5e-8)


def test_end_effector_position_uses_forward():
    theta = np.array([DEG(135), DEG(45)])
    assert end_effector_position(KIN, theta) == pytest.approx(KIN.forward(theta), abs=1e-15)


def test_end_effector_position_rejects_unassembled_posture():
    # Short distal links (0.06 m each): at (180°, 0°) the elbows are 0.24 m apart.
    short = FiveBarKinematics(FiveBarGeometry(l2=0.06, l3=0.06))
    with pytest.raises(ValueError, match='cannot meet'):
        end_effector_position(short, np.array([DEG(180), DEG(0)]))


def test_end_effector_velocity_rejects_distal_singularity():
    # (60°, 120°): both elbows at (0.04, 0.0693), the distal links collinear; the position
    # exists, J does not (its entries come out ~1e14 from rounding).
    theta = np.array([DEG(60), DEG(120)])
    assert np.all(np.isfinite(end_effector_position(KIN, theta)))
    with pytest.raises(ValueError, match='collinear'):
        end_effector_velocity(KIN, theta, np.array([0.1, 0.1]))


def _read(name):
    with open(os.path.join(CONFIG_DIR, name), encoding='utf-8') as f:
        return f.read()


def test_config_files_are_generated_from_the_specs():
    assert _read('kinematics.yaml') == KINEMATICS_NODE_SPEC.yaml(KINEMATICS_YAML_HEADER)
    assert _read('rig.yaml') == RIG_SPEC.yaml(RIG_YAML_HEADER)
    rig = yaml.safe_load(_read('rig.yaml'))['/**']['ros__parameters']
    assert geometry_from(NODE_SPEC.validate(rig, partial=True)) == FiveBarGeometry()
    own = yaml.safe_load(_read('kinematics.yaml'))['/**']['ros__parameters']
    assert own == {'frame_id': 'fivebar_base'}


# ---------------------------------------------------------------------- the node, in a process
READY = 'kinematics ready'
NODE_TIMEOUT = 20.0


@pytest.fixture(scope='module')
def ros():
    """Return an rclpy client node in this test process's own ROS domain."""
    testing.setup_test_domain()
    rclpy.init()
    node = rclpy.create_node('test_kinematics_node_client')
    try:
        yield node
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


def start_node(proc, **kwargs):
    """Start kinematics_node in ``proc`` and wait for its ready line; return ``proc``."""
    proc.start('fivebar_kinematics', 'kinematics_node', **kwargs)
    assert proc.wait_for_log(READY, NODE_TIMEOUT), proc.log()
    return proc


@pytest.fixture(scope='module')
def node_proc(ros):
    """Return a kinematics_node process started with the installed config file."""
    from ament_index_python.packages import get_package_share_directory
    share = os.path.join(get_package_share_directory('fivebar_kinematics'), 'config')
    with testing.NodeProcess('kinematics_node') as proc:
        # as the launch files do: the shared rig file first, then the node's own defaults
        start_node(proc, args=['--ros-args', '--params-file', os.path.join(share, 'rig.yaml'),
                               '--params-file', os.path.join(share, 'kinematics.yaml')])
        yield proc
        assert proc.alive(), proc.log()
        assert proc.stop() == 0, proc.log()


class Services:
    """Clients of both kinematics services on the test node."""

    def __init__(self, node, prefix='/fivebar'):
        """Create the clients of ``<prefix>/inverse_kinematics`` and ``.../forward_...``."""
        self.node = node
        self.ik = node.create_client(InverseKinematics, f'{prefix}/inverse_kinematics')
        self.fk = node.create_client(ForwardKinematics, f'{prefix}/forward_kinematics')

    def inverse(self, x, y, z=0.0):
        """Call the inverse kinematics service; return the response."""
        request = InverseKinematics.Request()
        request.target.x, request.target.y, request.target.z = float(x), float(y), float(z)
        return testing.call_service(self.node, self.ik, request, timeout=NODE_TIMEOUT)

    def forward(self, theta1, theta2):
        """Call the forward kinematics service; return the response."""
        request = ForwardKinematics.Request()
        request.motor_angles = [float(theta1), float(theta2)]
        return testing.call_service(self.node, self.fk, request, timeout=NODE_TIMEOUT)

    def close(self):
        """Destroy the clients."""
        self.node.destroy_client(self.ik)
        self.node.destroy_client(self.fk)


@pytest.fixture
def services(ros):
    """Return service clients, destroyed after the test."""
    clients = Services(ros)
    yield clients
    clients.close()


def test_forward_service_reference(node_proc, services):
    response = services.forward(DEG(90), DEG(90))
    assert response.success, response.message
    assert response.message == ''
    assert response.end_effector.x == pytest.approx(0.0400, abs=5e-5)
    assert response.end_effector.y == pytest.approx(0.1931, abs=5e-5)
    assert response.end_effector.z == 0.0
    theta = [DEG(90), DEG(90)]
    assert list(response.jacobian) == pytest.approx(KIN.jacobian(theta).reshape(4), abs=1e-15)
    assert list(response.passive_angles) == pytest.approx(KIN.passive_angles(theta), abs=1e-15)
    assert response.singularity == ''


def test_forward_service_jacobian_is_row_major(node_proc, services):
    theta = np.array([DEG(135), DEG(45)])
    response = services.forward(*theta)
    assert response.success, response.message
    jac = np.array(response.jacobian).reshape(2, 2)
    # sec. 2.6 test 2: theta_dot = (-40, +40) °/s gives x_dot = 0, y_dot = 0.093028 m/s.
    velocity = jac @ np.radians([-40.0, 40.0])
    assert abs(velocity[0]) < 1e-9
    assert velocity[1] == pytest.approx(0.093028, abs=1e-6)


@pytest.mark.parametrize('target, expected_deg, tol', [
    ((0.0400, 0.0731), (155.86, 24.14), 0.005),
    ((0.0400, 0.1931), (90.075, 89.925), 0.0005),
])
def test_inverse_service_reference(node_proc, services, target, expected_deg, tol):
    response = services.inverse(*target, z=5.0)  # z is ignored
    assert response.success, response.message
    assert np.degrees(response.motor_angles) == pytest.approx(expected_deg, abs=tol)
    expected = KIN.solve_inverse(target)
    assert list(response.passive_angles) == pytest.approx(expected.passive_angles, abs=1e-15)
    assert response.condition_number == pytest.approx(expected.condition_number, rel=1e-12)
    assert response.condition_number >= 1.0
    assert response.singularity == expected.singularity


def _limit_violating_target():
    """Return a point both chains reach whose solution lies past a joint limit."""
    for x in np.linspace(-0.15, 0.25, 81):
        for y in np.linspace(0.005, 0.2, 40):
            result = KIN.solve_inverse((x, y))
            if not result.ok and 'joint limits' in result.reason:
                return (float(x), float(y))
    raise AssertionError('no target past the joint limits found')


@pytest.mark.parametrize('target, fragment', [
    ((math.nan, 0.1), 'finite'),
    ((0.04, math.inf), 'finite'),
    ((-math.inf, 0.1), 'finite'),
    ((0.04, 0.30), 'out of reach'),
    ((0.04, -0.05), 'below the base'),
    ((0.04, 0.0), 'base line'),
    ('limits', 'joint limits'),
])
def test_inverse_service_bad_input(node_proc, services, target, fragment):
    if target == 'limits':
        target = _limit_violating_target()
    response = services.inverse(*target)
    assert not response.success
    assert fragment in response.message
    assert response.message == KIN.solve_inverse(target).reason
    # the node is still there and still answers correctly
    assert node_proc.alive(), node_proc.log()
    again = services.inverse(0.0400, 0.0731)
    assert again.success and np.degrees(again.motor_angles)[0] == pytest.approx(155.86, abs=0.005)


@pytest.mark.parametrize('theta, fragment', [
    ((math.nan, 1.0), 'finite'),
    ((1.0, math.inf), 'finite'),
    ((0.0, DEG(90)), 'joint limits'),
    ((DEG(90), DEG(170)), 'joint limits'),
])
def test_forward_service_bad_input(node_proc, services, theta, fragment):
    response = services.forward(*theta)
    assert not response.success
    assert fragment in response.message
    assert node_proc.alive(), node_proc.log()
    again = services.forward(DEG(90), DEG(90))
    assert again.success and again.end_effector.y == pytest.approx(0.1931, abs=5e-5)


def test_forward_service_flags_singularity(node_proc, services):
    # (60°, 120°): both elbows coincide, the distal links are collinear.
    response = services.forward(DEG(60), DEG(120))
    expected = KIN.solve_forward([DEG(60), DEG(120)])
    assert response.success == expected.ok
    assert 'distal links collinear' in response.singularity


# ---------------------------------------------------------------------- topics
class EndEffectorListener:
    """Publishes joint states and collects the node's end-effector topics."""

    def __init__(self, node, joint_states='/joint_states', prefix='/fivebar'):
        """Create the publisher and the two subscriptions."""
        self.node = node
        self.points = []
        self.twists = []
        self.pub = node.create_publisher(JointState, joint_states, 10)
        self.subs = [
            node.create_subscription(PointStamped, f'{prefix}/end_effector',
                                     self.points.append, 10),
            node.create_subscription(TwistStamped, f'{prefix}/end_effector_velocity',
                                     self.twists.append, 10),
        ]

    @staticmethod
    def joint_state(sec, names, positions, velocities=()):
        """Return a JointState stamped ``sec`` s + 250 ns."""
        msg = JointState()
        msg.header.stamp.sec = sec
        msg.header.stamp.nanosec = 250
        msg.name = list(names)
        msg.position = [float(v) for v in positions]
        msg.velocity = [float(v) for v in velocities]
        return msg

    def point_for(self, sec):
        """Return the received point with stamp ``sec``, or None."""
        return next((p for p in self.points if p.header.stamp.sec == sec), None)

    def twist_for(self, sec):
        """Return the received twist with stamp ``sec``, or None."""
        return next((t for t in self.twists if t.header.stamp.sec == sec), None)

    def publish_until(self, msg, received, timeout=NODE_TIMEOUT):
        """Publish ``msg`` every 0.1 s until ``received()`` is true; return whether it was."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            self.pub.publish(msg)
            if testing.spin_until(self.node, received, 0.1):
                return True
        return False

    def close(self):
        """Destroy publisher and subscriptions."""
        for sub in self.subs:
            self.node.destroy_subscription(sub)
        self.node.destroy_publisher(self.pub)


@pytest.fixture
def listener(ros):
    """Return an :class:`EndEffectorListener`, destroyed after the test."""
    lst = EndEffectorListener(ros)
    yield lst
    lst.close()


def test_end_effector_topics_test_1(node_proc, listener):
    # sec. 2.6 test 1, joints listed in reverse order with an extra joint.
    msg = listener.joint_state(1001, ['theta2', 'extra', 'theta1'], [DEG(90), 7.0, DEG(90)],
                               [DEG(-10), 3.0, DEG(10)])
    assert listener.publish_until(msg, lambda: listener.twist_for(1001) is not None), \
        node_proc.log()
    point, twist = listener.point_for(1001), listener.twist_for(1001)
    assert point is not None
    for stamped in (point, twist):
        assert stamped.header.stamp.sec == 1001 and stamped.header.stamp.nanosec == 250
        assert stamped.header.frame_id == 'fivebar_base'
    expected = KIN.forward([DEG(90), DEG(90)])
    assert [point.point.x, point.point.y] == pytest.approx(expected, abs=1e-15)
    assert point.point.y == pytest.approx(0.1931, abs=5e-5)
    assert point.point.z == 0.0
    assert abs(twist.twist.linear.x) < 1e-9
    assert twist.twist.linear.y == pytest.approx(-0.0049365, abs=5e-8)
    assert (twist.twist.linear.z, twist.twist.angular.x, twist.twist.angular.y,
            twist.twist.angular.z) == (0.0, 0.0, 0.0, 0.0)


def test_end_effector_topics_without_velocity(node_proc, listener):
    theta = [DEG(135), DEG(45)]
    msg = listener.joint_state(2002, ['theta1', 'theta2'], theta)
    assert listener.publish_until(msg, lambda: listener.point_for(2002) is not None), \
        node_proc.log()
    point = listener.point_for(2002)
    assert [point.point.x, point.point.y] == pytest.approx(KIN.forward(theta), abs=1e-15)
    # A later message with velocities gets its twist; none ever came for 2002 (in-order topic).
    msg = listener.joint_state(2003, ['theta1', 'theta2'], theta, [DEG(-40), DEG(40)])
    assert listener.publish_until(msg, lambda: listener.twist_for(2003) is not None)
    assert listener.twist_for(2002) is None
    assert listener.twist_for(2003).twist.linear.y == pytest.approx(0.093028, abs=1e-6)


def test_bad_joint_states_are_ignored_with_one_warning(node_proc, listener):
    good = listener.joint_state(3000, ['theta1', 'theta2'], [DEG(90), DEG(90)], [0.0, 0.0])
    assert listener.publish_until(good, lambda: listener.twist_for(3000) is not None)
    bad = [
        listener.joint_state(3001, ['theta1'], [DEG(90)]),
        listener.joint_state(3002, ['theta1', 'theta2'], [DEG(90), math.nan]),
        listener.joint_state(3003, ['theta1', 'theta2'], [DEG(90)]),
        listener.joint_state(3004, ['theta1', 'theta2'], [DEG(90), DEG(90)], [1.0]),
        listener.joint_state(3005, ['theta1', 'theta2'], [DEG(90), DEG(90)], [math.inf, 0.0]),
        # distal links collinear: the position is published, the velocity does not exist
        listener.joint_state(3006, ['theta1', 'theta2'], [DEG(60), DEG(120)], [0.1, 0.1]),
    ]
    for msg in bad:
        listener.pub.publish(msg)
    after = listener.joint_state(3010, ['theta1', 'theta2'], [DEG(90), DEG(90)], [0.0, 0.0])
    assert listener.publish_until(after, lambda: listener.twist_for(3010) is not None), \
        node_proc.log()
    assert node_proc.alive(), node_proc.log()
    for sec in range(3001, 3006):
        assert listener.point_for(sec) is None and listener.twist_for(sec) is None
    singular = listener.point_for(3006)
    assert [singular.point.x, singular.point.y] == pytest.approx(
        KIN.forward([DEG(60), DEG(120)]), abs=1e-15)
    assert listener.twist_for(3006) is None
    assert node_proc.wait_for_log('joint state ignored', 5.0), node_proc.log()
    # six bad messages in well under the throttle period: one warning line
    assert node_proc.log().count('joint state ignored') == 1, node_proc.log()


def test_an_oversized_joint_state_is_refused_by_length_with_a_short_warning(node_proc, listener):
    # 10^5 joints (2 MB): refused by its size before rclpy converts it (a raw subscription;
    # parse_joint_state refuses arrays over 16 elements by their length); the warning is one
    # line under 300 characters (it used to carry the whole array); valid joint states sent
    # alongside keep their end-effector answers
    huge = 100_000
    oversized = listener.joint_state(3500, [f'j{i}' for i in range(huge)], [0.0] * huge)

    def warned():
        return any('refused by its size' in line for line in node_proc.log().splitlines())
    # the warning is throttled (5 s): send until the node says it
    assert listener.publish_until(oversized, warned), node_proc.log()[-2000:]
    for k in range(5):
        listener.pub.publish(oversized)
        good = listener.joint_state(3510 + k, ['theta1', 'theta2'], [DEG(90), DEG(90)])
        assert listener.publish_until(good, lambda: listener.point_for(3510 + k) is not None)
    assert listener.point_for(3500) is None
    lines = [line for line in node_proc.log().splitlines() if 'joint state ignored' in line]
    assert lines and max(len(line) for line in lines) < 300, max(len(line) for line in lines)
    assert node_proc.alive()


# ---------------------------------------------------------------------- parameters
def set_parameters(node, params, atomically=False, target='/kinematics_node'):
    """Set parameters of node ``target``; return the list of SetParametersResult."""
    from rcl_interfaces.srv import SetParameters, SetParametersAtomically
    from rclpy.parameter import Parameter
    srv_type, name = ((SetParametersAtomically, 'set_parameters_atomically') if atomically
                      else (SetParameters, 'set_parameters'))
    client = node.create_client(srv_type, f'{target}/{name}')
    try:
        request = srv_type.Request()
        request.parameters = [Parameter(k, value=v).to_parameter_msg()
                              for k, v in params.items()]
        response = testing.call_service(node, client, request, timeout=NODE_TIMEOUT)
    finally:
        node.destroy_client(client)
    return [response.result] if atomically else list(response.results)


def describe_parameters(node, names, target):
    """Return the ParameterDescriptors of ``names`` on node ``target``."""
    from rcl_interfaces.srv import DescribeParameters
    client = node.create_client(DescribeParameters, f'{target}/describe_parameters')
    try:
        request = DescribeParameters.Request(names=list(names))
        response = testing.call_service(node, client, request, timeout=NODE_TIMEOUT)
    finally:
        node.destroy_client(client)
    return dict(zip(names, response.descriptors))


def remaps(node_name, prefix):
    """Return ``--ros-args`` renaming the node and moving every topic/service under prefix."""
    args = ['--ros-args', '-r', f'__node:={node_name}']
    for name in ('/fivebar/inverse_kinematics', '/fivebar/forward_kinematics',
                 '/fivebar/end_effector', '/fivebar/end_effector_velocity', '/joint_states',
                 '/fivebar/rig_parameters'):
        args += ['-r', f'{name}:={prefix}/{name.rsplit("/", 1)[1]}']
    return args


# The node of this test runs next to the module's one, remapped (every name is remappable).
PARAM_NODE = '/kinematics_node_params'
PARAM_REMAPS = remaps('kinematics_node_params', '/params')


@pytest.fixture
def param_clients(ros):
    """Return (services, listener) for the remapped node of the parameter test."""
    services = Services(ros, prefix='/params')
    listener = EndEffectorListener(ros, joint_states='/params/joint_states', prefix='/params')
    yield services, listener
    services.close()
    listener.close()


def test_runtime_parameter_changes(ros, param_clients):
    services, listener = param_clients
    with testing.NodeProcess('kinematics_node_params') as proc:
        start_node(proc, params={'frame_id': 'test_frame'}, args=PARAM_REMAPS)
        msg = listener.joint_state(4000, ['theta1', 'theta2'], [DEG(90), DEG(90)])
        assert listener.publish_until(msg, lambda: listener.point_for(4000) is not None)
        assert listener.point_for(4000).header.frame_id == 'test_frame'

        # `ros2 param describe`: type, range and read-only come from the spec
        described = describe_parameters(ros, ['l1', 'fk_mode', 'frame_id'], PARAM_NODE)
        l1 = described['l1']
        assert l1.read_only and 'range [0.005, 1]' in l1.description
        assert (l1.floating_point_range[0].from_value, l1.floating_point_range[0].to_value) \
            == (0.005, 1.0)
        assert described['fk_mode'].read_only
        assert not described['frame_id'].read_only

        # The geometry is the shared rig file's, read at start only: a runtime change is
        # refused, a valid one too (issue 9: one owner per value); frame_id is checked.
        for params, fragment in (({'l1': 0.09}, 'read-only'), ({'l1': -0.05}, 'read-only'),
                                 ({'l0': 1.0}, 'read-only'), ({'fk_mode': -1}, 'read-only'),
                                 ({'l2': 'abc'}, 'read-only'), ({'frame_id': ''}, 'frame_id'),
                                 ({'frame_id': 3}, 'type')):
            (result,) = set_parameters(ros, params, target=PARAM_NODE)
            assert not result.successful, params
            assert fragment in result.reason, (params, result.reason)
            response = services.forward(DEG(90), DEG(90))  # the geometry still holds
            assert response.success
            assert response.end_effector.y == pytest.approx(0.1931, abs=5e-5)
        assert 'parameter change refused: frame_id' in proc.log(), proc.log()

        # a set with a geometry change is refused as a whole: frame_id does not change either
        (result,) = set_parameters(ros, {'l2': 0.13, 'l3': 0.13, 'frame_id': 'other'},
                                   atomically=True, target=PARAM_NODE)
        assert not result.successful and 'read-only' in result.reason, result.reason
        msg = listener.joint_state(4001, ['theta1', 'theta2'], [DEG(90), DEG(90)])
        assert listener.publish_until(msg, lambda: listener.point_for(4001) is not None)
        assert listener.point_for(4001).header.frame_id == 'test_frame'
        assert listener.point_for(4001).point.y == pytest.approx(0.1931, abs=5e-5)

        (result,) = set_parameters(ros, {'frame_id': 'other'}, target=PARAM_NODE)
        assert result.successful, result.reason
        msg = listener.joint_state(4002, ['theta1', 'theta2'], [DEG(90), DEG(90)])
        assert listener.publish_until(msg, lambda: listener.point_for(4002) is not None)
        assert listener.point_for(4002).header.frame_id == 'other'
        assert proc.stop() == 0, proc.log()


LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)


def test_rig_values_are_published_and_a_differing_peer_is_reported(ros):
    seen = []
    sub = ros.create_subscription(RigParameters, '/rig/rig_parameters', seen.append, LATCHED)
    pub = ros.create_publisher(RigParameters, '/rig/rig_parameters', LATCHED)
    try:
        with testing.NodeProcess('kinematics_node_rig') as proc:
            start_node(proc, params={'l2': 0.13, 'l3': 0.13},
                       args=remaps('kinematics_node_rig', '/rig'))

            def published():
                return any(m.node == '/kinematics_node_rig' for m in seen)
            assert testing.spin_until(ros, published, NODE_TIMEOUT), proc.log()
            mine = next(m for m in seen if m.node == '/kinematics_node_rig')
            values = dict(zip(mine.names, mine.values))
            assert set(values) == set(GEOMETRY_NAMES)
            assert values['l2'] == 0.13 and values['l1'] == 0.08
            assert values['elbow2'] == -1.0
            # a peer running with the default geometry: the node reports the difference
            peer = RigParameters(node='/peer_node', names=list(GEOMETRY_NAMES),
                                 values=[float(v) for v in
                                         geometry_from(NODE_SPEC.defaults()).as_dict().values()])
            pub.publish(peer)
            assert proc.wait_for_log('rig parameters differ from /peer_node', NODE_TIMEOUT), \
                proc.log()
            line = next(x for x in proc.log().splitlines() if 'rig parameters differ' in x)
            assert 'l2 ' in line and 'l3 ' in line and 'l1 ' not in line, line
            assert proc.alive(), proc.log()
            assert proc.stop() == 0, proc.log()
    finally:
        ros.destroy_subscription(sub)
        ros.destroy_publisher(pub)


@pytest.mark.parametrize('params, fragment', [
    ({'l1': -0.05}, 'l1'),
    ({'l0': 1.0}, 'cannot be assembled'),
    ({'fk_mode': 2}, 'fk_mode'),
    ({'l2': 'abc'}, 'l2 must be a number'),
    ({'theta1_min': 3.0, 'theta1_max': 2.0}, 'theta1 limits'),
    ({'frame_id': ''}, 'frame_id'),
])
def test_bad_parameter_refuses_to_start_with_one_line(ros, params, fragment):
    with testing.NodeProcess('kinematics_node_bad') as proc:
        proc.start('fivebar_kinematics', 'kinematics_node', params=params)
        assert testing.wait_for(lambda: not proc.alive(), NODE_TIMEOUT), proc.log()
        assert proc.returncode > 0, proc.log()
        lines = [line for line in proc.log().splitlines() if line.strip()]
        assert len(lines) == 1, proc.log()
        assert 'refusing to start' in lines[0] and fragment in lines[0], lines[0]
        assert READY not in proc.log()
