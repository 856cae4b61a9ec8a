"""Simulated-hand tests of the passivity layer (issue #14): fivebar_analysis.haptic_sim."""

import math

import numpy as np
import pytest

from fivebar_analysis import haptic_sim as hs
from fivebar_dynamics.hand import Hand

HANDS = hs.hand_set()
IDS = [h.name for h in HANDS]


def check(run):
    """Assert the three criteria of the brief on a judged run (with the reason on failure)."""
    assert run.stable, hs.summary(run)
    # energy: what the actuators put out over the run <= what they took in + the tolerance,
    # i.e. the energy that left the device never exceeds what the hand put in
    assert run.energy_out <= run.energy_tolerance
    if not run.hand.lets_go and not run.hand.amplitude and not run.saturated:
        kd = run.stiffness * run.rest_penetration
        assert run.rest_force == pytest.approx(kd, rel=0.05)


@pytest.mark.parametrize('hand', HANDS, ids=IDS)
def test_a_1000_n_per_m_wall_at_1_khz_is_passive_for_every_hand(hand):
    # one full period of delay (the command answers the previous sample): the harder case
    check(hs.run_contact(hand, 1000.0, 1000.0, True, delay_samples=1))


@pytest.mark.parametrize('hand', HANDS, ids=IDS)
def test_a_300_n_per_m_wall_at_200_hz_in_loop_is_passive_for_every_hand(hand):
    # the 200 Hz goal on the in-loop path (haptic_loop_node: read, compute, write in
    # one cycle, delay 0)
    check(hs.run_contact(hand, 300.0, 200.0, True, delay_samples=0))


def test_a_periodic_push_is_judged_on_the_free_response_after_the_drive_stops():
    # The light lossless hand pushing at 8 Hz, near the contact's resonance (10.7 Hz on
    # 0.066 kg at 300 N/m), bounces off the wall while driven: a forced response, not an
    # instability. The drive stops, the contact rings down, and that is what is judged.
    hand = HANDS[6]
    assert hand.amplitude and hand.frequency == 8.0 and hand.mass == 0.05
    run = hs.run_contact(hand, 300.0, 200.0, True, delay_samples=0)
    stop = run.hand.drive_until
    assert math.isfinite(stop) and run.time[-1] >= stop + hs.RING_DOWN - 0.01
    driven = (run.time > 0.5) & (run.time < stop)
    assert np.ptp(run.penetration[driven]) > 2e-3  # it did bounce while driven
    assert np.min(run.penetration[driven]) < 0.0  # off the wall
    check(run)
    assert run.oscillation < 0.1 * np.ptp(run.penetration[driven])  # it rang down


def test_an_oscillation_kept_up_after_the_drive_stops_is_still_caught():
    # without the layer the 1 kHz, 1000 N/m wall is an energy source: the 8 Hz hand's contact
    # does not ring down once the drive has stopped
    run = hs.run_contact(HANDS[6], 1000.0, 1000.0, False, delay_samples=1)
    assert run.time[-1] > run.hand.drive_until
    assert not run.stable
    assert 'sustained oscillation' in run.reason


@pytest.mark.parametrize('delay', [0, 1])
def test_the_observer_is_the_actuators_work_on_a_bouncing_contact(delay):
    # Deep, fast bounces at 200 Hz (the 8 Hz hand, up to 7 mm into the wall): the observer at
    # the joint port is the actuators' work exactly (no quantisation here: the true angles);
    # at the end-effector port it missed ~0.6 mJ over the run (J changes within a period).
    run = hs.run_contact(HANDS[6], 300.0, 200.0, True, delay_samples=delay, quantized=False)
    assert np.max(run.penetration) > 4e-3
    # energy[k] counts up to t_k, actuator_work[k] up to t_{k+1}
    gap = run.energy[1:] + run.actuator_work[:-1]
    assert np.max(np.abs(gap)) < 1e-9


def test_without_the_layer_the_same_wall_oscillates_and_gives_energy():
    run = hs.run_contact(HANDS[0], 1000.0, 1000.0, False, delay_samples=1)
    assert not run.stable
    assert run.energy_out > 10.0 * run.energy_tolerance
    assert 'sustained oscillation' in run.reason


def test_a_1_n_push_penetrates_at_most_1_5_mm_at_1_khz():
    run = hs.run_contact(Hand(mass=0.05, push=1.0), 1000.0, 1000.0, True, delay_samples=1)
    check(run)
    assert 0.0 < run.rest_penetration <= 1.5e-3


def test_free_space_stays_transparent_with_the_layer_on():
    # The hand drags the device across free space (the wall 30 mm below): nothing rendered,
    # no energy through the actuators, the layer never acts.
    wall = hs.HandWall(point=(0.04, 0.09), approach_distance=0.03, duration=0.4)
    hand = Hand(mass=0.1, push=0.3, direction=(1.0, 0.3))
    run = hs.run_contact(hand, 1000.0, 1000.0, True, wall=wall, delay_samples=1)
    assert np.all(run.penetration < 0.0)
    assert np.all(run.force == 0.0) and np.all(run.actuator_work == 0.0)
    assert run.activations == 0 and np.all(run.energy == 0.0)
    assert np.max(np.abs(run.hand_work)) > 1e-4  # the hand did move it
