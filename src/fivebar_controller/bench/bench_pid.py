#!/usr/bin/env python3
"""
Benchmark of the PID core: compute time per call of ``JointPid.update`` and ``update_into``.

Prints figures, asserts nothing. Each configuration runs ``--calls`` (default 100 000) steps of
a two-joint controller on a synthetic 200 Hz sequence of measurements, once through
``update`` (arrays in, a ``PidOutput`` out) and once through ``update_into`` (plain floats in,
written into a preallocated object: the control loop's entry), and prints the mean, p50, p99
and max of the per-call time in µs (``time.perf_counter_ns`` around each call, so a call's
figure includes about 0.1 µs of timer overhead). Configurations: the thesis' law; derivative
on measurement with a measured velocity, a derivative filter and back-calculation anti-windup
(the most work per call); differenced measurement with conditional anti-windup.

Usage: ``python3 bench/bench_pid.py [--calls N]``.
"""

import argparse
import datetime
import os
import platform
import sys
import time

import numpy as np

try:
    from fivebar_controller.pid import JointPid, PidConfig
except ImportError:  # run from a source checkout without the workspace sourced
    here = os.path.dirname(os.path.abspath(__file__))
    for rel in ('..', '../../fivebar_kinematics', '../../fivebar_parameters'):
        sys.path.insert(0, os.path.join(here, rel))
    from fivebar_controller.pid import JointPid, PidConfig

from fivebar_kinematics import rig  # noqa: I100 (imported after the path fallback above)


class _Out:
    """Where ``update_into`` writes."""


def _sequence(calls):
    rng = np.random.default_rng(0)
    measured = np.cumsum(rng.normal(0.0, 0.01, size=(calls, 2)), axis=0) + rig.INITIAL_ANGLE
    return measured, rng.normal(0.0, 1.0, size=(calls, 2))


def time_updates(config, calls, with_velocity):
    """Return per-call times (µs) of ``calls`` updates on a synthetic measurement sequence."""
    pid = JointPid(config)
    dt = 1.0 / rig.RATE_HZ
    desired = np.array([2.72, 0.42])
    measured, velocity = _sequence(calls)
    times = np.zeros(calls, dtype=np.int64)
    clock = time.perf_counter_ns
    update = pid.update
    for k in range(calls):
        m = measured[k]
        v = velocity[k] if with_velocity else None
        t = k * dt
        start = clock()
        update(desired, m, t, measured_velocity=v)
        times[k] = clock() - start
    return times / 1000.0


def time_updates_into(config, calls, with_velocity):
    """Return per-call times (µs) of ``calls`` ``update_into`` steps on the same sequence."""
    pid = JointPid(config)
    dt = 1.0 / rig.RATE_HZ
    measured, velocity = _sequence(calls)
    measured, velocity = measured.tolist(), velocity.tolist()
    out = _Out()
    times = np.zeros(calls, dtype=np.int64)
    clock = time.perf_counter_ns
    update_into = pid.update_into
    for k in range(calls):
        m1, m2 = measured[k]
        v1, v2 = velocity[k] if with_velocity else (None, None)
        t = k * dt
        start = clock()
        update_into(out, 2.72, 0.42, m1, m2, t, v1, v2)
        times[k] = clock() - start
    return times / 1000.0


def main(argv=None):
    """Run the benchmark and print the figures."""
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument('--calls', type=int, default=100_000)
    args = parser.parse_args(argv)
    cases = [
        ('thesis (error derivative, no filter, no anti-windup)', PidConfig.thesis(), False),
        ('measurement derivative + velocity + filter 5 ms + back-calc.',
         PidConfig(derivative_on='measurement', derivative_filter_tau=0.005,
                   anti_windup='back_calculation'), True),
        ('measurement derivative (differenced) + conditional anti-windup',
         PidConfig(derivative_on='measurement', anti_windup='conditional'), False),
    ]
    print(f'{datetime.datetime.now().isoformat(timespec="seconds")}: JointPid, 2 joints, '
          f'{args.calls} calls per case and entry; python {platform.python_version()}, numpy '
          f'{np.__version__}, {platform.machine()}, load average '
          f'{", ".join(f"{v:.2f}" for v in os.getloadavg())}')
    print(f'{"case":66s} {"entry":11s} {"mean":>6s} {"p50":>6s} {"p99":>6s} {"max":>7s} (µs)')
    for name, config, with_velocity in cases:
        for entry, run in (('update', time_updates), ('update_into', time_updates_into)):
            run(config, min(args.calls, 2000), with_velocity)  # warm-up
            times = run(config, args.calls, with_velocity)
            print(f'{name:66s} {entry:11s} {times.mean():6.2f} '
                  f'{np.percentile(times, 50):6.2f} {np.percentile(times, 99):6.2f} '
                  f'{times.max():7.1f}')


if __name__ == '__main__':
    main()
