#!/usr/bin/env python3
"""
Benchmark of the force controller: cycle time, stable stiffness, graph latency (prints figures).

1. Compute time of one force-mode cycle of the controller core, in process:
   ``FiveBarController.update`` in mode 'force' with the node's haptic scene (spring, wall,
   workspace boundary and viscous field all enabled, friction feed-forward on, set through
   ``HapticSetup`` as the node does) at random configurations: mean, p50 and p99 in µs.
2. The largest stable virtual-wall stiffness at 200 Hz and 1 kHz for the node's default wall
   (normal (0, 1), surface y = 0.17 m) and damping, measured on ``fivebar_dynamics.plant`` with
   ``stability.find_max_stable_stiffness`` and the ROS-graph model
   (``WallExperiment.node``: 20 Hz filtered velocity, one period of delay), next to the bound
   the node enforces (passivity with the same delay and filter, b over the wall and its 30 mm
   band) and the literal Colgate–Schenkel bound 2(b − B)/T; the 1 kHz / 200 Hz ratios.
3. Joint-state → effort-command latency on the live graph (fake_hardware_node at
   ``rate_hz`` and force_controller_node with ``control_rate_hz`` = the same rate, the wall on
   and the simulated hand pushing into it, so every cycle renders contact): the effort command
   carries the stamp of the joint state it answers, so latency = receive time − stamp
   (middleware reception timestamp and callback time), p50/p99; also the DAQ's achieved rate
   and the share of joint states answered (effort commands received / the DAQ's cycle count
   from /diagnostics: /joint_states is recorded only with ``--joint-states``, because a second
   1 kHz subscriber in this process competes for the two cores). The processes run with
   ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and a ROS domain of their own
   (``fivebar_testing.harness``).

Usage: ``python3 bench/bench_force_node.py [--cycles N] [--quick] [--skip stability graph]``
(the graph part needs the workspace built and sourced).
"""

import argparse
import os
import platform
import sys
import time

import numpy as np

try:
    from fivebar_controller.controller import FiveBarController
except ImportError:  # run from a source checkout without the workspace sourced
    here = os.path.dirname(os.path.abspath(__file__))
    for rel in ('..', '../../fivebar_kinematics', '../../fivebar_dynamics',
                '../../fivebar_parameters', '../../fivebar_analysis', '../../fivebar_daq'):
        sys.path.insert(0, os.path.join(here, rel))
    from fivebar_controller.controller import FiveBarController

from fivebar_controller import stability  # noqa: I100
from fivebar_controller.haptic_setup import HapticSetup
from fivebar_controller.params import HAPTIC_SPEC
from fivebar_dynamics.plant import FiveBarPlant
from fivebar_kinematics.kinematics import FiveBarKinematics

#: The node's default wall, and a push of the simulated hand into it.
DEFAULT = HAPTIC_SPEC.defaults()
PUSH = 0.3  # N


def _stats(us):
    us = np.asarray(us, dtype=float)
    return float(us.mean()), float(np.percentile(us, 50)), float(np.percentile(us, 99))


# ---------------------------------------------------------------------- 1. cycle time
def bench_cycle(cycles):
    """Print the per-cycle compute time of the force mode of the controller core."""
    kin = FiveBarKinematics()
    core = FiveBarController(kin, mode='force', switch_time=0.0)
    setup = HapticSetup(kin)
    setup.apply(core, {'spring.enabled': True, 'wall.enabled': True, 'boundary.enabled': True,
                       'viscous.damping': 0.02, 'compensation.friction': 0.2,
                       'wall.stiffness': 5.0})
    core.set_force_command((0.1, -0.05))
    rng = np.random.default_rng(0)
    pts = np.column_stack((rng.uniform(-0.02, 0.1, cycles), rng.uniform(0.06, 0.19, cycles)))
    thetas = kin.inverse(pts)
    thetas = thetas[np.all(np.isfinite(thetas), axis=1)]
    rates = rng.normal(0.0, 1.0, thetas.shape)
    clock = time.perf_counter_ns
    times = np.empty(len(thetas))
    t = 0.0
    for i, (theta, rate) in enumerate(zip(thetas.tolist(), rates.tolist())):
        t += 0.005
        if not i % 20:  # the user streams the command (it expires after 0.5 s): untimed
            core.set_force_command((0.1, -0.05))
        c0 = clock()
        core.update(t, theta, rate)
        times[i] = clock() - c0
    mean, p50, p99 = _stats(times / 1e3)
    print(f'force-mode cycle of FiveBarController.update (spring + wall + boundary + viscous '
          f'+ friction feed-forward), {len(times)} random configurations, Python '
          f'{platform.python_version()} {platform.machine()}:')
    print(f'  mean {mean:.1f} µs   p50 {p50:.1f} µs   p99 {p99:.1f} µs')
    return mean, p50, p99


# ---------------------------------------------------------------------- 2. stiffness
def bench_stability(quick, offsets=(None, 0.12)):
    """Print the largest stable stiffness of floor walls at 200 Hz and 1 kHz."""
    kin = FiveBarKinematics()
    setup = HapticSetup(kin)
    normal, depth = DEFAULT['wall.normal'], DEFAULT['passivity.wall_depth']
    print('\nlargest stable stiffness K_stable (N/m, plant model, ROS-graph sensing: 20 Hz '
          'filtered velocity, 1 period delay, pushed with '
          f'{PUSH} N) vs the bound the node enforces K_node (same delay and filter) and the '
          'literal Colgate bound K_lit = 2(b − B)/T:')
    rows = {}
    for offset in offsets:
        offset = DEFAULT['wall.offset'] if offset is None else offset
        b = setup.wall_damping(normal, offset, depth)
        b_line = setup.wall_damping(normal, offset, 0.0)
        exp = stability.WallExperiment.node(normal=tuple(normal),
                                            contact_point=(0.04, offset), push_force=PUSH,
                                            **(dict(duration=2.0) if quick else {}))
        print(f'wall normal {tuple(normal)}, surface y = {offset} m'
              f'{" (the default)" if offset == DEFAULT["wall.offset"] else ""}: b = {b:.4f} '
              f'N·s/m (worst over the wall and {depth * 1e3:g} mm behind it; {b_line:.4f} on '
              'its line)')
        print(f'  {"B N·s/m":>8} {"rate":>6} {"K_stable":>9} {"K_node":>8} {"K_lit":>8} '
              f'{"stable/node":>12}')
        for damping in (0.0, DEFAULT['wall.damping']):
            for rate in (200.0, 1000.0):
                alpha = stability.velocity_filter_alpha(
                    DEFAULT['passivity.velocity_cutoff_hz'], rate)
                search = stability.find_max_stable_stiffness(
                    FiveBarPlant, rate, damping, exp, k_min=2.0,
                    rel_tol=0.1 if quick else 0.03)
                k_node = stability.max_passive_stiffness(1.0 / rate, b, damping, 1, alpha)
                k_lit = stability.max_passive_stiffness(1.0 / rate, b, damping)
                rows[offset, damping, rate] = (search.max_stable, k_node, k_lit)
                print(f'  {damping:8.3f} {rate:6.0f} {search.max_stable:9.1f} {k_node:8.1f} '
                      f'{k_lit:8.1f} {search.max_stable / k_node:12.2f}')
            s200, n200, l200 = rows[offset, damping, 200.0]
            s1k, n1k, l1k = rows[offset, damping, 1000.0]
            print(f'  B = {damping:g}: 1 kHz / 200 Hz: measured {s1k / s200:.2f}, node bound '
                  f'{n1k / n200:.2f}, literal bound {l1k / l200:.2f}')
    key = (DEFAULT['wall.offset'], DEFAULT['wall.damping'], 200.0)
    if key in rows:
        k = DEFAULT['wall.stiffness']
        print(f'default wall K = {k:g} N/m, B = {DEFAULT["wall.damping"]:g} N·s/m: '
              f'{k / rows[key][1]:.2f} of the node bound and {k / rows[key][0]:.2f} of the '
              'measured limit at 200 Hz')
    return rows


# ---------------------------------------------------------------------- 3. latency
class Recorder:
    """Subscriber node recording stamps and receive times of joint states and efforts."""

    def __init__(self, rclpy, joint_states=False):
        """Create the node, the subscriptions and the hand publisher."""
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import WrenchStamped
        from rclpy.qos import QoSProfile
        from sensor_msgs.msg import JointState
        self.rclpy = rclpy
        self.node = rclpy.create_node('bench_force_node')
        self.recording = False
        self.data = {'joint_states': [], 'effort_command': []}
        self.seen = {'joint_states': 0, 'effort_command': 0}
        self.diagnostics = {}
        qos = QoSProfile(depth=1000)
        if joint_states:  # a second 1 kHz subscription: on 2 cores it slows the graph down
            self.node.create_subscription(JointState, '/joint_states',
                                          self._make('joint_states'), qos)
        self.node.create_subscription(JointState, '/fivebar/effort_command',
                                      self._make('effort_command'), qos)
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diagnostics,
                                      10)
        self.hand_pub = self.node.create_publisher(WrenchStamped, '/fivebar/external_force', 10)
        self._wrench = WrenchStamped

    def _make(self, topic):
        rows = self.data[topic]

        def callback(msg, info):
            """Record (stamp, middleware receive time, callback time) in ns."""
            now = time.time_ns()
            self.seen[topic] += 1
            if self.recording:
                stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
                rows.append((stamp, int(info.get('received_timestamp', 0) or 0), now))
        return callback

    def _on_diagnostics(self, msg):
        for status in msg.status:
            if 'I/O loop' in status.name:
                self.diagnostics = {kv.key: kv.value for kv in status.values}

    def cycles(self):
        """Return the DAQ's cycle count from its latest diagnostics (None before any)."""
        value = self.diagnostics.get('cycles')
        return None if value is None else int(value)

    def hand(self, fx, fy):
        """Make the simulated hand push with (fx, fy) N."""
        msg = self._wrench()
        msg.header.frame_id = 'fivebar_base'
        msg.wrench.force.x, msg.wrench.force.y = float(fx), float(fy)
        for _ in range(3):
            self.hand_pub.publish(msg)
            self.spin(0.01)

    def spin(self, seconds):
        """Spin for ``seconds``."""
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.rclpy.spin_once(self.node, timeout_sec=0.005)


def _latency(rows):
    a = np.array(rows, dtype=np.int64).reshape(-1, 3)
    out = {}
    for name, col in (('received', 1), ('callback', 2)):
        valid = a[:, col] > 0
        lat = (a[valid, col] - a[valid, 0]) / 1e6
        if lat.size:
            out[name] = (float(np.percentile(lat, 50)), float(np.percentile(lat, 99)),
                         float(lat.max()))
    return out


def bench_graph(rate_hz, duration, warmup, joint_states=False):
    """Run fake hardware + force controller at ``rate_hz``; return the latency figures."""
    import rclpy
    from fivebar_testing import harness as testing
    domain = testing.setup_test_domain()
    env = testing.ros_env(domain)
    params = {'control_rate_hz': float(rate_hz), 'wall.enabled': True,
              'wall.offset': float(FiveBarKinematics().forward(np.radians([90.0, 90.0]))[1])
              - 0.002}
    procs = [testing.NodeProcess(), testing.NodeProcess()]
    rclpy.init()
    rec = None
    try:
        procs[0].start('fivebar_daq', 'fake_hardware_node',
                       params={'rate_hz': float(rate_hz)}, env=env)
        procs[1].start('fivebar_controller', 'force_controller_node', params=params, env=env)
        rec = Recorder(rclpy, joint_states)
        ok = testing.wait_for(lambda: (rec.spin(0.05) or True)
                              and rec.seen['effort_command'] > 20 and rec.cycles() is not None,
                              timeout=30.0, interval=0.0)
        if not ok:
            raise RuntimeError('the graph did not come up:\n' + '\n'.join(
                f'--- {p.name}\n{p.log()[-2000:]}' for p in procs))
        rec.hand(0.0, -PUSH)  # into the wall 2 mm below home: every cycle renders contact
        rec.spin(warmup)
        cycles0, t0 = rec.cycles(), time.monotonic()  # diagnostics come once a second
        rec.recording = True
        rec.spin(duration)
        rec.recording = False
        cycles1, t1 = rec.cycles(), time.monotonic()
        diagnostics = dict(rec.diagnostics)
        rec.hand(0.0, 0.0)
        dead = [p.name for p in procs if not p.alive()]
        if dead:
            raise RuntimeError(f'{dead} died during the bench')
    finally:
        for proc in reversed(procs):
            proc.close()
        if rec is not None:
            rec.node.destroy_node()
        rclpy.try_shutdown()
    js, ef = rec.data['joint_states'], rec.data['effort_command']
    published = (cycles1 - cycles0) * duration / (t1 - t0)  # joint states in the window
    return {'rate_hz': rate_hz, 'achieved': float(diagnostics.get('rate_hz_achieved', 'nan')),
            'answered': len({r[0] for r in ef}) / max(1.0, published),
            'effort': _latency(ef), 'joint_states': _latency(js) if js else {},
            'count': len(ef), 'domain': domain,
            'jitter_p99_us': diagnostics.get('period_jitter_p99_us', '?')}


def report_graph(result, duration):
    """Print one rate's latency figures."""
    print(f'\n{result["rate_hz"]:g} Hz, {duration:g} s: DAQ achieved {result["achieved"]:.1f} '
          f'Hz (period jitter p99 {result["jitter_p99_us"]} µs), about '
          f'{100 * result["answered"]:.0f} % of the joint states answered ({result["count"]} '
          'effort commands)')
    for key, what in (('effort', 'joint-state stamp → effort command'),
                      ('joint_states', 'joint-state stamp → joint state')):
        for name, (p50, p99, mx) in result[key].items():
            print(f'  {what:36s} {name:9s} p50 {p50:7.3f} ms  p99 {p99:7.3f} ms  '
                  f'max {mx:7.3f} ms')


def main(argv=None):
    """Run the three benchmarks."""
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument('--cycles', type=int, default=20000)
    parser.add_argument('--quick', action='store_true', help='coarser, shorter runs')
    parser.add_argument('--rates', type=float, nargs='+', default=[200.0, 1000.0])
    parser.add_argument('--duration', type=float, default=10.0, help='graph s per rate')
    parser.add_argument('--warmup', type=float, default=2.0)
    parser.add_argument('--skip', nargs='*', default=[], choices=('stability', 'graph'))
    parser.add_argument('--joint-states', action='store_true',
                        help='also record /joint_states (DAQ → subscriber latency)')
    args = parser.parse_args(argv)
    print(f'{platform.python_implementation()} {platform.python_version()} on '
          f'{platform.machine()}, {os.cpu_count()} cores, load average '
          f'{", ".join(f"{v:.2f}" for v in os.getloadavg())}')
    bench_cycle(args.cycles)
    if 'stability' not in args.skip:
        start = time.perf_counter()
        bench_stability(args.quick)
        print(f'(stability search took {time.perf_counter() - start:.0f} s)')
    if 'graph' not in args.skip:
        duration = 3.0 if args.quick else args.duration
        for rate in args.rates:
            result = bench_graph(rate, duration, args.warmup, args.joint_states)
            if rate == args.rates[0]:
                print(f'\nlive graph: ROS_DOMAIN_ID={result["domain"]}, '
                      f'ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST')
            report_graph(result, duration)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
