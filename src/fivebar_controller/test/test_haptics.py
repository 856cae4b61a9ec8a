"""Tests of the haptic effects: walls push and never pull, springs, boundary, validation."""

import math

from fivebar_controller.haptics import (HapticParameterError, HapticScene, SpringDamper,
                                        ViscousField, VirtualWall, WorkspaceBoundary)
from fivebar_kinematics.kinematics import FiveBarKinematics
from hypothesis import given, settings, strategies as st
import numpy as np
import pytest

KIN = FiveBarKinematics()
coord = st.floats(min_value=-0.3, max_value=0.3, allow_nan=False)
speed = st.floats(min_value=-5.0, max_value=5.0, allow_nan=False)
angle = st.floats(min_value=-math.pi, max_value=math.pi)


def test_wall_no_force_outside():
    wall = VirtualWall((0.0, 1.0), 0.1, stiffness=500.0, damping=2.0)
    for p, v in (((0.04, 0.15), (0.0, -1.0)), ((0.0, 0.1), (0.0, -3.0)), ((0.2, 0.1001), (1, 1))):
        np.testing.assert_array_equal(wall.force(p, v), (0.0, 0.0))
        assert wall.penetration(p) == 0.0


@pytest.mark.parametrize('normal', [(0.0, 1.0), (1.0, 0.0), (-0.6, 0.8)])
def test_wall_static_force_is_k_times_depth(normal):
    k = 750.0
    n = np.array(normal)
    offset = 0.02
    wall = VirtualWall(normal, offset, stiffness=k, damping=5.0)
    for depth in (1e-4, 0.002, 0.01):
        p = (offset - depth) * n + 0.03 * np.array((-n[1], n[0]))  # slid along the surface
        np.testing.assert_allclose(wall.force(p, (0.0, 0.0)), k * depth * n, rtol=1e-9)
        assert wall.penetration(p) == pytest.approx(depth)


def test_wall_damping_only_in_contact_and_never_pulls():
    wall = VirtualWall((0.0, 1.0), 0.1, stiffness=500.0, damping=2.0)
    # moving in: damping adds to the spring
    f_in = wall.force((0.0, 0.099), (0.0, -0.5))
    assert f_in[1] == pytest.approx(500.0 * 0.001 + 2.0 * 0.5)
    # moving out fast: the spring-minus-damper force would be negative; the wall does not pull
    f_out = wall.force((0.0, 0.099), (0.0, 10.0))
    assert f_out[1] == 0.0 and f_out[0] == 0.0
    # moving out slowly: less push, still a push
    f_slow = wall.force((0.0, 0.099), (0.0, 0.1))
    assert 0.0 < f_slow[1] < 0.5


@settings(max_examples=300, deadline=None)
@given(angle, coord, coord, coord, speed, speed, st.floats(0.0, 1e4), st.floats(0.0, 50.0))
def test_wall_force_is_along_the_normal_and_never_pulls(phi, offset, x, y, vx, vy, k, b):
    n = (math.cos(phi), math.sin(phi))
    wall = VirtualWall(n, offset, stiffness=k, damping=b)
    fx, fy, depth = wall.render(x, y, vx, vy)
    along = fx * n[0] + fy * n[1]
    assert along >= 0.0
    assert abs(fx * n[1] - fy * n[0]) <= 1e-9 * (1.0 + abs(along))
    if offset - (n[0] * x + n[1] * y) <= 0.0:
        assert (fx, fy) == (0.0, 0.0) and depth == 0.0


def test_spring_gives_k_times_displacement():
    spring = SpringDamper((0.04, 0.13), stiffness=200.0, damping=0.0)
    d = np.array((0.003, -0.004))
    np.testing.assert_allclose(spring.force(np.array((0.04, 0.13)) + d), -200.0 * d)
    np.testing.assert_array_equal(spring.force((0.04, 0.13)), (0.0, 0.0))
    spring.update(damping=3.0)
    np.testing.assert_allclose(spring.force((0.04, 0.13), (0.1, 0.2)), (-0.3, -0.6))


def test_viscous_field():
    np.testing.assert_allclose(ViscousField(0.5).force((0.0, 0.1), (0.2, -0.4)), (-0.1, 0.2))
    np.testing.assert_array_equal(ViscousField(0.5).force((0.0, 0.1)), (0.0, 0.0))


@pytest.mark.parametrize('params', [
    {'stiffness': -1.0},
    {'stiffness': math.nan},
    {'damping': math.inf},
    {'damping': -0.1},
    {'normal': (0.0, 2.0)},
    {'normal': (0.0, 0.0)},
    {'normal': (math.nan, 1.0)},
    {'normal': (0.0, 1.0, 0.0)},
    {'offset': 'high'},
    {'offset': None},
    {'enabled': 'yes'},
    {'stiffnes': 10.0},
    {'stiffness': 10.0, 'damping': -1.0},  # one bad value refuses the whole set
])
def test_update_refuses_bad_values_and_changes_nothing(params):
    wall = VirtualWall((0.0, 1.0), 0.1, stiffness=500.0, damping=2.0)
    before = wall.params()
    reason = wall.check(**params)
    assert reason
    with pytest.raises(HapticParameterError) as info:
        wall.update(**params)
    assert str(info.value) == reason
    assert wall.params() == before
    assert isinstance(info.value, ValueError)


def test_update_applies_good_values_at_runtime():
    wall = VirtualWall((0.0, 1.0), 0.1, stiffness=500.0)
    assert wall.check(stiffness=100.0, normal=(1.0, 0.0), offset=0.05) == ''
    wall.update(stiffness=100.0, normal=(1.0, 0.0), offset=0.05)
    np.testing.assert_allclose(wall.force((0.04, 0.0)), (1.0, 0.0))
    wall.update(enabled=False)
    assert wall.params()['enabled'] is False


def test_constructors_validate():
    with pytest.raises(HapticParameterError):
        SpringDamper((0.0, math.inf), 1.0)
    with pytest.raises(HapticParameterError):
        VirtualWall((1.0, 1.0), 0.0, 1.0)
    with pytest.raises(HapticParameterError):
        ViscousField(-1.0)
    with pytest.raises(HapticParameterError):
        WorkspaceBoundary(KIN, margin=-0.001, stiffness=10.0)


def test_boundary_is_silent_in_the_middle_and_pushes_inward_at_the_edge():
    boundary = WorkspaceBoundary(KIN, margin=0.005, stiffness=300.0)
    np.testing.assert_array_equal(boundary.force((0.04, 0.12)), (0.0, 0.0))
    assert boundary.penetration((0.04, 0.12)) == 0.0
    # 2 mm inside the outer reach of the left chain (|OE| = l1 + l2 = 0.2 m), right of centre
    direction = np.array((math.cos(math.radians(70.0)), math.sin(math.radians(70.0))))
    p = 0.198 * direction
    f = boundary.force(p)
    assert np.dot(f, direction) < 0.0  # pushes back toward O
    assert boundary.penetration(p) == pytest.approx(0.003, abs=1e-9)
    np.testing.assert_allclose(np.linalg.norm(f), 300.0 * 0.003, rtol=1e-6)


def test_boundary_joint_limit_distance_matches_inverse_kinematics():
    boundary = WorkspaceBoundary(KIN, margin=0.002, stiffness=10.0)
    g = KIN.geometry
    eps = 1e-7
    for p in ((0.04, 0.12), (0.0, 0.1), (0.1, 0.08), (-0.03, 0.15)):
        p = np.array(p)
        theta = KIN.inverse(p)
        grad = np.array([(KIN.inverse(p + e) - KIN.inverse(p - e)) / (2 * eps)
                         for e in (np.array((eps, 0.0)), np.array((0.0, eps)))]).T
        rows = {name: (d, (ux, uy)) for name, d, ux, uy in boundary.distances(*p)}
        for i, name in ((0, 'theta1'), (1, 'theta2')):
            lo, hi = g.joint_limits[i]
            norm = np.linalg.norm(grad[i])
            d_lo, u_lo = rows[f'{name} min']
            d_hi, u_hi = rows[f'{name} max']
            assert d_lo == pytest.approx((theta[i] - lo) / norm, rel=1e-5)
            assert d_hi == pytest.approx((hi - theta[i]) / norm, rel=1e-5)
            np.testing.assert_allclose(u_lo, grad[i] / norm, atol=1e-5)


@settings(max_examples=200, deadline=None)
@given(st.floats(-0.12, 0.2), st.floats(-0.01, 0.21), speed, speed)
def test_boundary_never_pulls_outward(x, y, vx, vy):
    boundary = WorkspaceBoundary(KIN, margin=0.004, stiffness=200.0, damping=1.0)
    fx, fy, depth = boundary.render(x, y, vx, vy)
    assert math.isfinite(fx) and math.isfinite(fy) and depth >= 0.0
    active = [np.array((ux, uy)) for _, dist, ux, uy in boundary.distances(x, y)
              if dist < boundary.margin]
    if not active:
        assert (fx, fy) == (0.0, 0.0) and depth == 0.0
        return
    # F is a non-negative combination of the active walls' inward directions
    basis = np.array(active).T
    coef, *_ = np.linalg.lstsq(basis, np.array((fx, fy)), rcond=None)
    if len(active) <= 2 and np.linalg.matrix_rank(basis) == len(active):
        assert np.all(coef >= -1e-9 * (1.0 + np.abs(coef).max()))
        np.testing.assert_allclose(basis @ coef, (fx, fy), atol=1e-9)


def test_scene_sums_and_reports():
    spring = SpringDamper((0.04, 0.13), stiffness=100.0, damping=1.0)
    wall = VirtualWall((0.0, 1.0), 0.1, stiffness=500.0, damping=0.0)
    wall2 = VirtualWall((1.0, 0.0), 0.05, stiffness=100.0)
    viscous = ViscousField(0.5)
    scene = HapticScene([spring, wall, wall2, viscous,
                         WorkspaceBoundary(KIN, 0.002, 10.0)])
    p, v = (0.04, 0.095), (0.0, -0.1)
    out = scene.render(p, v)
    assert out.ok
    expected = spring.force(p, v) + wall.force(p, v) + wall2.force(p, v) + viscous.force(p, v)
    np.testing.assert_allclose(out.force, expected)
    assert out.penetration == pytest.approx(0.01)  # the deeper of the two walls
    assert set(out.contributions) == {'spring', 'wall', 'wall1', 'viscous', 'boundary'}
    np.testing.assert_allclose(out.contributions['wall'], wall.force(p, v))
    scene.update('wall', enabled=False)
    out2 = scene.render(p, v)
    assert 'wall' not in out2.contributions
    assert out2.penetration == pytest.approx(0.01)
    with pytest.raises(KeyError):
        scene.update('floor', stiffness=1.0)
    with pytest.raises(HapticParameterError):
        scene.update('wall1', stiffness=-5.0)
    assert scene['wall1'].stiffness == 100.0
    scene.remove('spring')
    assert 'spring' not in scene and len(scene) == 4


@pytest.mark.parametrize('p, v', [((math.nan, 0.1), None), ((0.0, 0.1), (0.0, math.inf)),
                                  ((0.0,), None), ('here', None)])
def test_scene_bad_input_gives_zero_force(p, v):
    scene = HapticScene([ViscousField(1.0), VirtualWall((0.0, 1.0), 0.2, 100.0)])
    out = scene.render(p, v)
    assert not out.ok and out.reason
    np.testing.assert_array_equal(out.force, (0.0, 0.0))


def _distances_reference(boundary, x, y, vx, vy):
    """Return the boundary's force summed over distances() (the list render does not build)."""
    fx = fy = deepest = 0.0
    for _, dist, ux, uy in boundary.distances(x, y):
        depth = boundary.margin - dist
        if depth <= 0.0:
            continue
        deepest = max(deepest, depth)
        fn = boundary.stiffness * depth - boundary.damping * (ux * vx + uy * vy)
        if fn > 0.0:
            fx += fn * ux
            fy += fn * uy
    return fx, fy, deepest


def test_boundary_render_is_the_sum_over_distances_bit_for_bit():
    rng = np.random.default_rng(2)
    for margin in (0.0, 0.002, 0.02, 0.1):
        boundary = WorkspaceBoundary(KIN, margin, 15.0, 0.3)
        pushed = 0
        for x, y, vx, vy in np.column_stack((rng.uniform(-0.15, 0.25, 3000),
                                             rng.uniform(-0.02, 0.25, 3000),
                                             rng.normal(0.0, 1.0, (3000, 2)))).tolist():
            out = boundary.render(x, y, vx, vy)
            assert out == _distances_reference(boundary, x, y, vx, vy)
            pushed += out[2] > 0.0
        assert margin == 0.0 or pushed > 100
    on_axis = WorkspaceBoundary(KIN, 0.01, 15.0)
    assert on_axis.render(0.0, 0.0, 0.0, 0.0) == _distances_reference(on_axis, 0.0, 0.0, 0.0,
                                                                      0.0)


def test_render_xy_is_render_bit_for_bit():
    scene = HapticScene([SpringDamper((0.04, 0.13), 100.0, 0.5),
                         VirtualWall((0.0, 1.0), 0.10, 15.0, 0.3),
                         WorkspaceBoundary(KIN, 0.01, 15.0, 0.1), ViscousField(0.02),
                         VirtualWall((0.6, 0.8), 0.1, 40.0, 0.0)])
    rng = np.random.default_rng(4)
    for k, (x, y, vx, vy) in enumerate(np.column_stack(
            (rng.uniform(-0.1, 0.2, 4000), rng.uniform(-0.01, 0.25, 4000),
             rng.normal(0.0, 1.0, (4000, 2)))).tolist()):
        if k == 2000:
            scene.update('wall', enabled=False)
            scene.remove('spring')
        out = scene.render((x, y), (vx, vy))
        assert scene.render_xy(x, y, vx, vy) == (out.force[0], out.force[1], out.penetration)
    for bad in ((math.nan, 0.1, 0.0, 0.0), (0.0, 0.1, math.inf, 0.0)):
        assert scene.render_xy(*bad) == (0.0, 0.0, 0.0)
