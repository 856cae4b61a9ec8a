"""
gain_study: the PID gain sweeps of the thesis' chapter 3, reproduced in simulation.

``ros2 run fivebar_analysis gain_study [--out DIR] [--duration S] [--sweep kp|kd|ki|all]``

Every run is a step of the thesis (chapter 3): from the 90°/90° home, (0.0400, 0.1931) m, to
``rig.THESIS_STEP_TARGET`` = (0.0400, 0.0731) m, recorded for 20 s at 200 Hz, with the
thesis' exact law (:meth:`PidConfig.thesis`: derivative of the error, no filter, no
anti-windup, ±9.5 V clamp) and its gains replaced:

* Kp ∈ {0.01, 0.03, 0.05, 0.1} with Kd = 0.005, Ki = 0 (thesis, sec. 3.2);
* Kd ∈ {0, 0.005, 0.016} with Kp = 0.06, Ki = 0.04 (thesis, sec. 3.3);
* Ki ∈ {0, 0.002, 0.01} with Kp = 0.06, Kd = 0.005 (sec. 3.4; the thesis does not print the
  values it held: Kp = 0.06 and Kd = 0.005 are *our* choice, the Kp of its other sweeps and
  its Kd sweep's middle value).

The runs are offline (:func:`fivebar_analysis.offline.simulate_step`: ``fivebar_daq``'s
simulated rig and DAQ cycle with the same :class:`FiveBarController` as
``pid_controller_node``, lock-step, no ROS). For each run: rise time, 2 % settling time (to
the target, and to the resting position), overshoot, steady-state error (mm, degrees), peak
motor velocity, peak voltage and time in saturation (:mod:`fivebar_analysis.metrics`),
printed as a table and written to ``DIR/gain_study.csv``; five figures per sweep
(``DIR/<sweep>_<quantity>.png``): end-effector position error, motor-angle error, end-effector
position, motor angles, motor velocities, one line per gain value.

The same step through the real ROS transport (three node processes), compared with its
offline run, is a bench: ``src/fivebar_analysis/bench/bench_ros_transport.py`` (it needs the
test harness, which no package module uses); :func:`plot_comparison` and
:func:`run_difference` here draw and measure that comparison.
"""

import argparse
from collections import OrderedDict
import csv
from dataclasses import dataclass
import json
import math
import os
import sys
import time

from fivebar_dynamics.plant import PlantParams
from fivebar_kinematics import rig
from fivebar_parameters.spec import plain
import numpy as np

from . import metrics
from .offline import simulate_step
from fivebar_controller.pid import PidConfig

#: Held gains of the Ki sweep, not printed in the thesis: our choice (N·m/rad, N·m·s/rad).
KI_SWEEP_HELD_KP = 0.06
KI_SWEEP_HELD_KD = 0.005

GAIN_SYMBOL = {'kp': 'Kp', 'ki': 'Ki', 'kd': 'Kd'}


@dataclass(frozen=True)
class Sweep:
    """One sweep of chapter 3: the gain varied, its values, and the gains held."""

    name: str
    gain: str
    values: tuple
    held: tuple          # ((gain, value), ...)
    section: str
    held_source: str

    def config(self, value):
        """Return the thesis law with this sweep's held gains and ``gain`` = ``value``."""
        gains = dict(self.held)
        gains[self.gain] = float(value)
        return PidConfig.thesis().replace(**gains)

    def label(self, value):
        """Return the legend label of one run, e.g. ``Kp = 0.01``."""
        return f'{GAIN_SYMBOL[self.gain]} = {value:g}'

    def held_text(self):
        """Return the held gains as text, e.g. ``Kd = 0.005, Ki = 0``."""
        return ', '.join(f'{GAIN_SYMBOL[g]} = {v:g}' for g, v in self.held)


SWEEPS = OrderedDict(
    kp=Sweep('kp', 'kp', (0.01, 0.03, 0.05, 0.1), (('kd', 0.005), ('ki', 0.0)), '3.2',
             'thesis'),
    kd=Sweep('kd', 'kd', (0.0, 0.005, 0.016), (('kp', 0.06), ('ki', 0.04)), '3.3', 'thesis'),
    ki=Sweep('ki', 'ki', (0.0, 0.002, 0.01),
             (('kp', KI_SWEEP_HELD_KP), ('kd', KI_SWEEP_HELD_KD)), '3.4',
             'chosen here (the thesis does not print them)'),
)

#: Columns of the printed table (the CSV has every metric).
TABLE_COLUMNS = ('kp', 'ki', 'kd', 'rise_time_s', 'settling_time_s', 'settling_final_s',
                 'overshoot_pct', 'ss_error_mm', 'ss_error_deg', 'peak_velocity_rad_s',
                 'peak_voltage_v', 'saturation_time_s')

#: Leading CSV columns; the remaining metrics follow in the order of the summary.
CSV_LEAD = ('sweep', 'label', 'source', 'kp', 'ki', 'kd', 'duration_s', 'rise_time_s',
            'settling_time_s', 'settling_final_s', 'overshoot_pct', 'ss_error_mm',
            'ss_error_deg', 'peak_velocity_rad_s', 'peak_voltage_v', 'saturation_time_s')

#: The five quantities of the thesis' figures: file suffix, title, per-joint/axis series.
FIGURES = OrderedDict(
    ee_error=('end-effector position error', 'cartesian_error', ('x', 'y'), 'mm', 1e3),
    joint_error=('motor-angle error', 'error', ('θ1', 'θ2'), 'deg', 180.0 / math.pi),
    ee_position=('end-effector position', 'end_effector', ('x', 'y'), 'm', 1.0),
    joint_angles=('motor angles', 'q', ('θ1', 'θ2'), 'deg', 180.0 / math.pi),
    joint_velocity=('motor velocities', 'qd', ('θ1', 'θ2'), 'rad/s', 1.0),
)

#: Time window (s) of the figures' left column (the transient).
ZOOM_S = 3.0
#: Smallest y-axis span per unit, so that a flat signal is drawn flat.
MIN_SPAN = {'mm': 2.0, 'deg': 2.0, 'm': 0.004, 'rad/s': 0.5}


# ---------------------------------------------------------------------------------- running
def _simulate(args):
    """Run one sweep point (a top-level function so a process pool can call it)."""
    config, label, kwargs = args
    return simulate_step(config, label=label, **kwargs)


def run_sweep(name, duration=rig.RUN_DURATION, rate_hz=rig.RATE_HZ, plant_params=None,
              jobs=1, command_delay=1, progress=None):
    """
    Simulate every value of sweep ``name`` ('kp', 'kd' or 'ki'); return the :class:`Run` list.

    ``jobs`` > 1 runs them in that many processes. ``progress(run)`` is called after each run.
    """
    sweep = SWEEPS[name]
    kwargs = dict(duration=duration, rate_hz=rate_hz, plant_params=plant_params,
                  command_delay=command_delay)
    work = [(sweep.config(v), sweep.label(v), kwargs) for v in sweep.values]
    runs = []
    if jobs > 1:
        from concurrent.futures import ProcessPoolExecutor
        with ProcessPoolExecutor(max_workers=jobs) as pool:
            for run in pool.map(_simulate, work):
                runs.append(run)
                if progress:
                    progress(run)
    else:
        for item in work:
            runs.append(_simulate(item))
            if progress:
                progress(runs[-1])
    return runs


def summary_row(sweep_name, run):
    """Return the metrics of one run as a flat dict with the sweep name."""
    return {'sweep': sweep_name, **run.summary()}


# ---------------------------------------------------------------------------------- findings
def _by_value(rows, sweep, gain_value):
    gain = SWEEPS[sweep].gain
    for row in rows:
        if row['sweep'] == sweep and math.isclose(row[gain], gain_value, abs_tol=1e-12):
            return row
    return None


def _never(value):
    """Return a settling time with NaN (never within the band) read as +inf."""
    return math.inf if math.isnan(value) else value


def findings(rows):
    """
    Check the thesis' qualitative findings on the metric rows; return a list of dicts.

    Each: ``statement``, ``holds`` (bool, or None when a run is missing), ``detail`` (the
    numbers). A settling time that is NaN (never within the 2 % band) counts as infinitely
    slow; the faster run of a settling comparison must settle. Besides the four findings of
    the issue, the Kp sweep's settling to the resting position (``settling_final_s``) and its
    residual error are checked: without an integral term, friction leaves a residual error.
    """
    out = []

    def add(statement, fast, slow, key, unit, settling=False, slow_first=False, fmt='{:.3g}'):
        """Record whether ``fast[key] < slow[key]`` (NaN = never, for settling times)."""
        if fast is None or slow is None:
            out.append({'statement': statement, 'holds': None, 'detail': 'run missing'})
            return
        va, vb = fast[key], slow[key]
        if settling:
            holds = math.isfinite(va) and va < _never(vb)
        else:
            holds = math.isfinite(va) and math.isfinite(vb) and va < vb

        def text(v):
            return 'never' if settling and math.isnan(v) else f'{fmt.format(v)} {unit}'
        parts = [f'{fast["label"]}: {text(va)}', f'{slow["label"]}: {text(vb)}']
        detail = '; '.join(parts[::-1] if slow_first else parts)
        out.append({'statement': statement, 'holds': bool(holds), 'detail': detail})

    kp_hi, kp_lo = _by_value(rows, 'kp', 0.1), _by_value(rows, 'kp', 0.01)
    kd_0, kd_mid, kd_hi = (_by_value(rows, 'kd', v) for v in (0.0, 0.005, 0.016))
    ki_0, ki_hi = _by_value(rows, 'ki', 0.0), _by_value(rows, 'ki', 0.01)
    add('Kp sweep: settles (2 % band of the target) faster with Kp = 0.1 than with Kp = 0.01',
        kp_hi, kp_lo, 'settling_time_s', 's', settling=True)
    add('Kp sweep: comes to rest (2 % band of its resting position) faster with Kp = 0.1',
        kp_hi, kp_lo, 'settling_final_s', 's', settling=True)
    add('Kp sweep: residual error smaller with Kp = 0.1 than with Kp = 0.01',
        kp_hi, kp_lo, 'ss_error_mm', 'mm')
    add('Kd sweep: overshoot with Kd = 0 exceeds that with Kd = 0.005',
        kd_mid, kd_0, 'overshoot_pct', '%', slow_first=True)
    add('Kd sweep: Kd = 0.016 settles (2 % band of the target) slower than Kd = 0.005',
        kd_mid, kd_hi, 'settling_time_s', 's', settling=True, slow_first=True)
    add('Ki sweep: residual error with Ki = 0 exceeds that with Ki = 0.01',
        ki_hi, ki_0, 'ss_error_mm', 'mm', slow_first=True)
    return out


# ---------------------------------------------------------------------------------- output
def write_csv(rows, path):
    """Write metric rows to ``path`` (CSV, one row per run, NaN written as ``nan``)."""
    keys = list(CSV_LEAD)
    for row in rows:
        keys += [k for k in row if k not in keys and k != 'reasons']
    keys.append('reasons')
    with open(path, 'w', newline='', encoding='utf-8') as stream:
        writer = csv.DictWriter(stream, fieldnames=keys, extrasaction='ignore')
        writer.writeheader()
        for row in rows:
            writer.writerow({k: plain(row.get(k, '')) for k in keys})
    return path


def format_rows(rows, columns=TABLE_COLUMNS):
    """Return the fixed-width table of ``rows`` (label first)."""
    return metrics.format_table(rows, columns, label_key='label', precision=4)


def _pyplot():
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    return plt


def plot_sweep(name, runs, out_dir, dpi=90, zoom=ZOOM_S):
    """
    Write the five figures of sweep ``name`` into ``out_dir``; return their paths.

    Each figure has one row per component (x/y or θ1/θ2) and one line per gain value; the left
    column shows the first ``zoom`` seconds (the transient), the right one the rest of the run
    with its own y scale (the residual error and the slow integral action).
    """
    plt = _pyplot()
    sweep = SWEEPS[name]
    span = max(run.duration for run in runs)
    columns = [(0.0, span, f'0–{span:g} s')]
    if span > 1.5 * zoom:
        columns = [(0.0, zoom, f'0–{zoom:g} s: the transient'),
                   (zoom, span, f'{zoom:g}–{span:g} s: the residual (own scale)')]
    paths = []
    for suffix, (title, series, parts, unit, scale) in FIGURES.items():
        fig, axes = plt.subplots(2, len(columns), figsize=(4.6 * len(columns) + 0.8, 5.6),
                                 squeeze=False)
        for run in runs:
            data = np.asarray(getattr(run, series), dtype=float) * scale
            for j in range(2):
                for c, (t0, t1, _) in enumerate(columns):
                    keep = (run.t >= t0) & (run.t <= t1)
                    axes[j][c].plot(run.t[keep], data[keep, j], lw=1.2, label=run.label)
        for j in range(2):
            for c, (t0, t1, what) in enumerate(columns):
                ax = axes[j][c]
                if series in ('cartesian_error', 'error', 'qd'):
                    ax.axhline(0.0, color='0.5', lw=0.6)
                elif series == 'end_effector':
                    ax.axhline(runs[0].target[j] * scale, color='k', ls='--', lw=0.8,
                               label='target')
                elif series == 'q':
                    ax.axhline(runs[0].desired_angles[j] * scale, color='k', ls='--', lw=0.8,
                               label='desired')
                ax.set_xlim(t0, t1)
                ax.grid(True, lw=0.3, alpha=0.6)
                if j == 0:
                    ax.set_title(what, fontsize=9)
                else:
                    ax.set_xlabel('time since the step (s)')
                lo, hi = ax.get_ylim()
                if hi - lo < MIN_SPAN[unit]:
                    # a flat signal (e.g. x of this symmetric step): no axis of rounding noise
                    mid = 0.5 * (lo + hi)
                    ax.set_ylim(mid - 0.5 * MIN_SPAN[unit], mid + 0.5 * MIN_SPAN[unit])
            axes[j][0].set_ylabel(f'{parts[j]} ({unit})')
        axes[0][-1].legend(loc='best', fontsize=8, ncol=2)
        fig.suptitle(f'{sweep.gain.capitalize()} sweep ({sweep.held_text()}): {title}',
                     fontsize=11)
        fig.text(0.99, 0.005, 'simulated (fivebar offline), thesis law, step (0.04, 0.1931) → '
                 '(0.04, 0.0731) m', ha='right', va='bottom', fontsize=7, color='0.4')
        fig.tight_layout(rect=(0, 0.02, 1, 0.97))
        path = os.path.join(out_dir, f'{name}_{suffix}.png')
        fig.savefig(path, dpi=dpi)
        plt.close(fig)
        paths.append(path)
    return paths


def plot_comparison(offline, ros, path, dpi=90):
    """Write a figure overlaying the offline and the ROS-transport runs; return the path."""
    plt = _pyplot()
    fig, axes = plt.subplots(3, 1, figsize=(8.0, 6.4), sharex=True)
    for run, style in ((offline, dict(lw=2.2, alpha=0.6)), (ros, dict(lw=1.0, ls='--'))):
        name = 'offline (lock-step, no ROS)' if run is offline else 'ROS transport (3 processes)'
        axes[0].plot(run.t, run.end_effector[:, 1], label=name, **style)
        err = 1e3 * np.hypot(run.cartesian_error[:, 0], run.cartesian_error[:, 1])
        axes[1].plot(run.t, err, label=name, **style)
        axes[2].plot(run.t, run.voltage[:, 0], label=f'{name}: θ1', **style)
        axes[2].plot(run.t, run.voltage[:, 1], label=f'{name}: θ2', **style)
    axes[0].axhline(offline.target[1], color='k', ls=':', lw=0.8, label='target')
    axes[0].set_ylabel('end effector y (m)')
    axes[1].set_ylabel('|position error| (mm)')
    axes[1].set_yscale('log')
    axes[2].set_ylabel('command (V)')
    axes[2].set_xlabel('time since the step (s)')
    for ax in axes:
        ax.grid(True, lw=0.3, alpha=0.6)
        ax.legend(loc='best', fontsize=7)
    cfg = offline.config
    fig.suptitle(f'Offline vs ROS transport, Kp = {cfg.kp:g}, Ki = {cfg.ki:g}, Kd = {cfg.kd:g}',
                 fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path


def run_difference(a, b):
    """Return max |end effector of ``b`` − that of ``a`` (interpolated at b's times)| (m)."""
    keep = (b.t >= a.t[0]) & (b.t <= a.t[-1])
    ax = np.interp(b.t[keep], a.t, a.end_effector[:, 0])
    ay = np.interp(b.t[keep], a.t, a.end_effector[:, 1])
    d = np.hypot(b.end_effector[keep, 0] - ax, b.end_effector[keep, 1] - ay)
    return float(d.max()) if d.size else math.nan


# ---------------------------------------------------------------------------------- CLI
def parse_plant(items):
    """Parse ``NAME=VALUE`` items (VALUE as JSON: 0.001 or [0.001, 0.001]) into a dict."""
    out = {}
    for item in items or ():
        if '=' not in item:
            raise ValueError(f'--plant expects NAME=VALUE, got {item!r}')
        name, text = item.split('=', 1)
        try:
            value = json.loads(text)
        except json.JSONDecodeError:
            raise ValueError(f'--plant {name}: {text!r} is not a number or a JSON list') \
                from None
        out[name.strip()] = tuple(value) if isinstance(value, list) else value
    return out


def build_parser():
    """Return the argument parser of ``gain_study``."""
    parser = argparse.ArgumentParser(
        prog='gain_study',
        description="Reproduce the thesis' PID gain sweeps (chapter 3) in simulation.")
    parser.add_argument('--out', default='gain_study',
                        help='output directory for the CSV and the PNGs (default ./gain_study)')
    parser.add_argument('--duration', type=float, default=rig.RUN_DURATION,
                        help='recorded span after the step (s, default 20)')
    parser.add_argument('--sweep', choices=('kp', 'kd', 'ki', 'all'), default='all',
                        help='which sweep to run (default all)')
    parser.add_argument('--rate', type=float, default=rig.RATE_HZ,
                        help='loop rate (Hz, default 200)')
    parser.add_argument('--jobs', type=int, default=1, help='simulate in N processes')
    parser.add_argument('--command-delay', type=int, choices=(0, 1), default=1,
                        help='1: the ROS graph (answer applied the next cycle, default); '
                             "0: the thesis' script (read, compute, write in one pass)")
    parser.add_argument('--plant', action='append', metavar='NAME=VALUE',
                        help='override a PlantParams field, e.g. static_friction=[0.002,0.002]')
    parser.add_argument('--dpi', type=int, default=90, help='figure resolution (default 90)')
    parser.add_argument('--no-figures', action='store_true', help='write the CSV only')
    return parser


def _run_sweeps(names, args, plant):
    """Run, tabulate, write and plot the sweeps ``names`` (the CLI's main part)."""
    rows = []
    all_runs = {}
    wall0 = time.perf_counter()
    simulated = 0.0
    for name in names:
        runs = run_sweep(name, args.duration, args.rate, plant, jobs=max(1, args.jobs),
                         command_delay=args.command_delay)
        all_runs[name] = runs
        for run in runs:
            rows.append(summary_row(name, run))
            simulated += run.duration
    wall = time.perf_counter() - wall0
    print()
    print(format_rows(rows))
    print(f'\n{len(rows)} runs, {simulated:.0f} s simulated in {wall:.1f} s wall '
          f'({simulated / wall:.1f}x real time, {len(rows) / wall:.2f} runs/s)')
    print('settling_time_s: 2 % band (of the 0.12 m step) around the target; '
          'settling_final_s: around the resting position; nan = never within the band.')
    csv_path = write_csv(rows, os.path.join(args.out, 'gain_study.csv'))
    print(f'wrote {csv_path}')
    if not args.no_figures:
        for name, runs in all_runs.items():
            for path in plot_sweep(name, runs, args.out, dpi=args.dpi):
                print(f'wrote {path}')
    print("\nThe thesis' qualitative findings on these runs:")
    for f in findings(rows):
        mark = {True: 'holds', False: 'DOES NOT HOLD', None: 'not run'}[f['holds']]
        print(f'  [{mark}] {f["statement"]}: {f["detail"]}')
    return rows


def main(argv=None):
    """Entry point of ``ros2 run fivebar_analysis gain_study``; returns the exit code."""
    args = build_parser().parse_args(argv)
    if not (math.isfinite(args.duration) and args.duration > 0):
        print('gain_study: --duration must be a positive number of seconds', file=sys.stderr)
        return 2
    try:
        overrides = parse_plant(args.plant)
        plant = PlantParams(**overrides) if overrides else None
    except (TypeError, ValueError) as exc:
        print(f'gain_study: bad --plant: {exc}', file=sys.stderr)
        return 2
    os.makedirs(args.out, exist_ok=True)
    names = list(SWEEPS) if args.sweep == 'all' else [args.sweep]
    print("Thesis' PID gain study (chapter 3), simulated: step (0.0400, 0.1931) → "
          f'({rig.THESIS_STEP_TARGET[0]:.4f}, {rig.THESIS_STEP_TARGET[1]:.4f}) m, '
          f'{args.duration:g} s at {args.rate:g} Hz, thesis law (derivative of the error, '
          'no filter, no anti-windup, ±9.5 V).')
    timing = ('ROS graph (answer applied the next cycle)' if args.command_delay
              else "thesis' script (no delay)")
    print('Plant: ' + ('PlantParams defaults' if plant is None else
                       f'PlantParams defaults with {overrides}') + f'; timing: {timing}.')
    for name in names:
        s = SWEEPS[name]
        print(f'  {s.gain.capitalize()} sweep (sec. {s.section}): {s.gain} ∈ '
              f'{{{", ".join(f"{v:g}" for v in s.values)}}}, held {s.held_text()} '
              f'({s.held_source})')
    _run_sweeps(names, args, plant)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
