#!/usr/bin/env python3
"""
Benchmark: the 1 kHz haptic loop (loop process) against the floor of the machine.

For every rate (default 1000 Hz; 2000 is the stretch figure), load (``quiet``; ``hogs``: two
``python -c "while True: pass"`` started and stopped by the bench), wait strategy
(``sleep_spin`` with ``--spin-us``, ``busy``) and node configuration:

* ``haptic``: haptic_loop_node (fake hardware, the control law in the loop process), given
  joint targets 4 mm apart, alternated every 0.5 s, so that the law works;
* ``fake``: fake_hardware_node alone, with an effort command stream at the loop rate from a
  process of its own (``python -m fivebar_testing.benchkit stream``),

one run of ``--duration`` s (default 60) in a ROS domain of its own (LOCALHOST), with this
process as a separate subscriber of /joint_states at the loop rate (rclpy's EventsExecutor),
then in the same load the floor: a bare Python loop in a spawned process that only waits for
its deadlines with ``fivebar_daq.rt_loop``'s own scheduling, waiter and deadline driver, the
same strategy, spin and priority (``fivebar_testing.benchkit.run_floor``).

Per run, from the loop (its ring, via /diagnostics; the node's percentiles cover its own
statistics window, the last ``stats_window_samples`` records: of the readings whose window lies
inside the run, the run's p50 is the median reading and p99/max the worst):
achieved rate (Δcycles / Δstamp), overruns (a cycle ending past its next deadline), late
cycles, period jitter p50/p99/max, law compute p50/p99 (haptic); from the subscriber's
stamps (the loop's encoder-read times): rate, missing periods, jitter p50/p99/max over the
run; the CPU share (100 % = one core) of the node process and of its loop child (``loop_pid``
or the child process; /proc/<pid>/stat utime+stime); the scheduling obtained. Also the
date, run length and load average before and after each run; at the end a Markdown table for
the README with the floor beside each run and issue #10's goals checked.

Run (after ``make build``, in a sourced shell)::

    python src/fivebar_controller/bench/bench_haptic_loop.py [--duration 60] [--rates 1000]
        [--configs haptic fake] [--strategies sleep_spin busy] [--loads quiet hogs]
        [--spin-us 200] [--priority 50] [--cpu -1] [--param NAME=VALUE ...] [--no-floor]
"""

import argparse
import math
import sys

from fivebar_testing import benchkit as kit
from fivebar_testing import harness as testing

#: The loop's own scheduling, waiter and deadline driver, for the floor.
RT_LOOP_CODE = {'scheduling': 'fivebar_daq.rt_loop:configure_scheduling',
                'waiter': 'fivebar_daq.rt_loop:make_waiter',
                'run_cycles': 'fivebar_daq.rt_loop:run_cycles'}
#: Two points 4 mm apart well inside the workspace: the law keeps working.
POINTS = ((0.03, 0.15), (0.034, 0.15))
EXECUTABLES = {'haptic': ('fivebar_controller', 'haptic_loop_node'),
               'fake': ('fivebar_daq', 'fake_hardware_node')}

#: Printed when the node's statistics window is longer than the run.
PARTIAL = (' (PARTIAL: the loop\'s statistics window is longer than the run, its percentiles '
           'include warm-up samples; run longer)')


def parse_param(text):
    """Parse ``NAME=VALUE`` (VALUE as YAML: numbers, booleans, lists)."""
    import yaml
    name, sep, value = text.partition('=')
    if not sep or not name:
        raise argparse.ArgumentTypeError(f'expected NAME=VALUE, got {text!r}')
    return name, yaml.safe_load(value)


def node_params(config, rate, strategy, args):
    """Return the parameters of the node of one run."""
    params = {'rate_hz': float(rate), 'wait_strategy': strategy,
              'spin_us': float(args.spin_us), 'realtime_priority': int(args.priority),
              'cpu': int(args.cpu), 'diagnostics_period': 1.0}
    if config == 'haptic':
        params.update({'control_rate_hz': float(rate), 'passivity.delay_samples': 0})
    params.update(dict(args.param or []))
    return params


def run_node(config, rate, strategy, args):
    """Run one node configuration for ``args.duration`` s; return its figures."""
    import numpy as np
    from fivebar_kinematics.kinematics import FiveBarKinematics
    from fivebar_kinematics.rig import JOINT_NAMES
    package, executable = EXECUTABLES[config]
    extra, work, setup = [], None, None
    if config == 'fake':
        extra = [kit.stream_command(rate)]
    else:
        thetas = [FiveBarKinematics().inverse(np.array(p)) for p in POINTS]
        state = {'flip': 0}

        def make_publisher(probe):
            from rclpy.qos import QoSDurabilityPolicy, QoSProfile, QoSReliabilityPolicy
            from sensor_msgs.msg import JointState
            state['pub'] = probe.node.create_publisher(
                JointState, '/fivebar/target_joints',
                QoSProfile(depth=10, reliability=QoSReliabilityPolicy.RELIABLE,
                           durability=QoSDurabilityPolicy.VOLATILE))
            state['msg'] = JointState(name=list(JOINT_NAMES))

        def publish_target(probe):
            state['flip'] += 1
            msg = state['msg']
            msg.position = [float(v) for v in thetas[state['flip'] % 2]]
            state['pub'].publish(msg)
        work, setup = publish_target, make_publisher
    row = kit.run_loop_node(package, executable, node_params(config, rate, strategy, args),
                            rate, args.duration, args.warmup, extra=extra, work=work,
                            setup=setup)
    sub = row['sub']
    row.update(kind=config, rate_hz=rate, strategy=strategy,
               delivered=100.0 * sub['received'] / (sub['received'] + sub['missing'])
               if sub['received'] else math.nan)
    return row


def run_floor(rate, strategy, args):
    """Run the bare deadline loop for ``args.floor_duration`` s; return its figures."""
    before = kit.loadavg()
    out = kit.run_floor(rate, strategy, args.spin_us, args.priority, args.cpu,
                        args.floor_duration, warmup=args.warmup, code=RT_LOOP_CODE)
    out.update(kind='floor', rate_hz=rate, strategy=strategy, load_before=before,
               load_after=kit.loadavg())
    return out


def goals(row, floor, load):
    """Return issue #10's goals for this run as text ('ok' or what missed)."""
    rate, misses = row['rate_hz'], []
    if load == 'quiet':
        if not row['rate'] >= rate * (1 - 0.5 / 1000):
            misses.append(f'rate < {rate * (1 - 0.5 / 1000):g}')
        if not row['overruns'] == 0:
            misses.append('overruns > 0')
        if not row['jit99'] <= 50.0:
            misses.append('p99 > 50 µs')
        if not row['jitmax'] <= 500.0:
            misses.append('max > 500 µs')
    else:
        if not row['rate'] >= rate * (1 - 1.0 / 1000):
            misses.append(f'rate < {rate * (1 - 1.0 / 1000):g}')
        if floor is None:
            misses.append('no floor')
        else:
            if not row['overruns'] <= max(3.0, 1.5 * floor['overruns']):
                misses.append(f'overruns > {max(3.0, 1.5 * floor["overruns"]):g}')
            if not row['jit99'] <= 1.5 * floor['jit99']:
                misses.append(f'p99 > {1.5 * floor["jit99"]:.1f} µs')
    if row['kind'] == 'haptic' and not row['law99'] <= 30.0:
        misses.append('law p99 > 30 µs')
    return 'ok' if not misses else 'miss: ' + ', '.join(misses)


def print_row(row, load):
    """Print one run as it finishes."""
    f = kit.fmt
    if row['kind'] == 'floor':
        print(f'  [{kit.now_text()}] floor  {row["rate_hz"]:g} Hz {row["strategy"]} {load}: '
              f'{f(row["seconds"], ".0f")} s, {f(row["rate"], ".2f")} Hz, '
              f'{row["overruns"]} overruns, {row["late"]} late, jitter p50/p99/max '
              f'{f(row["jit50"])}/{f(row["jit99"])}/{f(row["jitmax"], ".0f")} µs, '
              f'CPU {f(row["cpu"], ".0f")} %; {row["scheduling"]}; load '
              f'{row["load_before"]} -> {row["load_after"]}', flush=True)
        return
    s = row['sub']
    print(f'  [{kit.now_text()}] {row["kind"]:6s} {row["rate_hz"]:g} Hz {row["strategy"]} '
          f'{load}: {row["seconds"]:g} s; loop {f(row["rate"], ".2f")} Hz, '
          f'{f(row["overruns"], ".0f")} overruns, {f(row["late"], ".0f")} late, jitter '
          f'p50/p99/max {f(row["jit50"])}/{f(row["jit99"])}/{f(row["jitmax"], ".0f")} µs, '
          f'law p50/p99/max {f(row["law50"])}/{f(row["law99"])}/{f(row["lawmax"])} µs; '
          f'subscriber {s["received"]} msgs ({f(row["delivered"])} % of the periods), '
          f'{f(s["recv_rate"], ".2f")} Hz received, {s["missing"]} missing, largest gap '
          f'{f(s["max_gap_ms"], ".2f")} ms, jitter p50/p99/max {f(s["jit50"])}/'
          f'{f(s["jit99"])}/{f(s["jitmax"], ".0f")} µs; CPU node {f(row["cpu_node"], ".0f")} '
          f'% loop {f(row["cpu_loop"], ".0f")} % (pid {row["loop_pid"]}); diagnostics window '
          f'{f(row["diag_seconds"], ".1f")} s{PARTIAL if row["diag_partial"] else ""}; '
          f'{row["scheduling"]} (wait {row["wait_strategy"]}, spin {row["spin_us"]} µs); load '
          f'{row["load_before"]} -> {row["load_after"]}', flush=True)


def table(results):
    """Return the README table: each run beside its floor, with the goals."""
    f = kit.fmt
    header = ['node', 'Hz', 'wait', 'load', 's', 'loop Hz', 'overruns', 'jitter p50/p99/max µs',
              'law p50/p99 µs', 'subscriber Hz / missing / p99 µs', 'CPU node/loop %',
              'floor Hz / overruns / p99 / max µs', 'load avg', 'goal']
    rows = []
    for load, row, floor in results:
        if row['kind'] == 'floor':
            continue
        s = row['sub']
        fl = ('-' if floor is None else
              f'{f(floor["rate"], ".2f")} / {floor["overruns"]} / {f(floor["jit99"])} / '
              f'{f(floor["jitmax"], ".0f")}')
        law = (f'{f(row["law50"])}/{f(row["law99"])}' if row['kind'] == 'haptic' else '-')
        rows.append([EXECUTABLES[row['kind']][1], f'{row["rate_hz"]:g}', row['strategy'],
                     load, f'{row["seconds"]:g}', f(row['rate'], '.2f'),
                     f(row['overruns'], '.0f'),
                     f'{f(row["jit50"])}/{f(row["jit99"])}/{f(row["jitmax"], ".0f")}'
                     + ('*' if row['diag_partial'] else ''), law,
                     f'{f(s["recv_rate"], ".2f")} / {s["missing"]} / {f(s["jit99"])}',
                     f'{f(row["cpu_node"], ".0f")}/{f(row["cpu_loop"], ".0f")}', fl,
                     f'{row["load_before"].split("/")[0]} → {row["load_after"].split("/")[0]}',
                     goals(row, floor, load)])
    return kit.markdown_table(header, rows)


def main(argv=None):
    """Run the benchmark and print the table."""
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument('--duration', type=float, default=60.0, help='measured s per run')
    parser.add_argument('--floor-duration', type=float, default=None,
                        help='measured s of each floor run (default: --duration)')
    parser.add_argument('--warmup', type=float, default=3.0, help='s ignored after a start')
    parser.add_argument('--rates', type=float, nargs='+', default=[1000.0])
    parser.add_argument('--configs', nargs='+', default=['haptic', 'fake'],
                        choices=sorted(EXECUTABLES))
    parser.add_argument('--strategies', nargs='+', default=['sleep_spin', 'busy'],
                        choices=['sleep_spin', 'busy'])
    parser.add_argument('--loads', nargs='+', default=['quiet', 'hogs'],
                        choices=['quiet', 'hogs'])
    parser.add_argument('--spin-us', type=float, default=200.0, help='sleep_spin window')
    parser.add_argument('--priority', type=int, default=50,
                        help='realtime_priority (SCHED_FIFO), 0: none')
    parser.add_argument('--cpu', type=int, default=-1, help='pin the loop to this CPU')
    parser.add_argument('--param', type=parse_param, action='append', metavar='NAME=VALUE',
                        help='a further node parameter (repeatable), e.g. io_process=false')
    parser.add_argument('--no-floor', action='store_true', help='skip the floor runs')
    args = parser.parse_args(argv)
    if args.floor_duration is None:
        args.floor_duration = args.duration
    domain = testing.setup_test_domain()
    print(kit.machine_line('bench_haptic_loop'))
    print(f'{args.duration:g} s per run, {args.floor_duration:g} s per floor run, warm-up '
          f'{args.warmup:g} s; spin {args.spin_us:g} µs, priority {args.priority}, cpu '
          f'{args.cpu}; configs {" ".join(args.configs)}; extra parameters '
          f'{dict(args.param or []) or "none"}; ROS_DOMAIN_ID {domain} (LOCALHOST)', flush=True)
    results = []
    for rate in args.rates:
        for load in args.loads:
            for strategy in args.strategies:
                with kit.hogs(load):
                    runs = []
                    for config in args.configs:
                        row = run_node(config, rate, strategy, args)
                        print_row(row, load)
                        runs.append(row)
                    floor = None if args.no_floor else run_floor(rate, strategy, args)
                    if floor is not None:
                        print_row(floor, load)
                results += [(load, row, floor) for row in runs]
    print()
    print(kit.machine_line('bench_haptic_loop done'))
    seen = set()
    for load, row, floor in results:
        key = (row['kind'], row['strategy'], row['scheduling'])
        if key not in seen:
            seen.add(key)
            print(f'  scheduling {EXECUTABLES[row["kind"]][1]} {row["strategy"]}: '
                  f'{row["scheduling"]}' + (f'; floor: {floor["scheduling"]}' if floor
                                            else ''))
    print(f'  jitter and law from /diagnostics: the loop\'s statistics cover its last '
          f'{kit.fmt(results[0][1]["stats_span"], "g")} s of records; of the readings whose '
          'span lies inside the run, p50 = the median reading, p99/max = the worst; '
          'subscriber figures from the /joint_states stamps over the whole run (jitter over '
          'stamp pairs one period apart)')
    if any(row['diag_partial'] for _, row, _ in results):
        print('  * the loop\'s statistics window is longer than the run: its percentiles '
              'include warm-up samples')
    print()
    print(table(results))
    return 0


if __name__ == '__main__':
    sys.exit(main())
