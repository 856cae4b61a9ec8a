#!/usr/bin/env python3
"""
Benchmark of the controller core and of the offline gain study (prints figures, asserts nothing).

1. Compute time of one control cycle of :class:`FiveBarController`: ``update_into`` (the
   allocation-free entry of the in-loop law: plain floats in, a preallocated
   :class:`~fivebar_controller.controller.StepBuffer` out) and ``update`` (arrays in, a fresh
   ``ControlStep`` out, what ``pid_controller_node`` calls per joint-state message). p50, p99
   and max in µs over ``--calls`` cycles per case (default 100 000; ``time.perf_counter_ns``
   around each call, about 0.1 µs of it is the timer), with the garbage collector on as in a
   node. The samples replay a recorded thesis step (angles and velocities of an offline run,
   cycled) with stamps 1 ms apart (a 1 kHz loop), so the kinematics work on real postures
   and a slow minimum-jerk path stays active over the whole run. Cases: position mode with the
   node's default law (derivative on measurement, conditional anti-windup) and with the
   thesis' exact law (``config/thesis_exact.yaml``), both a step to the thesis target;
   position mode with the minimum-jerk approach (IK per sample); force mode with the node's
   default scene (every effect off) plus the wall at its default stiffness moved so the
   replayed step runs into it (in contact most of the run), and force mode with every
   effect on, a commanded force and the friction feed-forward.
2. Offline gain-study speed: ``--runs`` simulated 20 s thesis steps
   (:func:`fivebar_analysis.offline.simulate_step`), reported as runs per second and
   simulated seconds per wall second, with the share of the wall time spent in the simulated
   rig (``SimulatedHardware`` replaying the run's torques, no controller, no DAQ cycle);
   ``--runs 0`` skips it.

Every run prints the date, the machine, the load average before and after, and the wall time
of each case. Usage: ``python3 bench/bench_controller.py [--calls N] [--runs N]``.
"""

import argparse
import datetime
import os
import platform
import sys
import time

import numpy as np
import yaml

try:
    from fivebar_controller.controller import FiveBarController
except ImportError:  # run from a source checkout without the workspace sourced
    here = os.path.dirname(os.path.abspath(__file__))
    for rel in ('..', '../../fivebar_kinematics', '../../fivebar_dynamics',
                '../../fivebar_parameters', '../../fivebar_analysis', '../../fivebar_daq'):
        sys.path.insert(0, os.path.join(here, rel))
    from fivebar_controller.controller import FiveBarController

from fivebar_analysis.offline import simulate_step  # noqa: I100
from fivebar_controller import controller as controller_module
from fivebar_controller.haptic_setup import HapticSetup
from fivebar_controller.params import CONTROLLER_SPEC, node_spec
from fivebar_controller.pid import PidConfig
from fivebar_daq.sim_hardware import SimulatedHardware
from fivebar_kinematics import rig
from fivebar_kinematics.kinematics import FiveBarKinematics

HERE = os.path.dirname(os.path.abspath(__file__))
THESIS_EXACT = os.path.join(HERE, '..', 'config', 'thesis_exact.yaml')
#: Stamp spacing of the replay (s): a 1 kHz loop.
PERIOD = 1e-3


def load():
    """Return the load average as text."""
    return ', '.join(f'{v:.2f}' for v in os.getloadavg())


def stats(us):
    """Return (p50, p99, max) of per-call times in µs."""
    return (float(np.percentile(us, 50)), float(np.percentile(us, 99)), float(np.max(us)))


def replay_into(controller, q, qd, calls):
    """Return per-call times (µs) of ``calls`` ``update_into`` cycles over the samples."""
    clock = time.perf_counter_ns
    step = controller_module.StepBuffer()
    update_into = controller.update_into
    n = len(q)
    out = np.zeros(calls, dtype=np.int64)
    for k in range(calls):
        q1, q2 = q[k % n]
        v1, v2 = qd[k % n]
        stamp = k * PERIOD
        start = clock()
        update_into(step, stamp, q1, q2, v1, v2)
        out[k] = clock() - start
    return out / 1000.0


def replay(controller, q, qd, calls):
    """Return per-call times (µs) of ``calls`` ``update`` cycles over the samples (arrays)."""
    clock = time.perf_counter_ns
    update = controller.update
    n = q.shape[0]
    out = np.zeros(calls, dtype=np.int64)
    for k in range(calls):
        i = k % n
        stamp = k * PERIOD
        start = clock()
        update(stamp, q[i], qd[i])
        out[k] = clock() - start
    return out / 1000.0


def _position(kin, overrides, target=rig.THESIS_STEP_TARGET, home=True):
    c = FiveBarController.from_values(node_spec().validate(overrides), kin)
    if home:
        c.update(-PERIOD, np.array(rig.HOME_ANGLES), np.zeros(2))
    ok, why = c.set_target_point(target)
    assert ok, why
    return c


def _force(kin, changes):
    c = FiveBarController.from_values(node_spec('force').validate({}), kin)
    setup = HapticSetup(kin)
    setup.apply(c, changes)
    return c


def controller_cases(kin):
    """Yield (name, factory) for every benchmarked configuration (a fresh controller each)."""
    with open(THESIS_EXACT, encoding='utf-8') as stream:
        thesis = yaml.safe_load(stream)['/**']['ros__parameters']
    slowest = CONTROLLER_SPEC['approach_speed'].min  # 1 mm/s: a 225 s path, IK every sample
    yield 'position, node default law, step', lambda: _position(kin, {})
    yield 'position, thesis exact law, step', lambda: _position(kin, thesis)
    yield 'position, node default law, min_jerk', lambda: _position(
        kin, {'approach': 'min_jerk', 'approach_speed': slowest})
    # The replayed step goes from y = 0.193 m down to 0.073 m: a wall at y = 0.17 m with
    # normal +y (free space above) is in contact for most of the run.
    yield 'force, default scene + wall in contact', lambda: _force(
        kin, {'wall.enabled': True, 'wall.offset': 0.17})
    every = {'wall.enabled': True, 'wall.offset': 0.17, 'spring.enabled': True,
             'boundary.enabled': True, 'viscous.damping': 0.001,
             'compensation.friction': 0.1, 'wall.stiffness': 5.0}

    def everything():
        c = _force(kin, every)
        c.set_force_command_timeout(10.0)  # the command stays for the whole 2 s replay
        c.set_force_command((0.2, -0.1))
        return c
    yield 'force, all effects + command + friction ff', everything


def bench_callbacks(calls):
    """Print the per-cycle compute time of every case."""
    kin = FiveBarKinematics()
    rec = simulate_step(PidConfig.thesis(), duration=2.0)
    q, qd = rec.q, rec.qd
    ql, qdl = q.tolist(), qd.tolist()
    has_into = hasattr(FiveBarController, 'update_into')
    print(f'FiveBarController per cycle, {calls} cycles per case and entry, replaying a '
          f'recorded step ({q.shape[0]} samples, stamps {PERIOD * 1e3:g} ms apart), gc on')
    print(f'  {"case":44s} {"entry":12s} {"p50":>7s} {"p99":>7s} {"max":>8s} {"run":>6s}'
          '  (µs; run: s)')
    for name, factory in controller_cases(kin):
        entries = ((('update_into', lambda c: replay_into(c, ql, qdl, calls)),) if has_into
                   else ()) + (('update', lambda c: replay(c, q, qd, calls)),)
        for entry, run in entries:
            controller = factory()
            if entry == 'update_into':
                replay_into(controller, ql, qdl, min(2000, calls))  # warm-up
            else:
                replay(controller, q, qd, min(2000, calls))
            controller = factory()
            start = time.perf_counter()
            p50, p99, peak = stats(run(controller))
            wall = time.perf_counter() - start
            print(f'  {name:44s} {entry:12s} {p50:7.1f} {p99:7.1f} {peak:8.1f} {wall:6.1f}')
    if not has_into:
        print('  (no update_into in this version)')


def bench_study(runs):
    """Print the offline simulation speed and the plant's share of it."""
    walls = []
    simulated = 0.0
    for _ in range(runs):
        start = time.perf_counter()
        run = simulate_step(PidConfig.thesis(), duration=rig.RUN_DURATION)
        walls.append(time.perf_counter() - start)
        simulated += run.duration
    wall = sum(walls)
    periods = run.t.size
    hw = SimulatedHardware()
    hw.configure()
    hw.start()
    hw.set_enable(True)
    torques = run.applied
    start = time.perf_counter()
    for k in range(periods):
        hw.read_positions()
        hw.write_torques(torques[min(k + 1, periods - 1)])
    plant = time.perf_counter() - start
    hw.close()
    per_run = float(np.mean(walls))
    print(f'\noffline gain study: {runs} runs of {rig.RUN_DURATION:g} s at {rig.RATE_HZ:g} Hz '
          f'(thesis gains, default plant, substep {hw.plant.params.substep_hz:g} Hz)')
    print(f'  {runs / wall:.2f} runs/s, {simulated / wall:.1f} simulated s per wall s '
          f'(per run: mean {per_run:.2f} s, min {np.min(walls):.2f} s)')
    print(f'  of a run: the simulated rig alone (SimulatedHardware replaying the run\'s '
          f'torques, {periods} periods) {plant:.2f} s = {100.0 * plant / per_run:.0f} %; the '
          f'rest is the DAQ cycle (IoCore), the controller and the recording')


def main(argv=None):
    """Run the benchmarks and print the figures."""
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument('--calls', type=int, default=100_000)
    parser.add_argument('--runs', type=int, default=3)
    args = parser.parse_args(argv)
    started = time.perf_counter()
    print(f'{datetime.datetime.now().isoformat(timespec="seconds")}; '
          f'{platform.python_implementation()} {platform.python_version()}, numpy '
          f'{np.__version__}, {platform.machine()}, {os.cpu_count()} CPUs; load average '
          f'{load()} (1, 5, 15 min)')
    bench_callbacks(args.calls)
    if args.runs > 0:
        bench_study(args.runs)
    print(f'\ntook {time.perf_counter() - started:.0f} s; load average now {load()}')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
