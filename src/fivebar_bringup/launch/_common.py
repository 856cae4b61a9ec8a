"""
Shared pieces of the fivebar launch files: the arguments, and the nodes built at launch time.

Every node gets its parameters in this order, a later source winning over an earlier one:

1. ``fivebar_kinematics/config/rig.yaml``: the shared rig values (geometry, amplifier gain,
   limits; ``/**``), the same file for every node;
2. the node's package defaults (``config/<node>.yaml``, ``/**``);
3. ``params_file``: the user's session file (default ``fivebar_bringup/config/thesis_rig.yaml``);
4. the launch arguments ``rate_hz`` (hardware node), ``kp``, ``ki``, ``kd``, ``mode``
   (controller), only those the user gave: their default '' means "not given, the parameter
   files decide", so a params_file is never overridden by a launch default.

Item 4 is a parameter file with a node-named section (``/**/<node>``) written at launch time,
not a parameter dict: launch_ros writes a dict under ``/**``, and rcl applies a node's
sections in the order their names first appear over all its files. ``/**`` first appears in
rig.yaml, so a dict would lose to any ``/**/<node>`` section of the params_file.
"""

import math
import os
import tempfile

from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.substitutions import FindPackageShare

SESSION_TOPICS = ['/joint_states', '/fivebar/controller_state', '/fivebar/target',
                  '/fivebar/effort_command']

#: Launch arguments that set a node parameter when given: name -> type.
OVERRIDES = {'rate_hz': float, 'kp': float, 'ki': float, 'kd': float, 'mode': str}
NOT_GIVEN = ''
_GIVEN_ONLY = '; overrides the parameter files only when given'


def package_file(package, *path):
    """Return the path of an installed share file of ``package``."""
    return PathJoinSubstitution([FindPackageShare(package)] + list(path))


def rig_file():
    """Return the shared rig parameter file every node loads first."""
    return package_file('fivebar_kinematics', 'config', 'rig.yaml')


def arguments():
    """Return the launch arguments every fivebar session takes."""
    return [
        DeclareLaunchArgument('params_file',
                              default_value=package_file('fivebar_bringup', 'config',
                                                         'thesis_rig.yaml'),
                              description='session parameter file, applied after the shared '
                                          'rig file and the package defaults'),
        DeclareLaunchArgument('namespace', default_value='',
                              description='namespace of every node of the session'),
        DeclareLaunchArgument('rate_hz', default_value=NOT_GIVEN,
                              description='I/O loop and joint-state rate of the hardware node '
                                          '(Hz)' + _GIVEN_ONLY),
        DeclareLaunchArgument('kp', default_value=NOT_GIVEN,
                              description='Kp (N·m/rad)' + _GIVEN_ONLY),
        DeclareLaunchArgument('ki', default_value=NOT_GIVEN,
                              description='Ki (N·m/(rad·s))' + _GIVEN_ONLY),
        DeclareLaunchArgument('kd', default_value=NOT_GIVEN,
                              description='Kd (N·m·s/rad)' + _GIVEN_ONLY),
        DeclareLaunchArgument('mode', default_value=NOT_GIVEN,
                              description='controller mode: idle | position | force'
                                          + _GIVEN_ONLY),
        DeclareLaunchArgument('record', default_value='false',
                              description='record the session topics to a bag'),
        DeclareLaunchArgument('bag', default_value='fivebar_session',
                              description='output path of the recorded bag'),
    ]


def given_overrides(configurations, names):
    """
    Return {name: value} of the override arguments among ``names`` that the user gave.

    ``configurations``: the launch configurations (argument name -> text). A number that does
    not parse raises ValueError naming the argument.
    """
    out = {}
    for name in names:
        text = str(configurations.get(name, NOT_GIVEN)).strip()
        if text == NOT_GIVEN:
            continue
        if OVERRIDES[name] is float:
            try:
                value = float(text)
            except ValueError:
                value = math.nan
            if not math.isfinite(value):
                raise ValueError(f'launch argument {name}:={text!r} is not a finite number')
            out[name] = value
        else:
            out[name] = text
    return out


def override_file(node_name, values):
    """Write ``values`` as a parameter file for ``/**/<node_name>``; return its path."""
    import yaml
    fd, path = tempfile.mkstemp(prefix=f'fivebar_launch_{node_name}_', suffix='.yaml')
    with os.fdopen(fd, 'w', encoding='utf-8') as stream:
        yaml.safe_dump({f'/**/{node_name}': {'ros__parameters': dict(values)}}, stream,
                       default_flow_style=False)
    return path


def _session(context, hardware_executable, hardware_config):
    """Return the hardware, kinematics and controller nodes (an OpaqueFunction's body)."""
    configurations = context.launch_configurations
    nodes = []
    for package, executable, config, names in (
            ('fivebar_daq', hardware_executable, hardware_config, ('rate_hz',)),
            ('fivebar_kinematics', 'kinematics_node', 'kinematics.yaml', ()),
            ('fivebar_controller', 'pid_controller_node', 'pid_controller.yaml',
             ('kp', 'ki', 'kd', 'mode'))):
        parameters = [rig_file(), package_file(package, 'config', config),
                      LaunchConfiguration('params_file')]
        given = given_overrides(configurations, names)
        if given:
            parameters.append(override_file(executable, given))
        nodes.append(Node(package=package, executable=executable,
                          namespace=LaunchConfiguration('namespace'), output='screen',
                          parameters=parameters))
    return nodes


def nodes(hardware_executable, hardware_config):
    """Return the session's nodes: hardware, kinematics, controller and the recorder."""
    return [
        OpaqueFunction(function=_session, args=[hardware_executable, hardware_config]),
        Node(package='fivebar_bringup', executable='record_session',
             namespace=LaunchConfiguration('namespace'), output='screen',
             condition=IfCondition(LaunchConfiguration('record')),
             arguments=['-o', LaunchConfiguration('bag')] + SESSION_TOPICS),
    ]
