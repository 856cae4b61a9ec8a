"""
The demo session of ``make demo`` (``scripts/demo.py`` is a thin wrapper around :func:`main`).

Brings up fake_hardware_node, kinematics_node and pid_controller_node as separate processes
(their installed executables, as ``ros2 run`` starts them, each with the shared rig file
``fivebar_kinematics/config/rig.yaml``), records the session topics with record_session, calls
both kinematics services on the thesis' reference points, runs the thesis step (90°/90° home
-> (0.04, 0.0731) m) and a short tour of further targets across the workspace, stops
everything with SIGINT, checks that every process exited cleanly with the outputs safe, runs
analyze_session on the bag and prints the metrics table and the paths.

The network rule holds: ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and a ROS_DOMAIN_ID of its own
(default 7, outside the range the test harness hands out). Processes are supervised by
:mod:`fivebar_bringup.processes` (sessions of their own, readiness polled, always stopped).
"""

import argparse
import math
import os
import signal
import subprocess
import sys
import time

from fivebar_bringup.processes import call_service, executable_path, NodeProcess, spin_until
from fivebar_parameters.spec import yaml_value

DEFAULT_TOUR = '0.04,0.0731;0.0,0.12;0.08,0.12;0.04,0.16'
HOLD_S = 6.0  # time given to each target after it is accepted (s)


def parse_targets(text):
    """Parse ``"x,y;x,y"`` (m) into a list of points."""
    points = []
    for chunk in text.split(';'):
        if chunk.strip():
            x, y = (float(v) for v in chunk.split(','))
            points.append((x, y))
    if not points:
        raise argparse.ArgumentTypeError('no targets')
    return points


def ros_args(params_file, params):
    """Return ``--ros-args`` loading ``params_file`` then setting ``params`` ({name: value})."""
    args = ['--ros-args', '--params-file', params_file]
    for name, value in params.items():
        args += ['-p', f'{name}:={yaml_value(value)}']
    return args


def main(argv=None):
    """Run the demo session; return the exit code."""
    parser = argparse.ArgumentParser(
        prog='demo',
        description='One simulated session of the thesis device, recorded and analysed.')
    parser.add_argument('--targets', type=parse_targets, default=parse_targets(DEFAULT_TOUR),
                        help=f'targets "x,y;x,y" in m (default "{DEFAULT_TOUR}")')
    parser.add_argument('--hold', type=float, default=HOLD_S, help='seconds per target')
    parser.add_argument('--kp', type=float, default=None)
    parser.add_argument('--ki', type=float, default=None)
    parser.add_argument('--kd', type=float, default=None)
    parser.add_argument('--approach', choices=('step', 'min_jerk'), default=None)
    parser.add_argument('--rate-hz', type=float, default=None, help='I/O loop rate (Hz)')
    parser.add_argument('--out', default=os.path.join(os.getcwd(), 'demo_output'),
                        help='directory for the bag and the analysis (default ./demo_output)')
    args = parser.parse_args(argv)

    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    os.environ.setdefault('ROS_DOMAIN_ID', '7')
    os.environ['PYTHONUNBUFFERED'] = '1'

    from ament_index_python.packages import get_package_share_directory
    from fivebar_kinematics.rig import HOME_ANGLES
    from fivebar_msgs.msg import ControllerState
    from fivebar_msgs.srv import ForwardKinematics, InverseKinematics
    from geometry_msgs.msg import PointStamped
    import rclpy
    from rclpy.qos import QoSDurabilityPolicy, QoSProfile, QoSReliabilityPolicy

    env = dict(os.environ)
    os.makedirs(args.out, exist_ok=True)
    bag = os.path.join(args.out, time.strftime('session_%Y_%m_%d-%H_%M_%S'))
    controller_params = {k: v for k, v in (('kp', args.kp), ('ki', args.ki), ('kd', args.kd),
                                           ('approach', args.approach)) if v is not None}
    hardware_params = {'rate_hz': args.rate_hz} if args.rate_hz else {}
    rig_file = os.path.join(get_package_share_directory('fivebar_kinematics'), 'config',
                            'rig.yaml')
    print(f'fivebar demo: ROS_DOMAIN_ID={env["ROS_DOMAIN_ID"]}, discovery on localhost only')

    procs = {name: NodeProcess(name) for name in
             ('fake_hardware_node', 'kinematics_node', 'pid_controller_node', 'record_session')}
    rclpy.init()
    node = rclpy.create_node('fivebar_demo')
    failures = []
    try:
        procs['fake_hardware_node'].start('fivebar_daq', 'fake_hardware_node',
                                          ros_args(rig_file, hardware_params), env=env)
        procs['kinematics_node'].start('fivebar_kinematics', 'kinematics_node',
                                       ros_args(rig_file, {}), env=env)
        procs['pid_controller_node'].start('fivebar_controller', 'pid_controller_node',
                                           ros_args(rig_file, controller_params), env=env)
        procs['record_session'].start('fivebar_bringup', 'record_session', env=env,
                                      args=['-o', bag])
        qos = QoSProfile(depth=10, reliability=QoSReliabilityPolicy.RELIABLE,
                         durability=QoSDurabilityPolicy.VOLATILE)  # as `ros2 topic pub`
        target_pub = node.create_publisher(PointStamped, '/fivebar/target', qos)
        states = []
        node.create_subscription(ControllerState, '/fivebar/controller_state',
                                 states.append, 50)
        ready = spin_until(
            node, lambda: len(states) > 20 and target_pub.get_subscription_count() >= 2, 30)
        if not ready:
            raise RuntimeError('the graph did not come up in 30 s:\n' + '\n'.join(
                f'--- {n}\n{p.log()[-1500:]}' for n, p in procs.items()))
        print('graph up: fake_hardware_node, kinematics_node, pid_controller_node, '
              f'record_session -> {bag}')

        # The kinematics services on the thesis' reference points (sec. 2.3, 3.1).
        fk = node.create_client(ForwardKinematics, '/fivebar/forward_kinematics')
        ik = node.create_client(InverseKinematics, '/fivebar/inverse_kinematics')
        request = ForwardKinematics.Request()
        request.motor_angles = list(HOME_ANGLES)
        answer = call_service(node, fk, request)
        print(f'FK(90°, 90°)          = ({answer.end_effector.x:.4f}, '
              f'{answer.end_effector.y:.4f}) m    [thesis: (0.0400, 0.1931)]')
        for point, thesis in (((0.04, 0.0731), '(155.86°, 24.14°)'),
                              ((0.04, 0.1931), '(90.075°, 89.925°)')):
            request = InverseKinematics.Request()
            request.target.x, request.target.y = point
            answer = call_service(node, ik, request)
            q = [math.degrees(v) for v in answer.motor_angles]
            print(f'IK({point[0]:.4f}, {point[1]:.4f}) = ({q[0]:.3f}°, {q[1]:.3f}°)   '
                  f'[thesis: {thesis}], cond(J) = {answer.condition_number:.2f}')
        request = InverseKinematics.Request()
        request.target.x, request.target.y = (0.04, 0.3)
        answer = call_service(node, ik, request)
        print(f'IK(0.0400, 0.3000) refused: {answer.message}')

        for i, (x, y) in enumerate(args.targets):
            msg = PointStamped()
            msg.header.frame_id = 'fivebar_base'
            msg.point.x, msg.point.y = x, y

            def accepted():
                return (abs(states[-1].target.x - x) < 1e-12
                        and abs(states[-1].target.y - y) < 1e-12)
            deadline = time.monotonic() + 5
            while not accepted() and time.monotonic() < deadline:
                msg.header.stamp = node.get_clock().now().to_msg()
                target_pub.publish(msg)
                spin_until(node, accepted, 0.5)
            if not accepted():
                failures.append(f'target ({x}, {y}) not accepted')
                continue
            spin_until(node, lambda: False, args.hold)
            s = states[-1]
            err = 1000 * math.hypot(s.cartesian_error.x, s.cartesian_error.y)
            print(f'target {i + 1}/{len(args.targets)} ({x:.4f}, {y:.4f}) m: end-effector '
                  f'({s.end_effector.x:.4f}, {s.end_effector.y:.4f}) m, error {err:.3f} mm '
                  f'after {args.hold:.0f} s')
    except Exception as exc:  # noqa: B902  (report, then stop everything below)
        failures.append(f'{type(exc).__name__}: {exc}')
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
        # Stop in the order a user would: controller, hardware (outputs to 0 V), recorder.
        for name in ('pid_controller_node', 'kinematics_node', 'fake_hardware_node',
                     'record_session'):
            proc = procs[name]
            if proc.process is None:
                continue
            try:
                rc = proc.stop(sig=signal.SIGINT, timeout=15)
                if rc != 0:
                    failures.append(f'{name} exited with {rc}:\n{proc.log()[-1500:]}')
                if name == 'fake_hardware_node':
                    safe = [line for line in proc.log().splitlines() if 'outputs safe' in line]
                    if not safe:
                        failures.append('fake_hardware_node did not report safe outputs')
                    print('fake_hardware_node stopped: '
                          f'{safe[-1].split("]: ")[-1] if safe else "?"}')
                if name == 'record_session':
                    print(proc.log().strip().splitlines()[-1] if proc.log().strip() else '')
            finally:
                proc.close()
    if failures:
        print('demo FAILED:\n  ' + '\n  '.join(failures), file=sys.stderr)
        return 1

    analysis = os.path.join(args.out, os.path.basename(bag) + '_analysis')
    rc = subprocess.call([executable_path('fivebar_bringup', 'analyze_session'), bag,
                          '--out', analysis])
    if rc != 0:
        print(f'demo FAILED: analyze_session exited with {rc}', file=sys.stderr)
        return 1
    print(f'\nbag:      {bag}\nanalysis: {analysis}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
