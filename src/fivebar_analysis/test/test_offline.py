"""Tests of the offline closed-loop simulation (simulated rig + DAQ cycle + controller core)."""

import math

from fivebar_analysis.offline import Run, simulate_step, step_summary
from fivebar_controller.pid import PidConfig
from fivebar_dynamics.plant import PlantParams
from fivebar_kinematics import rig
from fivebar_kinematics.kinematics import FiveBarKinematics
import numpy as np
import pytest

KIN = FiveBarKinematics()
THESIS = PidConfig.thesis()


@pytest.fixture(scope='module')
def short_run():
    """Return a 1 s run with the thesis gains (ROS-graph timing)."""
    return simulate_step(THESIS, duration=1.0)


def test_time_base_and_shapes(short_run):
    run = short_run
    n = int(round(1.0 * rig.RATE_HZ)) + 1
    assert run.t.shape == (n,)
    assert run.t[0] == 0.0
    np.testing.assert_allclose(np.diff(run.t), 1.0 / rig.RATE_HZ, rtol=0, atol=1e-12)
    for name in ('q', 'qd', 'q_true', 'qd_true', 'desired', 'error', 'torque', 'voltage',
                 'applied', 'saturated', 'end_effector', 'cartesian_error'):
        assert getattr(run, name).shape == (n, 2), name
    assert run.duration == pytest.approx(1.0)
    assert run.source == 'offline'


def test_recorded_series_are_consistent(short_run):
    run = short_run
    desired = KIN.inverse(rig.THESIS_STEP_TARGET)
    np.testing.assert_allclose(run.desired, np.tile(desired, (run.t.size, 1)), atol=1e-12)
    np.testing.assert_allclose(run.error, run.desired - run.q, atol=1e-12)
    ee = np.array([KIN.forward(q) for q in run.q])
    np.testing.assert_allclose(run.end_effector, ee, atol=1e-12)
    np.testing.assert_allclose(run.cartesian_error, np.array(rig.THESIS_STEP_TARGET) - ee,
                               atol=1e-12)
    np.testing.assert_allclose(run.voltage, rig.torque_to_volts(run.torque), atol=1e-12)
    assert np.all(np.abs(run.torque) <= rig.TORQUE_LIMIT + 1e-15)
    assert np.all(np.abs(run.voltage) <= rig.VOLTAGE_LIMIT + 1e-12)


def test_encoders_are_quantised_and_track_the_plant(short_run):
    run = short_run
    counts = (run.q - rig.INITIAL_ANGLE) / rig.ENCODER_RESOLUTION
    np.testing.assert_allclose(counts, np.round(counts), atol=1e-6)
    assert np.all(np.abs(run.q - run.q_true) <= 0.5 * rig.ENCODER_RESOLUTION + 1e-12)


def test_thesis_law_is_the_pid_on_the_recorded_error(short_run):
    # derivative of the error with the period as dt, integral with the rectangle rule
    run = short_run
    dt = 1.0 / rig.RATE_HZ
    e = run.error
    integral = np.cumsum(np.vstack([np.zeros((1, 2)), e[1:] * dt]), axis=0)
    derivative = np.vstack([np.zeros((1, 2)), np.diff(e, axis=0) / dt])
    law = THESIS.kp * e + THESIS.ki * integral + THESIS.kd * derivative
    np.testing.assert_allclose(run.torque, np.clip(law, -rig.TORQUE_LIMIT, rig.TORQUE_LIMIT),
                               atol=1e-12)
    np.testing.assert_array_equal(run.saturated, np.abs(law) > rig.TORQUE_LIMIT)


def test_ros_graph_timing_applies_each_answer_one_cycle_later(short_run):
    run = short_run
    np.testing.assert_array_equal(run.applied[0], [0.0, 0.0])
    np.testing.assert_allclose(run.applied[1:], run.torque[:-1], atol=1e-15)
    # the plant has not moved at the second sample: the first answer acts from there on
    np.testing.assert_array_equal(run.q[1], rig.HOME_ANGLES)
    assert np.all(run.q[2] != np.array(rig.HOME_ANGLES))


def test_thesis_timing_applies_each_answer_at_once():
    run = simulate_step(THESIS, duration=0.2, command_delay=0)
    np.testing.assert_allclose(run.applied, run.torque, atol=1e-15)
    assert np.all(run.q[1] != np.array(rig.HOME_ANGLES))


def test_runs_are_deterministic():
    a = simulate_step(THESIS, duration=0.5)
    b = simulate_step(THESIS, duration=0.5)
    for name in ('q', 'qd', 'torque', 'end_effector'):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))


def test_thesis_gains_reach_the_target():
    run = simulate_step(THESIS, duration=rig.RUN_DURATION)
    s = run.summary()
    assert s['ss_error_mm'] < 0.5
    assert math.isfinite(s['settling_time_s']) and s['settling_time_s'] < 15.0
    assert s['kp'] == rig.THESIS_KP and s['ki'] == rig.THESIS_KI and s['kd'] == rig.THESIS_KD
    assert s['loop_rate_hz'] == pytest.approx(rig.RATE_HZ)
    assert s['dropped_samples'] == 0


def test_plant_params_are_used():
    # static friction above what Kp·e can give: without Ki the mechanism never moves
    stuck = PlantParams(coulomb_friction=(0.09, 0.09), static_friction=(0.1, 0.1))
    run = simulate_step(THESIS.replace(ki=0.0), duration=0.5, plant_params=stuck)
    assert np.all(np.abs(run.torque) > 0.05)
    np.testing.assert_array_equal(run.q, np.tile(rig.HOME_ANGLES, (run.t.size, 1)))
    free = simulate_step(THESIS.replace(ki=0.0), duration=0.5)
    assert np.abs(free.q - np.array(rig.HOME_ANGLES)).max() > 0.5


@pytest.mark.parametrize('kwargs, match', [
    (dict(target=(0.5, 0.5)), 'rejected'),
    (dict(command_delay=2), 'command_delay'),
    (dict(duration=0.0), 'duration'),
    (dict(duration=math.nan), 'duration'),
    (dict(rate_hz=-200.0), 'rate_hz'),
])
def test_bad_settings_raise(kwargs, match):
    with pytest.raises(ValueError, match=match):
        simulate_step(THESIS, **kwargs)


def test_bad_gain_raises():
    with pytest.raises(ValueError, match='kp'):
        simulate_step(THESIS.replace(kp=-1.0), duration=0.1)


def _synthetic_run(t, ee, target):
    """Return a Run with only time and end-effector filled in (joints from IK)."""
    q = np.array([KIN.inverse(p) for p in ee])
    n = t.size
    zeros = np.zeros((n, 2))
    return Run(label='synthetic', config=THESIS, target=target,
               start_angles=rig.HOME_ANGLES, desired_angles=tuple(KIN.inverse(target)),
               rate_hz=1000.0, t=t, q=q, qd=zeros, desired=zeros, error=zeros, torque=zeros,
               voltage=zeros, saturated=np.zeros((n, 2), dtype=bool), end_effector=ee,
               cartesian_error=np.array(target) - ee)


def test_settling_to_the_resting_position_matches_the_analytic_time():
    # first-order approach to a rest point 5 mm short of the target (outside the 2 % band)
    start = np.array(rig.THESIS_HOME_POINT)
    target = np.array(rig.THESIS_STEP_TARGET)
    rest = target + np.array([0.0, 0.005])
    tau = 0.3
    t = np.arange(0.0, 10.0, 1e-3)
    ee = start + np.outer(1.0 - np.exp(-t / tau), rest - start)
    s = step_summary(_synthetic_run(t, ee, tuple(target)))
    step = np.hypot(*(target - start))
    expected = tau * math.log(np.hypot(*(rest - start)) / (0.02 * step))
    assert s['settling_final_s'] == pytest.approx(expected, abs=2e-3)
    assert math.isnan(s['settling_time_s'])  # never within 2 % of the target
    assert s['ss_error_mm'] == pytest.approx(5.0, abs=1e-3)
