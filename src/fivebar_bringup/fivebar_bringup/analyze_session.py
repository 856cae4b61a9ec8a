"""
Analyse a recorded session bag (``ros2 run fivebar_bringup analyze_session <bag>``).

Usage::

    analyze_session BAG [--out DIR] [--rate HZ] [--voltage-limit V] [--ss-window S] [--no-plots]

Reads a rosbag2 bag (MCAP or sqlite3) holding ``/joint_states`` and
``/fivebar/controller_state`` (plus ``/fivebar/target`` and ``/fivebar/effort_command`` when
recorded), splits it into steps at each change of the controller's Cartesian target
(``controller_state.target``; the ``/fivebar/target`` messages when the controller published
no target; the desired motor angles when neither exists), and for each step prints and writes
the metrics of :func:`fivebar_analysis.metrics.step_response_summary`: rise time, 2 %
settling time, overshoot, steady-state error (mm and degrees), peak motor velocity, peak
voltage, time in saturation, achieved loop rate and late/dropped samples, plus the joint states
the controller did not answer. Outputs in ``DIR`` (default ``<bag>_analysis``): ``metrics.csv``,
``metrics.json`` and the thesis' figure set as PNG (end-effector position and its error, motor
angles and their error, motor velocities, output voltages, the x–y path over the workspace
outline, and force vs wall penetration when the session rendered forces).

A bag that is missing a topic, empty, truncated or not a bag: one line on stderr naming what is
missing, exit code 2. A session that stops mid-step is analysed as far as it goes (the metrics
that need more data are NaN, with the reason in the ``reasons`` column).
"""

import argparse
import csv
from dataclasses import dataclass
import json
import math
from pathlib import Path
import sys

import numpy as np

from fivebar_bringup import bagio
from fivebar_bringup.bagio import SessionError
from fivebar_analysis import metrics
from fivebar_kinematics import rig
from fivebar_kinematics.kinematics import FiveBarKinematics
from fivebar_parameters.spec import plain

#: Target changes smaller than this are not a new step (m, or rad for joint targets).
TARGET_TOLERANCE = 1e-6
#: Column order of metrics.csv.
CSV_COLUMNS = (('step', 'source', 't_start_s', 't_end_s', 'target_x_m', 'target_y_m',
                'target_theta1_deg', 'target_theta2_deg')
               + metrics.SUMMARY_COLUMNS
               + ('unanswered_joint_states', 'duration_s', 'samples',
                  'theta1_rise_time_s', 'theta1_settling_time_s', 'theta1_overshoot_pct',
                  'theta1_ss_error_deg', 'theta2_rise_time_s', 'theta2_settling_time_s',
                  'theta2_overshoot_pct', 'theta2_ss_error_deg', 'reasons'))
#: Figure files written (without the force figure, which is conditional).
FIGURES = ('end_effector_position.png', 'end_effector_error.png', 'motor_angles.png',
           'motor_angle_error.png', 'motor_velocities.png', 'voltages.png', 'path_xy.png')
FORCE_FIGURE = 'force_penetration.png'


@dataclass
class Step:
    """One step of a session: controller_state samples ``[i0, i1)`` toward one target."""

    index: int
    i0: int
    i1: int
    target: np.ndarray        #: (2,) Cartesian target (m); NaN for a joint-only target
    source: str               #: 'controller_state', 'target_topic' or 'desired'


def _runs(keys, valid):
    """Return (start, stop) index pairs of runs of equal ``keys`` rows where ``valid``."""
    runs = []
    start = None
    for i in range(len(keys)):
        if not valid[i]:
            if start is not None:
                runs.append((start, i))
                start = None
            continue
        if start is None:
            start = i
        elif np.max(np.abs(keys[i] - keys[i - 1])) > TARGET_TOLERANCE:
            runs.append((start, i))
            start = i
    if start is not None:
        runs.append((start, len(keys)))
    return runs


def find_steps(session):
    """Split the controller_state samples of ``session`` into :class:`Step` s."""
    cs = session.controller_state
    n = len(cs)
    if n == 0:
        return []
    target = cs.fields.get('target')
    if target is not None:
        xy = target[:, :2]
        valid = np.all(np.isfinite(xy), axis=1)
        if 'mode' in cs.fields:
            valid &= cs.mode != 'idle'
        # A controller that never had a target may publish zeros instead of NaN.
        if valid.any() and not np.all(xy[valid] == 0.0):
            return [Step(k, a, b, xy[a].copy(), 'controller_state')
                    for k, (a, b) in enumerate(_runs(xy, valid))]
    tgt = session.target
    if tgt is not None and len(tgt):
        times = cs.time_ns
        idx = np.searchsorted(tgt.recv_ns, times, side='right') - 1
        valid = idx >= 0
        xy = np.full((n, 2), np.nan)
        xy[valid] = tgt.point[idx[valid], :2]
        return [Step(k, a, b, xy[a].copy(), 'target_topic')
                for k, (a, b) in enumerate(_runs(xy, valid))]
    desired = cs.fields.get('desired')
    if desired is not None:
        valid = np.all(np.isfinite(desired), axis=1)
        return [Step(k, a, b, np.full(2, np.nan), 'desired')
                for k, (a, b) in enumerate(_runs(desired, valid))]
    return []


def nominal_rate(session):
    """Return the joint-state rate (Hz, median interval) or the rig's 200 Hz."""
    js = session.joint_states
    if js is not None and len(js) >= 3:
        dt = np.diff(np.sort(js.time_ns)) * 1e-9
        dt = dt[dt > 0]
        if dt.size:
            return float(1.0 / np.median(dt))
    return float(rig.RATE_HZ)


def step_metrics_row(session, step, rate, voltage_limit=rig.VOLTAGE_LIMIT, ss_window=None,
                     origin_ns=0):
    """Return the metrics dict of one step (the summary plus step information)."""
    cs = session.controller_state
    sl = slice(step.i0, step.i1)
    t_ns = cs.time_ns[sl]
    t = (t_ns - t_ns[0]).astype(float) * 1e-9
    f = cs.fields
    measured = f['measured'][sl]
    desired = f['desired'][sl] if 'desired' in f else None
    theta_target = np.full(2, np.nan)
    if desired is not None:
        # the last state that has desired angles (a controller that stops publishes a final
        # state without any: it does not define the step's joint target)
        finite = np.flatnonzero(np.all(np.isfinite(desired), axis=1))
        if finite.size:
            theta_target = desired[finite[-1]]
    ee = f['end_effector'][sl, :2] if 'end_effector' in f else None
    have_ee = ee is not None and np.all(np.isfinite(step.target))
    voltage = f.get('voltage')
    voltage = voltage[sl] if voltage is not None else None
    saturated = None
    if voltage is not None:
        saturated = np.abs(np.nan_to_num(voltage)) >= voltage_limit - 1e-6
        if 'saturated' in f:
            saturated = saturated | f['saturated'][sl]
    velocity = f['velocity'][sl] if 'velocity' in f else None
    row = metrics.step_response_summary(
        t, measured, measured[0], theta_target,
        ee=ee if have_ee else None, ee0=ee[0] if have_ee else None,
        ee_target=step.target if have_ee else None, velocity=velocity, voltage=voltage,
        voltage_limit=voltage_limit, saturated=saturated, nominal_rate=rate,
        ss_window=ss_window)
    # Joint states inside the step that no controller_state answered (same stamp).
    js = session.joint_states
    unanswered = 0
    if js is not None and len(js):
        end = cs.time_ns[step.i1] if step.i1 < len(cs) else t_ns[-1] + 1
        inside = (js.time_ns >= t_ns[0]) & (js.time_ns < end)
        unanswered = int(np.sum(~np.isin(js.time_ns[inside], cs.time_ns)))
    row.update(step=step.index, source=step.source,
               t_start_s=(int(t_ns[0]) - origin_ns) * 1e-9,
               t_end_s=(int(t_ns[-1]) - origin_ns) * 1e-9,
               target_x_m=float(step.target[0]), target_y_m=float(step.target[1]),
               target_theta1_deg=math.degrees(theta_target[0]),
               target_theta2_deg=math.degrees(theta_target[1]),
               unanswered_joint_states=unanswered)
    return row


def analyze(session, rate=None, voltage_limit=rig.VOLTAGE_LIMIT, ss_window=None):
    """Return ``(steps, rows)``: the steps of ``session`` and their metrics dicts."""
    rate = nominal_rate(session) if rate is None else float(rate)
    steps = find_steps(session)
    origin = int(session.controller_state.time_ns[0]) if len(session.controller_state) else 0
    rows = [step_metrics_row(session, s, rate, voltage_limit, ss_window, origin)
            for s in steps]
    return steps, rows


def _json_value(value):
    """Return ``value`` as JSON-safe: numpy values as Python ones (spec.plain), NaN/inf → None."""
    value = plain(value)
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _json_value(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_json_value(v) for v in value]
    return value


def write_csv(rows, path):
    """Write the metrics rows as CSV (columns :data:`CSV_COLUMNS`, NaN as 'nan')."""
    with open(path, 'w', newline='', encoding='utf-8') as stream:
        writer = csv.DictWriter(stream, fieldnames=list(CSV_COLUMNS), extrasaction='ignore')
        writer.writeheader()
        for row in rows:
            writer.writerow({k: ('nan' if isinstance(row.get(k), float)
                                 and math.isnan(row.get(k)) else row.get(k, ''))
                             for k in CSV_COLUMNS})
    return path


def write_json(session, rows, figures, path, rate):
    """Write the metrics and the session's description as JSON (NaN as null)."""
    doc = {
        'bag': str(session.path), 'storage': session.storage,
        'counts': session.counts, 'nominal_rate_hz': rate,
        'warnings': list(session.warnings), 'figures': [str(f) for f in figures],
        'columns': list(CSV_COLUMNS), 'steps': [_json_value(r) for r in rows],
    }
    with open(path, 'w', encoding='utf-8') as stream:
        json.dump(doc, stream, indent=2, allow_nan=False)
    return path


# --------------------------------------------------------------------------- figures
def workspace_mask(kin=None, resolution=0.001):
    """
    Return ``(xs, ys, mask)``: the grid (m) and where inverse kinematics reaches it.

    A point is reachable when both chains reach it, the motor angles are inside the joint
    limits and the configured assembly gives the point back.
    """
    kin = kin or FiveBarKinematics()
    g = kin.geometry
    reach = max(g.l1 + g.l2, g.l4 + g.l3)
    xs = np.arange(-reach, g.l0 + reach + resolution, resolution)
    ys = np.arange(resolution, reach + resolution, resolution)
    gx, gy = np.meshgrid(xs, ys)
    pts = np.stack((gx, gy), axis=-1)
    theta = kin.inverse(pts)
    theta = np.pi - np.mod(np.pi - theta, 2.0 * np.pi)
    ok = np.all(np.isfinite(theta), axis=-1) & kin.within_limits(theta)
    back = kin.forward(np.where(ok[..., None], theta, 0.0))
    ok &= np.all(np.isfinite(back), axis=-1)
    ok &= np.hypot(back[..., 0] - gx, back[..., 1] - gy) < 1e-7
    return xs, ys, ok


def _step_lines(ax, rows):
    for row in rows[1:]:
        ax.axvline(row['t_start_s'], color='0.6', lw=0.8, ls=':')


def make_figures(session, rows, out_dir, voltage_limit=rig.VOLTAGE_LIMIT, kin=None):
    """Write the PNG figure set into ``out_dir``; return the list of paths written."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    out_dir = Path(out_dir)
    cs = session.controller_state
    f = cs.fields
    origin = int(cs.time_ns[0])
    t = cs.seconds(origin)
    deg = np.degrees
    written = []

    def save(fig, name):
        path = out_dir / name
        fig.tight_layout()
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)

    def two(title, ylabel, series, name, labels=('x', 'y'), hlines=()):
        fig, axes = plt.subplots(2, 1, sharex=True, figsize=(8, 5.5))
        for j, ax in enumerate(axes):
            for values, style, label in series:
                if values is not None:
                    ax.plot(t, values[:, j], style, lw=1.2, label=label)
            for h in hlines:
                ax.axhline(h, color='0.4' if h == 0.0 else 'r', lw=0.8, ls='--')
            ax.set_ylabel(f'{labels[j]} {ylabel}')
            ax.grid(True, alpha=0.3)
            _step_lines(ax, rows)
        axes[0].set_title(title)
        axes[0].legend(loc='best', fontsize=8)
        axes[-1].set_xlabel('time (s)')
        save(fig, name)

    nan2 = np.full((len(cs), 2), np.nan)
    ee = f['end_effector'][:, :2] * 1e3 if 'end_effector' in f else nan2
    target = f['target'][:, :2] * 1e3 if 'target' in f else nan2
    cerr = f['cartesian_error'][:, :2] * 1e3 if 'cartesian_error' in f else target - ee
    two('End-effector position', '(mm)', [(ee, '-', 'measured'), (target, 'k--', 'target')],
        FIGURES[0])
    two('End-effector position error (target − measured)', 'error (mm)',
        [(cerr, '-', 'error')], FIGURES[1], hlines=(0.0,))
    measured = deg(f['measured']) if 'measured' in f else nan2
    desired = deg(f['desired']) if 'desired' in f else nan2
    error = deg(f['error']) if 'error' in f else desired - measured
    joints = ('θ1', 'θ2')
    two('Motor angles', '(deg)', [(measured, '-', 'measured'), (desired, 'k--', 'desired')],
        FIGURES[2], labels=joints)
    two('Motor angle error (desired − measured)', 'error (deg)', [(error, '-', 'error')],
        FIGURES[3], labels=joints, hlines=(0.0,))
    velocity = f['velocity'] if 'velocity' in f else nan2
    two('Motor velocities', '(rad/s)', [(velocity, '-', 'measured')], FIGURES[4],
        labels=joints)
    voltage = f['voltage'] if 'voltage' in f else nan2
    two('Output voltages', '(V)', [(voltage, '-', 'command')], FIGURES[5], labels=joints,
        hlines=(voltage_limit, -voltage_limit))

    fig, ax = plt.subplots(figsize=(8, 4.8))
    xs, ys, mask = workspace_mask(kin)
    ax.contourf(xs * 1e3, ys * 1e3, mask.astype(float), levels=[0.5, 1.5], colors=['0.92'])
    ax.contour(xs * 1e3, ys * 1e3, mask.astype(float), levels=[0.5], colors=['0.5'],
               linewidths=1.0)
    ax.plot(ee[:, 0], ee[:, 1], '-', lw=1.3, label='end-effector path')
    finite = np.all(np.isfinite(ee), axis=1)
    if finite.any():
        ax.plot(*ee[finite][0], 'go', label='start')
    tx = [r['target_x_m'] * 1e3 for r in rows]
    ty = [r['target_y_m'] * 1e3 for r in rows]
    if rows:
        ax.plot(tx, ty, 'rx', ms=9, mew=2, label='targets')
    g = (kin or FiveBarKinematics()).geometry
    ax.plot([0.0, g.l0 * 1e3], [0.0, 0.0], 'ks-', lw=3, label='base (motors)')
    ax.set_aspect('equal')
    ax.set_xlabel('x (mm)')
    ax.set_ylabel('y (mm)')
    ax.set_title('End-effector path over the reachable workspace')
    ax.grid(True, alpha=0.3)
    ax.legend(loc='lower right', fontsize=8)
    save(fig, FIGURES[6])

    pen = f.get('wall_penetration')
    force = f.get('force_rendered')
    if pen is not None and force is not None and (np.any(pen != 0.0) or np.any(force != 0.0)):
        fig, ax = plt.subplots(figsize=(6.5, 4.5))
        ax.plot(pen * 1e3, np.hypot(force[:, 0], force[:, 1]), '.', ms=3, label='rendered')
        cmd = f.get('force_commanded')
        if cmd is not None:
            ax.plot(pen * 1e3, np.hypot(cmd[:, 0], cmd[:, 1]), '.', ms=2, alpha=0.5,
                    label='commanded')
        ax.set_xlabel('wall penetration (mm)')
        ax.set_ylabel('|force| (N)')
        ax.set_title('Force vs wall penetration')
        ax.grid(True, alpha=0.3)
        ax.legend(loc='best', fontsize=8)
        save(fig, FORCE_FIGURE)
    return written


# --------------------------------------------------------------------------- command line
def parse_args(argv):
    """Parse the command line."""
    parser = argparse.ArgumentParser(
        prog='analyze_session',
        description='Per-step metrics, CSV/JSON and the thesis figures of a session bag.')
    parser.add_argument('bag', help='rosbag2 bag directory (or its .mcap/.db3 file)')
    parser.add_argument('--out', default=None, help='output directory (default <bag>_analysis)')
    parser.add_argument('--rate', type=float, default=None,
                        help='nominal loop rate in Hz (default: from /joint_states)')
    parser.add_argument('--voltage-limit', type=float, default=rig.VOLTAGE_LIMIT,
                        help=f'output voltage clamp in V (default {rig.VOLTAGE_LIMIT})')
    parser.add_argument('--ss-window', type=float, default=None,
                        help='steady-state window in s (default: last 10 %% of each step)')
    parser.add_argument('--no-plots', action='store_true', help='skip the PNG figures')
    return parser.parse_args(argv)


def main(argv=None):
    """Analyse the bag; return 0, or 2 with one line on stderr when the bag is unusable."""
    argv = sys.argv[1:] if argv is None else list(argv)
    try:
        from rclpy.utilities import remove_ros_args
        argv = remove_ros_args(args=['analyze_session'] + argv)[1:]
    except ImportError:  # pragma: no cover - rclpy is there wherever ROS is
        pass
    args = parse_args(argv)
    try:
        session = bagio.read_session(args.bag)
    except SessionError as exc:
        print(f'analyze_session: {exc}', file=sys.stderr)
        return 2
    bag = Path(args.bag)
    out = Path(args.out) if args.out else bag.parent / f'{bag.name.rstrip("/")}_analysis'
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        print(f'analyze_session: cannot create the output directory {out}: {exc}',
              file=sys.stderr)
        return 2
    rate = nominal_rate(session) if args.rate is None else args.rate
    steps, rows = analyze(session, rate, args.voltage_limit, args.ss_window)
    figures = [] if args.no_plots else make_figures(session, rows, out, args.voltage_limit)
    csv_path = write_csv(rows, out / 'metrics.csv')
    json_path = write_json(session, rows, figures, out / 'metrics.json', rate)

    print(f'analyze_session: {session.path} ({session.storage}): '
          + ', '.join(f'{t} {c}' for t, c in session.counts.items()))
    for w in session.warnings:
        print(f'  warning: {w}')
    if not rows:
        print('  no target steps found in /fivebar/controller_state')
    else:
        print(metrics.format_table(rows, ('t_start_s', 'target_x_m', 'target_y_m')
                                   + metrics.SUMMARY_COLUMNS))
        for row in rows:
            if row.get('reasons'):
                print(f'  step {row["step"]}: {row["reasons"]}')
    print(f'metrics: {csv_path}')
    print(f'metrics: {json_path}')
    for fig in figures:
        print(f'figure: {fig}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
