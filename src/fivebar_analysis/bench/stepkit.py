"""
The step through the ROS graph shared by the benches (bench_tuning, bench_ros_transport).

A bench starts its node processes and its probe node (subscribed to
``/fivebar/controller_state`` into a list, publishing ``/fivebar/target``), then
:func:`take_target` waits for the graph and sends the step's target until the controller
shows it. On the test harness (:mod:`fivebar_testing.harness`).
"""

import time

from fivebar_testing import harness as testing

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
