#!/usr/bin/env python3
"""
Fault matrix benchmark (issue #12): each fault injected during motion, on the simulated rig.

Graphs, each from the installed executables in a ROS domain of its own (LOCALHOST), started
afresh for every fault:

* ``split``: fake_hardware_node (200 Hz, the defaults: command watchdog 50 ms, loop heartbeat
  200 ms) and pid_controller_node (200 Hz), two processes talking over topics;
* ``haptic``: haptic_loop_node (fake hardware and the controller in one process, the law in
  the DAQ's loop process, ``config/haptic_loop.yaml``: 1 kHz).

This process is the user: it publishes Cartesian targets (``/fivebar/target``), calls the
services, records /joint_states (every sample), /diagnostics and /fivebar/controller_state.
Per fault: the mechanism rests at ``A`` (the home posture, where the plant starts), the
target steps to ``B`` (``--step`` mm towards the base), and once the end effector moved
``--moving`` mm the fault is injected. Measured:

* **time to safe output**: from the injection (wall clock, taken just before the signal or
  the service call) to the first /joint_states sample (header stamp: the loop's read time)
  whose effort is 0 on both joints. Where /joint_states cannot show it: the loop's exit
  report (``loop_report_file``, ``t_safe``) when the hardware node is killed; the simulated
  device's own status (``fivebar_daq.sim_device.DeviceMonitor``: enable, held torque,
  watchdog expiry) when the loop process is killed with ``sim_device: process``;
* **recovery**: from the end of the fault (the signal's end, the reset, the activation, the
  restart of the process; "from injection" in the notes) until the end effector is within
  ``--band`` mm of ``B`` and stays there for ``--hold`` s; "requires a reset" / "process
  restart" / "lifecycle configure + activate" name what had to be done. The first row is the
  reference: the same step with no fault.

Faults: controller SIGKILL (restarted), controller SIGSTOP 0.5 s, hardware-node SIGKILL (the
loop notices its parent's death; the node restarted), hardware-node SIGSTOP 0.5 s (the loop's
heartbeat), loop process SIGKILL (the node reports and goes unconfigured; in-process plant:
it dies with the loop; with ``sim_device: process``, if this build has it: the device holds
the last voltage without the hardware watchdog, drops it with ``hardware_watchdog_timeout``
0.1 s), e-stop during motion + reset, effort command floods for ``--flood`` s (10^5
elements, NaN, 1e6 N·m; each rejected command zeroes the output by design), hostile
targets (NaN, inf, 1 m away, another frame), a 10^4 N hand force for 1 s,
deactivate/activate of the controller (targets re-sent after activation: a fresh PID
has none). Every process started is stopped at the end of its case.

Prints the date, the machine, per case its wall time and load, and a Markdown table:
graph | fault | time to safe output | recovery | notes.

Run (after ``make build``, in a sourced shell; about 4-6 min for both graphs)::

    python src/fivebar_bringup/bench/bench_fault_matrix.py [--graphs split haptic]
        [--faults NAME ...] [--repeat 1] [--band 1.0] [--step 20]
"""

import argparse
import json
import math
import os
import signal
import sys
import tempfile
import time

from fivebar_testing import benchkit as kit
from fivebar_testing import harness as testing
import numpy as np

START = 60.0  # s: a node process starts (imports, a spawned loop) on a loaded machine
TIMEOUT = 30.0  # s: the longest recovery waited for


def wall():
    """Return the wall clock (s), the clock of the header stamps."""
    return time.time()


def stamp_s(msg):
    """Return a message's header stamp (s)."""
    return msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec


class Probe:
    """The user of the graph: records topics, publishes targets and faults, calls services."""

    def __init__(self, rclpy, context, kin):
        """Create the node, its subscriptions, publishers and clients, and an executor."""
        from diagnostic_msgs.msg import DiagnosticArray
        from fivebar_msgs.msg import ControllerState
        from geometry_msgs.msg import PointStamped, WrenchStamped
        from lifecycle_msgs.srv import ChangeState
        from rclpy.qos import QoSDurabilityPolicy, QoSProfile, QoSReliabilityPolicy
        from sensor_msgs.msg import JointState
        from std_srvs.srv import Trigger
        self.kin = kin
        self.node = rclpy.create_node('bench_fault_probe', context=context)
        self.joints = []  # (stamp, e0, e1, q0, q1)
        self.diag = []  # (wall received, level, message, values) of the I/O loop status
        self.states = []  # (stamp, target x, target y)
        reliable = QoSProfile(depth=10, reliability=QoSReliabilityPolicy.RELIABLE,
                              durability=QoSDurabilityPolicy.VOLATILE)
        self.node.create_subscription(JointState, '/joint_states', self._on_joint,
                                      QoSProfile(depth=1000))
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, 50)
        self.node.create_subscription(ControllerState, '/fivebar/controller_state',
                                      self._on_state, QoSProfile(depth=1000))
        self.target_pub = self.node.create_publisher(PointStamped, '/fivebar/target', reliable)
        self.joint_target_pub = self.node.create_publisher(JointState, '/fivebar/target_joints',
                                                           reliable)
        self.effort_pub = self.node.create_publisher(JointState, '/fivebar/effort_command', 10)
        self.force_pub = self.node.create_publisher(WrenchStamped, '/fivebar/external_force',
                                                    10)
        self.estop = self.node.create_client(Trigger, '/fivebar/estop')
        self.reset = self.node.create_client(Trigger, '/fivebar/reset')
        self.ctrl_lifecycle = self.node.create_client(ChangeState,
                                                      '/pid_controller_node/change_state')
        self.hw_lifecycle = self.node.create_client(ChangeState,
                                                    '/fake_hardware_node/change_state')
        self._types = {'point': PointStamped, 'joint': JointState, 'wrench': WrenchStamped,
                       'trigger': Trigger, 'change': ChangeState}
        try:
            from rclpy.experimental import EventsExecutor
            self.executor = EventsExecutor(context=context)
        except ImportError:
            from rclpy.executors import SingleThreadedExecutor
            self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)

    # -- recording -------------------------------------------------------------------------
    def _on_joint(self, msg):
        e = list(msg.effort) or [math.nan, math.nan]
        p = list(msg.position) or [math.nan, math.nan]
        self.joints.append((stamp_s(msg), e[0], e[-1], p[0], p[-1]))

    def _on_diag(self, msg):
        for status in msg.status:
            if 'I/O loop' in status.name:
                level = status.level
                level = level[0] if isinstance(level, (bytes, bytearray)) else int(level)
                self.diag.append((wall(), level, status.message, kit.diag_values(status)))

    def _on_state(self, msg):
        self.states.append((stamp_s(msg), msg.target.x, msg.target.y))

    def point(self, row):
        """Return the end effector's position (m) of a joint-state row (nan if unsolvable)."""
        try:
            xy = self.kin.forward(np.array(row[3:5]))
            return float(xy[0]), float(xy[1])
        except Exception:  # noqa: B902 - a posture FK refuses: not near any target
            return math.nan, math.nan

    def latest_diag(self, key, default=None):
        """Return the last I/O loop /diagnostics value of ``key``."""
        for entry in reversed(self.diag):
            if key in entry[3]:
                return entry[3][key]
        return default

    # -- spinning --------------------------------------------------------------------------
    def spin(self, seconds):
        """Spin for ``seconds`` (the stimulus' own duration)."""
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=min(0.005, max(0.0, end - time.monotonic())))

    def spin_until(self, predicate, timeout):
        """Spin until ``predicate()`` or ``timeout`` s; return it."""
        end = time.monotonic() + timeout
        while True:
            if predicate():  # evaluated once per spin (stateful predicates scan new rows)
                return True
            if time.monotonic() >= end:
                return False
            self.executor.spin_once(timeout_sec=0.005)

    def call(self, client, request, timeout=10.0):
        """Call a service; return the response (None on timeout)."""
        if not self.spin_until(client.service_is_ready, timeout):
            return None
        future = client.call_async(request)
        self.spin_until(future.done, timeout)
        return future.result() if future.done() else None

    def trigger(self, client):
        """Call a Trigger service; return whether it succeeded."""
        response = self.call(client, self._types['trigger'].Request())
        return bool(response is not None and response.success)

    def transition(self, client, transition_id):
        """Call a lifecycle change_state service; return whether it succeeded."""
        request = self._types['change'].Request()
        request.transition.id = transition_id
        response = self.call(client, request)
        return bool(response is not None and response.success)

    # -- publishing ------------------------------------------------------------------------
    def publish_target(self, point, frame=''):
        """Publish a Cartesian target."""
        msg = self._types['point']()
        msg.header.frame_id = frame
        msg.point.x, msg.point.y = float(point[0]), float(point[1])
        self.target_pub.publish(msg)

    def target(self, point, timeout=15.0):
        """Publish ``point`` until the controller states carry it; return whether they did."""
        start = len(self.states)

        def carried():
            return any(abs(s[1] - point[0]) < 1e-9 and abs(s[2] - point[1]) < 1e-9
                       for s in self.states[start:])
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            self.publish_target(point)
            if self.spin_until(carried, 0.3):
                return True
        return False

    # -- measuring -------------------------------------------------------------------------
    def first_zero(self, t0, timeout=5.0):
        """Return the stamp of the first sample at or after ``t0`` with effort 0 (or None)."""
        idx = {'i': 0}

        def found():
            rows = self.joints
            while idx['i'] < len(rows):
                row = rows[idx['i']]
                if row[0] >= t0 and row[1] == 0.0 and row[2] == 0.0:
                    return True
                idx['i'] += 1
            return False
        if self.spin_until(found, timeout):
            return self.joints[idx['i']][0]
        return None

    def settled(self, point, since, band, hold, timeout=TIMEOUT, coarse=None):
        """
        Wait until the end effector is within ``band`` (m) of ``point`` for ``hold`` s.

        Returns the stamp where that stay began (>= ``since``), or None after ``timeout`` s.
        Samples are taken from /joint_states (stamps >= ``since``). ``coarse``: a dict whose
        ``'band'`` (m) gets the same treatment, its stamp stored under ``'t'``.
        """
        state = {'i': 0, 'entered': None, 'done': None}
        if coarse is not None:
            coarse.update(entered=None, t=None)

        def check():
            rows = self.joints
            while state['i'] < len(rows):
                row = rows[state['i']]
                state['i'] += 1
                if row[0] < since:
                    continue
                x, y = self.point(row)
                distance = math.hypot(x - point[0], y - point[1])
                for st, width in ((state, band),) + (
                        ((coarse, coarse['band']),) if coarse is not None else ()):
                    if distance > width:
                        st['entered'] = None
                    elif st['entered'] is None:
                        st['entered'] = row[0]
                if coarse is not None and coarse['t'] is None and coarse['entered'] is not None \
                        and row[0] - coarse['entered'] >= hold:
                    coarse['t'] = coarse['entered']
                if state['entered'] is not None and row[0] - state['entered'] >= hold:
                    state['done'] = state['entered']
                    return True
            return False
        if self.spin_until(check, timeout):
            return state['done']
        return None

    def caught_up(self, t, timeout=10.0):
        """Spin until a joint state stamped after ``t`` arrived (the probe lags under load)."""
        return self.spin_until(lambda: bool(self.joints) and self.joints[-1][0] > t, timeout)

    def moving(self, start_point, distance, timeout=10.0):
        """Wait until the end effector is ``distance`` (m) from ``start_point``."""
        def away():
            return bool(self.joints) and math.dist(self.point(self.joints[-1]),
                                                   start_point) >= distance
        return self.spin_until(away, timeout)

    def close(self):
        """Destroy the executor and the node."""
        self.executor.shutdown()
        self.node.destroy_node()


class Graph:
    """One graph run for one fault: its processes and the probe."""

    SPLIT = (('hw', 'fivebar_daq', 'fake_hardware_node'),
             ('ctrl', 'fivebar_controller', 'pid_controller_node'))
    HAPTIC = (('hw', 'fivebar_controller', 'haptic_loop_node'),)

    def __init__(self, kind, probe, extra=None, tmp=None):
        """Prepare (not start) the graph ``kind`` ('split' or 'haptic')."""
        self.kind = kind
        self.probe = probe
        self.extra = dict(extra or {})
        self.tmp = tmp
        self.procs = {}
        self.report = os.path.join(tmp, f'loop_report_{time.monotonic_ns()}.json')

    def params(self, role):
        """Return the parameters of one process."""
        params = {'diagnostics_period': 0.2}
        if role == 'hw':
            params['loop_report_file'] = self.report
            if self.kind == 'haptic':
                params.update(haptic_yaml())
                params['diagnostics_period'] = 0.2
        params.update(self.extra)
        return params

    def start(self, role=None):
        """Start every process (or the one of ``role``)."""
        spec = self.SPLIT if self.kind == 'split' else self.HAPTIC
        for name, package, executable in spec:
            if role is not None and name != role:
                continue
            proc = testing.NodeProcess(f'{executable}')
            proc.start(package, executable, params=self.params(name))
            self.procs[name] = proc

    @property
    def hw(self):
        """Return the hardware node's process."""
        return self.procs['hw']

    @property
    def ctrl(self):
        """Return the controller's process (the hardware node's in the haptic graph)."""
        return self.procs.get('ctrl', self.procs['hw'])

    def ready(self, since=None, timeout=START):
        """Wait until joint states and controller states flow; return whether they do."""
        since = wall() if since is None else since
        probe = self.probe

        def flowing():
            return (any(r[0] >= since for r in probe.joints[-5:]) and len(probe.joints) > 20
                    and any(s[0] >= since for s in probe.states[-5:]))
        ok = probe.spin_until(lambda: flowing() or any(not p.alive()
                                                       for p in self.procs.values()), timeout)
        return ok and flowing()

    def loop_pid(self):
        """Return the pid of the hardware node's loop child."""
        return kit.loop_child(self.hw.pid, self.probe.latest_diag('loop_pid'))

    def logs(self):
        """Return the tail of every log."""
        return '\n'.join(f'--- {p.name}\n{p.log()[-3000:]}' for p in self.procs.values())

    def close(self):
        """Stop every process."""
        for proc in self.procs.values():
            proc.close()


_HAPTIC = {}


def haptic_yaml():
    """Return config/haptic_loop.yaml's parameters."""
    if not _HAPTIC:
        import yaml
        from ament_index_python.packages import get_package_share_directory
        path = os.path.join(get_package_share_directory('fivebar_controller'), 'config',
                            'haptic_loop.yaml')
        with open(path) as stream:
            _HAPTIC.update(yaml.safe_load(stream)['/**']['ros__parameters'])
    return dict(_HAPTIC)


def sim_device_available():
    """Return whether fake_hardware_node declares ``sim_device`` (the device process)."""
    try:
        from fivebar_daq.params import FAKE_HARDWARE_SPEC
    except ImportError:
        return False
    return any(p.name == 'sim_device' for p in FAKE_HARDWARE_SPEC.params) and any(
        p.name == 'hardware_watchdog_timeout' for p in FAKE_HARDWARE_SPEC.params)


def ms(seconds):
    """Format seconds as ms."""
    return 'n/a' if seconds is None or not math.isfinite(seconds) else f'{1e3 * seconds:.0f} ms'


def sec(seconds):
    """Format seconds as s."""
    return 'n/a' if seconds is None or not math.isfinite(seconds) else f'{seconds:.2f} s'


# --------------------------------------------------------------------------- the faults

class Case:
    """A fault: a name, the graphs it applies to, the parameters it needs, its injection."""

    def __init__(self, name, graphs, run, extra=None, needs=None):
        """``run(ctx)`` injects the fault and returns (safe, recovery, notes)."""
        self.name, self.graphs, self.run = name, graphs, run
        self.extra = extra or (lambda ctx: {})
        self.needs = needs


class Context:
    """What a fault's ``run`` gets: the graph, the probe, the points and the options."""

    def __init__(self, graph, a, b, args):
        """Keep the parts."""
        self.graph, self.probe, self.a, self.b, self.args = graph, graph.probe, a, b, args
        self.band = args.band * 1e-3
        self.t_inj = None

    def recover(self, since, what=''):
        """Return the recovery text: settled within the band of B after ``since``."""
        coarse = {'band': self.args.coarse * 1e-3}
        t = self.probe.settled(self.b, since, self.band, self.args.hold, coarse=coarse)
        c = (f'; {self.args.coarse:g} mm: {sec(max(0.0, coarse["t"] - since))}'
             if coarse['t'] is not None else f'; {self.args.coarse:g} mm: not reached')
        if t is None:
            last = self.probe.joints[-1] if self.probe.joints else None
            where = ''
            if last is not None:
                x, y = self.probe.point(last)
                where = (f'; last sample {1e3 * math.hypot(x - self.b[0], y - self.b[1]):.1f} mm '
                         f'from B at θ = ({last[3]:.3f}, {last[4]:.3f}) rad, τ = ({last[1]:.4f}, '
                         f'{last[2]:.4f}) N·m')
            return (f'{what + ": " if what else ""}not within {TIMEOUT:g} s{c}{where}'), None
        text = sec(max(0.0, t - since))
        if self.t_inj is not None and abs(since - self.t_inj) > 1e-3:
            text += f' ({sec(t - self.t_inj)} from injection)'
        text += c
        return (f'{what}: {text}' if what else text), t

    def safe_from_stream(self, t0, timeout=5.0):
        """Return the time from ``t0`` to the first zero-effort sample (s), or None."""
        t = self.probe.first_zero(t0, timeout)
        return None if t is None else t - t0


def case_reference(ctx):
    """No fault: the step's own time into the band (the reference for every recovery)."""
    text, _ = ctx.recover(ctx.t_start)
    return 'n/a (no fault)', text, 'the step A → B itself, from the target'


def case_ctrl_sigkill(ctx):
    """Kill the controller (SIGKILL): the DAQ's command watchdog; restart it."""
    g = ctx.graph
    ctx.t_inj = wall()
    os.kill(g.ctrl.pid, signal.SIGKILL)
    safe = ctx.safe_from_stream(ctx.t_inj)
    g.ctrl.close()
    t_restart = wall()
    g.start('ctrl')
    up = g.ready(t_restart)
    t_up = wall()
    if not up or not ctx.probe.target(ctx.b):
        return ms(safe), 'process restart: did not come up', g.logs()[-300:]
    text, _ = ctx.recover(t_restart, 'process restart')
    return ms(safe), text, (f'command watchdog {g.params("hw").get("command_timeout", 0.05)}'
                            f' s; restart to joint states flowing {sec(t_up - t_restart)}')


def _sigstop(ctx, proc, stop_s=0.5):
    ctx.t_inj = wall()
    os.kill(proc.pid, signal.SIGSTOP)
    try:
        ctx.probe.spin(stop_s)  # the stimulus: the hang itself
    finally:
        os.kill(proc.pid, signal.SIGCONT)
    return wall()


def case_ctrl_sigstop(ctx):
    """Stop the controller 0.5 s (SIGSTOP): the watchdog zeroes; it resumes on its own."""
    t_cont = _sigstop(ctx, ctx.graph.ctrl)
    safe = ctx.safe_from_stream(ctx.t_inj)
    text, _ = ctx.recover(t_cont, 'on its own after SIGCONT')
    return ms(safe), text, 'stopped 0.5 s'


def _loop_report(path, timeout=10.0):
    if not testing.wait_for(lambda: os.path.exists(path) and os.path.getsize(path) > 0,
                            timeout):
        return None
    testing.wait_for(lambda: False, 0.1)  # let the writer finish the file
    try:
        with open(path) as stream:
            return json.load(stream)
    except (OSError, ValueError):
        return None


def case_hw_sigkill(ctx):
    """Hardware-node SIGKILL: the loop notices its parent's death; the node restarted."""
    g = ctx.graph
    loop_pid = g.loop_pid()
    t_kill = time.monotonic()
    ctx.t_inj = wall()
    os.kill(g.hw.pid, signal.SIGKILL)  # the node only: its loop is in a group of its own
    report = _loop_report(g.report)
    safe = None
    notes = []
    if report is not None:
        safe = float(report.get('t_safe', math.nan)) - t_kill
        notes.append(f'loop report: {report.get("state")}, "{report.get("reason")}", outputs '
                     f'{report.get("output_volts")} V, enabled {report.get("enabled")}')
    else:
        notes.append('no loop report')
    if loop_pid:
        kit.wait_gone(loop_pid, 5.0)
    g.hw.close()
    t_restart = wall()
    g.start('hw')
    if not g.ready(t_restart):
        return ms(safe), 'process restart: did not come up', '; '.join(notes)
    t_up = wall()
    if g.kind == 'haptic':
        ctx.probe.target(ctx.b)
    text, _ = ctx.recover(t_restart, 'process restart')
    notes.append(f'restart to joint states {sec(t_up - t_restart)}; the plant restarts at home')
    return ms(safe), text, '; '.join(notes)


def case_hw_sigstop(ctx):
    """Hardware-node SIGSTOP 0.5 s: the loop's heartbeat expires, 0 V; resumes after."""
    g = ctx.graph
    before = ctx.probe.latest_diag('heartbeat_expiries')
    t_cont = _sigstop(ctx, g.hw)
    safe = ctx.safe_from_stream(ctx.t_inj)
    text, _ = ctx.recover(t_cont, 'on its own after SIGCONT')
    ctx.probe.spin_until(lambda: ctx.probe.latest_diag('heartbeat_expiries') != before, 3.0)
    return ms(safe), text, (f'heartbeat_timeout {g.params("hw").get("heartbeat_timeout", 0.2)}'
                            f' s; heartbeat_expiries {before} → '
                            f'{ctx.probe.latest_diag("heartbeat_expiries")}')


def _reconfigure(ctx):
    """
    Configure + activate the hardware node once it reports unconfigured.

    Returns (ok, wall time of the request).
    """
    from lifecycle_msgs.msg import Transition
    p = ctx.probe
    n = len(p.diag)
    p.spin_until(lambda: any(d[3].get('lifecycle_state') == 'unconfigured'
                             for d in p.diag[n - 1:]), 10.0)
    t0 = wall()
    ok = (p.transition(p.hw_lifecycle, Transition.TRANSITION_CONFIGURE)
          and p.transition(p.hw_lifecycle, Transition.TRANSITION_ACTIVATE))
    return ok, t0


def case_loop_sigkill(ctx):
    """Loop process SIGKILL, in-process plant: the node reports; lifecycle restart."""
    g, p = ctx.graph, ctx.probe
    pid = g.loop_pid()
    n = len(p.diag)
    ctx.t_inj = wall()
    os.kill(pid, signal.SIGKILL)
    reported = p.spin_until(lambda: any(d[1] == 2 for d in p.diag[n:]), 10.0)
    t_rep = next((d[0] for d in p.diag[n:] if d[1] == 2), None)
    message = next((d[2] for d in p.diag[n:] if d[1] == 2), '')
    ok, t0 = _reconfigure(ctx)
    if not ok:
        return 'n/a (the plant dies with the loop)', 'configure + activate refused', message
    if g.kind == 'haptic' or not p.spin_until(lambda: p.states and p.states[-1][0] > t0, 5):
        p.target(ctx.b)
    text, _ = ctx.recover(t0, 'lifecycle configure + activate')
    delay = ms(t_rep - ctx.t_inj) if reported else 'n/a'
    return ('n/a in this simulation (the plant dies with the loop; rig: the DAQ holds the '
            'last voltage)'), text, f'node reports in {delay}: "{message[:120]}"'


def _device_extra(ctx, watchdog):
    name = f'fivebar_simdev_bench_{os.getpid()}_{time.monotonic_ns() % 10 ** 9}'
    return {'sim_device': 'process', 'sim_device_name': name,
            'hardware_watchdog_timeout': watchdog, 'sim_device_timeout': 5.0}


def _device_case(ctx, watchdog):
    from fivebar_daq.sim_device import DeviceMonitor, process_alive
    g, p = ctx.graph, ctx.probe
    name = g.extra['sim_device_name']
    monitor = DeviceMonitor(name)
    try:
        pid = g.loop_pid()
        t_kill = time.monotonic()
        ctx.t_inj = wall()
        before = monitor.status()
        os.kill(pid, signal.SIGKILL)
        if watchdog:
            if not testing.wait_for(lambda: monitor.status()['expired'] == 1.0, 5.0,
                                    interval=0.002):
                safe = 'not within 5 s'
            else:
                st = monitor.status()
                safe = ms(st['t_expired'] - t_kill)
            st = monitor.status()
            note = (f'hardware watchdog {watchdog:g} s: device enable {st["enable"]:g}, '
                    f'torque {st["tau0"]:.4g}/{st["tau1"]:.4g} N·m')
        else:
            testing.wait_for(lambda: monitor.status()['t'] > t_kill + 1.0, 5.0)
            st = monitor.status()
            held = st['enable'] == 1.0 and (st['tau0'] != 0.0 or st['tau1'] != 0.0)
            safe = ('never: 1 s later the device still drives the last torque '
                    f'({st["tau0"]:.4g}/{st["tau1"]:.4g} N·m, enable high)' if held else
                    f'device enable {st["enable"]:g}, torque {st["tau0"]:.4g}')
            note = (f'no hardware watchdog (the rig\'s hazard); before the kill '
                    f'{before["tau0"]:.4g}/{before["tau1"]:.4g} N·m')
        ok, t0 = _reconfigure(ctx)
        if not ok:
            return safe, 'configure + activate refused', note
        if g.kind == 'haptic' or not p.spin_until(lambda: p.states and p.states[-1][0] > t0, 5):
            p.target(ctx.b)
        moved = monitor.status()
        note += (f'; the mechanism at ({moved["q0"]:.3f}, {moved["q1"]:.3f}) rad when the new '
                 f'loop took over (before the kill ({before["q0"]:.3f}, {before["q1"]:.3f}))')
        text, t = ctx.recover(t0, 'lifecycle configure + activate (same device)')
        if t is None:
            note += ('; the new loop\'s counters start at initial_angle_deg wherever the '
                     'mechanism is (incremental encoders): after it moved unattended the '
                     'controller works from wrong angles: requires re-homing')
        return safe, text, note
    finally:
        dev_pid = monitor.pid
        monitor.close()
        ctx.device_pid = dev_pid
        ctx.device_alive = process_alive


def case_device_no_watchdog(ctx):
    """Loop SIGKILL with the device process, no hardware watchdog: the voltage is held."""
    return _device_case(ctx, 0.0)


def case_device_watchdog(ctx):
    """Loop SIGKILL with the device process and its hardware watchdog (0.1 s)."""
    return _device_case(ctx, 0.1)


def case_estop(ctx):
    """E-stop during motion, reset after ``--estop-hold`` s."""
    p = ctx.probe
    ctx.t_inj = wall()
    ok = p.trigger(p.estop)
    safe = ctx.safe_from_stream(ctx.t_inj)
    p.spin(ctx.args.estop_hold)  # the e-stop's own duration
    t_reset = wall()
    ok = p.trigger(p.reset) and ok
    text, _ = ctx.recover(t_reset, 'reset')
    return ms(safe), text, (f'latched {t_reset - ctx.t_inj:.2f} s (the reset called after '
                            f'{ctx.args.estop_hold:g} s and the probe\'s own lag) then '
                            f'/fivebar/reset; services {"ok" if ok else "FAILED"}')


def _flood(ctx, msg, what):
    """Publish ``msg`` on /fivebar/effort_command at up to 1 kHz for ``--flood`` s."""
    p = ctx.probe
    d0 = {k: p.latest_diag(k) for k in ('commands_rejected', 'watchdog_trips')}
    ctx.t_inj = wall()
    i0 = len(p.joints)
    end = time.monotonic() + ctx.args.flood
    sent = 0
    while time.monotonic() < end:
        p.effort_pub.publish(msg)
        sent += 1
        p.spin(0.001)
    t_end = wall()
    p.caught_up(t_end)
    rows = [r for r in p.joints[i0:] if ctx.t_inj <= r[0] <= t_end]
    zeros = sum(1 for r in rows if r[1] == 0.0 and r[2] == 0.0)
    finite = all(math.isfinite(r[1]) and math.isfinite(r[2]) for r in rows)
    peak = max((max(abs(r[1]), abs(r[2])) for r in rows), default=math.nan)
    first = next((r[0] for r in rows if r[1] == 0.0 and r[2] == 0.0), None)
    text, _ = ctx.recover(t_end, 'after the flood')
    n = len(p.diag)
    p.spin_until(lambda: len(p.diag) > n + 1, 3.0)  # readings after the flood
    d1 = {k: p.latest_diag(k) for k in d0}

    def delta(k):
        try:
            return f'{float(d1[k]) - float(d0[k]):.0f}'
        except (TypeError, ValueError):
            return 'n/a'
    limit = p.latest_diag('torque_limit_nm', '?')
    safe = ('output kept (no zero sample)' if first is None else
            f'each rejected command → 0: first in {ms(first - ctx.t_inj)}')
    share = 100.0 * zeros / len(rows) if rows else math.nan
    if ctx.graph.kind == 'haptic':
        what += ' (the loop runs the law: it reads no topic command)'
    return safe, text, (f'{sent} {what} ({ctx.args.flood:g} s): rejected '
                        f'{delta("commands_rejected")}, watchdog trips '
                        f'{delta("watchdog_trips")}; {len(rows)} samples, {share:.0f} % at 0, '
                        f'all finite {finite}, max |τ| {peak:.4g} N·m (limit {limit})')


def case_flood_oversized(ctx):
    """Effort commands of 10^5 elements (800 kB each) during motion."""
    from sensor_msgs.msg import JointState
    return _flood(ctx, JointState(name=['theta1', 'theta2'], effort=[0.01] * 100_000),
                  'commands of 10^5 efforts')


def case_flood_nan(ctx):
    """Flood NaN effort commands during motion."""
    from sensor_msgs.msg import JointState
    return _flood(ctx, JointState(name=['theta1', 'theta2'], effort=[math.nan, math.nan]),
                  'NaN commands')


def case_flood_huge(ctx):
    """1e6 N·m effort commands (beyond the sanity bound) during motion."""
    from sensor_msgs.msg import JointState
    return _flood(ctx, JointState(name=['theta1', 'theta2'], effort=[1e6, -1e6]),
                  '1e6 N·m commands')


def case_hostile_target(ctx):
    """Hostile targets (NaN, inf, 1 m away, another frame) during motion to B."""
    p = ctx.probe
    from sensor_msgs.msg import JointState
    ctx.t_inj = wall()
    i0 = len(p.states)
    sent = 0
    for _ in range(50):
        for point, frame in (((math.nan, 0.1), ''), ((math.inf, -math.inf), ''),
                             ((1.0, 1.0), ''), ((ctx.a[0], ctx.a[1]), 'world')):
            p.publish_target(point, frame)
            sent += 1
        p.joint_target_pub.publish(JointState(name=['theta1', 'theta2'],
                                              position=[math.nan, 1e308]))
        p.joint_target_pub.publish(JointState(name=['theta1'], position=[0.5]))
        sent += 2
        p.spin(0.01)
    t_end = wall()
    text, _ = ctx.recover(ctx.t_inj, 'target kept')
    moved = [s for s in p.states[i0:]
             if abs(s[1] - ctx.b[0]) > 1e-9 or abs(s[2] - ctx.b[1]) > 1e-9]
    return ('n/a (refused: the set point never moved)' if not moved else
            f'SET POINT MOVED in {len(moved)} states'), text, (
        f'{sent} hostile targets in {sec(t_end - ctx.t_inj)}; controller states with another '
        f'target: {len(moved)} of {len(p.states) - i0}')


def case_hand_force(ctx):
    """Apply a 10^4 N hand force (/fivebar/external_force) for 1 s during motion."""
    from geometry_msgs.msg import WrenchStamped
    p = ctx.probe
    msg = WrenchStamped()
    msg.header.frame_id = 'fivebar_base'
    msg.wrench.force.x = 1e4
    ctx.t_inj = wall()
    i0 = len(p.joints)
    end = time.monotonic() + 1.0
    while time.monotonic() < end:
        p.force_pub.publish(msg)
        p.spin(0.02)
    msg.wrench.force.x = 0.0
    p.force_pub.publish(msg)
    t_end = wall()
    p.caught_up(t_end)
    rows = [r for r in p.joints[i0:] if ctx.t_inj <= r[0] <= t_end]
    finite = all(all(math.isfinite(v) for v in r) for r in rows)
    speeds = [math.dist(p.point(r0), p.point(r1)) / (r1[0] - r0[0])
              for r0, r1 in zip(rows, rows[1:]) if r1[0] > r0[0]]
    text, _ = ctx.recover(t_end, 'after the force')
    ignored = 'external force ignored' in ctx.graph.hw.log()
    return (('refused (node log: "external force ignored"): n/a' if ignored else
             'NOT refused (no "external force ignored" in the node log)'), text, (
        f'{len(rows)} samples during the force, all finite {finite}, peak end-effector speed '
        f'{max(speeds, default=math.nan):.3f} m/s; joint states flowing after: '
        f'{bool(p.joints) and p.joints[-1][0] > t_end}'))


def case_deactivate(ctx):
    """Deactivate the controller during motion, activate again after 0.5 s, re-send B."""
    from lifecycle_msgs.msg import Transition
    p = ctx.probe
    ctx.t_inj = wall()
    ok = p.transition(p.ctrl_lifecycle, Transition.TRANSITION_DEACTIVATE)
    safe = ctx.safe_from_stream(ctx.t_inj)
    p.spin(0.5)  # inactive this long
    t_act = wall()
    ok = p.transition(p.ctrl_lifecycle, Transition.TRANSITION_ACTIVATE) and ok
    p.target(ctx.b)  # a fresh PID has no target
    text, _ = ctx.recover(t_act, 'activate + target re-sent')
    return ms(safe), text, (f'inactive {t_act - ctx.t_inj:.2f} s; transitions '
                            f'{"ok" if ok else "FAILED"}')


CASES = [
    Case('none (reference step)', ('split', 'haptic'), case_reference),
    Case('controller SIGKILL', ('split',), case_ctrl_sigkill),
    Case('controller SIGSTOP 0.5 s', ('split',), case_ctrl_sigstop),
    Case('hardware node SIGKILL', ('split', 'haptic'), case_hw_sigkill),
    Case('hardware node SIGSTOP 0.5 s', ('split', 'haptic'), case_hw_sigstop),
    Case('loop process SIGKILL', ('split', 'haptic'), case_loop_sigkill),
    Case('loop SIGKILL, device process, no hardware watchdog', ('split', 'haptic'),
         case_device_no_watchdog, extra=lambda ctx: _device_extra(ctx, 0.0), needs='device'),
    Case('loop SIGKILL, device process, hardware watchdog 0.1 s', ('split', 'haptic'),
         case_device_watchdog, extra=lambda ctx: _device_extra(ctx, 0.1), needs='device'),
    Case('e-stop during motion + reset', ('split', 'haptic'), case_estop),
    Case('flood: 10^5-element effort commands', ('split', 'haptic'), case_flood_oversized),
    Case('flood: NaN effort commands', ('split', 'haptic'), case_flood_nan),
    Case('flood: 1e6 N·m effort commands', ('split', 'haptic'), case_flood_huge),
    Case('hostile targets', ('split', 'haptic'), case_hostile_target),
    Case('10^4 N hand force', ('split', 'haptic'), case_hand_force),
    Case('controller deactivate/activate', ('split', 'haptic'), case_deactivate),
]


def run_case(case, kind, args, rclpy, kin, tmp, a, b):
    """Run one fault on a fresh graph; return (safe, recovery, notes, wall s, load)."""
    context = rclpy.Context()
    rclpy.init(context=context)
    probe = Probe(rclpy, context, kin)
    t_wall = time.monotonic()
    load0 = kit.loadavg()
    holder = type('Holder', (), {})()
    holder.graph = None
    ctx = None
    try:
        extra = case.extra(None)
        graph = Graph(kind, probe, extra=extra, tmp=tmp)
        holder.graph = graph
        graph.start()
        if not graph.ready():
            return 'graph did not come up', '', graph.logs()[-600:].replace('\n', ' '), \
                time.monotonic() - t_wall, load0
        ctx = Context(graph, a, b, args)
        if not probe.target(a):
            return 'target A not carried', '', '', time.monotonic() - t_wall, load0
        if probe.settled(a, wall(), ctx.band, args.hold) is None:
            return f'did not settle at A within {TIMEOUT:g} s', '', '', \
                time.monotonic() - t_wall, load0
        ctx.t_start = wall()
        if not probe.target(b):
            return 'target B not carried', '', '', time.monotonic() - t_wall, load0
        if not probe.moving(a, args.moving * 1e-3):
            return f'did not move {args.moving:g} mm', '', '', time.monotonic() - t_wall, load0
        safe, recovery, notes = case.run(ctx)
        return safe, recovery, notes, time.monotonic() - t_wall, load0
    except Exception as exc:  # noqa: B902 - one failed case must not end the matrix
        logs = holder.graph.logs()[-600:].replace('\n', ' ') if holder.graph else ''
        return f'ERROR {type(exc).__name__}: {exc}', '', logs, time.monotonic() - t_wall, load0
    finally:
        if holder.graph is not None:
            loop = None
            try:
                loop = holder.graph.loop_pid()
            except Exception:  # noqa: B902
                pass
            holder.graph.close()
            if loop:
                kit.warn_if_alive(loop, f'the loop process of {kind}')
        dev = getattr(ctx, 'device_pid', None) if ctx is not None else None
        if dev:
            alive = ctx.device_alive
            if not testing.wait_for(lambda: not alive(dev), 15.0):  # its no-client timeout
                print(f'WARNING: device process {dev} outlived its timeout: SIGTERM', flush=True)
                os.kill(dev, signal.SIGTERM)
        probe.close()
        rclpy.try_shutdown(context=context)


def main(argv=None):
    """Run the matrix and print the table."""
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument('--graphs', nargs='+', default=['split', 'haptic'],
                        choices=['split', 'haptic'])
    parser.add_argument('--faults', nargs='+', default=None,
                        help='substrings of fault names to run (default: all)')
    parser.add_argument('--repeat', type=int, default=1, help='repetitions of each fault')
    parser.add_argument('--band', type=float, default=1.0, help='tracking band (mm)')
    parser.add_argument('--coarse', type=float, default=5.0,
                        help='a second, coarse band (mm), reported beside')
    parser.add_argument('--hold', type=float, default=0.2, help='s inside the band: tracking')
    parser.add_argument('--step', type=float, default=20.0, help='A → B step (mm)')
    parser.add_argument('--moving', type=float, default=3.0,
                        help='inject once the end effector moved this far (mm)')
    parser.add_argument('--estop-hold', type=float, default=1.0, help='s latched')
    parser.add_argument('--flood', type=float, default=2.0, help='s of command flood')
    args = parser.parse_args(argv)
    import rclpy
    from fivebar_kinematics import rig
    from fivebar_kinematics.kinematics import FiveBarKinematics
    kin = FiveBarKinematics()
    a = tuple(float(v) for v in kin.forward(np.array(rig.HOME_ANGLES)))
    b = (a[0], a[1] - args.step * 1e-3)
    domain = testing.setup_test_domain()
    device = sim_device_available()
    print(kit.machine_line('bench_fault_matrix'))
    print(f'graphs {" ".join(args.graphs)}; A = home ({1e3 * a[0]:.1f}, {1e3 * a[1]:.1f}) mm, '
          f'B = ({1e3 * b[0]:.1f}, {1e3 * b[1]:.1f}) mm; injected after {args.moving:g} mm of '
          f'motion; tracking: within {args.band:g} mm for {args.hold:g} s; device process '
          f'(sim_device) {"available" if device else "NOT in this build: those rows skipped"}; '
          f'ROS_DOMAIN_ID {domain} (LOCALHOST)', flush=True)
    t0 = time.monotonic()
    load_start = kit.loadavg()
    rows = []
    with tempfile.TemporaryDirectory(prefix='fivebar-faults-') as tmp:
        for kind in args.graphs:
            for case in CASES:
                if kind not in case.graphs:
                    continue
                if args.faults and not any(f.lower() in case.name.lower() for f in args.faults):
                    continue
                if case.needs == 'device' and not device:
                    rows.append([kind, case.name, 'skipped', 'skipped',
                                 'sim_device not in this build'])
                    continue
                for rep in range(args.repeat):
                    safe, recovery, notes, seconds, load0 = run_case(case, kind, args, rclpy,
                                                                     kin, tmp, a, b)
                    print(f'[{kit.now_text()}] {kind:6s} {case.name}: safe {safe}; recovery '
                          f'{recovery}; {notes}; case {seconds:.1f} s, load {load0} -> '
                          f'{kit.loadavg()}', flush=True)
                    rows.append([kind, case.name + (f' #{rep + 1}' if args.repeat > 1 else ''),
                                 safe, recovery, notes])
    print()
    print(kit.machine_line('bench_fault_matrix done'))
    print(f'run {time.monotonic() - t0:.0f} s, load {load_start} -> {kit.loadavg()}; split: '
          'fake_hardware_node + pid_controller_node at 200 Hz (defaults); haptic: '
          'haptic_loop_node, config/haptic_loop.yaml (1 kHz, law in the loop process)')
    print()
    print(kit.markdown_table(['graph', 'fault', 'time to safe output', 'recovery', 'notes'],
                             rows))
    return 0


if __name__ == '__main__':
    sys.exit(main())
