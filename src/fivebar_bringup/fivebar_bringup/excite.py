"""
A safe excitation session for identification, recorded as a rosbag2 bag (``excite``).

Usage (``ros2 run fivebar_bringup excite``)::

    excite [-o BAG] [--duration S] [--signal multisine|chirp] [--phases schroeder|random]
           [--seed N] [--f-min HZ] [--f-max HZ] [--torque-fraction F] [--center T1,T2]
           [--posture-sweep RAD] [--max-excursion RAD] [--storage mcap|sqlite3]

Against a running ``fake_hardware_node`` or ``daq_node`` (active, no e-stop, and no other
publisher of ``fivebar/effort_command``: stop the controller first), the tool is the controller
for the session. It reads the device's torque limit, joint limits and geometry from
``fivebar/rig_parameters``, answers every ``/joint_states`` sample with an effort command
(:class:`fivebar_analysis.excitation.ExcitationSession`: a weak PID centering about the
excitation posture plus the multisine or chirp torque, clamped to ``--torque-fraction`` of the
torque limit), and records ``/joint_states``, ``/fivebar/controller_state`` (if present) and
``/fivebar/effort_command`` with ``record_session``'s recorder; the design and the outcome go to
``excitation.json`` in the bag directory. Phases: approach the centre, settle, excite for
``--duration`` s (at most 120), return home, rest, release the holding torque.

Stops: a joint near its limit, too far from the centre or the mechanism near a singularity
(the excitation ramps to zero, the device goes home); SIGINT/SIGTERM (the same); e-stop, the
torque not applied, or ``/joint_states`` stale (zero torque at once, then it waits for the
device to come to rest). Exit status: 0 complete, at rest at home; 2 refused (bad option, no
device, e-stop latched, another controller); 3 stopped early (the reason in one line);
1 an error (bag, not at home at the end).
"""

import argparse
import collections
import json
import math
import os
import signal
import sys
import time

from fivebar_analysis import excitation as ex
from fivebar_bringup import bagio, cli
from fivebar_bringup.record_session import BagSink, default_output, SessionRecorder
import numpy as np

#: Seconds to wait for the device (rig parameters, joint states) before refusing.
WAIT = 10.0
#: No fresh joint state (one younger than LATE) for this long (s) stops the session. A
#: shorter stall pauses it: zero torque (the device coasts), the excitation fades out, and it
#: resumes when samples come fresh again.
STALE = 5.0
#: The DAQ's command_timeout above this (s) is warned about: it holds a stale torque that long.
HOLD_WARN = 0.02
#: A joint state older than this (s, its stamp against the clock) is answered with zero
#: torque (the device coasts) and fades the excitation out: the feedback is too late to act on.
LATE = 0.06
#: The excitation fades out over FADE_OUT s while samples are older than FADE_AGE s, and back
#: in over FADE_IN s once they are fresh again.
#: No sample for HOLD s: the command goes to zero until the next one (the device coasts).
HOLD = 0.015
FADE_AGE = 0.025
FADE_OUT = 0.05
FADE_IN = 0.5
#: Before starting: the 90th percentile of the sample age over START_WINDOW s must stay below
#: this (s). The centering loop tolerates about 40 ms of feedback delay (offline check).
MAX_START_AGE = 0.06
START_WINDOW = 0.5
#: A command larger than this (N·m) answered by zero applied torque for NOT_APPLIED s: halt.
APPLIED_EPS = 1e-3
NOT_APPLIED = 0.5
#: Exit codes.
OK, ERROR, REFUSED, STOPPED = 0, 1, 2, 3


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        """Fail with one line and exit status 2."""
        print(f'excite: {message}', file=sys.stderr, flush=True)
        sys.exit(REFUSED)


def _pair(text):
    try:
        return cli.parse_pair(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f'expected two angles T1,T2 in rad, got {text!r}') from None


def parse_args(argv):
    """Parse the command line (ROS arguments removed first)."""
    d = ex.SessionConfig()
    p = _Parser(prog='excite', description='Excite the five-bar for identification and '
                                           'record the session (rosbag2).')
    p.add_argument('-o', '--output', default=None,
                   help='bag directory to create (default excite_<date>-<time>)')
    p.add_argument('-s', '--storage', choices=sorted(bagio.STORAGES), default='mcap')
    p.add_argument('--duration', type=float, default=d.duration,
                   help=f'excitation time in s (default {d.duration:g}, at most '
                        f'{ex.MAX_DURATION:g})')
    p.add_argument('--signal', choices=ex.KINDS, default=d.kind)
    p.add_argument('--phases', choices=ex.PHASES, default=d.phases,
                   help='multisine phases (default schroeder)')
    p.add_argument('--seed', type=int, default=d.seed, help='random phases seed')
    p.add_argument('--f-min', type=float, default=d.f_min, help='lowest frequency (Hz)')
    p.add_argument('--f-max', type=float, default=d.f_max, help='highest frequency (Hz)')
    p.add_argument('--period', type=float, default=d.period,
                   help='multisine period / chirp sweep time (s)')
    p.add_argument('--lines', type=int, default=d.lines, help='multisine lines per joint')
    p.add_argument('--torque-fraction', type=float, default=d.torque_fraction,
                   help='commands stay within this fraction of torque_limit (default 0.5)')
    p.add_argument('--center', type=_pair, default=d.center,
                   help='posture excited about, T1,T2 in rad (default 130°, 50°)')
    p.add_argument('--posture-sweep', type=float, default=d.posture_sweep,
                   help='slow sweep of the centre (rad), for gravity terms (default 0)')
    p.add_argument('--max-excursion', type=float, default=d.max_excursion,
                   help='largest distance from the centre per joint (rad)')
    p.add_argument('--command-every', type=int, default=1,
                   help='answer every n-th joint state with a command (default 1: each)')
    p.add_argument('--wait', type=float, default=WAIT,
                   help='seconds to wait for the device (default 10)')
    p.add_argument('--stale', type=float, default=STALE,
                   help=f'stop when no fresh joint state came for this long (s, default '
                        f'{STALE:g})')
    args = p.parse_args(argv)
    if not math.isfinite(args.duration) or args.duration <= 0:
        p.error(f'--duration must be > 0, got {args.duration:g}')
    if args.duration > ex.MAX_DURATION:
        p.error(f'--duration {args.duration:g} s beyond the cap of {ex.MAX_DURATION:g} s')
    if not 0 < args.torque_fraction <= 1:
        p.error('--torque-fraction must be in (0, 1]')
    if not 0 < args.f_max <= 50:
        p.error('--f-max must be in (0, 50] Hz')
    if not (args.wait > 0 and args.stale > 0):
        p.error('--wait and --stale must be > 0')
    return args


def session_config(args, rig_values):
    """Return the validated SessionConfig of the options and the device's rig values."""
    from fivebar_kinematics.geometry import FiveBarGeometry
    geometry = FiveBarGeometry.from_dict(rig_values) if rig_values else FiveBarGeometry()
    torque_limit = float(rig_values.get('torque_limit', ex.rig.TORQUE_LIMIT))
    return ex.SessionConfig(
        torque_limit=torque_limit, torque_fraction=args.torque_fraction, kind=args.signal,
        phases=args.phases, seed=args.seed, f_min=args.f_min, f_max=args.f_max,
        period=args.period, lines=args.lines, duration=args.duration, center=args.center,
        posture_sweep=args.posture_sweep, max_excursion=args.max_excursion,
        geometry=geometry).validate()


def _say(text):
    print(f'excite: {text}', flush=True)


class Exciter:
    """The rclpy side: device checks, the command loop, the recorder, progress."""

    def __init__(self, node, args):
        """Create the subscriptions (rig parameters, joint states, diagnostics)."""
        from diagnostic_msgs.msg import DiagnosticArray
        from fivebar_msgs.msg import RigParameters
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import JointState

        self.node = node
        self.args = args
        self.JointState = JointState
        self.rig = {}
        self.estop = False
        self.hardware_state = ''
        self.session = None
        self.publisher = None
        self.last_js = None         # monotonic time of the last joint state
        self.first_js = None
        self.samples = 0
        self.last_command = np.zeros(2)
        self.unapplied_since = None
        self.halt_reason = ''
        self.age = 0.0
        self.answered = 0
        self.t_prev = None
        self.scale = 1.0
        self.faded = 0.0            # s of samples with the excitation fading (late feedback)
        self.late = 0               # samples answered with zero torque (too late)
        self.held = 0               # zero commands sent for want of a sample
        self.last_fresh = None
        self.ages = collections.deque()
        latched = QoSProfile(depth=10, durability=DurabilityPolicy.TRANSIENT_LOCAL,
                             reliability=ReliabilityPolicy.RELIABLE)
        node.create_subscription(RigParameters, 'fivebar/rig_parameters', self._on_rig, latched)
        node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, 10)
        node.create_subscription(JointState, 'joint_states', self._on_joint_state, 1000,
                                 raw=True)
        self.sink = None            # the bag: joint states and commands are written from here
        self.store = bagio.typestore()
        self.js_topic = node.resolve_topic_name('joint_states')
        self.effort_topic = node.resolve_topic_name('fivebar/effort_command')

    # ------------------------------------------------------------------ callbacks
    def _on_rig(self, msg):
        if not self.rig:
            self.rig = dict(zip(msg.names, msg.values))
            self.rig_node = msg.node

    def _on_diag(self, msg):
        for status in msg.status:
            values = {kv.key: kv.value for kv in status.values}
            if 'estop_latched' in values:
                self.estop = values['estop_latched'] == 'true'
                self.hardware_state = values.get('lifecycle_state', '')

    def record_topics(self):
        """Add the joint states' and the commands' connections to the bag (offered QoS)."""
        from fivebar_bringup.record_session import qos_to_rosbags
        infos = self.node.get_publishers_info_by_topic(self.js_topic)
        self.sink.add_topic(self.js_topic, bagio.SESSION_TOPICS[bagio.JOINT_STATES],
                            [qos_to_rosbags(i.qos_profile) for i in infos])
        self.sink.add_topic(self.effort_topic, bagio.SESSION_TOPICS[bagio.EFFORT_COMMAND],
                            [qos_to_rosbags(self.publisher.qos_profile)])

    def _on_joint_state(self, data, info=None):
        from rclpy.serialization import deserialize_message
        now = time.monotonic()
        if self.sink is not None:
            stamp = (info or {}).get('received_timestamp') or time.time_ns()
            self.sink.put(self.js_topic, stamp, bytes(data))
        try:
            msg = deserialize_message(data, self.JointState)
        except Exception:   # noqa: B902  (a malformed sample is skipped, the stale check acts)
            return
        names = list(msg.name)
        try:
            idx = [names.index(n) for n in ex.rig.JOINT_NAMES]
            q = np.array([msg.position[i] for i in idx], dtype=float)
            qd = np.array([msg.velocity[i] for i in idx], dtype=float) if \
                len(msg.velocity) == len(names) else np.zeros(2)
            applied = np.array([msg.effort[i] for i in idx], dtype=float) if \
                len(msg.effort) == len(names) else np.zeros(2)
        except (ValueError, IndexError):
            return
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(qd))):
            return
        stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        self.age = time.time() - stamp
        self.ages.append((now, self.age))
        while self.ages and now - self.ages[0][0] > START_WINDOW:
            self.ages.popleft()
        self.last_js = now
        self.first_js = self.first_js or now
        self.samples += 1
        self.q = q
        if self.publisher is None:
            return
        if self.session is None:    # priming: zero commands (the DAQ's first ones cost it)
            self.publish(np.zeros(2))
            return
        t = stamp
        dt = 0.0 if self.t_prev is None else max(0.0, t - self.t_prev)
        self.t_prev = t
        if self.age > FADE_AGE:
            self.scale = max(0.0, self.scale - dt / FADE_OUT)
            self.faded += dt
        else:
            self.scale = min(1.0, self.scale + dt / FADE_IN)
        if self.age <= LATE:
            self.last_fresh = now
        else:
            self.late += 1
        # The torque commanded before this sample should be applied in it.
        if float(np.max(np.abs(self.last_command))) > APPLIED_EPS and \
                float(np.max(np.abs(applied))) < 1e-9:
            self.unapplied_since = self.unapplied_since or now
            if now - self.unapplied_since >= NOT_APPLIED:
                self.halt('the torque commanded is not applied (e-stop, hardware inactive or '
                          'enable low)')
        else:
            self.unapplied_since = None
        cmd = self.session.step(t, q, qd, self.scale)
        late = self.age > LATE
        torque = cmd.torque if not (self.halt_reason or late) else np.zeros(2)
        self.answered += 1
        if self.answered % self.args.command_every == 0 or self.halt_reason:
            self.publish(torque)
        if cmd.event:
            self.report(cmd.event)

    # ------------------------------------------------------------------ actions
    def publish(self, torque):
        """Publish one effort command (N·m, joint order)."""
        msg = self.JointState()
        msg.header.stamp = self.node.get_clock().now().to_msg()
        msg.name = list(ex.rig.JOINT_NAMES)
        msg.effort = [float(v) for v in torque]
        self.publisher.publish(msg)
        if self.sink is not None:   # rclpy's serialize_message pads: rosbags' own CDR
            stamp = time.time_ns()
            record = bagio.joint_state(stamp, ex.rig.JOINT_NAMES, effort=msg.effort,
                                       store=self.store)
            self.sink.put(self.effort_topic, stamp,
                          self.store.serialize_cdr(record, bagio.SESSION_TOPICS[
                              bagio.EFFORT_COMMAND]))
        self.last_command = np.asarray(torque, dtype=float)

    def halt(self, reason):
        """Zero torque from now on; the session waits for the device to rest."""
        if not self.halt_reason:
            self.halt_reason = reason
            self.session.halt(reason)
            self.publish(np.zeros(2))
            _say(f'halt: {reason}; torque 0, waiting for the device to come to rest')

    def report(self, event=''):
        """Print one progress line."""
        s = self.session
        used = s.q_max - s.q_min if np.all(np.isfinite(s.q_min)) else np.zeros(2)
        _say(f'{s.phase} {100.0 * s.progress:3.0f}% ({s.excite_elapsed:.1f}/'
             f'{s.config.duration:g} s), peak torque {s.peak_torque[0]:.4f}/'
             f'{s.peak_torque[1]:.4f} N·m (bound {s.bound:.4f}), range used theta1 '
             f'{used[0]:.3f} rad, theta2 {used[1]:.3f} rad, sample age p90 '
             f'{1e3 * self.age_p90():.0f} ms'
             + (f', excitation faded {self.faded:.1f} s for late samples' if self.faded > 0.05
                else '')
             + (f' [{event}]' if event else ''))

    def age_p90(self):
        """Return the 90th percentile of the sample age over the last START_WINDOW s."""
        ages = [a for _, a in self.ages]
        return float(np.percentile(ages, 90)) if ages else float('inf')

    def other_controllers(self, topic):
        """Return the names of other nodes publishing ``topic``."""
        me = self.node.get_fully_qualified_name()
        out = []
        for info in self.node.get_publishers_info_by_topic(topic):
            name = (info.node_namespace.rstrip('/') + '/' + info.node_name)
            if name != me:
                out.append(name)
        return out


def _spin_until(executor, predicate, timeout, stop, poll=None):
    deadline = time.monotonic() + timeout
    while not predicate() and time.monotonic() < deadline and not stop.is_set():
        executor.spin_once(timeout_sec=0.05)
        if poll is not None:
            poll()
    return predicate()


def main(argv=None):
    """Run one excitation session; return the exit status."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions
    from rclpy.utilities import remove_ros_args

    from fivebar_parameters.ros import StopSignals

    argv = sys.argv if argv is None else argv
    args = parse_args(remove_ros_args(args=list(argv))[1:])
    try:
        session_config(args, {})     # the options alone, before touching the graph
    except ex.ExcitationError as exc:
        print(f'excite: {exc}', file=sys.stderr, flush=True)
        return REFUSED
    output = args.output or default_output().replace('session_', 'excite_')
    with StopSignals((signal.SIGINT, signal.SIGTERM, signal.SIGHUP)) as stop:
        rclpy.init(args=list(argv), signal_handler_options=SignalHandlerOptions.NO)
        node = None
        try:
            node = rclpy.create_node('excite')
            return _run(node, args, output, stop, SingleThreadedExecutor)
        finally:
            if node is not None:
                node.destroy_node()
            if rclpy.ok():
                rclpy.shutdown()


def _refuse(text):
    print(f'excite: {text}', file=sys.stderr, flush=True)
    return REFUSED


def _command_timeout(node, executor, hardware_node):
    """Return the hardware node's command_timeout (s), or None if it does not answer."""
    try:
        from rclpy.parameter_client import AsyncParameterClient
        client = AsyncParameterClient(node, hardware_node)
        if not client.wait_for_services(timeout_sec=2.0):
            return None
        future = client.get_parameters(['command_timeout'])
        deadline = time.monotonic() + 2.0
        while not future.done() and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        if not future.done() or future.result() is None:
            return None
        value = future.result().values[0]
        return float(value.double_value) if value.type == 3 else None
    except Exception:   # noqa: B902  (a warning only: the session does not depend on it)
        return None


def _run(node, args, output, stop, executor_cls):
    from sensor_msgs.msg import JointState

    executor = executor_cls()
    executor.add_node(node)
    exc = Exciter(node, args)
    effort_topic = node.resolve_topic_name('fivebar/effort_command')
    js_topic = node.resolve_topic_name('joint_states')
    if not _spin_until(executor, lambda: exc.rig and exc.last_js, args.wait, stop):
        if stop.is_set():
            return _refuse('interrupted before the session started')
        what = 'fivebar/rig_parameters' if not exc.rig else js_topic
        return _refuse(f'no {what} within {args.wait:g} s: is fake_hardware_node or daq_node '
                       'running and active?')
    try:
        config = session_config(args, exc.rig)
    except (ex.ExcitationError, ValueError, TypeError) as err:
        return _refuse(f'cannot excite this device: {err}')
    sources = node.get_publishers_info_by_topic(js_topic)
    if len(sources) != 1:
        return _refuse(f'{js_topic} has {len(sources)} publishers '
                       f'({", ".join(sorted(i.node_name for i in sources))}): excite drives '
                       'one device, stop the others')
    # Diagnostics come every diagnostics_period: wait for one to know the e-stop state;
    # meanwhile the sample age shows whether the feedback can be fast enough.
    t_wait = exc.first_js + 1.0 + START_WINDOW
    _spin_until(executor, lambda: exc.hardware_state and time.monotonic() > t_wait, 2.0,
                stop)
    # a loaded machine: give the stream the --wait time to come fresh
    _spin_until(executor, lambda: exc.age_p90() <= MAX_START_AGE, args.wait, stop)
    age90 = exc.age_p90()
    if age90 > MAX_START_AGE:
        return _refuse(f'{js_topic} arrive {1e3 * age90:.0f} ms late (90th percentile over '
                       f'{START_WINDOW:g} s, at most {1e3 * MAX_START_AGE:.0f} ms): too late '
                       'for the feedback of the excitation (machine overloaded?)')
    if exc.estop:
        return _refuse('e-stop latched on the hardware node: release it (fivebar/reset) first')
    if exc.hardware_state and exc.hardware_state != 'active':
        return _refuse(f'the hardware node is {exc.hardware_state}, not active')
    others = exc.other_controllers(effort_topic)
    # a publisher's node name comes with the graph information a moment after its endpoint
    _spin_until(executor, lambda: not any('_UNKNOWN_' in n
                                          for n in exc.other_controllers(effort_topic)),
                5.0, stop)
    others = others and exc.other_controllers(effort_topic)
    if others:
        return _refuse(f'{effort_topic} already has a publisher ({", ".join(others)}): '
                       'stop the controller first')
    timeout = _command_timeout(node, executor, exc.rig_node)
    if timeout is not None and timeout > HOLD_WARN:
        a = config.excitation_share * config.torque_bound / 8e-5
        _say(f'warning: {exc.rig_node} runs with command_timeout {timeout:g} s: when the '
             f'feedback stalls it holds the last torque that long (up to '
             f'{0.5 * a * timeout ** 2:.2f} rad of motion on the thesis rig); '
             f'{HOLD_WARN:g} s or less is recommended for excitation')
    guard = config.guard_reason(exc.q, np.zeros(2), ex.FiveBarKinematics(config.geometry),
                                exc.q)
    if guard:
        return _refuse(f'the device is not in a safe posture to start: {guard}')
    session = ex.ExcitationSession(config)     # designs the signal (a fraction of a second)
    try:
        sink = BagSink(output, args.storage)
    except Exception as err:
        return _refuse(f'cannot create the bag {output}: {err}')
    # The joint states and the commands are written by the command loop itself (one
    # subscription, no loopback); the recorder takes the controller state if there is one.
    recorder = SessionRecorder(node, sink,
                               [node.resolve_topic_name(bagio.CONTROLLER_STATE.lstrip('/'))])
    code = ERROR
    outcome = {}
    try:
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        exc.publisher = node.create_publisher(
            JointState, 'fivebar/effort_command',
            QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
        last_poll = [0.0]

        def poll():
            if time.monotonic() - last_poll[0] >= 0.1:
                recorder.poll()
                last_poll[0] = time.monotonic()

        ready = _spin_until(executor, lambda: exc.publisher.get_subscription_count() >= 1,
                            5.0, stop, poll)
        if not ready:
            code = _refuse('the hardware node did not subscribe to the effort command topic '
                           'within 5 s')
            return code
        exc.sink = sink
        exc.record_topics()
        # The control starts on a fresh stream: whatever queued while the session was being
        # designed is taken first (recorded, not answered).
        primed = exc.samples + 100
        _spin_until(executor, lambda: exc.samples > primed and exc.age_p90() < 0.03, 5.0,
                    stop, poll)
        exc.session = session
        exc.last_js = exc.last_fresh = time.monotonic()
        _say(f'recording to {sink.path}; {config.kind} {config.f_min:g}-{config.f_max:g} Hz, '
             f'{config.duration:g} s, torque bound {config.torque_bound:.4f} N·m '
             f'({100 * config.torque_fraction:g} % of {config.torque_limit:g}), centre '
             f'({config.centre[0]:.3f}, {config.centre[1]:.3f}) rad, device from '
             f'{exc.rig_node}')
        deadline = time.monotonic() + config.duration + 60.0
        next_report = time.monotonic() + 1.0
        interrupted = False
        while not exc.session.finished:
            executor.spin_once(timeout_sec=0.005)
            poll()
            now = time.monotonic()
            if stop.is_set() and not interrupted:
                interrupted = True
                exc.session.abort(f'{stop.name} received', exc.session._t_prev or 0.0)
                _say(f'{stop.name}: stopping the excitation, returning home')
            if exc.estop and not exc.halt_reason:
                exc.halt('e-stop latched')
            if now - exc.last_js > HOLD and float(np.max(np.abs(exc.last_command))) > 0.0:
                # no sample to answer: the DAQ would hold the last torque until its command
                # timeout (50 ms: enough to throw the light mechanism 0.5 rad), so zero it
                exc.publish(np.zeros(2))
                exc.held += 1
            fresh = exc.last_fresh if exc.last_fresh is not None else exc.last_js
            if now - fresh > args.stale:
                if not exc.halt_reason:
                    what = (f'{now - exc.last_js:.2f} s without a sample'
                            if now - exc.last_js > args.stale else
                            f'samples {1e3 * exc.age:.0f} ms late for {now - fresh:.2f} s')
                    exc.halt(f'{js_topic} stale ({what}; the feedback needs them within '
                             f'{1e3 * LATE:.0f} ms: machine overloaded?)')
                if now - exc.last_js > config.rest_timeout:
                    break
            if now >= deadline:
                exc.halt(f'session exceeded {config.duration + 60.0:g} s')
                break
            if now >= next_report:
                exc.report()
                next_report = now + 1.0
                others = exc.other_controllers(effort_topic)
                if others and not exc.halt_reason:
                    exc.halt(f'another publisher of {effort_topic} appeared '
                             f'({", ".join(others)})')
        exc.publish(np.zeros(2))
        # a few more samples: the device at rest, the zero command applied
        t_end = time.monotonic() + 0.3
        while time.monotonic() < t_end:
            executor.spin_once(timeout_sec=0.02)
            if exc.session.finished:
                exc.publish(np.zeros(2))
        exc.sink = None
        if exc.halt_reason and exc.estop and 'e-stop' not in exc.halt_reason:
            exc.halt_reason = f'e-stop latched ({exc.halt_reason})'
        outcome = exc.session.summary()
        outcome['halt_reason'] = exc.halt_reason
        outcome['late_samples'] = exc.late
        outcome['zeroed_for_no_sample'] = exc.held
        outcome['faded_s'] = round(exc.faded, 3)
        outcome['finished'] = exc.session.finished
        s = exc.session
        if exc.halt_reason or s.reason:
            code = STOPPED
        elif s.outcome == 'complete' and s.at_home:
            code = OK
        else:
            code = ERROR
    finally:
        exc.sink = None
        if exc.publisher is not None:
            try:
                exc.publish(np.zeros(2))
            except Exception:   # shutting down: the DAQ's watchdog zeroes the output anyway
                pass
        recorder.stop()
        counts = sink.close()
    design = exc.session.signal.describe() if exc.session is not None else {}
    try:
        with open(os.path.join(str(sink.path), 'excitation.json'), 'w',
                  encoding='utf-8') as f:
            json.dump({'design': design, 'outcome': outcome, 'exit_code': code,
                       'rig': exc.rig}, f, indent=1)
    except OSError as err:
        print(f'excite: cannot write excitation.json: {err}', file=sys.stderr, flush=True)
    for err in sink.errors:
        print(f'excite: bag write error: {err}', file=sys.stderr, flush=True)
        code = ERROR if code == OK else code
    total = sum(counts.values())
    _say(f'wrote {sink.path} ({total} messages: '
         + ', '.join(f'{t} {c}' for t, c in counts.items()) + ')')
    if outcome:
        q = exc.q
        line = (f'peak torque {outcome["peak_torque_nm"][0]:.4f}/'
                f'{outcome["peak_torque_nm"][1]:.4f} N·m (bound {outcome["torque_bound_nm"]:.4f}),'
                f' range used {outcome["joint_range_rad"][0]:.3f}/'
                f'{outcome["joint_range_rad"][1]:.3f} rad, end at ({q[0]:.4f}, {q[1]:.4f}) rad')
        if code == OK:
            _say(f'complete: {outcome["excitation_s"]:g} s of excitation, {line}, at rest at home')
        else:
            why = exc.halt_reason or exc.session.reason or 'not at rest at home'
            where = 'at rest at home' if exc.session.at_home else \
                ('at rest, not at home' if exc.session.finished else 'state unknown')
            print(f'excite: stopped: {why} ({outcome["excitation_s"]:g} s of excitation, '
                  f'{line}, {where})', file=sys.stderr, flush=True)
    return code


if __name__ == '__main__':
    sys.exit(main())
