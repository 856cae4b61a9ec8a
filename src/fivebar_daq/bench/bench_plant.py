#!/usr/bin/env python3
"""
Benchmark of the headless five-bar plant (prints figures, asserts nothing).

For substep rates of 2 kHz and the default (`PlantParams.substep_hz`), and two motions:

* ``step``: the thesis' gain-study step (90°/90° → 155.86°/24.14°) under a PD torque updated
  at 200 Hz, i.e. the plant moving, sliding, then sticking;
* ``coast``: frictionless free motion (every substep takes the full dynamics path);

prints simulated seconds per wall second (goal: >= 50× real time at 2 kHz) and the cost of one
substep in µs (best of ``--repeat`` runs). Also the cost of one 200 Hz I/O period of
`SimulatedHardware` (write + read).

With ``--study`` it also prints the qualitative gain-study table of the package README: the
thesis' PID loop (App. C, 200 Hz, encoders quantized, ±9.5 V clamp) on the default plant, over
the thesis step, for the gains of chapter 3, with the torque acting 0 and 1 periods after its
reading.

Usage: ``python3 bench/bench_plant.py [--seconds S] [--repeat N] [--study]``.
"""

import argparse
import math
import os
import platform
import sys
import time

import numpy as np

try:
    from fivebar_dynamics.plant import FiveBarPlant, PlantParams
    from fivebar_daq.sim_hardware import SimulatedHardware
except ImportError:  # run from a source checkout without the workspace sourced
    here = os.path.dirname(os.path.abspath(__file__))
    for package in ('fivebar_daq', 'fivebar_dynamics', 'fivebar_kinematics',
                    'fivebar_parameters'):
        sys.path.insert(0, os.path.join(here, '..', '..', package))
    from fivebar_dynamics.plant import FiveBarPlant, PlantParams
    from fivebar_daq.sim_hardware import SimulatedHardware
from fivebar_kinematics import rig

TARGET = (math.radians(155.86), math.radians(24.14))


def run_step(plant, seconds):
    """Drive the thesis step with a 200 Hz PD torque (clamped) for ``seconds``."""
    dt = 1.0 / rig.RATE_HZ
    limit = rig.TORQUE_LIMIT
    for _ in range(int(round(seconds * rig.RATE_HZ))):
        s = plant.state
        tau = [min(max(0.06 * (t - q) - 0.005 * v, -limit), limit)
               for t, q, v in zip(TARGET, s.q, s.qd)]
        plant.set_torque(tau)
        plant.advance(dt)


def run_coast(plant, seconds):
    """Let the frictionless mechanism coast for ``seconds``."""
    plant.reset(rig.HOME_ANGLES, (0.6, -0.4))
    plant.advance(seconds)


def best_wall(fn, repeat):
    """Return the best wall time (s) of ``repeat`` calls of ``fn()``."""
    best = math.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


STUDY = [('Kp', 0.01, 0.0, 0.005), ('Kp', 0.03, 0.0, 0.005), ('Kp', 0.05, 0.0, 0.005),
         ('Kp', 0.1, 0.0, 0.005), ('Kd', 0.06, 0.04, 0.0), ('Kd', 0.06, 0.04, 0.005),
         ('Kd', 0.06, 0.04, 0.016), ('Ki', 0.06, 0.0, 0.005), ('Ki', 0.06, 0.002, 0.005),
         ('Ki', 0.06, 0.01, 0.005),
         ('thesis', rig.THESIS_KP, rig.THESIS_KI, rig.THESIS_KD)]


def pid_step(kp, ki, kd, delay, duration=rig.RUN_DURATION):
    """Run the thesis' PID loop over the thesis step; return t, q, applied torque, target, kin."""
    plant = FiveBarPlant()
    target = plant.kinematics.inverse(np.array(rig.THESIS_STEP_TARGET))
    dt = 1.0 / rig.RATE_HZ
    res = rig.ENCODER_RESOLUTION
    home = np.array(rig.HOME_ANGLES)
    err = target - home
    prev = err.copy()
    integral = np.zeros(2)
    pending = [np.zeros(2)] * delay
    n = int(round(duration * rig.RATE_HZ))
    qs = np.empty((n, 2))
    taus = np.empty((n, 2))
    for k in range(n):
        integral += err * dt
        tau = kp * err + ki * integral + kd * (err - prev) / dt
        pending.append(np.clip(tau, -rig.TORQUE_LIMIT, rig.TORQUE_LIMIT))
        taus[k] = pending.pop(0)
        plant.set_torque(taus[k])
        plant.advance(dt)
        qs[k] = plant.state.q
        reading = home + np.floor((qs[k] - home) / res + 0.5) * res
        prev = err
        err = target - reading
    return np.arange(1, n + 1) * dt, qs, taus, target, plant.kinematics


def study_table():
    """Print the gain-study metrics for I/O delays of 0 and 1 period."""
    print('\nGain study (thesis PID loop, default plant; metrics per run, worst joint):')
    print('  overshoot and 2 % band relative to the 65.86° step; swings = crossings of the band;')
    print('  t<0.5mm: time after which the end-effector error stays below 0.5 mm')
    head = (f'{"delay":>5} {"sweep":>6} {"Kp":>5} {"Ki":>6} {"Kd":>6} {"overshoot":>9} '
            f'{"settle 2%":>9} {"e_ss deg":>8} {"e_ss mm":>7} {"t<0.5mm":>7} {"swings":>6} '
            f'{"v_max":>6} {"t_sat":>5}')
    print(head)
    for delay in (0, 1):
        for sweep, kp, ki, kd in STUDY:
            t, q, tau, target, kin = pid_step(kp, ki, kd, delay)
            step = target - np.array(rig.HOME_ANGLES)
            rel = (target - q) / np.abs(step) * np.sign(step)
            overshoot = max(0.0, float(np.max(-rel))) * 100
            outside = np.nonzero(np.any(np.abs(rel) > 0.02, axis=1))[0]
            settle = ('never' if outside.size and outside[-1] == len(t) - 1
                      else f'{t[outside[-1]] if outside.size else 0.0:.2f} s')
            ee = np.hypot(*(kin.forward(q) - kin.forward(target)).T)
            bad = np.nonzero(ee >= 0.5e-3)[0]
            t05 = ('never' if bad.size and bad[-1] == len(t) - 1
                   else f'{t[bad[-1]] if bad.size else 0.0:.2f}')
            outer = rel[np.any(np.abs(rel) > 0.02, axis=1)]
            swings = int(np.max(np.sum(np.abs(np.diff(np.sign(outer), axis=0)) > 0, axis=0)))
            vmax = float(np.abs(np.diff(q, axis=0)).max() * rig.RATE_HZ)
            t_sat = float(np.sum(np.any(np.abs(tau) >= rig.TORQUE_LIMIT * (1 - 1e-9), axis=1))
                          / rig.RATE_HZ)
            e_deg = float(np.degrees(np.abs(target - q[-1])).max())
            print(f'{delay:>5} {sweep:>6} {kp:>5g} {ki:>6g} {kd:>6g} {overshoot:8.1f}% '
                  f'{settle:>9} {e_deg:8.3f} {ee[-1] * 1e3:7.3f} {t05:>7} {swings:>6} '
                  f'{vmax:6.1f} {t_sat:5.2f}')


def main(argv=None):
    """Print the benchmark figures."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[1])
    parser.add_argument('--seconds', type=float, default=5.0,
                        help='simulated seconds per run (default 5)')
    parser.add_argument('--repeat', type=int, default=3, help='runs per figure, best kept')
    parser.add_argument('--study', action='store_true',
                        help='also print the qualitative gain-study table (about 30 s)')
    args = parser.parse_args(argv)
    print(f'python {platform.python_version()} on {platform.machine()}, '
          f'{os.cpu_count()} CPUs; {args.seconds:g} s simulated per run, best of {args.repeat}')
    default_hz = PlantParams().substep_hz
    rates = sorted({2000.0, default_hz})
    print(f'{"substep":>9} {"motion":>6} {"sim s / wall s":>15} {"µs / substep":>13}')
    for hz in rates:
        for name in ('step', 'coast'):
            if name == 'step':
                plant = FiveBarPlant(PlantParams(substep_hz=hz))

                def fn():
                    plant.reset()
                    run_step(plant, args.seconds)
            else:
                plant = FiveBarPlant(PlantParams(substep_hz=hz, viscous_friction=0.0,
                                                 coulomb_friction=0.0, static_friction=0.0))

                def fn():
                    run_coast(plant, args.seconds)
            wall = best_wall(fn, args.repeat)
            label = f'{hz / 1000:g} kHz' + (' (default)' if hz == default_hz else '')
            print(f'{label:>9} {name:>6} {args.seconds / wall:15.1f} '
                  f'{wall / (args.seconds * hz) * 1e6:13.2f}')
    hw = SimulatedHardware()
    hw.configure()
    hw.start()
    hw.set_enable(True)
    periods = int(round(args.seconds * rig.RATE_HZ))

    def io():
        for _ in range(periods):
            hw.write_torques((0.001, -0.001))
            hw.read_positions()
    wall = best_wall(io, args.repeat)
    hw.close()
    print(f'SimulatedHardware at {rig.RATE_HZ:g} Hz (default substeps): '
          f'{wall / periods * 1e6:.0f} µs per I/O period '
          f'({1e6 / rig.RATE_HZ:.0f} µs available), {args.seconds / wall:.1f}× real time')
    if args.study:
        study_table()


if __name__ == '__main__':
    main()
