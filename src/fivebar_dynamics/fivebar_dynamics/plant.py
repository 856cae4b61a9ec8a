"""
Rigid-body dynamics of the five-bar, for the fake hardware and offline studies.

Plain Python, no ROS. The generalized coordinates are the motor angles q = (θ1, θ2); the passive
joints follow from the loop closure. The equations of motion are

    M(q) q̈ + C(q, q̇) q̇ + g(q) = τ − τ_friction + τ_stops + Jᵀ F_ext

with M assembled from the mass, centre-of-mass position and inertia of the four links, an
optional point mass at the end-effector and the rotor inertia of both (direct-drive) motors.

Kinematics: the loop closure is `fivebar_kinematics.kinematics.make_chain` (its module docstring
has the derivation): positions A, B, E, the distal directions u(ψ2), u(ψ3), D = sin(ψ3 − ψ2),
dψ/dq and the Jacobian J, in plain floats, with the plant's ``min_distal_sine`` floor and the
continuation through unassembled postures. The hot loop calls it once per substep
(`FiveBarPlant.chain`) and writes no kinematics of its own but the second-order terms:
differentiating the loop closure once more with q̈ = 0 gives the velocity-product angular
accelerations (u(φ) = (cos φ, sin φ), n(φ) = (−sin φ, cos φ))

    ψ̈2⁰ = r·u(ψ3) / (l2 D),  ψ̈3⁰ = r·u(ψ2) / (l3 D),
    r = l1 θ̇1² u(θ1) − l4 θ̇2² u(θ2) + l2 ψ̇2² u(ψ2) − l3 ψ̇3² u(ψ3),

with D, here as in dψ/dq and J, the guarded ±max(|D|, min_distal_sine); the external force acts
through that same J, so its power balances against the inertia built from the same ratios.

Inertia. Each link i has mass m_i, first moment S_i = m_i c_i and second moment
K_i = I_i + m_i c_i² about its proximal joint (c_i: distance of the centre of mass from that
joint along the link). M = Σ m_i J_ciᵀ J_ci + I_i J_ωiᵀ J_ωi, written with S and K. The
Coriolis/centripetal vector C(q, q̇) q̇ is computed with Kane's method as the generalized
inertia force of the velocity-product accelerations (the accelerations of every body at q̈ = 0):
this is the same vector as the Christoffel form ½(∂M/∂q …) for a holonomic system, and the test
suite checks it against Christoffel symbols from central differences of M, and checks that the
plant's loop closure agrees with the library's array functions.

Friction, per motor joint: viscous b·q̇ plus a stick-slip Coulomb model (Karnopp, resolved at
velocity level). A joint whose speed is below ``stick_velocity``, or whose speed the kinetic
friction would reverse within the substep, is a stick candidate: the friction torque is the one
that brings it exactly to rest at the end of the substep, as long as that torque is within
±static friction; otherwise the joint slips and the friction saturates at the static value
(inside the band) or equals the Coulomb value (outside it). Both joints are resolved together
through the coupled mass matrix. There is no velocity band to chatter in: a stuck joint stays
exactly still.

Stops and guards. Beyond each joint limit of the geometry a stiff spring-damper acts (it only
pushes). The distance |AB| between the two elbows is kept inside
[|l2 − l3| + elbow_clearance, l2 + l3 − stretch_margin] by another spring-damper: the elbow
joints collide on the real rig, and the bound keeps the mechanism away from the type-2
singularities where the distal links become collinear (D → 0, M → ∞). The upper bound is
reached inside the joint limits: |AB| = l0 + l1 + l4 = 0.24 m = l2 + l3 at θ1 = 180°, θ2 = 0°
(all four links on the x axis), the stretched posture. In the integrator these
spring-dampers enter implicitly (backward Euler: M + h·C + h²·K and f − (C + h·K) q̇ while one
pushes), so a stop that is stiff for the substep cannot pump energy.

Rigid end stops behind them, for forces that overpower a spring: each joint at its limit ±
``stop_travel``, |AB| at half the clearance and half the margin. A posture past one is put back
onto it and the impact taken as an impulse along the stop's normal in the metric of M, with
restitution ``stop_restitution`` <= 1, scaled down where the corrected state would hold more
energy than the one that went past the stop: a stop never adds energy. Between the rigid elbow
stops |sin(ψ3 − ψ2)| stays above ``min_distal_sine`` (checked on construction), so the floor
max(|D|, min_distal_sine) in the velocity ratios, which is not conservative, never acts on the
simulation (it remains for inspection calls at arbitrary postures, where M stays bounded). A
speed cap (:data:`MAX_STEP_ANGLE` per substep, 200 rad/s at 4 kHz) only removes kinetic energy;
the hand force saturates at ``max_external_force`` and torques beyond :data:`MAX_TORQUE` are
refused, so the state stays finite under any input the plant accepts. The chain-stretched
(type-1) singularities need no guard, M stays finite there and only the end-effector force
loses authority.

Integration: semi-implicit (symplectic) Euler at a fixed substep, independent of how the plant
is advanced; `advance` integrates whole substeps and carries the remainder to the next call.
Coasts and falls into the stretched posture without friction or input gain at most 2.5 % of the
energy in motion at 4 kHz, 4x less at 16 kHz (first order in the substep; tested).
"""

from dataclasses import dataclass, field, fields
import math
import random
from typing import Optional, Tuple

from fivebar_parameters.spec import ParameterError
from fivebar_kinematics import rig
from fivebar_kinematics.geometry import FiveBarGeometry
from fivebar_kinematics.kinematics import FiveBarKinematics, make_chain
import numpy as np

from .params import PLANT_SPEC


#: A joint moves at most this far in one substep (rad): the speed cap, 200 rad/s at 4 kHz,
#: far above what the rig's motors reach in its workspace; it keeps the state finite under
#: any input the plant accepts, and only ever removes kinetic energy.
MAX_STEP_ANGLE = 0.05

#: Largest motor torque the plant accepts (N·m); the rig's clamp is about 0.1 N·m.
MAX_TORQUE = 1e3


def _distal_sine(l2, l3, d):
    """Return |sin(ψ3 − ψ2)| of the triangle A, B, E with |AB| = d: d·h / (l2·l3)."""
    along = (l2 * l2 - l3 * l3 + d * d) / (2.0 * d)
    h2 = l2 * l2 - along * along
    return d * math.sqrt(h2) / (l2 * l3) if h2 > 0.0 else 0.0


class PlantError(RuntimeError):
    """The simulation reached a state it cannot continue from (should not happen)."""


@dataclass(frozen=True)
class PlantParams:
    """
    Physical parameters of the simulated rig (SI units); validated on construction.

    Link numbering follows the thesis: link 1 is motor 1's proximal link (O→A), link 2 the
    distal link from A to the end-effector, link 3 the distal link from B, link 4 motor 2's
    proximal link (C→B). Per-link tuples are (link 1, link 2, link 3, link 4); per-joint tuples
    are (theta1, theta2). The defaults and the reasoning behind them are in the package README.

    Inertia:
      link_mass (kg); link_com (m): distance of each link's centre of mass from its proximal
      joint, along the link; link_inertia (kg·m²): about the centre of mass, normal to the
      plane; rotor_inertia (kg·m²): each motor's rotor and hub (direct drive, no gearing);
      end_effector_mass (kg): point mass at E (handle, pen).
    Friction, at each motor joint:
      viscous_friction (N·m·s/rad); coulomb_friction (N·m, kinetic); static_friction (N·m,
      breakaway, >= coulomb); stick_velocity (rad/s): the Karnopp stick band.
    Gravity:
      gravity_direction: None (the rig lies flat, default) or a nonzero in-plane vector, e.g.
      (0, -1) for a vertical rig (normalised here); gravity (m/s²): its magnitude.
    Stops and guards:
      stop_stiffness (N·m/rad), stop_damping (N·m·s/rad): spring-damper beyond each joint limit;
      elbow_clearance (m): the elbow distance |AB| is kept above |l2 − l3| + elbow_clearance
      (the elbow joints' housings collide; it also keeps the distal links from folding onto
      each other); stretch_margin (m): |AB| is kept below l2 + l3 − stretch_margin (distal
      links not fully stretched); elbow_stop_stiffness (N/m), elbow_stop_damping (N·s/m): the
      spring-damper doing both;
      stop_travel (rad): how far past a joint limit the soft stop yields before the rigid end
      stop; stop_restitution (0..1): coefficient of restitution of the rigid stops (joint
      limits + stop_travel, and |AB| at half the clearance and margin); min_distal_sine: floor
      of |sin(ψ3 − ψ2)| in the velocity ratios (last resort of the inspection calls: between
      the rigid elbow stops |sin(ψ3 − ψ2)| stays above it, checked on construction).
    Inputs, integration and disturbance:
      max_external_force (N): the simulated hand's largest force (a larger one is saturated
      to this magnitude); substep_hz (Hz, >= 2000): fixed physics rate; torque_noise (N·m):
      standard deviation of a Gaussian disturbance torque drawn per joint and substep (seeded;
      default 0).
    """

    link_mass: Tuple[float, float, float, float] = (0.012, 0.008, 0.008, 0.012)
    link_com: Tuple[float, float, float, float] = (0.037, 0.060, 0.060, 0.037)
    link_inertia: Tuple[float, float, float, float] = (1.4e-5, 9.6e-6, 9.6e-6, 1.4e-5)
    rotor_inertia: Tuple[float, float] = (5.0e-6, 5.0e-6)
    end_effector_mass: float = 0.005
    viscous_friction: Tuple[float, float] = (8.0e-4, 8.0e-4)
    coulomb_friction: Tuple[float, float] = (1.5e-3, 1.5e-3)
    static_friction: Tuple[float, float] = (1.7e-3, 1.7e-3)
    stick_velocity: float = 1.0e-3
    gravity_direction: Optional[Tuple[float, float]] = None
    gravity: float = 9.81
    stop_stiffness: float = 50.0
    stop_damping: float = 0.1
    stop_travel: float = 0.05
    stop_restitution: float = 0.0
    elbow_clearance: float = 0.02
    stretch_margin: float = 0.002
    elbow_stop_stiffness: float = 3000.0
    elbow_stop_damping: float = 8.0
    min_distal_sine: float = 0.02
    substep_hz: float = 4000.0
    max_external_force: float = 50.0
    torque_noise: float = 0.0

    def __post_init__(self):
        """Validate and normalise every field from PLANT_SPEC; ValueError naming the bad one."""
        values = {f.name: getattr(self, f.name) for f in fields(self)}
        if values['gravity_direction'] is None:
            values['gravity_direction'] = (0.0, 0.0)
        for param in PLANT_SPEC:  # a per-joint value given once holds for both joints
            value = values[param.name]
            if param.length == 2 and isinstance(value, (int, float)) \
                    and not isinstance(value, bool):
                values[param.name] = (value, value)
        try:
            out = PLANT_SPEC.validate(values)
        except ParameterError as error:
            raise ValueError(f'PlantParams.{error}') from None
        gd = out['gravity_direction']
        norm = math.hypot(*gd)
        out['gravity_direction'] = None if norm == 0.0 else (gd[0] / norm, gd[1] / norm)
        for name, value in out.items():
            object.__setattr__(self, name, value)

    @classmethod
    def field_names(cls):
        """Return the parameter names in declaration order."""
        return tuple(f.name for f in fields(cls))

    @classmethod
    def from_dict(cls, values):
        """
        Build from a mapping (e.g. ROS parameters); unknown keys raise ValueError.

        ``gravity_direction`` may be given as an empty list or [0, 0] to mean no gravity.
        """
        unknown = sorted(set(values) - set(cls.field_names()))
        if unknown:
            raise ValueError(f'PlantParams: unknown parameter(s) {unknown}; '
                             f'known: {list(cls.field_names())}')
        kwargs = dict(values)
        gd = kwargs.get('gravity_direction', None)
        if gd is not None and (len(gd) == 0 or all(float(v) == 0.0 for v in gd)):
            kwargs['gravity_direction'] = None
        return cls(**kwargs)

    def to_dict(self):
        """Return the parameters as plain lists and floats (ROS-parameter friendly)."""
        out = {}
        for f in fields(self):
            value = getattr(self, f.name)
            out[f.name] = list(value) if isinstance(value, tuple) else value
        if out['gravity_direction'] is None:
            out['gravity_direction'] = [0.0, 0.0]
        return out


@dataclass(frozen=True)
class PlantState:
    """Snapshot of the plant: motor angles q (rad), velocities qd (rad/s), time t (s)."""

    q: np.ndarray = field(default_factory=lambda: np.array(rig.HOME_ANGLES))
    qd: np.ndarray = field(default_factory=lambda: np.zeros(2))
    t: float = 0.0


def _finite_pair(name, value):
    try:
        arr = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise ValueError(f'{name} must be two numbers, got {value!r}') from None
    if arr.shape != (2,):
        raise ValueError(f'{name} must have 2 elements, got {arr.size}')
    if not np.all(np.isfinite(arr)):
        raise ValueError(f'{name} must be finite, got {arr.tolist()}')
    return float(arr[0]), float(arr[1])


class FiveBarPlant:
    """
    The five-bar as a simulated mechanical plant driven by motor torques (no ROS).

    ``params``: `PlantParams` (defaults: the thesis rig, see the README); ``geometry``:
    `FiveBarGeometry` (defaults: the thesis device; its joint limits are the mechanical stops);
    ``seed``: seeds the optional torque noise, so a run is reproducible.

    Inputs are held (zero-order hold) until changed: `set_torque` (N·m at the motor shafts)
    and `set_external_force` (N at the end-effector, base frame). `advance(duration)` integrates.
    """

    def __init__(self, params: Optional[PlantParams] = None,
                 geometry: Optional[FiveBarGeometry] = None, seed: int = 0):
        """Build the plant at rest at the home posture (90°, 90°)."""
        self.params = params if params is not None else PlantParams()
        if not isinstance(self.params, PlantParams):
            raise TypeError(f'params must be PlantParams, got {type(params).__name__}')
        self.geometry = geometry if geometry is not None else FiveBarGeometry()
        self.kinematics = FiveBarKinematics(self.geometry)
        g = self.geometry
        p = self.params
        lengths = (g.l1, g.l2, g.l3, g.l4)
        for i, (c, length) in enumerate(zip(p.link_com, lengths)):
            if c > length:
                raise ValueError(f'PlantParams.link_com[{i}] = {c} m lies beyond link {i + 1} '
                                 f'(length {length} m)')
        self._l = (g.l0, g.l1, g.l2, g.l3, g.l4)
        #: the loop closure the dynamics evaluate: ``make_chain`` of the geometry with the
        #: ``min_distal_sine`` floor (plain floats; see ``fivebar_kinematics.kinematics``)
        self.chain = make_chain(g, p.min_distal_sine, continuation=True)
        m1, m2, m3, m4 = p.link_mass
        c1, c2, c3, c4 = p.link_com
        i1, i2, i3, i4 = p.link_inertia
        me = p.end_effector_mass
        l2 = g.l2
        # Link 2 carries the end-effector mass at its far end (distance l2 from A).
        self._m2 = m2 + me
        self._m3 = m3
        self._s = (m1 * c1, m2 * c2 + me * l2, m3 * c3, m4 * c4)
        self._k = (i1 + m1 * c1 * c1 + p.rotor_inertia[0],
                   i2 + m2 * c2 * c2 + me * l2 * l2,
                   i3 + m3 * c3 * c3,
                   i4 + m4 * c4 * c4 + p.rotor_inertia[1])
        if p.gravity_direction is None or p.gravity == 0.0:
            self._gx = self._gy = 0.0
            self._gravity_on = False
        else:
            self._gx = p.gravity * p.gravity_direction[0]
            self._gy = p.gravity * p.gravity_direction[1]
            self._gravity_on = True
        self._lims = (g.theta1_min, g.theta1_max, g.theta2_min, g.theta2_max)
        self._dlo = abs(g.l2 - g.l3) + p.elbow_clearance
        self._dhi = g.l2 + g.l3 - p.stretch_margin
        if self._dlo >= self._dhi:
            raise ValueError(f'PlantParams.elbow_clearance = {p.elbow_clearance} m and '
                             f'stretch_margin = {p.stretch_margin} m leave no admissible elbow '
                             'distance for this geometry')
        # the rigid end stops: joint limits + stop_travel, |AB| at half the clearance/margin
        travel = p.stop_travel
        self._hard = (g.theta1_min - travel, g.theta1_max + travel,
                      g.theta2_min - travel, g.theta2_max + travel,
                      abs(g.l2 - g.l3) + 0.5 * p.elbow_clearance,
                      g.l2 + g.l3 - 0.5 * p.stretch_margin)
        for which, d in (('elbow_clearance', self._hard[4]), ('stretch_margin', self._hard[5])):
            sine = _distal_sine(g.l2, g.l3, d)
            if sine < p.min_distal_sine:
                raise ValueError(
                    f'PlantParams.{which} = {getattr(p, which)} m puts the rigid elbow stop '
                    f'where |sin(psi3 - psi2)| = {sine:.4g} < min_distal_sine = '
                    f'{p.min_distal_sine}: the floor would act inside the admissible postures '
                    '(not conservative); use a larger one or a smaller min_distal_sine')
        #: largest joint speed (rad/s): MAX_STEP_ANGLE per substep
        self.max_speed = MAX_STEP_ANGLE * p.substep_hz
        self.impacts = 0
        self._hz = p.substep_hz
        self._dt = 1.0 / p.substep_hz
        self._rng = random.Random(seed)
        self._seed = seed
        self._tau = (0.0, 0.0)
        self._force = (0.0, 0.0)
        self._dyn = self._make_dynamics(h=self._dt)  # the integrator's (implicit stops)
        self._dyn_explicit = self._make_dynamics()
        self._dyn_bare = self._make_dynamics(gravity=False, stops=False)
        self._dyn_gravity = self._make_dynamics(gravity=True, stops=False)
        self.reset()

    # ------------------------------------------------------------------ state and inputs
    @property
    def dt(self) -> float:
        """Physics substep (s)."""
        return self._dt

    @property
    def state(self) -> PlantState:
        """Return a copy of the current state."""
        return PlantState(np.array((self._q1, self._q2)), np.array((self._v1, self._v2)),
                          self._steps * self._dt)

    @property
    def t(self) -> float:
        """Return the simulated time since the last reset, a whole number of substeps (s)."""
        return self._steps * self._dt

    @property
    def torque(self) -> np.ndarray:
        """Motor torques currently held (N·m)."""
        return np.array(self._tau)

    @property
    def external_force(self) -> np.ndarray:
        """End-effector force currently held (N, base frame)."""
        return np.array(self._force)

    def reset(self, q=None, qd=None, seed: Optional[int] = None) -> None:
        """
        Put the plant at ``q`` (rad, default home 90°/90°) with velocity ``qd`` (rad/s).

        Time restarts at 0, the fractional-time carry is cleared, torque and external force are
        zeroed; ``seed`` (optional) re-seeds the noise. Raises ValueError (and changes nothing)
        for non-finite values or a posture the mechanism cannot assemble in.
        """
        q1, q2 = _finite_pair('q', rig.HOME_ANGLES if q is None else q)
        v1, v2 = _finite_pair('qd', (0.0, 0.0) if qd is None else qd)
        if self.kinematics.point(q1, q2) is None:
            raise ValueError(f'the mechanism cannot assemble at q = ({q1}, {q2}) rad')
        self._q1, self._q2, self._v1, self._v2 = q1, q2, v1, v2
        self._steps = 0
        self._pending = 0.0
        self._tau = (0.0, 0.0)
        self._force = (0.0, 0.0)
        if seed is not None:
            self._seed = seed
            self._rng = random.Random(seed)

    def set_torque(self, torque) -> None:
        """
        Hold motor torques ``torque`` (2,) N·m from now on.

        Non-finite, or beyond ±MAX_TORQUE (no motor of the rig's size; the rig's clamp is
        about 0.1 N·m) → ValueError, nothing changes.
        """
        t1, t2 = _finite_pair('torque', torque)
        if abs(t1) > MAX_TORQUE or abs(t2) > MAX_TORQUE:
            raise ValueError(f'torque ({t1:.6g}, {t2:.6g}) N·m is beyond ±{MAX_TORQUE:g} N·m')
        self._tau = (t1, t2)

    def set_external_force(self, fx: float, fy: float = None) -> None:
        """
        Hold an end-effector force (fx, fy) N in the base frame; non-finite → ValueError.

        Accepts ``set_external_force(fx, fy)`` or ``set_external_force((fx, fy))``. A force
        larger than ``params.max_external_force`` is saturated to that magnitude (same
        direction): the simulated hand cannot push harder (fake_hardware_node refuses such a
        message before it gets here). `external_force` returns what is applied.
        """
        value = fx if fy is None else (fx, fy)
        fx, fy = _finite_pair('external force', value)
        most = self.params.max_external_force
        size = math.hypot(fx, fy)
        if size > most:
            scale = most / size
            fx, fy = fx * scale, fy * scale
        self._force = (fx, fy)

    # ------------------------------------------------------------------ integration
    def advance(self, duration: float) -> int:
        """
        Integrate ``duration`` seconds in whole substeps; return the number of substeps.

        The part of ``duration`` shorter than a substep is carried over to the next call, so
        any sequence of calls integrates the same substeps as one call of the total duration.
        """
        duration = float(duration)
        if not math.isfinite(duration) or duration < 0.0:
            raise ValueError(f'duration must be finite and >= 0, got {duration!r}')
        pending = self._pending + duration * self._hz
        n = int(math.floor(pending + 1e-7))
        rest = pending - n
        self._pending = rest if rest > 1e-9 else 0.0  # no round-off creeping up over hours
        self.step(n)
        return n

    def step(self, n: int = 1) -> None:
        """Integrate ``n`` substeps (semi-implicit Euler with velocity-level stick-slip)."""
        dt = self._dt
        q1, q2, v1, v2 = self._q1, self._q2, self._v1, self._v2
        tau1, tau2 = self._tau
        fx, fy = self._force
        p = self.params
        b1, b2 = p.viscous_friction
        fc1, fc2 = p.coulomb_friction
        fs1, fs2 = p.static_friction
        vth = p.stick_velocity
        noise = p.torque_noise
        gauss = self._rng.gauss
        dyn = self._dyn
        resolve = _friction_step
        lo1, hi1, lo2, hi2, dlo, dhi = self._hard
        cap = self.max_speed
        p1, p2 = q1, q2
        for _ in range(n):
            m11, m12, m22, f1, f2, d = dyn(q1, q2, v1, v2, fx, fy)
            if not (lo1 <= q1 <= hi1 and lo2 <= q2 <= hi2 and dlo <= d <= dhi):
                # past a rigid end stop: back onto it, and the impact (restitution <= 1)
                q1, q2, v1, v2 = self._end_stops(q1, q2, v1, v2, p1, p2)
                m11, m12, m22, f1, f2, d = dyn(q1, q2, v1, v2, fx, fy)
            p1, p2 = q1, q2
            f1 += tau1 - b1 * v1
            f2 += tau2 - b2 * v2
            if noise:
                f1 += gauss(0.0, noise)
                f2 += gauss(0.0, noise)
            elif v1 == 0.0 and v2 == 0.0 and -fs1 <= f1 <= fs1 and -fs2 <= f2 <= fs2:
                # at rest and held by static friction: with constant inputs and no noise every
                # further substep maps this state onto itself, so the rest are skipped exactly
                break
            det = m11 * m22 - m12 * m12
            if not det > 0.0:
                raise PlantError(f'mass matrix not positive definite at q = ({q1}, {q2})')
            k = dt / det
            # fast path: both joints slide with kinetic friction against their motion
            g1 = f1 - (fc1 if v1 > 0.0 else -fc1 if v1 < 0.0 else 0.0)
            g2 = f2 - (fc2 if v2 > 0.0 else -fc2 if v2 < 0.0 else 0.0)
            n1 = v1 + k * (m22 * g1 - m12 * g2)
            n2 = v2 + k * (m11 * g2 - m12 * g1)
            if ((v1 > vth and n1 > 0.0) or (v1 < -vth and n1 < 0.0) or not fs1) and \
                    ((v2 > vth and n2 > 0.0) or (v2 < -vth and n2 < 0.0) or not fs2):
                v1 = n1
                v2 = n2
            else:
                v1, v2 = resolve(m11, m12, m22, k / dt, f1, f2, v1, v2, n1, n2, dt,
                                 fc1, fc2, fs1, fs2, vth)
            if not (-cap <= v1 <= cap and -cap <= v2 <= cap):
                # speed cap (scales both: the kinetic energy only drops)
                top = max(abs(v1), abs(v2))
                if not top < math.inf:
                    raise PlantError(f'the simulation diverged at q = ({q1}, {q2})')
                v1 *= cap / top
                v2 *= cap / top
            q1 += dt * v1
            q2 += dt * v2
        if not (math.isfinite(q1) and math.isfinite(q2)
                and math.isfinite(v1) and math.isfinite(v2)):
            raise PlantError('the simulation diverged (non-finite state)')
        if n and not (lo1 <= q1 <= hi1 and lo2 <= q2 <= hi2
                      and dlo <= self.chain(q1, q2)[8] <= dhi):
            q1, q2, v1, v2 = self._end_stops(q1, q2, v1, v2, p1, p2)
        self._q1, self._q2, self._v1, self._v2 = q1, q2, v1, v2
        self._steps += n

    def _end_stops(self, q1, q2, v1, v2, p1, p2):
        """
        Return the state (q1, q2, v1, v2) put back onto the rigid end stops it went past.

        Positions: each joint clamped to its limit ± ``stop_travel``, |AB| brought back to its
        bound by Newton steps along ∇|AB| (alternating, a few rounds; if that does not settle,
        the last admissible posture ``(p1, p2)``). Velocities: for every stop in contact that
        the motion leaves through, the impulse along its normal n in the metric of M at the
        corrected posture, v ← v − (1 + e)(n·v)/(nᵀM⁻¹n) M⁻¹n with e = ``stop_restitution``
        ≤ 1, which never adds kinetic energy (e = 1 keeps it, e = 0 takes all of the normal
        part); several stops in contact are resolved in turns, and a motion that still leaves
        after that is stopped. Last, the speed is scaled down where the corrected state would
        hold more energy (kinetic + potential) than the one that went past the stop: moving the
        posture changes M(q) and the potential, and a stop must never add energy.
        """
        lo1, hi1, lo2, hi2, dlo, dhi = self._hard
        before = self.kinetic_energy((q1, q2), (v1, v2)) + self.potential_energy((q1, q2))
        q_in = (q1, q2, v1, v2)
        d, _, _ = self._elbow_distance(q1, q2)
        # the stops the posture went past (their normals point out of the admissible set)
        past = (-1.0 if q1 < lo1 else 1.0 if q1 > hi1 else 0.0,
                -1.0 if q2 < lo2 else 1.0 if q2 > hi2 else 0.0,
                -1.0 if d < dlo else 1.0 if d > dhi else 0.0)
        tol = 1e-12
        settled = False
        for _ in range(8):
            q1 = lo1 if q1 < lo1 else hi1 if q1 > hi1 else q1
            q2 = lo2 if q2 < lo2 else hi2 if q2 > hi2 else q2
            d, g1, g2 = self._elbow_distance(q1, q2)
            if dlo - tol <= d <= dhi + tol:
                settled = True
                break
            norm = g1 * g1 + g2 * g2
            if not norm > 1e-18:
                break
            step = (d - (dhi if d > dhi else dlo)) / norm
            q1 -= step * g1
            q2 -= step * g2
        if not settled:
            q1, q2 = p1, p2
        d, g1, g2 = self._elbow_distance(q1, q2)
        normals = []
        if past[0]:
            normals.append((past[0], 0.0))
        if past[1]:
            normals.append((0.0, past[1]))
        if past[2]:
            normals.append((past[2] * g1, past[2] * g2))
        if not normals:
            return q1, q2, v1, v2
        self.impacts += 1
        m11, m12, m22, _, _, _ = self._dyn_bare(q1, q2, 0.0, 0.0, 0.0, 0.0)
        det = m11 * m22 - m12 * m12
        e = self.params.stop_restitution
        for _ in range(4 * len(normals)):
            leaving = False
            for n1, n2 in normals:
                vn = n1 * v1 + n2 * v2
                if vn <= 0.0:
                    continue
                leaving = True
                w1 = (m22 * n1 - m12 * n2) / det  # M⁻¹ n
                w2 = (m11 * n2 - m12 * n1) / det
                k = (1.0 + e) * vn / (n1 * w1 + n2 * w2)
                v1 -= k * w1
                v2 -= k * w2
            if not leaving:
                break
        else:
            if any(n1 * v1 + n2 * v2 > 1e-12 * (abs(v1) + abs(v2)) for n1, n2 in normals):
                v1 = v2 = 0.0
        # Moving the posture back changes M(q) and the potential: the stop must still not
        # add energy, so the speed is scaled down where the corrected state would hold more
        # than the state that went past the stop (and to the speed cap).
        kinetic = 0.5 * (m11 * v1 * v1 + 2.0 * m12 * v1 * v2 + m22 * v2 * v2)
        room = before - self.potential_energy((q1, q2))
        scale = 1.0
        if kinetic > room:
            scale = math.sqrt(room / kinetic) if room > 0.0 else 0.0
        top = max(abs(v1), abs(v2)) * scale
        if top > self.max_speed:
            scale *= self.max_speed / top
        if not math.isfinite(before):
            q1, q2, v1, v2 = q_in
            raise PlantError(f'the simulation diverged at q = ({q1}, {q2})')
        return q1, q2, v1 * scale, v2 * scale

    def _elbow_distance(self, q1, q2):
        """Return |AB| (m) and its gradient ∂|AB|/∂(θ1, θ2) (m/rad) at (q1, q2)."""
        l0, l1, _, _, l4 = self._l
        c1, s1, c2, s2 = math.cos(q1), math.sin(q1), math.cos(q2), math.sin(q2)
        wx = l0 + l4 * c2 - l1 * c1
        wy = l4 * s2 - l1 * s1
        d = math.hypot(wx, wy)
        if not d > 0.0:
            return 0.0, 0.0, 0.0
        return (d, -l1 * (c1 * wy - s1 * wx) / d, l4 * (c2 * wy - s2 * wx) / d)

    # ------------------------------------------------------------------ the model
    def _make_dynamics(self, gravity=True, stops=True, h=0.0):
        """
        Return the model function f(q1, q2, v1, v2, fx, fy) → (M11, M12, M22, f1, f2, d).

        f = −C(q, q̇) q̇ − g(q) + τ_stops + Jᵀ F, so that M q̈ = f + τ − τ_friction; d = |AB|
        (for the rigid elbow stops). With ``h`` (the substep, the integrator's form) the
        spring-dampers of the stops and the guard enter implicitly: M + h·C_s + h²·K_s and
        f − (C_s + h·K_s) q̇, so that one step (M q̇' = M q̇ + h f) applies them at the end of
        the step. Built as a
        closure over plain-float constants (the hot loop of the plant); ``gravity`` and
        ``stops`` False leave gravity, or the stops and guards, out (for inspection).
        """
        _, l1, l2, l3, l4 = self._l
        p = self.params
        chain = self.chain
        inv_l2 = 1.0 / l2
        inv_l3 = 1.0 / l3
        s1_, s2_, s3_, s4_ = self._s
        k1_, k2_, k3_, k4_ = self._k
        m2 = self._m2
        m3 = self._m3
        m11c = k1_ + m2 * l1 * l1
        m22c = k4_ + m3 * l4 * l4
        s2l1 = s2_ * l1
        s3l4 = s3_ * l4
        gravity_on = gravity and self._gravity_on
        gx = self._gx
        gy = self._gy
        g1n = s1_ + m2 * l1  # coefficient of g·n(θ1) in the gravity force on θ1
        g4n = s4_ + m3 * l4
        if stops:
            lo1, hi1, lo2, hi2 = self._lims
            dlo, dhi = self._dlo, self._dhi
        else:
            lo1 = lo2 = dlo = -math.inf
            hi1 = hi2 = dhi = math.inf
        ks = p.stop_stiffness
        cs = p.stop_damping
        ke = p.elbow_stop_stiffness
        ce = p.elbow_stop_damping
        h = float(h)
        hk = cs + h * ks  # implicit form: damping plus h × stiffness
        hm = h * cs + h * h * ks  # and its share of the effective mass
        hke = ce + h * ke
        hme = h * ce + h * h * ke

        def dynamics(q1, q2, v1, v2, fx, fy):
            # the loop closure (fivebar_kinematics.kinematics.make_chain, with the plant's
            # floor on D): n1u2 = n(θ1)·u(ψ2) = sin(ψ2 − θ1), u1u2 = u(θ1)·u(ψ2), n4u3 and
            # u4u3 the same at B; a_ij = ∂ψi/∂θj; J the end-effector Jacobian
            (c1, s1, c4, s4, ax, ay, bx, by, d, _, _, u2x, u2y, u3x, u3y, _, n1u2, u1u2,
             n4u3, u4u3, dd, a21, a22, a31, a32, j00, j01, j10, j11) = chain(q1, q2)
            # mass matrix
            t2 = s2l1 * u1u2
            t3 = s3l4 * u4u3
            ka21 = k2_ * a21
            ka31 = k3_ * a31
            m11 = m11c + (2.0 * t2 + ka21) * a21 + ka31 * a31
            m12 = (t2 + ka21) * a22 + (t3 + k3_ * a32) * a31
            m22 = m22c + (2.0 * t3 + k3_ * a32) * a32 + k2_ * a22 * a22
            # Coriolis/centripetal vector (Kane: inertia force of the velocity-product motion)
            if v1 or v2:
                w2 = a21 * v1 + a22 * v2
                w3 = a31 * v1 + a32 * v2
                # velocity-product accelerations of the distal links (q̈ = 0)
                p1 = l1 * v1 * v1
                p4 = l4 * v2 * v2
                w2s = w2 * w2
                w3s = w3 * w3
                p2 = l2 * w2s
                p3 = l3 * w3s
                rx = p1 * c1 - p4 * c4 + p2 * u2x - p3 * u3x
                ry = p1 * s1 - p4 * s4 + p2 * u2y - p3 * u3y
                al2 = (rx * u3x + ry * u3y) * (inv_l2 / dd)
                al3 = (rx * u2x + ry * u2y) * (inv_l3 / dd)
                q2a = p1 * n1u2 * s2_  # S2 a_A⁰·n2
                q3b = p4 * n4u3 * s3_  # S3 a_B⁰·n3
                ka2 = k2_ * al2 + q2a
                ka3 = k3_ * al3 + q3b
                f1 = -(ka2 * a21 + s2l1 * (al2 * u1u2 - w2s * n1u2) + ka3 * a31)
                f2 = -(ka2 * a22 + ka3 * a32 + s3l4 * (al3 * u4u3 - w3s * n4u3))
            else:
                f1 = f2 = 0.0
            # external force at E: Jᵀ F
            if fx or fy:
                f1 += j00 * fx + j10 * fy
                f2 += j01 * fx + j11 * fy
            if gravity_on:
                gn2 = (u2x * gy - u2y * gx) * s2_
                gn3 = (u3x * gy - u3y * gx) * s3_
                f1 += g1n * (c1 * gy - s1 * gx) + gn2 * a21 + gn3 * a31
                f2 += g4n * (c4 * gy - s4 * gx) + gn2 * a22 + gn3 * a32
            # joint-limit stops (push only): spring k·x and damper c·v while they push; in the
            # integrator's form (h > 0) taken at the end of the substep (backward Euler:
            # f − (c + h k) v and M + (h c + h² k) on that joint), which cannot add energy
            # however stiff the stop is
            if q1 < lo1 or q1 > hi1:
                x = (lo1 - q1) if q1 < lo1 else (hi1 - q1)
                push = ks * x - cs * v1
                if (push > 0.0) == (x > 0.0) and push:
                    if h:
                        f1 += ks * x - hk * v1
                        m11 += hm
                    else:
                        f1 += push
            if q2 < lo2 or q2 > hi2:
                x = (lo2 - q2) if q2 < lo2 else (hi2 - q2)
                push = ks * x - cs * v2
                if (push > 0.0) == (x > 0.0) and push:
                    if h:
                        f2 += ks * x - hk * v2
                        m22 += hm
                    else:
                        f2 += push
            # elbow-distance guard (push only, the same), d|AB|/dq = (−l1 w·n1, l4 w·n4)/d
            if d < dlo or d > dhi:
                wx = bx - ax
                wy = by - ay
                inv_d = 1.0 / d
                e1 = -l1 * (c1 * wy - s1 * wx) * inv_d
                e2 = l4 * (c4 * wy - s4 * wx) * inv_d
                ddot = e1 * v1 + e2 * v2
                x = (dlo - d) if d < dlo else (dhi - d)
                push = ke * x - ce * ddot
                if (push > 0.0) == (x > 0.0) and push:
                    if h:
                        push = ke * x - hke * ddot
                        m11 += hme * e1 * e1
                        m12 += hme * e1 * e2
                        m22 += hme * e2 * e2
                    f1 += push * e1
                    f2 += push * e2
            return m11, m12, m22, f1, f2, d

        return dynamics

    # ------------------------------------------------------------------ inspection
    def _q_or_state(self, q):
        if q is None:
            return self._q1, self._q2
        return _finite_pair('q', q)

    def mass_matrix(self, q=None) -> np.ndarray:
        """Return M(q) (2, 2) in kg·m² (default: the current posture)."""
        q1, q2 = self._q_or_state(q)
        m11, m12, m22, _, _, _ = self._dyn_bare(q1, q2, 0.0, 0.0, 0.0, 0.0)
        return np.array(((m11, m12), (m12, m22)))

    def coriolis(self, q=None, qd=None) -> np.ndarray:
        """Return the Coriolis/centripetal torque vector C(q, q̇) q̇ (2,) in N·m."""
        q1, q2 = self._q_or_state(q)
        v1, v2 = (self._v1, self._v2) if qd is None else _finite_pair('qd', qd)
        _, _, _, h1, h2, _ = self._dyn_bare(q1, q2, v1, v2, 0.0, 0.0)
        return -np.array((h1, h2))

    def gravity_torque(self, q=None) -> np.ndarray:
        """Return g(q), N·m: the motor torques that hold the mechanism still against gravity."""
        q1, q2 = self._q_or_state(q)
        if not self._gravity_on:
            return np.zeros(2)
        _, _, _, f1, f2, _ = self._dyn_gravity(q1, q2, 0.0, 0.0, 0.0, 0.0)
        return -np.array((f1, f2))

    def acceleration(self, q=None, qd=None, torque=(0.0, 0.0), force=(0.0, 0.0)) -> np.ndarray:
        """
        Return q̈ (2,) rad/s² for the given state and inputs, without friction.

        Includes Coriolis, gravity, stops and guards; friction is resolved per substep and is
        left out here.
        """
        q1, q2 = self._q_or_state(q)
        v1, v2 = (self._v1, self._v2) if qd is None else _finite_pair('qd', qd)
        t1, t2 = _finite_pair('torque', torque)
        fx, fy = _finite_pair('force', force)
        m11, m12, m22, f1, f2, _ = self._dyn_explicit(q1, q2, v1, v2, fx, fy)
        f1 += t1
        f2 += t2
        det = m11 * m22 - m12 * m12
        return np.array(((m22 * f1 - m12 * f2) / det, (m11 * f2 - m12 * f1) / det))

    def jacobian(self, q=None) -> np.ndarray:
        """Return the end-effector Jacobian d(x, y)/d(θ1, θ2) (2, 2) m/rad."""
        return self.kinematics.jacobian(np.array(self._q_or_state(q)))

    def end_effector(self, q=None) -> np.ndarray:
        """Return the end-effector position (2,) m (default: the current posture)."""
        return self.kinematics.forward(np.array(self._q_or_state(q)))

    def end_effector_velocity(self) -> np.ndarray:
        """Return the end-effector velocity J q̇ (2,) m/s at the current state."""
        return self.jacobian() @ np.array((self._v1, self._v2))

    def kinetic_energy(self, q=None, qd=None) -> float:
        """Return ½ q̇ᵀ M(q) q̇ (J)."""
        q1, q2 = self._q_or_state(q)
        v1, v2 = (self._v1, self._v2) if qd is None else _finite_pair('qd', qd)
        m11, m12, m22, _, _, _ = self._dyn_bare(q1, q2, 0.0, 0.0, 0.0, 0.0)
        return 0.5 * (m11 * v1 * v1 + 2.0 * m12 * v1 * v2 + m22 * v2 * v2)

    def potential_energy(self, q=None) -> float:
        """Return gravity potential (zero at the base line O–C) plus stop-spring energy (J)."""
        q1, q2 = self._q_or_state(q)
        (c1, s1, c2, s2, ax, ay, bx, by, d, _, _, u2x, u2y, u3x, u3y, *_) = self.chain(q1, q2)
        v = 0.0
        if self._gravity_on:
            # V = −g · (first moment of every body about O)
            s1_, s2_, s3_, s4_ = self._s
            m4 = self.params.link_mass[3]
            l0 = self._l[0]
            mom_x = (s1_ * c1 + self._m2 * ax + s2_ * u2x
                     + m4 * l0 + s4_ * c2 + self._m3 * bx + s3_ * u3x)
            mom_y = (s1_ * s1 + self._m2 * ay + s2_ * u2y
                     + s4_ * s2 + self._m3 * by + s3_ * u3y)
            v -= self._gx * mom_x + self._gy * mom_y
        k = self.params.stop_stiffness
        lo1, hi1, lo2, hi2 = self._lims
        for value, lo, hi in ((q1, lo1, hi1), (q2, lo2, hi2)):
            over = (lo - value) if value < lo else (value - hi) if value > hi else 0.0
            v += 0.5 * k * over * over
        over = (self._dlo - d) if d < self._dlo else (d - self._dhi) if d > self._dhi else 0.0
        v += 0.5 * self.params.elbow_stop_stiffness * over * over
        return v

    def energy(self) -> float:
        """Return the total mechanical energy: kinetic + gravity potential + stop springs, J."""
        return self.kinetic_energy() + self.potential_energy()


def _friction_step(m11, m12, m22, inv, f1, f2, v1, v2, n1, n2, dt, fc1, fc2, fs1, fs2, vth):
    """
    Return the velocities after one substep with stick-slip friction at both joints.

    ``f`` is every generalized force except the dry friction; ``n1``, ``n2`` the velocities
    after the step if both joints slid with kinetic friction against their motion. A joint
    slides that way unless it is slow (|v| <= vth) or the kinetic friction would reverse it
    within the substep; such a joint is stopped exactly if the friction needed for that is
    within its static limit, otherwise it slips with the friction saturated at the static
    limit (inside the stick band) or at the kinetic one (outside). The coupled 2×2 system is
    resolved for both joints together.
    """
    p1 = fc1 if v1 > 0.0 else -fc1 if v1 < 0.0 else 0.0
    p2 = fc2 if v2 > 0.0 else -fc2 if v2 < 0.0 else 0.0
    stick1 = -vth <= v1 <= vth or (v1 > 0.0) != (n1 > 0.0)
    stick2 = -vth <= v2 <= vth or (v2 > 0.0) != (n2 > 0.0)
    if not (stick1 or stick2):
        return n1, n2
    if not fs1:
        stick1 = False
    if not fs2:
        stick2 = False
    # friction of a joint that breaks away: static inside the stick band, kinetic outside
    b1 = fs1 if -vth <= v1 <= vth else fc1
    b2 = fs2 if -vth <= v2 <= vth else fc2
    for _ in range(3):
        if stick1 and stick2:
            # both at rest at the end of the step: φ = f + M v / dt
            r = 1.0 / dt
            p1 = f1 + (m11 * v1 + m12 * v2) * r
            p2 = f2 + (m12 * v1 + m22 * v2) * r
            ok1 = -fs1 <= p1 <= fs1
            ok2 = -fs2 <= p2 <= fs2
            if ok1 and ok2:
                return 0.0, 0.0
            # the joint that needs the larger share of its static limit breaks away first
            if not ok1 and (ok2 or abs(p1) * fs2 >= abs(p2) * fs1):
                stick1 = False
                p1 = b1 if p1 > 0.0 else -b1
            else:
                stick2 = False
                p2 = b2 if p2 > 0.0 else -b2
            continue
        if stick1:
            # joint 1 to rest: a1 = −v1/dt; joint 2 slides with friction p2
            a1 = -v1 / dt
            a2 = (f2 - p2 - m12 * a1) / m22
            need = f1 - m11 * a1 - m12 * a2
            if -fs1 <= need <= fs1:
                return 0.0, v2 + dt * a2
            stick1 = False
            p1 = b1 if need > 0.0 else -b1
            continue
        if stick2:
            a2 = -v2 / dt
            a1 = (f1 - p1 - m12 * a2) / m11
            need = f2 - m22 * a2 - m12 * a1
            if -fs2 <= need <= fs2:
                return v1 + dt * a1, 0.0
            stick2 = False
            p2 = b2 if need > 0.0 else -b2
            continue
        break
    g1 = f1 - p1
    g2 = f2 - p2
    return (v1 + dt * inv * (m22 * g1 - m12 * g2), v2 + dt * inv * (m11 * g2 - m12 * g1))
