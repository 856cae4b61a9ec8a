"""
The in-process haptic loop (haptic_loop_node) on the simulated device at 1 kHz.

haptic_loop_node (fake_hardware_node + pid_controller_node in one process, the law in the
DAQ's loop process: io_process true, the default; the last test runs the I/O thread path) runs
as a process from its installed executable, alone: no kinematics_node (the
controller solves Cartesian targets itself); this process is the user and the hand. The tests
of the module share one graph and run in order; the signal tests start their own loop.

Rates are checked loosely (> 800 Hz for a 1 kHz loop): a functional check that the loop runs at
about 1 kHz, not a timing assertion (bench/bench_haptic_loop.py measures the timing).
"""

import math
import signal
import time

from diagnostic_msgs.msg import DiagnosticArray
from fivebar_controller.loop_law import LAW_NAME
from fivebar_daq.daq_node import OUTPUTS_SAFE
from fivebar_daq.hardware import HardwareInterface
from fivebar_daq.io_loop import IoCore
from fivebar_testing import harness as testing
from fivebar_kinematics.kinematics import FiveBarKinematics
from fivebar_kinematics.rig import JOINT_NAMES, THESIS_STEP_TARGET
from fivebar_msgs.msg import ControllerState
from geometry_msgs.msg import PointStamped, WrenchStamped
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState
import numpy as np
import pytest
from rcl_interfaces.srv import SetParameters, SetParametersAtomically
import rclpy
from rclpy.parameter import Parameter
from rclpy.qos import QoSDurabilityPolicy, QoSProfile, QoSReliabilityPolicy
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

RATE = 1000.0
PARAMS = {'rate_hz': RATE, 'control_rate_hz': RATE, 'passivity.delay_samples': 0}
NODE = 'pid_controller_node'
KIN = FiveBarKinematics()
COMMAND_QOS = QoSProfile(depth=10, reliability=QoSReliabilityPolicy.RELIABLE,
                         durability=QoSDurabilityPolicy.VOLATILE)
#: A floor wall at 1 kHz in-process: K = 100 N/m fits the passivity bound with
#: delay_samples 0 (it is refused with delay_samples 1, the cross-process assumption).
WALL = {'wall.normal': [0.0, 1.0], 'wall.offset': 0.17, 'wall.stiffness': 100.0,
        'wall.damping': 0.02}
PUSH = 0.4  # N: F/K = 4 mm


def key(msg):
    """Return a message's header stamp as (sec, nanosec)."""
    return (msg.header.stamp.sec, msg.header.stamp.nanosec)


def seconds(msg):
    """Return a message's header stamp in s."""
    return msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec


def ee(state):
    """Return the end-effector position of a controller state (m)."""
    return np.array((state.end_effector.x, state.end_effector.y))


class Probe:
    """The user and the hand: recordings of the topics, publishers and parameter clients."""

    def __init__(self, name='haptic_loop_probe'):
        self.node = rclpy.create_node(name)
        self.states, self.joints, self.diagnostics = [], [], []
        self.node.create_subscription(ControllerState, '/fivebar/controller_state',
                                      self.states.append, 100)
        self.node.create_subscription(JointState, '/joint_states', self.joints.append, 100)
        self.node.create_subscription(DiagnosticArray, '/diagnostics',
                                      self.diagnostics.append, 10)
        self.target_pub = self.node.create_publisher(PointStamped, '/fivebar/target',
                                                     COMMAND_QOS)
        self.joint_target_pub = self.node.create_publisher(JointState, '/fivebar/target_joints',
                                                           COMMAND_QOS)
        self.hand_pub = self.node.create_publisher(WrenchStamped, '/fivebar/external_force', 10)
        self.set_client = self.node.create_client(SetParameters, f'/{NODE}/set_parameters')
        self.atomic_client = self.node.create_client(SetParametersAtomically,
                                                     f'/{NODE}/set_parameters_atomically')
        self.change_state = self.node.create_client(ChangeState, f'/{NODE}/change_state')
        self.estop_client = self.node.create_client(Trigger, '/fivebar/estop')
        self.reset_client = self.node.create_client(Trigger, '/fivebar/reset')

    def spin(self, duration):
        end = time.monotonic() + duration
        while time.monotonic() < end:
            rclpy.spin_once(self.node, timeout_sec=0.005)

    def spin_until(self, predicate, timeout):
        return testing.spin_until(self.node, predicate, timeout, interval=0.005)

    def set(self, **values):
        """Set parameters one by one (names with '__' for '.'); return the results."""
        request = SetParameters.Request()
        request.parameters = [Parameter(name.replace('__', '.'), value=value)
                              .to_parameter_msg() for name, value in values.items()]
        return testing.call_service(self.node, self.set_client, request, timeout=10.0).results

    def set_atomically(self, values):
        """Set a dict of parameters at once; return the result."""
        request = SetParametersAtomically.Request()
        request.parameters = [Parameter(name, value=value).to_parameter_msg()
                              for name, value in values.items()]
        return testing.call_service(self.node, self.atomic_client, request,
                                    timeout=10.0).result

    def trigger(self, client):
        return testing.call_service(self.node, client, Trigger.Request(), timeout=10.0)

    def transition(self, transition_id):
        """Ask the in-process controller for a lifecycle transition; return the success."""
        request = ChangeState.Request()
        request.transition.id = transition_id
        return testing.call_service(self.node, self.change_state, request,
                                    timeout=10.0).success

    def publish_target(self, x, y):
        msg = PointStamped()
        msg.header.frame_id = 'fivebar_base'
        msg.point.x, msg.point.y = float(x), float(y)
        self.target_pub.publish(msg)

    def target_joints(self, theta):
        msg = JointState()
        msg.name = list(JOINT_NAMES)
        msg.position = [float(v) for v in theta]
        self.joint_target_pub.publish(msg)

    def hand(self, fx, fy):
        msg = WrenchStamped()
        msg.header.frame_id = 'fivebar_base'
        msg.wrench.force.x, msg.wrench.force.y = float(fx), float(fy)
        for _ in range(3):
            self.hand_pub.publish(msg)
            self.spin(0.01)

    def hardware_count(self):
        """Return how many /diagnostics messages of the hardware node arrived."""
        return sum(1 for m in self.diagnostics for d in m.status if d.name.endswith('I/O loop'))

    def last_diagnostics(self):
        """Return the key/values of the hardware node's newest /diagnostics status."""
        hardware = [d for m in self.diagnostics for d in m.status if d.name.endswith('I/O loop')]
        return {kv.key: kv.value for kv in hardware[-1].values}

    def now(self):
        """Return the current ROS time (s): samples taken from here on are stamped later."""
        return self.node.get_clock().now().nanoseconds * 1e-9

    def window(self, duration, since=None):
        """
        Record for ``duration`` s; return (joint states, controller states) stamped after.

        ``since`` (s, default: now): a subscriber behind a 1 kHz stream still takes older
        samples from its queue for a while; only those stamped after ``since`` count.
        """
        since = self.now() if since is None else since
        j0, s0 = len(self.joints), len(self.states)
        self.spin(duration)
        return ([m for m in self.joints[j0:] if seconds(m) > since],
                [m for m in self.states[s0:] if seconds(m) > since])


# ----------------------------------------------------------------------------- IoCore hook
class RecordingHardware(HardwareInterface):
    """A backend that returns fixed positions and records the volts written."""

    def __init__(self):
        super().__init__()
        self.positions = np.array([1.0, 2.0])
        self.volt_writes = []

    def _open_io(self):
        pass

    def _start_io(self):
        pass

    def _read_positions(self):
        return self.positions.copy()

    def _write_volts(self, volts):
        self.volt_writes.append(np.array(volts, dtype=float))

    def _write_enable(self, on):
        pass

    def _close_io(self):
        return True


class Clock:
    """A manually advanced clock (s)."""

    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


def hooked_core(controller):
    hw = RecordingHardware()
    hw.configure()
    clock = Clock()
    core = IoCore(hw, clock=clock, command_timeout=0.05)
    core.set_controller(controller)
    core.activate()
    return hw, clock, core


def test_controller_answers_the_sample_of_the_same_cycle():
    seen = []

    def law(sample):
        seen.append(sample.position.copy())
        return 0.01 * sample.position

    hw, clock, core = hooked_core(law)
    sample = core.cycle()
    np.testing.assert_array_equal(seen[-1], hw.positions)
    np.testing.assert_allclose(sample.effort, [0.01, 0.02], atol=1e-12)  # same cycle
    hw.positions = np.array([-3.0, 0.5])
    clock.t += 1.0  # far beyond the command timeout: each answer is a fresh command
    np.testing.assert_allclose(core.cycle().effort, [-0.03, 0.005], atol=1e-12)
    assert core.controller_answers == 2 and core.controller_errors == 0
    assert core.watchdog.trips == 0 and core.compute.summary()['samples'] == 2
    # The limit, and the e-stop, apply to it as to any command.
    hw.positions = np.array([100.0, -100.0])
    np.testing.assert_allclose(core.cycle().effort, [core.torque_limit, -core.torque_limit])
    core.estop()
    assert np.all(core.cycle().effort == 0.0)


@pytest.mark.parametrize('bad', ['raise', [math.nan, 0.0], [0.01], 'text'])
def test_controller_failure_zeroes_like_a_rejected_command(bad):
    answer = {'value': [0.01, 0.01]}

    def law(sample):
        if answer['value'] == 'raise':
            raise RuntimeError('law failed')
        return answer['value']

    hw, clock, core = hooked_core(law)
    assert np.all(core.cycle().effort != 0.0)
    answer['value'] = bad
    assert np.all(core.cycle().effort == 0.0)
    assert core.controller_errors == 1 and core.controller_error
    assert core.slot.rejected == 1
    answer['value'] = [0.02, 0.02]
    np.testing.assert_allclose(core.cycle().effort, [0.02, 0.02])


def test_controller_none_lets_the_watchdog_age_the_last_answer():
    answer = {'value': [0.01, 0.01]}
    hw, clock, core = hooked_core(lambda sample: answer['value'])
    core.cycle()
    answer['value'] = None
    clock.t += 0.01
    np.testing.assert_allclose(core.cycle().effort, [0.01, 0.01])  # still fresh
    clock.t += 0.1
    assert np.all(core.cycle().effort == 0.0) and core.watchdog.tripped
    core.set_controller(None)
    assert core.controller is None
    core.submit(['theta1', 'theta2'], [0.03, 0.0])  # the topic path is unchanged
    np.testing.assert_allclose(core.cycle().effort, [0.03, 0.0])


# ----------------------------------------------------------------------------- the live loop
def drive(probe, point=(0.02, 0.12), timeout=20.0):
    """Publish a Cartesian target until the applied effort is non-zero; return whether."""
    def driving():
        return bool(probe.joints) and any(abs(v) > 1e-4 for v in probe.joints[-1].effort)
    deadline = time.monotonic() + timeout
    while not driving() and time.monotonic() < deadline:
        probe.publish_target(*point)  # (re)published: a new graph may not be matched yet
        probe.spin_until(driving, 0.5)
    return driving()


def start_loop(proc, params=None):
    """Start haptic_loop_node with the 1 kHz parameters (plus ``params``)."""
    return proc.start('fivebar_controller', 'haptic_loop_node', params={**PARAMS,
                                                                        **(params or {})})


@pytest.fixture(scope='module')
def graph():
    with testing.node_graph(
            [start_loop],
            Probe, lambda p: (len(p.states) > 100 and len(p.joints) > 100
                              and p.set_client.service_is_ready()),
            before_close=lambda p: p.hand(0.0, 0.0)) as graph:
        yield graph


def _error_mm(state):
    return 1000.0 * math.hypot(state.cartesian_error.x, state.cartesian_error.y)


def test_thesis_step_settles_at_1khz_with_no_kinematics_node_running(graph):
    """The thesis step as a Cartesian target: the controller's own IK, no service."""
    probe, procs = graph
    target = THESIS_STEP_TARGET
    assert all(v == 0.0 for s in probe.states[-50:] for v in s.torque)  # no target yet
    assert 'kinematics_node' not in probe.node.get_node_names()
    services = [name for name, _ in probe.node.get_service_names_and_types()]
    assert not any(name.endswith('inverse_kinematics') for name in services), services

    def accepted():
        return bool(probe.states) and abs(probe.states[-1].target.y - target[1]) < 1e-9

    # Re-publish until the controller shows the target (a new subscription may not be
    # matched yet).
    assert testing.republish_until(probe.node, lambda: probe.publish_target(*target),
                                   accepted, 15), procs[0].log()
    np.testing.assert_allclose(probe.states[-1].desired, KIN.inverse(target), atol=1e-9)

    def settled():
        recent = probe.states[-1000:]  # about one second at 1 kHz
        return len(recent) == 1000 and max(_error_mm(s) for s in recent) < 0.5

    assert probe.spin_until(settled, timeout=40), (
        f'error now {_error_mm(probe.states[-1]):.3f} mm\n{procs[0].log()[-2000:]}')


def check_answers(before, after, cycles):
    """Check from two /diagnostics that the law answered every cycle between them."""
    if after.get('io') == 'process':
        # The law in the loop process: the loop ran it in every cycle; no law error, and the
        # watchdog never saw the law's answers stop (it trips after command_timeout without
        # one); the node drained every record (none lost before /joint_states).
        assert after['law'] == LAW_NAME and after['law_errors'] == '0', after
        assert after['watchdog_trips'] == before['watchdog_trips'], (before, after)
        assert after['records_lost'] == before['records_lost'], (before, after)
        assert float(after['law_compute_p50_us']) > 0.0
        print(f'law in the loop: compute p50/p99/max {after["law_compute_p50_us"]}/'
              f'{after["law_compute_p99_us"]}/{after["law_compute_max_us"]} us, '
              f'{after["rate_hz_achieved"]} Hz, overruns {after["overruns"]}')
        return
    # The loop's own account (the DAQ's cycles vs the controller's answers, counted in the
    # I/O thread): every sample got a torque, at about 1 kHz, with no controller error.
    answers = int(after['controller_answers']) - int(before['controller_answers'])
    # (/diagnostics reads the two counters while the loop runs: each may be one cycle ahead)
    # The two counters are read a few cycles apart; a drop would show as hundreds.
    assert abs(answers - cycles) <= 5, (cycles, answers)
    assert after['controller'] == 'in-process' and after['controller_errors'] == '0'
    assert float(after['controller_compute_p50_us']) > 0.0


def test_every_joint_state_is_answered_in_the_same_cycle_at_about_1khz(graph):
    probe, _ = graph
    probe.publish_target(THESIS_STEP_TARGET[0] + 0.004, THESIS_STEP_TARGET[1])  # some torque
    count = probe.hardware_count()
    assert probe.spin_until(lambda: probe.hardware_count() > count, 5)
    before = probe.last_diagnostics()
    joints, states = probe.window(2.5)
    count = probe.hardware_count()
    assert probe.spin_until(lambda: probe.hardware_count() > count, 5)
    after = probe.last_diagnostics()
    cycles = int(after['cycles']) - int(before['cycles'])
    assert cycles > 1500, cycles
    assert float(after['rate_hz_achieved']) > 800.0, after['rate_hz_achieved']
    check_answers(before, after, cycles)
    # What this subscriber received: one Python process taking 2 x 1 kHz on a 2-core machine
    # shared with the loop loses messages of its own (the publishers keep the last 10), so
    # only the pairs it saw are compared (bench/bench_haptic_loop.py reports the shares).
    by_stamp = {key(s): s for s in states}
    pairs = [(js, by_stamp[key(js)]) for js in joints if key(js) in by_stamp]
    assert len(pairs) > 20, (len(pairs), len(joints), len(states))
    moving = 0
    for js, state in pairs:
        # zero delay: the torque applied in the cycle of stamp k is the law's answer to k
        np.testing.assert_allclose(js.effort, np.clip(state.torque, -0.1, 0.1), rtol=1e-9,
                                   atol=1e-15)
        np.testing.assert_allclose(state.measured, js.position, atol=0, rtol=0)
        moving += max(abs(v) for v in state.torque) > 1e-5
    assert moving > 0.5 * len(pairs)


def test_runtime_gain_change_takes_effect_and_bad_value_is_refused(graph):
    probe, _ = graph
    refused = probe.set(kp=-1.0)[0]
    assert not refused.successful and refused.reason
    refused = probe.set(state_decimation=0)[0]
    assert not refused.successful and 'state_decimation' in refused.reason
    results = probe.set(kp=0.2, ki=0.0, kd=0.02)
    assert all(r.successful for r in results)
    probe.publish_target(THESIS_STEP_TARGET[0] + 0.005, THESIS_STEP_TARGET[1])
    _, states = probe.window(1.5)
    checked = 0
    for state in states[-300:]:
        if any(state.saturated):
            continue
        law = 0.2 * np.array(state.error) + 0.02 * np.array(state.derivative)
        np.testing.assert_allclose(state.torque, law, rtol=1e-9, atol=1e-12)
        checked += 1
    assert checked > 100
    assert all(r.successful for r in probe.set(kp=0.06, ki=0.04, kd=0.01))


def test_estop_zeroes_the_output_and_reset_resumes(graph):
    probe, _ = graph
    assert drive(probe)
    assert probe.trigger(probe.estop_client).success
    joints, states = probe.window(1.0)
    assert len(joints) > 20  # a loaded probe takes only a part of the 1 kHz stream
    assert all(v == 0.0 for m in joints for v in m.effort)
    assert any(abs(v) > 1e-4 for s in states for v in s.torque)  # the law still asks
    assert probe.trigger(probe.reset_client).success
    assert probe.spin_until(lambda: any(abs(v) > 1e-4 for v in probe.joints[-1].effort), 10)


def test_estop_holds_the_integral_of_the_law_in_the_loop(graph):
    """Issue #12: the node sees the records' flags and holds the law's integral (hold)."""
    probe, procs = graph
    assert probe.trigger(probe.reset_client).success
    assert drive(probe, point=(0.0, 0.13)), procs[0].log()[-2000:]

    def carried():
        return bool(probe.states) and abs(probe.states[-1].target.x - 0.03) < 1e-9

    assert testing.republish_until(probe.node, lambda: probe.publish_target(0.03, 0.10),
                                   carried, 10)  # a new target: an error while it moves
    assert probe.trigger(probe.estop_client).success
    try:
        since = probe.now()
        joints, states = probe.window(1.0, since=since + 0.05)  # after the node saw the flags
        # (a loaded probe takes a part of the 1 kHz stream)
        assert len(states) > 20
        assert all(v == 0.0 for m in joints for v in m.effort)
        error = max(abs(v) for s in states for v in s.error)
        assert error > 0.01  # rad: the law asks for torque all along
        first, last = np.array(states[0].integral), np.array(states[-1].integral)
        # held: float32 in the record, nothing of the 0.95 s (before: 0.95 s x error)
        np.testing.assert_allclose(last, first, rtol=1e-6, atol=1e-9)
        assert any('integral held' in d.message for m in probe.diagnostics for d in m.status
                   if d.name == f'{NODE}: control')
    finally:
        assert probe.trigger(probe.reset_client).success
    assert probe.spin_until(lambda: any(abs(v) > 1e-4 for v in probe.joints[-1].effort), 10)


def test_deactivated_controller_leaves_the_output_to_the_daq_and_resumes(graph):
    probe, procs = graph
    assert drive(probe)
    assert probe.transition(Transition.TRANSITION_DEACTIVATE)
    done = probe.now()
    # one zero answer, then none: the DAQ's watchdog (command_timeout 0.05 s) keeps it at zero
    count = probe.hardware_count()
    assert probe.spin_until(lambda: probe.hardware_count() > count + 1, 10)
    first = probe.last_diagnostics()
    count = probe.hardware_count()
    assert probe.spin_until(lambda: probe.hardware_count() > count, 5)
    second = probe.last_diagnostics()
    assert int(second['cycles']) > int(first['cycles']) + 500
    if second.get('io') == 'process':
        # the law answers nothing: the loop's watchdog holds the output at zero
        assert second['watchdog_tripped'] == 'true' and second['law_errors'] == '0', second
    else:
        assert second['controller_answers'] == first['controller_answers']  # no more answers
    joints = [m for m in probe.joints if seconds(m) > done + 0.1]
    assert len(joints) > 20 and all(v == 0.0 for m in joints for v in m.effort)
    assert not [s for s in probe.states if seconds(s) > done]  # no controller_state either
    assert probe.transition(Transition.TRANSITION_ACTIVATE)
    assert drive(probe), procs[0].log()[-2000:]  # from scratch: the target is published again


def test_wall_at_1khz_penetration_is_force_over_stiffness(graph):
    probe, procs = graph
    # The cross-process assumption (one period of delay) does not allow this wall at 1 kHz.
    refused = probe.set_atomically({**WALL, 'passivity.delay_samples': 1})
    assert not refused.successful and 'passivity' in refused.reason
    point = np.array([0.04, WALL['wall.offset'] + 0.003])
    theta = KIN.inverse(point)
    for _ in range(10):
        probe.target_joints(theta)
        probe.spin(0.1)
        if np.allclose(probe.states[-1].desired, theta, atol=1e-12):
            break
    assert probe.spin_until(lambda: np.hypot(*(ee(probe.states[-1]) - point)) < 1.5e-3, 15)
    result = probe.set_atomically({**WALL, 'wall.enabled': True, 'mode': 'force'})
    assert result.successful, result.reason
    probe.hand(0.0, -PUSH)
    probe.spin(4.0)
    _, states = probe.window(2.0, since=probe.now() - 0.2)
    states = [s for s in states if s.mode == 'force']
    assert len(states) > 50  # of 2000: a loaded probe takes a part of the 1 kHz stream
    penetration = np.array([s.wall_penetration for s in states])
    expected = PUSH / WALL['wall.stiffness']
    print(f'wall at 1 kHz: mean penetration {np.mean(penetration) * 1e3:.3f} mm, F/K '
          f'{expected * 1e3:.1f} mm, peak-to-peak {np.ptp(penetration) * 1e3:.3f} mm')
    assert np.mean(penetration) == pytest.approx(expected, rel=0.10)
    assert np.ptp(penetration) < 0.2 * expected  # settled, no sustained oscillation
    probe.hand(0.0, 0.0)
    assert probe.set_atomically({'wall.enabled': False, 'mode': 'position'}).successful


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM])
def test_signal_leaves_outputs_safe_and_last_effort_zero(graph, sig):
    probe, procs = graph
    assert drive(probe), procs[0].log()[-2000:]  # the loop is driving when the signal comes
    proc = procs[0]
    code = proc.stop(sig=sig, timeout=10)
    probe.spin(0.5)
    log = proc.log()
    assert code == 0 and not proc.killed, log[-2000:]
    assert f'{signal.Signals(sig).name} received' in log
    assert log.strip().splitlines()[-1].endswith(OUTPUTS_SAFE), log[-1500:]
    assert all(v == 0.0 for v in probe.joints[-1].effort), probe.joints[-1].effort
    # A fresh loop for what follows (the fixture stops it).
    procs[0] = start_loop(testing.NodeProcess())
    count = len(probe.joints)
    assert probe.spin_until(lambda: len(probe.joints) > count + 100, 30), procs[0].log()


def test_io_thread_path_without_the_loop_process(graph):
    """io_process false: the law in the DAQ node's I/O thread, as before the loop process."""
    probe, procs = graph
    assert procs[0].stop(sig=signal.SIGINT, timeout=10) == 0
    procs[0] = start_loop(testing.NodeProcess(), {'io_process': False})
    count = len(probe.joints)
    assert probe.spin_until(lambda: len(probe.joints) > count + 100, 30), procs[0].log()
    assert drive(probe), procs[0].log()[-2000:]
    count = probe.hardware_count()
    assert probe.spin_until(lambda: probe.hardware_count() > count, 5)
    before = probe.last_diagnostics()
    probe.window(2.0)
    count = probe.hardware_count()
    assert probe.spin_until(lambda: probe.hardware_count() > count, 5)
    after = probe.last_diagnostics()
    assert 'io' not in after or after['io'] != 'process', after
    check_answers(before, after, int(after['cycles']) - int(before['cycles']))
    assert 'runs in the I/O thread' in procs[0].log()
    code = procs[0].stop(sig=signal.SIGTERM, timeout=10)
    log = procs[0].log()
    assert code == 0 and log.strip().splitlines()[-1].endswith(OUTPUTS_SAFE), log[-1500:]
    procs[0] = start_loop(testing.NodeProcess())  # the fixture stops it
