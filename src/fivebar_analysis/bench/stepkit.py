"""
The step through the ROS graph shared by the benches (bench_tuning, bench_ros_transport).

:func:`run_step` starts the bench's node processes in a test domain of their own and a probe
node (``/fivebar/controller_state`` into a list, ``/joint_states`` to the bench's callback,
publishing ``/fivebar/target``); :func:`take_target` waits for the graph and sends the step's
target until the controller shows it; the states are recorded for the step's duration and
every process is stopped on the way out. On the test harness (:mod:`fivebar_testing.harness`).
"""

import time

from fivebar_analysis.offline import Run
from fivebar_testing import harness as testing
import numpy as np

#: Controller states that show the graph up.
UP_STATES = 20
#: Seconds the target is republished for before the controller is said not to take it.
TAKE_TIMEOUT = 15.0


def proc_logs(procs):
    """Return the tails of the processes' logs, for an error message."""
    return '\n'.join(f'--- {p.name}\n{p.log()[-3000:]}' for p in procs)


def take_target(node, pub, states, target, procs, timeout, log, up_line):
    """
    Wait for the graph, then publish ``target`` until a controller state shows it.

    ``states``: the list the probe's ControllerState subscription appends to; ``pub``: a
    PointStamped publisher on ``/fivebar/target``; ``up_line(n)``: the progress line once
    ``n`` states came. Returns the index in ``states`` of the first state with the target;
    RuntimeError (with the processes' logs) when the graph does not come up in ``timeout`` s
    or the controller never takes the target.
    """
    from geometry_msgs.msg import PointStamped

    if not testing.spin_until(node, lambda: len(states) > UP_STATES, timeout, interval=0.01):
        raise RuntimeError(f'the graph did not come up in {timeout:g} s\n{proc_logs(procs)}')
    log(up_line(len(states)))

    def first_with_target():
        for i, m in enumerate(states):
            if abs(m.target.x - target[0]) < 1e-9 and abs(m.target.y - target[1]) < 1e-9:
                return i
        return None

    msg = PointStamped()
    msg.header.frame_id = 'fivebar_base'
    msg.point.x, msg.point.y = float(target[0]), float(target[1])
    deadline = time.monotonic() + TAKE_TIMEOUT
    while first_with_target() is None and time.monotonic() < deadline:
        pub.publish(msg)
        testing.spin_until(node, lambda: first_with_target() is not None, 0.5, interval=0.01)
    start = first_with_target()
    if start is None:
        raise RuntimeError(f'the controller never took the target\n{proc_logs(procs)}')
    return start


def stamp(msg):
    """Return a message's header stamp in seconds."""
    return msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec


def run_step(starts, node_name, on_joint_state, target, duration, timeout, log, up_line,
             taken_line=None):
    """
    Run one step through a graph of node processes; return ``(pre, states)``.

    ``starts``: one callable a process, ``start(proc, env)`` (``env``: the test domain's);
    ``on_joint_state``: the probe's ``/joint_states`` callback; ``up_line(n)``: the progress
    line once the graph is up; ``taken_line``: logged once the target is taken. ``states``: the
    controller states from the first one with the target on, at least ``duration`` s of stamps;
    ``pre``: the state before it. RuntimeError with the logs when the graph does not come up,
    the target is not taken, the recording falls short or a process dies.
    """
    from fivebar_msgs.msg import ControllerState
    from geometry_msgs.msg import PointStamped
    import rclpy
    from rclpy.qos import QoSDurabilityPolicy, QoSProfile, QoSReliabilityPolicy
    from sensor_msgs.msg import JointState

    domain = testing.setup_test_domain()
    env = testing.ros_env(domain)
    procs = [testing.NodeProcess() for _ in starts]
    states = []
    node = None
    rclpy.init()
    try:
        for proc, start_proc in zip(procs, starts):
            start_proc(proc, env)
        node = rclpy.create_node(node_name)
        node.create_subscription(ControllerState, '/fivebar/controller_state', states.append,
                                 QoSProfile(depth=1000))
        node.create_subscription(JointState, '/joint_states', on_joint_state,
                                 QoSProfile(depth=1000))
        pub = node.create_publisher(PointStamped, '/fivebar/target', QoSProfile(
            depth=10, reliability=QoSReliabilityPolicy.RELIABLE,
            durability=QoSDurabilityPolicy.VOLATILE))
        start = take_target(node, pub, states, target, procs, timeout, log,
                            lambda n: up_line(domain, n))
        s0 = states[start].header.stamp

        def recorded():
            last = states[-1].header.stamp
            return (last.sec - s0.sec) + 1e-9 * (last.nanosec - s0.nanosec) >= duration

        if taken_line:
            log(taken_line)
        if not testing.spin_until(node, recorded, duration * 3.0 + 10.0, interval=0.01):
            raise RuntimeError(f'recording did not reach {duration:g} s\n{proc_logs(procs)}')
        for proc in procs:
            if not proc.alive():
                raise RuntimeError(f'{proc.name} died during the run\n{proc_logs(procs)}')
        pre = states[start - 1] if start > 0 else states[start]
        return pre, list(states[start:])
    finally:
        for proc in reversed(procs):
            proc.close()
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()


def states_to_run(states, config, target, start_angles, desired_angles, rate_hz, label):
    """Convert recorded ControllerState messages (target already set) into a :class:`Run`."""
    t = np.array([stamp(m) for m in states])
    t = t - t[0]

    def pairs(get):
        return np.array([get(m) for m in states], dtype=float)

    return Run(label=label, config=config, target=tuple(target),
               start_angles=tuple(start_angles), desired_angles=tuple(desired_angles),
               rate_hz=rate_hz, t=t,
               q=pairs(lambda m: m.measured), qd=pairs(lambda m: m.velocity),
               desired=pairs(lambda m: m.desired), error=pairs(lambda m: m.error),
               torque=pairs(lambda m: m.torque), voltage=pairs(lambda m: m.voltage),
               saturated=np.array([list(m.saturated) for m in states], dtype=bool),
               end_effector=pairs(lambda m: (m.end_effector.x, m.end_effector.y)),
               cartesian_error=pairs(lambda m: (m.cartesian_error.x, m.cartesian_error.y)),
               source='ros')
