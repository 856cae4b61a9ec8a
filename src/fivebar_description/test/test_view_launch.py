"""
Tests of view.launch.py: its helpers and actions in-process, then the real ``ros2 launch``.

robot_state_publisher and rviz2 are started only where they are installed; the in-process
tests cover both branches (the packages' presence is faked), the process test runs what this
machine has.
"""

import importlib.util
import os
import shutil
import signal

from fivebar_description.urdf import urdf_from_geometry
from fivebar_kinematics.geometry import FiveBarGeometry
from fivebar_testing import harness as testing
import pytest

HERE = os.path.dirname(os.path.abspath(__file__))
LAUNCH_FILE = os.path.join(HERE, '..', 'launch', 'view.launch.py')
RVIZ_FILE = os.path.join(HERE, '..', 'rviz', 'fivebar.rviz')
REAL_LAUNCH = shutil.which('ros2') is not None \
    and importlib.util.find_spec('launch_ros') is not None
HAS_LAUNCH = importlib.util.find_spec('launch_ros') is not None
NODE_TIMEOUT = 60.0

pytestmark = pytest.mark.skipif(not HAS_LAUNCH, reason='no launch / launch_ros here')


@pytest.fixture(scope='module')
def view():
    """Return view.launch.py loaded as a module."""
    spec = importlib.util.spec_from_file_location('view_launch', LAUNCH_FILE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_rig_urdf_is_that_of_the_rig_file(view, tmp_path):
    assert view.rig_urdf(None) == urdf_from_geometry()
    path = tmp_path / 'rig.yaml'
    path.write_text('/**:\n  ros__parameters:\n    l2: 0.13\n    l3: 0.13\n'
                    '    volts_per_nm: 91.35\n', encoding='utf-8')
    assert view.rig_urdf(str(path)) == urdf_from_geometry(FiveBarGeometry(l2=0.13, l3=0.13))
    rig = view.rig_file()
    if rig is not None:  # the shared file holds the thesis device
        assert view.rig_urdf(rig) == urdf_from_geometry()
    path.write_text('/**:\n  ros__parameters:\n    l0: 1.0\n', encoding='utf-8')
    with pytest.raises(ValueError, match='cannot be assembled'):
        view.rig_urdf(str(path))


def test_rviz_config_topics_follow_the_namespace(view, tmp_path):
    assert view.namespaced_rviz_config(RVIZ_FILE, '', str(tmp_path)) == RVIZ_FILE
    with open(RVIZ_FILE, encoding='utf-8') as stream:
        template = stream.read()
    assert 'Fixed Frame: fivebar_base' in template
    for line in ('Value: /fivebar/markers', 'Value: /robot_description',
                 'Class: rviz_default_plugins/RobotModel', 'Class: rviz_default_plugins/TF',
                 'Class: rviz_default_plugins/MarkerArray'):
        assert line in template, line
    path = view.namespaced_rviz_config(RVIZ_FILE, '/rig1/', str(tmp_path))
    with open(path, encoding='utf-8') as stream:
        text = stream.read()
    assert 'Value: /rig1/fivebar/markers\n' in text
    assert 'Value: /rig1/robot_description\n' in text
    assert text.replace('/rig1', '') == template


def _setup(view, monkeypatch, installed, **arguments):
    from launch import LaunchContext
    real_share = view.share

    def share(package):
        if package in ('robot_state_publisher', 'rviz2'):
            return '/nonexistent/share/' + package if package in installed else None
        return real_share(package)
    monkeypatch.setattr(view, 'share', share)
    context = LaunchContext()
    values = {'namespace': '', 'controller_node': 'pid_controller_node', 'rviz': 'true'}
    values.update(arguments)
    for name, value in values.items():
        context.launch_configurations[name] = value
    return view.launch_setup(context)


def _nodes(actions):
    from launch_ros.actions import Node
    return {a.node_executable: a for a in actions if isinstance(a, Node)}


def _text(substitutions):
    return ''.join(part.text for part in substitutions)


def _logs(actions):
    from launch.actions import LogInfo
    return ' '.join(_text(a.msg) for a in actions if isinstance(a, LogInfo))


def test_without_robot_state_publisher_and_rviz2_they_are_skipped(view, monkeypatch):
    actions = _setup(view, monkeypatch, installed=())
    assert set(_nodes(actions)) == {'linkage_node'}
    logs = _logs(actions)
    assert 'robot_state_publisher is not installed, skipped' in logs
    assert 'rviz2 is not installed, skipped' in logs


def test_with_robot_state_publisher_and_rviz2(view, monkeypatch):
    actions = _setup(view, monkeypatch, installed=('robot_state_publisher', 'rviz2'),
                     namespace='rig1')
    nodes = _nodes(actions)
    assert set(nodes) == {'linkage_node', 'robot_state_publisher', 'rviz2'}
    rsp = nodes['robot_state_publisher']
    assert rsp.node_package == 'robot_state_publisher'
    remappings = [tuple(_text(part) for part in r) for r in getattr(rsp, '_Node__remappings')]
    assert ('joint_states', 'fivebar/linkage_joint_states') in remappings
    # robot_description: the URDF of the shared rig file, passed as a string parameter
    from launch import LaunchContext
    from launch_ros.utilities import evaluate_parameters
    (params,) = evaluate_parameters(LaunchContext(), getattr(rsp, '_Node__parameters'))
    assert params['robot_description'] == view.rig_urdf(view.rig_file())
    assert 'not installed' not in _logs(actions)
    no_rviz = _nodes(_setup(view, monkeypatch, installed=('robot_state_publisher', 'rviz2'),
                            rviz='false'))
    assert set(no_rviz) == {'linkage_node', 'robot_state_publisher'}
    with pytest.raises(ValueError, match='rviz must be true or false'):
        _setup(view, monkeypatch, installed=(), rviz='maybe')


# ---------------------------------------------------------------------- the real ros2 launch
@pytest.mark.skipif(not REAL_LAUNCH, reason='no ros2 launch (ros2cli + launch_ros) here')
@pytest.mark.parametrize('to_group', [True, False], ids=['sigint-group', 'sigint-launch'])
def test_ros2_launch_view(to_group):
    testing.setup_test_domain()
    with testing.NodeProcess('view_launch') as proc:
        proc.start_command(['ros2', 'launch', 'fivebar_description', 'view.launch.py',
                            'namespace:=rig1', 'controller_node:=force_controller_node'])
        assert proc.wait_for_log('linkage view ready', NODE_TIMEOUT), proc.log()
        log = proc.log()
        assert 'markers on /rig1/fivebar/markers' in log, log
        assert 'haptic scene of /rig1/force_controller_node' in log, log
        for package in ('robot_state_publisher', 'rviz2'):
            try:
                from ament_index_python.packages import get_package_share_directory
                get_package_share_directory(package)
            except LookupError:
                assert f'{package} is not installed, skipped' in log, log
        if to_group:
            status = proc.stop(signal.SIGINT)
        else:  # what a terminal's Ctrl-C is not: launch alone, which forwards it
            os.kill(proc.pid, signal.SIGINT)
            assert testing.wait_for(lambda: not proc.alive(), 30.0), proc.log()
            status = proc.stop()
        assert status == 0, proc.log()
        assert 'Traceback' not in proc.log(), proc.log()
        assert 'process has finished cleanly' in proc.log(), proc.log()
