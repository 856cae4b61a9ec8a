"""
Tests of the URDF: it parses, and its forward transforms close the loop on the library's FK.

The transforms are composed from the *parsed* model (urdf_parser_py, the ROS URDF parser):
each joint's origin (xyz, rpy) and axis as the file states them, with the angles of
:func:`linkage_angles`; nothing is taken from the generator's inputs.
"""

import math
import os

from fivebar_description.urdf import (BASE_FRAME, JOINT_NAMES, link_names, linkage_angles,
                                      urdf_from_geometry)
from fivebar_kinematics.geometry import FiveBarGeometry
from fivebar_kinematics.kinematics import FiveBarKinematics
import numpy as np
import pytest
from urdf_parser_py.urdf import URDF

HERE = os.path.dirname(os.path.abspath(__file__))
COMMITTED = os.path.join(HERE, '..', 'urdf', 'fivebar.urdf')
DEG = math.radians
TOLERANCE = 1e-9


# ---------------------------------------------------------------------- transforms of a model
def _rotation(rpy):
    """Return the URDF rotation of fixed-axis roll, pitch, yaw: Rz(y)·Ry(p)·Rx(r)."""
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = (math.cos(r), math.sin(r), math.cos(p), math.sin(p),
                              math.cos(y), math.sin(y))
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return rz @ ry @ rx


def _axis_angle(axis, angle):
    """Return the rotation by ``angle`` about unit ``axis`` (Rodrigues)."""
    k = np.asarray(axis, dtype=float)
    k = k / np.linalg.norm(k)
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(angle) * kx + (1 - math.cos(angle)) * kx @ kx


def _homogeneous(rotation, translation=(0.0, 0.0, 0.0)):
    out = np.eye(4)
    out[:3, :3] = rotation
    out[:3, 3] = translation
    return out


def link_transforms(robot, positions):
    """Return {link: 4x4 pose in the root frame} of a parsed URDF at joint ``positions``."""
    by_child = {joint.child: joint for joint in robot.joints}
    root = robot.get_root()
    poses = {root: np.eye(4)}

    def pose(link):
        if link not in poses:
            joint = by_child[link]
            origin = joint.origin
            local = _homogeneous(_rotation(origin.rpy if origin is not None else (0, 0, 0)),
                                 origin.xyz if origin is not None else (0, 0, 0))
            if joint.type in ('revolute', 'continuous'):
                local = local @ _homogeneous(_axis_angle(joint.axis, positions[joint.name]))
            elif joint.type != 'fixed':
                raise AssertionError(f'unexpected joint type {joint.type}')
            poses[link] = pose(joint.parent) @ local
        return poses[link]
    for link in robot.links:
        pose(link.name)
    return poses


def parse(text):
    """Return the parsed URDF (urdf_parser_py)."""
    return URDF.from_xml_string(text)


KIN = FiveBarKinematics()
ROBOT = parse(urdf_from_geometry())
LINKS = link_names()


def chain_tips(robot, kinematics, theta1, theta2, links=LINKS):
    """Return the poses of every link posed with :func:`linkage_angles`."""
    angles = dict(zip(JOINT_NAMES, linkage_angles(kinematics, theta1, theta2)))
    return link_transforms(robot, angles)


def reachable_configurations(kinematics, count, seed):
    """Return ``count`` random motor angles within the limits that the library assembles."""
    rng = np.random.default_rng(seed)
    (lo1, hi1), (lo2, hi2) = kinematics.geometry.joint_limits
    out = []
    for _ in range(100 * count):
        theta = (float(rng.uniform(lo1, hi1)), float(rng.uniform(lo2, hi2)))
        if kinematics.solve_forward(theta).ok:
            out.append(theta)
            if len(out) == count:
                return out
    raise AssertionError(f'only {len(out)} reachable configurations in {100 * count} draws')


# ---------------------------------------------------------------------- the file
def test_committed_urdf_is_the_generated_one():
    with open(COMMITTED, encoding='utf-8') as stream:
        assert stream.read() == urdf_from_geometry(FiveBarGeometry()), \
            'regenerate urdf/fivebar.urdf from fivebar_description.urdf.urdf_from_geometry()'


def test_generation_is_deterministic_and_defaults_to_the_thesis_device():
    assert urdf_from_geometry() == urdf_from_geometry(FiveBarGeometry())
    assert urdf_from_geometry(FiveBarGeometry(l2=0.13, l3=0.13)) != urdf_from_geometry()


def test_structure():
    assert ROBOT.name == 'fivebar'
    assert ROBOT.get_root() == BASE_FRAME == LINKS['base']
    assert {link.name for link in ROBOT.links} == set(LINKS.values())
    joints = {joint.name: joint for joint in ROBOT.joints}
    assert set(joints) == set(JOINT_NAMES) | {'end_effector', 'tip'}
    expected = {'theta1': ('base', 'link1'), 'theta2': ('base', 'link4'),
                'theta4': ('link1', 'link2'), 'theta3': ('link4', 'link3'),
                'end_effector': ('link2', 'end_effector'), 'tip': ('link3', 'tip')}
    for name, (parent, child) in expected.items():
        assert (joints[name].parent, joints[name].child) == (LINKS[parent], LINKS[child])
    for name in JOINT_NAMES:
        assert joints[name].type == 'revolute'
        assert list(joints[name].axis) == [0.0, 0.0, 1.0]
    assert joints['end_effector'].type == joints['tip'].type == 'fixed'
    g = KIN.geometry
    assert (joints['theta1'].limit.lower, joints['theta1'].limit.upper) == \
        (g.theta1_min, g.theta1_max)
    assert (joints['theta2'].limit.lower, joints['theta2'].limit.upper) == \
        (g.theta2_min, g.theta2_max)
    for name in ('theta3', 'theta4'):
        assert (joints[name].limit.lower, joints[name].limit.upper) == (-math.pi, math.pi)
    # every link has a coloured visual
    for link in ROBOT.links:
        assert link.visuals, link.name


def test_robot_name_is_checked():
    assert 'name="rig_a"' in urdf_from_geometry(name='rig_a')
    assert '<link name="rig_a_base">' in urdf_from_geometry(name='rig_a')
    for bad in ('', 'a b', '"x', '1abc', None):
        with pytest.raises(ValueError, match='identifier'):
            urdf_from_geometry(name=bad)


# ---------------------------------------------------------------------- the angles
def test_linkage_angles_are_the_librarys_passive_angles():
    for theta in reachable_configurations(KIN, 20, seed=3):
        angles = linkage_angles(KIN, *theta)
        assert all(type(a) is float for a in angles)
        assert angles[:2] == theta
        assert list(angles[2:]) == list(KIN.passive_angles(np.array(theta)))
        psi2, psi3 = KIN.distal_angles(np.array(theta))
        # relative to the parent link: theta3 at B (link 4 -> 3), theta4 at A (link 1 -> 2)
        assert math.remainder(angles[2] - (psi3 - theta[1]), 2 * math.pi) == \
            pytest.approx(0.0, abs=1e-12)
        assert math.remainder(angles[3] - (psi2 - theta[0]), 2 * math.pi) == \
            pytest.approx(0.0, abs=1e-12)
        assert all(-math.pi < a <= math.pi for a in angles[2:])


def test_linkage_angles_refuse_what_does_not_assemble():
    short = FiveBarKinematics(FiveBarGeometry(l2=0.06, l3=0.06))
    with pytest.raises(ValueError, match='cannot meet'):
        linkage_angles(short, DEG(180), DEG(0))
    with pytest.raises(ValueError, match='finite'):
        linkage_angles(KIN, math.nan, 0.0)
    with pytest.raises(ValueError, match='finite'):
        linkage_angles(KIN, 0.0, math.inf)


# ---------------------------------------------------------------------- the loop closes
def _check_closes(robot, kinematics, theta, links=LINKS):
    poses = chain_tips(robot, kinematics, *theta, links=links)
    e = kinematics.forward(np.array(theta))
    a, b = kinematics.elbows(np.array(theta))
    for name in ('end_effector', 'tip'):
        position = poses[links[name]][:3, 3]
        assert abs(position[0] - e[0]) < TOLERANCE and abs(position[1] - e[1]) < TOLERANCE, \
            (name, theta, position, e)
        assert abs(position[2]) < TOLERANCE
    for name, point in (('link2', a), ('link3', b)):
        position = poses[links[name]][:3, 3]
        assert np.hypot(*(position[:2] - point)) < TOLERANCE, (name, theta)
    assert np.allclose(poses[links['link4']][:3, 3], [kinematics.geometry.l0, 0.0, 0.0],
                       atol=TOLERANCE)
    return poses


def test_both_chains_meet_the_fk_point_at_200_random_configurations():
    configurations = reachable_configurations(KIN, 200, seed=11)
    assert len(configurations) == 200
    for theta in configurations:
        _check_closes(ROBOT, KIN, theta)


def test_both_chains_meet_the_fk_point_at_the_thesis_reference_pose():
    theta = (DEG(90), DEG(90))
    poses = _check_closes(ROBOT, KIN, theta)
    for name in ('end_effector', 'tip'):
        x, y = poses[LINKS[name]][:2, 3]
        assert (x, y) == (pytest.approx(0.0400, abs=5e-5), pytest.approx(0.1931, abs=5e-5))


def test_the_committed_file_closes_too():
    with open(COMMITTED, encoding='utf-8') as stream:
        robot = parse(stream.read())
    for theta in reachable_configurations(KIN, 20, seed=5) + [(DEG(90), DEG(90))]:
        _check_closes(robot, KIN, theta)


@pytest.mark.parametrize('geometry', [
    FiveBarGeometry(l0=0.1, l1=0.07, l2=0.15, l3=0.13, l4=0.09),
    FiveBarGeometry(fk_mode=-1),
    FiveBarGeometry(l0=0.05, l2=0.1, l3=0.11, theta1_min=0.0, theta1_max=math.pi),
])
def test_other_geometries_close(geometry):
    kinematics = FiveBarKinematics(geometry)
    robot = parse(urdf_from_geometry(geometry, name='other'))
    links = link_names('other')
    for theta in reachable_configurations(kinematics, 40, seed=7):
        _check_closes(robot, kinematics, theta, links=links)
