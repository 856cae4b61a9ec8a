#!/usr/bin/env python3
"""
Benchmark of the controller core and of the offline gain study (prints figures, asserts nothing).

1. Compute time of one control callback, ``FiveBarController.update``, the call
   ``pid_controller_node`` makes per joint state: mean, p50 and p99 in µs over ``--calls``
   calls (``time.perf_counter_ns`` around each call). The samples replay a recorded thesis
   step (angles and velocities of an offline run), so the kinematics work on real postures.
   Cases: position mode with the thesis' law; position mode with the node's default law
   (derivative on measurement, conditional anti-windup); position mode with the minimum-jerk
   approach (IK per sample); force mode with a commanded force, a spring and a wall.
2. Offline gain-study speed: ``--runs`` simulated 20 s thesis steps
   (:func:`fivebar_analysis.offline.simulate_step`), reported as runs per second and
   simulated seconds per wall second, with the share of the wall time spent in the simulated
   rig (``SimulatedHardware`` replaying the run's torques, no controller, no DAQ cycle).

Usage: ``python3 bench/bench_controller.py [--calls N] [--runs N]``.
"""

import argparse
import os
import platform
import sys
import time

import numpy as np

try:
    from fivebar_controller.controller import FiveBarController
except ImportError:  # run from a source checkout without the workspace sourced
    here = os.path.dirname(os.path.abspath(__file__))
    for rel in ('..', '../../fivebar_kinematics', '../../fivebar_dynamics',
                '../../fivebar_parameters', '../../fivebar_analysis', '../../fivebar_daq'):
        sys.path.insert(0, os.path.join(here, rel))
    from fivebar_controller.controller import FiveBarController

from fivebar_controller.haptics import SpringDamper, VirtualWall  # noqa: I100
from fivebar_analysis.offline import simulate_step
from fivebar_controller.params import CONTROLLER_SPEC, node_spec
from fivebar_controller.pid import PidConfig
from fivebar_daq.sim_hardware import SimulatedHardware
from fivebar_kinematics import rig
from fivebar_kinematics.kinematics import FiveBarKinematics


def percentiles(us):
    """Return (mean, p50, p99) of per-call times in µs."""
    return float(np.mean(us)), float(np.percentile(us, 50)), float(np.percentile(us, 99))


def replay(controller, t, q, qd, calls):
    """Return per-call times (µs) of ``calls`` updates cycling through the recorded samples."""
    clock = time.perf_counter_ns
    update = controller.update
    n = t.size
    period = t[1] - t[0]
    out = np.zeros(calls, dtype=np.int64)
    for k in range(calls):
        i = k % n
        stamp = (k // n) * (t[-1] + period) + t[i]
        start = clock()
        update(stamp, q[i], qd[i])
        out[k] = clock() - start
    return out / 1000.0


def controller_cases(kin):
    """Yield (name, controller) for every benchmarked configuration."""
    target = rig.THESIS_STEP_TARGET
    c = FiveBarController(kin, PidConfig.thesis())
    c.set_target_point(target)
    yield 'position, thesis law (error derivative)', c
    c = FiveBarController.from_values(node_spec().validate({}), kin)
    c.set_target_point(target)
    yield 'position, node default (measurement derivative, anti-windup)', c
    slowest = CONTROLLER_SPEC['approach_speed'].min  # (1 mm/s)
    c = FiveBarController(kin, PidConfig.thesis(), approach='min_jerk', approach_speed=slowest)
    c.update(0.0, rig.HOME_ANGLES, (0.0, 0.0))
    c.set_target_point(target)  # a path longer than the benchmark (225 s): IK on every sample
    yield 'position, minimum-jerk approach (IK per sample)', c
    c = FiveBarController(kin, mode='force')
    c.set_force_command((0.5, -0.3))
    c.scene.add(SpringDamper((0.04, 0.12), stiffness=50.0, damping=0.5, name='spring'))
    c.scene.add(VirtualWall((0.0, 1.0), 0.09, stiffness=500.0, damping=1.0, name='wall'))
    yield 'force, command + spring + wall', c


def bench_callbacks(calls):
    """Print the per-callback compute time of every case."""
    kin = FiveBarKinematics()
    rec = simulate_step(PidConfig.thesis(), duration=2.0)
    print(f'FiveBarController.update, {calls} calls per case (replaying a recorded step):')
    print(f'  {"case":62s} {"mean":>8s} {"p50":>8s} {"p99":>8s}  (µs)')
    for name, controller in controller_cases(kin):
        replay(controller, rec.t, rec.q, rec.qd, min(2000, calls))  # warm-up
        mean, p50, p99 = percentiles(replay(controller, rec.t, rec.q, rec.qd, calls))
        print(f'  {name:62s} {mean:8.1f} {p50:8.1f} {p99:8.1f}')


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
    parser.add_argument('--calls', type=int, default=20000)
    parser.add_argument('--runs', type=int, default=3)
    args = parser.parse_args(argv)
    print(f'{platform.python_implementation()} {platform.python_version()} on '
          f'{platform.machine()}, {os.cpu_count()} CPUs, load average '
          f'{", ".join(f"{v:.2f}" for v in os.getloadavg())}')
    bench_callbacks(args.calls)
    bench_study(args.runs)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
