"""Tests of the node-test harness fivebar_testing.harness (with plain python children)."""

import errno
import fcntl
import os
import signal
import subprocess
import sys
import textwrap
import time

from fivebar_testing import harness as testing
import pytest
import yaml

# Directory that makes `import fivebar_kinematics` work in a child python.
PACKAGE_PARENT = os.path.dirname(os.path.dirname(os.path.abspath(testing.__file__)))

# A child that prints "ready", then waits; SIGINT -> prints "interrupted" and exits 0.
# SIGINT is set explicitly because a process started from a background job inherits it ignored.
SIGINT_CHILD = textwrap.dedent('''
    import signal, sys, time
    signal.signal(signal.SIGINT, signal.default_int_handler)
    print('ready', flush=True)
    try:
        while True:
            time.sleep(0.05)
    except KeyboardInterrupt:
        print('interrupted', flush=True)
        sys.exit(0)
''')


def python_child(code):
    """Return the command running ``code`` in this interpreter."""
    return [sys.executable, '-c', code]


def lock_is_free(domain_id):
    """Return True if nobody holds the flock of ``domain_id`` (probing takes it briefly)."""
    fd = os.open(testing.LOCK_PATTERN.format(domain_id), os.O_RDWR | os.O_CREAT, 0o666)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError as error:
        assert error.errno in (errno.EWOULDBLOCK, errno.EAGAIN)
        return False
    else:
        fcntl.flock(fd, fcntl.LOCK_UN)
        return True
    finally:
        os.close(fd)


def pid_exists(pid):
    """Return True if a process (not a zombie) with this pid exists."""
    try:
        with open(f'/proc/{pid}/stat') as stream:
            return stream.read().split(')')[-1].split()[0] != 'Z'
    except FileNotFoundError:
        return False


# -- domain ids --------------------------------------------------------------------------------

def test_domain_ids_distinct_across_processes_and_released_at_exit():
    code = textwrap.dedent(f'''
        import sys
        sys.path.insert(0, {PACKAGE_PARENT!r})
        from fivebar_testing import harness as testing
        print(testing.allocate_domain_id(), flush=True)
        sys.stdin.read()  # hold the id until the parent closes stdin
    ''')
    mine = testing.allocate_domain_id()
    children = [subprocess.Popen(python_child(code), stdin=subprocess.PIPE,
                                 stdout=subprocess.PIPE, text=True) for _ in range(2)]
    try:
        ids = [int(child.stdout.readline()) for child in children]
        assert len({mine, *ids}) == 3, (mine, ids)
        for domain_id in [mine, *ids]:
            assert testing.DOMAIN_ID_MIN <= domain_id <= testing.DOMAIN_ID_MAX
        # held while the children live ...
        assert not lock_is_free(ids[0]) and not lock_is_free(ids[1])
    finally:
        for child in children:
            child.stdin.close()
            child.wait(timeout=10)
            child.stdout.close()
    # ... and released by the kernel when they exit
    assert lock_is_free(ids[0]) and lock_is_free(ids[1])
    testing.release_domain_id(mine)
    assert lock_is_free(mine)


def test_allocate_twice_in_one_process_gives_distinct_ids():
    first = testing.allocate_domain_id()
    second = testing.allocate_domain_id()
    try:
        assert first != second
        assert not lock_is_free(first) and not lock_is_free(second)
    finally:
        testing.release_domain_id(first)
        testing.release_domain_id(second)
    testing.release_domain_id(first)  # releasing again is a no-op


def test_ros_env_and_setup_test_domain(monkeypatch):
    monkeypatch.setenv('ROS_DOMAIN_ID', '0')
    monkeypatch.delenv('ROS_AUTOMATIC_DISCOVERY_RANGE', raising=False)
    env = testing.ros_env(55)
    assert env['ROS_DOMAIN_ID'] == '55'
    assert env['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'
    assert env['PYTHONUNBUFFERED'] == '1'
    assert env['PATH'] == os.environ['PATH']
    assert os.environ['ROS_DOMAIN_ID'] == '0'  # a copy: os.environ untouched

    domain_id = testing.setup_test_domain()
    assert os.environ['ROS_DOMAIN_ID'] == str(domain_id)
    assert os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'
    assert testing.setup_test_domain() == domain_id
    assert not lock_is_free(domain_id)


# -- waiting -----------------------------------------------------------------------------------

def test_wait_for():
    start = time.monotonic()
    assert testing.wait_for(lambda: time.monotonic() - start > 0.1, timeout=30)
    assert not testing.wait_for(lambda: False, timeout=0.2, interval=0.05)
    calls = []
    assert not testing.wait_for(lambda: calls.append(1), timeout=0)
    assert len(calls) >= 1


# -- NodeProcess -------------------------------------------------------------------------------

def test_stop_with_sigint_lets_the_child_shut_down_cleanly():
    with testing.NodeProcess(name='sigint-child') as proc:
        proc.start_command(python_child(SIGINT_CHILD))
        assert proc.wait_for_log('ready', timeout=30), proc.log()
        assert proc.alive()
        assert proc.stop() == 0, proc.log()
        assert not proc.alive()
        assert not proc.killed
        assert 'interrupted' in proc.log()
        log_dir = os.path.dirname(proc.log_path)
    assert not os.path.exists(log_dir)  # temporary files removed on exit


def test_stop_with_sigterm():
    with testing.NodeProcess() as proc:
        proc.start_command(python_child(SIGINT_CHILD))
        assert proc.wait_for_log('ready', timeout=30), proc.log()
        assert proc.stop(sig=signal.SIGTERM) == -signal.SIGTERM
        assert not proc.killed
        assert 'interrupted' not in proc.log()


def test_stop_escalates_to_sigkill_and_reports_it():
    code = textwrap.dedent('''
        import signal, time
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        print('ready', flush=True)
        while True:
            time.sleep(0.05)
    ''')
    with testing.NodeProcess(name='stubborn') as proc:
        proc.start_command(python_child(code))
        assert proc.wait_for_log('ready', timeout=30), proc.log()
        with pytest.warns(RuntimeWarning, match='SIGKILL'):
            assert proc.stop(timeout=0.5) == -signal.SIGKILL
        assert proc.killed
        assert 'sent SIGKILL' in proc.log()


def test_exit_stops_the_process_even_on_error_and_kills_its_children():
    code = textwrap.dedent('''
        import subprocess, time
        grandchild = subprocess.Popen(['sleep', '300'])
        print('grandchild', grandchild.pid, flush=True)
        while True:
            time.sleep(0.05)
    ''')
    with pytest.raises(ZeroDivisionError):
        with testing.NodeProcess() as proc:
            proc.start_command(python_child(code))
            assert proc.wait_for_log('grandchild', timeout=30), proc.log()
            line = [ln for ln in proc.log().splitlines() if ln.startswith('grandchild')][0]
            grandchild = int(line.split()[1])
            assert pid_exists(grandchild)
            1 / 0
    assert not proc.alive()
    assert proc.returncode is not None
    assert testing.wait_for(lambda: not pid_exists(grandchild), timeout=10)


def test_log_captures_stdout_and_stderr_and_wait_for_log_returns_early_on_exit():
    code = "import sys; print('to stdout'); print('to stderr', file=sys.stderr); sys.exit(3)"
    with testing.NodeProcess() as proc:
        proc.start_command(python_child(code))
        start = time.monotonic()
        assert not proc.wait_for_log('never printed', timeout=120)
        assert time.monotonic() - start < 60  # returned on exit, not at the timeout
        assert 'to stdout' in proc.log() and 'to stderr' in proc.log()
        assert proc.stop() == 3  # already exited: just the status


NICE_CHILD = ("import os, threading; print('nice', os.getpriority(os.PRIO_PROCESS, 0)); "
              "t = threading.Thread(target=lambda: print('thread', "
              "os.getpriority(os.PRIO_PROCESS, 0))); t.start(); t.join()")


def test_the_graph_runs_at_the_test_niceness_and_the_test_process_too():
    """A loaded machine must not starve the graph under test (see the harness docstring)."""
    wanted = testing.graph_niceness()
    assert wanted == testing.NODE_NICENESS == -10
    assert testing.may_set_niceness(wanted)  # root or RLIMIT_NICE here
    testing.setup_test_domain()
    assert os.getpriority(os.PRIO_PROCESS, 0) == wanted
    with testing.NodeProcess() as proc:
        proc.start_command(python_child(NICE_CHILD))
        assert testing.wait_for(lambda: not proc.alive(), timeout=30)
        assert f'nice {wanted}\nthread {wanted}' in proc.log(), proc.log()
    with testing.NodeProcess() as proc:  # an explicit niceness (lower priority: always allowed)
        proc.start_command(python_child(NICE_CHILD), niceness=5)
        assert testing.wait_for(lambda: not proc.alive(), timeout=30)
        assert 'nice 5\nthread 5' in proc.log(), proc.log()
        assert proc.command[0] == sys.executable  # the command as given (nice(1) execs it)


RT_CHILD = ("import os; print('policy', os.sched_getscheduler(0), "
            "os.sched_getparam(0).sched_priority)")


def test_the_control_path_runs_at_sched_rr_below_the_loop():
    assert {'fake_hardware_node', 'pid_controller_node', 'force_controller_node',
            'haptic_loop_node', 'daq_node'} == testing.CONTROL_EXECUTABLES
    assert 0 < testing.graph_rt_priority() == testing.GRAPH_RT_PRIORITY < 50  # the loop: 50
    assert testing.may_set_rt_priority(testing.GRAPH_RT_PRIORITY)  # root here
    with testing.NodeProcess() as proc:
        proc.start_command(python_child(RT_CHILD), rt_priority=testing.GRAPH_RT_PRIORITY)
        assert testing.wait_for(lambda: not proc.alive(), timeout=30)
        assert f'policy {os.SCHED_RR} {testing.GRAPH_RT_PRIORITY}' in proc.log(), proc.log()
    with testing.NodeProcess() as proc:  # any other command: the ordinary class
        proc.start_command(python_child(RT_CHILD))
        assert testing.wait_for(lambda: not proc.alive(), timeout=30)
        assert f'policy {os.SCHED_OTHER} 0' in proc.log(), proc.log()


def test_test_niceness_from_the_environment(monkeypatch):
    monkeypatch.setenv('FIVEBAR_TEST_NICENESS', '0')
    assert testing.graph_niceness() == 0
    monkeypatch.setenv('FIVEBAR_TEST_NICENESS', '-40')
    assert testing.graph_niceness() == -20
    monkeypatch.setenv('FIVEBAR_TEST_NICENESS', 'high')
    with pytest.raises(ValueError, match='FIVEBAR_TEST_NICENESS'):
        testing.graph_niceness()
    monkeypatch.setenv('FIVEBAR_TEST_RT_PRIORITY', '0')
    assert testing.graph_rt_priority() == 0 and not testing.may_set_rt_priority(0)


def test_child_environment_defaults_to_the_process_test_domain():
    code = ("import os; print('domain', os.environ['ROS_DOMAIN_ID'], "
            "os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'])")
    with testing.NodeProcess() as proc:
        proc.start_command(python_child(code))
        assert testing.wait_for(lambda: not proc.alive(), timeout=30)
        assert f'domain {testing.setup_test_domain()} LOCALHOST' in proc.log()


def test_start_passes_args_and_a_params_file(monkeypatch):
    import numpy
    code = 'import sys; print(repr(sys.argv[1:])); print(open(sys.argv[-1]).read())'
    monkeypatch.setattr(testing, 'executable_path', lambda package, exe: sys.executable)
    params = {'frame_id': 'fivebar_base', 'link_lengths': numpy.array([0.08, 0.12]),
              'rate': numpy.float64(200.0)}
    with testing.NodeProcess() as proc:
        proc.start('some_pkg', 'some_exe', params=params, args=['-c', code])
        assert testing.wait_for(lambda: not proc.alive(), timeout=30)
        assert proc.returncode == 0, proc.log()
        log = proc.log()
        assert "'--ros-args', '--params-file'" in log
        written = yaml.safe_load(open(proc.params_path))
    assert written == {'/**': {'ros__parameters': {
        'frame_id': 'fivebar_base', 'link_lengths': [0.08, 0.12], 'rate': 200.0}}}


def test_start_twice_is_an_error():
    with testing.NodeProcess() as proc:
        proc.start_command(python_child(SIGINT_CHILD))
        with pytest.raises(RuntimeError):
            proc.start_command(python_child(SIGINT_CHILD))


def test_stop_before_start():
    proc = testing.NodeProcess()
    assert proc.stop() is None
    assert proc.log() == ''
    assert not proc.alive()


# -- installed executables ---------------------------------------------------------------------

def test_executable_path_finds_installed_console_scripts():
    path = testing.executable_path('fivebar_kinematics', 'kinematics_node')
    assert path.endswith(os.path.join('lib', 'fivebar_kinematics', 'kinematics_node'))
    assert os.access(path, os.X_OK)
    with pytest.raises(FileNotFoundError):
        testing.executable_path('fivebar_kinematics', 'no_such_executable')
    with pytest.raises(FileNotFoundError):
        testing.executable_path('no_such_package_fivebar', 'x')


# -- rclpy helpers -----------------------------------------------------------------------------

def test_call_service_and_spin_until_in_process():
    testing.setup_test_domain()
    import rclpy
    from std_srvs.srv import Trigger
    rclpy.init()
    try:
        node = rclpy.create_node('harness_test')
        calls = []

        def handle(request, response):
            calls.append(1)
            response.success = True
            response.message = 'pong'
            return response

        node.create_service(Trigger, 'harness_ping', handle)
        client = node.create_client(Trigger, 'harness_ping')
        response = testing.call_service(node, client, Trigger.Request(), timeout=10)
        assert response.success and response.message == 'pong'
        assert calls == [1]

        timer_ticks = []
        node.create_timer(0.01, lambda: timer_ticks.append(1))
        assert testing.spin_until(node, lambda: len(timer_ticks) >= 3, timeout=10)
        assert not testing.spin_until(node, lambda: False, timeout=0.2)

        missing = node.create_client(Trigger, 'no_such_service')
        with pytest.raises(TimeoutError):
            testing.call_service(node, missing, Trigger.Request(), timeout=0.3)
        node.destroy_node()
    finally:
        rclpy.shutdown()
