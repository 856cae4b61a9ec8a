"""
The sensing model of the rig: encoder quantisation and the filtered velocity estimate.

One home for what the DAQ computes from its encoders (the hardware core's I/O loop and the
simulated encoders use it) and for what the stability analysis assumes the loop computes
(``fivebar_controller.stability``): whole encoder counts, and a finite-difference velocity
through a first-order low-pass,

    v_raw = (q_k − q_{k−1}) / dt;  v_k = v_{k−1} + α (v_raw − v_{k−1}),  α = 1 − exp(−2π f_c dt),

the exact discretisation of τ v̇ + v = v_raw with τ = 1 / (2π f_c) for the actual ``dt``.
"""

import math

import numpy as np


def filter_alpha(cutoff_hz: float, dt: float) -> float:
    """Return α = 1 − exp(−2π f_c dt) of the first-order velocity filter (0 < α < 1)."""
    return -math.expm1(-2.0 * math.pi * cutoff_hz * dt)


def quantize(angle: float, resolution: float) -> float:
    """Return ``angle`` rounded to whole encoder counts of ``resolution`` rad (half up)."""
    return math.floor(angle / resolution + 0.5) * resolution


class VelocityFilter:
    """
    Finite-difference velocity through the first-order low-pass of the module docstring.

    The first sample after :meth:`reset` gives zero velocity.
    """

    def __init__(self, cutoff_hz: float, size: int = 2):
        """Set the cutoff frequency (Hz, finite, > 0) and the number of joints."""
        cutoff_hz = float(cutoff_hz)
        if not math.isfinite(cutoff_hz) or cutoff_hz <= 0:
            raise ValueError(
                f'velocity_filter_cutoff_hz must be finite and > 0, got {cutoff_hz!r}')
        self.cutoff_hz = cutoff_hz
        self._size = size
        self.reset()

    def reset(self) -> None:
        """Forget the previous sample; the next :meth:`update` returns zero velocity."""
        self._q = None
        self._v = np.zeros(self._size)

    @property
    def velocity(self) -> np.ndarray:
        """Copy of the last filtered velocity."""
        return self._v.copy()

    def update(self, q, dt: float) -> np.ndarray:
        """Feed the position ``q`` sampled ``dt`` seconds after the previous one; return v."""
        q = np.array(q, dtype=float)
        if self._q is not None and dt > 0:
            raw = (q - self._q) / dt
            self._v = self._v + filter_alpha(self.cutoff_hz, dt) * (raw - self._v)
        self._q = q
        return self._v.copy()
