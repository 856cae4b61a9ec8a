"""The shared-memory seam alone: ring wrap, torn-read checks, mailbox semantics, counters."""

import multiprocessing
import os
import time

from fivebar_daq.shm import (Counters, FIELD, LoopSeam, Mailbox, RECORD_FIELDS, RECORD_SIZE,
                             SampleRing, STATES)
import numpy as np
import pytest
import rt_loop_helpers


def _values(seq):
    """Return the record body the tests push for ``seq`` (every field from the seq)."""
    return [seq * 1000.0 + i for i in range(1, RECORD_SIZE)]


def _ring(capacity=8, start='oldest'):
    buf = bytearray(SampleRing.nbytes(capacity) + 128)
    return buf, SampleRing(buf, 64, capacity, init=True, start=start)


def _consistent(records):
    """Return True if every record's fields all derive from its sequence number."""
    if records.size == 0:
        return True
    seq = records[:, 0]
    expected = seq[:, None] * 1000.0 + np.arange(1, RECORD_SIZE)[None, :]
    return bool(np.all(records[:, 1:] == expected))


# --------------------------------------------------------------------------- ring

def test_record_layout():
    assert RECORD_SIZE == len(RECORD_FIELDS) == 22
    assert FIELD['seq'] == 0 and FIELD['stamp_sec'] == 1 and FIELD['stamp_nsec'] == 2
    for name in ('t', 'q0', 'q1', 'v0', 'v1', 'tau0', 'tau1', 'flags', 'cycle_time',
                 'law_time', 'wake_late') + tuple(f'law{i}' for i in range(8)):
        assert name in FIELD


def test_ring_drains_in_order_and_in_batches():
    _, ring = _ring(capacity=8)
    assert ring.written == 0 and ring.pending == 0
    assert ring.drain().records.shape == (0, RECORD_SIZE)
    for seq in range(1, 6):
        assert ring.push(*_values(seq)) == seq
    assert ring.pending == 5
    first = ring.drain(max_n=2)
    assert first.lost == 0 and first.records[:, 0].tolist() == [1.0, 2.0]
    rest = ring.drain()
    assert rest.lost == 0 and rest.records[:, 0].tolist() == [3.0, 4.0, 5.0]
    assert _consistent(first.records) and _consistent(rest.records)
    assert ring.drain().records.shape[0] == 0


def test_ring_wraps_around_without_loss_when_drained_in_time():
    _, ring = _ring(capacity=8)
    seen = []
    for seq in range(1, 51):
        ring.push(*_values(seq))
        if seq % 5 == 0:  # fewer than capacity - 1 records between drains
            drained = ring.drain()
            assert drained.lost == 0
            assert _consistent(drained.records)
            seen += drained.records[:, 0].tolist()
    assert seen == [float(s) for s in range(1, 51)]
    assert ring.lost_total == 0


def test_ring_overrun_reports_the_number_lost():
    _, ring = _ring(capacity=8)
    for seq in range(1, 21):
        ring.push(*_values(seq))
    drained = ring.drain()
    # the slot after the newest may be under rewrite: capacity - 1 records are safe to copy
    assert drained.records[:, 0].tolist() == [float(s) for s in range(14, 21)]
    assert drained.lost == 13
    assert _consistent(drained.records)
    ring.push(*_values(21))
    again = ring.drain()
    assert again.lost == 0 and again.records[:, 0].tolist() == [21.0]
    assert ring.lost_total == 13


def test_ring_drops_a_record_under_rewrite():
    """A record whose seq is not the expected one (being rewritten) is counted as lost."""
    buf, ring = _ring(capacity=8)
    for seq in range(1, 5):
        ring.push(*_values(seq))
    array = np.ndarray((8, RECORD_SIZE), dtype='<f8', buffer=buf, offset=64 + SampleRing.HEADER)
    array[2, 0] = -1.0  # record 3 marked "being written"
    drained = ring.drain()
    assert drained.records[:, 0].tolist() == [1.0, 2.0, 4.0]
    assert drained.lost == 1
    del array


def test_ring_reader_cursors_are_independent():
    buf, writer = _ring(capacity=16)
    for seq in range(1, 4):
        writer.push(*_values(seq))
    late = SampleRing(buf, 64, 16, start='latest')
    oldest = SampleRing(buf, 64, 16)
    writer.push(*_values(4))
    assert late.drain().records[:, 0].tolist() == [4.0]
    assert oldest.drain().records[:, 0].tolist() == [1.0, 2.0, 3.0, 4.0]
    oldest.skip_to_latest()
    assert oldest.pending == 0


def test_ring_layout_mismatch_and_bad_arguments():
    buf = bytearray(SampleRing.nbytes(16) + 64)
    SampleRing(buf, 64, 8, init=True)
    with pytest.raises(ValueError, match='layout mismatch'):
        SampleRing(buf, 64, 16)
    with pytest.raises(ValueError, match='too small'):
        SampleRing(bytearray(100), 0, 8, init=True)
    with pytest.raises(ValueError, match='aligned'):
        SampleRing(buf, 4, 8)
    with pytest.raises(ValueError, match='start'):
        SampleRing(buf, 64, 8, start='newest')
    with pytest.raises(ValueError, match='writable'):
        SampleRing(bytes(SampleRing.nbytes(8)), 0, 8)


# --------------------------------------------------------------------------- mailbox

def _mailbox(slots=4):
    buf = bytearray(Mailbox.nbytes(slots))
    return buf, Mailbox(buf, 0, slots, init=True)


def test_mailbox_keeps_the_latest_value():
    buf, box = _mailbox(4)
    assert box.read() == (0, (0.0, 0.0, 0.0, 0.0))
    assert box.write((1, 2, 3, 4)) == 2
    assert box.write((5, 6, 7, 8)) == 4
    reader = Mailbox(buf, 0, 4)
    seq, values = reader.read()
    assert seq == 4 and values == (5.0, 6.0, 7.0, 8.0)
    again = reader.read()
    assert again[0] == 4 and again[1] is values  # unchanged: the same tuple, no copy
    box.write((9.0,), start=2)  # a part of the slots; the others keep theirs
    assert reader.read() == (6, (5.0, 6.0, 9.0, 8.0))
    with pytest.raises(ValueError, match='do not fit'):
        box.write((1, 2), start=3)


def test_mailbox_reader_never_waits_for_a_writer_mid_write():
    buf, box = _mailbox(2)
    box.write((1.0, 2.0))
    reader = Mailbox(buf, 0, 2, retries=3)
    assert reader.read() == (2, (1.0, 2.0))
    # a writer that died mid-write leaves the sequence odd and half-written values
    mv = memoryview(buf).cast('q')
    mv[0] = 3
    memoryview(buf)[8:16] = np.array([99.0]).tobytes()
    start = time.perf_counter()
    assert reader.read() == (2, (1.0, 2.0))  # previous value kept
    assert time.perf_counter() - start < 0.01
    assert reader.stale_reads == 1
    # the next complete write (any writer) is read again
    writer = Mailbox(buf, 0, 2)
    assert writer.write((3.0, 4.0)) == 4
    assert reader.read() == (4, (3.0, 4.0))
    mv.release()


# --------------------------------------------------------------------------- counters

def test_counters_and_texts():
    buf = bytearray(Counters.nbytes())
    counters = Counters(buf, 0, init=True)
    assert counters.state == 'created'
    counters.set('cycles', 12)
    assert counters.add('cycles', 3) == 15
    counters.set('t_last', 1.25)
    counters.set_state('running')
    reader = Counters(buf, 0)
    assert reader.get('cycles') == 15 and reader.get('t_last') == 1.25
    assert reader.state == 'running' and set(STATES) >= {'starting', 'stopped', 'fault'}
    counters.set_text('reason', 'é' * 400)  # 800 bytes, cut to 512 on a character boundary
    assert reader.text('reason') == 'é' * 256
    counters.set_text('scheduling', 'SCHED_FIFO 50')
    snap = reader.snapshot()
    assert snap['scheduling'] == 'SCHED_FIFO 50' and snap['cycles'] == 15
    assert snap['state'] == 'running' and snap['law_error'] == ''


# --------------------------------------------------------------------------- the block

def test_seam_create_attach_close_unlink():
    seam = LoopSeam.create(ring_capacity=64, law_slots=8)
    try:
        assert os.path.exists(f'/dev/shm/{seam.name}')
        other = LoopSeam.attach(seam.name)
        assert other.ring_capacity == 64 and other.law_slots == 8 and not other.owner
        seam.counters.set('cycles', 7)
        seam.law.write(range(8))
        seam.ring.push(*_values(1))
        assert other.counters.get('cycles') == 7
        assert other.law.read()[1] == tuple(float(i) for i in range(8))
        assert other.ring.drain().records[:, 0].tolist() == [1.0]
        other.close()
        assert os.path.exists(f'/dev/shm/{seam.name}')  # not the owner: not unlinked
        other.close()  # idempotent
    finally:
        seam.close()
    assert not os.path.exists(f'/dev/shm/{seam.name}')
    with pytest.raises(FileNotFoundError):
        LoopSeam.attach(seam.name)


def test_seam_refuses_foreign_blocks_and_bad_sizes():
    from multiprocessing import shared_memory
    foreign = shared_memory.SharedMemory(create=True, size=4096)
    try:
        with pytest.raises(ValueError, match='not a version'):
            LoopSeam.attach(foreign.name)
    finally:
        foreign.close()
        foreign.unlink()
    with pytest.raises(ValueError, match='ring_capacity'):
        LoopSeam.create(ring_capacity=2)
    with pytest.raises(ValueError, match='law_slots'):
        LoopSeam.create(law_slots=0)


# --------------------------------------------------------------------------- concurrency

def _spawn(target, *args):
    context = multiprocessing.get_context('spawn')
    process = context.Process(target=target, args=args, daemon=True)
    process.start()
    return process


def test_no_torn_ring_reads_under_a_concurrent_writer_process():
    """
    A spawned process pushes as fast as it can into a small ring; every record accepted is whole.

    The ring is small so that the writer laps the reader all the time: records are lost (and
    counted) but none accepted is a mix of two writes.
    """
    count = 400_000
    seam = LoopSeam.create(ring_capacity=64)
    writer = None
    try:
        writer = _spawn(rt_loop_helpers.ring_writer, seam.name, count)
        ring = seam.ring
        accepted = 0
        lost = 0
        last = 0.0
        deadline = time.monotonic() + 120.0
        while time.monotonic() < deadline:
            done = not writer.is_alive()
            drained = ring.drain(max_n=48)
            records = drained.records
            assert _consistent(records), records
            if records.size:
                seqs = records[:, 0]
                assert seqs[0] > last and np.all(np.diff(seqs) > 0)
                last = float(seqs[-1])
            accepted += records.shape[0]
            lost += drained.lost
            if done and ring.pending == 0:
                break
        writer.join(10.0)
        assert writer.exitcode == 0
        assert ring.written == count
        assert accepted + lost == count  # every record either delivered whole or counted
        assert accepted > 1000
        assert lost == ring.lost_total
    finally:
        if writer is not None and writer.is_alive():
            writer.kill()
        seam.close()


def test_no_torn_mailbox_values_under_a_concurrent_writer_process():
    count = 200_000
    seam = LoopSeam.create(ring_capacity=64, law_slots=32)
    writer = None
    try:
        writer = _spawn(rt_loop_helpers.mailbox_writer, seam.name, count)
        box = seam.law
        reads = 0
        last_k = 0.0
        last_seq = 0
        factors = np.arange(1, 33, dtype=float)
        deadline = time.monotonic() + 120.0
        while time.monotonic() < deadline:
            done = not writer.is_alive()
            seq, values = box.read()
            k = values[0]
            assert seq % 2 == 0 and seq >= last_seq
            assert np.all(np.array(values) == k * factors), values  # one write, whole
            assert k >= last_k
            last_k, last_seq = k, seq
            reads += 1
            if done:  # this read came after the writer's last write
                break
        writer.join(10.0)
        assert writer.exitcode == 0
        assert last_k == count and last_seq == 2 * count
        assert reads > 100
    finally:
        if writer is not None and writer.is_alive():
            writer.kill()
        seam.close()
