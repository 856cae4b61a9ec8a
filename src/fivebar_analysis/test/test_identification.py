"""
Identification from simulated sessions: the plant's own parameters come back, refusals.

Sessions: FiveBarPlant under a multisine torque (0.5 to 20 Hz, 0.04 N·m peak per joint) plus a
weak PD about (130°, 50°), at the DAQ's 200 Hz, encoder quantisation on (whole counts of
2π / 39000 rad) and the plant's own disturbance torque on (torque_noise 5e-4 N·m per 4 kHz
substep), 30 s. Tolerances (what the identification achieves on them, with margin; the
figures are in docs/identification.md): the inertial base parameters K1, K2, K4, S2 and the
gravity ones G1, G4 within 3 %, K3 (a small difference of link-3 terms) within 3 % of K2, the
mass matrix over the excited postures within 2.5 % (matrix 2-norm), viscous and Coulomb
friction within 8 %; the identified model predicts the held-out part 0.1 s ahead with VAF
above 99.5 % and, flat, runs free for the whole held-out part with VAF above 98 %.
"""

import math

from fivebar_analysis.identification import (identify, IdentificationError, load_identified,
                                             Options, physical_parameters, Recording,
                                             simulate_session, write_identified)
from fivebar_dynamics.params import PLANT_SPEC
from fivebar_dynamics.plant import FiveBarPlant, PlantParams
from fivebar_dynamics.regressor import base_parameters
import numpy as np
import pytest


def _scale(values, factors):
    return tuple(v * f for v, f in zip(values, factors))


_D = PlantParams()
#: a second plant: every inertial and friction value changed by +40 % or -40 %
CHANGED = dict(link_mass=_scale(_D.link_mass, (1.4, 0.6, 1.4, 0.6)),
               link_com=_scale(_D.link_com, (0.6, 1.4, 0.6, 1.4)),
               link_inertia=_scale(_D.link_inertia, (1.4, 0.6, 0.6, 1.4)),
               rotor_inertia=_scale(_D.rotor_inertia, (0.6, 1.4)),
               end_effector_mass=_D.end_effector_mass * 1.4,
               viscous_friction=_scale(_D.viscous_friction, (1.4, 0.6)),
               coulomb_friction=_scale(_D.coulomb_friction, (0.6, 1.4)),
               static_friction=_scale(_D.static_friction, (0.6, 1.4)))
NOISE = dict(torque_noise=5e-4)
STANDING = dict(gravity_direction=(0.0, -1.0))
CASES = {
    'default flat': (PlantParams(**NOISE), PlantParams()),
    'changed flat': (PlantParams(**CHANGED, **NOISE), PlantParams()),
    'changed standing': (PlantParams(**CHANGED, **NOISE, **STANDING), PlantParams(**STANDING)),
}
_cache = {}


def _identified(case):
    if case not in _cache:
        true, nominal = CASES[case]
        rec = simulate_session(true, duration=30.0, seed=3)
        _cache[case] = (true, nominal, rec, identify(rec, nominal))
    return _cache[case]


def _mass_matrix_error(a, b):
    pa, pb = FiveBarPlant(a), FiveBarPlant(b)
    worst = 0.0
    for q1 in np.linspace(1.8, 2.7, 5):
        for q2 in np.linspace(0.4, 1.3, 5):
            ma, mb = pa.mass_matrix((q1, q2)), pb.mass_matrix((q1, q2))
            worst = max(worst, np.linalg.norm(ma - mb, 2) / np.linalg.norm(ma, 2))
    return worst


@pytest.mark.parametrize('case', list(CASES))
def test_identifies_the_simulated_plant_within_tolerance(case):
    true, nominal, rec, result = _identified(case)
    truth = base_parameters(true)
    got = result.base()
    assert set(got) == set(truth)
    for name in ('K1', 'K2', 'K4', 'S2') + (('G1', 'G4') if 'G1' in truth else ()):
        assert got[name][0] == pytest.approx(truth[name], rel=0.03), name
    assert abs(got['K3'][0] - truth['K3']) < 0.03 * truth['K2']
    for name in ('fv1', 'fv2', 'fc1', 'fc2'):
        assert got[name][0] == pytest.approx(truth[name], rel=0.08), name
    assert _mass_matrix_error(true, result.params) < 0.025
    assert all(s > 0.0 and math.isfinite(s) for _, s, _ in got.values())
    assert 1.0 < result.condition < 50.0
    assert result.shift == pytest.approx(0.5, abs=0.051)  # effort k acts over [t_k, t_k+1]
    pred = result.validation['prediction']
    assert min(pred['vaf_percent']) > 99.5
    assert max(pred['rms_rad']) < 0.005
    if 'G1' not in truth:
        free = result.validation['free_run']
        assert free['seconds'] > 5.0 and min(free['vaf_percent']) > 98.0


def test_the_changed_plant_is_found_not_the_nominal_one():
    """Nominal = defaults, the plant 40 % off: the result is near the plant, far from them."""
    true, nominal, _, result = _identified('changed flat')
    truth = base_parameters(true)
    nom = base_parameters(nominal)
    for name in ('K1', 'K4', 'fv1', 'fv2', 'fc1', 'fc2'):
        assert abs(result.base()[name][0] - truth[name]) < 0.25 * abs(nom[name] - truth[name])


@pytest.mark.parametrize('case', ['changed flat', 'changed standing'])
def test_physical_parameters_match_the_base_parameters_and_stay_in_range(case):
    _, nominal, _, result = _identified(case)
    gravity = 'G1' in result.names
    again = base_parameters(result.params, gravity=gravity)
    for name, (value, _, _) in result.base().items():
        if name.startswith('f'):
            continue
        assert again[name] == pytest.approx(value, rel=1e-6, abs=1e-12), name
    values = result.params.to_dict()
    for param in PLANT_SPEC:
        for v in np.atleast_1d(values[param.name]):
            assert param.min <= v <= param.max, param.name
    assert result.params.gravity_direction == nominal.gravity_direction
    for j in range(2):
        assert result.params.static_friction[j] >= result.params.coulomb_friction[j]
    # an impossible target (a negative K1) is matched as far as the ranges allow, and said
    theta = dict(base_parameters(nominal, gravity=gravity), K1=-1e-4)
    _, info = physical_parameters(theta, nominal)
    assert info['mismatch'] > 0.1


def test_params_file_round_trip_loads_as_the_identified_plant(tmp_path):
    _, _, _, result = _identified('changed standing')
    path = write_identified(tmp_path / 'rig.yaml', result.params, ['a header'],
                            result.summary())
    text = path.read_text()
    assert text.startswith('# a header\n/**:\n  ros__parameters:\n')
    assert load_identified(path) == result.params
    import yaml
    doc = yaml.safe_load(text)
    assert list(doc) == ['/**']  # the summary is a comment, not a second node
    keys = doc['/**']['ros__parameters']
    assert sorted(keys) == sorted('plant.' + p.name for p in PLANT_SPEC)
    assert all(isinstance(v, float) or all(isinstance(x, float) for x in v)
               for v in keys.values())


def test_load_identified_refuses_bad_files(tmp_path):
    bad = tmp_path / 'bad.yaml'
    with pytest.raises(IdentificationError, match='cannot read'):
        load_identified(tmp_path / 'missing.yaml')
    bad.write_text('/**:\n  ros__parameters:\n    rate_hz: 200.0\n')
    with pytest.raises(IdentificationError, match='no plant'):
        load_identified(bad)
    bad.write_text('/**:\n  ros__parameters:\n    plant.link_mass: [1, 1, 1]\n')
    with pytest.raises(IdentificationError, match='link_mass'):
        load_identified(bad)
    bad.write_text('/**:\n  ros__parameters:\n    plant.no_such: 1.0\n')
    with pytest.raises(IdentificationError, match='unknown'):
        load_identified(bad)


def test_a_delayed_effort_is_found_and_compensated():
    """An I/O delay of one period (effort k acts over [t_k+1, t_k+2]): shift 1.5, same fit."""
    true, nominal, rec, reference = _identified('default flat')
    late = Recording(rec.t, rec.q, np.vstack([rec.effort[1:], rec.effort[-1:]]))
    result = identify(late, nominal)
    assert result.shift == pytest.approx(1.5, abs=0.051)
    for name, (value, _, _) in reference.base().items():
        assert value == pytest.approx(reference.base()[name][0], rel=0.02,
                                      abs=0.02 * reference.base()['K2'][0]), name


def test_refuses_a_session_too_short():
    rec = simulate_session(duration=6.0)
    with pytest.raises(IdentificationError, match='too short: 6.0 s < 10 s'):
        identify(rec)


def test_refuses_a_session_without_motion():
    rec = simulate_session(duration=12.0, peak=0.0)
    with pytest.raises(IdentificationError, match='too weak: 0 usable rows'):
        identify(rec)


def test_refuses_a_session_that_hardly_leaves_one_posture():
    """A stiff loop: the torque varies but the posture does not, the columns are collinear."""
    rec = simulate_session(duration=24.0, kp=1.0, kd=0.02)
    assert np.ptp(rec.q, axis=0).max() < 0.15
    with pytest.raises(IdentificationError, match=r'too weak \(no excitation\).*condition'):
        identify(rec)


def test_refuses_a_session_saturated_most_of_the_time():
    rec = simulate_session(duration=12.0, peak=0.5)
    with pytest.raises(IdentificationError, match='saturated most of the time: [5-9][0-9] %'):
        identify(rec)
    # saturated samples are never fitted: a session saturated now and then is identified
    limit = 0.022
    rec = simulate_session(duration=20.0, torque_limit=limit)
    sat = np.any(np.abs(rec.effort) >= 0.98 * limit, axis=1)
    assert 0.1 < np.mean(sat) < 0.5
    result = identify(rec, options=Options(torque_limit=limit))
    assert result.rows < 2 * np.sum(~sat)
    assert result.base()['K1'][0] == pytest.approx(base_parameters(_D)['K1'], rel=0.03)
