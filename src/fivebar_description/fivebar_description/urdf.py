"""
The five-bar linkage as URDF, generated from its geometry (model layer, no rclpy).

:func:`urdf_from_geometry` writes the URDF of one
:class:`~fivebar_kinematics.geometry.FiveBarGeometry` (the one source of the lengths and
limits), :func:`linkage_angles` the four joint angles that pose it, computed by
:class:`~fivebar_kinematics.kinematics.FiveBarKinematics`.

Frames (REP 103, every joint axis along +z, every frame in the plane z = 0)::

    fivebar_base        origin at motor 1's axis O, x along O->C, y into the workspace
    ├─ theta1 (O)       -> fivebar_link1  proximal link of motor 1, x along O->A
    │  └─ theta4 (A)    -> fivebar_link2  distal link, x along A->E
    │     └─ fixed (E)  -> fivebar_end_effector
    └─ theta2 (C)       -> fivebar_link4  proximal link of motor 2, x along C->B
       └─ theta3 (B)    -> fivebar_link3  distal link, x along B->E
          └─ fixed (E)  -> fivebar_tip

URDF describes trees only, so the closed chain O-A-E-B-C is cut at E: chain 1 carries the
end-effector frame, chain 2 a ``tip`` frame at the same point. The loop is closed by the joint
angles, not by the file: with the angles of :func:`linkage_angles` (the passive angles of the
kinematics library) the tip frame meets the end-effector frame, which is what the tests check
(within 1e-9 m, through a URDF parser). A joint angle is relative to its parent link, as URDF
wants; the passive ones are the thesis' (sec. 2.4), wrapped to (-pi, pi]:

    theta4 = psi2 - theta1   (at A, link 1 -> link 2)
    theta3 = psi3 - theta2   (at B, link 4 -> link 3)

with psi2, psi3 the absolute angles of the distal links A->E and B->E
(:meth:`FiveBarKinematics.passive_angles` returns [theta3, theta4]).
"""

import math
import re

from fivebar_kinematics import rig
from fivebar_kinematics.geometry import FiveBarGeometry
import numpy as np

#: Joint names of the URDF: the motors (as in /joint_states), then the passive joints.
JOINT_NAMES = ('theta1', 'theta2', 'theta3', 'theta4')
#: The root frame of the URDF (for the default robot name) and of the markers.
BASE_FRAME = 'fivebar_base'
#: Range of the passive joints: their angles are wrapped to (-pi, pi].
PASSIVE_LIMIT = math.pi

# Visual sizes (m): a link is a bar WIDTH wide and THICK thick; the distal bars sit LAYER above
# the proximal ones, as on the device (the frames all stay in z = 0).
WIDTH = 0.008
THICK = 0.004
LAYER = 0.006
MOTOR_RADIUS = 0.014
MOTOR_LENGTH = 0.03
PIN_RADIUS = 0.004
HANDLE_RADIUS = 0.007
TIP_RADIUS = 0.004

COLOURS = {
    'base_grey': (0.55, 0.55, 0.58, 1.0),
    'motor_black': (0.12, 0.12, 0.14, 1.0),
    'chain1_blue': (0.15, 0.35, 0.85, 1.0),
    'chain1_light_blue': (0.45, 0.65, 1.0, 1.0),
    'chain2_orange': (0.90, 0.45, 0.10, 1.0),
    'chain2_light_orange': (1.0, 0.70, 0.35, 1.0),
    'pin_silver': (0.80, 0.80, 0.82, 1.0),
    'handle_red': (0.85, 0.10, 0.10, 1.0),
    'tip_green': (0.10, 0.75, 0.25, 0.6),
}

_NAME = re.compile(r'[A-Za-z][A-Za-z0-9_]*\Z')


def link_names(name='fivebar'):
    """Return {role: link name} of the URDF of robot ``name``."""
    return {role: f'{name}_{role}' for role in
            ('base', 'link1', 'link2', 'link3', 'link4', 'end_effector', 'tip')}


def _num(value):
    """Return a float as the shortest text that reads back as the same float."""
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f'not a finite number: {value!r}')
    return repr(value + 0.0)  # + 0.0: no '-0.0'


def _xyz(*values):
    return ' '.join(_num(v) for v in values)


def _bar(length, z, material):
    """Return the visual of a bar along +x from the frame's origin, ``length`` long."""
    return [
        '    <visual>',
        f'      <origin xyz="{_xyz(length / 2.0, 0.0, z)}" rpy="0 0 0"/>',
        f'      <geometry><box size="{_xyz(length, WIDTH, THICK)}"/></geometry>',
        f'      <material name="{material}"/>',
        '    </visual>',
    ]


def _cylinder(x, z, radius, length, material):
    return [
        '    <visual>',
        f'      <origin xyz="{_xyz(x, 0.0, z)}" rpy="0 0 0"/>',
        f'      <geometry><cylinder radius="{_num(radius)}" length="{_num(length)}"/>'
        '</geometry>',
        f'      <material name="{material}"/>',
        '    </visual>',
    ]


def _sphere(radius, material):
    return [
        '    <visual>',
        '      <origin xyz="0 0 0" rpy="0 0 0"/>',
        f'      <geometry><sphere radius="{_num(radius)}"/></geometry>',
        f'      <material name="{material}"/>',
        '    </visual>',
    ]


def _link(name, visuals):
    return [f'  <link name="{name}">'] + [line for v in visuals for line in v] + ['  </link>']


def _joint(name, kind, parent, child, x, lower=None, upper=None, effort=0.0):
    lines = [f'  <joint name="{name}" type="{kind}">',
             f'    <parent link="{parent}"/>',
             f'    <child link="{child}"/>',
             f'    <origin xyz="{_xyz(x, 0.0, 0.0)}" rpy="0 0 0"/>']
    if kind == 'revolute':
        lines += ['    <axis xyz="0 0 1"/>',
                  f'    <limit lower="{_num(lower)}" upper="{_num(upper)}" '
                  f'effort="{_num(effort)}" velocity="0.0"/>']
    return lines + ['  </joint>']


def urdf_from_geometry(geometry=None, name='fivebar'):
    """
    Return the URDF (text) of the five-bar of ``geometry`` (default: the thesis device).

    Links ``<name>_base``, ``_link1`` .. ``_link4``, ``_end_effector`` (on chain 1) and
    ``_tip`` (on chain 2; meets the end-effector when posed with :func:`linkage_angles`);
    revolute joints ``theta1`` .. ``theta4`` about z (see the module docstring). The motor
    joints' limits are the geometry's; the passive joints' are (-pi, pi], the range of their
    wrapped angles. ``effort`` of the motors is the torque the voltage clamp lets through;
    ``velocity`` 0 means no rating is given. Deterministic: the same geometry gives the same
    text. Raises ValueError for a robot name that is not a plain identifier.
    """
    g = FiveBarGeometry() if geometry is None else geometry
    g.validate()
    if not isinstance(name, str) or not _NAME.match(name):
        raise ValueError(f'robot name must be an identifier (letters, digits, _), got {name!r}')
    links = link_names(name)
    proximal_z, distal_z = 0.0, LAYER
    lines = [
        '<?xml version="1.0"?>',
        '<!--',
        '  The five-bar haptic device. Generated by fivebar_description.urdf.urdf_from_geometry',
        f'  from l0..l4 = {g.l0}, {g.l1}, {g.l2}, {g.l3}, {g.l4} m (fk_mode {g.fk_mode}); '
        'do not edit.',
        '  URDF cannot close a loop, so the chain is cut at the end-effector E:',
        f'    chain 1 ({links["link1"]}, {links["link2"]}) carries {links["end_effector"]},',
        f'    chain 2 ({links["link4"]}, {links["link3"]}) carries {links["tip"]}.',
        '  The joint angles close it: posed with the passive angles of the kinematics library',
        '  (theta3 = psi3 - theta2 at B, theta4 = psi2 - theta1 at A; published by',
        '  fivebar_description linkage_node on fivebar/linkage_joint_states),',
        f'  {links["tip"]} meets {links["end_effector"]}.',
        '-->',
        f'<robot name="{name}">',
    ]
    for material, rgba in COLOURS.items():
        lines += [f'  <material name="{material}">',
                  f'    <color rgba="{_xyz(*rgba)}"/>',
                  '  </material>']
    lines += _link(links['base'], [
        _bar(g.l0, -MOTOR_LENGTH / 2.0 - THICK, 'base_grey'),
        _cylinder(0.0, -MOTOR_LENGTH / 2.0, MOTOR_RADIUS, MOTOR_LENGTH, 'motor_black'),
        _cylinder(g.l0, -MOTOR_LENGTH / 2.0, MOTOR_RADIUS, MOTOR_LENGTH, 'motor_black'),
    ])
    lines += _link(links['link1'], [
        _bar(g.l1, proximal_z, 'chain1_blue'),
        _cylinder(g.l1, (proximal_z + distal_z) / 2.0, PIN_RADIUS, LAYER + THICK,
                  'pin_silver'),
    ])
    lines += _link(links['link2'], [_bar(g.l2, distal_z, 'chain1_light_blue')])
    lines += _link(links['link4'], [
        _bar(g.l4, proximal_z, 'chain2_orange'),
        _cylinder(g.l4, (proximal_z + distal_z) / 2.0, PIN_RADIUS, LAYER + THICK,
                  'pin_silver'),
    ])
    lines += _link(links['link3'], [_bar(g.l3, distal_z + THICK, 'chain2_light_orange')])
    lines += _link(links['end_effector'], [_sphere(HANDLE_RADIUS, 'handle_red')])
    lines += _link(links['tip'], [_sphere(TIP_RADIUS, 'tip_green')])
    effort = rig.MAX_TORQUE
    lines += _joint('theta1', 'revolute', links['base'], links['link1'], 0.0,
                    g.theta1_min, g.theta1_max, effort)
    lines += _joint('theta4', 'revolute', links['link1'], links['link2'], g.l1,
                    -PASSIVE_LIMIT, PASSIVE_LIMIT)
    lines += _joint('end_effector', 'fixed', links['link2'], links['end_effector'], g.l2)
    lines += _joint('theta2', 'revolute', links['base'], links['link4'], g.l0,
                    g.theta2_min, g.theta2_max, effort)
    lines += _joint('theta3', 'revolute', links['link4'], links['link3'], g.l4,
                    -PASSIVE_LIMIT, PASSIVE_LIMIT)
    lines += _joint('tip', 'fixed', links['link3'], links['tip'], g.l3)
    lines.append('</robot>')
    return '\n'.join(lines) + '\n'


def linkage_angles(kinematics, theta1, theta2):
    """
    Return ``(theta1, theta2, theta3, theta4)`` (rad, plain floats) posing the URDF.

    The motor angles as given; theta3 (at B) and theta4 (at A) are the kinematics library's
    passive angles (:meth:`~fivebar_kinematics.kinematics.FiveBarKinematics.passive_angles`),
    wrapped to (-pi, pi]. Raises ValueError where the motor angles are not finite or the
    mechanism does not assemble (the distal links cannot meet). Joint limits are not applied:
    a measured posture is shown as it is.
    """
    t1, t2 = float(theta1), float(theta2)
    if not (math.isfinite(t1) and math.isfinite(t2)):
        raise ValueError(f'motor angles must be finite, got {[t1, t2]}')
    theta3, theta4 = kinematics.passive_angles(np.array((t1, t2)))
    if not (math.isfinite(theta3) and math.isfinite(theta4)):
        raise ValueError('the distal links cannot meet at motor angles '
                         f'{[round(math.degrees(t1), 3), round(math.degrees(t2), 3)]} deg')
    return t1, t2, float(theta3), float(theta4)
