"""
The controller node in this process (no subprocess): parameters, lifecycle, in-process cycle.

Each test builds a PidControllerNode on a private rclpy context (the harness gives the process
its own ROS domain) and drives it directly: declared descriptors, runtime validation and
apply, the lifecycle transitions and :meth:`PidControllerNode.control_sample`, and the way out
when the context is already gone.
"""

import time
from types import SimpleNamespace

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from fivebar_controller.params import CONTROLLER_SPEC
from fivebar_controller.pid_controller_node import frame_refused, PidControllerNode
from fivebar_kinematics.rig import HOME_ANGLES, JOINT_NAMES, THESIS_STEP_TARGET
from fivebar_parameters.spec import ParameterError
from fivebar_testing import harness as testing
from geometry_msgs.msg import PointStamped, WrenchStamped
import numpy as np
import pytest
from rcl_interfaces.msg import ParameterType
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.lifecycle import TransitionCallbackReturn
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState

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


def _point(x, y, frame):
    msg = PointStamped()
    msg.header.frame_id = frame
    msg.point.x, msg.point.y = float(x), float(y)
    return msg


def test_a_target_or_force_in_another_frame_is_refused_with_the_reason(context):
    node = _node(context, default_mode='force')
    try:
        assert node.autostart()
        core = node.core
        node._on_target(_point(*THESIS_STEP_TARGET, 'fivebar_base'))
        assert core.target_point == THESIS_STEP_TARGET
        node._on_target(_point(0.05, 0.15, 'world'))  # refused: the target stays
        assert core.target_point == THESIS_STEP_TARGET
        for frame in ('', '/fivebar_base'):
            node._on_target(_point(0.05, 0.15, frame))
            assert core.target_point == (0.05, 0.15)
            node._on_target(_point(*THESIS_STEP_TARGET, 'fivebar_base'))
        assert 'world' in frame_refused('world') and 'fivebar_base' in frame_refused('world')
        assert frame_refused('x' * 10**5).count('x') < 100  # a bounded reason
        wrench = WrenchStamped()
        wrench.header.frame_id = 'tool'
        wrench.wrench.force.x = 0.3
        node._on_force(wrench)
        assert np.all(core.force_command == 0.0)
        wrench.header.frame_id = 'fivebar_base'
        node._on_force(wrench)
        assert core.force_command[0] == 0.3
    finally:
        node.stop()
        node.destroy_node()


def test_hardware_gone_is_warned_and_reported_in_diagnostics(context):
    node = _node(context, {'max_state_age': 0.05})
    probe = rclpy.create_node('diag_probe', context=context)
    statuses = []
    probe.create_subscription(DiagnosticArray, '/diagnostics',
                              lambda m: statuses.extend(m.status), 10)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    executor.add_node(probe)
    mine = f'{node.get_name()}: control'

    def spin_until(predicate, timeout=10.0):
        end = time.monotonic() + timeout
        while time.monotonic() < end and not predicate():
            executor.spin_once(timeout_sec=0.02)
        return predicate()

    def latest():
        own = [s for s in statuses if s.name == mine]
        return own[-1] if own else None

    try:
        assert spin_until(lambda: latest() is not None)
        assert latest().level == DiagnosticStatus.OK and 'not active' in latest().message
        assert node.autostart()
        assert spin_until(lambda: node.hardware_gone)  # no joint states at all
        assert spin_until(lambda: latest().level == DiagnosticStatus.WARN)
        status = latest()
        assert 'no joint states' in status.message
        values = {kv.key: kv.value for kv in status.values}
        assert values['hardware_gone'] == 'true' and float(values['joint_state_age_s']) > 0.05
        msg = JointState()
        msg.header.stamp = node.get_clock().now().to_msg()
        msg.name, msg.position, msg.velocity = list(JOINT_NAMES), list(HOME_ANGLES), [0.0, 0.0]
        msg.effort = [0.0, 0.0]
        seen = len(statuses)
        node._on_joint_state(msg)
        node._watch()  # right after a joint state: back, and published at once (a change)
        assert not node.hardware_gone
        assert spin_until(lambda: any(s.name == mine and s.message == 'controlling'
                                      for s in statuses[seen:]), 5.0)
    finally:
        executor.shutdown()
        probe.destroy_node()
        node.stop()
        node.destroy_node()


def test_control_rate_above_the_measured_rate_is_refused(context):
    node = _node(context, inprocess=True)
    try:
        assert node.autostart()
        start = node.get_clock().now().nanoseconds
        for k in range(201):  # 200 Hz stamps
            ns = start + k * 5_000_000
            stamp = SimpleNamespace(sec=ns // 10**9, nanosec=ns % 10**9)
            node._measure_rate(stamp)
        assert abs(node.measured_rate_hz - 200.0) < 1e-6
        refused = node.set_parameters([Parameter('control_rate_hz', value=1000.0)])[0]
        assert not refused.successful and 'measured joint-state rate 200.0 Hz' in refused.reason
        assert node.set_parameters([Parameter('control_rate_hz', value=210.0)])[0].successful
        refused = node.set_parameters([Parameter('control_rate_hz', value=1e308)])[0]
        assert not refused.successful
    finally:
        node.stop()
        node.destroy_node()


def test_the_output_not_applied_holds_the_integral_in_process(context):
    node = _node(context, inprocess=True)
    try:
        assert node.autostart()
        ok, why = node.core.set_target_point(THESIS_STEP_TARGET)
        assert ok, why
        torque = node.control_sample(_sample())
        assert not node.integral_held
        zero = SimpleNamespace(stamp=None, position=np.array(HOME_ANGLES),
                               velocity=np.zeros(2), effort=np.zeros(2))
        integral = None
        for _ in range(20):  # the DAQ applied nothing (e-stop): held
            node.control_sample(zero)
            assert node.integral_held
            integral = node.core.pid.integral if integral is None else integral
            np.testing.assert_array_equal(node.core.pid.integral, integral)
        applied = SimpleNamespace(stamp=None, position=np.array(HOME_ANGLES),
                                  velocity=np.zeros(2), effort=np.array(torque))
        node.control_sample(applied)
        assert not node.integral_held
        assert node.diagnostic_status().level == DiagnosticStatus.OK
    finally:
        node.stop()
        node.destroy_node()
