# Parameters of fivebar_controller's pid_controller_node and force_controller_node (generated
# from fivebar_controller.params.CONTROLLER_SPEC; a test checks it), with their defaults, units
# and ranges. The shared rig values (geometry, volts_per_nm, voltage_limit, torque_limit) are in
# fivebar_kinematics/config/rig.yaml: load that first, then this file or your overrides:
#   ros2 run fivebar_controller pid_controller_node --ros-args --params-file <rig.yaml> \
#       --params-file <this file>
# Everything but plant.* and autostart can be changed at runtime (`ros2 param set`); a value
# outside its range, or a haptic effect outside the passivity bound, is refused with the reason
# and changes nothing. This file sets mode: position; force_controller_node starts in force
# only when no file sets mode.
/**:
  ros__parameters:
    kp: 0.06  # proportional gain [N·m/rad] range [0, 100]
    ki: 0.04  # integral gain [N·m/(rad·s)] range [0, 1000]
    kd: 0.01  # derivative gain [N·m·s/rad] range [0, 10]
    derivative_on: measurement  # derivative source (error: the thesis; measurement: no kick when the target jumps) one of error, measurement
    derivative_filter_tau: 0.0  # first-order derivative filter time constant, 0: off [s] range [0, 1]
    anti_windup: conditional  # anti-windup (none: the thesis) one of none, conditional, back_calculation
    kaw: 10.0  # back-calculation tracking gain (0.1 s time constant) [1/s] range [0, 10000]
    integral_limit: 1000.0  # bound on |integral of the error|; the default never binds (the whole joint range for a whole 20 s run is 126 rad·s; the thesis has no bound) but keeps the integral finite [rad·s] range [0, 10000]
    max_gap: 0.025  # a step between two joint-state stamps longer than this is a gap (hardware restart, stopped process, lost samples): nothing of it is integrated, the integral restarts its time base bumplessly (5 periods at 200 Hz) [s] range [0.002, 1]
    mode: position  # control mode; switching at runtime cross-fades the torque (force_controller_node starts in force) one of idle, position, force
    switch_time: 0.1  # torque cross-fade time when the mode changes [s] range [0, 10]
    approach: step  # how a Cartesian target is reached (step: the thesis; min_jerk: straight path with a speed limit) one of step, min_jerk
    approach_speed: 0.05  # peak end-effector speed of the min_jerk approach [m/s] range [0.001, 1]
    inertia_reference: 0.0  # inertia scheduling of the position PID: its output is multiplied by M(q)/inertia_reference (M: the plant.* mass matrix at the measured posture), so the gains act as on a joint of this inertia everywhere; 0: off (the thesis) [kg·m²] range [0, 0.01]
    feedforward: 0.0  # model feed-forward of the position mode along a min_jerk path (share of M(q)·q̈_d + viscous·q̇_d + Coulomb·sign(q̇_d) of the plant.* model added to the PID; 0: off, the thesis) range [0, 1]
    max_state_age: 0.1  # joint states older than this get zero torque (and the integral is held); no joint state for this long while active: warned and reported in /diagnostics [s] range [0.001, 1]
    force_command_timeout: 0.5  # a force command (/fivebar/force_command) older than this renders zero force; re-send it to keep it (a mode switch also zeroes it) [s] range [0.01, 10]
    autostart: true  # walk the lifecycle to active at start (false: configure and activate through the lifecycle services) (read at start only)
    require_commissioning: false  # refuse to activate unless the commissioning result commissioning_file says passed (ros2 run fivebar_bringup commission); false: waived (the simulated sessions; rig.launch.py sets true); checked on activate
    commissioning_file: ~/.ros/fivebar/commissioning.yaml  # the commissioning result file (YAML) the gate reads; ~ and $VARS expanded
    spring.enabled: false  # Cartesian spring-damper to spring.anchor on/off
    spring.anchor: [0.04, 0.16]  # spring anchor point [x, y] (fivebar_base) [m] range [-2, 2]
    spring.stiffness: 3.0  # spring stiffness [N/m] range [0, 10000]
    spring.damping: 0.01  # spring damping [N·s/m] range [0, 100]
    wall.enabled: false  # virtual wall (half-plane) on/off
    wall.normal: [0.0, 1.0]  # wall normal [x, y] pointing into free space (normalised; nonzero) range [-1000, 1000]
    wall.offset: 0.17  # wall surface: free space is normal·p >= offset [m] range [-2, 2]
    wall.stiffness: 8.0  # wall stiffness [N/m] range [0, 10000]
    wall.damping: 0.02  # wall damping, in contact only [N·s/m] range [0, 100]
    boundary.enabled: false  # soft wall a margin inside the reachable workspace on/off
    boundary.margin: 0.002  # boundary band width; home is 2.8 mm inside the reach [m] range [0, 0.1]
    boundary.stiffness: 3.0  # boundary stiffness [N/m] range [0, 10000]
    boundary.damping: 0.01  # boundary damping [N·s/m] range [0, 100]
    viscous.damping: 0.0  # viscous field F = -B·v everywhere, 0: off [N·s/m] range [0, 100]
    compensation.gravity: 0.0  # gravity feed-forward gain (plant.* model) range [0, 1]
    compensation.friction: 0.0  # friction feed-forward gain (plant.* model); removes that share of the damping walls rely on range [0, 1]
    singularity_policy: scale  # near a singularity (scale: fade to 0 inside the flagged zone; refuse: zero torque there) one of scale, refuse
    control_rate_hz: 200.0  # loop rate the passivity check assumes (set it to the DAQ's rate_hz; at most the DAQ's highest rate, and once the joint-state rate is measured at most that over 0.9; a change re-runs the passivity check of every effect) [Hz] range [1, 5000]
    passivity.delay_samples: 1  # periods of delay the passivity check assumes (1 across processes, 0 in-process) range [0, 10]
    passivity.velocity_cutoff_hz: 20.0  # velocity filter cutoff the check assumes (the DAQ's velocity_filter_cutoff_hz, whose range this is) [Hz] range [0.1, 1000]
    passivity.wall_depth: 0.03  # band behind a wall over which its damping is taken [m] range [0, 0.5]
    passivity.layer: false  # time-domain passivity layer (observer + variable damping, docs/stability.md) on/off; on: stiffness beyond the passivity bound up to passivity.max_stiffness is accepted and rendered with passivity control
    passivity.max_stiffness: 3000.0  # with the layer on: the stiffest effect accepted (further capped by the device: the torque-limited force over 10 encoder counts) [N/m] range [0, 10000]
    passivity.max_damping: 20.0  # with the layer on: the passivity controller's largest damping (further capped by the device's mass, loop rate and delay) [N·s/m] range [0, 100]
    plant.link_mass: [0.012, 0.008, 0.008, 0.012]  # link masses (links 1..4) [kg] range [0.0001, 5] (read at start only)
    plant.link_com: [0.037, 0.06, 0.06, 0.037]  # centre of mass from the proximal joint, along the link (links 1..4) [m] range [0, 1] (read at start only)
    plant.link_inertia: [1.4e-05, 9.6e-06, 9.6e-06, 1.4e-05]  # link inertia about the centre of mass (links 1..4) [kg·m²] range [0, 0.1] (read at start only)
    plant.rotor_inertia: [5.0e-06, 5.0e-06]  # rotor and hub inertia (direct drive) (theta1, theta2) [kg·m²] range [0, 0.01] (read at start only)
    plant.end_effector_mass: 0.005  # point mass at the end-effector (handle) [kg] range [0, 5] (read at start only)
    plant.viscous_friction: [0.0008, 0.0008]  # viscous friction (theta1, theta2) [N·m·s/rad] range [0, 1] (read at start only)
    plant.coulomb_friction: [0.0015, 0.0015]  # kinetic Coulomb friction (theta1, theta2) [N·m] range [0, 1] (read at start only)
    plant.static_friction: [0.0017, 0.0017]  # breakaway friction, >= coulomb_friction (theta1, theta2) [N·m] range [0, 1] (read at start only)
    plant.stick_velocity: 0.001  # Karnopp stick band [rad/s] range [0, 1] (read at start only)
    plant.gravity_direction: [0.0, 0.0]  # in-plane direction of gravity, [0, 0]: none (flat rig); [0, -1]: standing up range [-1000, 1000] (read at start only)
    plant.gravity: 9.81  # magnitude of gravity [m/s²] range [0, 30] (read at start only)
    plant.stop_stiffness: 50.0  # joint-limit stop stiffness [N·m/rad] range [0, 10000] (read at start only)
    plant.stop_damping: 0.1  # joint-limit stop damping [N·m·s/rad] range [0, 100] (read at start only)
    plant.stop_travel: 0.05  # how far a joint presses into its soft stop before the rigid end stop [rad] range [0.001, 0.5] (read at start only)
    plant.stop_restitution: 0.0  # coefficient of restitution of the rigid end stops (joint limits + stop_travel, elbow distance at half the clearance and margin); 0: plastic, 1: elastic range [0, 1] (read at start only)
    plant.elbow_clearance: 0.02  # elbow distance kept above |l2 - l3| + this (soft guard; rigid stop at half of it) [m] range [0.0001, 0.1] (read at start only)
    plant.stretch_margin: 0.002  # elbow distance kept below l2 + l3 - this (soft guard; rigid stop at half of it) [m] range [0.0001, 0.1] (read at start only)
    plant.elbow_stop_stiffness: 3000.0  # elbow guard stiffness [N/m] range [0, 1e+06] (read at start only)
    plant.elbow_stop_damping: 8.0  # elbow guard damping [N·s/m] range [0, 1000] (read at start only)
    plant.min_distal_sine: 0.02  # floor of |sin(psi3 - psi2)| in the velocity ratios (last resort of inspection calls: the rigid elbow stops keep the plant above it) range [0.0001, 0.99] (read at start only)
    plant.substep_hz: 4000.0  # fixed physics rate [Hz] range [2000, 100000] (read at start only)
    plant.max_external_force: 50.0  # largest force of the simulated hand on the end effector (magnitude; the plant saturates at it, fake_hardware_node refuses a message beyond it) [N] range [0, 10000] (read at start only)
    plant.torque_noise: 0.0  # std of a Gaussian disturbance torque per joint and substep [N·m] range [0, 1] (read at start only)
