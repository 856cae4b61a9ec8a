"""
Excitation sessions for identification: signals, the centering law and the session (no ROS).

What ``ros2 run fivebar_bringup excite`` runs against the live device, and what the tests run
offline against the simulated rig (:func:`run_offline`):

* the excitation torques (:class:`Multisine`, :class:`Chirp`): rich in frequency content from
  ``f_min`` to ``f_max`` (default 0.5 to 20 Hz; at the DAQ's 200 Hz that is 10 samples per period
  of the highest line), each joint on its own frequencies (a multisine puts the lines of the two
  joints on interleaved bins, a chirp sweeps joint 1 up and joint 2 down) so the two inputs are
  uncorrelated, scaled to a peak torque. Multisine phases: Schroeder's (low crest factor) or
  random (seeded);
* the centering law (:class:`CenteringLaw`): a weak PID around a moving set point. A weak loop,
  not a stiff one: the identification needs the plant's own response, and a stiff loop would
  hide it behind the feedback (most of the applied torque would be feedback, correlated with the
  measurement noise). The weak loop only keeps the mechanism near the centre against drift,
  Coulomb friction and gravity; the torque it adds is part of the applied torque that is
  recorded, so the identification sees the whole input;
* :class:`ExcitationSession`, the state machine of one session: approach (a minimum-jerk set
  point from where the device is to the centre), settle, excite (the signal under a raised-cosine
  envelope, optionally with a slow posture sweep so gravity terms see several poses), return (a
  minimum-jerk set point to home under stiffer gains), rest (at home, still), release (the
  holding torque ramped to zero), done. Every command is clamped to ``torque_bound`` (a fraction
  of the torque limit, 50 % by default). A guard watches every sample: a joint (or its position
  a short time ahead at the present velocity) within ``limit_margin`` of its joint limit,
  beyond ``max_excursion`` from the centre, or the mechanism nearer a singularity than
  ``min_sine`` aborts the excitation: its torque ramps to zero in ``abort_ramp`` s and the
  device is brought back home. :meth:`ExcitationSession.halt` (e-stop, stale joint states, the
  torque not applied) commands zero torque at once and waits for the device to come to rest;
* :func:`band_fraction` and :func:`excited_band_power`: spectrum checks of a recording.
"""

import collections
from dataclasses import dataclass, field, replace
import math
from typing import Optional, Tuple

from fivebar_kinematics.geometry import FiveBarGeometry
from fivebar_kinematics.kinematics import FiveBarKinematics
from fivebar_kinematics import rig
import numpy as np

#: Signal kinds and multisine phase choices.
KINDS = ('multisine', 'chirp')
PHASES = ('schroeder', 'random')
#: Hard cap of the excitation duration (s), whatever is asked.
MAX_DURATION = 120.0
#: The posture excited about by default (rad): (130°, 50°), end-effector (0.04, 0.139) m on the
#: thesis rig. Home (90°, 90°) has the chains nearly stretched (sine 0.33, a distal-collinear
#: configuration 0.2 rad away); here the smallest singularity sine over ±0.3 rad is 0.8.
DEFAULT_CENTER = (math.radians(130.0), math.radians(50.0))
#: Session phases in order.
PHASES_ORDER = ('approach', 'settle', 'excite', 'return', 'rest', 'release', 'done')


class ExcitationError(ValueError):
    """A design or session setting that cannot be used; the message is one line."""


def _check(cond, message):
    if not cond:
        raise ExcitationError(message)


# --------------------------------------------------------------------------- signals
def schroeder_phases(n: int, bins=None, weights=None) -> np.ndarray:
    """
    Return Schroeder's phases of n lines.

    Consecutive harmonics with a flat spectrum (the default): −π k (k − 1) / n, k = 1..n. For
    lines on integer ``bins`` with amplitudes ``weights``, the general form
    φ_n = −2π Σ_{l<n} (k_n − k_l) p_l (p_l the power share of line l): a sweep through the
    lines in one period, which keeps the crest factor low for any grid.
    """
    if bins is None:
        k = np.arange(1, n + 1, dtype=float)
        return -math.pi * k * (k - 1.0) / n
    k = np.asarray(bins, dtype=float)
    w = np.ones(n) if weights is None else np.asarray(weights, dtype=float)
    p = w ** 2 / np.sum(w ** 2)
    return np.array([-2.0 * math.pi * np.sum((k[i] - k[:i]) * p[:i]) for i in range(n)])


def line_bins(f_min: float, f_max: float, period: float, lines: int) -> np.ndarray:
    """
    Return ``lines`` distinct integer bins k (frequencies k / period), about log-spaced.

    Between ceil(f_min·period) and floor(f_max·period), the lowest and the highest included;
    fewer when the band has fewer bins.
    """
    lo = max(1, int(math.ceil(f_min * period - 1e-9)))
    hi = int(math.floor(f_max * period + 1e-9))
    _check(hi >= lo, f'no frequency line between {f_min:g} and {f_max:g} Hz with a '
                     f'{period:g} s period')
    if hi - lo + 1 <= lines:
        return np.arange(lo, hi + 1)
    bins = np.unique(np.round(np.geomspace(lo, hi, lines)).astype(int))
    n = lines
    while len(bins) < lines and n < 50 * lines:    # log spacing crowds the low bins
        n += 1
        bins = np.unique(np.round(np.geomspace(lo, hi, n)).astype(int))
    if len(bins) > lines:   # thin evenly, keeping both ends
        idx = np.unique(np.round(np.linspace(0, len(bins) - 1, lines)).astype(int))
        bins = bins[idx]
    return bins


def lower_crest(bins, weights, phases, iterations=40, clip=0.85) -> np.ndarray:
    """
    Return phases of the lines (integer ``bins``, amplitudes ``weights``) with a lower crest.

    Clipping iterations (as in van der Ouderaa's method): the period's signal is clipped at
    ``clip`` × its peak and the lines take the phases of the clipped signal's spectrum; the
    best phases seen are returned, so the result is never worse than ``phases``.
    """
    bins = np.asarray(bins, dtype=int)
    w = np.asarray(weights, dtype=float)
    n = 1 << int(math.ceil(math.log2(16 * (int(bins.max()) + 1))))

    def signal(ph):
        spec = np.zeros(n // 2 + 1, dtype=complex)
        spec[bins] = w * np.exp(1j * (ph - math.pi / 2.0)) * (n / 2.0)
        return np.fft.irfft(spec, n)

    def crest(x):
        return float(np.max(np.abs(x)) / np.sqrt(np.mean(x ** 2)))

    best = np.asarray(phases, dtype=float).copy()
    ph = best.copy()
    best_crest = crest(signal(best))
    for _ in range(iterations):
        x = signal(ph)
        limit = clip * np.max(np.abs(x))
        ph = np.angle(np.fft.rfft(np.clip(x, -limit, limit))[bins]) + math.pi / 2.0
        c = crest(signal(ph))
        if c < best_crest:
            best, best_crest = ph.copy(), c
    return np.mod(best + math.pi, 2.0 * math.pi) - math.pi


class Multisine:
    """
    A periodic sum of sines per joint: u_j(t) = Σ a sin(2π f t + φ), scaled to ``peak``.

    The two joints' lines interleave (joint 1 takes every other one of the 2·``lines`` bins,
    joint 2 the others), so their inputs are orthogonal over a period. ``phases``:
    'schroeder' (the general form for any grid) or 'random' (uniform, from ``seed``), either
    then lowered in crest factor by :func:`lower_crest`. The amplitude is equal on every line and
    set so that the peak over a finely sampled period is ``peak`` (N·m) per joint.
    """

    def __init__(self, peak, f_min=0.5, f_max=20.0, period=10.0, lines=20,
                 phases='schroeder', seed=0, tilt=1.0):
        """Design the signal (see the class docstring); raises ExcitationError."""
        peak = np.broadcast_to(np.asarray(peak, dtype=float), (2,)).copy()
        _check(np.all(np.isfinite(peak)) and np.all(peak > 0), 'peak torque must be > 0')
        _check(0 < f_min < f_max, f'need 0 < f_min < f_max, got {f_min!r}, {f_max!r}')
        _check(math.isfinite(period) and period > 0, 'period must be > 0')
        _check(int(lines) >= 1, 'lines must be at least 1')
        _check(phases in PHASES, f'phases must be one of {PHASES}, got {phases!r}')
        self.period = float(period)
        self.phase_kind = phases
        bins = line_bins(f_min, f_max, period, 2 * int(lines))
        self.bins = (bins[0::2], bins[1::2])
        _check(len(self.bins[1]) >= 1, 'the band holds too few lines for two joints')
        rng = np.random.default_rng(seed)
        self.freqs = tuple(b / self.period for b in self.bins)
        _check(math.isfinite(tilt) and 0.0 <= tilt <= 2.0, 'tilt must be in [0, 2]')
        self.tilt = float(tilt)
        self.weights = tuple((f / f_max) ** self.tilt for f in self.freqs)
        self.phases = []
        for b, w in zip(self.bins, self.weights):
            if phases == 'schroeder':
                self.phases.append(schroeder_phases(len(b), b, w))
            else:
                self.phases.append(rng.uniform(-math.pi, math.pi, len(b)))
            self.phases[-1] = lower_crest(b, w, self.phases[-1])
        self.amplitudes = []
        fine = np.arange(0.0, self.period, 1.0 / (200.0 * f_max))   # peak within 1e-4
        for j in range(2):
            unit = self._unit(j, fine)
            self.amplitudes.append(peak[j] / float(np.max(np.abs(unit))))
        self.peak = peak

    def _unit(self, j, t):
        t = np.asarray(t, dtype=float)
        arg = 2.0 * math.pi * np.multiply.outer(t, self.freqs[j]) + self.phases[j]
        return (self.weights[j] * np.sin(arg)).sum(axis=-1)

    def crest_factor(self, j: int) -> float:
        """Return peak / RMS of joint ``j``'s signal over one period."""
        rms = self.amplitudes[j] * math.sqrt(float(np.sum(self.weights[j] ** 2)) / 2.0)
        return float(self.peak[j] / rms)

    def __call__(self, t) -> np.ndarray:
        """Return the torques (…, 2) at time(s) ``t`` (s)."""
        return np.stack([self.amplitudes[j] * self._unit(j, t) for j in range(2)], axis=-1)

    def describe(self) -> dict:
        """Return the design as plain data (for the session's sidecar file)."""
        return {'kind': 'multisine', 'phases': self.phase_kind, 'period_s': self.period,
                'frequencies_hz': [f.tolist() for f in self.freqs],
                'phase_rad': [p.tolist() for p in self.phases],
                'amplitude_nm': [(a * w).tolist() for a, w in zip(self.amplitudes,
                                                                  self.weights)],
                'peak_nm': self.peak.tolist()}


class Chirp:
    """
    Logarithmic sweeps, joint 1 from f_min up to f_max, joint 2 down, repeated every ``period``.

    Amplitude ``peak`` (N·m) × (f / f_max)^tilt at the instantaneous frequency f (as the
    multisine's lines: a flat torque would move the light mechanism far at low frequencies).
    The instantaneous frequency is f_min·(f_max/f_min)^(s/period) (joint 1, s the time within
    the sweep); each sweep starts at zero phase.
    """

    def __init__(self, peak, f_min=0.5, f_max=20.0, period=10.0, tilt=1.0):
        """Design the sweeps; raises ExcitationError."""
        peak = np.broadcast_to(np.asarray(peak, dtype=float), (2,)).copy()
        _check(np.all(np.isfinite(peak)) and np.all(peak > 0), 'peak torque must be > 0')
        _check(0 < f_min < f_max, f'need 0 < f_min < f_max, got {f_min!r}, {f_max!r}')
        _check(math.isfinite(period) and period > 0, 'period must be > 0')
        _check(math.isfinite(tilt) and 0.0 <= tilt <= 2.0, 'tilt must be in [0, 2]')
        self.peak, self.f_min, self.f_max, self.period = peak, float(f_min), float(f_max), \
            float(period)
        self.tilt = float(tilt)

    def _phase(self, s, f0, f1):
        k = math.log(f1 / f0) / self.period
        return 2.0 * math.pi * f0 * np.expm1(k * s) / k

    def __call__(self, t) -> np.ndarray:
        """Return the torques (…, 2) at time(s) ``t`` (s)."""
        s = np.mod(np.asarray(t, dtype=float), self.period)
        r = self.f_max / self.f_min
        w1 = (self.f_min * r ** (s / self.period) / self.f_max) ** self.tilt
        w2 = (self.f_max * r ** (-s / self.period) / self.f_max) ** self.tilt
        u1 = self.peak[0] * w1 * np.sin(self._phase(s, self.f_min, self.f_max))
        u2 = self.peak[1] * w2 * np.sin(self._phase(s, self.f_max, self.f_min))
        return np.stack([u1, u2], axis=-1)

    def describe(self) -> dict:
        """Return the design as plain data."""
        return {'kind': 'chirp', 'period_s': self.period, 'f_min_hz': self.f_min,
                'f_max_hz': self.f_max, 'peak_nm': self.peak.tolist(), 'tilt': self.tilt,
                'directions': ['up', 'down']}


def make_signal(kind, peak, f_min=0.5, f_max=20.0, period=10.0, lines=20,
                phases='schroeder', seed=0, tilt=1.0):
    """Return a :class:`Multisine` or :class:`Chirp` for ``kind``."""
    _check(kind in KINDS, f'signal must be one of {KINDS}, got {kind!r}')
    if kind == 'multisine':
        return Multisine(peak, f_min, f_max, period, lines, phases, seed, tilt)
    return Chirp(peak, f_min, f_max, period, tilt)


def envelope(t: float, duration: float, ramp: float) -> float:
    """Return the raised-cosine envelope at ``t``: 0 → 1 in ``ramp`` s, 1, 1 → 0 at the end."""
    if t <= 0.0 or t >= duration:
        return 0.0
    r = min(ramp, duration / 2.0)
    if r <= 0.0:
        return 1.0
    x = min(t, duration - t) / r
    return 1.0 if x >= 1.0 else 0.5 - 0.5 * math.cos(math.pi * x)


def min_jerk(start, end, t: float, duration: float) -> np.ndarray:
    """Return the minimum-jerk interpolation from ``start`` to ``end`` at time ``t``."""
    start = np.asarray(start, dtype=float)
    end = np.asarray(end, dtype=float)
    if duration <= 0.0 or t >= duration:
        return end.copy()
    s = max(t, 0.0) / duration
    return start + (end - start) * (10 * s ** 3 - 15 * s ** 4 + 6 * s ** 5)


# --------------------------------------------------------------------------- control
@dataclass(frozen=True)
class Gains:
    """PID gains of the centering law per joint: kp (N·m/rad), kd (N·m·s/rad), ki (N·m/(rad·s))."""

    kp: float
    kd: float
    ki: float = 0.0
    i_limit: float = 0.01  # largest integral torque (N·m)
    deadband: float = 0.0  # no integration while |error| is below this (rad): no hunting


#: The excitation phase: weak (closed-loop corner about 2.5 Hz on the thesis rig's ~8e-5 kg·m²)
#: and well damped, so the loop through DDS stays stable with 40 ms of feedback delay (checked
#: offline with io_delay 8 at 200 Hz); a stiffer loop (kp 0.05 and up) is not.
EXCITE_GAINS = Gains(kp=0.02, kd=0.002, ki=0.02, i_limit=0.01)
#: Approach, return and rest: a little stiffer, the integral brings the device within a few
#: mrad of home against Coulomb friction.
HOLD_GAINS = Gains(kp=0.03, kd=0.002, ki=0.2, i_limit=0.02, deadband=0.002)


class CenteringLaw:
    """
    τ = kp (r − q) − kd q̇ + ki ∫(r − q) dt, the integral clamped to ±i_limit.

    The integral holds while |r − q| < deadband: with stiction the device then stops within
    the band instead of hunting around the set point.
    """

    def __init__(self, gains: Gains):
        """Start with a zero integral."""
        self.gains = gains
        self.integral = np.zeros(2)

    def update(self, r, q, qd, dt: float) -> np.ndarray:
        """Return the torque for set point ``r``, position ``q``, velocity ``qd``."""
        g = self.gains
        e = np.asarray(r, dtype=float) - np.asarray(q, dtype=float)
        if g.ki > 0.0 and dt > 0.0:
            grow = np.where(np.abs(e) > g.deadband, e, 0.0)
            self.integral = np.clip(self.integral + g.ki * grow * dt, -g.i_limit, g.i_limit)
        return g.kp * e - g.kd * np.asarray(qd, dtype=float) + self.integral


# --------------------------------------------------------------------------- session
@dataclass(frozen=True)
class SessionConfig:
    """
    Everything one excitation session needs; :meth:`validate` names what is wrong.

    torque_limit (N·m): the device's; torque_fraction: the commands stay within this fraction
    of it (``torque_bound``); excitation_share: the part of the bound the excitation's peak
    takes (the rest is left to the centering law). duration (s, at most MAX_DURATION) of the
    excitation, ramp (s) its fade in and out. center: the posture excited about (default home);
    posture_sweep (rad), posture_period (s): a slow sinusoidal sweep of the centre (joint 2 a
    quarter period behind) so gravity terms see several poses. geometry: joint limits and
    kinematics; limit_margin (rad), lookahead (s), max_excursion (rad), min_sine: the guard.
    """

    torque_limit: float = rig.TORQUE_LIMIT
    torque_fraction: float = 0.5
    excitation_share: float = 0.7
    kind: str = 'multisine'
    phases: str = 'schroeder'
    seed: int = 0
    f_min: float = 0.5
    f_max: float = 20.0
    period: float = 10.0
    lines: int = 20
    tilt: float = 1.0
    duration: float = 30.0
    ramp: float = 1.0
    abort_ramp: float = 0.25
    home: Tuple[float, float] = rig.HOME_ANGLES
    center: Optional[Tuple[float, float]] = DEFAULT_CENTER
    posture_sweep: float = 0.0
    posture_period: float = 10.0
    geometry: FiveBarGeometry = field(default_factory=FiveBarGeometry)
    limit_margin: float = 0.15
    lookahead: float = 0.05
    max_excursion: float = 0.5
    min_sine: float = 0.15
    excite_gains: Gains = EXCITE_GAINS
    hold_gains: Gains = HOLD_GAINS
    approach_speed: float = 0.5       # rad/s of the minimum-jerk set point (mean)
    settle_tolerance: float = 0.02    # rad: at the centre before exciting
    home_tolerance: float = 0.005     # rad: at home when done
    rest_band: float = 0.003          # rad: at rest when the positions of rest_hold s stay
    rest_hold: float = 0.3            # within this band (encoder noise included)
    settle_timeout: float = 10.0
    rest_timeout: float = 15.0
    release_time: float = 0.3

    @property
    def torque_bound(self) -> float:
        """Return the largest |command| (N·m): torque_fraction × torque_limit."""
        return self.torque_fraction * self.torque_limit

    @property
    def centre(self) -> np.ndarray:
        """Return the posture excited about (``center`` or ``home``)."""
        return np.array(self.home if self.center is None else self.center, dtype=float)

    def validate(self) -> 'SessionConfig':
        """Return self if usable, else raise ExcitationError with one line."""
        _check(math.isfinite(self.torque_limit) and 0 < self.torque_limit <= 1.0,
               f'torque_limit must be in (0, 1] N·m, got {self.torque_limit!r}')
        _check(0 < self.torque_fraction <= 1.0,
               f'torque fraction must be in (0, 1], got {self.torque_fraction!r}')
        _check(0 < self.excitation_share <= 1.0, 'excitation share must be in (0, 1]')
        _check(math.isfinite(self.duration) and 0 < self.duration <= MAX_DURATION,
               f'duration must be in (0, {MAX_DURATION:g}] s, got {self.duration!r}')
        _check(0 <= self.ramp and 0 < self.abort_ramp <= 2.0, 'ramp times must be >= 0')
        _check(self.kind in KINDS, f'signal must be one of {KINDS}, got {self.kind!r}')
        _check(self.phases in PHASES, f'phases must be one of {PHASES}, got {self.phases!r}')
        _check(0 <= self.posture_sweep <= 0.5, 'posture sweep must be in [0, 0.5] rad')
        _check(self.posture_period > 0, 'posture period must be > 0')
        _check(0 < self.max_excursion <= 1.5, 'max excursion must be in (0, 1.5] rad')
        kin = FiveBarKinematics(self.geometry)
        for name, q in (('home', np.asarray(self.home, float)), ('centre', self.centre)):
            _check(np.all(np.isfinite(q)) and q.shape == (2,), f'{name} must be two angles')
            why = self.guard_reason(q, np.zeros(2), kin, q)
            _check(not why, f'{name} ({q[0]:.3f}, {q[1]:.3f}) rad is not a safe posture: {why}')
        _check(self.posture_sweep < self.max_excursion,
               'posture sweep must be smaller than max excursion')
        return self

    def guard_reason(self, q, qd, kin, centre) -> str:
        """Return why the state (q, q̇) is unsafe to excite in, or ''."""
        ahead = np.asarray(q, float) + self.lookahead * np.asarray(qd, float)
        for j, (lo, hi) in enumerate(self.geometry.joint_limits):
            name = rig.JOINT_NAMES[j]
            for value in (q[j], ahead[j]):
                if value < lo + self.limit_margin:
                    return (f'{name} approaching its lower limit ({value:.3f} rad, limit '
                            f'{lo:.3f}, margin {self.limit_margin:g})')
                if value > hi - self.limit_margin:
                    return (f'{name} approaching its upper limit ({value:.3f} rad, limit '
                            f'{hi:.3f}, margin {self.limit_margin:g})')
            if abs(q[j] - centre[j]) > self.max_excursion:
                return (f'{name} {q[j] - centre[j]:+.3f} rad from the centre (max excursion '
                        f'{self.max_excursion:g})')
        s = kin.singularity_measures(ahead)
        if not np.all(np.isfinite(s)) or float(np.min(s)) < self.min_sine:
            return (f'near a singularity at ({ahead[0]:.3f}, {ahead[1]:.3f}) rad (sine '
                    f'{float(np.nanmin(s)) if np.any(np.isfinite(s)) else 0.0:.3f} < '
                    f'{self.min_sine:g})')
        return ''


@dataclass
class Command:
    """One output of :meth:`ExcitationSession.step`."""

    torque: np.ndarray
    excitation: np.ndarray
    phase: str
    event: str = ''


class ExcitationSession:
    """
    The state machine of one excitation session (see the module docstring).

    Feed it every joint sample with :meth:`step` (time in s, any origin; positions and
    velocities in rad, rad/s); send the returned torque. :attr:`finished` once done;
    :attr:`outcome` is 'complete', 'aborted: <reason>' (the guard) or 'halted: <reason>'.
    """

    def __init__(self, config: SessionConfig):
        """Validate ``config`` and design the signal."""
        self.config = config.validate()
        c = self.config
        self.bound = c.torque_bound
        self.signal = make_signal(c.kind, c.excitation_share * self.bound, c.f_min, c.f_max,
                                  c.period, c.lines, c.phases, c.seed, c.tilt)
        self.kin = FiveBarKinematics(c.geometry)
        self.phase = 'approach'
        self.outcome = ''
        self.reason = ''
        self._law = CenteringLaw(c.hold_gains)
        self._t_prev = None
        self._t_phase = None
        self._start = None
        self._from = None
        self._move_time = 0.0
        self._t_excite = None
        self._abort_at = None
        self._rest_since = None
        self._window = collections.deque()
        self._release_from = np.zeros(2)
        self._halted = False
        self.excite_elapsed = 0.0
        self.peak_torque = np.zeros(2)
        self.q_min = np.full(2, np.inf)
        self.q_max = np.full(2, -np.inf)
        self.last_q = None
        self.at_home = False

    # ----------------------------------------------------------------- status
    @property
    def finished(self) -> bool:
        """Return True once the session is done (or halted and at rest)."""
        return self.phase == 'done'

    @property
    def progress(self) -> float:
        """Return the fraction (0..1) of the excitation duration done."""
        return min(1.0, self.excite_elapsed / self.config.duration)

    def set_point(self, t: float) -> np.ndarray:
        """Return the set point of the current phase at time ``t``."""
        c = self.config
        if self.phase in ('approach', 'return'):
            return min_jerk(self._from, self._target(), t - self._t_phase, self._move_time)
        if self.phase == 'excite':
            r = c.centre.copy()
            if c.posture_sweep > 0.0:
                s = t - self._t_excite
                w = 2.0 * math.pi / c.posture_period
                env = envelope(s, c.duration, max(c.ramp, c.posture_period / 4.0))
                r += c.posture_sweep * env * np.array([math.sin(w * s), -math.cos(w * s) + 1.0])
            return r
        return self._target()

    def _target(self):
        c = self.config
        return c.centre if self.phase in ('approach', 'settle', 'excite') else \
            np.asarray(c.home, dtype=float)

    def _enter(self, phase, t, q=None, event=''):
        self.phase = phase
        self._t_phase = t
        c = self.config
        if phase in ('approach', 'return'):
            self._from = np.asarray(q, dtype=float).copy()
            dist = float(np.max(np.abs(self._target() - self._from)))
            self._move_time = max(0.5, 1.875 * dist / c.approach_speed)
            self._law = CenteringLaw(c.hold_gains)
        elif phase == 'excite':
            self._t_excite = t
            integral = self._law.integral
            self._law = CenteringLaw(c.excite_gains)
            self._law.integral = np.clip(integral, -c.excite_gains.i_limit,
                                         c.excite_gains.i_limit)
        return event

    # ----------------------------------------------------------------- commands
    def abort(self, reason: str, t: float) -> None:
        """Stop exciting for ``reason``: the excitation ramps out, then the device goes home."""
        if self.phase in ('approach', 'settle', 'excite') and not self.reason:
            self.reason = reason
            self.outcome = f'aborted: {reason}'
            self._abort_at = t

    def halt(self, reason: str) -> None:
        """Command zero torque from now on (e-stop, stale or unapplied output); wait for rest."""
        if not self._halted:
            self._halted = True
            self.reason = self.reason or reason
            self.outcome = f'halted: {reason}'
            if self.phase != 'done':
                self.phase = 'halted'
                self._rest_since = None
                self._window.clear()

    def step(self, t: float, q, qd, scale: float = 1.0) -> Command:
        """
        Advance to the sample (t, q, q̇) and return the command (torque clamped).

        ``scale`` (0..1) multiplies the excitation: the caller fades it out while its feedback
        is late (a loaded machine), so the weak centering loop only has to hold the device.
        """
        c = self.config
        q = np.asarray(q, dtype=float)
        qd = np.asarray(qd, dtype=float)
        dt = 0.0 if self._t_prev is None else max(0.0, t - self._t_prev)
        self._t_prev = t
        self.last_q = q.copy()
        if self.phase == 'excite':      # the range the excitation used
            self.q_min = np.minimum(self.q_min, q)
            self.q_max = np.maximum(self.q_max, q)
        zero = np.zeros(2)
        event = ''
        if self.phase in ('halted', 'done'):
            if self.phase == 'halted' and self._still(t, qd):
                self.phase = 'done'
                self.at_home = self._near_home(q)
                event = 'at rest (halted)'
            return Command(zero, zero, self.phase, event)
        if self._t_phase is None:
            self._start = t
            event = self._enter('approach', t, q, 'approach')
        # the guard
        if self.phase in ('approach', 'settle', 'excite') and not self.reason:
            why = c.guard_reason(q, qd, self.kin, self.set_point(t) if self.phase == 'excite'
                                 else c.centre)
            if why and self.phase == 'excite':
                self.abort(why, t)
                event = f'abort: {why}'
            elif why and self.phase != 'excite' and \
                    c.guard_reason(q, zero, self.kin, q) == '':
                pass    # the approach moves towards the centre: only limits apply there
            elif why:
                self.halt(why)
                return Command(zero, zero, self.phase, f'halt: {why}')
        # phase transitions
        if self.phase == 'approach' and t - self._t_phase >= self._move_time:
            event = self._enter('settle', t, event='settle')
        if self.phase == 'settle':
            if self.reason:
                event = self._enter('return', t, q, 'return')
            elif float(np.max(np.abs(q - c.centre))) <= c.settle_tolerance and \
                    float(np.max(np.abs(qd))) <= 0.05:
                event = self._enter('excite', t, event='excite')
            elif t - self._t_phase > c.settle_timeout:
                self.abort(f'did not settle at the centre within {c.settle_timeout:g} s', t)
                event = self._enter('return', t, q, 'return')
        if self.phase == 'approach' and self.reason:
            event = self._enter('return', t, q, 'return')
        u = zero
        if self.phase == 'excite':
            s = t - self._t_excite
            env = envelope(s, c.duration, c.ramp)
            if self._abort_at is not None:
                env *= max(0.0, 1.0 - (t - self._abort_at) / c.abort_ramp)
            u = env * min(1.0, max(0.0, float(scale))) * self.signal(s)
            self.excite_elapsed = min(s, c.duration)
            done = s >= c.duration or (self._abort_at is not None
                                       and t - self._abort_at >= c.abort_ramp)
            if done:
                if not self.reason:
                    self.outcome = 'complete'
                event = self._enter('return', t, q, 'return')
                u = zero
        if self.phase == 'return' and t - self._t_phase >= self._move_time:
            event = self._enter('rest', t, event='rest')
            self._rest_since = None
            self._window.clear()
        tau = self._law.update(self.set_point(t), q, qd, dt) + u
        if self.phase == 'rest':
            still = self._still(t, qd)      # always: it keeps the window current
            if still and self._near_home(q):
                self._release_from = tau.copy()
                event = self._enter('release', t, event='release')
                self.at_home = True
            elif t - self._t_phase > c.rest_timeout:
                self._release_from = tau.copy()
                self.at_home = self._near_home(q)
                if not self.reason:
                    self.reason = (f'not at rest at home within {c.rest_timeout:g} s (at '
                                   f'{q[0]:.4f}, {q[1]:.4f} rad)')
                    self.outcome = f'aborted: {self.reason}'
                event = self._enter('release', t, event='release')
        if self.phase == 'release':
            f = max(0.0, 1.0 - (t - self._t_phase) / c.release_time)
            tau = self._release_from * f
            if f == 0.0:
                self.phase = 'done'
                event = 'done'
        tau = np.clip(tau, -self.bound, self.bound)
        self.peak_torque = np.maximum(self.peak_torque, np.abs(tau))
        return Command(tau, u, self.phase, event)

    def _near_home(self, q):
        if self._window:
            q = np.mean([w[1] for w in self._window], axis=0)
        return float(np.max(np.abs(q - np.asarray(self.config.home)))) <= \
            self.config.home_tolerance

    def _still(self, t, qd):
        """Return True when the positions of the last rest_hold s stay within rest_band."""
        c = self.config
        self._window.append((t, self.last_q))
        while self._window and t - self._window[0][0] > c.rest_hold:
            self._window.popleft()
        if self._rest_since is None:
            self._rest_since = t
        if t - self._rest_since < c.rest_hold:
            return False
        qs = np.array([w[1] for w in self._window])
        return float(np.max(qs.max(axis=0) - qs.min(axis=0))) <= c.rest_band

    def summary(self) -> dict:
        """Return what the session did: outcome, peak torque, range used (plain data)."""
        used = (self.q_max - self.q_min) if np.all(np.isfinite(self.q_min)) else np.zeros(2)
        return {'outcome': self.outcome or 'incomplete', 'reason': self.reason,
                'excitation_s': round(self.excite_elapsed, 3),
                'peak_torque_nm': self.peak_torque.tolist(),
                'torque_bound_nm': self.bound,
                'joint_min_rad': self.q_min.tolist(), 'joint_max_rad': self.q_max.tolist(),
                'joint_range_rad': used.tolist(), 'at_home': bool(self.at_home)}


# --------------------------------------------------------------------------- offline
@dataclass
class OfflineRun:
    """Arrays of an offline session: time, positions, velocities, commands, applied torques."""

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    command: np.ndarray
    applied: np.ndarray
    excitation: np.ndarray
    phase: np.ndarray
    session: ExcitationSession


def run_offline(config: SessionConfig, hardware, rate_hz: float = rig.RATE_HZ,
                velocity_cutoff_hz: float = 20.0, max_time: float = None,
                halt_at: float = None) -> OfflineRun:
    """
    Run a session on a started, enabled HardwareInterface (e.g. a lock-step SimulatedHardware).

    Each cycle reads the encoders, filters the velocity (the DAQ's first-order filter), steps
    the session and writes its torque, so the command of one sample is applied over the next
    period, as on the graph. ``halt_at`` (s) halts the session then (an e-stop). Returns the
    arrays of every cycle.
    """
    from fivebar_dynamics.sensing import VelocityFilter
    session = ExcitationSession(config)
    dt = 1.0 / rate_hz
    vf = VelocityFilter(velocity_cutoff_hz)
    limit = max_time if max_time is not None else config.duration + 60.0
    rows = []
    t = 0.0
    while not session.finished and t <= limit:
        q = np.asarray(hardware.read_positions(), dtype=float)
        qd = vf.update(q, dt)
        if halt_at is not None and t >= halt_at:
            session.halt('e-stop')
        cmd = session.step(t, q, qd)
        applied = np.asarray(hardware.write_torques(cmd.torque if session.phase != 'halted'
                                                    else np.zeros(2)), dtype=float)
        rows.append((t, q, qd, cmd.torque, applied, cmd.excitation, cmd.phase))
        t += dt
    hardware.write_torques(np.zeros(2))
    cols = list(zip(*rows))
    return OfflineRun(np.array(cols[0]), np.array(cols[1]), np.array(cols[2]),
                      np.array(cols[3]), np.array(cols[4]), np.array(cols[5]),
                      np.array(cols[6]), session)


# --------------------------------------------------------------------------- spectra
def band_fraction(x, rate_hz: float, f_lo: float, f_hi: float) -> float:
    """Return the fraction of the (mean-removed) power of ``x`` between f_lo and f_hi Hz."""
    from scipy.signal import welch
    x = np.asarray(x, dtype=float)
    f, p = welch(x - x.mean(), fs=rate_hz, nperseg=min(len(x), int(4 * rate_hz)))
    total = float(np.trapezoid(p, f))
    if total <= 0.0:
        return 0.0
    band = (f >= f_lo) & (f <= f_hi)
    return float(np.trapezoid(p[band], f[band])) / total


def excited_band_power(x, rate_hz: float, f_lo: float, f_hi: float, bands: int = 4):
    """
    Return the power of ``x`` in ``bands`` log-spaced sub-bands of [f_lo, f_hi] (list).

    A signal rich in the whole band has power in each of them (none is empty).
    """
    from scipy.signal import welch
    x = np.asarray(x, dtype=float)
    f, p = welch(x - x.mean(), fs=rate_hz, nperseg=min(len(x), int(4 * rate_hz)))
    edges = np.geomspace(f_lo, f_hi, bands + 1)
    out = []
    for lo, hi in zip(edges[:-1], edges[1:]):
        m = (f >= lo) & (f <= hi)
        out.append(float(np.trapezoid(p[m], f[m])) if np.count_nonzero(m) > 1 else 0.0)
    return out


def config_replace(config: SessionConfig, **changes) -> SessionConfig:
    """Return a copy of ``config`` with ``changes`` (validated)."""
    return replace(config, **changes).validate()
