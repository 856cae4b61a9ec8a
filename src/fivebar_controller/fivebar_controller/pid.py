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

Nothing here imports rclpy; the node only wires parameters and topics around :class:`JointPid`.
:class:`PidConfig`'s defaults are the thesis' law (rig constants); the node's defaults, units
and ranges are :data:`fivebar_controller.params.PID_SPEC` (:meth:`PidConfig.from_values`).
"""

from dataclasses import dataclass, fields
import math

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

    @classmethod
    def thesis(cls):
        """
        Return the exact law of the thesis' Appendix C.

        Kp = 0.06, Ki = 0.04, Kd = 0.01 (``rig.THESIS_*``), derivative of the error without
        filter, no anti-windup, no integral limit, torque clamp equal to the ±9.5 V clamp.
        """
        return cls(kp=THESIS_KP, ki=THESIS_KI, kd=THESIS_KD, torque_limit=MAX_TORQUE,
                   derivative_on='error', derivative_filter_tau=0.0, anti_windup='none',
                   kaw=DEFAULT_KAW, integral_limit=math.inf)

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
    Vectorised n-joint PID (default n = 2: theta1, theta2).

    Call :meth:`update` once per measurement with its timestamp. Invalid input raises
    ValueError and leaves the controller exactly as it was.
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
        self._config = config
        self._kp = arrays['kp']
        self._ki = arrays['ki']
        self._kd = arrays['kd']
        self._limit = arrays['torque_limit']
        self._tau_f = arrays['derivative_filter_tau']
        self._kaw = arrays['kaw']
        self._integral_limit = arrays['integral_limit']
        self._neg_limit = -self._limit
        self._integral_limited = bool(np.any(np.isfinite(self._integral_limit)))
        self._any_filtered = bool(np.any(self._tau_f > 0.0))
        self._has_ki = self._ki > 0.0
        with np.errstate(divide='ignore', over='ignore'):
            # exp(-dt·inf) = 0: an unfiltered joint passes the raw derivative through.
            self._inv_tau_f = np.where(self._tau_f > 0.0, 1.0 / self._tau_f, np.inf)
            # 1/Ki, capped so that a subnormal Ki cannot produce inf·0 = NaN; 0 where Ki = 0.
            self._inv_ki = np.where(self._has_ki, np.minimum(1.0 / self._ki, 1e300), 0.0)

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
        np.clip(self._integral, -self._integral_limit, self._integral_limit,
                out=self._integral)

    @property
    def config(self):
        """Return the current :class:`PidConfig`."""
        return self._config

    @property
    def n(self):
        """Return the number of joints."""
        return self._n

    # ------------------------------------------------------------------ state
    @property
    def integral(self):
        """Return a copy of the integral state ∫e dt (rad·s)."""
        return self._integral.copy()

    @property
    def derivative(self):
        """Return a copy of the (filtered) derivative state (rad/s)."""
        return self._derivative.copy()

    def reset(self, integral=None):
        """
        Forget the history; the next update behaves like a first call.

        ``integral`` (rad·s, a number or length-n sequence, finite) preloads the integral,
        clipped to ``integral_limit``; default 0. The derivative state is zeroed. Bad input
        raises ValueError and changes nothing.
        """
        if integral is None:
            new_integral = np.zeros(self._n)
        else:
            array = _as_float_array(integral, 'integral')
            if array.ndim == 1 and array.size != self._n:
                raise ValueError(f'integral has {array.size} values; expected {self._n}')
            if not np.all(np.isfinite(array)):
                raise ValueError(f'integral must be finite, got {integral!r}')
            new_integral = np.broadcast_to(array, (self._n,)).copy()
        self._integral = np.clip(new_integral, -self._integral_limit, self._integral_limit)
        self._derivative = np.zeros(self._n)
        self._prev_error = np.zeros(self._n)
        self._prev_measured = np.zeros(self._n)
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

    def update(self, desired, measured, t, measured_velocity=None, desired_velocity=None):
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
        use_velocity = self._config.derivative_on == 'measurement'
        if measured_velocity is not None:
            measured_velocity = self._vector(measured_velocity, 'measured_velocity')
        if desired_velocity is not None:
            desired_velocity = self._vector(desired_velocity, 'desired_velocity')
        # Overflow is only reachable with absurd magnitudes (e.g. angles near 1e308, a
        # subnormal dt or Ki); the finiteness checks catch it instead of numpy warning.
        with np.errstate(all='ignore'):
            error = desired - measured
            if not _all_finite(error):
                raise ValueError('desired - measured overflows; the angles are not plausible')
            # Everything validated: from here on nothing raises.
            if self._prev_time is None:
                dt = 0.0
                stepped = False
                if use_velocity and measured_velocity is not None:
                    raw = -measured_velocity
                    if desired_velocity is not None:
                        raw = raw + desired_velocity
                    self._derivative = raw
                else:
                    self._derivative = np.zeros(self._n)
                self._remember(error, measured, t)
            else:
                dt = t - self._prev_time
                stepped = dt > 0.0 and math.isfinite(dt)
                if stepped:
                    self._step(error, measured, t, dt, use_velocity, measured_velocity,
                               desired_velocity)
            unclamped = (self._kp * error + self._ki * self._integral
                         + self._kd * self._derivative)
        if not _all_finite(unclamped):
            unclamped = np.nan_to_num(unclamped, nan=0.0)
        torque = np.minimum(np.maximum(unclamped, self._neg_limit), self._limit)
        return PidOutput(torque, unclamped, error.copy(), self._integral.copy(),
                         self._derivative.copy(), torque != unclamped, dt, stepped)

    def _remember(self, error, measured, t):
        self._prev_error = error
        self._prev_measured = measured
        self._prev_time = t

    def _step(self, error, measured, t, dt, use_velocity, measured_velocity, desired_velocity):
        """Advance the derivative filter and the integral by one accepted sample."""
        if use_velocity:
            if measured_velocity is not None:
                raw = -measured_velocity
            else:
                raw = -(measured - self._prev_measured) / dt
            if desired_velocity is not None:
                raw = raw + desired_velocity
        else:
            raw = (error - self._prev_error) / dt
        if self._any_filtered:
            keep = np.exp(-dt * self._inv_tau_f)
            derivative = keep * self._derivative + (1.0 - keep) * raw
        else:
            derivative = raw

        integral = self._integral + error * dt
        if self._integral_limited:
            integral = np.minimum(np.maximum(integral, -self._integral_limit),
                                  self._integral_limit)
        mode = self._config.anti_windup
        if mode != 'none':
            unclamped = self._kp * error + self._ki * integral + self._kd * derivative
            if mode == 'conditional':
                winding = (np.abs(unclamped) > self._limit) & (error * unclamped > 0.0)
                if winding.any():
                    integral = np.where(winding, self._integral, integral)
            else:  # back_calculation
                excess = (np.minimum(np.maximum(unclamped, self._neg_limit), self._limit)
                          - unclamped)
                gain = 1.0 - np.exp(-self._kaw * dt)
                integral = integral + gain * excess * self._inv_ki
                if self._integral_limited:
                    integral = np.minimum(np.maximum(integral, -self._integral_limit),
                                          self._integral_limit)

        # Never store a non-finite state (only reachable with absurd magnitudes): such a
        # joint keeps its previous value.
        if not (_all_finite(derivative) and _all_finite(integral)):
            derivative = np.where(np.isfinite(derivative), derivative, self._derivative)
            integral = np.where(np.isfinite(integral), integral, self._integral)
        self._derivative = derivative
        self._integral = integral
        self._remember(error, measured, t)
