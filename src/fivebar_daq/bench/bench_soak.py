#!/usr/bin/env python3
"""
Soak benchmark (issue #12): the 1 kHz haptic loop for a long run with a 1 kHz subscriber.

haptic_loop_node (fake hardware, the control law in the DAQ's loop process, the parameters of
``fivebar_controller/config/haptic_loop.yaml``: 1 kHz, sleep_spin 600 µs) runs for
``--duration`` s (default 1800) in a ROS domain of its own (LOCALHOST); this process is a
separate subscriber of /joint_states (every sample, 1 kHz; rclpy's EventsExecutor where
available) and of /diagnostics, and publishes the thesis step targets (``/fivebar/target``:
``rig.THESIS_HOME_POINT`` and ``rig.THESIS_STEP_TARGET``, 120 mm apart) alternately every
``--switch`` s, so that the law works all along.

Every ``--report`` s (default 60) and at the end it prints:

* RSS (``VmRSS`` of /proc/<pid>/status) of the node process and of its loop child, sampled
  every ``--rss-every`` s (default 10): now, the growth since the start of the measured run
  (in the table: within each stretch, and over the whole run), and a least-squares line
  through the samples so far (slope in kB per 10 min) — all after ``--warmup`` s
  (allocations at start-up are not growth);
* the loop's counters over the interval, from /diagnostics (``daq_node._loop_diagnostics``):
  ``overruns``, ``late_cycles``, ``watchdog_trips``, ``heartbeat_expiries``, ``law_errors``,
  ``records_lost``, ``publish_errors``, and the achieved rate (Δ``cycles`` / Δstamp);
* the loop's period jitter p99/max (µs, the worst /diagnostics reading of the interval; each
  reading covers the loop's statistics window, ``stats_window_samples`` records);
* at the subscriber: messages received, missing periods (stamp gaps of more than one period,
  counted across interval boundaries), largest gap;
* CPU share of the node process and of its loop child (100 % = one core, /proc utime+stime).

Also the date, run length, load average before/after. At the end a Markdown table: one row
per ``--table-every`` s (default 600) and one for the whole run. The run fails (exit 1) if the
node or its loop child exits.

Run (after ``make build``, in a sourced shell; about duration + warm-up + 20 s)::

    python src/fivebar_daq/bench/bench_soak.py [--duration 1800] [--switch 3] [--load quiet]
"""

import argparse
import math
import os
import sys
import time

from fivebar_testing import benchkit as kit
from fivebar_testing import harness as testing
import numpy as np

COUNTERS = ('overruns', 'late_cycles', 'watchdog_trips', 'heartbeat_expiries', 'law_errors',
            'records_lost', 'publish_errors')


def rss_kb(pid):
    """Return the resident set size (kB) of ``pid`` (nan if gone)."""
    try:
        with open(f'/proc/{pid}/status') as stream:
            for line in stream:
                if line.startswith('VmRSS:'):
                    return float(line.split()[1])
    except (OSError, TypeError):
        pass
    return math.nan


def rss_fit(samples):
    """Return the slope (kB per 10 min) of a least-squares line through (t s, kB) samples."""
    a = np.array([s for s in samples if math.isfinite(s[1])], dtype=float).reshape(-1, 2)
    if len(a) < 3 or a[-1, 0] - a[0, 0] <= 0:
        return math.nan
    return float(np.polyfit(a[:, 0], a[:, 1], 1)[0]) * 600.0


def node_params(args):
    """Return the node's parameters: config/haptic_loop.yaml plus the bench's few."""
    import yaml
    from ament_index_python.packages import get_package_share_directory
    path = os.path.join(get_package_share_directory('fivebar_controller'), 'config',
                        'haptic_loop.yaml')
    with open(path) as stream:
        params = dict(yaml.safe_load(stream)['/**']['ros__parameters'])
    params.update({'diagnostics_period': 1.0, 'realtime_priority': int(args.priority)})
    return params, path


class Interval:
    """The figures of one stretch of the run, from the readings taken at its bounds."""

    def __init__(self, t0, diag0, cpu0, stamp0):
        """Start at monotonic ``t0`` with the latest diagnostics, CPU seconds, last stamp."""
        self.t0, self.diag0, self.cpu0 = t0, dict(diag0), dict(cpu0)
        self.last_stamp = stamp0
        self.received = 0
        self.missing = 0
        self.max_gap = 0.0
        self.jit99 = []
        self.jitmax = []

    def add_stamps(self, stamps, period):
        """Count the subscriber's stamps (s, in order) received in this stretch."""
        if not len(stamps):
            return
        t = np.asarray(stamps, dtype=float)
        if self.last_stamp is not None:
            t = np.concatenate(([self.last_stamp], t))
        dt = np.diff(t)
        if dt.size:
            steps = np.rint(dt / period)
            self.missing += int(np.sum(np.maximum(steps - 1, 0)))
            self.max_gap = max(self.max_gap, float(dt.max()))
        self.received += len(stamps)
        self.last_stamp = float(t[-1])

    def add_diag(self, values):
        """Keep one /diagnostics reading's percentiles."""
        for key, out in (('period_jitter_p99_us', self.jit99),
                         ('period_jitter_max_us', self.jitmax)):
            try:
                out.append(float(values[key]))
            except (KeyError, ValueError):
                pass

    def close(self, t1, diag1, cpu1):
        """Return the stretch's figures given the readings at its end."""
        def delta(key):
            try:
                return float(diag1[key]) - float(self.diag0[key])
            except (KeyError, ValueError):
                return math.nan
        wall = t1 - self.t0
        out = {k: delta(k) for k in COUNTERS}
        try:
            out['rate'] = delta('cycles') / (float(diag1['_stamp']) - float(self.diag0['_stamp']))
        except (KeyError, ValueError, ZeroDivisionError):
            out['rate'] = math.nan
        out.update(
            seconds=wall, received=self.received, missing=self.missing,
            max_gap_ms=1e3 * self.max_gap,
            jit99=max(self.jit99) if self.jit99 else math.nan,
            jitmax=max(self.jitmax) if self.jitmax else math.nan,
            cpu={k: 100.0 * (cpu1[k] - self.cpu0[k]) / wall if wall > 0 else math.nan
                 for k in cpu1})
        return out


def cpu_now(pids):
    """Return {label: CPU seconds} of the processes (nan when gone)."""
    out = {}
    for label, pid in pids.items():
        try:
            out[label] = kit.cpu_seconds(pid)
        except (OSError, TypeError):
            out[label] = math.nan
    return out


def line(label, fig, rss, fits, growth):
    """Return one report line."""
    f = kit.fmt
    counters = ', '.join(f'{k} {f(fig[k], ".0f")}' for k in COUNTERS)
    return (f'[{kit.now_text()}] {label}: {f(fig["seconds"], ".0f")} s; loop '
            f'{f(fig["rate"], ".2f")} Hz, {counters}; jitter p99/max {f(fig["jit99"])}/'
            f'{f(fig["jitmax"], ".0f")} µs; subscriber {fig["received"]} msgs, '
            f'{fig["missing"]} missing, largest gap {f(fig["max_gap_ms"], ".2f")} ms; CPU node '
            f'{f(fig["cpu"]["node"], ".0f")} % loop {f(fig["cpu"]["loop"], ".0f")} %; RSS node '
            f'{f(rss["node"] / 1024, ".1f")} MB ({growth["node"]:+.0f} kB, fit '
            f'{f(fits["node"], "+.0f")} kB/10 min) loop {f(rss["loop"] / 1024, ".1f")} MB '
            f'({growth["loop"]:+.0f} kB, fit {f(fits["loop"], "+.0f")} kB/10 min); load '
            f'{kit.loadavg()}')


def table(rows):
    """Return the Markdown table of the stretches and the whole run."""
    f = kit.fmt
    header = ['stretch', 's', 'loop Hz', 'overruns', 'late', 'wd trips', 'hb expiries',
              'law errors', 'records lost', 'sub missing / largest gap ms',
              'jitter p99/max µs', 'CPU node/loop %', 'RSS node/loop MB',
              'RSS growth in the stretch node/loop kB', 'fit so far kB/10 min node/loop']
    out = []
    for label, fig, rss, growth, fits in rows:
        out.append([label, f(fig['seconds'], '.0f'), f(fig['rate'], '.2f'),
                    f(fig['overruns'], '.0f'), f(fig['late_cycles'], '.0f'),
                    f(fig['watchdog_trips'], '.0f'), f(fig['heartbeat_expiries'], '.0f'),
                    f(fig['law_errors'], '.0f'), f(fig['records_lost'], '.0f'),
                    f'{fig["missing"]} / {f(fig["max_gap_ms"], ".1f")}',
                    f'{f(fig["jit99"])}/{f(fig["jitmax"], ".0f")}',
                    f'{f(fig["cpu"]["node"], ".0f")}/{f(fig["cpu"]["loop"], ".0f")}',
                    f'{f(rss["node"] / 1024, ".1f")}/{f(rss["loop"] / 1024, ".1f")}',
                    f'{growth["node"]:+.0f}/{growth["loop"]:+.0f}',
                    f'{f(fits["node"], "+.0f")}/{f(fits["loop"], "+.0f")}'])
    return kit.markdown_table(header, out)


def run(args):
    """Run the soak; return the exit status."""
    import rclpy
    from fivebar_kinematics import rig
    from geometry_msgs.msg import PointStamped
    from rclpy.qos import QoSDurabilityPolicy, QoSProfile, QoSReliabilityPolicy
    params, path = node_params(args)
    period = 1.0 / float(params['rate_hz'])
    context = rclpy.Context()
    rclpy.init(context=context)
    node = testing.NodeProcess('haptic_loop_node')
    probe = None
    failed = None
    latest = {}
    rows = []
    try:
        probe = kit.LoopProbe(rclpy, context, name='bench_soak_probe')
        diag_seen = []

        def on_diag(msg):
            for status in msg.status:
                if 'I/O loop' in status.name:
                    values = kit.diag_values(status)
                    values['_stamp'] = str(msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec)
                    latest.clear()
                    latest.update(values)
                    diag_seen.append(values)
        from diagnostic_msgs.msg import DiagnosticArray
        probe.node.create_subscription(DiagnosticArray, '/diagnostics', on_diag, 50)
        pub = probe.node.create_publisher(
            PointStamped, '/fivebar/target',
            QoSProfile(depth=10, reliability=QoSReliabilityPolicy.RELIABLE,
                       durability=QoSDurabilityPolicy.VOLATILE))
        points = (rig.THESIS_HOME_POINT, rig.THESIS_STEP_TARGET)
        flip = {'n': 0, 'next': 0.0}

        def work():
            now = time.monotonic()
            if now >= flip['next']:
                msg = PointStamped()
                msg.point.x, msg.point.y = (float(v) for v in points[flip['n'] % 2])
                pub.publish(msg)
                flip['n'] += 1
                flip['next'] = now + args.switch

        node.start('fivebar_controller', 'haptic_loop_node', params=params)
        if not probe.spin_until(lambda: (probe.seen > 50 and latest.get('loop_pid'))
                                or not node.alive(), 60.0) or not node.alive():
            raise RuntimeError(f'haptic_loop_node did not come up\n{node.log()[-4000:]}')
        loop_pid = kit.loop_child(node.pid, latest.get('loop_pid'))
        pids = {'node': node.pid, 'loop': loop_pid}
        print(f'node pid {node.pid}, loop pid {loop_pid}; {latest.get("scheduling")} (wait '
              f'{latest.get("wait_strategy")}, spin {latest.get("spin_us")} µs)', flush=True)
        end_warm = time.monotonic() + args.warmup
        while time.monotonic() < end_warm:
            work()
            probe.spin(0.2)
        n = len(diag_seen)
        probe.spin_until(lambda: len(diag_seen) > n, 3.0)  # a fresh reading at the start
        load_before = kit.loadavg()
        t_start = time.monotonic()
        probe.stamps.clear()
        probe.recording = True
        rss0 = {k: rss_kb(p) for k, p in pids.items()}
        samples = {k: [(0.0, v)] for k, v in rss0.items()}
        whole = Interval(t_start, latest, cpu_now(pids), None)
        minute = Interval(t_start, latest, cpu_now(pids), None)
        stretch = Interval(t_start, latest, cpu_now(pids), None)
        stretch_rss0 = dict(rss0)
        next_rss = t_start + args.rss_every
        next_report = t_start + args.report
        next_stretch = t_start + args.table_every
        t_end = t_start + args.duration
        seen_diag = len(diag_seen)

        def state():
            now_rss = {k: rss_kb(p) for k, p in pids.items()}
            growth = {k: now_rss[k] - rss0[k] for k in pids}
            fits = {k: rss_fit(samples[k]) for k in pids}
            return now_rss, growth, fits

        while True:
            now = time.monotonic()
            if now >= t_end:
                break
            work()
            probe.spin(min(0.2, max(0.0, t_end - now)))
            stamps = np.array(probe.stamps, dtype=np.int64) / 1e9
            probe.stamps.clear()
            stamps.sort()
            for iv in (whole, minute, stretch):
                iv.add_stamps(stamps, period)
            for values in diag_seen[seen_diag:]:
                for iv in (minute, stretch):
                    iv.add_diag(values)
            seen_diag = len(diag_seen)
            now = time.monotonic()
            if now >= next_rss:
                for k, p in pids.items():
                    samples[k].append((now - t_start, rss_kb(p)))
                next_rss += args.rss_every
            if not node.alive() or (loop_pid and not os.path.exists(f'/proc/{loop_pid}')):
                failed = 'the node or its loop child exited during the run'
                break
            if now >= next_report or now >= next_stretch:
                cpu = cpu_now(pids)
                rss, growth, fits = state()
                if now >= next_report:
                    print(line(f'{now - t_start:6.0f} s', minute.close(now, latest, cpu), rss,
                               fits, growth), flush=True)
                    minute = Interval(now, latest, cpu, minute.last_stamp)
                    next_report += args.report
                if now >= next_stretch:
                    rows.append((f'{stretch.t0 - t_start:.0f}–{now - t_start:.0f} s',
                                 stretch.close(now, latest, cpu), rss,
                                 {k: rss[k] - stretch_rss0[k] for k in pids}, fits))
                    stretch = Interval(now, latest, cpu, stretch.last_stamp)
                    stretch_rss0 = dict(rss)
                    next_stretch += args.table_every
        probe.recording = False
        t_stop = time.monotonic()
        cpu = cpu_now(pids)
        n = len(diag_seen)
        probe.spin_until(lambda: len(diag_seen) > n, 3.0)  # the reading after the end
        for values in diag_seen[seen_diag:n]:  # readings of the run only (not the last one)
            for iv in (minute, stretch):
                iv.add_diag(values)
        for values in diag_seen[n0(diag_seen, t_start):n]:  # statistics inside the run
            whole.add_diag(values)
        rss, growth, fits = state()
        load_after = kit.loadavg()
        if t_stop - minute.t0 > 1.0:
            print(line(f'{t_stop - t_start:6.0f} s', minute.close(t_stop, latest, cpu), rss,
                       fits, growth), flush=True)
        if t_stop - stretch.t0 > 1.0:
            rows.append((f'{stretch.t0 - t_start:.0f}–{t_stop - t_start:.0f} s',
                         stretch.close(t_stop, latest, cpu), rss,
                         {k: rss[k] - stretch_rss0[k] for k in pids}, fits))
        total = whole.close(t_stop, latest, cpu)
        rows.append(('whole run', total, rss, growth, fits))
    finally:
        node.close()
        if probe is not None:
            probe.close()
        rclpy.try_shutdown(context=context)
    print()
    print(kit.machine_line('bench_soak done'))
    print(f'run {total["seconds"]:.0f} s measured (+ {args.warmup:g} s warm-up), load '
          f'{load_before} -> {load_after}; parameters {path} (+ diagnostics_period 1, '
          f'realtime_priority {args.priority}); targets alternate every {args.switch:g} s; '
          f'{flip["n"]} targets published')
    print(line('whole run', total, rss, fits, growth))
    print('  counters: deltas of the /diagnostics readings at the bounds; jitter: worst reading '
          '(each covers the loop\'s statistics window); subscriber: header stamps of '
          '/joint_states; RSS fit: least squares over samples every '
          f'{args.rss_every:g} s')
    print()
    print(table(rows))
    if failed:
        print(f'FAILED: {failed}')
        return 1
    return 0


def n0(diag_seen, t_start):
    """Return the index of the first reading whose statistics window starts after the start."""
    wall0 = time.time() - (time.monotonic() - t_start)
    for i, values in enumerate(diag_seen):
        try:
            if float(values['_stamp']) - kit.DiagLog.span(values) >= wall0 - 0.05:
                return i
        except (KeyError, ValueError):
            continue
    return len(diag_seen)


def main(argv=None):
    """Parse the options and run the soak."""
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument('--duration', type=float, default=1800.0, help='measured s')
    parser.add_argument('--warmup', type=float, default=30.0,
                        help='s before the measurement (start-up allocations)')
    parser.add_argument('--switch', type=float, default=3.0,
                        help='s between target changes (thesis home <-> step target)')
    parser.add_argument('--report', type=float, default=60.0, help='s between report lines')
    parser.add_argument('--table-every', type=float, default=600.0,
                        help='s per row of the final table')
    parser.add_argument('--rss-every', type=float, default=10.0, help='s between RSS samples')
    parser.add_argument('--priority', type=int, default=50, help='realtime_priority')
    parser.add_argument('--load', choices=['quiet', 'hogs'], default='quiet',
                        help='hogs: two CPU hogs for the whole run')
    args = parser.parse_args(argv)
    domain = testing.setup_test_domain()
    print(kit.machine_line('bench_soak'))
    print(f'{args.duration:g} s, load {args.load}, ROS_DOMAIN_ID {domain} (LOCALHOST)',
          flush=True)
    with kit.hogs(args.load):
        return run(args)


if __name__ == '__main__':
    sys.exit(main())
