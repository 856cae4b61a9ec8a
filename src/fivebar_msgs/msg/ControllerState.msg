# State of a five-bar controller (pid_controller_node or force_controller_node), published on
# /fivebar/controller_state once per control step. Per-joint arrays are [theta1, theta2].

# stamp = stamp of the joint state this control step answered; frame_id = fivebar_base.
std_msgs/Header header

# Controller mode: "idle", "position" or "force" (no unit).
string mode

# Joint names of the per-joint arrays below, in order (normally ["theta1", "theta2"]; no unit).
string[] joint_names

# Desired joint angles (rad).
float64[2] desired
# Measured joint angles (rad).
float64[2] measured
# Position error, desired - measured (rad).
float64[2] error
# Measured joint velocity (rad/s).
float64[2] velocity
# Integral of the error (rad·s).
float64[2] integral
# Derivative term input: rate of change of the error (rad/s).
float64[2] derivative
# Motor torque commanded, after the clamp (N·m at the motor shaft).
float64[2] torque
# Motor command voltage corresponding to torque, after the clamp (V).
float64[2] voltage
# True where the output was clamped (torque/voltage limit reached) this step (no unit).
bool[2] saturated

# Cartesian target of the end effector (m), frame fivebar_base.
geometry_msgs/Point target
# End-effector position from forward kinematics of measured (m), frame fivebar_base.
geometry_msgs/Point end_effector
# Cartesian error, target - end_effector (m).
geometry_msgs/Vector3 cartesian_error

# Force the controller was asked to render at the end effector (N), frame fivebar_base.
geometry_msgs/Vector3 force_commanded
# Force actually rendered after the torque clamp, F = J^-T tau (N), frame fivebar_base.
geometry_msgs/Vector3 force_rendered
# Penetration depth into a virtual wall (m); 0 when not in contact.
float64 wall_penetration

# Force mode's time-domain passivity layer (passivity.layer, docs/stability.md); all 0 in
# position mode. Energy observed at the device port since the last reset (J; negative: the
# device has generated energy, which the layer, when on, dissipates); observed with the layer
# off too (then damping and activations stay 0).
float64 passivity_energy
# Variable damping the passivity controller applied in this step (N·s/m).
float64 passivity_damping
# Passivity controller activations per second over the last second (1/s).
float64 passivity_activations
