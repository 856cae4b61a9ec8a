#!/usr/bin/env python3
"""
Benchmark of the in-process haptic loop (haptic_loop_node) against the process-separated one.

For each rate (default 200 Hz and 1 kHz) it starts, in a private ROS domain:

* ``inprocess``: haptic_loop_node (fake hardware + controller in the I/O thread), and
* with ``--compare``: ``separate``: fake_hardware_node + pid_controller_node (two processes),

gives the controller a joint target so that it works, and measures for ``--duration`` s:

* the joint_states rate and period jitter (p50/p99 of |Δstamp − T|), from the stamps received
  by a separate subscriber (this process; a Python subscriber may itself lose messages at
  1 kHz on 2 cores, so the DAQ's own ``rate_hz_achieved`` from /diagnostics is printed too);
* the controller compute time per cycle in the loop (p50/p99 µs, measured inside the I/O thread,
  /diagnostics ``controller_compute_p*_us``; in-process only);
* the share of samples answered: in-process ``controller_answers`` / ``cycles`` (diagnostics
  deltas); separate: effort commands received by the DAQ (``commands_accepted``) / cycles;
* the sample → torque delay in periods: the lag j at which the effort applied in the joint
  state of stamp k + j equals the torque the controller computed for the sample of stamp k
  (controller_state in-process, effort_command separately); the share of matches is printed.

Run (after ``make build`` and ``source env.sh``)::

    python src/fivebar_controller/bench/bench_haptic_loop.py [--compare] [--duration 5]
"""

import argparse
import time

from diagnostic_msgs.msg import DiagnosticArray
from fivebar_testing import harness as testing
from fivebar_kinematics.kinematics import FiveBarKinematics
from fivebar_kinematics.rig import JOINT_NAMES
from fivebar_msgs.msg import ControllerState
import numpy as np
import rclpy
from rclpy.qos import QoSDurabilityPolicy, QoSProfile, QoSReliabilityPolicy
from sensor_msgs.msg import JointState

COMMAND_QOS = QoSProfile(depth=10, reliability=QoSReliabilityPolicy.RELIABLE,
                         durability=QoSDurabilityPolicy.VOLATILE)
#: A target 4 mm off a point well inside the workspace, alternated so the law keeps working.
POINTS = (np.array([0.03, 0.15]), np.array([0.034, 0.15]))


def stamp_ns(msg):
    """Return a header stamp in ns."""
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


class Recorder:
    """Subscribers of this process: joint states, controller states, effort commands, diag."""

    def __init__(self):
        self.node = rclpy.create_node('bench_haptic_loop')
        self.joints, self.states, self.efforts, self.diag = [], [], [], []
        self.recording = False
        self.node.create_subscription(JointState, '/joint_states',
                                      self._keep(self.joints), 2000)
        self.node.create_subscription(ControllerState, '/fivebar/controller_state',
                                      self._keep(self.states), 2000)
        self.node.create_subscription(JointState, '/fivebar/effort_command',
                                      self._keep(self.efforts), 2000)
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, 10)
        self.target_pub = self.node.create_publisher(JointState, '/fivebar/target_joints',
                                                     COMMAND_QOS)

    def _keep(self, store):
        def callback(msg):
            if self.recording:
                store.append((stamp_ns(msg), msg))
        return callback

    def _on_diag(self, msg):
        for status in msg.status:
            if 'I/O loop' in status.name:
                self.diag.append({kv.key: kv.value for kv in status.values})

    def spin(self, duration):
        end = time.monotonic() + duration
        while time.monotonic() < end:
            rclpy.spin_once(self.node, timeout_sec=0.005)

    def target(self, theta):
        msg = JointState()
        msg.name = list(JOINT_NAMES)
        msg.position = [float(v) for v in theta]
        self.target_pub.publish(msg)


def delay_periods(joints, answers, torque_of, period):
    """
    Return (lag in periods, share matched) of applied effort vs the answer to stamp k.

    For each lag j the joint state j places after the one of stamp k (only when its stamp is
    j periods later, ±½: a lost message would shift the count) must carry the answer to k.
    """
    if not joints or not answers:
        return None, 0.0
    stamps = [s for s, _ in joints]
    index = {s: i for i, s in enumerate(stamps)}
    best = (None, 0.0)
    for lag in range(0, 4):
        hits = tried = 0
        for stamp, msg in answers:
            i = index.get(stamp)
            if i is None or i + lag >= len(joints):
                continue
            if abs((stamps[i + lag] - stamp) * 1e-9 - lag * period) > 0.5 * period:
                continue
            torque = np.clip(torque_of(msg), -0.1, 0.1)
            if np.max(np.abs(torque)) < 1e-6:
                continue  # zero answers match any zero output
            tried += 1
            hits += bool(np.allclose(joints[i + lag][1].effort, torque, rtol=1e-9,
                                     atol=1e-15))
        share = hits / tried if tried else 0.0
        if share > best[1]:
            best = (lag, share)
    return best


def measure(config, rate, duration, decimation=1):
    """Run one configuration at one rate; return a dict of figures."""
    params = {'rate_hz': rate, 'control_rate_hz': rate}
    procs = []
    rec = Recorder()
    try:
        if config == 'inprocess':
            procs.append(testing.NodeProcess().start('fivebar_controller', 'haptic_loop_node',
                                                     params={**params,
                                                             'passivity.delay_samples': 0,
                                                             'state_decimation': decimation}))
        else:
            procs.append(testing.NodeProcess().start('fivebar_daq', 'fake_hardware_node',
                                                     params=params))
            procs.append(testing.NodeProcess().start('fivebar_controller',
                                                     'pid_controller_node', params=params))
        kin = FiveBarKinematics()
        thetas = [kin.inverse(p) for p in POINTS]
        rec.recording = True
        if not testing.spin_until(rec.node, lambda: len(rec.joints) > 50, 30):
            raise RuntimeError('no controller_state:\n' + '\n'.join(p.log() for p in procs))
        rec.target(thetas[0])
        rec.spin(2.0)
        for store in (rec.joints, rec.states, rec.efforts, rec.diag):
            store.clear()
        start = time.monotonic()
        flip = 0
        while time.monotonic() - start < duration:
            flip += 1
            rec.target(thetas[flip % 2])
            rec.spin(0.5)
        rec.spin(1.1)  # one more /diagnostics after the window
        rec.recording = False
    finally:
        for proc in procs:
            proc.close()
        rec.node.destroy_node()
    stamps = np.array([s for s, _ in rec.joints], dtype=float) * 1e-9
    periods = np.diff(stamps)
    jitter = np.abs(periods - 1.0 / rate) if periods.size else np.zeros(1)
    first, last = (rec.diag[0], rec.diag[-1]) if len(rec.diag) >= 2 else ({}, {})
    cycles = int(last.get('cycles', 0)) - int(first.get('cycles', 0))
    if config == 'inprocess':
        answered = int(last.get('controller_answers', 0)) - int(first.get('controller_answers',
                                                                          0))
        lag, matched = delay_periods(rec.joints, rec.states, lambda m: np.array(m.torque),
                                     1.0 / rate)
    else:
        answered = int(last.get('commands_accepted', 0)) - int(first.get('commands_accepted',
                                                                         0))
        lag, matched = delay_periods(rec.joints, rec.efforts, lambda m: np.array(m.effort),
                                     1.0 / rate)
    return {
        'config': config, 'rate': rate,
        'js_rate': periods.size / (stamps[-1] - stamps[0]) if periods.size else 0.0,
        'daq_rate': float(last.get('rate_hz_achieved', 'nan')),
        'jit50': float(np.percentile(jitter, 50)) * 1e6,
        'jit99': float(np.percentile(jitter, 99)) * 1e6,
        'c50': float(last.get('controller_compute_p50_us', 'nan')),
        'c99': float(last.get('controller_compute_p99_us', 'nan')),
        'answered': 100.0 * answered / cycles if cycles else float('nan'),
        'lag': lag, 'matched': 100.0 * matched,
        'overruns': int(last.get('overruns', 0)) - int(first.get('overruns', 0)),
    }


def main():
    """Measure and print the table."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[1])
    parser.add_argument('--rates', type=float, nargs='+', default=[200.0, 1000.0])
    parser.add_argument('--duration', type=float, default=5.0)
    parser.add_argument('--state-decimation', type=int, default=1,
                        help='in-process: controller_state every N-th cycle (default 1)')
    parser.add_argument('--compare', action='store_true',
                        help='also run fake_hardware_node + pid_controller_node separately')
    options = parser.parse_args()
    testing.setup_test_domain()
    rclpy.init()
    rows = []
    try:
        for rate in options.rates:
            for config in ['inprocess'] + (['separate'] if options.compare else []):
                rows.append(measure(config, rate, options.duration, options.state_decimation))
                print(f'done: {config} at {rate:g} Hz', flush=True)
    finally:
        rclpy.try_shutdown()
    header = (f'{"config":<10} {"rate":>6} {"js Hz":>7} {"daq Hz":>7} {"jit p50":>8} '
              f'{"jit p99":>8} {"ctl p50":>8} {"ctl p99":>8} {"answered":>9} {"delay":>6} '
              f'{"match":>6} {"overrun":>7}')
    print()
    print(header)
    print(f'{"":<10} {"Hz":>6} {"":>7} {"":>7} {"µs":>8} {"µs":>8} {"µs":>8} {"µs":>8} '
          f'{"%":>9} {"T":>6} {"%":>6} {"":>7}')
    for r in rows:
        lag = '-' if r['lag'] is None else str(r['lag'])
        print(f'{r["config"]:<10} {r["rate"]:>6g} {r["js_rate"]:>7.1f} {r["daq_rate"]:>7.1f} '
              f'{r["jit50"]:>8.1f} {r["jit99"]:>8.1f} {r["c50"]:>8.1f} {r["c99"]:>8.1f} '
              f'{r["answered"]:>9.1f} {lag:>6} {r["matched"]:>6.1f} {r["overruns"]:>7d}')


if __name__ == '__main__':
    main()
