"""
Tests of the gain study: the thesis' qualitative findings (chapter 3) on the offline runs.

The runs are the study's own (``gain_study.SWEEPS``), full 20 s steps on the plant's default
parameters, so the assertions are about the same numbers the CLI prints. One test runs the CLI
for a short duration and checks what it writes; one runs the step through the ROS transport
(``bench/bench_ros_transport.py``, on the test harness) and compares it with the offline run.
"""

import csv
from concurrent.futures import ProcessPoolExecutor
import importlib.util
import math
import os

from fivebar_analysis import gain_study
from fivebar_analysis.gain_study import findings, SWEEPS
from fivebar_analysis.offline import simulate_step
from fivebar_controller.pid import PidConfig
from fivebar_kinematics import rig
import pytest

#: The runs the findings need: (sweep, gain value).
NEEDED = (('kp', 0.01), ('kp', 0.1), ('kd', 0.0), ('kd', 0.005), ('kd', 0.016),
          ('ki', 0.0), ('ki', 0.01))
PNG_MAX_BYTES = 150 * 1024
BENCH = os.path.join(os.path.dirname(os.path.abspath(__file__)), '..', 'bench',
                     'bench_ros_transport.py')


def _bench():
    """Import the ROS-transport bench (a script beside the package, not a package module)."""
    spec = importlib.util.spec_from_file_location('bench_ros_transport', BENCH)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _one(item):
    """Simulate one sweep point and return its metric row (runs in a worker process)."""
    name, value = item
    sweep = SWEEPS[name]
    run = simulate_step(sweep.config(value), label=sweep.label(value))
    return gain_study.summary_row(name, run)


@pytest.fixture(scope='module')
def rows():
    """Return {(sweep, value): metric row} of the runs the findings need (20 s each)."""
    with ProcessPoolExecutor(max_workers=2) as pool:
        result = list(pool.map(_one, NEEDED))
    return dict(zip(NEEDED, result))


def test_sweeps_are_the_thesis_ones():
    assert SWEEPS['kp'].values == (0.01, 0.03, 0.05, 0.1)
    assert dict(SWEEPS['kp'].held) == {'kd': 0.005, 'ki': 0.0}
    assert SWEEPS['kd'].values == (0.0, 0.005, 0.016)
    assert dict(SWEEPS['kd'].held) == {'kp': 0.06, 'ki': 0.04}
    assert SWEEPS['ki'].values == (0.0, 0.002, 0.01)
    # not printed in the thesis: our choice, stated in the output
    assert dict(SWEEPS['ki'].held) == {'kp': 0.06, 'kd': 0.005}
    assert 'chosen' in SWEEPS['ki'].held_source
    thesis = PidConfig.thesis()
    for sweep in SWEEPS.values():
        for value in sweep.values:
            cfg = sweep.config(value)
            assert getattr(cfg, sweep.gain) == value
            # the thesis' law, only the gains replaced
            for name in ('derivative_on', 'derivative_filter_tau', 'anti_windup',
                         'torque_limit', 'integral_limit'):
                assert getattr(cfg, name) == getattr(thesis, name), name


def test_kp_0_1_settles_faster_than_kp_0_01(rows):
    hi, lo = rows[('kp', 0.1)], rows[('kp', 0.01)]
    # 2 % band around the target: Kp = 0.1 gets there, Kp = 0.01 never does (or later)
    assert math.isfinite(hi['settling_time_s'])
    assert math.isnan(lo['settling_time_s']) or lo['settling_time_s'] > hi['settling_time_s']
    # and its motion also comes to rest sooner, much closer to the target
    assert hi['settling_final_s'] < lo['settling_final_s']
    assert hi['ss_error_mm'] < 0.5 * lo['ss_error_mm']
    assert hi['rise_time_s'] < 0.2
    assert hi['peak_velocity_rad_s'] > lo['peak_velocity_rad_s']


def test_kd_0_overshoots_more_than_kd_0_005(rows):
    assert rows[('kd', 0.0)]['overshoot_pct'] > rows[('kd', 0.005)]['overshoot_pct']


def test_kd_0_016_settles_slower_than_kd_0_005(rows):
    slow, mid = rows[('kd', 0.016)], rows[('kd', 0.005)]
    assert math.isfinite(mid['settling_time_s'])
    assert math.isnan(slow['settling_time_s']) or slow['settling_time_s'] > mid['settling_time_s']
    assert slow['rise_time_s'] > mid['rise_time_s']


def test_ki_0_leaves_a_larger_residual_error_than_ki_0_01(rows):
    none, some = rows[('ki', 0.0)], rows[('ki', 0.01)]
    assert none['ss_error_mm'] > some['ss_error_mm']
    assert none['ss_error_deg'] > some['ss_error_deg']


def test_findings_report_holds_and_can_fail(rows):
    table = list(rows.values())
    result = findings(table)
    assert len(result) == 6
    assert all(f['holds'] is True for f in result), result
    # the same check on swapped numbers reports a failure
    swapped = [dict(r) for r in table]
    for r in swapped:
        if r['sweep'] == 'ki':
            r['ss_error_mm'] = 1.0 if r['ki'] == 0.0 else 2.0
    ki = [f for f in findings(swapped) if f['statement'].startswith('Ki')]
    assert ki[0]['holds'] is False
    missing = findings([r for r in table if r['sweep'] != 'kd'])
    assert [f['holds'] for f in missing if f['statement'].startswith('Kd')] == [None, None]
    # a run that never settles is the slower one, and cannot be the faster one
    never = [dict(r) for r in table]
    for r in never:
        if r['sweep'] == 'kp' and r['kp'] == 0.1:
            r['settling_time_s'] = math.nan
    kp = [f for f in findings(never) if f['statement'].startswith('Kp sweep: settles')]
    assert kp[0]['holds'] is False and 'never' in kp[0]['detail']


def _read_csv(path):
    with open(path, newline='', encoding='utf-8') as stream:
        return list(csv.DictReader(stream))


def test_cli_writes_the_csv_and_the_figures(tmp_path, capsys):
    out = tmp_path / 'study'
    code = gain_study.main(['--out', str(out), '--duration', '0.5', '--sweep', 'all',
                            '--dpi', '60'])
    assert code == 0
    printed = capsys.readouterr().out
    assert 'Kp = 0.06, Kd = 0.005' in printed and 'chosen' in printed
    table = _read_csv(out / 'gain_study.csv')
    assert len(table) == 10
    expected = [(name, value) for name, sweep in SWEEPS.items() for value in sweep.values]
    assert [(r['sweep'], float(r[SWEEPS[r['sweep']].gain])) for r in table] == expected
    for column in ('rise_time_s', 'settling_time_s', 'overshoot_pct', 'ss_error_mm',
                   'ss_error_deg', 'peak_velocity_rad_s', 'peak_voltage_v',
                   'saturation_time_s'):
        assert column in table[0]
        for r in table:
            float(r[column])  # a number or 'nan'
    for r in table:
        assert float(r['duration_s']) == pytest.approx(0.5)
        assert 0.0 < float(r['peak_voltage_v']) <= rig.VOLTAGE_LIMIT
    pngs = sorted(p.name for p in out.glob('*.png'))
    assert pngs == sorted(f'{s}_{q}.png' for s in SWEEPS for q in gain_study.FIGURES)
    for name in pngs:
        data = (out / name).read_bytes()
        assert data[:8] == b'\x89PNG\r\n\x1a\n'
        assert 1000 < len(data) <= PNG_MAX_BYTES


def test_cli_refuses_bad_arguments(tmp_path, capsys):
    assert gain_study.main(['--out', str(tmp_path), '--duration', '-1']) == 2
    assert gain_study.main(['--out', str(tmp_path), '--plant', 'no_such_field=1']) == 2
    assert gain_study.main(['--out', str(tmp_path), '--plant', 'static_friction']) == 2
    assert not os.listdir(tmp_path)


def test_cli_plant_override_reaches_the_plant(tmp_path):
    # static friction above the torque limit: nothing can move
    stuck = ['--plant', 'coulomb_friction=[0.1, 0.1]', '--plant', 'static_friction=0.11']
    assert gain_study.main(['--out', str(tmp_path), '--duration', '0.3', '--sweep', 'kp',
                            '--no-figures'] + stuck) == 0
    table = _read_csv(tmp_path / 'gain_study.csv')
    assert all(float(r['peak_velocity_rad_s']) == 0.0 for r in table)
    assert not list(tmp_path.glob('*.png'))


def test_ros_transport_run_agrees_with_the_offline_run():
    config = PidConfig.thesis()
    duration = 3.0
    ros = _bench().ros_run(config, duration=duration, log=lambda text: None)
    offline = simulate_step(config, duration=duration)
    a, b = offline.summary(), ros.summary()
    detail = f'offline {a}\nros {b}\nnotes {ros.notes}'
    assert ros.notes['messages'] > 0.8 * ros.notes['expected_messages'], detail
    # the first answer (no derivative, no integral yet) is the same law on the same error
    assert ros.torque[0] == pytest.approx(offline.torque[0], abs=1e-12), (ros.torque[:3],
                                                                          offline.torque[:3])
    # the response: the transport adds stamp jitter only (the plant is lock-stepped)
    assert b['rise_time_s'] == pytest.approx(a['rise_time_s'], rel=0.2), detail
    assert b['overshoot_pct'] == pytest.approx(a['overshoot_pct'], abs=5.0), detail
    assert gain_study.run_difference(offline, ros) < 0.015, detail
    assert ros.desired[0] == pytest.approx(offline.desired[0], abs=1e-12)
    assert ros.start_angles == pytest.approx(rig.HOME_ANGLES, abs=1e-12)
