# Position controller tuned by `ros2 run fivebar_bringup tune`
# (2026-12-18 18:40 UTC) from the plant defaults.
# fivebar_analysis.tuning: inertia-scheduled PID (gains at inertia_reference) with the
# model feed-forward along a min_jerk path. Load it after the rig file:
#   ros2 run fivebar_controller pid_controller_node --ros-args --params-file <this>
# Worst margins over the +-30 % inertia/friction corners: GM 10.9 dB
# (the gain may also drop 44.6 dB), PM 46.6 deg, crossover
# up to 46 rad/s (one period of delay at 200 Hz).
# Predicted thesis step (offline): 2 % settling 0.640 s, overshoot 0.41 %,
# steady-state error 0.023 mm, peak torque 0.0043 N·m; at the corners:
#   inertia x0.7, friction x0.7: settling 0.670 s, overshoot 0.00 %, steady-state error 0.041 mm
#   inertia x0.7, friction x1.3: settling 0.641 s, overshoot 0.87 %, steady-state error 0.039 mm
#   inertia x1.3, friction x0.7: settling 0.638 s, overshoot 0.12 %, steady-state error 0.041 mm
#   inertia x1.3, friction x1.3: settling 0.617 s, overshoot 1.91 %, steady-state error 0.014 mm
# plant.* below: the model the feed-forward and the scheduling use.
/**:
  ros__parameters:
    kp: 0.05
    ki: 0.1
    kd: 0.003
    derivative_on: error
    derivative_filter_tau: 0.0
    anti_windup: conditional
    approach: min_jerk
    approach_speed: 0.3
    inertia_reference: 0.0001
    feedforward: 1.0
    plant.link_mass: [0.012, 0.008, 0.008, 0.012]
    plant.link_com: [0.037, 0.06, 0.06, 0.037]
    plant.link_inertia: [1.4e-05, 9.6e-06, 9.6e-06, 1.4e-05]
    plant.rotor_inertia: [5.0e-06, 5.0e-06]
    plant.end_effector_mass: 0.005
    plant.viscous_friction: [0.0008, 0.0008]
    plant.coulomb_friction: [0.0015, 0.0015]
    plant.static_friction: [0.0017, 0.0017]
    plant.stick_velocity: 0.001
    plant.gravity_direction: [0.0, 0.0]
    plant.gravity: 9.81
    plant.stop_stiffness: 50.0
    plant.stop_damping: 0.1
    plant.stop_travel: 0.05
    plant.stop_restitution: 0.0
    plant.elbow_clearance: 0.02
    plant.stretch_margin: 0.002
    plant.elbow_stop_stiffness: 3000.0
    plant.elbow_stop_damping: 8.0
    plant.min_distal_sine: 0.02
    plant.substep_hz: 4000.0
    plant.max_external_force: 50.0
    plant.torque_noise: 0.0
