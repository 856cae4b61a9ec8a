#!/usr/bin/env python3
"""
Benchmark of the in-loop law (prints figures, asserts nothing): ControllerLaw.compute per cycle.

What the DAQ's loop process calls every cycle with the law in the loop
(:class:`fivebar_controller.loop_law.ControllerLaw`, built from the node's default values and
activated through an encoded mailbox as the node does). p50, p99 and max in µs over
``--cycles`` calls per case (default 100 000; ``time.perf_counter_ns`` around each call, about
0.1 µs of it is the timer), garbage collector on and frozen after setup as in the loop
process. Samples: a synthetic approach of the thesis step (1 ms apart). Cases: position mode
(the node's default law, the thesis step as a Cartesian target), position mode with the
minimum-jerk approach (IK per cycle), force mode with a wall in contact, a commanded force
and the friction feed-forward, position mode paced at 1 kHz (``--paced`` s: one call
per millisecond, as in the loop process, where cold caches make each call slower), and the
mailbox decode of a settings change (``set_params``, called by the loop only when the node
writes the mailbox). Goal (issue #10): law p99 <= 30 µs.

Prints the date, the machine, the load average before and after, and the wall time.
Usage: ``python3 bench/bench_loop_law.py [--cycles N]``.
"""

import argparse
import datetime
import gc
import math
import os
import platform
import time

import numpy as np

from fivebar_controller import loop_law as L
from fivebar_controller.params import node_spec
from fivebar_kinematics.kinematics import FiveBarKinematics
from fivebar_kinematics.rig import HOME_ANGLES, THESIS_STEP_TARGET

KIN = FiveBarKinematics()
PERIOD = 1e-3


def load():
    """Return the load average as text."""
    return ', '.join(f'{v:.2f}' for v in os.getloadavg())


def samples(n, goal):
    """Return n (t, q1, q2, v1, v2) samples approaching ``goal`` (rad) from home, 1 ms apart."""
    out = []
    for k in range(n):
        s = 1.0 - math.exp(-(k % 5000) * PERIOD / 0.5)
        w = 2e-3 * math.sin(37.0 * k * PERIOD)
        out.append((100.0 + k * PERIOD, HOME_ANGLES[0] + s * (goal[0] - HOME_ANGLES[0]) + w,
                    HOME_ANGLES[1] + s * (goal[1] - HOME_ANGLES[1]) - w, 0.1 - w, -0.1 + w))
    return out


def make(values, first, target=THESIS_STEP_TARGET, force=(0.0, 0.0)):
    """
    Return (law, params, slots): an active law of ``values`` with a Cartesian target.

    ``first``: a sample the law sees before the target (a min_jerk path starts from it).
    """
    slots = L.law_slots(values)
    law = L.ControllerLaw(**L.law_kwargs(values))
    params = L.LawParams(epoch=1, active=True, settings=L.runtime_settings(values),
                         settings_version=1, target_seq=0, target_kind=L.TARGET_NONE,
                         target_joints=tuple(float(v) for v in
                                             KIN.solve_inverse(target).motor_angles),
                         target_point=target, force=force)
    for p in (params, params.replace(target_seq=1, target_kind=L.TARGET_POINT)):
        mailbox = L.encode_params(p)
        law.set_params(tuple(mailbox + [0.0] * (slots - len(mailbox))))
        law.compute(*first)
    assert law.param_errors == 0, law.param_error
    return law, p, slots


def time_compute(law, data, period=0.0):
    """
    Return per-call times (µs) of ``law.compute`` over the samples.

    ``period`` (s) > 0: one call per period on absolute deadlines (sleep, then spin the last
    200 µs), as the loop process calls it: caches and branch predictors cool down between
    calls, so this is the figure to compare with the loop's own ``law_compute_*_us``.
    """
    clock = time.perf_counter_ns
    compute = law.compute
    out = np.zeros(len(data), dtype=np.int64)
    gc.collect()
    gc.freeze()
    deadline = time.monotonic()
    for i, (t, q1, q2, v1, v2) in enumerate(data):
        if period:
            deadline += period
            remaining = deadline - 200e-6 - time.monotonic()
            if remaining > 0.0:
                time.sleep(remaining)
            while time.monotonic() < deadline:
                pass
        start = clock()
        compute(t, q1, q2, v1, v2)
        out[i] = clock() - start
    gc.unfreeze()
    return out * 1e-3


def time_set_params(law, params, slots, n):
    """Return per-call times (µs) of set_params for a settings change (gain), n times."""
    clock = time.perf_counter_ns
    out = np.zeros(n, dtype=np.int64)
    settings = dict(params.settings)
    for i in range(n):
        settings['kp'] = 0.05 + 1e-4 * (i % 2)
        mailbox = L.encode_params(params.replace(settings=settings, settings_version=2 + i))
        mailbox = tuple(mailbox + [0.0] * (slots - len(mailbox)))
        start = clock()
        law.set_params(mailbox)
        out[i] = clock() - start
    return out * 1e-3


def row(name, us):
    """Print one case: p50, p99, max (µs)."""
    print(f'{name:<44} {np.percentile(us, 50):8.2f} {np.percentile(us, 99):8.2f} '
          f'{np.max(us):9.1f}   ({len(us)} calls)')


def main():
    """Run the cases and print the figures."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[1])
    parser.add_argument('--cycles', type=int, default=100_000)
    parser.add_argument('--paced', type=float, default=10.0,
                        help='seconds of the paced 1 kHz case (0: skip)')
    args = parser.parse_args()
    start = time.monotonic()
    print(f'bench_loop_law: {datetime.datetime.now().isoformat(timespec="seconds")}, '
          f'{platform.node()}, {platform.python_implementation()} '
          f'{platform.python_version()}, {os.cpu_count()} CPUs, load before {load()}')
    print(f'{"case":<44} {"p50 µs":>8} {"p99 µs":>8} {"max µs":>9}')
    base = node_spec('position', True).defaults()
    goal = KIN.inverse(THESIS_STEP_TARGET)
    data = samples(args.cycles, goal)
    law, params, slots = make(base, data[0])
    row('position, thesis step (node defaults)', time_compute(law, data))
    law, _, _ = make({**base, 'approach': 'min_jerk', 'approach_speed': 0.01}, data[0])
    row('position, min_jerk approach (IK per cycle)', time_compute(law, data))
    wall = {**base, 'mode': 'force', 'wall.enabled': True, 'wall.offset': 0.15,
            'wall.stiffness': 50.0, 'compensation.friction': 0.2, 'control_rate_hz': 1000.0,
            'passivity.delay_samples': 0}
    law, _, _ = make(wall, data[0], force=(0.05, -0.2))
    row('force, wall + force + friction feed-forward', time_compute(law, data))
    if args.paced > 0:
        law, _, _ = make(base, data[0])
        paced = data[:int(args.paced / PERIOD)]
        row('position, paced at 1 kHz (sleep + 200 µs spin)',
            time_compute(law, paced, PERIOD))
    law, params, slots = make(base, data[0])
    row(f'set_params: a gain change ({slots} slots)',
        time_set_params(law, params, slots, max(100, args.cycles // 100)))
    print(f'load after {load()}, wall time {time.monotonic() - start:.1f} s')


if __name__ == '__main__':
    main()
