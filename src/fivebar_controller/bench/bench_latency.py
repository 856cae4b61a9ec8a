#!/usr/bin/env python3
"""
Benchmark: the 200 Hz three-process graph against a bare rclpy ping-pong in the same minutes.

For every rate (``--rates``, default the rig's 200 Hz) and load (``quiet``; ``hogs``: two
``python -c "while True: pass"`` started and stopped by the bench):

1. the graph: fake_hardware_node (``rate_hz``), pid_controller_node (solves the target with its
   own inverse kinematics) and kinematics_node (``--no-kinematics-node``: without it), the
   installed executables in a ROS domain of their own (LOCALHOST, ``fivebar_testing.harness``),
   the thesis step target published; this process subscribes to ``/joint_states`` and
   ``/fivebar/effort_command`` for ``--duration`` s (default 60). The effort command carries
   the stamp of the joint state it answers (CLOCK_REALTIME at the encoder read), so

       latency = receive time of the effort command − its stamp

   covers encoder read → /joint_states → controller → /fivebar/effort_command → this process:
   two hops. Receive time: the middleware's reception timestamp (``received``) and the time
   this process's callback ran (``callback``, adds its executor's delay).
2. the floor, in the same load, right after: a bare rclpy JointState ping-pong between two
   processes (``python -m fivebar_testing.benchkit pong`` echoes; this process pings at the
   same rate, stamped just before each publish, and times the echoes the same way): two hops.

Per run: missing periods in the joint-state stamps (and the largest gap), the share of joint
states answered, latency p50/p99/max of both, the ratio graph / ping-pong at p50 and p99
(issue #10's goal: <= 1.3), the CPU share (100 % = one core; /proc utime+stime) of every graph
process (the hardware node, its loop child, the controller, kinematics_node) and of the pong,
the scheduling the loop obtained (/diagnostics), the date, run length and load average before
and after each part. Ends with a Markdown table for the README.

Usage (built and sourced)::

    python src/fivebar_controller/bench/bench_latency.py [--duration 60] [--rates 200]
        [--loads quiet hogs] [--strategy sleep_spin|busy] [--spin-us US] [--priority 50]
        [--no-kinematics-node] [--param NAME=VALUE ...] [--no-floor]
"""

import argparse
import math
import sys
import time

from fivebar_kinematics import rig
from fivebar_testing import benchkit as kit
from fivebar_testing import harness as testing


def parse_param(text):
    """Parse ``NAME=VALUE`` (VALUE as YAML: numbers, booleans, lists)."""
    import yaml
    name, sep, value = text.partition('=')
    if not sep or not name:
        raise argparse.ArgumentTypeError(f'expected NAME=VALUE, got {text!r}')
    return name, yaml.safe_load(value)


def stamp_ns(msg):
    """Return a message's header stamp in ns."""
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def make_executor(rclpy, context):
    """
    Return the executor of this process's node (the same kind for both parts).

    A SingleThreadedExecutor, as the controller and the pong spin: rclpy's EventsExecutor
    does not pass the message info (the middleware's receive time) to a callback.
    """
    from rclpy.executors import SingleThreadedExecutor
    return SingleThreadedExecutor(context=context)


class Recorder:
    """This process's node in the graph: stamps and receive times of both topics, diag."""

    def __init__(self, rclpy, context):
        """Create the node, the subscriptions, the target publisher and the executor."""
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PointStamped
        from rclpy.qos import QoSDurabilityPolicy, QoSProfile, QoSReliabilityPolicy
        from sensor_msgs.msg import JointState
        self.node = rclpy.create_node('bench_latency', context=context)
        self.recording = False
        self.data = {'joint_states': [], 'effort_command': []}
        self.seen = {'joint_states': 0, 'effort_command': 0}
        self.diag = kit.DiagLog()
        qos = QoSProfile(depth=1000)
        self.node.create_subscription(JointState, '/joint_states',
                                      self._make('joint_states'), qos)
        self.node.create_subscription(JointState, '/fivebar/effort_command',
                                      self._make('effort_command'), qos)
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, 50)
        self.target_pub = self.node.create_publisher(PointStamped, '/fivebar/target', QoSProfile(
            depth=10, reliability=QoSReliabilityPolicy.RELIABLE,
            durability=QoSDurabilityPolicy.VOLATILE))
        self.executor = make_executor(rclpy, context)
        self.executor.add_node(self.node)

    def _make(self, topic):
        """Return the callback of one topic (message + message info)."""
        rows = self.data[topic]

        def callback(msg, info):
            """Record (stamp, middleware receive time, callback time) in ns."""
            now = time.time_ns()
            self.seen[topic] += 1
            if self.recording:
                rows.append((stamp_ns(msg), int(info.get('received_timestamp', 0) or 0), now))
        return callback

    def _on_diag(self, msg):
        for status in msg.status:
            if 'I/O loop' in status.name:
                self.diag.add(msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec,
                              kit.diag_values(status))

    def publish_target(self, point):
        """Publish a Cartesian target as ``ros2 topic pub`` would."""
        from geometry_msgs.msg import PointStamped
        msg = PointStamped()
        msg.header.frame_id = 'fivebar_base'
        msg.point.x, msg.point.y = float(point[0]), float(point[1])
        self.target_pub.publish(msg)

    def spin(self, seconds):
        """Spin for ``seconds``."""
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=min(0.01, max(0.0, end - time.monotonic())))

    def spin_until(self, predicate, timeout):
        """Spin until ``predicate()`` or ``timeout`` s; return it."""
        end = time.monotonic() + timeout
        while not predicate() and time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.01)
        return predicate()

    def close(self):
        """Destroy the executor and the node."""
        self.executor.shutdown()
        self.node.destroy_node()


def hardware_params(rate, args):
    """Return fake_hardware_node's parameters."""
    params = {'rate_hz': float(rate), 'realtime_priority': int(args.priority),
              'diagnostics_period': 1.0}
    if args.strategy is not None:
        params['wait_strategy'] = args.strategy
    if args.spin_us is not None:
        params['spin_us'] = float(args.spin_us)
    params.update(dict(args.param or []))
    return params


def _logs(procs):
    return '\n'.join(f'--- {p.name}\n{p.log()[-3000:]}' for p in procs)


def run_graph(rate, args):
    """Run the graph at ``rate``; return its figures."""
    import numpy as np
    import rclpy
    context = rclpy.Context()
    rclpy.init(context=context)
    procs = {}
    pids = {}
    rec = None
    try:
        rec = Recorder(rclpy, context)
        procs['hardware'] = testing.NodeProcess().start(
            'fivebar_daq', 'fake_hardware_node', params=hardware_params(rate, args))
        if not args.no_kinematics_node:
            procs['kinematics'] = testing.NodeProcess().start('fivebar_kinematics',
                                                              'kinematics_node')
        procs['controller'] = testing.NodeProcess().start('fivebar_controller',
                                                          'pid_controller_node')
        if not rec.spin_until(lambda: rec.seen['effort_command'] > 20 and rec.diag.entries
                              or not all(p.alive() for p in procs.values()), 30.0) or \
                not all(p.alive() for p in procs.values()):
            raise RuntimeError('the graph did not come up:\n' + _logs(procs.values()))
        for _ in range(4):
            rec.publish_target(rig.THESIS_STEP_TARGET)
            rec.spin(0.25)
        rec.spin(args.warmup)
        pids = {name: p.pid for name, p in procs.items()}
        pids['loop'] = kit.loop_child(procs['hardware'].pid, rec.diag.latest('loop_pid'))
        load_before = kit.loadavg()
        meter = kit.CpuMeter(pids).start()
        rec.diag.mark_start()
        rec.recording = True
        rec.spin(args.duration)
        rec.recording = False
        cpu = meter.stop()
        load_after = kit.loadavg()
        n = len(rec.diag.entries)
        rec.spin_until(lambda: len(rec.diag.entries) > n, 3.0)
        rec.diag.mark_end()
        dead = [name for name, p in procs.items() if not p.alive()]
        if dead:
            raise RuntimeError(f'{dead} died during the bench:\n' + _logs(procs.values()))
    finally:
        for proc in reversed(list(procs.values())):
            proc.close()
        if rec is not None:
            rec.close()
        rclpy.try_shutdown(context=context)
    kit.warn_if_alive(pids.get('loop'), 'the loop process of fake_hardware_node')
    js, ef = rec.data['joint_states'], rec.data['effort_command']
    stamps = np.array([r[0] for r in js], dtype=np.int64)
    answered = len({r[0] for r in ef} & set(stamps.tolist()))
    period = 1.0 / rate
    lat = kit.receive_latencies(ef)
    js_lat = kit.receive_latencies(js)
    d = rec.diag
    return {
        'rate_hz': rate, 'seconds': args.duration, 'load_before': load_before,
        'load_after': load_after, 'stamps': kit.stamp_figures(stamps / 1e9, period),
        'answered': 100.0 * answered / max(1, len(js)), 'efforts': len(ef),
        'received': kit.latency_figures(lat['received']),
        'callback': kit.latency_figures(lat['callback']),
        'js_received': kit.latency_figures(js_lat['received']),
        'within_period': 100.0 * float(np.mean(lat['callback'] < 1e3 * period))
        if lat['callback'].size else math.nan,
        'cpu': cpu, 'loop_pid': pids['loop'],
        'loop_rate': d.rate('cycles'), 'overruns': d.delta('overruns'),
        'scheduling': d.latest('scheduling', 'n/a (not in /diagnostics)'),
        'wait_strategy': d.latest('wait_strategy', 'n/a'),
    }


def run_pingpong(rate, args):
    """Run the bare ping-pong at ``rate`` for ``args.duration`` s; return its figures."""
    import rclpy
    context = rclpy.Context()
    rclpy.init(context=context)
    pong = testing.NodeProcess('pong')
    node = executor = ping = None
    try:
        node = rclpy.create_node('bench_ping', context=context)
        ping = kit.PingPong(node, rate)
        executor = make_executor(rclpy, context)
        executor.add_node(node)
        pong.start_command([sys.executable, '-m', 'fivebar_testing.benchkit', 'pong'])
        ping.start()

        def spin(seconds, predicate=lambda: False):
            end = time.monotonic() + seconds
            while time.monotonic() < end and not predicate():
                executor.spin_once(timeout_sec=0.01)
        spin(30.0, lambda: ping.seen > 20 or not pong.alive())
        if ping.seen <= 20:
            raise RuntimeError(f'no echo from the pong process:\n{pong.log()}')
        spin(args.warmup)
        load_before = kit.loadavg()
        meter = kit.CpuMeter({'pong': pong.pid}).start()
        sent0 = ping.sent
        ping.recording = True
        spin(args.duration)
        ping.recording = False
        cpu = meter.stop()
        sent = ping.sent - sent0
        load_after = kit.loadavg()
    finally:
        if ping is not None:
            ping.stop()
        pong.close()
        if executor is not None:
            executor.shutdown()
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown(context=context)
    lat = kit.receive_latencies(ping.rows)
    return {'rate_hz': rate, 'seconds': args.duration, 'load_before': load_before,
            'load_after': load_after, 'sent': sent, 'echoes': len(ping.rows),
            'received': kit.latency_figures(lat['received']),
            'callback': kit.latency_figures(lat['callback']), 'cpu': cpu}


def report(graph, floor, load):
    """Print the figures of one rate and load."""
    f = kit.fmt
    s = graph['stamps']
    print(f'\n{graph["rate_hz"]:g} Hz, {load}, graph {graph["seconds"]:g} s (load '
          f'{graph["load_before"]} -> {graph["load_after"]}); loop scheduling '
          f'{graph["scheduling"]} (wait {graph["wait_strategy"]})')
    print(f'  DAQ: {f(graph["loop_rate"], ".2f")} Hz from /diagnostics, '
          f'{f(graph["overruns"], ".0f")} overruns; joint-state stamps: '
          f'{s["received"]} received, {f(s["recv_rate"], ".2f")} Hz received, '
          f'{s["missing"]} missing periods, '
          f'largest gap {f(s["max_gap_ms"], ".2f")} ms')
    print(f'  joint states answered by an effort command: {f(graph["answered"])} % '
          f'({graph["efforts"]} commands), within one period {f(graph["within_period"])} %')
    print(f'  joint-state stamp -> joint state received here (one hop + the DAQ side): p50 '
          f'{f(graph["js_received"]["p50"], ".3f")} p99 {f(graph["js_received"]["p99"], ".3f")}'
          f' ms')
    rows = [('graph', graph)] + ([('ping-pong', floor)] if floor else [])
    for name, r in rows:
        for kind in ('received', 'callback'):
            x = r[kind]
            print(f'  {name:9s} {kind:8s} p50 {f(x["p50"], ".3f")} ms  p99 '
                  f'{f(x["p99"], ".3f")} ms  max {f(x["max"], ".3f")} ms  ({x["n"]})')
    if floor:
        print(f'  ping-pong: {floor["echoes"]} echoes of {floor["sent"]} pings (load '
              f'{floor["load_before"]} -> {floor["load_after"]})')
        for kind in ('received', 'callback'):
            print(f'  ratio graph / ping-pong ({kind}): p50 '
                  f'{f(kit.ratio(graph[kind]["p50"], floor[kind]["p50"]), ".2f")}  p99 '
                  f'{f(kit.ratio(graph[kind]["p99"], floor[kind]["p99"]), ".2f")}')
    cpu = graph['cpu']
    print('  CPU (% of one core): ' + ', '.join(f'{k} {f(v, ".1f")}' for k, v in cpu.items())
          + (f', pong {f(floor["cpu"]["pong"], ".1f")}' if floor else '')
          + f' (loop pid {graph["loop_pid"]})', flush=True)


def table(results):
    """Return the README table: latency at the middleware's receive time, callback ratio too."""
    f = kit.fmt

    def pair(x):
        return f'{f(x["p50"], ".2f")}/{f(x["p99"], ".2f")}'

    def ratios(g, p, k):
        return ('-' if p is None else f'{f(kit.ratio(g[k]["p50"], p[k]["p50"]), ".2f")}/'
                f'{f(kit.ratio(g[k]["p99"], p[k]["p99"]), ".2f")}')
    header = ['Hz', 'load', 's', 'missing / largest gap ms', 'answered %',
              'graph p50/p99 ms', 'ping-pong p50/p99 ms', 'ratio p50/p99',
              'ratio at the callback p50/p99', 'CPU hw / loop / ctrl %', 'load avg']
    rows = []
    for load, g, p in results:
        cpu = g['cpu']
        rows.append([f'{g["rate_hz"]:g}', load, f'{g["seconds"]:g}',
                     f'{g["stamps"]["missing"]} / {f(g["stamps"]["max_gap_ms"], ".1f")}',
                     f(g['answered']), pair(g['received']),
                     '-' if p is None else pair(p['received']), ratios(g, p, 'received'),
                     ratios(g, p, 'callback'),
                     f'{f(cpu["hardware"], ".0f")} / {f(cpu["loop"], ".0f")} / '
                     f'{f(cpu["controller"], ".0f")}',
                     f'{g["load_before"].split("/")[0]} → '
                     f'{(p or g)["load_after"].split("/")[0]}'])
    return kit.markdown_table(header, rows)


def main(argv=None):
    """Run the benchmark at every rate and load and print the figures."""
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument('--rates', type=float, nargs='+', default=[float(rig.RATE_HZ)])
    parser.add_argument('--duration', type=float, default=60.0, help='measured s per part')
    parser.add_argument('--warmup', type=float, default=3.0, help='s after the target')
    parser.add_argument('--loads', nargs='+', default=['quiet', 'hogs'],
                        choices=['quiet', 'hogs'])
    parser.add_argument('--strategy', choices=['sleep_spin', 'busy'], default=None,
                        help="the DAQ loop's wait_strategy (default: the node's)")
    parser.add_argument('--spin-us', type=float, default=None,
                        help="the DAQ loop's spin_us (default: the node's)")
    parser.add_argument('--priority', type=int, default=50, help='realtime_priority, 0: none')
    parser.add_argument('--no-kinematics-node', action='store_true',
                        help='two processes: without kinematics_node')
    parser.add_argument('--param', type=parse_param, action='append', metavar='NAME=VALUE',
                        help='a further fake_hardware_node parameter (repeatable)')
    parser.add_argument('--no-floor', action='store_true', help='skip the ping-pong')
    args = parser.parse_args(argv)
    domain = testing.setup_test_domain()
    print(kit.machine_line('bench_latency'))
    print(f'graph: fake_hardware_node + pid_controller_node'
          f'{"" if args.no_kinematics_node else " + kinematics_node"}, thesis step target '
          f'{tuple(rig.THESIS_STEP_TARGET)}; {args.duration:g} s per part, warm-up '
          f'{args.warmup:g} s; DAQ wait_strategy {args.strategy or "(node default)"}, spin_us '
          f'{args.spin_us if args.spin_us is not None else "(node default)"}, priority '
          f'{args.priority}, extra {dict(args.param or []) or "none"}; this process: '
          f'SingleThreadedExecutor; '
          f'ROS_DOMAIN_ID {domain} (LOCALHOST)', flush=True)
    results = []
    for rate in args.rates:
        for load in args.loads:
            with kit.hogs(load):
                graph = run_graph(rate, args)
                floor = None if args.no_floor else run_pingpong(rate, args)
            report(graph, floor, load)
            results.append((load, graph, floor))
    print()
    print(kit.machine_line('bench_latency done'))
    print('  latency: the middleware\'s receive time in this process − the stamp (the joint '
          'state\'s encoder read; the ping\'s publish), two hops each; ratio = graph / '
          'ping-pong (goal <= 1.3); "at the callback": the time this process\'s callback ran '
          '(adds its executor\'s delay: here it also takes /joint_states during the graph)')
    print()
    print(table(results))
    return 0


if __name__ == '__main__':
    sys.exit(main())
