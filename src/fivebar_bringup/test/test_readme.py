"""
Every ``ros2`` command of the README, run with the real ``ros2`` against live graphs.

The commands are taken from the README's ``bash`` blocks and its inline code, and run exactly
as written, through bash (so ``$(...)`` and quoting work as in a user's shell), in a scratch
folder that links the repository's ``src`` (so relative paths such as
``src/fivebar_controller/config/haptic_loop.yaml`` resolve and outputs stay out of the
repository). Nothing is re-implemented: ``ros2 topic pub``, ``ros2 param set``,
``ros2 service call`` etc. are the real verbs; the test only checks their output and their
effect on the graph.

- The graph: the README's ``ros2 run`` lines of ``fake_hardware_node``,
  ``pid_controller_node`` and ``kinematics_node`` start it (their README order), and a probe
  node watches it. The other commands that talk to a graph run against it in README order (a
  user's order: ``param set ... mode force`` before the force command):
  ``ros2 topic pub`` (the message reaches the controller: target, joint target, force command
  show in ``/fivebar/controller_state``; a repeating one runs until that shows, then Ctrl+C;
  a ``--once`` one is run again, at most three times with a warning, if its one message went
  only to the recorder: it publishes once one subscription matched),
  ``ros2 service call`` (success; the e-stop's reply names the reset service),
  ``ros2 param set`` (the value is then the node's, typed as the verb types it),
  ``param get/describe/list/dump``, ``topic echo/hz/list/info``, ``node``, ``lifecycle``,
  ``interface``, ``doctor``. Finally every graph node stops with exit 0 on Ctrl+C.
- ``ros2 bag record TOPICS``: rosbag2 is not installed here, so these lines are carried out
  with the project's recorder, ``ros2 run fivebar_bringup record_session -o <bag> TOPICS``
  (the same topics; it writes the same rosbag2 format). It records while the later commands
  run and is stopped (Ctrl+C) before ``analyze_session <bag directory>``, which then runs on
  that bag.
- Each ``ros2 launch`` line and each ``ros2 run`` of a program that is a session of its own
  (``daq_node``, ``haptic_loop_node``, ``gain_study``, ...) runs in a ROS domain of its own:
  a session runs until its nodes are up and is then stopped with Ctrl+C of its process group
  (every node exits 0; with ``record:=true`` the bag is written); ``daq_node`` (no NI-DAQmx
  driver here) must stop by itself with one error line naming ``fake_hardware_node``, and
  ``rig.launch.py`` must then end the session by itself.

A ``ros2`` verb, a ``ros2 run`` program or a placeholder this test does not know fails the
test (so no README command goes unchecked). ``make`` targets are checked against the Makefile.
Without the ros2 CLI the tests that need it skip with one reason. The network rule holds
throughout: every command gets its domain's ``harness.ros_env`` (LOCALHOST discovery); the
ros2 daemon the commands use is stopped at the end.
"""

import os
import re
import shlex
import signal
import warnings

from ament_index_python.packages import get_package_share_directory
from fivebar_bringup import bagio
from fivebar_msgs.msg import ControllerState
from fivebar_testing import harness as testing
import pytest
from rcl_interfaces.srv import GetParameters
import ros2_tools
from ros2_tools import needs_ros2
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


def words(command):
    return shlex.split(command)


def by_verb(*verb):
    return [c for c in COMMANDS if words(c)[:len(verb)] == list(verb)]


#: The graph's nodes, started by the README's ``ros2 run`` lines: executable -> package.
GRAPH = {'fake_hardware_node': 'fivebar_daq', 'pid_controller_node': 'fivebar_controller',
         'kinematics_node': 'fivebar_kinematics'}
#: ``ros2 run`` programs that are a session of their own: what they log once up (None: they
#: end by themselves).
STANDALONE_RUNS = {'daq_node': None, 'haptic_loop_node': 'haptic loop:',
                   'force_controller_node': 'controller active',
                   'linkage_node': 'linkage view ready', 'gain_study': None}
#: ``ros2 run`` programs that work on the graph's session (the recorder, the analysis).
GRAPH_RUNS = {'record_session', 'analyze_session'}
#: What each node of a launched session logs once it is up (others: any line of their own).
READY = {'fake_hardware_node': 'active: enable high', 'kinematics_node': 'kinematics ready',
         'pid_controller_node': 'controller active', 'record_session': 'recording to',
         'linkage_node': 'linkage view ready', 'haptic_loop_node': 'haptic loop:'}
#: The ``ros2`` verbs this test carries out against the graph (besides run, launch).
GRAPH_VERBS = (('topic', 'pub'), ('topic', 'echo'), ('topic', 'hz'), ('topic', 'list'),
               ('topic', 'info'), ('topic', 'type'), ('service', 'call'), ('service', 'list'),
               ('service', 'type'), ('param', 'set'), ('param', 'get'), ('param', 'describe'),
               ('param', 'list'), ('param', 'dump'), ('node', 'list'), ('node', 'info'),
               ('lifecycle', 'get'), ('lifecycle', 'set'), ('lifecycle', 'nodes'),
               ('lifecycle', 'list'), ('interface', 'show'), ('interface', 'list'),
               ('pkg', 'prefix'), ('pkg', 'executables'), ('doctor',), ('wtf',),
               ('daemon', 'stop'), ('daemon', 'start'), ('daemon', 'status'),
               ('bag', 'record'))
KNOWN_VERBS = (('run',), ('launch',)) + GRAPH_VERBS
#: Placeholders the README may use, and what they stand for here.
PLACEHOLDERS = {'<bag directory>'}
START_TIMEOUT = 90.0
STOP_TIMEOUT = 40.0
#: Exit statuses of a CLI tool (not one of our nodes) stopped with Ctrl+C.
CTRL_C_STATUSES = (0, 2, 130, -signal.SIGINT)


def ids(commands):
    """Return short test ids for ``commands`` (the command's words up to 70 characters)."""
    return [re.sub(r'[^\w/.:=-]+', '_', c)[:70] for c in commands]


def _verb(command):
    """Return the known verb tuple of ``command`` (None if unknown)."""
    rest = words(command)[1:]
    for verb in sorted(KNOWN_VERBS, key=len, reverse=True):
        if tuple(rest[:len(verb)]) == verb:
            return verb
    return None


def _run_target(command):
    """Return the executable of a ``ros2 run`` command."""
    return words(command)[3]


def _placeholders(command):
    return set(re.findall(r'<[^<>]+>', command))


def graph_commands():
    """Return the commands run against the graph, in README order."""
    out = []
    for command in COMMANDS:
        verb = _verb(command)
        if verb is None or not command.startswith('ros2 '):
            continue
        if verb == ('launch',):
            continue
        if verb == ('run',) and _run_target(command) not in GRAPH_RUNS:
            continue
        out.append(command)
    return out


def standalone_commands():
    """Return the ``ros2 launch`` lines and the ``ros2 run`` lines of standalone programs."""
    return [c for c in COMMANDS if _verb(c) == ('launch',) or (
        _verb(c) == ('run',) and _run_target(c) in STANDALONE_RUNS)]


def graph_start_commands():
    """Return the README's ``ros2 run`` line of each graph node (its first)."""
    found = {}
    for command in by_verb('ros2', 'run'):
        executable = _run_target(command)
        if executable in GRAPH and executable not in found:
            found[executable] = command
    return found


# ------------------------------------------------------------------- no tools needed
def test_every_ros2_command_is_one_this_test_checks():
    unknown = [c for c in COMMANDS if c.startswith('ros2 ') and _verb(c) is None]
    assert not unknown, f'README commands test_readme.py cannot check: {unknown}'
    programs = {_run_target(c) for c in by_verb('ros2', 'run')}
    unknown = programs - set(GRAPH) - set(STANDALONE_RUNS) - GRAPH_RUNS
    assert not unknown, f'README ros2 run programs test_readme.py cannot check: {unknown}'
    for command in COMMANDS:
        assert _placeholders(command) <= PLACEHOLDERS, (command, 'unknown placeholder')
    for command in by_verb('ros2', 'bag', 'record'):
        options = [w for w in words(command)[3:] if w.startswith('-')]
        assert set(options) <= {'-o', '--output'}, (command, 'record_session has no such '
                                                    'option')


def test_readme_has_the_commands_a_user_needs():
    assert 'make demo' in COMMANDS and 'make test' in COMMANDS
    assert by_verb('ros2', 'run') and by_verb('ros2', 'topic', 'pub')
    assert by_verb('ros2', 'bag', 'record') and by_verb('ros2', 'launch')
    assert by_verb('ros2', 'service', 'call') and by_verb('ros2', 'param', 'set')
    assert set(graph_start_commands()) == set(GRAPH), graph_start_commands()


def test_make_targets_exist():
    with open(os.path.join(ROOT, 'Makefile')) as f:
        targets = set(re.findall(r'^([a-z][a-z-]*):', f.read(), flags=re.M))
    for command in by_verb('make') + ['make build', 'make clean']:
        assert words(command)[1] in targets, command


@pytest.mark.parametrize('command', by_verb('ros2', 'run'), ids=ids(by_verb('ros2', 'run')))
def test_ros2_run_params_files_exist(command):
    _, _, package, executable, *rest = words(command)
    assert os.access(testing.executable_path(package, executable), os.X_OK), command
    for flag, value in zip(rest, rest[1:]):
        if flag == '--params-file' and not value.startswith(('$', '<')):
            assert os.path.isfile(os.path.join(ROOT, value)), (command, value)


# ----------------------------------------------------------------------------- the graph
def _workdir(tmp_path_factory, name):
    """Return a scratch folder that links the repository's src (relative paths resolve)."""
    path = tmp_path_factory.mktemp(name)
    os.symlink(os.path.join(ROOT, 'src'), path / 'src')
    return path


class Graph:
    """The live graph of the README's commands and what the commands left running."""

    def __init__(self, domain, workdir, probe):
        self.domain = domain
        self.workdir = workdir
        self.probe = probe
        self.procs = {}
        self.states = []
        self.recorder = None
        self.bag = None
        probe.node.create_subscription(ControllerState, '/fivebar/controller_state',
                                       self.states.append, 50)

    def run(self, command, timeout=60.0):
        """Run ``command`` to its end; return ``(exit status, output)``."""
        return ros2_tools.run(command, self.domain, self.workdir, timeout=timeout)

    def start(self, command, name):
        return ros2_tools.start(command, self.domain, self.workdir, name=name)

    def logs(self):
        return '\n'.join(f'--- {name}\n{proc.log()[-3000:]}' for name, proc in
                         self.procs.items())

    def stop_recorder(self):
        """Stop the recorder (Ctrl+C); return its exit status and output."""
        proc, self.recorder = self.recorder, None
        os.killpg(proc.pid, signal.SIGINT)
        rc = ros2_tools.wait_exit(proc, STOP_TIMEOUT)
        text = proc.log()
        proc.close()
        return rc, text


@pytest.fixture(scope='module')
def graph(tmp_path_factory):
    domain = testing.setup_test_domain()
    workdir = _workdir(tmp_path_factory, 'readme')
    probe = ros2_tools.Probe(domain, 'readme_probe')
    g = Graph(domain, workdir, probe)
    try:
        for executable, command in graph_start_commands().items():
            g.procs[executable] = g.start(command, executable)
        assert probe.spin_until(lambda: len(g.states) > 5, START_TIMEOUT), g.logs()
        # the verbs that use the ros2 daemon find the graph at once, as in a user's shell
        # where the daemon has been running: start it and wait until it lists the nodes
        rc, out = g.run('ros2 daemon start')
        assert rc == 0, out

        def listed():
            rc, out = g.run('ros2 node list')
            return rc == 0 and all(f'/{name}' in out.split() for name in GRAPH)
        assert testing.wait_for(listed, START_TIMEOUT, interval=0.5), g.logs()
        yield g
    finally:
        if g.recorder is not None:
            g.recorder.close()
        for proc in g.procs.values():
            proc.close()
        ros2_tools.daemon_stop(domain)
        probe.close()


def _message_values(command):
    """Return the YAML values of a ``ros2 topic pub`` command (the verb's last argument)."""
    rest = words(command)[3:]
    positional = []
    skip = False
    for w in rest:
        if skip:
            skip = False
        elif w in ('-r', '--rate', '-t', '--times', '-w', '--wait-matching-subscriptions',
                   '-p', '--print', '--qos-profile', '--qos-depth', '--qos-history',
                   '--qos-reliability', '--qos-durability', '--keep-alive', '-n',
                   '--node-name', '--max-wait-time-secs'):
            skip = True
        elif not w.startswith('-'):
            positional.append(w)
    topic, type_name, *text = positional
    return topic, type_name, (yaml.safe_load(text[0]) if text else {})


def _close(a, b, tol=1e-9):
    return len(a) == len(b) and all(abs(float(x) - float(y)) <= tol for x, y in zip(a, b))


def _effect(topic, values):
    """Return a predicate on the controller states that shows the message arrived (or None)."""
    if topic == '/fivebar/target':
        point = values.get('point', {})
        xy = (point.get('x', 0.0), point.get('y', 0.0))
        return lambda s: _close((s.target.x, s.target.y), xy, 1e-12)
    if topic == '/fivebar/target_joints':
        position = values.get('position', [])
        return lambda s: _close(s.desired, position, 1e-6)
    if topic == '/fivebar/force_command':
        force = values.get('wrench', {}).get('force', {})
        xy = (force.get('x', 0.0), force.get('y', 0.0))
        return lambda s: _close((s.force_commanded.x, s.force_commanded.y), xy, 1e-12)
    return None


def _check_topic_pub(g, command):
    topic, _, values = _message_values(command)
    effect = _effect(topic, values)
    shown = (lambda: bool(g.states) and effect(g.states[-1])) if effect else None
    w = words(command)
    repeating = not ({'--once', '-1'} & set(w) or '-t' in w or '--times' in w)
    if not repeating:
        # --once publishes as soon as ONE subscription matched: with the recorder running
        # that may be the recorder's alone, and the one message never reaches the
        # controller (volatile). A user then runs the command again; so does the test, at
        # most three times, with a warning.
        for attempt in range(1, 4):
            rc, out = g.run(command)
            assert rc == 0, out
            if shown is None or g.probe.spin_until(shown, 10.0):
                break
            warnings.warn(f'{command}: no effect after run {attempt}', RuntimeWarning)
        assert shown is None or shown(), (command, g.states[-1], g.logs())
        return
    proc = g.start(command, 'topic_pub')
    try:
        if shown is not None:
            assert g.probe.spin_until(shown, 60.0), (command, proc.log(), g.logs())
        else:
            assert ros2_tools.wait_for_lines(proc, ['publishing #1'], 60.0), proc.log()
        os.killpg(proc.pid, signal.SIGINT)
        assert ros2_tools.wait_exit(proc, STOP_TIMEOUT) in CTRL_C_STATUSES, proc.log()
    finally:
        proc.close()


def _check_service_call(g, command):
    name = words(command)[3]
    rc, out = g.run(command)
    assert rc == 0 and 'response:' in out, out
    if 'success=' in out:
        assert 'success=True' in out, out
    if name.endswith('/fivebar/estop'):
        reset = name[:-len('estop')] + 'reset'
        assert f'until {reset}' in out, out


def _check_param_set(g, command):
    _, _, _, node, name, value = words(command)[:6]
    rc, out = g.run(command)
    assert rc == 0 and 'Set parameter successful' in out, out
    response = g.probe.call(GetParameters, f'{node}/get_parameters',
                            GetParameters.Request(names=[name]))
    from rclpy.parameter import parameter_value_to_python
    got = parameter_value_to_python(response.values[0])
    typed = yaml.safe_load(value)  # ros2 param set types the value as YAML
    if isinstance(typed, (bool, int, float, list)):
        assert got == pytest.approx(typed), (command, got)
    else:
        assert got == value, (command, got)


def _check_record(g, command):
    assert g.recorder is None, 'a recorder already runs'
    w = words(command)
    if w[1] == 'bag':
        # rosbag2 is not installed here: the same topics with the project's recorder
        topics = [t for t in w[3:] if not t.startswith('-')]
        output = next((b for a, b in zip(w, w[1:]) if a in ('-o', '--output')), None)
        topics = [t for t in topics if t != output]
        g.bag = g.workdir / (output or 'readme_bag')
        line = (f'ros2 run fivebar_bringup record_session -o {shlex.quote(str(g.bag))} '
                + ' '.join(shlex.quote(t) for t in topics))
    else:
        topics = [t for t in w[4:] if t.startswith('/')]
        output = next((b for a, b in zip(w, w[1:]) if a in ('-o', '--output')), None)
        g.bag = g.workdir / output if output else None
        line = command
    g.recorder = g.start(line, 'record_session')
    marks = ['recording to'] + [f'subscribed to {t}' for t in topics
                                if g.probe.node.count_publishers(t) > 0]
    assert ros2_tools.wait_for_lines(g.recorder, marks, START_TIMEOUT), g.recorder.log()


def _check_analyze(g, command):
    assert g.recorder is not None, ('analyze_session needs the bag of a README record line '
                                    'before it')
    rc, text = g.stop_recorder()
    assert rc == 0, text
    bag = g.bag
    if bag is None:
        bag = g.workdir / re.search(r'recording to (\S+)', text).group(1)
    info = bagio.read_session(str(bag))
    assert info is not None
    rc, out = g.run(command.replace('<bag directory>', shlex.quote(str(bag))), timeout=180.0)
    assert rc == 0, out


def _check_generic(g, command, verb):
    w = words(command)
    follows = (verb in (('topic', 'echo'), ('topic', 'hz'))
               and not {'--once', '--window', '-w'} & set(w))
    if follows:
        proc = g.start(command, 'follow')
        try:
            mark = 'average rate' if verb == ('topic', 'hz') else '---'
            assert ros2_tools.wait_for_lines(proc, [mark], 60.0), proc.log()
            os.killpg(proc.pid, signal.SIGINT)
            assert ros2_tools.wait_exit(proc, STOP_TIMEOUT) in CTRL_C_STATUSES, proc.log()
        finally:
            proc.close()
        return
    rc, out = g.run(command)
    assert rc == 0, out
    if verb == ('param', 'describe'):
        assert 'Constraints:' in out, out
        if 'Type: double' in out:
            assert 'Min value:' in out and 'Max value:' in out, out
    if verb == ('lifecycle', 'set'):
        assert 'Transitioning successful' in out, out
    if verb == ('node', 'list'):
        assert all(f'/{name}' in out.split() for name in GRAPH), out


@needs_ros2
@pytest.mark.parametrize('command', graph_commands(), ids=ids(graph_commands()))
def test_readme_command_on_the_graph(graph, command):
    verb = _verb(command)
    if verb == ('topic', 'pub'):
        _check_topic_pub(graph, command)
    elif verb == ('service', 'call'):
        _check_service_call(graph, command)
    elif verb == ('param', 'set'):
        _check_param_set(graph, command)
    elif verb == ('bag', 'record') or (verb == ('run',)
                                       and _run_target(command) == 'record_session'):
        _check_record(graph, command)
    elif verb == ('run',) and _run_target(command) == 'analyze_session':
        _check_analyze(graph, command)
    else:
        _check_generic(graph, command, verb)
    dead = [name for name, proc in graph.procs.items() if not proc.alive()]
    assert not dead, (f'{dead} ended after {command!r}', graph.logs())


@needs_ros2
def test_readme_graph_nodes_stop_cleanly_on_ctrl_c(graph):
    for name, proc in graph.procs.items():
        os.killpg(proc.pid, signal.SIGINT)
    for name, proc in graph.procs.items():
        rc = ros2_tools.wait_exit(proc, STOP_TIMEOUT)
        assert rc == 0, (name, proc.log())
        assert 'Traceback' not in proc.log(), (name, proc.log())


# --------------------------------------------------------------------- own sessions
@pytest.fixture
def own_domain():
    testing.setup_test_domain()  # this process's discovery range (LOCALHOST)
    domain = testing.allocate_domain_id()
    try:
        yield domain
    finally:
        ros2_tools.daemon_stop(domain)
        testing.release_domain_id(domain)


def _ready(proc):
    """Return True once every process launch started is up (or ended), or launch ended."""
    text = proc.log()
    if not proc.alive():
        return True
    started = ros2_tools.launch_started(text)
    if not started:
        return False
    ended = ros2_tools.launch_exits(text)
    for name in started:
        mark = READY.get(name)
        own = [line for line in text.splitlines() if re.match(rf'\[{re.escape(name)}-\d+\] ',
                                                              line)]
        if name not in ended and not (any(mark in line for line in own) if mark else own):
            return False
    return True


def _check_launch(command, domain, workdir):
    args = dict(a.split(':=', 1) for a in words(command)[4:] if ':=' in a)
    with ros2_tools.start(command, domain, workdir, name='launch') as proc:
        assert testing.wait_for(lambda: _ready(proc), START_TIMEOUT, interval=0.2), proc.log()
        if proc.alive() and 'daq_node' in ros2_tools.launch_started(proc.log()):
            # no NI-DAQmx driver here: daq_node exits and the session ends by itself
            assert ros2_tools.wait_exit(proc, STOP_TIMEOUT) is not None, proc.log()
        if proc.alive():
            os.killpg(proc.pid, signal.SIGINT)  # Ctrl+C
        rc = ros2_tools.wait_exit(proc, STOP_TIMEOUT)
        text = proc.log()
    assert rc == 0, text
    exits = ros2_tools.launch_exits(text)
    assert set(exits) == set(ros2_tools.launch_started(text)), text
    for name, code in exits.items():
        if name == 'daq_node':
            assert code == 1 and 'daq_node exited (exit code 1): ending the session' in text, \
                text
        else:
            assert code == 0, (name, text)
    assert 'Traceback' not in text, text
    if args.get('record', 'false').lower() in ('true', '1', 'yes'):
        bag = workdir / args.get('bag', 'fivebar_session')
        assert (bag / 'metadata.yaml').is_file(), (bag, text)


def _check_standalone_run(command, domain, workdir):
    executable = _run_target(command)
    mark = STANDALONE_RUNS[executable]
    with ros2_tools.start(command, domain, workdir, name=executable) as proc:
        if mark is None:
            rc = ros2_tools.wait_exit(proc, 600.0)
            assert rc is not None, f'{command} still runs:\n{proc.log()}'
        else:
            assert ros2_tools.wait_for_lines(proc, [mark], START_TIMEOUT), proc.log()
            os.killpg(proc.pid, signal.SIGINT)  # Ctrl+C
            rc = ros2_tools.wait_exit(proc, STOP_TIMEOUT)
        text = proc.log()
    assert 'Traceback' not in text, text
    if executable == 'daq_node':
        errors = [line for line in text.splitlines() if 'ERROR' in line]
        assert rc == 1 and len(errors) == 1 and 'fake_hardware_node' in errors[0], text
    else:
        assert rc == 0, text


@needs_ros2
@pytest.mark.parametrize('command', standalone_commands(),
                         ids=ids(standalone_commands()))
def test_readme_session_of_its_own(own_domain, tmp_path_factory, command):
    workdir = _workdir(tmp_path_factory, 'own')
    if _verb(command) == ('launch',):
        _check_launch(command, own_domain, workdir)
    else:
        _check_standalone_run(command, own_domain, workdir)
