"""
Model-based tuning of the position controller (issue #13 item 4): no ROS, offline only.

From a plant model (the identified ``plant.*`` file of ``identify``, or the defaults) compute the
position controller's settings for the thesis step and for steps across the workspace.

**Structure chosen, and why.** The five-bar's mass matrix M(q) varies with the posture: over
the workspace of the tuning steps its eigenvalues span 5.4e-5 .. 2.3e-4 kg·m² (a factor 4.2),
with ±30 % model error a factor 7.4. A fixed PID on that range cannot meet gain margin >= 6 dB
and phase margin >= 45° with one sample of delay at 200 Hz everywhere (the crossover moves
with 1/J; checked by :func:`fixed_gain_feasible`). So the law is

* *inertia-scheduled PID* (``inertia_reference`` J0): the PID's output u becomes
  τ = M̂(q)·u / J0 (M̂ the model's mass matrix at the measured posture). With identical gains on
  both joints the loop then splits exactly into the modes of M̂, each a joint of inertia
  s·J0 (s the true/model inertia ratio, 0.7 .. 1.3 in the robustness corners) with the
  viscous friction b·J0/λ̂ (λ̂ the eigenvalues of M̂ over the workspace): one linear loop
  family, independent of the posture, on which the margins are computed exactly;
* *computed-torque feed-forward* along a minimum-jerk path (``approach: min_jerk``,
  ``feedforward`` 1): M̂(q)·q̈_d + b·q̇_d + f_c·sign(q̇_d) of the model, so the PID only
  corrects model error; the path's peak speed (``approach_speed``) keeps the torque within
  the limit (no saturation, so the linear analysis holds);
* derivative of the error (a backward difference: half a period of lag, against the DAQ's
  20 Hz filtered velocity's 8 ms) and conditional anti-windup.

**Cost and constraints.** For each candidate (Kp, Ki, Kd, approach speed) the linearised
sampled loop (:func:`loop_transfer`: ZOH plant, one period of command delay, the PID as
``pid.py`` computes it) must have, at every robustness corner (inertia and friction x0.7 and
x1.3) and over the workspace's viscous range, a stable closed loop, gain margin >= 6 dB
(upward; and the gain may also drop 6 dB: the PID's integral makes the loop conditionally
stable) and phase margin >= 45°. Candidates that pass are simulated with
:func:`fivebar_analysis.offline.simulate_step` (the lock-step simulation of the graph timing)
on the thesis step and the workspace steps; the cost is

    J = Σ_steps [ t_s + 0.1 s/mm · e_rms ]   (t_s: 2 % settling time, e_rms: RMS distance of
                                            the end effector from the path's point, mm)

with penalties for overshoot > 2 %, peak torque > 80 % of the limit and steady-state error
> 0.1 mm on the nominal model; the robustness corners of the thesis step are simulated for the
best candidates and their violations are penalised too (reported, never hidden). The search is
a log-spaced grid (:data:`GRID`) filtered by the margins, then the best few in full.

Gains are in N·m/rad at the reference inertia J0 (:data:`REFERENCE_INERTIA`).
"""

from dataclasses import dataclass, field
import itertools
import math
import time

import numpy as np

from fivebar_dynamics.plant import FiveBarPlant, PlantParams
from fivebar_kinematics import rig
from fivebar_kinematics.kinematics import FiveBarKinematics

from . import metrics
from .offline import simulate_step
from fivebar_controller.pid import PidConfig

__all__ = ['CORNERS', 'Candidate', 'Evaluation', 'GRID', 'Margins', 'REFERENCE_INERTIA',
           'TUNING_STEPS', 'TuningResult', 'candidate_margins', 'controller_parameters',
           'evaluate', 'fixed_gain_feasible', 'loop_margins', 'loop_transfer', 'params_yaml',
           'scaled_plant', 'thesis_parameters', 'tune', 'workspace_inertias']

#: Reference inertia of the scheduled PID (kg·m²): the gains act as on a joint of this inertia.
REFERENCE_INERTIA = 1.0e-4
#: The steps tuned for, from home (m): the thesis step, then the demo's tour targets.
TUNING_STEPS = (rig.THESIS_STEP_TARGET, (0.0, 0.12), (0.08, 0.12), (0.04, 0.16))
#: Robustness corners (inertia scale, friction scale) of the true plant against the model.
CORNERS = ((0.7, 0.7), (0.7, 1.3), (1.3, 0.7), (1.3, 1.3))
#: Constraints.
MIN_GAIN_MARGIN_DB = 6.0
MIN_PHASE_MARGIN_DEG = 45.0
MAX_OVERSHOOT_PCT = 2.0
MAX_TORQUE_SHARE = 0.8
MAX_SS_ERROR_MM = 0.1
#: Weight of the RMS tracking error in the cost (s per mm).
TRACKING_WEIGHT = 0.1
#: The search grid (Kp and Kd at the reference inertia; approach speed in m/s).
GRID = {
    'kp': (0.015, 0.02, 0.03, 0.04, 0.05),
    'ki': (0.02, 0.05, 0.1, 0.15),
    'kd': (0.002, 0.0025, 0.003, 0.0035),
    'approach_speed': (0.2, 0.25, 0.3, 0.4),
}
#: The workspace box the margins' viscous range is taken over (m): x, y ranges of the steps.
WORKSPACE_BOX = ((0.0, 0.08), (0.07, 0.195))
_BIG = 1e3
#: Cost of one violated constraint: on the nominal model, at a robustness corner.
NOMINAL_PENALTY = 10.0
CORNER_PENALTY = 5.0
#: The corner screened in stage 2 of :func:`tune` (more inertia and friction than the model:
#: the feed-forward falls short, the hardest one for the overshoot).
HARD_CORNER = (1.3, 1.3)


@dataclass(frozen=True)
class Candidate:
    """One controller setting: gains at the reference inertia and the path's peak speed."""

    kp: float
    ki: float
    kd: float
    approach_speed: float
    inertia_reference: float = REFERENCE_INERTIA
    feedforward: float = 1.0
    derivative_on: str = 'error'
    anti_windup: str = 'conditional'

    def pid_config(self, torque_limit=rig.TORQUE_LIMIT):
        """Return the :class:`PidConfig` of this candidate (the node's other defaults)."""
        return PidConfig(kp=self.kp, ki=self.ki, kd=self.kd, torque_limit=torque_limit,
                         derivative_on=self.derivative_on, anti_windup=self.anti_windup,
                         integral_limit=1000.0, max_gap=0.025)

    def controller_options(self, model):
        """Return the FiveBarController keyword arguments besides the PID (model: PlantParams)."""
        return {'approach': 'min_jerk', 'approach_speed': self.approach_speed,
                'inertia_reference': self.inertia_reference, 'feedforward': self.feedforward,
                'plant_params': model}


@dataclass(frozen=True)
class Margins:
    """Stability margins of one loop: stable, gain margins up/down (dB), phase margin (deg)."""

    stable: bool
    gain_margin_db: float
    gain_reduction_db: float
    phase_margin_deg: float
    crossover_rad_s: float

    def ok(self):
        """Return True when the loop meets the constraints (6 dB both ways, 45 deg)."""
        return (self.stable and self.gain_margin_db >= MIN_GAIN_MARGIN_DB
                and self.gain_reduction_db <= -MIN_GAIN_MARGIN_DB
                and self.phase_margin_deg >= MIN_PHASE_MARGIN_DEG)


def _control():
    import control  # python-control; imported late (slow to import)
    return control


def loop_transfer(kp, ki, kd, inertia, viscous=0.0, rate_hz=rig.RATE_HZ, delay=1,
                  derivative_on='error', velocity_cutoff_hz=20.0, derivative_filter_tau=0.0):
    """
    Return the sampled open loop L(z) of one joint (python-control TransferFunction).

    Plant 1/(J s² + b s) (``inertia`` J kg·m², ``viscous`` b N·m·s/rad) behind a zero-order
    hold at ``rate_hz``; ``delay`` periods of command delay (1: the ROS graph, as
    ``offline.simulate_step(command_delay=1)``); the PID of ``fivebar_controller.pid`` on the
    measurement: Kp + Ki·T·z/(z − 1) (the rectangle rule with the current error) + Kd·D(z),
    D the backward difference (``derivative_on='error'``) or the DAQ's filtered velocity
    (``'measurement'``: a first-order low-pass at ``velocity_cutoff_hz`` on the difference,
    ``fivebar_dynamics.sensing``), optionally through the PID's own filter. The loop is broken
    at the plant input, negative feedback: the closed loop is L / (1 + L).
    """
    control = _control()
    period = 1.0 / float(rate_hz)
    plant = control.sample_system(control.tf([1.0], [float(inertia), float(viscous), 0.0]),
                                  period, 'zoh')
    deriv = control.tf([1.0, -1.0], [period, 0.0], period)
    if derivative_on == 'measurement':
        a = -math.expm1(-2.0 * math.pi * velocity_cutoff_hz * period)
        deriv = deriv * control.tf([a, 0.0], [1.0, -(1.0 - a)], period)
    if derivative_filter_tau > 0.0:
        k = math.exp(-period / derivative_filter_tau)
        deriv = deriv * control.tf([1.0 - k, 0.0], [1.0, -k], period)
    pid = kp + ki * control.tf([period, 0.0], [1.0, -1.0], period) + kd * deriv
    lag = control.tf([1.0], [1.0] + [0.0] * int(delay), period) if delay else 1
    return control.minreal(pid * lag * plant, verbose=False)


def loop_margins(loop):
    """
    Return the :class:`Margins` of an open loop L (python-control, discrete or continuous).

    Stability from the closed loop's poles; of all phase crossings the smallest gain margin
    above 1 (how much the gain may grow) and the largest below 1 (how much it may drop: a
    PID on an integrating plant is conditionally stable), in dB; the smallest phase margin of
    all gain crossings; the first gain crossover frequency (rad/s). A phase crossing at ω = 0
    (where python-control reports the integrators' DC phase) is not a margin and is ignored.
    """
    control = _control()
    closed = control.feedback(loop, 1)
    poles = closed.poles()
    if loop.isdtime():
        stable = bool(np.all(np.abs(poles) < 1.0 - 1e-9))
    else:
        stable = bool(np.all(np.real(poles) < 0.0))
    import warnings
    with warnings.catch_warnings():
        warnings.simplefilter('ignore')
        gm, pm, _, wpc, wgc, _ = control.stability_margins(loop, returnall=True)
    # a crossing at ω = 0 is the integrators' phase at DC, not a margin
    gm = [float(g) for g, w in zip(np.atleast_1d(gm), np.atleast_1d(wpc))
          if np.isfinite(g) and w > 0.0]
    pm = [float(p) for p in np.atleast_1d(pm) if np.isfinite(p)]
    up = [g for g in gm if g > 1.0]
    down = [g for g in gm if 0.0 < g < 1.0]
    wgc = [float(w) for w in np.atleast_1d(wgc) if np.isfinite(w)]
    return Margins(stable=stable,
                   gain_margin_db=20.0 * math.log10(min(up)) if up else math.inf,
                   gain_reduction_db=20.0 * math.log10(max(down)) if down else -math.inf,
                   phase_margin_deg=min(pm) if pm else math.nan,
                   crossover_rad_s=min(wgc) if wgc else math.nan)


def workspace_inertias(model=None, box=WORKSPACE_BOX, n=9, geometry=None):
    """Return the eigenvalues of M(q) (kg·m², sorted) over a grid of reachable points."""
    kin = FiveBarKinematics(geometry)
    plant = FiveBarPlant(model if model is not None else PlantParams(), geometry)
    values = []
    for x in np.linspace(box[0][0], box[0][1], n):
        for y in np.linspace(box[1][0], box[1][1], n):
            res = kin.solve_inverse((float(x), float(y)))
            if res.ok:
                values.extend(np.linalg.eigvalsh(plant.mass_matrix(np.array(res.motor_angles))))
    return np.sort(np.array(values))


def candidate_margins(candidate, model=None, corners=CORNERS, rate_hz=rig.RATE_HZ,
                      inertias=None):
    """
    Return the worst :class:`Margins` of the scheduled loop over the robustness corners.

    With τ = M̂(q)·u / J0 and a true mass matrix s·M̂, each mode is a joint of inertia s·J0 with
    viscous friction f·b·J0/λ̂ (f the friction scale, λ̂ over the workspace,
    :func:`workspace_inertias`); both ends of that viscous range are checked at each corner
    (and the nominal model). Returns (worst, per-corner list of (corner, Margins)).
    """
    model = model if model is not None else PlantParams()
    lam = workspace_inertias(model) if inertias is None else np.asarray(inertias)
    b = max(model.viscous_friction)
    j0 = candidate.inertia_reference
    rows = []
    for s_in, s_fr in ((1.0, 1.0),) + tuple(corners):
        for viscous in (s_fr * b * j0 / lam.max(), s_fr * b * j0 / lam.min()):
            loop = loop_transfer(candidate.kp, candidate.ki, candidate.kd, s_in * j0, viscous,
                                 rate_hz, derivative_on=candidate.derivative_on)
            m = loop_margins(loop)
            rows.append(((s_in, s_fr), m))
    worst = Margins(
        stable=all(m.stable for _, m in rows),
        gain_margin_db=min(m.gain_margin_db for _, m in rows),
        gain_reduction_db=max(m.gain_reduction_db for _, m in rows),
        phase_margin_deg=min(m.phase_margin_deg for _, m in rows),
        crossover_rad_s=max(m.crossover_rad_s for _, m in rows))
    return worst, rows


def fixed_gain_feasible(kp, ki, kd, model=None, spread=0.3, rate_hz=rig.RATE_HZ):
    """
    Return the worst :class:`Margins` of *unscheduled* gains over the workspace's inertias.

    The check behind the choice of scheduling: plain gains see every eigenvalue of M(q) over
    the workspace, times 1 ± ``spread``.
    """
    lam = workspace_inertias(model)
    rows = [loop_margins(loop_transfer(kp, ki, kd, j, 0.0, rate_hz))
            for j in (lam.min() * (1 - spread), lam.max() * (1 + spread))]
    return Margins(all(m.stable for m in rows), min(m.gain_margin_db for m in rows),
                   max(m.gain_reduction_db for m in rows),
                   min(m.phase_margin_deg for m in rows),
                   max(m.crossover_rad_s for m in rows))


def scaled_plant(model, inertia=1.0, friction=1.0):
    """Return ``model`` with all inertia (masses, link and rotor inertias) and friction scaled."""
    d = model.to_dict()
    for name in ('link_mass', 'link_inertia', 'rotor_inertia'):
        d[name] = tuple(float(v) * inertia for v in d[name])
    d['end_effector_mass'] = float(d['end_effector_mass']) * inertia
    for name in ('viscous_friction', 'coulomb_friction', 'static_friction'):
        d[name] = tuple(float(v) * friction for v in d[name])
    return PlantParams.from_dict(d)


def tracking_rms_mm(run):
    """Return the RMS distance (mm) of the end effector from the path's point (FK of desired)."""
    kin = FiveBarKinematics(run.geometry)
    ok = np.all(np.isfinite(run.desired), axis=1) & np.all(np.isfinite(run.end_effector), axis=1)
    if not np.any(ok):
        return math.nan
    path = np.array([kin.forward(q) for q in run.desired[ok]])
    return float(1e3 * np.sqrt(np.mean(np.sum((path - run.end_effector[ok]) ** 2, axis=1))))


@dataclass
class StepResult:
    """One simulated step: target, corner, its metrics and its cost."""

    target: tuple
    corner: tuple
    settling_s: float
    overshoot_pct: float
    ss_error_mm: float
    tracking_rms_mm: float
    peak_torque: float
    cost: float
    violations: list
    run: object = None

    def row(self):
        """Return the step's figures as a flat dict (for tables)."""
        return {'target': self.target, 'corner': self.corner, 'settling_s': self.settling_s,
                'overshoot_pct': self.overshoot_pct, 'ss_error_mm': self.ss_error_mm,
                'tracking_rms_mm': self.tracking_rms_mm, 'peak_torque': self.peak_torque,
                'cost': self.cost, 'violations': '; '.join(self.violations)}


def simulate(candidate, model, target=rig.THESIS_STEP_TARGET, duration=4.0, plant=None,
             torque_limit=rig.TORQUE_LIMIT, rate_hz=rig.RATE_HZ, keep_run=False,
             corner=(1.0, 1.0)):
    """
    Simulate one step of ``candidate`` (controller model ``model``, true plant ``plant``).

    Returns a :class:`StepResult` with the cost of the module docstring and the list of the
    constraints it violates.
    """
    plant = plant if plant is not None else model
    run = simulate_step(candidate.pid_config(torque_limit), target=target, duration=duration,
                        rate_hz=rate_hz, plant_params=plant, torque_limit=torque_limit,
                        daq_torque_limit=torque_limit,
                        controller_options=candidate.controller_options(model))
    s = run.summary()
    settle = s['settling_time_s']
    overshoot = s['overshoot_pct']
    ss_mm = s['ss_error_mm']
    rms = tracking_rms_mm(run)
    peak = float(np.max(np.abs(run.torque))) if run.torque.size else math.nan
    violations = []
    if not math.isfinite(settle):
        violations.append('never settles within 2 %')
        settle_cost = duration * 2.0
    else:
        settle_cost = settle
    if not overshoot <= MAX_OVERSHOOT_PCT:
        violations.append(f'overshoot {overshoot:.2f} % > {MAX_OVERSHOOT_PCT:g} %')
    if not peak <= MAX_TORQUE_SHARE * torque_limit:
        violations.append(f'peak torque {peak:.4f} N·m > {MAX_TORQUE_SHARE:g} of the limit')
    if not ss_mm <= MAX_SS_ERROR_MM:
        violations.append(f'steady-state error {ss_mm:.3f} mm > {MAX_SS_ERROR_MM:g} mm')
    cost = settle_cost + TRACKING_WEIGHT * (rms if math.isfinite(rms) else _BIG)
    return StepResult(tuple(target), tuple(corner), settle, overshoot, ss_mm, rms, peak, cost,
                      violations, run if keep_run else None)


@dataclass
class Evaluation:
    """A candidate's margins, its simulated steps and its total cost."""

    candidate: Candidate
    margins: Margins
    steps: list = field(default_factory=list)
    corners: list = field(default_factory=list)
    cost: float = math.inf

    @property
    def feasible(self):
        """Return True when margins and every nominal step's constraints hold."""
        return self.margins.ok() and all(not s.violations for s in self.steps)

    @property
    def robust(self):
        """Return True when every corner's step meets the constraints too."""
        return self.feasible and all(not s.violations for s in self.corners)


def evaluate(candidate, model=None, steps=TUNING_STEPS, duration=4.0, corners=CORNERS,
             inertias=None, torque_limit=rig.TORQUE_LIMIT):
    """
    Return the :class:`Evaluation` of a candidate: margins first, then the simulations.

    A candidate failing the margins is not simulated (cost inf). ``corners`` (may be empty)
    are simulated on the thesis step (the first of ``steps``). Cost: the sum of the nominal
    steps' costs plus 10 per violated constraint (nominal) and 5 per violated corner one.
    """
    model = model if model is not None else PlantParams()
    worst, _ = candidate_margins(candidate, model, inertias=inertias)
    ev = Evaluation(candidate, worst)
    if not worst.ok():
        return ev
    ev.steps = [simulate(candidate, model, target, duration, torque_limit=torque_limit)
                for target in steps]
    ev.corners = [simulate(candidate, model, steps[0], duration,
                           plant=scaled_plant(model, si, sf), torque_limit=torque_limit,
                           corner=(si, sf))
                  for si, sf in corners]
    ev.cost = (sum(s.cost for s in ev.steps)
               + NOMINAL_PENALTY * sum(len(s.violations) for s in ev.steps)
               + CORNER_PENALTY * sum(len(s.violations) for s in ev.corners))
    return ev


@dataclass
class TuningResult:
    """What :func:`tune` found: the best evaluation, all margin-feasible ones, timings."""

    best: Evaluation
    screened: int
    margin_feasible: int
    evaluations: list
    wall_s: float


def tune(model=None, grid=None, steps=TUNING_STEPS, duration=4.0, corners=CORNERS,
         finalists=4, log=print, torque_limit=rig.TORQUE_LIMIT):
    """
    Search the grid for the lowest-cost candidate (see the module docstring); a TuningResult.

    Stage 1: the margins of every grid point (cheap); stage 2: the thesis step, nominal and at
    :data:`HARD_CORNER`, for every point that passes; stage 3: all ``steps`` and the
    ``corners`` for the ``finalists``
    best of stage 2; the lowest total cost wins (a robust, feasible one first when any).
    Raises ValueError when no grid point meets the margins.
    """
    t0 = time.perf_counter()
    model = model if model is not None else PlantParams()
    grid = dict(GRID if grid is None else grid)
    lam = workspace_inertias(model)
    gains = sorted({(kp, ki, kd) for kp, ki, kd in
                    itertools.product(grid['kp'], grid['ki'], grid['kd'])})
    log(f'tune: model inertias over the workspace {lam.min():.3g} .. {lam.max():.3g} kg·m²; '
        f'screening {len(gains)} gain sets for margins at {1 + len(corners)} corners')
    passing = []
    for kp, ki, kd in gains:
        worst, _ = candidate_margins(Candidate(kp, ki, kd, grid['approach_speed'][0]), model,
                                     inertias=lam)
        if worst.ok():
            passing.append((kp, ki, kd, worst))
    log(f'tune: {len(passing)} of {len(gains)} gain sets meet GM >= {MIN_GAIN_MARGIN_DB:g} dB '
        f'and PM >= {MIN_PHASE_MARGIN_DEG:g} deg everywhere')
    if not passing:
        raise ValueError('no gain set of the grid meets the stability margins')
    stage2 = []
    for kp, ki, kd, worst in passing:
        for speed in grid['approach_speed']:
            cand = Candidate(kp, ki, kd, speed)
            res = simulate(cand, model, steps[0], duration, torque_limit=torque_limit)
            cost = res.cost + NOMINAL_PENALTY * len(res.violations)
            if corners:
                hard = simulate(cand, model, steps[0], duration, torque_limit=torque_limit,
                                plant=scaled_plant(model, *HARD_CORNER), corner=HARD_CORNER)
                cost += CORNER_PENALTY * len(hard.violations)
            stage2.append((cost, cand))
    stage2.sort(key=lambda item: item[0])
    log(f'tune: {len(stage2)} candidates simulated on the thesis step; the best {finalists} '
        'in full')
    evaluations = []
    for _, cand in stage2[:finalists]:
        ev = evaluate(cand, model, steps, duration, corners, inertias=lam,
                      torque_limit=torque_limit)
        evaluations.append(ev)
        log(f'tune:   Kp {cand.kp:g} Ki {cand.ki:g} Kd {cand.kd:g} speed '
            f'{cand.approach_speed:g} m/s: cost {ev.cost:.3f}, '
            f'{"feasible" if ev.feasible else "infeasible"}, '
            f'{"robust" if ev.robust else "not robust at every corner"}')
    best = min(evaluations, key=lambda e: (not e.robust, not e.feasible, e.cost))
    return TuningResult(best, len(gains), len(passing), evaluations,
                        time.perf_counter() - t0)


def controller_parameters(candidate, model=None):
    """Return the pid_controller_node parameters of a candidate (with the model's plant.*)."""
    model = model if model is not None else PlantParams()
    out = {'kp': float(candidate.kp), 'ki': float(candidate.ki), 'kd': float(candidate.kd),
           'derivative_on': candidate.derivative_on, 'derivative_filter_tau': 0.0,
           'anti_windup': candidate.anti_windup, 'approach': 'min_jerk',
           'approach_speed': float(candidate.approach_speed),
           'inertia_reference': float(candidate.inertia_reference),
           'feedforward': float(candidate.feedforward)}
    for name, value in model.to_dict().items():
        out[f'plant.{name}'] = (list(float(v) for v in value) if isinstance(value, tuple)
                                else value)
    return out


def thesis_parameters():
    """Return the thesis' law as the same kind of parameter dict (config/thesis_exact.yaml)."""
    return {'kp': rig.THESIS_KP, 'ki': rig.THESIS_KI, 'kd': rig.THESIS_KD,
            'derivative_on': 'error', 'derivative_filter_tau': 0.0, 'anti_windup': 'none',
            'approach': 'step'}


def params_yaml(parameters, header=''):
    """Return a ``/**: ros__parameters:`` file of a parameter dict (values as YAML flow)."""
    from fivebar_parameters.spec import yaml_value
    lines = [f'# {line}'.rstrip() for line in header.splitlines()]
    lines += ['/**:', '  ros__parameters:']
    for name, value in parameters.items():
        value = tuple(value) if isinstance(value, list) else value
        lines.append(f'    {name}: {yaml_value(value)}')
    return '\n'.join(lines) + '\n'


def summary_rows(evaluation):
    """Return the evaluation's steps and corners as flat dicts (for tables and CSV)."""
    return [s.row() for s in evaluation.steps + evaluation.corners]


_ = metrics  # the metrics' conventions (2 % band, 10 % tail) are those of step_summary
