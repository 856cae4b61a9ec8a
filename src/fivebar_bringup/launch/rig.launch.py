"""
The session on the real rig: daq_node (NI-DAQmx) + kinematics_node + pid_controller_node.

Place the mechanism by hand at 90°/90° before launching: the encoders count from there.

    ros2 launch fivebar_bringup rig.launch.py [record:=true] [bag:=run1] [params_file:=my.yaml]
        [view:=true] [require_commissioning:=false]

Parameters of every node: the shared rig file, the package defaults, params_file, then the
launch arguments given (see _common.py). The session ends when daq_node exits (e.g. with
its one-line error where the NI-DAQmx driver is missing); Ctrl+C and SIGTERM stop every node
in order.

The commissioning gate: the controller gets ``require_commissioning: true`` (launch argument
``require_commissioning``, default true; false waives it), so it stays inactive, saying why,
until ``ros2 run fivebar_bringup commission`` has written a passing result
(``commissioning_file``, default ``~/.ros/fivebar/commissioning.yaml``); then activate it with
``ros2 lifecycle set /pid_controller_node activate`` (or relaunch). The simulated sessions
(sim.launch.py) keep the spec's default, false. docs/commissioning.md has the procedure.
"""

import os
import sys

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction, RegisterEventHandler
from launch.event_handlers import OnProcessExit
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import _common  # noqa: E402,I100  (shared by sim and rig, installed beside them)

HARDWARE = 'daq_node'


def _session(context):
    """Return the rig's nodes as _common's session, the controller with the commissioning gate."""
    configurations = context.launch_configurations
    gate = _common.flag('require_commissioning',
                        configurations.get('require_commissioning', 'true'))
    actions = []
    for package, executable, config, names in (
            ('fivebar_daq', HARDWARE, 'daq.yaml', ('rate_hz',)),
            ('fivebar_kinematics', 'kinematics_node', 'kinematics.yaml', ()),
            ('fivebar_controller', 'pid_controller_node', 'pid_controller.yaml',
             ('kp', 'ki', 'kd', 'mode'))):
        parameters = [_common.rig_file(), _common.package_file(package, 'config', config),
                      LaunchConfiguration('params_file')]
        given = _common.given_overrides(configurations, names)
        if executable == 'pid_controller_node':
            given['require_commissioning'] = gate
        if given:
            parameters.append(_common.override_file(executable, given))
        node = Node(package=package, executable=executable,
                    namespace=LaunchConfiguration('namespace'), output='screen',
                    parameters=parameters)
        if executable == HARDWARE:
            actions.append(RegisterEventHandler(OnProcessExit(
                target_action=node, on_exit=_common._end_session(executable))))
        actions.append(node)
    return actions


def generate_launch_description():
    """Return the rig session (the commissioning gate on)."""
    # _common.nodes' pieces (SIGTERM hook, view, session, recorder), its session replaced by
    # the one above (the controller with the commissioning gate)
    recorder = [a for a in _common.nodes(HARDWARE, 'daq.yaml') if isinstance(a, Node)]
    nodes = [OpaqueFunction(function=_common._sigterm_like_sigint),
             OpaqueFunction(function=_common._view),
             OpaqueFunction(function=_session)] + recorder
    return LaunchDescription(_common.arguments() + [
        DeclareLaunchArgument('require_commissioning', default_value='true',
                              description='the controller refuses to activate until '
                                          '`ros2 run fivebar_bringup commission` passed '
                                          '(false: waived)')] + nodes)
