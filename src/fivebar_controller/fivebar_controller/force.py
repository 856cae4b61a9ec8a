"""
Force control core: end-effector force → joint torques, τ = Jᵀ F (functional core, no ROS).

:class:`ForceController` maps a Cartesian force F (N, frame ``fivebar_base``) at the motor
angles θ (rad) to motor torques τ (N·m) through the kinematics library's analytic Jacobian,
``τ = J(θ)ᵀ F``, and makes the result safe to send to the amplifiers:

1. **Bad input.** A NaN/inf or wrongly shaped θ or F gives zero torque, ``refused=True`` and a
   reason (Force Dimension's driver does the same: NaN → zero force). So does a θ at which
   the mechanism does not assemble (the Jacobian is NaN there).
2. **Singularities** (policy ``'scale'``, the default). Let m be the smallest of the kinematics
   library's singularity measures (left chain, right chain, distal links; sines, 0 = singular)
   and m₀ the geometry's ``singularity_threshold``. The commanded force is multiplied by

       s_sing = clip((m − m₀/2) / (m₀/2), 0, 1)

   i.e. full force for m ≥ m₀ (where the library raises no flag), falling linearly to zero at
   m = m₀/2 and zero below. τ = s_sing·Jᵀ F is continuous in θ: near the distal-collinear
   singularity ‖J‖ grows like 1/m, but s_sing reaches 0 at the finite m₀/2 first, so the
   torque never spikes; near a chain singularity J loses rank and Jᵀ F stays bounded anyway.
   Policy ``'refuse'``: inside the flagged zone (m < m₀) the output is zero torque with
   ``refused=True`` and the library's singularity kind as the reason (no bias either). That is
   a drop to zero at the zone's edge (never a rise), so it is discontinuous; use it when an
   abrupt release is preferable to a fading force.
3. **Torque limit.** If any |τ_i| would exceed the limit, the *whole* force is scaled by one
   factor s_lim ≤ 1 (the largest that fits), so τ stays parallel to Jᵀ F and the rendered
   force keeps the commanded direction. With a feed-forward ``bias`` torque (gravity/friction
   compensation, clamped to the limit first) the factor is the largest s ∈ [0, 1] with
   |bias_i + s·t_i| ≤ limit_i for both joints; it exists because s = 0 fits.

``ForceOutput.scale`` = s_sing·s_lim, ``force_applied`` = scale·F (what the torques render, up
to the rank loss at a chain singularity), and ``torque`` = bias + scale·Jᵀ F, never above the
limit. :meth:`ForceController.feedforward` builds the bias from any object with
``gravity_torque(q)`` and/or ``friction_torque(qd)`` (e.g. the plant model's gravity and a
:class:`FrictionModel` from its parameters), or from callables.

One cycle with arrays (kinematics evaluated once, in plain floats by the library's scalar path
``FiveBarKinematics.point``)::

    sample, why = controller.sample(theta, theta_dot)          # None + reason if bad
    rendered = scene.render(sample.position, sample.velocity)  # haptics.HapticScene
    out = controller.torques(theta, command + rendered.force, sample=sample,
                             bias=controller.feedforward(theta, theta_dot))

The same law in plain floats, what ``FiveBarController.update_into`` runs on a hard real-time
path (no arrays, no result objects; :meth:`ForceController.torques` is a wrapper around it, so
the two agree bit for bit)::

    x, y, jac, measures, _, _ = kinematics.point(t1, t2)       # None: does not assemble
    fx, fy, depth = scene.render_xy(x, y, vx, vy)
    b0, b1 = controller.feedforward_xy(t1, t2, w1, w2)
    tau0, tau1, scale, s_sing, s_lim, near, refused = controller.law(
        jac, measures, command_x + fx, command_y + fy, b0, b1)
    reason, kind = law_reason(kinematics, (t1, t2), s_sing, s_lim, near, refused)  # lazily
"""

from dataclasses import dataclass, field
import math

import numpy as np

from fivebar_kinematics.rig import TORQUE_LIMIT

from .params import HAPTIC_SPEC, SINGULARITY_POLICIES

__all__ = ['ForceController', 'ForceOutput', 'FrictionModel', 'KinematicSample', 'law_reason',
           'SINGULARITY_POLICIES', 'singularity_scale']

_ZERO_PAIR = (0.0, 0.0)
_isfinite = math.isfinite
_tanh = math.tanh


@dataclass(frozen=True, eq=False)
class ForceOutput:
    """
    One force-to-torque mapping.

    ``torque`` (N·m, per joint, after scaling and clamping, bias included), ``force_applied``
    (N, the force the torques render: scale·F), ``scale`` (1 = as commanded, product of the
    singularity and torque-limit factors), ``refused`` (True: zero torque was output because
    of bad input or the 'refuse' policy), ``reason`` (why refused or why scaled; '' when the
    command went through unchanged), ``singularity_scale`` and ``limit_scale`` (the two
    factors), ``singularity`` (the library's near-singularity kind or ''), ``bias`` (N·m, the
    feed-forward torque included in ``torque``).
    """

    torque: np.ndarray
    force_applied: np.ndarray
    scale: float
    refused: bool
    reason: str = ''
    singularity_scale: float = 1.0
    limit_scale: float = 1.0
    singularity: str = ''
    bias: np.ndarray = field(default_factory=lambda: np.zeros(2))

    @property
    def saturated(self):
        """Return True when the torque limit scaled the force down."""
        return self.limit_scale < 1.0


def _vector2(value, name):
    """Return ``value`` as a float array of shape (2,), or None with a reason."""
    try:
        array = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        return None, f'{name} must be two numbers, got {value!r}'
    if array.size != 2:
        return None, f'{name} must have 2 components, got shape {array.shape}'
    array = array.reshape(2)
    if not (math.isfinite(array[0]) and math.isfinite(array[1])):
        return None, f'{name} must be finite (got NaN or inf): {array.tolist()}'
    return array, ''


class KinematicSample:
    """
    Kinematics of one configuration, computed once per control cycle.

    ``theta`` (rad), ``position`` (x, y) (m), ``velocity`` (ẋ, ẏ) (m/s) or None when θ̇ was
    not given, ``jacobian`` (j00, j01, j10, j11) row-major d(x, y)/d(θ1, θ2) (m/rad),
    ``measures`` (left, right, distal) singularity sines.
    """

    __slots__ = ('theta', 'position', 'velocity', 'jacobian', 'measures')

    def __init__(self, theta, position, velocity, jacobian, measures):
        """Store the fields (tuples of floats)."""
        self.theta = theta
        self.position = position
        self.velocity = velocity
        self.jacobian = jacobian
        self.measures = measures

    def jacobian_matrix(self):
        """Return the Jacobian as a 2×2 array (m/rad)."""
        return np.array(self.jacobian).reshape(2, 2)


class FrictionModel:
    """
    Joint friction for feed-forward compensation: τ_f = b·q̇ + f_c·tanh(q̇/v_s) (N·m).

    ``viscous`` b (N·m·s/rad) and ``coulomb`` f_c (N·m): one value or one per joint, finite,
    ≥ 0. ``smoothing_velocity`` v_s (rad/s, > 0) replaces sign(q̇) by tanh(q̇/v_s) so the
    compensation does not chatter around q̇ = 0 (it never fights stiction at rest). The sign
    convention is the plant's (M q̈ = τ − τ_friction + …): adding τ_f to the command cancels
    the friction. Compensating friction removes the device's own dissipation, which is what
    keeps walls passive: with a friction gain k_f the reflected damping in
    :mod:`fivebar_controller.stability` is (1 − k_f)·b.
    """

    def __init__(self, viscous=0.0, coulomb=0.0, smoothing_velocity=0.01):
        """Validate the coefficients (ValueError with the reason)."""
        self.viscous = self._pair(viscous, 'viscous')
        self.coulomb = self._pair(coulomb, 'coulomb')
        v = float(smoothing_velocity)
        if not (math.isfinite(v) and v > 0.0):
            raise ValueError(f'smoothing_velocity must be positive and finite (rad/s), got '
                             f'{smoothing_velocity!r}')
        self.smoothing_velocity = v
        self._coefficients = (float(self.viscous[0]), float(self.viscous[1]),
                              float(self.coulomb[0]), float(self.coulomb[1]), v)

    @staticmethod
    def _pair(value, name):
        try:
            pair = np.broadcast_to(np.asarray(value, dtype=float), (2,)).astype(float)
        except (TypeError, ValueError):
            raise ValueError(f'{name} must be one number or one per joint, got '
                             f'{value!r}') from None
        if not np.all(np.isfinite(pair)) or np.any(pair < 0.0):
            raise ValueError(f'{name} friction must be finite and >= 0, got {value!r}')
        return pair

    @classmethod
    def from_params(cls, params, smoothing_velocity=0.01):
        """
        Build from any object with ``viscous_friction`` and ``coulomb_friction`` (a plant's).

        E.g. ``fivebar_dynamics.plant.PlantParams``; a missing attribute counts as zero.
        """
        return cls(getattr(params, 'viscous_friction', 0.0),
                   getattr(params, 'coulomb_friction', 0.0), smoothing_velocity)

    def friction_torque(self, qd):
        """
        Return τ_f(q̇) N·m for joint velocities ``qd`` (rad/s), shape (2,) or (..., 2).

        One sample (shape (2,)) is :meth:`friction_torque_xy`'s value, bit for bit.
        """
        qd = np.asarray(qd, dtype=float)
        if qd.shape == (2,):
            return np.array(self.friction_torque_xy(float(qd[0]), float(qd[1])))
        return self.viscous * qd + self.coulomb * np.tanh(qd / self.smoothing_velocity)

    def friction_torque_xy(self, w1, w2):
        """Return τ_f of one sample as two floats (N·m), plain float arithmetic."""
        b1, b2, c1, c2, vs = self._coefficients
        return b1 * w1 + c1 * _tanh(w1 / vs), b2 * w2 + c2 * _tanh(w2 / vs)


def singularity_scale(measure, threshold):
    """
    Return the singularity factor clip((m − m₀/2)/(m₀/2), 0, 1) for a measure m (scalar).

    1 for m ≥ m₀, linear to 0 at m₀/2, 0 below; with m₀ = 0 it is 1 except at m ≤ 0.
    """
    if not math.isfinite(measure):
        return 0.0
    if threshold <= 0.0:
        return 1.0 if measure > 0.0 else 0.0
    half = 0.5 * threshold
    return min(1.0, max(0.0, (measure - half) / half))


class ForceController:
    """
    Map end-effector forces to clamped joint torques, τ = Jᵀ F; see the module docstring.

    ``kinematics``: a :class:`fivebar_kinematics.kinematics.FiveBarKinematics`.
    ``torque_limit`` (N·m): positive finite, one number or one per joint; default
    ``rig.TORQUE_LIMIT``. ``singularity_policy``: ``'scale'`` (default)
    or ``'refuse'``. ``compensation``: optional object with ``gravity_torque(q)`` and/or
    ``friction_torque(qd)`` used by :meth:`feedforward`; ``gravity_gain``/``friction_gain``
    (finite, ≥ 0) weight the two terms (an under-compensating friction gain < 1 keeps some of
    the device's dissipation, which the stability of walls relies on).
    """

    def __init__(self, kinematics, torque_limit=TORQUE_LIMIT,
                 singularity_policy=HAPTIC_SPEC['singularity_policy'].default,
                 compensation=None, gravity_gain=1.0, friction_gain=1.0):
        """Validate the settings (ValueError with a one-line reason)."""
        self.kinematics = kinematics
        self._limit = self._check_limit(torque_limit)
        self._lim = (float(self._limit[0]), float(self._limit[1]))
        self._point = kinematics.point
        self._threshold = kinematics.geometry.singularity_threshold
        self._policy = self._check_policy(singularity_policy)
        self._compensation = None
        self._gravity_fn = self._gravity_xy = None
        self._friction_fn = self._friction_xy = None
        self._gains = (1.0, 1.0)
        self.set_compensation(compensation, gravity_gain=gravity_gain,
                              friction_gain=friction_gain)

    # ------------------------------------------------------------------ settings
    @staticmethod
    def _check_limit(torque_limit):
        try:
            limit = np.broadcast_to(np.asarray(torque_limit, dtype=float), (2,)).copy()
        except (TypeError, ValueError):
            raise ValueError('torque_limit must be one positive number or one per joint, got '
                             f'{torque_limit!r}') from None
        if not np.all(np.isfinite(limit)) or np.any(limit <= 0.0):
            raise ValueError(f'torque_limit must be positive and finite (N·m), got '
                             f'{torque_limit!r}')
        return limit

    @staticmethod
    def _check_policy(policy):
        if policy not in SINGULARITY_POLICIES:
            raise ValueError(f'unknown singularity_policy {policy!r}; expected one of '
                             f'{SINGULARITY_POLICIES}')
        return policy

    @property
    def torque_limit(self):
        """Return the per-joint torque limit (N·m), a copy."""
        return self._limit.copy()

    @torque_limit.setter
    def torque_limit(self, value):
        limit = self._check_limit(value)
        self._limit, self._lim = limit, (float(limit[0]), float(limit[1]))

    @property
    def singularity_policy(self):
        """Return ``'scale'`` or ``'refuse'``."""
        return self._policy

    @singularity_policy.setter
    def singularity_policy(self, value):
        self._policy = self._check_policy(value)

    def set_compensation(self, compensation=None, gravity=None, friction=None,
                         gravity_gain=None, friction_gain=None):
        """
        Set the feed-forward sources; ValueError (nothing changed) on bad values.

        ``compensation``: an object; its ``gravity_torque(q)`` and ``friction_torque(qd)``
        methods are used when present, and in the plain-float path (:meth:`feedforward_xy`)
        its ``gravity_torque_xy(q1, q2)`` and ``friction_torque_xy(w1, w2)`` when it has them
        (returning two floats; :class:`FrictionModel` and ``haptic_setup.PlantCompensation``
        do), else the array methods. ``gravity``/``friction``: callables taking q resp. q̇
        (rad, rad/s, an array) and returning two torques (N·m); they override the object's
        methods. The gains default to the current ones.
        """
        gains = list(self._gains)
        for i, (name, gain) in enumerate((('gravity_gain', gravity_gain),
                                          ('friction_gain', friction_gain))):
            if gain is None:
                continue
            try:
                gain = float(gain)
            except (TypeError, ValueError):
                raise ValueError(f'{name} must be a number, got {gain!r}') from None
            if not math.isfinite(gain) or gain < 0.0:
                raise ValueError(f'{name} must be finite and non-negative, got {gain!r}')
            gains[i] = gain
        for name, fn in (('gravity', gravity), ('friction', friction)):
            if fn is not None and not callable(fn):
                raise ValueError(f'{name} must be callable, got {fn!r}')
        sources = []
        for fn, method in ((gravity, 'gravity_torque'), (friction, 'friction_torque')):
            if fn is None:
                fn = getattr(compensation, method, None)
                fast = getattr(compensation, method + '_xy', None)
            else:
                fast = None
            fn = fn if callable(fn) else None
            sources.append((fn, fast if fn is not None and callable(fast) else None))
        self._compensation = compensation
        (self._gravity_fn, self._gravity_xy), (self._friction_fn, self._friction_xy) = sources
        self._gains = tuple(gains)

    @property
    def has_feedforward(self):
        """Return True when a gravity or friction source is set."""
        return self._gravity_fn is not None or self._friction_fn is not None

    # ------------------------------------------------------------------ feed-forward
    def feedforward(self, theta, theta_dot=None):
        """
        Return the compensation torque g(q)·k_g + τ_f(q̇)·k_f (N·m), clamped to the limit.

        Zero when no source is set, or for a term whose input is not finite (θ̇ None or bad:
        no friction term). A source that raises or returns a bad value contributes zero.
        The values of :meth:`feedforward_xy`, as an array.
        """
        q, _ = _vector2(theta, 'theta')
        qd = None
        if theta_dot is not None:
            qd, _ = _vector2(theta_dot, 'theta_dot')
        q1, q2 = (None, None) if q is None else (float(q[0]), float(q[1]))
        w1, w2 = (None, None) if qd is None else (float(qd[0]), float(qd[1]))
        return np.array(self.feedforward_xy(q1, q2, w1, w2))

    def feedforward_xy(self, q1, q2, w1=None, w2=None):
        """
        Return the feed-forward torque of one sample as two floats (N·m), clamped.

        ``q1, q2`` (rad) and ``w1, w2`` (rad/s) are finite floats, or None for a term that
        is left out (``q1`` None: no gravity, ``w1`` None: no friction). Without arrays when
        the sources have plain-float methods (see :meth:`set_compensation`).
        """
        total1 = total2 = 0.0
        gravity_gain, friction_gain = self._gains
        if q1 is not None and self._gravity_fn is not None and gravity_gain > 0.0:
            g1, g2 = _call(self._gravity_xy, self._gravity_fn, q1, q2)
            total1 = total1 + gravity_gain * g1
            total2 = total2 + gravity_gain * g2
        if w1 is not None and self._friction_fn is not None and friction_gain > 0.0:
            f1, f2 = _call(self._friction_xy, self._friction_fn, w1, w2)
            total1 = total1 + friction_gain * f1
            total2 = total2 + friction_gain * f2
        lim1, lim2 = self._lim
        # np.clip's rule (NaN stays NaN; it cannot arise from finite sources and gains)
        total1 = -lim1 if -lim1 > total1 else total1
        total2 = -lim2 if -lim2 > total2 else total2
        return (lim1 if lim1 < total1 else total1), (lim2 if lim2 < total2 else total2)

    # ------------------------------------------------------------------ the law
    def _zero(self, reason, singularity=''):
        return ForceOutput(np.zeros(2), np.zeros(2), 0.0, True, reason, 0.0, 0.0, singularity)

    def sample(self, theta, theta_dot=None):
        """
        Evaluate the kinematics of one configuration once per cycle.

        Returns ``(sample, reason)``: a :class:`KinematicSample` (position, velocity J·θ̇,
        Jacobian, singularity measures) and '' , or ``(None, reason)`` for a bad θ or θ̇ or a
        θ at which the mechanism does not assemble. Pass the sample to :meth:`torques` and
        its position/velocity to the haptic scene so the cycle computes them once.
        """
        q, why = _vector2(theta, 'theta')
        if q is None:
            return None, why
        qd = None
        if theta_dot is not None:
            qd, why = _vector2(theta_dot, 'theta_dot')
            if qd is None:
                return None, why
        t1, t2 = float(q[0]), float(q[1])
        result = self._point(t1, t2)
        if result is None or result[2] is None:
            return None, (unassembled_reason(t1, t2) if result is None else COLLINEAR_REASON)
        x, y, jac, measures = result[:4]
        if qd is None:
            vel = None
        else:
            w1, w2 = float(qd[0]), float(qd[1])
            vel = (jac[0] * w1 + jac[1] * w2, jac[2] * w1 + jac[3] * w2)
        return KinematicSample((t1, t2), (x, y), vel, jac, measures), ''

    def torques(self, theta, force, bias=None, sample=None):
        """
        Return the :class:`ForceOutput` for force ``force`` (N) at motor angles ``theta``.

        ``bias`` (N·m, optional): a feed-forward torque (e.g. :meth:`feedforward`) added to the
        output; it is clamped to the limit and the force part is scaled to fit beside it.
        ``sample``: the :meth:`sample` of this ``theta`` (optional; computed when absent).
        Never raises on bad input: it answers with zero torque, ``refused=True`` and a reason.
        The numbers are those of :meth:`law`.
        """
        f, why = _vector2(force, 'force')
        if f is None:
            return self._zero(why)
        if sample is None:
            sample, why = self.sample(theta)
            if sample is None:
                return self._zero(why)
        if bias is None:
            b0 = b1 = 0.0
        else:
            b, why = _vector2(bias, 'bias torque')
            if b is None:
                return self._zero(why)
            b0, b1 = float(b[0]), float(b[1])
        f0, f1 = float(f[0]), float(f[1])
        tau0, tau1, s, s_sing, s_lim, near, refused = self.law(sample.jacobian, sample.measures,
                                                               f0, f1, b0, b1)
        reason, kind = law_reason(self.kinematics, sample.theta, s_sing, s_lim, near, refused)
        if refused:
            return self._zero(reason, kind)
        lim0, lim1 = self._lim
        return ForceOutput(np.array((tau0, tau1)), np.array((s * f0, s * f1)), s, False,
                           reason, s_sing, s_lim, kind,
                           np.array((_clamp(b0, lim0), _clamp(b1, lim1))))

    def law(self, jacobian, measures, f0, f1, b0=0.0, b1=0.0):
        """
        Return the force law of one sample in plain floats (no arrays, no result object).

        ``jacobian`` (j00, j01, j10, j11) and ``measures`` (left, right, distal) as
        ``FiveBarKinematics.point`` gives them, the force ``f0, f1`` (N) and the bias
        ``b0, b1`` (N·m), all finite floats (unchecked). Returns ``(tau0, tau1, scale,
        singularity_scale, limit_scale, near, refused)``: the torques (N·m, bias included,
        never above the limit), the factors of the module docstring, ``near`` (inside the
        singularity zone m < m₀) and ``refused`` (the 'refuse' policy there: all zero). The
        rendered force is scale·F, the clamped bias ``clamp(b, ±limit)``; the reason and the
        singularity's kind come from :func:`law_reason` (strings: build them only when
        needed).
        """
        lim0, lim1 = self._lim
        b0 = _clamp(b0, lim0)
        b1 = _clamp(b1, lim1)
        m = min(measures)
        threshold = self._threshold
        near = m < threshold
        s_sing = 1.0
        if near:
            if self._policy == 'refuse':
                return 0.0, 0.0, 0.0, 0.0, 0.0, True, True
            s_sing = singularity_scale(m, threshold)
        j00, j01, j10, j11 = jacobian
        t0 = s_sing * (j00 * f0 + j10 * f1)
        t1 = s_sing * (j01 * f0 + j11 * f1)
        s_lim = 1.0
        # the largest s_lim <= 1 with |b_i + s_lim·t_i| <= limit_i on both joints
        if t0 != 0.0:
            room = (lim0 - b0) if t0 > 0.0 else (lim0 + b0)
            if abs(t0) > room:
                fit = (room if room > 0.0 else 0.0) / abs(t0)
                s_lim = fit if fit < s_lim else s_lim
        if t1 != 0.0:
            room = (lim1 - b1) if t1 > 0.0 else (lim1 + b1)
            if abs(t1) > room:
                fit = (room if room > 0.0 else 0.0) / abs(t1)
                s_lim = fit if fit < s_lim else s_lim
        # The clamp only guards against rounding pushing a joint a hair past its limit.
        return (_clamp(b0 + s_lim * t0, lim0), _clamp(b1 + s_lim * t1, lim1), s_sing * s_lim,
                s_sing, s_lim, near, False)

    def __call__(self, theta, force, bias=None):
        """Alias of :meth:`torques`."""
        return self.torques(theta, force, bias)


#: Reason of a configuration with exactly collinear distal links (no Jacobian).
COLLINEAR_REASON = 'distal links exactly collinear: the Jacobian does not exist'


def unassembled_reason(t1, t2):
    """Return the reason for motor angles (rad) at which the mechanism does not assemble."""
    return ('the mechanism does not assemble at theta = '
            f'{np.degrees(np.array((t1, t2))).round(3).tolist()} deg')


def law_reason(kinematics, theta, s_sing, s_lim, near, refused):
    """
    Return ``(reason, singularity kind)`` of a :meth:`ForceController.law` result.

    ``theta`` (rad) the sample's motor angles; the kind is '' outside the singularity zone.
    The reason is '' when the force went through unchanged.
    """
    kind = kinematics.singularity(np.asarray(theta, dtype=float)) if near else ''
    if refused:
        return f'near a singularity ({kind}): force refused', kind
    reasons = []
    if near:
        reasons.append(f'near a singularity ({kind}): force scaled by {s_sing:.3f}')
    if s_lim < 1.0:
        reasons.append(f'torque limit: force scaled by {s_lim:.3f}')
    return '; '.join(reasons), kind


def _clamp(value, limit):
    """Return min(limit, max(-limit, value)) with the builtins' rules (floats)."""
    low = -limit
    value = value if value > low else low
    return value if value < limit else limit


def _call(fast, fn, a, b):
    """Return a feed-forward source's two torques as floats; (0, 0) if it fails or is bad."""
    try:
        if fast is not None:
            v0, v1 = fast(a, b)
        else:
            value = np.asarray(fn(np.array((a, b))), dtype=float).reshape(-1)
            if value.shape != (2,):
                return _ZERO_PAIR
            v0, v1 = float(value[0]), float(value[1])
    except Exception:  # noqa: BLE001  a broken model must not kill the control loop
        return _ZERO_PAIR
    if not (_isfinite(v0) and _isfinite(v1)):
        return _ZERO_PAIR
    return v0, v1
