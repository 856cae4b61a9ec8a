#!/usr/bin/env python3
"""
Benchmark: achieved /joint_states rate and period jitter of fake_hardware_node.

Starts the installed ``fake_hardware_node`` at each rate (separate runs, default 200 and
1000 Hz), subscribes from this process (a separate process from the node), and prints per run:
messages, achieved rate, and the period jitter |Δt − 1/rate| (p50 / p99 / max) of the receive
times and of the header stamps (taken by the node at each encoder read), plus the node's own
overrun count from /diagnostics and the number of loop periods missing between consecutive
stamps (skipped by overruns, or messages lost on the way), and the node process' CPU share
over the measured window (user + system time, 100 % = one core). With ``--commands`` the bench
also publishes an effort command stream at the loop rate, like a controller; with
``--events-executor`` the node spins rclpy's experimental EventsExecutor.

The figures go to the package README's benchmark table, with the date and the machine.

Run after building (source env.sh):  python src/fivebar_daq/bench/bench_joint_states.py
Network: ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and a free ROS_DOMAIN_ID of its own.
"""

import argparse
import os
import sys
import threading
import time

import numpy as np


def _stats(times, period):
    times = np.asarray(times, dtype=float)
    if times.size < 3:
        return None
    dt = np.diff(times)
    jitter = np.abs(dt - period)
    return {'rate': dt.size / (times[-1] - times[0]),
            'p50': float(np.percentile(jitter, 50)) * 1e3,
            'p99': float(np.percentile(jitter, 99)) * 1e3,
            'max': float(jitter.max()) * 1e3}


def _cpu_seconds(pid):
    """Return the user + system CPU time (s) of process ``pid`` so far (Linux /proc)."""
    with open(f'/proc/{pid}/stat') as stream:
        fields = stream.read().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def run_one(rate_hz, duration, warmup, commands, testing, priority=0, events=False):
    """Run the node at ``rate_hz``; return a dict of figures."""
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.executors import SingleThreadedExecutor
    from sensor_msgs.msg import JointState

    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node('bench_joint_states', context=context)
    recv, stamps, diags = [], [], {}
    recording = threading.Event()

    def on_state(msg):
        if recording.is_set():
            recv.append(time.monotonic())
            stamps.append(msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec)

    def on_diag(msg):
        for status in msg.status:
            if 'fake_hardware_node' in status.name:
                diags.update({kv.key: kv.value for kv in status.values})

    node.create_subscription(JointState, '/joint_states', on_state, 1000)
    node.create_subscription(DiagnosticArray, '/diagnostics', on_diag, 10)
    pub = node.create_publisher(JointState, '/fivebar/effort_command', 10)
    try:  # the C++ executor keeps this process from being the bottleneck at 1 kHz
        from rclpy.experimental import EventsExecutor
        executor = EventsExecutor(context=context)
    except ImportError:
        executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    stop = threading.Event()

    def command_loop():
        msg = JointState()
        msg.name = ['theta1', 'theta2']
        msg.effort = [0.0, 0.0]
        period = 1.0 / rate_hz
        deadline = time.monotonic()
        while not stop.is_set():
            pub.publish(msg)
            deadline += period
            stop.wait(max(0.0, deadline - time.monotonic()))

    result = {'rate_hz': rate_hz}
    with testing.NodeProcess() as proc:
        proc.start('fivebar_daq', 'fake_hardware_node',
                   params={'rate_hz': float(rate_hz), 'diagnostics_period': 1.0,
                           'realtime_priority': int(priority), 'events_executor': events})
        first = []
        node.create_subscription(JointState, '/joint_states', first.append, 10)
        deadline = time.monotonic() + 30.0
        while not first and time.monotonic() < deadline and proc.alive():
            executor.spin_once(timeout_sec=0.05)
        if not first:
            raise RuntimeError(f'no /joint_states from the node:\n{proc.log()}')
        sender = threading.Thread(target=command_loop, daemon=True)
        if commands:
            sender.start()
        end = time.monotonic() + warmup
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.01)
        overruns0 = int(diags.get('overruns', 0))
        cpu0, t0 = _cpu_seconds(proc.pid), time.monotonic()
        recording.set()
        end = time.monotonic() + duration
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.01)
        recording.clear()
        result['cpu'] = 100.0 * (_cpu_seconds(proc.pid) - cpu0) / (time.monotonic() - t0)
        end = time.monotonic() + 1.2  # one more diagnostics message
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.01)
        stop.set()
        if commands:
            sender.join(2.0)
        result['overruns'] = int(diags.get('overruns', 0)) - overruns0
        result['node_jitter_p99_us'] = diags.get('period_jitter_p99_us', '?')
        proc.stop()
    node.destroy_node()
    rclpy.shutdown(context=context)
    period = 1.0 / rate_hz
    result['messages'] = len(recv)
    gaps = np.diff(np.asarray(stamps, dtype=float)) / period if len(stamps) > 1 else np.zeros(0)
    result['missing'] = int(np.sum(np.maximum(np.round(gaps) - 1, 0)))
    result['recv'] = _stats(recv, period)
    result['stamp'] = _stats(stamps, period)
    return result


def main(argv=None):
    """Parse arguments, run the benchmark at each rate, print the table."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[1])
    parser.add_argument('--rates', type=float, nargs='+', default=[200.0, 1000.0])
    parser.add_argument('--duration', type=float, default=10.0, help='measured seconds per run')
    parser.add_argument('--warmup', type=float, default=1.0, help='seconds ignored at start')
    parser.add_argument('--commands', action='store_true',
                        help='also publish an effort command stream at the loop rate')
    parser.add_argument('--realtime-priority', type=int, default=50,
                        help='realtime_priority parameter of the node (0: normal scheduling)')
    parser.add_argument('--events-executor', action='store_true',
                        help="events_executor: true (rclpy's experimental EventsExecutor)")
    args = parser.parse_args(argv)

    from fivebar_testing import harness as testing
    domain = testing.setup_test_domain()  # LOCALHOST + a free ROS_DOMAIN_ID of our own
    print(f'fake_hardware_node /joint_states, {args.duration:g} s per run, ROS_DOMAIN_ID '
          f'{domain}, commands {"on" if args.commands else "off"}, realtime_priority '
          f'{args.realtime_priority}, executor '
          f'{"EventsExecutor" if args.events_executor else "SingleThreadedExecutor"}; '
          f'{time.strftime("%Y-%m-%d")}, {os.cpu_count()} CPUs, Python {sys.version.split()[0]}')
    rows = [run_one(rate, args.duration, args.warmup, args.commands, testing,
                    args.realtime_priority, args.events_executor) for rate in args.rates]
    header = (f'{"target Hz":>9} {"msgs":>6} {"rate Hz":>8} | {"recv jitter p50/p99/max ms":>27} '
              f'| {"stamp jitter p50/p99/max ms":>28} | {"overruns":>8} | {"missing":>7} | '
              f'{"node cpu":>8}')
    print(header)
    print('-' * len(header))
    for row in rows:
        def fmt(s):
            return 'n/a' if s is None else f'{s["p50"]:.3f} / {s["p99"]:.3f} / {s["max"]:.3f}'
        rate = row['recv']['rate'] if row['recv'] else 0.0
        print(f'{row["rate_hz"]:>9g} {row["messages"]:>6d} {rate:>8.2f} | '
              f'{fmt(row["recv"]):>27} | {fmt(row["stamp"]):>28} | {row["overruns"]:>8d} | '
              f'{row["missing"]:>7d} | {row["cpu"]:>7.0f}%')
    return 0


if __name__ == '__main__':
    sys.exit(main())
