"""
Tests of ``ros2 run fivebar_bringup tune`` and of its result on the live graph.

The tool runs in-process on a one-point grid (the search itself is fivebar_analysis's
test_tuning); the graph test loads the repository's ``config/tuned.yaml`` into
pid_controller_node with ``--params-file`` beside fake_hardware_node and runs the thesis step
(bench/bench_tuning.py's :func:`graph_run`, on the test harness).
"""

import importlib.util
import math
import os

from fivebar_bringup import tune
from fivebar_controller.controller import FiveBarController
from fivebar_controller.params import node_spec
from fivebar_kinematics import rig
from fivebar_kinematics.kinematics import FiveBarKinematics
import numpy as np
import pytest
import yaml

HERE = os.path.dirname(os.path.abspath(__file__))
SRC = os.path.normpath(os.path.join(HERE, '..', '..'))
TUNED = os.path.join(SRC, 'fivebar_controller', 'config', 'tuned.yaml')
BENCH = os.path.join(SRC, 'fivebar_analysis', 'bench', 'bench_tuning.py')
ONE_POINT = ['--kp', '0.05', '--ki', '0.1', '--kd', '0.003', '--speed', '0.3',
             '--finalists', '1', '--duration', '3']


def _bench():
    """Import bench_tuning (a script beside fivebar_analysis, not a package module)."""
    spec = importlib.util.spec_from_file_location('bench_tuning', BENCH)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _params(path):
    with open(path, encoding='utf-8') as f:
        return yaml.safe_load(f)['/**']['ros__parameters']


def test_tune_writes_a_loadable_params_file_from_a_plant_file(tmp_path, capsys):
    plant = tmp_path / 'identified.yaml'
    plant.write_text('/**:\n  ros__parameters:\n    plant.rotor_inertia: [6.0e-06, 6.0e-06]\n'
                     '    plant.coulomb_friction: [0.0012, 0.0012]\n'
                     '    plant.static_friction: [0.0014, 0.0014]\n')
    out = tmp_path / 'tuned.yaml'
    assert tune.main([str(plant), '--out', str(out)] + ONE_POINT) == 0
    text = capsys.readouterr().out
    assert 'tune: 1 of 1 gain sets meet GM' in text and f'wrote {out}' in text
    params = _params(out)
    assert params['plant.rotor_inertia'] == [6.0e-06, 6.0e-06]  # the model it was tuned on
    assert params['plant.coulomb_friction'] == [0.0012, 0.0012]
    assert params['kp'] == 0.05 and params['approach'] == 'min_jerk'
    # every name and value is one pid_controller_node accepts, and builds the controller
    spec = node_spec()
    core = FiveBarController.from_values(spec.validate(params, base=spec.defaults()))
    assert core.inertia_reference == params['inertia_reference'] and core.feedforward == 1.0
    assert out.read_text(encoding='utf-8').startswith('# Position controller tuned by')


def test_tune_refuses_bad_input_with_one_line(tmp_path, capsys):
    cases = (
        [str(tmp_path / 'missing.yaml')],
        ['--kp', 'abc'],
        ['--speed', '0'],
        ['--duration', 'nan'],
    )
    for argv in cases:
        assert tune.main(argv + ['--out', str(tmp_path / 'x.yaml')]) == 2, argv
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith('tune: refused: '), (argv, err)
    bad = tmp_path / 'bad.yaml'
    bad.write_text('/**:\n  ros__parameters:\n    plant.link_mass: [1.0, 2.0]\n')
    assert tune.main([str(bad), '--out', str(tmp_path / 'y.yaml')] + ONE_POINT) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1
    assert not (tmp_path / 'x.yaml').exists() and not (tmp_path / 'y.yaml').exists()


def test_tune_refuses_when_no_candidate_meets_the_margins(tmp_path, capsys):
    argv = ONE_POINT[:]
    argv[argv.index('--kd') + 1] = '0.05'  # Kd 0.05 at J0: crossover far beyond the delay's
    assert tune.main(argv + ['--out', str(tmp_path / 'z.yaml')]) == 2
    assert 'no gain set of the grid meets the stability margins' in capsys.readouterr().err


def test_the_committed_tuned_file_is_the_tools_output():
    text = open(TUNED, encoding='utf-8').read()
    assert text.startswith('# Position controller tuned by `ros2 run fivebar_bringup tune`')
    params = _params(TUNED)
    spec = node_spec()
    spec.validate(params, base=spec.defaults())


def _rest_band_mm(target, counts=2):
    """
    Return the end-effector distance (mm) of ``counts`` encoder counts on both joints at target.

    The feed-forward stops pushing within two counts of the target, and the stick-slip end
    state of the integral lies anywhere in that band: two runs' resting points may differ by it.
    """
    kin = FiveBarKinematics()
    jac = kin.jacobian(kin.inverse(target))
    return 1e3 * counts * rig.ENCODER_RESOLUTION * float(np.sum(np.linalg.norm(jac, axis=0)))


def _misses(predicted, graph):
    """Return the goals and predictions a graph run misses (empty: it meets them all)."""
    achieved = graph.summary()
    misses = []
    # the goals of issue #13 item 4 (thesis law: 4.2 s, 10 %, 0.78 mm)
    if not achieved['settling_time_s'] < 1.0:
        misses.append(f'settling {achieved["settling_time_s"]:.3f} s >= 1 s')
    if not achieved['overshoot_pct'] < 2.0:
        misses.append(f'overshoot {achieved["overshoot_pct"]:.2f} % >= 2 %')
    if not achieved['ss_error_mm'] < 0.1:
        misses.append(f'steady-state error {achieved["ss_error_mm"]:.3f} mm >= 0.1 mm')
    # predicted vs achieved within 10 %. The graph's settling instant is known to the spacing
    # of the states the probe received (a loaded probe misses some), so that spacing is added.
    t = graph.t
    settle = achieved['settling_time_s']
    i = int(np.searchsorted(t, settle)) if math.isfinite(settle) else 0
    spacing = float(np.max(np.diff(t[max(i - 1, 0):i + 2]))) if t.size > 2 else 0.0
    if not abs(settle - predicted['settling_time_s']) <= \
            0.1 * predicted['settling_time_s'] + spacing:
        misses.append(f'settling {settle:.3f} s vs predicted '
                      f'{predicted["settling_time_s"]:.3f} s')
    if not abs(achieved['rise_time_s'] - predicted['rise_time_s']) <= \
            0.1 * predicted['rise_time_s']:
        misses.append(f'rise {achieved["rise_time_s"]:.3f} s vs predicted '
                      f'{predicted["rise_time_s"]:.3f} s')
    # Overshoot and steady-state error are small numbers, compared absolutely. The overshoot
    # (0.4 % of 120 mm, half a millimetre) within 15 % of the 2 % bound: the graph's plant runs
    # on its own clock and an answer that misses a DAQ cycle adds a period of delay now and
    # then, which the lock-step prediction does not (the thesis law's overshoot differs by
    # about a point, 12 %, the same way: docs/tuning.md); the resting error within the rest
    # band's two encoder counts.
    if not abs(achieved['overshoot_pct'] - predicted['overshoot_pct']) <= 0.3:
        misses.append(f'overshoot {achieved["overshoot_pct"]:.2f} % vs predicted '
                      f'{predicted["overshoot_pct"]:.2f} %')
    if not abs(achieved['ss_error_mm'] - predicted['ss_error_mm']) <= \
            _rest_band_mm(rig.THESIS_STEP_TARGET) + 1e-9:
        misses.append(f'steady-state error {achieved["ss_error_mm"]:.3f} mm vs predicted '
                      f'{predicted["ss_error_mm"]:.3f} mm')
    return misses


def test_the_tuned_file_meets_the_goals_through_the_ros_graph():
    bench = _bench()
    params = bench.load_params(TUNED)
    duration = 4.0
    predicted = bench.offline_run(params, duration=duration).summary()
    # A run in which the DAQ zeroed the output (its 50 ms command watchdog: the controller's
    # answers came late, a starved process on the loaded machine) is not a run of the tuned law
    # on the graph's timing: if it misses something it is run again (up to six runs). A miss
    # with the output applied throughout fails at once; so does a graph that never holds.
    disturbed = []
    for _ in range(6):
        graph = bench.graph_run(params, duration=duration, log=lambda line: None,
                                params_file=TUNED)
        misses = _misses(predicted, graph)
        detail = f'predicted {predicted}\nachieved {graph.summary()}\nnotes {graph.notes}'
        if not misses:
            break
        assert graph.notes['not_applied'] > 0, f'{misses}\n{detail}'
        disturbed.append((misses, graph.notes))
    else:
        pytest.fail(f'the output was not applied in every run (starved graph): {disturbed}')
    assert graph.notes['joint_states'] > 0.5 * graph.notes['expected_messages'], detail
