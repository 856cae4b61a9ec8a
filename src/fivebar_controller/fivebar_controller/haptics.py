"""
Haptic effects: Cartesian forces from the end-effector's position and velocity (no ROS).

Each effect maps the end-effector position p = (x, y) (m) and velocity v = (ẋ, ẏ) (m/s, or
None when unknown: damping terms are then zero) in the frame ``fivebar_base`` to a force
F (N) on the end-effector. The force controller (:mod:`fivebar_controller.force`) turns F into
joint torques, τ = Jᵀ F.

Effects:

* :class:`SpringDamper` — F = K·(anchor − p) − B·v.
* :class:`VirtualWall` — half-plane n·p ≥ offset is free space (n the unit normal, pointing
  out of the wall). Penetration δ = offset − n·p; in contact (δ > 0)
  F = n·max(0, K·δ − B·(n·v)), outside F = 0. One-sided: the normal force is clipped at ≥ 0
  so the wall never pulls, not even while the hand leaves it fast, and damping acts only in
  contact.
* :class:`WorkspaceBoundary` — soft walls a ``margin`` inside the edge of the reachable
  workspace, each one-sided like :class:`VirtualWall` and pushing inward: the reach annuli of
  both chains (|l1 − l2| ≤ |OE| ≤ l1 + l2, the same around C), the base line y ≥ 0, and the
  motor joint limits (θ_i of the inverse kinematics, distance linearised by |∇θ_i(p)|).
* :class:`ViscousField` — F = −B·v.
* :class:`HapticScene` — the sum of a list of effects, with the largest penetration and the
  per-effect contributions.

Parameters are validated (finite; stiffness, damping, margin ≥ 0; normal of unit length within
1e-6) at construction and by :meth:`Effect.update`, which refuses a bad set with
:class:`HapticParameterError` (a ValueError) and changes nothing; :meth:`Effect.check`
returns the reason without raising (for ROS parameter callbacks). Every effect has an
``enabled`` flag. Rendering runs on every joint-state message (up to 1 kHz), so it uses plain
float arithmetic (numpy costs µs per call on 2-vectors); :meth:`HapticScene.render_xy` is the
control loop's entry (floats in, floats out, no arrays, no per-effect dict), and
:meth:`HapticScene.render` gives the same numbers with the per-effect contributions. The bench
script measures it.
"""

import math

import numpy as np

#: Largest accepted deviation of a wall normal's length from 1.
UNIT_TOLERANCE = 1e-6

_isfinite = math.isfinite


class HapticParameterError(ValueError):
    """A haptic effect parameter that is not acceptable; nothing was changed."""


# ---------------------------------------------------------------------- validators
def _number(value, name):
    if isinstance(value, (bool, str, bytes)) or value is None:
        raise HapticParameterError(f'{name} must be a finite number, got {value!r}')
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise HapticParameterError(f'{name} must be a finite number, got {value!r}') from None
    if not math.isfinite(number):
        raise HapticParameterError(f'{name} must be finite, got {value!r}')
    return number


def _non_negative(value, name):
    number = _number(value, name)
    if number < 0.0:
        raise HapticParameterError(f'{name} must be non-negative, got {value!r}')
    return number


def _vector(value, name):
    if isinstance(value, (str, bytes)) or value is None:
        raise HapticParameterError(f'{name} must be two finite numbers (x, y), got {value!r}')
    try:
        array = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise HapticParameterError(
            f'{name} must be two finite numbers (x, y), got {value!r}') from None
    if array.shape != (2,):
        raise HapticParameterError(f'{name} must have 2 components (x, y), got shape '
                                   f'{array.shape}')
    if not np.all(np.isfinite(array)):
        raise HapticParameterError(f'{name} must be finite, got {array.tolist()}')
    return (float(array[0]), float(array[1]))


def _unit(value, name):
    vector = _vector(value, name)
    norm = math.hypot(*vector)
    if abs(norm - 1.0) > UNIT_TOLERANCE:
        raise HapticParameterError(f'{name} must be a unit vector, got {list(vector)} of length '
                                   f'{norm:.6g}')
    return (vector[0] / norm, vector[1] / norm)


def _flag(value, name):
    if not isinstance(value, (bool, np.bool_)):
        raise HapticParameterError(f'{name} must be true or false, got {value!r}')
    return bool(value)


def _point(p, name):
    """Return (x, y) floats of a finite 2-vector, or raise ValueError."""
    try:
        x, y = p
        x, y = float(x), float(y)
    except (TypeError, ValueError):
        raise ValueError(f'{name} must be two numbers, got {p!r}') from None
    if not (math.isfinite(x) and math.isfinite(y)):
        raise ValueError(f'{name} must be finite, got {[x, y]}')
    return x, y


# ---------------------------------------------------------------------- effects
class Effect:
    """
    Base class: validated, runtime-changeable parameters and the rendering interface.

    Subclasses list their parameters in ``PARAMETERS`` (name → validator) and implement
    :meth:`render`. ``name`` identifies the effect in a :class:`HapticScene`.
    """

    PARAMETERS = {}
    _COMMON = {'enabled': _flag}
    kind = 'effect'

    def __init__(self, name=None, enabled=True, **params):
        """Validate every parameter (all required) and set them."""
        missing = set(self.PARAMETERS) - set(params)
        if missing:
            raise HapticParameterError(f'{type(self).__name__} needs {sorted(missing)}')
        self.name = str(name) if name is not None else self.kind
        self.enabled = True
        self.update(enabled=enabled, **params)

    def _validated(self, params):
        spec = dict(self.PARAMETERS)
        spec.update(self._COMMON)
        unknown = set(params) - set(spec)
        if unknown:
            raise HapticParameterError(f'unknown parameter(s) {sorted(unknown)} for '
                                       f'{type(self).__name__}; expected {sorted(spec)}')
        return {key: spec[key](value, key) for key, value in params.items()}

    def check(self, **params):
        """Return '' if ``params`` would be accepted by :meth:`update`, else the reason."""
        try:
            self._validated(params)
        except HapticParameterError as error:
            return str(error)
        return ''

    def update(self, **params):
        """Change parameters at runtime; a bad set raises HapticParameterError, changes nothing."""
        values = self._validated(params)
        for key, value in values.items():
            setattr(self, key, value)

    def params(self):
        """Return the current parameters as a dict (tuples for vectors)."""
        names = list(self.PARAMETERS) + list(self._COMMON)
        return {key: getattr(self, key) for key in names if hasattr(self, key)}

    def render(self, x, y, vx, vy):
        """Return (fx, fy, penetration) for position (x, y) m and velocity (vx, vy) m/s."""
        raise NotImplementedError

    def force(self, p, v=None):
        """Return the Cartesian output (N) at position ``p`` (m) and velocity ``v`` (m/s)."""
        x, y = _point(p, 'position')
        vx, vy = (0.0, 0.0) if v is None else _point(v, 'velocity')
        fx, fy, _ = self.render(x, y, vx, vy)
        return np.array((fx, fy))

    def penetration(self, p):
        """Return how deep ``p`` is inside this effect's wall(s) (m); 0 for non-walls."""
        x, y = _point(p, 'position')
        return self.render(x, y, 0.0, 0.0)[2]

    def __repr__(self):
        """Show the class, name and parameters."""
        args = ', '.join(f'{k}={v!r}' for k, v in self.params().items())
        return f'{type(self).__name__}(name={self.name!r}, {args})'


class SpringDamper(Effect):
    """
    Cartesian spring–damper to a point: F = K·(anchor − p) − B·v.

    ``anchor`` (m), ``stiffness`` K (N/m, ≥ 0), ``damping`` B (N·s/m, ≥ 0).
    """

    PARAMETERS = {'anchor': _vector, 'stiffness': _non_negative, 'damping': _non_negative}
    kind = 'spring'

    def __init__(self, anchor, stiffness, damping=0.0, name=None, enabled=True):
        """Validate and set the parameters."""
        super().__init__(name=name, enabled=enabled, anchor=anchor, stiffness=stiffness,
                         damping=damping)

    def render(self, x, y, vx, vy):
        """Return (fx, fy, 0)."""
        k, b = self.stiffness, self.damping
        ax, ay = self.anchor
        return k * (ax - x) - b * vx, k * (ay - y) - b * vy, 0.0


class VirtualWall(Effect):
    """
    One-sided wall on a half-plane; n·p ≥ offset is free space.

    ``normal`` n (unit, pointing into free space), ``offset`` (m), ``stiffness`` K (N/m),
    ``damping`` B (N·s/m). δ = offset − n·p; F = n·max(0, K·δ − B·n·v) when δ > 0, else 0.
    """

    PARAMETERS = {'normal': _unit, 'offset': _number, 'stiffness': _non_negative,
                  'damping': _non_negative}
    kind = 'wall'

    def __init__(self, normal, offset, stiffness, damping=0.0, name=None, enabled=True):
        """Validate and set the parameters."""
        super().__init__(name=name, enabled=enabled, normal=normal, offset=offset,
                         stiffness=stiffness, damping=damping)

    def render(self, x, y, vx, vy):
        """Return (fx, fy, penetration δ ≥ 0)."""
        nx, ny = self.normal
        depth = self.offset - (nx * x + ny * y)
        if depth <= 0.0:
            return 0.0, 0.0, 0.0
        fn = self.stiffness * depth - self.damping * (nx * vx + ny * vy)
        if fn <= 0.0:
            return 0.0, 0.0, depth
        return fn * nx, fn * ny, depth


class ViscousField(Effect):
    """Viscous field everywhere: F = −B·v, ``damping`` B (N·s/m, ≥ 0)."""

    PARAMETERS = {'damping': _non_negative}
    kind = 'viscous'

    def __init__(self, damping, name=None, enabled=True):
        """Validate and set the parameter."""
        super().__init__(name=name, enabled=enabled, damping=damping)

    def render(self, x, y, vx, vy):
        """Return (fx, fy, 0)."""
        return -self.damping * vx, -self.damping * vy, 0.0


class WorkspaceBoundary(Effect):
    """
    Soft one-sided walls ``margin`` inside the edge of the reachable workspace.

    Constraints g_i(p) ≥ 0, each with its inward unit direction u_i = ∇g_i/|∇g_i| and the
    linearised distance d_i = g_i/|∇g_i| (exact for the circles and the line):

    * outer and inner reach of the left chain, l1 + l2 − |OE| ≥ 0 and |OE| − |l1 − l2| ≥ 0
      (the inner one only when l1 ≠ l2), and the same for the right chain around C;
    * the base line, y ≥ 0 (the workspace is y > 0);
    * the joint limits, θ1(p) − θ1_min ≥ 0, θ1_max − θ1(p) ≥ 0 and the same for θ2, with
      θ_i(p) the inverse kinematics of the configured elbow branch (skipped where a chain
      cannot reach: the annulus walls act there).

    Where d_i < margin, δ_i = margin − d_i and the wall pushes u_i·max(0, K·δ_i − B·u_i·v).
    The reported penetration is the largest δ_i. ``kinematics``: a ``FiveBarKinematics``
    (fixed); ``margin`` (m, ≥ 0), ``stiffness`` (N/m), ``damping`` (N·s/m) are changeable.
    Mind the margin on the thesis device: the 90°/90° home lies only 2.8 mm inside the reach
    of both chains, so a margin above that pushes at home. The stiffness is subject to the
    same passivity bound as a wall (:mod:`fivebar_controller.stability`).
    """

    PARAMETERS = {'margin': _non_negative, 'stiffness': _non_negative,
                  'damping': _non_negative}
    kind = 'boundary'

    def __init__(self, kinematics, margin, stiffness, damping=0.0, name=None, enabled=True):
        """Read the geometry from ``kinematics`` and validate the parameters."""
        g = kinematics.geometry
        self.kinematics = kinematics
        self._l = (float(g.l0), float(g.l1), float(g.l2), float(g.l3), float(g.l4))
        self._limits = ((float(g.theta1_min), float(g.theta1_max)),
                        (float(g.theta2_min), float(g.theta2_max)))
        self._elbows = (float(g.elbow1), float(g.elbow2))
        super().__init__(name=name, enabled=enabled, margin=margin, stiffness=stiffness,
                         damping=damping)

    def distances(self, x, y):
        """Return [(name, d_i, ux, uy)] for every constraint at (x, y) (m; inward unit u)."""
        l0, l1, l2, l3, l4 = self._l
        out = []
        for chain, cx, la, lb, elbow, (lo, hi) in (
                ('left', 0.0, l1, l2, self._elbows[0], self._limits[0]),
                ('right', l0, l4, l3, self._elbows[1], self._limits[1])):
            rx, ry = x - cx, y
            r = math.hypot(rx, ry)
            if r < 1e-9:  # on a motor axis: no direction (the inner annulus/limits act)
                continue
            ux, uy = rx / r, ry / r
            out.append((f'{chain} reach outer', la + lb - r, -ux, -uy))
            if la != lb:
                out.append((f'{chain} reach inner', r - abs(la - lb), ux, uy))
            c = (la * la - lb * lb + r * r) / (2.0 * la * r)
            if not -1.0 < c < 1.0:
                continue
            beta = math.acos(c)
            theta = math.atan2(ry, rx) + elbow * beta
            mid = 0.5 * (lo + hi)
            theta = mid + (math.pi - (math.pi - (theta - mid)) % (2.0 * math.pi))
            # ∇θ = ∇atan2 + elbow·∇acos(c);  ∇acos(c) = −(dc/dr)/sin β · p/r.
            dc_dr = 0.5 / la - (la * la - lb * lb) / (2.0 * la * r * r)
            g_r = -elbow * dc_dr / math.sin(beta)
            gx = -ry / (r * r) + g_r * ux
            gy = rx / (r * r) + g_r * uy
            norm = math.hypot(gx, gy)
            if not norm > 0.0:
                continue
            out.append((f'theta{1 if chain == "left" else 2} min', (theta - lo) / norm,
                        gx / norm, gy / norm))
            out.append((f'theta{1 if chain == "left" else 2} max', (hi - theta) / norm,
                        -gx / norm, -gy / norm))
        out.append(('base line', y, 0.0, 1.0))
        return out

    def render(self, x, y, vx, vy):
        """
        Return (fx, fy, largest penetration of the margin band).

        The constraints of :meth:`distances`, in its order and with its expressions, summed
        without building the list (the control loop's path).
        """
        margin, k, b = self.margin, self.stiffness, self.damping
        l0, l1, l2, l3, l4 = self._l
        (lo1, hi1), (lo2, hi2) = self._limits
        state = (0.0, 0.0, 0.0)
        state = self._chain(state, x, y, vx, vy, margin, k, b, 0.0, l1, l2, self._elbows[0],
                            lo1, hi1)
        state = self._chain(state, x, y, vx, vy, margin, k, b, l0, l4, l3, self._elbows[1],
                            lo2, hi2)
        return _push(state, margin, k, b, y, 0.0, 1.0, vx, vy)  # the base line

    @staticmethod
    def _chain(state, x, y, vx, vy, margin, k, b, cx, la, lb, elbow, lo, hi):
        """Add one chain's reach and joint-limit walls to ``state`` (fx, fy, deepest)."""
        rx, ry = x - cx, y
        r = math.hypot(rx, ry)
        if r < 1e-9:
            return state
        ux, uy = rx / r, ry / r
        state = _push(state, margin, k, b, la + lb - r, -ux, -uy, vx, vy)
        if la != lb:
            state = _push(state, margin, k, b, r - abs(la - lb), ux, uy, vx, vy)
        c = (la * la - lb * lb + r * r) / (2.0 * la * r)
        if not -1.0 < c < 1.0:
            return state
        beta = math.acos(c)
        theta = math.atan2(ry, rx) + elbow * beta
        mid = 0.5 * (lo + hi)
        theta = mid + (math.pi - (math.pi - (theta - mid)) % (2.0 * math.pi))
        dc_dr = 0.5 / la - (la * la - lb * lb) / (2.0 * la * r * r)
        g_r = -elbow * dc_dr / math.sin(beta)
        gx = -ry / (r * r) + g_r * ux
        gy = rx / (r * r) + g_r * uy
        norm = math.hypot(gx, gy)
        if not norm > 0.0:
            return state
        state = _push(state, margin, k, b, (theta - lo) / norm, gx / norm, gy / norm, vx, vy)
        return _push(state, margin, k, b, (hi - theta) / norm, -gx / norm, -gy / norm, vx, vy)


def _push(state, margin, k, b, dist, ux, uy, vx, vy):
    """Add one soft one-sided wall at distance ``dist`` along inward ``u`` to ``state``."""
    depth = margin - dist
    if depth <= 0.0:
        return state
    fx, fy, deepest = state
    if depth > deepest:
        deepest = depth
    fn = k * depth - b * (ux * vx + uy * vy)
    if fn > 0.0:
        fx += fn * ux
        fy += fn * uy
    return fx, fy, deepest


# ---------------------------------------------------------------------- scene
class SceneOutput:
    """
    One rendering of a :class:`HapticScene`.

    ``force`` (N, array (2,)), ``penetration`` (m, the largest over the walls and the
    boundary), ``contributions`` (effect name → (fx, fy) N, enabled effects only), ``ok`` and
    ``reason`` (False with zero force when the position or velocity was bad).
    """

    __slots__ = ('force', 'penetration', 'contributions', 'ok', 'reason')

    def __init__(self, force, penetration, contributions, ok=True, reason=''):
        """Store the fields."""
        self.force = force
        self.penetration = penetration
        self.contributions = contributions
        self.ok = ok
        self.reason = reason

    def __repr__(self):
        """Show the fields."""
        return (f'SceneOutput(force={self.force!r}, penetration={self.penetration!r}, '
                f'contributions={self.contributions!r}, ok={self.ok!r}, '
                f'reason={self.reason!r})')


class HapticScene:
    """
    A set of named effects whose forces add up.

    Names must be unique (a duplicate gets a numeric suffix when added). :meth:`render` never
    raises on bad input: it answers zero force with ``ok=False`` and the reason.
    """

    def __init__(self, effects=()):
        """Add ``effects`` in order."""
        self._effects = {}
        self._order = ()  # the effects in order, a tuple for render_xy
        for effect in effects:
            self.add(effect)

    def add(self, effect):
        """Add an effect and return the name it is stored under."""
        if not isinstance(effect, Effect):
            raise TypeError(f'expected a haptic Effect, got {effect!r}')
        name, i = effect.name, 1
        while name in self._effects:
            name = f'{effect.name}{i}'
            i += 1
        effect.name = name
        self._effects[name] = effect
        self._order = tuple(self._effects.values())
        return name

    def remove(self, name):
        """Remove and return the effect ``name`` (KeyError if absent)."""
        effect = self._effects.pop(name)
        self._order = tuple(self._effects.values())
        return effect

    def __getitem__(self, name):
        """Return the effect ``name``."""
        return self._effects[name]

    def __contains__(self, name):
        """Return True if an effect is called ``name``."""
        return name in self._effects

    def __iter__(self):
        """Iterate over the effects in order."""
        return iter(list(self._effects.values()))

    def __len__(self):
        """Return the number of effects."""
        return len(self._effects)

    @property
    def names(self):
        """Return the effect names in order."""
        return list(self._effects)

    def update(self, name, **params):
        """Update effect ``name``'s parameters (KeyError / HapticParameterError, no change)."""
        if name not in self._effects:
            raise KeyError(f'no haptic effect called {name!r}; have {self.names}')
        self._effects[name].update(**params)

    def render(self, p, v=None):
        """Return the :class:`SceneOutput` at position ``p`` (m), velocity ``v`` (m/s)."""
        try:
            x, y = _point(p, 'position')
            vx, vy = (0.0, 0.0) if v is None else _point(v, 'velocity')
        except ValueError as error:
            return SceneOutput(np.zeros(2), 0.0, {}, False, str(error))
        fx = fy = deepest = 0.0
        contributions = {}
        for name, effect in self._effects.items():
            if not effect.enabled:
                continue
            ex, ey, depth = effect.render(x, y, vx, vy)
            fx += ex
            fy += ey
            if depth > deepest:
                deepest = depth
            contributions[name] = (ex, ey)
        return SceneOutput(np.array((fx, fy)), deepest, contributions)

    def render_xy(self, x, y, vx, vy):
        """
        Return ``(fx, fy, penetration)`` (N, N, m) at (x, y) m moving at (vx, vy) m/s.

        The force and penetration of :meth:`render`, bit for bit, in plain floats: no arrays,
        no contributions dict (the control loop's entry). A non-finite input gives
        (0, 0, 0), like :meth:`render`'s ``ok=False``.
        """
        if not (_isfinite(x) and _isfinite(y) and _isfinite(vx) and _isfinite(vy)):
            return 0.0, 0.0, 0.0
        fx = fy = deepest = 0.0
        for effect in self._order:
            if not effect.enabled:
                continue
            ex, ey, depth = effect.render(x, y, vx, vy)
            fx += ex
            fy += ey
            if depth > deepest:
                deepest = depth
        return fx, fy, deepest
