"""
Joint-space PID position control law (functional core, no ROS).

The baseline is the thesis' law (chapter 3, Appendix C), per joint::

    e = desired − measured                       (rad)
    I ← I + e·dt                                 (rad·s, rectangle rule with the current error)
    ė = (e − e_prev) / dt                        (rad/s)
    τ = Kp·e + Ki·I + Kd·ė                       (N·m)
    τ clamped to ±torque_limit                   (the thesis clamps 91.35·τ to ±9.5 V)

``dt`` comes from the timestamps passed to :meth:`JointPid.update` (s). Beyond the thesis, each
selectable in :class:`PidConfig` with the thesis behaviour reachable (:meth:`PidConfig.thesis`):

* ``derivative_on='measurement'``: ė = ẋ_d − ẋ instead of differencing the error, so a jump
  of the target gives no derivative kick. The measured velocity is used when given, else the
  measurement is differenced; the desired velocity is 0 unless given.
* ``derivative_filter_tau`` (s): first-order low-pass on ė, discretised exactly for a
  piecewise-constant input: D ← a·D + (1 − a)·ė_raw with a = exp(−dt/τ_f).
* ``anti_windup='conditional'``: the integration step is skipped on a joint whose output would
  saturate in the direction of its error (e·τ_unclamped > 0).
* ``anti_windup='back_calculation'``: after integrating, the integral's torque contribution
  Ki·I is pulled toward the clamped output, ``Ki·I += (1 − exp(−kaw·dt))·(τ_clamped −
  τ_unclamped)`` (kaw in 1/s, the inverse tracking time constant; exact for any kaw·dt, never
  overshoots the clamp).
* ``integral_limit`` (rad·s): a hard bound on |I| (none in the thesis' law).
* ``max_gap`` (s): a step between two accepted stamps longer than this is a gap (a hardware
  restart, a stopped process, lost samples): the sample after it is taken like a first call
  (no integration over the gap, no derivative across it, the integral kept), so an outage is
  never integrated and the law restarts bumplessly. The thesis' law has none (``inf``).
* ``hold`` (an argument of :meth:`JointPid.update` / :meth:`JointPid.update_into`): the
  caller knows the output is not being applied (e-stop latched, the DAQ's watchdog, a stale
  state): the integral is frozen for that step (the time base and the derivative go on, so
  the step after the hold integrates one period, not the hold). :meth:`JointPid.restart`
  forgets the time base and the derivative and keeps the integral.

The law runs in plain float arithmetic, one joint at a time (a numpy call on a 2-vector costs
more than the whole law): :meth:`JointPid.update` takes and returns arrays,
:meth:`JointPid.update_into` is the allocation-free two-joint entry of a hard real-time loop
(floats in, results written into a preallocated object); both run the same per-joint code.

Nothing here imports rclpy; the node only wires parameters and topics around :class:`JointPid`.
:class:`PidConfig`'s defaults are the thesis' law (rig constants); the node's defaults, units
and ranges are :data:`fivebar_controller.params.PID_SPEC` (:meth:`PidConfig.from_values`).
"""

from dataclasses import dataclass, fields
import math
import sys

import numpy as np

from fivebar_kinematics.rig import MAX_TORQUE, THESIS_KD, THESIS_KI, THESIS_KP

from .params import ANTI_WINDUP_MODES, DERIVATIVE_MODES, PID_SPEC

__all__ = ['ANTI_WINDUP_MODES', 'DERIVATIVE_MODES', 'DEFAULT_KAW', 'JointPid', 'PidConfig',
           'PidOutput']

#: Default back-calculation gain (1/s), the spec's: the integral tracks the clamp with a 0.1 s
#: time constant.
DEFAULT_KAW = PID_SPEC['kaw'].default

# Numeric fields of PidConfig: (name, may be +inf, must be > 0 rather than >= 0).
_NUMERIC_FIELDS = (
    ('kp', False),
    ('ki', False),
    ('kd', False),
    ('torque_limit', False),
    ('derivative_filter_tau', False),
    ('kaw', False),
    ('integral_limit', True),
    ('max_gap', True),
)


def _all_finite(array):
    """Return True if every entry of a 1-D float array is finite (fast for a few joints)."""
    return all(map(math.isfinite, array.tolist()))


def _as_float_array(value, name):
    """Return ``value`` as a float array of ndim ≤ 1, or raise ValueError naming ``name``."""
    if isinstance(value, (str, bytes)):
        raise ValueError(f'{name} must be a number or a sequence of numbers, got {value!r}')
    try:
        array = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(
            f'{name} must be a number or a sequence of numbers, got {value!r}') from None
    if array.ndim > 1 or (array.ndim == 1 and array.size == 0):
        raise ValueError(f'{name} must be a number or a non-empty 1-D sequence, got shape '
                         f'{array.shape}')
    return array


@dataclass(frozen=True, eq=False)
class PidConfig:
    """
    Gains, limits and modes of :class:`JointPid`; the defaults are the thesis' law.

    Numeric fields are a float (all joints) or a length-n sequence (per joint).

    ``kp`` (N·m/rad), ``ki`` (N·m/(rad·s)), ``kd`` (N·m·s/rad): finite, non-negative.
    ``torque_limit`` (N·m): finite, non-negative clamp of the output; default
    ``rig.MAX_TORQUE`` = 9.5 V / 91.35 V/(N·m), the thesis' voltage clamp (a controller bounds
    it by its own, lower, torque limit).
    ``derivative_on``: ``'error'`` (thesis) or ``'measurement'``.
    ``derivative_filter_tau`` (s): finite, non-negative; 0 = no filter (thesis).
    ``anti_windup``: ``'none'`` (thesis), ``'conditional'`` or ``'back_calculation'``.
    ``kaw`` (1/s): finite, non-negative back-calculation gain (used only in that mode).
    ``integral_limit`` (rad·s): non-negative bound on |∫e dt|, may be ``inf`` (default).
    ``max_gap`` (s): non-negative; a longer step between stamps restarts the time base (no
    integration over it); may be ``inf`` (default, the thesis).
    """

    kp: object = THESIS_KP
    ki: object = THESIS_KI
    kd: object = THESIS_KD
    torque_limit: object = MAX_TORQUE
    derivative_on: str = 'error'
    derivative_filter_tau: object = 0.0
    anti_windup: str = 'none'
    kaw: object = DEFAULT_KAW
    integral_limit: object = math.inf
    max_gap: object = math.inf

    @classmethod
    def thesis(cls):
        """
        Return the exact law of the thesis' Appendix C.

        Kp = 0.06, Ki = 0.04, Kd = 0.01 (``rig.THESIS_*``), derivative of the error without
        filter, no anti-windup, no integral limit, torque clamp equal to the ±9.5 V clamp.
        """
        return cls(kp=THESIS_KP, ki=THESIS_KI, kd=THESIS_KD, torque_limit=MAX_TORQUE,
                   derivative_on='error', derivative_filter_tau=0.0, anti_windup='none',
                   kaw=DEFAULT_KAW, integral_limit=math.inf, max_gap=math.inf)

    @classmethod
    def from_values(cls, values, torque_limit):
        """
        Return the config of validated node values (names of ``params.PID_SPEC``).

        ``torque_limit`` (N·m) is the controller's (a rig parameter, not a PID one).
        """
        return cls(torque_limit=torque_limit, **{name: values[name] for name in PID_SPEC.names})

    def replace(self, **changes):
        """Return a copy with some fields changed (not validated; call :meth:`validate`)."""
        values = {f.name: getattr(self, f.name) for f in fields(self)}
        unknown = set(changes) - set(values)
        if unknown:
            raise ValueError(f'unknown PidConfig field(s): {sorted(unknown)}')
        values.update(changes)
        return type(self)(**values)

    def validate(self, n=None):
        """
        Raise ValueError with a one-line reason if the config is unusable; return self.

        With ``n`` given, per-joint sequences must have length ``n``; without it, all
        per-joint sequences must at least agree with each other.
        """
        if self.derivative_on not in DERIVATIVE_MODES:
            raise ValueError(f'unknown derivative_on {self.derivative_on!r}; expected one of '
                             f'{DERIVATIVE_MODES}')
        if self.anti_windup not in ANTI_WINDUP_MODES:
            raise ValueError(f'unknown anti_windup {self.anti_windup!r}; expected one of '
                             f'{ANTI_WINDUP_MODES}')
        lengths = {}
        for name, may_be_inf in _NUMERIC_FIELDS:
            array = _as_float_array(getattr(self, name), name)
            if np.any(np.isnan(array)):
                raise ValueError(f'{name} must not be NaN, got {getattr(self, name)!r}')
            if not may_be_inf and not np.all(np.isfinite(array)):
                raise ValueError(f'{name} must be finite, got {getattr(self, name)!r}')
            if np.any(array < 0.0):
                raise ValueError(f'{name} must be non-negative, got {getattr(self, name)!r}')
            if array.ndim == 1:
                lengths[name] = array.size
        expected = n if n is not None else (next(iter(lengths.values())) if lengths else None)
        for name, length in lengths.items():
            if length != expected:
                raise ValueError(f'{name} has {length} values; expected {expected} (one per '
                                 f'joint) or a single number')
        return self

    def arrays(self, n):
        """Return the numeric fields as float arrays of length ``n``, validated first."""
        self.validate(n)
        return {name: np.broadcast_to(_as_float_array(getattr(self, name), name), (n,)).copy()
                for name, _ in _NUMERIC_FIELDS}


@dataclass(frozen=True)
class PidOutput:
    """
    One control step's result; every array has one entry per joint.

    ``torque`` (N·m, clamped to ±torque_limit), ``torque_unclamped`` (N·m), ``error`` (rad),
    ``integral`` (rad·s, after this step), ``derivative`` (rad/s, filtered, after this step),
    ``saturated`` (bool: |torque_unclamped| > torque_limit), ``dt`` (s since the previous
    accepted sample; 0 on a first call, the rejected value when the step was held),
    ``stepped`` (False when integral and derivative were not updated: first call, dt ≤ 0).
    """

    torque: np.ndarray
    torque_unclamped: np.ndarray
    error: np.ndarray
    integral: np.ndarray
    derivative: np.ndarray
    saturated: np.ndarray
    dt: float
    stepped: bool


class JointPid:
    """
    n-joint PID (default n = 2: theta1, theta2) in plain float arithmetic.

    Call :meth:`update` (arrays in, a :class:`PidOutput` out) or, for two joints on a hard
    real-time path, :meth:`update_into` (floats in, results written into a preallocated
    object, nothing allocated) once per measurement with its timestamp. Both run the same
    per-joint arithmetic (:func:`_advance`, :func:`_output`), so they agree bit for bit.
    Invalid input to :meth:`update` raises ValueError and leaves the controller exactly as
    it was.
    """

    def __init__(self, config=None, n=2):
        """Create the controller; ``config`` defaults to :meth:`PidConfig.thesis`."""
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
            raise ValueError(f'n must be a positive integer, got {n!r}')
        self._n = int(n)
        config = PidConfig.thesis() if config is None else config
        self._apply_config(config)
        self.reset()

    # ------------------------------------------------------------------ configuration
    def _apply_config(self, config):
        if not isinstance(config, PidConfig):
            raise ValueError(f'config must be a PidConfig, got {type(config).__name__}')
        arrays = config.arrays(self._n)  # validates; raises before anything changes
        joints = []
        for j in range(self._n):
            tau = float(arrays['derivative_filter_tau'][j])
            ki = float(arrays['ki'][j])
            limit = float(arrays['integral_limit'][j])
            joints.append((
                float(arrays['kp'][j]), ki, float(arrays['kd'][j]),
                float(arrays['torque_limit'][j]),
                # exp(-dt/τ) of the filter; None: unfiltered, the raw derivative passes
                1.0 / tau if tau > 0.0 else None,  # 1/subnormal is inf: exp(-inf) = 0
                float(arrays['kaw'][j]),
                # 1/Ki, capped so that a subnormal Ki cannot produce inf·0 = NaN; 0 if Ki = 0
                min(1.0 / ki, 1e300) if ki > 0.0 else 0.0,
                limit if math.isfinite(limit) else None))
        self._config = config
        self._joints = tuple(joints)
        # one time base for all joints: the shortest gap of any joint
        self._max_gap = float(np.min(arrays['max_gap']))
        self._use_velocity = config.derivative_on == 'measurement'
        self._anti_windup = _ANTI_WINDUP_CODES[config.anti_windup]

    def set_config(self, config):
        """
        Replace gains, limits and modes at runtime; the integral state is kept.

        The config is validated first; a bad one raises ValueError and changes nothing.

        The integral is stored as ∫e dt (rad·s), not as a torque, and the previous sample and
        the derivative filter state are kept too. So the output of the next step differs from
        what the old config would have given by exactly ΔKp·e + ΔKi·I + ΔKd·ė (before the
        clamp, which can only shrink the difference): the switch itself adds no transient and
        no derivative kick, also when ``derivative_on`` or the filter changes. The only state
        change is that the integral is clipped to a smaller ``integral_limit``.
        """
        self._apply_config(config)
        integral = self._integral
        for j, p in enumerate(self._joints):
            integral[j] = _clip(integral[j], p[_ILIM])

    @property
    def config(self):
        """Return the current :class:`PidConfig`."""
        return self._config

    @property
    def max_gap(self):
        """Return the gap rule's bound (s): a longer step between stamps is not integrated."""
        return self._max_gap

    @property
    def n(self):
        """Return the number of joints."""
        return self._n

    # ------------------------------------------------------------------ state
    @property
    def integral(self):
        """Return a copy of the integral state ∫e dt (rad·s), an array."""
        return np.array(self._integral)

    @property
    def derivative(self):
        """Return a copy of the (filtered) derivative state (rad/s), an array."""
        return np.array(self._derivative)

    def reset(self, integral=None):
        """
        Forget the history; the next update behaves like a first call.

        ``integral`` (rad·s, a number or length-n sequence, finite) preloads the integral,
        clipped to ``integral_limit``; default 0. The derivative state is zeroed. Bad input
        raises ValueError and changes nothing.
        """
        if integral is None:
            values = [0.0] * self._n
        else:
            array = _as_float_array(integral, 'integral')
            if array.ndim == 1 and array.size != self._n:
                raise ValueError(f'integral has {array.size} values; expected {self._n}')
            if not np.all(np.isfinite(array)):
                raise ValueError(f'integral must be finite, got {integral!r}')
            values = np.broadcast_to(array, (self._n,)).tolist()
        # lists of floats, changed in place by every update (no allocation per cycle)
        self._integral = [_clip(v, p[_ILIM]) for v, p in zip(values, self._joints)]
        self._derivative = [0.0] * self._n
        self._prev_error = [0.0] * self._n
        self._prev_measured = [0.0] * self._n
        self._prev_time = None

    def restart(self):
        """
        Restart bumplessly: forget the time base and the derivative, keep the integral.

        The next update is taken like a first call (no integration, no derivative kick) with
        the integral as it is: for a controller whose output was not applied for a while (a
        stale or missing sample, an outage), so nothing of that time is integrated.
        """
        derivative = self._derivative
        for j in range(self._n):  # in place: nothing built on the hot path (zero_into)
            derivative[j] = 0.0
        self._prev_time = None

    # ------------------------------------------------------------------ control step
    def _vector(self, value, name):
        """Return ``value`` as a fresh finite float array of length n, or raise ValueError."""
        if isinstance(value, (str, bytes)):
            raise ValueError(f'{name} must be {self._n} numbers, got {value!r}')
        try:
            array = np.array(value, dtype=float)
        except (TypeError, ValueError):
            raise ValueError(f'{name} must be {self._n} numbers, got {value!r}') from None
        if array.shape != (self._n,):
            raise ValueError(f'{name} must have length {self._n}, got shape {array.shape}')
        if not _all_finite(array):
            raise ValueError(f'{name} must be finite, got {array.tolist()}')
        return array

    def update(self, desired, measured, t, measured_velocity=None, desired_velocity=None,
               hold=False):
        """
        Run one control step and return a :class:`PidOutput`.

        ``desired``, ``measured``: joint angles (rad, length n). ``t``: the sample's timestamp
        (s, finite float). ``measured_velocity``, ``desired_velocity`` (rad/s, length n,
        optional) are used only with ``derivative_on='measurement'``: ė = desired_velocity
        (0 if not given) − measured_velocity, or − Δmeasured/dt when no measured velocity is
        given. With ``derivative_on='error'`` (thesis) they are ignored.

        First call (after construction or :meth:`reset`): no integration and no derivative
        kick (ė = 0, as the thesis' prev_error = initial error), unless ė comes from a given
        measured velocity; the output is Kp·e + Ki·I₀ + Kd·ė.

        dt = t − t_prev ≤ 0 or not finite (duplicate or out-of-order stamp): the integral and
        the derivative are held, the sample is not remembered, and the output is recomputed
        as Kp·e + Ki·I + Kd·D with the new error; ``stepped`` is False.

        dt > ``max_gap`` (a gap in the stamps): taken like a first call with the integral kept
        (:meth:`restart`); ``stepped`` is False. ``hold`` True: the previous output was not
        applied; the integral is not advanced this step (derivative and time base are).

        Non-finite or wrongly sized input raises ValueError and changes nothing.
        """
        desired = self._vector(desired, 'desired')
        measured = self._vector(measured, 'measured')
        if isinstance(t, (str, bytes)):
            raise ValueError(f't must be a finite number of seconds, got {t!r}')
        try:
            t = float(t)
        except (TypeError, ValueError):
            raise ValueError(f't must be a finite number of seconds, got {t!r}') from None
        if not math.isfinite(t):
            raise ValueError(f't must be a finite number of seconds, got {t!r}')
        mv = dv = None
        if measured_velocity is not None:
            mv = self._vector(measured_velocity, 'measured_velocity').tolist()
        if desired_velocity is not None:
            dv = self._vector(desired_velocity, 'desired_velocity').tolist()
        d, m = desired.tolist(), measured.tolist()
        error = [a - b for a, b in zip(d, m)]
        # Overflow is only reachable with absurd magnitudes (e.g. angles near 1e308).
        if not all(map(math.isfinite, error)):
            raise ValueError('desired - measured overflows; the angles are not plausible')
        # Everything validated: from here on nothing raises.
        n = self._n
        prev = self._prev_time
        dt = 0.0 if prev is None else t - prev
        if prev is not None and dt > self._max_gap:
            prev = None  # a gap: restart with the integral kept
        first = prev is None
        stepped = not first and dt > 0.0 and math.isfinite(dt)
        torque, unclamped = [0.0] * n, [0.0] * n
        for j, p in enumerate(self._joints):
            e = error[j]
            if first:
                self._derivative[j] = self._first_derivative(
                    None if mv is None else mv[j], None if dv is None else dv[j])
            elif stepped:
                integral, self._derivative[j] = _advance(
                    p, self._use_velocity, self._anti_windup, e, m[j], self._prev_error[j],
                    self._prev_measured[j], self._integral[j], self._derivative[j], dt,
                    None if mv is None else mv[j], None if dv is None else dv[j])
                if not hold:
                    self._integral[j] = integral
            if first or stepped:
                self._prev_error[j] = e
                self._prev_measured[j] = m[j]
            torque[j], unclamped[j] = _output(p, e, self._integral[j], self._derivative[j])
        if first or stepped:
            self._prev_time = t
        torque, unclamped = np.array(torque), np.array(unclamped)
        return PidOutput(torque, unclamped, np.array(error), np.array(self._integral),
                         np.array(self._derivative), torque != unclamped, dt, stepped)

    def update_into(self, out, d1, d2, m1, m2, t, mv1=None, mv2=None, dv1=None, dv2=None,
                    hold=False):
        """
        Run one step of a two-joint PID on plain floats, writing the results into ``out``.

        The hot-path twin of :meth:`update` (same arithmetic, bit for bit): ``d1, d2``
        desired and ``m1, m2`` measured angles (rad), ``t`` the stamp (s), ``mv1, mv2`` the
        measured and ``dv1, dv2`` the desired velocities (rad/s; None: not given, decided by
        ``mv1``/``dv1``), ``hold`` True: the integral is not advanced (the previous output
        was not applied). The inputs are not checked: the caller passes finite floats (the
        controller does). Sets ``out.torque1/2``, ``out.torque_unclamped1/2``,
        ``out.error1/2``, ``out.integral1/2``, ``out.derivative1/2`` and
        ``out.saturated1/2`` (any object with those attributes, e.g. a
        :class:`~fivebar_controller.controller.StepBuffer`) and returns ``stepped``. Nothing
        is allocated but floats. ValueError if the controller does not have two joints.
        """
        if self._n != 2:
            raise ValueError(f'update_into needs a two-joint PID, this one has {self._n}')
        e1 = d1 - m1
        e2 = d2 - m2
        integral, derivative = self._integral, self._derivative
        p1, p2 = self._joints
        prev = self._prev_time
        if prev is not None and t - prev > self._max_gap:
            prev = None  # a gap in the stamps: restart, the integral kept
        if prev is None:
            stepped = False
            if self._use_velocity and mv1 is not None:
                derivative[0] = -mv1 if dv1 is None else -mv1 + dv1
                derivative[1] = -mv2 if dv1 is None else -mv2 + dv2
            else:
                derivative[0] = derivative[1] = 0.0
            remember = True
        else:
            dt = t - prev
            stepped = remember = dt > 0.0 and math.isfinite(dt)
            if stepped:
                use_velocity, anti_windup = self._use_velocity, self._anti_windup
                pe, pm = self._prev_error, self._prev_measured
                if dv1 is None:
                    dv2 = None
                if mv1 is None:
                    mv2 = None
                i1, derivative[0] = _advance(
                    p1, use_velocity, anti_windup, e1, m1, pe[0], pm[0], integral[0],
                    derivative[0], dt, mv1, dv1)
                i2, derivative[1] = _advance(
                    p2, use_velocity, anti_windup, e2, m2, pe[1], pm[1], integral[1],
                    derivative[1], dt, mv2, dv2)
                if not hold:
                    integral[0] = i1
                    integral[1] = i2
        if remember:
            pe, pm = self._prev_error, self._prev_measured
            pe[0] = e1
            pe[1] = e2
            pm[0] = m1
            pm[1] = m2
            self._prev_time = t
        i1, i2 = integral
        r1, r2 = derivative
        tau1, u1 = _output(p1, e1, i1, r1)
        tau2, u2 = _output(p2, e2, i2, r2)
        out.torque1 = tau1
        out.torque2 = tau2
        out.torque_unclamped1 = u1
        out.torque_unclamped2 = u2
        out.error1 = e1
        out.error2 = e2
        out.integral1 = i1
        out.integral2 = i2
        out.derivative1 = r1
        out.derivative2 = r2
        out.saturated1 = tau1 != u1
        out.saturated2 = tau2 != u2
        return stepped

    def _first_derivative(self, mv, dv):
        """Return ė of a first call: −mv (+ dv) from a given measured velocity, else 0."""
        if self._use_velocity and mv is not None:
            return -mv if dv is None else -mv + dv
        return 0.0


# ---------------------------------------------------------------------- per-joint law
# One joint's parameters, a tuple (see JointPid._apply_config): Kp, Ki, Kd, torque limit,
# 1/τ_f (None: no filter), kaw, 1/Ki (0 if Ki = 0), integral limit (None: unbounded).
_ILIM = 7
_ANTI_WINDUP_CODES = {'none': 0, 'conditional': 1, 'back_calculation': 2}
_LARGEST = sys.float_info.max
_exp = math.exp
_isfinite = math.isfinite


def _clip(value, bound):
    """Return ``value`` clipped to ±bound (None: unbounded); NaN stays NaN."""
    if bound is None:
        return value
    low = -bound
    value = low if low > value else value
    return bound if bound < value else value


def _advance(p, use_velocity, anti_windup, e, m, prev_e, prev_m, integral, derivative, dt,
             mv, dv):
    """
    Return one joint's (integral, derivative) after an accepted sample (dt > 0, finite).

    ``e`` the error and ``m`` the measurement (rad), ``prev_e``/``prev_m`` those of the
    previous accepted sample, ``integral``/``derivative`` the state before, ``mv``/``dv`` the
    measured/desired velocity or None. See the module docstring for the law.
    """
    kp, ki, kd, limit, inv_tau, kaw, inv_ki, ilim = p
    if use_velocity:
        raw = -mv if mv is not None else -(m - prev_m) / dt
        if dv is not None:
            raw = raw + dv
    else:
        raw = (e - prev_e) / dt
    if inv_tau is None:
        new_d = raw
    else:
        keep = _exp(-dt * inv_tau)
        new_d = keep * derivative + (1.0 - keep) * raw
    new_i = integral + e * dt
    if ilim is not None:
        low = -ilim
        new_i = low if low > new_i else new_i
        new_i = ilim if ilim < new_i else new_i
    if anti_windup == 1:  # conditional: no integration while saturating along the error
        u = kp * e + ki * new_i + kd * new_d
        if abs(u) > limit and e * u > 0.0:
            new_i = integral
    elif anti_windup == 2:  # back-calculation toward the clamped output
        u = kp * e + ki * new_i + kd * new_d
        low = -limit
        clamped = low if low > u else u
        clamped = limit if limit < clamped else clamped
        gain = 1.0 - _exp(-kaw * dt)
        new_i = new_i + gain * (clamped - u) * inv_ki
        if ilim is not None:
            low = -ilim
            new_i = low if low > new_i else new_i
            new_i = ilim if ilim < new_i else new_i
    # Never store a non-finite state (only reachable with absurd magnitudes): the joint
    # keeps its previous value.
    if not _isfinite(new_d):
        new_d = derivative
    if not _isfinite(new_i):
        new_i = integral
    return new_i, new_d


def _output(p, e, integral, derivative):
    """Return one joint's (torque, unclamped torque): Kp·e + Ki·I + Kd·D, clamped."""
    limit = p[3]
    u = p[0] * e + p[1] * integral + p[2] * derivative
    if not _isfinite(u):  # NaN → 0, ±inf → ±largest float (numpy's nan_to_num)
        u = 0.0 if u != u else (_LARGEST if u > 0.0 else -_LARGEST)
    low = -limit
    tau = low if low > u else u
    return (limit if limit < tau else tau), u
