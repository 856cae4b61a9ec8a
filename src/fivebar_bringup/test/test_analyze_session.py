"""Tests of analyze_session on synthetic bags made with bagio from a simulated step response."""

import csv
import json
import math
import os
import subprocess
import sys

from fivebar_analysis import metrics
from fivebar_kinematics import rig
from fivebar_kinematics.kinematics import FiveBarKinematics
import numpy as np
import pytest

from fivebar_bringup import analyze_session, bagio

RATE = 200.0
STEP_S = 3.0
TARGETS = ((0.04, 0.0731), (0.07, 0.13))
T0 = 1_700_000_000_000_000_000


def simulate(targets=TARGETS, step_s=STEP_S, rate=RATE, inertia=2e-4, damping=2e-4,
             kp=rig.THESIS_KP, ki=rig.THESIS_KI, kd=rig.THESIS_KD, wall=False):
    """
    Simulate a joint PID on two damped inertias (torque clamped); return arrays per sample.

    Starts at the 90°/90° home and steps to each target in turn (desired angles from inverse
    kinematics). With ``wall``, a virtual wall below y = 0.1 m is "rendered" (a spring force
    on the penetration) to exercise the force figure.
    """
    kin = FiveBarKinematics()
    dt = 1.0 / rate
    theta = np.array(rig.HOME_ANGLES, dtype=float)
    omega = np.zeros(2)
    integ = np.zeros(2)
    prev = None
    out = {k: [] for k in ('t', 'theta', 'omega', 'goal', 'err', 'integ', 'deriv', 'tau',
                           'volts', 'sat', 'target', 'ee', 'new', 'pen', 'force')}
    k = 0
    for point in targets:
        goal = kin.inverse(np.asarray(point, dtype=float))
        for i in range(int(round(step_s * rate))):
            err = goal - theta
            prev = err if prev is None else prev
            integ = integ + err * dt
            deriv = (err - prev) / dt
            prev = err
            raw = kp * err + ki * integ + kd * deriv
            tau = np.clip(raw, -rig.TORQUE_LIMIT, rig.TORQUE_LIMIT)
            ee = kin.forward(theta)
            pen = max(0.0, 0.1 - ee[1]) if wall else 0.0
            for key, value in (('t', k * dt), ('theta', theta), ('omega', omega), ('goal', goal),
                               ('err', err), ('integ', integ), ('deriv', deriv), ('tau', tau),
                               ('volts', rig.torque_to_volts(tau)), ('sat', raw != tau),
                               ('target', np.asarray(point, dtype=float)), ('ee', ee),
                               ('new', i == 0), ('pen', pen), ('force', (0.0, 200.0 * pen))):
                out[key].append(np.array(value, dtype=float) if key not in ('new', 'sat')
                                else value)
            for _ in range(10):
                omega = omega + (tau - damping * omega) / inertia * dt / 10
                theta = theta + omega * dt / 10
            k += 1
    return {key: np.array(v) for key, v in out.items()}


def write_bag(path, sim, storage='mcap', target_in_state=True):
    """Write ``sim`` as a session bag like the controller and the DAQ would publish it."""
    w = bagio.open_writer(path, storage)
    nan3 = (math.nan, math.nan, math.nan)
    with w:
        for i in range(sim['t'].size):
            ns = T0 + int(round(sim['t'][i] * 1e9))
            if sim['new'][i]:
                w.write_msg(bagio.TARGET, ns - 2_000_000,
                            bagio.point_stamped(ns - 2_000_000, sim['target'][i]))
            w.write_msg(bagio.JOINT_STATES, ns + 100_000, bagio.joint_state(
                ns, position=sim['theta'][i], velocity=sim['omega'][i], effort=sim['tau'][i]))
            w.write_msg(bagio.CONTROLLER_STATE, ns + 400_000, bagio.controller_state(
                ns, desired=sim['goal'][i], measured=sim['theta'][i], error=sim['err'][i],
                velocity=sim['omega'][i], integral=sim['integ'][i], derivative=sim['deriv'][i],
                torque=sim['tau'][i], voltage=sim['volts'][i], saturated=sim['sat'][i],
                target=sim['target'][i] if target_in_state else nan3,
                end_effector=sim['ee'][i], cartesian_error=sim['target'][i] - sim['ee'][i],
                force_rendered=sim['force'][i], force_commanded=sim['force'][i],
                wall_penetration=sim['pen'][i]))
            w.write_msg(bagio.EFFORT_COMMAND, ns + 450_000,
                        bagio.joint_state(ns, effort=sim['tau'][i]))
    return path


def expected_rows(sim, rate):
    """Compute the per-step metrics straight from the simulated arrays (no bag involved)."""
    rows = []
    starts = list(np.flatnonzero(sim['new'])) + [sim['t'].size]
    for a, b in zip(starts[:-1], starts[1:]):
        sl = slice(a, b)
        volts = sim['volts'][sl]
        sat = (np.abs(volts) >= rig.VOLTAGE_LIMIT - 1e-6) | sim['sat'][sl]
        rows.append(metrics.step_response_summary(
            sim['t'][sl] - sim['t'][a], sim['theta'][sl], sim['theta'][a], sim['goal'][b - 1],
            ee=sim['ee'][sl], ee0=sim['ee'][a], ee_target=sim['target'][a],
            velocity=sim['omega'][sl], voltage=volts, voltage_limit=rig.VOLTAGE_LIMIT,
            saturated=sat, nominal_rate=rate))
    return rows


@pytest.fixture(scope='module')
def sim():
    """Return the two-step simulated session."""
    return simulate()


def run_main(capsys, *argv):
    """Run analyze_session.main in-process; return (code, stdout, stderr)."""
    code = analyze_session.main([str(a) for a in argv])
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def compare(actual, expected):
    """Assert two metric values agree (NaN and None/'nan' mean the same)."""
    if expected is None or (isinstance(expected, float) and math.isnan(expected)):
        assert actual in (None, 'nan') or (isinstance(actual, float) and math.isnan(actual))
    else:
        assert float(actual) == pytest.approx(float(expected), rel=1e-9, abs=1e-12)


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_two_steps_files_and_metrics(tmp_path, capsys, sim, storage):
    """Two target steps: figures, CSV and JSON written; metrics equal metrics.py's."""
    bag = write_bag(tmp_path / 'bag', sim, storage)
    out = tmp_path / 'out'
    code, stdout, stderr = run_main(capsys, bag, '--out', out)
    assert code == 0, stderr
    for name in analyze_session.FIGURES:
        assert (out / name).stat().st_size > 10_000, name
    assert not (out / analyze_session.FORCE_FIGURE).exists()
    doc = json.loads((out / 'metrics.json').read_text())
    with open(out / 'metrics.csv', newline='') as stream:
        table = list(csv.DictReader(stream))
    assert len(doc['steps']) == len(table) == 2
    assert doc['counts'][bagio.JOINT_STATES] == sim['t'].size
    rate = doc['nominal_rate_hz']
    assert rate == pytest.approx(RATE, rel=1e-6)
    expected = expected_rows(sim, rate)
    for k, (js_row, csv_row, exp) in enumerate(zip(doc['steps'], table, expected)):
        assert js_row['step'] == k and int(csv_row['step']) == k
        assert js_row['t_start_s'] == pytest.approx(k * STEP_S, abs=1e-9)
        assert js_row['target_x_m'] == pytest.approx(TARGETS[k][0])
        assert js_row['source'] == 'controller_state'
        assert js_row['unanswered_joint_states'] == 0
        for key in metrics.SUMMARY_COLUMNS + ('theta1_rise_time_s', 'theta2_ss_error_deg'):
            compare(js_row[key], exp[key])
            compare(csv_row[key], exp[key])
    # The simulated steps really move: the metrics are finite where they must be.
    first, second = doc['steps']
    assert 0.0 < first['rise_time_s'] < STEP_S
    assert 0.0 < first['peak_voltage_v'] < rig.VOLTAGE_LIMIT and first['saturation_time_s'] == 0
    # clamped at the torque limit (rig.TORQUE_LIMIT, 0.1 N·m: 9.135 V, below the ±9.5 V clamp)
    assert second['peak_voltage_v'] == pytest.approx(float(rig.torque_to_volts(rig.TORQUE_LIMIT)))
    assert second['saturation_time_s'] > 0.0
    assert first['loop_rate_hz'] == pytest.approx(RATE, rel=1e-6)
    assert set(doc['figures']) == {str(out / n) for n in analyze_session.FIGURES}
    # The table is printed with one line per step, and the output paths.
    assert 'rise_time_s' in stdout and str(out / 'metrics.csv') in stdout
    lines = stdout.splitlines()
    header = next(i for i, line in enumerate(lines) if 'rise_time_s' in line)
    assert lines[header + 1].split()[0] == '0' and lines[header + 2].split()[0] == '1'


def test_partial_session_is_analysed_as_far_as_it_goes(tmp_path, capsys, sim):
    """A session cut 0.4 s into its second step: two rows, the unfinished metrics NaN."""
    n = int((STEP_S + 0.4) * RATE)
    cut = {k: v[:n] for k, v in sim.items()}
    bag = write_bag(tmp_path / 'bag', cut)
    code, stdout, _ = run_main(capsys, bag, '--out', tmp_path / 'out', '--no-plots')
    assert code == 0
    doc = json.loads((tmp_path / 'out' / 'metrics.json').read_text())
    assert len(doc['steps']) == 2
    second = doc['steps'][1]
    assert second['settling_time_s'] is None and 'settling_time' in second['reasons']
    assert second['samples'] == n - int(STEP_S * RATE)
    assert doc['figures'] == []
    assert 'step 1:' in stdout


def test_a_final_state_without_angles_does_not_spoil_the_last_step(tmp_path, capsys, sim):
    """A controller that stops publishes a last state with NaN angles: the metrics hold."""
    last = {k: v.copy() for k, v in sim.items()}
    for key in ('theta', 'goal', 'err', 'ee'):
        last[key] = last[key].astype(float)
        last[key][-1] = np.nan
    whole = tmp_path / 'whole'
    run_main(capsys, write_bag(tmp_path / 'bag0', sim), '--out', whole, '--no-plots')
    code, _, _ = run_main(capsys, write_bag(tmp_path / 'bag', last), '--out', tmp_path / 'out',
                          '--no-plots')
    assert code == 0
    expected = json.loads((whole / 'metrics.json').read_text())['steps'][1]
    second = json.loads((tmp_path / 'out' / 'metrics.json').read_text())['steps'][1]
    assert second['target_theta1_deg'] == pytest.approx(expected['target_theta1_deg'])
    for key in ('theta1_ss_error_deg', 'ss_error_deg', 'rise_time_s', 'settling_time_s'):
        assert second[key] is not None, (key, second['reasons'])
        assert second[key] == pytest.approx(expected[key], rel=0.05, abs=1e-3), key


def test_steps_from_the_target_topic(tmp_path, capsys, sim):
    """Without a target in controller_state, the steps come from /fivebar/target."""
    bag = write_bag(tmp_path / 'bag', sim, target_in_state=False)
    session = bagio.read_session(bag)
    steps = analyze_session.find_steps(session)
    assert [s.source for s in steps] == ['target_topic'] * 2
    assert [s.i0 for s in steps] == [0, int(STEP_S * RATE)]
    np.testing.assert_allclose(steps[1].target, TARGETS[1])


def test_force_figure_when_forces_were_rendered(tmp_path, capsys):
    """A session with wall penetration and rendered force gets the force figure."""
    sim = simulate(targets=((0.04, 0.0731),), step_s=1.5, wall=True)
    assert sim['pen'].max() > 0.0
    bag = write_bag(tmp_path / 'bag', sim)
    code, stdout, _ = run_main(capsys, bag)
    assert code == 0
    out = tmp_path / 'bag_analysis'   # the default output directory
    assert (out / analyze_session.FORCE_FIGURE).stat().st_size > 10_000
    assert f'figure: {out / analyze_session.FORCE_FIGURE}' in stdout


def test_workspace_mask_is_the_reachable_set():
    """The workspace grid contains the thesis' home and step points, not the base line."""
    xs, ys, mask = analyze_session.workspace_mask(resolution=0.002)

    def at(x, y):
        return mask[int(np.argmin(np.abs(ys - y))), int(np.argmin(np.abs(xs - x)))]
    assert at(*rig.THESIS_STEP_TARGET) and at(0.04, 0.19)
    assert not at(0.04, 0.25) and not at(-0.15, 0.02)
    assert 0.05 < mask.mean() < 0.6


def bad_bags(tmp_path, sim):
    """Make one bag per failure kind; return {kind: (path, text the error must name)}."""
    cases = {}
    (tmp_path / 'notabag').mkdir()
    (tmp_path / 'notabag' / 'readme.txt').write_text('no bag here')
    cases['not a bag'] = (tmp_path / 'notabag', 'not a rosbag2 bag')
    bagio.open_writer(tmp_path / 'empty').close()
    cases['empty'] = (tmp_path / 'empty', 'empty bag')
    w = bagio.open_writer(tmp_path / 'missing', topics={
        bagio.JOINT_STATES: 'sensor_msgs/msg/JointState'})
    with w:
        w.write_msg(bagio.JOINT_STATES, T0, bagio.joint_state(T0, position=(1, 2)))
    cases['missing'] = (tmp_path / 'missing', 'missing topic /fivebar/controller_state')
    write_bag(tmp_path / 'truncated', {k: v[:200] for k, v in sim.items()})
    f = tmp_path / 'truncated' / 'truncated.mcap'
    f.write_bytes(f.read_bytes()[:f.stat().st_size // 2])
    cases['truncated'] = (tmp_path / 'truncated', 'truncated')
    cases['nonexistent'] = (tmp_path / 'nope', 'does not exist')
    return cases


def test_bad_bags_one_line_exit_2(tmp_path, capsys, sim):
    """Each kind of unusable bag: exit code 2 and one line on stderr naming the problem."""
    for kind, (path, text) in bad_bags(tmp_path, sim).items():
        code, stdout, stderr = run_main(capsys, path, '--out', tmp_path / f'out_{kind}')
        assert code == 2, kind
        lines = stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith('analyze_session: '), (kind, stderr)
        assert text in lines[0], (kind, lines[0])
        assert stdout == ''
        assert not (tmp_path / f'out_{kind}').exists()


def test_command_line_exit_codes(tmp_path, sim):
    """Run as a program: 0 on a good bag, 2 and one stderr line on a bad one."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in sys.path if p),
               MPLBACKEND='Agg')
    bag = write_bag(tmp_path / 'bag', {k: v[:300] for k, v in sim.items()})
    cmd = [sys.executable, '-m', 'fivebar_bringup.analyze_session']
    good = subprocess.run(cmd + [str(bag), '--no-plots'], env=env, capture_output=True,
                          text=True, timeout=120)
    assert good.returncode == 0, good.stderr
    assert 'metrics.csv' in good.stdout
    bad = subprocess.run(cmd + [str(tmp_path / 'missing')], env=env, capture_output=True,
                         text=True, timeout=120)
    assert bad.returncode == 2
    assert bad.stderr.strip().count('\n') == 0 and 'does not exist' in bad.stderr
