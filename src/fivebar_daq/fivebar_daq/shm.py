"""
The shared-memory seam between the real-time loop process and the ROS node (no ROS).

One fixed-layout block of ``multiprocessing.shared_memory`` per loop (:class:`LoopSeam`; the
creator names it, the creator alone unlinks it) holds four kinds of parts, each usable on any
writable buffer (a ``bytearray`` in unit tests):

* :class:`SampleRing`: the loop's samples, a single-writer ring of fixed-size float64 records
  (:data:`RECORD_FIELDS`: sequence number, the CLOCK_REALTIME stamp of the encoder read as
  whole seconds + nanoseconds, the monotonic cycle start, positions, velocities, applied
  torques, :data:`FLAGS` bits, cycle and law times, the law's eight report
  values). Readers keep their own
  cursor and `SampleRing.drain` everything written since their last call, in batches; a reader
  the writer lapped is told how many samples it lost. No torn reads: the writer marks a record
  invalid, writes it, then writes its sequence number (a seqlock per record); the reader reads
  the sequence numbers before and after copying and keeps only the records whose number is the
  expected one both times.
* :class:`Mailbox`: a latest-value seqlock of N float64 slots, one writer, readers that never
  block: the sequence is odd while the writer writes and even after; `Mailbox.read` retries a
  bounded number of times and otherwise returns the previous value (and counts it). The loop
  reads its command, control requests, the node's heartbeat and the law parameters this way.
* :class:`Counters`: named int64 and float64 counters and short texts (state, pid, cycles,
  overruns, stop / fault reason, scheduling outcome ...), written by the loop only.

Nothing here takes a lock the loop can wait on. A writer used from several threads of the
node serialises its writes with a ``threading.Lock`` of its own process (`Mailbox` has one);
the loop, a reader of those, never touches it.

Memory order: every access is a plain load or store of 8 aligned bytes (atomic on 64-bit CPUs)
issued in program order, and the seqlocks rely on stores being seen in the order they were
made and loads not passing loads: true on x86-64 (TSO), the rig PC's architecture. On a
weakly-ordered CPU (ARM) the seqlocks would need fences that CPython does not expose.

Writer cost, measured on this machine (CPython 3.11, one 16-field record, best of 5 x 100000,
``bench/bench_rt_loop.py --micro``): a precompiled ``struct.Struct.pack_into`` of the body plus
two sequence stores 300-400 ns; element stores into a ``memoryview.cast('d')`` 340-390 ns
unrolled (670-760 ns in a Python loop); element assignment into a preallocated numpy row view
580-670 ns, a numpy slice assignment 530-560 ns; the whole `SampleRing.push` (call, argument
tuple, index arithmetic, sequence stores) 560-610 ns. So a record body goes in with
``struct.Struct.pack_into``, but every word a reader checks without a seqlock (sequence numbers,
counters) is stored by ``memoryview.cast`` item assignment, one aligned 8-byte store:
``pack_into`` clears its target with ``memset`` before writing it, and a concurrent reader then
sees a transient 0 (measured: thousands of times in 3 million stores). Nothing is allocated per
write but the Python floats and the argument tuple.

Attaching from another process tree (a tool, a test): ``LoopSeam.attach(name)`` detaches the
block from this process's ``multiprocessing`` resource tracker (Python < 3.13 registers every
attach and would unlink the block when the attaching process exits). The loop process, which
shares its creator's tracker, attaches with ``untrack=False``. If the creator is killed, its
tracker unlinks the block once the last process using it (the loop) has exited.
"""

import os
import secrets
import struct
import threading
from multiprocessing import resource_tracker, shared_memory
from typing import Dict, NamedTuple, Optional, Sequence, Tuple

import numpy as np

#: Field names of a ring record, in order (every field is a float64).
RECORD_FIELDS = (
    'seq',          # sequence number, 1, 2, ...; written last (the per-record seqlock)
    'stamp_sec',    # CLOCK_REALTIME at the encoder read: whole seconds ...
    'stamp_nsec',   # ... and nanoseconds (both exact in a float64): the /joint_states stamp
    't',            # CLOCK_MONOTONIC at the cycle start (s): periods, ages, jitter
    'q0', 'q1',     # positions (rad), joint order
    'v0', 'v1',     # filtered velocities (rad/s)
    'tau0', 'tau1',  # torques applied after the clamp (N·m)
    'flags',        # FLAGS bits
    'cycle_time',   # duration of the cycle's work, read to write (s)
    'law_time',     # compute time of the in-loop law (s), 0 without one
    'wake_late',    # cycle start minus its deadline (s)
    'law0', 'law1', 'law2', 'law3',  # the in-loop law's ``report`` of this cycle (its meaning
    'law4', 'law5', 'law6', 'law7',  # is the law's; 0 without a law or a report)
)
#: Number of law report fields of a record.
LAW_REPORT_SIZE = 8
#: Index of each record field.
FIELD = {name: i for i, name in enumerate(RECORD_FIELDS)}
RECORD_SIZE = len(RECORD_FIELDS)

#: Bits of the ``flags`` field.
FLAGS = {
    'enabled': 1 << 0,      # amplifier enable line high after this cycle
    'estop': 1 << 1,        # e-stop latched
    'watchdog': 1 << 2,     # command watchdog tripped (command too old)
    'saturated': 1 << 3,    # the torque limit clipped the command
    'fault': 1 << 4,        # the loop is stopping on a fault (the last record)
    'heartbeat': 1 << 5,    # the node's heartbeat expired (node dead or hung)
    'drive': 1 << 6,        # the node lets the loop drive (lifecycle active)
    'overrun': 1 << 7,      # the previous cycle ended after this cycle's deadline
    'law_error': 1 << 8,    # the in-loop law raised or returned something invalid
    'commanded': 1 << 9,    # a valid, fresh command (or law output) was applied
    'final': 1 << 10,       # the record written after the safe stop, before exit
}

_MAGIC = struct.unpack('=q', b'FIVEBAR1')[0]
_VERSION = 1
_ALIGN = 64  # parts start on cache lines: the loop's and the node's writes never share one
_INVALID = -1.0  # seq of a record being written


def _aligned(n: int) -> int:
    return (n + _ALIGN - 1) // _ALIGN * _ALIGN


def _region(buf, offset: int, nbytes: int) -> memoryview:
    """Return the writable, 8-byte aligned ``buf[offset:offset + nbytes]``; ValueError if not."""
    mv = memoryview(buf)
    if mv.readonly:
        raise ValueError('the seam needs a writable buffer')
    if offset % 8:
        raise ValueError(f'offset {offset} is not 8-byte aligned')
    if len(mv) < offset + nbytes:
        raise ValueError(f'buffer too small: {len(mv)} bytes, {offset + nbytes} needed')
    return mv[offset:offset + nbytes]


class Drained(NamedTuple):
    """What `SampleRing.drain` returns: the records (n, RECORD_SIZE) copied, and how many lost."""

    records: np.ndarray
    lost: int


# --------------------------------------------------------------------------- ring

class SampleRing:
    """
    Single-writer ring of float64 records in ``buf[offset:offset + nbytes(capacity)]``.

    Layout: a 64-byte header (int64 ``written``: the sequence number of the last complete
    record; int64 capacity; int64 record size), then ``capacity`` records. Record ``seq`` lives
    in slot ``(seq - 1) % capacity``. ``init=True`` (the creator) writes the header; otherwise
    the header must match. One process writes (`push`); any number read, each with its own
    cursor (`drain`).

    The sequence words are stored through ``memoryview.cast`` item assignment: one aligned
    8-byte store. (``struct.pack_into`` first clears its target with ``memset`` and then writes
    it, so a concurrent reader can see a transient 0: fine for a record body the sequence
    protects, not for the sequence words themselves.)
    """

    HEADER = 64

    def __init__(self, buf, offset: int, capacity: int, init: bool = False,
                 start: str = 'oldest'):
        """Map the ring; ``start`` ('oldest' or 'latest') is where this reader's cursor begins."""
        capacity = int(capacity)
        if capacity < 4:
            raise ValueError(f'ring capacity must be >= 4 records, got {capacity}')
        if start not in ('oldest', 'latest'):
            raise ValueError(f"start must be 'oldest' or 'latest', got {start!r}")
        self.capacity = capacity
        self.offset = int(offset)
        self._rec_bytes = RECORD_SIZE * 8
        self._region = _region(buf, self.offset, self.nbytes(capacity))
        self._q = self._region.cast('q')
        self._d = self._region.cast('d')
        if init:
            self._region[:] = bytes(len(self._region))
            self._q[1] = capacity
            self._q[2] = RECORD_SIZE
        elif self._q[1] != capacity or self._q[2] != RECORD_SIZE:
            raise ValueError(f'ring layout mismatch: capacity {self._q[1]} / record size '
                             f'{self._q[2]}, expected {capacity} / {RECORD_SIZE}')
        self._array = np.ndarray((capacity, RECORD_SIZE), dtype=np.float64,
                                 buffer=self._region, offset=self.HEADER)
        self._pack = struct.Struct('@' + 'd' * (RECORD_SIZE - 1)).pack_into
        self._first_word = self.HEADER // 8
        self._wseq = self.written  # the writer's own copy of the sequence
        w = self._wseq
        self._next = w + 1 if start == 'latest' else max(1, w - capacity + 2)
        #: records this reader lost in total (lapped by the writer or torn during a copy)
        self.lost_total = 0

    @staticmethod
    def nbytes(capacity: int) -> int:
        """Return the bytes a ring of ``capacity`` records occupies (cache-line aligned)."""
        return _aligned(SampleRing.HEADER + int(capacity) * RECORD_SIZE * 8)

    @property
    def written(self) -> int:
        """Return the sequence number of the last complete record (0: none yet)."""
        return self._q[0]

    # ------------------------------------------------------------------ writer
    def push(self, *values: float) -> int:
        """
        Append one record (every field but ``seq``, in RECORD_FIELDS order); return its seq.

        Only the single writer calls it. The record is marked invalid, written, then stamped
        with its sequence number; ``written`` moves last.
        """
        seq = self._wseq + 1
        word = self._first_word + (seq - 1) % self.capacity * RECORD_SIZE
        d = self._d
        d[word] = _INVALID
        self._pack(self._region, word * 8 + 8, *values)
        d[word] = float(seq)
        self._q[0] = seq
        self._wseq = seq
        return seq

    # ------------------------------------------------------------------ reader
    @property
    def pending(self) -> int:
        """Return how many records were written since this reader's last drain."""
        return max(0, self.written - self._next + 1)

    def drain(self, max_n: Optional[int] = None) -> Drained:
        """
        Copy up to ``max_n`` (None: all) records written since the last drain, oldest first.

        Returns `Drained` (records as a new (n, RECORD_SIZE) array; ``lost``: records this call
        skipped because the writer overwrote them before they were copied). Never blocks.
        """
        w = self.written
        cap = self.capacity
        lost = 0
        oldest = max(1, w - cap + 2)  # the writer may be writing the slot of w - cap + 1
        if self._next < oldest:
            lost = oldest - self._next
            self._next = oldest
        n = w - self._next + 1
        if max_n is not None:
            n = min(n, int(max_n))
        if n <= 0:
            self.lost_total += lost
            return Drained(np.empty((0, RECORD_SIZE)), lost)
        seqs = np.arange(self._next, self._next + n, dtype=np.int64)
        index = (seqs - 1) % cap
        before = self._array[index, 0]
        records = self._array[index]
        after = self._array[index, 0]
        ok = (before == seqs) & (after == seqs)
        self._next += n
        good = int(np.count_nonzero(ok))
        lost += n - good
        self.lost_total += lost
        if good != n:
            records = records[ok]
        return Drained(records, lost)

    def skip_to_latest(self) -> None:
        """Move this reader's cursor past everything written so far."""
        self._next = self.written + 1

    def release(self) -> None:
        """Drop the views into the buffer (before the block is closed)."""
        self._array = None
        for view in (self._q, self._d, self._region):
            view.release()


# --------------------------------------------------------------------------- mailbox

class Mailbox:
    """
    Latest-value seqlock mailbox of ``slots`` float64 in ``buf[offset:offset + nbytes(slots)]``.

    Layout: int64 sequence (odd while a write is under way), then the slots. One writer
    (`write`, serialised within its process by a ``threading.Lock``), readers that never wait
    (`read`). The sequence word is stored with one aligned 8-byte store (see `SampleRing`).
    """

    def __init__(self, buf, offset: int, slots: int, init: bool = False, retries: int = 8):
        """Map the mailbox; ``init`` zeroes it; ``read`` tries at most ``retries`` times."""
        slots = int(slots)
        if slots < 1:
            raise ValueError(f'a mailbox needs >= 1 slot, got {slots}')
        self.slots = slots
        self.offset = int(offset)
        self.retries = max(1, int(retries))
        self._region = _region(buf, self.offset, self.nbytes(slots))
        self._q = self._region.cast('q')
        self._values = struct.Struct('@' + 'd' * slots)
        self._lock = threading.Lock()
        if init:
            self._region[:] = bytes(len(self._region))
        self._last_seq = -1
        self._last = (0.0,) * slots
        #: reads that gave up (the writer was mid-write every try) and kept the previous value
        self.stale_reads = 0

    @staticmethod
    def nbytes(slots: int) -> int:
        """Return the bytes a mailbox of ``slots`` values occupies (cache-line aligned)."""
        return _aligned(8 + 8 * int(slots))

    @property
    def seq(self) -> int:
        """Return the current sequence number (even: stable; each write adds 2)."""
        return self._q[0]

    def write(self, values: Sequence[float], start: int = 0) -> int:
        """
        Store ``values`` into slots ``start..`` (the others keep theirs); return the new seq.

        The sequence is odd during the copy and even after it.
        """
        values = tuple(float(v) for v in values)
        if start < 0 or start + len(values) > self.slots:
            raise ValueError(f'{len(values)} values from slot {start} do not fit '
                             f'{self.slots} slots')
        q = self._q
        with self._lock:
            seq = q[0]
            seq += 1 if seq % 2 == 0 else 0  # odd (a writer killed mid-write left it odd)
            q[0] = seq
            struct.pack_into('@' + 'd' * len(values), self._region, 8 + 8 * start, *values)
            q[0] = seq + 1
            return seq + 1

    def read(self) -> Tuple[int, Tuple[float, ...]]:
        """
        Return ``(seq, values)`` of the latest complete write, without ever waiting.

        When the sequence did not change since the last read the previous tuple is returned
        (nothing is allocated). If every try finds a write under way, the previous values are
        returned with their sequence and `stale_reads` counts it. Before any write: seq 0,
        zeros.
        """
        q = self._q
        for _ in range(self.retries):
            first = q[0]
            if first == self._last_seq:
                return first, self._last
            if first & 1:
                continue
            values = self._values.unpack_from(self._region, 8)
            if q[0] == first:
                self._last_seq = first
                self._last = values
                return first, values
        self.stale_reads += 1
        return max(self._last_seq, 0), self._last

    def release(self) -> None:
        """Drop the views into the buffer (before the block is closed)."""
        self._q.release()
        self._region.release()


# --------------------------------------------------------------------------- counters

#: Loop states in `Counters` ``state`` (an int64 index into this tuple).
STATES = ('created', 'starting', 'running', 'stopping', 'stopped', 'fault')
STATE = {name: i for i, name in enumerate(STATES)}

#: The int64 counters, in layout order.
INT_COUNTERS = (
    'state', 'pid', 'cycles', 'overruns', 'late_cycles', 'watchdog_trips',
    'heartbeat_expiries', 'saturations', 'law_errors', 'estops', 'stale_reads',
    'priority', 'cpu', 'exit_code', 'commands', 'rejected',
)
#: The float64 counters, in layout order.
FLOAT_COUNTERS = (
    't_start',         # monotonic time the loop process began (s)
    't_running',       # ... the first cycle ran
    't_last',          # ... the last cycle began
    't_safe',          # ... the outputs were last forced to 0 V + enable low for safety
    'cycle_time_max',  # longest cycle's work (s)
    'law_time_max',    # longest law compute (s)
    'rate_hz',         # the loop's nominal rate
    'spare',
)
#: The texts (name, bytes).
TEXTS = (('reason', 512), ('scheduling', 256), ('law_error', 256),  # reason: stop / fault
         ('hardware_watchdog', 256))  # the backend's watchdog_status after configure


class Counters:
    """
    Named int64 / float64 counters and short UTF-8 texts; the loop is the only writer.

    Layout: int64 ``INT_COUNTERS``, float64 ``FLOAT_COUNTERS``, then per text an int64 byte
    length and its bytes. Each counter is one aligned 8-byte store. A text is written before
    the state that announces it (the stop or fault reason before ``state = stopped / fault``),
    so a reader that saw the state reads a complete text.
    """

    def __init__(self, buf, offset: int, init: bool = False):
        """Map the counters; ``init`` zeroes them (state 'created')."""
        self.offset = int(offset)
        self._region = _region(buf, self.offset, self.nbytes())
        self._q = self._region.cast('q')
        self._d = self._region.cast('d')
        self._index: Dict[str, Tuple[memoryview, int]] = {}
        word = 0
        for name in INT_COUNTERS:
            self._index[name] = (self._q, word)
            word += 1
        for name in FLOAT_COUNTERS:
            self._index[name] = (self._d, word)
            word += 1
        self._text: Dict[str, Tuple[int, int]] = {}
        for name, size in TEXTS:
            self._text[name] = (word, size)
            word += 1 + size // 8
        if init:
            self._region[:] = bytes(len(self._region))

    @staticmethod
    def nbytes() -> int:
        """Return the bytes the counters occupy (cache-line aligned)."""
        return _aligned(8 * (len(INT_COUNTERS) + len(FLOAT_COUNTERS))
                        + sum(8 + size for _, size in TEXTS))

    def location(self, name: str) -> Tuple[memoryview, int]:
        """Return ``(view, index)`` of a counter: ``view[index] = value`` is the writer's store."""
        return self._index[name]

    def get(self, name: str):
        """Return a counter (int for INT_COUNTERS, float for FLOAT_COUNTERS)."""
        view, index = self._index[name]
        return view[index]

    def set(self, name: str, value) -> None:
        """Store a counter (writer only)."""
        view, index = self._index[name]
        view[index] = float(value) if view is self._d else int(value)

    def add(self, name: str, n: int = 1) -> int:
        """Add ``n`` to an int counter and return the new value (writer only)."""
        value = self.get(name) + n
        self.set(name, value)
        return value

    def text(self, name: str) -> str:
        """Return a text, '' if never written."""
        word, size = self._text[name]
        length = max(0, min(self._q[word], size))
        start = (word + 1) * 8
        return bytes(self._region[start:start + length]).decode('utf-8', errors='replace')

    def set_text(self, name: str, value: str) -> None:
        """Store a text, cut to its area on a character boundary (writer only)."""
        word, size = self._text[name]
        data = str(value).encode('utf-8')[:size].decode('utf-8', errors='ignore').encode()
        start = (word + 1) * 8
        self._q[word] = 0
        self._region[start:start + len(data)] = data
        self._q[word] = len(data)

    @property
    def state(self) -> str:
        """Return the loop state label (one of STATES)."""
        index = self.get('state')
        return STATES[index] if 0 <= index < len(STATES) else f'unknown ({index})'

    def set_state(self, state: str) -> None:
        """Store the loop state (one of STATES)."""
        self.set('state', STATE[state])

    def snapshot(self) -> dict:
        """Return every counter and text as a dict (``state`` as its label)."""
        out = {name: self.get(name) for name in INT_COUNTERS + FLOAT_COUNTERS}
        out['state'] = self.state
        for name, _ in TEXTS:
            out[name] = self.text(name)
        return out

    def release(self) -> None:
        """Drop the views into the buffer (before the block is closed)."""
        for view in (self._q, self._d, self._region):
            view.release()


# --------------------------------------------------------------------------- the block

#: Slots of the command mailbox (node -> loop).
COMMAND_SLOTS = ('tau0', 'tau1', 'stamp', 'valid')  # stamp: monotonic s at receipt
#: Slots of the control mailbox (node -> loop).
CONTROL_SLOTS = ('estop', 'reset', 'stop', 'torque_limit', 'drive', 'force_x', 'force_y',
                 'spare2')  # estop/reset: request counters; stop, drive: 0/1; force_x/_y: N,
#                             the simulated hand's force on the end effector (simulated backends)
#: Slots of the heartbeat mailbox (node -> loop).
HEARTBEAT_SLOTS = ('count', 'time')  # time: monotonic s of the beat

_HEADER = struct.Struct('=qqqqq')  # magic, version, size, ring capacity, law slots
_HEADER_BYTES = _ALIGN


def _layout(ring_capacity: int, law_slots: int) -> Dict[str, int]:
    """Return the offset of every part, and 'size'."""
    out = {}
    off = _HEADER_BYTES
    for name, size in (('counters', Counters.nbytes()),
                       ('command', Mailbox.nbytes(len(COMMAND_SLOTS))),
                       ('control', Mailbox.nbytes(len(CONTROL_SLOTS))),
                       ('heartbeat', Mailbox.nbytes(len(HEARTBEAT_SLOTS))),
                       ('law', Mailbox.nbytes(law_slots)),
                       ('ring', SampleRing.nbytes(ring_capacity))):
        out[name] = off
        off += size
    out['size'] = off
    return out


def default_name() -> str:
    """Return a fresh block name: ``fivebar_loop_<pid>_<random>``."""
    return f'fivebar_loop_{os.getpid()}_{secrets.token_hex(4)}'


def release_block(shm, parts, unlink) -> None:
    """
    Release the views ``parts`` of the shared memory ``shm``, close it, unlink it if asked.

    Never raises: a view still exported elsewhere is left to gc, a close that fails (e.g.
    BufferError while a caller holds a view) is ignored, an unlinked name is fine.
    """
    for part in parts:
        try:
            part.release()
        except Exception:  # noqa: B902 - a view still exported elsewhere: let gc unmap
            pass
    try:
        shm.close()
    except Exception:  # noqa: B902 - e.g. BufferError while a caller holds a view
        pass
    if unlink:
        try:
            shm.unlink()
        except FileNotFoundError:
            pass


class LoopSeam:
    """
    The shared-memory block of one loop: counters, four mailboxes and the sample ring.

    Create it in the node (`create`, the owner: `close` unlinks), attach in the loop process and
    in tools (`attach`). Parts: ``counters``, ``command``, ``control``, ``heartbeat``, ``law``
    (`Mailbox`, slots in COMMAND_SLOTS / CONTROL_SLOTS / HEARTBEAT_SLOTS / ``law_slots``) and
    ``ring`` (`SampleRing`, this process's reader cursor).
    """

    def __init__(self, shm: shared_memory.SharedMemory, owner: bool, init: bool,
                 ring_capacity: int, law_slots: int, start: str = 'oldest'):
        """Map the parts (use `create` / `attach`)."""
        self.shm = shm
        self.name = shm.name
        self.owner = owner
        self.ring_capacity = int(ring_capacity)
        self.law_slots = int(law_slots)
        layout = _layout(self.ring_capacity, self.law_slots)
        buf = shm.buf
        if init:
            _HEADER.pack_into(buf, 0, _MAGIC, _VERSION, layout['size'], self.ring_capacity,
                              self.law_slots)
        self.counters = Counters(buf, layout['counters'], init=init)
        self.command = Mailbox(buf, layout['command'], len(COMMAND_SLOTS), init=init)
        self.control = Mailbox(buf, layout['control'], len(CONTROL_SLOTS), init=init)
        self.heartbeat = Mailbox(buf, layout['heartbeat'], len(HEARTBEAT_SLOTS), init=init)
        self.law = Mailbox(buf, layout['law'], self.law_slots, init=init)
        self.ring = SampleRing(buf, layout['ring'], self.ring_capacity, init=init, start=start)
        self._closed = False

    @classmethod
    def create(cls, name: Optional[str] = None, ring_capacity: int = 8192,
               law_slots: int = 32) -> 'LoopSeam':
        """Create and zero a new block (name: `default_name`); this object owns it."""
        ring_capacity = int(ring_capacity)
        law_slots = int(law_slots)
        if not 4 <= ring_capacity <= 1 << 22:
            raise ValueError(f'ring_capacity must be in 4..{1 << 22}, got {ring_capacity}')
        if not 1 <= law_slots <= 4096:
            raise ValueError(f'law_slots must be in 1..4096, got {law_slots}')
        size = _layout(ring_capacity, law_slots)['size']
        shm = shared_memory.SharedMemory(name=name or default_name(), create=True, size=size)
        try:
            return cls(shm, owner=True, init=True, ring_capacity=ring_capacity,
                       law_slots=law_slots)
        except BaseException:
            shm.close()
            shm.unlink()
            raise

    @classmethod
    def attach(cls, name: str, untrack: bool = True, start: str = 'oldest') -> 'LoopSeam':
        """
        Map an existing block by name (not the owner: `close` does not unlink).

        ``untrack``: take the block off this process's resource tracker (see the module text);
        False in the loop process, which shares its creator's tracker. ``start``: where the
        ring reader of this object begins ('oldest' kept record or 'latest').
        """
        try:
            shm = shared_memory.SharedMemory(name=name, create=False, track=not untrack)
        except TypeError:  # Python < 3.13: no ``track``; every attach registers
            shm = shared_memory.SharedMemory(name=name, create=False)
            if untrack:
                resource_tracker.unregister(shm._name, 'shared_memory')
        try:
            if len(shm.buf) < _HEADER.size:
                raise ValueError(f'shared memory {name!r} is not a loop seam (too small)')
            magic, version, size, capacity, law_slots = _HEADER.unpack_from(shm.buf, 0)
            if magic != _MAGIC or version != _VERSION:
                raise ValueError(f'shared memory {name!r} is not a version-{_VERSION} loop seam')
            if len(shm.buf) < size:
                raise ValueError(f'shared memory {name!r} is smaller than its layout')
            return cls(shm, owner=False, init=False, ring_capacity=capacity,
                       law_slots=law_slots, start=start)
        except BaseException:
            shm.close()
            raise

    def close(self) -> None:
        """Unmap the block; the owner also unlinks it (idempotent, never raises)."""
        if self._closed:
            return
        self._closed = True
        release_block(self.shm, (self.ring, self.counters, self.command, self.control,
                                 self.heartbeat, self.law), self.owner)

    def __enter__(self):
        """Return self."""
        return self

    def __exit__(self, *exc_info):
        """Close (and unlink if owner)."""
        self.close()
        return False
