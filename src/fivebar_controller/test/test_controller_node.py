"""
The controller node in this process (no subprocess): parameters, lifecycle, in-process cycle.

Each test builds a PidControllerNode on a private rclpy context (the harness gives the process
its own ROS domain) and drives it directly: declared descriptors, runtime validation and
apply, the lifecycle transitions and :meth:`PidControllerNode.control_sample`, and the way out
when the context is already gone.
"""

from types import SimpleNamespace

from fivebar_controller.params import CONTROLLER_SPEC
from fivebar_controller.pid_controller_node import PidControllerNode
from fivebar_kinematics.rig import HOME_ANGLES, THESIS_STEP_TARGET
from fivebar_parameters.spec import ParameterError
from fivebar_testing import harness as testing
import numpy as np
import pytest
from rcl_interfaces.msg import ParameterType
import rclpy
from rclpy.lifecycle import TransitionCallbackReturn
from rclpy.parameter import Parameter

SUCCESS = TransitionCallbackReturn.SUCCESS


@pytest.fixture
def context():
    testing.setup_test_domain()
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    yield ctx
    rclpy.try_shutdown(context=ctx)


def _node(context, overrides=None, **kwargs):
    return PidControllerNode(context=context, parameter_overrides=[
        Parameter(k, value=v) for k, v in (overrides or {}).items()], **kwargs)


def _sample(theta=HOME_ANGLES):
    return SimpleNamespace(stamp=None, position=np.array(theta), velocity=np.zeros(2))


def test_parameters_are_declared_with_ranges_units_and_read_only(context):
    node = _node(context, inprocess=True)
    try:
        kp, age, friction, geometry, decimation = node.describe_parameters(
            ['kp', 'max_state_age', 'plant.viscous_friction', 'l1', 'state_decimation'])
        assert kp.type == ParameterType.PARAMETER_DOUBLE
        assert (kp.floating_point_range[0].from_value, kp.floating_point_range[0].to_value) == (
            0.0, CONTROLLER_SPEC['kp'].max)
        assert 'N·m/rad' in kp.description
        assert (age.floating_point_range[0].from_value,
                age.floating_point_range[0].to_value) == (0.001, 1.0)
        assert friction.read_only and geometry.read_only and not kp.read_only
        assert (decimation.integer_range[0].from_value, decimation.integer_range[0].to_value) \
            == (1, 1000)
        assert not node.has_parameter('ik_service') and not node.has_parameter('ik_timeout')
    finally:
        node.destroy_node()


def test_a_bad_start_value_raises_with_the_reason(context):
    for overrides, fragment in (({'kp': 1e308}, 'kp'), ({'torque_limit': 0.2}, 'clamp'),
                                ({'mode': 'hover'}, 'mode'), ({'l2': 0.001}, 'l2')):
        with pytest.raises(ParameterError, match=fragment):
            _node(context, overrides)


def test_runtime_changes_are_validated_then_applied_under_the_lock(context):
    node = _node(context, default_mode='force')
    try:
        assert node.state_label == 'unconfigured' and node.core is None
        assert node.autostart() and node.active
        core = node.core
        assert core.mode == 'force'
        ok = node.set_parameters([Parameter('kp', value=0.2), Parameter('mode', value='idle'),
                                  Parameter('torque_limit', value=0.05)])
        assert all(r.successful for r in ok)
        assert core.pid.config.kp == 0.2 and core.mode == 'idle'
        assert core.torque_limit == 0.05 and core.pid.config.torque_limit == 0.05
        assert node.rig.values['torque_limit'] == 0.05  # republished for the peers
        refused = node.set_parameters([Parameter('wall.stiffness', value=500.0)])[0]
        assert not refused.successful and 'passivity bound' in refused.reason
        assert node.haptics.settings['wall.stiffness'] == CONTROLLER_SPEC['wall.stiffness'].default
        assert node.get_parameter('wall.stiffness').value == 8.0
        refused = node.set_parameters([Parameter('plant.gravity', value=1.0)])[0]
        assert not refused.successful  # read-only
        refused = node.set_parameters([Parameter('torque_limit', value=0.2)])[0]
        assert not refused.successful and 'clamp' in refused.reason
        assert core.torque_limit == 0.05
    finally:
        node.stop()
        node.destroy_node()


def test_inprocess_cycle_follows_the_lifecycle(context):
    node = _node(context, inprocess=True)
    try:
        assert node.control_sample(_sample()) is None  # unconfigured: no answer
        assert node.autostart()
        assert np.all(node.control_sample(_sample()) == 0.0)  # no target yet
        ok, why = node.core.set_target_point(THESIS_STEP_TARGET)
        assert ok, why
        torque = node.control_sample(_sample())
        assert torque[0] > 0.0 > torque[1]
        assert node.trigger_deactivate() == SUCCESS
        assert np.all(node.control_sample(_sample()) == 0.0)  # one zero answer ...
        assert node.control_sample(_sample()) is None  # ... then the DAQ decides
        assert node.trigger_activate() == SUCCESS
        assert node.core.target_point is None  # activated from scratch
        assert np.all(node.control_sample(_sample()) == 0.0)
        assert node.trigger_deactivate() == SUCCESS and node.trigger_cleanup() == SUCCESS
        assert node.core is None
        assert np.all(node.control_sample(_sample()) == 0.0)  # the deactivation's zero
        assert node.control_sample(_sample()) is None
    finally:
        node.stop()
        node.destroy_node()


def test_the_way_out_never_raises_when_the_context_is_gone(context):
    node = _node(context)
    assert node.autostart()
    rclpy.shutdown(context=context)
    node.publish_zero('test')  # logs instead of raising
    node.stop()
    node.destroy_node()
