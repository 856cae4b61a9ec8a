# The shared rig values one node runs with (fivebar_kinematics.params.RIG_SPEC: geometry,
# amplifier gain, voltage and torque limits), published latched on fivebar/rig_parameters by
# every node so that a node whose values differ from another's is reported at start.
string node          # fully qualified name of the publishing node
string[] names       # parameter names (l0 .. l4, volts_per_nm, voltage_limit, torque_limit, ...)
float64[] values     # their values, SI units and radians
