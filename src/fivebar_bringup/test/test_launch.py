"""
The launch files, checked with recording stand-ins for launch/launch_ros (and for real).

The launch and launch_ros modules are replaced by recording stand-ins, so the files are
imported and ``generate_launch_description`` runs exactly as it would under ``ros2 launch``
(the OpaqueFunction that builds the nodes is called with a launch context holding the
arguments' values); the test then checks what they describe against the real installed
workspace: every executable exists, every parameter file exists, every launch configuration is
a declared argument, and every parameter name they set is one the started node really
declares, with the values really applied. The nodes are started with their parameter files in
the launch file's order, as launch_ros passes them (``--params-file`` each), so rcl's own
precedence decides: a params_file wins over the package defaults, a launch argument wins only
when it is given (issue 9, item 5). Where the real ``ros2 launch`` is installed, the last
test checks that precedence through it as well.
"""

import glob
import importlib.util
import os
import shutil
import sys
import time
import types

from ament_index_python.packages import get_package_share_directory
from fivebar_kinematics.params import GEOMETRY_NAMES, RIG_SPEC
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


class OpaqueFunction(Recorded):
    """Stand-in for launch.actions.OpaqueFunction."""


class LaunchContext:
    """Stand-in for launch.LaunchContext: the launch configurations (argument -> text)."""

    def __init__(self, launch_configurations):
        self.launch_configurations = dict(launch_configurations)


STUBS = {
    'launch': {'LaunchDescription': LaunchDescription},
    'launch.actions': {'DeclareLaunchArgument': DeclareLaunchArgument,
                       'OpaqueFunction': OpaqueFunction},
    'launch.conditions': {'IfCondition': IfCondition},
    'launch.substitutions': {'LaunchConfiguration': LaunchConfiguration,
                             'PathJoinSubstitution': PathJoinSubstitution},
    'launch_ros': {},
    'launch_ros.actions': {'Node': Node},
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


def declared_arguments(entities):
    """Return {name: default text} of the declared launch arguments."""
    out = {}
    for e in entities:
        if isinstance(e, DeclareLaunchArgument):
            default = e.kwargs.get('default_value', '')
            out[e.args[0]] = (resolve_path(default) if isinstance(default, PathJoinSubstitution)
                              else default)
    return out


def launch(name, **given):
    """
    Return (entities, nodes, context) of launch file ``name`` run with arguments ``given``.

    The OpaqueFunctions are called with a context holding every declared argument's default,
    updated by ``given`` (as ``ros2 launch ... kp:=0.07`` would).
    """
    entities = load(name).args[0]
    configurations = declared_arguments(entities)
    unknown = set(given) - set(configurations)
    assert not unknown, f'not declared: {unknown}'
    configurations.update(given)
    context = LaunchContext(configurations)
    nodes = []
    for e in entities:
        if isinstance(e, OpaqueFunction):
            nodes += e.kwargs['function'](context, *e.kwargs.get('args', ()),
                                          **e.kwargs.get('kwargs', {}))
        elif isinstance(e, Node):
            nodes.append(e)
    return entities, nodes, context


def parameter_files(node, context):
    """Return the node's parameter files, in order, as real paths."""
    files = []
    for p in node.kwargs.get('parameters', []):
        if isinstance(p, PathJoinSubstitution):
            files.append(resolve_path(p))
        elif isinstance(p, LaunchConfiguration):
            files.append(context.launch_configurations[p.args[0]])
        elif isinstance(p, str):
            files.append(p)
        else:
            raise AssertionError(f'unexpected parameter entry {p!r} (a dict would be written '
                                 'under /** and lose to node-named sections)')
    return files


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
RIG_FILE = os.path.join(get_package_share_directory('fivebar_kinematics'), 'config',
                        'rig.yaml')
SESSION_FILE = os.path.join(get_package_share_directory('fivebar_bringup'), 'config',
                            'thesis_rig.yaml')
DEFAULTS = {'fake_hardware_node': ('fivebar_daq', 'fake_hardware.yaml'),
            'daq_node': ('fivebar_daq', 'daq.yaml'),
            'kinematics_node': ('fivebar_kinematics', 'kinematics.yaml'),
            'pid_controller_node': ('fivebar_controller', 'pid_controller.yaml')}
#: Launch arguments that override a node's parameter when given, per executable.
OVERRIDDEN = {'fake_hardware_node': {'rate_hz'}, 'daq_node': {'rate_hz'},
              'kinematics_node': set(), 'pid_controller_node': {'kp', 'ki', 'kd', 'mode'}}


def test_both_launch_files_are_installed():
    assert LAUNCH_FILES == ['rig.launch.py', 'sim.launch.py']


@pytest.mark.parametrize('name', LAUNCH_FILES)
def test_launch_file_describes_existing_nodes_and_files(stub_launch, name):
    description = load(name)
    assert isinstance(description, LaunchDescription)
    entities, nodes, context = launch(name)
    declared = set(declared_arguments(entities))
    assert {'params_file', 'namespace', 'rate_hz', 'kp', 'ki', 'kd', 'mode', 'record',
            'bag'} <= declared
    used = {c.args[0] for c in walk(list(entities) + nodes)
            if isinstance(c, LaunchConfiguration)}
    assert used <= declared, f'undeclared launch configurations: {used - declared}'
    executables = {(n.kwargs['package'], n.kwargs['executable']) for n in nodes}
    hardware = 'daq_node' if name.startswith('rig') else 'fake_hardware_node'
    assert executables == {('fivebar_daq', hardware),
                           ('fivebar_kinematics', 'kinematics_node'),
                           ('fivebar_controller', 'pid_controller_node'),
                           ('fivebar_bringup', 'record_session')}
    for package, executable in executables:
        assert os.access(testing.executable_path(package, executable), os.X_OK)
    for sub in walk(list(entities) + nodes):
        if isinstance(sub, PathJoinSubstitution):
            assert os.path.isfile(resolve_path(sub)), resolve_path(sub)
    # the order of every node's parameters: shared rig file, package defaults, params_file
    for node in nodes:
        executable = node.kwargs['executable']
        if executable == 'record_session':
            continue
        package, default = DEFAULTS[executable]
        assert parameter_files(node, context) == [
            RIG_FILE, os.path.join(get_package_share_directory(package), 'config', default),
            SESSION_FILE], executable
        assert node.kwargs['namespace'].args[0] == 'namespace'


def _override(node, context):
    """Return the launch-argument override file's content of ``node``, or None."""
    files = parameter_files(node, context)
    if len(files) == 3:
        return None
    assert len(files) == 4, files
    with open(files[3]) as f:
        return yaml.safe_load(f)


@pytest.mark.parametrize('name', LAUNCH_FILES)
def test_launch_arguments_override_only_when_given(stub_launch, name):
    _, nodes, context = launch(name)
    for node in nodes:
        if 'parameters' in node.kwargs:
            assert _override(node, context) is None, node.kwargs['executable']
    _, nodes, context = launch(name, kp='0.07', rate_hz='500', mode='force', ki='')
    hardware = 'daq_node' if name.startswith('rig') else 'fake_hardware_node'
    got = {n.kwargs['executable']: _override(n, context) for n in nodes
           if 'parameters' in n.kwargs}
    assert got == {
        hardware: {f'/**/{hardware}': {'ros__parameters': {'rate_hz': 500.0}}},
        'kinematics_node': None,
        'pid_controller_node': {'/**/pid_controller_node': {'ros__parameters': {
            'kp': 0.07, 'mode': 'force'}}},
    }
    for bad in ('abc', 'nan', 'inf'):
        with pytest.raises(ValueError, match='kp'):
            launch(name, kp=bad)


# ---------------------------------------------------------------------- started nodes
@pytest.fixture(scope='module')
def probe():
    """Return an rclpy node in this test process's own ROS domain."""
    testing.setup_test_domain()
    rclpy.init()
    node = rclpy.create_node('launch_probe')
    try:
        yield node
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


def start_as_launched(proc, node, context, extra=()):
    """Start ``node`` with its parameter files in order, as launch_ros passes them."""
    args = ['--ros-args']
    for path in parameter_files(node, context):
        args += ['--params-file', path]
    proc.start(node.kwargs['package'], node.kwargs['executable'], args=args + list(extra))


def _call(node, proc, client, request, deadline):
    """Call a service of ``proc``'s node, again after a lost request, until ``deadline``."""
    while True:
        try:
            return testing.call_service(node, client, request, timeout=5.0)
        except TimeoutError:
            # a request sent before the new server matched (the graph may still show the
            # previous process of that name) is lost: ask again while the node runs
            if not proc.alive() or time.monotonic() > deadline:
                raise


def _node_parameters(node, proc, names, timeout=30.0):
    """Return (listed names, {name: ParameterValue}) of ``proc``'s node once it lists ``names``."""
    name = proc.name
    deadline = time.monotonic() + timeout
    lister = node.create_client(ListParameters, f'/{name}/list_parameters')
    getter = node.create_client(GetParameters, f'/{name}/get_parameters')
    try:
        listed = set()

        def lists_them():
            nonlocal listed
            listed = set(_call(node, proc, lister, ListParameters.Request(),
                               deadline).result.names)
            return set(names) <= listed
        testing.wait_for(lists_them, timeout, interval=0.2)  # a lifecycle node may declare late
        request = GetParameters.Request()
        request.names = list(names)
        values = _call(node, proc, getter, request, deadline).values
    finally:
        node.destroy_client(lister)
        node.destroy_client(getter)
    return listed, dict(zip(names, values))


def _python(value):
    from rclpy.parameter import parameter_value_to_python
    return parameter_value_to_python(value)


def _assert_value(got, value, key):
    if isinstance(value, float) or isinstance(got, float):
        assert float(got) == pytest.approx(float(value)), key
    else:
        assert got == value, key


#: Launch arguments given in the applied test: values none of the files has.
GIVEN = {'rate_hz': '250.0', 'kp': '0.055', 'ki': '0.035', 'kd': '0.012', 'mode': 'idle'}


@pytest.mark.parametrize('name', LAUNCH_FILES)
def test_launched_parameters_are_declared_and_applied(stub_launch, probe, name):
    _, nodes, context = launch(name, **GIVEN)
    rig_keys = set(yaml_keys_for(RIG_FILE, '*'))
    assert rig_keys == set(RIG_SPEC.names)
    rig_declared = set()
    for launched in [n for n in nodes if 'parameters' in n.kwargs]:
        executable = launched.kwargs['executable']
        expected = {}
        for path in parameter_files(launched, context):
            expected.update(yaml_keys_for(path, executable))
        extra = []
        if executable == 'daq_node':
            extra = ['-p', 'autostart:=false']  # no driver here: stay unconfigured
            expected.pop('autostart', None)
        with testing.NodeProcess(executable) as proc:
            start_as_launched(proc, launched, context, extra)
            own = set(expected) - rig_keys
            listed, _ = _node_parameters(probe, proc, sorted(own))
            missing = own - listed
            assert not missing, f'{executable} does not declare {missing}\n{proc.log()}'
            declared = set(expected) & listed
            _, values = _node_parameters(probe, proc, sorted(declared))
        rig_declared |= rig_keys & listed
        if executable == 'kinematics_node':
            assert set(GEOMETRY_NAMES) <= listed
        for key in declared:
            _assert_value(_python(values[key]), expected[key], key)
        for key in OVERRIDDEN[executable]:
            value = GIVEN[key]
            _assert_value(_python(values[key]), value if key == 'mode' else float(value), key)
    # every value of the shared rig file is used by some node of the session
    assert rig_declared == rig_keys, rig_keys - rig_declared


def _user_file(tmp_path, section, values):
    path = tmp_path / 'session.yaml'
    path.write_text(yaml.safe_dump({section: {'ros__parameters': values}}))
    return str(path)


#: (node, parameter, value in the user's params_file, launch argument, section of the file):
#: the three ways to name a node's section; rcl orders sections by their names.
PRECEDENCE_CASES = [('pid_controller_node', 'kp', 0.05, '0.07', section)
                    for section in ('/**/{}', '{}', '/**')] + [
                   ('fake_hardware_node', 'rate_hz', 150.0, '250.0', '/**/{}')]


@pytest.mark.parametrize('executable, key, in_file, argument, section', PRECEDENCE_CASES)
@pytest.mark.parametrize('given', [False, True])
def test_params_file_wins_over_launch_defaults(stub_launch, probe, tmp_path, executable, key,
                                               in_file, argument, section, given):
    params_file = _user_file(tmp_path, section.format(executable), {key: in_file})
    arguments = {'params_file': params_file}
    if given:
        arguments[key] = argument
    _, nodes, context = launch('sim.launch.py', **arguments)
    (launched,) = [n for n in nodes if n.kwargs['executable'] == executable]
    with testing.NodeProcess(executable) as proc:
        start_as_launched(proc, launched, context)
        _, values = _node_parameters(probe, proc, [key])
        got = _python(values[key])
    # no argument: the user's file wins over every default; an argument given wins over it
    assert got == pytest.approx(float(argument) if given else in_file), proc.log()


REAL_LAUNCH = shutil.which('ros2') is not None and importlib.util.find_spec('launch_ros')


@pytest.mark.skipif(not REAL_LAUNCH, reason='no ros2 launch (ros2cli + launch_ros) here')
@pytest.mark.parametrize('given', [False, True])
def test_real_launch_params_file_wins_over_launch_defaults(probe, tmp_path, given):
    """The same through the real ``ros2 launch`` (a whole simulated session)."""
    params_file = _user_file(tmp_path, '/**/pid_controller_node', {'kp': 0.05})
    command = ['ros2', 'launch', 'fivebar_bringup', 'sim.launch.py',
               f'params_file:={params_file}'] + (['kp:=0.07'] if given else [])
    with testing.NodeProcess('pid_controller_node') as proc:
        proc.start_command(command)
        _, values = _node_parameters(probe, proc, ['kp'], timeout=60.0)
        got = _python(values['kp'])
        rc = proc.stop()
        assert rc == 0 and not proc.killed, proc.log()
    assert got == pytest.approx(0.07 if given else 0.05)
