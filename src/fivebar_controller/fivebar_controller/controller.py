"""
The fivebar controller core: position (PID) and force (haptic) modes, no ROS.

:class:`FiveBarController` is what ``pid_controller_node`` and ``force_controller_node`` wrap and
what the offline runs (``fivebar_analysis.offline``, the gain study) drive directly, so the node
and the study run the same code. One call per joint-state sample:

* :meth:`FiveBarController.update_into` ``(step, t, q1, q2, v1, v2)``, the hard real-time
  entry: plain floats in, the results written into a preallocated :class:`StepBuffer` (plain
  float attributes). The cycle does no numpy and creates no lists, arrays, dicts or result
  objects (only the floats and small tuples of the arithmetic; reasons that carry numbers are
  formatted when :attr:`StepBuffer.reason` is read). Measured by ``bench/bench_controller.py``.
* :meth:`FiveBarController.update` ``(t, measured, velocity)``: arrays in, a fresh
  :class:`ControlStep` out (numpy arrays, everything ``fivebar_msgs/ControllerState``
  carries). It runs :meth:`~FiveBarController.update_into` on a new buffer, so the two agree
  bit for bit.

Modes:

* ``idle``: zero torque. It is also what the position mode does before it has a target: the
  device was placed by hand and must not be pulled anywhere nobody asked for; zero torque
  keeps the hardware watchdog fed while leaving the device free.
* ``position``: the thesis' joint-space PID to desired motor angles (from a Cartesian target
  through inverse kinematics, or given directly). With ``approach='min_jerk'`` a Cartesian
  target is reached along a straight minimum-jerk path with a speed limit instead of a step;
  each sample of the path is turned into motor angles by the inverse kinematics (the checked
  ``solve_inverse``'s rules and numbers, in plain floats).
* ``force``: τ = Jᵀ F for F = the commanded force plus the haptic scene's force (springs,
  walls, workspace boundary, viscous field), through :class:`~fivebar_controller.force.
  ForceController` (direction-preserving torque limit, singularity fade, NaN → zero).

Switching mode never makes the torque jump: the output cross-fades linearly from the torque
applied at the switch to the new law's output over ``switch_time`` seconds. A mode switch
zeroes the commanded force (a force sent in another mode is never rendered later).

Force commands expire: a commanded force is rendered for ``force_command_timeout`` seconds of
sample time from the first sample after it was set (the sample clock, whatever it is: the
DAQ's stamps or the loop's monotonic clock), then the commanded part is zero (the haptic
scene's forces stay) until a new command.

Integral windup across gaps (issue #12): the PID's integral only runs while the controller's
output is applied. Each sample may carry the torques the DAQ applied most recently (``e1, e2``
of :meth:`FiveBarController.update_into`, the effort of /joint_states): when both are zero
while the controller's last command was not (|τ| > :data:`APPLIED_THRESHOLD`), the output is
not applied (e-stop latched, the DAQ's watchdog, its lifecycle) and the integral is held. The
caller may also say so (``hold``, e.g. from the loop's record flags). A step longer than
``max_gap`` between stamps (an outage, a restarted or stopped process) is never integrated: the
PID restarts its time base with the integral kept; a zero-torque step (stale, NaN or
unassembled sample) restarts it too. So after an e-stop, a restart or a stopped process the
law resumes with the integral it had, not with the outage's.

Bad samples (NaN/inf angles, a configuration that does not assemble, a stale sample) give zero
torque and a reason; nothing raises out of :meth:`update` or :meth:`update_into`.

Settings. The defaults, units and ranges are those of :mod:`fivebar_controller.params` (the
nodes' specs); :meth:`FiveBarController.from_values` builds the controller a node runs from its
validated parameter values. The torque limit is checked against the amplifier gain and the
voltage clamp the controller is given (``volts_per_nm``, ``voltage_limit``: the rig parameters
the DAQ applies), and :attr:`ControlStep.voltage` reports volts with the same two numbers. The
force mode's haptic scene is set up from flat settings by
:class:`fivebar_controller.haptic_setup.HapticSetup`.
"""

from dataclasses import dataclass, field
import math

import numpy as np

from fivebar_dynamics.plant import FiveBarPlant, PlantParams
from fivebar_kinematics.kinematics import CHAIN_FIELDS, FiveBarKinematics
from fivebar_kinematics.params import geometry_from, HARDWARE_SPEC
from fivebar_kinematics.rig import TORQUE_LIMIT, torque_to_volts, VOLTAGE_LIMIT, VOLTS_PER_NM

from .force import COLLINEAR_REASON, ForceController, law_reason, unassembled_reason
from .haptics import HapticScene
from .params import APPROACHES, CONTROLLER_SPEC, MODES, plant_values
from .passivity import PassivityLayer
from .pid import JointPid, PidConfig
from .trajectory import MinimumJerkTrajectory

__all__ = ['APPLIED_THRESHOLD', 'APPROACHES', 'ControlStep', 'FiveBarController', 'MODES',
           'StepBuffer']

_NAN = math.nan
#: Half-width (s) of the central difference of the path's joint acceleration (feed-forward).
_FF_STEP = 1e-3
#: At rest the feed-forward pushes the model's Coulomb friction along an error beyond this
#: (rad, two encoder counts): the PID's integral then only supplies breakaway − Coulomb.
_REST_BAND = 2.0 * 2.0 * math.pi / 39000.0
_NAN2 = (math.nan, math.nan)
_isfinite = math.isfinite
#: The spec's defaults of the controller's settings (the one place they are written).
_DEFAULT = CONTROLLER_SPEC.defaults()

# Constant reasons (the cycle builds no text).
_NOT_FINITE = 'joint state is not two finite angles: zero torque'
_COLLINEAR = COLLINEAR_REASON + ': zero torque'
_NO_TARGET = 'no target yet: zero torque'
_IDLE = 'idle'
_HELD = 'output not applied (e-stop, watchdog or DAQ inactive): integral held'
#: A command above this (N·m) that comes back as an applied torque of exactly zero on both
#: joints was not applied (the DAQ writes exactly 0 while e-stopped or after its watchdog).
APPLIED_THRESHOLD = 1e-6
_ZERO_EFFORT = 1e-12
# Reasons with numbers in them, formatted when StepBuffer.reason is read.
_LAZY_UNASSEMBLED = 1  # from measured1/2
_LAZY_FORCE = 2  # the force law's: from measured1/2, the scales and the flags
_LAZY_BAD_FORCE = 3  # from force_commanded_x/y
_LAZY_BAD_BIAS = 4  # from the bias kept in the buffer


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
    volts_per_nm: float = VOLTS_PER_NM
    voltage_limit: float = VOLTAGE_LIMIT
    held: bool = False

    @property
    def voltage(self):
        """Return the amplifier voltages the torque corresponds to (V, clamped)."""
        return torque_to_volts(self.torque, self.volts_per_nm, self.voltage_limit)


class StepBuffer:
    """
    One control cycle in plain floats, written in place by :meth:`FiveBarController.update_into`.

    The fields of :class:`ControlStep` with one attribute per component (joints 1 and 2,
    Cartesian x and y; SI units): ``mode`` (str); ``torque1/2``, ``measured1/2``,
    ``velocity1/2``, ``desired1/2``, ``error1/2``, ``integral1/2``, ``derivative1/2``
    (floats); ``saturated1/2`` (bools); ``target_x/y``, ``end_effector_x/y``,
    ``cartesian_error_x/y``, ``force_commanded_x/y``, ``force_rendered_x/y``,
    ``penetration``, ``volts_per_nm``, ``voltage_limit`` (floats); plus the force law's
    ``singularity_scale`` and ``limit_scale`` (1 outside the force mode) and ``held`` (bool:
    the PID's integral was held this cycle, its output was not applied). :attr:`reason` is
    formatted when read (the cycle stores numbers, not text); :meth:`to_step` returns the
    equivalent :class:`ControlStep`. :data:`FLOAT_FIELDS` lists the numeric fields in a fixed
    order (e.g. for packing into shared memory). Create one per loop and reuse it.
    """

    #: The numeric fields, in a fixed order (bools included: saturated1/2).
    FLOAT_FIELDS = ('torque1', 'torque2', 'measured1', 'measured2', 'velocity1', 'velocity2',
                    'desired1', 'desired2', 'error1', 'error2', 'integral1', 'integral2',
                    'derivative1', 'derivative2', 'saturated1', 'saturated2', 'target_x',
                    'target_y', 'end_effector_x', 'end_effector_y', 'cartesian_error_x',
                    'cartesian_error_y', 'force_commanded_x', 'force_commanded_y',
                    'force_rendered_x', 'force_rendered_y', 'penetration',
                    'singularity_scale', 'limit_scale', 'volts_per_nm', 'voltage_limit')
    __slots__ = FLOAT_FIELDS + ('mode', 'held', '_reason', '_lazy', '_lazy_a', '_lazy_b',
                                '_near', '_refused', '_kinematics')

    def __init__(self):
        """Start as a zero-torque idle step with unknown (NaN) positions."""
        self.mode = 'idle'
        self.held = False
        self.torque1 = self.torque2 = 0.0
        self.measured1 = self.measured2 = _NAN
        self.velocity1 = self.velocity2 = 0.0
        self.desired1 = self.desired2 = _NAN
        self.error1 = self.error2 = 0.0
        self.integral1 = self.integral2 = 0.0
        self.derivative1 = self.derivative2 = 0.0
        self.saturated1 = self.saturated2 = False
        self.target_x = self.target_y = _NAN
        self.end_effector_x = self.end_effector_y = _NAN
        self.cartesian_error_x = self.cartesian_error_y = _NAN
        self.force_commanded_x = self.force_commanded_y = 0.0
        self.force_rendered_x = self.force_rendered_y = 0.0
        self.penetration = 0.0
        self.singularity_scale = self.limit_scale = 1.0
        self.volts_per_nm = VOLTS_PER_NM
        self.voltage_limit = VOLTAGE_LIMIT
        self._reason = ''
        self._lazy = 0
        self._lazy_a = self._lazy_b = 0.0
        self._near = self._refused = False
        self._kinematics = None

    @property
    def reason(self):
        """Return why the torque is zero or scaled ('' when the law went through unchanged)."""
        lazy = self._lazy
        if not lazy:
            return self._reason
        if lazy == _LAZY_FORCE:
            return law_reason(self._kinematics, (self.measured1, self.measured2),
                              self.singularity_scale, self.limit_scale, self._near,
                              self._refused)[0]
        if lazy == _LAZY_UNASSEMBLED:
            return unassembled_reason(self.measured1, self.measured2) + ': zero torque'
        if lazy == _LAZY_BAD_FORCE:
            values = [self.force_commanded_x, self.force_commanded_y]
            return f'force must be finite (got NaN or inf): {values}'
        return f'bias torque must be finite (got NaN or inf): {[self._lazy_a, self._lazy_b]}'

    @reason.setter
    def reason(self, text):
        self._reason = text
        self._lazy = 0

    @property
    def voltage1(self):
        """Return the amplifier voltage of motor 1 (V, clamped), as ``ControlStep.voltage``."""
        return _clip(self.torque1 * self.volts_per_nm, self.voltage_limit)

    @property
    def voltage2(self):
        """Return the amplifier voltage of motor 2 (V, clamped), as ``ControlStep.voltage``."""
        return _clip(self.torque2 * self.volts_per_nm, self.voltage_limit)

    def to_step(self):
        """Return the :class:`ControlStep` of this cycle (fresh arrays, the reason as text)."""
        return ControlStep(
            self.mode, np.array((self.torque1, self.torque2)),
            np.array((self.measured1, self.measured2)),
            np.array((self.velocity1, self.velocity2)),
            desired=np.array((self.desired1, self.desired2)),
            error=np.array((self.error1, self.error2)),
            integral=np.array((self.integral1, self.integral2)),
            derivative=np.array((self.derivative1, self.derivative2)),
            saturated=np.array((self.saturated1, self.saturated2), dtype=bool),
            target=(self.target_x, self.target_y),
            end_effector=(self.end_effector_x, self.end_effector_y),
            cartesian_error=(self.cartesian_error_x, self.cartesian_error_y),
            force_commanded=(self.force_commanded_x, self.force_commanded_y),
            force_rendered=(self.force_rendered_x, self.force_rendered_y),
            penetration=self.penetration, reason=self.reason,
            volts_per_nm=self.volts_per_nm, voltage_limit=self.voltage_limit, held=self.held)

    def __repr__(self):
        """Show the mode, the torque and the reason."""
        return (f'StepBuffer(mode={self.mode!r}, torque=({self.torque1!r}, {self.torque2!r}), '
                f'reason={self.reason!r})')


class _PidResult:
    """Where :meth:`JointPid.update_into` writes (one per controller, reused)."""

    __slots__ = ('torque1', 'torque2', 'torque_unclamped1', 'torque_unclamped2', 'error1',
                 'error2', 'integral1', 'integral2', 'derivative1', 'derivative2',
                 'saturated1', 'saturated2')


# Indices of the loop-closure tuple (fivebar_kinematics.kinematics.make_chain).
_J00 = CHAIN_FIELDS.index('j00')


class _PointInverse:
    """
    The minimum-jerk path's inverse kinematics, in floats.

    ``FiveBarKinematics.inverse_angles`` (the one home of the closed forms) with the Jacobian
    at the solution; no result object, no reason text.
    """

    def __init__(self, kinematics):
        self._solve = kinematics.inverse_angles

    def __call__(self, x, y):
        """Return (θ1, θ2, j00, j01, j10, j11) for the point (x, y) m, or None."""
        code, t1, t2, c = self._solve(x, y)
        if code:
            return None
        return t1, t2, c[_J00], c[_J00 + 1], c[_J00 + 2], c[_J00 + 3]


class FiveBarController:
    """Position and force control of the five-bar from joint-state samples."""

    def __init__(self, kinematics, pid_config=None, torque_limit=TORQUE_LIMIT,
                 approach=_DEFAULT['approach'], approach_speed=_DEFAULT['approach_speed'],
                 switch_time=_DEFAULT['switch_time'],
                 singularity_policy=_DEFAULT['singularity_policy'], mode=_DEFAULT['mode'],
                 volts_per_nm=VOLTS_PER_NM, voltage_limit=VOLTAGE_LIMIT,
                 force_command_timeout=_DEFAULT['force_command_timeout'],
                 inertia_reference=_DEFAULT['inertia_reference'], plant_params=None,
                 feedforward=_DEFAULT['feedforward']):
        """
        Build the controller; see the module docstring for the meaning of each argument.

        ``inertia_reference`` (kg·m², 0: off) and ``plant_params`` (the device model,
        ``PlantParams``, default the plant defaults): :meth:`set_inertia_reference`;
        ``feedforward`` (0..1): :meth:`set_feedforward`.

        ``torque_limit`` (N·m) bounds every output in every mode; it may not exceed what the
        ``voltage_limit`` (V) clamp lets through at ``volts_per_nm`` (V/(N·m)). Every setting
        is checked against its parameter spec (ValueError with the reason).
        """
        self.kinematics = kinematics
        hardware = HARDWARE_SPEC.validate({'volts_per_nm': volts_per_nm,
                                           'voltage_limit': voltage_limit,
                                           'torque_limit': torque_limit})
        self.volts_per_nm = hardware['volts_per_nm']
        self.voltage_limit = hardware['voltage_limit']
        self.torque_limit = hardware['torque_limit']
        config = pid_config if pid_config is not None else PidConfig()
        config = config.replace(torque_limit=min(config.torque_limit, self.torque_limit)) \
            if np.ndim(config.torque_limit) == 0 else config
        self.pid = JointPid(config)
        self.force = ForceController(kinematics, torque_limit=self.torque_limit,
                                     singularity_policy=singularity_policy)
        self.scene = HapticScene()
        #: the time-domain passivity layer of the force mode (off until HapticSetup.apply)
        self.passivity = PassivityLayer(enabled=False)
        self.set_approach(approach, approach_speed)
        self.switch_time = _setting('switch_time', switch_time)
        self.force_command_timeout = _setting('force_command_timeout', force_command_timeout)
        self._plant_params = plant_params if plant_params is not None else PlantParams()
        self._inertia_model = None
        self.inertia_reference = 0.0
        self.set_inertia_reference(inertia_reference)
        self.feedforward = 0.0
        self.set_feedforward(feedforward)
        self._mode = _setting('mode', mode)
        self._point = kinematics.point
        self._inverse = _PointInverse(kinematics)
        self._pid_out = _PidResult()
        self._scratch = StepBuffer()  # update()'s
        self._target_joints = None  # (θ1, θ2) floats
        self._target_point = None  # (x, y) floats
        self._trajectory = None
        # a min_jerk target set before any sample: its path starts at the first sample
        self._path_pending = False
        self._force1 = self._force2 = 0.0
        self._force_t0 = None  # sample time of the first cycle that saw the force command
        self._forget()

    def _forget(self):
        """Forget the last sample, the last torque and any cross-fade (construction, reset)."""
        self._last_q1 = self._last_q2 = self._last_t = None
        self._last_torque1 = self._last_torque2 = 0.0
        self._blending = False
        self._blend_from1 = self._blend_from2 = 0.0
        self._blend_t0 = None

    @classmethod
    def from_values(cls, values, kinematics=None):
        """
        Return the controller of a node's validated parameter values (``params.node_spec``).

        ``kinematics``: default a ``FiveBarKinematics`` of the geometry parameters.
        """
        if kinematics is None:
            kinematics = FiveBarKinematics(geometry_from(values))
        limit = values['torque_limit']
        return cls(kinematics, PidConfig.from_values(values, limit), torque_limit=limit,
                   approach=values['approach'], approach_speed=values['approach_speed'],
                   switch_time=values['switch_time'],
                   singularity_policy=values['singularity_policy'], mode=values['mode'],
                   volts_per_nm=values['volts_per_nm'], voltage_limit=values['voltage_limit'],
                   force_command_timeout=values['force_command_timeout'],
                   inertia_reference=values.get('inertia_reference', 0.0),
                   feedforward=values.get('feedforward', 0.0),
                   plant_params=PlantParams.from_dict(plant_values(values))
                   if 'plant.link_mass' in values else None)

    # ------------------------------------------------------------------ configuration
    def set_torque_limit(self, value):
        """Change the output torque limit (N·m); ValueError and no change if invalid."""
        value = HARDWARE_SPEC.validate({'volts_per_nm': self.volts_per_nm,
                                        'voltage_limit': self.voltage_limit,
                                        'torque_limit': value})['torque_limit']
        self.pid.set_config(self.pid.config.replace(torque_limit=value))
        self.force.torque_limit = value
        self.torque_limit = value

    def set_pid_config(self, config):
        """Replace the PID gains/limits (validated by the PID; the integral is kept)."""
        if np.ndim(config.torque_limit) == 0 and config.torque_limit > self.torque_limit:
            config = config.replace(torque_limit=self.torque_limit)
        self.pid.set_config(config)

    def set_approach(self, approach, speed):
        """Choose 'step' or 'min_jerk' (with its peak speed, m/s) for Cartesian targets."""
        approach = _setting('approach', approach)
        self.approach_speed = _setting('approach_speed', speed)
        self.approach = approach

    def set_inertia_reference(self, value):
        """
        Set the position PID's inertia scheduling (kg·m², 0: off); ValueError if invalid.

        When on, the PID's output u (clamped to the torque limit) becomes
        τ = M(q)·u / inertia_reference, M(q) the device model's mass matrix at the measured
        posture, clamped again per joint: the loop then has the dynamics of a decoupled joint
        of inertia ``inertia_reference`` at every posture (exactly, for the model's inertia),
        which is what ``fivebar_analysis.tuning`` tunes the gains for.
        """
        value = _setting('inertia_reference', value)
        if value > 0.0 and self._inertia_model is None:
            self._inertia_model = FiveBarPlant(self._plant_params, self.kinematics.geometry)
        self.inertia_reference = value

    def set_feedforward(self, value):
        """
        Set the position mode's model feed-forward share (0..1, 0: off); ValueError if invalid.

        Along a min_jerk path the torque gets ``value``·(M(q)·q̈_d + b·q̇_d + f_c·sign(q̇_d))
        of the device model (q̇_d, q̈_d: the path's joint velocity and acceleration, the latter
        by central differences of the path's inverse kinematics over 1 ms; b, f_c: the
        model's viscous and Coulomb friction; no Coulomb term below its stick velocity), added
        after the PID (and its inertia scheduling) and clamped with it. Nothing at rest.
        """
        value = _setting('feedforward', value)
        if value > 0.0 and self._inertia_model is None:
            self._inertia_model = FiveBarPlant(self._plant_params, self.kinematics.geometry)
        self.feedforward = value

    def set_switch_time(self, value):
        """Set the cross-fade time of a mode switch (s); ValueError and no change if invalid."""
        self.switch_time = _setting('switch_time', value)

    def set_force_command_timeout(self, value):
        """Set how long a force command is rendered (s); ValueError and no change if invalid."""
        self.force_command_timeout = _setting('force_command_timeout', value)

    @property
    def mode(self):
        """Return the current mode."""
        return self._mode

    def set_mode(self, mode):
        """
        Switch mode; the output cross-fades from the last torque over ``switch_time``.

        The commanded force is zeroed: the new mode starts from zero force (a force sent
        before the switch is never rendered after it).
        """
        mode = _setting('mode', mode)
        if mode == self._mode:
            return
        self._mode = mode
        self._force1 = self._force2 = 0.0
        self._force_t0 = None
        self._blending = True
        self._blend_from1, self._blend_from2 = self._last_torque1, self._last_torque2
        self._blend_t0 = None  # set by the next update, at its sample time
        self.passivity.reset()  # the port's energy counts from the switch
        if mode == 'position':
            self.pid.reset()
            self._trajectory = None
            self._path_pending = False

    # ------------------------------------------------------------------ targets
    @property
    def target_joints(self):
        """Return the desired motor angles (rad) or None."""
        return None if self._target_joints is None else np.array(self._target_joints)

    @property
    def target_point(self):
        """Return the Cartesian target (m) or None (when targets are given as joints)."""
        return self._target_point

    def set_target_joints(self, motor_angles):
        """Set desired motor angles (rad); returns (ok, reason), nothing changes if not ok."""
        res = self.kinematics.solve_forward(motor_angles)
        if not res.ok:
            return False, res.reason
        self._target_joints = tuple(np.array(motor_angles, dtype=float).reshape(2).tolist())
        self._target_point = res.position
        self._trajectory = None
        self._path_pending = False
        return True, ''

    def set_target_point(self, point):
        """
        Set a Cartesian target (m); its motor angles come from the checked inverse kinematics.

        Returns (ok, reason): an unreachable point (reach, joint limits, assembly) is refused
        with the library's reason and nothing changes.
        """
        res = self.kinematics.solve_inverse(point)
        if not res.ok:
            return False, res.reason
        point = (float(point[0]), float(point[1]))
        self._target_joints = tuple(np.array(res.motor_angles, dtype=float).tolist())
        self._target_point = point
        self._trajectory = None
        self._path_pending = self.approach == 'min_jerk' and self._last_q1 is None
        if self.approach == 'min_jerk' and self._last_q1 is not None:
            start = self.kinematics.forward(np.array((self._last_q1, self._last_q2)))
            if np.all(np.isfinite(start)):
                self._trajectory = MinimumJerkTrajectory(tuple(start), point, self._last_t,
                                                         self.approach_speed)
        return True, ''

    def clear_target(self):
        """Forget the target: the position mode outputs zero torque until a new one."""
        self._target_joints = None
        self._target_point = None
        self._trajectory = None
        self._path_pending = False

    def reset(self):
        """
        Start over (a node's lifecycle activation): no target, zero force, fresh PID history.

        The last applied torque counts as zero, so nothing cross-fades from before the reset.
        """
        self.clear_target()
        self._force1 = self._force2 = 0.0
        self._force_t0 = None
        self.pid.reset()
        self.passivity.reset()
        self._forget()

    def set_force_command(self, force):
        """
        Set the commanded end-effector force (N, base frame); (ok, reason).

        Rendered in force mode for ``force_command_timeout`` s of sample time from the next
        cycle on (each new command restarts that time), then zero until a new command.
        """
        f = np.asarray(force, dtype=float).reshape(-1) if np.ndim(force) else None
        self._force_t0 = None
        if f is None or f.shape != (2,) or not np.all(np.isfinite(f)):
            self._force1 = self._force2 = 0.0
            return False, f'force must be two finite numbers (N); got {force!r}: zero force'
        self._force1, self._force2 = float(f[0]), float(f[1])
        return True, ''

    @property
    def force_command(self):
        """Return the commanded force (N; zero once expired or after a mode switch)."""
        return np.array((self._force1, self._force2))

    # ------------------------------------------------------------------ the cycle
    def zero(self, measured=(math.nan, math.nan), velocity=(0.0, 0.0), reason=''):
        """
        Return a zero-torque step (and remember that zero torque is what was applied).

        The PID restarts (:meth:`JointPid.restart`): the next sample integrates nothing of the
        time the controller answered zero.
        """
        self._last_torque1 = self._last_torque2 = 0.0
        self.pid.restart()
        return ControlStep(self._mode, np.zeros(2), np.asarray(measured, dtype=float),
                           np.asarray(velocity, dtype=float), reason=reason,
                           target=self._target_point or _NAN2,
                           volts_per_nm=self.volts_per_nm, voltage_limit=self.voltage_limit)

    def zero_into(self, step, reason='', q1=_NAN, q2=_NAN, v1=0.0, v2=0.0):
        """
        Write a zero-torque step into ``step`` (a :class:`StepBuffer`) and return it.

        The float twin of :meth:`zero` (e.g. for a stale sample): zero torque is what counts
        as applied from now on; no cross-fade; the PID restarts as in :meth:`zero`. ``q1, q2``
        (rad) and ``v1, v2`` (rad/s) are reported as measured.
        """
        self._last_torque1 = self._last_torque2 = 0.0
        self.pid.restart()
        self.passivity.forget_position()  # no force, no motion observed across the gap
        self.passivity.not_applied()
        step.mode = self._mode
        step.held = False
        step.torque1 = step.torque2 = 0.0
        step.measured1 = q1
        step.measured2 = q2
        step.velocity1 = v1
        step.velocity2 = v2
        step.desired1 = step.desired2 = _NAN
        step.error1 = step.error2 = 0.0
        step.integral1 = step.integral2 = 0.0
        step.derivative1 = step.derivative2 = 0.0
        step.saturated1 = step.saturated2 = False
        target = self._target_point
        if target is None:
            step.target_x = step.target_y = _NAN
        else:
            step.target_x, step.target_y = target
        step.end_effector_x = step.end_effector_y = _NAN
        step.cartesian_error_x = step.cartesian_error_y = _NAN
        step.force_commanded_x = step.force_commanded_y = 0.0
        step.force_rendered_x = step.force_rendered_y = 0.0
        step.penetration = 0.0
        step.singularity_scale = step.limit_scale = 1.0
        step._reason = reason
        step._lazy = 0
        step.volts_per_nm = self.volts_per_nm
        step.voltage_limit = self.voltage_limit
        return step

    def update(self, t, measured, velocity=None, effort=None, hold=False):
        """
        Run one cycle for the sample at time ``t`` (s) and return a :class:`ControlStep`.

        ``effort``: the torques (N·m) the DAQ reported applied with this sample, or None;
        ``hold``: the caller knows the previous output was not applied (see
        :meth:`update_into`).
        """
        q = np.asarray(measured, dtype=float).reshape(-1)
        qd = None if velocity is None else np.asarray(velocity, dtype=float).reshape(-1)
        q1, q2 = q.tolist() if q.shape == (2,) else (_NAN, _NAN)
        v1, v2 = qd.tolist() if qd is not None and qd.shape == (2,) else (_NAN, _NAN)
        e1 = e2 = _NAN
        if effort is not None:
            e = np.asarray(effort, dtype=float).reshape(-1)
            if e.shape == (2,):
                e1, e2 = e.tolist()
        if math.isfinite(t):
            t = float(t)
        step = self._scratch
        self.update_into(step, t, q1, q2, v1, v2, e1, e2, bool(hold))
        return step.to_step()

    def output_applied(self, e1, e2):
        """
        Return whether the last command was applied, judged by the reported torques e1, e2.

        False when both are (exactly) zero while the last command exceeded
        :data:`APPLIED_THRESHOLD` on a joint; True otherwise, also when not reported (NaN).
        A command clamped by the DAQ's own limit counts as applied (the anti-windup handles a
        saturated output).
        """
        if not (_isfinite(e1) and _isfinite(e2)):
            return True
        if e1 > _ZERO_EFFORT or e1 < -_ZERO_EFFORT or e2 > _ZERO_EFFORT or e2 < -_ZERO_EFFORT:
            return True
        a, b = self._last_torque1, self._last_torque2
        return not (a > APPLIED_THRESHOLD or a < -APPLIED_THRESHOLD or b > APPLIED_THRESHOLD
                    or b < -APPLIED_THRESHOLD)

    def update_into(self, step, t, q1, q2, v1=_NAN, v2=_NAN, e1=_NAN, e2=_NAN, hold=False):
        """
        Run one cycle on plain floats and write it into ``step``; return ``step``.

        ``step``: a :class:`StepBuffer` (reused from cycle to cycle). ``t`` (s): the sample's
        stamp, ``q1, q2`` (rad) the motor angles, ``v1, v2`` (rad/s) their velocities (NaN or
        any non-finite value: none measured), ``e1, e2`` (N·m) the torques the DAQ reported
        applied with this sample (NaN: not reported; :meth:`output_applied`), ``hold`` True
        when the caller knows the previous output was not applied; all floats (not
        converted, not checked for type). Not applied: the PID's integral is held this
        cycle (``step.held``, and the reason says so). The cycle creates no lists, arrays,
        dicts or objects, only the arithmetic's floats and small tuples of multiple return
        values. The same results as :meth:`update`, which calls this.
        """
        if not (_isfinite(q1) and _isfinite(q2) and _isfinite(t)):
            return self.zero_into(step, _NOT_FINITE)
        held = hold
        if not held and -_ZERO_EFFORT <= e1 <= _ZERO_EFFORT and \
                -_ZERO_EFFORT <= e2 <= _ZERO_EFFORT:  # both reported zero (NaN: not reported)
            a, b = self._last_torque1, self._last_torque2
            held = (a > APPLIED_THRESHOLD or a < -APPLIED_THRESHOLD or b > APPLIED_THRESHOLD
                    or b < -APPLIED_THRESHOLD)  # output_applied(), inlined
        has_v = _isfinite(v1) and _isfinite(v2)
        if not has_v:
            v1 = v2 = 0.0
        kin = self._point(q1, q2)
        if kin is None or kin[2] is None:
            self.zero_into(step, _COLLINEAR, q1, q2, v1, v2)
            if kin is None:
                step._lazy = _LAZY_UNASSEMBLED
            return step
        x, y, jac, measures = kin[0], kin[1], kin[2], kin[3]
        self._last_q1 = q1
        self._last_q2 = q2
        self._last_t = t
        mode = self._mode
        step.mode = mode
        step.measured1 = q1
        step.measured2 = q2
        step.velocity1 = v1
        step.velocity2 = v2
        step.end_effector_x = x
        step.end_effector_y = y
        step.singularity_scale = step.limit_scale = 1.0
        step.held = False
        if mode == 'position' and self._target_joints is not None:
            tau1, tau2 = self._position_into(step, t, q1, q2, has_v, v1, v2, held)
        elif mode == 'force':
            tau1, tau2 = self._force_into(step, t, q1, q2, has_v, v1, v2, x, y, jac, measures)
        else:
            tau1 = tau2 = 0.0
            step.desired1 = step.desired2 = _NAN
            self._no_pid(step)
            self._no_force(step)
            step._reason = _NO_TARGET if mode == 'position' else _IDLE
            step._lazy = 0
        target = self._target_point
        if target is not None and mode == 'position':
            tx, ty = target
            step.target_x = tx
            step.target_y = ty
            step.cartesian_error_x = tx - x
            step.cartesian_error_y = ty - y
        else:
            step.target_x = step.target_y = _NAN
            step.cartesian_error_x = step.cartesian_error_y = _NAN
        if self._blending:
            tau1, tau2 = self._blend(t, tau1, tau2)
        step.torque1 = self._last_torque1 = tau1
        step.torque2 = self._last_torque2 = tau2
        step.volts_per_nm = self.volts_per_nm
        step.voltage_limit = self.voltage_limit
        return step

    @staticmethod
    def _no_pid(step):
        step.error1 = step.error2 = 0.0
        step.integral1 = step.integral2 = 0.0
        step.derivative1 = step.derivative2 = 0.0
        step.saturated1 = step.saturated2 = False

    @staticmethod
    def _no_force(step):
        step.force_commanded_x = step.force_commanded_y = 0.0
        step.force_rendered_x = step.force_rendered_y = 0.0
        step.penetration = 0.0

    def _position_into(self, step, t, q1, q2, has_v, v1, v2, held):
        d1, d2 = self._target_joints
        dv1 = dv2 = None
        ff1 = ff2 = 0.0
        if self._path_pending:  # a min_jerk target set before the first sample: plan it now
            self._path_pending = False
            self._trajectory = MinimumJerkTrajectory(
                (step.end_effector_x, step.end_effector_y), self._target_point, t,
                self.approach_speed)
        trajectory = self._trajectory
        if trajectory is not None:
            px, py, vx, vy = trajectory.sample_xy(t)
            solved = self._inverse(px, py)
            if solved is not None:
                d1, d2, j00, j01, j10, j11 = solved
                # the joint velocities of the path's velocity, J⁻¹·v (Cramer's rule); none
                # where J is singular
                det = j00 * j11 - j01 * j10
                if det != 0.0:
                    a = (j11 * vx - j01 * vy) / det
                    b = (j00 * vy - j10 * vx) / det
                    if _isfinite(a) and _isfinite(b):
                        dv1, dv2 = a, b
                if dv1 is not None and self.feedforward > 0.0:
                    ff1, ff2 = self._feedforward(trajectory, t, q1, q2, d1, d2, dv1, dv2)
            if t >= trajectory.end_time:
                self._trajectory = None
        out = self._pid_out
        if has_v:
            self.pid.update_into(out, d1, d2, q1, q2, t, v1, v2, dv1, dv2, held)
        else:
            self.pid.update_into(out, d1, d2, q1, q2, t, None, None, dv1, dv2, held)
        tau1, tau2 = out.torque1, out.torque2
        if self.feedforward > 0.0 and dv1 is None:  # at rest: Coulomb along the error
            ff1, ff2 = self._rest_feedforward(out.error1, out.error2)
        reference = self.inertia_reference
        if reference > 0.0 or ff1 != 0.0 or ff2 != 0.0:
            u1, u2 = tau1 + ff1, tau2 + ff2
            if reference > 0.0:  # inertia scheduling: τ = M(q)·u / J_ref (+ ff), clamped
                m = self._inertia_model.mass_matrix((q1, q2))
                u1 = (m[0, 0] * tau1 + m[0, 1] * tau2) / reference + ff1
                u2 = (m[1, 0] * tau1 + m[1, 1] * tau2) / reference + ff2
            limit = self.torque_limit
            tau1, tau2 = _clip(u1, limit), _clip(u2, limit)
            out.saturated1 = out.saturated1 or tau1 != u1
            out.saturated2 = out.saturated2 or tau2 != u2
        step.desired1 = d1
        step.desired2 = d2
        step.error1 = out.error1
        step.error2 = out.error2
        step.integral1 = out.integral1
        step.integral2 = out.integral2
        step.derivative1 = out.derivative1
        step.derivative2 = out.derivative2
        step.saturated1 = out.saturated1
        step.saturated2 = out.saturated2
        self._no_force(step)
        step.held = held
        step._reason = _HELD if held else ''
        step._lazy = 0
        return tau1, tau2

    def _feedforward(self, trajectory, t, q1, q2, d1, d2, dv1, dv2):
        """Return the model feed-forward torques along the path (:meth:`set_feedforward`)."""
        h = _FF_STEP
        ahead = self._inverse(*trajectory.sample_xy(t + h)[:2])
        behind = self._inverse(*trajectory.sample_xy(t - h)[:2])
        if ahead is None or behind is None:
            return 0.0, 0.0
        a1 = (ahead[0] - 2.0 * d1 + behind[0]) / (h * h)
        a2 = (ahead[1] - 2.0 * d2 + behind[1]) / (h * h)
        m = self._inertia_model.mass_matrix((q1, q2))
        p = self._plant_params
        ff1 = m[0, 0] * a1 + m[0, 1] * a2 + p.viscous_friction[0] * dv1
        ff2 = m[1, 0] * a1 + m[1, 1] * a2 + p.viscous_friction[1] * dv2
        band = p.stick_velocity
        if abs(dv1) > band:
            ff1 += math.copysign(p.coulomb_friction[0], dv1)
        if abs(dv2) > band:
            ff2 += math.copysign(p.coulomb_friction[1], dv2)
        gain = self.feedforward
        if not (_isfinite(ff1) and _isfinite(ff2)):
            return 0.0, 0.0
        return gain * ff1, gain * ff2

    def _rest_feedforward(self, e1, e2):
        """Return the model's Coulomb friction along the error, beyond _REST_BAND (at rest)."""
        p = self._plant_params
        gain = self.feedforward
        ff1 = gain * math.copysign(p.coulomb_friction[0], e1) if abs(e1) > _REST_BAND else 0.0
        ff2 = gain * math.copysign(p.coulomb_friction[1], e2) if abs(e2) > _REST_BAND else 0.0
        return ff1, ff2

    def _force_into(self, step, t, q1, q2, has_v, v1, v2, x, y, jac, measures):
        if has_v:
            j00, j01, j10, j11 = jac
            vx = j00 * v1 + j01 * v2
            vy = j10 * v1 + j11 * v2
        else:
            vx = vy = 0.0
        fx, fy, depth = self.scene.render_xy(x, y, vx, vy)
        layer = self.passivity
        fx, fy = layer.force(t, x, y, vx, vy, fx, fy, q1, q2)  # observer (+ damping when on)
        c0, c1 = self._force1, self._force2
        if c0 != 0.0 or c1 != 0.0:
            t0 = self._force_t0
            if t0 is None:
                self._force_t0 = t  # the command's age counts from its first cycle
            elif t - t0 > self.force_command_timeout:
                self._force1 = self._force2 = c0 = c1 = 0.0  # expired: zero until a new one
        f0 = c0 + fx
        f1 = c1 + fy
        step.desired1 = q1
        step.desired2 = q2
        self._no_pid(step)
        step.force_commanded_x = f0
        step.force_commanded_y = f1
        step.penetration = depth
        force = self.force
        if not (_isfinite(f0) and _isfinite(f1)):
            layer.not_applied()
            return self._refused(step, _LAZY_BAD_FORCE)
        b0 = b1 = 0.0
        if force.has_feedforward:
            b0, b1 = force.feedforward_xy(q1, q2, v1, v2)
            if not (_isfinite(b0) and _isfinite(b1)):
                step._lazy_a, step._lazy_b = b0, b1
                layer.not_applied()
                return self._refused(step, _LAZY_BAD_BIAS)
        tau1, tau2, scale, s_sing, s_lim, near, refused = force.law(jac, measures, f0, f1,
                                                                    b0, b1)
        layer.applied(0.0 if refused else scale, jac)
        if refused:  # the 'refuse' policy near a singularity: zeros, as ForceOutput's
            step.force_rendered_x = step.force_rendered_y = 0.0
        else:
            step.force_rendered_x = scale * f0
            step.force_rendered_y = scale * f1
        step.saturated1 = step.saturated2 = s_lim < 1.0
        step.singularity_scale = s_sing
        step.limit_scale = s_lim
        if near or s_lim < 1.0:
            step._near = near
            step._refused = refused
            step._kinematics = self.kinematics
            step._lazy = _LAZY_FORCE
        else:
            step._reason = ''
            step._lazy = 0
        return tau1, tau2

    @staticmethod
    def _refused(step, lazy):
        """Zero force-law output for a bad force or bias (the law's refusal: saturated)."""
        step.force_rendered_x = step.force_rendered_y = 0.0
        step.saturated1 = step.saturated2 = True  # limit_scale 0 < 1, as ForceOutput's
        step.singularity_scale = step.limit_scale = 0.0
        step._lazy = lazy
        return 0.0, 0.0

    def _blend(self, t, tau1, tau2):
        if self._blend_t0 is None:
            self._blend_t0 = t
        switch = self.switch_time
        alpha = 1.0 if switch <= 0 else (t - self._blend_t0) / switch
        alpha = alpha if alpha < 1.0 else 1.0
        if alpha >= 1.0:
            self._blending = False
            return tau1, tau2
        keep = 1.0 - alpha
        limit = self.torque_limit
        return (_clip(alpha * tau1 + keep * self._blend_from1, limit),
                _clip(alpha * tau2 + keep * self._blend_from2, limit))


def _clip(value, limit):
    """Return ``value`` clipped to ±limit (np.clip's rule; NaN stays NaN)."""
    low = -limit
    value = low if low > value else value
    return limit if limit < value else value


def _setting(name, value):
    """Return ``value`` normalised by its parameter of the spec (ParameterError, a ValueError)."""
    return CONTROLLER_SPEC[name].validate(value)
