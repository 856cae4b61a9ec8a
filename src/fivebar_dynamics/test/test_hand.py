"""Tests of the simulated hand (fivebar_dynamics.hand)."""

import math

import pytest

from fivebar_dynamics.hand import Hand, HAND_RANGES
from fivebar_dynamics.plant import FiveBarPlant, PlantParams


def test_ranges_are_enforced():
    for key, (lo, hi) in HAND_RANGES.items():
        Hand(**{key: lo})
        Hand(**{key: hi})
        with pytest.raises(ValueError, match=key):
            Hand(**{key: hi * 1.01 + 1e-3})
        with pytest.raises(ValueError, match=key):
            Hand(**{key: lo - 1e-3})
    with pytest.raises(ValueError, match='direction'):
        Hand(direction=(0.0, 0.0))
    with pytest.raises(ValueError, match='amplitude'):
        Hand(amplitude=-0.1)


def test_force_is_push_spring_and_damper_about_the_equilibrium():
    hand = Hand(mass=0.1, stiffness=200.0, damping=2.0, push=0.5, direction=(0.0, -2.0))
    assert hand.direction == (0.0, -1.0)
    fx, fy = hand.force(0.0, 0.041, 0.118, 0.01, -0.02, 0.04, 0.12)
    assert fx == pytest.approx(-200.0 * 0.001 - 2.0 * 0.01)
    assert fy == pytest.approx(-0.5 + 200.0 * 0.002 + 2.0 * 0.02)
    assert hand.force(0.0, 0.0, 0.0, 1.0, 1.0, 0.0, 0.0, holding=False) == (0.0, 0.0)


def test_sinusoidal_push():
    hand = Hand(push=0.5, amplitude=0.2, frequency=4.0)
    assert hand.push_force(0.0) == pytest.approx(0.5)
    assert hand.push_force(1.0 / 16.0) == pytest.approx(0.7)
    assert hand.push_force(3.0 / 16.0) == pytest.approx(0.3)
    assert 'sin(4Hz)' in hand.name


def test_the_sinusoidal_drive_stops_at_drive_until_and_the_mean_push_goes_on():
    hand = Hand(push=0.5, amplitude=0.2, frequency=4.0, drive_until=1.0)
    assert hand.push_force(1.0 / 16.0) == pytest.approx(0.7)
    assert hand.push_force(1.0 + 1.0 / 16.0) == 0.5
    assert hand.push_force(5.0) == 0.5
    assert Hand(push=0.5, amplitude=0.2, frequency=4.0).push_force(1.0 + 1.0 / 16.0) == \
        pytest.approx(0.7)
    with pytest.raises(ValueError, match='drive_until'):
        Hand(drive_until=-1.0)
    with pytest.raises(ValueError, match='drive_until'):
        Hand(drive_until=math.nan)


def test_the_mass_rides_in_the_plant_unless_the_hand_lets_go():
    base = PlantParams()
    assert Hand(mass=0.3).plant_params(base).end_effector_mass == pytest.approx(
        base.end_effector_mass + 0.3)
    assert Hand(mass=0.3, lets_go=True).plant_params(base) is base
    # the heavier end-effector accelerates less under the same force
    accel = []
    for params in (base, Hand(mass=0.3).plant_params(base)):
        plant = FiveBarPlant(params)
        plant.reset()
        accel.append(abs(float(plant.acceleration(force=(0.0, -1.0))[0])))
    assert accel[1] < 0.5 * accel[0]
    assert math.isfinite(accel[1])
