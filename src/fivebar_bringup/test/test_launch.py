"""
The launch files, checked without ros2launch (not installable here).

The launch and launch_ros modules are replaced by recording stand-ins, so the files are
imported and ``generate_launch_description`` runs exactly as it would under ``ros2 launch``;
the test then checks what they describe against the real installed workspace: every
executable exists, every parameter file exists, every launch configuration is a declared
argument, and every parameter name they set (in dicts and in the YAML files they load) is one
the started node really declares, with the YAML values really applied.
"""

import glob
import importlib.util
import os
import sys
import types

from ament_index_python.packages import get_package_share_directory
from fivebar_testing import harness as testing
import pytest
from rcl_interfaces.srv import GetParameters, ListParameters
import rclpy
import yaml

LAUNCH_DIR = os.path.join(get_package_share_directory('fivebar_bringup'), 'launch')


class Recorded:
    """A stand-in launch object: remembers its positional and keyword arguments."""

    def __init__(self, *args, **kwargs):
        self.args = args
        self.kwargs = kwargs


class LaunchConfiguration(Recorded):
    """Stand-in for launch.substitutions.LaunchConfiguration."""


class PathJoinSubstitution(Recorded):
    """Stand-in for launch.substitutions.PathJoinSubstitution."""


class FindPackageShare(Recorded):
    """Stand-in for launch_ros.substitutions.FindPackageShare."""


class Node(Recorded):
    """Stand-in for launch_ros.actions.Node."""


class DeclareLaunchArgument(Recorded):
    """Stand-in for launch.actions.DeclareLaunchArgument."""


class LaunchDescription(Recorded):
    """Stand-in for launch.LaunchDescription."""


class IfCondition(Recorded):
    """Stand-in for launch.conditions.IfCondition."""


class ParameterValue(Recorded):
    """Stand-in for launch_ros.parameter_descriptions.ParameterValue."""


STUBS = {
    'launch': {'LaunchDescription': LaunchDescription},
    'launch.actions': {'DeclareLaunchArgument': DeclareLaunchArgument},
    'launch.conditions': {'IfCondition': IfCondition},
    'launch.substitutions': {'LaunchConfiguration': LaunchConfiguration,
                             'PathJoinSubstitution': PathJoinSubstitution},
    'launch_ros': {},
    'launch_ros.actions': {'Node': Node},
    'launch_ros.parameter_descriptions': {'ParameterValue': ParameterValue},
    'launch_ros.substitutions': {'FindPackageShare': FindPackageShare},
}


@pytest.fixture
def stub_launch(monkeypatch):
    for name, attrs in STUBS.items():
        module = types.ModuleType(name)
        module.__dict__.update(attrs)
        monkeypatch.setitem(sys.modules, name, module)
    monkeypatch.delitem(sys.modules, '_common', raising=False)
    yield
    sys.modules.pop('_common', None)


def load(name):
    spec = importlib.util.spec_from_file_location(name.replace('.', '_'),
                                                  os.path.join(LAUNCH_DIR, name))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.generate_launch_description()


def walk(obj):
    """Yield every recorded object reachable from ``obj``."""
    if isinstance(obj, Recorded):
        yield obj
        for value in list(obj.args) + list(obj.kwargs.values()):
            yield from walk(value)
    elif isinstance(obj, (list, tuple)):
        for value in obj:
            yield from walk(value)
    elif isinstance(obj, dict):
        for value in obj.values():
            yield from walk(value)


def resolve_path(sub):
    """Turn a recorded PathJoinSubstitution of FindPackageShare + names into a real path."""
    parts = sub.args[0]
    package = parts[0].args[0]
    return os.path.join(get_package_share_directory(package), *parts[1:])


def parameter_files(node):
    return [resolve_path(p) for p in node.kwargs['parameters']
            if isinstance(p, PathJoinSubstitution)]


def parameter_dicts(node):
    return [p for p in node.kwargs['parameters'] if isinstance(p, dict)]


def yaml_keys_for(path, node_name):
    """Return the parameters a YAML file sets for ``node_name`` (wildcards honoured)."""
    with open(path) as f:
        data = yaml.safe_load(f)
    keys = {}
    for section, body in data.items():
        name = section.split('/')[-1]
        if section in ('/**', '**') or name == node_name:
            keys.update(body['ros__parameters'])
    return keys


LAUNCH_FILES = sorted(os.path.basename(p) for p in glob.glob(os.path.join(LAUNCH_DIR,
                                                                          '*.launch.py')))


def test_both_launch_files_are_installed():
    assert LAUNCH_FILES == ['rig.launch.py', 'sim.launch.py']


@pytest.mark.parametrize('name', LAUNCH_FILES)
def test_launch_file_describes_existing_nodes_and_files(stub_launch, name):
    description = load(name)
    assert isinstance(description, LaunchDescription)
    entities = description.args[0]
    declared = {e.args[0] for e in entities if isinstance(e, DeclareLaunchArgument)}
    assert {'params_file', 'namespace', 'rate_hz', 'kp', 'ki', 'kd', 'record'} <= declared
    used = {c.args[0] for c in walk(entities) if isinstance(c, LaunchConfiguration)}
    assert used <= declared, f'undeclared launch configurations: {used - declared}'
    nodes = [e for e in entities if isinstance(e, Node)]
    executables = {(n.kwargs['package'], n.kwargs['executable']) for n in nodes}
    hardware = 'daq_node' if name.startswith('rig') else 'fake_hardware_node'
    assert executables == {('fivebar_daq', hardware),
                           ('fivebar_kinematics', 'kinematics_node'),
                           ('fivebar_controller', 'pid_controller_node'),
                           ('fivebar_bringup', 'record_session')}
    for package, executable in executables:
        assert os.access(testing.executable_path(package, executable), os.X_OK)
    for sub in walk(entities):
        if isinstance(sub, PathJoinSubstitution):
            assert os.path.isfile(resolve_path(sub)), resolve_path(sub)


def _node_parameters(node, name, names):
    lister = node.create_client(ListParameters, f'/{name}/list_parameters')
    listed = set(testing.call_service(node, lister, ListParameters.Request(),
                                      timeout=30).result.names)
    getter = node.create_client(GetParameters, f'/{name}/get_parameters')
    request = GetParameters.Request()
    request.names = list(names)
    values = testing.call_service(node, getter, request, timeout=30).values
    return listed, dict(zip(names, values))


def _plain(value):
    from rclpy.parameter import parameter_value_to_python
    return parameter_value_to_python(value)


@pytest.mark.parametrize('name', LAUNCH_FILES)
def test_launched_parameters_are_declared_and_applied(stub_launch, name):
    description = load(name)
    nodes = [e for e in description.args[0]
             if isinstance(e, Node) and 'parameters' in e.kwargs]
    testing.setup_test_domain()
    rclpy.init()
    probe = rclpy.create_node('launch_probe')
    try:
        for launched in nodes:
            executable = launched.kwargs['executable']
            files = parameter_files(launched)
            session_file = os.path.join(get_package_share_directory('fivebar_bringup'),
                                        'config', 'thesis_rig.yaml')
            files.append(session_file)  # what params_file defaults to
            expected = {}
            for path in files:
                expected.update(yaml_keys_for(path, executable))
            dict_keys = set().union(*(d.keys() for d in parameter_dicts(launched)))
            args = []
            for path in files:
                args += ['--params-file', path]
            if executable == 'daq_node':
                args += ['-p', 'autostart:=false']  # no driver here: stay unconfigured
                expected.pop('autostart', None)
            with testing.NodeProcess() as proc:
                proc.start(launched.kwargs['package'], executable, args=['--ros-args'] + args)
                listed, values = _node_parameters(probe, executable, list(expected))
            missing = (set(expected) | dict_keys) - listed
            assert not missing, f'{executable} does not declare {missing}'
            for key, value in expected.items():
                got = _plain(values[key])
                if isinstance(value, float) or isinstance(got, float):
                    assert float(got) == pytest.approx(float(value)), key
                else:
                    assert got == value, key
    finally:
        probe.destroy_node()
        rclpy.try_shutdown()
