#!/usr/bin/env python3
"""
Benchmark of the kinematics library and the kinematics node (prints figures, asserts nothing).

* vectorized forward/inverse kinematics and Jacobian over N (default 10^6) configurations of
  the reachable workspace, in points per second (goal: >= 5e6 FK/s);
* scalar call latency (µs per call) of ``forward``, ``inverse``, ``jacobian``,
  ``solve_forward`` and ``solve_inverse`` (the array functions and the checked calls on one
  configuration), and of the plain-float path: ``chain`` (``make_chain``, the loop closure the
  plant's hot loop calls) and ``point`` (derived from it, the control loops' fast path);
* when the workspace is sourced (``fivebar_msgs`` importable and ``kinematics_node`` installed):
  service round-trip latency p50/p99 over ``--calls`` (default 1000) calls of each service,
  against a node this script starts itself with ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and
  a domain id of its own (goal: p50 <= 1 ms).

Usage: ``python3 bench/bench_kinematics.py [--points N] [--calls N] [--no-service]``.
"""

import argparse
import math
import os
import platform
import sys
import time

import numpy as np

try:
    from fivebar_kinematics.kinematics import FiveBarKinematics
except ImportError:  # run from a source checkout without the workspace sourced
    sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), '..'))
    from fivebar_kinematics.kinematics import FiveBarKinematics


def best_rate(fn, n_points, repeat=3):
    """Return the best points/s of ``repeat`` runs of ``fn()`` over ``n_points`` points."""
    best = math.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return n_points / best


def scalar_latency_us(fn, calls=2000, repeat=3):
    """Return the best mean time per call of ``fn()`` in µs over ``repeat`` batches."""
    best = math.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(calls):
            fn()
        best = min(best, (time.perf_counter() - t0) / calls)
    return best * 1e6


def workspace_samples(kin, n, seed=0):
    """Return ``n`` motor configurations inside the joint limits and their end-effector points."""
    rng = np.random.default_rng(seed)
    (lo1, hi1), (lo2, hi2) = kin.geometry.joint_limits
    theta = rng.uniform([lo1, lo2], [hi1, hi2], size=(2 * n, 2))
    points = kin.forward(theta)
    ok = np.all(np.isfinite(points), axis=-1)
    theta, points = theta[ok][:n], points[ok][:n]
    while len(theta) < n:  # practically never: most of the box assembles
        extra_theta, extra_points = workspace_samples(kin, n - len(theta), seed + 1)
        theta = np.concatenate((theta, extra_theta))
        points = np.concatenate((points, extra_points))
    return theta, points


def library_figures(n_points):
    """Measure the library; return a list of (what, value, unit) rows."""
    kin = FiveBarKinematics()
    theta, points = workspace_samples(kin, n_points)
    rows = [
        (f'forward, vectorized, {n_points:,} points',
         best_rate(lambda: kin.forward(theta), n_points), 'points/s'),
        (f'inverse, vectorized, {n_points:,} points',
         best_rate(lambda: kin.inverse(points), n_points), 'points/s'),
        (f'jacobian, vectorized, {n_points:,} points',
         best_rate(lambda: kin.jacobian(theta), n_points), 'points/s'),
    ]
    t = [math.radians(90.0), math.radians(90.0)]
    p = [0.04, 0.0731]
    t1, t2 = t
    for name, fn in (('chain (plain floats)', lambda: kin.chain(t1, t2)),
                     ('point (plain floats)', lambda: kin.point(t1, t2)),
                     ('forward', lambda: kin.forward(t)),
                     ('inverse', lambda: kin.inverse(p)),
                     ('jacobian', lambda: kin.jacobian(t)),
                     ('solve_forward', lambda: kin.solve_forward(t)),
                     ('solve_inverse', lambda: kin.solve_inverse(p))):
        rows.append((f'{name}, one call', scalar_latency_us(fn), 'µs'))
    return rows


def service_figures(calls):
    """Start a kinematics_node, time ``calls`` round trips of each service; return rows."""
    try:
        from fivebar_testing import harness as testing
        from fivebar_msgs.srv import ForwardKinematics, InverseKinematics
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
    except ImportError as exc:
        return [('service round trip', f'skipped ({exc}; source the workspace)', '')]
    domain = testing.setup_test_domain()  # LOCALHOST discovery and a domain id of our own
    rows = []
    with testing.NodeProcess('bench_kinematics_node') as proc:
        proc.start('fivebar_kinematics', 'kinematics_node', env=testing.ros_env(domain))
        if not proc.wait_for_log('kinematics ready', 30.0):
            return [('service round trip', 'kinematics_node did not start', '')]
        context = rclpy.Context()
        rclpy.init(context=context)
        try:
            node = rclpy.create_node('bench_kinematics_client', context=context)
            executor = SingleThreadedExecutor(context=context)
            executor.add_node(node)
            for srv_type, name, fill in (
                    (InverseKinematics, '/fivebar/inverse_kinematics', _fill_inverse),
                    (ForwardKinematics, '/fivebar/forward_kinematics', _fill_forward)):
                client = node.create_client(srv_type, name)
                deadline = time.monotonic() + 30.0
                while not client.wait_for_service(timeout_sec=0.2):
                    if time.monotonic() > deadline or not proc.alive():
                        return rows + [(f'{name} round trip', 'node did not come up', '')]
                request = fill(srv_type.Request())
                for _ in range(50):  # warm-up (discovery, first allocations)
                    _call(executor, client, request)
                samples = np.array([_call(executor, client, request) for _ in range(calls)])
                rows.append((f'{name} round trip p50 ({calls} calls)',
                             np.percentile(samples, 50) * 1e3, 'ms'))
                rows.append((f'{name} round trip p99 ({calls} calls)',
                             np.percentile(samples, 99) * 1e3, 'ms'))
                node.destroy_client(client)
            executor.shutdown()
            node.destroy_node()
        finally:
            rclpy.try_shutdown(context=context)
    return rows


def _fill_inverse(request):
    request.target.x, request.target.y = 0.04, 0.0731
    return request


def _fill_forward(request):
    request.motor_angles = [math.radians(90.0), math.radians(90.0)]
    return request


def _call(executor, client, request):
    """
    Return the round-trip time (s) of one service call; raise if it fails.

    Spins with ``spin_once`` until the future is done: rclpy's ``spin_until_future_complete``
    adds about 10 ms of its own per call (measured here), which would swamp the figure.
    """
    t0 = time.perf_counter()
    deadline = t0 + 5.0
    future = client.call_async(request)
    while not future.done() and time.perf_counter() < deadline:
        executor.spin_once(timeout_sec=0.1)
    elapsed = time.perf_counter() - t0
    if not future.done():
        client.remove_pending_request(future)
        raise RuntimeError(f'{client.srv_name}: no answer in 5 s')
    if not future.result().success:
        raise RuntimeError(f'{client.srv_name} failed: {future.result().message}')
    return elapsed


def print_table(rows):
    """Print the rows as an aligned table."""
    width = max(len(what) for what, _, _ in rows)
    for what, value, unit in rows:
        if isinstance(value, float):
            text = f'{value:14.3e}' if unit == 'points/s' else f'{value:14.3f}'
        else:
            text = f'{value:>14}'
        print(f'{what:<{width}}  {text} {unit}')


def main(argv=None):
    """Run the benchmark and print the table."""
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument('--points', type=int, default=10 ** 6,
                        help='configurations for the vectorized figures (default 1e6)')
    parser.add_argument('--calls', type=int, default=1000,
                        help='service calls per service (default 1000)')
    parser.add_argument('--no-service', action='store_true',
                        help='skip the service round-trip figures')
    args = parser.parse_args(argv)
    print(f'# fivebar_kinematics bench: python {platform.python_version()}, numpy '
          f'{np.__version__}, {os.cpu_count()} CPUs, {platform.machine()}, load average '
          f'{os.getloadavg()[0]:.2f} at start')
    rows = library_figures(args.points)
    if not args.no_service:
        rows += service_figures(args.calls)
    print_table(rows)
    print(f'# load average {os.getloadavg()[0]:.2f} at end (figures are best-of/percentiles; '
          'other load on the machine slows them)')
    return 0


if __name__ == '__main__':
    sys.exit(main())
