"""
Minimum-jerk point-to-point paths (functional core, no ROS).

A straight line from ``start`` to ``goal`` (Cartesian, m) traversed with the minimum-jerk time
law of Flash and Hogan::

    τ = (t − t0) / T ∈ [0, 1]
    s(τ) = 10τ³ − 15τ⁴ + 6τ⁵              position = start + s·(goal − start)
    ṡ(τ) = 30τ²(1 − τ)² / T               velocity = ṡ·(goal − start)

Velocity and acceleration are zero at both ends; the peak speed, at τ = ½, is
1.875·distance/T. The duration is the shortest that keeps it within ``max_speed``, and at least
``min_duration``.
"""

import math

from fivebar_kinematics.checks import finite_number
import numpy as np

#: Peak of ds/dτ for the minimum-jerk time law (at τ = 1/2).
PEAK_SPEED_FACTOR = 1.875


def _point(value, name):
    if isinstance(value, (str, bytes)):
        raise ValueError(f'{name} must be a sequence of coordinates (m), got {value!r}')
    try:
        array = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(
            f'{name} must be a sequence of coordinates (m), got {value!r}') from None
    if array.ndim != 1 or array.size == 0:
        raise ValueError(f'{name} must be a non-empty 1-D sequence, got shape {array.shape}')
    if not np.all(np.isfinite(array)):
        raise ValueError(f'{name} must be finite, got {array.tolist()}')
    return array


def _scalar(value, name):
    return float(finite_number(value, name))


class MinimumJerkTrajectory:
    """
    Straight-line minimum-jerk motion from ``start`` to ``goal``, starting at time ``t0``.

    ``start``, ``goal``: points of equal dimension (m; typically (x, y)). ``t0`` (s): start
    time. ``max_speed`` (m/s, finite, > 0): bound on the peak speed. ``min_duration`` (s,
    finite, ≥ 0): lower bound on the duration. Bad input raises ValueError.

    Duration T = max(min_duration, 1.875·distance/max_speed); a zero distance gives
    T = min_duration and a trajectory that stays at ``start``.
    """

    def __init__(self, start, goal, t0, max_speed, min_duration=0.0):
        """Plan the motion; see the class docstring for the arguments."""
        start = _point(start, 'start')
        goal = _point(goal, 'goal')
        if start.shape != goal.shape:
            raise ValueError(f'start and goal must have the same dimension, got '
                             f'{start.size} and {goal.size}')
        t0 = _scalar(t0, 't0')
        max_speed = _scalar(max_speed, 'max_speed')
        if max_speed <= 0.0:
            raise ValueError(f'max_speed must be positive (m/s), got {max_speed!r}')
        min_duration = _scalar(min_duration, 'min_duration')
        if min_duration < 0.0:
            raise ValueError(f'min_duration must be non-negative (s), got {min_duration!r}')
        delta = goal - start
        distance = math.hypot(*delta)  # no underflow of the squares for tiny distances
        if not math.isfinite(distance):
            raise ValueError('the distance from start to goal overflows')

        self._start = start
        self._goal = goal
        self._delta = delta
        self._t0 = t0
        self._max_speed = max_speed
        self._distance = distance
        self._duration = max(min_duration, PEAK_SPEED_FACTOR * distance / max_speed)
        # Velocity per unit of ds/dτ (m/s).
        self._rate = delta / self._duration if self._duration > 0.0 else np.zeros_like(delta)
        self._end_time = t0 + self._duration
        # The 2-D case as plain floats, for sample_xy (the control loop's, no allocation).
        self._xy = None
        if start.size == 2:
            self._xy = (float(start[0]), float(start[1]), float(goal[0]), float(goal[1]),
                        float(delta[0]), float(delta[1]), float(self._rate[0]),
                        float(self._rate[1]))

    @property
    def start(self):
        """Return a copy of the start point (m)."""
        return self._start.copy()

    @property
    def goal(self):
        """Return a copy of the goal point (m)."""
        return self._goal.copy()

    @property
    def t0(self):
        """Return the start time (s)."""
        return self._t0

    @property
    def duration(self):
        """Return the duration T (s)."""
        return self._duration

    @property
    def end_time(self):
        """Return t0 + T (s)."""
        return self._end_time

    @property
    def distance(self):
        """Return the straight-line distance from start to goal (m)."""
        return self._distance

    @property
    def max_speed(self):
        """Return the speed bound the duration was planned for (m/s)."""
        return self._max_speed

    @property
    def peak_speed(self):
        """Return the peak speed of the motion, 1.875·distance/T (m/s); 0 if T = 0."""
        if self._duration <= 0.0:
            return 0.0
        return PEAK_SPEED_FACTOR * self._distance / self._duration

    def done(self, t):
        """Return True once ``t`` (s) has reached t0 + T."""
        return _scalar(t, 't') >= self._end_time

    def sample(self, t):
        """
        Return ``(position, velocity)`` at time ``t`` (s) as new arrays (m, m/s).

        Before t0 the position is ``start``, from t0 + T on it is exactly ``goal``; the
        velocity is zero outside (t0, t0 + T).
        """
        t = _scalar(t, 't')
        if t >= self._end_time:
            return self._goal.copy(), np.zeros_like(self._delta)
        if t <= self._t0 or self._duration <= 0.0:
            return self._start.copy(), np.zeros_like(self._delta)
        s, ds = self._progress(t)
        return self._start + s * self._delta, ds * self._rate

    def _progress(self, t):
        """Return (s, ds/dτ) of the time law at ``t`` (s) inside (t0, t0 + T)."""
        tau = min(max((t - self._t0) / self._duration, 0.0), 1.0)
        s = tau * tau * tau * (10.0 + tau * (-15.0 + 6.0 * tau))
        ds = 30.0 * tau * tau * (1.0 - tau) * (1.0 - tau)
        return s, ds

    def sample_xy(self, t):
        """
        Return ``(x, y, vx, vy)`` at time ``t`` (s) as plain floats (m, m/s), 2-D paths only.

        The values of :meth:`sample`, bit for bit, without arrays: the control loop's entry.
        ``t`` must be a finite number (ValueError otherwise, or for a path that is not 2-D).
        """
        xy = self._xy
        if xy is None:
            raise ValueError(f'sample_xy needs a 2-D path, this one has {self._start.size} '
                             'dimensions')
        if not math.isfinite(t):
            raise ValueError(f't must be a finite number, got {t!r}')
        if t >= self._end_time:
            return xy[2], xy[3], 0.0, 0.0
        if t <= self._t0 or self._duration <= 0.0:
            return xy[0], xy[1], 0.0, 0.0
        s, ds = self._progress(t)
        return xy[0] + s * xy[4], xy[1] + s * xy[5], ds * xy[6], ds * xy[7]
