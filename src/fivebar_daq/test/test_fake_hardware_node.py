"""
Process tests of the installed ``fake_hardware_node``.

Each test starts the node with the harness (own ROS domain, own session), waits until the first
/joint_states arrives, talks to it from an in-process rclpy client and stops it. The simulated
device is the backend, so these are also the end-to-end tests of the node's topics, services,
lifecycle, watchdog, parameters (as ``ros2 param`` sees them) and signal handling. Timing is
checked loosely (±10 % over 2 s); the jitter
figures come from bench/bench_joint_states.py.
"""

import json
import math
import os
import signal
import threading
import time

from diagnostic_msgs.msg import DiagnosticStatus
from fivebar_daq.daq_node import OUTPUTS_SAFE
from fivebar_testing import harness as testing
from geometry_msgs.msg import WrenchStamped
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState
import numpy as np
import pytest
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import DescribeParameters, SetParameters
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

NODE = 'fake_hardware_node'
START_TIMEOUT = 30.0


class Client(testing.SpunClient):
    """The harness's spun client (/joint_states, /diagnostics) with this test's interfaces."""

    def __init__(self):
        super().__init__('fake_hw_test_client')
        self.command_pub = self.node.create_publisher(JointState, '/fivebar/effort_command', 10)
        self.force_pub = self.node.create_publisher(WrenchStamped, '/fivebar/external_force', 10)
        self.estop = self.node.create_client(Trigger, '/fivebar/estop')
        self.reset = self.node.create_client(Trigger, '/fivebar/reset')
        self.change_state = self.node.create_client(ChangeState, f'/{NODE}/change_state')
        self._streaming = None
        self.start_spinning()

    def since(self, t0):
        """Return the joint states received at or after ``t0``."""
        return [msg for _, msg in super().since(t0)]

    # -- commands ------------------------------------------------------------------------------
    def command(self, efforts, names=('theta1', 'theta2')):
        msg = JointState()
        msg.name = list(names)
        msg.effort = [float(e) for e in efforts]
        self.command_pub.publish(msg)

    def stream(self, efforts, names=('theta1', 'theta2'), rate=200.0):
        """Publish a command at ``rate`` from a thread until `stop_stream`."""
        self.stop_stream()
        stop = threading.Event()

        def run():
            while not stop.is_set():
                self.command(efforts, names)
                stop.wait(1.0 / rate)

        thread = threading.Thread(target=run, daemon=True)
        thread.start()
        self._streaming = (stop, thread)

    def stop_stream(self):
        if self._streaming is not None:
            stop, thread = self._streaming
            stop.set()
            thread.join(2.0)
            self._streaming = None

    def call(self, client, request, timeout=10.0):
        assert client.wait_for_service(timeout_sec=timeout), client.srv_name
        future = client.call_async(request)
        assert testing.wait_for(future.done, timeout), f'{client.srv_name} did not answer'
        return future.result()

    def diagnostic_values(self):
        """Return the key/values of the latest diagnostics status of the node, or {}."""
        return super().diagnostic_values(NODE)

    def close(self):
        self.stop_stream()
        super().close()


@pytest.fixture(scope='module')
def client():
    c = Client()
    yield c
    c.close()


@pytest.fixture
def fake_node(client):
    """Start fake_hardware_node (200 Hz), wait for its first /joint_states, stop it after."""
    client.stop_stream()
    client.clear()
    with testing.NodeProcess() as proc:
        proc.start('fivebar_daq', NODE, params={'rate_hz': 200.0, 'seed': 1})
        ok = testing.wait_for(lambda: client.count() > 0 or not proc.alive(), START_TIMEOUT)
        assert ok and client.count() > 0, proc.log()
        yield proc
        client.stop_stream()


def effort_is(client, expected, timeout=2.0):
    """Wait until the latest published effort equals ``expected`` (1e-9 N·m)."""
    return testing.wait_for(
        lambda: client.last() is not None
        and np.allclose(client.last().effort, expected, atol=1e-9, rtol=0), timeout)


# --------------------------------------------------------------------------- rate and contents

def test_publishes_joint_states_at_rate(client, fake_node):
    time.sleep(0.5)
    t0 = time.monotonic()
    time.sleep(2.0)
    msgs = client.since(t0)
    rate = len(msgs) / 2.0
    assert 180.0 <= rate <= 220.0, f'{rate} Hz\n{fake_node.log()}'
    msg = msgs[-1]
    assert list(msg.name) == ['theta1', 'theta2']
    assert len(msg.position) == len(msg.velocity) == len(msg.effort) == 2
    np.testing.assert_allclose(msg.position, [math.pi / 2, math.pi / 2], atol=0.01)
    stamps = [m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec for m in msgs]
    assert all(b > a for a, b in zip(stamps, stamps[1:]))
    assert abs(stamps[-1] - time.time()) < 5.0  # ROS (system) time at the encoder read


def test_constant_effort_moves_joint_expected_sign(client, fake_node):
    start = np.array(client.last().position)
    client.stream([0.03, 0.0])
    assert effort_is(client, [0.03, 0.0]), fake_node.log()
    time.sleep(0.4)
    moved = np.array(client.last().position) - start
    assert moved[0] > 0.02, moved
    assert client.last().velocity[0] > 0.0
    client.stream([-0.03, 0.0])
    assert effort_is(client, [-0.03, 0.0])
    time.sleep(0.8)
    assert client.last().position[0] < start[0] + moved[0] - 0.02
    assert client.last().velocity[0] < 0.0


def test_effort_is_clamped_to_torque_limit(client, fake_node):
    client.stream([1.0, -1.0])
    assert testing.wait_for(lambda: client.last().effort[0] > 0.05, 2.0)
    effort = np.array(client.last().effort)
    assert np.all(np.abs(effort) < 0.104) and effort[0] == -effort[1], effort
    assert testing.wait_for(lambda: int(client.diagnostic_values().get('saturations', 0)) > 0,
                            3.0), client.diagnostic_values()


# --------------------------------------------------------------------------- bad commands

@pytest.mark.parametrize('names, efforts', [
    (('theta1', 'theta2'), (float('nan'), 0.01)),
    (('theta1', 'theta2'), (0.01, float('inf'))),
    (('theta1', 'elbow'), (0.01, 0.01)),
    (('theta1',), (0.01,)),
    (('theta1', 'theta2'), (0.01,)),
])
def test_invalid_commands_give_zero_effort(client, fake_node, names, efforts):
    client.stream([0.02, 0.02])
    assert effort_is(client, [0.02, 0.02]), fake_node.log()
    client.stream(efforts, names)
    assert effort_is(client, [0.0, 0.0]), fake_node.log()
    time.sleep(0.2)
    assert list(client.last().effort) == [0.0, 0.0]
    assert fake_node.alive()
    assert fake_node.wait_for_log('effort command rejected', 2.0), fake_node.log()
    client.stream([0.01, 0.02], names=('theta2', 'theta1'))  # any order
    assert effort_is(client, [0.02, 0.01]), fake_node.log()


# --------------------------------------------------------------------------- watchdog, e-stop

def test_watchdog_zeroes_torque_after_commands_stop(client, fake_node):
    client.stream([0.02, -0.02])
    assert effort_is(client, [0.02, -0.02]), fake_node.log()
    client.stop_stream()
    assert effort_is(client, [0.0, 0.0])
    assert fake_node.wait_for_log('watchdog', 2.0), fake_node.log()
    assert testing.wait_for(
        lambda: int(client.diagnostic_values().get('watchdog_trips', 0)) >= 1, 3.0)
    client.stream([0.01, 0.01])
    assert effort_is(client, [0.01, 0.01]), fake_node.log()


def test_estop_latches_and_reset_releases(client, fake_node):
    client.stream([0.02, 0.02])
    assert effort_is(client, [0.02, 0.02]), fake_node.log()
    response = client.call(client.estop, Trigger.Request())
    assert response.success, response.message
    assert effort_is(client, [0.0, 0.0])
    time.sleep(0.3)  # commands keep coming, output stays latched at zero
    assert list(client.last().effort) == [0.0, 0.0]
    assert testing.wait_for(
        lambda: client.diagnostic_values().get('estop_latched') == 'true'
        and client.diagnostic_values().get('enabled') == 'false', 3.0), \
        client.diagnostic_values()
    client.stop_stream()
    response = client.call(client.reset, Trigger.Request())
    assert response.success and 'released' in response.message
    time.sleep(0.2)
    assert list(client.last().effort) == [0.0, 0.0]  # no fresh command yet
    assert testing.wait_for(lambda: client.diagnostic_values().get('enabled') == 'true', 3.0)
    client.stream([0.02, 0.02])
    assert effort_is(client, [0.02, 0.02]), fake_node.log()


# --------------------------------------------------------------------------- lifecycle, signals

def test_lifecycle_deactivate_zeroes_outputs(client, fake_node):
    client.stream([0.02, -0.02])
    assert effort_is(client, [0.02, -0.02]), fake_node.log()
    request = ChangeState.Request()
    request.transition.id = Transition.TRANSITION_DEACTIVATE
    assert client.call(client.change_state, request).success
    assert effort_is(client, [0.0, 0.0])
    # inactive, as a ros2_control component: the loop process still reads and publishes the
    # joint states (the device can be watched), every effort 0 while commands keep coming
    t0 = time.monotonic()
    assert testing.wait_for(lambda: len(client.since(t0)) >= 50, 10.0)
    assert all(list(m.effort) == [0.0, 0.0] for m in client.since(t0))
    assert testing.wait_for(
        lambda: client.diagnostic_values().get('lifecycle_state') == 'inactive'
        and client.diagnostic_values().get('output_volts') == '0.0000, 0.0000'
        and client.diagnostic_values().get('enabled') == 'false', 3.0), \
        client.diagnostic_values()
    assert fake_node.wait_for_log(OUTPUTS_SAFE, 2.0)
    request.transition.id = Transition.TRANSITION_ACTIVATE
    assert client.call(client.change_state, request).success
    assert effort_is(client, [0.02, -0.02]), fake_node.log()


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM])
def test_signal_leaves_outputs_zero(client, fake_node, sig):
    client.stream([0.03, -0.03])
    assert effort_is(client, [0.03, -0.03]), fake_node.log()
    assert fake_node.stop(sig, timeout=10.0) == 0, fake_node.log()
    assert not fake_node.killed
    client.stop_stream()
    assert testing.wait_for(lambda: list(client.last().effort) == [0.0, 0.0], 2.0), \
        client.last()
    log = fake_node.log()
    assert OUTPUTS_SAFE in log, log
    assert f'{signal.Signals(sig).name} received' in log, log
    assert 'Traceback' not in log, log


# --------------------------------------------------------------------------- external force

def test_external_force_moves_the_device_and_nan_is_ignored(client, fake_node):
    force = WrenchStamped()
    force.wrench.force.x = float('nan')
    client.force_pub.publish(force)
    assert fake_node.wait_for_log('external force ignored', 5.0), fake_node.log()
    start = np.array(client.last().position)
    time.sleep(0.3)
    np.testing.assert_allclose(client.last().position, start, atol=1e-9)  # at rest
    force.wrench.force.x = 0.0
    force.wrench.force.y = -2.0  # push the end-effector towards the base
    client.force_pub.publish(force)
    assert testing.wait_for(
        lambda: np.max(np.abs(np.array(client.last().position) - start)) > 0.01, 3.0), \
        fake_node.log()
    assert fake_node.alive()


def test_events_executor_option(client):
    """events_executor: true runs the same node on rclpy's experimental EventsExecutor."""
    client.stop_stream()
    client.clear()
    with testing.NodeProcess() as proc:
        proc.start('fivebar_daq', NODE, params={'rate_hz': 200.0, 'events_executor': True})
        assert testing.wait_for(lambda: client.count() > 0 or not proc.alive(), START_TIMEOUT)
        assert client.count() > 0, proc.log()
        client.stream([0.02, 0.02])
        assert effort_is(client, [0.02, 0.02]), proc.log()
        assert client.call(client.estop, Trigger.Request()).success
        assert effort_is(client, [0.0, 0.0])
        assert client.call(client.reset, Trigger.Request()).success
        assert effort_is(client, [0.02, 0.02]), proc.log()
        assert proc.stop(signal.SIGTERM) == 0, proc.log()
        client.stop_stream()
        assert testing.wait_for(lambda: list(client.last().effort) == [0.0, 0.0], 2.0)
        assert OUTPUTS_SAFE in proc.log(), proc.log()


# --------------------------------------------------------------------------- parameters

def _parameter(name, **value):
    """Return an rcl_interfaces Parameter; ``value``: e.g. double_value=1.0 (none: NOT_SET)."""
    kinds = {'double_value': ParameterType.PARAMETER_DOUBLE,
             'string_value': ParameterType.PARAMETER_STRING}
    kind = kinds[next(iter(value))] if value else ParameterType.PARAMETER_NOT_SET
    return Parameter(name=name, value=ParameterValue(type=kind, **value))


def test_parameters_through_the_ros_services(client, fake_node):
    """What ``ros2 param describe / set`` see: ranges, refusals with the reason, runtime limit."""
    describe = client.node.create_client(DescribeParameters, f'/{NODE}/describe_parameters')
    set_parameters = client.node.create_client(SetParameters, f'/{NODE}/set_parameters')
    try:
        request = DescribeParameters.Request(names=['rate_hz', 'diagnostics_period',
                                                    'plant.gravity', 'io_delay'])
        rate, period, gravity, delay = client.call(describe, request).descriptors
        assert (rate.floating_point_range[0].from_value,
                rate.floating_point_range[0].to_value) == (1.0, 5000.0)
        assert 'read on configure' in rate.description
        assert (period.floating_point_range[0].from_value,
                period.floating_point_range[0].to_value) == (0.05, 60.0)
        assert gravity.floating_point_range[0].to_value == 30.0
        assert delay.integer_range[0].to_value == 100

        def set_one(parameter):
            request = SetParameters.Request(parameters=[parameter])
            (result,) = client.call(set_parameters, request).results
            return result

        for parameter, fragment in [
                (_parameter('diagnostics_period', double_value=1000.0), 'range'),
                (_parameter('diagnostics_period', string_value='abc'), 'type'),
                (_parameter('diagnostics_period'), 'undeclared'),
                (_parameter('command_timeout', double_value=100.0), 'range'),
                (_parameter('rate_hz', double_value=100.0), 'configure'),  # while active
                (_parameter('torque_limit', double_value=0.5), 'clamp'),
                (_parameter('volts_per_nm', double_value=50.0), 'read-only')]:
            result = set_one(parameter)
            assert not result.successful and fragment in result.reason, (parameter, result)
        assert fake_node.alive()
        # the runtime torque limit reaches the loop at once
        assert set_one(_parameter('torque_limit', double_value=0.02)).successful
        client.stream([0.05, -0.05])
        assert effort_is(client, [0.02, -0.02]), fake_node.log()
        assert testing.wait_for(
            lambda: client.diagnostic_values().get('torque_limit_nm') == '0.02', 3.0), \
            client.diagnostic_values()
        assert client.diagnostic_values().get('rig_mismatch') == ''
    finally:
        client.node.destroy_client(describe)
        client.node.destroy_client(set_parameters)


# --------------------------------------------------------------------------- the loop process

def _diagnostic_status(client):
    """Return the latest diagnostics status of the node, or None."""
    for array in reversed(client.diagnostics):
        for status in array.status:
            if NODE in status.name:
                return status
    return None


def _loop_pid(client, proc):
    assert testing.wait_for(lambda: client.diagnostic_values().get('loop_pid'), 10.0), \
        proc.log()
    return int(client.diagnostic_values()['loop_pid'])


def test_the_loop_is_a_process_of_its_own_with_its_scheduling_in_diagnostics(client, fake_node):
    pid = _loop_pid(client, fake_node)
    assert pid != fake_node.pid
    with open(f'/proc/{pid}/stat', encoding='ascii') as stream:
        fields = stream.read().rsplit(')', 1)[1].split()
    assert int(fields[1]) == fake_node.pid  # the node's child
    assert int(fields[2]) == pid  # in a process group of its own (Ctrl+C goes to the node)
    values = client.diagnostic_values()
    assert values['io'] == 'process' and values['wait_strategy'] == 'sleep_spin'
    assert values['scheduling'].startswith(('SCHED_FIFO', 'SCHED_OTHER')), values
    # the backend's hardware watchdog as the loop process configured it (none in simulation)
    assert values['hardware_watchdog'].startswith('none'), values
    with open(f'/proc/{pid}/cmdline', 'rb') as stream:
        assert b'rclpy' not in stream.read()
    with open(f'/proc/{pid}/maps', encoding='ascii', errors='replace') as stream:
        assert 'librcl' not in stream.read()  # no ROS in the loop process


def test_loop_process_killed_the_node_reports_and_stops(client, fake_node):
    client.stream([0.03, -0.03])
    assert effort_is(client, [0.03, -0.03]), fake_node.log()
    pid = _loop_pid(client, fake_node)
    os.kill(pid, signal.SIGKILL)
    assert fake_node.wait_for_log('killed by SIGKILL', 10.0), fake_node.log()
    assert testing.wait_for(
        lambda: client.diagnostic_values().get('lifecycle_state') == 'unconfigured'
        and _diagnostic_status(client).level == DiagnosticStatus.ERROR, 10.0), \
        (client.diagnostic_values(), fake_node.log())
    status = _diagnostic_status(client)
    assert 'SIGKILL' in status.message and 'last voltage' in status.message, status.message
    assert fake_node.alive()  # the node stays up to report; nothing drives any more
    count = client.count()
    n = len(client.diagnostics)
    assert testing.wait_for(lambda: len(client.diagnostics) >= n + 2, 10.0)
    assert client.count() == count, 'joint states after the loop died'
    assert 'Traceback' not in fake_node.log()


def _stopped_node(client, tmp_path, extra=None):
    report = tmp_path / 'loop_report.json'
    proc = testing.NodeProcess()
    params = {'rate_hz': 200.0, 'seed': 1, 'loop_report_file': str(report)}
    params.update(extra or {})
    proc.start('fivebar_daq', NODE, params=params)
    ok = testing.wait_for(lambda: client.count() > 0 or not proc.alive(), START_TIMEOUT)
    assert ok and client.count() > 0, proc.log()
    return proc, report


def test_node_killed_the_loop_zeroes_within_the_heartbeat_timeout(client, tmp_path):
    client.stop_stream()
    client.clear()
    proc, report = _stopped_node(client, tmp_path)
    with proc:
        client.stream([0.03, -0.03])
        assert effort_is(client, [0.03, -0.03]), proc.log()
        pid = _loop_pid(client, proc)
        t_kill = time.monotonic()
        os.killpg(proc.pid, signal.SIGKILL)  # the node's group: not the loop's
        assert testing.wait_for(report.exists, 10.0), proc.log()
        result = json.loads(report.read_text())
        assert not os.path.exists(f'/proc/{pid}') or testing.wait_for(
            lambda: not os.path.exists(f'/proc/{pid}/cmdline') or
            open(f'/proc/{pid}/stat').read().rsplit(')', 1)[1].split()[0] == 'Z', 5.0)
    client.stop_stream()
    assert result['state'] == 'stopped' and 'parent process' in result['reason'], result
    assert result['outputs_safe'] and not result['enabled'], result
    assert result['output_volts'] == [0.0, 0.0], result
    # zeroed well within heartbeat_timeout (0.2 s): the loop checks its parent every cycle
    assert 0.0 < result['t_safe'] - t_kill < 0.2, result['t_safe'] - t_kill


def test_node_stopped_the_heartbeat_zeroes_and_the_samples_are_kept(client, tmp_path):
    client.stop_stream()
    client.clear()
    proc, _ = _stopped_node(client, tmp_path)
    with proc:
        client.stream([0.03, -0.03])
        assert effort_is(client, [0.03, -0.03]), proc.log()
        t_stop = time.time()
        os.kill(proc.pid, signal.SIGSTOP)  # the node hangs; the loop runs on
        try:
            time.sleep(0.5)  # the stimulus: a 0.5 s hang (2.5 heartbeat timeouts)
        finally:
            os.kill(proc.pid, signal.SIGCONT)
        t_cont = time.time()
        # the node drains what the loop recorded meanwhile: zero effort once the heartbeat
        # (0.2 s) expired, then the stream's torque again (a command newer than the recovery)
        assert testing.wait_for(
            lambda: client.diagnostic_values().get('heartbeat_expiries') == '1', 10.0), \
            client.diagnostic_values()
        assert effort_is(client, [0.03, -0.03]), proc.log()
        during = [m for m in client.since(0.0)
                  if t_stop + 0.25 <= m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec
                  <= t_cont - 0.01]
        assert len(during) >= 20, len(during)  # 200 Hz over ~0.24 s, none lost
        assert all(list(m.effort) == [0.0, 0.0] for m in during)
        assert proc.stop(signal.SIGTERM) == 0, proc.log()
        assert OUTPUTS_SAFE in proc.log()
    client.stop_stream()


def _loop_children(pid):
    """Return the spawned multiprocessing children of ``pid`` (not its resource tracker)."""
    out = []
    try:
        with open(f'/proc/{pid}/task/{pid}/children', encoding='ascii') as stream:
            children = [int(p) for p in stream.read().split()]
        for child in children:
            with open(f'/proc/{child}/cmdline', 'rb') as stream:
                if b'spawn_main' in stream.read():
                    out.append(child)
    except (FileNotFoundError, ProcessLookupError):
        pass
    return out


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM])
def test_a_group_signal_while_the_loop_boots_stops_everything_cleanly(client, sig):
    """
    Ctrl+C (or a killpg) of the node's group while its loop process is still booting in it.

    The loop is spawned with SIGINT/SIGTERM blocked and leaves the group first, so the signal
    does not kill it mid-boot (configure would fail, exit status 1): the node stops it in order.
    """
    client.stop_stream()
    client.clear()
    with testing.NodeProcess() as proc:
        proc.start('fivebar_daq', NODE, params={'rate_hz': 200.0})
        assert testing.wait_for(lambda: _loop_children(proc.pid) or not proc.alive(),
                                START_TIMEOUT, 0.0), proc.log()
        (child,) = _loop_children(proc.pid)
        os.killpg(proc.pid, sig)  # the loop is at most a few ms into its boot
        assert testing.wait_for(lambda: not proc.alive(), 30.0), proc.log()
        log = proc.log()
        assert proc.returncode == 0, log
        assert OUTPUTS_SAFE in log and 'Traceback' not in log, log
        assert 'configure failed' not in log, log
        assert testing.wait_for(lambda: not os.path.exists(f'/proc/{child}/cmdline')
                                or open(f'/proc/{child}/stat').read().rsplit(')', 1)[1]
                                .split()[0] == 'Z', 10.0)
