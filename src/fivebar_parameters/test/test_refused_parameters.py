"""
The 16 parameter changes issue #12 found accepted, sent to the real nodes: each is refused.

The nodes (pid_controller_node configured, so its passivity check is live; kinematics_node;
fake_hardware_node's HardwareNode with the simulated backend, unconfigured, where
``diagnostics_period`` is a runtime parameter) run in this process; every change goes through
the node's own ``set_parameters`` service, as ``ros2 param set`` and the fuzz campaign sent
it (ParameterValue messages: a wrong type, an array or NOT_SET arrive as such). Each answer
must be unsuccessful with a reason, and the value the node holds must not change. What makes
them refused today: every number has a finite physical range in its spec (kp <= 100, ...,
max_state_age <= 1 s, control_rate_hz <= 10 kHz, l2 >= 5 mm and read-only), the descriptors
are statically typed (no bool for a float, no string or array for a scalar) and a declared
parameter cannot be undeclared (rclpy's static typing and SpecParameters both refuse NOT_SET).
"""

import gc
import math
import threading

from fivebar_controller.pid_controller_node import PidControllerNode
from fivebar_daq.daq_node import HardwareNode, simulated_backend
from fivebar_kinematics.kinematics_node import KinematicsNode
from fivebar_testing import harness as testing
import pytest
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters
import rclpy
from rclpy.executors import SingleThreadedExecutor

CONTROLLER = 'pid_controller_node'
KINEMATICS = 'kinematics_node'
HARDWARE = 'fake_hardware_node'


def _value(value):
    """Return the ParameterValue message of a Python value (None: NOT_SET)."""
    msg = ParameterValue()
    if value is None:
        msg.type = ParameterType.PARAMETER_NOT_SET
    elif isinstance(value, bool):
        msg.type, msg.bool_value = ParameterType.PARAMETER_BOOL, value
    elif isinstance(value, int):
        msg.type, msg.integer_value = ParameterType.PARAMETER_INTEGER, value
    elif isinstance(value, float):
        msg.type, msg.double_value = ParameterType.PARAMETER_DOUBLE, value
    elif isinstance(value, str):
        msg.type, msg.string_value = ParameterType.PARAMETER_STRING, value
    elif all(isinstance(v, bool) for v in value):
        msg.type, msg.bool_array_value = ParameterType.PARAMETER_BOOL_ARRAY, list(value)
    elif all(isinstance(v, float) for v in value):
        msg.type, msg.double_array_value = ParameterType.PARAMETER_DOUBLE_ARRAY, list(value)
    elif all(isinstance(v, str) for v in value):
        msg.type, msg.string_array_value = ParameterType.PARAMETER_STRING_ARRAY, list(value)
    else:
        raise TypeError(value)
    return msg


class Graph:
    """The three nodes and a client in one context, spun by one executor in a thread."""

    def __init__(self):
        testing.setup_test_domain()
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.controller = PidControllerNode(context=self.context)
        self.kinematics = KinematicsNode(context=self.context)
        self.hardware = HardwareNode(simulated_backend(), context=self.context)
        self.client = rclpy.create_node('refused_parameters_client', context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        for node in (self.controller, self.kinematics, self.hardware, self.client):
            self.executor.add_node(node)
        self.services = {name: self.client.create_client(SetParameters, f'/{name}/set_parameters')
                         for name in (CONTROLLER, KINEMATICS, HARDWARE)}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()
        # the passivity check of the haptic parameters runs once the controller is configured
        self.controller.trigger_configure()
        assert self.controller.haptics is not None

    def _spin(self):
        while not self._stop.is_set() and self.context.ok():
            self.executor.spin_once(timeout_sec=0.02)

    def node(self, name):
        return {CONTROLLER: self.controller, KINEMATICS: self.kinematics,
                HARDWARE: self.hardware}[name]

    def set(self, name, changes):
        """Send ``changes`` ({parameter: value}) in one request; return the results."""
        client = self.services[name]
        assert client.wait_for_service(timeout_sec=20.0), client.srv_name
        request = SetParameters.Request()
        request.parameters = [Parameter(name=k, value=_value(v)) for k, v in changes.items()]
        future = client.call_async(request)
        assert testing.wait_for(future.done, 20.0), f'{client.srv_name} did not answer'
        return future.result().results

    def close(self):
        self._stop.set()
        self._thread.join(5.0)
        self.executor.shutdown()
        for node in (self.controller, self.kinematics, self.hardware, self.client):
            node.destroy_node()
        rclpy.shutdown(context=self.context)
        self.controller = self.kinematics = self.hardware = self.client = None
        self.executor = self.services = None
        gc.collect()


@pytest.fixture(scope='module')
def graph():
    g = Graph()
    yield g
    g.close()


#: (node, parameter, value) of the 16 changes the fuzz campaign saw accepted.
CASES = [
    (CONTROLLER, 'kp', 1e308),
    (CONTROLLER, 'ki', 1e308),
    (CONTROLLER, 'kd', 1e308),
    (CONTROLLER, 'kaw', 1e308),
    (CONTROLLER, 'switch_time', True),
    (CONTROLLER, 'max_state_age', 1e308),  # would switch the stale-state guard off
    (CONTROLLER, 'control_rate_hz', 1e308),
    (CONTROLLER, 'passivity.velocity_cutoff_hz', 1e308),
    (CONTROLLER, 'wall.stiffness', 1000.0),  # right after control_rate_hz = 1e308 (see below)
    (KINEMATICS, 'l2', 1e-12),
    (HARDWARE, 'diagnostics_period', 'abc'),
    (HARDWARE, 'diagnostics_period', True),
    (HARDWARE, 'diagnostics_period', [1.0, 2.0]),
    (HARDWARE, 'diagnostics_period', ['a', 'b']),
    (HARDWARE, 'diagnostics_period', [True]),
    (HARDWARE, 'diagnostics_period', None),  # NOT_SET: would undeclare it
]


def test_the_list_is_the_issues_sixteen():
    assert len(CASES) == 16 and len(set(map(repr, CASES))) == 16


@pytest.mark.parametrize('node, name, value', CASES,
                         ids=[f'{n}:{p}={v!r}' for n, p, v in CASES])
def test_a_change_the_fuzz_campaign_got_through_is_refused(graph, node, name, value):
    target = graph.node(node)
    before = target.get_parameter(name).value
    if name == 'wall.stiffness':
        # the campaign's sequence: control_rate_hz = 1e308 first (refused now), so the
        # passivity check still assumes the real 200 Hz and refuses a 1000 N/m wall
        (rate,) = graph.set(node, {'control_rate_hz': 1e308})
        assert not rate.successful
        assert target.get_parameter('control_rate_hz').value == 200.0
        (enable,) = graph.set(node, {'wall.enabled': True})
        assert enable.successful, enable.reason
    results = graph.set(node, {name: value})
    assert len(results) == 1
    assert not results[0].successful, (node, name, value)
    assert results[0].reason, 'a refusal says why'
    assert len(results[0].reason) <= 2000
    assert target.has_parameter(name)
    after = target.get_parameter(name).value
    assert after == before or (isinstance(after, float) and math.isnan(after)
                               and math.isnan(before))


def test_the_same_parameters_take_a_valid_value(graph):
    # the refusals above are the ranges and types, not a node that refuses everything
    for node, changes in ((CONTROLLER, {'kp': 0.07, 'switch_time': 0.2, 'max_state_age': 0.2,
                                        'wall.stiffness': 5.0}),
                          (HARDWARE, {'diagnostics_period': 0.5})):
        results = graph.set(node, changes)
        assert all(r.successful for r in results), [r.reason for r in results]
        for name, value in changes.items():
            assert graph.node(node).get_parameter(name).value == value
