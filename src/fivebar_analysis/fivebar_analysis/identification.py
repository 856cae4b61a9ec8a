"""
System identification of the five-bar from a recorded session (offline, no rclpy).

:func:`identify` takes a :class:`Recording` (times, motor angles and the applied torques, as
/joint_states carries them) and

1. puts it on a uniform time grid, low-passes positions and torques with the same zero-phase
   Butterworth filter (``filtfilt``, above the excitation band) and differentiates the
   positions twice (five-point central differences, accurate to 0.5 % at 20 Hz and 200 Hz);
2. builds the regressor of :mod:`fivebar_dynamics.regressor` (τ = Y(q, q̇, q̈) θ, 9 base
   parameters flat, 11 standing up), its Coulomb columns through the same filter (sign(q̇) is a
   step), and drops the rows of a joint slower than ``stick_velocity`` (stick: friction is
   anything up to breakaway), samples near a saturated one, and postures in the stops or the
   elbow guard;
3. finds how many samples after its stamp a recorded effort acts (the zero-order hold, I/O
   delay) as the candidate shift with the smallest residual;
4. solves weighted least squares (each joint's rows weighted by its residual spread), with the
   standard deviations from the covariance inflated by the residual's correlation time, and the
   condition number of the column-scaled weighted regressor;
5. maps the base parameters back to a physically consistent ``plant.*`` set
   (:func:`physical_parameters`: the nominal values moved least, matching the identified base
   parameters, inside the PLANT_SPEC ranges);
6. validates on the held-out end of the session by simulating FiveBarPlant with those
   parameters and the recorded torques (:func:`validate`: free run and short-horizon
   prediction, VAF and RMS per joint).

It refuses (IdentificationError, one line) a session too short, too weak (too few moving rows;
regressor rank or condition number) or saturated most of the time. :func:`simulate_session`
makes an excitation session on the plant (tests, documentation).

The file format: :func:`write_identified` writes a ROS parameter file that fake_hardware_node
loads (``/**: ros__parameters: plant.<name>: value``, the names of
``fivebar_dynamics.params.PLANT_SPEC``), :func:`load_identified` reads one back into
``PlantParams`` (what the gain tuning starts from).
"""

from dataclasses import dataclass, field
import math
from pathlib import Path
from typing import Optional

from fivebar_dynamics.params import PLANT_SPEC
from fivebar_dynamics.plant import PlantParams
from fivebar_kinematics import rig
import numpy as np
import yaml

#: The key prefix of the plant parameters in a params file.
PREFIX = 'plant.'


class IdentificationError(ValueError):
    """A session that cannot be identified, or a bad parameter file; one line, the reason."""


def _plain(value):
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return float(value)  # every plant parameter is a double (an int would be refused by ROS)


def plant_param_dict(params: PlantParams):
    """Return ``{'plant.<name>': value}`` for every PLANT_SPEC parameter of ``params``."""
    values = params.to_dict()
    return {PREFIX + p.name: _plain(values[p.name]) for p in PLANT_SPEC}


def write_identified(path, params: PlantParams, header_lines=(), extra=None):
    """
    Write ``params`` as a fake_hardware_node parameter file at ``path`` (returns the Path).

    ``header_lines`` become ``#`` comments on top; ``extra`` (a dict, optional) is appended as a
    commented YAML block (ROS reads only ``/**``; a second top-level key would be a node name
    without parameters to it).
    """
    path = Path(path)
    doc = {'/**': {'ros__parameters': plant_param_dict(params)}}
    text = ''.join(f'# {line}\n' for line in header_lines)
    text += yaml.safe_dump(doc, sort_keys=False, allow_unicode=True, width=99,
                           default_flow_style=None)
    if extra:
        block = yaml.safe_dump({'identification': extra}, sort_keys=False, allow_unicode=True,
                               width=95, default_flow_style=None)
        text += ''.join(f'# {line}\n' for line in block.splitlines())
    path.write_text(text, encoding='utf-8')
    return path


def load_identified(path) -> PlantParams:
    """
    Return the PlantParams of a params file written by ``identify`` (or any ``plant.*`` file).

    Reads the ``plant.*`` keys under ``/**`` (or any node name) ``ros__parameters``; keys not
    given keep their defaults. IdentificationError (one line) for a missing or malformed file,
    an unknown ``plant.*`` name or a value outside its range.
    """
    path = Path(path)
    try:
        doc = yaml.safe_load(path.read_text(encoding='utf-8'))
    except OSError as exc:
        raise IdentificationError(f'{path}: cannot read ({exc.strerror or exc})') from None
    except yaml.YAMLError as exc:
        raise IdentificationError(f'{path}: not YAML ({" ".join(str(exc).split())})') from None
    if not isinstance(doc, dict):
        raise IdentificationError(f'{path}: not a ROS parameter file (no mapping)')
    values = {}
    for node, body in doc.items():
        if not isinstance(body, dict) or not isinstance(body.get('ros__parameters'), dict):
            continue
        for key, value in body['ros__parameters'].items():
            if isinstance(key, str) and key.startswith(PREFIX):
                values[key[len(PREFIX):]] = value
    if not values:
        raise IdentificationError(f'{path}: no plant.* parameters under ros__parameters')
    for name, value in values.items():
        if isinstance(value, list):
            values[name] = tuple(value)
    try:
        return PlantParams.from_dict(values)
    except (TypeError, ValueError) as exc:
        raise IdentificationError(f'{path}: {exc}') from None


# =========================================================================== sessions
#: The posture the synthetic sessions excite about (rad), that of ``excite``: (130°, 50°).
CENTER = (math.radians(130.0), math.radians(50.0))


@dataclass
class Recording:
    """
    What identification needs of a session: time (N,) s, positions and applied torques (N, 2).

    ``velocity`` (N, 2) rad/s is optional (what /joint_states carries; not used by the fit,
    which differentiates the positions itself); ``q_true`` the plant's exact angles when the
    recording is simulated.
    """

    t: np.ndarray
    q: np.ndarray
    effort: np.ndarray
    velocity: Optional[np.ndarray] = None
    q_true: Optional[np.ndarray] = None

    @property
    def duration(self):
        """Return the recorded time span (s)."""
        return float(self.t[-1] - self.t[0]) if self.t.size > 1 else 0.0


def multisine(t, peak, f_min=0.5, f_max=20.0, lines=24, seed=0, joint=0):
    """
    Return a multisine at times ``t`` (N,), peak about ``peak``, random phases (seeded).

    ``lines`` log-spaced lines of equal amplitude from ``f_min`` to ``f_max`` Hz; joint 1 takes
    the even, joint 2 the odd lines of a 2·lines grid, so the two inputs are uncorrelated.
    """
    rng = np.random.default_rng(seed + 1000 * joint)
    grid = np.geomspace(f_min, f_max, 2 * lines)
    freqs = grid[joint % 2::2]
    phases = rng.uniform(0.0, 2.0 * math.pi, freqs.size)

    def at(times):
        arg = 2.0 * math.pi * freqs[None, :] * np.asarray(times, dtype=float)[:, None]
        return np.sin(arg + phases[None, :]).sum(axis=1)

    return at(t) * (peak / np.abs(at(np.linspace(0.0, 1.0 / f_min, 4000))).max())


def simulate_session(params=None, geometry=None, duration=40.0, rate_hz=200.0, peak=0.04,
                     f_min=0.5, f_max=20.0, kp=0.1, kd=1.5e-3, center=CENTER,
                     torque_limit=rig.TORQUE_LIMIT, quantize=True, encoder_noise=0.0,
                     seed=0, gravity_feedforward=True, lines=24):
    """
    Simulate an excitation session on FiveBarPlant; return a :class:`Recording`.

    The DAQ's timing: at each sample the encoders are read (whole counts with ``quantize``,
    plus Gaussian ``encoder_noise`` rad), the torque = multisine + a weak PD about ``center``
    (``kp`` N·m/rad, ``kd`` N·m·s/rad on the filtered velocity; plus the nominal gravity torque
    at the centre when the plant has gravity and ``gravity_feedforward``), clamped to
    ``torque_limit``, drives the plant until the next sample; the recorded effort of the sample
    is that applied torque (a torque-mode amplifier). ``params.torque_noise`` adds the plant's
    own disturbance torque.
    """
    from fivebar_dynamics.plant import FiveBarPlant
    from fivebar_dynamics.sensing import quantize as to_counts, VelocityFilter

    plant = FiveBarPlant(params or PlantParams(), geometry, seed=seed)
    n = int(round(duration * rate_hz))
    dt = 1.0 / rate_hz
    t = np.arange(n) * dt
    ramp = np.clip(t / 1.0, 0.0, 1.0) * np.clip((t[-1] - t) / 1.0, 0.0, 1.0)
    excite = np.stack([multisine(t, peak, f_min, f_max, lines, seed, j) for j in (0, 1)], 1)
    excite *= ramp[:, None]
    center = np.asarray(center, dtype=float)
    hold = plant.gravity_torque(center) if gravity_feedforward else np.zeros(2)
    plant.reset(center)
    rng = np.random.default_rng(seed + 7)
    vf = VelocityFilter(20.0)
    res = rig.ENCODER_RESOLUTION
    q_rec = np.empty((n, 2))
    q_true = np.empty((n, 2))
    v_rec = np.empty((n, 2))
    tau = np.empty((n, 2))
    for k in range(n):
        qt = plant.state.q
        q = qt + (rng.normal(0.0, encoder_noise, 2) if encoder_noise else 0.0)
        if quantize:
            q = np.array([to_counts(q[0], res), to_counts(q[1], res)])
        v = vf.update(q, dt)
        u = excite[k] + hold + kp * (center - q) - kd * v
        u = np.clip(u, -torque_limit, torque_limit)
        plant.set_torque(u)
        plant.advance(dt)
        q_rec[k], q_true[k], v_rec[k], tau[k] = q, qt, v, u
    return Recording(t, q_rec, tau, v_rec, q_true)


# =========================================================================== the fit
@dataclass
class Options:
    """
    Settings of :func:`identify` (defaults suit the rig at 200 Hz to 1 kHz).

    ``cutoff_hz``: zero-phase Butterworth low-pass (order ``order``) of positions and torques
    before differentiation (above the excitation band); ``stick_velocity`` (rad/s): a joint's
    row is dropped while |q̇| is below it (stick: the friction is then anything up to the
    breakaway value), and the rows within ``stick_span`` / ``cutoff_hz`` s of such a row;
    ``saturation``: a row is dropped while |effort| >= this fraction of
    ``torque_limit`` (N·m); ``holdout``: the last fraction of the session is kept out of the
    fit for validation; ``shifts``: candidates for how many samples after its stamp a recorded
    effort acts (0.5: a zero-order hold from the sample on, as the DAQ applies it; 1.5 with one
    period of I/O delay), the one with the smallest residual is taken and, with ``refine``,
    refined in steps of 0.05 sample; ``min_duration`` (s),
    ``min_rows`` (per parameter), ``max_condition`` (of the column-scaled weighted regressor)
    and ``max_saturated`` (fraction of samples) are the refusal limits; ``horizon`` (s) the
    short-horizon prediction of the validation, ``free_run`` (s) the longest free run.
    """

    cutoff_hz: float = 30.0
    order: int = 4
    stick_velocity: float = 0.05
    torque_limit: float = rig.TORQUE_LIMIT
    saturation: float = 0.98
    holdout: float = 0.25
    shifts: tuple = (-1.0, -0.5, 0.0, 0.5, 1.0, 1.5, 2.0)
    refine: bool = True
    stick_span: float = 1.0
    min_duration: float = 10.0
    min_rows: int = 100
    max_condition: float = 100.0
    max_saturated: float = 0.5
    horizon: float = 0.1
    free_run: float = 10.0
    joint_margin: float = 0.05


@dataclass
class Result:
    """What :func:`identify` found: base parameters, their spread, the model, validation."""

    names: tuple
    theta: np.ndarray
    std: np.ndarray
    nominal: np.ndarray
    condition: float
    rank: int
    rows: int
    samples: int
    shift: float
    residual_rms: np.ndarray
    params: PlantParams
    nominal_params: PlantParams
    validation: dict = field(default_factory=dict)
    mapping: dict = field(default_factory=dict)
    notes: list = field(default_factory=list)
    rate_hz: float = 0.0
    duration: float = 0.0

    def base(self):
        """Return {name: (identified, std, nominal)}."""
        return {n: (float(v), float(s), float(m))
                for n, v, s, m in zip(self.names, self.theta, self.std, self.nominal)}

    def summary(self):
        """Return a plain dict of the figures (for the params file's comment block)."""
        return {
            'base_parameters': {n: [v, s] for n, (v, s, _) in self.base().items()},
            'condition_number': float(self.condition),
            'rows_used': int(self.rows), 'samples': int(self.samples),
            'rate_hz': float(self.rate_hz), 'duration_s': float(self.duration),
            'effort_shift_samples': float(self.shift),
            'residual_rms_nm': [float(v) for v in self.residual_rms],
            'validation': self.validation,
            'not_identifiable': NOT_IDENTIFIABLE_FLAT if 'G1' not in self.names
            else NOT_IDENTIFIABLE_GRAVITY,
        }


#: What a session cannot tell apart (the physical values in the file are the nominal ones moved
#: as little as possible to match the base parameters).
NOT_IDENTIFIABLE_FLAT = (
    'flat rig: only K1 = I1 + m1 c1^2 + Jr1 + (m2 + me) l1^2 (+ link-3 share), K2, K3, K4, S2 '
    'and friction are identified; single masses, centres of mass, link vs rotor inertia, '
    'link 1 and 4 first moments (S1, S4), and the end-effector mass vs link 3 are not; '
    'static friction and the stick band are not fitted (scaled with the Coulomb value)')
NOT_IDENTIFIABLE_GRAVITY = (
    'standing rig: as flat, but the first moments G1 = S1 + (m2 + me) l1 and G4 = S4 + m3 l4 '
    'are identified too; single masses, link vs rotor inertia and the end-effector mass vs '
    'link 3 are not; static friction and the stick band are not fitted')


def _refuse(message):
    raise IdentificationError(message)


def _uniform(rec: Recording):
    """Return (t, q, effort) on a uniform time grid (linear interpolation where needed)."""
    t = np.asarray(rec.t, dtype=float)
    q = np.asarray(rec.q, dtype=float)
    effort = np.asarray(rec.effort, dtype=float)
    good = np.all(np.isfinite(q), axis=1) & np.all(np.isfinite(effort), axis=1) & \
        np.isfinite(t)
    t, q, effort = t[good], q[good], effort[good]
    if t.size < 3:
        _refuse(f'session too short: {t.size} usable joint-state samples')
    order = np.argsort(t, kind='stable')
    t, q, effort = t[order], q[order], effort[order]
    keep = np.concatenate(([True], np.diff(t) > 0.0))
    t, q, effort = t[keep], q[keep], effort[keep]
    steps = np.diff(t)
    dt = float(np.median(steps))
    if not dt > 0.0:
        _refuse('session has no time base (every stamp equal)')
    if np.max(np.abs(steps - dt)) <= 0.05 * dt:
        return t - t[0], q, effort, dt
    grid = np.arange(t[0], t[-1], dt)
    qi = np.stack([np.interp(grid, t, q[:, j]) for j in range(2)], 1)
    ei = np.stack([np.interp(grid, t, effort[:, j]) for j in range(2)], 1)
    return grid - grid[0], qi, ei, dt


def _lowpass(x, dt, cutoff, order):
    from scipy.signal import butter, filtfilt

    nyq = 0.5 / dt
    wn = min(cutoff / nyq, 0.95)
    b, a = butter(order, wn)
    return filtfilt(b, a, x, axis=0, padtype='odd', padlen=min(3 * max(len(a), len(b)) * 10,
                                                               x.shape[0] - 1))


def _shifted(x, shift):
    """Return x delayed by ``shift`` samples (linear interpolation, edges held)."""
    if shift == 0.0:
        return x
    idx = np.arange(x.shape[0], dtype=float) - shift
    return np.stack([np.interp(idx, np.arange(x.shape[0]), x[:, j]) for j in range(2)], 1)


def _stencil(x, dt, second):
    """Five-point central difference (first or second derivative), 4th order; edges 2nd."""
    out = np.gradient(np.gradient(x, dt, axis=0), dt, axis=0) if second else \
        np.gradient(x, dt, axis=0)
    if x.shape[0] >= 5:
        a, b, c, d, e = x[:-4], x[1:-3], x[2:-2], x[3:-1], x[4:]
        if second:
            out[2:-2] = (-a + 16.0 * b - 30.0 * c + 16.0 * d - e) / (12.0 * dt * dt)
        else:
            out[2:-2] = (a - 8.0 * b + 8.0 * d - e) / (12.0 * dt)
    return out


def _derivatives(q, dt, cutoff, order):
    """Return the filtered q and its first and second derivatives (zero phase)."""
    qf = _lowpass(q, dt, cutoff, order)
    return qf, _stencil(qf, dt, False), _stencil(qf, dt, True)


def _in_range(reg, q, margin, params):
    """Return a mask of the samples clear of the joint stops and the elbow guard."""
    g = reg.geometry
    ok = ((q[:, 0] > g.theta1_min + margin) & (q[:, 0] < g.theta1_max - margin)
          & (q[:, 1] > g.theta2_min + margin) & (q[:, 1] < g.theta2_max - margin))
    ax = g.l1 * np.cos(q[:, 0])
    ay = g.l1 * np.sin(q[:, 0])
    bx = g.l0 + g.l4 * np.cos(q[:, 1])
    by = g.l4 * np.sin(q[:, 1])
    d = np.hypot(bx - ax, by - ay)
    ok &= (d > abs(g.l2 - g.l3) + params.elbow_clearance) & \
        (d < g.l2 + g.l3 - params.stretch_margin)
    return ok


def _correlation_time(r, most=200):
    """Return 1 + 2 Σ ρ_k of the series r (summed until ρ first drops below 0.05)."""
    r = np.asarray(r, dtype=float) - np.mean(r)
    if r.size < 4 or not np.any(r):
        return 1.0
    var = float(r @ r)
    total = 1.0
    for k in range(1, min(most, r.size - 1)):
        rho = float(r[:-k] @ r[k:]) / var
        if rho < 0.05:
            break
        total += 2.0 * rho
    return total


def _solve(a, b):
    sol, _, rank, sv = np.linalg.lstsq(a, b, rcond=None)
    return sol, rank


def identify(rec: Recording, nominal: Optional[PlantParams] = None, geometry=None,
             options: Optional[Options] = None, progress=None):
    """
    Identify the base parameters of a session and the plant parameters that match them.

    ``nominal``: the plant the session is compared with and whose non-identifiable values are
    kept as far as possible (default: PlantParams()); its ``gravity_direction`` says whether
    the rig stands up. ``progress``: a callable taking one line. Returns a :class:`Result`;
    raises IdentificationError (one line) for a session too short, too weak (rank or condition)
    or saturated most of the time.
    """
    from fivebar_dynamics.regressor import base_parameters, Regressor

    say = progress or (lambda line: None)
    opt = options or Options()
    nominal = nominal or PlantParams()
    reg = Regressor.for_plant(nominal, geometry)
    names = reg.names
    p = len(names)
    t, q, effort, dt = _uniform(rec)
    duration = float(t[-1]) if t.size else 0.0
    rate = 1.0 / dt
    say(f'session: {t.size} samples at {rate:.1f} Hz, {duration:.1f} s')
    if duration < opt.min_duration:
        _refuse(f'session too short: {duration:.1f} s < {opt.min_duration:g} s')
    limit = opt.saturation * opt.torque_limit
    saturated = np.abs(effort) >= limit
    sat_fraction = float(np.mean(np.any(saturated, axis=1)))
    if sat_fraction > opt.max_saturated:
        _refuse(f'session saturated most of the time: {100 * sat_fraction:.0f} % of the '
                f'samples at the torque limit ({opt.torque_limit:g} N·m)')
    cutoff = min(opt.cutoff_hz, 0.4 * rate)
    qf, qd, qdd = _derivatives(q, dt, cutoff, opt.order)
    n = t.size
    split = int(round(n * (1.0 - opt.holdout)))
    edge = int(math.ceil(3.0 / cutoff / dt)) + 2  # filter transients at both ends
    train = np.zeros(n, dtype=bool)
    train[edge:max(edge, split - edge)] = True
    clear = _in_range(reg, qf, opt.joint_margin, nominal)
    # samples a sample's neighbours saturate are dropped too (the filter spreads them)
    sat_any = np.convolve(np.any(saturated, axis=1).astype(float),
                          np.ones(2 * int(math.ceil(0.5 / cutoff / dt)) + 1), 'same') > 0
    # rows near a stick (or a reversal) are dropped over the filter's span too: there the
    # friction is not ±Coulomb, and the filtered torque carries that to the neighbours
    span = np.ones(2 * int(math.ceil(opt.stick_span / cutoff / dt)) + 1)
    moving = np.stack([np.convolve((np.abs(qd[:, j]) < opt.stick_velocity).astype(float),
                                   span, 'same') == 0 for j in range(2)], 1)
    use = (train & clear & ~sat_any)[:, None] & moving  # (n, 2) per joint row
    if int(use.sum()) < opt.min_rows * p:
        _refuse(f'session too weak: {int(use.sum())} usable rows (moving faster than '
                f'{opt.stick_velocity:g} rad/s, not saturated, clear of the stops) < '
                f'{opt.min_rows * p} needed')
    say(f'regressor: {int(use.sum())} rows of {2 * n} ({p} base parameters, '
        f'filter {cutoff:g} Hz)')
    idx = np.flatnonzero(use.any(axis=1))
    y = reg.stack(qf[idx], qd[idx], qdd[idx])  # (m, 2, p)
    rowmask = use[idx]
    # the Coulomb columns: sign(q̇) is a step, so it goes through the same filter as the
    # torque (parallel filtering), as the smooth columns effectively do
    signs = _lowpass(np.sign(qd), dt, cutoff, opt.order)[idx]
    for j in range(2):
        y[:, j, names.index(f'fc{j + 1}')] = signs[:, j]
    ys = y[rowmask]  # (rows, p)
    joint = np.nonzero(rowmask)[1]
    # the recorded effort through the same zero-phase filter, for each candidate delay
    # (a grid, then refined to 0.05 sample: a tenth of a sample off moves the viscous
    # friction by about 10 % at 200 Hz)
    tried = {}

    def fit(shift):
        shift = round(float(shift), 4)
        if shift not in tried:
            tau = _lowpass(_shifted(effort, shift), dt, cutoff, opt.order)[idx][rowmask]
            theta, rank = _solve(ys, tau)
            r = tau - ys @ theta
            tried[shift] = (float(r @ r), shift, tau, theta, rank)
        return tried[shift]

    best = min((fit(s) for s in opt.shifts), key=lambda item: item[0])
    step = 0.05
    if opt.refine and len(opt.shifts) > 1:
        for _ in range(40):
            around = min((fit(best[1] - step), fit(best[1] + step)), key=lambda item: item[0])
            if around[0] >= best[0]:
                break
            best = around
    _, shift, tau, theta0, rank = best
    # weighted least squares: each joint's rows weighted by 1 / its residual std
    r0 = tau - ys @ theta0
    sigma = np.array([np.std(r0[joint == j]) if np.any(joint == j) else 1.0
                      for j in range(2)])
    sigma = np.where(sigma > 0.0, sigma, 1.0)
    w = 1.0 / sigma[joint]
    a = ys * w[:, None]
    b = tau * w
    scale = np.linalg.norm(a, axis=0)
    scale = np.where(scale > 0.0, scale, 1.0)
    sv = np.linalg.svd(a / scale, compute_uv=False)
    rank = int(np.sum(sv > 1e-10 * sv[0]))
    condition = float(sv[0] / sv[-1]) if sv[-1] > 0 else math.inf
    if rank < p or condition > opt.max_condition:
        _refuse(f'session too weak (no excitation): regressor rank {rank} of {p}, condition '
                f'number {condition:.3g} > {opt.max_condition:g}')
    theta, _ = _solve(a, b)
    res = b - a @ theta
    dof = max(1, a.shape[0] - p)
    s2 = float(res @ res) / dof
    # the residuals of filtered signals are correlated over many samples: the covariance is
    # inflated by the integrated autocorrelation time of the residual (effective sample count)
    inflation = max(_correlation_time(res[joint == j]) for j in range(2) if np.any(joint == j))
    cov = s2 * inflation * np.linalg.inv(a.T @ a)
    std = np.sqrt(np.diag(cov))
    residual_rms = np.array([np.sqrt(np.mean((tau - ys @ theta)[joint == j] ** 2))
                             for j in range(2)])
    nom = base_parameters(nominal, reg.geometry, reg.has_gravity)
    nominal_theta = np.array([nom[k] for k in names])
    say(f'fit: condition number {condition:.1f}, effort shift {shift:+g} samples, '
        f'residual rms {residual_rms[0]:.2e} / {residual_rms[1]:.2e} N·m')
    params, mapping = physical_parameters(dict(zip(names, theta)), nominal, reg.geometry)
    result = Result(tuple(names), theta, std, nominal_theta, condition, rank, int(ys.shape[0]),
                    int(n), float(shift), residual_rms, params, nominal, mapping=mapping,
                    rate_hz=rate, duration=duration)
    if mapping.get('mismatch', 0.0) > 1e-3:
        result.notes.append(f'the plant parameters match the base parameters only to '
                            f'{100 * mapping["mismatch"]:.1f} % (the bounds of PLANT_SPEC)')
    say('validating on the held-out part ...')
    result.validation = validate(params, t, qf, qd, effort, shift, split + edge, opt,
                                 reg.geometry)
    return result


# =========================================================================== back to plant.*
_PHYSICAL = ('link_mass', 'link_com', 'link_inertia', 'rotor_inertia', 'end_effector_mass')


def physical_parameters(theta, nominal: PlantParams, geometry=None):
    """
    Return (PlantParams, info): the nominal plant moved least to match identified base values.

    ``theta`` maps base-parameter names to values. The inertial values (masses, centres of
    mass, inertias, rotor inertias, end-effector mass: 15 numbers) minimise the sum of squared
    relative changes from ``nominal`` subject to reproducing the identified inertial (and
    gravity) base parameters, inside the PLANT_SPEC ranges and with every centre of mass on its
    link (SLSQP). Friction is taken as identified (clipped to its range); static friction keeps
    the nominal ratio to the Coulomb value. ``info``: ``mismatch`` (largest relative miss of a
    base parameter), ``iterations``, ``success``.
    """
    from fivebar_dynamics.regressor import base_names, standard_to_base
    from fivebar_kinematics.geometry import FiveBarGeometry
    from scipy.optimize import minimize

    g = geometry if geometry is not None else FiveBarGeometry()
    gravity = 'G1' in theta
    names = base_names(gravity)
    inertial = [k for k in names if not k.startswith('f')]
    rows = [names.index(k) for k in inertial]
    target = np.array([theta[k] for k in inertial])
    pmat = standard_to_base(g, gravity)[rows]
    lengths = (g.l1, g.l2, g.l3, g.l4)
    x0 = np.array(list(nominal.link_mass) + list(nominal.link_com) + list(nominal.link_inertia)
                  + list(nominal.rotor_inertia) + [nominal.end_effector_mass])
    floor = np.array([1e-3] * 4 + [1e-2] * 4 + [1e-6] * 4 + [1e-6] * 2 + [1e-3])
    xs = np.maximum(np.abs(x0), floor)
    spec = {prm.name: prm for prm in PLANT_SPEC}
    bounds = ([(spec['link_mass'].min, spec['link_mass'].max)] * 4
              + [(0.0, float(length)) for length in lengths]
              + [(spec['link_inertia'].min, spec['link_inertia'].max)] * 4
              + [(spec['rotor_inertia'].min, spec['rotor_inertia'].max)] * 2
              + [(spec['end_effector_mass'].min, spec['end_effector_mass'].max)])
    nominal_base = pmat @ _standard(x0)
    tscale = np.maximum(np.abs(target), np.abs(nominal_base)) + 1e-12

    def base_of(z):
        return pmat @ _standard(z * xs)

    def objective(z):
        d = z - x0 / xs
        return float(d @ d)

    def gradient(z):
        return 2.0 * (z - x0 / xs)

    def constraint(z):
        return (base_of(z) - target) / tscale

    zb = [(lo / s, hi / s) for (lo, hi), s in zip(bounds, xs)]
    out = minimize(objective, x0 / xs, jac=gradient, method='SLSQP', bounds=zb,
                   constraints=[{'type': 'eq', 'fun': constraint}],
                   options={'maxiter': 500, 'ftol': 1e-12})
    z = np.clip(out.x, [b[0] for b in zb], [b[1] for b in zb])
    x = z * xs
    mismatch = float(np.max(np.abs(constraint(z)))) if target.size else 0.0
    values = nominal.to_dict()
    values['link_mass'] = tuple(x[0:4])
    values['link_com'] = tuple(x[4:8])
    values['link_inertia'] = tuple(x[8:12])
    values['rotor_inertia'] = tuple(x[12:14])
    values['end_effector_mass'] = float(x[14])
    fr = spec['viscous_friction']
    values['viscous_friction'] = tuple(float(np.clip(theta[f'fv{j}'], fr.min, fr.max))
                                       for j in (1, 2))
    fc = spec['coulomb_friction']
    coulomb = tuple(float(np.clip(theta[f'fc{j}'], fc.min, fc.max)) for j in (1, 2))
    values['coulomb_friction'] = coulomb
    static = []
    for j in range(2):
        ratio = (nominal.static_friction[j] / nominal.coulomb_friction[j]
                 if nominal.coulomb_friction[j] > 0.0 else 1.0)
        static.append(float(min(fc.max, max(coulomb[j], ratio * coulomb[j]))))
    values['static_friction'] = tuple(static)
    for name, value in list(values.items()):
        if isinstance(value, list):
            values[name] = tuple(value)
    params = PlantParams.from_dict(values)
    return params, {'mismatch': mismatch, 'iterations': int(out.nit),
                    'success': bool(out.success)}


def _standard(x):
    """Return the standard parameters (regressor.STANDARD_NAMES, friction 0) of x (15,)."""
    m, c, i, jr, me = x[0:4], x[4:8], x[8:12], x[12:14], x[14]
    out = []
    for k in range(4):
        out += [m[k], m[k] * c[k], i[k] + m[k] * c[k] * c[k]]
    return np.array(out + [jr[0], jr[1], me, 0.0, 0.0, 0.0, 0.0])


# =========================================================================== validation
def vaf(y, y_hat):
    """Return the variance accounted for, 100 (1 − var(y − ŷ) / var(y)) %, per column."""
    y = np.asarray(y, dtype=float)
    e = y - np.asarray(y_hat, dtype=float)
    var = np.var(y, axis=0)
    return 100.0 * (1.0 - np.var(e, axis=0) / np.where(var > 0.0, var, np.inf))


def _replay(plant, q0, v0, effort, k0, steps, shift, dt):
    """Simulate ``steps`` samples from sample k0 with the recorded effort; return q (steps, 2)."""
    from fivebar_dynamics.plant import MAX_TORQUE

    plant.reset(q0, v0)
    n = effort.shape[0]
    out = np.empty((steps, 2))
    base = np.arange(n, dtype=float)
    for i in range(steps):
        at = k0 + i + 0.5 - shift  # the effort that acted over [t_k, t_k+1]
        u = (np.interp(at, base, effort[:, 0]), np.interp(at, base, effort[:, 1]))
        plant.set_torque(np.clip(u, -MAX_TORQUE, MAX_TORQUE))
        plant.advance(dt)
        out[i] = plant.state.q
    return out


def validate(params, t, qf, qd, effort, shift, start, opt, geometry=None):
    """
    Simulate ``params`` with the recorded torques over the held-out samples from ``start``.

    Free run (from the measured state at ``start``, at most ``opt.free_run`` s) and
    short-horizon prediction (``opt.horizon`` s windows, each from the measured state): VAF (%)
    and RMS (rad) of the positions per joint, as lists.
    """
    from fivebar_dynamics.plant import FiveBarPlant

    dt = float(t[1] - t[0])
    n = t.size
    edge = int(math.ceil(3.0 / min(opt.cutoff_hz, 0.4 / dt) / dt)) + 2
    stop = n - edge
    out = {}
    if stop - start < 10:
        return out
    plant = FiveBarPlant(params, geometry)
    steps = min(stop - start - 1, int(round(opt.free_run / dt)))
    sim = _replay(plant, qf[start], qd[start], effort, start, steps, shift, dt)
    meas = qf[start + 1:start + 1 + steps]
    off = np.flatnonzero(np.any(np.abs(meas - sim) > 0.05, axis=1))
    out['free_run'] = {'seconds': round(steps * dt, 3),
                       'within_0.05_rad_s': round(float(off[0] if off.size else steps) * dt, 3),
                       'vaf_percent': [round(float(v), 2) for v in vaf(meas, sim)],
                       'rms_rad': [float(v) for v in np.sqrt(np.mean((meas - sim) ** 2, 0))]}
    h = max(2, int(round(opt.horizon / dt)))
    preds, meas = [], []
    for k0 in range(start, stop - h - 1, h):
        preds.append(_replay(plant, qf[k0], qd[k0], effort, k0, h, shift, dt))
        meas.append(qf[k0 + 1:k0 + 1 + h])
    if preds:
        preds = np.concatenate(preds)
        meas = np.concatenate(meas)
        out['prediction'] = {
            'horizon_s': round(h * dt, 4),
            'vaf_percent': [round(float(v), 2) for v in vaf(meas, preds)],
            'rms_rad': [float(v) for v in np.sqrt(np.mean((meas - preds) ** 2, 0))]}
    return out
