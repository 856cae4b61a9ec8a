# Parameters of fake_hardware_node (the simulated rig): the defaults, generated from
# fivebar_daq.params.FAKE_HARDWARE_SPEC (a test checks it). Edit a copy and pass it with
#   ros2 run fivebar_daq fake_hardware_node --ros-args --params-file <rig.yaml> --params-file <copy>
# plant.*: the plant model (fivebar_dynamics.params.PLANT_SPEC; the reasoning behind the
# defaults is in the fivebar_daq README), e.g. plant.gravity_direction: [0.0, -1.0] stands the
# rig up.
# The shared rig values (geometry, volts_per_nm, voltage_limit, torque_limit) are not here: they
# come from fivebar_kinematics/config/rig.yaml, which every node loads first (pass it too).
# Everything but diagnostics_period and torque_limit is read on configure (deactivate, clean up,
# change, configure).
/**:
  ros__parameters:
    io_process: true  # run the I/O cycle (read, limits, watchdog, write) in a real-time process of its own that owns the hardware and talks to the node through shared memory (fivebar_daq.rt_loop); false: an I/O thread in the node process (shares the GIL with the executor: for tests with an in-process backend) (read at start only)
    publish_rate_hz: 0.0  # rate of /joint_states; 0: every loop sample (the loop rate), else every n-th sample with n = round(rate_hz / publish_rate_hz) (io_process only) (read on configure) [Hz] range [0, 5000]
    autostart: true  # walk the node to active at start-up (configure, activate); the process exits 1 if that fails (read at start only)
    events_executor: false  # spin rclpy's experimental C++ EventsExecutor instead of the SingleThreadedExecutor (opt-in) (read at start only)
    rate_hz: 200.0  # I/O loop rate (read on configure) [Hz] range [1, 5000]
    command_timeout: 0.05  # watchdog: the output goes to 0 V when no valid effort command arrived for this long (read on configure) [s] range [0.001, 1]
    velocity_filter_cutoff_hz: 20.0  # cutoff of the first-order low-pass on the finite-difference velocity (read on configure) [Hz] range [0.1, 1000]
    diagnostics_period: 1.0  # period of /diagnostics (changeable at runtime) [s] range [0.05, 60]
    realtime_priority: 50  # SCHED_FIFO priority of the I/O loop (as ros2_control; falls back with a warning without CAP_SYS_NICE / rtprio); 0: normal scheduling (read on configure) range [0, 99]
    heartbeat_timeout: 0.2  # the loop process writes 0 V and drops enable when the node's heartbeat in shared memory is older than this (node dead or hung) (read on configure) [s] range [0.005, 2]
    wait_strategy: sleep_spin  # how the loop waits for its next deadline: sleep_spin (sleep until spin_us before it, then spin: the default; on a PREEMPT_RT kernel spin_us can be small) or busy (spin all the idle time: a whole core, SCHED_OTHER; the lowest jitter on a quiet machine, the worst under load) (read on configure) one of sleep_spin, busy
    spin_us: 200.0  # sleep_spin: spin this long before each deadline (read on configure) [us] range [0, 5000]
    cpu: -1  # pin the loop process to this CPU; -1: no pinning (read on configure) range [-1, 1023]
    loop_report_file: ''  # the loop process writes a JSON report of how it ended (state, reason, outputs at exit, counters) to this path; empty: none (read on configure)
    pulses_per_rev: 9750  # encoder pulses per revolution (X4 decoding: 4 counts per pulse) (read on configure) range [1, 1e+07]
    initial_angle_deg: 90.0  # what the encoder counters read at start (the device is placed there by hand) (read on configure) [deg] range [-360, 360]
    seed: 0  # seeds the encoder noise and the plant torque noise: same seed, same run (read on configure) range [0, 1e+09]
    noise: 0.0  # standard deviation of Gaussian noise on each encoder reading (read on configure) [rad] range [0, 0.1]
    io_delay: 0  # I/O periods from a voltage write to the amplifier output (read on configure) range [0, 100]
    sim_clock: realtime  # realtime: the plant advances by the elapsed wall time at each read, as the rig does when a cycle is late; lockstep: one period per read (deterministic, for studies) (read on configure) one of realtime, lockstep
    quantize: true  # report whole encoder counts (2π / (4 pulses_per_rev) rad), like the rig (read on configure)
    initial_angles: [1.5707963267948966, 1.5707963267948966]  # where the mechanism really is at configure (theta1, theta2); the counters read initial_angle_deg there (read on configure) [rad] range [-6.28319, 6.28319]
    sim_device: inprocess  # where the simulated DAQ lives: inprocess (the plant in the loop process; it dies with it) or process (a device process of its own, fivebar_daq.sim_device, that holds the plant, the outputs, the enable line, the counters and the hardware watchdog, and outlives its client: a SIGKILLed loop then leaves the last voltage applied, as on the rig, unless hardware_watchdog_timeout > 0) (read on configure) one of inprocess, process
    sim_device_name: ''  # process: shared-memory name of the device; empty: one device per node process (fivebar_simdev_<node pid>); a fixed name lets a restarted node reconnect to the same device (read on configure)
    sim_device_timeout: 5.0  # process: the device exits when no client has been connected for this long (read on configure) [s] range [0.5, 3600]
    sim_device_rate_hz: 1000.0  # process: the device advances the plant and checks its watchdog at this rate (a reading is at most one device period old) (read on configure) [Hz] range [50, 5000]
    hardware_watchdog_timeout: 0.1  # sim_device process: the emulated device's hardware watchdog, as daq_node's: the device drops the enable line and sets both outputs to 0 V when the loop has not petted it for this long; 0: off (read on configure) [s] range [0, 10]
    fault.encoder_sign: [1, 1]  # simulated wiring fault: counting direction of each encoder as wired (-1: counts backwards, what daq_node encoder_signs undoes); [1, 1]: none (read on configure) range [-1, 1]
    fault.swap_outputs: false  # simulated wiring fault: each analog output drives the other motor's amplifier (what the ao_channels order undoes) (read on configure)
    fault.dead_encoder: -1  # simulated fault: this joint's encoder (0: theta1, 1: theta2) gives no counts; -1: none (read on configure) range [-1, 1]
    fault.dead_amplifier: -1  # simulated fault: this motor's amplifier (0: motor 1, 1: motor 2) gives no torque; -1: none (read on configure) range [-1, 1]
    fault.motor_reversed: [false, false]  # simulated wiring fault per motor: its leads are swapped, its torque acts the other way (read on configure)
    plant.link_mass: [0.012, 0.008, 0.008, 0.012]  # link masses (links 1..4) (read on configure) [kg] range [0.0001, 5]
    plant.link_com: [0.037, 0.06, 0.06, 0.037]  # centre of mass from the proximal joint, along the link (links 1..4) (read on configure) [m] range [0, 1]
    plant.link_inertia: [1.4e-05, 9.6e-06, 9.6e-06, 1.4e-05]  # link inertia about the centre of mass (links 1..4) (read on configure) [kg·m²] range [0, 0.1]
    plant.rotor_inertia: [5.0e-06, 5.0e-06]  # rotor and hub inertia (direct drive) (theta1, theta2) (read on configure) [kg·m²] range [0, 0.01]
    plant.end_effector_mass: 0.005  # point mass at the end-effector (handle) (read on configure) [kg] range [0, 5]
    plant.viscous_friction: [0.0008, 0.0008]  # viscous friction (theta1, theta2) (read on configure) [N·m·s/rad] range [0, 1]
    plant.coulomb_friction: [0.0015, 0.0015]  # kinetic Coulomb friction (theta1, theta2) (read on configure) [N·m] range [0, 1]
    plant.static_friction: [0.0017, 0.0017]  # breakaway friction, >= coulomb_friction (theta1, theta2) (read on configure) [N·m] range [0, 1]
    plant.stick_velocity: 0.001  # Karnopp stick band (read on configure) [rad/s] range [0, 1]
    plant.gravity_direction: [0.0, 0.0]  # in-plane direction of gravity, [0, 0]: none (flat rig); [0, -1]: standing up (read on configure) range [-1000, 1000]
    plant.gravity: 9.81  # magnitude of gravity (read on configure) [m/s²] range [0, 30]
    plant.stop_stiffness: 50.0  # joint-limit stop stiffness (read on configure) [N·m/rad] range [0, 10000]
    plant.stop_damping: 0.1  # joint-limit stop damping (read on configure) [N·m·s/rad] range [0, 100]
    plant.stop_travel: 0.05  # how far a joint presses into its soft stop before the rigid end stop (read on configure) [rad] range [0.001, 0.5]
    plant.stop_restitution: 0.0  # coefficient of restitution of the rigid end stops (joint limits + stop_travel, elbow distance at half the clearance and margin); 0: plastic, 1: elastic (read on configure) range [0, 1]
    plant.elbow_clearance: 0.02  # elbow distance kept above |l2 - l3| + this (soft guard; rigid stop at half of it) (read on configure) [m] range [0.0001, 0.1]
    plant.stretch_margin: 0.002  # elbow distance kept below l2 + l3 - this (soft guard; rigid stop at half of it) (read on configure) [m] range [0.0001, 0.1]
    plant.elbow_stop_stiffness: 3000.0  # elbow guard stiffness (read on configure) [N/m] range [0, 1e+06]
    plant.elbow_stop_damping: 8.0  # elbow guard damping (read on configure) [N·s/m] range [0, 1000]
    plant.min_distal_sine: 0.02  # floor of |sin(psi3 - psi2)| in the velocity ratios (last resort of inspection calls: the rigid elbow stops keep the plant above it) (read on configure) range [0.0001, 0.99]
    plant.substep_hz: 4000.0  # fixed physics rate (read on configure) [Hz] range [2000, 100000]
    plant.max_external_force: 50.0  # largest force of the simulated hand on the end effector (magnitude; the plant saturates at it, fake_hardware_node refuses a message beyond it) (read on configure) [N] range [0, 10000]
    plant.torque_noise: 0.0  # std of a Gaussian disturbance torque per joint and substep (read on configure) [N·m] range [0, 1]
