"""
Commissioning of the five-bar rig: the pulse plan, the procedure and the diagnosis (no ROS).

With the device at rest at its home pose, :class:`Procedure` is driven one joint-state sample
at a time (``step(sample) -> torque command``; ``ros2 run fivebar_bringup commission`` feeds it
/joint_states and publishes its answers on /fivebar/effort_command, the offline tests feed it
:class:`~fivebar_daq.sim_hardware.SimulatedHardware` through :func:`run_on_hardware`):

1. *check*: 0.1 s of zero torque: the device must be at home (within ``home_tolerance``) and
   at rest; the encoder noise is measured;
2. *pulses*: per motor a torque doublet (+A for ``half`` s, -A as long, then zero and a
   coast), first positive, then negative (which brings the joint back). A doublet's impulse is
   zero, so it ends near rest whatever the wiring: a reversed motor or a dead encoder cannot
   run the mechanism away. The halves are counted in samples that the DAQ reports as applied
   (the effort of /joint_states), and the negative half lasts until it balanced the positive
   one, so a late or bunched answer over ROS does not leave the joint running. A is
   ``fraction`` of ``torque_limit`` (at most 20 %), ``half`` is chosen from the plant model so
   that the model's joint moves ``target_angle`` at most;
3. *breakaway ramps*: per motor a torque ramp (``ramp_rate``) in each direction until any
   encoder moves ``motion_counts`` counts, then zero: the torque at the first motion is the
   breakaway friction. Ramps run only once the pulses showed that the encoder of the driven
   joint counts (a dead encoder would let a ramp move the mechanism unseen).

Between steps the procedure waits until the device is at rest. Any surprise aborts with zero
torque and the reason (:attr:`Procedure.aborted`): a non-finite sample, a joint more than
``max_angle`` from where it started, a gap in the samples longer than ``stale_after``, the
output not applied for ``not_applied_after`` while commanded (e-stop, the DAQ's watchdog, the
DAQ inactive), torque applied that the procedure did not command (another node drives the
motors), or the whole run longer than ``max_duration``.

:func:`diagnose` explains the recorded segments with the plant model. Each pulse is simulated
(:class:`~fivebar_dynamics.plant.FiveBarPlant`, from the segment's start, with the torques the
DAQ reports it applied) under each wiring hypothesis: correct; one encoder counting backwards
(``encoder_signs``), both (or, indistinguishably by motion, both motors reversed); a motor
wired backwards; the outputs swapped (``ao_channels`` order); a dead encoder; a dead amplifier.
A hypothesis is scored by how much of the measured motion it leaves unexplained after a
per-motor scale in ``AMOUNT_RANGE`` (the model is not identified: the amount may be off by that
factor, not its sign or its pattern). The best one, if it explains the motion and is clearly
better than the next, is the diagnosis: one line naming the parameter to change. The amount
(measured / predicted, per motor), the coupling (the undriven joint's motion, measured /
predicted), the counts per radian seen and the breakaway friction are reported as findings.
"""

import collections
from dataclasses import dataclass, field
import math
from typing import Dict, List, Optional, Sequence, Tuple

from fivebar_dynamics.plant import FiveBarPlant, PlantParams
from fivebar_kinematics import rig
from fivebar_kinematics.geometry import FiveBarGeometry
import numpy as np

#: Largest pulse torque as a fraction of torque_limit.
MAX_FRACTION = 0.2
#: Default pulse torque as a fraction of torque_limit: the largest allowed, so that the coupled
#: joint's reaction (about 0.3 of the pulse at home) clearly exceeds its breakaway friction.
PULSE_FRACTION = 0.2
#: Default peak displacement of the model's driven joint in a pulse (rad, 2.9°).
TARGET_ANGLE = 0.05
#: Default bound on any joint's distance from the start pose (rad, 11.5°): beyond it, abort.
MAX_ANGLE = 0.2
#: Shortest and longest half of a doublet (s).
MIN_HALF, MAX_HALF = 0.01, 0.1
#: Zero-torque coast recorded after each doublet (s), and how much of it the diagnosis uses.
COAST = 0.3
TRANSIENT = 0.05
#: Breakaway ramp rate (N·m/s) and the counts of motion that end it.
RAMP_RATE = 0.01
MOTION_COUNTS = 2
#: At rest: the encoders moved at most this many counts (plus the noise) over ``REST_TIME``.
REST_COUNTS = 1
REST_TIME = 0.15
#: Longest wait for rest before a step (s): then the step is refused (abort).
MAX_SETTLE = 3.0
#: Samples of the initial check (s of zero torque).
CHECK_TIME = 0.1
#: Default distance from home accepted at the start (rad).
HOME_TOLERANCE = 0.02
#: Surprise timeouts (s) and the longest run (s).
STALE_AFTER = 0.1
#: An applied torque must be one of the last this many commands (the transport's delay).
RECENT_COMMANDS = 10
#: A command applied later than this after its sample is reported as late (s).
LATE = 0.012
NOT_APPLIED_AFTER = 0.1
MAX_DURATION = 60.0
#: The measured amount of motion may differ from the model's by this factor (an
#: unidentified model); outside it the amount is reported as implausible.
AMOUNT_RANGE = (0.3, 3.0)
#: A hypothesis explains the pulses when its unexplained share (the sum over the two motors'
#: pulses and the two joints of each, :func:`_score`) is at most this, and it is the
#: diagnosis when the next best's is at least ``DECISIVE_FACTOR`` times as large (and
#: ``DECISIVE_MARGIN`` more). A wrong sign or a missing motion costs about 1 or more.
EXPLAINED = 1.0
DECISIVE_FACTOR = 2.0
DECISIVE_MARGIN = 0.5

JOINTS = rig.JOINT_NAMES


@dataclass
class Sample:
    """One joint state: stamp (s), positions (rad), velocities (rad/s), applied torques (N·m)."""

    t: float
    q: Tuple[float, float]
    v: Tuple[float, float] = (0.0, 0.0)
    effort: Tuple[float, float] = (0.0, 0.0)


@dataclass
class Segment:
    """The samples of one step: ``kind`` 'pulse' or 'ramp', the motor (0, 1) and the sign."""

    kind: str
    motor: int
    sign: int
    samples: List[Sample] = field(default_factory=list)
    #: ramps: the torque the procedure commanded at the first motion (N·m), None: no motion
    breakaway: Optional[float] = None

    def arrays(self):
        """Return t (N,), q (N, 2), effort (N, 2) as numpy arrays."""
        t = np.array([s.t for s in self.samples], dtype=float)
        q = np.array([s.q for s in self.samples], dtype=float).reshape(-1, 2)
        u = np.array([s.effort for s in self.samples], dtype=float).reshape(-1, 2)
        return t, q, u


@dataclass(frozen=True)
class Plan:
    """What the procedure does: the doublet, the ramps and the bounds (SI units)."""

    torque: float
    half: float
    predicted_peak: Tuple[float, float]
    ramp_rate: float
    ramp_max: float
    max_angle: float
    resolution: float
    home: Tuple[float, float] = rig.HOME_ANGLES
    home_tolerance: float = HOME_TOLERANCE
    coast: float = COAST
    motion_counts: int = MOTION_COUNTS
    stale_after: float = STALE_AFTER
    not_applied_after: float = NOT_APPLIED_AFTER
    max_duration: float = MAX_DURATION
    ramps: bool = True

    @property
    def window(self) -> float:
        """Return how much of each pulse the diagnosis compares (s): the doublet and its end."""
        return 2.0 * self.half + TRANSIENT

    def summary(self) -> str:
        """Return the plan in one line."""
        return (f'pulses of ±{self.torque:.4g} N·m for 2 × {self.half * 1e3:.0f} ms per motor '
                f'(model peak {self.predicted_peak[0]:.3f} / {self.predicted_peak[1]:.3f} rad), '
                f'breakaway ramps at {self.ramp_rate:g} N·m/s up to {self.ramp_max:.4g} N·m, '
                f'abort beyond {self.max_angle:.3f} rad')


def doublet(torque: float, half: float, t: float) -> float:
    """Return the doublet's torque at ``t`` s from its start: +torque, -torque, then 0."""
    if t < 0.0:
        return 0.0
    if t < half:
        return torque
    if t < 2.0 * half:
        return -torque
    return 0.0


def simulate(model: PlantParams, geometry: FiveBarGeometry, q0, times, torques,
             torque_map=None) -> np.ndarray:
    """
    Return the model's joint angles (N, 2) at ``times`` from rest at ``q0``.

    ``torques[i]`` (N, 2) acts from ``times[i]`` to ``times[i + 1]`` (what the DAQ reports as
    the effort of sample i was written right after its read); ``torque_map(tau) -> tau``
    models a wiring hypothesis between the commanded and the motors' torques.
    """
    plant = FiveBarPlant(model, geometry)
    plant.reset(q=tuple(float(x) for x in q0))
    out = np.empty((len(times), 2))
    out[0] = plant.state.q
    for i in range(1, len(times)):
        tau = torques[i - 1]
        if torque_map is not None:
            tau = torque_map(tau)
        plant.set_torque((float(tau[0]), float(tau[1])))
        plant.advance(max(0.0, float(times[i] - times[i - 1])))
        out[i] = plant.state.q
    return out


def plan_pulses(model: Optional[PlantParams] = None, geometry: Optional[FiveBarGeometry] = None,
                torque_limit: float = 0.1, fraction: float = PULSE_FRACTION,
                target_angle: float = TARGET_ANGLE, max_angle: float = MAX_ANGLE,
                rate_hz: float = rig.RATE_HZ, resolution: float = rig.ENCODER_RESOLUTION,
                home=rig.HOME_ANGLES, ramp_rate: float = RAMP_RATE) -> Plan:
    """
    Return the plan: the longest doublet half in [10, 100] ms whose model peak is in bounds.

    The model's driven joint must move at most ``target_angle`` and every joint stay within
    half of ``max_angle``; ValueError when ``fraction`` is outside (0, 0.2] or when even the
    shortest doublet moves too far (lower ``fraction``).
    """
    if not 0.0 < fraction <= MAX_FRACTION:
        raise ValueError(f'the pulse torque must be more than 0 and at most {MAX_FRACTION:g} '
                         f'of torque_limit, got {fraction:g}')
    if not 0.0 < target_angle < max_angle:
        raise ValueError(f'target angle {target_angle:g} rad must be > 0 and below the bound '
                         f'{max_angle:g} rad')
    model = model or PlantParams()
    geometry = geometry or FiveBarGeometry()
    torque = fraction * torque_limit
    period = 1.0 / rate_hz
    best = None
    n_half = max(1, int(round(MIN_HALF / period)))
    while n_half * period <= MAX_HALF + 1e-9:
        half = n_half * period
        times = np.arange(0.0, 2.0 * half + COAST, period)
        peaks = []
        worst = 0.0
        for k in range(2):
            tau = np.zeros((len(times), 2))
            tau[:, k] = [doublet(torque, half, t) for t in times]
            q = simulate(model, geometry, home, times, tau)
            d = np.abs(q - np.asarray(home)).max(axis=0)
            peaks.append(float(d[k]))
            worst = max(worst, float(d.max()))
        if max(peaks) > target_angle or worst > 0.5 * max_angle:
            break
        best = (half, tuple(peaks))
        n_half += 1
    if best is None:
        raise ValueError(f'even a {n_half * period * 1e3:.0f} ms doublet of {torque:.4g} N·m '
                         f'moves the model more than {target_angle:g} rad: lower the pulse '
                         'fraction')
    return Plan(torque=torque, half=best[0], predicted_peak=best[1], ramp_rate=ramp_rate,
                ramp_max=MAX_FRACTION * torque_limit, max_angle=max_angle,
                resolution=resolution, home=tuple(float(h) for h in home))


class Procedure:
    """
    The commissioning run as a state machine answering joint-state samples (module text).

    ``step(sample)`` returns the torque command (2,) for that sample; :attr:`done` when
    finished (:attr:`aborted` holds the reason of an abort, '' otherwise). The recorded
    :attr:`segments` go to :func:`diagnose`. ``decide_ramps(segments) -> bool`` is asked
    after the pulses whether the ramps are safe (default: :func:`ramps_safe` with ``model``).
    """

    def __init__(self, plan: Plan, decide_ramps=None, log=None):
        """Prepare the run of ``plan``; ``log(text)`` gets a progress line per step."""
        self.plan = plan
        self.decide_ramps = decide_ramps
        self.log = log or (lambda text: None)
        steps = [('pulse', k, s) for k in range(2) for s in (1, -1)]
        self._ramps = [('ramp', k, s) for k in range(2) for s in (1, -1)] if plan.ramps else []
        self._steps = steps
        self.segments: List[Segment] = []
        self.samples: List[Sample] = []
        self.aborted = ''
        self.done = False
        self.noise = 0.0
        self.ramps_skipped = ''
        self._phase = 'check'
        self._t0 = None
        self._phase_t0 = None
        self._start_q = None
        self._command = (0.0, 0.0)
        self._command_since = None   # time the current nonzero command started
        self._last_applied = None    # last time the applied effort matched a nonzero command
        self._zero_since = None      # time since when the command has been zero
        self._segment: Optional[Segment] = None
        self._recent = collections.deque([(0.0, 0.0)], maxlen=RECENT_COMMANDS)
        self._foreign_count = 0
        self._stretch_end = None
        self._issued = collections.deque(maxlen=RECENT_COMMANDS)
        #: the longest time from a command's sample to the sample showing it applied (s)
        self.max_lag = 0.0
        self._pulse_phase = 'plus'
        self._plus = self._minus = 0
        self._coast_t0 = None
        self._n_half = 1
        self._current = None
        self._last = None

    # ------------------------------------------------------------------ helpers
    def _abort(self, reason: str) -> Tuple[float, float]:
        if not self.aborted:
            self.aborted = reason
            self.log(f'aborted: {reason}')
        self.done = True
        self._command = (0.0, 0.0)
        return self._command

    def _at_rest(self, t: float) -> bool:
        """Return whether the encoders moved at most REST_COUNTS (+ noise) over REST_TIME."""
        if t - self._phase_t0 < REST_TIME:
            return False
        window = [s for s in self.samples if s.t >= t - REST_TIME]
        if len(window) < 2:
            return False
        q = np.array([s.q for s in window])
        spread = (q.max(axis=0) - q.min(axis=0)).max()
        return spread <= REST_COUNTS * self.plan.resolution + 6.0 * self.noise + 1e-12

    def _surprise(self, sample: Sample) -> str:
        plan = self.plan
        if not all(map(math.isfinite, tuple(sample.q) + tuple(sample.effort) + (sample.t,))):
            return f'non-finite joint state at t = {sample.t:.3f} s: {sample.q}, {sample.effort}'
        last = self._last
        if last is not None and sample.t - last.t > plan.stale_after:
            return (f'joint states stale: {sample.t - last.t:.3f} s between two samples '
                    f'(more than {plan.stale_after:g} s)')
        self._track_lag(sample)
        if self._start_q is not None:
            dq = np.abs(np.asarray(sample.q) - self._start_q)
            if dq.max() > plan.max_angle:
                j = int(np.argmax(dq))
                late = (f' (the DAQ applied commands up to {self.max_lag * 1e3:.0f} ms after '
                        'the sample they answer: a loaded machine lengthens the pulses; '
                        'retry, or lower --fraction)' if self.max_lag > LATE else '')
                return (f'{JOINTS[j]} moved {dq[j]:.3f} rad from the start, beyond the bound '
                        f'{plan.max_angle:g} rad{late}')
        if sample.t - self._t0 > plan.max_duration:
            return f'the run took longer than {plan.max_duration:g} s'
        applied = np.abs(np.asarray(sample.effort))
        command = self._command
        if applied.max() > 0.0:
            self._last_applied = sample.t
        ended = self._stretch_end
        if ended is not None and sample.t - ended[1] > plan.not_applied_after:
            self._stretch_end = None
            if self._last_applied is None or self._last_applied < ended[0]:
                return ('the output is not applied (effort 0 during and after a pulse: '
                        'e-stop latched, the DAQ watchdog or the DAQ not active)')
        if any(command):
            since = max(self._command_since, self._last_applied or self._command_since)
            if sample.t - since > plan.not_applied_after:
                return (f'the output is not applied (effort 0 for {sample.t - since:.3f} s while '
                        'commanded: e-stop latched, the DAQ watchdog or the DAQ not active)')
        elif applied.max() > 1e-9 and self._zero_since is not None and \
                sample.t - self._zero_since > plan.not_applied_after:
            return self._foreign(sample)
        # a nonzero torque that is none of the recent commands: someone else commands too
        if applied.max() > 1e-9 and not any(
                abs(sample.effort[0] - c[0]) <= 1e-6 and abs(sample.effort[1] - c[1]) <= 1e-6
                for c in self._recent):
            self._foreign_count += 1
            if self._foreign_count > 2:
                return self._foreign(sample)
        else:
            self._foreign_count = 0
        return ''

    def _track_lag(self, sample: Sample) -> None:
        """Update :attr:`max_lag`: how long after a command's sample the DAQ applied it."""
        e0, e1 = sample.effort
        last = self._last
        if last is not None and tuple(last.effort) == (e0, e1):
            return  # only a change of the applied torque tells when a command arrived
        for t, c in reversed(self._issued):
            if abs(e0 - c[0]) <= 1e-6 and abs(e1 - c[1]) <= 1e-6:
                if any(c):
                    self.max_lag = max(self.max_lag, sample.t - t)
                return

    @staticmethod
    def _foreign(sample: Sample) -> str:
        return (f'torque {tuple(round(float(e), 6) for e in sample.effort)} N·m applied that '
                'commissioning did not command: another node drives the motors (stop the '
                'controller)')

    def _set(self, command: Tuple[float, float], t: float) -> Tuple[float, float]:
        was = any(self._command)
        now = any(command)
        if now and not was:
            self._command_since = t
            self._last_applied = None
        if not now and (was or self._zero_since is None):
            self._zero_since = t
        if was and not now:
            self._stretch_end = (self._command_since, t)  # checked: was it ever applied?
        if self._command != (float(command[0]), float(command[1])):
            self._issued.append((t, (float(command[0]), float(command[1]))))
        self._command = (float(command[0]), float(command[1]))
        self._recent.append(self._command)
        return self._command

    def _begin(self, t: float) -> None:
        """Start the next step (or finish)."""
        if not self._steps and self._ramps is not None:
            ramps, self._ramps = self._ramps, None
            decide = self.decide_ramps or (lambda segments: (True, ''))
            ok, why = decide(self.segments)
            if ramps and ok:
                self._steps = ramps
            elif ramps:
                self.ramps_skipped = why
                self.log(f'breakaway ramps skipped: {why}')
        if not self._steps:
            self.done = True
            self._phase = 'done'
            self.log('done')
            return
        kind, motor, sign = self._steps.pop(0)
        self._segment = Segment(kind, motor, sign)
        self.segments.append(self._segment)
        self._current = (kind, motor, sign)
        self._phase = 'run'
        self._phase_t0 = t
        self._pulse_phase = 'plus'
        self._plus = self._minus = 0
        self._coast_t0 = t
        what = 'pulse' if kind == 'pulse' else 'breakaway ramp'
        self.log(f'{what} on motor {motor + 1} ({JOINTS[motor]}), '
                 f'{"positive" if sign > 0 else "negative"}')

    def abort(self, reason: str) -> Tuple[float, float]:
        """Abort from outside (stale joint states, a signal): zero torque, ``reason`` kept."""
        return self._abort(reason)

    # ------------------------------------------------------------------ the cycle
    def step(self, sample: Sample) -> Tuple[float, float]:
        """Record ``sample`` and return the torque command (N·m) that answers it."""
        if self.done:
            return (0.0, 0.0)
        sample = Sample(float(sample.t), tuple(float(x) for x in sample.q),
                        tuple(float(x) for x in sample.v),
                        tuple(float(x) for x in sample.effort))
        if self._t0 is None:
            self._t0 = self._phase_t0 = sample.t
            self._zero_since = sample.t
        why = self._surprise(sample)
        self._last = sample
        self.samples.append(sample)
        if why:
            if self._segment is not None and self._phase == 'run':
                self._segment.samples.append(sample)
            return self._abort(why)
        t = sample.t
        plan = self.plan
        if self._phase == 'check':
            if t - self._t0 < CHECK_TIME:
                return self._set((0.0, 0.0), t)
            q = np.array([s.q for s in self.samples])
            self.noise = float(q.std(axis=0).max())
            off = np.abs(q.mean(axis=0) - np.asarray(plan.home))
            if off.max() > plan.home_tolerance:
                j = int(np.argmax(off))
                return self._abort(
                    f'not at home: {JOINTS[j]} reads {q[-1, j]:.4f} rad, home is '
                    f'{plan.home[j]:.4f} rad (place the device at home and restart the DAQ '
                    'node: its counters start there)')
            spread = (q.max(axis=0) - q.min(axis=0)).max()
            if spread > 3 * plan.resolution + 6.0 * self.noise + 1e-12:
                return self._abort(f'not at rest at the start (the encoders moved '
                                   f'{spread:.4f} rad in {CHECK_TIME:g} s)')
            self._start_q = q.mean(axis=0)
            dt = np.diff([s.t for s in self.samples])
            period = float(np.median(dt)) if dt.size else plan.half
            self._n_half = max(1, int(round(plan.half / period))) if period > 0 else 1
            self.log(f'at home and at rest (noise {self.noise:.2g} rad)')
            self._phase = 'settle'
            self._phase_t0 = t
            return self._set((0.0, 0.0), t)
        if self._phase == 'settle':
            if self._at_rest(t):
                self._begin(t)
                if self.done:
                    return self._set((0.0, 0.0), t)
            elif t - self._phase_t0 > MAX_SETTLE:
                return self._abort(f'the device did not come to rest within {MAX_SETTLE:g} s')
            else:
                return self._set((0.0, 0.0), t)
        # run
        kind, motor, sign = self._current
        segment = self._segment
        segment.samples.append(sample)
        tau = [0.0, 0.0]
        elapsed = t - self._phase_t0
        if kind == 'pulse':
            # the doublet counted in samples the DAQ reports as applied: the transport may
            # delay or bunch the answers, so the negative half lasts until it balanced the
            # positive one (a late switch would otherwise leave the joint running)
            level = plan.torque * sign
            applied = sample.effort[motor]
            if abs(applied - level) <= 1e-9 * max(1.0, abs(level)):
                self._plus += 1
            elif abs(applied + level) <= 1e-9 * max(1.0, abs(level)):
                self._minus += 1
            if self._pulse_phase == 'plus' and self._plus >= self._n_half:
                self._pulse_phase = 'minus'
            # the positive samples applied after the switch measure the transport's delay,
            # and as many negative ones are still to come after the switch to zero
            late = max(0, self._plus - self._n_half)
            if self._pulse_phase == 'minus' and self._minus + late >= self._plus:
                self._pulse_phase = 'coast'
                self._coast_t0 = t
            if self._pulse_phase == 'plus':
                tau[motor] = level
            elif self._pulse_phase == 'minus':
                tau[motor] = -level
            elif t - self._coast_t0 >= plan.coast:
                return self._end_step(t)
        else:
            start = np.asarray(segment.samples[0].q)
            moved = np.abs(np.asarray(sample.q) - start).max()
            threshold = plan.motion_counts * plan.resolution + 6.0 * self.noise
            if moved >= threshold - 1e-12:
                # the torque acting over the last period made it move
                segment.breakaway = abs(self._command[motor])
                self.log(f'motor {motor + 1} broke away at {segment.breakaway:.4g} N·m')
                return self._end_step(t)
            level = plan.ramp_rate * elapsed
            if level > plan.ramp_max:
                self.log(f'motor {motor + 1}: no motion up to {plan.ramp_max:.4g} N·m')
                return self._end_step(t)
            tau[motor] = sign * level
        return self._set(tuple(tau), t)

    def _end_step(self, t: float) -> Tuple[float, float]:
        self._phase = 'settle'
        self._phase_t0 = t
        return self._set((0.0, 0.0), t)


# --------------------------------------------------------------------------- diagnosis
@dataclass(frozen=True)
class Hypothesis:
    """A wiring hypothesis: encoder signs, motor signs, swapped outputs, dead parts."""

    name: str
    encoder: Tuple[int, int] = (1, 1)
    motor: Tuple[int, int] = (1, 1)
    swap: bool = False
    dead_encoder: int = -1
    dead_amplifier: int = -1

    def torque_map(self, tau):
        """Return the motors' torques for the commanded ``tau`` under this hypothesis."""
        t0, t1 = float(tau[0]), float(tau[1])
        if self.swap:
            t0, t1 = t1, t0
        out = [t0 * self.motor[0], t1 * self.motor[1]]
        if self.dead_amplifier >= 0:
            out[self.dead_amplifier] = 0.0
        return out

    def driven(self, channel: int) -> int:
        """Return the joint that output ``channel`` drives (-1: none, a dead amplifier)."""
        motor = 1 - channel if self.swap else channel
        return -1 if self.dead_amplifier == motor else motor

    @property
    def torque_key(self):
        """Return what decides the simulation (hypotheses with the same key share it)."""
        return (self.motor, self.swap, self.dead_amplifier)

    def true_start(self, measured, home) -> np.ndarray:
        """Return where the joints are when the encoders read ``measured`` (from ``home``)."""
        out = np.asarray(home, dtype=float) + (np.asarray(measured, dtype=float) - home) * \
            np.asarray(self.encoder, dtype=float)
        if self.dead_encoder >= 0:
            out[self.dead_encoder] = home[self.dead_encoder]
        return out

    def measure(self, travel: np.ndarray) -> np.ndarray:
        """Return what the encoders count for the joints' ``travel`` (N, 2)."""
        out = travel * np.asarray(self.encoder, dtype=float)
        if self.dead_encoder >= 0:
            out[:, self.dead_encoder] = 0.0
        return out


HYPOTHESES = (
    Hypothesis('ok'),
    Hypothesis('encoder_sign_0', encoder=(-1, 1)),
    Hypothesis('encoder_sign_1', encoder=(1, -1)),
    Hypothesis('encoder_sign_both', encoder=(-1, -1)),
    Hypothesis('motor_reversed_0', motor=(-1, 1)),
    Hypothesis('motor_reversed_1', motor=(1, -1)),
    Hypothesis('swap_outputs', swap=True),
    Hypothesis('dead_encoder_0', dead_encoder=0),
    Hypothesis('dead_encoder_1', dead_encoder=1),
    Hypothesis('dead_amplifier_0', dead_amplifier=0),
    Hypothesis('dead_amplifier_1', dead_amplifier=1),
)


@dataclass
class Diagnosis:
    """The outcome: passed, the one-line diagnosis, the fault's name and the findings."""

    passed: bool
    line: str
    fault: str
    findings: Dict = field(default_factory=dict)

    def to_dict(self) -> Dict:
        """Return plain data (for the result file)."""
        return {'passed': bool(self.passed), 'diagnosis': self.line, 'fault': self.fault,
                'findings': self.findings}


def _wiring_text(wiring, name, default):
    value = (wiring or {}).get(name, default)
    if isinstance(value, (list, tuple)):
        return '[' + ', '.join(str(v) for v in value) + ']'
    return str(value)


def _flip(values, index):
    out = list(values)
    out[index] = -out[index]
    return '[' + ', '.join(str(v) for v in out) + ']'


def _fault_line(name: str, wiring) -> str:
    """Return the one-line diagnosis of hypothesis ``name`` naming what to change."""
    signs = list((wiring or {}).get('encoder_signs', (1, 1)))
    channels = list((wiring or {}).get('ao_channels', rig.AO_CHANNELS))
    counters = list((wiring or {}).get('encoder_counters', rig.ENCODER_COUNTERS))
    if name.startswith('encoder_sign_') and name != 'encoder_sign_both':
        j = int(name[-1])
        return (f'encoder of {JOINTS[j]} counts backwards (its own pulse and its coupled '
                f'motion both reversed): set encoder_signs: {_flip(signs, j)} (was '
                f'{_wiring_text(wiring, "encoder_signs", (1, 1))})')
    if name == 'encoder_sign_both':
        both = '[' + ', '.join(str(-s) for s in signs) + ']'
        return (f'both joints move against every command: both encoders count backwards, set '
                f'encoder_signs: {both} (was {_wiring_text(wiring, "encoder_signs", (1, 1))}); '
                'or both motors are wired backwards (swap both motors\' leads) - motion alone '
                'cannot tell these apart')
    if name.startswith('motor_reversed_'):
        k = int(name[-1])
        return (f'motor {k + 1} is wired backwards ({JOINTS[k]} and the coupled '
                f'{JOINTS[1 - k]} both move against its command, the encoders are right): '
                f'swap motor {k + 1}\'s leads at amplifier {k + 1} (no daq_node parameter '
                'reverses an output; do not change encoder_signs)')
    if name == 'swap_outputs':
        swapped = f'[{channels[1]}, {channels[0]}]'
        return (f'swapped channel pair: motor 1\'s command moves theta2 and motor 2\'s moves '
                f'theta1: set ao_channels: {swapped} (was [{channels[0]}, {channels[1]}]); '
                f'if the outputs are known right, the encoders are swapped: set '
                f'encoder_counters: [{counters[1]}, {counters[0]}]')
    if name.startswith('dead_encoder_'):
        j = int(name[-1])
        pair = ', '.join((wiring or {}).get('encoder_terminals', ())[2 * j:2 * j + 2]) or \
            ', '.join(rig.ENCODER_TERMINALS[j])
        return (f'encoder of {JOINTS[j]} is dead: no counts while its motor drives it (the '
                f'coupled joint moved): check the encoder cable and power, encoder_counters'
                f'[{j}] ({counters[j]}) and its encoder_terminals ({pair})')
    if name.startswith('dead_amplifier_'):
        k = int(name[-1])
        return (f'amplifier {k + 1} is dead: motor {k + 1} gives no motion (the other motor '
                f'moves {JOINTS[k]} as coupled, so its encoder counts): check amplifier {k + 1}'
                f'\'s power and enable, and that ao_channels[{k}] ({channels[k]}) is wired to '
                'it')
    return name


def _score(hypothesis: 'Hypothesis', meas: Dict[int, list], pred: Dict[int, list],
           floor: float):
    """
    Return (unexplained share, per-motor raw amount) of one hypothesis.

    Per output channel and per joint, the measured motion is compared with the predicted one
    after a scale: in ``AMOUNT_RANGE`` for the joint the hypothesis says it drives (it must
    move, by a plausible amount), in [0, its upper end] for the coupled one (its friction may
    hold it, but it cannot move the other way), which is compared only until the driven
    joint's predicted peak (later its motion is friction's more than the coupling's). The
    residual is taken relative to the larger of the two motions, so a motion where none is
    predicted, a wrong sign, and a missing motion of the driven joint each cost about 1; it is
    ignored where both are below ``floor`` (rad² per sample: the counts' size and the noise).
    The share is the sum of the four.
    """
    lo, hi = AMOUNT_RANGE
    share = 0.0
    amounts = {}
    for k in (0, 1):
        if not meas.get(k):
            continue
        p_all = np.concatenate(pred[k])
        driven = hypothesis.driven(k)
        m_all = np.concatenate(meas[k])
        amounts[k] = _ratio(m_all[:, k], p_all[:, k])
        for j in (0, 1):
            if j == driven:
                m = m_all[:, j]
                p = p_all[:, j]
                low = lo
            else:
                # the coupled joint until the driven one's predicted peak: later its motion is
                # friction's (it stops, or creeps back) more than the inertial coupling's
                parts = []
                for mk, pk in zip(meas[k], pred[k]):
                    end = int(np.argmax(np.abs(pk[:, driven]))) + 1 if driven >= 0 else len(pk)
                    parts.append((mk[:end, j], pk[:end, j]))
                m = np.concatenate([a for a, _ in parts])
                p = np.concatenate([b for _, b in parts])
                low = 0.0
            raw = _ratio(m, p)
            alpha = min(hi, max(low, raw)) if math.isfinite(raw) else low
            mm = float(m @ m)
            ap = alpha * alpha * float(p @ p)
            scale = max(mm, ap)
            if scale <= floor * len(m):
                continue
            share += float(((m - alpha * p) ** 2).sum()) / scale
    return share, amounts


def _ratio(m: np.ndarray, p: np.ndarray) -> float:
    pp = float(p @ p)
    return float(m @ p) / pp if pp > 1e-18 else math.nan


def _quantum(values: np.ndarray) -> float:
    """Return the smallest step between distinct readings (the counts' size), NaN if none."""
    u = np.unique(np.round(values, 12))
    d = np.diff(u)
    d = d[d > 1e-9]
    return float(d.min()) if d.size else math.nan


def pulse_fits(segments: Sequence[Segment], model: PlantParams, geometry: FiveBarGeometry,
               home=rig.HOME_ANGLES, resolution: float = rig.ENCODER_RESOLUTION,
               noise: float = 0.0, window: Optional[float] = None):
    """
    Return {hypothesis name: (unexplained share, amounts)} and the measured/predicted motion.

    The pulses are simulated from each segment's start under each hypothesis (shared when
    the torques and the start are the same) and compared with the measured motion over the
    first ``window`` s of each (the doublet and its end: where a joint comes to rest after it
    depends on friction more than on the wiring), after a scale (:func:`_score`).
    """
    pulses = [s for s in segments if s.kind == 'pulse' and len(s.samples) >= 3]
    floor = (2.0 * resolution + 3.0 * noise) ** 2
    meas = {}
    sims = {}
    keys = {}
    home = np.asarray(home, dtype=float)
    for index, seg in enumerate(pulses):
        t, q, u = seg.arrays()
        if window is not None:
            driven = np.flatnonzero(np.abs(u).max(axis=1) > 0.0)
            end = (t[driven[-1]] - t[0] + TRANSIENT) if driven.size else window
            keep = t - t[0] <= max(window, end) + 1e-9
            t, q, u = t[keep], q[keep], u[keep]
        meas.setdefault(seg.motor, []).append(q - q[0])
        for hyp in HYPOTHESES:
            start = hyp.true_start(q[0], home)
            key = (index, hyp.torque_key, tuple(start))
            if key not in sims:
                sims[key] = simulate(model, geometry, start, t, u, hyp.torque_map) - start
            keys[(index, hyp.name)] = key
    scores = {}
    predicted = {}
    for hyp in HYPOTHESES:
        pred = {}
        for index, seg in enumerate(pulses):
            pred.setdefault(seg.motor, []).append(hyp.measure(sims[keys[(index, hyp.name)]]))
        predicted[hyp.name] = pred
        scores[hyp.name] = _score(hyp, meas, pred, floor)
    return scores, meas, predicted


def ramps_safe(plan: Plan):
    """
    Return ``decide_ramps`` for :class:`Procedure`: ramps only when both encoders counted.

    A ramp runs until an encoder moves; with a dead encoder it could move the mechanism
    unseen. Both encoders counting in the pulses (a dead amplifier's joint still moves as the
    other motor's pulse couples into it) makes every ramp end at the first motion. Cheap, so it
    can be called between two samples.
    """
    def decide(segments):
        moved = [0.0, 0.0]
        for seg in segments:
            if seg.kind != 'pulse' or len(seg.samples) < 2:
                continue
            q = np.array([s.q for s in seg.samples])
            d = np.abs(q - q[0]).max(axis=0)
            moved = [max(moved[j], float(d[j])) for j in range(2)]
        threshold = plan.motion_counts * plan.resolution
        dead = [JOINTS[j] for j in range(2) if moved[j] < threshold]
        if dead:
            return False, (f'{" and ".join(dead)} counted no motion in the pulses (a ramp could '
                           'move the mechanism unseen)')
        return True, ''
    return decide


def diagnose(segments: Sequence[Segment], model: Optional[PlantParams] = None,
             geometry: Optional[FiveBarGeometry] = None, plan: Optional[Plan] = None,
             wiring: Optional[Dict] = None, aborted: str = '', ramps_skipped: str = '',
             counts_per_rev: int = rig.COUNTS_PER_REV, noise: float = 0.0) -> Diagnosis:
    """
    Return the :class:`Diagnosis` of a commissioning run (see the module text).

    ``wiring``: the DAQ's parameters (``encoder_signs``, ``ao_channels``, ...) the line
    names; ``aborted``: the procedure's abort reason (the run fails with it); ``noise``: the
    encoder noise the procedure measured at rest (rad).
    """
    model = model or PlantParams()
    geometry = geometry or FiveBarGeometry()
    resolution = 2.0 * math.pi / counts_per_rev
    findings: Dict = {}
    if plan is not None:
        findings['plan'] = plan.summary()
    scores, meas, predicted = pulse_fits(segments, model, geometry,
                                         plan.home if plan else rig.HOME_ANGLES, resolution,
                                         noise, plan.window if plan else None)
    findings['hypotheses'] = {name: round(float(s[0]), 4) for name, s in
                              sorted(scores.items(), key=lambda item: item[1][0])}
    # counts per radian: the counts' size seen (not with noise on the readings)
    all_q = [s.q for seg in segments for s in seg.samples]
    counts = {}
    if all_q and noise < 0.1 * resolution:
        q = np.array(all_q)
        for j in range(2):
            step = _quantum(q[:, j])
            counts[JOINTS[j]] = {
                'configured_counts_per_rad': round(1.0 / resolution, 2),
                'seen_counts_per_rad': (round(1.0 / step, 2) if math.isfinite(step)
                                        else None)}
    findings['counts'] = counts
    if aborted:
        line = f'commissioning aborted: {aborted}'
        return Diagnosis(False, line, 'aborted', findings)
    if not meas:
        return Diagnosis(False, 'commissioning recorded no pulse', 'no_data', findings)
    moved = max(float(np.abs(x).max()) for xs in meas.values() for x in xs)
    expected = max(plan.predicted_peak) if plan else 0.01
    if moved < max(3 * resolution, 0.05 * expected):
        return Diagnosis(
            False, f'no encoder moved on any pulse (largest motion {moved:.2g} rad for a '
            f'predicted {expected:.2g} rad): amplifiers disabled or dead, or both encoders '
            f'dead: check the enable line (enable_line '
            f'{_wiring_text(wiring, "enable_line", rig.ENABLE_LINE)}), the amplifiers\' '
            'power, then the encoder wiring (encoder_counters)',
            'no_motion', findings)
    ranked = sorted(scores, key=lambda n: scores[n][0])
    best, second = ranked[0], ranked[1]
    r_best, r_second = scores[best][0], scores[second][0]
    amounts = scores[best][1]
    findings['best'] = best
    if r_best > EXPLAINED:
        return Diagnosis(
            False, f'the pulses match no single wiring fault (best: {best}, unexplained share '
            f'{r_best:.2f}): check the wiring by hand, one motor and one encoder at a time',
            'unexplained', findings)
    if r_second < max(DECISIVE_FACTOR * r_best, r_best + DECISIVE_MARGIN):
        pair = {best, second}
        for j in (0, 1):
            if pair == {f'dead_encoder_{j}', f'dead_amplifier_{j}'}:
                counters = list((wiring or {}).get('encoder_counters', rig.ENCODER_COUNTERS))
                channels = list((wiring or {}).get('ao_channels', rig.AO_CHANNELS))
                return Diagnosis(
                    False, f'{JOINTS[j]} never moved: amplifier {j + 1} is dead (check its power, '
                    f'enable and ao_channels[{j}] ({channels[j]})) or the encoder of {JOINTS[j]} '
                    f'is (check encoder_counters[{j}] ({counters[j]}) and its cable); the coupled '
                    f'motion was too small to tell: turn {JOINTS[j]} by hand and watch '
                    '/joint_states', f'dead_amplifier_or_encoder_{j}', findings)
        return Diagnosis(
            False, f'ambiguous: {best} (unexplained share {r_best:.2f}) and {second} '
            f'({r_second:.2f}) explain the pulses alike: repeat with larger pulses '
            '(--fraction, --target-angle) or check by hand', 'ambiguous', findings)
    # amount and coupling, per motor, under the best hypothesis
    motors = {}
    pred = predicted[best]
    for k in (0, 1):
        if k not in meas:
            continue
        m = np.concatenate(meas[k])
        p = np.concatenate(pred[k])
        own, other = k, 1 - k
        entry = {'amount': (round(amounts[k], 3) if math.isfinite(amounts.get(k, math.nan))
                            else None)}
        entry['own_ratio'] = _round(_ratio(m[:, own], p[:, own]))
        entry['coupling_ratio'] = _round(_ratio(m[:, other], p[:, other]))
        entry['peak_measured_rad'] = [round(float(x), 5) for x in np.abs(m).max(axis=0)]
        entry['peak_model_rad'] = [round(float(x), 5) for x in np.abs(p).max(axis=0)]
        motors[f'motor{k + 1}'] = entry
    findings['motors'] = motors
    # breakaway
    breakaway = {}
    for k in (0, 1):
        ramps = [s for s in segments if s.kind == 'ramp' and s.motor == k]
        values = [s.breakaway for s in ramps]
        breakaway[f'motor{k + 1}'] = {
            'measured_nm': [None if v is None else round(float(v), 6) for v in values],
            'model_static_nm': round(float(model.static_friction[k]), 6)}
    findings['breakaway'] = breakaway
    if ramps_skipped:
        findings['ramps_skipped'] = ramps_skipped
    if best != 'ok':
        return Diagnosis(False, _fault_line(best, wiring), best, findings)
    lo, hi = AMOUNT_RANGE
    for k in (0, 1):
        a = amounts.get(k, math.nan)
        if not (lo <= a <= hi):
            ppr = (wiring or {}).get('pulses_per_rev', rig.PULSES_PER_REV)
            return Diagnosis(
                False, f'motor {k + 1} moves {JOINTS[k]} {a:.2f} times the model\'s amount for '
                f'{plan.torque if plan else 0:.4g} N·m (plausible {lo:g}..{hi:g}): check '
                f'volts_per_nm (amplifier gain) and pulses_per_rev ({ppr}; counts per radian '
                'seen in the findings), or identify the plant (plant.*)', 'amount', findings)
    for k in (0, 1):
        values = breakaway[f'motor{k + 1}']['measured_nm']
        if not values or any(v is None for v in values):
            limit = plan.ramp_max if plan else 0.0
            return Diagnosis(
                False, f'motor {k + 1} did not break away up to {limit:.4g} N·m in a ramp: '
                'mechanism jammed or amplifier current-limited: check it by hand',
                'no_breakaway', findings)
    text = ', '.join(
        f'motor {k + 1}: amount {amounts[k]:.2f}, coupling '
        f'{motors[f"motor{k + 1}"]["coupling_ratio"]}, breakaway '
        f'{np.mean(breakaway[f"motor{k + 1}"]["measured_nm"]) * 1e3:.2f} mN·m'
        for k in (0, 1))
    return Diagnosis(True, f'commissioning passed: {text}', 'ok', findings)


def _round(x: float):
    return round(x, 3) if math.isfinite(x) else None


def run_on_hardware(hardware, procedure: Procedure, rate_hz: float = rig.RATE_HZ,
                    delay: int = 1, max_samples: int = 100_000) -> Procedure:
    """
    Drive ``procedure`` on a started, enabled `HardwareInterface` in lock-step (offline).

    Each cycle reads, writes the command of ``delay`` cycles ago (1: the answer to the
    previous sample, as over ROS) and gives the procedure the sample with the torque just
    applied as its effort. Ends with 0 torque written.
    """
    pending = [(0.0, 0.0)] * delay
    period = 1.0 / rate_hz
    prev = None
    t = 0.0
    try:
        for _ in range(max_samples):
            q = hardware.read_positions()
            applied = hardware.write_torques(pending[0] if delay else (0.0, 0.0))
            v = (0.0, 0.0) if prev is None else tuple((q - prev) / period)
            prev = np.array(q)
            command = procedure.step(Sample(t, tuple(q), v, tuple(applied)))
            if delay:
                pending = pending[1:] + [command]
            else:
                hardware.write_torques(command)
            t += period
            if procedure.done:
                break
    finally:
        hardware.write_torques((0.0, 0.0))
    return procedure
