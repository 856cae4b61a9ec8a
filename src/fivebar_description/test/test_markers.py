"""Tests of the marker building (pure) and of linkage_node's parameter spec."""

import math
import os

from fivebar_description import markers as mk
from fivebar_description.params import LINKAGE_NODE_SPEC, LINKAGE_YAML_HEADER, NODE_SPEC
from fivebar_kinematics.geometry import FiveBarGeometry
from fivebar_kinematics.kinematics import FiveBarKinematics
from fivebar_kinematics.params import GEOMETRY_NAMES
from fivebar_parameters.spec import ParameterError
import numpy as np
import pytest

HERE = os.path.dirname(os.path.abspath(__file__))
KIN = FiveBarKinematics()
BOUNDS = mk.reach_bounds(KIN.geometry)


# ---------------------------------------------------------------------- workspace
def test_reachable_is_solve_inverse_ok():
    rng = np.random.default_rng(2)
    xmin, xmax, _, ymax = BOUNDS
    points = rng.uniform((xmin, -0.01), (xmax, ymax + 0.01), (3000, 2))
    mask = mk.reachable(KIN, points)
    expected = np.array([KIN.solve_inverse(p).ok for p in points])
    assert mask.tolist() == expected.tolist()
    assert 500 < mask.sum() < 2500


@pytest.fixture(scope='module')
def outline():
    return mk.workspace_outline(KIN, 0.002)


def test_workspace_outline_lies_on_the_boundary(outline):
    assert len(outline) > 100
    angles = np.linspace(0.0, 2.0 * math.pi, 16, endpoint=False)
    ring = 1e-7 * np.stack((np.cos(angles), np.sin(angles)), axis=-1)
    for segment in outline[::7]:
        for point in segment:
            around = mk.reachable(KIN, np.asarray(point) + ring)
            assert around.any() and not around.all(), point


def test_workspace_outline_is_closed(outline):
    counts = {}
    for segment in outline:
        assert segment[0] != segment[1]
        for point in segment:
            key = (round(point[0], 12), round(point[1], 12))
            counts[key] = counts.get(key, 0) + 1
    assert all(n % 2 == 0 for n in counts.values())


def test_workspace_outline_extent(outline):
    points = np.array([p for s in outline for p in s])
    g = KIN.geometry
    # the top cusp: both chains stretched, circles of radius l1 + l2 about O and C meet
    top = math.sqrt((g.l1 + g.l2) ** 2 - (g.l0 / 2.0) ** 2)
    assert points[:, 1].max() == pytest.approx(top, abs=2e-3)
    assert points[:, 1].min() >= 0.0
    assert mk.reachable(KIN, np.array([0.0400, 0.1931]))  # home is inside


def test_workspace_outline_does_not_depend_much_on_the_grid():
    coarse = np.array([p for s in mk.workspace_outline(KIN, 0.004) for p in s])
    fine = np.array([p for s in mk.workspace_outline(KIN, 0.001) for p in s])
    # every coarse point is on the boundary, so near the fine outline
    distance = np.min(np.hypot(coarse[:, None, 0] - fine[None, :, 0],
                               coarse[:, None, 1] - fine[None, :, 1]), axis=1)
    assert distance.max() < 1.5e-3


def test_workspace_marker():
    m = mk.workspace_marker([((0.0, 0.1), (0.01, 0.1)), ((0.01, 0.1), (0.02, 0.11))])
    assert (m['ns'], m['type'], m['action']) == ('workspace', 'line_list', 'add')
    assert m['points'] == [(0.0, 0.1, mk.MARKER_Z), (0.01, 0.1, mk.MARKER_Z),
                           (0.01, 0.1, mk.MARKER_Z), (0.02, 0.11, mk.MARKER_Z)]


# ---------------------------------------------------------------------- scene
def test_scene_disabled_or_missing_draws_nothing():
    assert mk.scene_from_parameters({}) == (mk.Scene(), [])
    values = {'wall.enabled': False, 'wall.normal': [0.0, 1.0], 'wall.offset': 0.17,
              'spring.enabled': False, 'spring.anchor': [0.04, 0.16]}
    assert mk.scene_from_parameters(values) == (mk.Scene(), [])


def test_scene_enabled():
    values = {'wall.enabled': True, 'wall.normal': [0.0, 2.0], 'wall.offset': 0.17,
              'spring.enabled': True, 'spring.anchor': [0.04, 0.16]}
    scene, problems = mk.scene_from_parameters(values)
    assert problems == []
    # the controller's convention: the normal normalised, the offset as given
    assert scene.wall == ((0.0, 1.0), 0.17)
    assert scene.spring_anchor == (0.04, 0.16)


@pytest.mark.parametrize('values, fragment', [
    ({'wall.enabled': True}, 'wall not drawn'),
    ({'wall.enabled': True, 'wall.normal': [0.0, 0.0], 'wall.offset': 0.1}, 'zero'),
    ({'wall.enabled': True, 'wall.normal': [0.0, 1.0, 2.0], 'wall.offset': 0.1}, '[x, y]'),
    ({'wall.enabled': True, 'wall.normal': [0.0, math.nan], 'wall.offset': 0.1}, 'finite'),
    ({'wall.enabled': True, 'wall.normal': [0.0, 1.0], 'wall.offset': 'x'}, 'wall.offset'),
    ({'spring.enabled': True}, 'spring not drawn'),
    ({'spring.enabled': True, 'spring.anchor': 'ab'}, 'spring.anchor'),
])
def test_scene_problems(values, fragment):
    scene, problems = mk.scene_from_parameters(values)
    assert scene == mk.Scene()
    assert len(problems) == 1 and fragment in problems[0], problems


def test_clip_line():
    (x0, y0), (x1, y1) = mk.clip_line((0.0, 1.0), 0.17, BOUNDS)
    assert (y0, y1) == (pytest.approx(0.17), pytest.approx(0.17))
    assert sorted((x0, x1)) == [pytest.approx(BOUNDS[0]), pytest.approx(BOUNDS[1])]
    assert mk.clip_line((0.0, 1.0), 5.0, BOUNDS) is None
    n = (math.sqrt(0.5), math.sqrt(0.5))
    p, q = mk.clip_line(n, 0.1, BOUNDS)
    for x, y in (p, q):
        assert n[0] * x + n[1] * y == pytest.approx(0.1, abs=1e-12)
        assert BOUNDS[0] - 1e-12 <= x <= BOUNDS[1] + 1e-12
        assert BOUNDS[2] - 1e-12 <= y <= BOUNDS[3] + 1e-12


def test_wall_markers_follow_the_scene():
    n = (0.6, 0.8)
    line, band, normal = mk.wall_markers(mk.Scene(wall=(n, 0.12)), BOUNDS)
    assert (line['ns'], line['id'], line['type']) == ('wall', 0, 'line_strip')
    for x, y, z in line['points']:
        assert n[0] * x + n[1] * y == pytest.approx(0.12, abs=1e-12)
        assert z == mk.MARKER_Z
    assert band['type'] == 'triangle_list' and len(band['points']) == 6
    for x, y, _ in band['points']:  # on the solid side
        assert n[0] * x + n[1] * y <= 0.12 + 1e-12
    (sx, sy, _), (ex, ey, _) = normal['points']
    assert ((ex - sx) / mk.WALL_NORMAL_LENGTH, (ey - sy) / mk.WALL_NORMAL_LENGTH) == \
        (pytest.approx(0.6), pytest.approx(0.8))
    contact = mk.wall_markers(mk.Scene(wall=(n, 0.12)), BOUNDS, in_contact=True)[0]
    assert contact['color'] != line['color']
    for gone in (mk.wall_markers(mk.Scene(), BOUNDS),
                 mk.wall_markers(mk.Scene(wall=((0.0, 1.0), 3.0)), BOUNDS)):
        assert [(m['ns'], m['id'], m['action']) for m in gone] == \
            [('wall', 0, 'delete'), ('wall', 1, 'delete'), ('wall', 2, 'delete')]


def test_spring_markers():
    scene = mk.Scene(spring_anchor=(0.04, 0.16))
    anchor, line = mk.spring_markers(scene, (0.05, 0.17))
    assert anchor['position'] == (0.04, 0.16, mk.MARKER_Z) and anchor['type'] == 'sphere'
    assert line['points'] == [(0.04, 0.16, mk.MARKER_Z), (0.05, 0.17, mk.MARKER_Z)]
    assert mk.spring_markers(scene)[1]['action'] == 'delete'
    assert [m['action'] for m in mk.spring_markers(mk.Scene())] == ['delete', 'delete']


# ---------------------------------------------------------------------- controller state
def _by_ns(markers):
    return {m['ns']: m for m in markers}


def test_state_markers():
    view = mk.ControllerView('position', (0.04, 0.0731), (0.04, 0.1931), (0.5, -1.0))
    out = _by_ns(mk.state_markers(view, [(0.0, 0.1), (0.01, 0.1)], force_scale=0.05))
    assert set(out) == {'target', 'end_effector', 'trail', 'force'}
    assert all(m['action'] == 'add' for m in out.values())
    assert out['target']['position'][:2] == (0.04, 0.0731)
    assert out['end_effector']['position'][:2] == (0.04, 0.1931)
    assert [p[:2] for p in out['trail']['points']] == [(0.0, 0.1), (0.01, 0.1)]
    (sx, sy, _), (ex, ey, _) = out['force']['points']
    assert (sx, sy) == (0.04, 0.1931)
    assert (ex - sx, ey - sy) == (pytest.approx(0.025), pytest.approx(-0.05))


def test_state_markers_hide_what_is_not_there():
    gone = _by_ns(mk.state_markers(None))
    assert all(m['action'] == 'delete' for m in gone.values()) and len(gone) == 4
    idle = _by_ns(mk.state_markers(mk.ControllerView('idle', (0.0, 0.1), (0.04, 0.19),
                                                     (0.0, 0.0)), [(0.0, 0.1)]))
    assert idle['target']['action'] == 'delete'
    assert idle['end_effector']['action'] == 'add'
    assert idle['force']['action'] == 'delete'
    assert idle['trail']['action'] == 'delete'  # a single point is no line
    nan = _by_ns(mk.state_markers(mk.ControllerView('force', (math.nan, 0.1),
                                                    (math.nan, 0.19), (1.0, 0.0))))
    assert all(m['action'] == 'delete' for m in nan.values())


def test_trail():
    trail = mk.Trail(length=3, min_step=0.001)
    assert trail.add((0.0, 0.0))
    assert not trail.add((0.0005, 0.0))
    assert not trail.add((math.nan, 0.0))
    for x in (0.002, 0.004, 0.006):
        assert trail.add((x, 0.0))
    assert trail.points == [(0.002, 0.0), (0.004, 0.0), (0.006, 0.0)]
    trail.resize(length=2)
    assert trail.points == [(0.004, 0.0), (0.006, 0.0)] and len(trail) == 2
    trail.resize(min_step=0.0)
    assert trail.add((0.006, 0.0))
    trail.clear()
    assert trail.points == []


# ---------------------------------------------------------------------- parameters
def test_node_spec_is_the_geometry_and_the_view():
    assert set(NODE_SPEC.names) == set(GEOMETRY_NAMES) | set(LINKAGE_NODE_SPEC.names)
    assert all(NODE_SPEC[name].read_only for name in GEOMETRY_NAMES)
    assert NODE_SPEC.defaults()['controller_node'] == 'pid_controller_node'


def test_config_file_is_generated_from_the_spec():
    with open(os.path.join(HERE, '..', 'config', 'linkage_node.yaml'), encoding='utf-8') as f:
        assert f.read() == LINKAGE_NODE_SPEC.yaml(LINKAGE_YAML_HEADER)


@pytest.mark.parametrize('name', ['force_controller_node', '/rig1/pid_controller_node',
                                  'rig1/pid_controller_node'])
def test_controller_node_accepts_names(name):
    assert LINKAGE_NODE_SPEC.validate({'controller_node': name})['controller_node'] == name


@pytest.mark.parametrize('values, fragment', [
    ({'controller_node': ''}, 'controller_node'),
    ({'controller_node': 'a b'}, 'controller_node'),
    ({'controller_node': '/a//b'}, 'controller_node'),
    ({'marker_rate_hz': 0.0}, 'marker_rate_hz'),
    ({'marker_rate_hz': 1e6}, 'marker_rate_hz'),
    ({'trail_length': 0}, 'trail_length'),
    ({'force_scale': -1.0}, 'force_scale'),
    ({'workspace_resolution': 1e-9}, 'workspace_resolution'),
])
def test_node_spec_refuses(values, fragment):
    with pytest.raises(ParameterError, match=fragment):
        NODE_SPEC.validate(values)


def test_geometry_of_other_devices():
    g = FiveBarGeometry(l0=0.1, l1=0.07, l2=0.15, l3=0.13, l4=0.09)
    xmin, xmax, ymin, ymax = mk.reach_bounds(g)
    assert (xmin, xmax, ymin, ymax) == (pytest.approx(-0.22), pytest.approx(0.32), 0.0,
                                        pytest.approx(0.22))
    segments = mk.workspace_outline(FiveBarKinematics(g), 0.003)
    points = np.array([p for s in segments for p in s])
    assert (points[:, 0] >= xmin).all() and (points[:, 0] <= xmax).all()


def test_readme_parameter_table_is_the_spec():
    with open(os.path.join(HERE, '..', 'README.md'), encoding='utf-8') as f:
        assert LINKAGE_NODE_SPEC.markdown() in f.read()
