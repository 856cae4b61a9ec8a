#!/usr/bin/env python3
"""
Benchmark of record_session (prints figures, asserts nothing).

Starts the installed ``record_session`` (own ROS domain, ``ROS_AUTOMATIC_DISCOVERY_RANGE=
LOCALHOST``), publishes ``/joint_states`` and ``/fivebar/controller_state`` from this process
with ``ros2 topic pub``'s QoS (reliable, volatile, keep last 10) and reports per run:

* paced runs at 200 Hz and 1 kHz per topic (``--duration`` s each): messages sent, recorded,
  the fraction lost, the recorded rate and the recorder's CPU use (user + system time of its
  process over the run, in % of one core);
* a flood run (``--flood`` messages per topic, published back to back): the rate the recorder
  sustains (recorded messages over the span of their receive times) and the fraction lost.

Usage: ``python3 bench/bench_recorder.py [--duration S] [--flood N] [--storage mcap|sqlite3]``
with the workspace sourced (``source env.sh``).
"""

import argparse
import os
import signal
import sys
import tempfile
import time

import numpy as np


def cpu_seconds(pid):
    """Return user + system CPU seconds of process ``pid`` (and its waited children)."""
    with open(f'/proc/{pid}/stat', encoding='ascii') as stream:
        fields = stream.read().rsplit(')', 1)[1].split()
    ticks = os.sysconf('SC_CLK_TCK')
    return sum(int(v) for v in fields[11:15]) / ticks


def make_messages(i, stamp):
    """Return a JointState and a ControllerState of sample ``i``."""
    from fivebar_msgs.msg import ControllerState
    from sensor_msgs.msg import JointState
    js = JointState()
    js.header.stamp = stamp
    js.name = ['theta1', 'theta2']
    js.position = [1.5, float(i)]
    js.velocity = [0.1, 0.2]
    js.effort = [0.01, 0.02]
    cs = ControllerState()
    cs.header.stamp = stamp
    cs.mode = 'position'
    cs.joint_names = ['theta1', 'theta2']
    cs.measured = [1.5, float(i)]
    cs.target.x, cs.target.y = 0.04, 0.0731
    return js, cs


def publish(node, pubs, n, rate):
    """Publish ``n`` samples on both topics at ``rate`` Hz (None: back to back); return s."""
    period = None if rate is None else 1.0 / rate
    start = time.monotonic()
    for i in range(n):
        if period is not None:
            due = start + i * period
            while True:
                left = due - time.monotonic()
                if left <= 0:
                    break
                time.sleep(min(left, 0.0005))
        js, cs = make_messages(i, node.get_clock().now().to_msg())
        pubs[0].publish(js)
        pubs[1].publish(cs)
    return time.monotonic() - start


def run_once(node, testing, bagio, label, n, rate, storage, workdir):
    """Record one run; return a dict of figures."""
    import rclpy
    from rclpy.qos import QoSProfile
    from fivebar_msgs.msg import ControllerState
    from sensor_msgs.msg import JointState
    qos = QoSProfile(depth=10)
    pubs = (node.create_publisher(JointState, bagio.JOINT_STATES, qos),
            node.create_publisher(ControllerState, bagio.CONTROLLER_STATE, qos))
    bag = os.path.join(workdir, label)
    row = dict(run=label, sent=n)
    try:
        with testing.NodeProcess(f'bench_{label}') as proc:
            proc.start('fivebar_bringup', 'record_session', args=['-o', bag, '-s', storage])
            if not proc.wait_for_log('recording to', 30):
                raise RuntimeError(proc.log())
            deadline = time.monotonic() + 30
            while time.monotonic() < deadline and not all(
                    p.get_subscription_count() >= 1 for p in pubs):
                rclpy.spin_once(node, timeout_sec=0.05)
            time.sleep(0.5)
            cpu0 = cpu_seconds(proc.pid)
            t0 = time.monotonic()
            elapsed = publish(node, pubs, n, rate)
            time.sleep(1.0)
            cpu = cpu_seconds(proc.pid) - cpu0
            wall = time.monotonic() - t0
            proc.stop(signal.SIGINT, timeout=60)
    finally:
        for p in pubs:
            node.destroy_publisher(p)
    session = bagio.read_session(bag)
    got = [session.counts[t] for t in (bagio.JOINT_STATES, bagio.CONTROLLER_STATE)]
    recv = np.concatenate([session.get(t).recv_ns for t in (bagio.JOINT_STATES,
                                                            bagio.CONTROLLER_STATE)])
    span = (recv.max() - recv.min()) * 1e-9 if recv.size > 1 else float('nan')
    row.update(send_rate=n / elapsed, recorded=min(got),
               lost_pct=100.0 * (2 * n - sum(got)) / (2 * n),
               recorded_rate=sum(got) / span if span > 0 else float('nan'),
               cpu_pct=100.0 * cpu / wall)
    return row


def main(argv=None):
    """Run the benchmark and print the table."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[1])
    parser.add_argument('--duration', type=float, default=5.0, help='paced run length (s)')
    parser.add_argument('--flood', type=int, default=5000, help='messages per topic, flood')
    parser.add_argument('--storage', choices=('mcap', 'sqlite3'), default='mcap')
    args = parser.parse_args(argv)

    from fivebar_testing import harness as testing
    testing.setup_test_domain()
    import rclpy
    from fivebar_bringup import bagio

    rclpy.init()
    node = rclpy.create_node('bench_recorder_publisher')
    rows = []
    with tempfile.TemporaryDirectory(prefix='bench-recorder-') as workdir:
        try:
            for label, rate in (('200Hz', 200.0), ('1kHz', 1000.0)):
                rows.append(run_once(node, testing, bagio, label, int(rate * args.duration),
                                     rate, args.storage, workdir))
            rows.append(run_once(node, testing, bagio, 'flood', args.flood, None,
                                 args.storage, workdir))
        finally:
            node.destroy_node()
            rclpy.shutdown()
    print(f'record_session benchmark ({args.storage}, 2 topics: JointState + '
          f'ControllerState, publisher reliable/volatile depth 10)')
    header = ('run', 'sent/topic', 'send rate/topic (Hz)', 'recorded/topic', 'lost (%)',
              'recorded msgs/s (all)', 'recorder CPU (%)')
    print('  '.join(f'{h:>14}' for h in header))
    for r in rows:
        print('  '.join(f'{v:>14}' for v in (
            r['run'], r['sent'], f'{r["send_rate"]:.1f}', r['recorded'],
            f'{r["lost_pct"]:.2f}', f'{r["recorded_rate"]:.0f}', f'{r["cpu_pct"]:.0f}')))
    return 0


if __name__ == '__main__':
    sys.exit(main())
