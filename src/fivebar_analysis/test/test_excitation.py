"""Offline tests of fivebar_analysis.excitation on the simulated rig (no ROS)."""

import math

from fivebar_analysis import excitation as ex
from fivebar_daq.sim_hardware import SimulatedHardware, SimulatedHardwareConfig
from fivebar_dynamics.plant import PlantParams
from fivebar_kinematics import rig
import numpy as np
import pytest

RATE = 200.0
#: Encoder noise of the noisy runs (rad): more than a count (1.6e-4 rad) of the thesis encoder.
NOISE = 2e-4


def hardware(plant=None, noise=NOISE, delay=0, seed=1):
    """Return a started, enabled lock-step simulated rig (quantised encoders)."""
    hw = SimulatedHardware(SimulatedHardwareConfig(
        position_noise=noise, io_delay=delay, seed=seed, quantize=True,
        plant=plant or PlantParams()))
    hw.configure()
    hw.start()
    hw.set_enable(True)
    return hw


def run_session(cfg, run_options=None, **hardware_options):
    """Run ``cfg`` offline on :func:`hardware` (``hardware_options``); always close the rig."""
    hw = hardware(**hardware_options)
    try:
        return ex.run_offline(cfg, hw, **(run_options or {}))
    finally:
        hw.close()


@pytest.fixture(scope='module')
def default_run():
    """One default 30 s session (multisine, Schroeder phases) on the noisy flat rig."""
    return run_session(ex.SessionConfig())


# --------------------------------------------------------------------------- signals
def test_multisine_lines_in_band_disjoint_and_peak():
    sig = ex.Multisine(0.03, f_min=0.5, f_max=20.0, period=10.0, lines=20)
    f1, f2 = sig.freqs
    assert len(f1) == len(f2) == 20
    for f in (f1, f2):
        assert f.min() >= 0.5 - 1e-9 and f.max() <= 20.0 + 1e-9
    assert not set(np.round(f1, 6)) & set(np.round(f2, 6))      # interleaved, no shared line
    assert max(f1.max(), f2.max()) == pytest.approx(20.0)
    assert min(f1.min(), f2.min()) == pytest.approx(0.5)
    t = np.arange(0.0, 10.0, 1.0 / 4000.0)
    u = sig(t)
    assert np.max(np.abs(u), axis=0) == pytest.approx([0.03, 0.03], rel=1e-3)
    # periodic, and the joints orthogonal over a period (no shared frequency)
    assert np.allclose(sig(t[:100] + 10.0), u[:100], atol=1e-12)
    assert abs(np.mean(u[:, 0] * u[:, 1])) < 1e-3 * np.mean(u[:, 0] ** 2)


def test_schroeder_phases_keep_the_crest_factor_low():
    # consecutive harmonics: Schroeder's classic low crest factor
    t = np.arange(0.0, 1.0, 1e-4)
    n = 31
    u = np.sin(2 * np.pi * np.multiply.outer(t, np.arange(1, n + 1))
               + ex.schroeder_phases(n)).sum(axis=-1)
    assert np.max(np.abs(u)) / np.sqrt(np.mean(u ** 2)) < 2.0
    # the sparse, tilted design: no worse than random phases on average
    for j in range(2):
        schroeder = ex.Multisine(0.03).crest_factor(j)
        crest_random = [ex.Multisine(0.03, phases='random', seed=s).crest_factor(j)
                        for s in range(8)]
        assert schroeder < np.mean(crest_random) + 0.1, (schroeder, crest_random)


def test_random_phases_are_seeded():
    a = ex.Multisine(0.03, phases='random', seed=4)
    b = ex.Multisine(0.03, phases='random', seed=4)
    c = ex.Multisine(0.03, phases='random', seed=5)
    t = np.linspace(0, 10, 777)
    assert np.array_equal(a(t), b(t))
    assert not np.allclose(a(t), c(t))


def test_signal_spectrum_in_band_each_joint():
    for sig in (ex.Multisine(0.03), ex.Chirp(0.03)):
        u = sig(np.arange(0.0, 30.0, 1.0 / RATE))
        for j in range(2):
            assert ex.band_fraction(u[:, j], RATE, 0.4, 21.0) > 0.97, (type(sig), j)
            bands = ex.excited_band_power(u[:, j], RATE, 0.5, 20.0, bands=4)
            assert all(b > 0 for b in bands), (type(sig), j, bands)
            assert ex.band_fraction(u[:, j], RATE, 25.0, RATE / 2) < 0.01


def test_chirp_sweeps_opposite_ways():
    sig = ex.Chirp(0.03, f_min=0.5, f_max=20.0, period=10.0, tilt=0.0)
    t = np.arange(0.0, 10.0, 1.0 / 4000.0)
    u = sig(t)
    # zero crossings per second early and late: joint 1 speeds up, joint 2 slows down

    def rate(x):
        return np.count_nonzero(np.diff(np.signbit(x))) / 2.0 / 1.0
    early, late = slice(0, 4000), slice(-4000, None)
    assert rate(u[early, 0]) < 2.0 and rate(u[late, 0]) > 12.0
    assert rate(u[early, 1]) > 12.0 and rate(u[late, 1]) < 2.0


def test_design_errors_are_one_line():
    with pytest.raises(ex.ExcitationError, match='f_min < f_max'):
        ex.Multisine(0.03, f_min=5.0, f_max=2.0)
    with pytest.raises(ex.ExcitationError, match='duration'):
        ex.SessionConfig(duration=ex.MAX_DURATION + 1).validate()
    with pytest.raises(ex.ExcitationError, match='not a safe posture'):
        ex.SessionConfig(center=(0.2, 1.0)).validate()     # beyond theta1's lower limit
    with pytest.raises(ex.ExcitationError, match='signal must be one of'):
        ex.make_signal('square', 0.03)


# --------------------------------------------------------------------------- the session
def test_session_completes_within_bounds(default_run):
    r = default_run
    cfg = r.session.config
    s = r.session
    assert s.outcome == 'complete', s.outcome
    assert s.finished and s.at_home
    bound = cfg.torque_bound
    assert bound == pytest.approx(0.5 * rig.TORQUE_LIMIT)
    assert np.max(np.abs(r.command)) <= bound + 1e-12
    assert np.max(np.abs(r.applied)) <= bound + 1e-12
    excite = r.phase == 'excite'
    assert np.count_nonzero(excite) / RATE == pytest.approx(cfg.duration, abs=0.05)
    # inside the joint limits with the margin, and the excitation used a real range
    for j, (lo, hi) in enumerate(cfg.geometry.joint_limits):
        assert r.q[:, j].min() > lo + cfg.limit_margin
        assert r.q[:, j].max() < hi - cfg.limit_margin
        span = np.ptp(r.q[excite, j])
        assert 0.1 < span < 2 * cfg.max_excursion, span
    assert np.all(np.abs(r.q[excite] - cfg.centre) <= cfg.max_excursion)
    # away from singularities all along
    sines = ex.FiveBarKinematics(cfg.geometry).singularity_measures(r.q)
    assert np.nanmin(sines) >= cfg.min_sine
    # ends at rest at home with zero torque
    assert np.max(np.abs(r.q[-1] - np.asarray(cfg.home))) < 0.005 + 4 * NOISE
    assert np.all(r.command[-1] == 0.0)
    last = r.q[-int(0.2 * RATE):]
    assert np.max(np.ptp(last, axis=0)) <= cfg.rest_band


def test_session_spectrum_rich_up_to_20_hz(default_run):
    """The applied torque and the motion of each joint hold energy across 0.5-20 Hz."""
    r = default_run
    excite = r.phase == 'excite'
    tau = r.applied[excite]
    acc = np.gradient(np.gradient(r.q[excite], axis=0), axis=0) * RATE ** 2
    for j in range(2):
        assert ex.band_fraction(tau[:, j], RATE, 0.4, 21.0) > 0.9
        bands = ex.excited_band_power(tau[:, j], RATE, 0.5, 20.0, bands=4)
        assert min(bands) > 1e-4 * max(bands), bands
        # the plant answers up to 20 Hz: the acceleration's 10-20 Hz power is well above the
        # encoder noise's there (white noise NOISE², twice differentiated)
        f_hi = ex.excited_band_power(acc[:, j], RATE, 10.0, 20.0, bands=1)[0]
        noise_only = np.random.default_rng(0).normal(0, NOISE, len(acc))
        n_hi = ex.excited_band_power(np.gradient(np.gradient(noise_only)) * RATE ** 2,
                                     RATE, 10.0, 20.0, bands=1)[0]
        assert f_hi > 5 * n_hi, (j, f_hi, n_hi)


def test_guard_aborts_ramps_out_and_returns_home():
    cfg = ex.SessionConfig(duration=20.0, max_excursion=0.06)
    r = run_session(cfg)
    s = r.session
    assert s.outcome.startswith('aborted: theta'), s.outcome
    assert 'from the centre' in s.reason
    assert s.excite_elapsed < cfg.duration
    # the excitation ramps to zero within abort_ramp of the abort, then the device goes home
    idx = np.nonzero(r.phase == 'excite')[0]
    assert len(idx) and r.phase[idx[-1] + 1] == 'return'
    assert (idx[-1] - idx[0]) / RATE < cfg.duration
    assert np.all(r.excitation[idx[-1] + 1:] == 0.0)
    assert s.finished and s.at_home
    assert np.max(np.abs(r.command)) <= cfg.torque_bound + 1e-12


def test_halt_zeroes_torque_and_waits_for_rest():
    cfg = ex.SessionConfig(duration=20.0)
    r = run_session(cfg, {'halt_at': 8.0})
    s = r.session
    assert s.outcome == 'halted: e-stop'
    after = r.t >= 8.0
    assert np.all(r.command[after] == 0.0) and np.all(r.applied[after] == 0.0)
    assert s.finished
    last = r.q[-int(cfg.rest_hold * RATE):]
    assert np.max(np.ptp(last, axis=0)) <= cfg.rest_band
    assert r.t[-1] < 8.0 + 10.0


@pytest.mark.parametrize('delay', [4, 8])
def test_session_tolerates_feedback_delay(delay):
    """20 and 40 ms of extra delay (a loaded machine's DDS) still complete and end at home."""
    cfg = ex.SessionConfig(duration=15.0)
    r = run_session(cfg, delay=delay)
    s = r.session
    assert s.excite_elapsed == pytest.approx(cfg.duration, abs=0.01), s.outcome
    assert s.finished
    assert s.outcome == 'complete' or s.outcome.startswith('aborted: not at rest at home')
    assert np.max(np.abs(r.q[-1] - np.asarray(cfg.home))) < 0.01
    excite = r.phase == 'excite'
    assert np.all(np.abs(r.q[excite] - cfg.centre) <= cfg.max_excursion)


def test_gravity_posture_sweep_on_a_standing_rig():
    plant = PlantParams(gravity_direction=(0.0, -1.0))
    cfg = ex.SessionConfig(duration=20.0, posture_sweep=0.15, posture_period=10.0)
    r = run_session(cfg, plant=plant)
    s = r.session
    assert s.outcome == 'complete', s.outcome
    assert s.at_home
    excite = r.phase == 'excite'
    # the set point swept the posture: the slow (< 0.3 Hz) part of the motion spans it
    from scipy.signal import butter, sosfiltfilt
    sos = butter(2, 0.3, fs=RATE, output='sos')
    slow = sosfiltfilt(sos, r.q[excite], axis=0)
    assert np.all(np.ptp(slow, axis=0) > 0.15), np.ptp(slow, axis=0)
    assert np.max(np.abs(r.command)) <= cfg.torque_bound + 1e-12


@pytest.mark.parametrize('scale', [0.6, 1.4])
def test_other_plants_stay_inside(scale):
    """±40 % inertia and friction: the same design stays inside the limits and completes."""
    d = PlantParams()
    plant = PlantParams(link_mass=tuple(scale * m for m in d.link_mass),
                        link_inertia=tuple(scale * i for i in d.link_inertia),
                        rotor_inertia=tuple(scale * i for i in d.rotor_inertia),
                        viscous_friction=tuple(scale * v for v in d.viscous_friction),
                        coulomb_friction=tuple(scale * c for c in d.coulomb_friction),
                        static_friction=tuple(scale * c for c in d.static_friction))
    cfg = ex.SessionConfig(duration=15.0)
    r = run_session(cfg, plant=plant)
    assert r.session.outcome == 'complete', r.session.outcome
    excite = r.phase == 'excite'
    assert np.all(np.abs(r.q[excite] - cfg.centre) <= cfg.max_excursion)


def test_envelope_and_min_jerk():
    assert ex.envelope(0.0, 10.0, 1.0) == 0.0
    assert ex.envelope(0.5, 10.0, 1.0) == pytest.approx(0.5)
    assert ex.envelope(5.0, 10.0, 1.0) == 1.0
    assert ex.envelope(9.5, 10.0, 1.0) == pytest.approx(0.5)
    assert np.allclose(ex.min_jerk([0, 0], [1, 2], 0.5, 1.0), [0.5, 1.0])
    assert np.allclose(ex.min_jerk([0, 0], [1, 2], 2.0, 1.0), [1, 2])
    assert math.isclose(ex.schroeder_phases(4)[0], 0.0)
