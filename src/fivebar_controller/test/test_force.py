"""Tests of the force core: τ = Jᵀ F, direction-preserving limits, singularities, bad input."""

import math

from fivebar_controller.force import (ForceController, FrictionModel, law_reason,
                                      singularity_scale)
from fivebar_dynamics.plant import FiveBarPlant, PlantParams
from fivebar_kinematics.geometry import FiveBarGeometry
from fivebar_kinematics.kinematics import FiveBarKinematics
from fivebar_kinematics.rig import HOME_ANGLES, TORQUE_LIMIT
from hypothesis import given, settings, strategies as st
import numpy as np
import pytest

KIN = FiveBarKinematics()
THRESHOLD = KIN.geometry.singularity_threshold


def _workspace_thetas(n=400, seed=1):
    """Return random reachable, non-singular configurations (rad)."""
    rng = np.random.default_rng(seed)
    pts = np.column_stack((rng.uniform(-0.1, 0.18, 20 * n), rng.uniform(0.01, 0.2, 20 * n)))
    out = []
    for p in pts:
        ik = KIN.solve_inverse(p)
        if ik.ok and min(KIN.singularity_measures(np.array(ik.motor_angles))) > THRESHOLD:
            out.append(ik.motor_angles)
        if len(out) == n:
            break
    return np.array(out)


THETAS = _workspace_thetas()
theta_index = st.integers(min_value=0, max_value=len(THETAS) - 1)
component = st.floats(min_value=-1e3, max_value=1e3, allow_nan=False)


def test_sample_kinematics_match_the_library():
    ctrl = ForceController(KIN)
    rng = np.random.default_rng(7)
    thetas = np.vstack((THETAS, rng.uniform((0.3, -0.3), (3.4, 2.7), (500, 2))))
    checked = 0
    for theta in thetas:
        sample, why = ctrl.sample(theta)
        e = KIN.forward(theta)
        if not np.all(np.isfinite(e)):
            assert sample is None and 'does not assemble' in why
            continue
        (x, y), jac, measures = sample.position, sample.jacobian, sample.measures
        np.testing.assert_allclose((x, y), e, atol=1e-12)
        np.testing.assert_allclose(np.reshape(jac, (2, 2)), KIN.jacobian(theta), rtol=1e-10,
                                   atol=1e-12)
        np.testing.assert_allclose(measures, KIN.singularity_measures(theta), atol=1e-12)
        checked += 1
    assert checked > 600


@settings(max_examples=200, deadline=None)
@given(theta_index, st.floats(-1.0, 1.0), st.floats(-1.0, 1.0))
def test_torque_is_jacobian_transpose_times_force(i, fx, fy):
    theta = THETAS[i]
    ctrl = ForceController(KIN, torque_limit=1e6)
    out = ctrl.torques(theta, (fx, fy))
    assert not out.refused
    np.testing.assert_allclose(out.torque, KIN.joint_torque(theta, np.array((fx, fy))),
                               rtol=1e-10, atol=1e-15)
    assert out.scale == 1.0
    np.testing.assert_allclose(out.force_applied, (fx, fy))


def test_torque_at_home_by_hand():
    # At 90°/90°: J = [[-0.04, -0.04], [-0.01414, 0.01414]]; F = (0, 1) N gives τ = Jᵀ F.
    out = ForceController(KIN).torques(HOME_ANGLES, (0.0, 1.0))
    np.testing.assert_allclose(out.torque, (-0.08 * math.sin(math.pi / 4) / 4,
                                            0.08 * math.sin(math.pi / 4) / 4), rtol=1e-4)


@settings(max_examples=300, deadline=None)
@given(theta_index, component, component, st.floats(-0.2, 0.2), st.floats(-0.2, 0.2))
def test_never_above_the_limit_and_direction_kept(i, fx, fy, b0, b1):
    theta = THETAS[i]
    ctrl = ForceController(KIN)
    for bias in (None, (b0, b1)):
        out = ctrl.torques(theta, (fx, fy), bias=bias)
        assert not out.refused
        assert np.all(np.abs(out.torque) <= TORQUE_LIMIT * (1 + 1e-12))
        assert 0.0 <= out.scale <= 1.0
        # The force part is the commanded force times one factor: parallel, same sense.
        np.testing.assert_allclose(out.force_applied, out.scale * np.array((fx, fy)))
        part = out.torque - out.bias
        np.testing.assert_allclose(part, out.scale * KIN.joint_torque(theta, np.array((fx, fy))),
                                   rtol=1e-9, atol=1e-15)
        if out.limit_scale < 1.0:
            # scaled by the largest factor that fits: some joint sits on its limit
            assert np.max(np.abs(out.torque)) == pytest.approx(TORQUE_LIMIT, rel=1e-9)
            assert out.saturated and 'torque limit' in out.reason


def test_large_force_is_scaled_not_clipped_per_joint():
    ctrl = ForceController(KIN)
    force = np.array((5.0, 1.0))
    out = ctrl.torques(HOME_ANGLES, force)
    raw = KIN.joint_torque(np.array(HOME_ANGLES), force)
    assert np.max(np.abs(raw)) > TORQUE_LIMIT  # the test means something
    assert out.limit_scale < 1.0
    cross = out.force_applied[0] * force[1] - out.force_applied[1] * force[0]
    assert abs(cross) < 1e-12 and np.dot(out.force_applied, force) > 0.0
    clipped = np.clip(raw, -TORQUE_LIMIT, TORQUE_LIMIT)  # what per-joint clipping would do
    assert not np.allclose(out.torque / np.linalg.norm(out.torque),
                           clipped / np.linalg.norm(clipped))


def test_per_joint_limit():
    ctrl = ForceController(KIN, torque_limit=(0.01, 0.05))
    out = ctrl.torques(HOME_ANGLES, (3.0, -2.0))
    assert abs(out.torque[0]) <= 0.01 + 1e-15 and abs(out.torque[1]) <= 0.05 + 1e-15


def _sweep_to_singularity(kind):
    """Return motor angles approaching a singular configuration, finely spaced."""
    if kind == 'stretched':
        # both chains stretch at the top of the workspace, x = l0/2, |OE| = l1 + l2
        g = KIN.geometry
        y_top = math.sqrt((g.l1 + g.l2) ** 2 - (g.l0 / 2) ** 2)
        ys = np.geomspace(0.01, 1e-12, 8000)
        ys = y_top - ys
        return KIN.inverse(np.column_stack((np.full_like(ys, g.l0 / 2), ys)))
    # distal links folded onto each other: the elbows A and B close in on one another at
    # (60°, 120°); the chains stay far from singular, ‖J‖ grows like 1/|AB|
    s = np.radians(np.geomspace(4.0, 1e-2, 8000))
    return np.column_stack((math.radians(60.0) - s, math.radians(120.0) + s))


@pytest.mark.parametrize('kind', ['stretched', 'collinear'])
def test_no_torque_spike_near_a_singularity(kind):
    thetas = _sweep_to_singularity(kind)
    measures = KIN.singularity_measures(thetas).min(axis=-1)
    assert measures[0] > THRESHOLD and measures[-1] < 0.1 * THRESHOLD  # it reaches the zone
    ctrl = ForceController(KIN)
    force = np.array((0.3, -0.4))
    torques = []
    for theta in thetas:
        out = ctrl.torques(theta, force)
        torques.append(out.torque)
        if out.singularity_scale < 1.0:
            assert out.singularity and 'singularity' in out.reason
    torques = np.array(torques)
    norms = np.linalg.norm(torques, axis=1)
    steps = np.abs(np.diff(norms))
    assert np.max(norms) <= math.sqrt(2) * TORQUE_LIMIT
    assert np.max(steps) < 0.01 * TORQUE_LIMIT, np.max(steps)
    assert norms[-1] == 0.0  # faded out at m ≤ threshold/2
    if kind == 'collinear':
        # without the fade the torque would blow up: the test is not vacuous
        raw = np.linalg.norm(KIN.joint_torque(thetas[-2], force))
        assert raw > 10.0 * TORQUE_LIMIT


def test_singularity_scale_law():
    assert singularity_scale(THRESHOLD, THRESHOLD) == 1.0
    assert singularity_scale(0.75 * THRESHOLD, THRESHOLD) == pytest.approx(0.5)
    assert singularity_scale(0.5 * THRESHOLD, THRESHOLD) == 0.0
    assert singularity_scale(0.0, THRESHOLD) == 0.0
    assert singularity_scale(math.nan, THRESHOLD) == 0.0


def test_refuse_policy():
    ctrl = ForceController(KIN, singularity_policy='refuse')
    thetas = _sweep_to_singularity('collinear')
    measures = KIN.singularity_measures(thetas).min(axis=-1)
    inside = thetas[np.argmax(measures < 0.8 * THRESHOLD)]
    out = ctrl.torques(inside, (0.3, -0.4))
    assert out.refused and np.all(out.torque == 0.0) and 'singularity' in out.reason
    outside = thetas[0]
    assert not ctrl.torques(outside, (0.3, -0.4)).refused
    with pytest.raises(ValueError):
        ForceController(KIN, singularity_policy='ignore')


@pytest.mark.parametrize('theta, force', [
    (HOME_ANGLES, (math.nan, 0.0)),
    (HOME_ANGLES, (0.0, math.inf)),
    (HOME_ANGLES, (-math.inf, 1.0)),
    ((math.nan, 1.0), (0.1, 0.1)),
    ((1.0, math.inf), (0.1, 0.1)),
    (HOME_ANGLES, (1.0, 2.0, 3.0)),
    (HOME_ANGLES, 'up'),
    ((1.0,), (0.1, 0.1)),
])
def test_bad_input_gives_zero_torque(theta, force):
    out = ForceController(KIN).torques(theta, force)
    assert out.refused
    assert np.all(out.torque == 0.0) and np.all(out.force_applied == 0.0)
    assert out.reason


def test_unassembled_configuration_gives_zero_torque():
    # short distal links: with the elbows spread at (180°, 0°) |AB| = 0.24 m > l2 + l3
    kin = FiveBarKinematics(FiveBarGeometry(l2=0.06, l3=0.06))
    out = ForceController(kin).torques((math.pi, 0.0), (0.1, 0.1))
    assert 'assemble' in out.reason
    assert out.refused
    assert np.all(out.torque == 0.0) and np.all(out.force_applied == 0.0)
    assert out.reason


def test_bad_bias_is_refused():
    out = ForceController(KIN).torques(HOME_ANGLES, (0.1, 0.1), bias=(math.nan, 0.0))
    assert out.refused and np.all(out.torque == 0.0)


def test_constructor_validation():
    for bad in (0.0, -1.0, math.nan, math.inf, (0.1, -0.1), 'x'):
        with pytest.raises(ValueError):
            ForceController(KIN, torque_limit=bad)
    ctrl = ForceController(KIN)
    with pytest.raises(ValueError):
        ctrl.torque_limit = -1.0
    assert ctrl.torque_limit == pytest.approx([TORQUE_LIMIT, TORQUE_LIMIT])


class _Model:
    """A compensation source like the plant: gravity_torque(q), friction_torque(qd)."""

    def gravity_torque(self, q):
        return np.array((0.01 * math.cos(q[0]), 0.02 * math.cos(q[1])))

    def friction_torque(self, qd):
        return 0.001 * np.asarray(qd)


def test_feedforward_from_an_object_and_gains():
    ctrl = ForceController(KIN, compensation=_Model())
    q, qd = np.array((0.3, 1.2)), np.array((2.0, -1.0))
    np.testing.assert_allclose(ctrl.feedforward(q, qd),
                               _Model().gravity_torque(q) + _Model().friction_torque(qd))
    np.testing.assert_allclose(ctrl.feedforward(q), _Model().gravity_torque(q))
    ctrl.set_compensation(_Model(), gravity_gain=0.0, friction_gain=0.5)
    np.testing.assert_allclose(ctrl.feedforward(q, qd), 0.5 * _Model().friction_torque(qd))
    with pytest.raises(ValueError):
        ctrl.set_compensation(_Model(), friction_gain=-1.0)
    with pytest.raises(ValueError):
        ctrl.set_compensation(gravity=42)
    assert np.all(ForceController(KIN).feedforward(q, qd) == 0.0)


def test_feedforward_is_clamped_and_survives_a_broken_model():
    class Broken:
        def gravity_torque(self, q):
            raise RuntimeError('model failure')

        def friction_torque(self, qd):
            return (math.nan, 0.0)

    ctrl = ForceController(KIN, compensation=Broken())
    assert np.all(ctrl.feedforward(HOME_ANGLES, (1.0, 1.0)) == 0.0)
    ctrl.set_compensation(gravity=lambda q: (1.0, -1.0))
    np.testing.assert_allclose(ctrl.feedforward(HOME_ANGLES), (TORQUE_LIMIT, -TORQUE_LIMIT))


def test_feedforward_bias_leaves_room_for_the_force():
    ctrl = ForceController(KIN)
    bias = (0.09, -0.09)
    out = ctrl.torques(HOME_ANGLES, (0.0, -5.0), bias=bias)
    assert np.all(np.abs(out.torque) <= TORQUE_LIMIT * (1 + 1e-12))
    np.testing.assert_allclose(out.bias, bias)
    assert 0.0 < out.limit_scale < 1.0


def test_friction_model_cancels_the_plant_friction_sign():
    model = FrictionModel(viscous=5e-4, coulomb=3e-3, smoothing_velocity=0.01)
    tau = model.friction_torque((1.0, -1.0))
    np.testing.assert_allclose(tau, (5e-4 + 3e-3 * math.tanh(100.0),
                                     -5e-4 - 3e-3 * math.tanh(100.0)))
    assert np.all(model.friction_torque((0.0, 0.0)) == 0.0)

    class Params:
        viscous_friction = (1e-4, 2e-4)
        coulomb_friction = (0.0, 1e-3)

    m = FrictionModel.from_params(Params())
    np.testing.assert_allclose(m.viscous, (1e-4, 2e-4))
    with pytest.raises(ValueError):
        FrictionModel(viscous=-1.0)
    with pytest.raises(ValueError):
        FrictionModel(smoothing_velocity=0.0)


def test_plant_gravity_compensation_holds_the_plant():
    params = PlantParams(gravity_direction=(0.0, -1.0), coulomb_friction=(0.0, 0.0),
                         static_friction=(0.0, 0.0))
    plant = FiveBarPlant(params)
    q0 = np.radians((120.0, 60.0))
    plant.reset(q0)
    ctrl = ForceController(KIN, compensation=plant)
    for _ in range(100):
        st_ = plant.state
        out = ctrl.torques(st_.q, (0.0, 0.0), bias=ctrl.feedforward(st_.q, st_.qd))
        plant.set_torque(out.torque)
        plant.advance(0.005)
    assert np.max(np.abs(plant.state.q - q0)) < 1e-3
    plant.reset(q0)
    plant.advance(0.5)  # without compensation it falls
    assert np.max(np.abs(plant.state.q - q0)) > 1e-2


class _FastModel(_Model):
    """The same source with the plain-float methods of the control loop's path."""

    def gravity_torque_xy(self, q1, q2):
        g = self.gravity_torque((q1, q2))
        return float(g[0]), float(g[1])

    def friction_torque_xy(self, w1, w2):
        return 0.001 * w1, 0.001 * w2


def test_feedforward_xy_is_feedforward_with_or_without_float_methods():
    rng = np.random.default_rng(8)
    for model in (_Model(), _FastModel(), FrictionModel(0.002, 0.003, 0.05)):
        ctrl = ForceController(KIN, compensation=model, friction_gain=0.7)
        for q, qd in zip(rng.uniform(0.3, 2.8, (500, 2)), rng.normal(0.0, 3.0, (500, 2))):
            b = ctrl.feedforward(q, qd)
            assert ctrl.feedforward_xy(*q.tolist(), *qd.tolist()) == tuple(b.tolist())
            assert ctrl.feedforward_xy(*q.tolist()) == tuple(ctrl.feedforward(q).tolist())
        assert ctrl.feedforward_xy(None, None, 1.0, 1.0) == tuple(
            ctrl.feedforward([math.nan, 0.0], [1.0, 1.0]).tolist())

    class Broken(_FastModel):
        def friction_torque_xy(self, w1, w2):
            raise RuntimeError('model broke')

        def gravity_torque_xy(self, q1, q2):
            return math.nan, 0.0
    ctrl = ForceController(KIN, compensation=Broken())
    assert ctrl.feedforward_xy(1.0, 1.0, 1.0, 1.0) == (0.0, 0.0)


def test_friction_torque_xy_is_friction_torque():
    model = FrictionModel((0.001, 0.002), (0.003, 0.001), 0.02)
    qd = np.random.default_rng(9).normal(0.0, 0.1, (1000, 2))
    batch = model.friction_torque(qd)  # numpy's tanh on the batch: within an ulp
    for w, row in zip(qd, batch):
        single = model.friction_torque(w)
        assert tuple(single.tolist()) == model.friction_torque_xy(*w.tolist())
        np.testing.assert_allclose(single, row, rtol=1e-15, atol=1e-18)


def test_law_is_what_torques_reports():
    ctrl = ForceController(KIN)
    rng = np.random.default_rng(10)
    near = limited = 0
    thetas = np.vstack((THETAS, _sweep_to_singularity('collinear')[::40]))
    for theta in thetas:
        sample, _ = ctrl.sample(theta)
        f = rng.normal(0.0, 3.0, 2)
        b = rng.uniform(-0.05, 0.05, 2)
        out = ctrl.torques(theta, f, bias=b, sample=sample)
        tau0, tau1, s, s_sing, s_lim, is_near, refused = ctrl.law(
            sample.jacobian, sample.measures, *f.tolist(), *b.tolist())
        assert (tau0, tau1) == tuple(out.torque.tolist()) and not refused
        assert (s, s_sing, s_lim) == (out.scale, out.singularity_scale, out.limit_scale)
        assert law_reason(KIN, sample.theta, s_sing, s_lim, is_near, refused) == (
            out.reason, out.singularity)
        near += is_near
        limited += s_lim < 1.0
    assert near > 20 and limited > 20
    ctrl.singularity_policy = 'refuse'
    sample, _ = ctrl.sample(_sweep_to_singularity('collinear')[-1])
    assert ctrl.law(sample.jacobian, sample.measures, 1.0, 1.0)[5:] == (True, True)
