"""
Stability of rendered stiffness: the passivity bound and an offline wall experiment (no ROS).

Passivity (Colgate and Schenkel, 1997). A virtual wall of stiffness K and damping B, computed
every T seconds from sampled positions (velocity by backward difference) and held in between
(zero-order hold), displayed by a device with physical viscous damping b, is passive — it
cannot give energy to any operator, however the hand moves — if

    b > K·T/2 + |B|        so that      K_max = 2·(b − |B|)/T,

with b the device's physical damping (N·s/m), B the virtual damping (N·s/m), K the virtual
stiffness (N/m) and T the sample period (s). Note that the virtual damper does *not* help: the
backward-difference damper adds phase lag at high frequency and enters with |B|.

Which b? The bound is stated for a 1-DOF device with damping b at the handle. The five-bar's
damping is the motors' viscous friction, diagonal in joint space (b_q, N·m·s/rad); reflected to
the end-effector it is the matrix D(θ) = J⁻ᵀ·diag(b_q)·J⁻¹ (N·s/m), which changes with the
posture and the direction. A wall acts along its normal n only; with the motion across n free,
the device damping it sees is the effective damping along n,

    b_n(θ) = 1 / (nᵀ·D⁻¹·n) = 1 / Σ_i (Jᵀn)_i² / b_q,i        (needs no J⁻¹),

and, because the wall impedance is rank one (K·n·nᵀ), the matrix form of Colgate's condition,
D − (K·T/2 + |B|)·n·nᵀ ⪰ 0, is exactly b_n > K·T/2 + |B|. For an isotropic effect (a spring to
a point, a viscous field) the relevant value is the smallest eigenvalue of D, λ_min(D) =
1/λ_max(J·diag(1/b_q)·Jᵀ). Both depend on θ: :func:`device_damping` gives them at one
configuration (what a node can check against the current state), :func:`wall_device_damping`
the worst value over the part of a wall that can be touched (the wall's line and a band behind
it inside the reachable, non-singular workspace) — the configuration-independent check, and
the one to use when a wall's parameters are set. Near the distal-collinear singularity
b_n → 0 (J grows), one more reason the force controller fades the force out there. Friction
compensation removes part of b: with a friction feed-forward gain k_f use (1 − k_f)·b_q.

Delay and filtering. The ROS graph adds one period of delay (the I/O cycle writes the command
that answers the previous sample) and the DAQ filters the velocity; :func:`required_damping`
evaluates Colgate and Schenkel's frequency-domain condition for that law (one period of delay
alone triples the required damping, b > 3·K·T/2). :func:`check_wall` and
:func:`passivity_bound` take both options; without them they are the literal bound.

The literal bound is small for this device (b_n of a few hundredths of a N·s/m from the
plant's joint friction of a few 1e-4 N·m·s/rad), which is why the measured stability limit is
the other half of the story: :func:`find_max_stable_stiffness` simulates a wall contact on the
plant model and searches K for stability. A hand pushing with a constant force is not "any
operator" — it does not extract energy the way the passivity argument allows, and the device's
mass, Coulomb friction and the virtual damper all help stability — so the measured limit lies
above the passivity bound. :func:`linear_stability_limit` gives the exact limit of the linear
1-DOF model (mass, damping, ZOH, backward difference, delay) to compare with.
"""

from dataclasses import dataclass, field
import math
from typing import Optional, Tuple

import numpy as np

from fivebar_dynamics.sensing import filter_alpha, quantize, VelocityFilter
from fivebar_kinematics.checks import finite_number
from fivebar_kinematics import rig

from .force import ForceController
from .haptics import VirtualWall


def _finite(value, name, minimum=None, strict=False):
    return float(finite_number(value, name, minimum, strict))


# ---------------------------------------------------------------------- passivity
@dataclass(frozen=True)
class PassivityBound:
    """
    Colgate and Schenkel's condition b > K·T/2 + |B| evaluated for one set of values.

    ``stiffness`` K (N/m), ``sample_time`` T (s), ``physical_damping`` b (N·s/m),
    ``virtual_damping`` B (N·s/m); ``required_damping`` = K·T/2 + |B| (N·s/m), ``margin`` =
    b − required (N·s/m), ``passive`` (margin > 0), ``max_stiffness`` = 2(b − |B|)/T (N/m,
    0 when b ≤ |B|: no stiffness is passive), ``max_virtual_damping`` = b − K·T/2 (N·s/m,
    may be negative).
    """

    stiffness: float
    sample_time: float
    physical_damping: float
    virtual_damping: float
    required_damping: float
    margin: float
    passive: bool
    max_stiffness: float
    max_virtual_damping: float


def required_damping(stiffness, virtual_damping, sample_time, delay_samples=0,
                     velocity_alpha=1.0, grid=4096):
    """
    Return the smallest device damping b (N·s/m) that makes the sampled wall passive.

    Colgate and Schenkel's theorem: with H(z) the discrete law from sampled position to force,
    the sampled-data system is passive if, for all 0 < ω·T ≤ π,

        b > (T/2) · Re{(1 − e^{−jωT})·H(e^{jωT})} / (1 − cos ωT).

    Here H(z) = z^{−d}·(K + B·V(z)) with d = ``delay_samples`` and the velocity estimate
    V(z) = α(1 − z⁻¹)/T / (1 − (1 − α)z⁻¹) (α = ``velocity_alpha``: 1 is the backward
    difference, α < 1 the first-order low-pass of the DAQ's velocity filter,
    α = 1 − exp(−2π·f_c·T)). For d = 0, α = 1 the supremum is exactly K·T/2 + |B| (returned in
    closed form); otherwise it is evaluated on ``grid`` frequencies. With d = 1, α = 1 and
    B = 0 it is 3·K·T/2: one period of delay costs a factor three in passive stiffness.
    """
    k = _finite(stiffness, 'stiffness', 0.0)
    bv = _finite(virtual_damping, 'virtual_damping')
    t = _finite(sample_time, 'sample_time', 0.0, strict=True)
    alpha = _finite(velocity_alpha, 'velocity_alpha', 0.0, strict=True)
    if alpha > 1.0:
        raise ValueError(f'velocity_alpha must be in (0, 1], got {velocity_alpha!r}')
    d = int(delay_samples)
    if d < 0:
        raise ValueError(f'delay_samples must be >= 0, got {delay_samples!r}')
    if d == 0 and alpha == 1.0:
        return 0.5 * k * t + abs(bv)
    theta = np.linspace(math.pi / grid, math.pi, grid)
    zinv = np.exp(-1j * theta)
    vel = alpha * (1.0 - zinv) / t / (1.0 - (1.0 - alpha) * zinv)
    h = zinv ** d * (k + bv * vel)
    f = 0.5 * t * np.real((1.0 - zinv) * h) / (1.0 - np.cos(theta))
    return float(np.max(f))


def _largest(fn, b, hi):
    """Return the largest x in [0, hi·2^40] with fn(x) < b (fn convex, x ≥ 0), 0 if none."""
    if not fn(0.0) < b:
        return 0.0
    while fn(hi) < b:
        hi *= 2.0
        if hi > 1e12:
            return math.inf
    lo = 0.0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if fn(mid) < b:
            lo = mid
        else:
            hi = mid
    return lo


def passivity_bound(stiffness, sample_time, physical_damping=0.0, virtual_damping=0.0,
                    delay_samples=0, velocity_alpha=1.0):
    """
    Return the :class:`PassivityBound` of a wall (K, B) sampled every T on damping b.

    The literal condition b > K·T/2 + |B| (``delay_samples`` = 0, ``velocity_alpha`` = 1);
    with a delay or a velocity filter the generalised one of :func:`required_damping`.
    ValueError for a non-finite or negative stiffness/damping or a non-positive T.
    """
    k = _finite(stiffness, 'stiffness', 0.0)
    t = _finite(sample_time, 'sample_time', 0.0, strict=True)
    b = _finite(physical_damping, 'physical_damping', 0.0)
    bv = _finite(virtual_damping, 'virtual_damping')
    required = required_damping(k, bv, t, delay_samples, velocity_alpha)
    if int(delay_samples) == 0 and velocity_alpha == 1.0:
        k_max = max(0.0, 2.0 * (b - abs(bv)) / t)
        b_max = b - 0.5 * k * t
    else:
        k_max = _largest(lambda x: required_damping(x, bv, t, delay_samples, velocity_alpha),
                         b, max(1.0, 2.0 * b / t))
        b_max = _largest(lambda x: required_damping(k, x, t, delay_samples, velocity_alpha),
                         b, max(b, 1e-6))
        if b_max == 0.0 and not required < b:
            b_max = -math.inf
    return PassivityBound(k, t, b, bv, required, b - required, b > required, k_max, b_max)


def max_passive_stiffness(sample_time, physical_damping, virtual_damping=0.0, delay_samples=0,
                          velocity_alpha=1.0):
    """Return the largest passive K (N/m); 2(b − |B|)/T in the literal case, ≥ 0."""
    return passivity_bound(0.0, sample_time, physical_damping, virtual_damping, delay_samples,
                           velocity_alpha).max_stiffness


def velocity_filter_alpha(cutoff_hz, rate_hz):
    """
    Return α = 1 − exp(−2π·f_c/rate) of the DAQ's velocity filter at a loop rate (Hz).

    ``fivebar_dynamics.sensing.filter_alpha`` (the DAQ's own law) for dt = 1/rate_hz, with
    both numbers checked (finite, > 0; ValueError otherwise).
    """
    cutoff = _finite(cutoff_hz, 'cutoff_hz', 0.0, strict=True)
    return filter_alpha(cutoff, 1.0 / _finite(rate_hz, 'rate_hz', 0.0, strict=True))


def check_wall(stiffness, damping, rate_hz, device_damping, delay_samples=0,
               velocity_alpha=1.0):
    """
    Check a wall (K N/m, B N·s/m) rendered at ``rate_hz`` on device damping b (N·s/m).

    Returns ``(ok, reason)``: ok when b > K·T/2 + |B| with T = 1/rate_hz (or the generalised
    condition with ``delay_samples``/``velocity_alpha``, see :func:`required_damping`);
    otherwise the reason names the numbers and the largest passive K for this B. Bad values
    (non-finite, negative, rate ≤ 0) give ``(False, reason)``, never raise.
    """
    try:
        k = _finite(stiffness, 'stiffness', 0.0)
        bv = _finite(damping, 'damping', 0.0)
        rate = _finite(rate_hz, 'rate_hz', 0.0, strict=True)
        b = _finite(device_damping, 'device_damping', 0.0)
        bound = passivity_bound(k, 1.0 / rate, b, bv, delay_samples, velocity_alpha)
    except (TypeError, ValueError) as error:
        return False, str(error)
    if bound.passive:
        return True, ''
    rule = ('b > K·T/2 + |B|' if int(delay_samples) == 0 and velocity_alpha == 1.0
            else f'sampled-data condition, {int(delay_samples)} period(s) of delay')
    if bound.max_stiffness == 0.0:
        return False, (f'not passive at {rate:g} Hz: with virtual damping {bv:g} N·s/m and '
                       f'device damping b = {b:.4g} N·s/m no stiffness is passive ({rule}); '
                       f'lower the damping below {b:.4g} N·s/m')
    return False, (f'not passive at {rate:g} Hz: needs device damping '
                   f'{bound.required_damping:.4g} N·s/m > b = {b:.4g} N·s/m ({rule}); with '
                   f'B = {bv:g} N·s/m the largest passive stiffness is '
                   f'{bound.max_stiffness:.4g} N/m')


def suggest_wall_stiffness(rate_hz, device_damping, damping=0.0, safety=0.5, delay_samples=0,
                           velocity_alpha=1.0):
    """
    Return a default stiffness (N/m) safely inside the passivity bound: safety × K_max.

    K_max for virtual damping ``damping`` at ``rate_hz`` on device damping b (N·s/m), with
    the same model options as :func:`check_wall`; ``safety`` in (0, 1). 0 when no stiffness
    is passive with that damping.
    """
    safety = _finite(safety, 'safety', 0.0, strict=True)
    if safety >= 1.0:
        raise ValueError(f'safety must be in (0, 1), got {safety!r}')
    rate = _finite(rate_hz, 'rate_hz', 0.0, strict=True)
    return safety * max_passive_stiffness(1.0 / rate, device_damping, damping, delay_samples,
                                          velocity_alpha)


# ---------------------------------------------------------------------- device damping
def _joint_damping(joint_damping):
    bq = np.broadcast_to(np.asarray(joint_damping, dtype=float), (2,)).astype(float)
    if not np.all(np.isfinite(bq)) or np.any(bq < 0.0):
        raise ValueError(f'joint_damping must be finite and >= 0 (N·m·s/rad), got '
                         f'{joint_damping!r}')
    return bq


def _unit_direction(direction):
    n = np.asarray(direction, dtype=float).reshape(-1)
    norm = float(np.hypot(*n)) if n.shape == (2,) else 0.0
    if not (math.isfinite(norm) and norm > 0.0):
        raise ValueError(f'direction must be a nonzero finite 2-vector, got {direction!r}')
    return n / norm


def device_damping(kinematics, theta, joint_damping, direction=None):
    """
    Return the device's reflected Cartesian damping at ``theta`` (N·s/m), ``(...)``-shaped.

    ``joint_damping`` b_q (N·m·s/rad, one or one per joint). With ``direction`` n: the
    effective damping along n, 1/(nᵀ·J·diag(1/b_q)·Jᵀ·n); without: the smallest eigenvalue
    of J⁻ᵀ·diag(b_q)·J⁻¹ (worst direction). 0 where a joint has no damping along the
    direction; NaN where the mechanism does not assemble. ``theta`` may be ``(..., 2)``.
    """
    bq = _joint_damping(joint_damping)
    jac = kinematics.jacobian(np.asarray(theta, dtype=float))
    with np.errstate(divide='ignore', invalid='ignore'):
        inv_b = np.where(bq > 0.0, 1.0 / bq, np.inf)
        if direction is not None:
            n = _unit_direction(direction)
            a = np.einsum('...ji,j->...i', jac, n)  # Jᵀ n
            s = np.sum(np.where(a != 0.0, a * a * inv_b, 0.0), axis=-1)
            return np.where(s > 0.0, 1.0 / s, np.inf)
        if np.any(bq == 0.0):
            return np.where(np.all(np.isfinite(jac), axis=(-2, -1)), 0.0, np.nan)
        m = np.einsum('...ik,k,...jk->...ij', jac, inv_b, jac)  # J diag(1/b) Jᵀ
        lam = np.linalg.eigvalsh(np.where(np.isfinite(m), m, 0.0))[..., -1]
        return np.where(np.all(np.isfinite(jac), axis=(-2, -1)), 1.0 / lam, np.nan)


def workspace_grid(kinematics, spacing=0.002, singular_margin=1.0):
    """
    Return (points (N, 2) m, theta (N, 2) rad) covering the reachable workspace.

    Points of a Cartesian grid (``spacing`` m) that the checked inverse kinematics accepts
    (reach, joint limits, assembly) and whose smallest singularity measure is at least
    ``singular_margin`` × the geometry's threshold (1: outside the flagged zones).
    """
    g = kinematics.geometry
    reach = max(g.l1 + g.l2, g.l4 + g.l3)
    xs = np.arange(-reach, g.l0 + reach + spacing, spacing)
    ys = np.arange(spacing, reach + spacing, spacing)
    pts = np.stack(np.meshgrid(xs, ys, indexing='ij'), axis=-1).reshape(-1, 2)
    theta = kinematics.inverse(pts)
    ok = np.all(np.isfinite(theta), axis=-1)
    pts, theta = pts[ok], theta[ok]
    theta = np.pi - np.mod(np.pi - theta, 2.0 * np.pi)
    ok = kinematics.within_limits(theta)
    back = kinematics.forward(theta)
    ok &= np.all(np.isfinite(back), axis=-1) & (np.hypot(*(back - pts).T) < 1e-9)
    measures = kinematics.singularity_measures(theta)
    ok &= np.min(measures, axis=-1) >= singular_margin * g.singularity_threshold
    return pts[ok], theta[ok]


def wall_device_damping(kinematics, joint_damping, normal, offset, depth=0.005,
                        spacing=0.001):
    """
    Return (b_min N·s/m, theta_at rad) along a wall's normal over where it can be touched.

    The region is the band offset − depth ≤ n·p ≤ offset (the wall's line and ``depth`` m
    behind it) inside the reachable non-singular workspace (:func:`workspace_grid`). Returns
    ``(inf, None)`` if the wall lies outside the workspace (it can never be touched).
    """
    n = _unit_direction(normal)
    offset = _finite(offset, 'offset')
    depth = _finite(depth, 'depth', 0.0)
    pts, theta = workspace_grid(kinematics, spacing)
    s = pts @ n
    band = (s <= offset) & (s >= offset - max(depth, spacing))
    if not np.any(band):
        return math.inf, None
    b = device_damping(kinematics, theta[band], joint_damping, n)
    i = int(np.argmin(b))
    return float(b[i]), theta[band][i]


# ---------------------------------------------------------------------- linear 1-DOF model
def _spectral_radius(mass, b, k, bv, t, delay):
    if b > 0.0:
        a = b / mass
        e = math.exp(-a * t)
        phi12 = (1.0 - e) / a
        gam2 = (1.0 - e) / b
        gam1 = (t - phi12) / b
    else:
        e, phi12 = 1.0, t
        gam2 = t / mass
        gam1 = 0.5 * t * t / mass
    # state: x_k, xd_k, x_{k-1}, ..., x_{k-delay-1}
    n = 3 + delay
    a_cl = np.zeros((n, n))
    a_cl[0, 0], a_cl[0, 1] = 1.0, phi12
    a_cl[1, 1] = e
    # u_k = -K x_{k-d} - B (x_{k-d} - x_{k-d-1}) / T
    cx = {delay: -k - bv / t, delay + 1: bv / t}
    for lag, c in cx.items():
        col = 0 if lag == 0 else 1 + lag
        a_cl[0, col] += gam1 * c
        a_cl[1, col] += gam2 * c
    a_cl[2, 0] = 1.0
    for i in range(3, n):
        a_cl[i, i - 1] = 1.0
    return float(np.max(np.abs(np.linalg.eigvals(a_cl))))


def linear_stability_limit(mass, physical_damping, virtual_damping, sample_time,
                           delay_samples=0, k_max=1e7):
    """
    Return the largest stable K (N/m) of the linear sampled 1-DOF wall.

    Model: m·ẍ + b·ẋ = u, u held over each period T (zero-order hold),
    u_k = −K·x_{k−d} − B·(x_{k−d} − x_{k−d−1})/T (backward-difference damper, d samples of
    computation delay), the wall always in contact. Exact discretisation; the limit is where
    the spectral radius of the closed loop reaches 1 (bisection on K in log space). 0 if no
    K > 0 is stable (e.g. b = B = 0); ``k_max`` if everything below it is stable.
    """
    m = _finite(mass, 'mass', 0.0, strict=True)
    b = _finite(physical_damping, 'physical_damping', 0.0)
    bv = _finite(virtual_damping, 'virtual_damping')
    t = _finite(sample_time, 'sample_time', 0.0, strict=True)
    d = int(delay_samples)

    def stable(k):
        return _spectral_radius(m, b, k, bv, t, d) < 1.0 - 1e-12

    lo = 1e-6
    if not stable(lo):
        return 0.0
    if stable(k_max):
        return float(k_max)
    hi = k_max
    for _ in range(80):
        mid = math.sqrt(lo * hi)
        if stable(mid):
            lo = mid
        else:
            hi = mid
        if hi / lo < 1.0 + 1e-6:
            break
    return lo


# ---------------------------------------------------------------------- wall experiment
@dataclass
class WallExperiment:
    """
    How a wall contact is simulated by :func:`run_wall_contact`.

    Geometry: the wall's unit ``normal`` (into free space) and ``contact_point`` (m, a point
    of its surface, inside the workspace). Start: the end-effector ``approach_distance`` (m)
    outside the wall, moving into it at ``approach_speed`` (m/s), at rest by default. Load: a
    constant external force ``push_force`` (N) into the wall (the simulated hand). ``duration``
    (s) of the run, split after the first contact into consecutive windows of ``window`` s.

    Sensing: ``quantize`` positions to the encoder resolution (``rig.ENCODER_RESOLUTION``);
    ``velocity`` 'difference' (backward difference of the sampled positions, Colgate's model),
    'filtered' (that difference through the first-order low-pass of cutoff
    ``velocity_cutoff_hz``, ``fivebar_dynamics.sensing.VelocityFilter``, the law the DAQ and
    fake-hardware nodes publish) or 'plant' (the true joint velocity); ``delay_samples``
    periods between the sample a torque is computed from and the period it is held over.
    Colgate's model is 'difference' with delay 0; the ROS graph on fake_hardware_node is
    'filtered' (20 Hz) with delay 1: the I/O cycle reads, publishes, and writes the newest
    command, which answers the previous sample (:meth:`WallExperiment.node`).

    Criteria (all must hold for "stable"), on the peak-to-peak penetration A of each window:

    * the plant did not diverge and the device stayed in the workspace;
    * no sustained oscillation: the last window's A is at most ``amplitude_floor`` (m; a few
      encoder counts of dither are not an oscillation), or it is at most ``decay_ratio`` × the
      previous window's A and below the first window's A (an oscillation that is still
      dying away is not sustained; a light-damped contact may take seconds to settle);
    * it settles on the wall: the last window's mean penetration is in (0, 2·F/K] (dry
      friction lets it stop a little short or long of F/K, but not off the wall or pinned
      deep inside against a stop);
    * energy does not grow: H = kinetic + ½·K·δ² − F_ext·p (δ = max(0, penetration); a
      passive contact can only lose it) has a last-window maximum no higher than its
      first-window maximum plus ``energy_tolerance`` × the static spring energy F²/(2K).
    """

    normal: Tuple[float, float] = (0.0, 1.0)
    contact_point: Tuple[float, float] = (0.04, 0.12)
    approach_distance: float = 0.001
    approach_speed: float = 0.0
    push_force: float = 0.3
    duration: float = 3.0
    window: float = 0.25
    quantize: bool = True
    velocity: str = 'difference'
    velocity_cutoff_hz: float = 20.0
    delay_samples: int = 0
    decay_ratio: float = 0.9
    amplitude_floor: float = 2e-5
    energy_tolerance: float = 0.1

    @classmethod
    def node(cls, **changes):
        """
        Return the experiment as the ROS graph on fake_hardware_node sees it.

        Quantised encoders, the DAQ's 20 Hz filtered finite-difference velocity and one
        period of delay (see the class docstring); ``changes`` override fields.
        """
        values = dict(velocity='filtered', velocity_cutoff_hz=20.0, delay_samples=1)
        values.update(changes)
        return cls(**values)


@dataclass
class ContactResult:
    """
    Outcome of one :func:`run_wall_contact`.

    ``stable`` and ``reason`` (why not, '' when stable); ``stiffness`` (N/m), ``damping``
    (N·s/m), ``rate_hz``; ``amplitudes`` (m, peak-to-peak penetration of each window after
    the first contact), ``first_amplitude``, ``previous_amplitude`` and ``last_amplitude``
    (m, of the first, second-to-last and last windows); ``steady_penetration`` (m, mean
    over the last window) and ``expected_penetration`` (m, F/K); ``energy_first`` and
    ``energy_last`` (J, window maxima of H); ``max_penetration`` (m); ``saturated_fraction``
    (share of samples where the torque limit scaled the force); ``time``, ``penetration`` and
    ``energy`` (arrays, one per control sample).
    """

    stable: bool
    reason: str
    stiffness: float
    damping: float
    rate_hz: float
    first_amplitude: float = math.nan
    previous_amplitude: float = math.nan
    last_amplitude: float = math.nan
    steady_penetration: float = math.nan
    expected_penetration: float = math.nan
    energy_first: float = math.nan
    energy_last: float = math.nan
    max_penetration: float = math.nan
    saturated_fraction: float = math.nan
    amplitudes: np.ndarray = field(default_factory=lambda: np.zeros(0), repr=False)
    time: np.ndarray = field(default_factory=lambda: np.zeros(0), repr=False)
    penetration: np.ndarray = field(default_factory=lambda: np.zeros(0), repr=False)
    energy: np.ndarray = field(default_factory=lambda: np.zeros(0), repr=False)


def _start_state(kinematics, experiment):
    n = _unit_direction(experiment.normal)
    start = np.asarray(experiment.contact_point, dtype=float) + experiment.approach_distance * n
    ik = kinematics.solve_inverse(start)
    if not ik.ok:
        raise ValueError(f'experiment start point {start.tolist()} is not reachable: '
                         f'{ik.reason}')
    q = np.array(ik.motor_angles)
    v = -experiment.approach_speed * n
    qd = np.linalg.solve(ik.jacobian, v) if experiment.approach_speed else np.zeros(2)
    return n, q, qd


def run_wall_contact(plant, rate_hz, stiffness, damping, experiment=None, controller=None):
    """
    Simulate one wall contact on ``plant`` and judge its stability (:class:`ContactResult`).

    ``plant``: a :class:`fivebar_dynamics.plant.FiveBarPlant`-like object (``reset(q, qd)``,
    ``set_torque``, ``set_external_force``, ``advance``, ``state``, ``kinematics``, and
    ``kinetic_energy()`` or ``energy()``); it is reset. The wall (``VirtualWall`` through the
    :class:`~fivebar_controller.force.ForceController`, default one on the plant's
    kinematics) is rendered every 1/rate_hz s from the sampled state and the torque is held
    over the plant substeps in between (zero-order hold).
    """
    exp = experiment if experiment is not None else WallExperiment()
    rate = _finite(rate_hz, 'rate_hz', 0.0, strict=True)
    k = _finite(stiffness, 'stiffness', 0.0)
    bv = _finite(damping, 'damping', 0.0)
    if exp.velocity not in ('difference', 'filtered', 'plant'):
        raise ValueError("velocity must be 'difference', 'filtered' or 'plant', got "
                         f'{exp.velocity!r}')
    velocity_filter = VelocityFilter(exp.velocity_cutoff_hz)  # (checks the cutoff)
    kin = plant.kinematics
    ctrl = controller if controller is not None else ForceController(kin)
    n, q0, qd0 = _start_state(kin, exp)
    offset = float(np.dot(n, exp.contact_point))
    wall = VirtualWall(tuple(n), offset, k, bv)
    plant.reset(q0, qd0)
    push = exp.push_force
    fext = -push * n
    plant.set_external_force(float(fext[0]), float(fext[1]))
    period = 1.0 / rate
    steps = int(round(exp.duration * rate))
    res = rig.ENCODER_RESOLUTION
    energy_fn = getattr(plant, 'kinetic_energy', None) or plant.energy
    delay = max(0, int(exp.delay_samples))
    queue = [np.zeros(2)] * delay
    times = np.empty(steps)
    depth = np.empty(steps)
    energy = np.empty(steps)
    saturated = 0
    q_prev = None
    reason = ''
    done = steps
    for i in range(steps):
        st = plant.state
        q_true = st.q
        q_meas = (np.array([quantize(float(v), res) for v in q_true]) if exp.quantize
                  else q_true)
        if exp.velocity == 'plant':
            qd_meas = st.qd
        elif exp.velocity == 'filtered':
            qd_meas = velocity_filter.update(q_meas, period)
        else:
            qd_meas = np.zeros(2) if q_prev is None else (q_meas - q_prev) * rate
        q_prev = q_meas
        sample, why = ctrl.sample(q_meas, qd_meas)
        if sample is None:
            reason, done = f'left the workspace: {why}', i
            break
        fx, fy, _ = wall.render(sample.position[0], sample.position[1], sample.velocity[0],
                                sample.velocity[1])
        out = ctrl.torques(q_meas, (fx, fy), sample=sample)
        saturated += out.limit_scale < 1.0
        queue.append(out.torque)
        plant.set_torque(queue.pop(0))
        x, y = kin.point(float(q_true[0]), float(q_true[1]))[:2]
        p_true = (x - exp.contact_point[0], y - exp.contact_point[1])
        delta = offset - (n[0] * x + n[1] * y)
        times[i] = st.t
        depth[i] = delta
        energy[i] = (energy_fn() + 0.5 * k * max(delta, 0.0) ** 2
                     - (fext[0] * p_true[0] + fext[1] * p_true[1]))
        try:
            plant.advance(period)
        except Exception as error:  # noqa: BLE001  PlantError or numerical failure
            reason, done = f'the simulation diverged: {error}', i + 1
            break
    times, depth, energy = times[:done], depth[:done], energy[:done]
    result = ContactResult(False, reason, k, bv, rate, time=times, penetration=depth,
                           energy=energy, expected_penetration=push / k if k > 0 else math.inf,
                           saturated_fraction=saturated / max(done, 1))
    if reason:
        return result
    return _judge(result, exp)


def _judge(result, exp):
    depth, energy, times = result.penetration, result.energy, result.time
    contact = np.flatnonzero(depth > 0.0)
    if contact.size == 0:
        result.reason = 'never touched the wall'
        return result
    t0 = times[contact[0]]
    w = float(exp.window)
    count = int(math.floor((times[-1] - t0) / w + 1e-9))
    if count < 3:
        result.reason = 'run too short: fewer than three windows after the first contact'
        return result
    edges = t0 + w * np.arange(count + 1)
    index = np.searchsorted(times, edges)
    amps = np.array([np.ptp(depth[i:j]) if j > i else 0.0
                     for i, j in zip(index[:-1], index[1:])])
    first = slice(index[0], index[1])
    last = slice(index[-2], index[-1])
    result.amplitudes = amps
    result.first_amplitude = float(amps[0])
    result.previous_amplitude = float(amps[-2])
    result.last_amplitude = float(amps[-1])
    result.steady_penetration = float(np.mean(depth[last]))
    result.energy_first = float(np.max(energy[first]))
    result.energy_last = float(np.max(energy[last]))
    result.max_penetration = float(np.max(depth))
    k = result.stiffness
    scale = exp.push_force ** 2 / (2.0 * k) if k > 0.0 else 0.0
    reasons = []
    a_last, a_prev, a_first = amps[-1], amps[-2], amps[0]
    dying = a_last <= exp.decay_ratio * a_prev and a_last < a_first
    if a_last > exp.amplitude_floor and not dying:
        bounce = ' with loss of contact' if not np.all(depth[last] > 0.0) else ''
        reasons.append(f'sustained oscillation{bounce}: {a_last * 1e3:.3g} mm peak-to-peak in '
                       f'the last {w:g} s vs {a_prev * 1e3:.3g} mm before and '
                       f'{a_first * 1e3:.3g} mm after contact')
    rest = result.steady_penetration
    if not 0.0 < rest <= 2.0 * result.expected_penetration:
        reasons.append(f'did not settle on the wall: mean penetration {rest * 1e3:.3g} mm at '
                       f'the end, F/K = {result.expected_penetration * 1e3:.3g} mm')
    if result.energy_last > result.energy_first + exp.energy_tolerance * scale:
        reasons.append(f'energy grew: {result.energy_last:.3g} J at the end vs '
                       f'{result.energy_first:.3g} J after contact')
    result.reason = '; '.join(reasons)
    result.stable = not reasons
    return result


@dataclass
class StiffnessSearch:
    """
    Result of :func:`find_max_stable_stiffness`.

    ``max_stable`` (N/m, the largest K found stable; 0 if even ``k_min`` is not), ``min_unstable``
    (N/m, the smallest K found unstable; inf if none up to ``k_max``), ``rate_hz``, ``damping``
    (N·s/m), ``runs``: list of (K, stable, reason) in the order tried, ``last_unstable``: the
    :class:`ContactResult` at ``min_unstable`` (None if none).
    """

    max_stable: float
    min_unstable: float
    rate_hz: float
    damping: float
    runs: list
    last_unstable: Optional[ContactResult] = None


def find_max_stable_stiffness(plant_factory, rate_hz, damping, experiment=None, k_min=1.0,
                              k_max=1e5, scan_factor=2.0, rel_tol=0.03, controller=None):
    """
    Find the largest wall stiffness (N/m) that stays stable at ``rate_hz`` with ``damping``.

    ``plant_factory()`` returns a fresh plant (see :func:`run_wall_contact`). A geometric scan
    from ``k_min`` upward by ``scan_factor`` finds the first unstable K (stability need not be
    monotone in K with dry friction, so the scan does not jump over islands coarser than its
    step); then bisection in log space between the last stable and the first unstable K until
    their ratio is below 1 + ``rel_tol``. Returns a :class:`StiffnessSearch`.
    """
    exp = experiment if experiment is not None else WallExperiment()
    runs = []

    def trial(k):
        result = run_wall_contact(plant_factory(), rate_hz, k, damping, exp, controller)
        runs.append((k, result.stable, result.reason))
        return result

    lo, hi, bad = 0.0, math.inf, None
    k = float(k_min)
    while k <= k_max * (1.0 + 1e-12):
        result = trial(k)
        if not result.stable:
            hi, bad = k, result
            break
        lo = k
        k *= scan_factor
    if lo > 0.0 and math.isfinite(hi):
        while hi / lo > 1.0 + rel_tol:
            mid = math.sqrt(lo * hi)
            result = trial(mid)
            if result.stable:
                lo = mid
            else:
                hi, bad = mid, result
    return StiffnessSearch(lo, hi, float(rate_hz), float(damping), runs, bad)
