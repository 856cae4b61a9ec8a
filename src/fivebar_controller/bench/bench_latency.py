#!/usr/bin/env python3
"""
Benchmark: joint-state → effort-command latency on the full simulated graph (prints figures).

For each loop rate (``--rates``, default 200 Hz and 1 kHz) the bench starts
fake_hardware_node (``rate_hz``) and pid_controller_node (which solves the target itself) as
processes (the installed executables, a ROS domain of their own,
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``, via ``fivebar_testing.harness``), publishes the
thesis step target and, in this separate
process, subscribes to ``/joint_states`` and ``/fivebar/effort_command``. The effort command
is stamped with the stamp of the joint state it answers (the ROS time the DAQ took right
before its encoder read), so

    latency = receive time of the effort command − its stamp

covers encoder read → /joint_states → controller → /fivebar/effort_command → this process.
Receive time: the middleware's reception timestamp (``received_timestamp`` of the message
info), and the time this process's callback ran (``callback``), which adds its executor delay.
The same figures for /joint_states give the DAQ → subscriber part alone, and the difference of
the two receive times for the same stamp the controller's turnaround (transport + compute).

Also printed: the achieved DAQ rate from the joint-state stamps, the share of joint states
answered, and the share answered within one period (the DAQ writes the latest answer at its
next cycle, so a later answer means the plant gets an older command).

Usage: ``python3 bench/bench_latency.py [--rates 200 1000] [--duration S] [--warmup S]``
(with the workspace built and sourced).
"""

import argparse
import os
import platform
import time

from fivebar_testing import harness as testing
from fivebar_kinematics import rig
import numpy as np


def stamp_ns(msg):
    """Return a message's header stamp in ns."""
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


class Recorder:
    """Subscriber node recording stamps and receive times of both topics."""

    def __init__(self, rclpy):
        """Create the node, the subscriptions and the target publisher."""
        from geometry_msgs.msg import PointStamped
        from rclpy.qos import QoSDurabilityPolicy, QoSProfile, QoSReliabilityPolicy
        from sensor_msgs.msg import JointState
        self.rclpy = rclpy
        self.node = rclpy.create_node('bench_latency')
        self.recording = False
        self.data = {'joint_states': [], 'effort_command': []}
        qos = QoSProfile(depth=1000)
        self.node.create_subscription(JointState, '/joint_states',
                                      self._make('joint_states'), qos)
        self.node.create_subscription(JointState, '/fivebar/effort_command',
                                      self._make('effort_command'), qos)
        self.target_pub = self.node.create_publisher(PointStamped, '/fivebar/target', QoSProfile(
            depth=10, reliability=QoSReliabilityPolicy.RELIABLE,
            durability=QoSDurabilityPolicy.VOLATILE))
        self.seen = {'joint_states': 0, 'effort_command': 0}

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
            self.rclpy.spin_once(self.node, timeout_sec=0.005)


def summarize(rows, period_ns):
    """Return a dict of latency figures (ms) from (stamp, received, callback) rows."""
    a = np.array(rows, dtype=np.int64).reshape(-1, 3)
    out = {'count': int(a.shape[0])}
    if a.shape[0] == 0:
        return out
    for name, col in (('received', 1), ('callback', 2)):
        valid = a[:, col] > 0
        lat = (a[valid, col] - a[valid, 0]) / 1e6
        if lat.size:
            out[name] = (float(np.percentile(lat, 50)), float(np.percentile(lat, 99)),
                         float(lat.max()))
            out[f'{name}_within_period'] = float(np.mean(lat * 1e6 < period_ns))
    return out


def bench_rate(rate_hz, duration, warmup, domain):
    """Run the graph at ``rate_hz`` and return the figures."""
    import rclpy
    env = testing.ros_env(domain)
    procs = [testing.NodeProcess(), testing.NodeProcess()]
    rclpy.init()
    rec = None
    try:
        procs[0].start('fivebar_daq', 'fake_hardware_node',
                       params={'rate_hz': float(rate_hz)}, env=env)
        procs[1].start('fivebar_controller', 'pid_controller_node', env=env)
        rec = Recorder(rclpy)
        ok = testing.wait_for(lambda: (rec.spin(0.05) or True) and rec.seen['effort_command']
                              > 20, timeout=30.0, interval=0.0)
        if not ok:
            raise RuntimeError('the graph did not come up:\n' + '\n'.join(
                f'--- {p.name}\n{p.log()[-2000:]}' for p in procs))
        for _ in range(4):
            rec.publish_target(rig.THESIS_STEP_TARGET)
            rec.spin(0.25)
        rec.spin(warmup)
        rec.recording = True
        rec.spin(duration)
        rec.recording = False
        dead = [p.name for p in procs if not p.alive()]
        if dead:
            raise RuntimeError(f'{dead} died during the bench')
    finally:
        for proc in reversed(procs):
            proc.close()
        if rec is not None:
            rec.node.destroy_node()
        rclpy.try_shutdown()
    period_ns = 1e9 / rate_hz
    js = rec.data['joint_states']
    ef = rec.data['effort_command']
    stamps = np.array([r[0] for r in js], dtype=np.int64)
    answered = len({r[0] for r in ef} & set(stamps.tolist()))
    from fivebar_analysis.metrics import loop_timing
    timing = loop_timing(stamps / 1e9, rate_hz) if stamps.size > 1 else None
    js_received = {r[0]: r[1] for r in js if r[1] > 0}
    turnaround = np.array([(r[1] - js_received[r[0]]) / 1e6 for r in ef
                           if r[1] > 0 and r[0] in js_received])
    return {'rate_hz': rate_hz, 'joint_states': summarize(js, period_ns),
            'effort_command': summarize(ef, period_ns),
            'answered': answered / max(1, len(js)), 'timing': timing,
            'turnaround': turnaround}


def report(result, duration):
    """Print the figures of one rate."""
    rate = result['rate_hz']
    timing = result['timing']
    print(f'\n{rate:g} Hz ({1e3 / rate:g} ms period), {duration:g} s measured:')
    if timing is not None:
        print(f'  DAQ: achieved {timing.rate:.1f} Hz from the joint-state stamps, '
              f'{timing.late_samples} late / {timing.dropped_samples} missing periods, '
              f'largest gap {1e3 * timing.max_gap:.1f} ms')
    print(f'  joint states answered by an effort command: {100.0 * result["answered"]:.1f} %')
    for topic, what in (('effort_command', 'joint-state stamp → effort command received'),
                        ('joint_states', 'joint-state stamp → joint state received')):
        r = result[topic]
        print(f'  {what} ({r["count"]} messages):')
        for name in ('received', 'callback'):
            if name in r:
                p50, p99, mx = r[name]
                print(f'    {name:9s} p50 {p50:7.3f} ms  p99 {p99:7.3f} ms  max {mx:7.3f} ms  '
                      f'within one period {100.0 * r[name + "_within_period"]:5.1f} %')
    t = result['turnaround']
    if t.size:
        print(f'  controller turnaround (effort received − the same joint state received, '
              f'{t.size} pairs): p50 {np.percentile(t, 50):.3f} ms  p99 '
              f'{np.percentile(t, 99):.3f} ms')


def main(argv=None):
    """Run the benchmark at every rate and print the figures."""
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument('--rates', type=float, nargs='+', default=[rig.RATE_HZ, 1000.0])
    parser.add_argument('--duration', type=float, default=10.0, help='measured s per rate')
    parser.add_argument('--warmup', type=float, default=2.0, help='s after the target')
    args = parser.parse_args(argv)
    domain = testing.setup_test_domain()
    print(f'{platform.python_implementation()} {platform.python_version()} on '
          f'{platform.machine()}, {os.cpu_count()} CPUs, load average '
          f'{", ".join(f"{v:.2f}" for v in os.getloadavg())}; ROS_DOMAIN_ID {domain}, '
          f'discovery LOCALHOST')
    for rate in args.rates:
        report(bench_rate(rate, args.duration, args.warmup, domain), args.duration)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
