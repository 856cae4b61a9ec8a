"""
RViz view of the five-bar: linkage_node, robot_state_publisher and rviz2.

    ros2 launch fivebar_description view.launch.py [namespace:=rig1]
        [controller_node:=force_controller_node] [rviz:=false]

* ``linkage_node`` (this package): the four joint angles on ``fivebar/linkage_joint_states``,
  the URDF on ``robot_description`` and the markers on ``fivebar/markers``; its parameters
  are the shared rig file (``fivebar_kinematics/config/rig.yaml``), this package's
  ``config/linkage_node.yaml``, then ``controller_node`` (whose haptic scene is drawn);
* ``robot_state_publisher`` with the URDF generated from the same rig file's geometry, its
  ``joint_states`` remapped to ``fivebar/linkage_joint_states`` (so ``/joint_states`` stays the
  DAQ's): TF of every link;
* ``rviz2`` with ``rviz/fivebar.rviz`` (fixed frame ``fivebar_base``) when ``rviz:=true``.

robot_state_publisher and rviz2 are started only where their packages are installed (a ROS 2
Jazzy desktop install has both: ``apt install ros-jazzy-robot-state-publisher ros-jazzy-rviz2``);
otherwise a log line says that they were skipped and linkage_node runs alone (its topics can
be viewed from another machine). Under a namespace every node runs in it and the RViz config's
topics are rewritten to match; TF frames are not prefixed, so one view per TF tree.
"""

import os
import tempfile

from ament_index_python.packages import get_package_share_directory, PackageNotFoundError
from fivebar_description.urdf import urdf_from_geometry
from fivebar_kinematics.params import GEOMETRY_SPEC, geometry_from
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, LogInfo, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue
import yaml

PACKAGE = 'fivebar_description'
RVIZ_TOPICS = ('/fivebar/markers', '/robot_description')


def share(package):
    """Return the share directory of ``package``, or None if it is not installed."""
    try:
        return get_package_share_directory(package)
    except PackageNotFoundError:
        return None


def rig_file():
    """Return the shared rig parameter file, or None if fivebar_kinematics has none."""
    root = share('fivebar_kinematics')
    path = None if root is None else os.path.join(root, 'config', 'rig.yaml')
    return path if path is not None and os.path.isfile(path) else None


def rig_urdf(path):
    """Return the URDF of the geometry in parameter file ``path`` (its ``/**`` section)."""
    values = {}
    if path is not None:
        with open(path, encoding='utf-8') as stream:
            document = yaml.safe_load(stream) or {}
        values = (document.get('/**') or {}).get('ros__parameters') or {}
    return urdf_from_geometry(geometry_from(GEOMETRY_SPEC.validate(values, partial=True)))


def namespaced_rviz_config(template, namespace, directory):
    """Return the RViz config for ``namespace``: ``template`` or a rewritten copy."""
    ns = '/' + namespace.strip('/') if namespace.strip('/') else ''
    if not ns:
        return template
    with open(template, encoding='utf-8') as stream:
        text = stream.read()
    for topic in RVIZ_TOPICS:
        text = text.replace(f'Value: {topic}\n', f'Value: {ns}{topic}\n')
    path = os.path.join(directory, 'fivebar.rviz')
    with open(path, 'w', encoding='utf-8') as stream:
        stream.write(text)
    return path


def _truthy(text):
    value = text.strip().lower()
    if value not in ('true', 'false', '1', '0', 'yes', 'no'):
        raise ValueError(f'rviz must be true or false, got {text!r}')
    return value in ('true', '1', 'yes')


def launch_setup(context):
    """Return the actions of the view for the given launch arguments."""
    namespace = LaunchConfiguration('namespace').perform(context)
    controller_node = LaunchConfiguration('controller_node').perform(context)
    rviz = _truthy(LaunchConfiguration('rviz').perform(context))
    own = share(PACKAGE)
    rig = rig_file()
    params = ([rig] if rig else []) + [os.path.join(own, 'config', 'linkage_node.yaml'),
                                       {'controller_node': controller_node}]
    actions = []
    if rig is None:
        actions.append(LogInfo(msg='fivebar view: no fivebar_kinematics/config/rig.yaml, '
                                   'the default geometry is used'))
    actions.append(Node(package=PACKAGE, executable='linkage_node', name='linkage_node',
                        namespace=namespace, parameters=params, output='screen'))
    if share('robot_state_publisher') is not None:
        actions.append(Node(
            package='robot_state_publisher', executable='robot_state_publisher',
            name='robot_state_publisher', namespace=namespace, output='screen',
            parameters=[{'robot_description': ParameterValue(rig_urdf(rig), value_type=str)}],
            remappings=[('joint_states', 'fivebar/linkage_joint_states')]))
    else:
        actions.append(LogInfo(msg='fivebar view: robot_state_publisher is not installed, '
                                   'skipped (no TF, so RViz shows no linkage; apt install '
                                   'ros-jazzy-robot-state-publisher)'))
    if not rviz:
        actions.append(LogInfo(msg='fivebar view: rviz:=false, rviz2 not started'))
    elif share('rviz2') is not None:
        directory = tempfile.mkdtemp(prefix='fivebar-view-')
        config = namespaced_rviz_config(os.path.join(own, 'rviz', 'fivebar.rviz'), namespace,
                                        directory)
        actions.append(Node(package='rviz2', executable='rviz2', name='rviz2',
                            namespace=namespace, arguments=['-d', config], output='screen'))
    else:
        actions.append(LogInfo(msg='fivebar view: rviz2 is not installed, skipped (apt '
                                   'install ros-jazzy-rviz2, or run rviz2 -d '
                                   '<share>/fivebar_description/rviz/fivebar.rviz on another '
                                   'machine)'))
    return actions


def generate_launch_description():
    """Return the view: linkage_node, and robot_state_publisher and rviz2 where installed."""
    return LaunchDescription([
        DeclareLaunchArgument('namespace', default_value='',
                              description='namespace of the view nodes (that of the session)'),
        DeclareLaunchArgument('controller_node', default_value='pid_controller_node',
                              description='controller whose haptic scene (wall.*, spring.*) '
                                          'is drawn; relative to the namespace'),
        DeclareLaunchArgument('rviz', default_value='true',
                              description='start rviz2 (true/false), where it is installed'),
        OpaqueFunction(function=launch_setup),
    ])
