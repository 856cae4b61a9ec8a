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

Item 4 is a parameter file with a section of its own (``/**/**/<node>``: it matches the node
in any namespace, as ``/**/<node>`` does) written at launch time, not a parameter dict or
``-p``: rcl applies a node's sections in the order their names first appear over all its
files, and a later file's values for an already seen name go into that name's place. A dict
(written under ``/**``, first seen in rig.yaml) would lose to any ``/**/<node>`` section of
the params_file, and a ``/**/<node>`` override to a ``<node>`` section of a params_file that
has a ``/**/<node>`` section too; a name no file uses comes last and wins.

The session ends when the hardware node exits (its error, e.g. daq_node without the NI-DAQmx
driver, or a signal sent to it alone): the other nodes do nothing useful without it, so an
OnProcessExit handler emits launch's Shutdown with the reason (also logged), and launch stops
every other node as on Ctrl+C.

SIGTERM to ``ros2 launch`` stops the session like Ctrl+C (SIGINT to every node, launch's usual
escalation to SIGTERM and SIGKILL): Jazzy's launch cancels its run on SIGTERM and leaves the
nodes running ("using SIGTERM can result in orphaned processes"), or, where nothing in the
launch process installed a Python SIGTERM handler, dies at once with the nodes orphaned.

``view:=true`` includes ``fivebar_description``'s ``launch/view.launch.py`` (the RViz view,
same namespace) where that package is installed; otherwise a log line says it is not.
"""

import atexit
import math
import os
import signal
import tempfile

from ament_index_python.packages import get_package_share_directory, PackageNotFoundError
import launch.logging
from launch.actions import (DeclareLaunchArgument, EmitEvent, IncludeLaunchDescription,
                            LogInfo, OpaqueFunction, RegisterEventHandler)
from launch.conditions import IfCondition
from launch.event_handlers import OnProcessExit
from launch.events import Shutdown
from launch.launch_description_sources import PythonLaunchDescriptionSource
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
        DeclareLaunchArgument('view', default_value='false',
                              description='also start the RViz view (fivebar_description '
                                          'view.launch.py) where it is installed'),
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
    """
    Write ``values`` as a parameter file for ``/**/**/<node_name>``; return its path.

    The file is removed when the launch process exits (the node has read it at its start).
    """
    import yaml
    fd, path = tempfile.mkstemp(prefix=f'fivebar_launch_{node_name}_', suffix='.yaml')
    with os.fdopen(fd, 'w', encoding='utf-8') as stream:
        yaml.safe_dump({f'/**/**/{node_name}': {'ros__parameters': dict(values)}}, stream,
                       default_flow_style=False)
    atexit.register(_remove, path)
    return path


def _remove(path):
    try:
        os.remove(path)
    except OSError:
        pass


def flag(name, text):
    """Return the boolean of launch argument ``name`` (true/false, 1/0, yes/no)."""
    value = str(text).strip().lower()
    if value not in ('true', 'false', '1', '0', 'yes', 'no'):
        raise ValueError(f'launch argument {name}:={text!r} must be true or false')
    return value in ('true', '1', 'yes')


def _end_session(executable):
    """Return the OnProcessExit callback that ends the session when ``executable`` exits."""
    def on_exit(event, context):
        if context.is_shutdown:
            return None  # the session is ending anyway (Ctrl+C, SIGTERM, another reason)
        reason = (f'{executable} exited (exit code {event.returncode}): ending the session '
                  '(the other nodes do nothing useful without the hardware node)')
        return [LogInfo(msg=reason), EmitEvent(event=Shutdown(reason=reason))]
    return on_exit


def _session(context, hardware_executable, hardware_config):
    """Return the hardware, kinematics and controller nodes (an OpaqueFunction's body)."""
    configurations = context.launch_configurations
    actions = []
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
        node = Node(package=package, executable=executable,
                    namespace=LaunchConfiguration('namespace'), output='screen',
                    parameters=parameters)
        if executable == hardware_executable:
            actions.append(RegisterEventHandler(OnProcessExit(
                target_action=node, on_exit=_end_session(executable))))
        actions.append(node)
    return actions


def _view(context):
    """Return the RViz view's include when ``view:=true`` (an OpaqueFunction's body)."""
    if not flag('view', context.launch_configurations.get('view', 'false')):
        return None
    try:
        path = os.path.join(get_package_share_directory('fivebar_description'), 'launch',
                            'view.launch.py')
    except PackageNotFoundError:
        path = None
    if path is None or not os.path.isfile(path):
        return [LogInfo(msg='view:=true, but fivebar_description (launch/view.launch.py) is '
                            'not installed: no view')]
    return [IncludeLaunchDescription(
        PythonLaunchDescriptionSource(path),
        launch_arguments={'namespace': LaunchConfiguration('namespace')}.items())]


def _sigterm_like_sigint(context):
    """
    Make SIGTERM to ``ros2 launch`` end the session in order (an OpaqueFunction's body).

    Replaces launch's SIGTERM callback (which cancels the run and leaves the nodes running) by
    one that emits Shutdown: every node gets SIGINT, then launch's usual escalation. Launch
    dispatches signals through its AsyncSafeSignalManager (a wakeup fd), which only sees a
    signal that has a Python handler, so one is installed where there is none. Does nothing
    (one log line) where this launch has no such manager.
    """
    logger = launch.logging.get_logger('launch')
    try:
        from launch.utilities.signal_management import AsyncSafeSignalManager
    except ImportError:
        AsyncSafeSignalManager = None
    manager = getattr(AsyncSafeSignalManager, '_AsyncSafeSignalManager__current', None)
    if manager is None:
        logger.warning('fivebar: this launch has no signal manager to hook, SIGTERM to launch '
                       'ends it as upstream launch does (Ctrl+C stops the session in order)')
        return None

    def on_sigterm(signum):
        if context.is_shutdown:
            logger.warning('SIGTERM again, ignoring (the session is already shutting down)')
            return
        logger.warning('SIGTERM received: shutting the session down as on Ctrl+C')
        context.emit_event_sync(Shutdown(reason='SIGTERM to launch', due_to_sigint=False))

    manager.handle(signal.SIGTERM, on_sigterm)
    previous = signal.getsignal(signal.SIGTERM)
    previous = getattr(previous, 'fivebar_previous', previous)  # ours, of an earlier run
    if callable(previous):
        return None  # a Python handler is there: the manager sees SIGTERM

    def python_handler(signum, frame):
        # the manager does the work while this launch runs; after it (an in-process
        # LaunchService, e.g. under launch_testing) SIGTERM is what it was before
        if getattr(AsyncSafeSignalManager, '_AsyncSafeSignalManager__current', None) is manager:
            return
        signal.signal(signal.SIGTERM, signal.SIG_DFL if previous is None else previous)
        os.kill(os.getpid(), signum)
    python_handler.fivebar_previous = previous
    signal.signal(signal.SIGTERM, python_handler)
    return None


def nodes(hardware_executable, hardware_config):
    """Return the session: hardware, kinematics, controller, the recorder and the view."""
    return [
        OpaqueFunction(function=_sigterm_like_sigint),
        OpaqueFunction(function=_view),
        OpaqueFunction(function=_session, args=[hardware_executable, hardware_config]),
        Node(package='fivebar_bringup', executable='record_session',
             namespace=LaunchConfiguration('namespace'), output='screen',
             condition=IfCondition(LaunchConfiguration('record')),
             arguments=['-o', LaunchConfiguration('bag')] + SESSION_TOPICS),
    ]
