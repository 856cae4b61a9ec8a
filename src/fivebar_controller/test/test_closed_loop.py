"""
The closed loop on the simulated device, as separate processes (issue 4, part B).

fake_hardware_node, kinematics_node and pid_controller_node are started from their installed
executables (as ``ros2 run`` would), the thesis step target is published with the QoS of
``ros2 topic pub``, and the end-effector must settle within 0.5 mm with the thesis gains.
The tests of this module share one graph and run in order; the last one kills the controller.
"""

import math
import signal
import time

from fivebar_testing import harness as testing
from fivebar_kinematics.kinematics import FiveBarKinematics
from fivebar_kinematics.rig import THESIS_STEP_TARGET
from fivebar_msgs.msg import ControllerState
from geometry_msgs.msg import PointStamped
import numpy as np
import pytest
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters
import rclpy
from rclpy.qos import QoSDurabilityPolicy, QoSProfile, QoSReliabilityPolicy
from sensor_msgs.msg import JointState

TOPIC_PUB_QOS = QoSProfile(depth=10, reliability=QoSReliabilityPolicy.RELIABLE,
                           durability=QoSDurabilityPolicy.VOLATILE)
LATCHED_QOS = QoSProfile(depth=1, reliability=QoSReliabilityPolicy.RELIABLE,
                         durability=QoSDurabilityPolicy.TRANSIENT_LOCAL)
KIN = FiveBarKinematics()


class Probe:
    """A test node that records the graph's topics."""

    def __init__(self):
        self.node = rclpy.create_node('closed_loop_probe')
        self.states = []
        self.joints = []
        self.efforts = []
        self.node.create_subscription(ControllerState, '/fivebar/controller_state',
                                      self.states.append, 100)
        self.node.create_subscription(JointState, '/joint_states', self.joints.append, 100)
        self.node.create_subscription(JointState, '/fivebar/effort_command',
                                      self.efforts.append, 100)
        self.target_pub = self.node.create_publisher(PointStamped, '/fivebar/target',
                                                     TOPIC_PUB_QOS)
        self.params = self.node.create_client(SetParameters,
                                              '/pid_controller_node/set_parameters')

    def spin(self, seconds):
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            rclpy.spin_once(self.node, timeout_sec=0.01)

    def spin_until(self, predicate, timeout):
        return testing.spin_until(self.node, predicate, timeout, interval=0.01)

    def publish_target(self, x, y):
        msg = PointStamped()
        msg.header.frame_id = 'fivebar_base'
        msg.point.x, msg.point.y = float(x), float(y)
        self.target_pub.publish(msg)

    def set_parameters(self, **values):
        request = SetParameters.Request()
        for name, value in values.items():
            request.parameters.append(Parameter(name=name, value=ParameterValue(
                type=ParameterType.PARAMETER_DOUBLE, double_value=float(value))))
        return testing.call_service(self.node, self.params, request, timeout=5.0).results


@pytest.fixture(scope='module')
def graph():
    with testing.node_graph(
            [('fivebar_daq', 'fake_hardware_node'), ('fivebar_kinematics', 'kinematics_node'),
             ('fivebar_controller', 'pid_controller_node')],
            Probe, lambda p: len(p.states) > 10 and len(p.joints) > 10) as graph:
        yield graph


def _error_mm(state):
    return 1000.0 * math.hypot(state.cartesian_error.x, state.cartesian_error.y)


def test_no_target_means_zero_torque(graph):
    probe, _ = graph
    probe.spin(0.3)
    assert probe.states[-1].mode == 'position'
    assert all(v == 0.0 for s in probe.states[-20:] for v in s.torque)


def test_thesis_step_settles_within_half_a_millimetre(graph):
    probe, procs = graph
    target = THESIS_STEP_TARGET

    def accepted():
        return bool(probe.states) and abs(probe.states[-1].target.y - target[1]) < 1e-9

    # The IK round trip is asynchronous; re-publish until the controller shows the target.
    assert testing.republish_until(probe.node, lambda: probe.publish_target(*target),
                                   accepted, 15), procs[2].log()
    np.testing.assert_allclose(probe.states[-1].desired, KIN.inverse(target), atol=1e-9)

    def settled():
        recent = probe.states[-200:]  # one second at 200 Hz
        return len(recent) == 200 and max(_error_mm(s) for s in recent) < 0.5

    assert probe.spin_until(settled, timeout=40), (
        f'error now {_error_mm(probe.states[-1]):.3f} mm\n{procs[0].log()[-2000:]}')
    last = probe.states[-1]
    assert math.hypot(last.end_effector.x - target[0], last.end_effector.y - target[1]) < 5e-4


def test_controller_state_is_consistent_with_joint_states(graph):
    probe, _ = graph
    probe.spin(0.5)
    joints = {(m.header.stamp.sec, m.header.stamp.nanosec): m for m in probe.joints}
    efforts = {(m.header.stamp.sec, m.header.stamp.nanosec): m for m in probe.efforts}
    matched = 0
    for state in probe.states[-100:]:
        key = (state.header.stamp.sec, state.header.stamp.nanosec)
        if key not in joints or key not in efforts:
            continue  # the newest messages of the other topics may still be in flight
        matched += 1
        js = joints[key]
        order = [list(js.name).index(n) for n in ('theta1', 'theta2')]
        measured = np.array([js.position[i] for i in order])
        np.testing.assert_allclose(state.measured, measured, rtol=0, atol=1e-12)
        np.testing.assert_allclose(state.error, np.array(state.desired) - measured, atol=1e-12)
        np.testing.assert_allclose([state.end_effector.x, state.end_effector.y],
                                   KIN.forward(measured), atol=1e-12)
        np.testing.assert_allclose(state.voltage, 91.35 * np.array(state.torque), atol=1e-9)
        np.testing.assert_allclose(efforts[key].effort, state.torque, atol=0)
    assert matched > 50


def test_runtime_gain_change_takes_effect_and_bad_value_is_refused(graph):
    probe, _ = graph
    refused = probe.set_parameters(kp=-1.0)
    assert not refused[0].successful and refused[0].reason
    results = probe.set_parameters(kp=0.2, ki=0.0, kd=0.02)
    assert all(r.successful for r in results)
    changed = probe.node.get_clock().now().nanoseconds
    # Pull the target a little so that the error is not tiny, then compare the law on the
    # states stamped after the change (the probe may still be working through older ones).
    probe.publish_target(THESIS_STEP_TARGET[0] + 0.005, THESIS_STEP_TARGET[1])

    def after(state):
        return state.header.stamp.sec * 10**9 + state.header.stamp.nanosec > changed

    assert probe.spin_until(lambda: sum(map(after, probe.states[-200:])) > 100, 10)
    checked = 0
    for state in filter(after, probe.states[-200:]):
        if any(state.saturated):
            continue
        law = 0.2 * np.array(state.error) + 0.02 * np.array(state.derivative)
        np.testing.assert_allclose(state.torque, law, rtol=1e-9, atol=1e-12)
        checked += 1
    assert checked > 20


def test_transient_local_joint_target_is_accepted(graph):
    """A latched publisher (``ros2 topic pub`` with transient local) reaches the controller."""
    probe, procs = graph
    pub = probe.node.create_publisher(JointState, '/fivebar/target_joints', LATCHED_QOS)
    msg = JointState()
    msg.name = ['theta2', 'theta1']  # any order
    msg.position = [0.8, 2.0]
    assert probe.spin_until(lambda: pub.get_subscription_count() > 0, 10)
    pub.publish(msg)
    assert probe.spin_until(
        lambda: np.allclose(probe.states[-1].desired, [2.0, 0.8], atol=1e-12), 5), \
        procs[2].log()[-2000:]
    np.testing.assert_allclose([probe.states[-1].target.x, probe.states[-1].target.y],
                               KIN.forward([2.0, 0.8]), atol=1e-12)
    probe.node.destroy_publisher(pub)


def test_killed_controller_leaves_the_watchdog_to_zero_the_torque(graph):
    probe, procs = graph
    probe.publish_target(0.02, 0.12)
    assert probe.spin_until(lambda: any(abs(v) > 1e-4 for v in probe.joints[-1].effort), 10)
    procs[2].stop(sig=signal.SIGKILL)
    probe.spin(0.5)
    recent = probe.joints[-20:]
    assert len(recent) == 20
    assert all(v == 0.0 for m in recent for v in m.effort), [m.effort for m in recent]
