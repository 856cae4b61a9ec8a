#!/usr/bin/env python3
"""
Benchmark: the real-time loop process (fivebar_daq.rt_loop) against the floor of the machine.

For every rate (default 1000 and 200 Hz), wait strategy (sleep_spin, busy) and load (quiet;
``hogs``: two ``python -c "while True: pass"`` processes started and stopped by the bench),
one run of ``--duration`` s (default 60) of the loop on the simulated rig (realtime plant
clock) with an in-loop law (default: this file's joint-space spring-damper, plain floats), the
bench process acting as the node (heartbeat every 20 ms, draining the sample ring every 20 ms),
then, in the same load, the floor: a bare Python loop in its own spawned process with the same
scheduling, priority, wait strategy and deadline code (``rt_loop.run_cycles``) that does
nothing but record its start times. Per run: achieved rate, overruns (a cycle ending past its
next deadline), late cycles (starting > 10 % of a period after the deadline), period jitter
|period - nominal| p50/p99/max, law compute p50/p99/max, cycle work p50/p99, the CPU share of
the loop process (100 % = one core), samples lost by the drain, and the scheduling obtained.
Also prints the date, the run length and the load average before and after each run.

``--micro`` first times the ring writer's options (struct.pack_into, memoryview.cast element
stores, numpy element stores) for one record.

Run (source env.sh):  python src/fivebar_daq/bench/bench_rt_loop.py [--duration 60]
    [--rates 1000 200] [--strategies sleep_spin busy] [--loads quiet hogs] [--spin-us 200]
    [--priority 50] [--cpu -1] [--law module:Factory] [--micro]
No ROS, no network.
"""

import argparse
import datetime
import gc
import os
import platform
import struct
import subprocess
import sys
import time
import timeit

import numpy as np

_LAW_ZEROS = (0.0,) * 8


class SpringLaw:
    """
    A haptic stand-in in plain floats: a joint-space spring-damper about the start pose.

    tau_j = clamp(-k (q_j - q0_j) - b v_j, ±limit); the first call takes the pose.
    """

    def __init__(self, stiffness=0.5, damping=0.002, limit=0.05):
        """Set the gains (N·m/rad, N·m·s/rad) and the clamp (N·m)."""
        self.k = float(stiffness)
        self.b = float(damping)
        self.limit = float(limit)
        self.home = None

    def reset(self):
        """Forget the home pose."""
        self.home = None

    def compute(self, t, q0, q1, v0, v1):
        """Return the spring-damper torques."""
        if self.home is None:
            self.home = (q0, q1)
        k, b, lim = self.k, self.b, self.limit
        t0 = -k * (q0 - self.home[0]) - b * v0
        t1 = -k * (q1 - self.home[1]) - b * v1
        t0 = lim if t0 > lim else (-lim if t0 < -lim else t0)
        t1 = lim if t1 > lim else (-lim if t1 < -lim else t1)
        return (t0, t1)


# --------------------------------------------------------------------------- floor

class _FloorCore:
    """The bare loop: records its start times, nothing else (rt_loop.run_cycles drives it)."""

    def __init__(self, seam, rate_hz, duration):
        self.seam = seam
        self.period = 1.0 / rate_hz
        self.late = 0.1 * self.period
        self.end = time.monotonic() + duration
        self.push = seam.ring.push
        self.counters = seam.counters
        self.cycles = 0
        self.overruns = 0
        self.late_cycles = 0

    def note_overrun(self):
        self.overruns += 1
        self.counters.set('overruns', self.overruns)

    def cycle(self, deadline):
        t = time.monotonic()
        if t >= self.end:
            return False
        late = t - deadline
        if late > self.late:
            self.late_cycles += 1
            self.counters.set('late_cycles', self.late_cycles)
        self.cycles += 1
        self.push(0.0, 0.0, t, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, late, *_LAW_ZEROS)
        self.counters.set('cycles', self.cycles)
        return True


def floor_main(seam_name, rate_hz, strategy, spin_us, priority, cpu, duration):
    """Spawned: the bare loop with the loop's scheduling and waiting."""
    from fivebar_daq.rt_loop import configure_scheduling, make_waiter, run_cycles
    from fivebar_daq.shm import LoopSeam
    seam = LoopSeam.attach(seam_name, untrack=False)
    try:
        text, granted = configure_scheduling(priority, cpu, strategy, True)
        seam.counters.set_text('scheduling', text)
        seam.counters.set('pid', os.getpid())
        core = _FloorCore(seam, rate_hz, duration)
        wait = make_waiter(strategy, spin_us)
        gc.collect()
        gc.freeze()
        seam.counters.set_state('running')
        run_cycles(core, wait)
        seam.counters.set_state('stopped')
    finally:
        seam.close()


# --------------------------------------------------------------------------- helpers

def _cpu_seconds(pid):
    """Return the user + system CPU time (s) of process ``pid`` so far (Linux /proc)."""
    with open(f'/proc/{pid}/stat') as stream:
        fields = stream.read().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def _loadavg():
    return '/'.join(f'{v:.2f}' for v in os.getloadavg())


def _pct(values, q):
    return float(np.percentile(values, q)) if len(values) else float('nan')


def _figures(records, period):
    from fivebar_daq.shm import FIELD
    t = records[:, FIELD['t']]
    periods = np.diff(t)
    jitter = np.abs(periods - period) * 1e6
    law = records[:, FIELD['law_time']] * 1e6
    work = records[:, FIELD['cycle_time']] * 1e6
    return {
        'samples': int(t.size),
        'rate': (t.size - 1) / (t[-1] - t[0]) if t.size > 1 else 0.0,
        'jit50': _pct(jitter, 50), 'jit99': _pct(jitter, 99),
        'jitmax': float(jitter.max()) if jitter.size else float('nan'),
        'law50': _pct(law, 50), 'law99': _pct(law, 99),
        'lawmax': float(law.max()) if law.size else float('nan'),
        'work50': _pct(work, 50), 'work99': _pct(work, 99),
    }


def _measure(seam, pid, duration, period, pet=None):
    """Drain the ring for ``duration`` s (petting via ``pet``); return figures + counters."""
    ring = seam.ring
    ring.skip_to_latest()
    counters = seam.counters
    c0 = counters.snapshot()
    cpu0 = _cpu_seconds(pid)
    wall0 = time.monotonic()
    chunks = []
    lost = 0
    end = wall0 + duration
    while time.monotonic() < end:
        if pet is not None:
            pet()
        drained = ring.drain()
        lost += drained.lost
        if drained.records.size:
            chunks.append(drained.records)
        time.sleep(0.02)
    drained = ring.drain()
    lost += drained.lost
    chunks.append(drained.records)
    wall = time.monotonic() - wall0
    cpu = _cpu_seconds(pid) - cpu0
    c1 = counters.snapshot()
    records = np.concatenate(chunks)
    out = _figures(records, period)
    out.update({'overruns': c1['overruns'] - c0['overruns'],
                'late': c1['late_cycles'] - c0['late_cycles'],
                'cpu': 100.0 * cpu / wall, 'lost': lost, 'seconds': wall,
                'scheduling': c1['scheduling']})
    return out


def run_loop(rate, strategy, args):
    """Run the loop process for one configuration; return its figures."""
    from fivebar_daq.rt_loop import LoopConfig, LoopProcess
    config = LoopConfig(rate_hz=rate, wait_strategy=strategy, spin_us=args.spin_us,
                        realtime_priority=args.priority, cpu=args.cpu,
                        backend_kwargs={'clock': 'realtime'}, law=args.law,
                        heartbeat_timeout=0.2, command_timeout=0.05,
                        ring_capacity=max(8192, int(rate * 4)))
    with LoopProcess(config) as loop:
        loop.start()
        time.sleep(args.warmup)
        figures = _measure(loop.seam, loop.pid, args.duration, 1.0 / rate, pet=loop.heartbeat)
        figures['exit'] = loop.stop()
    return figures


def run_floor(rate, strategy, args):
    """Run the bare loop for one configuration; return its figures."""
    import multiprocessing
    from fivebar_daq.shm import LoopSeam
    seam = LoopSeam.create(ring_capacity=max(8192, int(rate * 4)))
    process = None
    try:
        ctx = multiprocessing.get_context('spawn')
        process = ctx.Process(target=floor_main, daemon=True,
                              args=(seam.name, rate, strategy, args.spin_us, args.priority,
                                    args.cpu, args.floor_duration + args.warmup + 5.0))
        process.start()
        deadline = time.monotonic() + 30.0
        while seam.counters.state != 'running' and time.monotonic() < deadline:
            time.sleep(0.01)
        time.sleep(args.warmup)
        figures = _measure(seam, process.pid, args.floor_duration, 1.0 / rate)
        process.kill()
        process.join(5.0)
    finally:
        if process is not None and process.is_alive():
            process.kill()
        seam.close()
    return figures


def start_hogs(n=2):
    """Start ``n`` CPU hogs; return their Popen objects."""
    return [subprocess.Popen([sys.executable, '-c', 'while True: pass'],
                             stdin=subprocess.DEVNULL) for _ in range(n)]


def stop_hogs(hogs):
    """Stop the hogs this bench started (by their own handles)."""
    for hog in hogs:
        hog.kill()
    for hog in hogs:
        hog.wait()


def micro():
    """Time the ring writer's options for one 16-field record; print ns per record."""
    capacity = 1024
    buf = bytearray(64 + capacity * 128)
    mv = memoryview(buf)
    d = mv.cast('d')
    body = struct.Struct('@15d')
    arr = np.ndarray((capacity, 16), dtype=np.float64, buffer=buf, offset=64)
    row = arr[5]
    vals = tuple(float(i) for i in range(15))

    def pack():
        d[88] = -1.0
        body.pack_into(mv, 64 + 5 * 128 + 8, *vals)
        d[88] = 5.0

    def view():
        d[88] = -1.0
        for i in range(1, 16):
            d[88 + i] = vals[i - 1]
        d[88] = 5.0

    def view_unrolled():
        v = vals
        d[88] = -1.0
        d[89] = v[0]; d[90] = v[1]; d[91] = v[2]; d[92] = v[3]; d[93] = v[4]  # noqa: E702
        d[94] = v[5]; d[95] = v[6]; d[96] = v[7]; d[97] = v[8]; d[98] = v[9]  # noqa: E702
        d[99] = v[10]; d[100] = v[11]; d[101] = v[12]; d[102] = v[13]  # noqa: E702
        d[103] = v[14]
        d[88] = 5.0

    def numpy_elements():
        v = vals
        row[0] = -1.0
        row[1] = v[0]; row[2] = v[1]; row[3] = v[2]; row[4] = v[3]; row[5] = v[4]  # noqa: E702
        row[6] = v[5]; row[7] = v[6]; row[8] = v[7]; row[9] = v[8]; row[10] = v[9]  # noqa
        row[11] = v[10]; row[12] = v[11]; row[13] = v[12]; row[14] = v[13]  # noqa: E702
        row[15] = v[14]
        row[0] = 5.0

    def numpy_slice():
        row[0] = -1.0
        row[1:16] = vals
        row[0] = 5.0

    from fivebar_daq.shm import SampleRing
    ring = SampleRing(bytearray(SampleRing.nbytes(capacity)), 0, capacity, init=True)

    def ring_push():
        ring.push(*vals)

    print('ring writer, one 16-field record (best of 5 x 100000):')
    for fn in (pack, view, view_unrolled, numpy_elements, numpy_slice, ring_push):
        best = min(timeit.repeat(fn, number=100000, repeat=5)) / 100000
        print(f'  {fn.__name__:16s} {best * 1e9:7.0f} ns')


def main(argv=None):
    """Run the benchmark and print the table."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[1])
    parser.add_argument('--duration', type=float, default=60.0, help='measured s per run')
    parser.add_argument('--floor-duration', type=float, default=None,
                        help='measured s of each floor run (default: --duration)')
    parser.add_argument('--warmup', type=float, default=1.0, help='s ignored after a start')
    parser.add_argument('--rates', type=float, nargs='+', default=[1000.0, 200.0])
    parser.add_argument('--strategies', nargs='+', default=['sleep_spin', 'busy'],
                        choices=['sleep_spin', 'busy'])
    parser.add_argument('--loads', nargs='+', default=['quiet', 'hogs'],
                        choices=['quiet', 'hogs'])
    parser.add_argument('--spin-us', type=float, default=200.0)
    parser.add_argument('--priority', type=int, default=50, help='SCHED_FIFO priority, 0 none')
    parser.add_argument('--cpu', type=int, default=-1, help='pin the loop to this CPU')
    parser.add_argument('--law', default='bench_rt_loop:SpringLaw',
                        help="in-loop law factory ('' for none: the loop outputs 0)")
    parser.add_argument('--no-floor', action='store_true')
    parser.add_argument('--micro', action='store_true', help='time the ring writer options')
    args = parser.parse_args(argv)
    if args.floor_duration is None:
        args.floor_duration = args.duration
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))  # the law, by name

    try:
        with open('/proc/sys/kernel/sched_rt_runtime_us') as stream:
            rt_runtime = stream.read().strip()
    except OSError:
        rt_runtime = '?'
    print(f'bench_rt_loop  {datetime.datetime.now().astimezone():%Y-%m-%d %H:%M %Z}  '
          f'{platform.node()}  {platform.platform()}  Python {platform.python_version()}  '
          f'{os.cpu_count()} CPUs  sched_rt_runtime_us {rt_runtime}')
    print(f'{args.duration:g} s per loop run, {args.floor_duration:g} s per floor run, '
          f'spin {args.spin_us:g} us, priority {args.priority}, cpu {args.cpu}, '
          f'law {args.law or "none"}; load average at start {_loadavg()}')
    if args.micro:
        micro()

    print(HEADER, flush=True)
    rows = []
    for rate in args.rates:
        for load in args.loads:
            for strategy in args.strategies:
                hogs = start_hogs() if load == 'hogs' else []
                try:
                    time.sleep(0.5 if hogs else 0.0)
                    before = _loadavg()
                    loop = run_loop(rate, strategy, args)
                    loop.update(kind='loop', rate_hz=rate, load=load, strategy=strategy,
                                load_before=before, load_after=_loadavg())
                    rows.append(loop)
                    _print_row(loop)
                    if not args.no_floor:
                        before = _loadavg()
                        floor = run_floor(rate, strategy, args)
                        floor.update(kind='floor', rate_hz=rate, load=load, strategy=strategy,
                                     load_before=before, load_after=_loadavg())
                        rows.append(floor)
                        _print_row(floor)
                finally:
                    stop_hogs(hogs)
    print()
    print(HEADER)
    print('-' * len(HEADER))
    for row in rows:
        print(_line(row))
    for row in rows:
        if row['kind'] == 'loop':
            print(f'  {row["rate_hz"]:g} Hz {row["strategy"]} {row["load"]}: '
                  f'{row["scheduling"]}; exit {row["exit"].state} ({row["exit"].reason})')
    print(f'load average at the end {_loadavg()}')
    return 0


HEADER = (f'{"kind":5s} {"Hz":>5s} {"strategy":10s} {"load":5s} {"s":>4s} {"rate":>8s} '
          f'{"overr":>5s} {"late":>5s} {"jit50":>6s} {"jit99":>7s} {"jitmax":>7s} '
          f'{"law50":>5s} {"law99":>5s} {"work50":>6s} {"work99":>6s} {"cpu%":>5s} '
          f'{"lost":>4s}  loadavg before -> after')


def _line(row):
    law = (f'{row["law50"]:5.1f} {row["law99"]:5.1f}' if row['kind'] == 'loop'
           else f'{"":5s} {"":5s}')
    work = (f'{row["work50"]:6.1f} {row["work99"]:6.1f}' if row['kind'] == 'loop'
            else f'{"":6s} {"":6s}')
    return (f'{row["kind"]:5s} {row["rate_hz"]:5g} {row["strategy"]:10s} {row["load"]:5s} '
            f'{row["seconds"]:4.0f} {row["rate"]:8.2f} {row["overruns"]:5d} {row["late"]:5d} '
            f'{row["jit50"]:6.1f} {row["jit99"]:7.1f} {row["jitmax"]:7.0f} {law} {work} '
            f'{row["cpu"]:5.1f} {row["lost"]:4d}  {row["load_before"]} -> {row["load_after"]}')


def _print_row(row):
    print(_line(row), flush=True)


if __name__ == '__main__':
    sys.exit(main())
