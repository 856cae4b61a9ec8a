"""
Hostile commands and hand forces through the installed ``fake_hardware_node`` (loop process).

* Oversized effort commands (10^5 names and efforts) are refused by their length: while they
  arrive the node keeps publishing /joint_states at its rate and the watchdog does not trip
  for the valid commands streamed alongside; every warning about them is one line of fewer
  than 300 characters (before: a megabyte per refused message).
* Clamp or reject: an effort far beyond the limit (1e6 N·m, beyond the sanity bound of 100 x
  the torque the voltage clamp lets through) is a malformed command: output 0, counted as
  rejected, warned; one between the limit and that bound saturates at the torque limit
  (counted as a saturation).
* A hand force beyond ``plant.max_external_force`` is ignored with a warning; with the bound
  raised to 10^4 N a steady 10^4 N force leaves the plant finite and the node active (before:
  'mass matrix not positive definite at q = (nan, nan)', the node unconfigured).

Everything waits for conditions; the rates and timeouts come from the node's parameters.
"""

import gc
import sys
import threading
import time

from fivebar_daq.command import sanity_bound
from fivebar_kinematics import rig
from fivebar_testing import harness as testing
from geometry_msgs.msg import WrenchStamped
import numpy as np
import pytest
import rclpy
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message
from sensor_msgs.msg import JointState

NODE = 'fake_hardware_node'
START_TIMEOUT = 30.0
RATE_HZ = 200.0
#: The watchdog of these tests: 4 times the default, so a test process that is itself
#: descheduled on a loaded machine does not trip it.
COMMAND_TIMEOUT = 0.2
#: ... and of the flood test: 10 times the default. Refusing a 10^5-element message costs the
#: node rclpy's conversion of it (18 ms on this machine, quiet) and one len(); on a 2-core
#: machine at load 10 the test's own 200 Hz publisher thread alone can pause for 200 ms.
FLOOD_COMMAND_TIMEOUT = 0.5
HUGE = 100_000
LOG_LINE_LIMIT = 300


class Client(testing.SpunClient):
    """The harness's spun client (/joint_states, /diagnostics) with this test's publishers."""

    def __init__(self):
        super().__init__('command_process_test')
        qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT)
        self.command_pub = self.node.create_publisher(JointState, '/fivebar/effort_command',
                                                      qos)
        # hostile messages come from a writer of their own (another controller, a fuzzer)
        self.hostile_pub = self.node.create_publisher(JointState, '/fivebar/effort_command',
                                                      qos)
        self.force_pub = self.node.create_publisher(WrenchStamped, '/fivebar/external_force', 10)
        self._streams = []
        self.start_spinning()

    def diagnostic_values(self):
        """Return the key/values of the node's newest /diagnostics status, or {}."""
        return super().diagnostic_values(NODE)

    def counter(self, key):
        return int(self.diagnostic_values().get(key, -1))

    def fresh_counter(self, key, timeout=10.0):
        """Return ``key`` from a /diagnostics message that arrives after this call."""
        with self.lock:
            self.diagnostics.clear()
        assert testing.wait_for(lambda: self.diagnostic_values(), timeout), 'no /diagnostics'
        return self.counter(key)

    # -- publishing ---------------------------------------------------------------------------
    def command(self, efforts, names=('theta1', 'theta2')):
        msg = JointState()
        msg.name = list(names)
        msg.effort = [float(e) for e in efforts]
        self.command_pub.publish(msg)

    def stream(self, make, rate, hostile=False):
        """Publish ``make()`` at ``rate`` from a thread until `stop_streams`."""
        stop = threading.Event()
        pub = self.hostile_pub if hostile else self.command_pub

        def run():
            msg = make()
            while not stop.is_set():
                pub.publish(msg)
                stop.wait(1.0 / rate)

        thread = threading.Thread(target=run, daemon=True)
        thread.start()
        self._streams.append((stop, thread))

    def stop_streams(self):
        for stop, thread in self._streams:
            stop.set()
            thread.join(5.0)
        self._streams = []

    def force(self, fx, fy):
        msg = WrenchStamped()
        msg.wrench.force.x = float(fx)
        msg.wrench.force.y = float(fy)
        self.force_pub.publish(msg)

    def close(self):
        self.stop_streams()
        super().close()


def _command(efforts, names=('theta1', 'theta2')):
    msg = JointState()
    msg.name = list(names)
    msg.effort = [float(e) for e in efforts]
    return msg


#: A publisher of 10^5-joint commands in a process of its own (a fuzzer next to the
#: controller): writing 2.4 MB samples must not cost the test's valid stream its GIL.
FLOODER = r"""
import sys, time
import rclpy
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message
from sensor_msgs.msg import JointState
rclpy.init()
node = rclpy.create_node('command_flooder')
pub = node.create_publisher(JointState, '/fivebar/effort_command',
                            QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT))
msg = JointState()
msg.name = [f'joint{i}' for i in range(int(sys.argv[1]))]
msg.effort = [0.01] * int(sys.argv[1])
data = serialize_message(msg)
period = 1.0 / float(sys.argv[2])
print('flooding', flush=True)
try:
    while rclpy.ok():
        pub.publish(data)
        time.sleep(period)
except KeyboardInterrupt:
    pass
"""


def _oversized():
    """
    Return a 10^5-joint command, serialized once.

    Publishing bytes costs this process no conversion: its own GIL stays free for the valid
    stream.
    """
    msg = JointState()
    msg.name = [f'joint{i}' for i in range(HUGE)]
    msg.effort = [0.01] * HUGE
    return serialize_message(msg)


@pytest.fixture(scope='module')
def client():
    c = Client()
    yield c
    c.close()


def start_node(client, proc, **params):
    """Start fake_hardware_node with ``params`` and wait for its first /joint_states."""
    client.stop_streams()
    client.clear()
    values = {'rate_hz': RATE_HZ, 'seed': 1, 'command_timeout': COMMAND_TIMEOUT,
              'diagnostics_period': 0.2}
    values.update(params)
    proc.start('fivebar_daq', NODE, params=values)
    ok = testing.wait_for(lambda: client.count() > 0 or not proc.alive(), START_TIMEOUT)
    assert ok and client.count() > 0, proc.log()


def effort_is(client, expected, timeout=5.0):
    """Wait until the latest published effort equals ``expected`` (1e-9 N·m)."""
    return testing.wait_for(
        lambda: client.last() is not None
        and np.allclose(client.last().effort, expected, atol=1e-9, rtol=0), timeout)


def log_lines(proc, fragment):
    return [line for line in proc.log().splitlines() if fragment in line]


def test_oversized_commands_are_refused_by_length_and_valid_ones_keep_the_output(client):
    with testing.NodeProcess() as proc, testing.NodeProcess('command_flooder') as flooder:
        start_node(client, proc, command_timeout=FLOOD_COMMAND_TIMEOUT)
        valid = (0.01, -0.01)
        client.stream(lambda: _command(valid), rate=RATE_HZ)
        assert effort_is(client, valid), proc.log()
        # 10^5-element commands at 20 Hz alongside the 200 Hz valid ones. The first of them
        # can stall the node's DDS reader by itself (FastDDS grows its payload pool for a
        # 2.4 MB sample, once), so the counters are taken once the node refused the first one
        rejected = client.fresh_counter('commands_rejected')
        flooder.start_command([sys.executable, '-c', FLOODER, str(HUGE), '20'])
        assert testing.wait_for(lambda: client.fresh_counter('commands_rejected') > rejected
                                or not flooder.alive(), 60.0), (client.diagnostic_values(),
                                                                flooder.log())
        assert effort_is(client, valid), proc.log()
        trips = client.fresh_counter('watchdog_trips')
        rejected = client.fresh_counter('commands_rejected')
        t0 = time.monotonic()
        assert testing.wait_for(lambda: time.monotonic() - t0 > 3.0
                                and client.fresh_counter('commands_rejected') >= rejected + 20,
                                30.0), client.diagnostic_values()
        t1 = time.monotonic()
        assert flooder.alive(), flooder.log()
        # the refusals reached the node and each set the output to 0 until the next valid
        # command; the watchdog (no valid command for FLOOD_COMMAND_TIMEOUT) never tripped
        assert client.fresh_counter('watchdog_trips') == trips, client.diagnostic_values()
        flooder.stop()
        client.stop_streams()
        # /joint_states kept coming at the loop rate (the drain thread; ±10 %), and the valid
        # commands kept being applied between the refusals
        states = [msg for t, msg in client.since(t0) if t <= t1]
        rate = len(states) / (t1 - t0)
        assert 0.9 * RATE_HZ <= rate <= 1.1 * RATE_HZ, rate
        applied = sum(1 for msg in states if np.allclose(msg.effort, valid, atol=1e-9))
        assert applied > 0.5 * len(states), (applied, len(states))
        lines = log_lines(proc, 'effort command rejected')
        assert lines, proc.log()[-2000:]
        assert max(len(line) for line in lines) < LOG_LINE_LIMIT, max(len(line) for line in lines)
        assert any(f'{HUGE} elements' in line or 'refused by its size' in line
                   for line in lines), lines[:3]
        assert proc.alive()


def test_an_effort_far_beyond_the_limit_is_rejected_one_within_the_bound_saturates(client):
    with testing.NodeProcess() as proc:
        start_node(client, proc)
        bound = sanity_bound(rig.VOLTAGE_LIMIT, rig.VOLTS_PER_NM)
        rejected = client.fresh_counter('commands_rejected')
        saturations = client.fresh_counter('saturations')
        # 1e6 N·m: malformed, output 0 while it streams, counted, warned with the reason
        client.stream(lambda: _command((0.02, 0.02)), rate=RATE_HZ)
        assert effort_is(client, (0.02, 0.02)), proc.log()
        client.stop_streams()
        client.stream(lambda: _command((1e6, 0.0)), rate=RATE_HZ)
        assert effort_is(client, (0.0, 0.0)), proc.log()
        t0 = time.monotonic()
        assert testing.wait_for(lambda: len(client.since(t0)) >= 40, 10.0)
        assert all(list(msg.effort) == [0.0, 0.0] for _, msg in client.since(t0))
        assert testing.wait_for(
            lambda: client.fresh_counter('commands_rejected') >= rejected + 20, 10.0)
        assert proc.wait_for_log('malformed effort for theta1 = 1e+06', 5.0), proc.log()[-2000:]
        client.stop_streams()
        # between the torque limit and the bound: a command that saturates at the limit
        client.stream(lambda: _command((0.5, -0.5 * bound)), rate=RATE_HZ)
        limit = rig.TORQUE_LIMIT
        assert effort_is(client, (limit, -limit)), proc.log()
        assert testing.wait_for(lambda: client.fresh_counter('saturations') > saturations,
                                10.0), client.diagnostic_values()
        client.stop_streams()
        assert proc.alive()


def test_a_hand_force_beyond_the_bound_is_ignored(client):
    with testing.NodeProcess() as proc:
        start_node(client, proc)
        start = np.array(client.last().position)
        client.force(1e4, 0.0)
        assert proc.wait_for_log('beyond plant.max_external_force = 50 N', 10.0), proc.log()
        t0 = time.monotonic()
        assert testing.wait_for(lambda: len(client.since(t0)) >= 40, 10.0)
        np.testing.assert_allclose(client.last().position, start, atol=1e-9)  # still at rest
        client.force(0.0, -2.0)  # a hand's force is taken
        assert testing.wait_for(
            lambda: np.max(np.abs(np.array(client.last().position) - start)) > 0.01, 5.0), \
            proc.log()
        assert proc.alive()


def test_a_steady_ten_kilonewton_force_leaves_the_plant_finite_and_the_node_active(client):
    with testing.NodeProcess() as proc:
        start_node(client, proc, **{'plant.max_external_force': 1e4})
        for fx, fy in ((1e4, 0.0), (0.0, -1e4), (-7e3, 7e3)):
            client.force(fx, fy)
            t0 = time.monotonic()
            # one second of the simulated device pinned in its rigid stops
            assert testing.wait_for(lambda: len(client.since(t0)) >= int(RATE_HZ), 20.0), \
                proc.log()[-3000:]
            for _, msg in client.since(t0):
                assert np.all(np.isfinite(msg.position)) and np.all(np.isfinite(msg.velocity))
        assert client.diagnostic_values().get('lifecycle_state') == 'active', \
            client.diagnostic_values()
        assert 'not positive definite' not in proc.log() and 'fault' not in proc.log(), \
            proc.log()[-3000:]
        assert proc.alive()


def test_the_callback_takes_serialized_commands_and_refuses_an_oversized_one_by_size():
    # For a raw=True subscription (the serialized bytes: an oversized message is refused
    # before rclpy converts 10^5 names into Python strings, 18 ms each, 1 ms as bytes); in
    # process, with the I/O thread and the simulated backend, not started
    from fivebar_daq.daq_node import HardwareNode, simulated_backend
    from rclpy.parameter import Parameter
    testing.setup_test_domain()
    context = rclpy.Context()
    rclpy.init(context=context)
    node = HardwareNode(simulated_backend(), context=context,
                        parameter_overrides=[Parameter('io_process', value=False)])
    try:
        assert node.trigger_configure() is not None and node.core is not None
        node._on_effort_command(serialize_message(_command((0.02, -0.01))))
        assert node.core.slot.get().torque.tolist() == [0.02, -0.01]
        node._on_effort_command(_oversized())
        assert node.core.slot.get().torque is None and node.core.slot.rejected == 1
        node._on_effort_command(_command((0.01, 0.01)))  # a message object still works
        assert node.core.slot.get().torque.tolist() == [0.01, 0.01]
    finally:
        node.trigger_cleanup()
        node.destroy_node()
        rclpy.shutdown(context=context)
        gc.collect()
