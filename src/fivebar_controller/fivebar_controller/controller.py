"""
The fivebar controller core: position (PID) and force (haptic) modes, no ROS.

:class:`FiveBarController` is what ``pid_controller_node`` and ``force_controller_node`` wrap and
what the offline runs (``fivebar_analysis.offline``, the gain study) drive directly, so the node
and the study run the same code. One call of :meth:`FiveBarController.update` per joint-state
sample returns a :class:`ControlStep` holding the torque to send and everything
``fivebar_msgs/ControllerState`` carries.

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

from fivebar_kinematics.kinematics import FiveBarKinematics
from fivebar_kinematics.params import geometry_from, HARDWARE_SPEC
from fivebar_kinematics.rig import TORQUE_LIMIT, torque_to_volts, VOLTAGE_LIMIT, VOLTS_PER_NM

from .force import ForceController
from .haptics import HapticScene
from .params import APPROACHES, CONTROLLER_SPEC, MODES
from .pid import JointPid, PidConfig
from .trajectory import MinimumJerkTrajectory

__all__ = ['APPROACHES', 'ControlStep', 'FiveBarController', 'MODES']

_NAN2 = (math.nan, math.nan)
#: The spec's defaults of the controller's settings (the one place they are written).
_DEFAULT = CONTROLLER_SPEC.defaults()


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

    @property
    def voltage(self):
        """Return the amplifier voltages the torque corresponds to (V, clamped)."""
        return torque_to_volts(self.torque, self.volts_per_nm, self.voltage_limit)


class FiveBarController:
    """Position and force control of the five-bar from joint-state samples."""

    def __init__(self, kinematics, pid_config=None, torque_limit=TORQUE_LIMIT,
                 approach=_DEFAULT['approach'], approach_speed=_DEFAULT['approach_speed'],
                 switch_time=_DEFAULT['switch_time'],
                 singularity_policy=_DEFAULT['singularity_policy'], mode=_DEFAULT['mode'],
                 volts_per_nm=VOLTS_PER_NM, voltage_limit=VOLTAGE_LIMIT):
        """
        Build the controller; see the module docstring for the meaning of each argument.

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
        self.set_approach(approach, approach_speed)
        self.switch_time = _setting('switch_time', switch_time)
        self._mode = _setting('mode', mode)
        self._target_joints = None
        self._target_point = None
        self._trajectory = None
        self._force_command = np.zeros(2)
        self._last_q = None
        self._last_t = None
        self._last_torque = np.zeros(2)
        self._blend_from = None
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
                   volts_per_nm=values['volts_per_nm'], voltage_limit=values['voltage_limit'])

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

    def set_switch_time(self, value):
        """Set the cross-fade time of a mode switch (s); ValueError and no change if invalid."""
        self.switch_time = _setting('switch_time', value)

    @property
    def mode(self):
        """Return the current mode."""
        return self._mode

    def set_mode(self, mode):
        """Switch mode; the output cross-fades from the last torque over ``switch_time``."""
        mode = _setting('mode', mode)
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
        self._target_joints = np.array(res.motor_angles, dtype=float)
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

    def reset(self):
        """
        Start over (a node's lifecycle activation): no target, zero force, fresh PID history.

        The last applied torque counts as zero, so nothing cross-fades from before the reset.
        """
        self.clear_target()
        self._force_command = np.zeros(2)
        self.pid.reset()
        self._last_q = None
        self._last_t = None
        self._last_torque = np.zeros(2)
        self._blend_from = None
        self._blend_t0 = None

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
                           target=self._target_point or _NAN2,
                           volts_per_nm=self.volts_per_nm, voltage_limit=self.voltage_limit)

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
        step.volts_per_nm, step.voltage_limit = self.volts_per_nm, self.voltage_limit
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


def _setting(name, value):
    """Return ``value`` normalised by its parameter of the spec (ParameterError, a ValueError)."""
    return CONTROLLER_SPEC[name].validate(value)
