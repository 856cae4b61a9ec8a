"""
Helpers of the real-time loop tests, importable by name in a spawned loop process.

Laws for ``LoopConfig.law`` (``'rt_loop_helpers:ConstantLaw'``: the test directory is on the
path the spawned child inherits), writer processes of the seam concurrency tests, and the
parent script of the SIGKILL test::

    python rt_loop_helpers.py parent '<LoopConfig fields as JSON>' '<tau0>' '<tau1>'

starts a `LoopProcess`, prints one JSON line ``{"seam": ..., "loop_pid": ...}``, then pets the
heartbeat and sends the command every 10 ms until it is killed.
"""

import json
import sys
import time


class ConstantLaw:
    """
    Return a constant torque; the law mailbox may replace it.

    Law parameters: ``(use, tau0, tau1, ...)``; ``use > 0.5`` sets the torque to (tau0, tau1).
    """

    def __init__(self, torque=(0.02, 0.0)):
        """Start with ``torque``."""
        self.torque = (float(torque[0]), float(torque[1]))
        self.resets = 0
        self.calls = 0

    def reset(self):
        """Count the resets."""
        self.resets += 1

    def set_params(self, values):
        """Take the torque from the law mailbox when its first slot says so."""
        if values[0] > 0.5:
            self.torque = (values[1], values[2])

    def compute(self, t, q0, q1, v0, v1):
        """Return the torque."""
        self.calls += 1
        return self.torque


class FailingLaw:
    """Raise from the ``fail_at``-th call on (1-based); return ``torque`` before."""

    def __init__(self, torque=(0.02, 0.0), fail_at=3, result=None):
        """Configure; ``result`` (if given) is returned instead of raising."""
        self.torque = tuple(torque)
        self.fail_at = fail_at
        self.result = result
        self.calls = 0

    def compute(self, t, q0, q1, v0, v1):
        """Return the torque, then fail."""
        self.calls += 1
        if self.calls >= self.fail_at:
            if self.result is not None:
                return self.result
            raise RuntimeError('law failure (injected)')
        return self.torque


def ring_writer(name, count, stop_slot=0):
    """
    Push records whose every field derives from the sequence number, as fast as possible.

    Field i (i >= 1) of record seq is ``seq * 1000 + i``. Stops after ``count`` records or
    when the seam's control mailbox slot ``stop_slot`` becomes non-zero.
    """
    from fivebar_daq.shm import LoopSeam, RECORD_SIZE
    seam = LoopSeam.attach(name, untrack=False)
    try:
        ring = seam.ring
        control = seam.control
        seq = ring.written
        offsets = tuple(float(i) for i in range(1, RECORD_SIZE))
        while seq < count:
            seq += 1
            base = seq * 1000.0
            ring.push(*[base + i for i in offsets])
            if not seq & 255 and control.read()[1][stop_slot]:
                break
    finally:
        seam.close()


def mailbox_writer(name, count, slots=32):
    """Write ``(k, 2k, 3k, ...)`` into the seam's law mailbox for k = 1..count."""
    from fivebar_daq.shm import LoopSeam
    seam = LoopSeam.attach(name, untrack=False)
    try:
        law = seam.law
        n = law.slots
        for k in range(1, count + 1):
            law.write([k * (i + 1) for i in range(n)])
    finally:
        seam.close()


def parent_main(argv):
    """Run the parent of the SIGKILL test (see the module docstring)."""
    from fivebar_daq.rt_loop import LoopConfig, LoopProcess
    config = LoopConfig(**json.loads(argv[0]))
    tau = (float(argv[1]), float(argv[2]))
    loop = LoopProcess(config)
    loop.start()
    print(json.dumps({'seam': loop.name, 'loop_pid': loop.pid}), flush=True)
    while True:
        loop.heartbeat()
        loop.send_command(*tau)
        time.sleep(0.01)


if __name__ == '__main__':
    if len(sys.argv) >= 2 and sys.argv[1] == 'parent':
        parent_main(sys.argv[2:])
