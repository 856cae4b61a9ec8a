"""Kinematics library: the thesis' reference values, reachability, properties."""

import math

from fivebar_kinematics.geometry import FiveBarGeometry, GeometryError
from fivebar_kinematics.kinematics import CHAIN_FIELDS, FiveBarKinematics, make_chain
from hypothesis import assume, given, settings
from hypothesis import strategies as st
import numpy as np
import pytest

KIN = FiveBarKinematics()
DEG = math.radians


def test_forward_home_matches_thesis():
    x, y = KIN.forward([DEG(90), DEG(90)])
    assert x == pytest.approx(0.0400, abs=5e-5)
    assert y == pytest.approx(0.1931, abs=5e-5)


def test_inverse_step_target_matches_thesis():
    t1, t2 = np.degrees(KIN.inverse([0.0400, 0.0731]))
    assert t1 == pytest.approx(155.86, abs=0.005)
    assert t2 == pytest.approx(24.14, abs=0.005)


def test_inverse_of_rounded_home_matches_thesis():
    t1, t2 = np.degrees(KIN.inverse([0.0400, 0.1931]))
    assert t1 == pytest.approx(90.075, abs=0.0005)
    assert t2 == pytest.approx(89.925, abs=0.0005)


def test_velocity_test_1():
    v = KIN.cartesian_velocity([DEG(90), DEG(90)], [DEG(10), DEG(-10)])
    assert abs(v[0]) < 1e-9
    assert v[1] == pytest.approx(-0.0049365, abs=5e-8)


def test_velocity_test_2():
    v = KIN.cartesian_velocity([DEG(135), DEG(45)], [DEG(-40), DEG(40)])
    assert abs(v[0]) < 1e-9
    assert v[1] == pytest.approx(0.093028, abs=1e-6)  # thesis truncates 0.0930289


def test_passive_angles_follow_thesis_definition():
    # Thesis sec. 2.4: theta3 = pi - z, theta4 = pi + e (interior angles at B and A).
    x, y = KIN.forward([DEG(90), DEG(90)])
    g = KIN.geometry
    e = math.acos((-x * x - y * y + g.l1 ** 2 + g.l2 ** 2) / (2 * g.l1 * g.l2))
    z = math.acos((-x * x - y * y + 2 * x * g.l0 - g.l0 ** 2 + g.l3 ** 2 + g.l4 ** 2)
                  / (2 * g.l3 * g.l4))
    th3, th4 = KIN.passive_angles([DEG(90), DEG(90)])
    assert th3 == pytest.approx(math.pi - z, abs=1e-12)
    assert math.remainder(th4 - (math.pi + e), 2 * math.pi) == pytest.approx(0, abs=1e-12)


def test_vectorized_matches_scalar():
    rng = np.random.default_rng(1)
    theta = rng.uniform([DEG(70), DEG(20)], [DEG(160), DEG(110)], size=(50, 2))
    pts = KIN.forward(theta)
    jac = KIN.jacobian(theta)
    assert pts.shape == (50, 2) and jac.shape == (50, 2, 2)
    for i in range(50):
        np.testing.assert_allclose(KIN.forward(theta[i]), pts[i], rtol=0, atol=1e-15)
        np.testing.assert_allclose(KIN.jacobian(theta[i]), jac[i], rtol=0, atol=1e-15)
    back = KIN.inverse(pts)
    assert back.shape == (50, 2)


GEOMETRIES = [
    FiveBarGeometry(),
    FiveBarGeometry(elbow1=-1, elbow2=1, fk_mode=-1, theta1_min=DEG(-20), theta2_max=DEG(200)),
    FiveBarGeometry(l0=0.1, l1=0.07, l2=0.13, l3=0.11, l4=0.09),  # l2 != l3: no symmetry
    FiveBarGeometry(l2=0.1, l3=0.1),  # short distal links: a large part does not assemble
]


def _close(a, b, tol=1e-12):
    """Return True when a and b agree to tol, relative to their size when above 1."""
    return abs(a - b) <= tol * max(1.0, abs(a), abs(b))


@pytest.mark.parametrize('geometry', GEOMETRIES)
def test_scalar_chain_point_and_array_layer_agree(geometry):
    # One home for the closed forms: make_chain (plain floats), FiveBarKinematics.point derived
    # from it, and the array layer (chain_arrays, the same expressions on arrays) agree to
    # 1e-12 at random configurations, assembled or not.
    kin = FiveBarKinematics(geometry)
    rng = np.random.default_rng(3)
    thetas = rng.uniform((-math.pi, -math.pi), (2 * math.pi, 2 * math.pi), (3000, 2))
    arrays = kin.chain_arrays(thetas)
    assert set(arrays) == set(CHAIN_FIELDS)
    fwd, jac = kin.forward(thetas), kin.jacobian(thetas)
    psi, measures = kin.distal_angles(thetas), kin.singularity_measures(thetas)
    assembled = np.all(np.isfinite(fwd), axis=-1)
    assert assembled.mean() > 0.3
    if geometry.l2 + geometry.l3 < geometry.l0 + geometry.l1 + geometry.l4:
        assert assembled.mean() < 0.95  # and the configurations that do not assemble
    for i, (t1, t2) in enumerate(thetas):
        values = kin.chain(t1, t2)
        point = kin.point(t1, t2)
        if not assembled[i]:
            assert values is None and point is None
            continue
        assert len(values) == len(CHAIN_FIELDS)
        for name, value in zip(CHAIN_FIELDS, values):
            assert type(value) is float, name
            assert _close(value, arrays[name][i]), (name, value, arrays[name][i])
        x, y, j, meas, psi2, psi3 = point
        assert all(_close(u, v) for u, v in zip((x, y), fwd[i]))
        assert all(_close(u, v) for u, v in zip(j, jac[i].reshape(4)))
        assert all(_close(u, v) for u, v in zip(meas, measures[i]))
        assert _close(psi2, psi[i, 0]) and _close(psi3, psi[i, 1])


def test_chain_floor_and_continuation():
    geometry = FiveBarGeometry()
    plain = make_chain(geometry)
    floor = 0.05
    guarded = make_chain(geometry, floor, continuation=True)
    index = {name: i for i, name in enumerate(CHAIN_FIELDS)}
    ratios = ('dpsi2_dt1', 'dpsi2_dt2', 'dpsi3_dt1', 'dpsi3_dt2', 'j00', 'j01', 'j10', 'j11')
    # distal links nearly collinear (|AB| close to l2 + l3): D below the floor
    near = plain(DEG(179), DEG(1))
    sin_d = near[index['sin_d']]
    assert 0.0 < abs(sin_d) < floor
    held = guarded(DEG(179), DEG(1))
    assert held[:index['sin_d_guarded']] == near[:index['sin_d_guarded']]  # true D reported
    assert held[index['sin_d_guarded']] == math.copysign(floor, sin_d)
    for name in ratios[:4]:  # ∝ 1/D: scaled by D/floor
        assert held[index[name]] == pytest.approx(near[index[name]] * abs(sin_d) / floor,
                                                  rel=1e-12)
    # away from the singularity the floor changes nothing
    assert guarded(DEG(90), DEG(90)) == plain(DEG(90), DEG(90))
    # not assembled: None from the library's chain, a finite continuation from the plant's
    for l2, l3, theta in ((0.1, 0.1, (DEG(180), DEG(0))), (0.2, 0.05, (DEG(90), DEG(90))),
                          (0.1, 0.1, (math.nan, 0.0))):
        short = FiveBarGeometry(l2=l2, l3=l3)
        assert make_chain(short)(*theta) is None
        assert FiveBarKinematics(short).point(*theta) is None
        assert np.all(np.isnan(FiveBarKinematics(short).forward(theta)))
        if all(math.isfinite(v) for v in theta):
            values = make_chain(short, floor, continuation=True)(*theta)
            assert all(math.isfinite(v) for v in values)
    with pytest.raises(ValueError):
        make_chain(geometry, 1.5)


def test_unassembled_configuration_gives_nan_in_array_layer():
    # Proximal links pointing away from each other: |AB| = 0.24 > l2 + l3.
    assert np.all(np.isnan(KIN.forward([DEG(180), DEG(0)])))


@pytest.mark.parametrize('target, words', [
    ((0.04, 0.30), 'out of reach'),
    ((0.04, -0.01), 'base line'),
    ((0.0, 0.0), 'base line'),
    ((0.0, 0.03), 'too close'),
    ((math.nan, 0.1), 'finite'),
    ((math.inf, 0.1), 'finite'),
    ((0.1,), '2-D'),
    ('ab', 'numbers'),
])
def test_unreachable_targets_have_reasons(target, words):
    res = KIN.solve_inverse(target)
    assert not res.ok
    assert words in res.reason
    assert all(math.isnan(v) for v in res.motor_angles)


def test_joint_limits_are_enforced():
    geo = FiveBarGeometry(theta1_max=DEG(150))
    res = FiveBarKinematics(geo).solve_inverse((0.04, 0.0731))  # needs theta1 = 155.86 deg
    assert not res.ok and 'theta1' in res.reason and 'limits' in res.reason
    assert FiveBarKinematics().solve_inverse((0.04, 0.0731)).ok


def test_forward_checked_reasons():
    assert 'finite' in KIN.solve_forward([math.nan, 1.0]).reason
    assert 'expected 2' in KIN.solve_forward([1.0, 2.0, 3.0]).reason
    short = FiveBarKinematics(FiveBarGeometry(l2=0.1, l3=0.1))
    assert 'cannot reach' in short.solve_forward([DEG(180), DEG(0)]).reason
    res = KIN.solve_forward([DEG(90), DEG(90)])
    assert res.ok and res.singularity == '' and 1.0 < res.condition_number < 10.0


def test_singularities_are_flagged_with_kind():
    # Left chain stretched: E on the circle of radius l1 + l2 about O.
    g = KIN.geometry
    r = g.l1 + g.l2 - 1e-5
    p = (r * math.cos(DEG(78)), r * math.sin(DEG(78)))
    res = KIN.solve_inverse(p)
    assert res.ok and 'left chain stretched' in res.singularity
    assert res.condition_number > 10 * KIN.solve_forward([DEG(90), DEG(90)]).condition_number / 2
    # Distal links collinear: theta chosen so that |AB| = l2 + l3 - tiny.
    theta = [DEG(179), DEG(1)]
    assert 'distal links collinear' in KIN.singularity(theta)
    assert KIN.condition_number(KIN.jacobian(theta)) > 20


def test_other_assembly_modes():
    geo = FiveBarGeometry(elbow1=-1, elbow2=1, fk_mode=-1, theta1_min=DEG(-20),
                          theta2_max=DEG(200))
    kin = FiveBarKinematics(geo)
    res = kin.solve_inverse([0.04, 0.15])
    assert res.ok, res.reason
    assert res.motor_angles[0] < DEG(90) < res.motor_angles[1]  # elbows in
    np.testing.assert_allclose(kin.forward(res.motor_angles), [0.04, 0.15], atol=1e-12)
    # Elbows in with the default FK assembly is the crossed mechanism: refused with a reason.
    bad = FiveBarKinematics(FiveBarGeometry(elbow1=-1, elbow2=1, theta1_min=DEG(-20),
                                            theta2_max=DEG(200)))
    res = bad.solve_inverse([0.04, 0.15])
    assert not res.ok and 'assembly' in res.reason


@pytest.mark.parametrize('kwargs', [
    {'l1': -0.1}, {'l2': math.nan}, {'l0': 0.0}, {'fk_mode': 0},
    {'theta1_min': 2.0, 'theta1_max': 1.0}, {'singularity_threshold': 2.0},
    {'l0': 1.0, 'l2': 0.01, 'l3': 0.01},
])
def test_bad_geometry_is_refused(kwargs):
    with pytest.raises(GeometryError):
        FiveBarGeometry(**kwargs)


def test_geometry_from_dict_round_trip():
    g = FiveBarGeometry(l0=0.09)
    assert FiveBarGeometry.from_dict({**g.as_dict(), 'unrelated': 1}) == g


workspace = st.tuples(st.floats(-0.03, 0.11), st.floats(0.05, 0.19))
configs = st.tuples(st.floats(DEG(60), DEG(170)), st.floats(DEG(10), DEG(120)))


@settings(max_examples=300, deadline=None)
@given(workspace)
def test_fk_of_ik_round_trips(p):
    res = KIN.solve_inverse(p)
    assume(res.ok)
    np.testing.assert_allclose(KIN.forward(res.motor_angles), p, rtol=0, atol=1e-12)


@settings(max_examples=300, deadline=None)
@given(configs)
def test_analytic_jacobian_matches_finite_differences(theta):
    res = KIN.solve_forward(theta)
    assume(res.ok and not res.singularity)
    jac = KIN.jacobian(theta)
    jfd = KIN.jacobian_fd(theta, eps=1e-6)
    assert np.linalg.norm(jac - jfd) <= 1e-6 * np.linalg.norm(jac)


@settings(max_examples=200, deadline=None)
@given(configs, st.tuples(st.floats(-5, 5), st.floats(-5, 5)),
       st.tuples(st.floats(-1, 1), st.floats(-1, 1)))
def test_joint_torque_obeys_virtual_work(theta, force, dtheta):
    res = KIN.solve_forward(theta)
    assume(res.ok and not res.singularity)
    tau = KIN.joint_torque(theta, force)
    # Virtual work: tau . dq equals F . dx for a small displacement dx = J dq.
    dq = 1e-7 * np.asarray(dtheta)
    dx = KIN.forward(np.asarray(theta) + dq) - KIN.forward(np.asarray(theta) - dq)
    work_joint = float(np.dot(tau, 2 * dq))
    work_cart = float(np.dot(force, dx))
    assert work_joint == pytest.approx(work_cart, rel=1e-5, abs=1e-14)


def test_inverse_past_half_turn_stays_inside_limits():
    # theta1 = 190 deg is inside the default limits [20, 200] deg: IK must return it, not -170.
    theta = np.radians([190.0, 60.0])
    res = KIN.solve_forward(theta)
    assert res.ok, res.reason
    back = KIN.solve_inverse(res.position)
    assert back.ok, back.reason
    np.testing.assert_allclose(back.motor_angles, theta, atol=1e-9)
