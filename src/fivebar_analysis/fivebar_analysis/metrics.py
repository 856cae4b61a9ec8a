"""
Step-response and loop-timing metrics (functional core: numpy only, no ROS).

Shared by the gain study (:mod:`fivebar_analysis.gain_study`) and the session analysis
(``fivebar_bringup.analyze_session``), so both report the same numbers for the same arrays.

Definitions (``t`` in s, relative to the step instant ``t_step``, default the first sample):

* **rise time**: time from the first crossing of 10 % of the step to the first crossing of 90 %
  (linear interpolation between samples), the step being ``y_final_target − y0``;
* **settling time** (2 %): time after which ``|y − reference|`` stays within
  ``settle_band·|step|`` until the end of the data (interpolated entry into the band); the
  reference is the target (default) or the final value (mean of the tail window);
* **overshoot** (%): largest excursion past the target, in percent of the step, 0 if none;
* **steady-state error**: mean ``|y − y_final_target|`` over the last ``ss_window`` seconds, or
  over the last ``ss_fraction`` of the data's duration when no window is given.

Nothing raises on short, partial or degenerate data: a metric that cannot be computed is NaN and
its name maps to a one-line reason in ``reasons``. Non-finite samples are dropped first.
"""

from dataclasses import dataclass, field
import math

import numpy as np

#: Default settling band (fraction of the step).
SETTLE_BAND = 0.02
#: Default rise-time levels (fractions of the step).
RISE_LEVELS = (0.1, 0.9)
#: Default tail of the data used for the steady-state error when no window is given.
SS_FRACTION = 0.1
#: A gap between samples larger than this many nominal periods counts as a late sample.
LATE_FACTOR = 1.5

NAN = math.nan


@dataclass
class StepMetrics:
    """Metrics of one scalar step response (units of ``y`` unless stated)."""

    rise_time: float = NAN          #: s, 10-90 %
    settling_time: float = NAN      #: s, 2 % band
    overshoot: float = NAN          #: percent of the step
    steady_state_error: float = NAN  #: mean |y - target| over the tail
    final_value: float = NAN        #: mean of y over the tail
    step: float = NAN               #: y_final_target - y0
    duration: float = NAN           #: s, from t_step to the last sample
    samples: int = 0                #: finite samples used
    reasons: dict = field(default_factory=dict)  #: metric name -> why it is NaN

    def as_dict(self):
        """Return the metrics as a plain dict (reasons joined into one string)."""
        out = {k: getattr(self, k) for k in ('rise_time', 'settling_time', 'overshoot',
                                             'steady_state_error', 'final_value', 'step',
                                             'duration', 'samples')}
        out['reasons'] = '; '.join(f'{k}: {v}' for k, v in self.reasons.items())
        return out


def _clean(t, y):
    """Return finite, time-sorted float arrays (t, y) and a note, or (None, None, reason)."""
    try:
        t = np.asarray(t, dtype=float).reshape(-1)
        y = np.asarray(y, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        return None, None, 'time and signal must be numeric arrays'
    if t.shape != y.shape:
        return None, None, f'time has {t.size} samples but the signal has {y.size}'
    keep = np.isfinite(t) & np.isfinite(y)
    note = '' if keep.all() else f'{int((~keep).sum())} non-finite samples dropped'
    t, y = t[keep], y[keep]
    if t.size and np.any(np.diff(t) < 0):
        order = np.argsort(t, kind='stable')
        t, y = t[order], y[order]
        note = (note + '; ' if note else '') + 'samples were not in time order (sorted)'
    return t, y, note


def _first_crossing(t, r, level):
    """Return the interpolated time at which ``r`` first reaches ``level`` (NaN if never)."""
    idx = np.flatnonzero(r >= level)
    if idx.size == 0:
        return NAN
    i = int(idx[0])
    if i == 0:
        return float(t[0])
    r0, r1 = r[i - 1], r[i]
    frac = (level - r0) / (r1 - r0) if r1 != r0 else 1.0
    return float(t[i - 1] + frac * (t[i] - t[i - 1]))


def _tail_mask(t, ss_window, ss_fraction):
    """Return a boolean mask of the samples in the steady-state tail."""
    span = t[-1] - t[0]
    width = ss_window if ss_window is not None else ss_fraction * span
    mask = t >= t[-1] - width
    if not mask.any():
        mask[-1] = True
    return mask


def settling_time_of(t, err, band):
    """
    Return when ``|err|`` enters ``band`` for good, relative to ``t[0]``; NaN if never.

    ``err`` is a non-negative error magnitude per sample. The entry time is interpolated between
    the last sample outside the band and the next one.
    """
    t = np.asarray(t, dtype=float)
    err = np.asarray(err, dtype=float)
    outside = np.flatnonzero(err > band)
    if outside.size == 0:
        return 0.0
    i = int(outside[-1])
    if i == err.size - 1:
        return NAN
    e0, e1 = err[i], err[i + 1]
    frac = (e0 - band) / (e0 - e1) if e0 != e1 else 1.0
    return float(t[i] + frac * (t[i + 1] - t[i]) - t[0])


def step_metrics(t, y, y0, y_final_target, *, t_step=None, settle_band=SETTLE_BAND,
                 rise_levels=RISE_LEVELS, ss_window=None, ss_fraction=SS_FRACTION,
                 settle_reference='target', band_min=0.0, min_step=1e-12):
    """
    Compute rise time, settling time, overshoot and steady-state error of one signal.

    ``t`` (s) and ``y`` are 1-D arrays of equal length; ``y0`` is the value before the step and
    ``y_final_target`` the commanded final value. ``t_step`` is the step instant (default
    ``t[0]``); samples before it are ignored. ``settle_reference`` is ``'target'`` or
    ``'final'`` (band around the tail mean, as MATLAB's ``stepinfo``). ``band_min`` is a floor on
    the band half-width in units of ``y`` (e.g. the encoder resolution). Never raises on data:
    uncomputable metrics are NaN with a reason in :attr:`StepMetrics.reasons`.
    """
    out = StepMetrics()
    t, y, note = _clean(t, y)
    if t is None:
        for name in ('rise_time', 'settling_time', 'overshoot', 'steady_state_error'):
            out.reasons[name] = note
        return out
    if note:
        out.reasons['data'] = note
    try:
        y0 = float(y0)
        target = float(y_final_target)
    except (TypeError, ValueError):
        y0 = target = NAN
    if not (math.isfinite(y0) and math.isfinite(target)):
        for name in ('rise_time', 'settling_time', 'overshoot', 'steady_state_error'):
            out.reasons[name] = 'start value and target must be finite'
        return out
    if t_step is not None and math.isfinite(float(t_step)):
        keep = t >= float(t_step)
        t, y = t[keep], y[keep]
        t_ref = float(t_step)
    else:
        t_ref = float(t[0]) if t.size else 0.0
    out.samples = int(t.size)
    out.step = target - y0
    if t.size < 2:
        reason = f'need at least 2 samples after the step, got {t.size}'
        for name in ('rise_time', 'settling_time', 'overshoot', 'steady_state_error'):
            out.reasons[name] = reason
        return out
    out.duration = float(t[-1] - t_ref)

    tail = _tail_mask(t, ss_window, ss_fraction)
    out.final_value = float(np.mean(y[tail]))
    out.steady_state_error = float(np.mean(np.abs(y[tail] - target)))

    step = out.step
    if abs(step) <= min_step:
        reason = f'step of {step:.3g} is too small to normalise'
        for name in ('rise_time', 'settling_time', 'overshoot'):
            out.reasons[name] = reason
        return out
    r = (y - y0) / step
    tr = t - t_ref
    lo, hi = rise_levels
    t_lo = _first_crossing(tr, r, lo)
    t_hi = _first_crossing(tr, r, hi)
    if math.isnan(t_hi):
        out.reasons['rise_time'] = (f'the response never reached {hi:.0%} of the step '
                                    f'(max {np.max(r):.1%})')
    else:
        out.rise_time = t_hi - t_lo
    out.overshoot = float(max(0.0, np.max(r) - 1.0) * 100.0)

    if settle_reference == 'final':
        ref = out.final_value
    else:
        ref = target
    band = max(settle_band * abs(step), float(band_min))
    ts = settling_time_of(tr, np.abs(y - ref), band)
    if math.isnan(ts):
        out.reasons['settling_time'] = (f'not within the {settle_band:.0%} band '
                                        f'(±{band:.3g}) at the end of the data')
        out.settling_time = NAN
    else:
        out.settling_time = float(ts + tr[0])
    return out


def cartesian_step_metrics(t, position, start, target, *, t_step=None, settle_band=SETTLE_BAND,
                           rise_levels=RISE_LEVELS, ss_window=None, ss_fraction=SS_FRACTION,
                           band_min=0.0):
    """
    Compute step metrics of a 2-D end-effector move (m) from ``start`` to ``target``.

    Rise time and overshoot use the progress along the step direction, ``(p − start)·u``; the
    settling time uses the Euclidean distance to the target (band = ``settle_band``·|step|) and
    the steady-state error is the mean Euclidean distance over the tail (m).
    """
    out = StepMetrics()
    try:
        p = np.asarray(position, dtype=float).reshape(-1, 2)
        p0 = np.asarray(start, dtype=float).reshape(2)
        pt = np.asarray(target, dtype=float).reshape(2)
        tt = np.asarray(t, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        reason = 'position must be (N, 2), start and target 2 numbers'
        for name in ('rise_time', 'settling_time', 'overshoot', 'steady_state_error'):
            out.reasons[name] = reason
        return out
    if tt.size != p.shape[0]:
        reason = f'time has {tt.size} samples but the position has {p.shape[0]}'
        for name in ('rise_time', 'settling_time', 'overshoot', 'steady_state_error'):
            out.reasons[name] = reason
        return out
    delta = pt - p0
    length = float(np.hypot(*delta)) if np.all(np.isfinite(delta)) else NAN
    if math.isfinite(length) and length > 0.0:
        progress = (p - p0) @ (delta / length)
    else:
        progress = np.full(tt.size, NAN) if not math.isfinite(length) else p[:, 0] * 0.0
    along = step_metrics(tt, progress, 0.0, length if math.isfinite(length) else NAN,
                         t_step=t_step, settle_band=settle_band, rise_levels=rise_levels,
                         ss_window=ss_window, ss_fraction=ss_fraction, band_min=band_min)
    dist = np.hypot(p[:, 0] - pt[0], p[:, 1] - pt[1])
    # Distance to the target as a step from |delta| to 0: settling and steady-state error.
    radial = step_metrics(tt, dist, length, 0.0, t_step=t_step, settle_band=settle_band,
                          rise_levels=rise_levels, ss_window=ss_window, ss_fraction=ss_fraction,
                          band_min=band_min)
    out.rise_time = along.rise_time
    out.overshoot = along.overshoot
    out.settling_time = radial.settling_time
    out.steady_state_error = radial.steady_state_error
    out.final_value = radial.final_value
    out.step = length
    out.duration = radial.duration
    out.samples = radial.samples
    for name in ('rise_time', 'overshoot'):
        if name in along.reasons:
            out.reasons[name] = along.reasons[name]
    for name in ('settling_time', 'steady_state_error', 'data'):
        if name in radial.reasons:
            out.reasons[name] = radial.reasons[name]
    return out


def peak_abs(values):
    """Return max |values| over all finite entries (NaN when there are none)."""
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    return float(np.max(np.abs(v))) if v.size else NAN


def sample_durations(t):
    """Return the time each sample stands for: forward differences, the last gets the median."""
    t = np.asarray(t, dtype=float).reshape(-1)
    if t.size == 0:
        return np.zeros(0)
    if t.size == 1:
        return np.zeros(1)
    d = np.diff(t)
    return np.append(d, np.median(d))


def saturation_time(t, voltage=None, limit=None, *, eps=1e-6, saturated=None):
    """
    Return the time (s) during which any channel is saturated.

    Saturated means ``|voltage| ≥ limit − eps`` on any column of ``voltage`` (N or (N, k)), or
    where the boolean ``saturated`` array (N or (N, k)) says so when it is given. Each sample
    counts for its forward interval (the last one for the median interval).
    """
    t = np.asarray(t, dtype=float).reshape(-1)
    if saturated is not None:
        flags = np.asarray(saturated, dtype=bool).reshape(t.size, -1).any(axis=1)
    else:
        if voltage is None or limit is None:
            return NAN
        v = np.asarray(voltage, dtype=float).reshape(t.size, -1)
        flags = (np.abs(np.nan_to_num(v, nan=0.0)) >= float(limit) - eps).any(axis=1)
    if t.size < 2:
        return NAN
    return float(np.sum(sample_durations(t)[flags]))


@dataclass
class LoopTiming:
    """Achieved loop rate and gaps of a sampled signal."""

    rate: float = NAN            #: Hz, (N − 1) / (t_last − t_first)
    period: float = NAN          #: s, nominal period the gaps are judged against
    late_samples: int = 0        #: gaps longer than LATE_FACTOR nominal periods
    dropped_samples: int = 0     #: samples missing in those gaps, Σ (round(gap/period) − 1)
    max_gap: float = NAN         #: s, longest gap
    samples: int = 0
    reason: str = ''

    def as_dict(self):
        """Return the fields as a plain dict."""
        return dict(rate=self.rate, period=self.period, late_samples=self.late_samples,
                    dropped_samples=self.dropped_samples, max_gap=self.max_gap,
                    samples=self.samples, reason=self.reason)


def loop_timing(t, nominal_rate=None, *, late_factor=LATE_FACTOR):
    """
    Return the achieved rate and the late/dropped samples of stamps ``t`` (s).

    The nominal period is ``1/nominal_rate`` when given, else the median interval. A gap longer
    than ``late_factor`` periods is one late sample and ``round(gap/period) − 1`` dropped ones.
    """
    out = LoopTiming()
    t = np.asarray(t, dtype=float).reshape(-1)
    t = np.sort(t[np.isfinite(t)])
    out.samples = int(t.size)
    if t.size < 2:
        out.reason = f'need at least 2 stamps, got {t.size}'
        return out
    span = float(t[-1] - t[0])
    gaps = np.diff(t)
    if span <= 0.0:
        out.reason = 'all stamps are equal'
        return out
    out.rate = (t.size - 1) / span
    if nominal_rate is not None and math.isfinite(float(nominal_rate)) and nominal_rate > 0:
        out.period = 1.0 / float(nominal_rate)
    else:
        out.period = float(np.median(gaps))
    out.max_gap = float(np.max(gaps))
    if out.period > 0.0:
        late = gaps > late_factor * out.period
        out.late_samples = int(np.sum(late))
        out.dropped_samples = int(np.sum(np.maximum(np.round(gaps[late] / out.period) - 1, 0)))
    return out


def _joint_columns(values, n):
    """Return ``values`` as an (n, 2) float array, or None when it does not fit."""
    if values is None:
        return None
    try:
        a = np.asarray(values, dtype=float)
        return a.reshape(n, 2)
    except (TypeError, ValueError):
        return None


def step_response_summary(t, theta, theta0, theta_target, *, ee=None, ee0=None, ee_target=None,
                          velocity=None, voltage=None, voltage_limit=None, saturated=None,
                          t_step=None, nominal_rate=None, ss_window=None,
                          ss_fraction=SS_FRACTION, settle_band=SETTLE_BAND,
                          joint_names=('theta1', 'theta2'), timing_stamps=None):
    """
    Summarise one two-joint (+ end-effector) step as a flat dict of numbers.

    Inputs: ``t`` (N,) s; ``theta`` (N, 2) rad with ``theta0``/``theta_target`` (2,) rad;
    optionally ``ee`` (N, 2) m with ``ee0``/``ee_target`` (2,), ``velocity`` (N, 2) rad/s,
    ``voltage`` (N, 2) V with ``voltage_limit`` V, ``saturated`` (N, 2) bool, and the stamps to
    judge the loop on (``timing_stamps``, default ``t``).

    Keys (NaN where not computable; ``reasons`` says why): ``rise_time_s``,
    ``settling_time_s``, ``overshoot_pct`` (end effector when given, else the slower joint),
    ``ss_error_mm`` (end effector, Euclidean), ``ss_error_deg`` (largest joint), per joint
    ``<name>_rise_time_s``, ``<name>_settling_time_s``, ``<name>_overshoot_pct``,
    ``<name>_ss_error_deg``, then ``peak_velocity_rad_s``, ``peak_voltage_v``,
    ``saturation_time_s``, ``loop_rate_hz``, ``late_samples``, ``dropped_samples``,
    ``duration_s``, ``samples``.
    """
    t = np.asarray(t, dtype=float).reshape(-1)
    n = t.size
    out = {}
    reasons = []
    th = _joint_columns(theta, n)
    th0 = np.asarray(theta0, dtype=float).reshape(-1) if theta0 is not None else None
    tht = np.asarray(theta_target, dtype=float).reshape(-1) if theta_target is not None else None
    joint = []
    for j, name in enumerate(joint_names):
        if th is None or th0 is None or tht is None or th0.size != 2 or tht.size != 2:
            m = StepMetrics(reasons={'all': 'joint angles must be (N, 2) with 2 start/target'})
        else:
            m = step_metrics(t, th[:, j], th0[j], tht[j], t_step=t_step, ss_window=ss_window,
                             ss_fraction=ss_fraction, settle_band=settle_band)
        joint.append(m)
        out[f'{name}_rise_time_s'] = m.rise_time
        out[f'{name}_settling_time_s'] = m.settling_time
        out[f'{name}_overshoot_pct'] = m.overshoot
        out[f'{name}_ss_error_deg'] = math.degrees(m.steady_state_error)
        reasons += [f'{name} {k}: {v}' for k, v in m.reasons.items()]

    if ee is not None and ee0 is not None and ee_target is not None:
        cm = cartesian_step_metrics(t, ee, ee0, ee_target, t_step=t_step, ss_window=ss_window,
                                    ss_fraction=ss_fraction, settle_band=settle_band)
        out['rise_time_s'] = cm.rise_time
        out['settling_time_s'] = cm.settling_time
        out['overshoot_pct'] = cm.overshoot
        out['ss_error_mm'] = cm.steady_state_error * 1e3
        reasons += [f'end effector {k}: {v}' for k, v in cm.reasons.items()]
    else:
        # Without an end-effector signal the summary is the slower joint.
        def worst(attr):
            vals = [getattr(m, attr) for m in joint]
            if any(math.isnan(v) for v in vals):
                return NAN
            return max(vals)
        out['rise_time_s'] = worst('rise_time')
        out['settling_time_s'] = worst('settling_time')
        out['overshoot_pct'] = worst('overshoot')
        out['ss_error_mm'] = NAN
        reasons.append('end effector: no end-effector signal given')
    ss_deg = [out[f'{name}_ss_error_deg'] for name in joint_names]
    out['ss_error_deg'] = NAN if any(math.isnan(v) for v in ss_deg) else max(ss_deg)

    out['peak_velocity_rad_s'] = peak_abs(velocity) if velocity is not None else NAN
    out['peak_voltage_v'] = peak_abs(voltage) if voltage is not None else NAN
    if saturated is not None or (voltage is not None and voltage_limit is not None):
        try:
            out['saturation_time_s'] = saturation_time(t, voltage, voltage_limit,
                                                       saturated=saturated)
        except ValueError:
            out['saturation_time_s'] = NAN
            reasons.append('saturation: arrays do not match the time base')
    else:
        out['saturation_time_s'] = NAN
    timing = loop_timing(t if timing_stamps is None else timing_stamps, nominal_rate)
    out['loop_rate_hz'] = timing.rate
    out['late_samples'] = timing.late_samples
    out['dropped_samples'] = timing.dropped_samples
    if timing.reason:
        reasons.append(f'loop timing: {timing.reason}')
    out['duration_s'] = float(t[-1] - (t[0] if t_step is None else t_step)) if n else NAN
    out['samples'] = int(n)
    out['reasons'] = '; '.join(reasons)
    return out


#: Column order of :func:`step_response_summary` for tables (without the per-joint detail).
SUMMARY_COLUMNS = ('rise_time_s', 'settling_time_s', 'overshoot_pct', 'ss_error_mm',
                   'ss_error_deg', 'peak_velocity_rad_s', 'peak_voltage_v', 'saturation_time_s',
                   'loop_rate_hz', 'late_samples', 'dropped_samples')


def format_table(rows, columns=SUMMARY_COLUMNS, *, label_key='step', precision=4):
    """Return a fixed-width text table of summary dicts (one row each; NaN printed as 'nan')."""
    headers = [label_key] + list(columns)
    cells = []
    for row in rows:
        line = [str(row.get(label_key, ''))]
        for c in columns:
            v = row.get(c, NAN)
            if isinstance(v, (int, np.integer)) and not isinstance(v, bool):
                line.append(str(int(v)))
            elif isinstance(v, float) or isinstance(v, np.floating):
                line.append('nan' if math.isnan(v) else f'{v:.{precision}g}')
            else:
                line.append(str(v))
        cells.append(line)
    widths = [max(len(h), *(len(r[i]) for r in cells)) if cells else len(h)
              for i, h in enumerate(headers)]
    fmt = '  '.join('{:>%d}' % w for w in widths)
    lines = [fmt.format(*headers)]
    lines += [fmt.format(*r) for r in cells]
    return '\n'.join(lines)
