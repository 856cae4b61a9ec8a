"""Tests of the model-based tuning core (fivebar_analysis.tuning; offline, no ROS)."""

import math
import os

import control
from fivebar_analysis import tuning
from fivebar_dynamics.plant import FiveBarPlant, PlantParams
from fivebar_kinematics import rig
import numpy as np
import pytest
import yaml

TUNED = os.path.join(os.path.dirname(os.path.abspath(__file__)), '..', '..',
                     'fivebar_controller', 'config', 'tuned.yaml')
T = 1.0 / rig.RATE_HZ


def _tuned_candidate():
    with open(TUNED, encoding='utf-8') as f:
        p = yaml.safe_load(f)['/**']['ros__parameters']
    return tuning.Candidate(p['kp'], p['ki'], p['kd'], p['approach_speed'],
                            p['inertia_reference'], p['feedforward'], p['derivative_on'],
                            p['anti_windup'])


@pytest.mark.parametrize('k', [0.1, 0.3, 0.6])
def test_margins_of_a_known_loop(k):
    # L(z) = k / (z (z - 1)): an integrator with one period of delay. On the unit circle
    # |z - 1| = 2 sin(θ/2) and arg L = -(π/2 + 3θ/2), so the gain crossover is
    # θc = 2 asin(k/2), PM = 90° - 1.5 θc, and the phase crossover θ = π/3 gives GM = 1/k.
    loop = control.tf([k], [1.0, -1.0, 0.0], T)
    m = tuning.loop_margins(loop)
    theta_c = 2.0 * math.asin(k / 2.0)
    assert m.stable
    assert m.phase_margin_deg == pytest.approx(90.0 - math.degrees(1.5 * theta_c), abs=0.05)
    assert m.gain_margin_db == pytest.approx(-20.0 * math.log10(k), abs=0.05)
    assert m.crossover_rad_s == pytest.approx(theta_c / T, rel=1e-3)
    assert m.gain_reduction_db == -math.inf  # nothing below: no conditional stability


def test_a_loop_beyond_its_gain_margin_is_unstable():
    m = tuning.loop_margins(control.tf([1.2], [1.0, -1.0, 0.0], T))
    assert not m.stable and not m.ok()


def test_loop_transfer_is_the_zoh_plant_with_the_delay_and_the_pid():
    # b = 0: P(z) = T² (z + 1) / (2 J (z - 1)²); the PID: Kp + Ki T z/(z - 1) + Kd (z - 1)/(T z)
    kp, ki, kd, j = 0.05, 0.1, 0.003, 1e-4
    loop = tuning.loop_transfer(kp, ki, kd, j)
    for w in (1.0, 10.0, 60.0, 300.0):
        z = np.exp(1j * w * T)
        plant = T ** 2 * (z + 1) / (2 * j * (z - 1) ** 2)
        pid = kp + ki * T * z / (z - 1) + kd * (z - 1) / (T * z)
        expected = pid * plant / z
        assert complex(loop(z)) == pytest.approx(expected, rel=1e-6)


def test_the_scheduled_loop_of_the_tuned_file_meets_the_margins_at_every_corner():
    cand = _tuned_candidate()
    worst, rows = tuning.candidate_margins(cand)
    assert len(rows) == 2 * (1 + len(tuning.CORNERS))  # both viscous ends at every corner
    assert {corner for corner, _ in rows} == {(1.0, 1.0), *tuning.CORNERS}
    for corner, m in rows:
        assert m.ok(), (corner, m)
    assert worst.gain_margin_db >= 6.0 and worst.phase_margin_deg >= 45.0
    assert worst.gain_reduction_db <= -6.0


def test_fixed_gains_cannot_cover_the_workspace_which_is_why_the_pid_is_scheduled():
    lam = tuning.workspace_inertias()
    assert lam.max() / lam.min() > 4.0  # the mass matrix's spread over the tuned workspace
    cand = _tuned_candidate()
    assert not tuning.fixed_gain_feasible(cand.kp, cand.ki, cand.kd).ok()


def test_scaled_plant_scales_the_mass_matrix_and_the_friction():
    base = PlantParams()
    q = np.array((2.0, 0.8))
    scaled = tuning.scaled_plant(base, inertia=1.3, friction=0.7)
    np.testing.assert_allclose(FiveBarPlant(scaled).mass_matrix(q),
                               1.3 * FiveBarPlant(base).mass_matrix(q), rtol=1e-12)
    assert scaled.static_friction == pytest.approx(tuple(0.7 * v for v in base.static_friction))
    assert scaled.viscous_friction == pytest.approx(tuple(0.7 * v for v in base.viscous_friction))


def test_the_tuned_file_honours_the_constraints_on_every_step_and_corner():
    cand = _tuned_candidate()
    ev = tuning.evaluate(cand, duration=4.0)
    assert ev.margins.ok()
    assert len(ev.steps) == len(tuning.TUNING_STEPS) and len(ev.corners) == len(tuning.CORNERS)
    for s in ev.steps + ev.corners:
        assert s.overshoot_pct <= tuning.MAX_OVERSHOOT_PCT, s.row()
        assert s.peak_torque <= tuning.MAX_TORQUE_SHARE * rig.TORQUE_LIMIT, s.row()
        assert s.ss_error_mm <= tuning.MAX_SS_ERROR_MM, s.row()
        assert s.settling_s < 1.2, s.row()
        assert not s.violations, s.row()
    thesis = ev.steps[0]
    assert thesis.target == rig.THESIS_STEP_TARGET and thesis.settling_s < 1.0
    assert ev.feasible and ev.robust


def test_a_violated_constraint_is_named_and_costs():
    # an integral gain 30x the tuned one overshoots
    cand = tuning.Candidate(0.05, 0.1, 0.003, 0.3)
    good = tuning.simulate(cand, PlantParams(), duration=3.0)
    bad = tuning.simulate(tuning.Candidate(0.05, 3.0, 0.003, 0.3), PlantParams(), duration=3.0)
    assert not good.violations
    assert any('overshoot' in v for v in bad.violations), bad.row()
    assert bad.cost > good.cost


def test_tune_skips_candidates_outside_the_margins_and_refuses_when_none_pass():
    grid = {'kp': (0.05,), 'ki': (0.1,), 'kd': (0.003, 0.02), 'approach_speed': (0.3,)}
    lines = []
    result = tuning.tune(grid=grid, steps=(rig.THESIS_STEP_TARGET,), duration=3.0,
                         corners=(), finalists=2, log=lines.append)
    assert result.screened == 2 and result.margin_feasible == 1  # Kd 0.02: PM far below 45
    assert result.best.candidate.kd == 0.003
    assert result.best.feasible
    assert any('meet GM' in line for line in lines)
    with pytest.raises(ValueError, match='no gain set'):
        tuning.tune(grid={**grid, 'kd': (0.02,)}, steps=(rig.THESIS_STEP_TARGET,),
                    duration=3.0, corners=(), log=lambda line: None)


def test_controller_parameters_are_valid_node_parameters():
    from fivebar_controller.controller import FiveBarController
    from fivebar_controller.params import node_spec
    model = tuning.scaled_plant(PlantParams(), 1.1, 0.9)
    params = tuning.controller_parameters(_tuned_candidate(), model)
    spec = node_spec()
    values = spec.validate(params, base=spec.defaults())
    core = FiveBarController.from_values(values)
    assert core.inertia_reference == params['inertia_reference'] > 0.0
    assert core.feedforward == 1.0 and core.approach == 'min_jerk'
    assert values['plant.link_mass'] == pytest.approx(model.link_mass)
    text = tuning.params_yaml(params, 'a header\nof two lines')
    doc = yaml.safe_load(text)
    read = doc['/**']['ros__parameters']
    assert read.keys() == params.keys()
    for name, value in params.items():
        assert read[name] == (pytest.approx(value) if not isinstance(value, str) else value)
    assert text.startswith('# a header\n# of two lines\n/**:\n')
