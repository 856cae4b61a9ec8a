"""
Parameter specs of the shared rig values: the geometry and the amplifier/limit constants.

Every node of a session declares :data:`RIG_SPEC` (kinematics_node, the controller, the DAQ
nodes), and ``config/rig.yaml`` (generated from it, ``/**:`` so one file sets every node) is
what every launch file loads first: one owner per value. The defaults are those of
:class:`~fivebar_kinematics.geometry.FiveBarGeometry` and :mod:`fivebar_kinematics.rig`; the
ranges are physical (a 1e-12 m link or a 1e308 V/N·m gain is refused here, before any code
uses it). Nodes publish the values they run with (``fivebar_parameters.ros.RigConsensus``), so
a node started with other values is reported.

The geometry, the gain and the clamp are read-only at runtime: changed in one node only they
would make the others compute with another mechanism; change them in the shared file and
restart the session. ``torque_limit`` may be lowered at runtime (a node then republishes its
values, and the others report the difference until they follow).

:data:`KINEMATICS_NODE_SPEC` holds kinematics_node's own parameters (``config/kinematics.yaml``
is generated from it); the node declares ``GEOMETRY_SPEC + KINEMATICS_NODE_SPEC``.
"""

import math

from fivebar_parameters.spec import Param, Spec

from . import rig
from .geometry import FiveBarGeometry

_G = FiveBarGeometry()
_LINK = dict(unit='m', min=0.005, max=1.0, read_only=True)
_ANGLE = dict(unit='rad', min=-2.0 * math.pi, max=2.0 * math.pi, read_only=True)
_MODE = dict(choices=(1, -1), read_only=True)


def _geometry_check(values):
    FiveBarGeometry(**{name: values[name] for name in GEOMETRY_NAMES})


GEOMETRY_NAMES = tuple(_G.as_dict())

#: The mechanism (FiveBarGeometry's fields), read-only at runtime.
GEOMETRY_SPEC = Spec((
    Param('l0', _G.l0, 'base link O-C', **_LINK),
    Param('l1', _G.l1, 'proximal link of motor 1, O-A', **_LINK),
    Param('l2', _G.l2, 'distal link A-E', **_LINK),
    Param('l3', _G.l3, 'distal link B-E', **_LINK),
    Param('l4', _G.l4, 'proximal link of motor 2, C-B', **_LINK),
    Param('fk_mode', _G.fk_mode, 'forward kinematics assembly: +1 E left of A->B (thesis, '
          'y > 0), -1 the other', **_MODE),
    Param('elbow1', _G.elbow1, 'inverse kinematics branch of chain 1 (+1: thesis, elbows out)',
          **_MODE),
    Param('elbow2', _G.elbow2, 'inverse kinematics branch of chain 2 (-1: thesis, elbows out)',
          **_MODE),
    Param('theta1_min', _G.theta1_min, 'lower joint limit of theta1', **_ANGLE),
    Param('theta1_max', _G.theta1_max, 'upper joint limit of theta1', **_ANGLE),
    Param('theta2_min', _G.theta2_min, 'lower joint limit of theta2', **_ANGLE),
    Param('theta2_max', _G.theta2_max, 'upper joint limit of theta2', **_ANGLE),
    Param('singularity_threshold', _G.singularity_threshold,
          'flag a configuration near-singular below this sine', min=0.0, max=0.99,
          read_only=True),
), checks=(_geometry_check,))


def _limit_check(values):
    most = values['voltage_limit'] / values['volts_per_nm']
    if values['torque_limit'] > most * (1.0 + 1e-12):
        raise ValueError(f'torque_limit {values["torque_limit"]:g} N·m exceeds what the '
                         f'±{values["voltage_limit"]:g} V clamp lets through at '
                         f'{values["volts_per_nm"]:g} V/N·m ({most:.4f} N·m)')


#: Amplifier gain, output clamp and torque limit: the DAQ applies them, the controller
#: saturates and reports volts with the same numbers.
HARDWARE_SPEC = Spec((
    Param('volts_per_nm', rig.VOLTS_PER_NM, 'amplifier gain in torque mode (volts per N·m '
          'at the motor shaft)', unit='V/(N·m)', min=1.0, max=1000.0, read_only=True),
    Param('voltage_limit', rig.VOLTAGE_LIMIT, 'analog output clamp, symmetric', unit='V',
          min=0.1, max=10.0, read_only=True),
    Param('torque_limit', rig.TORQUE_LIMIT, 'torque limit of every output, at most '
          'voltage_limit / volts_per_nm', unit='N·m', min=0.001, max=1.0),
), checks=(_limit_check,))

#: What ``config/rig.yaml`` holds and every node declares.
RIG_SPEC = GEOMETRY_SPEC + HARDWARE_SPEC

RIG_YAML_HEADER = """\
Shared rig values (generated from fivebar_kinematics.params.RIG_SPEC; a test checks it).
Every node of a session loads this file first (the launch files do; with ros2 run add
--ros-args --params-file <this file>); nodes report a peer that runs with other values.
Read-only at runtime: change them here and restart the session."""


def geometry_from(values) -> FiveBarGeometry:
    """Return the FiveBarGeometry of a validated value dict (names of GEOMETRY_SPEC)."""
    return FiveBarGeometry(**{name: values[name] for name in GEOMETRY_NAMES})


def _frame_name(value):
    if not value.strip() or value != value.strip():
        raise ValueError(f'must be a non-empty frame name without surrounding blanks, '
                         f'got {value!r}')


#: kinematics_node's own parameters (besides the geometry of :data:`GEOMETRY_SPEC`).
KINEMATICS_NODE_SPEC = Spec((
    Param('frame_id', 'fivebar_base', 'frame of the published end-effector point and velocity',
          validator=_frame_name),
))

KINEMATICS_YAML_HEADER = """\
Parameters of fivebar_kinematics' kinematics_node (generated from
fivebar_kinematics.params.KINEMATICS_NODE_SPEC; a test checks it). The geometry is not here:
it comes from the shared rig file (config/rig.yaml, loaded first), read at start only:
  kinematics_node --ros-args --params-file <share>/config/rig.yaml --params-file <this file>"""
