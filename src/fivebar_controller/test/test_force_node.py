"""
Force control and haptic rendering on the live graph, with the simulated hand (issue 6, C).

fake_hardware_node (200 Hz) and force_controller_node run as processes from their installed
executables; this process is the user and the hand: it sets the controller's parameters
through its parameter services, publishes ``/fivebar/force_command``, ``/fivebar/target_joints``
and ``/fivebar/external_force`` (a constant force the simulated plant applies at the
end-effector) and records ``/fivebar/controller_state``, ``/joint_states`` and
``/fivebar/effort_command``. The tests share one graph and run in order (each one leaves the
hand at zero and its effects off).

Sizes: the torque limit (0.1 N·m) caps the force at about 1 N, and the passivity bound at
200 Hz keeps the stiffness at about ten newtons per metre, so the penetrations are centimetres.
"""

import math
import time

from fivebar_controller.params import HAPTIC_SPEC
from fivebar_dynamics.plant import PlantParams
from fivebar_parameters.spec import plain
from fivebar_testing import harness as testing
from fivebar_kinematics.kinematics import FiveBarKinematics
from fivebar_kinematics.rig import JOINT_NAMES, TORQUE_LIMIT
from fivebar_msgs.msg import ControllerState
from geometry_msgs.msg import WrenchStamped
import numpy as np
import pytest
from rcl_interfaces.srv import GetParameters, SetParameters, SetParametersAtomically
import rclpy
from rclpy.parameter import Parameter, parameter_value_to_python
from rclpy.qos import QoSDurabilityPolicy, QoSProfile, QoSReliabilityPolicy
from sensor_msgs.msg import JointState

NODE = 'force_controller_node'
KIN = FiveBarKinematics()
THRESHOLD = KIN.geometry.singularity_threshold
COMMAND_QOS = QoSProfile(depth=10, reliability=QoSReliabilityPolicy.RELIABLE,
                         durability=QoSDurabilityPolicy.VOLATILE)
#: The fake hardware clamps at its own torque_limit (0.1 N·m), the controller at TORQUE_LIMIT.
HARDWARE_TORQUE_LIMIT = 0.1
#: A floor wall (free space above y = 0.17 m) inside the passivity bound at 200 Hz: the node
#: takes b = 0.107 N·s/m for it, which allows K up to 15.7 N/m with B = 0.02 N·s/m.
WALL = {'wall.normal': [0.0, 1.0], 'wall.offset': 0.17, 'wall.stiffness': 10.0,
        'wall.damping': 0.02}
PUSH = 0.35  # N, the hand's push into the wall: F/K = 35 mm
SPRING = {'spring.anchor': [0.04, 0.16], 'spring.stiffness': 4.0, 'spring.damping': 0.01}
SPRING_PUSH = 0.15  # N
#: How often the probe re-sends a force command it keeps (s; the timeout is 0.5 s).
KEEP_S = 0.1


def stamp_ns(msg):
    """Return a message's header stamp in ns."""
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def seconds(msg):
    """Return a message's header stamp in s."""
    return stamp_ns(msg) * 1e-9


class Probe:
    """The user and the hand: parameter clients, publishers, and recordings of the topics."""

    def __init__(self):
        self.node = rclpy.create_node('force_node_probe')
        self.states, self.joints, self.efforts = [], [], []
        self.node.create_subscription(ControllerState, '/fivebar/controller_state',
                                      self.states.append, 200)
        self.node.create_subscription(JointState, '/joint_states', self.joints.append, 200)
        self.node.create_subscription(JointState, '/fivebar/effort_command',
                                      self.efforts.append, 200)
        self.hand_pub = self.node.create_publisher(WrenchStamped, '/fivebar/external_force', 10)
        self.force_pub = self.node.create_publisher(WrenchStamped, '/fivebar/force_command',
                                                    COMMAND_QOS)
        self.target_pub = self.node.create_publisher(JointState, '/fivebar/target_joints',
                                                     COMMAND_QOS)
        self.set_client = self.node.create_client(SetParameters, f'/{NODE}/set_parameters')
        self.atomic_client = self.node.create_client(SetParametersAtomically,
                                                     f'/{NODE}/set_parameters_atomically')
        self.get_client = self.node.create_client(GetParameters, f'/{NODE}/get_parameters')
        self._force = None  # the force command kept alive (force_command)
        self._force_next = 0.0

    # -- time ------------------------------------------------------------------------------
    def spin(self, seconds):
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            rclpy.spin_once(self.node, timeout_sec=0.01)
            self._keep_force()

    def spin_until(self, predicate, timeout):
        def kept():
            self._keep_force()
            return predicate()
        return testing.spin_until(self.node, kept, timeout, interval=0.01)

    def mark(self):
        """Return the current lengths of the recordings (to slice what comes after)."""
        self.spin(0.0)
        return len(self.states), len(self.joints), len(self.efforts)

    # -- parameters ------------------------------------------------------------------------
    def set(self, **values):
        """Set parameters one by one (names with '__' for '.'); return the results."""
        request = SetParameters.Request()
        request.parameters = [Parameter(name.replace('__', '.'), value=value)
                              .to_parameter_msg() for name, value in values.items()]
        return testing.call_service(self.node, self.set_client, request, timeout=10.0).results

    def set_atomically(self, values):
        """Set a dict of parameters all at once; return the single result."""
        request = SetParametersAtomically.Request()
        request.parameters = [Parameter(name, value=value).to_parameter_msg()
                              for name, value in values.items()]
        return testing.call_service(self.node, self.atomic_client, request,
                                    timeout=10.0).result

    def get(self, *names):
        """Return the parameters' values (plain Python) in order."""
        request = GetParameters.Request()
        request.names = list(names)
        response = testing.call_service(self.node, self.get_client, request, timeout=10.0)
        return [plain(parameter_value_to_python(v)) for v in response.values]

    # -- commands --------------------------------------------------------------------------
    @staticmethod
    def _wrench(fx, fy):
        msg = WrenchStamped()
        msg.header.frame_id = 'fivebar_base'
        msg.wrench.force.x, msg.wrench.force.y = float(fx), float(fy)
        return msg

    def hand(self, fx, fy):
        """Make the simulated hand push with (fx, fy) N (published a few times: reliable)."""
        for _ in range(3):
            self.hand_pub.publish(self._wrench(fx, fy))
            self.spin(0.01)

    def force_command(self, fx, fy, keep=True):
        """
        Publish the force command (N, base frame); ``keep``: re-send it while spinning.

        A force command expires after the controller's force_command_timeout (0.5 s, #12): a
        user who wants a force held streams it, as this probe does every KEEP_S while it
        spins, until a zero command (or one with ``keep`` False).
        """
        self.force_pub.publish(self._wrench(fx, fy))
        self._force = (fx, fy) if keep and (fx != 0.0 or fy != 0.0) else None
        self._force_next = time.monotonic() + KEEP_S

    def _keep_force(self):
        if self._force is not None and time.monotonic() >= self._force_next:
            self.force_pub.publish(self._wrench(*self._force))
            self._force_next = time.monotonic() + KEEP_S

    def target_joints(self, theta):
        msg = JointState()
        msg.name = list(JOINT_NAMES)
        msg.position = [float(v) for v in theta]
        self.target_pub.publish(msg)


def ee(state):
    """Return the end-effector position of a controller state (m)."""
    return np.array((state.end_effector.x, state.end_effector.y))


def rendered(state):
    """Return the rendered force of a controller state (N)."""
    return np.array((state.force_rendered.x, state.force_rendered.y))


def max_step(efforts):
    """Return the largest |Δτ| between successive effort commands (N·m)."""
    torque = np.array([m.effort for m in efforts])
    return float(np.max(np.abs(np.diff(torque, axis=0)))) if len(torque) > 1 else 0.0


@pytest.fixture(scope='module')
def graph():
    with testing.node_graph(
            [('fivebar_daq', 'fake_hardware_node', {'rate_hz': 200.0}),
             ('fivebar_controller', 'force_controller_node')],
            Probe, lambda p: (len(p.states) > 20 and len(p.joints) > 20
                              and p.set_client.service_is_ready()),
            before_close=lambda p: p.hand(0.0, 0.0)) as graph:
        yield graph


@pytest.fixture(autouse=True)
def _no_force_left_over(request):
    """After each test (also a failed one): no force command, no hand, for the next test."""
    yield
    if 'graph' in request.fixturenames:
        probe, _ = request.getfixturevalue('graph')
        probe.force_command(0.0, 0.0)
        probe.hand(0.0, 0.0)
        probe.spin(0.2)


def settle_at(probe, point, timeout=10.0, tol=1.5e-3):
    """Hold a point in position mode (joint target from IK) until the end-effector is there."""
    theta = KIN.inverse(point)
    assert probe.set(mode='position')[0].successful

    def there():
        recent = probe.states[-20:]
        return bool(recent) and all(s.mode == 'position' and np.hypot(*(ee(s) - point)) < tol
                                    for s in recent)
    for _ in range(10):  # (re)publish until the controller shows the target
        probe.target_joints(theta)
        probe.spin(0.1)
        if np.allclose(probe.states[-1].desired, theta, atol=1e-12):
            break
    ok = probe.spin_until(there, timeout)
    if not ok:
        print('settle_at failed: at', ee(probe.states[-1]), 'target', point, 'theta',
              np.degrees(probe.states[-1].measured), np.degrees(theta),
              'torque', probe.states[-1].torque)
    return ok


# ----------------------------------------------------------------------------- tests
def test_starts_in_force_mode_transparent_with_the_defaults(graph):
    probe, _ = graph
    probe.spin(0.3)
    recent = probe.states[-20:]
    assert all(s.mode == 'force' for s in recent)
    assert all(v == 0.0 for s in recent for v in s.torque)
    names = ['wall.stiffness', 'wall.damping', 'spring.stiffness', 'control_rate_hz']
    assert probe.get(*names) == [HAPTIC_SPEC[n].default for n in names]


def test_out_of_bound_wall_and_bad_values_are_refused_and_change_nothing(graph):
    probe, procs = graph
    before = probe.get('wall.stiffness', 'wall.damping', 'wall.enabled', 'wall.normal')
    result = probe.set(wall__stiffness=200.0)[0]
    assert not result.successful
    assert 'passivity bound' in result.reason and 'largest passive stiffness' in result.reason
    # Atomically: switching a too-stiff wall on is refused as a whole.
    result = probe.set_atomically({'wall.enabled': True, 'wall.stiffness': 60.0})
    assert not result.successful and 'passivity' in result.reason
    for name, value in (('wall.normal', [0.0, 0.0]), ('wall.damping', -0.1),
                        ('compensation.friction', 1.5), ('singularity_policy', 'ignore'),
                        ('control_rate_hz', 0.0), ('plant.viscous_friction', [0.1, 0.1])):
        result = probe.set_atomically({name: value})
        assert not result.successful and result.reason, name
    # Friction compensation removes the damping the default wall relies on.
    result = probe.set(compensation__friction=1.0)[0]
    assert not result.successful and 'compensation.friction' in result.reason
    # A slower loop than the one checked is refused too (the wall no longer fits at 20 Hz).
    result = probe.set(control_rate_hz=20.0)[0]
    assert not result.successful and 'control_rate_hz = 20 Hz' in result.reason
    assert probe.get('wall.stiffness', 'wall.damping', 'wall.enabled', 'wall.normal') == before
    assert 'parameter change refused' in procs[1].log()
    # The bound scales with the rate, but the check may not assume a faster loop than the
    # DAQ's (#12): the pair that would pass at 1 kHz is refused on this 200 Hz graph.
    assert probe.spin_until(lambda: len(probe.states) > 300, 20)  # the rate is measured
    refused = probe.set_atomically({'control_rate_hz': 1000.0, 'wall.stiffness': 60.0})
    assert not refused.successful and 'measured joint-state rate' in refused.reason
    assert probe.get('control_rate_hz', 'wall.stiffness') == [200.0, before[0]]
    back = probe.set_atomically({'wall.stiffness': before[0], 'control_rate_hz': 200.0})
    assert back.successful, back.reason


def test_force_command_maps_through_the_jacobian_and_nan_gives_zero_torque(graph):
    probe, _ = graph
    force = (0.3, 0.2)
    probe.hand(-force[0], -force[1])  # the hand holds the device still against the command
    probe.force_command(*force)
    assert probe.spin_until(lambda: probe.states[-1].force_commanded.x == force[0], 5)
    probe.spin(0.3)
    checked = 0
    for state in probe.states[-30:]:
        expected = KIN.joint_torque(np.array(state.measured), force)
        np.testing.assert_allclose(state.torque, expected, rtol=1e-9, atol=1e-12)
        checked += abs(expected).max() > 1e-3
    assert checked == 30
    for bad in (math.nan, math.inf):
        probe.force_command(bad, 0.1)
        probe.hand(0.0, 0.0)  # nothing to hold against any more
        assert probe.spin_until(lambda: probe.states[-1].force_commanded.x == 0.0, 5)
        # the next 10 states and effort commands (counted, not a duration: a loaded
        # controller answers fewer joint states per second)
        first, effort = len(probe.states), len(probe.efforts)
        assert probe.spin_until(lambda: len(probe.states) >= first + 10
                                and len(probe.efforts) >= effort + 10, 5)
        assert all(v == 0.0 for s in probe.states[first:first + 10] for v in s.torque)
        assert all(v == 0.0 for m in probe.efforts[effort:effort + 10] for v in m.effort)
        probe.hand(-force[0], -force[1])
        probe.force_command(*force)
        assert probe.spin_until(lambda: probe.states[-1].force_commanded.x == force[0], 5)
    probe.force_command(0.0, 0.0)
    probe.hand(0.0, 0.0)
    probe.spin(0.2)


def _switch_window(probe, start, mode, samples=25):
    """Return the torques from the last sample before a switch to ``mode`` on (N·m)."""
    states = probe.states[start - 20:]
    first = next(i for i, s in enumerate(states) if s.mode == mode)
    assert first > 0 and states[first - 1].mode != mode, 'no sample before the switch'
    return states[first - 1:first + samples], np.array(
        [s.torque for s in states[first - 1:first + samples]])


def _wait_switched(probe, start, mode, samples=25, timeout=10.0):
    """
    Spin until ``samples`` states in ``mode`` arrived after ``start`` (the switch window).

    A fixed spin is not enough on a loaded machine: the controller answers fewer joint states
    per second there (it takes the newest), and the window is counted in its answers.
    """
    def arrived():
        return sum(s.mode == mode for s in probe.states[start:]) > samples
    assert probe.spin_until(arrived, timeout), (
        f'{sum(s.mode == mode for s in probe.states[start:])} states in {mode} mode after '
        f'{timeout:g} s')


def _pid_output(state, kp, ki, kd):
    """Return the PID's own output of a position-mode state (N·m), from its reported terms."""
    pid = (kp * np.array(state.error) + ki * np.array(state.integral)
           + kd * np.array(state.derivative))
    return np.clip(pid, -TORQUE_LIMIT, TORQUE_LIMIT)


def _steps_per_period(states, torque, rate=200.0):
    """
    Return the largest torque change between received states, per DAQ period (N·m).

    The controller answers the newest joint state (depth 1): on a loaded machine it skips some,
    and the change across a gap of k periods is k periods' worth of the cross-fade.
    """
    stamps = np.array([s.header.stamp.sec + 1e-9 * s.header.stamp.nanosec for s in states])
    periods = np.maximum(1.0, np.round(np.diff(stamps) * rate))
    return float(np.max(np.max(np.abs(np.diff(torque, axis=0)), axis=1) / periods))


def test_switching_mode_on_the_live_node_has_no_torque_jump(graph):
    probe, procs = graph
    # (Not at the 90°/90° home: 2.8 mm from the reach edge the thesis PID limit-cycles.)
    hold = np.array([0.04, 0.15])
    force = np.array([0.5, 0.0])  # J^T F there is about (-0.03, -0.03) N·m
    assert settle_at(probe, hold), procs[1].log()[-2000:]
    probe.hand(*-force)
    probe.spin(1.0)  # the PID takes up the hand's push
    probe.force_command(*force, keep=False)  # sent once in position mode: ignored there
    probe.spin(0.1)

    # position -> force: from the PID's holding torque to zero. A mode switch starts from zero
    # force (#12): the force sent in position mode is never rendered after it.
    start = probe.mark()
    assert probe.set(mode='force')[0].successful
    _wait_switched(probe, start[0], 'force')
    states, torque = _switch_window(probe, start[0], 'force')
    jump = float(np.max(np.abs(torque[0])))  # what a switch without a fade would do
    steps = _steps_per_period(states, torque)
    assert jump > 0.01, jump
    assert steps <= 0.15 * jump, (jump, steps)  # switch_time 0.1 s: 20 samples at 200 Hz
    assert all(s.force_commanded.x == 0.0 == s.force_commanded.y for s in states[1:])
    np.testing.assert_allclose(torque[-1], 0.0, atol=1e-12)
    probe.hand(0.0, 0.0)

    # force -> position: the hand holds the device against the command, then lets go as the
    # mode switches; the torque fades from J^T F to the PID's.
    assert settle_at(probe, hold), procs[1].log()[-2000:]
    probe.hand(*-force)
    probe.spin(1.0)  # the PID takes up the hand's push
    assert probe.set(mode='force')[0].successful
    probe.force_command(*force)  # sent in force mode, kept alive
    probe.spin(0.5)
    theta = np.array(probe.states[-1].measured)
    probe.target_joints(theta)  # the position mode will hold where the device is
    assert probe.spin_until(lambda: np.allclose(probe.states[-1].measured, theta), 2)
    start = probe.mark()
    assert probe.set(mode='position')[0].successful
    probe.hand(0.0, 0.0)
    _wait_switched(probe, start[0], 'position')
    states, torque = _switch_window(probe, start[0], 'position')
    # At zero error the PID's output is ~0: without a fade the torque would drop by |J^T F|.
    jump = float(np.max(np.abs(torque[0])))
    assert jump > 0.02
    # The output is the cross-fade, sample by sample: alpha * PID + (1 - alpha) * the torque
    # at the switch, alpha linear in sample time over switch_time from the first sample in
    # position mode (at which the torque is still the one before the switch: no jump there).
    kp, ki, kd, switch_time = probe.get('kp', 'ki', 'kd', 'switch_time')
    t = np.array([stamp_ns(s) for s in states[1:]]) * 1e-9
    alpha = np.clip((t - t[0]) / switch_time, 0.0, 1.0)[:, None]
    pid = np.array([_pid_output(s, kp, ki, kd) for s in states[1:]])
    np.testing.assert_allclose(
        torque[1:], np.clip(alpha * pid + (1.0 - alpha) * torque[0], -TORQUE_LIMIT,
                            TORQUE_LIMIT), atol=1e-9)
    np.testing.assert_allclose(torque[1], torque[0], atol=1e-12)
    assert alpha[-1, 0] == 1.0  # the window covers the whole fade
    # Per DAQ period the torque changes by the fade's share of the jump (1/20 at 200 Hz) plus
    # the PID catching the released device: how fast that moves depends on when the hand's
    # release lands relative to the switch (later on a loaded machine, when alpha is larger),
    # so its part is bounded by the PID's own change, measured, not by a fixed share of the
    # jump (0.25 on a quiet machine, 0.275 seen at load 7).
    steps = _steps_per_period(states, torque)
    pid_steps = _steps_per_period(states[1:], alpha * pid)
    fade = 1.0 / (200.0 * switch_time)
    print(f'force -> position: jump {jump:.4f} N·m, largest step {steps:.4f} N·m per period '
          f'({steps / jump:.3f} of the jump; fade share {fade:.3f}, PID {pid_steps:.4f})')
    assert steps <= fade * jump + pid_steps + 1e-9, (jump, steps, pid_steps)
    assert np.max(np.abs([s.torque for s in probe.states[start[0]:]])) <= TORQUE_LIMIT
    probe.force_command(0.0, 0.0)


def test_wall_penetration_is_force_over_stiffness_and_the_wall_never_pulls(graph):
    probe, procs = graph
    assert settle_at(probe, np.array([0.04, WALL['wall.offset'] + 0.003])), procs[1].log()
    start = probe.mark()
    result = probe.set_atomically({**WALL, 'wall.enabled': True, 'mode': 'force'})
    assert result.successful, result.reason
    probe.hand(0.0, -PUSH)  # (in force mode: the soft thesis PID would give way)
    rate = 200.0
    expected = PUSH / WALL['wall.stiffness']
    # Wait for the wall's steady state: 1.5 s of states with no sustained oscillation, over
    # which the DAQ applied the wall throughout. On a loaded machine the DAQ's watchdog may
    # trip (a command later than 50 ms: 0 V, the documented safe output); the hand then
    # pushes the released device deeper and the wall takes it back. That is not the wall's
    # statics, so such a window does not count; the wait fails if the wall never settles.
    last = []

    def settled():
        nonlocal last
        states = [s for s in probe.states[start[0]:] if s.mode == 'force']
        window = states[-int(1.5 * rate):]
        if len(window) < int(1.5 * rate) or seconds(window[-1]) - seconds(window[0]) < 1.4:
            return False
        t0, t1 = seconds(window[0]), seconds(window[-1])
        joints = [m for m in probe.joints[start[1]:] if t0 <= seconds(m) <= t1]
        applied = bool(joints) and all(any(v != 0.0 for v in m.effort) for m in joints)
        pen = np.array([s.wall_penetration for s in window])
        last = window
        return applied and np.ptp(pen) < 0.1 * expected
    probe.spin_until(settled, 30.0)
    penetration = np.array([s.wall_penetration for s in last])
    print(f'wall: mean penetration {np.mean(penetration) * 1e3:.2f} mm, F/K '
          f'{expected * 1e3:.1f} mm, peak-to-peak {np.ptp(penetration) * 1e3:.3f} mm')
    assert np.mean(penetration) == pytest.approx(expected, rel=0.10), (
        f'mean {np.mean(penetration) * 1e3:.2f} mm vs F/K = {expected * 1e3:.1f} mm')
    assert np.ptp(penetration) < 0.1 * expected  # settled: no sustained oscillation
    states = [s for s in probe.states[start[0]:] if s.mode == 'force']
    depth = WALL['wall.offset'] - np.array([ee(s)[1] for s in last])
    np.testing.assert_allclose(depth, penetration, atol=1e-12)
    # In contact, the rendered force is the wall's K·δ − B·v_n pushing out (+y).
    assert min(rendered(s)[1] for s in states) >= 0.0
    assert max(rendered(s)[1] for s in states) == pytest.approx(
        WALL['wall.stiffness'] * max(s.wall_penetration for s in states), rel=0.5)

    # The hand pulls away hard: the device leaves at about 1 m/s. With B = 0.1 N·s/m (inside
    # the bound for K = 10 N/m: 11.5 N/m) K·δ − B·v_n < 0 over the last ~10 mm: unclipped, the
    # wall would pull the device back there.
    result = probe.set(wall__damping=0.1)[0]
    assert result.successful, result.reason
    leave = probe.mark()
    probe.hand(0.0, 0.8)
    probe.spin(1.0)
    states = [s for s in probe.states[leave[0]:] if s.mode == 'force']
    y = np.array([ee(s)[1] for s in states])
    speed = np.max(np.diff(y)) * rate
    assert speed > 0.3, f'left at only {speed:.3f} m/s'
    assert all(rendered(s)[1] >= 0.0 for s in states)
    assert all(abs(rendered(s)[0]) <= 1e-12 for s in states)
    clipped = sum(s.wall_penetration > 0.0 and rendered(s)[1] == 0.0 for s in states)
    assert clipped > 0, 'the damping never exceeded the spring while leaving: not a fast exit'
    damping = [s for s in states if s.wall_penetration > 0.0 and rendered(s)[1] > 0.0]
    for state in damping:  # K·δ − B·v_n where it did push
        v = KIN.jacobian(np.array(state.measured)) @ np.array(state.velocity)
        assert rendered(state)[1] == pytest.approx(
            WALL['wall.stiffness'] * state.wall_penetration - 0.1 * v[1], rel=1e-6, abs=1e-9)
    assert y[-1] > WALL['wall.offset']  # off the wall
    probe.hand(0.0, 0.0)
    assert probe.set_atomically({'wall.enabled': False,
                                 'wall.damping': HAPTIC_SPEC['wall.damping'].default}).successful


def test_spring_displacement_is_resisted_with_stiffness_times_displacement(graph):
    probe, procs = graph
    anchor = np.array(SPRING['spring.anchor'])
    k = SPRING['spring.stiffness']
    # Start at the anchor (the last test left the device at the top edge, in the singular
    # zone, where the force mode renders nothing and so cannot pull it out).
    assert settle_at(probe, anchor), procs[1].log()[-2000:]
    result = probe.set_atomically({**SPRING, 'spring.enabled': True, 'mode': 'force'})
    assert result.successful, result.reason
    probe.hand(0.0, -SPRING_PUSH)
    # Compare over 200 joint states at rest (the end-effector within 1 mm: the effort of a
    # sample answers an earlier one, the same displacement only at rest) with the spring
    # applied throughout. On a loaded machine the DAQ's watchdog may trip (a command later
    # than 50 ms: 0 V, the documented safe output) and the hand moves the released device;
    # such a window is not the spring's statics. Wait for one (the spring settles in ~2 s).
    mark = probe.mark()
    window = []

    def at_rest():
        nonlocal window
        window = probe.joints[mark[1]:][-200:]
        if len(window) < 200:
            return False
        points = np.array([KIN.forward(np.array(m.position)) for m in window])
        applied = all(any(v != 0.0 for v in m.effort) for m in window)
        return applied and float(np.max(np.ptp(points, axis=0))) < 1e-3
    assert probe.spin_until(at_rest, 30.0), 'the spring never held the device at rest'
    last = stamp_ns(window[-1])  # and the controller's states of those samples
    probe.spin_until(lambda: stamp_ns(probe.states[-1]) >= last, 5.0)
    # (by stamp, from before the mark too: the probe may take the two topics unevenly)
    states = {stamp_ns(s): s for s in probe.states[max(0, mark[0] - 2000):]}
    checked, worst = 0, 0.0
    for js in window:
        state = states.get(stamp_ns(js))
        if state is None:
            continue
        theta = np.array(js.position)
        p = KIN.forward(theta)
        # The force the device applies to the hand, from the torques the plant received.
        applied = np.linalg.solve(KIN.jacobian(theta).T, np.array(js.effort))
        # effort of this sample is the command answering the previous one: compare with the
        # displacement, which barely changes between two samples at rest.
        expected = k * (anchor - p)
        assert np.linalg.norm(applied - expected) <= 0.1 * np.linalg.norm(expected), (
            applied, expected)
        checked += 1
        worst = max(worst, np.linalg.norm(applied - expected) / np.linalg.norm(expected))
    assert checked > 100
    d = anchor[1] - np.mean([ee(s)[1] for s in probe.states[-200:]])
    print(f'spring: applied force vs K·d within {worst * 100:.2f} %; displacement '
          f'{d * 1e3:.1f} mm, F/K {SPRING_PUSH / k * 1e3:.1f} mm')
    # Equilibrium with the hand: K·d = F up to the device's dry friction. The device can come
    # to rest anywhere inside the static friction band, mapped to the end-effector
    # (J^-T of ±static friction per joint: about ±25 mN in y here, ±6 mm of displacement),
    # depending on how it approached (slower on a loaded machine); plus 1 mm for the encoders
    # and the hand's own settling.
    theta = KIN.inverse(anchor - np.array([0.0, SPRING_PUSH / k]))
    fs = np.array(PlantParams().static_friction)
    band = max(abs(np.linalg.solve(KIN.jacobian(theta).T, fs * np.array(signs))[1])
               for signs in ((1, 1), (1, -1), (-1, 1), (-1, -1))) / k
    assert abs(d - SPRING_PUSH / k) <= band + 1e-3, (d, SPRING_PUSH / k, band)
    probe.hand(0.0, 0.0)
    assert probe.set(spring__enabled=False)[0].successful


def _measure(state):
    """Return the smallest singularity measure at a state's measured angles."""
    return float(np.min(KIN.singularity_measures(np.array(state.measured))))


def test_force_command_at_a_singular_configuration_gives_no_torque_spike(graph):
    probe, procs = graph
    assert settle_at(probe, np.array(SPRING['spring.anchor'])), procs[1].log()[-2000:]
    result = probe.set_atomically({**SPRING, 'spring.enabled': True, 'mode': 'force'})
    assert result.successful, result.reason
    probe.force_command(0.1, 0.0)
    probe.spin(0.5)
    # The hand drives the device up to the top of the workspace, where both chains stretch
    # (measure ~0.02, below half the 0.05 threshold), against the command and the spring.
    start = probe.mark()
    # (by stamp: a loaded probe may still be receiving states of the mode switch's fade)
    t_start = probe.node.get_clock().now().nanoseconds
    probe.hand(0.0, 1.0)

    def singular():
        recent = probe.states[-10:]
        return len(recent) == 10 and all(_measure(s) < 0.5 * THRESHOLD for s in recent)
    assert probe.spin_until(singular, 10), [_measure(s) for s in probe.states[-3:]]
    probe.spin(0.3)
    # A step of the force command there renders nothing either.
    inside = probe.mark()
    probe.force_command(0.4, 0.3)
    assert probe.spin_until(lambda: probe.states[-1].force_commanded.x > 0.3, 5)
    probe.spin(0.3)
    states = [s for s in probe.states[start[0]:] if stamp_ns(s) >= t_start]
    efforts = [m for m in probe.efforts[start[2]:] if stamp_ns(m) >= t_start]
    torque = np.array([m.effort for m in efforts])
    measures = np.array([_measure(s) for s in states])
    assert measures[0] > THRESHOLD  # it started outside the flagged zone
    assert np.max(np.abs(torque)) <= TORQUE_LIMIT + 1e-12
    outside = [np.max(np.abs(s.torque)) for s, m in zip(states, measures) if m >= THRESHOLD]
    nominal = max(outside)
    print(f'singular passage: largest |tau| {np.max(np.abs(torque)):.4f} N·m (outside the '
          f'zone {nominal:.4f}), largest |dtau| {max_step(efforts):.4f} N·m, measure down to '
          f'{measures.min():.4f}')
    # No spike: the singularity handling only ever scales the torque down ...
    for state in states:
        law = np.abs(KIN.joint_torque(np.array(state.measured), [state.force_commanded.x,
                                                                 state.force_commanded.y]))
        assert np.all(np.abs(state.torque) <= law + 1e-12)
    # ... so the torque never exceeds what the same forces give away from the singularity and
    # no step is larger than that (the device crosses the 0.025-wide fade zone of the measure
    # within one or two samples here, so the fade itself can take a whole sample).
    assert np.max(np.abs(torque)) <= nominal + 1e-12
    assert max_step(efforts) <= nominal + 1e-12
    for state, m in zip(states, measures):
        if m < 0.5 * THRESHOLD:  # inside half the flagged zone the force is faded out fully
            assert np.all(rendered(state) == 0.0) and np.all(np.array(state.torque) == 0.0)
        elif m >= THRESHOLD and not any(state.saturated):  # outside it is rendered in full
            np.testing.assert_allclose(rendered(state), [state.force_commanded.x,
                                                         state.force_commanded.y], atol=1e-12)
    assert any(_measure(s) < 0.5 * THRESHOLD for s in probe.states[inside[0]:])
    # The 'refuse' policy gives zero torque in the whole flagged zone as well.
    assert probe.set(singularity_policy='refuse')[0].successful
    probe.spin(0.2)
    assert all(v == 0.0 for s in probe.states[-10:] for v in s.torque)
    assert probe.set(singularity_policy='scale')[0].successful
    # Out again in position mode (the force mode renders nothing there to leave with).
    probe.force_command(0.0, 0.0)
    probe.hand(0.0, 0.0)
    assert probe.set(spring__enabled=False)[0].successful
    assert settle_at(probe, np.array(SPRING['spring.anchor']))
    assert probe.set(mode='force')[0].successful
