"""
The fivebar controller core: position (PID) and force (haptic) modes, no ROS.

:class:`FiveBarController` is what ``pid_controller_node`` and ``force_controller_node`` wrap and
what the offline gain study drives directly, so the node and the study run the same code. One
call of :meth:`FiveBarController.update` per joint-state sample returns a :class:`ControlStep`
holding the torque to send and everything ``fivebar_msgs/ControllerState`` carries.

Modes:

* ``idle``: zero torque. It is also what the position mode does before it has a target: the
  device was placed by hand and must not be pulled anywhere nobody asked for; zero torque
  keeps the hardware watchdog fed while leaving the device free.
* ``position``: the thesis' joint-space PID to desired motor angles (from a Cartesian target
  through inverse kinematics, or given directly). With ``approach='min_jerk'`` a Cartesian
  target is reached along a straight minimum-jerk path with a speed limit instead of a step;
  each sample of the path is turned into motor angles by the kinematics library.
* ``force``: τ = Jᵀ F for F = the commanded force plus the haptic scene's force (springs,
  walls, workspace boundary, viscous field), through :class:`~fivebar_controller.force.
  ForceController` (direction-preserving torque limit, singularity fade, NaN → zero).

Switching mode never makes the torque jump: the output cross-fades linearly from the torque
applied at the switch to the new law's output over ``switch_time`` seconds.

Bad samples (NaN/inf angles, a configuration that does not assemble, a stale sample) give zero
torque and a reason; nothing raises out of :meth:`update`.

Haptic settings. :class:`HapticSetup` holds the force mode's scene as flat, validated settings
(the node's ROS parameters, :data:`HAPTIC_PARAMETERS`): one spring–damper, one virtual wall,
the workspace boundary, a viscous field, the gravity/friction feed-forward gains, the
singularity policy and the loop model the passivity check assumes. A change is validated as a
whole and refused with the reason (nothing changes) when a value is malformed or when a
stiffness/damping pair lies outside the sampled-data passivity bound (Colgate and Schenkel, with
one period of delay and the DAQ's velocity filter, :mod:`fivebar_controller.stability`):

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
"""

from dataclasses import dataclass, field
import math

import numpy as np

from fivebar_dynamics.plant import FiveBarPlant, PlantParams
from fivebar_kinematics.rig import TORQUE_LIMIT, torque_to_volts, VOLTAGE_LIMIT, VOLTS_PER_NM

from . import stability
from .force import ForceController, FrictionModel, SINGULARITY_POLICIES
from .haptics import (HapticParameterError, HapticScene, SpringDamper, ViscousField,
                      VirtualWall, WorkspaceBoundary)
from .pid import JointPid, PidConfig
from .trajectory import MinimumJerkTrajectory

MODES = ('idle', 'position', 'force')
APPROACHES = ('step', 'min_jerk')
_NAN2 = (math.nan, math.nan)


@dataclass
class ControlStep:
    """One control cycle: the torque to apply and the state to publish (SI units)."""

    mode: str
    torque: np.ndarray
    measured: np.ndarray
    velocity: np.ndarray
    desired: np.ndarray = field(default_factory=lambda: np.full(2, np.nan))
    error: np.ndarray = field(default_factory=lambda: np.zeros(2))
    integral: np.ndarray = field(default_factory=lambda: np.zeros(2))
    derivative: np.ndarray = field(default_factory=lambda: np.zeros(2))
    saturated: np.ndarray = field(default_factory=lambda: np.zeros(2, dtype=bool))
    target: tuple = _NAN2
    end_effector: tuple = _NAN2
    cartesian_error: tuple = _NAN2
    force_commanded: tuple = (0.0, 0.0)
    force_rendered: tuple = (0.0, 0.0)
    penetration: float = 0.0
    reason: str = ''

    @property
    def voltage(self):
        """Return the amplifier voltages the torque corresponds to (V, clamped)."""
        return torque_to_volts(self.torque)


class FiveBarController:
    """Position and force control of the five-bar from joint-state samples."""

    def __init__(self, kinematics, pid_config=None, torque_limit=TORQUE_LIMIT,
                 approach='step', approach_speed=0.05, switch_time=0.1,
                 singularity_policy='scale', mode='position'):
        """
        Build the controller; see the module docstring for the meaning of each argument.

        ``torque_limit`` (N·m) bounds every output in every mode; it may not exceed the
        voltage clamp's equivalent (``VOLTAGE_LIMIT / VOLTS_PER_NM``).
        """
        self.kinematics = kinematics
        self._check_limit(torque_limit)
        self.torque_limit = float(torque_limit)
        config = pid_config if pid_config is not None else PidConfig()
        config = config.replace(torque_limit=min(config.torque_limit, self.torque_limit)) \
            if np.ndim(config.torque_limit) == 0 else config
        self.pid = JointPid(config)
        self.force = ForceController(kinematics, torque_limit=self.torque_limit,
                                     singularity_policy=singularity_policy)
        self.scene = HapticScene()
        self.set_approach(approach, approach_speed)
        self.switch_time = self._non_negative(switch_time, 'switch_time')
        if mode not in MODES:
            raise ValueError(f'mode must be one of {MODES}, got {mode!r}')
        self._mode = mode
        self._target_joints = None
        self._target_point = None
        self._trajectory = None
        self._force_command = np.zeros(2)
        self._last_q = None
        self._last_t = None
        self._last_torque = np.zeros(2)
        self._blend_from = None
        self._blend_t0 = None

    # ------------------------------------------------------------------ configuration
    @staticmethod
    def _check_limit(value):
        limit = VOLTAGE_LIMIT / VOLTS_PER_NM
        if not (isinstance(value, (int, float)) and math.isfinite(value) and 0 < value):
            raise ValueError(f'torque_limit must be a positive finite number, got {value!r}')
        if value > limit * (1 + 1e-12):
            raise ValueError(f'torque_limit {value} N·m exceeds what the ±{VOLTAGE_LIMIT} V '
                             f'clamp lets through ({limit:.4f} N·m)')

    @staticmethod
    def _non_negative(value, name):
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
            raise ValueError(f'{name} must be a finite number >= 0, got {value!r}')
        return float(value)

    def set_torque_limit(self, value):
        """Change the output torque limit (N·m); ValueError and no change if invalid."""
        self._check_limit(value)
        self.pid.set_config(self.pid.config.replace(torque_limit=float(value)))
        self.force.torque_limit = float(value)
        self.torque_limit = float(value)

    def set_pid_config(self, config):
        """Replace the PID gains/limits (validated by the PID; the integral is kept)."""
        if np.ndim(config.torque_limit) == 0 and config.torque_limit > self.torque_limit:
            config = config.replace(torque_limit=self.torque_limit)
        self.pid.set_config(config)

    def set_approach(self, approach, speed):
        """Choose 'step' or 'min_jerk' (with its peak speed, m/s) for Cartesian targets."""
        if approach not in APPROACHES:
            raise ValueError(f'approach must be one of {APPROACHES}, got {approach!r}')
        if not (isinstance(speed, (int, float)) and math.isfinite(speed) and speed > 0):
            raise ValueError(f'approach_speed must be a positive finite number (m/s), '
                             f'got {speed!r}')
        self.approach = approach
        self.approach_speed = float(speed)

    @property
    def mode(self):
        """Return the current mode."""
        return self._mode

    def set_mode(self, mode):
        """Switch mode; the output cross-fades from the last torque over ``switch_time``."""
        if mode not in MODES:
            raise ValueError(f'mode must be one of {MODES}, got {mode!r}')
        if mode == self._mode:
            return
        self._mode = mode
        self._blend_from = self._last_torque.copy()
        self._blend_t0 = None  # set by the next update, at its sample time
        if mode == 'position':
            self.pid.reset()
            self._trajectory = None

    # ------------------------------------------------------------------ targets
    @property
    def target_joints(self):
        """Return the desired motor angles (rad) or None."""
        return None if self._target_joints is None else self._target_joints.copy()

    @property
    def target_point(self):
        """Return the Cartesian target (m) or None (when targets are given as joints)."""
        return self._target_point

    def set_target_joints(self, motor_angles):
        """Set desired motor angles (rad); returns (ok, reason), nothing changes if not ok."""
        res = self.kinematics.solve_forward(motor_angles)
        if not res.ok:
            return False, res.reason
        self._target_joints = np.array(motor_angles, dtype=float).reshape(2)
        self._target_point = res.position
        self._trajectory = None
        return True, ''

    def set_target_point(self, point, motor_angles=None):
        """
        Set a Cartesian target (m) with its motor angles (rad) from inverse kinematics.

        ``motor_angles`` normally comes from the ``/fivebar/inverse_kinematics`` service; when
        None the library solves it here. Returns (ok, reason); nothing changes if not ok.
        """
        res = self.kinematics.solve_inverse(point)
        if not res.ok:
            return False, res.reason
        goal = np.array(res.motor_angles if motor_angles is None else motor_angles, dtype=float)
        if goal.shape != (2,) or not np.all(np.isfinite(goal)):
            return False, f'motor angles must be two finite numbers, got {motor_angles!r}'
        point = (float(point[0]), float(point[1]))
        self._target_joints = goal
        self._target_point = point
        self._trajectory = None
        if self.approach == 'min_jerk' and self._last_q is not None:
            start = self.kinematics.forward(self._last_q)
            if np.all(np.isfinite(start)):
                self._trajectory = MinimumJerkTrajectory(tuple(start), point, self._last_t,
                                                         self.approach_speed)
        return True, ''

    def clear_target(self):
        """Forget the target: the position mode outputs zero torque until a new one."""
        self._target_joints = None
        self._target_point = None
        self._trajectory = None

    def set_force_command(self, force):
        """Set the commanded end-effector force (N, base frame); (ok, reason)."""
        f = np.asarray(force, dtype=float).reshape(-1) if np.ndim(force) else None
        if f is None or f.shape != (2,) or not np.all(np.isfinite(f)):
            self._force_command = np.zeros(2)
            return False, f'force must be two finite numbers (N); got {force!r}: zero force'
        self._force_command = f
        return True, ''

    @property
    def force_command(self):
        """Return the commanded force (N)."""
        return self._force_command.copy()

    # ------------------------------------------------------------------ the cycle
    def zero(self, measured=(math.nan, math.nan), velocity=(0.0, 0.0), reason=''):
        """Return a zero-torque step (and remember that zero torque is what was applied)."""
        self._last_torque = np.zeros(2)
        return ControlStep(self._mode, np.zeros(2), np.asarray(measured, dtype=float),
                           np.asarray(velocity, dtype=float), reason=reason,
                           target=self._target_point or _NAN2)

    def update(self, t, measured, velocity=None):
        """Run one cycle for the sample at time ``t`` (s) and return a :class:`ControlStep`."""
        q = np.asarray(measured, dtype=float).reshape(-1)
        qd = None if velocity is None else np.asarray(velocity, dtype=float).reshape(-1)
        if q.shape != (2,) or not np.all(np.isfinite(q)) or not math.isfinite(t):
            return self.zero(reason='joint state is not two finite angles: zero torque')
        if qd is not None and (qd.shape != (2,) or not np.all(np.isfinite(qd))):
            qd = None
        qd_out = qd if qd is not None else np.zeros(2)
        sample, why = self.force.sample(q, qd)
        if sample is None:
            return self.zero(q, qd_out, why + ': zero torque')
        self._last_q, self._last_t = q, float(t)
        ee = sample.position
        if self._mode == 'position' and self._target_joints is not None:
            step = self._position_step(t, q, qd, ee)
        elif self._mode == 'force':
            step = self._force_step(q, qd_out, sample)
        else:
            reason = 'no target yet: zero torque' if self._mode == 'position' else 'idle'
            step = ControlStep(self._mode, np.zeros(2), q, qd_out, reason=reason)
        step.end_effector = ee
        step.velocity = qd_out
        if self._target_point is not None and step.mode == 'position':
            step.target = self._target_point
            step.cartesian_error = (self._target_point[0] - ee[0], self._target_point[1] - ee[1])
        step.torque = self._blend(t, step.torque)
        self._last_torque = step.torque.copy()
        return step

    def _position_step(self, t, q, qd, ee):
        desired = self._target_joints
        desired_velocity = None
        if self._trajectory is not None:
            p, v = self._trajectory.sample(t)
            res = self.kinematics.solve_inverse(p)
            if res.ok:
                desired = np.array(res.motor_angles)
                try:
                    desired_velocity = np.linalg.solve(res.jacobian, np.asarray(v))
                except np.linalg.LinAlgError:
                    desired_velocity = None
            if self._trajectory.done(t):
                self._trajectory = None
        out = self.pid.update(desired, q, t, measured_velocity=qd,
                              desired_velocity=desired_velocity)
        return ControlStep('position', out.torque, q, qd, desired=np.asarray(desired),
                           error=out.error, integral=out.integral, derivative=out.derivative,
                           saturated=np.asarray(out.saturated, dtype=bool))

    def _force_step(self, q, qd, sample):
        scene = self.scene.render(sample.position, sample.velocity or (0.0, 0.0))
        total = self._force_command + scene.force
        bias = self.force.feedforward(q, qd) if self.force.has_feedforward else None
        out = self.force.torques(q, total, sample=sample, bias=bias)
        step = ControlStep('force', out.torque, q, qd, desired=q.copy(),
                           force_commanded=tuple(float(v) for v in total),
                           force_rendered=tuple(float(v) for v in out.force_applied),
                           penetration=float(scene.penetration), reason=out.reason)
        step.saturated = np.full(2, out.limit_scale < 1.0)
        return step

    def _blend(self, t, torque):
        if self._blend_from is None:
            return torque
        if self._blend_t0 is None:
            self._blend_t0 = t
        alpha = 1.0 if self.switch_time <= 0 else min(1.0, (t - self._blend_t0)
                                                      / self.switch_time)
        if alpha >= 1.0:
            self._blend_from = None
            return torque
        mixed = alpha * torque + (1.0 - alpha) * self._blend_from
        return np.clip(mixed, -self.torque_limit, self.torque_limit)


# ---------------------------------------------------------------------- haptic settings
#: The force mode's settings as flat ROS-parameter names → (default, description). The
#: defaults sit inside the passivity bound at 200 Hz with about a factor two to spare (see
#: docs/stability.md); the effects start disabled, so force mode starts transparent.
HAPTIC_PARAMETERS = {
    'spring.enabled': (False, 'Cartesian spring-damper to spring.anchor on/off'),
    'spring.anchor': ([0.04, 0.16], 'spring anchor point [x, y] (m, fivebar_base)'),
    'spring.stiffness': (3.0, 'spring stiffness (N/m)'),
    'spring.damping': (0.01, 'spring damping (N·s/m)'),
    'wall.enabled': (False, 'virtual wall (half-plane) on/off'),
    'wall.normal': ([0.0, 1.0], 'wall normal [x, y] pointing into free space (normalised)'),
    'wall.offset': (0.17, 'wall surface: free space is normal·p >= offset (m)'),
    'wall.stiffness': (8.0, 'wall stiffness (N/m)'),
    'wall.damping': (0.02, 'wall damping, in contact only (N·s/m)'),
    'boundary.enabled': (False, 'soft wall a margin inside the reachable workspace on/off'),
    'boundary.margin': (0.002, 'boundary band width (m); home is 2.8 mm inside the reach'),
    'boundary.stiffness': (3.0, 'boundary stiffness (N/m)'),
    'boundary.damping': (0.01, 'boundary damping (N·s/m)'),
    'viscous.damping': (0.0, 'viscous field F = -B·v everywhere (N·s/m); 0 = off'),
    'compensation.gravity': (0.0, 'gravity feed-forward gain 0..1 (plant.* model)'),
    'compensation.friction': (
        0.0, 'friction feed-forward gain 0..1 (plant.* model); removes that share of the '
             'damping walls rely on'),
    'singularity_policy': ('scale', f'near a singularity: one of {SINGULARITY_POLICIES}'),
    'control_rate_hz': (200.0, 'loop rate the passivity check assumes (Hz)'),
    'passivity.delay_samples': (1, 'periods of delay the passivity check assumes (>= 0)'),
    'passivity.velocity_cutoff_hz': (20.0, 'velocity filter cutoff the check assumes (Hz)'),
    'passivity.wall_depth': (0.03, 'band behind a wall over which its damping is taken (m)'),
}

_EFFECTS = ('spring', 'wall', 'boundary', 'viscous')

#: Grid spacing (m) of the workspace sampled for the device damping (wall_device_damping's).
WALL_GRID_SPACING = 0.001


def _setting_number(values, name, minimum=None, maximum=None, strict=False):
    value = values[name]
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f'{name} must be a number, got {value!r}')
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f'{name} must be finite, got {value!r}')
    if minimum is not None and (value < minimum or (strict and value == minimum)):
        raise ValueError(f'{name} must be {">" if strict else ">="} {minimum:g}, got {value!r}')
    if maximum is not None and value > maximum:
        raise ValueError(f'{name} must be <= {maximum:g}, got {value!r}')
    return value


def _setting_pair(values, name):
    value = values[name]
    try:
        items = list(value)
    except TypeError:
        raise ValueError(f'{name} must be two numbers [x, y], got {value!r}') from None
    if len(items) != 2 or any(isinstance(v, (bool, str)) or not isinstance(v, (int, float))
                              for v in items):
        raise ValueError(f'{name} must be two numbers [x, y], got {items!r}')
    pair = (float(items[0]), float(items[1]))
    if not all(math.isfinite(v) for v in pair):
        raise ValueError(f'{name} must be finite, got {list(pair)}')
    return pair


def _setting_flag(values, name):
    value = values[name]
    if not isinstance(value, (bool, np.bool_)):
        raise ValueError(f'{name} must be true or false, got {value!r}')
    return bool(value)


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

    def friction_torque(self, qd):
        """Return the friction torque b·q̇ + f_c·tanh(q̇/v_s) (N·m) to add to the command."""
        return self._friction.friction_torque(qd)


class HapticSetup:
    """
    The haptic scene, feed-forward and passivity rule of the force mode as flat settings.

    ``kinematics``: the controller's ``FiveBarKinematics``; ``plant_params``:
    ``fivebar_dynamics.plant.PlantParams`` of the device (default: the plant defaults, i.e. the
    simulated rig). ``values`` holds the current settings (names of
    :data:`HAPTIC_PARAMETERS`). :meth:`check` validates a change against the current settings
    without applying it; :meth:`apply` validates and applies it to a
    :class:`FiveBarController` (nothing changes when refused). See the module docstring for the
    refusal rule.
    """

    def __init__(self, kinematics, plant_params=None):
        """Bind to the kinematics and the plant's parameters; the settings start at defaults."""
        self.kinematics = kinematics
        self.plant_params = plant_params if plant_params is not None else PlantParams()
        self.joint_damping = np.array(self.plant_params.viscous_friction, dtype=float)
        self.compensation = PlantCompensation(self.plant_params, kinematics.geometry)
        self.values = {name: default for name, (default, _) in HAPTIC_PARAMETERS.items()}
        self._parsed = self.parse(self.values)
        self._iso = None
        self._workspace = None

    # ------------------------------------------------------------------ validation
    @staticmethod
    def parse(values):
        """
        Return normalised settings (floats, tuples, unit normal) from a complete set.

        ValueError with the reason for an unknown name, a malformed or out-of-range value.
        """
        unknown = sorted(set(values) - set(HAPTIC_PARAMETERS))
        if unknown:
            raise ValueError(f'unknown haptic setting(s) {unknown}')
        missing = sorted(set(HAPTIC_PARAMETERS) - set(values))
        if missing:
            raise ValueError(f'missing haptic setting(s) {missing}')
        out = {}
        for effect in ('spring', 'wall', 'boundary'):
            out[f'{effect}.enabled'] = _setting_flag(values, f'{effect}.enabled')
            for name in ('stiffness', 'damping'):
                out[f'{effect}.{name}'] = _setting_number(values, f'{effect}.{name}', 0.0)
        out['spring.anchor'] = _setting_pair(values, 'spring.anchor')
        nx, ny = _setting_pair(values, 'wall.normal')
        norm = math.hypot(nx, ny)
        if not norm > 1e-9:
            raise ValueError(f'wall.normal must be a nonzero vector, got {[nx, ny]}')
        out['wall.normal'] = (nx / norm, ny / norm)
        out['wall.offset'] = _setting_number(values, 'wall.offset')
        out['boundary.margin'] = _setting_number(values, 'boundary.margin', 0.0)
        out['viscous.damping'] = _setting_number(values, 'viscous.damping', 0.0)
        for name in ('compensation.gravity', 'compensation.friction'):
            out[name] = _setting_number(values, name, 0.0, 1.0)
        policy = values['singularity_policy']
        if policy not in SINGULARITY_POLICIES:
            raise ValueError(f'singularity_policy must be one of {SINGULARITY_POLICIES}, got '
                             f'{policy!r}')
        out['singularity_policy'] = policy
        out['control_rate_hz'] = _setting_number(values, 'control_rate_hz', 0.0, strict=True)
        delay = values['passivity.delay_samples']
        if isinstance(delay, bool) or not isinstance(delay, int) or delay < 0:
            raise ValueError(f'passivity.delay_samples must be an integer >= 0, got {delay!r}')
        out['passivity.delay_samples'] = int(delay)
        out['passivity.velocity_cutoff_hz'] = _setting_number(
            values, 'passivity.velocity_cutoff_hz', 0.0, strict=True)
        out['passivity.wall_depth'] = _setting_number(values, 'passivity.wall_depth', 0.0)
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
        values = dict(self.values)
        values.update(changes)
        try:
            parsed = self.parse(values)
            rows = self.passivity(parsed)
        except (ValueError, TypeError) as error:
            return None, str(error)
        for effect, k, bv, b, ok, why in rows:
            if ok:
                continue
            where = ('along the wall normal over the wall and a '
                     f'{parsed["passivity.wall_depth"] * 1e3:g} mm band behind it'
                     if effect == 'wall' else 'in the worst direction over the workspace')
            comp = parsed['compensation.friction']
            scaled = f' × (1 − compensation.friction {comp:g})' if comp else ''
            return None, (f'{effect} stiffness {k:g} N/m with damping {bv:g} N·s/m is outside '
                          f'the passivity bound at control_rate_hz = '
                          f'{parsed["control_rate_hz"]:g} Hz: {why} (device damping b = '
                          f'{b:.4g} N·s/m {where}, from plant.viscous_friction{scaled})')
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
        gains = p['compensation.gravity'], p['compensation.friction']
        # No source at all when both gains are 0: the cycle then skips the feed-forward.
        controller.force.set_compensation(self.compensation if any(gains) else None,
                                          gravity_gain=gains[0], friction_gain=gains[1])
        self.values.update(changes or {})
        self._parsed = parsed
        return parsed

    @property
    def settings(self):
        """Return a copy of the current parsed settings."""
        return dict(self._parsed)
