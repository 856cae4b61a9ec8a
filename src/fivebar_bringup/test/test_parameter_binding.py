"""
The rclpy binding of the parameter specs (fivebar_parameters.ros), in one process.

Kept in fivebar_bringup (the top layer) because it needs the test harness, which sits above
fivebar_parameters in the package graph.
"""

from fivebar_parameters.ros import RigConsensus, SpecParameters
from fivebar_parameters.spec import Param, ParameterError, Spec
from fivebar_testing import harness as testing
import pytest
from rcl_interfaces.msg import ParameterType
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter


def _spec():
    def ordered(values):
        if values['lo'] >= values['hi']:
            raise ValueError('lo must be < hi')
    return Spec((
        Param('gain', 0.5, 'a gain', unit='N·m/rad', min=0.0, max=10.0),
        Param('count', 3, 'a count', min=1, max=100),
        Param('mode', 'a', 'a mode', choices=('a', 'b')),
        Param('pair', (1.0, 2.0), 'a pair', min=-5.0, max=5.0, length=2),
        Param('length', 0.08, 'a link', unit='m', min=0.005, max=1.0, read_only=True),
        Param('lo', 0.0, 'lower', min=-1.0, max=1.0),
        Param('hi', 0.5, 'upper', min=-1.0, max=1.0),
    ), checks=(ordered,))


@pytest.fixture(scope='module')
def ros():
    testing.setup_test_domain()
    context = rclpy.Context()
    rclpy.init(context=context)
    yield context
    rclpy.shutdown(context=context)


def _node(ros, name, overrides=None, **kwargs):
    return Node(name, context=ros, parameter_overrides=[
        Parameter(k, value=v) for k, v in (overrides or {}).items()], **kwargs)


def test_declared_with_types_ranges_and_read_only(ros):
    node = _node(ros, 'binding_describe')
    try:
        SpecParameters(node, _spec())
        gain, count, length, pair = node.describe_parameters(['gain', 'count', 'length',
                                                              'pair'])
        assert gain.type == ParameterType.PARAMETER_DOUBLE
        assert (gain.floating_point_range[0].from_value,
                gain.floating_point_range[0].to_value) == (0.0, 10.0)
        assert 'N·m/rad' in gain.description
        assert (count.integer_range[0].from_value, count.integer_range[0].to_value) == (1, 100)
        assert length.read_only
        assert pair.type == ParameterType.PARAMETER_DOUBLE_ARRAY
        assert '2 elements' in pair.additional_constraints
    finally:
        node.destroy_node()


def test_runtime_changes_validate_then_apply_and_refuse_with_the_reason(ros):
    node = _node(ros, 'binding_set')
    applied = []

    def validate(changes, values):
        if changes.get('gain') == 7.0:
            raise ValueError('seven is refused by the node')

    try:
        params = SpecParameters(node, _spec(), validate=validate,
                                apply=lambda changes, values: applied.append(changes))
        ok = node.set_parameters([Parameter('gain', value=2.0)])[0]
        assert ok.successful and params['gain'] == 2.0 and applied == [{'gain': 2.0}]
        refused = [
            (Parameter('gain', value=1e308), 'gain'),          # rclpy's range
            (Parameter('gain', value='abc'), 'type'),          # static type
            (Parameter('gain', value=True), 'type'),
            (Parameter('gain', value=7.0), 'seven'),           # the node's hook
            (Parameter('mode', value='c'), 'one of'),          # spec choices
            (Parameter('pair', value=[1.0]), '2 elements'),    # spec length
            (Parameter('lo', value=0.9), 'lo must be < hi'),   # cross check
            (Parameter('length', value=0.1), 'read-only'),     # read only
            (Parameter('gain', Parameter.Type.NOT_SET), 'undeclared'),
        ]
        for parameter, fragment in refused:
            result = node.set_parameters([parameter])[0]
            assert not result.successful, parameter
            assert fragment in result.reason, (parameter, result.reason)
        assert params['gain'] == 2.0 and node.get_parameter('gain').value == 2.0
        assert node.has_parameter('gain')
        assert applied == [{'gain': 2.0}]
        # atomically: both or none
        result = node.set_parameters_atomically([Parameter('lo', value=0.8),
                                                 Parameter('hi', value=0.9)])
        assert result.successful and params['lo'] == 0.8 and params['hi'] == 0.9
    finally:
        node.destroy_node()


def test_start_values_are_validated_and_yaml_integers_are_accepted_for_floats(ros):
    node = _node(ros, 'binding_start', {'gain': 3, 'count': 5})
    try:
        params = SpecParameters(node, _spec())
        assert params['gain'] == 3.0 and isinstance(node.get_parameter('gain').value, float)
        assert params['count'] == 5
    finally:
        node.destroy_node()
    for bad, fragment in (({'mode': 'z'}, 'mode'), ({'lo': 0.7}, 'lo must be < hi'),
                          ({'gain': 50.0}, 'gain')):
        node = _node(ros, 'binding_bad', bad)
        try:
            with pytest.raises(ParameterError, match=fragment):
                SpecParameters(node, _spec())
        finally:
            node.destroy_node()


def test_rig_consensus_reports_a_peer_with_other_values(ros):
    # c in a context (DDS participant) of its own, as a node of another process: a late
    # reader in the same participant is not given the latched samples of that participant
    other = rclpy.Context()
    rclpy.init(context=other)
    a = _node(ros, 'rig_a')
    b = _node(ros, 'rig_b')
    c = _node(other, 'rig_c')
    executor = SingleThreadedExecutor(context=ros)
    executor_c = SingleThreadedExecutor(context=other)
    for n in (a, b):
        executor.add_node(n)
    executor_c.add_node(c)

    class Both:
        def spin_once(self, timeout_sec):
            executor.spin_once(timeout_sec=timeout_sec / 2)
            executor_c.spin_once(timeout_sec=timeout_sec / 2)

    spin = Both()
    try:
        ca = RigConsensus(a, {'l1': 0.08, 'volts_per_nm': 91.35})
        RigConsensus(b, {'l1': 0.08, 'volts_per_nm': 91.35})
        # c starts later with another gain: transient local, so a sees it and c sees a
        cc = RigConsensus(c, {'l1': 0.08, 'volts_per_nm': 90.0})
        assert testing.spin_until(a, lambda: '/rig_c' in ca.mismatches and
                                  '/rig_a' in cc.mismatches, 20.0, executor=spin)
        assert 'volts_per_nm' in ca.mismatches['/rig_c']
        assert '/rig_b' not in ca.mismatches
        cc.publish({'l1': 0.08, 'volts_per_nm': 91.35})  # c follows: the report clears
        assert testing.spin_until(a, lambda: '/rig_c' not in ca.mismatches, 20.0,
                                  executor=spin)
    finally:
        executor.shutdown()
        executor_c.shutdown()
        for n in (a, b, c):
            n.destroy_node()
        rclpy.shutdown(context=other)
