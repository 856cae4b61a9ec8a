"""
Shared parts of the timing benches (benches only; imports no fivebar package).

- the run's header: date, host, kernel, CPUs, ``sched_rt_runtime_us``, load average
  (:func:`machine_line`, :func:`loadavg`);
- CPU hogs started and stopped by the bench, by their own handles (:func:`hogs`);
- CPU accounting of a process from ``/proc/<pid>/stat`` (:func:`cpu_seconds`,
  :class:`CpuMeter`) and the loop child of a node process (:func:`loop_child`);
- figures from header stamps (:func:`stamp_figures`: rate, missing periods, jitter) and from
  latencies (:func:`latency_figures`);
- the windows of /diagnostics reduced to one run (:class:`DiagLog`);
- the floor of a deadline loop (:func:`run_floor`): a bare Python loop in a spawned process
  that only waits for its deadlines; the scheduling, the waiter and the deadline driver are
  given by dotted name (the benches pass ``fivebar_daq.rt_loop``'s, so the floor waits with the
  loop's own code; this module's stand-ins are the default);
- the floor of a ROS hop (``python -m fivebar_testing.benchkit pong``: a bare rclpy JointState
  echo; :class:`PingPong` pings it from the bench process) and a JointState stream publisher
  (``python -m fivebar_testing.benchkit stream``: commands at a rate, from a process of its own);
- a Markdown table (:func:`markdown_table`).

rclpy and the message packages are imported only inside the functions that need them.
"""

import argparse
import contextlib
import datetime
import gc
import importlib
import math
import os
import platform
import subprocess
import sys
import threading
import time

import numpy as np

# --------------------------------------------------------------------------- machine, load


def loadavg():
    """Return the 1/5/15 min load averages as ``'a/b/c'``."""
    return '/'.join(f'{v:.2f}' for v in os.getloadavg())


def machine_line(name):
    """Return a one-line header: bench name, local date and time, machine, load average."""
    try:
        with open('/proc/sys/kernel/sched_rt_runtime_us') as stream:
            rt_runtime = stream.read().strip()
    except OSError:
        rt_runtime = '?'
    return (f'{name}  {datetime.datetime.now().astimezone():%Y-%m-%d %H:%M:%S %Z}  '
            f'{platform.node()}  {platform.platform()}  Python {platform.python_version()}  '
            f'{os.cpu_count()} CPUs  sched_rt_runtime_us {rt_runtime}  load average {loadavg()}')


def now_text():
    """Return the local time as ``HH:MM:SS``."""
    return datetime.datetime.now().strftime('%H:%M:%S')


def start_hogs(n=2):
    """Start ``n`` CPU hogs (``python -c "while True: pass"``); return their Popen handles."""
    procs = [subprocess.Popen([sys.executable, '-c', 'while True: pass'],
                              stdin=subprocess.DEVNULL) for _ in range(n)]
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline:  # until each one burns CPU (the interpreter is up)
        try:
            if all(cpu_seconds(p.pid) >= 0.2 for p in procs):
                break
        except OSError:
            break
        time.sleep(0.05)
    return procs


def stop_hogs(procs):
    """Kill the hogs this bench started (by their handles) and reap them."""
    for proc in procs:
        if proc.poll() is None:
            proc.kill()
    for proc in procs:
        proc.wait()


@contextlib.contextmanager
def hogs(load):
    """Run the block under ``load``: ``'quiet'`` (nothing) or ``'hogs'`` (two CPU hogs)."""
    if load not in ('quiet', 'hogs'):
        raise ValueError(f"load must be 'quiet' or 'hogs', got {load!r}")
    procs = start_hogs(2) if load == 'hogs' else []
    try:
        yield procs
    finally:
        stop_hogs(procs)


# --------------------------------------------------------------------------- CPU accounting

def cpu_seconds(pid):
    """Return the user + system CPU time (s) of process ``pid`` so far (Linux /proc)."""
    with open(f'/proc/{pid}/stat') as stream:
        fields = stream.read().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def children(pid):
    """Return the pids of the direct children of ``pid`` (empty if it is gone)."""
    out = []
    try:
        for task in os.listdir(f'/proc/{pid}/task'):
            with open(f'/proc/{pid}/task/{task}/children') as stream:
                out += [int(v) for v in stream.read().split()]
    except OSError:
        pass
    return out


def wait_gone(pid, timeout=5.0):
    """Wait until process ``pid`` is gone (or a zombie); return whether it is."""
    def gone():
        try:
            with open(f'/proc/{pid}/stat') as stream:
                return stream.read().rsplit(')', 1)[1].split()[0] in ('Z', 'X')
        except OSError:
            return True
    deadline = time.monotonic() + timeout
    while not gone() and time.monotonic() < deadline:
        time.sleep(0.05)
    return gone()


def warn_if_alive(pid, what, timeout=5.0):
    """Print a warning when ``pid`` (e.g. a loop child) outlives its node by ``timeout`` s."""
    if pid and not wait_gone(pid, timeout):
        print(f'WARNING: {what} (pid {pid}) still runs {timeout:g} s after its node exited: '
              f'{cmdline(pid)}', flush=True)
        return True
    return False


def cmdline(pid):
    """Return the command line of ``pid`` as one string ('' if it is gone)."""
    try:
        with open(f'/proc/{pid}/cmdline', 'rb') as stream:
            return stream.read().replace(b'\0', b' ').decode(errors='replace').strip()
    except OSError:
        return ''


def loop_child(node_pid, reported=None):
    """
    Return the pid of the loop process of a node process, or None.

    ``reported``: the pid the node reports (/diagnostics ``loop_pid``), used when it is a live
    child of ``node_pid``. Otherwise the one child that is not multiprocessing's resource
    tracker (the loop is started with the spawn method, which also starts the tracker).
    """
    kids = children(node_pid)
    try:
        pid = int(float(reported)) if reported not in (None, '') else None
    except ValueError:
        pid = None
    if pid is not None and pid > 0 and (pid in kids or os.path.exists(f'/proc/{pid}')):
        return pid
    kids = [k for k in kids if 'resource_tracker' not in cmdline(k)]
    return kids[0] if len(kids) == 1 else None


class CpuMeter:
    """CPU share (100 % = one core) of named processes between :meth:`start` and :meth:`stop`."""

    def __init__(self, pids):
        """``pids``: {label: pid or None}; None entries report nan."""
        self.pids = dict(pids)
        self._t0 = None
        self._c0 = {}

    def _read(self):
        out = {}
        for label, pid in self.pids.items():
            try:
                out[label] = cpu_seconds(pid) if pid else math.nan
            except OSError:
                out[label] = math.nan
        return out

    def start(self):
        """Take the first reading; return self."""
        self._c0 = self._read()
        self._t0 = time.monotonic()
        return self

    def stop(self):
        """Return {label: percent of one core} since :meth:`start`."""
        c1 = self._read()
        wall = time.monotonic() - self._t0
        return {label: 100.0 * (c1[label] - self._c0[label]) / wall for label in self.pids}


# --------------------------------------------------------------------------- figures

def _pct(values, q):
    values = np.asarray(values, dtype=float)
    return float(np.percentile(values, q)) if values.size else math.nan


def stamp_figures(stamps, period):
    """
    Return the figures of a stream of header stamps (s) of a loop of ``period`` s.

    ``received``: stamps received; ``span``: last − first (s); ``rate``: loop periods per
    second seen in the stamps ((received − 1 + missing) / span); ``recv_rate``: received
    messages per second; ``missing``: periods with no message between consecutive stamps
    (a skipped cycle or a message lost on the way); ``max_gap_ms``; ``jit50/99/max``:
    |Δstamp − period| (µs) over consecutive pairs one period apart (so a loss is counted in
    ``missing``, not as jitter).
    """
    t = np.unique(np.asarray(stamps, dtype=float))
    out = {'received': int(t.size), 'span': 0.0, 'rate': math.nan, 'recv_rate': math.nan,
           'missing': 0, 'max_gap_ms': math.nan, 'jit50': math.nan, 'jit99': math.nan,
           'jitmax': math.nan}
    if t.size < 3:
        return out
    dt = np.diff(t)
    steps = np.rint(dt / period)
    missing = int(np.sum(np.maximum(steps - 1, 0)))
    jitter = np.abs(dt[steps == 1] - period) * 1e6
    span = float(t[-1] - t[0])
    out.update(span=span, rate=(t.size - 1 + missing) / span, recv_rate=(t.size - 1) / span,
               missing=missing, max_gap_ms=float(dt.max()) * 1e3, jit50=_pct(jitter, 50),
               jit99=_pct(jitter, 99),
               jitmax=float(jitter.max()) if jitter.size else math.nan)
    return out


def latency_figures(latencies_ms):
    """Return {'n', 'p50', 'p99', 'max'} (ms) of a sequence of latencies (ms)."""
    a = np.asarray(latencies_ms, dtype=float)
    a = a[np.isfinite(a)]
    return {'n': int(a.size), 'p50': _pct(a, 50), 'p99': _pct(a, 99),
            'max': float(a.max()) if a.size else math.nan}


def ratio(a, b):
    """Return a / b, nan when either is missing or b is 0."""
    try:
        a, b = float(a), float(b)
    except (TypeError, ValueError):
        return math.nan
    return a / b if b and math.isfinite(a) and math.isfinite(b) else math.nan


# --------------------------------------------------------------------------- diagnostics

def _float(value):
    try:
        return float(value)
    except (TypeError, ValueError):
        return math.nan


class DiagLog:
    """
    The /diagnostics key-values of one status, reduced over a measured window.

    :meth:`add` each message's values with its header stamp (s); :meth:`mark_start` /
    :meth:`mark_end` bound the window (the reading in force at each bound is the latest one
    received before it; call :meth:`mark_end` after one more diagnostics period). Counters
    are deltas over the window. A node's percentiles cover its own statistics window (the last
    ``stats_window_samples`` records when it reports them, else the last second): a reading
    counts only when that span lies inside the measured run (stamp − span >= the start), so
    no warm-up sample leaks in; the run's figure is the worst such reading (p99, max) or the
    median one (p50). When no reading qualifies (a run shorter than the node's window), the
    last one is used and :attr:`partial` is set.
    """

    def __init__(self):
        """Start empty."""
        self.entries = []  # (stamp s, dict)
        self._start = None
        self._end = None
        self._t_start = None
        self.partial = False

    def add(self, stamp, values):
        """Keep one message's values (a dict of strings) stamped ``stamp`` (s)."""
        self.entries.append((float(stamp), dict(values)))

    def latest(self, key, default=None):
        """Return the last value received for ``key``."""
        for _, values in reversed(self.entries):
            if key in values:
                return values[key]
        return default

    def mark_start(self):
        """Start the window now (at the next entry)."""
        self._start = len(self.entries)
        self._t_start = time.time()

    def mark_end(self):
        """End the window now (after the last entry)."""
        self._end = len(self.entries)

    def window(self):
        """Return the entries in the window, and the last one before its start."""
        start = max(0, (self._start or 0) - 1)
        end = self._end if self._end is not None else len(self.entries)
        return self.entries[start:end]

    def delta(self, key):
        """Return the change of a counter over the window (nan if not reported)."""
        entries = [(s, v) for s, v in self.window() if key in v]
        if len(entries) < 2:
            return math.nan
        return _float(entries[-1][1][key]) - _float(entries[0][1][key])

    def rate(self, key='cycles'):
        """Return Δkey / Δstamp over the window (Hz), nan if not reported."""
        entries = [(s, v) for s, v in self.window() if key in v]
        if len(entries) < 2 or entries[-1][0] <= entries[0][0]:
            return math.nan
        return (_float(entries[-1][1][key]) - _float(entries[0][1][key])) / \
            (entries[-1][0] - entries[0][0])

    @staticmethod
    def span(values):
        """Return the time (s) a reading's percentiles cover (its statistics window)."""
        samples = _float(values.get('stats_window_samples'))
        rate = _float(values.get('rate_hz_target'))
        if math.isfinite(samples) and math.isfinite(rate) and samples > 0 and rate > 0:
            return samples / rate
        return 1.0

    def values(self, key):
        """Return the readings of ``key`` whose statistics lie inside the run (floats)."""
        start = self._start or 0
        end = self._end if self._end is not None else len(self.entries)
        entries = [(s, v) for s, v in self.entries[start:end] if key in v]
        t0 = self._t_start if self._t_start is not None else -math.inf
        inside = [v for s, v in entries if s - self.span(v) >= t0 - 0.05]
        if not inside and entries:
            self.partial = True
            inside = [entries[-1][1]]
        return np.array([_float(v[key]) for v in inside])

    def worst(self, key):
        """Return the largest reading of ``key`` in the window (nan if none)."""
        v = self.values(key)
        v = v[np.isfinite(v)]
        return float(v.max()) if v.size else math.nan

    def median(self, key):
        """Return the median reading of ``key`` in the window (nan if none)."""
        v = self.values(key)
        v = v[np.isfinite(v)]
        return float(np.median(v)) if v.size else math.nan


def diag_values(status):
    """Return a DiagnosticStatus's values as a dict."""
    return {kv.key: kv.value for kv in status.values}


# --------------------------------------------------------------------------- floor loop

def _default_scheduling(priority, cpu=-1, wait_strategy='sleep_spin', lock_memory=True):
    """Stand-in of the loop's scheduling: SCHED_FIFO where granted, pinning, 1 ns timer slack."""
    notes = []
    if cpu >= 0:
        try:
            os.sched_setaffinity(0, {cpu})
            notes.append(f'pinned to CPU {cpu}')
        except (AttributeError, OSError, ValueError) as exc:
            notes.append(f'not pinned ({exc})')
    policy, granted = 'SCHED_OTHER', 0
    if priority > 0 and wait_strategy != 'busy':
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
            policy, granted = f'SCHED_FIFO {priority}', priority
        except (AttributeError, OSError) as exc:
            policy = f'SCHED_OTHER (SCHED_FIFO {priority} refused: {exc})'
    try:
        import ctypes
        ctypes.CDLL(None).prctl(29, 1, 0, 0, 0)  # PR_SET_TIMERSLACK 1 ns
    except (OSError, AttributeError):
        pass
    return ', '.join([policy] + notes), granted


def _default_waiter(wait_strategy, spin_us, clock=time.monotonic):
    """Stand-in of the loop's waiter: busy-wait, or sleep to ``spin_us`` before, then spin."""
    if wait_strategy == 'busy':
        def wait(deadline):
            while clock() < deadline:
                pass
        return wait
    spin = float(spin_us) * 1e-6
    sleep = time.sleep

    def wait(deadline):
        remaining = deadline - spin - clock()
        if remaining > 0.0:
            sleep(remaining)
        while clock() < deadline:
            pass
    return wait


def _default_run_cycles(core, wait, clock=time.monotonic):
    """Stand-in of the loop's deadline driver (an overrun skips to the next free deadline)."""
    period = core.period
    nominal = clock()
    while core.cycle(nominal):
        nxt = nominal + period
        end = clock()
        if end > nxt:
            core.note_overrun()
            nxt += (math.floor((end - nxt) / period) + 1) * period
        nominal = nxt
        wait(nominal)


DEFAULT_FLOOR_CODE = {
    'scheduling': 'fivebar_testing.benchkit:_default_scheduling',
    'waiter': 'fivebar_testing.benchkit:_default_waiter',
    'run_cycles': 'fivebar_testing.benchkit:_default_run_cycles',
}


def resolve(dotted):
    """Return the object named ``'package.module:attribute'``."""
    module, _, attr = dotted.partition(':')
    return getattr(importlib.import_module(module), attr)


class _FloorCore:
    """The bare loop's cycle: record the start time, nothing else."""

    def __init__(self, rate_hz, warmup, duration):
        self.period = 1.0 / rate_hz
        self.late_limit = 0.1 * self.period
        n = int((warmup + duration) * rate_hz * 1.1) + 100
        self.t = np.zeros(n)
        self.flags = np.zeros(n, dtype=np.int8)  # 1 overrun noted before, 2 late start
        self.n = 0
        self.start = time.monotonic()
        self.measure_from = self.start + warmup
        self.end = self.measure_from + duration
        self._overrun = False

    def note_overrun(self):
        self._overrun = True

    def cycle(self, deadline):
        t = time.monotonic()
        if t >= self.end or self.n >= self.t.size:
            return False
        i = self.n
        self.t[i] = t
        self.flags[i] = (1 if self._overrun else 0) | (2 if t - deadline > self.late_limit
                                                       else 0)
        self._overrun = False
        self.n = i + 1
        return True


def _floor_child(conn, rate_hz, strategy, spin_us, priority, cpu, warmup, duration, code):
    """Spawned: the bare loop; sends ('ready', scheduling) then ('done', results)."""
    scheduling = resolve(code['scheduling'])
    make_waiter = resolve(code['waiter'])
    run_cycles = resolve(code['run_cycles'])
    text, _ = scheduling(priority, cpu, strategy, True)
    wait = make_waiter(strategy, spin_us)
    core = _FloorCore(rate_hz, warmup, duration)
    gc.collect()
    gc.freeze()
    gc.disable()
    conn.send(('ready', text, core.measure_from))
    run_cycles(core, wait)
    gc.enable()
    keep = core.t[:core.n] >= core.measure_from
    conn.send(('done', core.t[:core.n][keep], core.flags[:core.n][keep]))
    conn.close()


def _receive(conn, proc, timeout, what):
    """Return the floor child's next message; RuntimeError if it died or took too long."""
    if conn.poll(timeout):
        try:
            return conn.recv()
        except EOFError:
            pass
    proc.join(2.0)
    raise RuntimeError(f'the floor loop did not {what} (exit code {proc.exitcode}; its '
                       'traceback is above)')


def run_floor(rate_hz, strategy, spin_us, priority, cpu, duration, warmup=1.0, code=None):
    """
    Run the bare deadline loop for ``duration`` s (after ``warmup``) in a spawned process.

    ``code``: dotted names {'scheduling', 'waiter', 'run_cycles'} with the signatures of
    ``fivebar_daq.rt_loop``'s ``configure_scheduling(priority, cpu, strategy, lock_memory)``,
    ``make_waiter(strategy, spin_us)`` and ``run_cycles(core, wait)`` (default: this module's
    stand-ins). Returns the figures: rate, overruns (a cycle ending past its next deadline),
    late (starting > 10 % of a period after its deadline), jitter |period − nominal|
    p50/p99/max (µs), cpu (% of one core), seconds, scheduling.
    """
    import multiprocessing
    code = dict(DEFAULT_FLOOR_CODE, **(code or {}))
    ctx = multiprocessing.get_context('spawn')
    parent, child = ctx.Pipe()
    proc = ctx.Process(target=_floor_child, daemon=True,
                       args=(child, float(rate_hz), strategy, float(spin_us), int(priority),
                             int(cpu), float(warmup), float(duration), code))
    proc.start()
    child.close()
    try:
        _, scheduling, measure_from = _receive(parent, proc, 60.0, 'start')
        while time.monotonic() < measure_from:
            time.sleep(0.01)
        meter = CpuMeter({'floor': proc.pid}).start()
        _, t, flags = _receive(parent, proc, duration + 60.0, 'finish')
        cpu_pct = meter.stop()['floor']
        proc.join(10.0)
    finally:
        if proc.is_alive():
            proc.kill()
            proc.join()
        parent.close()
    period = 1.0 / rate_hz
    periods = np.diff(t)
    jitter = np.abs(periods - period) * 1e6
    span = float(t[-1] - t[0]) if t.size > 1 else math.nan
    return {'rate': (t.size - 1) / span if t.size > 1 else math.nan,
            'overruns': int(np.count_nonzero(flags & 1)),
            'late': int(np.count_nonzero(flags & 2)),
            'jit50': _pct(jitter, 50), 'jit99': _pct(jitter, 99),
            'jitmax': float(jitter.max()) if jitter.size else math.nan,
            'cpu': cpu_pct, 'seconds': span, 'cycles': int(t.size), 'scheduling': scheduling}


# --------------------------------------------------------------------------- ROS floor

PING_TOPIC = '/fivebar_bench/ping'
PONG_TOPIC = '/fivebar_bench/pong'


def _stamp_ns(msg):
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def pong_main(argv=None):
    """Echo JointState from ``--in`` to ``--out`` (header kept) in a bare rclpy node."""
    parser = argparse.ArgumentParser(prog='benchkit pong')
    parser.add_argument('--in', dest='inp', default=PING_TOPIC)
    parser.add_argument('--out', default=PONG_TOPIC)
    parser.add_argument('--depth', type=int, default=10)
    args = parser.parse_args(argv)
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from sensor_msgs.msg import JointState
    rclpy.init()
    node = rclpy.create_node('fivebar_bench_pong')
    pub = node.create_publisher(JointState, args.out, args.depth)

    def echo(msg):
        out = JointState()
        out.header = msg.header
        out.name = list(msg.name)
        out.effort = [float(v) for v in msg.position]
        pub.publish(out)

    node.create_subscription(JointState, args.inp, echo, args.depth)
    print('pong ready', flush=True)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


def stream_main(argv=None):
    """Publish JointState (zero efforts, stamped now) on ``--topic`` at ``--rate`` Hz."""
    parser = argparse.ArgumentParser(prog='benchkit stream')
    parser.add_argument('--topic', default='/fivebar/effort_command')
    parser.add_argument('--rate', type=float, default=1000.0)
    parser.add_argument('--names', nargs='+', default=['theta1', 'theta2'])
    parser.add_argument('--effort', type=float, nargs='+', default=None)
    args = parser.parse_args(argv)
    import rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState
    rclpy.init()
    node = rclpy.create_node('fivebar_bench_stream')
    pub = node.create_publisher(JointState, args.topic,
                                QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT))
    msg = JointState()
    msg.name = list(args.names)
    msg.effort = [float(v) for v in (args.effort or [0.0] * len(args.names))]
    period = 1.0 / args.rate
    deadline = time.monotonic()
    sent = 0
    print('stream ready', flush=True)
    try:
        while rclpy.ok():
            ns = time.time_ns()
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(ns, 1_000_000_000)
            pub.publish(msg)
            sent += 1
            deadline += period
            delay = deadline - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            elif delay < -10 * period:
                deadline = time.monotonic()
    except KeyboardInterrupt:
        pass
    finally:
        print(f'stream sent {sent}', flush=True)
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


class PingPong:
    """
    The bench side of the ROS floor: ping a ``pong`` process at a rate, time the echoes.

    A thread publishes a JointState stamped with CLOCK_REALTIME at absolute deadlines on
    ``PING_TOPIC``; the echo on ``PONG_TOPIC`` arrives in ``node``'s subscription. Per echo:
    (stamp, middleware receive time, callback time) in ns, as the graph's latency is taken
    (two hops: ping → pong → here).
    """

    def __init__(self, node, rate_hz, depth=1000):
        """Create the publisher and the subscription on ``node`` (an rclpy node)."""
        from sensor_msgs.msg import JointState
        self.node = node
        self.rate_hz = float(rate_hz)
        self.rows = []
        self.seen = 0
        self.sent = 0
        self.recording = False
        self._pub = node.create_publisher(JointState, PING_TOPIC, 10)
        node.create_subscription(JointState, PONG_TOPIC, self._on_pong, depth)
        self._stop = threading.Event()
        self._thread = None
        self._msg_type = JointState

    def _on_pong(self, msg, info):
        now = time.time_ns()
        self.seen += 1
        if self.recording:
            self.rows.append((_stamp_ns(msg), int(info.get('received_timestamp', 0) or 0), now))

    def _run(self):
        msg = self._msg_type()
        msg.name = ['theta1', 'theta2']
        msg.position = [0.0, 0.0]
        period = 1.0 / self.rate_hz
        deadline = time.monotonic()
        while not self._stop.is_set():
            ns = time.time_ns()
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(ns, 1_000_000_000)
            self._pub.publish(msg)
            self.sent += 1
            deadline += period
            delay = deadline - time.monotonic()
            if delay > 0:
                self._stop.wait(delay)

    def start(self):
        """Start pinging."""
        self._thread = threading.Thread(target=self._run, daemon=True, name='ping')
        self._thread.start()

    def stop(self):
        """Stop pinging."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)


def receive_latencies(rows):
    """Return {'received': ms array, 'callback': ms array} from (stamp, received, cb) rows."""
    a = np.array(rows, dtype=np.int64).reshape(-1, 3)
    out = {}
    for name, col in (('received', 1), ('callback', 2)):
        valid = a[:, col] > 0
        out[name] = (a[valid, col] - a[valid, 0]) / 1e6
    return out


# --------------------------------------------------------------------------- loop node runs

class LoopProbe:
    """
    The bench's own rclpy node: /joint_states stamps and the I/O loop's /diagnostics.

    A separate subscriber of the loop's stream (this process), spun by rclpy's C++
    EventsExecutor where available (so that this process keeps up at 1 kHz). ``stamps``:
    header stamps (ns) received while ``recording``; ``diag``: a :class:`DiagLog` of the status
    whose name contains ``'I/O loop'``.
    """

    def __init__(self, rclpy, context, name='bench_loop_probe'):
        """Create the node, its subscriptions and an executor in ``context``."""
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.qos import QoSProfile
        from sensor_msgs.msg import JointState
        self.node = rclpy.create_node(name, context=context)
        self.stamps = []
        self.seen = 0
        self.recording = False
        self.diag = DiagLog()
        self.node.create_subscription(JointState, '/joint_states', self._on_state,
                                      QoSProfile(depth=1000))
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, 50)
        try:
            from rclpy.experimental import EventsExecutor
            self.executor = EventsExecutor(context=context)
        except ImportError:
            from rclpy.executors import SingleThreadedExecutor
            self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)

    def _on_state(self, msg):
        self.seen += 1
        if self.recording:
            self.stamps.append(msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec)

    def _on_diag(self, msg):
        for status in msg.status:
            if 'I/O loop' in status.name:
                stamp = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
                self.diag.add(stamp, diag_values(status))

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


def stream_command(rate_hz, topic='/fivebar/effort_command'):
    """Return the command line of a JointState stream process (:func:`stream_main`)."""
    return [sys.executable, '-m', 'fivebar_testing.benchkit', 'stream', '--rate',
            str(float(rate_hz)), '--topic', topic]


def run_loop_node(package, executable, params, rate_hz, duration, warmup, extra=(),
                  work=None, setup=None):
    """
    Run one loop node with a separate subscriber for ``duration`` s; return its figures.

    Starts ``package``/``executable`` with ``params`` (harness NodeProcess, this process's
    test domain) and every command line of ``extra`` (e.g. :func:`stream_command`), waits
    for its stream and /diagnostics, then ``warmup`` s, then measures ``duration`` s: the
    stamps received, the CPU share of the node process and of its loop child, the diagnostics
    window. ``setup(probe)`` runs once the probe exists (create publishers there);
    ``work(probe)`` is called every 0.5 s while it runs (e.g. to publish targets).

    Returns a dict: ``diag`` (DiagLog), ``sub`` (:func:`stamp_figures`), ``cpu_node``,
    ``cpu_loop`` (% of one core; nan without a loop child), ``loop_pid``, ``load_before``,
    ``load_after``, ``seconds``, ``scheduling``, ``wait_strategy``, ``spin_us``, and the
    loop's own figures from the diagnostics: ``rate`` (Δcycles / Δstamp), ``overruns``,
    ``late`` (counter deltas over the diagnostics window, which spans the run plus up to two
    diagnostics periods), ``jit50`` (median window), ``jit99``/``jitmax`` (worst window), and
    ``law50``/``law99``/``lawmax`` (``law_compute_*`` or ``controller_compute_*``), each from
    the readings whose statistics window lies inside the run (:class:`DiagLog`);
    ``diag_partial``: no reading did (the run is shorter than the node's window, ``stats_span``
    s), so the last one, which includes warm-up samples, was used.
    """
    import rclpy
    context = rclpy.Context()
    rclpy.init(context=context)
    procs = []
    probe = None
    loop_pid = None
    period = 1.0 / float(rate_hz)

    def logs():
        return '\n'.join(f'--- {p.name}\n{p.log()[-4000:]}' for p in procs)

    def working(seconds):
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            if work is not None:
                work(probe)
            probe.spin(min(0.5, max(0.0, end - time.monotonic())))

    from fivebar_testing.harness import NodeProcess
    try:
        probe = LoopProbe(rclpy, context)
        if setup is not None:
            setup(probe)
        node = NodeProcess()
        procs.append(node)
        node.start(package, executable, params=params)
        for i, command in enumerate(extra):
            proc = NodeProcess(f'extra{i}')
            procs.append(proc)
            proc.start_command(command)
        if not probe.spin_until(lambda: (probe.seen > 50 and len(probe.diag.entries) > 0)
                                or not node.alive(), 30.0) or not node.alive():
            raise RuntimeError(f'{executable} did not come up\n{logs()}')
        working(warmup)
        loop_pid = loop_child(node.pid, probe.diag.latest('loop_pid'))
        load_before = loadavg()
        meter = CpuMeter({'node': node.pid, 'loop': loop_pid}).start()
        probe.diag.mark_start()
        probe.recording = True
        working(duration)
        probe.recording = False
        cpu = meter.stop()
        load_after = loadavg()
        n = len(probe.diag.entries)
        probe.spin_until(lambda: len(probe.diag.entries) > n, 3.0)  # the window's last one
        probe.diag.mark_end()
        dead = [p.name for p in procs if not p.alive()]
        if dead:
            raise RuntimeError(f'{dead} exited during the run\n{logs()}')
    finally:
        for proc in reversed(procs):
            proc.close()
        if probe is not None:
            probe.close()
        rclpy.try_shutdown(context=context)
    leftover = warn_if_alive(loop_pid, f'the loop process of {executable}')
    d = probe.diag
    law = 'law_compute' if d.latest('law_compute_p50_us') is not None else 'controller_compute'
    rate = d.rate('cycles')
    if not math.isfinite(rate):
        rate = d.median('rate_hz_achieved')
    window = d.window()
    out = {
        'diag': d, 'sub': stamp_figures(np.array(probe.stamps, dtype=np.int64) / 1e9, period),
        'cpu_node': cpu['node'], 'cpu_loop': cpu['loop'], 'loop_pid': loop_pid,
        'load_before': load_before, 'load_after': load_after, 'seconds': float(duration),
        'diag_seconds': window[-1][0] - window[0][0] if len(window) > 1 else math.nan,
        'rate': rate, 'overruns': d.delta('overruns'), 'late': d.delta('late_cycles'),
        'jit50': d.median('period_jitter_p50_us'), 'jit99': d.worst('period_jitter_p99_us'),
        'jitmax': d.worst('period_jitter_max_us'),
        'law50': d.median(f'{law}_p50_us'), 'law99': d.worst(f'{law}_p99_us'),
        'lawmax': d.worst(f'{law}_max_us'),
        'scheduling': d.latest('scheduling', 'n/a (not in /diagnostics)'),
        'wait_strategy': d.latest('wait_strategy', 'n/a'),
        'spin_us': d.latest('spin_us', 'n/a'),
    }
    out['diag_partial'] = d.partial  # after the percentiles above were read
    out['loop_leftover'] = leftover
    out['stats_span'] = DiagLog.span(window[-1][1]) if window else math.nan
    return out


# --------------------------------------------------------------------------- output

def fmt(value, spec='.1f', missing='n/a'):
    """Format a number, ``missing`` for None/nan."""
    try:
        value = float(value)
    except (TypeError, ValueError):
        return missing
    return missing if not math.isfinite(value) else format(value, spec)


def markdown_table(header, rows):
    """Return a Markdown table (``header``: column titles; ``rows``: lists of strings)."""
    widths = [max(len(str(h)), *(len(str(r[i])) for r in rows)) if rows else len(str(h))
              for i, h in enumerate(header)]
    lines = ['| ' + ' | '.join(str(h).ljust(w) for h, w in zip(header, widths)) + ' |',
             '|' + '|'.join('-' * (w + 2) for w in widths) + '|']
    for row in rows:
        lines.append('| ' + ' | '.join(str(c).ljust(w) for c, w in zip(row, widths)) + ' |')
    return '\n'.join(lines)


def main(argv=None):
    """``python -m fivebar_testing.benchkit pong|stream [options]``."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] not in ('pong', 'stream'):
        print('usage: python -m fivebar_testing.benchkit pong|stream [options]',
              file=sys.stderr)
        return 2
    return (pong_main if argv[0] == 'pong' else stream_main)(argv[1:])


if __name__ == '__main__':
    sys.exit(main())
