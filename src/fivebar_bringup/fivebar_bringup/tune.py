"""
Tune the position controller from a plant model (``ros2 run fivebar_bringup tune [PLANT_YAML]``).

Usage::

    tune [PLANT_YAML] [--out FILE] [--duration S] [--kp LIST] [--ki LIST] [--kd LIST]
         [--speed LIST] [--finalists N] [--torque-limit NM]

``PLANT_YAML``: a params file with ``plant.*`` values under ``ros__parameters`` (what
``identify`` writes, or fake_hardware_node's file); without one the plant's defaults. The tool
searches gains (:mod:`fivebar_analysis.tuning`: inertia-scheduled PID with computed-torque
feed-forward along a minimum-jerk path; margins of the linearised sampled loop with one period
of delay at every ±30 % inertia/friction corner; the thesis step and the workspace steps
simulated with ``offline.simulate_step``), prints its progress, the chosen gains, the margins
and the predicted step metrics (nominal and corners), and writes a pid_controller_node params
file (default ``tuned.yaml``; the repository's is ``src/fivebar_controller/config/tuned.yaml``)::

    ros2 run fivebar_controller pid_controller_node --ros-args --params-file <that file>

It holds the gains, the path settings, ``inertia_reference``, ``feedforward`` and the model's
``plant.*`` values (the controller's model of the device). ``--kp/--ki/--kd/--speed`` replace
the search grid's values (comma-separated). A missing or malformed plant file, bad options,
or no candidate meeting the margins: one line on stderr, exit code 2.
"""

import argparse
import datetime
import math
import os
import sys

from fivebar_analysis import tuning
from fivebar_bringup import cli
from fivebar_dynamics.plant import PlantParams
from fivebar_kinematics import rig

NAME = 'tune'


class Refused(Exception):
    """Bad input or no acceptable result: one line for stderr."""


def _floats(text, name):
    try:
        values = tuple(float(v) for v in text.split(',') if v.strip())
    except ValueError:
        raise Refused(f'--{name} must be comma-separated numbers, got {text!r}') from None
    if not values or not all(math.isfinite(v) and v >= 0.0 for v in values):
        raise Refused(f'--{name} must be non-negative finite numbers, got {text!r}')
    return values


def parse_args(argv):
    """Parse the command line."""
    parser = argparse.ArgumentParser(prog=NAME, description='Tune the position controller '
                                     'from a plant model and write its params file.')
    parser.add_argument('plant', nargs='?', help='params file with plant.* values (default: '
                        'the plant defaults)')
    parser.add_argument('--out', default='tuned.yaml', help='params file to write (default '
                        '%(default)s)')
    parser.add_argument('--duration', type=float, default=4.0,
                        help='simulated span of each step, s (default %(default)s)')
    for name, key in (('kp', 'kp'), ('ki', 'ki'), ('kd', 'kd'), ('speed', 'approach_speed')):
        parser.add_argument(f'--{name}', help=f'grid values of {key} (default '
                            f'{",".join(f"{v:g}" for v in tuning.GRID[key])})')
    parser.add_argument('--finalists', type=int, default=4,
                        help='candidates evaluated in full (default %(default)s)')
    parser.add_argument('--torque-limit', type=float, default=rig.TORQUE_LIMIT,
                        help='torque limit, N·m (default %(default)s)')
    return parser.parse_args(argv)


def load_model(path):
    """Return the PlantParams of a plant.* params file (``identification.load_identified``)."""
    if path is None:
        return PlantParams(), 'the plant defaults'
    from fivebar_analysis.identification import IdentificationError, load_identified
    if not os.path.isfile(path):
        raise Refused(f'{path}: no such file')
    try:
        return load_identified(path), path
    except (IdentificationError, ValueError, TypeError) as exc:
        raise Refused(str(exc).splitlines()[0] if str(exc) else repr(exc)) from None


def header(result, source, model):
    """Return the params file's header text (what produced it and the predicted figures)."""
    best = result.best
    m = best.margins
    thesis = best.steps[0]
    corners = [f'  inertia x{s.corner[0]:g}, friction x{s.corner[1]:g}: settling '
               f'{s.settling_s:.3f} s, overshoot {s.overshoot_pct:.2f} %, steady-state error '
               f'{s.ss_error_mm:.3f} mm' for s in best.corners]
    return '\n'.join([
        'Position controller tuned by `ros2 run fivebar_bringup tune`',
        f'({datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC) from {source}.',
        'fivebar_analysis.tuning: inertia-scheduled PID (gains at inertia_reference) with the',
        'model feed-forward along a min_jerk path. Load it after the rig file:',
        '  ros2 run fivebar_controller pid_controller_node --ros-args --params-file <this>',
        f'Worst margins over the +-30 % inertia/friction corners: GM {m.gain_margin_db:.1f} dB',
        f'(the gain may also drop {-m.gain_reduction_db:.1f} dB), PM '
        f'{m.phase_margin_deg:.1f} deg, crossover',
        f'up to {m.crossover_rad_s:.0f} rad/s (one period of delay at 200 Hz).',
        f'Predicted thesis step (offline): 2 % settling {thesis.settling_s:.3f} s, overshoot '
        f'{thesis.overshoot_pct:.2f} %,',
        f'steady-state error {thesis.ss_error_mm:.3f} mm, peak torque '
        f'{thesis.peak_torque:.4f} N·m; at the corners:'] + corners + [
        'plant.* below: the model the feed-forward and the scheduling use.'])


def main(argv=None):
    """Tune; 0 on success, 2 with one line on stderr for bad input or no result."""
    args = parse_args(cli.tool_argv(NAME, argv))
    say = cli.progress(NAME)

    try:
        if not (math.isfinite(args.duration) and 1.0 <= args.duration <= 60.0):
            raise Refused(f'--duration must be 1 .. 60 s, got {args.duration!r}')
        if not (math.isfinite(args.torque_limit) and 0.0 < args.torque_limit <= rig.MAX_TORQUE):
            raise Refused(f'--torque-limit must be in (0, {rig.MAX_TORQUE:.4f}] N·m, got '
                          f'{args.torque_limit!r}')
        if args.finalists < 1:
            raise Refused(f'--finalists must be at least 1, got {args.finalists}')
        grid = dict(tuning.GRID)
        for name, key in (('kp', 'kp'), ('ki', 'ki'), ('kd', 'kd'), ('speed', 'approach_speed')):
            text = getattr(args, name)
            if text is not None:
                grid[key] = _floats(text, name)
        if not all(v > 0.0 for v in grid['approach_speed']):
            raise Refused('--speed values must be positive (m/s)')
        model, source = load_model(args.plant)
        say(f'model: {source}')
        try:
            result = tuning.tune(model, grid=grid, duration=args.duration,
                                 finalists=args.finalists, log=say,
                                 torque_limit=args.torque_limit)
        except ValueError as exc:
            raise Refused(str(exc)) from None
    except Refused as exc:
        print(f'{NAME}: refused: {exc}', file=sys.stderr)
        return 2
    best = result.best
    c, m = best.candidate, best.margins
    say(f'chosen: Kp {c.kp:g} N·m/rad, Ki {c.ki:g} N·m/(rad·s), Kd {c.kd:g} N·m·s/rad at '
        f'J0 {c.inertia_reference:g} kg·m², approach min_jerk {c.approach_speed:g} m/s, '
        f'feed-forward {c.feedforward:g}')
    say(f'margins (worst corner): GM {m.gain_margin_db:.1f} dB, gain reduction '
        f'{m.gain_reduction_db:.1f} dB, PM {m.phase_margin_deg:.1f} deg')
    print('| target (m) | corner (inertia/friction) | 2 % settling (s) | overshoot (%) | '
          'steady-state error (mm) | tracking RMS (mm) | peak torque (N·m) | violations |')
    print('| --- | --- | --- | --- | --- | --- | --- | --- |')
    for s in best.steps + best.corners:
        print(f'| ({s.target[0]:.2f}, {s.target[1]:.4f}) | {s.corner[0]:g}/{s.corner[1]:g} | '
              f'{s.settling_s:.3f} | {s.overshoot_pct:.2f} | {s.ss_error_mm:.3f} | '
              f'{s.tracking_rms_mm:.2f} | {s.peak_torque:.4f} | '
              f'{"; ".join(s.violations) or "none"} |')
    if not best.feasible:
        print(f'{NAME}: warning: the best candidate violates a nominal constraint (above)',
              flush=True)
    elif not best.robust:
        print(f'{NAME}: note: not every robustness corner meets every constraint (above)',
              flush=True)
    text = tuning.params_yaml(tuning.controller_parameters(c, model),
                              header(result, source, model))
    try:
        os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
        with open(args.out, 'w', encoding='utf-8') as f:
            f.write(text)
    except OSError as exc:
        print(f'{NAME}: refused: cannot write {args.out}: {exc.strerror or exc}',
              file=sys.stderr)
        return 2
    say(f'{result.screened} gain sets screened, {result.margin_feasible} met the margins; '
        f'{result.wall_s:.0f} s')
    say(f'wrote {args.out}')
    return 0


if __name__ == '__main__':  # pragma: no cover
    sys.exit(main())
