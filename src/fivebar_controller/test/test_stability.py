"""Tests of the passivity bound, the reflected device damping and the wall experiment."""

import math

from fivebar_controller.stability import (check_wall, device_damping,
                                          find_max_stable_stiffness, linear_stability_limit,
                                          max_passive_stiffness, passivity_bound,
                                          required_damping, run_wall_contact,
                                          suggest_wall_stiffness,
                                          velocity_filter_alpha, wall_device_damping,
                                          WallExperiment)
from fivebar_dynamics.plant import FiveBarPlant
from fivebar_kinematics.kinematics import FiveBarKinematics
import numpy as np
import pytest

KIN = FiveBarKinematics()
JOINT_DAMPING = FiveBarPlant().params.viscous_friction


def test_passivity_bound_formula():
    # b > K·T/2 + |B|: K = 100 N/m, T = 5 ms, B = 0.2 N·s/m → needs b > 0.25 + 0.2
    bound = passivity_bound(100.0, 0.005, physical_damping=1.0, virtual_damping=0.2)
    assert bound.required_damping == pytest.approx(0.45)
    assert bound.margin == pytest.approx(0.55)
    assert bound.passive
    assert bound.max_stiffness == pytest.approx(2.0 * (1.0 - 0.2) / 0.005)  # 320 N/m
    assert bound.max_virtual_damping == pytest.approx(0.75)
    assert not passivity_bound(400.0, 0.005, 1.0, 0.2).passive
    # the virtual damper enters with its magnitude
    assert passivity_bound(100.0, 0.005, 1.0, -0.2).required_damping == pytest.approx(0.45)
    assert max_passive_stiffness(0.001, 0.05) == pytest.approx(100.0)
    assert max_passive_stiffness(0.001, 0.05, 0.05) == 0.0
    assert max_passive_stiffness(0.001, 0.05, 0.1) == 0.0
    assert passivity_bound(0.0, 0.001).passive is False  # b = 0: nothing is passive
    for bad in ((-1.0, 0.001), (1.0, 0.0), (math.nan, 0.001), (1.0, math.inf)):
        with pytest.raises(ValueError):
            passivity_bound(*bad)


def test_check_wall():
    ok, reason = check_wall(10.0, 0.01, 200.0, device_damping=0.05)
    assert ok and reason == ''  # 10·0.005/2 + 0.01 = 0.035 < 0.05
    ok, reason = check_wall(100.0, 0.01, 200.0, device_damping=0.05)
    assert not ok and 'largest passive stiffness is 16' in reason
    ok, reason = check_wall(100.0, 0.01, 1000.0, device_damping=0.05)
    assert not ok  # 0.05 + 0.01 > 0.05
    ok, reason = check_wall(60.0, 0.01, 1000.0, device_damping=0.05)
    assert ok  # 0.03 + 0.01 < 0.05: a stiffer wall is passive at a higher rate
    ok, reason = check_wall(1.0, 0.06, 1000.0, device_damping=0.05)
    assert not ok and 'no stiffness is passive' in reason
    for bad in ((math.nan, 0.0, 200.0, 0.05), (10.0, -1.0, 200.0, 0.05),
                (10.0, 0.0, 0.0, 0.05), (10.0, 0.0, 200.0, math.inf), ('x', 0.0, 200.0, 1.0)):
        ok, reason = check_wall(*bad)
        assert not ok and reason


def test_generalised_condition_reduces_to_colgate_and_prices_a_delay():
    t = 0.005
    # the numeric supremum agrees with the closed form when the filter is (almost) absent
    for k, bv in ((100.0, 0.0), (100.0, 0.2), (0.0, 0.3), (2000.0, 0.05)):
        assert required_damping(k, bv, t, 0, 1.0 - 1e-9) == pytest.approx(0.5 * k * t + bv,
                                                                          rel=1e-4)
    # one period of delay: Re{(1 − z⁻¹)z⁻¹}/(1 − cos) = 1 + 2cos θ, largest (3) at θ → 0
    assert required_damping(100.0, 0.0, t, delay_samples=1) == pytest.approx(1.5 * 100.0 * t,
                                                                             rel=1e-4)
    b = 0.05
    k1 = max_passive_stiffness(t, b, 0.0, delay_samples=1)
    assert k1 == pytest.approx(max_passive_stiffness(t, b) / 3.0, rel=1e-3)
    assert passivity_bound(0.99 * k1, t, b, 0.0, delay_samples=1).passive
    assert not passivity_bound(1.01 * k1, t, b, 0.0, delay_samples=1).passive
    alpha = velocity_filter_alpha(20.0, 200.0)
    assert alpha == pytest.approx(1.0 - math.exp(-2.0 * math.pi * 20.0 / 200.0))
    ok, reason = check_wall(50.0, 0.0, 200.0, b, delay_samples=1, velocity_alpha=alpha)
    assert not ok and 'delay' in reason
    with pytest.raises(ValueError):
        required_damping(1.0, 0.0, t, velocity_alpha=1.5)
    with pytest.raises(ValueError):
        required_damping(1.0, 0.0, t, delay_samples=-1)


@pytest.mark.parametrize('rate, delay', [(200.0, 0), (1000.0, 0), (200.0, 1), (1000.0, 1)])
def test_suggested_default_sits_inside_the_bound(rate, delay):
    b, _ = wall_device_damping(KIN, JOINT_DAMPING, (0.0, 1.0), 0.12)
    alpha = velocity_filter_alpha(20.0, rate) if delay else 1.0
    k = suggest_wall_stiffness(rate, b, 0.01, 0.5, delay, alpha)
    assert k > 0.0
    assert check_wall(k, 0.01, rate, b, delay, alpha) == (True, '')
    assert not check_wall(2.5 * k, 0.01, rate, b, delay, alpha)[0]
    with pytest.raises(ValueError):
        suggest_wall_stiffness(rate, b, safety=1.5)


def _explicit_cartesian_damping(theta, bq):
    jac = KIN.jacobian(theta)
    jinv = np.linalg.inv(jac)
    return jinv.T @ np.diag(bq) @ jinv


@pytest.mark.parametrize('point', [(0.04, 0.12), (0.0, 0.1), (0.07, 0.07), (0.04, 0.19)])
def test_reflected_damping_along_a_direction(point):
    ik = KIN.solve_inverse(point)
    assert ik.ok, ik.reason
    theta = np.array(ik.motor_angles)
    bq = (5e-4, 8e-4)
    dmat = _explicit_cartesian_damping(theta, bq)
    for phi in np.linspace(0.0, math.pi, 7):
        n = np.array((math.cos(phi), math.sin(phi)))
        b_n = float(device_damping(KIN, theta, bq, n))
        assert b_n == pytest.approx(1.0 / (n @ np.linalg.inv(dmat) @ n), rel=1e-9)
        # Colgate's matrix condition D − c·n·nᵀ ⪰ 0 holds exactly for c ≤ b_n
        assert np.linalg.eigvalsh(dmat - 0.999 * b_n * np.outer(n, n)).min() > 0.0
        assert np.linalg.eigvalsh(dmat - 1.001 * b_n * np.outer(n, n)).min() < 0.0
    worst = float(device_damping(KIN, theta, bq))
    assert worst == pytest.approx(np.linalg.eigvalsh(dmat).min(), rel=1e-9)


def test_reflected_damping_vectorised_and_worst_on_a_wall():
    points = ((0.0, 0.12), (0.04, 0.12), (0.08, 0.12))
    thetas = np.array([KIN.solve_inverse(p).motor_angles for p in points])
    values = device_damping(KIN, thetas, JOINT_DAMPING, (0.0, 1.0))
    assert values.shape == (3,)
    b_min, theta_at = wall_device_damping(KIN, JOINT_DAMPING, (0.0, 1.0), 0.12)
    assert 0.0 < b_min <= values.min() + 1e-12
    assert float(device_damping(KIN, theta_at, JOINT_DAMPING, (0.0, 1.0))) == pytest.approx(b_min)
    # a wall above the workspace can never be touched
    assert wall_device_damping(KIN, JOINT_DAMPING, (0.0, 1.0), 0.5) == (math.inf, None)


def _simulate_linear(mass, b, k, bv, t, periods=3000, substeps=50):
    """Integrate m·ẍ + b·ẋ = u with fine Euler steps, u sampled and held every t."""
    x, v, x_prev = 1e-3, 0.0, 1e-3
    h = t / substeps
    peak_late = 0.0
    for i in range(periods):
        u = -k * x - bv * (x - x_prev) / t
        x_prev = x
        for _ in range(substeps):
            v += h * (u - b * v) / mass
            x += h * v
        if i > periods - 300:
            peak_late = max(peak_late, abs(x))
    return peak_late


def test_linear_stability_limit_against_simulation():
    mass, b, t = 0.045, 0.05, 0.005
    # no virtual damping: stability and passivity limits coincide (K_max ≈ 2b/T)
    limit = linear_stability_limit(mass, b, 0.0, t)
    assert limit == pytest.approx(max_passive_stiffness(t, b), rel=0.02)
    with_damper = linear_stability_limit(mass, b, 0.1, t)
    assert with_damper > limit  # the virtual damper helps stability (not passivity)
    assert _simulate_linear(mass, b, 0.7 * with_damper, 0.1, t) < 1e-4
    assert _simulate_linear(mass, b, 1.3 * with_damper, 0.1, t) > 1e-3
    assert linear_stability_limit(mass, 0.0, 0.0, t) == 0.0
    assert linear_stability_limit(mass, b, 0.0, t, delay_samples=1) < limit


def test_wall_contact_inside_the_bound_is_stable_and_far_outside_is_not():
    rate = 200.0
    b_wall, _ = wall_device_damping(KIN, JOINT_DAMPING, (0.0, 1.0), 0.12)
    k_passive = max_passive_stiffness(1.0 / rate, b_wall)
    assert 5.0 < k_passive < 100.0  # the literal bound is small on this device
    inside = run_wall_contact(FiveBarPlant(), rate, 0.5 * k_passive, 0.0)
    assert inside.stable, inside.reason
    assert inside.last_amplitude <= 1e-5
    far = run_wall_contact(FiveBarPlant(), rate, 150.0 * k_passive, 0.0)
    assert not far.stable
    assert far.last_amplitude > 10.0 * far.expected_penetration
    # a wall 2.5× past the 200 Hz bound is inside the 1 kHz one (5× higher) and stable there
    assert run_wall_contact(FiveBarPlant(), 1000.0, 2.5 * k_passive, 0.0).stable


def test_wall_contact_static_penetration_is_force_over_stiffness():
    exp = WallExperiment(push_force=0.5, duration=1.5)
    result = run_wall_contact(FiveBarPlant(), 1000.0, 200.0, 0.02, exp)
    assert result.stable, result.reason
    # dry friction lets the device stop a little short or long of F/K
    assert result.steady_penetration == pytest.approx(0.5 / 200.0, rel=0.1)


def test_find_max_stable_stiffness_brackets_the_limit():
    exp = WallExperiment(duration=1.5)
    search = find_max_stable_stiffness(FiveBarPlant, 200.0, 0.0, exp, k_min=20.0,
                                       scan_factor=3.0, rel_tol=0.3)
    assert 0.0 < search.max_stable < search.min_unstable < math.inf
    assert search.min_unstable / search.max_stable <= 1.3
    tried = dict((k, ok) for k, ok, _ in search.runs)
    assert tried[search.max_stable] and not tried[search.min_unstable]
    assert search.last_unstable is not None and not search.last_unstable.stable
    b_wall, _ = wall_device_damping(KIN, JOINT_DAMPING, (0.0, 1.0), 0.12)
    # the measured limit lies above the (conservative) passivity bound
    assert search.max_stable > max_passive_stiffness(1.0 / 200.0, b_wall)


def test_bad_experiment_settings():
    with pytest.raises(ValueError):
        run_wall_contact(FiveBarPlant(), 0.0, 10.0, 0.0)
    with pytest.raises(ValueError):
        run_wall_contact(FiveBarPlant(), 200.0, -1.0, 0.0)
    with pytest.raises(ValueError):
        run_wall_contact(FiveBarPlant(), 200.0, 10.0, 0.0, WallExperiment(velocity='magic'))
    with pytest.raises(ValueError):
        run_wall_contact(FiveBarPlant(), 200.0, 10.0, 0.0,
                         WallExperiment(contact_point=(0.5, 0.5)))
