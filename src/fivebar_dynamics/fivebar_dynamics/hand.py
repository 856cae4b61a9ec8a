"""
A simulated hand holding the end-effector: mass, stiffness, damping and a pushing force (no ROS).

The operator model of the haptic-stability literature (Hogan's arm impedance, as used by
Colgate and by Hannaford and Ryu): the hand grips the handle, so its mass m moves with the
end-effector, and the arm acts on it as a spring k and a damper b about the arm's equilibrium
point x₀ plus the force the user means to push with,

    F_hand = F_push(t) − k·(x − x₀) − b·v            (N, base frame; x, v of the end-effector)

along the push direction and across it (the impedance is isotropic). Ranges: mass 0.05–0.5 kg,
stiffness 0–500 N/m, damping 0–5 N·s/m. ``F_push`` is constant or sinusoidal
(``push + amplitude·sin(2π f t)``) along ``direction``; the sinusoidal part may stop at
``drive_until`` (s; the mean push goes on), so that what the contact does after the drive
stops, its free response, can be told from the response the drive forces. A hand that
``lets_go`` at contact pushes until the first sample in contact and then releases: from then
on it exerts no force and its mass is gone (:meth:`Hand.holding`).

The mass is not a force: it is added to the plant's end-effector point mass
(:meth:`Hand.plant_params`), so the plant integrates it with the mechanism, exactly; for a
hand that lets go the plant carries no hand mass (the device alone meets the wall, the harder
case for stability: the least mass). :meth:`Hand.force` is evaluated by the caller at the
plant's substep rate from the true state (the hand is continuous, not sampled).
"""

from dataclasses import dataclass, replace
import math
from typing import Tuple

__all__ = ['Hand', 'HAND_RANGES']

#: The parameter ranges of the hand model (inclusive).
HAND_RANGES = {'mass': (0.05, 0.5), 'stiffness': (0.0, 500.0), 'damping': (0.0, 5.0)}


@dataclass(frozen=True)
class Hand:
    """
    One hand of the model in the module docstring.

    ``mass`` (kg), ``stiffness`` (N/m), ``damping`` (N·s/m), ``push`` (N, the mean
    force along ``direction``, a unit vector in the base frame), ``amplitude`` (N) and
    ``frequency`` (Hz) of a sinusoidal part (until ``drive_until`` s), ``lets_go`` (release
    at the first contact) and a ``name`` for tables. Validated on construction (ValueError
    naming the field).
    """

    mass: float = 0.1
    stiffness: float = 0.0
    damping: float = 0.0
    push: float = 0.5
    direction: Tuple[float, float] = (0.0, -1.0)
    amplitude: float = 0.0
    frequency: float = 0.0
    lets_go: bool = False
    drive_until: float = math.inf
    name: str = ''

    def __post_init__(self):
        """Check the ranges and normalise the direction."""
        for key, (lo, hi) in HAND_RANGES.items():
            value = float(getattr(self, key))
            if not (math.isfinite(value) and lo <= value <= hi):
                raise ValueError(f'Hand.{key} must be in [{lo}, {hi}], got {value!r}')
            object.__setattr__(self, key, value)
        for key in ('push', 'amplitude', 'frequency'):
            value = float(getattr(self, key))
            if not math.isfinite(value) or (key != 'push' and value < 0.0):
                raise ValueError(f'Hand.{key} must be finite (amplitude, frequency >= 0), '
                                 f'got {value!r}')
            object.__setattr__(self, key, value)
        until = float(self.drive_until)
        if not until >= 0.0:
            raise ValueError(f'Hand.drive_until must be >= 0 (inf: no stop), '
                             f'got {self.drive_until!r}')
        object.__setattr__(self, 'drive_until', until)
        dx, dy = (float(v) for v in self.direction)
        norm = math.hypot(dx, dy)
        if not (math.isfinite(norm) and norm > 0.0):
            raise ValueError(f'Hand.direction must be a nonzero vector, got {self.direction!r}')
        object.__setattr__(self, 'direction', (dx / norm, dy / norm))
        if not self.name:
            kind = 'lets go' if self.lets_go else (
                f'{self.push:g}+{self.amplitude:g}sin({self.frequency:g}Hz) N'
                if self.amplitude else f'{self.push:g} N')
            object.__setattr__(self, 'name', f'm={self.mass:g} k={self.stiffness:g} '
                                             f'b={self.damping:g} {kind}')

    def replace(self, **changes) -> 'Hand':
        """Return a copy with ``changes`` (validated)."""
        return replace(self, **changes)

    def plant_params(self, params):
        """
        Return the plant's ``PlantParams`` with the hand's mass at the end-effector.

        The mass is added to ``params.end_effector_mass``; a hand that lets go adds none (see
        the module docstring).
        """
        if self.lets_go:
            return params
        return replace(params, end_effector_mass=params.end_effector_mass + self.mass)

    def push_force(self, t):
        """Return the push's magnitude at time ``t`` (s) along :attr:`direction` (N)."""
        if self.amplitude and t < self.drive_until:
            return self.push + self.amplitude * math.sin(2.0 * math.pi * self.frequency * t)
        return self.push

    def force(self, t, x, y, vx, vy, x0, y0, holding=True):
        """
        Return the hand's force on the end-effector (fx, fy) N.

        ``t`` (s), the end-effector's position ``x, y`` (m) and velocity ``vx, vy`` (m/s), the
        arm's equilibrium point ``x0, y0`` (m); ``holding`` False (released): (0, 0).
        """
        if not holding:
            return 0.0, 0.0
        f = self.push_force(t)
        dx, dy = self.direction
        k, b = self.stiffness, self.damping
        return (f * dx - k * (x - x0) - b * vx, f * dy - k * (y - y0) - b * vy)
