"""
The node side of the real-time loop process (hardware core, no ROS).

:class:`LoopClient` owns one :class:`~fivebar_daq.rt_loop.LoopProcess` (one per configure of a
DAQ node) and a drain thread. The drain thread blocks on the loop's wake-up pipe (the GIL
released), so every record is handed on as soon as the loop pushed it: to ``publish(row)``
for every ``publish_every``-th record (and always the final one), to the listeners with each
whole batch (:class:`~fivebar_daq.shm.Drained`), and into rolling statistics (achieved rate,
period jitter, cycle and law times) for /diagnostics. When the loop process ends without
being asked to (killed, crashed, faulted), ``on_failure(text)`` is called once from the drain
thread with the reason (`LoopProcess.failure`).

Nothing here waits on the loop: commands, e-stop, drive, limits and law parameters go into the
seam's mailboxes; `wait_for` polls the records the drain thread saw (bounded), for the node's
transitions that must confirm what the outputs do.
"""

import math
import threading
import time
from typing import Callable, List, Optional

from fivebar_daq.rt_loop import LoopConfig, LoopProcess
from fivebar_daq.shm import Drained, FIELD, FLAGS
import numpy as np

#: Records kept for the rolling statistics (10 s at 1 kHz).
STATS_WINDOW = 10000

_T = FIELD['t']
_FLAGS = FIELD['flags']
_CYCLE = FIELD['cycle_time']
_LAW = FIELD['law_time']
_SEQ = FIELD['seq']


def flag_set(row, name: str) -> bool:
    """Return whether the record ``row`` has flag ``name`` (fivebar_daq.shm.FLAGS)."""
    return bool(int(row[_FLAGS]) & FLAGS[name])


class _Rolling:
    """
    The last ``size`` values of a few record fields, for percentiles.

    A ring: :meth:`add` writes a batch at the write index (O(batch), nothing shifted);
    :meth:`_ordered` returns the kept values oldest first, for :meth:`summary` (at the
    diagnostics' rate, not the loop's).
    """

    def __init__(self, size: int):
        self.t = np.zeros(size)
        self.cycle = np.zeros(size)
        self.law = np.zeros(size)
        self.n = 0
        self.head = 0  # where the next value goes
        self.size = size
        self.lock = threading.Lock()

    def add(self, records: np.ndarray) -> None:
        rows = records[~(records[:, _FLAGS].astype(np.int64) & FLAGS['final']).astype(bool)]
        k = min(len(rows), self.size)
        if k == 0:
            return
        rows = rows[-k:]
        with self.lock:
            first = min(k, self.size - self.head)  # up to the end of the arrays, then wrap
            for array, column in ((self.t, _T), (self.cycle, _CYCLE), (self.law, _LAW)):
                array[self.head:self.head + first] = rows[:first, column]
                array[:k - first] = rows[first:, column]
            self.head = (self.head + k) % self.size
            self.n = min(self.size, self.n + k)

    def _ordered(self, array: np.ndarray) -> np.ndarray:
        """Return a copy of the kept values of ``array``, oldest first (call with the lock)."""
        start = self.head - self.n
        if start >= 0:
            return array[start:self.head].copy()
        return np.concatenate((array[start:], array[:self.head]))

    def summary(self, period: float) -> dict:
        with self.lock:
            n = self.n
            t = self._ordered(self.t)
            cycle = self._ordered(self.cycle)
            law = self._ordered(self.law)
        out = {'samples': n}
        if n >= 3:
            dt = np.diff(t)
            jitter = np.abs(dt - period)
            span = t[-1] - t[0]
            out.update(rate_hz=(n - 1) / span if span > 0 else 0.0,
                       jitter_p50=float(np.percentile(jitter, 50)),
                       jitter_p99=float(np.percentile(jitter, 99)),
                       jitter_max=float(jitter.max()),
                       missing=int(np.sum(np.maximum(np.rint(dt / period) - 1, 0))))
        if n >= 1:
            out.update(cycle_p50=float(np.percentile(cycle, 50)),
                       cycle_p99=float(np.percentile(cycle, 99)),
                       law_p50=float(np.percentile(law, 50)),
                       law_p99=float(np.percentile(law, 99)),
                       law_max=float(law.max()))
        return out


class LoopClient:
    """
    One started loop process and the thread that drains it.

    ``publish(row)``: called from the drain thread with each record to publish (a numpy row,
    fields by ``FIELD``); ``on_failure(text)``: called once from the drain thread if the loop
    ends on its own; ``publish_every``: decimation of ``publish`` (1: every record).
    """

    def __init__(self, config: LoopConfig, publish: Callable[[np.ndarray], None],
                 on_failure: Callable[[str], None], publish_every: int = 1,
                 law_params=None):
        """Create the seam (nothing runs before `start`)."""
        if not isinstance(publish_every, int) or publish_every < 1:
            raise ValueError(f'publish_every must be an integer >= 1, got {publish_every!r}')
        self.config = config
        self.loop = LoopProcess(config, notify=True)
        if law_params is not None:
            self.loop.set_law_params(law_params)
        self._publish = publish
        self._on_failure = on_failure
        self.publish_every = publish_every
        self._listeners: List[Callable[[Drained], None]] = []
        self._stats = _Rolling(STATS_WINDOW)
        self._thread: Optional[threading.Thread] = None
        self._stopping = False
        self._cond = threading.Condition()
        self._last = None
        self._received = 0
        self._count = 0
        self.lost = 0
        self.published = 0
        self.publish_errors = 0
        self.last_publish_error = ''
        self.failure: Optional[str] = None
        self._final_counters: Optional[dict] = None

    # ------------------------------------------------------------------ lifecycle
    def start(self, timeout: float = 30.0) -> None:
        """Start the loop process (LoopStartError) and the drain thread."""
        try:
            self.loop.start(timeout)
        except BaseException:
            self.loop.close()
            raise
        self._thread = threading.Thread(target=self._drain_loop, name='fivebar_loop_drain',
                                        daemon=True)
        self._thread.start()

    def stop(self, timeout: float = 2.0):
        """Stop the loop safely (request, SIGTERM, SIGKILL), drain and publish the rest."""
        self._stopping = True
        exit_ = self.loop.stop(timeout)
        thread, self._thread = self._thread, None
        if thread is not None:
            thread.join(timeout)
        self._drain_once()
        self._final_counters = self.loop.counters()
        self.loop.close()
        return exit_

    @property
    def alive(self) -> bool:
        """Whether the loop process runs."""
        return self.loop.alive

    # ------------------------------------------------------------------ drain
    def add_listener(self, listener: Callable[[Drained], None]) -> None:
        """Call ``listener(drained)`` from the drain thread with every batch."""
        self._listeners.append(listener)

    def _drain_loop(self) -> None:
        loop = self.loop
        while not self._stopping:
            loop.wait_for_samples(0.1)
            self._drain_once()
            if loop.eof or not loop.alive:
                break
        if self._stopping:
            return
        self._drain_once()
        deadline = time.monotonic() + 2.0
        while loop.alive and time.monotonic() < deadline:  # EOF comes a moment before exit
            time.sleep(0.01)
        self.failure = loop.failure or 'the loop process stopped'
        try:
            self._on_failure(self.failure)
        except Exception:  # noqa: B902 - the node's handler must not kill the thread silently
            pass

    def _drain_once(self) -> None:
        drained = self.loop.drain()
        records = drained.records
        self.lost += drained.lost
        if not len(records):
            return
        self._stats.add(records)
        for listener in list(self._listeners):
            try:
                listener(drained)
            except Exception as exc:  # noqa: B902 - a listener never stops the drain
                self.publish_errors += 1
                self.last_publish_error = f'listener: {exc}'
        every = self.publish_every
        final = FLAGS['final']
        for row in records:
            self._count += 1
            if self._count >= every or int(row[_FLAGS]) & final:
                self._count = 0
                try:
                    self._publish(row)
                    self.published += 1
                except Exception as exc:  # noqa: B902 - publishing never stops the drain
                    self.publish_errors += 1
                    self.last_publish_error = str(exc)
        with self._cond:
            self._last = records[-1].copy()
            self._received += len(records)
            self._cond.notify_all()

    # ------------------------------------------------------------------ state
    @property
    def last(self) -> Optional[np.ndarray]:
        """Return the newest record the drain thread saw (None before the first)."""
        return self._last

    def wait_for(self, predicate: Callable[[np.ndarray], bool], timeout: float = 1.0,
                 after: Optional[int] = None) -> bool:
        """
        Wait (bounded) until a record received after the call satisfies ``predicate``.

        ``after``: a record count from `received` to start from instead (default: now).
        Returns False on timeout or when the loop process is gone.
        """
        deadline = time.monotonic() + timeout
        with self._cond:
            start = self._received if after is None else after
            while True:
                if self._received > start and self._last is not None \
                        and predicate(self._last):
                    return True
                remaining = deadline - time.monotonic()
                if remaining <= 0 or not self.loop.alive:
                    return False
                self._cond.wait(min(remaining, 0.05))

    @property
    def received(self) -> int:
        """Return how many records the drain thread received so far."""
        return self._received

    def statistics(self) -> dict:
        """Return the rolling statistics of the last records (rate, jitter, cycle, law)."""
        return self._stats.summary(self.config.period)

    def counters(self) -> dict:
        """Return a snapshot of what the loop counts (fivebar_daq.shm.Counters)."""
        if self._final_counters is not None:  # stopped: the seam is gone, its last values
            return dict(self._final_counters)
        return self.loop.counters()

    # ------------------------------------------------------------------ mailboxes
    def heartbeat(self) -> None:
        """Pet the loop: call it from the executor, so that a hung node lets it expire."""
        self.loop.heartbeat()

    def send_command(self, tau0: float, tau1: float) -> None:
        """Hand a valid torque command (N·m) to the loop."""
        if not (math.isfinite(tau0) and math.isfinite(tau1)):
            raise ValueError(f'torques must be finite, got ({tau0}, {tau1})')
        self.loop.send_command(tau0, tau1)

    def reject_command(self) -> None:
        """Replace the command by 'none valid': output 0 until the next valid one."""
        self.loop.reject_command()

    def estop(self) -> None:
        """Latch the loop's e-stop."""
        self.loop.estop()

    def reset(self) -> None:
        """Release the e-stop latch."""
        self.loop.reset()

    def set_drive(self, on: bool) -> None:
        """Let the loop drive (lifecycle active) or hold 0 V, enable low."""
        self.loop.set_drive(on)

    def set_torque_limit(self, value: float) -> None:
        """Change the loop's torque limit (N·m)."""
        self.loop.set_torque_limit(value)

    def set_external_force(self, fx: float, fy: float) -> None:
        """Set the simulated hand's force (N)."""
        self.loop.set_external_force(fx, fy)

    def set_law_params(self, values) -> None:
        """Write the law mailbox."""
        self.loop.set_law_params(values)


__all__ = ['LoopClient', 'STATS_WINDOW', 'flag_set']
