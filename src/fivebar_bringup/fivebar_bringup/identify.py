"""
Identify the rig from a recorded session (``ros2 run fivebar_bringup identify BAG``).

Usage::

    identify BAG [--topic /joint_states] [--out FILE] [--nominal PARAMS_YAML]
                 [--gravity-direction GX,GY] [--torque-limit NM] [--cutoff-hz HZ]
                 [--holdout FRACTION] [--stick-velocity RAD_S] [--max-condition C]
                 [--min-duration S]

Reads the joint states of a rosbag2 session (MCAP or sqlite3; ``sensor_msgs/JointState``
with position and effort = the applied torque in N·m, velocity optional: what the thesis'
topics give, or an ``excite`` session), fits the base parameters of the five-bar's inverse
dynamics by weighted least squares (:mod:`fivebar_analysis.identification`), validates the
model on the held-out end of the session, and writes a ``plant.*`` parameter file that
fake_hardware_node loads (default ``<bag>_identified.yaml`` beside the bag)::

    ros2 run fivebar_daq fake_hardware_node --ros-args --params-file <that file>

It prints the base parameters (nominal, identified, standard deviation), the old and
identified ``plant.*`` values, the condition number and the validation (VAF and RMS per joint).
``--nominal``: a params file with ``plant.*`` values (e.g. fivebar_daq's fake_hardware.yaml or
an earlier result) to compare with and to keep where the session cannot tell; default the
plant's defaults. ``--gravity-direction 0,-1``: the rig stood up during the session (default:
the nominal file's, flat without one).

A session that is too short, too weak (no excitation: regressor rank or condition number),
saturated most of the time, has no effort, or is not a bag: one line on stderr, exit code 2.
"""

import argparse
from pathlib import Path
import sys

from fivebar_analysis import identification as ident
from fivebar_bringup import bagio, cli
from fivebar_bringup.bagio import SessionError
from fivebar_dynamics.plant import PlantParams
from fivebar_dynamics.regressor import UNITS
import numpy as np

NAME = 'identify'


def parse_args(argv):
    """Parse the command line."""
    parser = argparse.ArgumentParser(prog=NAME, description='Identify the five-bar from a '
                                     'recorded session and write a plant.* params file.')
    parser.add_argument('bag', help='rosbag2 session (directory, .mcap or .db3)')
    parser.add_argument('--topic', default=bagio.JOINT_STATES,
                        help='sensor_msgs/JointState topic (default %(default)s)')
    parser.add_argument('--out', help='params file to write (default <bag>_identified.yaml)')
    parser.add_argument('--nominal', help='params file with the nominal plant.* values')
    parser.add_argument('--gravity-direction', help='GX,GY: in-plane gravity direction during '
                        'the session (0,-1 standing up; 0,0 flat)')
    defaults = ident.Options()
    parser.add_argument('--torque-limit', type=float, default=defaults.torque_limit,
                        help='torque limit of the session, N·m (default %(default)s)')
    parser.add_argument('--cutoff-hz', type=float, default=defaults.cutoff_hz,
                        help='zero-phase low-pass before differentiation (default '
                        '%(default)s Hz)')
    parser.add_argument('--holdout', type=float, default=defaults.holdout,
                        help='fraction kept out of the fit for validation (default '
                        '%(default)s)')
    parser.add_argument('--stick-velocity', type=float, default=defaults.stick_velocity,
                        help='rows slower than this are dropped, rad/s (default %(default)s)')
    parser.add_argument('--max-condition', type=float, default=defaults.max_condition,
                        help='refuse above this condition number (default %(default)s)')
    parser.add_argument('--min-duration', type=float, default=defaults.min_duration,
                        help='refuse a shorter session, s (default %(default)s)')
    return parser.parse_args(argv)


class Refused(Exception):
    """Bad input or a refused session: the one line to print."""


def _gravity(text):
    try:
        values = cli.parse_pair(text.replace(' ', ''))
    except ValueError:
        raise Refused(f'--gravity-direction must be two numbers GX,GY, got {text!r}') from None
    return None if values == (0.0, 0.0) else values


def nominal_params(args):
    """Return the nominal PlantParams from --nominal and --gravity-direction."""
    if args.nominal:
        try:
            nominal = ident.load_identified(args.nominal)
        except ident.IdentificationError as exc:
            raise Refused(f'--nominal {exc}') from None
    else:
        nominal = PlantParams()
    if args.gravity_direction is not None:
        values = nominal.to_dict()
        values['gravity_direction'] = _gravity(args.gravity_direction) or (0.0, 0.0)
        values = {k: tuple(v) if isinstance(v, list) else v for k, v in values.items()}
        nominal = PlantParams.from_dict(values)
    return nominal


def read_recording(path, topic):
    """Return an identification.Recording of the joint states on ``topic`` of the bag."""
    try:
        session = bagio.read_session(path, required=(topic,), topics=(topic,))
    except SessionError as exc:
        raise Refused(str(exc)) from None
    data = session.get(topic)
    if data.msgtype != 'sensor_msgs/msg/JointState':
        raise Refused(f'topic {topic} is {data.msgtype}, not sensor_msgs/msg/JointState')
    q = np.asarray(data.position, dtype=float)[:, :2]
    effort = np.asarray(data.effort, dtype=float)[:, :2]
    if q.shape[1] < 2 or not np.any(np.all(np.isfinite(q), axis=1)):
        raise Refused(f'{topic}: no positions of two joints')
    if effort.shape[1] < 2 or not np.any(np.all(np.isfinite(effort), axis=1)):
        raise Refused(f'{topic}: no effort (the applied torque) in the joint states')
    t = data.seconds(session.start_ns)
    velocity = np.asarray(data.velocity, dtype=float)[:, :2] if 'velocity' in data.fields \
        else None
    return ident.Recording(t, q, effort, velocity), data.names


def format_table(result):
    """Return the old-vs-identified tables as lines."""
    lines = ['base parameter   unit          nominal       identified    std        change']
    for name, (value, std, nom) in result.base().items():
        change = (value - nom) / abs(nom) * 100.0 if nom else float('nan')
        lines.append(f'{name:16s} {UNITS[name]:12s} {nom: .4e}  {value: .4e}  {std:.2e}  '
                     f'{change:+7.1f} %')
    lines.append('')
    lines.append('plant.*                   old                          identified')
    old = result.nominal_params.to_dict()
    new = result.params.to_dict()
    for name in ident._PHYSICAL + ('viscous_friction', 'coulomb_friction', 'static_friction'):
        lines.append(f'{name:25s} {_fmt(old[name]):28s} {_fmt(new[name])}')
    return lines


def _fmt(value):
    if isinstance(value, (list, tuple)):
        return '[' + ', '.join(f'{v:.4g}' for v in value) + ']'
    return f'{value:.4g}'


def run(args, say):
    """Identify; return (result, output path). Raises Refused."""
    nominal = nominal_params(args)
    options = ident.Options(torque_limit=args.torque_limit, cutoff_hz=args.cutoff_hz,
                            holdout=args.holdout, stick_velocity=args.stick_velocity,
                            max_condition=args.max_condition, min_duration=args.min_duration)
    for name, value, lo, hi in (('--torque-limit', args.torque_limit, 0.0, None),
                                ('--cutoff-hz', args.cutoff_hz, 0.0, None),
                                ('--holdout', args.holdout, 0.0, 0.9),
                                ('--stick-velocity', args.stick_velocity, -1e-300, None),
                                ('--max-condition', args.max_condition, 1.0, None),
                                ('--min-duration', args.min_duration, -1e-300, None)):
        if not np.isfinite(value) or value <= lo or (hi is not None and value > hi):
            raise Refused(f'{name} must be > {lo:g}' + (f' and <= {hi:g}' if hi else '')
                          + f', got {value}')
    say(f'reading {args.bag} ({args.topic}) ...')
    rec, names = read_recording(args.bag, args.topic)
    say(f'joints {names[:2]}, nominal plant: '
        + ('standing up, gravity ' + str(list(nominal.gravity_direction))
           if nominal.gravity_direction else 'flat (no gravity)'))
    try:
        result = ident.identify(rec, nominal, options=options, progress=say)
    except ident.IdentificationError as exc:
        raise Refused(str(exc)) from None
    bag = Path(args.bag)
    out = Path(args.out) if args.out else \
        bag.parent / f'{bag.name.rstrip("/").removesuffix(".mcap").removesuffix(".db3")}' \
        '_identified.yaml'
    header = [f'plant.* identified by `ros2 run fivebar_bringup identify` from {bag}',
              f'({result.duration:.1f} s at {result.rate_hz:.0f} Hz, condition number '
              f'{result.condition:.1f}); load with',
              '  ros2 run fivebar_daq fake_hardware_node --ros-args --params-file <this file>']
    try:
        ident.write_identified(out, result.params, header, result.summary())
    except OSError as exc:
        raise Refused(f'cannot write {out}: {exc.strerror or exc}') from None
    return result, out


def main(argv=None):
    """Identify the bag; 0 on success, 2 with one line on stderr for bad input or refusal."""
    args = parse_args(cli.tool_argv(NAME, argv))
    say = cli.progress(NAME)

    try:
        result, out = run(args, say)
    except Refused as exc:
        print(f'{NAME}: refused: {exc}', file=sys.stderr)
        return 2
    for line in format_table(result):
        print(line)
    val = result.validation
    for key, label in (('free_run', 'free run'), ('prediction', 'prediction')):
        if key in val:
            v = val[key]
            span = (f'{v["seconds"]:g} s, within 0.05 rad for {v["within_0.05_rad_s"]:g} s'
                    if key == 'free_run' else f'{v["horizon_s"]:g} s horizon')
            print(f'validation, {label} ({span}): VAF {v["vaf_percent"][0]:.2f} / '
                  f'{v["vaf_percent"][1]:.2f} %, RMS {v["rms_rad"][0]:.2e} / '
                  f'{v["rms_rad"][1]:.2e} rad (theta1 / theta2)')
    print(f'condition number {result.condition:.1f}, {result.rows} rows of '
          f'{2 * result.samples}, effort shift {result.shift:+g} samples')
    summary = result.summary()
    print(f'not identifiable: {summary["not_identifiable"]}')
    for note in result.notes:
        print(f'note: {note}')
    print(f'wrote {out}')
    return 0


if __name__ == '__main__':  # pragma: no cover
    sys.exit(main())
