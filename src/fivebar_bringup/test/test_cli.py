"""
User-facing behaviour through the real ``ros2`` CLI (issue 11, items 4 and 6).

- ``ros2 run fivebar_controller haptic_loop_node`` alone (no kinematics_node: the controller
  does its own inverse kinematics) answers ``ros2 topic pub --once /fivebar/target ...``: the
  end-effector reaches the target;
- ``ros2 param describe`` shows each parameter's constraints (range, read-only) from the node
  specs, for a controller, a hardware and a kinematics parameter.

Every command runs in this test process's own ROS domain (LOCALHOST discovery); the probe that
watches the graph is an rclpy node in the same domain. No ros2 daemon is used (``--no-daemon``
where the verb has it); one is stopped at the end all the same.
"""

import math
import os
import signal

from fivebar_controller.params import PID_SPEC
from fivebar_daq.params import LOOP_SPEC
from fivebar_kinematics.params import GEOMETRY_SPEC
from fivebar_msgs.msg import ControllerState
from fivebar_testing import harness as testing
import pytest
import ros2_tools
from ros2_tools import needs_ros2

pytestmark = needs_ros2
TARGET = (0.04, 0.0731)      # m, the thesis step
TOLERANCE = 0.5e-3           # m, as the closed-loop tests
START_TIMEOUT = 90.0


@pytest.fixture(scope='module')
def domain():
    domain = testing.setup_test_domain()
    yield domain
    ros2_tools.daemon_stop(domain)


@pytest.fixture
def probe(domain):
    with ros2_tools.Probe(domain, 'cli_probe') as probe:
        yield probe


def _stop(proc):
    """Ctrl+C of the command's process group; return its exit status and output."""
    os.killpg(proc.pid, signal.SIGINT)
    rc = ros2_tools.wait_exit(proc, 40.0)
    return rc, proc.log()


def test_haptic_loop_node_alone_reaches_a_cartesian_target(domain, probe, tmp_path):
    states = []
    probe.node.create_subscription(ControllerState, '/fivebar/controller_state',
                                   states.append, 10)
    with ros2_tools.start('ros2 run fivebar_controller haptic_loop_node', domain, tmp_path,
                          name='haptic_loop_node') as proc:
        assert ros2_tools.wait_for_lines(proc, ['haptic loop:'], START_TIMEOUT), proc.log()
        assert probe.spin_until(lambda: len(states) > 5, 30.0), proc.log()
        x, y = TARGET
        rc, out = ros2_tools.run(
            'ros2 topic pub --once /fivebar/target geometry_msgs/msg/PointStamped '
            f'"{{point: {{x: {x}, y: {y}}}}}"', domain, tmp_path)
        assert rc == 0, out

        def reached():
            if not states:
                return False
            s = states[-1]
            return (abs(s.target.x - x) < 1e-12 and abs(s.target.y - y) < 1e-12
                    and math.hypot(s.end_effector.x - x, s.end_effector.y - y) < TOLERANCE)
        assert probe.spin_until(reached, 60.0), (states[-1] if states else None, proc.log())
        # nothing else in the graph: no kinematics_node, no inverse kinematics service
        names = probe.node.get_node_names()
        assert 'kinematics_node' not in names, names
        services = {name for name, _ in probe.node.get_service_names_and_types()}
        assert '/fivebar/inverse_kinematics' not in services, services
        assert 'not available' not in proc.log(), proc.log()
        rc, text = _stop(proc)
    assert rc == 0, text
    assert 'Traceback' not in text, text


#: (node started, parameter, its spec entry): one of the controller, the hardware, kinematics.
DESCRIBED = [('pid_controller_node', 'kp', PID_SPEC['kp']),
             ('fake_hardware_node', 'rate_hz', LOOP_SPEC['rate_hz']),
             ('kinematics_node', 'singularity_threshold', GEOMETRY_SPEC['singularity_threshold']),
             ('kinematics_node', 'l0', GEOMETRY_SPEC['l0'])]


def test_ros2_param_describe_shows_the_constraints(domain, tmp_path):
    procs = []
    try:
        for package, executable in (('fivebar_controller', 'pid_controller_node'),
                                    ('fivebar_daq', 'fake_hardware_node'),
                                    ('fivebar_kinematics', 'kinematics_node')):
            procs.append(ros2_tools.start(f'ros2 run {package} {executable}', domain,
                                          tmp_path, name=executable))
        for node, name, param in DESCRIBED:
            rc, out = ros2_tools.run(
                f'ros2 param describe /{node} {name} --no-daemon --timeout 60', domain,
                tmp_path, timeout=120.0)
            assert rc == 0, (out, [p.log() for p in procs])
            assert f'Parameter name: {name}' in out and '  Type: double' in out, out
            assert '  Constraints:' in out, out
            assert f'    Min value: {float(param.min)}' in out, out
            assert f'    Max value: {float(param.max)}' in out, out
            assert ('    Read only: true' in out) == param.read_only, out
            assert param.description in out, out
    finally:
        for proc in procs:
            proc.close()
