"""
The fixed-rate I/O loop of the DAQ nodes: per-cycle logic and its thread (no rclpy).

`IoCore` is one cycle of the rig, free of threads and ROS: read the encoders, estimate the
velocities, pick the latest valid command (or zero: watchdog, e-stop, rejected command), apply
the torque limit, write the torques and return a `Sample` to publish. It also owns the safety
state (e-stop latch, watchdog, fault) and the counters the diagnostics report.

`IoThread` runs `IoCore.cycle` in its own ``threading.Thread`` on absolute deadlines of a
monotonic clock (``next += period``; sleep until ``next``). A cycle that ends after its next
deadline is an overrun: it is counted and the missed deadlines are skipped (no catch-up burst).
Any exception in a cycle or in the publish callback stops the thread after `IoCore.fault` has
safe-stopped the hardware (0 V, enable low); the thread then calls ``on_fault``.

Nothing here waits on ROS: the subscription callbacks only write the `CommandSlot`.

In-process controller (`IoCore.set_controller`): ``fn(sample) -> torque or None`` is called in
every cycle right after the read and the velocity estimate and before the write, so the torque
written answers the sample read in the same cycle (no transport, no added period of delay). A
returned torque goes into the `CommandSlot` as a fresh valid command (it feeds the watchdog);
None puts nothing (the watchdog ages the last command as usual); an exception or a torque that
is not finite numbers, one per joint, rejects like a bad command (output zero until the next
valid one) and is counted in `IoCore.controller_errors`; the torques stored are counted in
`IoCore.controller_answers`. The e-stop latch, the torque limit and
inactivity apply to it as to any command. Its compute time per cycle is kept in
`IoCore.compute`. Without a controller nothing changes.
"""

import collections
import math
import os
import threading
import time
from typing import Callable, NamedTuple, Optional

from fivebar_daq.command import CommandError, CommandSlot, parse_effort_command
from fivebar_daq.params import LOOP_SPEC, MAX_RATE_HZ  # noqa: F401  (MAX_RATE_HZ re-exported)
from fivebar_daq.watchdog import Watchdog
from fivebar_dynamics.sensing import VelocityFilter  # noqa: F401  (re-exported)
from fivebar_kinematics import rig
from fivebar_kinematics.checks import one_line
from fivebar_kinematics.params import HARDWARE_SPEC
import numpy as np

#: Default torque limit (N·m): the rig's (shared by every node, fivebar_kinematics.params).
DEFAULT_TORQUE_LIMIT = HARDWARE_SPEC['torque_limit'].default
#: Default cutoff (Hz) of the first-order low-pass on the finite-difference velocity.
DEFAULT_VELOCITY_CUTOFF_HZ = LOOP_SPEC['velocity_filter_cutoff_hz'].default
#: Default command watchdog timeout (s).
DEFAULT_COMMAND_TIMEOUT = LOOP_SPEC['command_timeout'].default


class PeriodStats:
    """Cycle start times of the recent past: achieved rate and period jitter (thread-safe)."""

    def __init__(self, period: float, window: float = 1.0, maxlen: int = 20000):
        """Keep the start times of the last ``window`` seconds (at most ``maxlen``)."""
        self.period = float(period)
        self.window = float(window)
        self._times = collections.deque(maxlen=maxlen)
        self._lock = threading.Lock()

    def record(self, t: float) -> None:
        """Record a cycle start at ``t`` (s, monotonic)."""
        with self._lock:
            self._times.append(t)

    def clear(self) -> None:
        """Forget every recorded time (on activation: a pause is not a period)."""
        with self._lock:
            self._times.clear()

    def summary(self, now: float) -> dict:
        """Return rate (Hz) and jitter |period − nominal| p50/p99/max (s) of the last window."""
        with self._lock:
            while self._times and self._times[0] < now - self.window:
                self._times.popleft()
            times = np.array(self._times, dtype=float)
        if times.size < 2:
            return {'rate_hz': 0.0, 'jitter_p50': 0.0, 'jitter_p99': 0.0, 'jitter_max': 0.0,
                    'period_max': 0.0, 'samples': int(times.size)}
        periods = np.diff(times)
        jitter = np.abs(periods - self.period)
        return {'rate_hz': float(periods.size / (times[-1] - times[0])),
                'jitter_p50': float(np.percentile(jitter, 50)),
                'jitter_p99': float(np.percentile(jitter, 99)),
                'jitter_max': float(jitter.max()),
                'period_max': float(periods.max()),
                'samples': int(times.size)}


class DurationStats:
    """The last ``maxlen`` durations (s) of some per-cycle work: p50/p99/max (thread-safe)."""

    def __init__(self, maxlen: int = 5000):
        """Keep at most ``maxlen`` durations."""
        self._values = collections.deque(maxlen=maxlen)
        self._lock = threading.Lock()

    def record(self, seconds: float) -> None:
        """Record one duration (s)."""
        with self._lock:
            self._values.append(seconds)

    def clear(self) -> None:
        """Forget every recorded duration."""
        with self._lock:
            self._values.clear()

    def summary(self) -> dict:
        """Return p50/p99/max (s) and the count of the recorded durations (zeros if none)."""
        with self._lock:
            values = np.array(self._values, dtype=float)
        if values.size == 0:
            return {'p50': 0.0, 'p99': 0.0, 'max': 0.0, 'samples': 0}
        return {'p50': float(np.percentile(values, 50)), 'p99': float(np.percentile(values, 99)),
                'max': float(values.max()), 'samples': int(values.size)}


class Sample(NamedTuple):
    """One published joint state: stamp (opaque), positions (rad), velocities, applied torques."""

    stamp: object
    position: np.ndarray
    velocity: np.ndarray
    effort: np.ndarray


class IoCore:
    """
    One rig cycle plus the safety state; every method is safe to call from any thread.

    ``hardware`` is a started-or-startable `HardwareInterface`. ``clock`` is the monotonic loop
    clock (s) used for periods, velocities and command ages; ``stamp`` is called right before
    each encoder read and its value is passed through in the `Sample` (the node uses the ROS
    clock there).
    """

    def __init__(self, hardware, rate_hz: float = rig.RATE_HZ,
                 torque_limit: float = DEFAULT_TORQUE_LIMIT,
                 command_timeout: float = DEFAULT_COMMAND_TIMEOUT,
                 velocity_cutoff_hz: float = DEFAULT_VELOCITY_CUTOFF_HZ,
                 clock: Callable[[], float] = time.monotonic,
                 stamp: Callable[[], object] = lambda: None,
                 joint_names=rig.JOINT_NAMES, estop_latched: bool = False):
        """Validate the loop parameters against the hardware; raise ValueError naming one."""
        rate_hz = float(rate_hz)
        if not math.isfinite(rate_hz) or not 0 < rate_hz <= MAX_RATE_HZ:
            raise ValueError(f'rate_hz must be in (0, {MAX_RATE_HZ:g}] Hz, got {rate_hz!r}')
        torque_limit = float(torque_limit)
        clamp = float(hardware.torque_limit)
        if not math.isfinite(torque_limit) or torque_limit <= 0:
            raise ValueError(f'torque_limit must be finite and > 0 N·m, got {torque_limit!r}')
        if torque_limit > clamp * (1 + 1e-12):
            raise ValueError(f'torque_limit {torque_limit:.6g} N·m exceeds what the voltage clamp '
                             f'lets through ({clamp:.6g} N·m); choose torque_limit <= {clamp:.6g}')
        self.hardware = hardware
        self.rate_hz = rate_hz
        self.period = 1.0 / rate_hz
        self.torque_limit = torque_limit
        self.joint_names = tuple(joint_names)
        self.clock = clock
        self.stamp = stamp
        self.slot = CommandSlot()
        self.watchdog = Watchdog(command_timeout)
        self.velocity = VelocityFilter(velocity_cutoff_hz, len(self.joint_names))
        self.stats = PeriodStats(self.period)
        # A lock-step simulator advances by its fixed I/O period per read: difference with it.
        fixed = getattr(hardware, 'period', None)
        self._fixed_dt = float(fixed) if isinstance(fixed, (int, float)) else None
        self._lock = threading.RLock()
        self._active = False
        self._estop = bool(estop_latched)
        self._fault: Optional[str] = None
        self._last_t: Optional[float] = None
        self._last_position = np.full(len(self.joint_names), np.nan)
        self.cycles = 0
        self.overruns = 0
        self.saturations = 0
        self.daq_errors = 0
        self._controller: Optional[Callable[['Sample'], object]] = None
        self.compute = DurationStats()
        self.controller_errors = 0
        self.controller_answers = 0
        self.controller_error: Optional[str] = None

    # ------------------------------------------------------------------ state
    @property
    def active(self) -> bool:
        """Whether the loop may drive torque (between `activate` and `deactivate`/`fault`)."""
        return self._active

    @property
    def estop_latched(self) -> bool:
        """Whether the e-stop latch holds the outputs at zero with enable low."""
        return self._estop

    @property
    def fault_message(self) -> Optional[str]:
        """One-line description of the fault that stopped the loop, None if none."""
        return self._fault

    @property
    def last_position(self) -> np.ndarray:
        """Copy of the last positions read (NaN before the first read)."""
        return self._last_position.copy()

    # ------------------------------------------------------------------ commands
    def submit(self, names, efforts) -> np.ndarray:
        """
        Validate an effort command and store it; on CommandError the output goes to zero.

        Returns the torques stored (joint order, before the limit). Re-raises CommandError
        after rejecting, so the caller can warn.
        """
        try:
            torque = parse_effort_command(names, efforts, self.joint_names)
        except CommandError:
            self.slot.reject()
            raise
        self.slot.put(torque, self.clock())
        return torque

    def set_controller(self, fn: Optional[Callable[['Sample'], object]]) -> None:
        """
        Install (or with None remove) the in-process controller called in every cycle.

        ``fn(sample)`` gets the `Sample` just read (``effort``: the torques applied in the
        previous cycle) and returns the torques (N·m, joint order) or None; see the module text.
        """
        if fn is not None and not callable(fn):
            raise TypeError(f'controller must be callable or None, got {fn!r}')
        with self._lock:
            self._controller = fn
            self.compute.clear()

    @property
    def controller(self) -> Optional[Callable[['Sample'], object]]:
        """Return the in-process controller, None if the commands come from the slot only."""
        return self._controller

    def _run_controller(self, controller, sample: 'Sample', t: float) -> None:
        """Call the in-process controller; store its torque as a command, or reject."""
        start = time.perf_counter()
        try:
            torque = controller(sample)
            if torque is not None:
                torque = np.array(torque, dtype=float).reshape(-1)
                if torque.shape != (len(self.joint_names),) or not np.all(np.isfinite(torque)):
                    raise CommandError(f'controller returned {torque!r}: expected '
                                       f'{len(self.joint_names)} finite torques')
        except Exception as exc:  # noqa: B902 - a controller failure is a rejected command
            self.controller_errors += 1
            self.controller_error = one_line(exc, plain_types=())
            self.slot.reject()
        else:
            if torque is not None:
                self.slot.put(torque, t)
                self.controller_answers += 1
        finally:
            self.compute.record(time.perf_counter() - start)

    # ------------------------------------------------------------------ transitions
    def activate(self) -> None:
        """Start the hardware, write 0 V, raise enable (unless e-stopped); forget old commands."""
        with self._lock:
            hw = self.hardware
            hw.start()
            hw.write_torques(np.zeros(len(self.joint_names)))
            hw.set_enable(not self._estop)
            self.slot.clear()
            self.watchdog.reset()
            self.velocity.reset()
            self.stats.clear()
            self._last_t = None
            self._fault = None
            self._active = True

    def deactivate(self) -> bool:
        """Stop driving: 0 V on both outputs, enable low. Returns the safe-stop result."""
        with self._lock:
            self._active = False
            return self.hardware.safe_stop()

    def estop(self) -> bool:
        """Latch the e-stop: 0 V, enable low until `reset`. Returns the safe-stop result."""
        with self._lock:
            self._estop = True
            return self.hardware.safe_stop()

    def reset(self) -> str:
        """
        Release the e-stop latch; re-raise enable if active. Output stays 0 until a command.

        Returns a short description of what happened. Raises what the hardware raises.
        """
        with self._lock:
            was = self._estop
            self._estop = False
            self.slot.clear()
            self.watchdog.reset()
            if self._active:
                self.hardware.write_torques(np.zeros(len(self.joint_names)))
                self.hardware.set_enable(True)
                what = 'enable raised, output 0 until a new command'
            else:
                what = 'enable stays low until activation'
            return ('e-stop released; ' if was else 'e-stop was not latched; ') + what

    def fault(self, exc: BaseException) -> bool:
        """Record a fault, stop driving and safe-stop the hardware (never raises)."""
        self.daq_errors += 1
        self._fault = one_line(exc, plain_types=())
        self._active = False
        try:
            with self._lock:
                self._active = False
                return self.hardware.safe_stop()
        except Exception:  # noqa: B902 - safe_stop never raises; the lock cannot fail
            return False

    # ------------------------------------------------------------------ the cycle
    def cycle(self) -> Sample:
        """Run one I/O cycle and return the sample to publish; raises on hardware failure."""
        stamp = self.stamp()
        t = self.clock()
        position = self.hardware.read_positions()
        self._last_position = np.array(position, dtype=float)
        self.stats.record(t)
        if self._fixed_dt is not None:
            dt = float(self._fixed_dt)
        else:
            dt = t - self._last_t if self._last_t is not None else 0.0
        self._last_t = t
        velocity = self.velocity.update(position, dt)
        controller = self._controller
        if controller is not None:
            previous = np.asarray(self.hardware.last_torques, dtype=float)
            self._run_controller(controller, Sample(stamp, position, velocity, previous), t)
        with self._lock:
            command = self.slot.get()
            fresh = self.watchdog.check(command.received, t)
            zeros = np.zeros(len(self.joint_names))
            if not self._active or self._estop or not fresh or command.torque is None:
                torque = zeros
            else:
                torque = np.clip(command.torque, -self.torque_limit, self.torque_limit)
                if np.any(torque != command.torque):
                    self.saturations += 1
            applied = np.asarray(self.hardware.write_torques(torque), dtype=float)
        self.cycles += 1
        return Sample(stamp, position, velocity, applied)

    def final_sample(self) -> Sample:
        """Return the sample to publish after stopping: last positions, torques now applied."""
        return Sample(self.stamp(), self.last_position, self.velocity.velocity,
                      np.asarray(self.hardware.last_torques, dtype=float))

    def record_overrun(self) -> None:
        """Count one overrun (a cycle ended after its next deadline)."""
        self.overruns += 1


class IoThread:
    """
    Runs `IoCore.cycle` at the core's rate on absolute monotonic deadlines.

    ``publish(sample)`` is called after every cycle (from this thread). ``on_fault(exc)`` is
    called once from this thread after an exception stopped the loop and the core safe-stopped
    the hardware.
    """

    def __init__(self, core: IoCore, publish: Callable[[Sample], None],
                 on_fault: Callable[[BaseException], None] = lambda exc: None,
                 clock: Callable[[], float] = time.monotonic, name: str = 'fivebar_io',
                 realtime_priority: int = 0):
        """
        Prepare the thread (not started).

        ``realtime_priority`` 1..99 asks for SCHED_FIFO at that priority for the loop thread
        (Linux; needs CAP_SYS_NICE or an rtprio limit); 0 keeps the normal scheduler. The
        outcome is in `scheduling` once `start` returned.
        """
        realtime_priority = int(realtime_priority)
        if not 0 <= realtime_priority <= 99:
            raise ValueError(f'realtime_priority must be in 0..99, got {realtime_priority}')
        self.core = core
        self._priority = realtime_priority
        self._started = threading.Event()
        self.scheduling = 'not started'
        self._publish = publish
        self._on_fault = on_fault
        self._clock = clock
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self.exception: Optional[BaseException] = None

    def start(self, timeout: float = 1.0) -> None:
        """Start the loop thread; wait (bounded) until it has set its scheduling policy."""
        self._thread.start()
        self._started.wait(timeout)

    def _set_scheduling(self) -> None:
        if self._priority == 0:
            self.scheduling = 'SCHED_OTHER'
            return
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(self._priority))
            self.scheduling = f'SCHED_FIFO {self._priority}'
        except (AttributeError, OSError) as exc:
            self.scheduling = f'SCHED_OTHER (SCHED_FIFO {self._priority} refused: {exc})'

    @property
    def running(self) -> bool:
        """Whether the loop thread is alive."""
        return self._thread.is_alive()

    def stop(self, timeout: float = 2.0) -> bool:
        """Ask the loop to stop and join it; return True if it has ended."""
        self._stop.set()
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(timeout)
        return not self._thread.is_alive()

    def _run(self) -> None:
        self._set_scheduling()
        self._started.set()
        core = self.core
        period = core.period
        deadline = self._clock()
        try:
            while not self._stop.is_set():
                sample = core.cycle()
                self._publish(sample)
                deadline += period
                now = self._clock()
                if now > deadline:
                    core.record_overrun()
                    deadline += (math.floor((now - deadline) / period) + 1) * period
                self._stop.wait(max(0.0, deadline - self._clock()))
        except BaseException as exc:  # noqa: B902 - every failure must end in a safe stop
            self.exception = exc
            core.fault(exc)
            try:
                self._on_fault(exc)
            except Exception:  # noqa: B902 - reporting must not mask the safe stop
                pass
