"""
A namespace isolates a whole session: every node's topics and services follow it.

The nodes started directly (as ``ros2 run ... --ros-args -r __ns:=/rig2``), and the same
through the real ``ros2 launch ... namespace:=rig1`` and ``ros2 service call`` where the ros2
CLI is installed. The e-stop's reply names the reset service as resolved in the namespace
(issue 11, item 5).
"""

import os
import signal

from fivebar_msgs.msg import ControllerState
from fivebar_testing import harness as testing
from geometry_msgs.msg import PointStamped
import pytest
import rclpy
from rclpy.qos import QoSDurabilityPolicy, QoSProfile, QoSReliabilityPolicy
import ros2_tools
from ros2_tools import needs_ros2
from std_srvs.srv import Trigger

NS = '/rig2'
QOS = QoSProfile(depth=10, reliability=QoSReliabilityPolicy.RELIABLE,
                 durability=QoSDurabilityPolicy.VOLATILE)


@pytest.fixture
def session():
    testing.setup_test_domain()
    rclpy.init()
    procs = [testing.NodeProcess() for _ in range(3)]
    node = None
    try:
        for proc, (package, executable) in zip(procs, (
                ('fivebar_daq', 'fake_hardware_node'),
                ('fivebar_kinematics', 'kinematics_node'),
                ('fivebar_controller', 'pid_controller_node'))):
            proc.start(package, executable, args=['--ros-args', '-r', f'__ns:={NS}'])
        node = rclpy.create_node('namespace_probe')
        yield node, procs
    finally:
        for proc in procs:
            proc.close()
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()


def test_session_in_a_namespace(session):
    node, procs = session
    inside, outside = [], []
    node.create_subscription(ControllerState, f'{NS}/fivebar/controller_state', inside.append,
                             10)
    node.create_subscription(ControllerState, '/fivebar/controller_state', outside.append, 10)
    assert testing.spin_until(node, lambda: len(inside) > 10, 30), \
        '\n'.join(p.log()[-1500:] for p in procs)
    pub = node.create_publisher(PointStamped, f'{NS}/fivebar/target', QOS)
    msg = PointStamped()
    msg.point.x, msg.point.y = 0.04, 0.0731

    def accepted():
        if abs(inside[-1].target.y - 0.0731) < 1e-12:
            return True
        pub.publish(msg)  # a late subscription may miss one: repeat until the target shows
        return False
    # A Cartesian target reaches the namespaced controller and shows in its state.
    assert testing.spin_until(node, accepted, 20), procs[2].log()[-2000:]
    assert not outside, 'the namespaced controller published in the root namespace'
    names = {name for name, _ in node.get_topic_names_and_types()}
    assert {f'{NS}/joint_states', f'{NS}/fivebar/effort_command',
            f'{NS}/fivebar/rig_parameters'} <= names
    assert '/joint_states' not in names and '/fivebar/rig_parameters' not in names

    def services():
        return {name for name, _ in node.get_service_names_and_types()}
    kinematics = {f'{NS}/fivebar/inverse_kinematics', f'{NS}/fivebar/forward_kinematics'}
    assert testing.spin_until(node, lambda: kinematics <= services(), 10), services()
    assert '/fivebar/inverse_kinematics' not in services()

    # the e-stop's reply names the namespace's reset service, and that service releases it
    estop = node.create_client(Trigger, f'{NS}/fivebar/estop')
    reply = testing.call_service(node, estop, Trigger.Request(), timeout=10)
    assert reply.success and reply.message.endswith(f'until {NS}/fivebar/reset'), reply.message
    reset = node.create_client(Trigger, f'{NS}/fivebar/reset')
    assert testing.call_service(node, reset, Trigger.Request(), timeout=10).success


@needs_ros2
def test_launched_session_in_a_namespace_through_the_cli(tmp_path):
    """``ros2 launch ... namespace:=rig1``; e-stop and reset with ``ros2 service call``."""
    domain = testing.setup_test_domain()
    with ros2_tools.start('ros2 launch fivebar_bringup sim.launch.py namespace:=rig1', domain,
                          tmp_path, name='launch') as proc:
        assert ros2_tools.wait_for_lines(
            proc, ['active: enable high', 'kinematics ready', 'controller active'], 90.0), \
            proc.log()
        rc, out = ros2_tools.run('ros2 service call /rig1/fivebar/estop std_srvs/srv/Trigger',
                                 domain, tmp_path)
        assert rc == 0 and 'success=True' in out, out
        assert "until /rig1/fivebar/reset'" in out, out
        rc, out = ros2_tools.run('ros2 service call /rig1/fivebar/reset std_srvs/srv/Trigger',
                                 domain, tmp_path)
        assert rc == 0 and 'success=True' in out and 'e-stop released' in out, out
        os.killpg(proc.pid, signal.SIGINT)
        assert ros2_tools.wait_exit(proc, 40.0) == 0, proc.log()
        assert set(ros2_tools.launch_exits(proc.log()).values()) == {0}, proc.log()
        assert 'Traceback' not in proc.log(), proc.log()
