"""Tests of the five-bar plant: model against independent computations, physics, gain study."""

import math

from fivebar_dynamics.plant import FiveBarPlant, PlantError, PlantParams
from fivebar_kinematics import rig
from fivebar_kinematics.geometry import FiveBarGeometry
from fivebar_kinematics.kinematics import CHAIN_FIELDS, FiveBarKinematics
import numpy as np
import pytest

FRICTIONLESS = dict(viscous_friction=0.0, coulomb_friction=0.0, static_friction=0.0)
POSTURES = [(math.pi / 2, math.pi / 2), (math.radians(155.86), math.radians(24.14)),
            (1.2, 0.3), (2.5, 1.0), (1.9, 1.7), (0.8, 0.9)]


# --------------------------------------------------------------------------- independent model

def _bodies(plant, q):
    """Return the COM of links 1..4 and E, and the absolute angles of links 1..4."""
    kin = plant.kinematics
    q = np.asarray(q, dtype=float)
    e = kin.forward(q)
    a, b = kin.elbows(q)
    psi2, psi3 = kin.distal_angles(q)
    c = plant.params.link_com
    g = plant.geometry

    def u(t):
        return np.array((math.cos(t), math.sin(t)))

    points = [c[0] * u(q[0]), a + c[1] * u(psi2), b + c[2] * u(psi3),
              np.array((g.l0, 0.0)) + c[3] * u(q[1]), e]
    return points, [q[0], psi2, psi3, q[1]]


def _mass_matrix_brute(plant, q, eps=1e-6):
    """M = Σ m Jcᵀ Jc + I Jωᵀ Jω with Jacobians by central differences of the library's FK."""
    q = np.asarray(q, dtype=float)
    jp, jw = [], []
    for j in range(2):
        dq = np.zeros(2)
        dq[j] = eps
        pp, ap = _bodies(plant, q + dq)
        pm, am = _bodies(plant, q - dq)
        jp.append([(x - y) / (2 * eps) for x, y in zip(pp, pm)])
        jw.append([(x - y) / (2 * eps) for x, y in zip(ap, am)])
    prm = plant.params
    masses = list(prm.link_mass) + [prm.end_effector_mass]
    m = np.zeros((2, 2))
    for i, mass in enumerate(masses):
        jc = np.stack((jp[0][i], jp[1][i]), axis=1)
        m += mass * jc.T @ jc
    for i, inertia in enumerate(prm.link_inertia):
        jo = np.array((jw[0][i], jw[1][i]))
        m += inertia * np.outer(jo, jo)
    m[0, 0] += prm.rotor_inertia[0]
    m[1, 1] += prm.rotor_inertia[1]
    return m


def _christoffel(plant, q, qd, eps=1e-6):
    """C(q, q̇) q̇ from Christoffel symbols of central differences of M."""
    q = np.asarray(q, dtype=float)
    dm = []
    for k in range(2):
        dq = np.zeros(2)
        dq[k] = eps
        dm.append((plant.mass_matrix(q + dq) - plant.mass_matrix(q - dq)) / (2 * eps))
    out = np.zeros(2)
    for i in range(2):
        for j in range(2):
            for k in range(2):
                out[i] += 0.5 * (dm[k][i, j] + dm[j][i, k] - dm[i][j, k]) * qd[j] * qd[k]
    return out


@pytest.mark.parametrize('q', POSTURES)
def test_mass_matrix_matches_bodies_moved_by_the_kinematics_library(q):
    plant = FiveBarPlant()
    m = plant.mass_matrix(q)
    expected = _mass_matrix_brute(plant, q)
    assert np.allclose(m, expected, rtol=1e-7, atol=1e-12)
    assert np.all(np.linalg.eigvalsh(m) > 0.0)


@pytest.mark.parametrize('q', POSTURES)
def test_coriolis_matches_christoffel_symbols(q):
    plant = FiveBarPlant()
    rng = np.random.default_rng(abs(hash(q)) % 1000)
    for _ in range(3):
        qd = rng.normal(scale=2.0, size=2)
        assert np.allclose(plant.coriolis(q, qd), _christoffel(plant, q, qd),
                           rtol=1e-6, atol=1e-10)
    assert np.array_equal(plant.coriolis(q, (0.0, 0.0)), np.zeros(2))


@pytest.mark.parametrize('q', POSTURES)
def test_gravity_torque_is_the_gradient_of_the_potential(q):
    plant = FiveBarPlant(PlantParams(gravity_direction=(0.3, -1.0)))
    eps = 1e-6
    grad = [(plant.potential_energy(np.add(q, dq)) - plant.potential_energy(np.subtract(q, dq)))
            / (2 * eps) for dq in ((eps, 0.0), (0.0, eps))]
    assert np.allclose(plant.gravity_torque(q), grad, rtol=1e-6, atol=1e-10)
    assert np.abs(plant.gravity_torque(q)).max() > 1e-3
    assert np.array_equal(FiveBarPlant().gravity_torque(q), np.zeros(2))


@pytest.mark.parametrize('q', POSTURES)
def test_external_force_gives_the_same_acceleration_as_the_joint_torque(q):
    plant = FiveBarPlant()
    force = np.array((0.8, -1.3))
    tau = plant.kinematics.joint_torque(np.array(q), force)
    acc_force = plant.acceleration(q, (0.0, 0.0), force=force)
    acc_tau = plant.acceleration(q, (0.0, 0.0), torque=tau)
    assert np.allclose(acc_force, acc_tau, rtol=1e-10, atol=1e-9)
    assert np.abs(acc_force).max() > 1.0
    # and through the integrator, friction included: one substep from rest
    a = FiveBarPlant()
    b = FiveBarPlant()
    a.reset(q)
    b.reset(q)
    a.set_external_force(*force)
    b.set_torque(tau)
    a.step(1)
    b.step(1)
    assert np.allclose(a.state.qd, b.state.qd, rtol=1e-10, atol=1e-12)
    assert np.abs(a.state.qd).max() > 0.0


def test_the_dynamics_take_their_kinematics_from_the_library_chain():
    # one home: the hot loop calls plant.chain, the library's make_chain with the plant's floor
    plant = FiveBarPlant()
    for dyn in (plant._dyn, plant._dyn_bare, plant._dyn_gravity):
        cells = dict(zip(dyn.__code__.co_freevars, dyn.__closure__))
        assert cells['chain'].cell_contents is plant.chain
    assert plant.chain.__code__ is plant.kinematics.chain.__code__


@pytest.mark.parametrize('geometry', [FiveBarGeometry(),
                                      FiveBarGeometry(l0=0.1, l1=0.07, l2=0.13, l3=0.11,
                                                      l4=0.09)])
def test_plant_chain_agrees_with_the_scalar_home_and_the_array_layer(geometry):
    plant = FiveBarPlant(geometry=geometry)
    kin = FiveBarKinematics(geometry)
    floor = plant.params.min_distal_sine
    rng = np.random.default_rng(17)
    thetas = rng.uniform((0.0, -1.0), (math.pi + 0.5, math.pi), (2000, 2))
    # and postures where the distal links are nearly collinear (|D| below the plant's floor)
    many = rng.uniform((-math.pi, -math.pi), (2 * math.pi, 2 * math.pi), (200000, 2))
    near = many[np.abs(kin.chain_arrays(many)['sin_d']) < floor][:100]
    assert len(near) >= 20
    thetas = np.concatenate((thetas, near))
    arrays = kin.chain_arrays(thetas)
    guard = CHAIN_FIELDS.index('sin_d_guarded')
    below = 0
    for i, (t1, t2) in enumerate(thetas):
        mine = plant.chain(t1, t2)
        assert len(mine) == len(CHAIN_FIELDS) and all(math.isfinite(v) for v in mine)
        home = kin.chain(t1, t2)
        if home is None:  # not assembled: the plant continues, the array layer says NaN
            assert np.isnan(arrays['x'][i])
            continue
        assert mine[:guard] == home[:guard]  # positions and angles: the same function
        sin_d = home[CHAIN_FIELDS.index('sin_d')]
        scale = 1.0
        if abs(sin_d) < floor:  # the plant's guard: ±floor instead of D in the ratios
            below += 1
            scale = abs(sin_d) / floor
            assert mine[guard] == math.copysign(floor, sin_d)
        for name, value in zip(CHAIN_FIELDS, mine):
            expected = arrays[name][i]
            if name in ('dpsi2_dt1', 'dpsi2_dt2', 'dpsi3_dt1', 'dpsi3_dt2'):
                expected = expected * scale
            elif name == 'sin_d_guarded' and scale != 1.0:
                continue
            elif name.startswith('j') and scale != 1.0:
                continue  # below
            assert abs(value - expected) <= 1e-12 * max(1.0, abs(expected)), (name, i)
        if scale != 1.0:  # J = [l1 n(θ1) + l2 ∂ψ2/∂θ1 n(ψ2), l2 ∂ψ2/∂θ2 n(ψ2)], guarded ratios
            v = dict(zip(CHAIN_FIELDS, mine))
            l1, l2 = geometry.l1, geometry.l2
            n1 = np.array((-v['s1'], v['c1']))
            n2 = np.array((-v['u2y'], v['u2x']))
            jac = np.column_stack((l1 * n1 + l2 * v['dpsi2_dt1'] * n2, l2 * v['dpsi2_dt2'] * n2))
            np.testing.assert_allclose((v['j00'], v['j01'], v['j10'], v['j11']), jac.reshape(4),
                                       rtol=1e-12, atol=1e-12)
    assert below >= 20  # the guard was exercised
    # and the plant's accessors are the library's array functions
    q = thetas[0]
    np.testing.assert_array_equal(plant.jacobian(q), kin.jacobian(q))
    np.testing.assert_array_equal(plant.end_effector(q), kin.forward(q))


def test_end_effector_and_jacobian_come_from_the_kinematics_library():
    plant = FiveBarPlant()
    assert plant.end_effector() == pytest.approx(rig.THESIS_HOME_POINT, abs=1e-4)
    q = np.radians((155.86, 24.14))
    plant.reset(q, (0.2, -0.1))
    assert plant.end_effector() == pytest.approx(rig.THESIS_STEP_TARGET, abs=1e-4)
    assert np.allclose(plant.end_effector_velocity(),
                       plant.kinematics.cartesian_velocity(q, (0.2, -0.1)))


# --------------------------------------------------------------------------- physics

def test_energy_drift_without_friction_and_input_is_below_0_1_percent():
    plant = FiveBarPlant(PlantParams(**FRICTIONLESS))
    plant.reset(rig.HOME_ANGLES, (0.6, -0.4))
    e0 = plant.energy()
    energies = []
    for _ in range(200):
        plant.advance(0.01)
        energies.append(plant.energy())
    assert plant.t == pytest.approx(2.0)
    # it really moved through a range of postures (M changes along the way)
    assert abs(plant.state.q[0] - rig.HOME_ANGLES[0]) > 0.5
    assert np.abs(np.array(energies) - e0).max() / e0 < 1e-3


def _gravity_swing(substep_hz):
    """Swing under gravity (towards +y: the end-effector hangs), frictionless, for 2 s."""
    plant = FiveBarPlant(PlantParams(**FRICTIONLESS, gravity_direction=(0.0, 1.0),
                                     substep_hz=substep_hz))
    plant.reset(rig.HOME_ANGLES, (0.3, 0.3))
    e0 = plant.energy()
    deviation, kinetic = [], []
    for _ in range(200):
        plant.advance(0.01)
        deviation.append(plant.energy() - e0)
        kinetic.append(plant.kinetic_energy())
        assert plant.kinematics.within_limits(plant.state.q)
        a, b = plant.kinematics.elbows(plant.state.q)
        assert np.hypot(*(b - a)) > plant.params.elbow_clearance  # no stop, no guard touched
    exchanged = max(kinetic)  # kinetic energy is traded with potential energy along the swing
    assert min(kinetic) < 0.1 * exchanged
    return np.abs(deviation).max() / exchanged, abs(deviation[-1]) / exchanged


def test_energy_with_gravity_is_conserved_to_first_order_in_the_substep():
    # semi-implicit Euler: the energy error is O(dt) and bounded, it does not grow; a model
    # error (gravity force inconsistent with the potential, wrong Coriolis) would not vanish
    # with the substep
    wobble, drift = _gravity_swing(PlantParams().substep_hz)
    wobble_fine, drift_fine = _gravity_swing(4.0 * PlantParams().substep_hz)
    assert wobble < 1e-2 and drift < 5e-3
    assert wobble_fine < 0.3 * wobble and drift_fine < 0.3 * drift + 1e-5


def test_hold_torque_keeps_the_mechanism_still_under_gravity():
    plant = FiveBarPlant(PlantParams(**FRICTIONLESS, gravity_direction=(0.0, -1.0)))
    for q in ((1.9, 1.0), (math.pi / 2, math.pi / 2)):
        plant.reset(q)
        hold = plant.gravity_torque()
        assert np.abs(hold).max() > 1e-3
        plant.set_torque(hold)
        plant.advance(1.0)
        assert np.abs(plant.state.q - q).max() < 1e-6
        # without the hold torque it falls
        plant.reset(q)
        plant.advance(0.2)
        assert np.abs(plant.state.q - q).max() > 1e-2


@pytest.mark.parametrize('joint, sign', [(0, 1), (0, -1), (1, 1), (1, -1)])
def test_hard_stops_hold_against_full_torque(joint, sign):
    plant = FiveBarPlant()
    limits = plant.geometry.joint_limits[joint]
    torque = np.zeros(2)
    torque[joint] = sign * rig.TORQUE_LIMIT
    # the other motor holds its joint near home with a stiff PD so the mechanism stays assembled
    other = 1 - joint
    worst = 0.0
    for _ in range(400):
        q, qd = plant.state.q, plant.state.qd
        torque[other] = float(np.clip(0.5 * (rig.HOME_ANGLES[other] - q[other])
                                      - 0.02 * qd[other], -rig.TORQUE_LIMIT, rig.TORQUE_LIMIT))
        plant.set_torque(torque)
        plant.advance(0.005)
        q = plant.state.q[joint]
        worst = max(worst, (q - limits[1]) if sign > 0 else (limits[0] - q))
    assert worst > 0.0, 'the joint never reached its stop'
    assert worst < math.radians(2.0)  # peak penetration on impact at full speed
    final = plant.state.q[joint]
    # held pressed into the stop: static penetration τ / stiffness, a fraction of a degree
    static = rig.TORQUE_LIMIT / plant.params.stop_stiffness
    assert abs(final - (limits[1] if sign > 0 else limits[0])) < 2.0 * static + 1e-3


def test_constant_torque_on_joint_1_moves_theta1_positive():
    plant = FiveBarPlant()
    plant.set_torque((0.02, 0.0))
    assert plant.acceleration(torque=(0.02, 0.0))[0] > 0.0
    plant.advance(0.02)
    assert plant.state.q[0] > rig.HOME_ANGLES[0] + 1e-4
    assert plant.state.qd[0] > 0.0
    plant.reset()
    plant.set_torque((0.0, -0.02))
    plant.advance(0.02)
    assert plant.state.q[1] < rig.HOME_ANGLES[1] - 1e-4


def test_stiction_holds_below_breakaway_without_chattering():
    params = PlantParams()
    plant = FiveBarPlant(params)
    below = 0.9 * params.static_friction[0]
    plant.set_torque((below, -below))
    plant.advance(1.0)
    assert np.array_equal(plant.state.q, np.array(rig.HOME_ANGLES))
    assert np.array_equal(plant.state.qd, np.zeros(2))
    above = 1.2 * params.static_friction[0]
    plant.set_torque((above, 0.0))
    plant.advance(0.1)
    assert plant.state.q[0] > rig.HOME_ANGLES[0] + 1e-4
    # a coasting joint comes to rest and stays exactly at rest (no chatter around zero)
    plant.reset(rig.HOME_ANGLES, (2.0, -2.0))
    plant.advance(1.0)
    q_rest = plant.state.q
    assert np.array_equal(plant.state.qd, np.zeros(2))
    plant.advance(1.0)
    assert np.array_equal(plant.state.q, q_rest)


def test_advance_integrates_whole_substeps_carrying_the_remainder():
    a = FiveBarPlant(PlantParams(substep_hz=4000.0))
    b = FiveBarPlant(PlantParams(substep_hz=4000.0))
    for p in (a, b):
        p.reset(rig.HOME_ANGLES, (0.3, 0.1))
        p.set_torque((0.01, -0.005))
    assert a.advance(1e-4) == 0  # shorter than one substep: carried
    assert a.t == 0.0
    steps = sum(a.advance(1e-4) for _ in range(24))
    assert steps + 0 == 10 and a.t == pytest.approx(10 / 4000.0)
    total = sum(a.advance(0.005) for _ in range(199))
    b.advance(2.5e-3 + 199 * 0.005)
    assert total == 199 * 20
    assert a.t == b.t
    assert np.array_equal(a.state.q, b.state.q)
    with pytest.raises(ValueError):
        a.advance(-1.0)
    with pytest.raises(ValueError):
        a.advance(math.nan)


def test_same_seed_gives_identical_trajectories_with_torque_noise():
    def run(seed):
        plant = FiveBarPlant(PlantParams(torque_noise=5e-3), seed=seed)
        plant.set_torque((0.01, 0.01))
        out = []
        for _ in range(50):
            plant.advance(0.005)
            out.append(plant.state.q)
        return np.array(out)

    assert np.array_equal(run(3), run(3))
    assert not np.array_equal(run(3), run(4))


def test_singular_postures_are_guarded():
    # drive the elbows into each other (θ1 down, θ2 up) with full torque: the elbow guard stops
    # them before the distal links fold onto each other, nothing blows up
    plant = FiveBarPlant()
    plant.set_torque((-rig.TORQUE_LIMIT, rig.TORQUE_LIMIT))
    smallest = math.inf
    for _ in range(400):
        plant.advance(0.005)
        a, b = plant.kinematics.elbows(plant.state.q)
        smallest = min(smallest, float(np.hypot(*(b - a))))
        assert np.all(np.isfinite(plant.state.qd))
    clearance = plant.params.elbow_clearance
    assert clearance - 2e-3 < smallest < clearance
    assert np.abs(plant.state.qd).max() < 1e-6  # pinned against the guard, at rest
    assert np.linalg.cond(plant.mass_matrix()) < 1e3
    # the mass matrix stays bounded even where the distal links are collinear
    geometry = FiveBarGeometry()
    q_collinear = (math.radians(60.0), math.radians(120.0))  # A = B
    m = FiveBarPlant(geometry=geometry).mass_matrix(q_collinear)
    assert np.all(np.isfinite(m))


def test_bad_inputs_raise_and_change_nothing():
    plant = FiveBarPlant()
    plant.set_torque((0.01, 0.02))
    before = plant.state
    for bad in ((math.nan, 0.0), (0.0, math.inf), (1.0,), 'ab'):
        with pytest.raises(ValueError):
            plant.set_torque(bad)
        with pytest.raises(ValueError):
            plant.reset(bad)
    with pytest.raises(ValueError):
        plant.set_external_force(math.nan, 1.0)
    short = FiveBarPlant(geometry=FiveBarGeometry(l2=0.1, l3=0.1))
    with pytest.raises(ValueError, match='assemble'):
        short.reset((math.pi, 0.0))  # |AB| = 0.24 m > l2 + l3: cannot assemble
    assert np.array_equal(plant.torque, (0.01, 0.02))
    assert np.array_equal(plant.state.q, before.q) and plant.state.t == before.t


@pytest.mark.parametrize('bad', [
    {'link_mass': (0.01, 0.0, 0.01, 0.01)}, {'link_mass': (0.01, 0.01)},
    {'link_inertia': (-1e-6, 0.0, 0.0, 0.0)}, {'rotor_inertia': (1e-6, math.nan)},
    {'coulomb_friction': 2e-3, 'static_friction': 1e-3}, {'substep_hz': 1000.0},
    {'gravity_direction': (math.nan, 1.0)}, {'min_distal_sine': 0.0}, {'stop_stiffness': -1.0},
    {'end_effector_mass': math.inf}, {'stick_velocity': True},
])
def test_params_reject_bad_values(bad):
    with pytest.raises(ValueError):
        PlantParams(**bad)


def test_params_normalise_and_round_trip():
    p = PlantParams(gravity_direction=(0.0, -9.81), coulomb_friction=1e-3, static_friction=2e-3)
    assert p.gravity_direction == pytest.approx((0.0, -1.0))
    assert p.coulomb_friction == (1e-3, 1e-3)
    assert PlantParams.from_dict(p.to_dict()) == p
    assert PlantParams.from_dict({'gravity_direction': []}).gravity_direction is None
    with pytest.raises(ValueError, match='unknown'):
        PlantParams.from_dict({'mass': 1.0})
    with pytest.raises(ValueError, match='link_com'):
        FiveBarPlant(PlantParams(link_com=(0.09, 0.06, 0.06, 0.04)))
    with pytest.raises(TypeError):
        FiveBarPlant(params={'link_mass': 1.0})
    assert issubclass(PlantError, RuntimeError)


# --------------------------------------------------------------------------- gain study

def _pid_run(kp, ki, kd, duration=20.0, rate=rig.RATE_HZ, delay=1):
    """
    Return (t, q, target, kinematics) of the thesis' PID loop (App. C) on the default plant.

    The loop of the thesis: error from the last encoder reading, integral += e·dt,
    derivative (e − e_prev)/dt (e_prev = e at the start: no kick), τ = Kp e + Ki ∫e + Kd ė,
    volts clamped to ±9.5 V, encoders quantized. The script reads the encoders at the end of an
    iteration, sleeps, and writes the torque computed from that reading at the start of the
    next one, so each torque acts ``delay`` = 1 period after its reading, for one period (the
    fake-hardware node has the same timing: it writes the latest command after each read).
    """
    plant = FiveBarPlant()
    target = plant.kinematics.inverse(np.array(rig.THESIS_STEP_TARGET))
    dt = 1.0 / rate
    res = rig.ENCODER_RESOLUTION
    home = rig.HOME_ANGLES
    limit = rig.TORQUE_LIMIT
    t1, t2 = float(target[0]), float(target[1])
    e1, e2 = t1 - home[0], t2 - home[1]
    p1, p2 = e1, e2
    i1 = i2 = 0.0
    pending = [(0.0, 0.0)] * delay
    n = int(round(duration * rate))
    out = np.empty((n, 2))
    for k in range(n):
        i1 += e1 * dt
        i2 += e2 * dt
        u1 = kp * e1 + ki * i1 + kd * (e1 - p1) / dt
        u2 = kp * e2 + ki * i2 + kd * (e2 - p2) / dt
        pending.append((min(max(u1, -limit), limit), min(max(u2, -limit), limit)))
        plant.set_torque(pending.pop(0))
        plant.advance(dt)
        q = plant.state.q
        out[k] = q
        r1 = home[0] + math.floor((q[0] - home[0]) / res + 0.5) * res
        r2 = home[1] + math.floor((q[1] - home[1]) / res + 0.5) * res
        p1, p2 = e1, e2
        e1, e2 = t1 - r1, t2 - r2
    t = np.arange(1, n + 1) * dt
    return t, out, target, plant.kinematics


def _metrics(t, q, target, kin):
    step = target - np.array(rig.HOME_ANGLES)
    err = (target - q) / np.abs(step) * np.sign(step)  # 1 at start, 0 at target, < 0 past it
    overshoot = float(np.max(-err))
    outside = np.nonzero(np.any(np.abs(err) > 0.02, axis=1))[0]
    settle = math.inf if outside.size and outside[-1] == len(t) - 1 else (
        float(t[outside[-1]]) if outside.size else 0.0)
    ee = np.hypot(*(kin.forward(q) - kin.forward(target)).T)
    crossings = int(np.sum(np.abs(np.diff(np.sign(err[np.abs(err) > 0.02]), axis=0)) > 0))
    return {'overshoot': overshoot, 'settle': settle, 'ee': ee, 'crossings': crossings}


@pytest.fixture(scope='module')
def study():
    runs = {'kp=0.01': (0.01, 0.0, 0.005), 'kp=0.1': (0.1, 0.0, 0.005),
            'kd=0': (0.06, 0.04, 0.0), 'kd=0.005': (0.06, 0.04, 0.005),
            'kd=0.016': (0.06, 0.04, 0.016),
            'ki=0': (0.06, 0.0, 0.005), 'ki=0.01': (0.06, 0.01, 0.005),
            'thesis': (rig.THESIS_KP, rig.THESIS_KI, rig.THESIS_KD)}
    out = {}
    for name, gains in runs.items():
        t, q, target, kin = _pid_run(*gains)
        out[name] = (t, _metrics(t, q, target, kin))
    return out


def test_gain_study_kd0_oscillates(study):
    kd0 = study['kd=0'][1]
    kd5 = study['kd=0.005'][1]
    # the kd = 0 swing past the step target (|AB| = 0.226 m) runs into the stretch guard and its
    # rigid stop (|AB| = 0.239 m, reachable inside the joint limits: up to 0.24 m at θ1 = 180°,
    # θ2 = 0°); before the stop it went on through the stretched posture (overshoot 0.67)
    assert kd0['overshoot'] > 0.25
    assert kd0['overshoot'] > kd5['overshoot'] + 0.2
    assert kd0['crossings'] >= 4  # several swings through the 2 % band around the target
    assert kd5['crossings'] <= 2


def test_gain_study_kd0016_is_overdamped_and_slower(study):
    t, kd16 = study['kd=0.016']
    _, kd5 = study['kd=0.005']
    assert kd16['settle'] > kd5['settle']
    # slower approach: 0.2 s into the step it is still further from the target
    i = int(0.2 * rig.RATE_HZ)
    assert kd16['ee'][i] > 2.0 * kd5['ee'][i]


def test_gain_study_ki0_leaves_a_residual_error(study):
    ki0 = study['ki=0'][1]['ee'][-1]
    ki10 = study['ki=0.01'][1]['ee'][-1]
    assert ki0 > 1e-3  # > 1 mm, friction holds it (e_ss ≈ τ_c / Kp)
    assert ki0 > 3.0 * ki10


def test_gain_study_kp001_is_sluggish(study):
    t, slow = study['kp=0.01']
    _, fast = study['kp=0.1']
    assert fast['settle'] < slow['settle']
    i = int(1.0 * rig.RATE_HZ)
    assert slow['ee'][i] > 5.0 * fast['ee'][i]
    assert slow['ee'][-1] > 5e-3  # still far away after 20 s


def test_gain_study_thesis_gains_settle_below_half_a_millimetre(study):
    t, thesis = study['thesis']
    late = t >= 15.0
    assert thesis['ee'][late].max() < 0.5e-3
    assert thesis['settle'] < 20.0


# --------------------------------------------------------------------------- end stops, limits

STRETCHED = (math.pi, 0.0)  # θ1 = 180°, θ2 = 0°: all four links on the x axis, |AB| = 0.24 m
CONSERVATIVE_STOPS = dict(stop_damping=0.0, elbow_stop_damping=0.0, stop_restitution=1.0)


def _elbow_distance(plant, q):
    a, b = plant.kinematics.elbows(np.asarray(q, dtype=float))
    return float(np.hypot(*(b - a)))


def _energy_gain(params, q0, qd0, duration=0.6):
    """Run unforced; return (largest gain of E over E(0) / energy scale, largest |AB|)."""
    plant = FiveBarPlant(PlantParams(**FRICTIONLESS, **params))
    plant.reset(q0, qd0)
    e0 = plant.energy()
    scale = plant.kinetic_energy()
    gain, reach = 0.0, 0.0
    for _ in range(int(duration * plant.params.substep_hz)):
        plant.step(1)
        assert np.all(np.isfinite(plant.state.q)) and np.all(np.isfinite(plant.state.qd))
        scale = max(scale, plant.kinetic_energy())  # a fall: the energy traded
        gain = max(gain, plant.energy() - e0)
        reach = max(reach, _elbow_distance(plant, plant.state.q))
    return gain / scale, reach


@pytest.mark.parametrize('stops', [{}, CONSERVATIVE_STOPS,
                                   dict(CONSERVATIVE_STOPS, elbow_stop_stiffness=0.0)],
                         ids=['default stops', 'undamped elastic stops', 'no elbow guard'])
@pytest.mark.parametrize('start', [
    ((2.6, 0.5), (2.0, -2.0)), ((2.6, 0.5), (10.0, -10.0)), ((2.6, 0.5), (30.0, -30.0)),
    ((2.9, 0.4), (4.0, -8.0)),
    ((2.8, 0.9), (0.0, 0.0), (0.0, -1.0)),  # falls: gravity pulls it into the posture
    ((2.9, -0.2), (0.0, 0.0), (0.0, 1.0)),
], ids=['coast 2 rad/s', 'coast 10 rad/s', 'coast 30 rad/s', 'coast skew', 'fall', 'fall up'])
def test_coast_or_fall_into_the_stretched_posture_never_gains_energy(stops, start):
    # The stretched posture lies inside the joint limits (|AB| reaches l0 + l1 + l4 = 0.24 m
    # there, not 0.2304 m): the motion runs into the stretch guard and its rigid stop. Zero
    # torque, no friction: the energy must not grow. The stops are integrated implicitly (a
    # stiff spring cannot pump energy), the rigid stop's impulse has restitution <= 1 and
    # never leaves more energy than it met, and the min_distal_sine floor never acts between
    # the rigid stops; what is left is the semi-implicit Euler's O(dt) error of the smooth
    # motion: at most 2.5 % of the energy in motion at the default 4 kHz, and 4x less at
    # 16 kHz (first order: a model error would not shrink). Before: near the posture the floor
    # made the model non-conservative; with the guard off a 5 rad/s coast gained 69 times its
    # energy, a 30 rad/s one ran to NaN.
    plant = FiveBarPlant()
    assert plant.kinematics.within_limits(np.array(STRETCHED))
    assert _elbow_distance(plant, STRETCHED) == pytest.approx(0.24, abs=1e-12)
    guard = plant.geometry.l2 + plant.geometry.l3 - plant.params.stretch_margin
    q0, qd0 = start[0], start[1]
    params = dict(stops)
    if len(start) > 2:
        params['gravity_direction'] = start[2]
    gain, reach = _energy_gain(dict(params, substep_hz=4000.0), q0, qd0)
    assert reach > guard - 5e-4, 'it never came near the stretched posture'
    assert gain < 0.025
    fine, _ = _energy_gain(dict(params, substep_hz=16000.0), q0, qd0)
    assert fine < 0.35 * gain + 1e-4


@pytest.mark.parametrize('force', [1e3, 1e4])
def test_a_huge_steady_force_keeps_the_plant_finite_inside_its_rigid_stops(force):
    # 10^3..10^4 N at the end effector used to end in 'mass matrix not positive definite at
    # q = (nan, nan)': the soft stops were overpowered and the state ran off
    plant = FiveBarPlant(PlantParams(max_external_force=1e4))
    g = plant.geometry
    travel = plant.params.stop_travel
    low = abs(g.l2 - g.l3) + 0.5 * plant.params.elbow_clearance
    high = g.l2 + g.l3 - 0.5 * plant.params.stretch_margin
    for angle in np.radians(np.arange(0.0, 360.0, 45.0)):
        plant.reset()
        plant.set_external_force(force * math.cos(angle), force * math.sin(angle))
        assert np.hypot(*plant.external_force) == pytest.approx(force)
        for _ in range(50):
            plant.advance(0.005)
            q, qd = plant.state.q, plant.state.qd
            assert np.all(np.isfinite(q)) and np.all(np.isfinite(qd))
            assert g.theta1_min - travel - 1e-9 <= q[0] <= g.theta1_max + travel + 1e-9
            assert g.theta2_min - travel - 1e-9 <= q[1] <= g.theta2_max + travel + 1e-9
            assert low - 1e-9 <= _elbow_distance(plant, q) <= high + 1e-9
            assert np.abs(qd).max() <= plant.max_speed
        assert plant.impacts > 0  # the rigid stops held it
    # and the most torque the plant accepts, both signs
    for sign in (1.0, -1.0):
        plant.reset()
        plant.set_torque((sign * 1e3, -sign * 1e3))
        plant.advance(0.5)
        assert np.all(np.isfinite(plant.state.q)) and np.all(np.isfinite(plant.state.qd))
    with pytest.raises(ValueError, match='beyond'):
        plant.set_torque((1e6, 0.0))


def test_the_hand_force_saturates_at_max_external_force():
    plant = FiveBarPlant()
    assert plant.params.max_external_force == 50.0
    plant.set_external_force(-60.0, 80.0)  # 100 N
    np.testing.assert_allclose(plant.external_force, (-30.0, 40.0))
    plant.set_external_force(3.0, -4.0)
    np.testing.assert_allclose(plant.external_force, (3.0, -4.0))
    with pytest.raises(ValueError):
        PlantParams(max_external_force=1e5)


def test_the_speed_cap_only_removes_kinetic_energy():
    plant = FiveBarPlant(PlantParams(**FRICTIONLESS))
    plant.reset(rig.HOME_ANGLES, (1e4, -3e3))
    before = plant.energy()
    assert plant.max_speed == pytest.approx(0.05 * plant.params.substep_hz)
    plant.step(1)
    assert np.abs(plant.state.qd).max() == pytest.approx(plant.max_speed)
    assert plant.energy() < before


def test_rigid_elbow_stop_must_keep_the_distal_sine_above_its_floor():
    # the floor on |sin(ψ3 − ψ2)| is not conservative: it must never act between the stops
    with pytest.raises(ValueError, match='min_distal_sine'):
        FiveBarPlant(PlantParams(stretch_margin=1e-4, min_distal_sine=0.1))
    FiveBarPlant(PlantParams(stretch_margin=1e-4, min_distal_sine=0.02))
