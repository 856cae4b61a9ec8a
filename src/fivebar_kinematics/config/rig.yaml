# Shared rig values (generated from fivebar_kinematics.params.RIG_SPEC; a test checks it).
# Every node of a session loads this file first (the launch files do; with ros2 run add
# --ros-args --params-file <this file>); nodes report a peer that runs with other values.
# Read-only at runtime: change them here and restart the session.
/**:
  ros__parameters:
    l0: 0.08  # base link O-C [m] range [0.005, 1] (read at start only)
    l1: 0.08  # proximal link of motor 1, O-A [m] range [0.005, 1] (read at start only)
    l2: 0.12  # distal link A-E [m] range [0.005, 1] (read at start only)
    l3: 0.12  # distal link B-E [m] range [0.005, 1] (read at start only)
    l4: 0.08  # proximal link of motor 2, C-B [m] range [0.005, 1] (read at start only)
    fk_mode: 1  # forward kinematics assembly: +1 E left of A->B (thesis, y > 0), -1 the other one of 1, -1 (read at start only)
    elbow1: 1  # inverse kinematics branch of chain 1 (+1: thesis, elbows out) one of 1, -1 (read at start only)
    elbow2: -1  # inverse kinematics branch of chain 2 (-1: thesis, elbows out) one of 1, -1 (read at start only)
    theta1_min: 0.3490658503988659  # lower joint limit of theta1 [rad] range [-6.28319, 6.28319] (read at start only)
    theta1_max: 3.490658503988659  # upper joint limit of theta1 [rad] range [-6.28319, 6.28319] (read at start only)
    theta2_min: -0.3490658503988659  # lower joint limit of theta2 [rad] range [-6.28319, 6.28319] (read at start only)
    theta2_max: 2.792526803190927  # upper joint limit of theta2 [rad] range [-6.28319, 6.28319] (read at start only)
    singularity_threshold: 0.05  # flag a configuration near-singular below this sine range [0, 0.99] (read at start only)
    volts_per_nm: 91.35  # amplifier gain in torque mode (volts per N·m at the motor shaft) [V/(N·m)] range [1, 1000] (read at start only)
    voltage_limit: 9.5  # analog output clamp, symmetric [V] range [0.1, 10] (read at start only)
    torque_limit: 0.1  # torque limit of every output, at most voltage_limit / volts_per_nm [N·m] range [0.001, 1]
