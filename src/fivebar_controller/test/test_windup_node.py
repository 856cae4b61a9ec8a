"""
No integral windup across an e-stop on the live graph (issue #12, item 5; process test).

fake_hardware_node (200 Hz) and pid_controller_node run as processes from their installed
executables; this process is the user: it publishes targets, calls the DAQ's e-stop and reset
services and the controller's lifecycle services, and records ``/fivebar/controller_state``,
``/joint_states`` and ``/diagnostics``. The tests share one graph and run in order:

1. the normal thesis step from home: its settling time (2 % band of the step, the end effector
   inside it for good) is the reference;
2. back home, the controller re-activated (fresh PID, no target);
3. e-stop latched, the same step target published, 3 s of joint states: the controller's
   integral does not grow (before the fix it wound up to 0.77 rad·s, a third of the torque
   limit) and /diagnostics says the integral is held; after the reset the step settles as the
   normal one did (before: about 1.8 s longer in the simulated loop).

Sizes: the plant sticks (Coulomb friction) inside about 12 mm until the integral breaks it
loose, so the settling time of a 0.02 x 120 mm band is seconds; the margin of the comparison
(0.75 s) is well below what the windup costs and above what the transport's timing changes.
"""

import math

from diagnostic_msgs.msg import DiagnosticArray
from fivebar_kinematics.kinematics import FiveBarKinematics
from fivebar_kinematics.rig import HOME_ANGLES, THESIS_STEP_TARGET
from fivebar_msgs.msg import ControllerState
from fivebar_testing import harness as testing
from geometry_msgs.msg import PointStamped
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState
import numpy as np
import pytest
import rclpy
from rclpy.qos import QoSDurabilityPolicy, QoSProfile, QoSReliabilityPolicy
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

KIN = FiveBarKinematics()
TOPIC_PUB_QOS = QoSProfile(depth=10, reliability=QoSReliabilityPolicy.RELIABLE,
                           durability=QoSDurabilityPolicy.VOLATILE)
HOME_POINT = tuple(float(v) for v in KIN.forward(np.array(HOME_ANGLES)))
STEP = math.dist(HOME_POINT, THESIS_STEP_TARGET)
BAND = 0.02 * STEP  # m
RATE = 200.0
HOLD_S = 1.0  # inside the band this long: settled
MARGIN_S = 0.75


def seconds(msg):
    """Return a message's header stamp (s)."""
    return msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec


def error_m(state):
    """Return the Cartesian error of a controller state (m)."""
    return math.hypot(state.cartesian_error.x, state.cartesian_error.y)


class Probe:
    """The user: topics recorded, targets published, services called."""

    def __init__(self):
        self.node = rclpy.create_node('windup_probe')
        self.states, self.joints, self.diagnostics = [], [], []
        self.node.create_subscription(ControllerState, '/fivebar/controller_state',
                                      self.states.append, 200)
        self.node.create_subscription(JointState, '/joint_states', self.joints.append, 200)
        self.node.create_subscription(DiagnosticArray, '/diagnostics',
                                      lambda m: self.diagnostics.extend(m.status), 20)
        self.target_pub = self.node.create_publisher(PointStamped, '/fivebar/target',
                                                     TOPIC_PUB_QOS)
        self.estop_client = self.node.create_client(Trigger, '/fivebar/estop')
        self.reset_client = self.node.create_client(Trigger, '/fivebar/reset')
        self.change_state = self.node.create_client(ChangeState,
                                                    '/pid_controller_node/change_state')

    def spin_until(self, predicate, timeout):
        return testing.spin_until(self.node, predicate, timeout, interval=0.005)

    def publish_target(self, point):
        msg = PointStamped()
        msg.header.frame_id = 'fivebar_base'
        msg.point.x, msg.point.y = point
        self.target_pub.publish(msg)

    def target(self, point, timeout=15.0):
        """Publish a target until the controller states carry it; return the first such state."""
        start = len(self.states)

        def carried():
            return any(abs(s.target.x - point[0]) < 1e-9 and abs(s.target.y - point[1]) < 1e-9
                       for s in self.states[start:])

        assert testing.republish_until(self.node, lambda: self.publish_target(point), carried,
                                       timeout)
        return next(s for s in self.states[start:] if abs(s.target.x - point[0]) < 1e-9)

    def trigger(self, client):
        return testing.call_service(self.node, client, Trigger.Request(), timeout=10.0)

    def transition(self, transition_id):
        request = ChangeState.Request()
        request.transition.id = transition_id
        return testing.call_service(self.node, self.change_state, request,
                                    timeout=10.0).success

    def settle(self, since, timeout=40.0):
        """Wait until the error stayed inside BAND for HOLD_S; return the settling time (s)."""
        def settled():
            recent = [s for s in self.states[-int(4 * RATE * HOLD_S):] if seconds(s) >= since]
            if not recent or seconds(recent[-1]) - since < HOLD_S:
                return False
            tail = [s for s in recent if seconds(s) > seconds(recent[-1]) - HOLD_S]
            return len(tail) > 0.2 * RATE * HOLD_S and all(error_m(s) < BAND for s in tail)

        assert self.spin_until(settled, timeout), (
            f'not settled: error {1e3 * error_m(self.states[-1]):.2f} mm')
        recent = [s for s in self.states if seconds(s) >= since]
        outside = [seconds(s) for s in recent if error_m(s) >= BAND]
        return (max(outside) + 1.0 / RATE - since) if outside else 0.0


@pytest.fixture(scope='module')
def graph():
    with testing.node_graph(
            [('fivebar_daq', 'fake_hardware_node'),
             ('fivebar_controller', 'pid_controller_node')],
            Probe, lambda p: len(p.states) > 10 and len(p.joints) > 10) as graph:
        yield graph


RESULTS = {}


def test_the_normal_step_settles(graph):
    probe, procs = graph
    first = probe.target(THESIS_STEP_TARGET)
    RESULTS['normal'] = probe.settle(seconds(first))
    assert 0.2 < RESULTS['normal'] < 20.0, RESULTS


def test_back_home_and_reactivated(graph):
    probe, procs = graph
    first = probe.target(HOME_POINT)
    probe.settle(seconds(first))
    assert probe.transition(Transition.TRANSITION_DEACTIVATE)
    assert probe.transition(Transition.TRANSITION_ACTIVATE)  # fresh PID, no target
    active = probe.node.get_clock().now().nanoseconds * 1e-9

    def fresh():
        return [s for s in probe.states if seconds(s) > active]

    assert probe.spin_until(lambda: len(fresh()) > 20, 10)
    assert all(v == 0.0 for s in fresh() for v in s.integral + s.torque)


def test_after_a_3_s_estop_the_step_settles_as_the_normal_one(graph):
    probe, procs = graph
    assert 'normal' in RESULTS, 'the normal step test must run first'
    assert probe.trigger(probe.estop_client).success
    first = probe.target(THESIS_STEP_TARGET)  # accepted while the DAQ applies nothing
    start = seconds(first)
    assert probe.spin_until(lambda: probe.joints and seconds(probe.joints[-1]) > start + 3.0,
                            20)
    during = [s for s in probe.states if seconds(s) >= start]
    assert len(during) > 0.2 * RATE * 3.0  # (a loaded probe misses some)
    assert all(v == 0.0 for m in probe.joints if seconds(m) > start for v in m.effort)
    # the law asked for torque all along, but nothing of the 3 s went into the integral:
    # at most the first periods before the controller saw the zero effort
    error = max(abs(v) for v in during[0].error)
    assert max(abs(v) for v in during[-1].integral) < 5 * error / RATE, during[-1].integral
    assert any(abs(v) > 1e-3 for v in during[-1].torque)
    mine = [d for d in probe.diagnostics if d.name == 'pid_controller_node: control']
    assert any('integral held' in d.message for d in mine), [d.message for d in mine[-3:]]
    assert probe.trigger(probe.reset_client).success
    assert probe.spin_until(lambda: any(abs(v) > 1e-4 for v in probe.joints[-1].effort), 10)
    released = next(seconds(m) for m in probe.joints
                    if seconds(m) > start and any(abs(v) > 1e-4 for v in m.effort))
    after = probe.settle(released)
    print(f'settling: normal {RESULTS["normal"]:.3f} s, after the e-stop {after:.3f} s')
    assert after <= RESULTS['normal'] + MARGIN_S, (after, RESULTS['normal'])
