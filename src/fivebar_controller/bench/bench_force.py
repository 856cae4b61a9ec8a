#!/usr/bin/env python3
"""
Benchmark of the force rendering core and the offline wall-stability study (prints figures).

1. Compute time of one force-law cycle, as the force controller node runs it on every joint
   state: ``ForceController.sample`` (forward kinematics, Jacobian, singularity measures,
   J·θ̇), ``HapticScene.render`` of a spring + wall + workspace boundary + viscous field, and
   ``ForceController.torques`` (τ = Jᵀ F, singularity fade, torque-limit scaling). Mean, p50
   and p99 in µs over ``--cycles`` cycles at random configurations (``perf_counter_ns``
   around each part; includes ~0.1 µs of timer overhead per part). Then the same cycle in plain
   floats, as ``FiveBarController.update_into`` runs it: ``FiveBarKinematics.point``,
   ``HapticScene.render_xy`` and ``ForceController.law`` (p50, p99 and max of the whole).
2. The largest stable virtual-wall stiffness at 200 Hz and 1 kHz
   (``find_max_stable_stiffness`` on ``fivebar_dynamics.plant.FiveBarPlant`` with default
   parameters) for two sensing models — Colgate's (backward-difference velocity, no delay)
   and the ROS graph on fake_hardware_node (20 Hz filtered velocity, one period of delay) —
   and several virtual dampings; next to it the passivity bound K_max for the same model
   with b = the worst reflected device damping along the wall normal over the wall.

Usage: ``python3 bench/bench_force.py [--cycles N] [--quick]``.
"""

import argparse
import math
import os
import platform
import sys
import time

import numpy as np

try:
    from fivebar_controller.force import ForceController
except ImportError:  # run from a source checkout without the workspace sourced
    here = os.path.dirname(os.path.abspath(__file__))
    for rel in ('..', '../../fivebar_kinematics', '../../fivebar_dynamics',
                '../../fivebar_parameters', '../../fivebar_analysis', '../../fivebar_daq'):
        sys.path.insert(0, os.path.join(here, rel))
    from fivebar_controller.force import ForceController

from fivebar_controller.haptics import (HapticScene, SpringDamper,  # noqa: I100
                                        ViscousField, VirtualWall, WorkspaceBoundary)
from fivebar_controller.stability import (find_max_stable_stiffness, max_passive_stiffness,
                                          velocity_filter_alpha, wall_device_damping,
                                          WallExperiment)
from fivebar_dynamics.plant import FiveBarPlant
from fivebar_kinematics.kinematics import FiveBarKinematics


def _stats(ns):
    us = np.asarray(ns, dtype=float) / 1e3
    return us.mean(), np.percentile(us, 50), np.percentile(us, 99)


def bench_cycle(cycles):
    """Print the per-cycle compute time of the force law."""
    kin = FiveBarKinematics()
    ctrl = ForceController(kin)
    scene = HapticScene([SpringDamper((0.04, 0.13), 100.0, 0.5),
                         VirtualWall((0.0, 1.0), 0.10, 15.0, 0.0),
                         WorkspaceBoundary(kin, 0.002, 15.0, 0.0),
                         ViscousField(0.02)])
    rng = np.random.default_rng(0)
    pts = np.column_stack((rng.uniform(-0.02, 0.1, cycles), rng.uniform(0.06, 0.18, cycles)))
    thetas = kin.inverse(pts)
    thetas = thetas[np.all(np.isfinite(thetas), axis=1)]
    rates = rng.normal(0.0, 1.0, thetas.shape)
    clock = time.perf_counter_ns
    t_sample, t_scene, t_torque, t_total = [], [], [], []
    for theta, rate in zip(thetas.tolist(), rates.tolist()):
        c0 = clock()
        sample, _ = ctrl.sample(theta, rate)
        c1 = clock()
        out = scene.render(sample.position, sample.velocity)
        c2 = clock()
        ctrl.torques(theta, out.force, sample=sample)
        c3 = clock()
        t_sample.append(c1 - c0)
        t_scene.append(c2 - c1)
        t_torque.append(c3 - c2)
        t_total.append(c3 - c0)
    print(f'force-law cycle over {len(t_total)} random configurations '
          f'(Python {platform.python_version()}, {platform.machine()}):')
    print(f'  {"part":<44} {"mean µs":>8} {"p50 µs":>8} {"p99 µs":>8}')
    for name, values in (('sample (FK, J, measures, J·θ̇)', t_sample),
                         ('scene (spring+wall+boundary+viscous)', t_scene),
                         ('torques (Jᵀ F, fade, limit scaling)', t_torque),
                         ('whole cycle', t_total)):
        mean, p50, p99 = _stats(values)
        print(f'  {name:<44} {mean:8.1f} {p50:8.1f} {p99:8.1f}')
    point, render_xy, law = kin.point, scene.render_xy, ctrl.law
    times = []
    for (t1, t2), (w1, w2) in zip(thetas.tolist(), rates.tolist()):
        c0 = clock()
        x, y, jac, measures, _, _ = point(t1, t2)
        j00, j01, j10, j11 = jac
        fx, fy, _ = render_xy(x, y, j00 * w1 + j01 * w2, j10 * w1 + j11 * w2)
        law(jac, measures, fx, fy)
        times.append(clock() - c0)
    mean, p50, p99 = _stats(times)
    print(f'  {"plain floats: point + render_xy + law":<44} {mean:8.1f} {p50:8.1f} {p99:8.1f} '
          f'(max {np.max(times) / 1e3:.1f})')


def bench_stability(quick):
    """Print the stable-stiffness table at 200 Hz and 1 kHz."""
    kin = FiveBarKinematics()
    params = FiveBarPlant().params
    exp_kw = dict(duration=1.5) if quick else {}
    models = (('Colgate (difference, no delay)', WallExperiment(**exp_kw), 0, None),
              ('ROS graph (20 Hz filter, 1 delay)', WallExperiment.node(**exp_kw), 1, 20.0))
    dampings = (0.0, 0.02) if quick else (0.0, 0.02, 0.1)
    rel_tol = 0.1 if quick else 0.03
    ref = WallExperiment()
    offset = float(np.dot(ref.normal, ref.contact_point))
    b_wall, theta_at = wall_device_damping(kin, params.viscous_friction, ref.normal, offset)
    print()
    print(f'wall: normal {ref.normal}, surface y = {offset} m; push {ref.push_force} N from '
          f'{ref.approach_distance * 1e3:g} mm outside; joint viscous friction '
          f'{params.viscous_friction[0]:g} N·m·s/rad, Coulomb {params.coulomb_friction[0]:g} '
          f'N·m')
    print(f'device damping along the normal, worst over the wall: b = {b_wall:.4f} N·s/m '
          f'(at theta = {np.degrees(theta_at).round(1).tolist()} deg)')
    header = (f'  {"sensing model":<34} {"B N·s/m":>8} {"K_stable 200":>13} '
              f'{"K_stable 1k":>12} {"ratio":>6} {"K_pass 200":>11} {"K_pass 1k":>10}')
    print('largest stable stiffness (N/m, measured on the plant) and passivity bound K_pass '
          '(N/m):')
    print(header)
    for name, exp, delay, cutoff in models:
        for damping in dampings:
            found, bound = {}, {}
            for rate in (200.0, 1000.0):
                alpha = 1.0 if cutoff is None else velocity_filter_alpha(cutoff, rate)
                search = find_max_stable_stiffness(FiveBarPlant, rate, damping, exp, k_min=5.0,
                                                   rel_tol=rel_tol)
                found[rate] = search.max_stable
                bound[rate] = max_passive_stiffness(1.0 / rate, b_wall, damping, delay, alpha)
            ratio = found[1000.0] / found[200.0] if found[200.0] > 0 else math.inf
            print(f'  {name:<34} {damping:8.3f} {found[200.0]:13.1f} {found[1000.0]:12.1f} '
                  f'{ratio:6.1f} {bound[200.0]:11.1f} {bound[1000.0]:10.1f}')


def main(argv=None):
    """Run both benchmarks."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[1])
    parser.add_argument('--cycles', type=int, default=20000)
    parser.add_argument('--quick', action='store_true', help='coarser, shorter stability runs')
    parser.add_argument('--no-stability', action='store_true')
    args = parser.parse_args(argv)
    bench_cycle(args.cycles)
    if not args.no_stability:
        start = time.perf_counter()
        bench_stability(args.quick)
        print(f'(stability study took {time.perf_counter() - start:.0f} s)')


if __name__ == '__main__':
    main()
