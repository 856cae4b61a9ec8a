"""
Lock-step simulation of a hand on a virtual wall: plant, hand, sensing and the force law (no ROS).

What the loop process does on the rig, with the device replaced by
:class:`fivebar_dynamics.plant.FiveBarPlant` and the operator by
:class:`fivebar_dynamics.hand.Hand`:

* every period T = 1/rate_hz the encoders are read (whole counts,
  ``fivebar_dynamics.sensing.quantize``), the velocity is the DAQ's filtered finite
  difference (``VelocityFilter``, ``velocity_cutoff_hz``), and the controller core
  (:class:`fivebar_controller.controller.FiveBarController` in force mode, the wall and the
  passivity layer set up by :class:`~fivebar_controller.haptic_setup.HapticSetup` exactly as
  the nodes do) computes the torque with ``update_into``, the in-loop law's path;
* the torque is held over one period starting ``delay_samples`` periods later (zero-order hold,
  one sample of delay by default: the command answers the previous sample);
* the plant integrates at its substep rate; the hand's force (its spring, damper and push) is
  evaluated every substep from the true state (the hand is continuous) and given to the plant
  with ``set_external_force``; the hand's mass rides in the plant's end-effector mass.

A periodic push (a hand with a sinusoidal part) drives the contact for as long as a constant
push would be simulated, then its sinusoid stops (``Hand.drive_until``) and the run goes on for
:data:`RING_DOWN` s with the mean push alone: oscillation is judged there, on the free response
(see :func:`judge`).

Energy bookkeeping, all from the true (not the measured) motion: the actuators' work
``W_act(t) = Σ τ·Δq`` (exact for a held torque), the hand's work ``W_hand(t) = Σ F_hand·Δx``
and the device's kinetic energy. Energy balance: W_hand + W_act = ΔKE + friction losses. The
device (mechanism + rendered environment) is passive towards the hand when the actuators never
put out more than they took in: W_act(t) <= tolerance for all t, i.e. the energy that left the
device (to the hand, into motion, into friction) never exceeds what the hand put in.
"""

from dataclasses import dataclass, field
import math
from typing import Optional

import numpy as np

from fivebar_controller.controller import FiveBarController, StepBuffer
from fivebar_controller.haptic_setup import HapticSetup
from fivebar_controller.params import node_spec
from fivebar_dynamics.hand import Hand
from fivebar_dynamics.plant import FiveBarPlant, PlantParams
from fivebar_dynamics.sensing import quantize, VelocityFilter
from fivebar_kinematics import rig

__all__ = ['ContactRun', 'hand_set', 'HandWall', 'judge', 'run_contact', 'controller_for']


@dataclass
class HandWall:
    """
    The wall of a run and where the hand starts.

    Unit ``normal`` (into free space) and a ``point`` of its surface (m); the hand starts
    ``approach_distance`` (m) outside it, at rest; ``duration`` (s), the shortest run.
    """

    normal: tuple = (0.0, 1.0)
    point: tuple = (0.04, 0.12)
    approach_distance: float = 0.001
    duration: float = 2.0


def hand_set(push=0.5):
    """
    Return the hand set of the tests and the benchmark (push along −y onto a floor wall).

    Mass, stiffness and damping at the ends of their ranges, constant and sinusoidal pushes
    and a hand that lets go at contact.
    """
    return [
        Hand(mass=0.05, stiffness=0.0, damping=0.0, push=push),
        Hand(mass=0.5, stiffness=0.0, damping=0.0, push=push),
        Hand(mass=0.05, stiffness=500.0, damping=0.0, push=push),
        Hand(mass=0.05, stiffness=500.0, damping=5.0, push=push),
        Hand(mass=0.5, stiffness=500.0, damping=5.0, push=push),
        Hand(mass=0.2, stiffness=100.0, damping=1.0, push=push, amplitude=0.3 * push,
             frequency=2.0),
        Hand(mass=0.05, stiffness=0.0, damping=0.0, push=push, amplitude=0.5 * push,
             frequency=8.0),
        Hand(mass=0.05, push=push, lets_go=True),
    ]


def controller_for(stiffness, damping, rate_hz, layer, delay_samples=1, wall=None,
                   velocity_cutoff_hz=20.0, plant_params=None, checked=False, **settings):
    """
    Return (controller, setup): a force-mode :class:`FiveBarController` with one wall.

    Built from the node spec's defaults as a node would (``control_rate_hz`` = rate_hz,
    ``passivity.layer`` = layer, ``passivity.delay_samples``, the wall of ``wall``; more
    ``settings`` by name). ``checked`` True: the node's refusal rule applies (ValueError);
    False: the wall is rendered whatever the bound says (to measure the limits).
    """
    wall = wall if wall is not None else HandWall()
    values = node_spec('force').defaults()
    n = np.asarray(wall.normal, dtype=float)
    n = n / np.hypot(*n)
    values.update({'mode': 'force', 'wall.enabled': True, 'wall.normal': tuple(n),
                   'wall.offset': float(n @ np.asarray(wall.point, dtype=float)),
                   'wall.stiffness': float(stiffness), 'wall.damping': float(damping),
                   'control_rate_hz': float(rate_hz), 'passivity.layer': bool(layer),
                   'passivity.delay_samples': int(delay_samples),
                   'passivity.velocity_cutoff_hz': float(velocity_cutoff_hz)})
    if plant_params is not None:
        values.update({f'plant.{k}': v for k, v in plant_params.to_dict().items()})
    values.update(settings)
    core = FiveBarController.from_values(values)
    if checked:
        setup = HapticSetup.from_values(core.kinematics, values)
        setup.apply(core, checked=setup.settings)
    else:
        setup = HapticSetup(core.kinematics, PlantParams(**(plant_params.to_dict()
                                                            if plant_params else {})),
                            values['torque_limit'])
        parsed = HapticSetup.parse({k: values[k] for k in setup.values})
        setup.apply(core, checked=parsed)
    return core, setup


@dataclass
class ContactRun:
    """
    One run of :func:`run_contact`: settings, arrays per control period, and the verdict.

    Arrays (one entry per period): ``time`` (s), ``penetration`` (m, true), ``force`` (N,
    the rendered force along −normal, from the torques applied: J⁻ᵀτ), ``hand_force`` (N,
    along −normal), ``energy`` (J, the passivity observer), ``damping`` (N·s/m, the PC's α),
    ``actuator_work`` and ``hand_work`` (J, cumulative, true motion), ``kinetic`` (J).
    ``stable``/``reason`` and the figures are set by :func:`judge`.
    """

    hand: Hand
    stiffness: float
    damping: float
    rate_hz: float
    layer: bool
    delay_samples: int
    time: np.ndarray = field(repr=False, default=None)
    penetration: np.ndarray = field(repr=False, default=None)
    force: np.ndarray = field(repr=False, default=None)
    hand_force: np.ndarray = field(repr=False, default=None)
    energy: np.ndarray = field(repr=False, default=None)
    pc_damping: np.ndarray = field(repr=False, default=None)
    actuator_work: np.ndarray = field(repr=False, default=None)
    hand_work: np.ndarray = field(repr=False, default=None)
    kinetic: np.ndarray = field(repr=False, default=None)
    activations: int = 0
    diverged: str = ''
    stable: bool = False
    reason: str = ''
    energy_out: float = math.nan
    energy_peak: float = math.nan
    energy_tolerance: float = math.nan
    oscillation: float = math.nan
    rest_penetration: float = math.nan
    rest_force: float = math.nan
    rest_force_error: float = math.nan
    saturated: bool = False


def run_contact(hand, stiffness, rate_hz, layer, damping=0.0, wall=None, delay_samples=1,
                velocity_cutoff_hz=20.0, plant_params=None, quantized=True, controller=None):
    """
    Simulate ``hand`` pushing onto a wall of ``stiffness`` (N/m) at ``rate_hz``; judged run.

    ``layer``: the passivity layer on/off; ``damping``: the wall's virtual damping (N·s/m);
    ``controller``: a (core, setup) pair from :func:`controller_for` to use instead of a new
    one. Returns the :class:`ContactRun` after :func:`judge`.
    """
    wall = wall if wall is not None else HandWall()
    base = plant_params if plant_params is not None else PlantParams()
    core, _ = controller if controller is not None else controller_for(
        stiffness, damping, rate_hz, layer, delay_samples, wall, velocity_cutoff_hz, base)
    plant = FiveBarPlant(hand.plant_params(base))
    kin = plant.kinematics
    n = np.asarray(wall.normal, dtype=float)
    n = n / np.hypot(*n)
    nx, ny = float(n[0]), float(n[1])
    px, py = (float(v) for v in wall.point)
    offset = nx * px + ny * py
    start = np.asarray(wall.point, dtype=float) + wall.approach_distance * n
    ik = kin.solve_inverse(start)
    if not ik.ok:
        raise ValueError(f'start point {start.tolist()} not reachable: {ik.reason}')
    plant.reset(ik.motor_angles)
    period = 1.0 / float(rate_hz)
    window = judge_window(hand, stiffness)
    length = max(wall.duration, 5.0 * window)
    if hand.amplitude and hand.frequency and not hand.lets_go:
        stop = hand.drive_until if math.isfinite(hand.drive_until) else length
        hand = hand.replace(drive_until=stop)  # the drive stops, the mean push goes on
        length = max(length, stop + max(RING_DOWN, 5.0 * window))
    steps = int(round(length * rate_hz))
    sub = max(1, int(round(period / plant.dt)))
    if abs(sub * plant.dt - period) > 1e-9:
        raise ValueError(f'rate_hz {rate_hz} is not a whole number of plant substeps')
    res = rig.ENCODER_RESOLUTION
    vfilter = VelocityFilter(velocity_cutoff_hz)
    step = StepBuffer()
    queue = [(0.0, 0.0)] * delay_samples
    out = {name: np.zeros(steps) for name in ('time', 'penetration', 'force', 'hand_force',
                                              'energy', 'pc_damping', 'actuator_work',
                                              'hand_work', 'kinetic')}
    w_act = w_hand = 0.0
    holding = True
    layer_obj = core.passivity
    point = kin.point
    diverged = ''
    done = steps
    for i in range(steps):
        t = i * period
        q1, q2 = plant._q1, plant._q2
        m1, m2 = (quantize(q1, res), quantize(q2, res)) if quantized else (q1, q2)
        v = vfilter.update((m1, m2), period)
        core.update_into(step, t, m1, m2, float(v[0]), float(v[1]))
        queue.append((step.torque1, step.torque2))
        tau = queue.pop(0)
        plant.set_torque(tau)
        x, y, jac = point(q1, q2)[:3]
        if holding and hand.lets_go and nx * x + ny * y < offset:
            holding = False
        # rendered force from the held torque: F = J^-T tau (what the device pushes with)
        j00, j01, j10, j11 = jac
        det = j00 * j11 - j01 * j10
        fxr = (j11 * tau[0] - j10 * tau[1]) / det
        fyr = (-j01 * tau[0] + j00 * tau[1]) / det
        fh = (0.0, 0.0)
        try:
            for _ in range(sub):
                a1, a2 = plant._q1, plant._q2
                xs, ys, js = point(a1, a2)[:3]
                vx = js[0] * plant._v1 + js[1] * plant._v2
                vy = js[2] * plant._v1 + js[3] * plant._v2
                fh = hand.force(t, xs, ys, vx, vy, px, py, holding)
                plant.set_external_force(fh[0], fh[1])
                plant.step(1)
                w_act += tau[0] * (plant._q1 - a1) + tau[1] * (plant._q2 - a2)
                xe, ye = point(plant._q1, plant._q2)[:2]
                w_hand += fh[0] * (xe - xs) + fh[1] * (ye - ys)
        except Exception as error:  # noqa: BLE001  PlantError or numerical failure
            diverged, done = f'the simulation diverged: {error}', i
            break
        out['time'][i] = t
        out['penetration'][i] = offset - (nx * x + ny * y)
        out['force'][i] = nx * fxr + ny * fyr
        out['hand_force'][i] = -(nx * fh[0] + ny * fh[1])
        out['energy'][i] = layer_obj.energy
        out['pc_damping'][i] = layer_obj.damping
        out['actuator_work'][i] = w_act
        out['hand_work'][i] = w_hand
        out['kinetic'][i] = plant.kinetic_energy()
    run = ContactRun(hand, float(stiffness), float(damping), float(rate_hz), bool(layer),
                     int(delay_samples), activations=layer_obj.activations, diverged=diverged,
                     **{k: v[:done] for k, v in out.items()})
    return judge(run, res * _column_norm(kin, ik.motor_angles),
                 float(np.min(core.torque_limit)), window=window)


#: The smallest end-effector mass of the device (kg; haptic_setup.DevicePassivity's).
DEVICE_MASS = 0.016

#: How long a run goes on after a periodic push's sinusoid stops (s): the free response judged.
RING_DOWN = 1.5


def judge_window(hand, stiffness):
    """
    Return the judging window (s): 0.25 s or 1.5 contact periods 2π·√(m/(K + k)) if longer.

    m the device's and the hand's mass (the device's alone for a hand that lets go), K the
    wall's and k the hand's stiffness; a run lasts at least five windows.
    """
    mass = DEVICE_MASS + (0.0 if hand.lets_go else hand.mass)
    k = float(stiffness) + (0.0 if hand.lets_go else hand.stiffness)
    contact = 2.0 * math.pi * math.sqrt(mass / k) if k > 0.0 else math.inf
    return max(0.25, min(1.5 * contact, 2.0))


def _column_norm(kin, q):
    jac = kin.jacobian(np.asarray(q, dtype=float))
    return float(np.max(np.hypot(jac[0], jac[1])))


def judge(run, count=1.6e-5, torque_limit=rig.TORQUE_LIMIT, window=0.25, floor_counts=4,
          force_tolerance=0.05):
    """
    Judge a :class:`ContactRun` in place and return it.

    * no sustained oscillation: over the last ``window`` s the penetration varies by at most
      ``floor_counts`` encoder counts (``count``: one count at the end-effector, m) or by at
      most half of what it varied in the first window after contact. For a periodic push
      whose sinusoid stopped before the last window (:func:`run_contact` stops it and lets the
      contact ring down) the reference is the first window after the stop: what the drive
      forced (a bouncing contact near its resonance, sub-harmonics of an impact included) is
      not an instability; an oscillation that the contact keeps up on its own once the drive
      has stopped is. While the drive still acts in the window, its periodic response
      (fundamental and harmonics) is fitted out first;
    * passivity: the actuators' work never exceeds the tolerance: 2·F_max·count (the
      observer sees quantised positions; F_max the largest force rendered) + 2 % of the
      hand's largest work (J);
    * at rest in contact (a holding hand, a constant push over the last window, not
      saturated): the force rendered
      over the last window is within ``force_tolerance`` of K·d (true d).
    """
    t, depth = run.time, run.penetration
    if run.diverged:
        run.reason = run.diverged
        return run
    reasons = []
    last = t >= t[-1] - window
    contact = np.flatnonzero(depth > 0.0)
    f_max = float(np.max(np.abs(run.force))) if run.force.size else 0.0
    run.energy_out = float(run.actuator_work[-1]) if t.size else 0.0
    run.energy_peak = float(np.max(run.actuator_work)) if t.size else 0.0
    run.energy_tolerance = 2.0 * f_max * count + 0.02 * float(np.max(np.abs(run.hand_work)))
    if run.energy_out > run.energy_tolerance:
        reasons.append(f'energy out of the actuators {run.energy_out:.3g} J > tolerance '
                       f'{run.energy_tolerance:.3g} J')
    if contact.size == 0:
        reasons.append('never touched the wall')
    else:
        resid = depth[last] - _forced_fit(t[last], depth[last], run.hand)
        start = t[contact[0]]
        stop = run.hand.drive_until
        if run.hand.amplitude and start < stop <= t[-1] - window:
            start = stop  # the free response after the drive: the reference
        first = (t >= start) & (t < start + window)
        first_resid = depth[first] - _forced_fit(t[first], depth[first], run.hand)
        run.oscillation = float(np.ptp(resid))
        first_amp = float(np.ptp(first_resid)) if first_resid.size else 0.0
        if run.oscillation > floor_counts * count and not run.oscillation <= 0.5 * first_amp:
            reasons.append(f'sustained oscillation: {run.oscillation * 1e3:.3g} mm '
                           f'peak-to-peak in the last {window:g} s')
    if not run.hand.lets_go and contact.size:
        run.rest_penetration = float(np.mean(depth[last]))
        run.rest_force = float(np.mean(run.force[last]))
        lim = 0.98 * torque_limit / max(_max_column(run), 1e-9)
        run.saturated = run.rest_force >= 0.95 * lim
        kd = run.stiffness * run.rest_penetration
        run.rest_force_error = (run.rest_force - kd) / kd if kd > 0 else math.inf
        driven = bool(run.hand.amplitude) and t[last][0] < run.hand.drive_until
        if not driven and not run.saturated and run.rest_penetration > 0.0 and \
                abs(run.rest_force_error) > force_tolerance:
            reasons.append(f'rendered force {run.rest_force:.4g} N at rest vs K·d = '
                           f'{kd:.4g} N ({run.rest_force_error * 100:+.1f} %)')
    run.reason = '; '.join(reasons)
    run.stable = not reasons
    return run


def _max_column(run):
    """Return the largest Jacobian column norm of the default rig (m/rad): the saturation."""
    return 0.0985


#: Harmonics of a periodic push fitted out of the penetration before judging oscillation.
HARMONICS = 5


def _forced_fit(t, y, hand):
    """
    Least-squares fit of y by a constant (+ the push's periodic response when it has one).

    A periodic push drives a periodic response: its fundamental and :data:`HARMONICS`
    harmonics (a contact bounced by a push near its resonance is periodic, not sinusoidal);
    what is left is motion the push did not drive (a self-excited oscillation).
    """
    if t.size == 0:
        return y
    cols = [np.ones_like(t)]
    if hand.amplitude and hand.frequency and t[0] < hand.drive_until:
        for h in range(1, HARMONICS + 1):
            w = 2.0 * math.pi * hand.frequency * h
            cols += [np.sin(w * t), np.cos(w * t)]
    a = np.stack(cols, axis=1)
    coef, *_ = np.linalg.lstsq(a, y, rcond=None)
    return a @ coef


def largest_stable(hand, rate_hz, layer, k_min=10.0, k_max=20000.0, factor=1.5, rel_tol=0.05,
                   **kwargs):
    """
    Return (largest stable K, smallest unstable K, runs) over a geometric scan and bisection.

    ``kwargs`` go to :func:`run_contact`. The scan from ``k_min`` by ``factor`` stops at the
    first unstable K; bisection in log space down to ``rel_tol``.
    """
    runs = []

    def trial(k):
        run = run_contact(hand, k, rate_hz, layer, **kwargs)
        runs.append(run)
        return run.stable

    lo, hi = 0.0, math.inf
    k = k_min
    while k <= k_max:
        if not trial(k):
            hi = k
            break
        lo = k
        k *= factor
    if lo > 0.0 and math.isfinite(hi):
        while hi / lo > 1.0 + rel_tol:
            mid = math.sqrt(lo * hi)
            if trial(mid):
                lo = mid
            else:
                hi = mid
    return lo, hi, runs


def summary(run: ContactRun, extra: Optional[str] = None) -> str:
    """Return one line: hand, K, rate, layer, verdict and the figures."""
    text = (f'{run.hand.name:38s} K={run.stiffness:7.1f} {run.rate_hz:5.0f} Hz '
            f'layer={"on " if run.layer else "off"} {"stable" if run.stable else "UNSTABLE"} '
            f'osc={run.oscillation * 1e3:.3g} mm d={run.rest_penetration * 1e3:.3g} mm '
            f'F={run.rest_force:.3g} N err={run.rest_force_error * 100:+.1f} % '
            f'Eout={run.energy_out:.2e}/{run.energy_tolerance:.2e} J act={run.activations}')
    return text + (f' {extra}' if extra else '') + (f' [{run.reason}]' if run.reason else '')
