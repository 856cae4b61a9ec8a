#!/usr/bin/env python3
"""
Benchmark of the PID core: compute time of ``JointPid.update`` per call (prints, asserts nothing).

Each configuration runs ``--calls`` (default 100 000) updates of a two-joint controller on a
synthetic 200 Hz sequence of measurements and prints the mean, p50 and p99 of the per-call
time in µs (``time.perf_counter_ns`` around each call, so a call's figure includes about 0.1 µs
of timer overhead). Configurations: the thesis' law; derivative on measurement with a measured
velocity, a derivative filter and back-calculation anti-windup (the most work per call).

Usage: ``python3 bench/bench_pid.py [--calls N]``.
"""

import argparse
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


def time_updates(config, calls, with_velocity):
    """Return per-call times (µs) of ``calls`` updates on a synthetic measurement sequence."""
    pid = JointPid(config)
    rng = np.random.default_rng(0)
    dt = 1.0 / rig.RATE_HZ
    desired = np.array([2.72, 0.42])
    measured = np.cumsum(rng.normal(0.0, 0.01, size=(calls, 2)), axis=0) + rig.INITIAL_ANGLE
    velocity = rng.normal(0.0, 1.0, size=(calls, 2))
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


def main(argv=None):
    """Run the benchmark and print the figures."""
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument('--calls', type=int, default=100_000)
    args = parser.parse_args(argv)
    cases = [
        ('thesis (error derivative, no filter, no anti-windup)', PidConfig.thesis(), False),
        ('measurement derivative + velocity + filter 5 ms + back-calculation',
         PidConfig(derivative_on='measurement', derivative_filter_tau=0.005,
                   anti_windup='back_calculation'), True),
        ('measurement derivative (differenced) + conditional anti-windup',
         PidConfig(derivative_on='measurement', anti_windup='conditional'), False),
    ]
    print(f'JointPid.update, 2 joints, {args.calls} calls per case; python '
          f'{platform.python_version()}, numpy {np.__version__}, {platform.machine()}')
    print(f'{"case":70s} {"mean µs":>8s} {"p50 µs":>8s} {"p99 µs":>8s}')
    for name, config, with_velocity in cases:
        time_updates(config, min(args.calls, 2000), with_velocity)  # warm-up
        times = time_updates(config, args.calls, with_velocity)
        print(f'{name:70s} {times.mean():8.2f} {np.percentile(times, 50):8.2f} '
              f'{np.percentile(times, 99):8.2f}')


if __name__ == '__main__':
    main()
