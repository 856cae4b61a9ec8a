"""
The force mode's haptic settings: scene, feed-forward and passivity rule (no ROS).

:class:`HapticSetup` holds the force mode's scene as flat settings, the names of
:data:`fivebar_controller.params.HAPTIC_SPEC` (the nodes' parameters): one spring–damper, one
virtual wall, the workspace boundary, a viscous field, the gravity/friction feed-forward gains,
the singularity policy and the loop model the passivity check assumes. The spec validates every
value (type, unit range, a nonzero wall normal); on top of it a change is refused with the
reason (nothing changes) when a stiffness/damping pair lies outside the sampled-data passivity
bound (Colgate and Schenkel, with the assumed delay and the DAQ's velocity filter,
:mod:`fivebar_controller.stability`):

* wall: b = worst device damping along the wall normal over the wall's line and a band
  ``passivity.wall_depth`` behind it (``stability.wall_device_damping``);
* spring, boundary, viscous field (they act in every direction, anywhere): b = the smallest
  eigenvalue of the reflected damping J⁻ᵀ·diag(b_q)·J⁻¹ over the whole reachable, non-singular
  workspace;

both from the plant's joint viscous friction b_q times (1 − ``compensation.friction``): friction
compensation removes that share of the device's dissipation. A pair is accepted when
``stability.check_wall(K, B, control_rate_hz, b, delay_samples, velocity_alpha)`` holds; K = B = 0
is always accepted. Every stored pair is checked, enabled or not, so the node never holds one
outside the bound (switching an effect on cannot make it unstable; changing the rate or the
friction gain re-checks them all). See docs/stability.md.

With ``passivity.layer`` on (the time-domain passivity layer, :mod:`fivebar_controller.
passivity`, configured on the controller by :meth:`HapticSetup.apply`), a pair outside that
bound is accepted up to the layer's stiffness cap, min(``passivity.max_stiffness``, the
device's: the torque-limited force over :data:`CAP_COUNTS` encoder counts,
:class:`DevicePassivity`), and what would have been refused is listed in
:attr:`HapticSetup.notes` as 'rendered with passivity control' (the nodes log it). The layer
is off by default: the a-priori bound then holds for any hand without run-time bookkeeping,
and the observer is exact only when ``passivity.delay_samples`` is the path's real delay (0
in haptic_loop_node's loop process; across processes a command can arrive late or be skipped,
so the force held is not always the one assumed).

:class:`PlantCompensation` gives the feed-forward's gravity and friction torques from the
plant model (``plant.*``).
"""

import math

import numpy as np

from fivebar_dynamics.plant import FiveBarPlant, PlantParams
from fivebar_kinematics import rig
from fivebar_parameters.spec import ParameterError

from . import passivity as tdpa
from . import stability
from .force import FrictionModel
from .haptics import (HapticParameterError, SpringDamper, ViscousField, VirtualWall,
                      WorkspaceBoundary)
from .params import HAPTIC_SPEC, haptic_values, PID_SPEC, plant_values
from .pid import PidConfig

__all__ = ['apply_settings', 'DevicePassivity', 'HapticSetup', 'PASSIVITY_NOTE',
           'PlantCompensation', 'WALL_GRID_SPACING']

_EFFECTS = ('spring', 'wall', 'boundary', 'viscous')

#: Grid spacing (m) of the workspace sampled for the device damping (wall_device_damping's).
WALL_GRID_SPACING = 0.001
#: What a change the bound would have refused is, with the passivity layer on.
PASSIVITY_NOTE = 'rendered with passivity control'
#: Encoder counts the torque-limited force of the stiffest accepted effect must span.
CAP_COUNTS = 10
#: Every n-th grid point is used for the end-effector mass (a mass matrix per point).
_MASS_STRIDE = 20


class DevicePassivity:
    """
    The device's numbers behind the passivity layer's bounds (from the workspace grid).

    ``mass`` (kg): the smallest eigenvalue of the end-effector mass matrix J⁻ᵀ·M·J⁻¹ over the
    workspace (every :data:`_MASS_STRIDE`-th grid point); ``count_displacement`` (m): the largest
    end-effector displacement of one encoder count (resolution × the largest Jacobian column
    norm); ``force_limit`` (N): the smallest end-effector force the torque limit allows in every
    direction (torque limit / the largest column norm); ``stiffness_cap`` (N/m):
    ``passivity.stiffness_cap(force_limit, count_displacement, CAP_COUNTS)``.
    """

    def __init__(self, kinematics, plant_params, theta, torque_limit,
                 resolution=rig.ENCODER_RESOLUTION):
        """Compute the numbers on the grid's motor angles ``theta`` (N, 2) rad."""
        jac = kinematics.jacobian(theta)
        column = float(np.nanmax(np.hypot(jac[..., 0, :], jac[..., 1, :])))
        plant = FiveBarPlant(plant_params, kinematics.geometry)
        masses = []
        for q in theta[::_MASS_STRIDE]:
            j = kinematics.jacobian(q)
            inv = np.linalg.inv(j)
            masses.append(np.linalg.eigvalsh(inv.T @ plant.mass_matrix(q) @ inv)[0])
        self.mass = float(np.min(masses))
        self.count_displacement = float(resolution) * column
        self.force_limit = float(np.min(torque_limit)) / column
        self.stiffness_cap = tdpa.stiffness_cap(self.force_limit, self.count_displacement,
                                                CAP_COUNTS)

    def damping_cap(self, rate_hz, delay_samples):
        """Return ``passivity.damping_bound`` of :attr:`mass` at the loop rate (N·s/m)."""
        return tdpa.damping_bound(self.mass, rate_hz, delay_samples)

    def velocity_floor(self, rate_hz):
        """Return the velocity of one encoder count per period (m/s): δx·rate, the noise."""
        return float(rate_hz) * self.count_displacement


class PlantCompensation:
    """
    Gravity and friction torques of the plant model, the force mode's feed-forward sources.

    ``gravity_torque(q)`` is ``fivebar_dynamics.plant.FiveBarPlant.gravity_torque`` (zero when the
    parameters have no gravity direction, the flat rig); ``friction_torque(qd)`` is a
    :class:`~fivebar_controller.force.FrictionModel` of the plant's viscous and Coulomb
    friction. ``ForceController.feedforward`` weighs them with the gains.
    """

    def __init__(self, params, geometry):
        """Build from ``PlantParams`` and the geometry (ValueError if inconsistent)."""
        self.params = params
        self._gravity_on = params.gravity_direction is not None and params.gravity != 0.0
        self._plant = FiveBarPlant(params, geometry) if self._gravity_on else None
        self._friction = FrictionModel.from_params(params)

    def gravity_torque(self, q):
        """Return g(q) (N·m), the torques that hold the mechanism against gravity."""
        if self._plant is None:
            return np.zeros(2)
        return self._plant.gravity_torque(q)

    def gravity_torque_xy(self, q1, q2):
        """
        Return g(q) as two floats (N·m), the control loop's path.

        (0, 0) without arrays on the flat rig; with a gravity direction it asks the plant
        model, whose public ``gravity_torque`` answers with an array.
        """
        if self._plant is None:
            return 0.0, 0.0
        g = self._plant.gravity_torque((q1, q2))
        return float(g[0]), float(g[1])

    def friction_torque(self, qd):
        """Return the friction torque b·q̇ + f_c·tanh(q̇/v_s) (N·m) to add to the command."""
        return self._friction.friction_torque(qd)

    def friction_torque_xy(self, w1, w2):
        """Return the friction torque of one sample as two floats (N·m), no arrays."""
        return self._friction.friction_torque_xy(w1, w2)


class HapticSetup:
    """
    The haptic scene, feed-forward and passivity rule of the force mode as flat settings.

    ``kinematics``: the controller's ``FiveBarKinematics``; ``plant_params``:
    ``fivebar_dynamics.plant.PlantParams`` of the device (default: the plant defaults, i.e. the
    simulated rig). ``values`` holds the current settings (names of
    :data:`~fivebar_controller.params.HAPTIC_SPEC`, normalised by it). :meth:`check` validates
    a change against the current settings without applying it; :meth:`apply` validates and
    applies it to a :class:`~fivebar_controller.controller.FiveBarController` (nothing changes
    when refused). See the module docstring for the refusal rule.
    """

    def __init__(self, kinematics, plant_params=None, torque_limit=rig.TORQUE_LIMIT):
        """Bind to the kinematics and the plant's parameters; the settings start at defaults."""
        self.kinematics = kinematics
        self.torque_limit = torque_limit
        self._device = None
        #: what the last :meth:`check` accepted only with the passivity layer (log them)
        self.notes = []
        self.plant_params = plant_params if plant_params is not None else PlantParams()
        self.joint_damping = np.array(self.plant_params.viscous_friction, dtype=float)
        self.compensation = PlantCompensation(self.plant_params, kinematics.geometry)
        self.values = HAPTIC_SPEC.defaults()
        self._parsed = self.parse(self.values)
        self._iso = None
        self._workspace = None

    @classmethod
    def from_values(cls, kinematics, values):
        """
        Return the setup of a node's validated values (``plant.*`` and the haptic settings).

        The settings are checked (passivity included) but not applied; ValueError with the
        reason when refused. Apply them with :meth:`apply`.
        """
        setup = cls(kinematics, PlantParams.from_dict(plant_values(values)),
                    values.get('torque_limit', rig.TORQUE_LIMIT))
        parsed, why = setup.check(haptic_values(values))
        if parsed is None:
            raise ValueError(why)
        setup.values = HAPTIC_SPEC.validate(haptic_values(values))
        setup._parsed = parsed
        return setup

    # ------------------------------------------------------------------ validation
    @staticmethod
    def parse(values):
        """
        Return normalised settings (floats, tuples, unit wall normal) of ``values``.

        ``values``: settings by name (missing ones take the spec's defaults). ParameterError
        (a ValueError) with the reason for an unknown name, a malformed or out-of-range value.
        """
        out = HAPTIC_SPEC.validate(values)
        nx, ny = out['wall.normal']
        norm = math.hypot(nx, ny)
        out['wall.normal'] = (nx / norm, ny / norm)
        return out

    def _grid(self):
        """Return the workspace grid (points m, theta rad) of the wall check, computed once."""
        if self._workspace is None:
            self._workspace = stability.workspace_grid(self.kinematics, WALL_GRID_SPACING)
        return self._workspace

    def isotropic_damping(self):
        """
        Return the smallest reflected device damping over the workspace (N·s/m), b_q as is.

        min over ``stability.workspace_grid`` of λ_min(J⁻ᵀ·diag(b_q)·J⁻¹): what an effect
        acting in every direction anywhere (spring, boundary, viscous field) can rely on.
        """
        if self._iso is None:
            _, theta = self._grid()
            b = stability.device_damping(self.kinematics, theta, self.joint_damping)
            self._iso = float(np.nanmin(b)) if b.size else 0.0
        return self._iso

    def wall_damping(self, normal, offset, depth):
        """
        Return the worst device damping along a wall's normal (N·s/m), b_q as is.

        The value of ``stability.wall_device_damping(kinematics, b_q, normal, offset, depth)``
        (the tests check it) on a grid computed once, so a check takes a millisecond instead of
        the grid's tens: the parameter callback runs in the control loop's thread.
        """
        pts, theta = self._grid()
        n = np.asarray(normal, dtype=float)
        n = n / np.hypot(*n)
        s = pts @ n
        band = (s <= offset) & (s >= offset - max(depth, WALL_GRID_SPACING))
        if not np.any(band):
            return math.inf
        b = stability.device_damping(self.kinematics, theta[band], self.joint_damping, n)
        return float(np.min(b))

    def device(self):
        """Return the device's :class:`DevicePassivity` numbers (computed once, ~0.3 s)."""
        if self._device is None:
            _, theta = self._grid()
            self._device = DevicePassivity(self.kinematics, self.plant_params, theta,
                                           self.torque_limit)
        return self._device

    def layer_settings(self, parsed):
        """
        Return the passivity layer's (enabled, rate_hz, delay, max_damping, velocity_floor).

        max_damping = min(passivity.max_damping, the device's bound at this rate and delay);
        velocity_floor: one encoder count per period (the PC's backward-difference velocity
        of the measured positions is noise below it). Off: the device's
        numbers are not computed (the layer only observes).
        """
        on = bool(parsed['passivity.layer'])
        rate = parsed['control_rate_hz']
        delay = parsed['passivity.delay_samples']
        if not on:
            return False, rate, delay, parsed['passivity.max_damping'], 0.0
        dev = self.device()
        return (True, rate, delay,
                min(parsed['passivity.max_damping'], dev.damping_cap(rate, delay)),
                dev.velocity_floor(rate))

    def stiffness_cap(self, parsed):
        """Return the stiffest effect accepted with the layer on (N/m): spec cap ∧ device."""
        return min(parsed['passivity.max_stiffness'], self.device().stiffness_cap)

    def passivity(self, parsed):
        """
        Return [(effect, K, B, b, ok, reason)] of the passivity check of parsed settings.

        b (N·s/m) is the device damping the effect may rely on, already scaled by
        (1 − compensation.friction); ``reason`` is '' when ``ok``.
        """
        rate = parsed['control_rate_hz']
        delay = parsed['passivity.delay_samples']
        alpha = stability.velocity_filter_alpha(parsed['passivity.velocity_cutoff_hz'], rate)
        keep = 1.0 - parsed['compensation.friction']
        rows = []
        for effect in _EFFECTS:
            if effect == 'viscous':
                k, bv = 0.0, parsed['viscous.damping']
            else:
                k, bv = parsed[f'{effect}.stiffness'], parsed[f'{effect}.damping']
            if effect == 'wall':
                b = keep * self.wall_damping(parsed['wall.normal'], parsed['wall.offset'],
                                             parsed['passivity.wall_depth'])
            else:
                b = keep * self.isotropic_damping()
            if k == 0.0 and bv == 0.0:
                rows.append((effect, k, bv, b, True, ''))
                continue
            if math.isinf(b):
                rows.append((effect, k, bv, b, True, ''))  # a wall nobody can touch
                continue
            # The condition of check_wall, evaluated once; check_wall's reason (with the
            # largest passive stiffness, a bisection of tens of ms) only when refused.
            ok = b > stability.required_damping(k, bv, 1.0 / rate, delay, alpha)
            why = '' if ok else stability.check_wall(k, bv, rate, b, delay_samples=delay,
                                                     velocity_alpha=alpha)[1]
            rows.append((effect, k, bv, b, ok, why))
        return rows

    def check(self, changes):
        """
        Return (parsed settings, '') for the current settings updated by ``changes``.

        Or (None, reason) when the result would be malformed or outside the passivity bound;
        nothing changes either way.
        """
        try:
            values = HAPTIC_SPEC.validate(changes, base=self.values)
            parsed = self.parse(values)
            rows = self.passivity(parsed)
        except (ParameterError, ValueError, TypeError) as error:
            return None, str(error)
        notes = []
        layer = parsed['passivity.layer']
        cap = self.stiffness_cap(parsed) if layer and not all(r[4] for r in rows) else 0.0
        for effect, k, bv, b, ok, why in rows:
            if ok:
                continue
            if layer and k <= cap:
                notes.append(f'{effect} stiffness {k:g} N/m with damping {bv:g} N·s/m at '
                             f'control_rate_hz = {parsed["control_rate_hz"]:g} Hz: '
                             f'{PASSIVITY_NOTE} (outside the a-priori bound: {why})')
                continue
            if layer:
                return None, (f'{effect} stiffness {k:g} N/m is above the passivity layer\'s '
                              f'cap {cap:.4g} N/m (passivity.max_stiffness and the device: '
                              f'the torque-limited force over {CAP_COUNTS} encoder counts)')
            # The decisive numbers first: a node's log and parameter answer cut long reasons.
            where = ('along the wall normal over the wall and a '
                     f'{parsed["passivity.wall_depth"] * 1e3:g} mm band behind it'
                     if effect == 'wall' else 'in the worst direction over the workspace')
            comp = parsed['compensation.friction']
            note = f' with compensation.friction {comp:g}' if comp else ''
            scaled = ' × (1 − compensation.friction)' if comp else ''
            return None, (f'{effect} stiffness {k:g} N/m with damping {bv:g} N·s/m is outside '
                          f'the passivity bound at control_rate_hz = '
                          f'{parsed["control_rate_hz"]:g} Hz{note}: {why}; b: device damping '
                          f'{where}, from plant.viscous_friction{scaled}')
        self.notes = notes
        return parsed, ''

    def apply(self, controller, changes=None, checked=None):
        """
        Validate ``changes`` (default: none, i.e. apply the current settings) and apply them.

        Adds the named effects 'spring', 'wall', 'boundary' and 'viscous' to
        ``controller.scene`` when missing. ValueError with the reason, nothing changed, when
        refused. ``checked``: what :meth:`check` already returned for the same ``changes``, so
        the passivity check (milliseconds) is not run twice, e.g. inside a control thread.
        """
        parsed = checked
        if parsed is None:
            parsed, why = self.check(changes or {})
            if parsed is None:
                raise ValueError(why)
        scene = controller.scene
        p = parsed
        try:
            effects = {
                'spring': dict(anchor=p['spring.anchor'], stiffness=p['spring.stiffness'],
                               damping=p['spring.damping'], enabled=p['spring.enabled']),
                'wall': dict(normal=p['wall.normal'], offset=p['wall.offset'],
                             stiffness=p['wall.stiffness'], damping=p['wall.damping'],
                             enabled=p['wall.enabled']),
                'boundary': dict(margin=p['boundary.margin'],
                                 stiffness=p['boundary.stiffness'],
                                 damping=p['boundary.damping'], enabled=p['boundary.enabled']),
                'viscous': dict(damping=p['viscous.damping'],
                                enabled=p['viscous.damping'] > 0.0),
            }
            fresh = {'spring': lambda kw: SpringDamper(name='spring', **kw),
                     'wall': lambda kw: VirtualWall(name='wall', **kw),
                     'boundary': lambda kw: WorkspaceBoundary(self.kinematics, name='boundary',
                                                              **kw),
                     'viscous': lambda kw: ViscousField(name='viscous', **kw)}
            for name, kw in effects.items():  # validate everything before changing anything
                message = scene[name].check(**kw) if name in scene else ''
                if message:
                    raise HapticParameterError(message)
                if name not in scene:
                    fresh[name](kw)
        except HapticParameterError as error:
            raise ValueError(str(error)) from None
        for name, kw in effects.items():
            if name in scene:
                scene.update(name, **kw)
            else:
                scene.add(fresh[name](kw))
        controller.force.singularity_policy = p['singularity_policy']
        on, rate, delay, damping, floor = self.layer_settings(p)
        controller.passivity.configure(rate, delay, damping, floor, enabled=on)
        gains = p['compensation.gravity'], p['compensation.friction']
        # No source at all when both gains are 0: the cycle then skips the feed-forward.
        controller.force.set_compensation(self.compensation if any(gains) else None,
                                          gravity_gain=gains[0], friction_gain=gains[1])
        self.values = HAPTIC_SPEC.validate(changes or {}, base=self.values)
        self._parsed = parsed
        return parsed

    @property
    def settings(self):
        """Return a copy of the current parsed settings."""
        return dict(self._parsed)


def apply_settings(core, haptics, changes, values, checked=None):
    """
    Apply accepted runtime settings to a controller: the one rule the node and the law share.

    ``core``: the :class:`~fivebar_controller.controller.FiveBarController`; ``haptics``: its
    :class:`HapticSetup`; ``changes``: the settings that changed (by name); ``values``: all
    current settings after the change (the node's values, the law's merged settings);
    ``checked``: what :meth:`HapticSetup.check` (node) or :meth:`HapticSetup.parse` (law, the
    node already checked) returned for the haptic changes, so the millisecond passivity check
    is not run again (None: checked here). The haptic settings, the torque limit and the PID
    (re-built when a gain or the limit changed), approach, inertia scheduling, feed-forward,
    cross-fade time, force-command timeout, and last the mode (its cross-fade starts from the
    torque last applied). Returns True when the mode switched (the switch zeroed the force
    command). ValueError from a setter (nothing after it is applied).
    """
    haptic = {k: v for k, v in changes.items() if k in HAPTIC_SPEC}
    if haptic:
        haptics.apply(core, haptic, checked=checked)
    if 'torque_limit' in changes:
        core.set_torque_limit(values['torque_limit'])
    if set(changes) & set(PID_SPEC.names) or 'torque_limit' in changes:
        core.set_pid_config(PidConfig.from_values(values, core.torque_limit))
    core.set_approach(values['approach'], values['approach_speed'])
    core.set_inertia_reference(values['inertia_reference'])
    core.set_feedforward(values['feedforward'])
    core.set_switch_time(values['switch_time'])
    core.set_force_command_timeout(values['force_command_timeout'])
    switched = values['mode'] != core.mode
    if switched:
        core.set_mode(values['mode'])
    return switched
