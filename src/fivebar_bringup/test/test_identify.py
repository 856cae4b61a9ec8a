"""
Tests of ``identify BAG``: the session bag in, the plant.* params file out, refusals.

A simulated session written as a bag (only joint states, the thesis' topics) is identified,
the params file loads into fake_hardware_node, refusals are one line with exit code 2.
"""

import subprocess

from fivebar_analysis.identification import load_identified, simulate_session
from fivebar_bringup import bagio
from fivebar_bringup.identify import main
from fivebar_dynamics.plant import PlantParams
from fivebar_dynamics.regressor import base_parameters
from fivebar_testing.harness import executable_path, NodeProcess, ros_env, setup_test_domain
import numpy as np
import pytest

T0 = 1_765_000_000_000_000_000
CHANGED = dict(link_mass=(0.0168, 0.0048, 0.0112, 0.0072), rotor_inertia=(3e-6, 7e-6),
               viscous_friction=(1.12e-3, 4.8e-4), coulomb_friction=(9e-4, 2.1e-3),
               static_friction=(1.02e-3, 2.38e-3), torque_noise=5e-4)


def write_bag(path, rec, topic='/joint_states', storage='mcap', velocity=True, effort=True,
              names=('theta1', 'theta2')):
    """
    Write the recording as JointState messages on ``topic`` (stamps = receive times).

    ``names`` in the other order than (theta1, theta2) carry their columns in that order.
    """
    order = [0, 1] if list(names) == ['theta1', 'theta2'] else [1, 0]
    writer = bagio.open_writer(path, storage, topics={topic: 'sensor_msgs/msg/JointState'})
    with writer:
        for k in range(rec.t.size):
            ns = T0 + int(round(rec.t[k] * 1e9))
            msg = bagio.joint_state(ns, names, rec.q[k][order],
                                    rec.velocity[k][order] if velocity else (),
                                    rec.effort[k][order] if effort else (), store=writer.store)
            writer.write_msg(topic, ns, msg)
    return path


@pytest.fixture(scope='module')
def session(tmp_path_factory):
    """Return a 30 s session of a plant 40 % off the defaults, flat, 200 Hz, on /rig/joints."""
    true = PlantParams(**CHANGED)
    rec = simulate_session(true, duration=30.0, seed=5)
    path = write_bag(tmp_path_factory.mktemp('identify') / 'session', rec, '/rig/joints',
                     names=('theta2', 'theta1'))  # names in the other order: read by name
    return true, rec, path


def test_identifies_the_session_and_writes_a_loadable_params_file(session, tmp_path, capsys):
    true, _, bag = session
    out = tmp_path / 'rig_identified.yaml'
    # the joints were written as (theta2, theta1): read by name
    assert main([str(bag), '--topic', '/rig/joints', '--out', str(out)]) == 0
    text = capsys.readouterr().out
    assert 'base parameter' in text and 'plant.*' in text and f'wrote {out}' in text
    assert 'validation, free run' in text and 'validation, prediction' in text
    assert 'not identifiable: flat rig' in text
    got = load_identified(out)
    truth = base_parameters(true)
    found = base_parameters(got)
    for name in ('K1', 'K2', 'K4', 'S2'):
        assert found[name] == pytest.approx(truth[name], rel=0.03), name
    for name in ('fv1', 'fv2', 'fc1', 'fc2'):
        assert found[name] == pytest.approx(truth[name], rel=0.08), name
    assert got.gravity_direction is None


def test_default_output_path_and_a_sqlite_bag_without_velocity(tmp_path, capsys):
    rec = simulate_session(PlantParams(gravity_direction=(0.0, -1.0)), duration=20.0, seed=2)
    bag = write_bag(tmp_path / 'standing', rec, storage='sqlite3', velocity=False)
    assert main([str(bag), '--gravity-direction', '0,-1', '--min-duration', '10']) == 0
    out = tmp_path / 'standing_identified.yaml'
    assert f'wrote {out}' in capsys.readouterr().out
    got = load_identified(out)
    assert got.gravity_direction == (0.0, -1.0)
    truth = base_parameters(PlantParams(gravity_direction=(0.0, -1.0)))
    found = base_parameters(got)
    for name in ('G1', 'G4'):
        assert found[name] == pytest.approx(truth[name], rel=0.03), name


@pytest.mark.parametrize('case,expected', [
    ('short', 'refused: session too short: 6.0 s < 10 s'),
    ('rest', 'refused: session too weak: 0 usable rows'),
    ('saturated', 'refused: session saturated most of the time'),
    ('no effort', 'refused: /joint_states: no effort (the applied torque)'),
    ('wrong topic', 'missing topic /nope'),
    ('not a bag', 'not a rosbag2 bag'),
    ('bad gravity', '--gravity-direction must be two numbers'),
    ('bad nominal', '--nominal'),
])
def test_refusals_are_one_line_and_exit_2(case, expected, tmp_path, capsys):
    args = []
    if case in ('short', 'rest', 'saturated', 'no effort', 'bad gravity', 'bad nominal',
                'wrong topic'):
        rec = simulate_session(duration={'short': 6.0}.get(case, 11.0),
                               peak={'rest': 0.0, 'saturated': 0.5}.get(case, 0.04))
        bag = write_bag(tmp_path / 'bag', rec, effort=case != 'no effort')
    else:
        bag = tmp_path / 'bag'
        bag.mkdir()
        (bag / 'notes.txt').write_text('hello')
    if case == 'wrong topic':
        args = ['--topic', '/nope']
    if case == 'bad gravity':
        args = ['--gravity-direction', 'down']
    if case == 'bad nominal':
        (tmp_path / 'nominal.yaml').write_text('/**:\n  ros__parameters:\n    rate_hz: 1.0\n')
        args = ['--nominal', str(tmp_path / 'nominal.yaml')]
    assert main([str(bag)] + args) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith('identify: ')
    assert expected in err
    assert not (tmp_path / 'bag_identified.yaml').exists()


def test_fake_hardware_node_loads_the_identified_file(session, tmp_path):
    """The installed tool (as ros2 run starts it) writes a file the simulated rig runs with."""
    import rclpy
    from rclpy.parameter import parameter_value_to_python
    from rcl_interfaces.srv import GetParameters

    _, _, bag = session
    out = tmp_path / 'twin.yaml'
    env = ros_env(setup_test_domain())
    run = subprocess.run([executable_path('fivebar_bringup', 'identify'), str(bag), '--topic',
                          '/rig/joints', '--out', str(out)], capture_output=True, text=True,
                         timeout=600, env=env)
    assert run.returncode == 0, run.stderr
    assert f'wrote {out}' in run.stdout
    params = load_identified(out)
    names = ['plant.link_mass', 'plant.rotor_inertia', 'plant.viscous_friction',
             'plant.coulomb_friction', 'plant.end_effector_mass']
    with NodeProcess('fake_hardware_node') as node:
        node.start_command([executable_path('fivebar_daq', 'fake_hardware_node'), '--ros-args',
                            '--params-file', str(out)], env=env)
        assert node.wait_for_log('active: enable', 90), node.log()
        context = rclpy.Context()
        rclpy.init(context=context)
        try:
            probe = rclpy.create_node('identify_probe', context=context)
            client = probe.create_client(GetParameters, '/fake_hardware_node/get_parameters')
            executor = rclpy.executors.SingleThreadedExecutor(context=context)
            executor.add_node(probe)
            assert client.wait_for_service(timeout_sec=30.0)
            future = client.call_async(GetParameters.Request(names=names))
            executor.spin_until_future_complete(future, timeout_sec=30.0)
            assert future.done()
            got = [parameter_value_to_python(v) for v in future.result().values]
        finally:
            rclpy.shutdown(context=context)
        assert 'configure failed' not in node.log(), node.log()
    want = [params.link_mass, params.rotor_inertia, params.viscous_friction,
            params.coulomb_friction, params.end_effector_mass]
    for name, g, w in zip(names, got, want):
        assert np.asarray(g, dtype=float) == pytest.approx(np.asarray(w, dtype=float),
                                                           rel=1e-12), name
