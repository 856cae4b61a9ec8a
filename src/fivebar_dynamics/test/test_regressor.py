"""The regressor against the plant: Y θ is the plant's inverse dynamics; base parameters."""

import math

from fivebar_dynamics.plant import FiveBarPlant, PlantParams
from fivebar_dynamics.regressor import (base_names, base_parameters, base_reduction,
                                        group_names, null_direction, Regressor,
                                        standard_parameters, standard_to_base, STANDARD_NAMES)
from fivebar_kinematics.geometry import FiveBarGeometry
import numpy as np
import pytest

CHANGED = dict(link_mass=(0.017, 0.005, 0.011, 0.007), link_com=(0.05, 0.04, 0.08, 0.03),
               link_inertia=(2e-5, 6e-6, 1.3e-5, 8e-6), rotor_inertia=(7e-6, 3e-6),
               end_effector_mass=0.003, viscous_friction=(1.1e-3, 5e-4),
               coulomb_friction=(2e-3, 9e-4), static_friction=(2.2e-3, 1e-3))
CASES = [('default flat', {}, None), ('default standing', {}, (0.0, -1.0)),
         ('changed flat', CHANGED, None), ('changed tilted', CHANGED, (0.6, -0.8)),
         ('other geometry', CHANGED, (0.0, -1.0))]


def _states(plant, rng, n):
    """Yield n random (q, q̇, q̈) at postures where the mechanism assembles, away from D = 0."""
    got = 0
    while got < n:
        q = np.array((rng.uniform(0.6, 2.9), rng.uniform(0.2, 2.2)))
        pt = plant.kinematics.point(*q)
        if pt is None:
            continue
        chain = plant.chain(*q)
        if abs(chain[15]) < 0.1:  # sin_d: keep off the distal singularity (the floor acts)
            continue
        got += 1
        yield q, rng.normal(0.0, 4.0, 2), rng.normal(0.0, 200.0, 2)


def _plant(name, changes, gd):
    geometry = FiveBarGeometry(l2=0.13, l3=0.11, l0=0.07) if name == 'other geometry' else None
    return FiveBarPlant(PlantParams(gravity_direction=gd, **changes), geometry)


@pytest.mark.parametrize('name,changes,gd', CASES, ids=[c[0] for c in CASES])
def test_regressor_times_base_parameters_is_the_plants_inverse_dynamics(name, changes, gd):
    plant = _plant(name, changes, gd)
    p = plant.params
    reg = Regressor.for_plant(p, plant.geometry)
    theta = np.array([base_parameters(p, plant.geometry)[k] for k in reg.names])
    assert list(reg.names) == list(base_names(gd is not None))
    rng = np.random.default_rng(7)
    worst = 0.0
    for q, qd, qdd in _states(plant, rng, 300):
        ref = (plant.mass_matrix(q) @ qdd + plant.coriolis(q, qd) + plant.gravity_torque(q)
               + np.array(p.viscous_friction) * qd + np.array(p.coulomb_friction) * np.sign(qd))
        got = reg.torque(theta, q, qd, qdd)
        worst = max(worst, float(np.max(np.abs(got - ref)) / np.max(np.abs(ref))))
    assert worst < 1e-9


def test_velocity_product_terms_alone_match_the_plants_coriolis():
    plant = _plant('changed', CHANGED, None)
    reg = Regressor.for_plant(plant.params)
    theta = np.array(list(base_parameters(plant.params).values()))
    fr = [i for i, n in enumerate(reg.names) if n.startswith('f')]
    theta[fr] = 0.0
    for q, qd, _ in _states(plant, np.random.default_rng(3), 50):
        np.testing.assert_allclose(reg.torque(theta, q, qd, (0.0, 0.0)), plant.coriolis(q, qd),
                                   rtol=1e-9, atol=1e-15)


@pytest.mark.parametrize('gravity', [False, True])
def test_base_parameters_are_independent_and_all_there_is(gravity):
    """QR of a stacked standard regressor: rank = number of base parameters, 9 flat, 11 up."""
    plant = _plant('default', {}, (0.0, -1.0) if gravity else None)
    reg = Regressor.for_plant(plant.params)
    rng = np.random.default_rng(11)
    states = list(_states(plant, rng, 200))
    y_std = np.vstack([reg.standard_rows(*s) for s in states])
    y_base = np.vstack([reg.rows(*s) for s in states])
    y_groups = np.vstack([reg.group_rows(*s) for s in states])
    rank, independent, combination = base_reduction(y_std)
    assert rank == len(reg.names) == (11 if gravity else 9)
    assert base_reduction(y_base)[0] == rank  # the base regressor has full column rank
    assert base_reduction(y_groups)[0] == rank  # one more column than the rank: S3
    np.testing.assert_allclose(y_std[:, independent] @ combination, y_std,
                               atol=1e-9 * np.abs(y_std).max())
    # the groups' one null direction is the point mass at E moved from link 3 to link 2
    n = null_direction(plant.geometry, gravity)
    assert np.abs(y_groups @ n).max() < 1e-9 * np.abs(y_groups).max() * np.abs(n).max()
    assert len(group_names(gravity)) == rank + 1
    # and every standard parameter vector maps onto the same torques through the base ones
    theta_std = standard_parameters(plant.params)
    np.testing.assert_allclose(y_std @ theta_std,
                               y_base @ (standard_to_base(plant.geometry, gravity) @ theta_std),
                               rtol=1e-9, atol=1e-12)
    assert len(STANDARD_NAMES) == 19


def test_moving_the_end_effector_mass_between_the_distal_links_changes_nothing():
    """The unidentifiable direction, physically: m_e on link 2 vs the same mass on link 3."""
    g = FiveBarGeometry()
    a = PlantParams(end_effector_mass=0.004, gravity_direction=(0.0, -1.0))
    # link 3 takes the 4 g at its far end (l3 from B): mass, first and second moment
    m3, c3, i3 = 0.008, 0.060, 9.6e-6
    m3b = m3 + 0.004
    c3b = (m3 * c3 + 0.004 * g.l3) / m3b
    i3b = i3 + m3 * c3 ** 2 + 0.004 * g.l3 ** 2 - m3b * c3b ** 2
    b = PlantParams(end_effector_mass=0.0, gravity_direction=(0.0, -1.0),
                    link_mass=(0.012, 0.008, m3b, 0.012), link_com=(0.037, 0.06, c3b, 0.037),
                    link_inertia=(1.4e-5, 9.6e-6, i3b, 1.4e-5))
    ta, tb = base_parameters(a), base_parameters(b)
    for key in ta:
        assert ta[key] == pytest.approx(tb[key], rel=1e-9, abs=1e-15)
    pa, pb = FiveBarPlant(a), FiveBarPlant(b)
    for q in ((1.5, 1.6), (2.4, 0.7), (1.0, 0.5)):
        np.testing.assert_allclose(pa.mass_matrix(q), pb.mass_matrix(q), rtol=1e-9)
        np.testing.assert_allclose(pa.gravity_torque(q), pb.gravity_torque(q), rtol=1e-9)


def test_coulomb_band_and_bad_gravity():
    reg = Regressor(coulomb_band=0.1)
    row = reg.rows((math.pi / 2, math.pi / 2), (0.05, -0.5), (0.0, 0.0))
    i1, i2 = reg.names.index('fc1'), reg.names.index('fc2')
    assert row[0, i1] == pytest.approx(0.5) and row[1, i2] == -1.0
    with pytest.raises(ValueError, match='finite'):
        Regressor(gravity=(math.nan, 0.0))
