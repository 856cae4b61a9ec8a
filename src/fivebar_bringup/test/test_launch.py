"""
The launch files, run with the real ``ros2 launch``.

Each test starts ``ros2 launch fivebar_bringup <file> ...`` in a session of its own, in this
test process's ROS domain (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``), waits for conditions
in launch's output and the graph, and always stops it. Checked:

- the declared arguments (``--show-args``); a bad argument value ends the launch with its name;
- every node's parameters as launched: the shared rig file, the package defaults,
  ``params_file``, then only the launch arguments given, every parameter set declared by the
  node that gets it and applied (rcl's own precedence);
- the params_file precedence: a params_file wins over every default, a launch argument wins
  over it only when given (issue 9, item 5), for every way of naming a node's section;
- stopping (issue 11, item 1): Ctrl+C of the whole process group (what a terminal sends),
  SIGINT to launch alone and SIGTERM to launch: every node exits 0 (launch: "process has
  finished cleanly"), no traceback anywhere, and the controller's last zero effort command
  reaches a subscriber;
- a hardware node that exits ends the session (item 3): rig.launch.py here (no NI-DAQmx
  driver) ends by itself with daq_node's error and the reason; in sim.launch.py
  fake_hardware_node stopped alone ends it too;
- ``view:=true`` includes fivebar_description's view.launch.py (and says so where it is not
  installed).

Every case here is about ``ros2 launch`` as a user runs it (its signal handling, its exit),
which an in-process LaunchService does not show; sim.launch.py under launch_testing (where
that fits: the session up, every node exits 0 when the launch ends it) is
test_launch_testing.py.
"""

import glob
import importlib.util
import math
import os
import re
import signal
import sys
import time

from ament_index_python.packages import get_package_share_directory
from fivebar_kinematics.params import GEOMETRY_NAMES, RIG_SPEC
from fivebar_msgs.msg import ControllerState
from fivebar_testing import harness as testing
from geometry_msgs.msg import PointStamped
import pytest
from rcl_interfaces.srv import GetParameters, ListParameters
from rclpy.qos import QoSDurabilityPolicy, QoSProfile, QoSReliabilityPolicy
import ros2_tools
from ros2_tools import needs_ros2
from sensor_msgs.msg import JointState
import yaml

LAUNCH_DIR = os.path.join(get_package_share_directory('fivebar_bringup'), 'launch')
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
#: What each node of a simulated session logs once it is up.
READY = ('active: enable high', 'kinematics ready', 'controller active')
ARGUMENTS = {'params_file', 'namespace', 'rate_hz', 'kp', 'ki', 'kd', 'mode', 'record', 'bag',
             'view'}
#: The rig's own: the commissioning gate of the controller (default true, #13).
RIG_ARGUMENTS = {'require_commissioning'}
COMMAND_QOS = QoSProfile(depth=10, reliability=QoSReliabilityPolicy.RELIABLE,
                         durability=QoSDurabilityPolicy.VOLATILE)
START_TIMEOUT = 90.0   # a loaded 2-core machine: four Python processes importing rclpy
STOP_TIMEOUT = 40.0    # launch escalates to SIGTERM after 5 s and to SIGKILL after 10 s


@pytest.fixture(scope='module')
def domain():
    return testing.setup_test_domain()


@pytest.fixture
def probe(domain):
    with ros2_tools.Probe(domain, 'launch_probe') as probe:
        yield probe


@pytest.fixture
def session(domain, tmp_path):
    """Start ``ros2 launch fivebar_bringup <args>`` (in ``tmp_path``); always stopped."""
    procs = []

    def launch(*args):
        line = ' '.join(['ros2', 'launch', 'fivebar_bringup'] + [str(a) for a in args])
        proc = ros2_tools.start(line, domain, tmp_path, name='launch')
        procs.append(proc)
        return proc
    try:
        yield launch
    finally:
        for proc in procs:
            proc.close()


def _started(proc, lines=READY):
    assert ros2_tools.wait_for_lines(proc, lines, START_TIMEOUT), proc.log()


def _no_traceback(proc):
    text = proc.log()
    assert 'Traceback' not in text, text
    assert 'KeyboardInterrupt' not in text, text


def test_both_launch_files_are_installed():
    assert LAUNCH_FILES == ['rig.launch.py', 'sim.launch.py']


# ------------------------------------------------------------------------------ arguments
@needs_ros2
@pytest.mark.parametrize('name', LAUNCH_FILES)
def test_launch_arguments_are_declared(domain, tmp_path, name):
    rc, out = ros2_tools.run(f'ros2 launch fivebar_bringup {name} --show-args', domain,
                             tmp_path)
    assert rc == 0, out
    declared = set(re.findall(r"^\s+'(\w+)':", out, flags=re.M))
    assert declared == ARGUMENTS | (RIG_ARGUMENTS if name == 'rig.launch.py' else set()), out
    assert "(default: 'false')" in out and "(default: '')" in out, out


@needs_ros2
@pytest.mark.parametrize('argument', ['kp:=abc', 'kp:=nan', 'rate_hz:=inf', 'view:=maybe'])
def test_a_bad_argument_ends_the_launch_naming_it(domain, tmp_path, argument):
    rc, out = ros2_tools.run(f'ros2 launch fivebar_bringup sim.launch.py {argument}', domain,
                             tmp_path, timeout=120.0)
    assert rc != 0, out
    name, value = argument.split(':=')
    assert f'launch argument {name}:={value!r}' in out, out
    assert not ros2_tools.launch_started(out), out
    assert 'Traceback' not in out, out


# ----------------------------------------------------------------------------- parameters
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


def _call(probe, proc, srv_type, name, request, timeout):
    """Call a service of a launched node, again after a lost request, while launch runs."""
    deadline = time.monotonic() + timeout
    while True:
        try:
            return probe.call(srv_type, name, request, timeout=10.0)
        except TimeoutError:
            # a request sent before the new server matched is lost: ask again
            if not proc.alive() or time.monotonic() > deadline:
                raise


def node_parameters(probe, proc, node, names, required=None, timeout=START_TIMEOUT):
    """
    Return (listed names, {name: python value}) of those of ``names`` that ``node`` lists.

    Waits until it lists ``required`` (default: all of ``names``).
    """
    from rclpy.parameter import parameter_value_to_python
    listed = set()
    required = set(names if required is None else required)

    def lists_them():
        nonlocal listed
        listed = set(_call(probe, proc, ListParameters, f'/{node}/list_parameters',
                           ListParameters.Request(), timeout).result.names)
        return required <= listed or not proc.alive()
    testing.wait_for(lists_them, timeout, interval=0.2)  # a lifecycle node may declare late
    request = GetParameters.Request(names=sorted(set(names) & listed))
    values = _call(probe, proc, GetParameters, f'/{node}/get_parameters', request,
                   timeout).values
    return listed, {n: parameter_value_to_python(v) for n, v in zip(request.names, values)}


def _assert_value(got, value, key):
    if isinstance(value, float) or isinstance(got, float):
        assert float(got) == pytest.approx(float(value)), key
    elif isinstance(value, list):
        assert list(got) == pytest.approx(value), key
    else:
        assert got == value, key


#: Launch arguments given in the applied test: values none of the files has.
GIVEN = {'rate_hz': '250.0', 'kp': '0.055', 'ki': '0.035', 'kd': '0.012', 'mode': 'idle'}


@needs_ros2
@pytest.mark.parametrize('name', LAUNCH_FILES)
def test_launched_parameters_are_declared_and_applied(session, probe, tmp_path, name):
    hardware = 'daq_node' if name.startswith('rig') else 'fake_hardware_node'
    params_file = SESSION_FILE
    if hardware == 'daq_node':
        # no NI-DAQmx driver here: the session file plus autostart false (stays unconfigured)
        with open(SESSION_FILE) as f:
            document = yaml.safe_load(f)
        document['/**/daq_node']['ros__parameters']['autostart'] = False
        params_file = tmp_path / 'session.yaml'
        params_file.write_text(yaml.safe_dump(document))
    proc = session(name, f'params_file:={params_file}',
                   *(f'{k}:={v}' for k, v in GIVEN.items()))
    rig_keys = set(yaml_keys_for(RIG_FILE, '*'))
    assert rig_keys == set(RIG_SPEC.names)
    rig_declared = set()
    for executable in (hardware, 'kinematics_node', 'pid_controller_node'):
        package, default = DEFAULTS[executable]
        expected = {}
        for path in (RIG_FILE, os.path.join(get_package_share_directory(package), 'config',
                                            default), params_file):
            expected.update(yaml_keys_for(path, executable))
        expected.update({k: (v if k == 'mode' else float(v)) for k, v in GIVEN.items()
                         if k in OVERRIDDEN[executable]})
        if hardware == 'daq_node' and executable == 'pid_controller_node':
            expected['require_commissioning'] = True  # the rig's gate (launch default)
        listed, values = node_parameters(probe, proc, executable, sorted(expected),
                                         required=set(expected) - rig_keys)
        missing = set(expected) - rig_keys - listed
        assert not missing, f'{executable} does not declare {missing}\n{proc.log()}'
        rig_declared |= rig_keys & listed
        if executable == 'kinematics_node':
            assert set(GEOMETRY_NAMES) <= listed
        for key, value in expected.items():
            if key in listed:
                _assert_value(values[key], value, f'{executable}: {key}')
    # every value of the shared rig file is used by some node of the session
    assert rig_declared == rig_keys, rig_keys - rig_declared
    assert proc.alive(), proc.log()


#: (node, parameter, value in the user's params_file, launch argument, section of the file):
#: the three ways to name a node's section; rcl orders sections by their names.
PRECEDENCE_CASES = [('pid_controller_node', 'kp', 0.05, '0.07', '/**/{}'),
                    ('pid_controller_node', 'ki', 0.03, '0.045', '{}'),
                    ('pid_controller_node', 'kd', 0.005, '0.015', '/**'),
                    ('fake_hardware_node', 'rate_hz', 150.0, '250.0', '/**/{}')]


@needs_ros2
@pytest.mark.parametrize('given', [False, True])
def test_params_file_wins_over_launch_defaults(session, probe, tmp_path, given):
    """
    Each case is one parameter of the same session (one launch per ``given``).

    A parameter is set in one section of the user's file only, so each case competes with the
    defaults exactly as if the file held only that section.
    """
    document = {}
    for executable, key, in_file, _, section in PRECEDENCE_CASES:
        body = document.setdefault(section.format(executable), {'ros__parameters': {}})
        body['ros__parameters'][key] = in_file
    params_file = tmp_path / 'session.yaml'
    params_file.write_text(yaml.safe_dump(document))
    arguments = [f'params_file:={params_file}']
    if given:
        arguments += [f'{key}:={argument}' for _, key, _, argument, _ in PRECEDENCE_CASES]
    proc = session('sim.launch.py', *arguments)
    for executable, key, in_file, argument, section in PRECEDENCE_CASES:
        _, values = node_parameters(probe, proc, executable, [key])
        # no argument: the user's file wins over every default; an argument given wins over it
        assert values.get(key) == pytest.approx(float(argument) if given else in_file), \
            (executable, key, section, proc.log())


# ------------------------------------------------------------------------------- stopping
def _drive(probe, proc):
    """Give the session a far target; return the effort commands seen (a list, growing)."""
    efforts, states = [], []
    probe.node.create_subscription(JointState, '/fivebar/effort_command', efforts.append,
                                   COMMAND_QOS)
    probe.node.create_subscription(ControllerState, '/fivebar/controller_state',
                                   states.append, 10)
    pub = probe.node.create_publisher(PointStamped, '/fivebar/target', COMMAND_QOS)
    target = PointStamped()
    target.point.x, target.point.y = 0.04, 0.0731  # the thesis step: saturates at first
    sent = [-math.inf]

    def moving():
        if states and abs(states[-1].target.y - 0.0731) < 1e-12 and efforts and any(
                abs(e) > 1e-6 for e in efforts[-1].effort):
            return True
        if time.monotonic() - sent[0] > 0.5:  # a late subscription may miss one: again
            pub.publish(target)
            sent[0] = time.monotonic()
        return False
    assert probe.spin_until(moving, START_TIMEOUT), proc.log()
    return efforts


def _assert_last_command_zero(probe, efforts, proc):
    """Check that the controller's last effort command (sent on its way out) is zero."""
    probe.spin_until(lambda: all(e == 0.0 for e in efforts[-1].effort), 5.0)
    assert list(efforts[-1].effort) == [0.0, 0.0], (efforts[-3:], proc.log())
    text = proc.log()
    assert 'could not publish the last zero command' not in text, text
    assert 'context is already shut down' not in text, text


STOPS = {
    'ctrl_c_of_the_group': lambda proc: os.killpg(proc.pid, signal.SIGINT),
    'sigint_to_launch': lambda proc: os.kill(proc.pid, signal.SIGINT),
    'sigterm_to_launch': lambda proc: os.kill(proc.pid, signal.SIGTERM),
}


@needs_ros2
@pytest.mark.parametrize('how', sorted(STOPS))
def test_every_node_exits_cleanly_when_the_session_is_stopped(session, probe, how):
    proc = session('sim.launch.py')
    _started(proc)
    efforts = _drive(probe, proc)
    STOPS[how](proc)
    rc = ros2_tools.wait_exit(proc, STOP_TIMEOUT)
    text = proc.log()
    assert rc == 0, text
    exits = ros2_tools.launch_exits(text)
    assert exits == {'fake_hardware_node': 0, 'kinematics_node': 0,
                     'pid_controller_node': 0}, text
    assert 'escalating' not in text, text
    _no_traceback(proc)
    _assert_last_command_zero(probe, efforts, proc)


@needs_ros2
def test_rig_session_ends_by_itself_without_the_ni_driver(session, tmp_path):
    proc = session('rig.launch.py')
    rc = ros2_tools.wait_exit(proc, START_TIMEOUT + STOP_TIMEOUT)
    text = proc.log()
    assert rc is not None, f'rig.launch.py still runs after daq_node exited:\n{text}'
    exits = ros2_tools.launch_exits(text)
    assert exits == {'daq_node': 1, 'kinematics_node': 0, 'pid_controller_node': 0}, text
    errors = [line for line in text.splitlines() if '[daq_node]' in line and 'ERROR' in line]
    assert len(errors) == 1 and 'fake_hardware_node' in errors[0], text
    assert 'daq_node exited (exit code 1): ending the session' in text, text
    _no_traceback(proc)


@needs_ros2
def test_sim_session_ends_when_the_hardware_node_exits(session, probe):
    proc = session('sim.launch.py')
    _started(proc)
    # find the hardware node's pid in launch's output and stop it alone
    pids = dict(re.findall(r'\[INFO\] \[(\w+)-\d+\]: process started with pid \[(\d+)\]',
                           proc.log()))
    os.kill(int(pids['fake_hardware_node']), signal.SIGTERM)
    rc = ros2_tools.wait_exit(proc, STOP_TIMEOUT)
    text = proc.log()
    assert rc == 0, text
    assert ros2_tools.launch_exits(text) == {'fake_hardware_node': 0, 'kinematics_node': 0,
                                             'pid_controller_node': 0}, text
    assert 'fake_hardware_node exited (exit code 0): ending the session' in text, text
    _no_traceback(proc)


# ----------------------------------------------------------------------------------- view
def _view_installed():
    try:
        share = get_package_share_directory('fivebar_description')
    except Exception:  # noqa: B902  (PackageNotFoundError)
        return False
    return os.path.isfile(os.path.join(share, 'launch', 'view.launch.py'))


@needs_ros2
def test_view_true_includes_the_view(session):
    proc = session('sim.launch.py', 'view:=true')
    if not _view_installed():
        assert ros2_tools.wait_for_lines(proc, ['fivebar_description (launch/view.launch.py) '
                                                'is not installed'], START_TIMEOUT), proc.log()
        return
    _started(proc, READY + ('linkage view ready',))
    os.killpg(proc.pid, signal.SIGINT)
    assert ros2_tools.wait_exit(proc, STOP_TIMEOUT) == 0, proc.log()
    assert ros2_tools.launch_exits(proc.log()).get('linkage_node') == 0, proc.log()
    _no_traceback(proc)


@needs_ros2
def test_view_is_skipped_with_a_line_where_the_description_is_missing(monkeypatch):
    """The guard, with the real launch API: no fivebar_description -> one log line."""
    from ament_index_python.packages import PackageNotFoundError
    from launch import LaunchContext
    from launch.actions import LogInfo
    sys.path.insert(0, LAUNCH_DIR)
    try:
        spec = importlib.util.spec_from_file_location('fivebar_launch_common',
                                                      os.path.join(LAUNCH_DIR, '_common.py'))
        common = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(common)
    finally:
        sys.path.remove(LAUNCH_DIR)

    def missing(package):
        raise PackageNotFoundError(package)
    monkeypatch.setattr(common, 'get_package_share_directory', missing)
    context = LaunchContext()
    context.launch_configurations['view'] = 'true'
    (action,) = common._view(context)
    assert isinstance(action, LogInfo)
    context.launch_configurations['view'] = 'false'
    assert common._view(context) is None
