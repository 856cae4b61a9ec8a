#!/usr/bin/env python3
"""
`make demo`: one whole simulated session of the thesis device, recorded and analysed.

Brings up fake_hardware_node, kinematics_node and pid_controller_node as separate processes
(their installed executables, as ``ros2 run`` starts them), records the session topics with
record_session, calls both kinematics services on the thesis' reference points, runs the
thesis step (90°/90° home -> (0.04, 0.0731) m) and a short tour of further targets across the
workspace, stops everything with SIGINT, checks that every process exited cleanly with the
outputs safe, runs analyze_session on the bag and prints the metrics table and the paths.

Run it through ``make demo`` (which sets up, builds and sources the workspace) or, in a
sourced shell, ``python scripts/demo.py [--targets "x,y;x,y"] [--kp ..] [--out DIR]``.
The network rule holds: ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and a ROS_DOMAIN_ID of its own.
The session itself is :mod:`fivebar_bringup.demo` (installed with the workspace).
"""

import sys

from fivebar_bringup.demo import main

if __name__ == '__main__':
    sys.exit(main())
