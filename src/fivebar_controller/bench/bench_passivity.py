#!/usr/bin/env python3
"""
Benchmark of issue #14: the stiffest stable wall with the passivity layer off and on.

For each loop rate (200 Hz, 1 kHz), delay (0: the in-loop law of haptic_loop_node, which reads,
computes and writes in one cycle; 1: a full period, the command answering the previous sample)
and layer setting, the largest wall stiffness that is stable for every hand of
``fivebar_analysis.haptic_sim.hand_set()`` (lock-step simulation: plant + hand + encoder counts +
the DAQ's filtered velocity + the controller core; stable = no sustained oscillation, the
actuators put out no more energy than they took in (within the stated tolerance), the rendered
force within 5 % of K·d at rest), searched per hand (geometric scan x``--factor``, then
bisection to ``--tol``). Then the penetration of a 1 N push at 1 kHz on the stiffest default
wall the layer accepts, and the figure data (``--figure``: force vs penetration and the energy
flow of a hard wall, layer off and on, docs/figures/passivity_*.png).

Prints the date, the run length (simulated seconds per run, wall-clock of the whole bench) and
the load average, then a Markdown table. Run in a sourced shell:

    python src/fivebar_controller/bench/bench_passivity.py [--quick] [--figure DIR]
"""

import argparse
import datetime
import math
import os
import sys
import time

from fivebar_analysis import haptic_sim as hs
from fivebar_dynamics.hand import Hand


def search(hand, rate, layer, delay, args):
    """Return (largest stable K, first unstable K, the unstable run) for one hand."""
    wall = hs.HandWall(duration=args.duration)
    lo, hi, runs = hs.largest_stable(hand, rate, layer, k_min=args.k_min, k_max=args.k_max,
                                     factor=args.factor, rel_tol=args.tol, wall=wall,
                                     delay_samples=delay)
    bad = [r for r in runs if not r.stable and r.stiffness == hi]
    return lo, hi, (bad[0] if bad else None)


def figure(directory, duration):
    """Write docs/figures/passivity_*.png: a 1000 N/m wall at 1 kHz, layer off and on."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    hand = Hand(mass=0.05, push=0.5)
    wall = hs.HandWall(duration=duration)
    runs = {layer: hs.run_contact(hand, 1000.0, 1000.0, layer, wall=wall, delay_samples=1)
            for layer in (False, True)}
    os.makedirs(directory, exist_ok=True)
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for layer, run in runs.items():
        label = f'layer {"on" if layer else "off"}: {"stable" if run.stable else "unstable"}'
        axes[0].plot(run.penetration * 1e3, run.force, lw=0.8, label=label)
    axes[0].plot([0, 2], [0, 2.0], 'k--', lw=0.8, label='K·d (1000 N/m)')
    axes[0].set_xlabel('penetration (mm)')
    axes[0].set_ylabel('rendered force (N)')
    axes[0].set_xlim(-0.5, 2.5)
    axes[0].set_title(f'{hand.name}, 1 kHz, one period of delay')
    axes[0].legend(fontsize=8)
    for layer, run in runs.items():
        tag = 'on' if layer else 'off'
        axes[1].plot(run.time, run.actuator_work * 1e3, lw=0.8,
                     label=f'layer {tag}: actuator work (out of the device)')
        if layer:
            axes[1].plot(run.time, -run.energy * 1e3, lw=0.8, ls=':',
                         label='layer on: −observed energy (PO)')
    axes[1].axhline(0.0, color='k', lw=0.5)
    axes[1].set_xlabel('time (s)')
    axes[1].set_ylabel('energy (mJ)')
    axes[1].set_title('energy flow at the device port')
    axes[1].legend(fontsize=8)
    fig.tight_layout()
    path = os.path.join(directory, 'passivity_wall_1khz.png')
    fig.savefig(path, dpi=110)
    print(f'figure: {path}', flush=True)
    for layer, run in runs.items():
        print(f'  {hs.summary(run)}', flush=True)


def main(argv=None):
    """Run the benchmark; print the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--duration', type=float, default=1.5, help='simulated s per run')
    parser.add_argument('--k-min', type=float, default=20.0)
    parser.add_argument('--k-max', type=float, default=5000.0)
    parser.add_argument('--factor', type=float, default=2.0)
    parser.add_argument('--tol', type=float, default=0.1)
    parser.add_argument('--rates', default='200,1000')
    parser.add_argument('--delays', default='0,1')
    parser.add_argument('--quick', action='store_true', help='two hands only')
    parser.add_argument('--figure', default='', help='directory for the figure')
    args = parser.parse_args(argv)
    start = time.monotonic()
    print(f'bench_passivity {datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} '
          f'UTC, {args.duration:g} s simulated per run, load {os.getloadavg()[0]:.1f} '
          f'(1 min), {os.cpu_count()} CPUs', flush=True)
    if args.figure:
        figure(args.figure, args.duration)
    hands = hs.hand_set()
    if args.quick:
        hands = [hands[0], hands[-1]]
    rows = []
    for rate in [float(r) for r in args.rates.split(',')]:
        for delay in [int(d) for d in args.delays.split(',')]:
            for layer in (False, True):
                worst, name, why = math.inf, '', ''
                for hand in hands:
                    lo, hi, bad = search(hand, rate, layer, delay, args)
                    print(f'  {rate:5.0f} Hz delay {delay} layer {"on " if layer else "off"} '
                          f'{hand.name:38s} stable up to {lo:7.1f} N/m (unstable at {hi:.1f})'
                          + (f': {bad.reason}' if bad is not None else ''), flush=True)
                    if lo < worst:
                        worst, name, why = lo, hand.name, bad.reason if bad else ''
                rows.append((rate, delay, layer, worst, name, why))
    goals = ((200.0, 0, 300.0), (200.0, 1, 300.0), (1000.0, 0, 1000.0), (1000.0, 1, 1000.0))
    for rate, delay, k in goals:
        if rate not in [float(r) for r in args.rates.split(',')]:
            continue
        runs = [hs.run_contact(h, k, rate, True, wall=hs.HandWall(duration=args.duration),
                               delay_samples=delay) for h in hands]
        bad = [r for r in runs if not r.stable]
        print(f'goal {k:g} N/m at {rate:g} Hz, delay {delay}, layer on: '
              f'{len(runs) - len(bad)}/{len(runs)} hands stable'
              + ''.join(f'\n    {hs.summary(r)}' for r in bad), flush=True)
    push = Hand(mass=0.05, push=1.0)
    run = hs.run_contact(push, 1000.0, 1000.0, True, wall=hs.HandWall(duration=args.duration),
                         delay_samples=1)
    print(f'1 N push, 1000 N/m, 1 kHz, layer on, delay 1: penetration at rest '
          f'{run.rest_penetration * 1e3:.3f} mm, force {run.rest_force:.3f} N, '
          f'{"stable" if run.stable else "UNSTABLE: " + run.reason}', flush=True)
    print()
    print('| rate | delay | layer | K_stable, every hand (N/m) | limiting hand | why the next K '
          'fails |')
    print('| --- | --- | --- | --- | --- | --- |')
    for rate, delay, layer, worst, name, why in rows:
        print(f'| {rate:g} Hz | {delay} | {"on" if layer else "off"} | {worst:.0f} | {name} | '
              f'{why[:90]} |')
    print(f'\nwall-clock {time.monotonic() - start:.0f} s, load {os.getloadavg()[0]:.1f}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
