#!/usr/bin/env python3
"""
Bench: the tuned controller's thesis step, predicted (offline) vs achieved (the ROS graph).

Starts fake_hardware_node and pid_controller_node (installed executables, a ROS domain of their
own, LOCALHOST discovery, through ``fivebar_testing.harness``: a bench, not a package module),
the controller with a params file (default ``src/fivebar_controller/config/tuned.yaml``, what
``ros2 run fivebar_bringup tune`` writes), publishes the target on ``/fivebar/target`` until the
controller shows it, records ``/fivebar/controller_state`` and prints the step metrics next to
the offline prediction of the same settings (:func:`fivebar_analysis.offline.simulate_step`),
with the date, the load average and the relative differences. ``--thesis`` runs the thesis'
law (config/thesis_exact.yaml's settings) the same way, for the comparison table.

Usage: ``python3 src/fivebar_analysis/bench/bench_tuning.py [--params FILE] [--duration S]
[--thesis] [--csv FILE] [--figure FILE]`` (with the workspace built and sourced).
``test_tune.py`` imports :func:`graph_run` and :func:`offline_run` from here.
"""

import argparse
import datetime
import math
import os
import sys

from fivebar_analysis.offline import simulate_step
from fivebar_controller.pid import PidConfig
from fivebar_dynamics.plant import PlantParams
from fivebar_kinematics import rig
import numpy as np
import yaml

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))  # stepkit, beside this
import stepkit  # noqa: E402,I100

HERE = os.path.dirname(os.path.abspath(__file__))
TUNED = os.path.normpath(os.path.join(HERE, '..', '..', 'fivebar_controller', 'config',
                                      'tuned.yaml'))
METRICS = (('settling_time_s', '2 % settling (s)'), ('overshoot_pct', 'overshoot (%)'),
           ('ss_error_mm', 'steady-state error (mm)'), ('rise_time_s', 'rise (s)'),
           ('peak_voltage_v', 'peak voltage (V)'))


def load_params(path):
    """Return the ``ros__parameters`` dict of a ``/**`` params file."""
    with open(path, encoding='utf-8') as f:
        doc = yaml.safe_load(f)
    return dict(next(iter(doc.values()))['ros__parameters'])


def thesis_params():
    """Return the thesis' law as controller parameters (config/thesis_exact.yaml's values)."""
    return {'kp': rig.THESIS_KP, 'ki': rig.THESIS_KI, 'kd': rig.THESIS_KD,
            'derivative_on': 'error', 'derivative_filter_tau': 0.0, 'anti_windup': 'none',
            'approach': 'step'}


def _config_and_options(params):
    """Return (PidConfig, FiveBarController options) of controller parameters."""
    config = PidConfig(kp=params['kp'], ki=params['ki'], kd=params['kd'],
                       derivative_on=params.get('derivative_on', 'measurement'),
                       derivative_filter_tau=params.get('derivative_filter_tau', 0.0),
                       anti_windup=params.get('anti_windup', 'conditional'),
                       integral_limit=params.get('integral_limit', 1000.0),
                       max_gap=params.get('max_gap', 0.025))
    plant = {k[len('plant.'):]: (tuple(v) if isinstance(v, list) else v)
             for k, v in params.items() if k.startswith('plant.')}
    options = {'approach': params.get('approach', 'step'),
               'approach_speed': params.get('approach_speed', 0.05),
               'inertia_reference': params.get('inertia_reference', 0.0),
               'feedforward': params.get('feedforward', 0.0),
               'plant_params': PlantParams.from_dict(plant) if plant else None}
    return config, options


def offline_run(params, target=rig.THESIS_STEP_TARGET, duration=4.0, plant=None):
    """Return the offline :class:`Run` of controller parameters (the prediction)."""
    config, options = _config_and_options(params)
    return simulate_step(config, target=target, duration=duration, plant_params=plant,
                         controller_options=options, label='offline')


_stamp = stepkit.stamp


def graph_run(params, target=rig.THESIS_STEP_TARGET, duration=4.0, log=print, timeout=60.0,
              hardware=None, params_file=None):
    """
    Run one step through fake_hardware_node + pid_controller_node; return a :class:`Run`.

    ``params``: the controller's parameters (a dict, e.g. :func:`load_params` of tuned.yaml);
    ``params_file``: load this file into the controller instead (``--params-file``, as a
    user would; ``params`` then only describe the run);
    ``hardware``: fake_hardware_node's (default rate 200 Hz, torque limit 0.1 N·m). Records
    ``/fivebar/controller_state`` for ``duration`` s of stamps from the first state showing the
    target, and ``/joint_states``' efforts: ``notes['not_applied']`` counts the samples after
    the target whose applied torque was zero on both joints (the DAQ's command watchdog zeroed
    a late controller's output: a disturbed run). Every process is stopped on the way out;
    RuntimeError with the logs when the graph does not come up or the target is not taken.
    """
    from fivebar_kinematics.kinematics import FiveBarKinematics

    hw = {'rate_hz': rig.RATE_HZ, 'torque_limit': rig.TORQUE_LIMIT, **(hardware or {})}
    ctrl = {'torque_limit': rig.TORQUE_LIMIT, **params}
    efforts = []  # (stamp, effort1, effort2) of /joint_states: the torques the DAQ applied

    def controller(proc, env):
        if params_file is None:
            proc.start('fivebar_controller', 'pid_controller_node', params=ctrl, env=env)
        else:
            proc.start('fivebar_controller', 'pid_controller_node', env=env,
                       args=['--ros-args', '--params-file', os.path.abspath(params_file)])

    pre, states = stepkit.run_step(
        [lambda proc, env: proc.start('fivebar_daq', 'fake_hardware_node', params=hw, env=env),
         controller], 'bench_tuning_graph_run',
        lambda m: efforts.append((_stamp(m), *tuple(m.effort)[:2])) if len(m.effort) >= 2
        else None, target, duration, timeout, log,
        lambda domain, n: f'graph up (domain {domain}): {n} controller states so far')
    t0 = _stamp(states[0])
    recorded = [m for m in states if _stamp(m) - t0 <= duration + 1e-9]
    config, _ = _config_and_options(params)
    run = stepkit.states_to_run(recorded, config, target, tuple(pre.measured),
                                tuple(FiveBarKinematics().inverse(target)), rig.RATE_HZ,
                                'ROS graph')
    gaps = np.diff(run.t)
    expected = int(round(duration * rig.RATE_HZ)) + 1
    # from the second period on: the sample at t0 carries the answer to the last sample
    # before the target (zero torque, no target yet)
    applied = [(s, e1, e2) for s, e1, e2 in efforts
               if 1.5 / rig.RATE_HZ <= s - t0 <= duration]
    run.notes = {'messages': len(recorded), 'expected_messages': expected,
                 'max_gap_s': float(gaps.max()) if gaps.size else math.nan,
                 'joint_states': len(applied),
                 # samples whose applied torque was exactly zero on both joints: the DAQ's
                 # command watchdog (command_timeout) zeroed the output, the controller's
                 # answers were late (a starved process), not the tuned law
                 'not_applied': sum(1 for _, e1, e2 in applied if e1 == 0.0 and e2 == 0.0)}
    return run


def relative_difference(a, b):
    """Return |a − b| / |a| (NaN when a is 0 or either is not finite)."""
    if not (math.isfinite(a) and math.isfinite(b)) or a == 0.0:
        return math.nan
    return abs(a - b) / abs(a)


def compare(params, label, duration, log=print, params_file=None):
    """Run ``params`` offline and through the graph; return (offline, graph, rows)."""
    offline = offline_run(params, duration=duration)
    graph = graph_run(params, duration=duration, log=log, params_file=params_file)
    a, b = offline.summary(), graph.summary()
    rows = []
    for key, name in METRICS:
        rows.append((label, name, a[key], b[key], relative_difference(a[key], b[key])))
    return offline, graph, rows


def main(argv=None):
    """Run the bench; return the exit code."""
    parser = argparse.ArgumentParser(prog='bench_tuning', description=__doc__.splitlines()[1])
    parser.add_argument('--params', default=TUNED, help='controller params file (default '
                        'the tuned one)')
    parser.add_argument('--duration', type=float, default=4.0, help='recorded span (s)')
    parser.add_argument('--thesis', action='store_true', help="also run the thesis' law")
    parser.add_argument('--csv', help='write the rows as CSV')
    parser.add_argument('--figure', help='write the step responses as a PNG')
    args = parser.parse_args(argv)
    if not (math.isfinite(args.duration) and args.duration > 0.5):
        print('bench_tuning: --duration must be more than 0.5 s', file=sys.stderr)
        return 2
    try:
        tuned = load_params(args.params)
    except (OSError, yaml.YAMLError, StopIteration, KeyError, TypeError) as exc:
        print(f'bench_tuning: cannot read {args.params}: {exc}', file=sys.stderr)
        return 2
    load = os.getloadavg()
    print(f'bench_tuning: {datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC, '
          f'load average {load[0]:.1f} / {load[1]:.1f} / {load[2]:.1f}, {os.cpu_count()} CPUs, '
          f'{args.duration:g} s per run')
    runs = {}
    rows = []
    sets = [('tuned', tuned, args.params)]
    if args.thesis:
        sets.append(('thesis', thesis_params(), None))
    for label, params, path in sets:
        try:
            offline, graph, r = compare(params, label, args.duration, params_file=path)
        except RuntimeError as exc:
            print(f'bench_tuning: the graph run failed: {str(exc).splitlines()[0]}',
                  file=sys.stderr)
            return 1
        runs[label] = (offline, graph)
        rows += r
        print(f'{label}: {graph.notes["messages"]} controller states of '
              f'{graph.notes["expected_messages"]}, largest stamp gap '
              f'{1e3 * graph.notes["max_gap_s"]:.1f} ms; {graph.notes["not_applied"]} of '
              f'{graph.notes["joint_states"]} joint states with the output not applied')
    print('| law | metric | predicted (offline) | achieved (graph) | difference |')
    print('| --- | --- | --- | --- | --- |')
    for label, name, a, b, rel in rows:
        print(f'| {label} | {name} | {a:.3f} | {b:.3f} | '
              f'{"n/a" if not math.isfinite(rel) else f"{100 * rel:.1f} %"} |')
    if args.csv:
        import csv
        with open(args.csv, 'w', newline='', encoding='utf-8') as f:
            w = csv.writer(f)
            w.writerow(('law', 'metric', 'predicted', 'achieved', 'relative_difference'))
            w.writerows(rows)
        print(f'wrote {args.csv}')
    if args.figure:
        plot(runs, args.figure)
        print(f'wrote {args.figure}')
    return 0


def plot(runs, path, dpi=90):
    """Draw the end-effector distance to the target over time, offline and graph, per law."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    styles = {'tuned': 'tab:blue', 'thesis': 'tab:red'}
    for label, (offline, graph) in runs.items():
        for run, dash in ((offline, '-'), (graph, '--')):
            err = 1e3 * np.hypot(run.cartesian_error[:, 0], run.cartesian_error[:, 1])
            for ax in axes:
                ax.plot(run.t, err, dash, color=styles.get(label, 'k'),
                        label=f'{label}, {"offline" if run is offline else "ROS graph"}')
    axes[0].set_ylabel('distance to the target (mm)')
    axes[1].set_yscale('log')
    axes[1].axhline(0.1, color='grey', lw=0.8)
    axes[1].axhline(2.4, color='grey', lw=0.8, ls=':')
    for ax in axes:
        ax.set_xlabel('time since the target (s)')
        ax.grid(True, alpha=0.3)
    axes[0].legend(fontsize=8)
    axes[0].set_title('thesis step (0.04, 0.1931) → (0.04, 0.0731) m')
    axes[1].set_title('log scale: 2 % band 2.4 mm (dotted), 0.1 mm (solid)')
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path


if __name__ == '__main__':
    sys.exit(main())
