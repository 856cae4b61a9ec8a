"""Tests of the step-response metrics against responses with known analytic answers."""

import math

import numpy as np
import pytest

from fivebar_analysis import metrics
from fivebar_analysis.metrics import (cartesian_step_metrics, format_table, loop_timing,
                                      saturation_time, step_metrics, step_response_summary)

RATE = 1000.0


def first_order(tau, t_end=None, y0=0.0, y1=1.0, rate=RATE):
    """Return t, y of y0 + (y1 - y0)(1 - exp(-t/tau))."""
    t_end = 12.0 * tau if t_end is None else t_end
    t = np.arange(0.0, t_end, 1.0 / rate)
    return t, y0 + (y1 - y0) * (1.0 - np.exp(-t / tau))


def second_order(zeta, wn, t):
    """Return the unit step response of wn^2 / (s^2 + 2 zeta wn s + wn^2), zeta < 1."""
    wd = wn * math.sqrt(1.0 - zeta * zeta)
    phi = math.acos(zeta)
    return 1.0 - np.exp(-zeta * wn * t) / math.sqrt(1.0 - zeta * zeta) * np.sin(wd * t + phi)


def bisect(f, lo, hi, n=80):
    """Return the root of f in [lo, hi] (f(lo), f(hi) of opposite signs)."""
    flo = f(lo)
    for _ in range(n):
        mid = 0.5 * (lo + hi)
        fm = f(mid)
        if (fm > 0) == (flo > 0):
            lo, flo = mid, fm
        else:
            hi = mid
    return 0.5 * (lo + hi)


def test_first_order_rise_settling_overshoot():
    """First order: rise tau ln 9, 2 % settling tau ln 50, no overshoot."""
    tau = 0.2
    t, y = first_order(tau)
    m = step_metrics(t, y, 0.0, 1.0)
    assert m.rise_time == pytest.approx(tau * math.log(9.0), abs=2e-4)
    assert m.settling_time == pytest.approx(tau * math.log(50.0), abs=2e-4)
    assert m.overshoot == 0.0
    assert m.steady_state_error < 1e-4
    assert m.reasons == {}


def test_first_order_downward_step_with_offset_start():
    """A downward step from a non-zero start gives the same times."""
    tau = 0.5
    t, y = first_order(tau, y0=2.0, y1=-1.0)
    m = step_metrics(t, y, 2.0, -1.0)
    assert m.step == pytest.approx(-3.0)
    assert m.rise_time == pytest.approx(tau * math.log(9.0), abs=2e-4)
    assert m.settling_time == pytest.approx(tau * math.log(50.0), abs=2e-4)
    assert m.overshoot == 0.0


@pytest.mark.parametrize('zeta', [0.2, 0.5, 0.7])
def test_second_order_overshoot_rise_settling(zeta):
    """Second order: overshoot exp(-pi zeta/sqrt(1-zeta^2)); rise and settling by bisection."""
    wn = 10.0
    t = np.arange(0.0, 8.0, 1.0 / RATE)
    y = second_order(zeta, wn, t)
    m = step_metrics(t, y, 0.0, 1.0)
    expected_os = 100.0 * math.exp(-math.pi * zeta / math.sqrt(1.0 - zeta * zeta))
    assert m.overshoot == pytest.approx(expected_os, rel=1e-3)

    wd = wn * math.sqrt(1.0 - zeta * zeta)
    tp = math.pi / wd

    def resp(x):
        return float(second_order(zeta, wn, np.array([x]))[0])
    t10 = bisect(lambda x: resp(x) - 0.1, 0.0, tp)
    t90 = bisect(lambda x: resp(x) - 0.9, 0.0, tp)
    assert m.rise_time == pytest.approx(t90 - t10, abs=2e-3)

    # The last excursion past the 2 % band is at the last extremum k*pi/wd whose error exceeds
    # 0.02; the settling time is where the error falls to 0.02 after it.
    ratio = math.exp(-zeta * wn * math.pi / wd)
    k = max(k for k in range(1, 200) if ratio ** k > 0.02)
    t_k = k * math.pi / wd
    ts = bisect(lambda x: abs(resp(x) - 1.0) - 0.02, t_k, t_k + math.pi / wd / 2.0)
    assert m.settling_time == pytest.approx(ts, abs=2e-3)
    # And within the classical envelope bound.
    assert m.settling_time <= math.log(50.0 / math.sqrt(1 - zeta * zeta)) / (zeta * wn) + 1e-3


def test_steady_state_error_last_window_and_fraction():
    """Residual error over the last window or the last 10 %; band around target or final."""
    tau = 0.1
    t, y = first_order(tau, t_end=5.0, y1=0.95)
    m = step_metrics(t, y, 0.0, 1.0, ss_window=1.0)
    assert m.steady_state_error == pytest.approx(0.05, abs=1e-6)
    assert m.final_value == pytest.approx(0.95, abs=1e-6)
    # 5 % residual error: never inside the 2 % band of the target ...
    assert math.isnan(m.settling_time)
    assert 'band' in m.reasons['settling_time']
    # ... but settled around its own final value.
    mf = step_metrics(t, y, 0.0, 1.0, settle_reference='final')
    assert mf.settling_time == pytest.approx(tau * math.log(0.95 / 0.02), abs=2e-4)
    # The default tail is the last 10 % of the duration.
    y2 = y.copy()
    y2[t < 4.5] = 0.0
    assert step_metrics(t, y2, 0.0, 1.0).steady_state_error == pytest.approx(0.05, abs=1e-6)


def test_t_step_ignores_samples_before_the_step():
    """Samples before t_step do not count."""
    tau = 0.2
    t, y = first_order(tau)
    t_shift = np.concatenate([np.arange(-1.0, 0.0, 1.0 / RATE), t + 0.0])
    y_shift = np.concatenate([np.zeros(int(RATE)), y])
    m = step_metrics(t_shift, y_shift, 0.0, 1.0, t_step=0.0)
    assert m.rise_time == pytest.approx(tau * math.log(9.0), abs=2e-3)
    assert m.settling_time == pytest.approx(tau * math.log(50.0), abs=2e-3)


def test_partial_data_gives_nan_with_reasons():
    """Data cut before 90 % of the step: NaN rise and settling with reasons."""
    tau = 1.0
    t, y = first_order(tau, t_end=1.5)  # cut at 78 % of the step
    m = step_metrics(t, y, 0.0, 1.0)
    assert math.isnan(m.rise_time) and '90%' in m.reasons['rise_time']
    assert math.isnan(m.settling_time) and m.reasons['settling_time']
    assert m.overshoot == 0.0
    assert math.isfinite(m.steady_state_error)


@pytest.mark.parametrize('t, y', [([], []), ([0.0], [1.0]), ([0.0, 1.0], [0.0])])
def test_degenerate_inputs_never_raise(t, y):
    """Empty, single-sample and mismatched inputs give NaN and reasons."""
    m = step_metrics(t, y, 0.0, 1.0)
    for name in ('rise_time', 'settling_time', 'overshoot', 'steady_state_error'):
        assert math.isnan(getattr(m, name))
        assert m.reasons[name]


def test_zero_step_and_nonfinite_inputs():
    """A zero step, a NaN start and NaN samples are handled."""
    t = np.linspace(0.0, 1.0, 101)
    m = step_metrics(t, np.full_like(t, 0.3), 0.3, 0.3)
    assert math.isnan(m.rise_time) and 'too small' in m.reasons['rise_time']
    assert m.steady_state_error == pytest.approx(0.0)
    m = step_metrics(t, t, math.nan, 1.0)
    assert math.isnan(m.steady_state_error) and 'finite' in m.reasons['steady_state_error']
    t2, y2 = first_order(0.2)
    y2[100:110] = np.nan
    m = step_metrics(t2, y2, 0.0, 1.0)
    assert m.rise_time == pytest.approx(0.2 * math.log(9.0), abs=2e-3)
    assert '10 non-finite' in m.reasons['data']
    assert m.as_dict()['reasons'].startswith('data:')


def test_cartesian_first_order_diagonal_move():
    """A diagonal end-effector move with a constant offset, against the analytic curve."""
    tau = 0.15
    t = np.arange(0.0, 3.0, 1.0 / RATE)
    p0 = np.array([0.04, 0.1931])
    pt = np.array([0.01, 0.0731])
    s = 1.0 - np.exp(-t / tau)
    p = p0 + s[:, None] * (pt - p0) + np.array([0.0, 0.0005])  # 0.5 mm constant offset
    m = cartesian_step_metrics(t, p, p0, pt)
    length = float(np.hypot(*(pt - p0)))
    u = (pt - p0) / length
    off = np.array([0.0, 0.0005])
    # Progress along u is s*L + off.u: the 10 % and 90 % levels are reached at
    # s = level - off.u / L, i.e. t = -tau ln(1 - s).
    c = float(off @ u) / length
    t10, t90 = (-tau * math.log(1.0 - (lv - c)) for lv in (0.1, 0.9))
    assert m.rise_time == pytest.approx(t90 - t10, abs=2e-3)
    assert c < 0 and m.overshoot == 0.0  # the offset points back along the step
    assert m.steady_state_error == pytest.approx(0.0005, abs=1e-5)
    assert m.step == pytest.approx(length)
    # Settling with a 0.5 mm offset: the distance to the target reaches 2 % of |step|
    # (2.47 mm) when |offset + remaining| = 0.02 L; check against the analytic curve.

    def dist(x):
        return float(np.hypot(*(-(math.exp(-x / tau)) * length * u + off)))
    ts = bisect(lambda x: dist(x) - 0.02 * length, 0.0, 3.0)
    assert m.settling_time == pytest.approx(ts, abs=2e-3)


def test_cartesian_overshoot_along_the_step():
    """Overshoot is measured along the step direction."""
    t = np.arange(0.0, 4.0, 1.0 / RATE)
    y = second_order(0.3, 8.0, t)
    p0, pt = np.array([0.0, 0.1]), np.array([0.03, 0.1])
    p = p0 + y[:, None] * (pt - p0)
    m = cartesian_step_metrics(t, p, p0, pt)
    assert m.overshoot == pytest.approx(100 * math.exp(-math.pi * 0.3 / math.sqrt(0.91)),
                                        rel=1e-3)


def test_cartesian_bad_shapes():
    """Mismatched position and time lengths give NaN with a reason."""
    m = cartesian_step_metrics([0, 1, 2], np.zeros((2, 2)), (0, 0), (1, 1))
    assert math.isnan(m.rise_time) and '3 samples' in m.reasons['rise_time']


def test_loop_timing_counts_late_and_dropped():
    """Gaps of 2 and 4 periods: 2 late samples, 4 dropped."""
    t = np.arange(0, 1000) / 200.0
    keep = np.ones(t.size, bool)
    keep[100] = False          # one missing: gap of 2 periods
    keep[500:503] = False      # three missing: gap of 4 periods
    lt = loop_timing(t[keep], nominal_rate=200.0)
    assert lt.late_samples == 2
    assert lt.dropped_samples == 4
    assert lt.max_gap == pytest.approx(4 / 200.0)
    assert lt.rate == pytest.approx((keep.sum() - 1) / (t[-1] - t[0]))
    clean = loop_timing(t)
    assert clean.late_samples == 0 and clean.dropped_samples == 0
    assert clean.rate == pytest.approx(200.0)
    assert loop_timing([1.0]).reason


def test_saturation_time_from_voltage_and_flags():
    """Saturation time from |V| >= limit and from the flags agree."""
    t = np.arange(0, 400) / 200.0
    v = np.zeros((400, 2))
    v[:100, 0] = 9.5
    v[50:150, 1] = -9.5
    assert saturation_time(t, v, 9.5) == pytest.approx(150 / 200.0)
    flags = np.abs(v) >= 9.5
    assert saturation_time(t, saturated=flags) == pytest.approx(150 / 200.0)
    assert saturation_time(t, v * 0.5, 9.5) == 0.0


def test_step_response_summary_keys_and_values():
    """The summary has the table keys and the analytic values."""
    tau = 0.1
    t = np.arange(0, 2000) / 1000.0
    th0 = np.array([math.pi / 2, math.pi / 2])
    tht = np.array([2.72, 0.42])
    s = 1.0 - np.exp(-t / tau)
    th = th0 + s[:, None] * (tht - th0)
    vel = np.gradient(th, t, axis=0)
    volts = np.clip(50 * (tht - th), -9.5, 9.5)
    ee0, eet = np.array([0.04, 0.1931]), np.array([0.04, 0.0731])
    ee = ee0 + s[:, None] * (eet - ee0)
    out = step_response_summary(t, th, th0, tht, ee=ee, ee0=ee0, ee_target=eet,
                                velocity=vel, voltage=volts, voltage_limit=9.5,
                                nominal_rate=1000.0)
    for key in metrics.SUMMARY_COLUMNS:
        assert key in out
    assert out['rise_time_s'] == pytest.approx(tau * math.log(9.0), abs=2e-3)
    assert out['theta1_settling_time_s'] == pytest.approx(tau * math.log(50.0), abs=2e-3)
    assert out['peak_velocity_rad_s'] == pytest.approx(np.max(np.abs(vel)))
    assert out['peak_voltage_v'] == pytest.approx(9.5)
    sat = np.any(np.abs(volts) >= 9.5 - 1e-6, axis=1)
    assert out['saturation_time_s'] == pytest.approx(sat.sum() / 1000.0)
    assert out['loop_rate_hz'] == pytest.approx(1000.0)
    assert out['late_samples'] == 0
    assert out['ss_error_mm'] < 1e-3
    text = format_table([dict(out, step=1)])
    assert 'rise_time_s' in text.splitlines()[0] and len(text.splitlines()) == 2


def test_summary_without_end_effector_uses_slower_joint():
    """Without an end effector the summary takes the slower joint."""
    t = np.arange(0, 2000) / 1000.0
    th = np.stack([1.0 - np.exp(-t / 0.1), 1.0 - np.exp(-t / 0.2)], axis=1)
    out = step_response_summary(t, th, (0, 0), (1, 1))
    assert out['rise_time_s'] == pytest.approx(0.2 * math.log(9.0), abs=2e-3)
    assert math.isnan(out['ss_error_mm'])
    assert 'no end-effector' in out['reasons']
    assert math.isnan(out['peak_voltage_v'])
