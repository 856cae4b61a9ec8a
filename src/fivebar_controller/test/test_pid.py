"""Unit tests of the PID core (no ROS)."""

import math
import random

from fivebar_controller.pid import (ANTI_WINDUP_MODES, DERIVATIVE_MODES, JointPid, PidConfig,
                                    PidOutput)
from fivebar_kinematics import rig
from hypothesis import given, settings, strategies as st
import numpy as np
import pytest

DT = 1.0 / rig.RATE_HZ


def _appendix_c_loop(theta_d, samples):
    """
    Re-implement the thesis' Appendix C loop for one joint, in plain floats.

    ``samples`` is a list of (time, theta) readings. As in the script, the first reading sets
    prev_error = error, integral = 0 and prev_time; each later loop iteration integrates and
    differentiates the current error with delta_time since the previous iteration, computes
    T = Kp·e + Kd·ė + Ki·∫e, converts to volts (× 91.35) and clamps to ±9.5 V. Returns a
    list of (T, volts, integral, d_error) per reading, the first one being the output for the
    initial reading (no integration, no derivative).
    """
    kp, kd, ki = rig.THESIS_KP, rig.THESIS_KD, rig.THESIS_KI
    t_prev, theta = samples[0]
    error = theta_d - theta
    prev_error = error
    integral_error = 0.0
    first = kp * error
    volts = max(min(rig.VOLTS_PER_NM * first, rig.VOLTAGE_LIMIT), -rig.VOLTAGE_LIMIT)
    rows = [(first, volts, 0.0, 0.0)]
    for t, theta in samples[1:]:
        prev_error, error = error, theta_d - theta
        delta_time = t - t_prev
        integral_error += error * delta_time
        d_error = (error - prev_error) / delta_time if delta_time > 0 else 0
        torque = kp * error + kd * d_error + ki * integral_error
        volts = max(min(rig.VOLTS_PER_NM * torque, rig.VOLTAGE_LIMIT), -rig.VOLTAGE_LIMIT)
        rows.append((torque, volts, integral_error, d_error))
        t_prev = t
    return rows


def test_thesis_config_is_the_default_and_uses_rig_constants():
    for config in (PidConfig(), PidConfig.thesis()):
        assert config.kp == rig.THESIS_KP
        assert config.ki == rig.THESIS_KI
        assert config.kd == rig.THESIS_KD
        assert config.torque_limit == rig.MAX_TORQUE  # the thesis' ±9.5 V clamp
        assert config.derivative_on == 'error'
        assert config.derivative_filter_tau == 0.0
        assert config.anti_windup == 'none'
        assert config.integral_limit == math.inf
        config.validate(2)
    assert JointPid().config.kp == rig.THESIS_KP


def test_thesis_law_matches_appendix_c_loop():
    rng = random.Random(4)
    theta_d = (math.radians(155.86), math.radians(24.14))
    home = rig.INITIAL_ANGLE
    # Jittered 200 Hz stamps; angles wander over a wide range so the clamp is hit both ways.
    times = [10.0]
    for _ in range(400):
        times.append(times[-1] + DT * rng.uniform(0.5, 1.5))
    thetas = [(home, home), (home, home)]
    for _ in range(len(times) - 2):
        thetas.append(tuple(th + rng.gauss(0.0, 0.3) for th in thetas[-1]))
    expected = [_appendix_c_loop(theta_d[j], [(t, th[j]) for t, th in zip(times, thetas)])
                for j in range(2)]

    pid = JointPid(PidConfig.thesis())
    saturated_seen = set()
    for k, (t, theta) in enumerate(zip(times, thetas)):
        out = pid.update(theta_d, theta, t)
        for j in range(2):
            torque, volts, integral, d_error = expected[j][k]
            assert out.torque_unclamped[j] == pytest.approx(torque, rel=1e-12, abs=1e-15)
            assert out.torque[j] * rig.VOLTS_PER_NM == pytest.approx(volts, rel=1e-12,
                                                                     abs=1e-12)
            assert out.integral[j] == pytest.approx(integral, rel=1e-12, abs=1e-15)
            assert out.derivative[j] == pytest.approx(d_error, rel=1e-12, abs=1e-12)
            assert out.saturated[j] == (abs(volts) < abs(torque * rig.VOLTS_PER_NM))
            if out.saturated[j]:
                saturated_seen.add(math.copysign(1.0, out.torque[j]))
    assert saturated_seen == {1.0, -1.0}  # the comparison covered both clamps


def test_first_call_has_no_derivative_kick_and_no_integration():
    pid = JointPid(PidConfig(kp=2.0, ki=3.0, kd=5.0, torque_limit=100.0))
    out = pid.update([1.0, -2.0], [0.0, 0.0], 7.0)
    assert isinstance(out, PidOutput)
    np.testing.assert_array_equal(out.derivative, [0.0, 0.0])
    np.testing.assert_array_equal(out.integral, [0.0, 0.0])
    np.testing.assert_array_equal(out.torque, [2.0, -4.0])
    assert out.dt == 0.0 and not out.stepped
    out = pid.update([1.0, -2.0], [0.0, 0.0], 7.5)
    np.testing.assert_allclose(out.integral, [0.5, -1.0])
    np.testing.assert_allclose(out.torque, [2.0 + 1.5, -4.0 - 3.0])
    assert out.dt == 0.5 and out.stepped


def test_clamp_and_saturated_flags():
    limit = rig.MAX_TORQUE
    pid = JointPid(PidConfig(kp=1.0, ki=0.0, kd=0.0))
    out = pid.update([0.5, -0.05], [0.0, 0.0], 0.0)
    np.testing.assert_allclose(out.torque, [limit, -0.05])
    np.testing.assert_allclose(out.torque_unclamped, [0.5, -0.05])
    np.testing.assert_array_equal(out.saturated, [True, False])
    out = pid.update([-0.5, 0.05], [0.0, 0.0], DT)
    np.testing.assert_allclose(out.torque, [-limit, 0.05])
    np.testing.assert_array_equal(out.saturated, [True, False])
    # Per-joint limits.
    pid = JointPid(PidConfig(kp=1.0, ki=0.0, kd=0.0, torque_limit=[0.2, 0.01]))
    out = pid.update([0.3, 0.3], [0.0, 0.0], 0.0)
    np.testing.assert_allclose(out.torque, [0.2, 0.01])
    np.testing.assert_array_equal(out.saturated, [True, True])


def _setpoint_jump_outputs(config):
    pid = JointPid(config, n=1)
    outputs = [pid.update([0.0], [0.0], k * DT) for k in range(5)]
    outputs.append(pid.update([0.1], [0.0], 5 * DT))  # the target jumps by 0.1 rad
    return outputs


def test_derivative_on_measurement_gives_no_kick_on_a_setpoint_jump():
    base = PidConfig(kp=0.06, ki=0.0, kd=0.01, torque_limit=10.0)
    on_error = _setpoint_jump_outputs(base)[-1]
    on_measurement = _setpoint_jump_outputs(base.replace(derivative_on='measurement'))[-1]
    assert on_error.derivative[0] == pytest.approx(0.1 / DT)
    assert on_error.torque[0] == pytest.approx(0.06 * 0.1 + 0.01 * 0.1 / DT)
    assert on_measurement.derivative[0] == 0.0
    assert on_measurement.torque[0] == pytest.approx(0.06 * 0.1)


def test_derivative_on_measurement_uses_given_velocities():
    pid = JointPid(PidConfig(kp=0.0, ki=0.0, kd=2.0, derivative_on='measurement',
                             torque_limit=10.0))
    out = pid.update([0.0, 0.0], [0.0, 0.0], 0.0, measured_velocity=[0.5, -1.0])
    np.testing.assert_allclose(out.derivative, [-0.5, 1.0])
    # Measurement moved a lot, but the given velocity wins over differencing.
    out = pid.update([0.0, 0.0], [3.0, 3.0], DT, measured_velocity=[0.5, -1.0],
                     desired_velocity=[1.0, 1.0])
    np.testing.assert_allclose(out.derivative, [0.5, 2.0])
    np.testing.assert_allclose(out.torque, [1.0, 4.0])
    # Without a measured velocity the measurement is differenced (target motion ignored).
    out = pid.update([9.0, 9.0], [3.1, 2.9], 2 * DT)
    np.testing.assert_allclose(out.derivative, [-0.1 / DT, 0.1 / DT])


def test_velocity_inputs_are_ignored_with_derivative_on_error():
    pid = JointPid(PidConfig(kp=0.0, ki=0.0, kd=1.0, torque_limit=10.0), n=1)
    pid.update([0.0], [0.0], 0.0, measured_velocity=[5.0])
    out = pid.update([0.0], [0.01], DT, measured_velocity=[5.0], desired_velocity=[2.0])
    assert out.derivative[0] == pytest.approx(-0.01 / DT)


def test_derivative_filter_is_a_first_order_response():
    tau = 0.05
    config = PidConfig(kp=0.0, ki=0.0, kd=1.0, torque_limit=100.0, derivative_on='measurement',
                       derivative_filter_tau=tau)
    pid = JointPid(config, n=1)
    pid.update([0.0], [0.0], 0.0, measured_velocity=[0.0])
    for k in range(1, 101):  # velocity steps to 2 rad/s: D = -2·(1 - exp(-t/τ))
        out = pid.update([0.0], [0.0], k * DT, measured_velocity=[2.0])
        assert out.derivative[0] == pytest.approx(-2.0 * (1.0 - math.exp(-k * DT / tau)),
                                                  rel=1e-9)
    assert out.derivative[0] == pytest.approx(-2.0, rel=1e-3)

    # Error step through differencing: the one-sample impulse Δe/dt is spread out as a
    # decaying exponential, peak attenuated by (1 - exp(-dt/τ)).
    unfiltered = _setpoint_jump_outputs(config.replace(derivative_on='error',
                                                       derivative_filter_tau=0.0))
    assert unfiltered[-1].derivative[0] == pytest.approx(0.1 / DT)
    pid = JointPid(config.replace(derivative_on='error'), n=1)
    for k in range(5):
        pid.update([0.0], [0.0], k * DT)
    keep = math.exp(-DT / tau)
    for m in range(20):
        out = pid.update([0.1], [0.0], (5 + m) * DT)
        assert out.derivative[0] == pytest.approx((1.0 - keep) * 0.1 / DT * keep ** m,
                                                  rel=1e-9)
    assert (1.0 - keep) < 0.1  # the step derivative really is attenuated


def _blocked_plant_integrals(mode, seconds=20.0):
    """Return the integral history when the joint cannot move and the error is constant."""
    pid = JointPid(PidConfig(kp=0.06, ki=0.04, kd=0.01, anti_windup=mode, kaw=10.0), n=1)
    history = []
    for k in range(int(seconds / DT)):
        out = pid.update([0.5], [0.0], k * DT)
        history.append((out.integral[0], out.saturated[0], out.torque[0]))
    return history


def test_anti_windup_keeps_the_integral_bounded_under_long_saturation():
    none = _blocked_plant_integrals('none')
    # Without anti-windup the integral grows without bound: e·t.
    assert none[-1][0] == pytest.approx(0.5 * (len(none) - 1) * DT)
    # Kp·e alone does not saturate (0.03 < 0.104 N·m); Ki·I drives it into saturation at
    # I = (limit - Kp·e)/Ki ≈ 1.85 rad·s.
    at_limit = (rig.MAX_TORQUE - 0.06 * 0.5) / 0.04
    assert none[-1][1]
    # Conditional integration stops within one step of reaching the limit.
    # Back-calculation settles where integrating e·dt balances the pull toward the clamp:
    # e·dt = (1 - exp(-kaw·dt))·(τ_unclamped - limit)/Ki with τ_unclamped computed from
    # I + e·dt, so I = at_limit + e·dt·(1/(1 - exp(-kaw·dt)) - 1) ≈ at_limit + e/kaw.
    back_calculation_steady = at_limit + 0.5 * DT * (1.0 / (1.0 - math.exp(-10.0 * DT)) - 1.0)
    for mode, steady in (('conditional', at_limit),
                         ('back_calculation', back_calculation_steady)):
        history = _blocked_plant_integrals(mode)
        integrals = [row[0] for row in history]
        assert max(integrals) <= steady + 0.5 * DT + 1e-9, mode
        assert integrals[-1] == pytest.approx(steady, abs=0.5 * DT), mode
        # Flat at the end: no growth over the last 10 s.
        assert integrals[-1] - integrals[len(integrals) // 2] == pytest.approx(0.0, abs=1e-6)
        assert history[-1][2] == pytest.approx(rig.MAX_TORQUE, rel=1e-3)  # still pushing
    assert none[-1][0] > 5.0 * at_limit


def _unit_inertia_step(mode, goal=2.0, seconds=40.0):
    """Simulate J·θ̈ = τ with J = 1 kg·m² (semi-implicit Euler) under the PID."""
    pid = JointPid(PidConfig(kp=2.0, ki=1.0, kd=2.0, torque_limit=1.0, anti_windup=mode,
                             kaw=10.0), n=1)
    theta = velocity = 0.0
    positions, integrals = [], []
    for k in range(int(seconds / DT)):
        out = pid.update([goal], [theta], k * DT)
        velocity += out.torque[0] * DT
        theta += velocity * DT
        positions.append(theta)
        integrals.append(out.integral[0])
    positions = np.array(positions)
    outside = np.nonzero(np.abs(positions - goal) > 0.02 * goal)[0]
    assert outside[-1] < len(positions) - 1, f'{mode} never settled'
    settling_time = (outside[-1] + 1) * DT
    return positions.max() - goal, settling_time, max(np.abs(integrals))


def test_anti_windup_recovers_faster_on_a_unit_inertia_plant():
    overshoot_none, settle_none, _ = _unit_inertia_step('none')
    assert overshoot_none > 0.5  # the wound-up integral overshoots badly
    for mode in ('conditional', 'back_calculation'):
        overshoot, settle, _ = _unit_inertia_step(mode)
        assert overshoot < 0.5 * overshoot_none, mode
        assert settle < settle_none - 1.0, mode


BAD_CONFIGS = [
    dict(kp=-0.1), dict(ki=math.nan), dict(kd=math.inf), dict(kp='fast'), dict(kp=None),
    dict(torque_limit=-1.0), dict(torque_limit=math.inf), dict(torque_limit=math.nan),
    dict(derivative_filter_tau=-0.01), dict(derivative_filter_tau=math.inf),
    dict(kaw=-1.0), dict(kaw=math.nan), dict(integral_limit=-1.0), dict(integral_limit=math.nan),
    dict(derivative_on='setpoint'), dict(anti_windup='clamp'), dict(anti_windup=None),
    dict(kp=[0.1, 0.2, 0.3]), dict(kp=[[0.1, 0.2]]), dict(kp=[]), dict(kd=[0.1, -0.1]),
]


@pytest.mark.parametrize('changes', BAD_CONFIGS, ids=[repr(c) for c in BAD_CONFIGS])
def test_invalid_config_raises_and_changes_nothing(changes):
    config = PidConfig().replace(**changes)
    with pytest.raises(ValueError):
        config.validate(2)
    with pytest.raises(ValueError):
        JointPid(config)
    pid, twin = JointPid(), JointPid()
    for k in range(3):
        pid.update([1.0, 2.0], [0.5, 0.2 * k], k * DT)
        twin.update([1.0, 2.0], [0.5, 0.2 * k], k * DT)
    before = pid.config
    with pytest.raises(ValueError):
        pid.set_config(config)
    assert pid.config is before
    a = pid.update([1.0, 2.0], [0.6, 0.7], 3 * DT)
    b = twin.update([1.0, 2.0], [0.6, 0.7], 3 * DT)
    np.testing.assert_array_equal(a.torque, b.torque)
    np.testing.assert_array_equal(a.integral, b.integral)


def test_config_error_messages_name_the_problem():
    with pytest.raises(ValueError, match='kp must be non-negative'):
        PidConfig(kp=-1.0).validate()
    with pytest.raises(ValueError, match='unknown anti_windup'):
        PidConfig(anti_windup='x').validate()
    with pytest.raises(ValueError, match='expected 2'):
        PidConfig(kd=[1.0, 2.0, 3.0]).validate(2)
    with pytest.raises(ValueError, match='unknown PidConfig field'):
        PidConfig().replace(kq=1.0)
    assert set(DERIVATIVE_MODES) == {'error', 'measurement'}
    assert set(ANTI_WINDUP_MODES) == {'none', 'conditional', 'back_calculation'}


BAD_INPUTS = [
    dict(desired=[math.nan, 0.0]), dict(measured=[0.0, math.inf]), dict(desired=[1.0]),
    dict(measured=[1.0, 2.0, 3.0]), dict(desired='ab'), dict(measured=None), dict(t=math.nan),
    dict(t=math.inf), dict(t='now'), dict(t=None), dict(measured_velocity=[0.0, math.nan]),
    dict(desired_velocity=[1.0]), dict(desired=[1e308, 0.0], measured=[-1e308, 0.0]),
]


@pytest.mark.parametrize('bad', BAD_INPUTS, ids=[repr(b) for b in BAD_INPUTS])
def test_invalid_input_raises_and_changes_nothing(bad):
    config = PidConfig(derivative_on='measurement', derivative_filter_tau=0.02,
                       anti_windup='back_calculation')
    pid, twin = JointPid(config), JointPid(config)
    for k in range(4):
        for controller in (pid, twin):
            controller.update([1.0, 2.0], [0.1 * k, 0.3], k * DT)
    integral, derivative = pid.integral, pid.derivative
    call = dict(desired=[1.0, 2.0], measured=[0.5, 0.5], t=4 * DT)
    call.update(bad)
    with pytest.raises(ValueError):
        pid.update(**call)
    np.testing.assert_array_equal(pid.integral, integral)
    np.testing.assert_array_equal(pid.derivative, derivative)
    # the previous sample and its time are unchanged too: the next step equals the twin's
    # (derivative on measurement, no velocity given: it differences the previous measurement)
    a = pid.update([1.0, 2.0], [0.5, 0.5], 4 * DT)
    b = twin.update([1.0, 2.0], [0.5, 0.5], 4 * DT)
    np.testing.assert_array_equal(a.torque, b.torque)
    np.testing.assert_array_equal(a.derivative, b.derivative)
    assert a.dt == b.dt


def test_nonpositive_dt_holds_integral_and_derivative():
    pid = JointPid(PidConfig(kp=0.5, ki=0.2, kd=0.1, torque_limit=100.0))
    pid.update([1.0, 1.0], [0.0, 0.0], 1.0)
    good = pid.update([1.0, 1.0], [0.1, 0.2], 1.0 + DT)
    for t in (1.0 + DT, 1.0, 0.0, -5.0):  # duplicate, then out-of-order stamps
        held = pid.update([1.0, 1.0], [0.4, 0.3], t)
        assert not held.stepped
        np.testing.assert_array_equal(held.integral, good.integral)
        np.testing.assert_array_equal(held.derivative, good.derivative)
        expected = 0.5 * held.error + 0.2 * good.integral + 0.1 * good.derivative
        np.testing.assert_allclose(held.torque, expected)
        np.testing.assert_allclose(held.error, [0.6, 0.7])
        assert np.all(np.isfinite(held.torque))
    # The next good sample is differenced and integrated against the last accepted one.
    nxt = pid.update([1.0, 1.0], [0.15, 0.25], 1.0 + 2 * DT)
    assert nxt.stepped and nxt.dt == pytest.approx(DT)
    np.testing.assert_allclose(nxt.derivative, [-0.05 / DT, -0.05 / DT])
    np.testing.assert_allclose(nxt.integral, good.integral + np.array([0.85, 0.75]) * DT)


def test_set_config_keeps_integral_and_the_jump_is_what_the_gains_imply():
    old = PidConfig(kp=0.06, ki=0.04, kd=0.01, torque_limit=10.0)
    new = PidConfig(kp=0.1, ki=0.02, kd=0.005, torque_limit=10.0)
    pid, twin = JointPid(old), JointPid(old)
    rng = np.random.default_rng(1)
    for k in range(50):
        measured = rng.normal(size=2)
        pid.update([1.0, -1.0], measured, k * DT)
        twin.update([1.0, -1.0], measured, k * DT)
    integral = pid.integral
    assert np.all(np.abs(integral) > 0.01)
    pid.set_config(new)
    assert pid.config is new
    np.testing.assert_array_equal(pid.integral, integral)
    a = pid.update([1.0, -1.0], [0.3, 0.1], 50 * DT)
    b = twin.update([1.0, -1.0], [0.3, 0.1], 50 * DT)
    np.testing.assert_array_equal(a.integral, b.integral)  # same state evolution
    np.testing.assert_array_equal(a.derivative, b.derivative)
    jump = (0.1 - 0.06) * a.error + (0.02 - 0.04) * a.integral + (0.005 - 0.01) * a.derivative
    np.testing.assert_allclose(a.torque - b.torque, jump, atol=1e-15)
    # A smaller integral limit clips the kept integral.
    pid.set_config(new.replace(integral_limit=0.001))
    assert np.all(np.abs(pid.integral) <= 0.001)


def test_reset_forgets_history_and_can_preset_the_integral():
    pid = JointPid(PidConfig(kp=1.0, ki=1.0, kd=1.0, torque_limit=100.0))
    pid.update([0.0, 0.0], [0.0, 0.0], 0.0)
    pid.update([1.0, 1.0], [0.0, 0.0], DT)
    pid.reset(integral=[0.5, -0.5])
    np.testing.assert_array_equal(pid.integral, [0.5, -0.5])
    out = pid.update([2.0, 2.0], [0.0, 0.0], 0.0)  # an earlier stamp is fine after reset
    assert not out.stepped and out.dt == 0.0  # a first call: the history was forgotten
    np.testing.assert_array_equal(out.derivative, [0.0, 0.0])
    np.testing.assert_allclose(out.torque, [2.5, 1.5])
    with pytest.raises(ValueError):
        pid.reset(integral=[1.0, 2.0, 3.0])
    with pytest.raises(ValueError):
        pid.reset(integral=[math.inf, 0.0])
    # the failed resets changed nothing: the next sample is stepped from the last one
    np.testing.assert_array_equal(pid.integral, [0.5, -0.5])
    assert pid.update([2.0, 2.0], [0.0, 0.0], DT).stepped
    pid.reset()
    np.testing.assert_array_equal(pid.integral, [0.0, 0.0])


def test_state_and_outputs_do_not_alias_caller_arrays():
    pid = JointPid(PidConfig(kp=1.0, ki=1.0, kd=1.0, torque_limit=100.0))
    measured = np.array([0.0, 0.0])
    out = pid.update([1.0, 1.0], measured, 0.0)
    measured[:] = 5.0
    out.error[:] = 99.0
    out.integral[:] = 99.0
    nxt = pid.update([1.0, 1.0], [0.0, 0.0], DT)
    np.testing.assert_allclose(nxt.derivative, [0.0, 0.0])
    np.testing.assert_allclose(nxt.integral, [DT, DT])


def test_n_joint_and_constructor_validation():
    pid = JointPid(PidConfig(kp=[1.0, 2.0, 3.0], ki=0.0, kd=0.0, torque_limit=100.0), n=3)
    out = pid.update([1.0, 1.0, 1.0], [0.0, 0.0, 0.0], 0.0)
    np.testing.assert_allclose(out.torque, [1.0, 2.0, 3.0])
    for n in (0, -1, 2.5, True, 'two'):
        with pytest.raises(ValueError):
            JointPid(n=n)
    with pytest.raises(ValueError):
        JointPid(config={'kp': 1.0})


MODES = st.sampled_from([(d, a) for d in DERIVATIVE_MODES for a in ANTI_WINDUP_MODES])


@settings(max_examples=60, deadline=None)
@given(modes=MODES,
       gains=st.tuples(*[st.floats(0.0, 10.0)] * 3),
       tau=st.floats(0.0, 0.5),
       steps=st.lists(st.tuples(st.floats(-0.01, 0.02),  # dt, sometimes ≤ 0
                                st.floats(-10.0, 10.0), st.floats(-10.0, 10.0),
                                st.floats(-10.0, 10.0)),
                      min_size=1, max_size=40))
def test_property_output_is_finite_and_within_the_limit(modes, gains, tau, steps):
    derivative_on, anti_windup = modes
    pid = JointPid(PidConfig(kp=gains[0], ki=gains[1], kd=gains[2], derivative_on=derivative_on,
                             anti_windup=anti_windup, derivative_filter_tau=tau))
    t = 0.0
    for dt, desired, measured, velocity in steps:
        t += dt
        out = pid.update([desired, -desired], [measured, 0.0], t,
                         measured_velocity=[velocity, -velocity])
        assert np.all(np.isfinite(out.torque)) and np.all(np.isfinite(out.torque_unclamped))
        assert np.all(np.abs(out.torque) <= rig.MAX_TORQUE)
        np.testing.assert_array_equal(out.saturated,
                                      np.abs(out.torque_unclamped) > rig.MAX_TORQUE)
        np.testing.assert_array_equal(out.torque, np.clip(out.torque_unclamped,
                                                          -rig.MAX_TORQUE,
                                                          rig.MAX_TORQUE))


def test_per_joint_filter_and_integral_limit():
    config = PidConfig(kp=0.0, ki=1.0, kd=1.0, torque_limit=100.0, derivative_on='measurement',
                       derivative_filter_tau=[0.05, 0.0], integral_limit=[0.01, math.inf])
    pid = JointPid(config)
    pid.update([1.0, 1.0], [0.0, 0.0], 0.0, measured_velocity=[0.0, 0.0])
    out = pid.update([1.0, 1.0], [0.0, 0.0], DT, measured_velocity=[1.0, 1.0])
    keep = math.exp(-DT / 0.05)
    np.testing.assert_allclose(out.derivative, [-(1.0 - keep), -1.0])
    for k in range(2, 10):
        out = pid.update([1.0, 1.0], [0.0, 0.0], k * DT, measured_velocity=[1.0, 1.0])
    np.testing.assert_allclose(out.integral, [0.01, 9 * DT])


class _Out:
    """What JointPid.update_into writes into."""


@pytest.mark.parametrize('derivative_on', DERIVATIVE_MODES)
@pytest.mark.parametrize('anti_windup', ANTI_WINDUP_MODES)
def test_update_into_is_update_bit_for_bit(derivative_on, anti_windup):
    config = PidConfig(kp=0.8, ki=2.0, kd=0.05, torque_limit=[0.1, 0.05],
                       derivative_on=derivative_on, anti_windup=anti_windup, kaw=20.0,
                       derivative_filter_tau=[0.0, 0.01], integral_limit=[0.02, math.inf])
    a, b = JointPid(config), JointPid(config)
    rng = np.random.default_rng(len(derivative_on) + 7 * len(anti_windup))
    out = _Out()
    t = 0.0
    for k in range(4000):
        t += rng.uniform(-0.002, 0.006)  # duplicate and out-of-order stamps too
        desired, measured = rng.normal(0.0, 0.5, 2), rng.normal(0.0, 0.5, 2)
        mv = rng.normal(0.0, 2.0, 2) if k % 3 else None
        dv = rng.normal(0.0, 1.0, 2) if k % 5 == 0 else None
        if k % 997 == 0:
            a.reset(integral=[0.01, -0.01])
            b.reset(integral=[0.01, -0.01])
        ref = a.update(desired, measured, t, measured_velocity=mv, desired_velocity=dv)
        stepped = b.update_into(out, *desired.tolist(), *measured.tolist(), t,
                                *(mv.tolist() if mv is not None else (None, None)),
                                *(dv.tolist() if dv is not None else (None, None)))
        assert stepped == ref.stepped
        for j in range(2):
            n = j + 1
            assert getattr(out, f'torque{n}') == ref.torque[j]
            assert getattr(out, f'torque_unclamped{n}') == ref.torque_unclamped[j]
            assert getattr(out, f'error{n}') == ref.error[j]
            assert getattr(out, f'integral{n}') == ref.integral[j]
            assert getattr(out, f'derivative{n}') == ref.derivative[j]
            assert getattr(out, f'saturated{n}') == ref.saturated[j]
            assert type(getattr(out, f'torque{n}')) is float
            assert type(getattr(out, f'saturated{n}')) is bool
    np.testing.assert_array_equal(a.integral, b.integral)
    np.testing.assert_array_equal(a.derivative, b.derivative)
    with pytest.raises(ValueError, match='two-joint'):
        JointPid(n=3).update_into(out, 0.0, 0.0, 0.0, 0.0, 0.0)
