"""
Parameter specs of the controller nodes (no rclpy): every setting, its default, unit and range.

The one declaration of what ``pid_controller_node``, ``force_controller_node`` and the
in-process controller of ``haptic_loop_node`` accept (the way ros2_controllers'
generate_parameter_library declares a controller's parameters once):

* :data:`PID_SPEC`: the joint-space PID law (:class:`~fivebar_controller.pid.PidConfig`);
* :data:`MOTION_SPEC`: mode, mode cross-fade, how Cartesian targets are approached, the
  stale-state guard and the lifecycle autostart;
* :data:`HAPTIC_SPEC`: the force mode's scene, feed-forward gains, singularity policy and the
  loop model the passivity check assumes (:class:`~fivebar_controller.haptic_setup.
  HapticSetup`);
* ``plant.*``: :data:`fivebar_dynamics.params.PLANT_SPEC`, read-only: the device model of the
  feed-forward and of the passivity check (the names and defaults of fake_hardware_node's).

:data:`CONTROLLER_SPEC` is their sum; ``config/pid_controller.yaml`` is
``CONTROLLER_SPEC.yaml(CONTROLLER_YAML_HEADER)``. A node declares :func:`node_spec`:
:data:`fivebar_kinematics.params.RIG_SPEC` (geometry, amplifier gain, clamp, torque limit: the
shared rig file) plus :data:`CONTROLLER_SPEC` (plus :data:`INPROCESS_SPEC` in-process).

The ranges are physical, so no setting can defeat a guard: the gains are bounded (the torque
limit of about 0.1 N·m is reached by Kp = 100 N·m/rad at 1 mrad of error), ``max_state_age``
is at most 1 s (the stale-state guard cannot be switched off), the rates the passivity check
assumes are bounded on both sides (``control_rate_hz`` by the DAQ's highest ``rate_hz``, 5 kHz,
``passivity.velocity_cutoff_hz`` by the DAQ's filter range, 1 kHz; the node also refuses a
``control_rate_hz`` above the measured joint-state rate, and every change of a rate re-runs the
passivity check of the effects already accepted), ``integral_limit`` is finite, ``max_gap``
(the integral's gap rule) and ``force_command_timeout`` (a force command expires) cannot be
switched off.

The choice tuples (:data:`MODES`, :data:`DERIVATIVE_MODES`, ...) live here too, so the control
core reads its defaults and choices from the specs instead of retyping them.
"""

from dataclasses import replace
import math

from fivebar_dynamics.params import PLANT_SPEC
from fivebar_kinematics import rig
from fivebar_kinematics.params import RIG_SPEC
from fivebar_parameters.spec import Param, Spec

#: Control modes of :class:`~fivebar_controller.controller.FiveBarController`.
MODES = ('idle', 'position', 'force')
#: How a Cartesian target is reached.
APPROACHES = ('step', 'min_jerk')
#: Accepted values of :attr:`~fivebar_controller.pid.PidConfig.derivative_on`.
DERIVATIVE_MODES = ('error', 'measurement')
#: Accepted values of :attr:`~fivebar_controller.pid.PidConfig.anti_windup`.
ANTI_WINDUP_MODES = ('none', 'conditional', 'back_calculation')
#: Accepted values of the force controller's ``singularity_policy``.
SINGULARITY_POLICIES = ('scale', 'refuse')

_STIFFNESS = dict(unit='N/m', min=0.0, max=1e4)
_DAMPING = dict(unit='N·s/m', min=0.0, max=100.0)
_POINT = dict(unit='m', min=-2.0, max=2.0, length=2)


def _nonzero(vector):
    if not math.hypot(*vector) > 1e-9:
        raise ValueError(f'must be a nonzero vector, got {list(vector)}')


#: The joint-space PID (names of PidConfig's fields but ``torque_limit``, a rig parameter).
#: Defaults: the thesis' gains with the improvements switched on (derivative on measurement,
#: conditional anti-windup); config/thesis_exact.yaml selects the thesis' exact law.
PID_SPEC = Spec((
    Param('kp', rig.THESIS_KP, 'proportional gain', unit='N·m/rad', min=0.0, max=100.0),
    Param('ki', rig.THESIS_KI, 'integral gain', unit='N·m/(rad·s)', min=0.0, max=1000.0),
    Param('kd', rig.THESIS_KD, 'derivative gain', unit='N·m·s/rad', min=0.0, max=10.0),
    Param('derivative_on', 'measurement', 'derivative source (error: the thesis; '
          'measurement: no kick when the target jumps)', choices=DERIVATIVE_MODES),
    Param('derivative_filter_tau', 0.0, 'first-order derivative filter time constant, 0: off',
          unit='s', min=0.0, max=1.0),
    Param('anti_windup', 'conditional', 'anti-windup (none: the thesis)',
          choices=ANTI_WINDUP_MODES),
    Param('kaw', 10.0, 'back-calculation tracking gain (0.1 s time constant)', unit='1/s',
          min=0.0, max=1e4),
    Param('integral_limit', 1000.0, 'bound on |integral of the error|; the default never '
          'binds (the whole joint range for a whole 20 s run is 126 rad·s; the thesis has no '
          'bound) but keeps the integral finite', unit='rad·s', min=0.0, max=1e4),
    Param('max_gap', 0.025, 'a step between two joint-state stamps longer than this is a gap '
          '(hardware restart, stopped process, lost samples): nothing of it is integrated, the '
          'integral restarts its time base bumplessly (5 periods at 200 Hz)', unit='s',
          min=0.002, max=1.0),
))

#: Mode, targets, the stale-state guard and the lifecycle.
MOTION_SPEC = Spec((
    Param('mode', 'position', 'control mode; switching at runtime cross-fades the torque '
          '(force_controller_node starts in force)', choices=MODES),
    Param('switch_time', 0.1, 'torque cross-fade time when the mode changes', unit='s',
          min=0.0, max=10.0),
    Param('approach', 'step', 'how a Cartesian target is reached (step: the thesis; '
          'min_jerk: straight path with a speed limit)', choices=APPROACHES),
    Param('approach_speed', 0.05, 'peak end-effector speed of the min_jerk approach',
          unit='m/s', min=0.001, max=1.0),
    Param('inertia_reference', 0.0, 'inertia scheduling of the position PID: its output is '
          'multiplied by M(q)/inertia_reference (M: the plant.* mass matrix at the measured '
          'posture), so the gains act as on a joint of this inertia everywhere; 0: off (the '
          'thesis)', unit='kg·m²', min=0.0, max=0.01),
    Param('feedforward', 0.0, 'model feed-forward of the position mode along a min_jerk path '
          '(share of M(q)·q̈_d + viscous·q̇_d + Coulomb·sign(q̇_d) of the plant.* model added to '
          'the PID; 0: off, the thesis)', min=0.0, max=1.0),
    Param('max_state_age', 0.1, 'joint states older than this get zero torque (and the '
          'integral is held); no joint state for this long while active: warned and reported '
          'in /diagnostics', unit='s', min=0.001, max=1.0),
    Param('force_command_timeout', 0.5, 'a force command (/fivebar/force_command) older than '
          'this renders zero force; re-send it to keep it (a mode switch also zeroes it)',
          unit='s', min=0.01, max=10.0),
    Param('autostart', True, 'walk the lifecycle to active at start (false: configure and '
          'activate through the lifecycle services)', read_only=True),
))

#: The force mode's haptic scene, feed-forward and passivity model (HapticSetup's settings).
#: The stiffness defaults sit inside the passivity bound at 200 Hz with about a factor two to
#: spare (docs/stability.md); the effects start disabled, so force mode starts transparent.
HAPTIC_SPEC = Spec((
    Param('spring.enabled', False, 'Cartesian spring-damper to spring.anchor on/off'),
    Param('spring.anchor', (0.04, 0.16), 'spring anchor point [x, y] (fivebar_base)',
          **_POINT),
    Param('spring.stiffness', 3.0, 'spring stiffness', **_STIFFNESS),
    Param('spring.damping', 0.01, 'spring damping', **_DAMPING),
    Param('wall.enabled', False, 'virtual wall (half-plane) on/off'),
    Param('wall.normal', (0.0, 1.0), 'wall normal [x, y] pointing into free space '
          '(normalised; nonzero)', min=-1e3, max=1e3, length=2, validator=_nonzero),
    Param('wall.offset', 0.17, 'wall surface: free space is normal·p >= offset', unit='m',
          min=-2.0, max=2.0),
    Param('wall.stiffness', 8.0, 'wall stiffness', **_STIFFNESS),
    Param('wall.damping', 0.02, 'wall damping, in contact only', **_DAMPING),
    Param('boundary.enabled', False, 'soft wall a margin inside the reachable workspace '
          'on/off'),
    Param('boundary.margin', 0.002, 'boundary band width; home is 2.8 mm inside the reach',
          unit='m', min=0.0, max=0.1),
    Param('boundary.stiffness', 3.0, 'boundary stiffness', **_STIFFNESS),
    Param('boundary.damping', 0.01, 'boundary damping', **_DAMPING),
    Param('viscous.damping', 0.0, 'viscous field F = -B·v everywhere, 0: off', **_DAMPING),
    Param('compensation.gravity', 0.0, 'gravity feed-forward gain (plant.* model)', min=0.0,
          max=1.0),
    Param('compensation.friction', 0.0, 'friction feed-forward gain (plant.* model); removes '
          'that share of the damping walls rely on', min=0.0, max=1.0),
    Param('singularity_policy', 'scale', 'near a singularity (scale: fade to 0 inside the '
          'flagged zone; refuse: zero torque there)', choices=SINGULARITY_POLICIES),
    Param('control_rate_hz', 200.0, 'loop rate the passivity check assumes (set it to the '
          "DAQ's rate_hz; at most the DAQ's highest rate, and once the joint-state rate is "
          'measured at most that over 0.9; a change re-runs the passivity check of every '
          'effect)', unit='Hz', min=1.0, max=5000.0),
    Param('passivity.delay_samples', 1, 'periods of delay the passivity check assumes (1 '
          'across processes, 0 in-process)', min=0, max=10),
    Param('passivity.velocity_cutoff_hz', 20.0, "velocity filter cutoff the check assumes "
          "(the DAQ's velocity_filter_cutoff_hz, whose range this is)", unit='Hz', min=0.1,
          max=1000.0),
    Param('passivity.wall_depth', 0.03, 'band behind a wall over which its damping is taken',
          unit='m', min=0.0, max=0.5),
    Param('passivity.layer', False, 'time-domain passivity layer (observer + variable '
          'damping, docs/stability.md) on/off; on: stiffness beyond the passivity bound up to '
          'passivity.max_stiffness is accepted and rendered with passivity control'),
    Param('passivity.max_stiffness', 3000.0, 'with the layer on: the stiffest effect accepted '
          '(further capped by the device: the torque-limited force over 10 encoder counts)',
          **_STIFFNESS),
    Param('passivity.max_damping', 20.0, "with the layer on: the passivity controller's "
          "largest damping (further capped by the device's mass, loop rate and delay)",
          **_DAMPING),
))


#: The commissioning gate (fivebar_controller.commissioning): checked on every activation.
COMMISSIONING_SPEC = Spec((
    Param('require_commissioning', False, 'refuse to activate unless the commissioning result '
          'commissioning_file says passed (ros2 run fivebar_bringup commission); false: waived '
          '(the simulated sessions; rig.launch.py sets true); checked on activate'),
    Param('commissioning_file', '~/.ros/fivebar/commissioning.yaml', 'the commissioning result '
          'file (YAML) the gate reads; ~ and $VARS expanded'),
))


def _read_only(spec: Spec) -> Spec:
    return Spec(tuple(replace(p, read_only=True) for p in spec), spec.checks)


#: The device model (read at start): fake_hardware_node's ``plant.*``.
PLANT_PARAMETERS_SPEC = _read_only(PLANT_SPEC.prefixed('plant'))

#: Everything a controller node declares besides the shared rig values.
CONTROLLER_SPEC = (PID_SPEC + MOTION_SPEC + COMMISSIONING_SPEC + HAPTIC_SPEC
                   + PLANT_PARAMETERS_SPEC)

#: What only the in-process controller (haptic_loop_node) declares.
INPROCESS_SPEC = Spec((
    Param('state_decimation', 1, 'in-process: publish controller_state every N-th cycle',
          min=1, max=1000),
))

CONTROLLER_YAML_HEADER = """\
Parameters of fivebar_controller's pid_controller_node and force_controller_node (generated
from fivebar_controller.params.CONTROLLER_SPEC; a test checks it), with their defaults, units
and ranges. The shared rig values (geometry, volts_per_nm, voltage_limit, torque_limit) are in
fivebar_kinematics/config/rig.yaml: load that first, then this file or your overrides:
  ros2 run fivebar_controller pid_controller_node --ros-args --params-file <rig.yaml> \\
      --params-file <this file>
Everything but plant.* and autostart can be changed at runtime (`ros2 param set`); a value
outside its range, or a haptic effect outside the passivity bound, is refused with the reason
and changes nothing. This file sets mode: position; force_controller_node starts in force
only when no file sets mode."""


def node_spec(default_mode: str = 'position', inprocess: bool = False) -> Spec:
    """Return the full spec of a controller node: RIG_SPEC + CONTROLLER_SPEC (+ in-process)."""
    spec = RIG_SPEC + CONTROLLER_SPEC.with_defaults(mode=default_mode)
    return spec + INPROCESS_SPEC if inprocess else spec


def plant_values(values):
    """Return the ``plant.*`` values of a node's value dict without the prefix."""
    n = len('plant.')
    return {name[n:]: values[name] for name in PLANT_PARAMETERS_SPEC.names}


def haptic_values(values):
    """Return the haptic settings (names of :data:`HAPTIC_SPEC`) of a node's value dict."""
    return {name: values[name] for name in HAPTIC_SPEC.names}
