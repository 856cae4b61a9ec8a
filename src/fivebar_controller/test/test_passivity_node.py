"""
The passivity layer on the live graph (issue 14): acceptance, the log line and controller_state.

fake_hardware_node (200 Hz) and force_controller_node run from their installed executables;
this process sets the controller's parameters, pushes with the simulated hand
(``/fivebar/external_force``) and records ``/fivebar/controller_state``. What is checked: a
wall outside the a-priori passivity bound is refused with the layer off and accepted with it
on, with the node saying it is 'rendered with passivity control'; in contact with the layer on,
controller_state carries the layer's observed energy, damping and activation rate (finite,
damping >= 0, energy not all zero), and with the layer off no damping and no activations.
"""

import math

from fivebar_kinematics.kinematics import FiveBarKinematics
from fivebar_kinematics.rig import HOME_ANGLES
from fivebar_msgs.msg import ControllerState
from fivebar_testing import harness as testing
from geometry_msgs.msg import WrenchStamped
import pytest
from rcl_interfaces.srv import SetParametersAtomically
import rclpy
from rclpy.parameter import Parameter

NODE = 'force_controller_node'
KIN = FiveBarKinematics()
HOME_Y = float(KIN.forward(HOME_ANGLES)[1])
#: A floor 2 mm below home: the hand's push (-y) takes the handle into it.
STIFF = {'wall.enabled': True, 'wall.normal': [0.0, 1.0], 'wall.offset': HOME_Y - 0.002,
         'wall.stiffness': 200.0, 'wall.damping': 0.02}
#: The hand's push into the wall (N): 0.4 N / 200 N/m = 2 mm beyond the surface, well under
#: the torque-limited force (about 1 N).
PUSH = 0.4


class Probe:
    """Parameter client, the hand's publisher and the controller_state recording."""

    def __init__(self):
        self.node = rclpy.create_node('passivity_node_probe')
        self.states = []
        self.node.create_subscription(ControllerState, '/fivebar/controller_state',
                                      self.states.append, 200)
        self.hand_pub = self.node.create_publisher(WrenchStamped, '/fivebar/external_force', 10)
        self.client = self.node.create_client(SetParametersAtomically,
                                              f'/{NODE}/set_parameters_atomically')

    def set(self, values):
        """Set a dict of parameters at once; return the result (successful, reason)."""
        request = SetParametersAtomically.Request()
        request.parameters = [Parameter(k, value=v).to_parameter_msg() for k, v in values.items()]
        return testing.call_service(self.node, self.client, request, timeout=10.0).result

    def hand(self, fy):
        """Make the simulated hand push with fy N along y (sent a few times)."""
        msg = WrenchStamped()
        msg.header.frame_id = 'fivebar_base'
        msg.wrench.force.y = float(fy)
        for _ in range(3):
            self.hand_pub.publish(msg)
            rclpy.spin_once(self.node, timeout_sec=0.01)

    def spin_until(self, predicate, timeout):
        """Spin until predicate() holds; return whether it did."""
        return testing.spin_until(self.node, predicate, timeout, interval=0.01)


@pytest.fixture(scope='module')
def graph():
    with testing.node_graph(
            [('fivebar_daq', 'fake_hardware_node', {'rate_hz': 200.0}),
             ('fivebar_controller', 'force_controller_node')],
            Probe, lambda p: len(p.states) > 20 and p.client.service_is_ready(),
            before_close=lambda p: p.hand(0.0)) as graph:
        yield graph


def _controller(processes):
    return next(p for p in processes if p.name == NODE)


def test_stiff_wall_refused_without_the_layer_and_rendered_with_it(graph):
    probe, processes = graph
    off = probe.set({**STIFF, 'passivity.layer': False})
    assert not off.successful and 'passiv' in off.reason
    on = probe.set({**STIFF, 'passivity.layer': True})
    assert on.successful, on.reason
    assert _controller(processes).wait_for_log('rendered with passivity control', 10.0)


def test_contact_with_the_layer_on_reports_its_energy_and_damping(graph):
    probe, _ = graph
    assert probe.set({**STIFF, 'passivity.layer': True}).successful
    start = len(probe.states)
    probe.hand(-PUSH)

    def contact():
        return sum(s.wall_penetration > 0.0 for s in probe.states[start:]) >= 100
    assert probe.spin_until(contact, 30.0), 'no contact with the wall'
    touching = [s for s in probe.states[start:] if s.wall_penetration > 0.0]
    for s in touching:
        assert s.mode == 'force'
        assert math.isfinite(s.passivity_energy)
        assert math.isfinite(s.passivity_damping) and s.passivity_damping >= 0.0
        assert math.isfinite(s.passivity_activations) and s.passivity_activations >= 0.0
    # the observer integrates F·dx at the port: pressing 2 mm into a 200 N/m wall moves energy
    assert any(s.passivity_energy != 0.0 for s in touching)
    probe.hand(0.0)


def test_layer_off_reports_no_damping(graph):
    probe, _ = graph
    probe.hand(0.0)
    assert probe.set({'wall.enabled': False, 'wall.stiffness': 8.0,
                      'passivity.layer': False}).successful
    start = len(probe.states)
    # the activation rate is over whole one-second windows: wait for one after the switch
    assert probe.spin_until(lambda: len(probe.states) - start >= 450, 30.0)
    for s in probe.states[-20:]:  # the observer still observes; the controller is off
        assert math.isfinite(s.passivity_energy)
        assert (s.passivity_damping, s.passivity_activations) == (0.0, 0.0)
