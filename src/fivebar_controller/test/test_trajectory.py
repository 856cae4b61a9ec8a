"""Unit tests of the minimum-jerk trajectory (no ROS)."""

import math

from fivebar_controller.trajectory import MinimumJerkTrajectory
from fivebar_kinematics import rig
from hypothesis import given, settings, strategies as st
import numpy as np
import pytest

HOME = np.array(rig.THESIS_HOME_POINT)
TARGET = np.array(rig.THESIS_STEP_TARGET)


def _speeds(trajectory, count=2001):
    times = np.linspace(trajectory.t0, trajectory.end_time, count)
    return times, np.array([np.linalg.norm(trajectory.sample(t)[1]) for t in times])


def test_duration_follows_the_speed_limit():
    trajectory = MinimumJerkTrajectory(HOME, TARGET, t0=3.0, max_speed=0.05)
    assert trajectory.distance == pytest.approx(0.12)
    assert trajectory.duration == pytest.approx(1.875 * 0.12 / 0.05)
    assert trajectory.end_time == pytest.approx(3.0 + trajectory.duration)
    assert trajectory.peak_speed == pytest.approx(0.05, rel=1e-12)


def test_endpoints_and_clamping_outside_the_motion():
    trajectory = MinimumJerkTrajectory(HOME, TARGET, t0=3.0, max_speed=0.05)
    for t in (-100.0, 0.0, 2.999, 3.0):
        position, velocity = trajectory.sample(t)
        np.testing.assert_array_equal(position, HOME)
        np.testing.assert_array_equal(velocity, [0.0, 0.0])
    for t in (trajectory.end_time, trajectory.end_time + 0.001, 1e6):
        position, velocity = trajectory.sample(t)
        np.testing.assert_array_equal(position, TARGET)
        np.testing.assert_array_equal(velocity, [0.0, 0.0])
    np.testing.assert_array_equal(trajectory.start, HOME)
    np.testing.assert_array_equal(trajectory.goal, TARGET)


def test_velocity_is_zero_at_both_ends_and_continuous():
    trajectory = MinimumJerkTrajectory(HOME, TARGET, t0=0.0, max_speed=0.05)
    eps = 1e-6 * trajectory.duration
    for t in (eps, trajectory.end_time - eps):
        assert np.linalg.norm(trajectory.sample(t)[1]) < 1e-9
    # Positions near the ends approach the endpoints continuously.
    np.testing.assert_allclose(trajectory.sample(eps)[0], HOME, atol=1e-12)
    np.testing.assert_allclose(trajectory.sample(trajectory.end_time - eps)[0], TARGET,
                               atol=1e-12)


def test_peak_speed_equals_max_speed_at_mid_time_and_is_never_exceeded():
    trajectory = MinimumJerkTrajectory(HOME, TARGET, t0=1.0, max_speed=0.08)
    mid = trajectory.t0 + trajectory.duration / 2.0
    assert np.linalg.norm(trajectory.sample(mid)[1]) == pytest.approx(0.08, rel=1e-12)
    times, speeds = _speeds(trajectory)
    assert speeds.max() <= 0.08 * (1.0 + 1e-12)
    assert times[np.argmax(speeds)] == pytest.approx(mid)


def test_min_duration_dominates_short_moves():
    trajectory = MinimumJerkTrajectory([0.0, 0.1], [0.001, 0.1], t0=0.0, max_speed=0.1,
                                       min_duration=2.0)
    assert trajectory.duration == 2.0
    assert trajectory.peak_speed == pytest.approx(1.875 * 0.001 / 2.0)
    assert trajectory.peak_speed < 0.1
    _, speeds = _speeds(trajectory)
    assert speeds.max() == pytest.approx(trajectory.peak_speed, rel=1e-6)


def test_progress_is_monotone_along_a_straight_line():
    trajectory = MinimumJerkTrajectory(HOME, TARGET + [0.03, 0.0], t0=0.0, max_speed=0.1)
    direction = (trajectory.goal - trajectory.start) / trajectory.distance
    times = np.linspace(-0.1, trajectory.end_time + 0.1, 1001)
    positions = np.array([trajectory.sample(t)[0] for t in times])
    offsets = positions - trajectory.start
    progress = offsets @ direction
    assert np.all(np.diff(progress) >= 0.0)
    remaining = np.linalg.norm(positions - trajectory.goal, axis=1)
    assert np.all(np.diff(remaining) <= 1e-15)
    lateral = offsets[:, 0] * direction[1] - offsets[:, 1] * direction[0]
    np.testing.assert_allclose(lateral, 0.0, atol=1e-15)


def test_velocity_profile_is_symmetric_and_the_derivative_of_position():
    trajectory = MinimumJerkTrajectory([0.0, 0.0], [0.05, -0.02], t0=2.0, max_speed=0.1)
    t0, duration = trajectory.t0, trajectory.duration
    for fraction in np.linspace(0.0, 0.5, 26):
        early = trajectory.sample(t0 + fraction * duration)[1]
        late = trajectory.sample(t0 + (1.0 - fraction) * duration)[1]
        np.testing.assert_allclose(early, late, rtol=1e-9, atol=1e-15)
    h = 1e-6
    for fraction in (0.1, 0.3, 0.5, 0.8):
        t = t0 + fraction * duration
        numeric = (trajectory.sample(t + h)[0] - trajectory.sample(t - h)[0]) / (2.0 * h)
        np.testing.assert_allclose(trajectory.sample(t)[1], numeric, rtol=1e-6, atol=1e-10)


def test_zero_distance():
    trajectory = MinimumJerkTrajectory(HOME, HOME, t0=5.0, max_speed=0.05)
    assert trajectory.distance == 0.0
    assert trajectory.duration == 0.0
    assert trajectory.peak_speed == 0.0
    assert trajectory.done(5.0) and not trajectory.done(4.999)
    for t in (0.0, 5.0, 10.0):
        position, velocity = trajectory.sample(t)
        np.testing.assert_array_equal(position, HOME)
        np.testing.assert_array_equal(velocity, [0.0, 0.0])
    held = MinimumJerkTrajectory(HOME, HOME, t0=5.0, max_speed=0.05, min_duration=1.0)
    assert held.duration == 1.0 and not held.done(5.5) and held.done(6.0)
    np.testing.assert_array_equal(held.sample(5.5)[0], HOME)


def test_done():
    trajectory = MinimumJerkTrajectory(HOME, TARGET, t0=0.0, max_speed=0.05)
    assert not trajectory.done(0.0)
    assert not trajectory.done(trajectory.end_time - 1e-9)
    assert trajectory.done(trajectory.end_time)


def test_samples_are_copies():
    trajectory = MinimumJerkTrajectory(HOME, TARGET, t0=0.0, max_speed=0.05)
    position, _ = trajectory.sample(100.0)
    position[:] = 0.0
    np.testing.assert_array_equal(trajectory.sample(100.0)[0], TARGET)
    start = trajectory.start
    start[:] = 1.0
    np.testing.assert_array_equal(trajectory.sample(-1.0)[0], HOME)


@pytest.mark.parametrize('kwargs', [
    dict(start=[0.0, math.nan]), dict(goal=[math.inf, 0.0]), dict(goal=[0.0, 0.0, 0.0]),
    dict(start=[]), dict(start=[[0.0, 0.0]]), dict(start='xy'), dict(t0=math.nan),
    dict(max_speed=0.0), dict(max_speed=-1.0), dict(max_speed=math.inf), dict(max_speed=None),
    dict(min_duration=-1.0), dict(min_duration=math.nan),
])
def test_invalid_arguments_raise(kwargs):
    arguments = dict(start=[0.0, 0.0], goal=[0.1, 0.0], t0=0.0, max_speed=0.1)
    arguments.update(kwargs)
    with pytest.raises(ValueError):
        MinimumJerkTrajectory(**arguments)


def test_invalid_sample_time_raises():
    trajectory = MinimumJerkTrajectory(HOME, TARGET, t0=0.0, max_speed=0.05)
    for t in (math.nan, math.inf, 'soon', None):
        with pytest.raises(ValueError):
            trajectory.sample(t)
        with pytest.raises(ValueError):
            trajectory.done(t)


COORD = st.floats(-0.3, 0.3, allow_nan=False)


@settings(max_examples=150, deadline=None)
@given(start=st.tuples(COORD, COORD), goal=st.tuples(COORD, COORD),
       max_speed=st.floats(1e-3, 5.0), min_duration=st.floats(0.0, 3.0),
       t0=st.floats(-100.0, 100.0))
def test_property_sampled_speed_never_exceeds_max_speed(start, goal, max_speed, min_duration,
                                                        t0):
    trajectory = MinimumJerkTrajectory(start, goal, t0=t0, max_speed=max_speed,
                                       min_duration=min_duration)
    assert trajectory.duration >= min_duration
    assert trajectory.peak_speed <= max_speed * (1.0 + 1e-9)
    times = np.append(np.linspace(t0 - 1.0, t0 + trajectory.duration + 1.0, 301),
                      t0 + trajectory.duration / 2.0)
    for t in times:
        position, velocity = trajectory.sample(t)
        assert np.all(np.isfinite(position)) and np.all(np.isfinite(velocity))
        assert np.linalg.norm(velocity) <= max_speed * (1.0 + 1e-9)
    np.testing.assert_array_equal(trajectory.sample(t0 + trajectory.duration)[0], goal)


def test_subnormal_distance_keeps_the_speed_bound():
    # Found by hypothesis: np.linalg.norm underflowed to 0 for a 1e-308 m step.
    tiny = 1.1125369292536007e-308
    traj = MinimumJerkTrajectory((0.0, 0.0), (0.0, tiny), 0.0, 1.0, min_duration=tiny)
    speeds = [np.linalg.norm(traj.sample(t)[1]) for t in np.linspace(0.0, traj.duration, 11)]
    assert max(speeds) <= 1.0 * (1.0 + 1e-9)


def test_sample_xy_is_sample_bit_for_bit():
    for args in (((0.0, 0.1), (0.05, 0.15), 1.0, 0.05), ((0.02, 0.1), (0.02, 0.1), 0.0, 0.1),
                 ((0.0, 0.1), (1e-9, 0.1), 0.0, 0.01, 0.5)):
        traj = MinimumJerkTrajectory(*args)
        for t in np.linspace(-1.0, traj.end_time + 1.0, 2001).tolist() + [traj.end_time]:
            p, v = traj.sample(t)
            assert traj.sample_xy(t) == (p[0], p[1], v[0], v[1])
    with pytest.raises(ValueError, match='2-D'):
        MinimumJerkTrajectory((0.0, 0.0, 0.0), (1.0, 1.0, 1.0), 0.0, 1.0).sample_xy(0.5)
    with pytest.raises(ValueError, match='finite'):
        traj.sample_xy(math.nan)


# ---------------------------------------------------------------- the controller's min_jerk path,
# its model feed-forward and the inertia scheduling (FiveBarController, issue #13 item 4)

def _controller(**kwargs):
    from fivebar_controller.controller import FiveBarController
    from fivebar_controller.pid import PidConfig
    from fivebar_kinematics.kinematics import FiveBarKinematics
    pid = PidConfig(kp=0.05, ki=0.1, kd=0.003, derivative_on='error',
                    anti_windup='conditional', max_gap=0.025, integral_limit=1000.0)
    return FiveBarController(FiveBarKinematics(), pid, **kwargs)


def test_min_jerk_target_set_before_the_first_sample_follows_a_path():
    # The offline runs (and a node given a target before its first joint state) set the target
    # first: the path must start at the first sample's posture, not fall back to a step.
    c = _controller(approach='min_jerk', approach_speed=0.3)
    assert c.set_target_point(rig.THESIS_STEP_TARGET)[0]
    home = np.array(rig.HOME_ANGLES)
    first = c.update(0.0, home)
    np.testing.assert_allclose(first.desired, home, atol=1e-9)  # at the start of the path
    assert np.max(np.abs(first.torque)) < 1e-3  # no step's torque
    mid = c.update(0.2, home)
    assert 0.05 < np.max(np.abs(mid.desired - home)) < 1.0  # on the way
    late = c.update(10.0, home)
    np.testing.assert_allclose(late.desired, c.target_joints, atol=1e-12)


def test_inertia_scheduling_multiplies_the_pid_output_by_m_over_j0():
    from fivebar_dynamics.plant import FiveBarPlant
    q = np.array((2.2, 0.6))
    plain = _controller()
    scheduled = _controller(inertia_reference=1e-4)
    for c in (plain, scheduled):
        c.set_target_joints(q + (0.01, -0.02))
    a, b = plain.update(0.0, q), scheduled.update(0.0, q)
    m = FiveBarPlant().mass_matrix(q)
    np.testing.assert_allclose(b.torque, m @ a.torque / 1e-4, rtol=1e-12)
    assert not np.allclose(a.torque, b.torque)


def test_feedforward_along_the_path_is_the_models_inverse_dynamics():
    from fivebar_dynamics.plant import FiveBarPlant, PlantParams
    from fivebar_kinematics.kinematics import FiveBarKinematics
    kin = FiveBarKinematics()
    home = np.array(rig.HOME_ANGLES)
    torques = {}
    for ff in (0.0, 1.0):
        c = _controller(approach='min_jerk', approach_speed=0.3, feedforward=ff)
        c.update(0.0, home)
        c.set_target_point(rig.THESIS_STEP_TARGET)
        torques[ff] = c.update(0.1, home)  # first sample of the path: a fresh PID either way
    path = MinimumJerkTrajectory(kin.forward(home), rig.THESIS_STEP_TARGET, 0.0, 0.3)
    t, h = 0.1, 1e-4
    q = [kin.inverse(path.sample(t + k * h)[0]) for k in (-1, 0, 1)]
    qdd = (q[2] - 2 * q[1] + q[0]) / h ** 2
    qd = (q[2] - q[0]) / (2 * h)
    p = PlantParams()
    expected = (FiveBarPlant(p).mass_matrix(home) @ qdd + np.array(p.viscous_friction) * qd
                + np.sign(qd) * np.array(p.coulomb_friction))
    diff = torques[1.0].torque - torques[0.0].torque
    # central difference over 1 ms in the controller: O(h²) of a jerk-limited path
    np.testing.assert_allclose(diff, expected, rtol=1e-3, atol=1e-7)
    assert np.all(np.abs(expected) > 1e-3)  # the test looks at a real torque


def test_feedforward_at_rest_pushes_coulomb_along_the_error_beyond_two_counts():
    q = np.array((2.2, 0.6))
    count = 2 * math.pi / rig.COUNTS_PER_REV
    for error, pushed in ((3 * count, True), (1 * count, False)):
        with_ff = _controller(feedforward=1.0)
        without = _controller()
        for c in (with_ff, without):
            c.set_target_joints(q + (error, -error))
        diff = with_ff.update(0.0, q).torque - without.update(0.0, q).torque
        expected = np.array((0.0015, -0.0015)) if pushed else np.zeros(2)
        np.testing.assert_allclose(diff, expected, atol=1e-15)


def test_scheduling_and_feedforward_are_off_by_default():
    from fivebar_controller.controller import FiveBarController
    from fivebar_controller.params import CONTROLLER_SPEC
    from fivebar_kinematics.kinematics import FiveBarKinematics
    assert CONTROLLER_SPEC['inertia_reference'].default == 0.0
    assert CONTROLLER_SPEC['feedforward'].default == 0.0
    c = FiveBarController(FiveBarKinematics())
    assert c.inertia_reference == 0.0 and c.feedforward == 0.0
    with pytest.raises(ValueError):
        c.set_feedforward(1.5)
    with pytest.raises(ValueError):
        c.set_inertia_reference(-1.0)
