#!/usr/bin/env python3
"""
Benchmark: fake_hardware_node's /joint_states stream and CPU per loop process, per rate.

For every rate (default 200 and 1000 Hz), load (``quiet``; ``hogs``: two
``python -c "while True: pass"`` started and stopped by the bench) and wait strategy
(``sleep_spin`` with ``--spin-us``, ``busy``) the bench runs the installed
fake_hardware_node for ``--duration`` s (default 60) in a ROS domain of its own (LOCALHOST),
with an effort command stream at the loop rate from a process of its own (``--no-commands``:
none) and this process as a separate subscriber (rclpy's EventsExecutor), then, in the same
load, the floor: a bare Python loop in a spawned process that only waits for its deadlines with
``fivebar_daq.rt_loop``'s scheduling, waiter and deadline driver (same strategy, spin,
priority).

Per run: the loop's own figures from /diagnostics (achieved rate Δcycles / Δstamp, overruns,
late cycles, period jitter: p50 the median and p99/max the worst of the readings whose
statistics window, the last ``stats_window_samples`` records, lies inside the run), the
subscriber's (messages, rate, missing periods, largest gap, stamp jitter p50/p99/max over the
run: the stamps are the loop's encoder-read times), the CPU share (100 % = one core; /proc
utime+stime) of the node process, of its loop child (/diagnostics ``loop_pid`` or its child
process) and of the floor, the scheduling obtained, the date, run length and load average
before and after. Ends with a Markdown table for the README.

Run after building (source env.sh)::

    python src/fivebar_daq/bench/bench_joint_states.py [--duration 60] [--rates 200 1000]
        [--strategies sleep_spin busy] [--loads quiet hogs] [--spin-us 200] [--priority 50]
        [--cpu -1] [--no-commands] [--events-executor] [--param NAME=VALUE] [--no-floor]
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


def run_one(rate, strategy, args):
    """Run fake_hardware_node at ``rate`` with ``strategy``; return its figures."""
    params = {'rate_hz': float(rate), 'wait_strategy': strategy,
              'spin_us': float(args.spin_us), 'realtime_priority': int(args.priority),
              'cpu': int(args.cpu), 'diagnostics_period': 1.0,
              'events_executor': bool(args.events_executor)}
    params.update(dict(args.param or []))
    extra = [] if args.no_commands else [kit.stream_command(rate)]
    row = kit.run_loop_node('fivebar_daq', 'fake_hardware_node', params, rate, args.duration,
                            args.warmup, extra=extra)
    row.update(kind='node', rate_hz=rate, strategy=strategy)
    return row


def run_floor(rate, strategy, args):
    """Run the bare deadline loop; return its figures."""
    before = kit.loadavg()
    out = kit.run_floor(rate, strategy, args.spin_us, args.priority, args.cpu,
                        args.floor_duration, warmup=args.warmup, code=RT_LOOP_CODE)
    out.update(kind='floor', rate_hz=rate, strategy=strategy, load_before=before,
               load_after=kit.loadavg())
    return out


def print_row(row, load):
    """Print one run as it finishes."""
    f = kit.fmt
    if row['kind'] == 'floor':
        print(f'  [{kit.now_text()}] floor {row["rate_hz"]:g} Hz {row["strategy"]} {load}: '
              f'{f(row["seconds"], ".0f")} s, {f(row["rate"], ".2f")} Hz, '
              f'{row["overruns"]} overruns, {row["late"]} late, jitter p50/p99/max '
              f'{f(row["jit50"])}/{f(row["jit99"])}/{f(row["jitmax"], ".0f")} µs, '
              f'CPU {f(row["cpu"], ".0f")} %; {row["scheduling"]}; load '
              f'{row["load_before"]} -> {row["load_after"]}', flush=True)
        return
    s = row['sub']
    print(f'  [{kit.now_text()}] fake_hardware_node {row["rate_hz"]:g} Hz {row["strategy"]} '
          f'{load}: {row["seconds"]:g} s; loop {f(row["rate"], ".2f")} Hz, '
          f'{f(row["overruns"], ".0f")} overruns, {f(row["late"], ".0f")} late, jitter '
          f'p50/p99/max {f(row["jit50"])}/{f(row["jit99"])}/{f(row["jitmax"], ".0f")} µs '
          f'(diagnostics window {f(row["diag_seconds"], ".1f")} s'
          f'{PARTIAL if row["diag_partial"] else ""}); subscriber '
          f'{s["received"]} msgs, {f(s["recv_rate"], ".2f")} Hz received, {s["missing"]} '
          f'missing, largest gap {f(s["max_gap_ms"], ".2f")} ms, stamp jitter p50/p99/max '
          f'{f(s["jit50"])}/{f(s["jit99"])}/{f(s["jitmax"], ".0f")} µs; CPU node '
          f'{f(row["cpu_node"], ".1f")} % loop {f(row["cpu_loop"], ".1f")} % (pid '
          f'{row["loop_pid"]}); {row["scheduling"]} (wait {row["wait_strategy"]}, spin '
          f'{row["spin_us"]} µs); load {row["load_before"]} -> {row["load_after"]}',
          flush=True)


def table(results):
    """Return the README table."""
    f = kit.fmt
    header = ['Hz', 'wait', 'load', 's', 'loop Hz', 'overruns', 'loop jitter p50/p99/max µs',
              'subscriber msgs / missing / max gap ms', 'stamp jitter p50/p99/max µs',
              'CPU node / loop %', 'floor Hz / overruns / p99 µs / CPU %', 'load avg']
    rows = []
    for load, row, floor in results:
        s = row['sub']
        fl = ('-' if floor is None else
              f'{f(floor["rate"], ".2f")} / {floor["overruns"]} / {f(floor["jit99"])} / '
              f'{f(floor["cpu"], ".0f")}')
        rows.append([f'{row["rate_hz"]:g}', row['strategy'], load, f'{row["seconds"]:g}',
                     f(row['rate'], '.2f'), f(row['overruns'], '.0f'),
                     f'{f(row["jit50"])}/{f(row["jit99"])}/{f(row["jitmax"], ".0f")}'
                     + ('*' if row['diag_partial'] else ''),
                     f'{s["received"]} / {s["missing"]} / {f(s["max_gap_ms"], ".2f")}',
                     f'{f(s["jit50"])}/{f(s["jit99"])}/{f(s["jitmax"], ".0f")}',
                     f'{f(row["cpu_node"], ".0f")} / {f(row["cpu_loop"], ".0f")}', fl,
                     f'{row["load_before"].split("/")[0]} → {row["load_after"].split("/")[0]}'])
    return kit.markdown_table(header, rows)


def main(argv=None):
    """Parse arguments, run the benchmark, print the table."""
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument('--rates', type=float, nargs='+', default=[200.0, 1000.0])
    parser.add_argument('--duration', type=float, default=60.0, help='measured s per run')
    parser.add_argument('--floor-duration', type=float, default=None,
                        help='measured s of each floor run (default: --duration)')
    parser.add_argument('--warmup', type=float, default=3.0, help='s ignored after a start')
    parser.add_argument('--strategies', nargs='+', default=['sleep_spin', 'busy'],
                        choices=['sleep_spin', 'busy'])
    parser.add_argument('--loads', nargs='+', default=['quiet', 'hogs'],
                        choices=['quiet', 'hogs'])
    parser.add_argument('--spin-us', type=float, default=200.0, help='sleep_spin window')
    parser.add_argument('--priority', type=int, default=50,
                        help='realtime_priority (SCHED_FIFO), 0: none')
    parser.add_argument('--cpu', type=int, default=-1, help='pin the loop to this CPU')
    parser.add_argument('--commands', action='store_true',
                        help='an effort command stream at the loop rate (the default)')
    parser.add_argument('--no-commands', action='store_true',
                        help='no effort command stream')
    parser.add_argument('--events-executor', action='store_true',
                        help="events_executor: true (rclpy's experimental EventsExecutor)")
    parser.add_argument('--param', type=parse_param, action='append', metavar='NAME=VALUE',
                        help='a further node parameter (repeatable), e.g. io_process=false')
    parser.add_argument('--no-floor', action='store_true', help='skip the floor runs')
    args = parser.parse_args(argv)
    if args.floor_duration is None:
        args.floor_duration = args.duration
    domain = testing.setup_test_domain()
    print(kit.machine_line('bench_joint_states'))
    print(f'fake_hardware_node, {args.duration:g} s per run, {args.floor_duration:g} s per '
          f'floor run, warm-up {args.warmup:g} s; commands '
          f'{"off" if args.no_commands else "on (a stream process at the loop rate)"}, spin '
          f'{args.spin_us:g} µs, priority {args.priority}, cpu {args.cpu}, executor '
          f'{"EventsExecutor" if args.events_executor else "SingleThreadedExecutor"}; extra '
          f'parameters {dict(args.param or []) or "none"}; ROS_DOMAIN_ID {domain} (LOCALHOST)',
          flush=True)
    results = []
    for rate in args.rates:
        for load in args.loads:
            for strategy in args.strategies:
                with kit.hogs(load):
                    row = run_one(rate, strategy, args)
                    print_row(row, load)
                    floor = None if args.no_floor else run_floor(rate, strategy, args)
                    if floor is not None:
                        print_row(floor, load)
                results.append((load, row, floor))
    print()
    print(kit.machine_line('bench_joint_states done'))
    for load, row, floor in results:
        if load == results[0][0]:
            print(f'  scheduling {row["rate_hz"]:g} Hz {row["strategy"]}: {row["scheduling"]}'
                  + (f'; floor: {floor["scheduling"]}' if floor else ''))
    print(f'  loop jitter from /diagnostics: the loop\'s statistics cover its last '
          f'{kit.fmt(results[0][1]["stats_span"], "g")} s of records; of the readings whose '
          'span lies inside the run, p50 = the median reading, p99/max = the worst; '
          'subscriber figures from the /joint_states stamps over the whole run (jitter over '
          'stamp pairs one period apart)')
    if any(row['diag_partial'] for _, row, _ in results):
        print('  * the loop\'s statistics window is longer than the run: its percentiles '
              'include warm-up samples')
    print()
    print(table(results))
    return 0 if all(math.isfinite(r['sub']['rate']) for _, r, _ in results) else 1


if __name__ == '__main__':
    sys.exit(main())
