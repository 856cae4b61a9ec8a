"""
The rig's I/O and control cycle in a real-time process of its own (hardware core, no ROS).

Why a process: in one interpreter the cycle waits for the GIL whenever the ROS executor holds
it, and SCHED_FIFO cannot help with that. Here the cycle runs in a child started with the
``spawn`` method that owns the hardware backend; it talks to the node only through the
shared-memory seam of :mod:`fivebar_daq.shm` and never waits on it.

Parent side, :class:`LoopProcess`: creates the seam (and owns it), starts the child, waits for
it to run, writes commands / control requests / the heartbeat / law parameters into the
mailboxes, drains the sample ring, stops the child. Child side, :func:`loop_main`: builds the
backend from a dotted factory name (the child imports the hardware itself, e.g.
``fivebar_daq.sim_hardware:SimulatedHardware`` with its config, or
``fivebar_daq.hardware:NidaqmxHardware``), optionally the in-loop control law (also a dotted
name, imported in the child only: the hardware core does not import the control core), sets
its scheduling (SCHED_FIFO where granted, else SCHED_OTHER and the reason in the counters'
``scheduling`` text; CPU pinning; memory locking; 1 ns timer slack), configures and starts the
hardware, writes 0 V, raises enable and cycles on absolute monotonic deadlines
(:class:`LoopCore`):

    read the encoders (stamp: CLOCK_REALTIME right before the read) -> velocity
    (finite difference through the first-order low-pass of fivebar_dynamics.sensing, in plain
    floats) -> control requests and heartbeat from the mailboxes -> the command (mailbox) or
    the law's output -> watchdog (command older than command_timeout: zero) + heartbeat
    (node's heartbeat older than heartbeat_timeout: zero and enable low, the node died or
    hangs) + e-stop latch + drive (the node's lifecycle) -> torque limit (clamp) -> write ->
    push the sample into the ring.

Wait strategies (``wait_strategy``): ``sleep_spin`` sleeps until ``spin_us`` before the
deadline, then spins on the monotonic clock; ``busy`` spins the whole idle time (a whole core;
never combined with SCHED_FIFO while the kernel's RT throttling is on, which would stall the
loop 50 ms a second: the child then stays SCHED_OTHER and says so). A cycle that ends after
its next deadline is an overrun: counted, the missed deadlines skipped (no catch-up burst). A
cycle that starts more than 10 % of a period after its deadline is a late cycle.

Safety: the child always leaves the outputs at 0 V with enable low: on a stop request, on
SIGTERM / SIGINT, when its parent process dies (checked every cycle), on any exception (the
reason goes to the counters, the state to 'fault'). The last record it pushes (flag
``final``) shows the torques applied after the safe stop. A heartbeat expiry zeroes and drops
enable at once; when the heartbeat returns, enable goes high again and the output stays 0 until
a command newer than the recovery (a law resumes). After an e-stop reset or a drive-on likewise.
A SIGKILLed loop cannot stop anything itself: on the rig the DAQ would hold its last voltage,
which is what the DAQ's hardware watchdog is for: the backend's ``pet_watchdog`` is called
every cycle right before the write, and once the watchdog expired (the loop was stopped or hung
longer than ``hardware_watchdog_timeout``; the device already forced enable low and 0 V) it
raises and the loop faults (:mod:`fivebar_daq.hardware`).

In-loop control law (``law``, ``law_kwargs``): ``factory(**law_kwargs)`` in the child returns an
object with ``compute(t, q0, q1, v0, v1) -> (tau0, tau1) or None`` (plain floats; a callable
is used as ``compute``), optionally ``set_params(values)`` (called with the law mailbox's tuple
of floats whenever the node writes it, and once at start) and ``reset()`` (at start). It runs
every cycle; its torques are commands like the mailbox's (watchdog, limit, e-stop apply);
None leaves the last torques ageing under the watchdog; an exception or anything but two
finite numbers is a rejected command (output 0) counted in ``law_errors``.

The cyclic garbage collector is frozen after setup (``gc.freeze``): collections in the loop then
only look at what the loop itself allocated.
"""

import dataclasses
import gc
import importlib
import json
import math
import multiprocessing
import os
import select
import signal
import sys
import threading
import time
import types
from typing import Any, Callable, Mapping, NamedTuple, Optional, Tuple

from fivebar_daq.params import LOOP_SPEC, RT_LOOP_SPEC, validate_fields, WAIT_STRATEGIES
from fivebar_daq.shm import (COMMAND_SLOTS, CONTROL_SLOTS, FIELD, FLAGS, HEARTBEAT_SLOTS,
                             LAW_REPORT_SIZE, LoopSeam, STATES)
from fivebar_daq.watchdog import Watchdog
from fivebar_dynamics.sensing import filter_alpha
from fivebar_kinematics.checks import one_line
from fivebar_kinematics.params import HARDWARE_SPEC

#: A cycle starting this fraction of a period after its deadline is a late cycle.
LATE_FRACTION = 0.1

_FIELDS = {
    'rate_hz': LOOP_SPEC['rate_hz'],
    'torque_limit': HARDWARE_SPEC['torque_limit'],
    'command_timeout': LOOP_SPEC['command_timeout'],
    'heartbeat_timeout': RT_LOOP_SPEC['heartbeat_timeout'],
    'velocity_filter_cutoff_hz': LOOP_SPEC['velocity_filter_cutoff_hz'],
    'wait_strategy': RT_LOOP_SPEC['wait_strategy'],
    'spin_us': RT_LOOP_SPEC['spin_us'],
    'realtime_priority': LOOP_SPEC['realtime_priority'],
    'cpu': RT_LOOP_SPEC['cpu'],
}
_D = {name: param.default for name, param in _FIELDS.items()}

_CTL = {name: i for i, name in enumerate(CONTROL_SLOTS)}
_CMD = {name: i for i, name in enumerate(COMMAND_SLOTS)}
_HB = {name: i for i, name in enumerate(HEARTBEAT_SLOTS)}


def _dotted(value: str, field: str) -> str:
    if not isinstance(value, str) or not value.strip():
        raise ValueError(f'LoopConfig.{field}: expected "package.module:attribute", '
                         f'got {value!r}')
    module, _, attr = value.partition(':')
    if not module or not attr:
        raise ValueError(f'LoopConfig.{field}: expected "package.module:attribute", '
                         f'got {value!r}')
    return value


def resolve(name: str) -> Callable:
    """Import ``'package.module:attribute'`` (attribute may be dotted) and return it."""
    module_name, _, attr = name.partition(':')
    obj = importlib.import_module(module_name)
    for part in attr.split('.'):
        obj = getattr(obj, part)
    return obj


@dataclasses.dataclass(frozen=True)
class LoopConfig:
    """
    Everything the loop process needs, picklable (it travels to the spawned child).

    rate_hz, torque_limit (N·m, at most the backend's voltage clamp), command_timeout (s),
    velocity_filter_cutoff_hz, realtime_priority (1..99: SCHED_FIFO where granted; 0 none):
    as the DAQ nodes' parameters. heartbeat_timeout (s), wait_strategy, spin_us, cpu:
    :data:`RT_LOOP_SPEC`. backend / law: ``'package.module:factory'`` called in the child with
    ``backend_kwargs`` / ``law_kwargs`` (picklable values, e.g. a SimulatedHardwareConfig);
    law '' for none. law_slots: floats of the law mailbox. ring_capacity: samples kept (8192:
    8 s at 1 kHz). estop_latched: start latched. drive: may drive from the start (the node's
    lifecycle can change it). lock_memory: mlockall where permitted. exit_file: a JSON report
    the child writes at exit ('' none). Invalid values raise ValueError naming the field.
    """

    rate_hz: float = _D['rate_hz']
    torque_limit: float = _D['torque_limit']
    command_timeout: float = _D['command_timeout']
    heartbeat_timeout: float = _D['heartbeat_timeout']
    velocity_filter_cutoff_hz: float = _D['velocity_filter_cutoff_hz']
    wait_strategy: str = _D['wait_strategy']
    spin_us: float = _D['spin_us']
    realtime_priority: int = _D['realtime_priority']
    cpu: int = _D['cpu']
    backend: str = 'fivebar_daq.sim_hardware:SimulatedHardware'
    backend_kwargs: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    law: str = ''
    law_kwargs: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    law_slots: int = 32
    ring_capacity: int = 8192
    estop_latched: bool = False
    drive: bool = True
    lock_memory: bool = True
    exit_file: str = ''

    def __post_init__(self):
        """Validate and normalise every field; ValueError naming the bad one."""
        out = validate_fields('LoopConfig', _FIELDS,
                              {name: getattr(self, name) for name in _FIELDS})
        for name, value in out.items():
            object.__setattr__(self, name, value)
        if self.heartbeat_timeout < 2.0 / self.rate_hz:
            raise ValueError(f'LoopConfig.heartbeat_timeout must be >= 2 periods '
                             f'({2.0 / self.rate_hz:g} s), got {self.heartbeat_timeout:g}')
        _dotted(self.backend, 'backend')
        if self.law:
            _dotted(self.law, 'law')
        for name in ('backend_kwargs', 'law_kwargs'):
            value = getattr(self, name)
            if not isinstance(value, Mapping):
                raise ValueError(f'LoopConfig.{name}: expected a mapping, got {value!r}')
            object.__setattr__(self, name, dict(value))
        for name, low, high in (('law_slots', 1, 4096), ('ring_capacity', 64, 1 << 22)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= high:
                raise ValueError(f'LoopConfig.{name} must be an integer in {low}..{high}, '
                                 f'got {value!r}')
        for name in ('estop_latched', 'drive', 'lock_memory'):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f'LoopConfig.{name} must be true or false, '
                                 f'got {getattr(self, name)!r}')
        if not isinstance(self.exit_file, str):
            raise ValueError(f'LoopConfig.exit_file must be a path or "", got {self.exit_file!r}')

    @property
    def period(self) -> float:
        """Return the loop period in seconds."""
        return 1.0 / self.rate_hz

    def replace(self, **changes) -> 'LoopConfig':
        """Return a copy with ``changes`` (validated)."""
        return dataclasses.replace(self, **changes)


# --------------------------------------------------------------------------- scheduling

def _has_capability(bit: int) -> bool:
    try:
        with open('/proc/self/status', encoding='ascii') as stream:
            for line in stream:
                if line.startswith('CapEff:'):
                    return bool(int(line.split()[1], 16) >> bit & 1)
    except (OSError, ValueError):
        pass
    return False


def _rt_throttled() -> bool:
    """Return True when the kernel's RT throttling (sched_rt_runtime_us != -1) is on."""
    try:
        with open('/proc/sys/kernel/sched_rt_runtime_us', encoding='ascii') as stream:
            return int(stream.read().strip()) != -1
    except (OSError, ValueError):
        return True


def configure_scheduling(priority: int, cpu: int = -1, wait_strategy: str = 'sleep_spin',
                         lock_memory: bool = True) -> Tuple[str, int]:
    """
    Set this process's scheduling for the loop; return (description, priority granted).

    Never raises: what cannot be had is described (e.g. ``SCHED_OTHER (SCHED_FIFO 50
    refused: ...)``). Also sets the timer slack to 1 ns (sleeps end on time) and, with
    ``lock_memory``, locks the memory where the limits allow it (no page faults in a cycle).
    """
    notes = []
    granted = 0
    if cpu >= 0:
        try:
            os.sched_setaffinity(0, {cpu})
            notes.append(f'pinned to CPU {cpu}')
        except (AttributeError, OSError, ValueError) as exc:
            notes.append(f'not pinned (CPU {cpu} refused: {exc})')
    if priority > 0 and wait_strategy == 'busy' and _rt_throttled():
        policy = (f'SCHED_OTHER (SCHED_FIFO {priority} not used with busy waiting: the '
                  'kernel RT throttling would stall a spinning FIFO task 50 ms a second)')
    elif priority > 0:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
            policy = f'SCHED_FIFO {priority}'
            granted = priority
        except (AttributeError, OSError) as exc:
            policy = f'SCHED_OTHER (SCHED_FIFO {priority} refused: {exc})'
    else:
        policy = 'SCHED_OTHER'
    try:
        import ctypes
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(29, 1, 0, 0, 0)  # PR_SET_TIMERSLACK: 1 ns
        if lock_memory:
            import resource
            soft, _ = resource.getrlimit(resource.RLIMIT_MEMLOCK)
            if soft == resource.RLIM_INFINITY or _has_capability(14):  # CAP_IPC_LOCK
                if libc.mlockall(1 | 2) == 0:  # MCL_CURRENT | MCL_FUTURE
                    notes.append('memory locked')
                else:
                    notes.append(f'memory not locked ({os.strerror(ctypes.get_errno())})')
            else:
                notes.append('memory not locked (RLIMIT_MEMLOCK)')
    except (OSError, AttributeError, ImportError) as exc:
        notes.append(f'no prctl/mlockall ({exc})')
    return ', '.join([policy] + notes), granted


def make_waiter(wait_strategy: str, spin_us: float,
                clock: Callable[[], float] = time.monotonic) -> Callable[[float], None]:
    """Return ``wait(deadline)``: the strategy's wait until ``clock() >= deadline``."""
    if wait_strategy == 'busy':
        def wait_busy(deadline: float) -> None:
            while clock() < deadline:
                pass
        return wait_busy
    if wait_strategy != 'sleep_spin':
        raise ValueError(f'wait_strategy must be one of {list(WAIT_STRATEGIES)}, '
                         f'got {wait_strategy!r}')
    spin = float(spin_us) * 1e-6
    sleep = time.sleep

    def wait_sleep_spin(deadline: float) -> None:
        remaining = deadline - spin - clock()
        if remaining > 0.0:
            sleep(remaining)
        while clock() < deadline:
            pass
    return wait_sleep_spin


# --------------------------------------------------------------------------- the cycle

_F_ENABLED = FLAGS['enabled']
_F_ESTOP = FLAGS['estop']
_F_WATCHDOG = FLAGS['watchdog']
_F_SATURATED = FLAGS['saturated']
_F_FAULT = FLAGS['fault']
_F_HEARTBEAT = FLAGS['heartbeat']
_F_DRIVE = FLAGS['drive']
_F_OVERRUN = FLAGS['overrun']
_F_LAW_ERROR = FLAGS['law_error']
_F_COMMANDED = FLAGS['commanded']
_F_FINAL = FLAGS['final']
_isfinite = math.isfinite
_write = os.write


class LoopCore:
    """
    One loop cycle and the loop's safety state, on a started backend and a seam (child side).

    ``hardware``: an unconfigured `HardwareInterface`; ``law``: the law object or None;
    ``clock``: monotonic seconds (shared with the node: CLOCK_MONOTONIC is system-wide);
    ``stamp_ns``: the CLOCK_REALTIME stamp of each read; ``parent_pid``: stop (safely) as soon
    as the parent process is no longer this process's parent (it died). `open` configures and
    starts, `cycle` runs one cycle and returns False when the loop must stop (`stop_reason`),
    `close` safe-stops and closes (never raises).
    """

    def __init__(self, config: LoopConfig, hardware, seam: LoopSeam, law=None,
                 clock: Callable[[], float] = time.monotonic,
                 stamp_ns: Callable[[], int] = time.time_ns,
                 parent_pid: Optional[int] = None):
        """Prepare the cycle; nothing touches the hardware before `open`."""
        self.config = config
        self.hw = hardware
        self.seam = seam
        self.law = law
        self._compute = None
        self._set_params = None
        self._report = [0.0] * LAW_REPORT_SIZE
        if law is not None:
            compute = getattr(law, 'compute', None)
            if compute is None and callable(law):
                compute = law
            if not callable(compute):
                raise TypeError(f'law {law!r} has no compute(t, q0, q1, v0, v1)')
            self._compute = compute
            self._set_params = getattr(law, 'set_params', None)
            report = getattr(law, 'report', None)
            if report is not None:
                if not isinstance(report, list) or len(report) != LAW_REPORT_SIZE:
                    raise TypeError(f'law.report must be a list of {LAW_REPORT_SIZE} floats, '
                                    f'got {report!r}')
                self._report = report
        self._set_force = getattr(hardware, 'set_external_force', None)
        #: the backend's hardware watchdog, petted every cycle (HardwareError once expired)
        self._pet = getattr(hardware, 'pet_watchdog', None)
        self._force = (0.0, 0.0)
        self._notify = None
        self._clock = clock
        self._timer = time.perf_counter  # durations (cycle, law) whatever the loop clock
        self._stamp_ns = stamp_ns
        self._ppid = parent_pid
        self.period = config.period
        self._late = LATE_FRACTION * self.period
        self._cutoff = config.velocity_filter_cutoff_hz
        fixed = getattr(hardware, 'period', None)
        fixed = float(fixed) if isinstance(fixed, (int, float)) and fixed else None
        self._fixed_dt = fixed
        self._alpha_fixed = filter_alpha(self._cutoff, fixed) if fixed else None
        self._hb_timeout = config.heartbeat_timeout
        self.watchdog = Watchdog(config.command_timeout)
        counters = seam.counters
        self._c_cycles = counters.location('cycles')
        self._c_t_last = counters.location('t_last')
        self._counters = counters
        self._ring_push = seam.ring.push
        # state
        self.stop_reason: Optional[str] = None
        self.opened = False
        self._q0 = self._q1 = 0.0
        self._v0 = self._v1 = 0.0
        self._t_prev = None
        self._enabled = False
        self._estop = config.estop_latched
        self._drive = config.drive
        self._limit = config.torque_limit
        self._hb_expired = False
        self._ctl_seq = 0
        self._ctl_estops = 0.0
        self._ctl_resets = 0.0
        self._cmd_seq = 0
        self._law_seq = 0
        self._tau: Optional[Tuple[float, float]] = None
        self._received: Optional[float] = None
        self._overrun = False
        self.cycles = 0
        self.overruns = 0
        self.late_cycles = 0
        self.saturations = 0
        self.law_errors = 0
        self.commands = 0
        self.rejected = 0
        self.heartbeat_expiries = 0
        self.estops = 0
        self.cycle_time_max = 0.0
        self.law_time_max = 0.0

    # ------------------------------------------------------------------ state
    @property
    def enabled(self) -> bool:
        """Whether the loop drove enable high in the last cycle."""
        return self._enabled

    @property
    def estop_latched(self) -> bool:
        """Whether the e-stop latch holds the outputs at 0 V, enable low."""
        return self._estop

    def set_notify_fd(self, fd: Optional[int]) -> None:
        """Write one byte to ``fd`` (non-blocking) after every record: the reader's wake-up."""
        if fd is not None:
            os.set_blocking(fd, False)
        self._notify = fd

    def _notify_reader(self) -> None:
        fd = self._notify
        if fd is not None:
            try:
                _write(fd, b'\x01')
            except OSError:
                pass

    def request_stop(self, reason: str) -> None:
        """Ask the loop to stop at the next cycle (signal handlers call it)."""
        if self.stop_reason is None:
            self.stop_reason = reason

    def note_overrun(self) -> None:
        """Count an overrun (the cycle ended after its next deadline)."""
        self.overruns += 1
        self._overrun = True
        self._counters.set('overruns', self.overruns)

    # ------------------------------------------------------------------ open / close
    def open(self) -> None:
        """Configure and start the backend, 0 V, enable as allowed; read the mailboxes."""
        hw = self.hw
        clamp = float(hw.torque_limit)
        if self._limit > clamp * (1 + 1e-12):
            raise ValueError(f'torque_limit {self._limit:.6g} N·m exceeds what the voltage '
                             f'clamp lets through ({clamp:.6g} N·m)')
        self._clamp = clamp
        seq, ctl = self.seam.control.read()
        if seq:
            self._ctl_seq = seq
            self._ctl_estops = ctl[_CTL['estop']]
            self._ctl_resets = ctl[_CTL['reset']]
            self._apply_limit(ctl[_CTL['torque_limit']])
            self._drive = ctl[_CTL['drive']] > 0.5
            force = (ctl[_CTL['force_x']], ctl[_CTL['force_y']])
            if ctl[_CTL['stop']] > 0.5:
                self.request_stop('stop requested by the node')
        self._cmd_seq = self.seam.command.read()[0]  # only commands written from now on count
        if self.law is not None:
            reset = getattr(self.law, 'reset', None)
            if callable(reset):
                reset()
            self._update_law_params(force=True)
        hw.configure()
        self.opened = True
        if seq:
            self._apply_force(*force)
        hw.start()
        hw.write_torques((0.0, 0.0))
        want = self._drive and not self._estop and not self._heartbeat_expired(self._clock())
        hw.set_enable(want)
        self._enabled = want

    def close(self, reason: str = '', fault: bool = False) -> bool:
        """Safe-stop (0 V, enable low), push the final record, close; never raises."""
        ok = True
        hw = self.hw
        try:
            ok = hw.safe_stop()
        except Exception:  # noqa: B902 - safe_stop never raises; belt and braces
            ok = False
        try:
            if self._enabled:
                self._counters.set('t_safe', self._clock())
            applied = hw.last_torques
            flags = _F_FINAL | (_F_FAULT if fault else 0) | (_F_ESTOP if self._estop else 0)
            if bool(hw.enabled):
                flags |= _F_ENABLED
            ns = self._stamp_ns()
            self._ring_push(ns // 1_000_000_000, ns % 1_000_000_000, self._clock(),
                            self._q0, self._q1, self._v0, self._v1,
                            float(applied[0]), float(applied[1]), flags, 0.0, 0.0, 0.0,
                            *self._report)
            self._notify_reader()
        except Exception:  # noqa: B902 - reporting must not prevent the close
            pass
        try:
            ok = hw.close() and ok
        except Exception:  # noqa: B902 - close never raises; belt and braces
            ok = False
        self._enabled = False
        self._flush_counters()
        return ok

    def _flush_counters(self) -> None:
        counters = self._counters
        counters.set('commands', self.commands)
        seam = self.seam
        counters.set('stale_reads', seam.control.stale_reads + seam.command.stale_reads
                     + seam.heartbeat.stale_reads + seam.law.stale_reads)

    # ------------------------------------------------------------------ mailboxes
    def _apply_limit(self, value: float) -> None:
        if _isfinite(value) and 0.0 < value <= self.hw.torque_limit * (1 + 1e-12):
            self._limit = value

    def _barrier(self) -> None:
        """Forget the command: the output stays 0 until a command written after now."""
        self._tau = None
        self._received = None
        self.watchdog.reset()

    def _apply_control(self, ctl) -> None:
        if ctl[_CTL['estop']] != self._ctl_estops:
            self._ctl_estops = ctl[_CTL['estop']]
            if not self._estop:
                self.estops += 1
                self._counters.set('estops', self.estops)
                self._counters.set('t_safe', self._clock())
            self._estop = True
        if ctl[_CTL['reset']] != self._ctl_resets:
            self._ctl_resets = ctl[_CTL['reset']]
            if self._estop:
                self._estop = False
                self._barrier()
        drive = ctl[_CTL['drive']] > 0.5
        if drive and not self._drive:
            self._barrier()
        self._drive = drive
        self._apply_limit(ctl[_CTL['torque_limit']])
        self._apply_force(ctl[_CTL['force_x']], ctl[_CTL['force_y']])
        if ctl[_CTL['stop']] > 0.5:
            self.request_stop('stop requested by the node')

    def _apply_force(self, fx: float, fy: float) -> None:
        """Hand a changed, finite external force to a simulated backend."""
        if (fx, fy) != self._force and _isfinite(fx) and _isfinite(fy):
            self._force = (fx, fy)
            if self._set_force is not None:
                self._set_force(fx, fy)

    def _heartbeat_expired(self, t: float) -> bool:
        _, hb = self.seam.heartbeat.read()
        return t - hb[_HB['time']] > self._hb_timeout

    def _update_law_params(self, force: bool = False) -> None:
        seq, values = self.seam.law.read()
        if (force or seq != self._law_seq) and callable(self._set_params):
            self._law_seq = seq
            self._set_params(values)
        self._law_seq = seq

    # ------------------------------------------------------------------ the cycle
    def cycle(self, deadline: float) -> bool:
        """
        Run one cycle whose nominal start was ``deadline``; return False to stop the loop.

        Raises what the backend raises (the caller then faults and closes).
        """
        if self.stop_reason is not None:
            return False
        timer = self._timer
        t_work = timer()
        t = self._clock()
        ns = self._stamp_ns()
        q = self.hw.read_positions()
        q0 = float(q[0])
        q1 = float(q[1])
        # velocity: finite difference through the first-order low-pass (sensing module)
        t_prev = self._t_prev
        if t_prev is not None:
            dt = self._fixed_dt if self._fixed_dt is not None else t - t_prev
            if dt > 0.0:
                alpha = self._alpha_fixed
                if alpha is None:
                    alpha = filter_alpha(self._cutoff, dt)
                v0 = self._v0 + alpha * ((q0 - self._q0) / dt - self._v0)
                v1 = self._v1 + alpha * ((q1 - self._q1) / dt - self._v1)
                self._v0 = v0
                self._v1 = v1
        self._t_prev = t
        self._q0 = q0
        self._q1 = q1
        v0 = self._v0
        v1 = self._v1
        wake_late = t - deadline
        if wake_late > self._late:
            self.late_cycles += 1
            self._counters.set('late_cycles', self.late_cycles)

        seam = self.seam
        seq, ctl = seam.control.read()
        if seq != self._ctl_seq:
            self._ctl_seq = seq
            self._apply_control(ctl)
        # heartbeat
        expired = self._heartbeat_expired(t)
        if expired != self._hb_expired:
            self._hb_expired = expired
            if expired:
                self.heartbeat_expiries += 1
                self._counters.set('heartbeat_expiries', self.heartbeat_expiries)
                self._counters.set('t_safe', t)
            else:
                self._barrier()
        dying = False
        if self._ppid is not None and os.getppid() != self._ppid:
            dying = True
            self.request_stop(f'parent process {self._ppid} died')
            self._counters.set('t_safe', t)
        want = self._drive and not self._estop and not expired and not dying
        flags = 0

        # the command: the law's output or the mailbox's
        law_time = 0.0
        if self._compute is not None:
            if seam.law.seq != self._law_seq:
                self._update_law_params()
            start = timer()
            try:
                out = self._compute(t, q0, q1, v0, v1)
                if out is not None:
                    c0 = float(out[0])
                    c1 = float(out[1])
                    if len(out) != 2 or not (_isfinite(c0) and _isfinite(c1)):
                        raise ValueError(f'law returned {out!r}: expected 2 finite torques')
                    self._tau = (c0, c1)
                    self._received = t
            except Exception as exc:  # noqa: B902 - a law failure is a rejected command
                self._tau = None
                self.law_errors += 1
                flags |= _F_LAW_ERROR
                self._counters.set('law_errors', self.law_errors)
                self._counters.set_text('law_error', one_line(exc, plain_types=()))
            law_time = timer() - start
            if law_time > self.law_time_max:
                self.law_time_max = law_time
                self._counters.set('law_time_max', law_time)
        else:
            seq, cmd = seam.command.read()
            if seq != self._cmd_seq:
                self._cmd_seq = seq
                c0 = cmd[0]
                c1 = cmd[1]
                if cmd[3] > 0.5 and _isfinite(c0) and _isfinite(c1) and _isfinite(cmd[2]):
                    self._tau = (c0, c1)
                    self._received = cmd[2]
                    self.commands += 1
                else:
                    self._tau = None
                    self.rejected += 1
                    self._counters.set('rejected', self.rejected)
        watchdog = self.watchdog
        fresh = watchdog.check(self._received, t)
        if watchdog.just_tripped:
            self._counters.set('watchdog_trips', watchdog.trips)
        tau = self._tau
        if want and fresh and tau is not None:
            limit = self._limit
            o0, o1 = tau
            if o0 > limit or o0 < -limit or o1 > limit or o1 < -limit:
                o0 = limit if o0 > limit else (-limit if o0 < -limit else o0)
                o1 = limit if o1 > limit else (-limit if o1 < -limit else o1)
                flags |= _F_SATURATED
                self.saturations += 1
                self._counters.set('saturations', self.saturations)
            flags |= _F_COMMANDED
        else:
            o0 = o1 = 0.0
        pet = self._pet
        if pet is not None:
            pet()  # the DAQ's hardware watchdog; raises once it expired: the loop faults
        applied = self.hw.write_torques((o0, o1))
        if want != self._enabled:
            self.hw.set_enable(want)  # dropping: 0 V was just written; raising: output is 0
            self._enabled = want

        if self._enabled:
            flags |= _F_ENABLED
        if self._estop:
            flags |= _F_ESTOP
        if watchdog.tripped:
            flags |= _F_WATCHDOG
        if expired or dying:
            flags |= _F_HEARTBEAT
        if self._drive:
            flags |= _F_DRIVE
        if self._overrun:
            flags |= _F_OVERRUN
            self._overrun = False
        self.cycles += 1
        if not self.cycles & 1023:
            self._flush_counters()
        cycle_time = timer() - t_work
        if cycle_time > self.cycle_time_max:
            self.cycle_time_max = cycle_time
            self._counters.set('cycle_time_max', cycle_time)
        r = self._report
        self._ring_push(ns // 1_000_000_000, ns % 1_000_000_000, t, q0, q1, v0, v1,
                        float(applied[0]), float(applied[1]), flags, cycle_time, law_time,
                        wake_late, r[0], r[1], r[2], r[3], r[4], r[5], r[6], r[7])
        fd = self._notify
        if fd is not None:
            try:
                _write(fd, b'\x01')
            except OSError:  # full (the reader is behind: it drains all anyway) or gone
                pass
        view, index = self._c_cycles
        view[index] = self.cycles
        view, index = self._c_t_last
        view[index] = t
        return self.stop_reason is None


def run_cycles(core: LoopCore, wait: Callable[[float], None],
               clock: Callable[[], float] = time.monotonic) -> None:
    """Run ``core.cycle`` on absolute deadlines until it returns False (or raises)."""
    period = core.period
    floor = math.floor
    nominal = clock()
    while core.cycle(nominal):
        nxt = nominal + period
        end = clock()
        if end > nxt:
            core.note_overrun()
            nxt += (floor((end - nxt) / period) + 1) * period
        nominal = nxt
        wait(nominal)


# --------------------------------------------------------------------------- child

def _write_exit_file(path: str, report: dict) -> None:
    try:
        tmp = f'{path}.{os.getpid()}.tmp'
        with open(tmp, 'w', encoding='utf-8') as stream:
            json.dump(report, stream)
        os.replace(tmp, path)
    except OSError:
        pass


def loop_main(seam_name: str, config: LoopConfig, parent_pid: Optional[int] = None,
              notify=None) -> int:
    """
    Run the loop process: build, cycle, always leave 0 V + enable low; return the status.

    ``notify``: a writable `multiprocessing.connection.Connection` (or file descriptor) that
    gets one byte, non-blocking, after every record pushed: the node's drain thread blocks on
    its read end instead of polling (and sees end-of-file when this process is gone).

    0 after a stop (request, SIGTERM/SIGINT, parent died), 1 after a fault (text in the
    counters' ``reason``, state 'fault').
    """
    holder = {'core': None, 'reason': None}

    def on_signal(signum, frame):
        reason = f'{signal.Signals(signum).name} received'
        holder['reason'] = holder['reason'] or reason
        core = holder['core']
        if core is not None:
            core.request_stop(reason)

    previous = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGTERM, signal.SIGINT)}
    if _EARLY:
        holder['reason'] = f'{_EARLY[0]} received'
    seam = LoopSeam.attach(seam_name, untrack=False)
    counters = seam.counters
    counters.set('pid', os.getpid())
    counters.set('t_start', time.monotonic())
    counters.set('rate_hz', config.rate_hz)
    counters.set_state('starting')
    hw = None
    core = None
    fault = False
    reason = ''
    try:
        scheduling, granted = configure_scheduling(config.realtime_priority, config.cpu,
                                                   config.wait_strategy, config.lock_memory)
        counters.set_text('scheduling', scheduling)
        counters.set('priority', granted)
        counters.set('cpu', config.cpu)
        hw = resolve(config.backend)(**config.backend_kwargs)
        law = resolve(config.law)(**config.law_kwargs) if config.law else None
        core = LoopCore(config, hw, seam, law, parent_pid=parent_pid)
        if notify is not None:
            core.set_notify_fd(notify if isinstance(notify, int) else notify.fileno())
        holder['core'] = core
        if holder['reason']:
            core.request_stop(holder['reason'])
        core.open()
        counters.set_text('hardware_watchdog', str(getattr(hw, 'watchdog_status', '')))
        wait = make_waiter(config.wait_strategy, config.spin_us)
        gc.collect()
        gc.freeze()
        counters.set('t_running', time.monotonic())
        counters.set_state('running')
        run_cycles(core, wait)
        reason = core.stop_reason or 'stopped'
    except BaseException as exc:  # noqa: B902 - every failure ends in a safe stop
        fault = True
        reason = one_line(exc, plain_types=())
    finally:
        counters.set_state('stopping')
        if core is not None and core.opened:
            ok = core.close(reason, fault)
        elif hw is not None:
            try:
                ok = hw.close()
            except Exception:  # noqa: B902 - close never raises
                ok = False
        else:
            ok = True
        if not ok:
            reason += '; outputs NOT confirmed safe (a 0 V or enable write failed)'
        if core is None or not core.opened:
            counters.set('t_safe', time.monotonic())
        counters.set_text('reason', reason)
        counters.set('exit_code', 1 if fault else 0)
        if config.exit_file:  # before the final state: whoever saw the state finds the file
            report = {'state': 'fault' if fault else 'stopped', 'reason': reason,
                      'pid': os.getpid(), 'outputs_safe': bool(ok),
                      'enabled': bool(hw.enabled) if hw is not None else False,
                      'output_volts': ([float(v) for v in hw.last_voltages]
                                       if hw is not None else [0.0, 0.0]),
                      't_exit': time.monotonic()}
            report.update({k: v for k, v in counters.snapshot().items()
                           if k not in ('state', 'reason')})
            _write_exit_file(config.exit_file, report)
        counters.set_state('fault' if fault else 'stopped')
        seam.close()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return 1 if fault else 0


#: Signals blocked while the loop process is spawned (the child inherits the mask).
_START_BLOCKED = {signal.SIGINT, signal.SIGTERM}
#: Signals the child received between leaving the node's group and loop_main's handlers.
_EARLY: list = []


def _child(seam_name: str, config: LoopConfig, parent_pid: int, notify=None) -> None:
    # A process group of its own: a terminal's Ctrl+C (or a killpg of the node's group) goes
    # to the node, which stops the loop in order; a node that dies is noticed by the
    # parent check of every cycle, a hung one by the heartbeat.
    # SIGINT and SIGTERM arrive blocked (LoopProcess.start): one sent to the node's group while
    # this process was still booting in it is pending; drop it (ignore, then unblock) before
    # loop_main installs the handlers that stop the loop safely.
    try:
        os.setpgid(0, 0)
    except OSError:
        pass
    for sig in _START_BLOCKED:
        signal.signal(sig, signal.SIG_IGN)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, _START_BLOCKED)
    for sig in _START_BLOCKED:  # from here on a signal is meant for this process: honour it
        signal.signal(sig, _early_signal)
    sys.exit(loop_main(seam_name, config, parent_pid, notify))


def _early_signal(signum, frame) -> None:
    """Remember a SIGINT/SIGTERM received before loop_main took over the handlers."""
    _EARLY.append(signal.Signals(signum).name)


# --------------------------------------------------------------------------- parent

class LoopStartError(RuntimeError):
    """The loop process did not reach 'running'; the message says why."""


class LoopExit(NamedTuple):
    """How the loop process ended: exit code, final state, reason, and what stopping took."""

    exitcode: Optional[int]
    state: str
    reason: str
    forced: str  # '' (stopped on request), 'SIGTERM', 'SIGKILL'


class LoopProcess:
    """
    The parent side: the seam (owned: `close` unlinks it) and the spawned loop process.

    The owner pets the heartbeat (`heartbeat`, at well under ``heartbeat_timeout``: from the
    executor that also serves the node, so that a hung node is noticed; `start_heartbeat`
    runs a thread instead, which only proves the process is alive), writes commands, drains
    the ring (``drain``) and reads the counters. With ``notify`` the loop writes one byte to a
    pipe after every record: `wait_for_samples` blocks on it (the GIL released), so a reader
    thread publishes each sample as soon as it exists, and learns at once when the loop
    process is gone (end of file).
    """

    def __init__(self, config: LoopConfig, name: Optional[str] = None, notify: bool = False):
        """Create the seam and write the initial control values and heartbeat."""
        if not isinstance(config, LoopConfig):
            raise TypeError(f'config must be a LoopConfig, got {type(config).__name__}')
        self.config = config
        self.seam = LoopSeam.create(name, config.ring_capacity, config.law_slots)
        self.name = self.seam.name
        self._process = None
        self._control = [0.0] * len(CONTROL_SLOTS)
        self._control[_CTL['torque_limit']] = config.torque_limit
        self._control[_CTL['drive']] = 1.0 if config.drive else 0.0
        self.seam.control.write(self._control)
        self._beats = 0
        self._hb_lock = threading.Lock()
        self._hb_thread = None
        self._hb_stop = threading.Event()
        self.heartbeat()
        self.exit: Optional[LoopExit] = None
        self._reader = self._writer = None
        if notify:
            self._reader, self._writer = multiprocessing.get_context('spawn').Pipe(duplex=False)
            os.set_blocking(self._reader.fileno(), False)
        self._eof = False

    # ------------------------------------------------------------------ process
    def start(self, timeout: float = 30.0) -> None:
        """Spawn the loop and wait (petting the heartbeat) until it runs; LoopStartError."""
        if self._process is not None:
            raise RuntimeError('the loop process was already started')
        ctx = multiprocessing.get_context('spawn')
        self._process = ctx.Process(target=_child, name=f'fivebar_rt_loop:{self.name}',
                                    args=(self.name, self.config, os.getpid(), self._writer),
                                    daemon=True)
        # spawn re-imports the parent's __main__ in the child unless it has no file or spec: a
        # node's entry-point script imports the node module (and rclpy) at its top level. The
        # child must import only the loop, so it is shown a bare __main__ while it is launched.
        main = sys.modules.get('__main__')
        sys.modules['__main__'] = types.ModuleType('__main__')
        # Until the child has left the node's process group, a Ctrl+C or a killpg of that group
        # would kill it mid-boot: it starts with SIGINT/SIGTERM blocked (see _child).
        mask = signal.pthread_sigmask(signal.SIG_BLOCK, _START_BLOCKED)
        try:
            self._process.start()
        finally:
            signal.pthread_sigmask(signal.SIG_SETMASK, mask)
            if main is not None:
                sys.modules['__main__'] = main
            if self._writer is not None:  # the child has its copy: EOF once it is gone
                self._writer.close()
                self._writer = None
        deadline = time.monotonic() + timeout
        counters = self.seam.counters
        while True:
            self.heartbeat()
            state = counters.state
            if state == 'running':
                return
            if state in ('stopped', 'fault') or not self._process.is_alive():
                self._process.join(1.0)
                why = counters.text('reason') or f'exit code {self._process.exitcode}'
                self.exit = LoopExit(self._process.exitcode, state, why, '')
                raise LoopStartError(f'the loop process did not start: {why}')
            if time.monotonic() > deadline:
                self.stop()
                raise LoopStartError(f'the loop process was not running {timeout:g} s after '
                                     f'the start (state {state})')
            time.sleep(0.005)

    @property
    def pid(self) -> Optional[int]:
        """Return the loop process id (None before `start`)."""
        return None if self._process is None else self._process.pid

    @property
    def alive(self) -> bool:
        """Whether the loop process runs."""
        return self._process is not None and self._process.is_alive()

    @property
    def exitcode(self) -> Optional[int]:
        """Return the exit code: negative when killed by a signal, None while running."""
        return None if self._process is None else self._process.exitcode

    @property
    def state(self) -> str:
        """Return the loop's state label (counters)."""
        return self.seam.counters.state

    @property
    def reason(self) -> str:
        """Return the loop's stop or fault reason, '' while running."""
        return self.seam.counters.text('reason')

    @property
    def scheduling(self) -> str:
        """Return what scheduling the loop obtained (e.g. 'SCHED_FIFO 50, memory locked')."""
        return self.seam.counters.text('scheduling')

    def counters(self) -> dict:
        """Return a snapshot of the loop's counters."""
        return self.seam.counters.snapshot()

    @property
    def failure(self) -> Optional[str]:
        """
        Return why the loop is not running when it was not asked to stop, else None.

        None before `start`, while it runs, and after `stop`. Otherwise one line for the log
        and /diagnostics: the fault or stop reason the loop recorded, or, for a process that
        died without recording one (SIGKILL, a crash), its exit code and that the outputs
        were not safe-stopped by the loop.
        """
        process = self._process
        if process is None or self.exit is not None or process.is_alive():
            return None
        state = self.state
        code = process.exitcode
        if state in ('stopped', 'fault'):
            return f'the loop process {state}: {self.reason}'
        how = (f'killed by {signal.Signals(-code).name}' if code is not None and code < 0
               else f'exited with status {code}')
        return (f'the loop process {how} in state {state!r} without a safe stop: on the rig '
                'the DAQ holds the last voltage written')

    def stop(self, timeout: float = 2.0) -> LoopExit:
        """
        Stop the loop: request, join; SIGTERM, join; SIGKILL as the last resort.

        The loop safe-stops on the request and on SIGTERM; after a SIGKILL (``forced``) the
        outputs are wherever the last cycle left them.
        """
        self.stop_heartbeat()
        process = self._process
        if process is None:
            return LoopExit(None, self.state, self.reason, '')
        forced = ''
        if process.is_alive():
            self._write_control('stop', 1.0)
            process.join(timeout)
        if process.is_alive():
            forced = 'SIGTERM'
            process.terminate()
            process.join(timeout)
        if process.is_alive():
            forced = 'SIGKILL'
            process.kill()
            process.join(timeout)
        self.exit = LoopExit(process.exitcode, self.state, self.reason, forced)
        return self.exit

    def close(self) -> None:
        """Stop the loop if it runs, then unmap and unlink the seam (idempotent)."""
        if self._process is not None and self._process.is_alive():
            self.stop()
        self.stop_heartbeat()
        for end in (self._reader, self._writer):
            if end is not None:
                end.close()
        self._reader = self._writer = None
        self.seam.close()

    def wait_for_samples(self, timeout: float) -> bool:
        """
        Block up to ``timeout`` s until the loop pushed a record since the last call.

        Returns False on timeout and once the loop process is gone (end of file: `eof`).
        Needs ``notify=True``; without it, sleeps ``timeout`` and returns True.
        """
        reader = self._reader
        if reader is None or self._eof:
            time.sleep(timeout)
            return reader is None
        fd = reader.fileno()
        try:
            ready, _, _ = select.select([fd], [], [], timeout)
        except (OSError, ValueError):
            return False
        if not ready:
            return False
        try:
            data = os.read(fd, 65536)
        except BlockingIOError:
            return False
        except OSError:
            data = b''
        if not data:
            self._eof = True
            return False
        return True

    @property
    def eof(self) -> bool:
        """Whether the loop's end of the wake-up pipe is closed (the process is gone)."""
        return self._eof

    def __enter__(self):
        """Return self."""
        return self

    def __exit__(self, *exc_info):
        """Close (stops the loop first)."""
        self.close()
        return False

    # ------------------------------------------------------------------ mailboxes
    def heartbeat(self, now: Optional[float] = None) -> None:
        """Pet the loop's heartbeat at monotonic time ``now`` (default: now)."""
        with self._hb_lock:
            self._beats += 1
            self.seam.heartbeat.write((self._beats, time.monotonic() if now is None else now))

    def start_heartbeat(self, period: float = 0.02) -> None:
        """Pet the heartbeat from a daemon thread every ``period`` s (process liveness only)."""
        if self._hb_thread is not None:
            return
        self._hb_stop.clear()

        def beat():
            while not self._hb_stop.wait(period):
                self.heartbeat()
        self._hb_thread = threading.Thread(target=beat, name='fivebar_heartbeat', daemon=True)
        self._hb_thread.start()

    def stop_heartbeat(self) -> None:
        """Stop the heartbeat thread (the loop zeroes after heartbeat_timeout)."""
        thread, self._hb_thread = self._hb_thread, None
        if thread is not None:
            self._hb_stop.set()
            thread.join(1.0)

    def send_command(self, tau0: float, tau1: float, stamp: Optional[float] = None) -> None:
        """Write a valid torque command (N·m, joint order) received at ``stamp`` (monotonic)."""
        self.seam.command.write((tau0, tau1, time.monotonic() if stamp is None else stamp,
                                 1.0))

    def reject_command(self) -> None:
        """Replace the command by 'no valid command': output 0 until the next valid one."""
        self.seam.command.write((0.0, 0.0, time.monotonic(), 0.0))

    def _write_control(self, slot: str, value: float) -> None:
        self._control[_CTL[slot]] = float(value)
        self.seam.control.write(self._control)

    def estop(self) -> None:
        """Latch the loop's e-stop: 0 V and enable low until `reset`."""
        self._write_control('estop', self._control[_CTL['estop']] + 1.0)

    def reset(self) -> None:
        """Release the e-stop latch; output 0 until a new command."""
        self._write_control('reset', self._control[_CTL['reset']] + 1.0)

    def set_drive(self, on: bool) -> None:
        """Let the loop drive (lifecycle active) or hold 0 V with enable low."""
        self._write_control('drive', 1.0 if on else 0.0)

    def set_torque_limit(self, value: float) -> None:
        """Change the torque limit (N·m, > 0; the loop ignores one above its clamp)."""
        value = HARDWARE_SPEC['torque_limit'].validate(value)
        self._write_control('torque_limit', value)

    def set_external_force(self, fx: float, fy: float) -> None:
        """Set the simulated hand's force on the end effector (N; simulated backends)."""
        self._control[_CTL['force_x']] = float(fx)
        self._control[_CTL['force_y']] = float(fy)
        self.seam.control.write(self._control)

    def set_law_params(self, values) -> None:
        """Write the law's parameters (at most law_slots floats; the law gets all slots)."""
        self.seam.law.write(values)

    def drain(self, max_n: Optional[int] = None):
        """Return the samples since the last drain as a `fivebar_daq.shm.Drained`."""
        return self.seam.ring.drain(max_n)


__all__ = ['FIELD', 'FLAGS', 'LATE_FRACTION', 'LoopConfig', 'LoopCore', 'LoopExit',
           'LoopProcess', 'LoopStartError', 'RT_LOOP_SPEC', 'STATES', 'WAIT_STRATEGIES',
           'configure_scheduling', 'loop_main', 'make_waiter', 'resolve', 'run_cycles']
