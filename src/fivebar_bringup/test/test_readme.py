"""
Every ``ros2`` command of the README, run against the live simulated graph.

There is no ros2cli here, so each command is carried out the way the ``ros2`` verb does it:
``ros2 run`` → the installed executable exists; ``ros2 launch`` → the launch file is installed
and takes the given arguments; ``ros2 topic pub`` → the YAML is turned into the message (as
``set_message_fields`` does) and published with the verb's QoS (reliable, volatile, depth 10)
to the running graph, and its effect is checked; ``ros2 service call`` → the service is called;
``ros2 param set`` → the parameter is set on the node (the value typed as the verb types it:
YAML int, float, bool, string); ``ros2 param get``/``describe`` → the parameter is declared
(a float one with its range); ``ros2 bag record`` → the topics are the session topics that
record_session records by default; a ``--params-file`` given to ``ros2 run`` exists. A
``ros2`` verb this test cannot carry out fails the test (so no README command goes unchecked).
``make`` targets are checked against the Makefile; ``make demo``/``make test`` run in CI and
in the demo. The graph's nodes load the shared rig file, as the README's session does.
"""

import importlib
import os
import re
import shlex

from ament_index_python.packages import get_package_share_directory
from fivebar_bringup import bagio
from fivebar_testing import harness as testing
from fivebar_msgs.msg import ControllerState
import pytest
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import DescribeParameters, GetParameters, SetParameters
import rclpy
from rclpy.qos import QoSDurabilityPolicy, QoSProfile, QoSReliabilityPolicy
import yaml

HERE = os.path.dirname(os.path.abspath(__file__))


def _repo_root():
    """Find the repository root (source tree; the tests run from the package directory)."""
    path = os.path.realpath(HERE)
    while path != os.path.dirname(path):
        if os.path.isfile(os.path.join(path, 'README.md')) and os.path.isdir(
                os.path.join(path, 'src', 'fivebar_bringup')):
            return path
        path = os.path.dirname(path)
    raise RuntimeError('repository root not found')


ROOT = _repo_root()
RIG_FILE = os.path.join(get_package_share_directory('fivebar_kinematics'), 'config', 'rig.yaml')
TOPIC_PUB_QOS = QoSProfile(depth=10, reliability=QoSReliabilityPolicy.RELIABLE,
                           durability=QoSDurabilityPolicy.VOLATILE)


def readme_commands():
    """Return every ``ros2 ...`` and ``make ...`` command in the README (code blocks+spans)."""
    with open(os.path.join(ROOT, 'README.md'), encoding='utf-8') as f:
        text = f.read()
    commands = []
    for block in re.findall(r'```bash\n(.*?)```', text, flags=re.S):
        for line in block.splitlines():
            line = line.split('  #')[0].strip()
            if line.startswith(('ros2 ', 'make ')):
                commands.append(line)
    prose = re.sub(r'```.*?```', ' ', text, flags=re.S).replace('\n', ' ')
    for span in re.findall(r'`([^`]+)`', prose):
        span = span.strip()
        if span.startswith('ros2 ') and len(span.split()) > 3:
            commands.append(' '.join(span.split()))
    return list(dict.fromkeys(commands))


COMMANDS = readme_commands()


def by_verb(*verb):
    return [c for c in COMMANDS if shlex.split(c)[:len(verb)] == list(verb)]


def fill(msg, values):
    """Set message fields from a dict, recursively (what ``ros2 topic pub`` does with YAML)."""
    for key, value in values.items():
        if not hasattr(msg, key):
            raise AttributeError(f'{type(msg).__name__} has no field {key!r}')
        current = getattr(msg, key)
        if isinstance(value, dict):
            fill(current, value)
        elif isinstance(current, float):
            setattr(msg, key, float(value))
        else:
            setattr(msg, key, value)
    return msg


def message_class(type_name):
    package, kind, name = type_name.split('/')
    return getattr(importlib.import_module(f'{package}.{kind}'), name)


#: The ``ros2`` verbs this test carries out (see the module docstring).
KNOWN_VERBS = (('run',), ('launch',), ('topic', 'pub'), ('service', 'call'), ('param', 'set'),
               ('param', 'get'), ('param', 'describe'), ('bag', 'record'))


def test_every_ros2_command_is_one_this_test_checks():
    unknown = [c for c in COMMANDS if c.startswith('ros2 ')
               and not any(shlex.split(c)[1:1 + len(v)] == list(v) for v in KNOWN_VERBS)]
    assert not unknown, f'README commands test_readme.py cannot check: {unknown}'


def test_readme_has_the_commands_a_user_needs():
    assert 'make demo' in COMMANDS and 'make test' in COMMANDS
    assert by_verb('ros2', 'run') and by_verb('ros2', 'topic', 'pub')
    assert by_verb('ros2', 'bag', 'record') and by_verb('ros2', 'launch')
    assert by_verb('ros2', 'service', 'call') and by_verb('ros2', 'param', 'set')


def test_make_targets_exist():
    with open(os.path.join(ROOT, 'Makefile')) as f:
        targets = set(re.findall(r'^([a-z][a-z-]*):', f.read(), flags=re.M))
    for command in by_verb('make') + ['make build', 'make clean']:
        assert shlex.split(command)[1] in targets, command


@pytest.mark.parametrize('command', by_verb('ros2', 'run'))
def test_ros2_run_executables_are_installed(command):
    _, _, package, executable, *rest = shlex.split(command)
    assert os.access(testing.executable_path(package, executable), os.X_OK), command
    for flag, value in zip(rest, rest[1:]):
        if flag == '--params-file' and not value.startswith(('$', '<')):
            assert os.path.isfile(os.path.join(ROOT, value)), (command, value)


@pytest.mark.parametrize('command', by_verb('ros2', 'launch'))
def test_ros2_launch_files_and_arguments_exist(command):
    _, _, package, name, *args = shlex.split(command)
    launch_dir = os.path.join(get_package_share_directory(package), 'launch')
    assert os.path.isfile(os.path.join(launch_dir, name)), command
    with open(os.path.join(launch_dir, '_common.py')) as f:
        declared = set(re.findall(r"DeclareLaunchArgument\('([a-z_]+)'", f.read()))
    for arg in args:
        assert arg.split(':=')[0] in declared, (command, arg)


@pytest.mark.parametrize('command', by_verb('ros2', 'bag', 'record'))
def test_ros2_bag_record_topics_are_the_session_topics(command):
    topics = shlex.split(command)[3:]
    assert set(topics) == set(bagio.SESSION_TOPICS), command


@pytest.fixture(scope='module')
def graph():
    testing.setup_test_domain()
    rclpy.init()
    procs = [testing.NodeProcess() for _ in range(3)]
    node = None
    try:
        rig = ['--ros-args', '--params-file', RIG_FILE]  # the shared rig file, as the README
        procs[0].start('fivebar_daq', 'fake_hardware_node', args=rig)
        procs[1].start('fivebar_kinematics', 'kinematics_node', args=rig)
        procs[2].start('fivebar_controller', 'pid_controller_node', args=rig)
        node = rclpy.create_node('readme_probe')
        states = []
        node.create_subscription(ControllerState, '/fivebar/controller_state', states.append,
                                 50)
        assert testing.spin_until(node, lambda: len(states) > 5, 30), \
            '\n'.join(p.log() for p in procs)
        yield node, states, procs
    finally:
        for proc in procs:
            proc.close()
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()


def _spin(node, seconds):
    testing.spin_until(node, lambda: False, seconds)


def test_ros2_topic_pub_commands_reach_the_graph(graph):
    node, states, procs = graph
    commands = by_verb('ros2', 'topic', 'pub')
    assert commands
    for command in commands:
        words = shlex.split(command)
        rest = [w for w in words[3:] if w != '--once']
        if rest[0] == '-r':
            rest = rest[2:]
        topic, type_name, text = rest
        msg = fill(message_class(type_name)(), yaml.safe_load(text))
        pub = node.create_publisher(type(msg), topic, TOPIC_PUB_QOS)
        assert testing.spin_until(node, lambda: pub.get_subscription_count() > 0, 10), \
            f'nobody subscribes {topic} ({command})'
        pub.publish(msg)
        _spin(node, 1.0)
        if topic == '/fivebar/target':
            p = msg.point
            assert testing.spin_until(
                node, lambda: abs(states[-1].target.x - p.x) < 1e-12
                and abs(states[-1].target.y - p.y) < 1e-12, 5), procs[2].log()[-2000:]
        node.destroy_publisher(pub)


def test_ros2_service_call_commands_answer(graph):
    node, _, _ = graph
    commands = by_verb('ros2', 'service', 'call')
    assert commands
    for command in commands:
        _, _, _, name, type_name, *text = shlex.split(command)
        srv = message_class(type_name)
        client = node.create_client(srv, name)
        request = fill(srv.Request(), yaml.safe_load(text[0]) if text else {})
        response = testing.call_service(node, client, request, timeout=10)
        assert response.success, (command, response.message)
        if name == '/fivebar/estop':
            reset = node.create_client(srv, '/fivebar/reset')
            assert testing.call_service(node, reset, srv.Request(), timeout=10).success
        node.destroy_client(client)


def parameter_value(text):
    """Return the ParameterValue ``ros2 param set`` sends for ``text`` (typed as YAML)."""
    parsed = yaml.safe_load(text)
    if isinstance(parsed, bool):
        return ParameterValue(type=ParameterType.PARAMETER_BOOL, bool_value=parsed)
    if isinstance(parsed, int):
        return ParameterValue(type=ParameterType.PARAMETER_INTEGER, integer_value=parsed)
    if isinstance(parsed, float):
        return ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=parsed)
    if isinstance(parsed, list) and parsed and all(isinstance(v, float) for v in parsed):
        return ParameterValue(type=ParameterType.PARAMETER_DOUBLE_ARRAY,
                              double_array_value=parsed)
    return ParameterValue(type=ParameterType.PARAMETER_STRING, string_value=text)


def test_ros2_param_set_commands_are_accepted(graph):
    node, _, _ = graph
    commands = by_verb('ros2', 'param', 'set')
    assert commands
    for command in commands:
        _, _, _, target, name, value = shlex.split(command)
        client = node.create_client(SetParameters, f'{target}/set_parameters')
        request = SetParameters.Request(parameters=[Parameter(name=name,
                                                              value=parameter_value(value))])
        result = testing.call_service(node, client, request, timeout=10).results[0]
        assert result.successful, (command, result.reason)
        node.destroy_client(client)


def test_ros2_param_get_and_describe_commands_name_declared_parameters(graph):
    node, _, _ = graph
    for command in by_verb('ros2', 'param', 'get') + by_verb('ros2', 'param', 'describe'):
        _, _, verb, target, *names = shlex.split(command)
        client = node.create_client(DescribeParameters, f'{target}/describe_parameters')
        response = testing.call_service(node, client, DescribeParameters.Request(names=names),
                                        timeout=10)
        node.destroy_client(client)
        for name, descriptor in zip(names, response.descriptors):
            assert descriptor.type != ParameterType.PARAMETER_NOT_SET, (command, name)
            if descriptor.type == ParameterType.PARAMETER_DOUBLE:
                assert descriptor.floating_point_range, (command, name, 'no range')
        if verb == 'get':
            client = node.create_client(GetParameters, f'{target}/get_parameters')
            values = testing.call_service(node, client, GetParameters.Request(names=names),
                                          timeout=10).values
            node.destroy_client(client)
            assert all(v.type != ParameterType.PARAMETER_NOT_SET for v in values), command
