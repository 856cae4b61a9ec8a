"""
The closed loop on the simulated device, as separate processes (issue 4, part B).

fake_hardware_node and pid_controller_node are started from their installed executables (as
``ros2 run`` would; the controller solves Cartesian targets itself, no kinematics_node), the
thesis step target is published with the QoS of ``ros2 topic pub``, and the end-effector must
settle within 0.5 mm with the thesis gains. The tests of this module share one graph and run
in order; the controller's lifecycle is driven through its services, a later test kills the
controller and the signal test starts a fresh one. The last tests start controllers with
unusable parameters on their own.
"""

import math
import signal
import time

from fivebar_kinematics.kinematics import FiveBarKinematics
from fivebar_kinematics.params import RIG_SPEC
from fivebar_kinematics.rig import THESIS_STEP_TARGET
from fivebar_msgs.msg import ControllerState, RigParameters
from fivebar_testing import harness as testing
from geometry_msgs.msg import PointStamped
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState, GetState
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
        self.change_state = self.node.create_client(ChangeState,
                                                    '/pid_controller_node/change_state')
        self.get_state = self.node.create_client(GetState, '/pid_controller_node/get_state')
        self.rig = []
        self.node.create_subscription(RigParameters, '/fivebar/rig_parameters',
                                      self.rig.append, LATCHED_QOS)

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

    def transition(self, transition_id):
        """Ask the controller for a lifecycle transition; return whether it succeeded."""
        request = ChangeState.Request()
        request.transition.id = transition_id
        return testing.call_service(self.node, self.change_state, request,
                                    timeout=10.0).success

    def lifecycle_state(self):
        return testing.call_service(self.node, self.get_state, GetState.Request(),
                                    timeout=5.0).current_state.label


CONTROLLER = 1  # index of the controller in the graph's processes


@pytest.fixture(scope='module')
def graph():
    with testing.node_graph(
            [('fivebar_daq', 'fake_hardware_node'),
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

    # Re-publish until the controller shows the target (a new subscription may not be
    # matched yet); the controller solves it with its own inverse kinematics.
    assert testing.republish_until(probe.node, lambda: probe.publish_target(*target),
                                   accepted, 15), procs[CONTROLLER].log()
    assert 'new target (0.0400, 0.0731) m -> motor angles (155.86, 24.14) deg' in \
        procs[CONTROLLER].log()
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

    def key(msg):
        return (msg.header.stamp.sec, msg.header.stamp.nanosec)

    def matches():
        """Return the last 100 states with the joint state and the effort of their stamp."""
        joints = {key(m): m for m in probe.joints}
        efforts = {key(m): m for m in probe.efforts}
        # the newest messages of the other topics may still be in flight
        return [(s, joints[key(s)], efforts[key(s)]) for s in probe.states[-100:]
                if key(s) in joints and key(s) in efforts]

    # (a loaded probe receives the three topics unevenly: wait for the stamps to meet)
    probe.spin_until(lambda: len(matches()) > 50, 10.0)
    matched = 0
    for state, js, effort in matches():
        matched += 1
        order = [list(js.name).index(n) for n in ('theta1', 'theta2')]
        measured = np.array([js.position[i] for i in order])
        np.testing.assert_allclose(state.measured, measured, rtol=0, atol=1e-12)
        np.testing.assert_allclose(state.error, np.array(state.desired) - measured, atol=1e-12)
        np.testing.assert_allclose([state.end_effector.x, state.end_effector.y],
                                   KIN.forward(measured), atol=1e-12)
        np.testing.assert_allclose(state.voltage, 91.35 * np.array(state.torque), atol=1e-9)
        np.testing.assert_allclose(effort.effort, state.torque, atol=0)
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

    def usable(state):
        return after(state) and not any(state.saturated)

    # Wait for enough unsaturated states after the change: how many of the first ones the
    # clamp takes (the device pulled toward the new target) depends on how fast the loaded
    # graph answers, not on the law checked here.
    assert probe.spin_until(lambda: sum(map(after, probe.states[-200:])) > 100
                            and sum(map(usable, probe.states[-200:])) > 20, 20)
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
        procs[CONTROLLER].log()[-2000:]
    np.testing.assert_allclose([probe.states[-1].target.x, probe.states[-1].target.y],
                               KIN.forward([2.0, 0.8]), atol=1e-12)
    probe.node.destroy_publisher(pub)


def test_unreachable_target_is_refused_with_the_reason_and_the_previous_one_kept(graph):
    probe, procs = graph
    desired = list(probe.states[-1].desired)
    target = (probe.states[-1].target.x, probe.states[-1].target.y)
    probe.publish_target(0.04, 0.5)  # beyond the reach of both chains
    assert procs[CONTROLLER].wait_for_log('target (0.0400, 0.5000) rejected', 10)
    log = procs[CONTROLLER].log()
    assert 'keeping the previous target' in log and 'reach' in log.split('rejected')[-1]
    probe.spin(0.2)
    np.testing.assert_allclose(probe.states[-1].desired, desired, atol=0)
    assert (probe.states[-1].target.x, probe.states[-1].target.y) == target


def test_rig_parameters_are_published_and_a_differing_peer_is_reported(graph):
    probe, procs = graph
    name = '/pid_controller_node'

    def published():
        return any(m.node == name for m in probe.rig)
    assert probe.spin_until(published, 10)
    mine = dict(zip(*next((m.names, m.values) for m in probe.rig if m.node == name)))
    assert set(mine) == set(RIG_SPEC.names)
    assert mine['volts_per_nm'] == 91.35 and mine['torque_limit'] == 0.1
    assert 'rig parameters differ' not in procs[CONTROLLER].log()
    # A peer running with another amplifier gain is reported by the controller.
    pub = probe.node.create_publisher(RigParameters, '/fivebar/rig_parameters', LATCHED_QOS)
    peer = RigParameters(node='/odd_peer', names=list(mine),
                         values=[50.0 if n == 'volts_per_nm' else v for n, v in mine.items()])
    pub.publish(peer)
    assert procs[CONTROLLER].wait_for_log('rig parameters differ from /odd_peer', 10)
    assert 'volts_per_nm 50.0 there vs 91.35 here' in procs[CONTROLLER].log()
    probe.node.destroy_publisher(pub)


def stamp_ns(msg):
    """Return a message's header stamp in ns."""
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def test_deactivate_publishes_one_zero_command_and_stops_control(graph):
    probe, procs = graph
    probe.publish_target(0.02, 0.12)
    assert probe.spin_until(lambda: any(abs(v) > 1e-4 for v in probe.efforts[-1].effort), 10)
    assert probe.transition(Transition.TRANSITION_DEACTIVATE)
    done = probe.node.get_clock().now().nanoseconds
    assert probe.lifecycle_state() == 'inactive'
    probe.spin(1.0)  # an active controller would answer ~200 joint states in this window
    assert not [m for m in probe.efforts if stamp_ns(m) > done]  # no control while inactive
    assert not [s for s in probe.states if stamp_ns(s) > done]
    last = max(probe.efforts, key=stamp_ns)
    assert all(v == 0.0 for v in last.effort), last.effort  # the last command was zero
    applied = [m for m in probe.joints if stamp_ns(m) > done]
    assert len(applied) > 20 and all(v == 0.0 for m in applied for v in m.effort)
    states = len(probe.states)
    probe.publish_target(*THESIS_STEP_TARGET)
    assert procs[CONTROLLER].wait_for_log('target ignored: the controller is inactive', 5)
    # Activated again, it starts from scratch: no target, zero torque.
    assert probe.transition(Transition.TRANSITION_ACTIVATE)
    assert probe.spin_until(lambda: len(probe.states) > states + 20, 10)
    recent = probe.states[-10:]
    assert all(s.mode == 'position' and math.isnan(s.target.x) for s in recent)
    assert all(v == 0.0 for s in recent for v in s.torque)
    # Cleaned up and configured again: the same parameters, a working controller.
    assert probe.transition(Transition.TRANSITION_DEACTIVATE)
    assert probe.transition(Transition.TRANSITION_CLEANUP)
    assert probe.lifecycle_state() == 'unconfigured'
    assert probe.transition(Transition.TRANSITION_CONFIGURE)
    assert probe.transition(Transition.TRANSITION_ACTIVATE)
    assert testing.republish_until(probe.node, lambda: probe.publish_target(0.02, 0.12),
                                   lambda: any(abs(v) > 1e-4 for v in probe.efforts[-1].effort),
                                   10), procs[CONTROLLER].log()[-2000:]


def test_killed_controller_leaves_the_watchdog_to_zero_the_torque(graph):
    probe, procs = graph
    probe.publish_target(0.02, 0.12)
    assert probe.spin_until(lambda: any(abs(v) > 1e-4 for v in probe.joints[-1].effort), 10)
    procs[CONTROLLER].stop(sig=signal.SIGKILL)
    # the DAQ's watchdog (command_timeout 0.05 s) zeroes the output: every sample taken more
    # than half a second after the kill has zero effort
    after = probe.node.get_clock().now().nanoseconds + 500_000_000

    def recent():
        return [m for m in probe.joints if stamp_ns(m) > after]
    assert probe.spin_until(lambda: len(recent()) >= 20, 10)
    assert all(v == 0.0 for m in recent() for v in m.effort), [m.effort for m in recent()]


@pytest.mark.parametrize('sig', [signal.SIGTERM, signal.SIGINT])
def test_signal_publishes_a_last_zero_command_and_exits_cleanly(graph, sig):
    probe, procs = graph
    procs[CONTROLLER].close()  # (killed by the test before, or stopped by the last run)
    started = probe.node.get_clock().now().nanoseconds
    procs[CONTROLLER] = testing.NodeProcess().start('fivebar_controller',
                                                    'pid_controller_node')

    def driving():  # the new controller's commands, not the last ones of the one before
        last = probe.efforts[-1]
        return stamp_ns(last) > started and any(abs(v) > 1e-4 for v in last.effort)
    assert testing.republish_until(probe.node, lambda: probe.publish_target(0.02, 0.12),
                                   driving, 20), procs[CONTROLLER].log()
    code = procs[CONTROLLER].stop(sig=sig, timeout=10)
    probe.spin(0.3)
    log = procs[CONTROLLER].log()
    assert code == 0 and not procs[CONTROLLER].killed, log[-2000:]
    assert f'{signal.Signals(sig).name} received' in log
    assert all(v == 0.0 for v in probe.efforts[-1].effort), probe.efforts[-1].effort
    procs[CONTROLLER].close()


def test_without_autostart_the_controller_waits_unconfigured_for_its_transitions(graph):
    probe, procs = graph
    procs[CONTROLLER].close()
    started = probe.node.get_clock().now().nanoseconds
    seen = len(probe.rig)
    procs[CONTROLLER] = testing.NodeProcess().start('fivebar_controller', 'pid_controller_node',
                                                    params={'autostart': False})
    # up when its rig values arrive (the services of the controller before may still be known)
    assert probe.spin_until(lambda: any(m.node == '/pid_controller_node'
                                        for m in probe.rig[seen:]), 20), procs[CONTROLLER].log()
    assert probe.spin_until(lambda: probe.get_state.service_is_ready(), 20)
    assert probe.lifecycle_state() == 'unconfigured'
    probe.publish_target(0.02, 0.12)
    probe.spin(0.5)
    assert not [m for m in probe.efforts if stamp_ns(m) > started]
    assert probe.transition(Transition.TRANSITION_CONFIGURE)
    assert probe.lifecycle_state() == 'inactive'
    assert probe.transition(Transition.TRANSITION_ACTIVATE)

    def driving():
        last = probe.efforts[-1]
        return stamp_ns(last) > started and any(abs(v) > 1e-4 for v in last.effort)
    assert testing.republish_until(probe.node, lambda: probe.publish_target(0.02, 0.12),
                                   driving, 20), procs[CONTROLLER].log()


@pytest.mark.parametrize('params,fragment', [
    ({'kp': 1e308}, 'kp'),
    ({'max_state_age': 0.0}, 'max_state_age'),
    ({'torque_limit': 0.2}, 'clamp'),
    ({'wall.stiffness': 500.0}, 'passivity bound'),
])
def test_unusable_start_values_exit_1_with_one_line(params, fragment):
    testing.setup_test_domain()
    with testing.NodeProcess() as proc:
        proc.start('fivebar_controller', 'pid_controller_node', params=params)
        assert testing.wait_for(lambda: proc.returncode is not None, 30), proc.log()
        lines = [line for line in proc.log().splitlines() if line.strip()]
        assert proc.returncode == 1, proc.log()
        assert len(lines) == 1 and fragment in lines[0], lines
