#!/usr/bin/env python3
"""
Bench: the thesis step through the real ROS transport, next to the same step offline.

Starts fake_hardware_node, kinematics_node and pid_controller_node as processes (the
installed executables, a ROS domain of their own, ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``,
via the test harness ``fivebar_testing.harness``: this is a bench, not a package module),
publishes the target on ``/fivebar/target`` until the controller shows it and records
``/fivebar/controller_state`` for the duration. The run's metrics are printed next to the
offline run of the same gains (:func:`fivebar_analysis.offline.simulate_step`), and written to
``DIR/ros_comparison.csv`` and ``DIR/ros_vs_offline.png``.

Usage: ``python3 src/fivebar_analysis/bench/bench_ros_transport.py [--out DIR] [--duration S]
[--gains KP KI KD] [--rate HZ] [--plant NAME=VALUE] [--no-figures]`` (with the workspace built
and sourced). ``test_gain_study.py`` imports :func:`ros_run` from here.
"""

import argparse
import math
import os
import sys

from fivebar_analysis import gain_study
from fivebar_analysis.offline import simulate_step
from fivebar_controller.pid import PidConfig
from fivebar_dynamics.plant import PlantParams
from fivebar_kinematics import rig
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))  # stepkit, beside this
import stepkit  # noqa: E402,I100


def ros_node_parameters(config, rate_hz=rig.RATE_HZ, plant_overrides=None):
    """Return the (fake_hardware_node, pid_controller_node) parameters of a run."""
    hardware = {'rate_hz': float(rate_hz), 'torque_limit': float(rig.TORQUE_LIMIT)}
    for key, value in (plant_overrides or {}).items():
        hardware[f'plant.{key}'] = list(value) if isinstance(value, tuple) else value
    controller = {'kp': float(config.kp), 'ki': float(config.ki), 'kd': float(config.kd),
                  'derivative_on': config.derivative_on,
                  'derivative_filter_tau': float(config.derivative_filter_tau),
                  'anti_windup': config.anti_windup, 'torque_limit': float(rig.TORQUE_LIMIT)}
    return hardware, controller


_stamp = stepkit.stamp


def ros_run(config, target=rig.THESIS_STEP_TARGET, duration=rig.RUN_DURATION,
            rate_hz=rig.RATE_HZ, plant_overrides=None, log=print, timeout=60.0):
    """
    Run one step through the ROS transport and return it as a :class:`Run` (source 'ros').

    Starts fake_hardware_node, kinematics_node and pid_controller_node (installed executables)
    in a ROS domain of their own (LOCALHOST discovery), publishes ``target`` on
    ``/fivebar/target`` as ``ros2 topic pub`` would until the controller shows it, and records
    ``/fivebar/controller_state`` for ``duration`` seconds of stamps from the first state with
    the target. Every process is stopped on the way out. Raises RuntimeError with the node logs
    when the graph does not come up or the target is not taken.
    """
    from fivebar_kinematics.kinematics import FiveBarKinematics

    hw_params, pid_params = ros_node_parameters(config, rate_hz, plant_overrides)
    joint_stamps = []
    pre, recorded_states = stepkit.run_step(
        [lambda proc, env: proc.start('fivebar_daq', 'fake_hardware_node', params=hw_params,
                                      env=env),
         lambda proc, env: proc.start('fivebar_kinematics', 'kinematics_node', env=env),
         lambda proc, env: proc.start('fivebar_controller', 'pid_controller_node',
                                      params=pid_params, env=env)],
        'gain_study_ros_run', lambda m: joint_stamps.append(_stamp(m)), target, duration,
        timeout, log,
        lambda domain, n: f'ROS graph up (domain {domain}): {n} controller states so far',
        taken_line=f'target taken; recording {duration:g} s of /fivebar/controller_state')
    kin = FiveBarKinematics()
    start_angles = tuple(pre.measured)
    desired_angles = tuple(kin.inverse(target))
    run = stepkit.states_to_run(recorded_states, config, target, start_angles, desired_angles,
                                rate_hz, 'ROS transport')
    keep = run.t <= duration + 1e-9
    for name in ('t', 'q', 'qd', 'desired', 'error', 'torque', 'voltage', 'saturated',
                 'end_effector', 'cartesian_error'):
        setattr(run, name, getattr(run, name)[keep])
    gaps = np.diff(run.t)
    js = np.array(joint_stamps) - _stamp(recorded_states[0])
    run.notes = {'joint_states': int(np.sum((js >= 0) & (js <= duration + 1e-9))),
                 'messages': int(keep.sum()),
                 'max_gap_s': float(gaps.max()) if gaps.size else math.nan,
                 'expected_messages': int(round(duration * rate_hz)) + 1}
    return run


def build_parser():
    """Return the argument parser of the bench."""
    parser = argparse.ArgumentParser(
        prog='bench_ros_transport',
        description='The thesis step through the ROS transport vs the same step offline.')
    parser.add_argument('--out', default='gain_study',
                        help='output directory for the CSV and the PNG (default ./gain_study)')
    parser.add_argument('--duration', type=float, default=rig.RUN_DURATION,
                        help='recorded span after the step (s, default 20)')
    parser.add_argument('--gains', type=float, nargs=3, metavar=('KP', 'KI', 'KD'),
                        default=(rig.THESIS_KP, rig.THESIS_KI, rig.THESIS_KD),
                        help='gains of the run (default the thesis: 0.06 0.04 0.01)')
    parser.add_argument('--rate', type=float, default=rig.RATE_HZ,
                        help='loop rate (Hz, default 200)')
    parser.add_argument('--plant', action='append', metavar='NAME=VALUE',
                        help='override a PlantParams field, e.g. static_friction=[0.002,0.002]')
    parser.add_argument('--dpi', type=int, default=90, help='figure resolution (default 90)')
    parser.add_argument('--no-figures', action='store_true', help='write the CSV only')
    return parser


def main(argv=None):
    """Run the comparison; return the exit code."""
    args = build_parser().parse_args(argv)
    if not (math.isfinite(args.duration) and args.duration > 0):
        print('bench_ros_transport: --duration must be a positive number of seconds',
              file=sys.stderr)
        return 2
    try:
        overrides = gain_study.parse_plant(args.plant)
        plant = PlantParams(**overrides) if overrides else None
    except (TypeError, ValueError) as exc:
        print(f'bench_ros_transport: bad --plant: {exc}', file=sys.stderr)
        return 2
    os.makedirs(args.out, exist_ok=True)
    config = PidConfig.thesis().replace(kp=args.gains[0], ki=args.gains[1], kd=args.gains[2])
    print(f'ROS-transport run: Kp = {config.kp:g}, Ki = {config.ki:g}, Kd = {config.kd:g} '
          '(fake_hardware_node + kinematics_node + pid_controller_node)')
    try:
        ros = ros_run(config, duration=args.duration, rate_hz=args.rate,
                      plant_overrides=overrides)
    except (RuntimeError, FileNotFoundError) as exc:
        print(f'bench_ros_transport: the ROS run failed: {exc}', file=sys.stderr)
        return 1
    offline = simulate_step(config, duration=args.duration, rate_hz=args.rate,
                            plant_params=plant, label='offline')
    pair = [{'sweep': 'ros_check', **offline.summary()},
            {'sweep': 'ros_check', **ros.summary()}]
    print(gain_study.format_rows(pair))
    print(f'ROS run: {ros.notes["joint_states"]} joint states and '
          f'{ros.notes["messages"]} controller states received of '
          f'{ros.notes["expected_messages"]} expected, largest stamp gap '
          f'{1e3 * ros.notes["max_gap_s"]:.1f} ms')
    print(f'largest end-effector difference over the run: '
          f'{1e3 * gain_study.run_difference(offline, ros):.3f} mm')
    print(f'wrote {gain_study.write_csv(pair, os.path.join(args.out, "ros_comparison.csv"))}')
    if not args.no_figures:
        path = os.path.join(args.out, 'ros_vs_offline.png')
        print(f'wrote {gain_study.plot_comparison(offline, ros, path, dpi=args.dpi)}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
